# VITRAIL — the two commands of the README, and a few more.
#   make demo    the main job end to end on built-in data: a virtual cathedral tour (writes out/cathedral/)
#   make test    the whole test suite (GoogleTest + pytest)
#   make figures every figure the README quotes, at full size, into bench/results/*.json (~15 min)
# Each first runs scripts/bootstrap.sh: apt packages, .venv, incremental build.
PY := .venv/bin/python
OUT ?= out/cathedral

.PHONY: demo slab-demo test bootstrap build bench figures clean
bootstrap:
	@scripts/bootstrap.sh

build: bootstrap

# The demo needs only the Python module: the test binaries are built by `make test`.
demo:
	@VITRAIL_BUILD_TARGET=_vitrail scripts/bootstrap.sh
	$(PY) examples/cathedral_demo.py --out $(OUT)

slab-demo: bootstrap
	$(PY) examples/slab_demo.py --out out/demo

test: bootstrap
	@scripts/run_tests.sh

bench: bootstrap
	$(PY) bench/bench_nnls.py

# Each figure's JSON records the versions, threads and load average it was measured with; charts
# go to out/figures/. The machine is shared and noisy: quote medians and ratios.
RESULTS := bench/results
FIGURES := out/figures
figures: bootstrap
	$(PY) bench/bench_nnls.py --json $(RESULTS)/nnls.json
	$(PY) bench/bench_sparse.py --json $(RESULTS)/sparse.json
	$(PY) bench/bench_sparse.py --scale --json $(RESULTS)/sparse_scale.json
	$(PY) bench/bench_sparse.py --scale --illumination gaussian --samples 100 --json $(RESULTS)/sparse_scale_gaussian.json
	$(PY) bench/bench_speed_accuracy.py --out $(FIGURES) --json $(RESULTS)/speed_accuracy.json
	$(PY) bench/bench_relight.py --json $(RESULTS)/relight.json
	$(PY) bench/bench_relight_sizes.py --json $(RESULTS)/relight_sizes.json
	$(PY) bench/bench_code_size.py --camera 48 --light 24 --chart $(FIGURES)/code_size_heterogeneous.png \
	  --json $(RESULTS)/code_size_heterogeneous.json
	$(PY) bench/bench_code_size.py --material homogeneous --camera 64 --light 32 \
	  --chart $(FIGURES)/code_size_homogeneous.png --json $(RESULTS)/code_size_homogeneous.json
	$(PY) bench/bench_recovery_choices.py --json $(RESULTS)/recovery_choices.json
	$(PY) bench/bench_ensemble.py --members 8 16 --json $(RESULTS)/ensemble.json
	$(PY) examples/natural_light_demo.py --out $(FIGURES)/natural
	$(PY) examples/plan_capture_check.py --json $(RESULTS)/plan_capture.json
	cp $(FIGURES)/natural/results.json $(RESULTS)/natural_light.json
	$(PY) bench/bench_node.py --json $(RESULTS)/node.json

clean:
	rm -rf build build-* out
