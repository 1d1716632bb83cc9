# VITRAIL — the two commands of the README, and a few more.
#   make demo    the main job end to end on built-in data: a virtual cathedral tour (writes out/cathedral/)
#   make test    the whole test suite (GoogleTest + pytest)
# Each first runs scripts/bootstrap.sh: apt packages, .venv, incremental build.
PY := .venv/bin/python
OUT ?= out/cathedral

.PHONY: demo slab-demo test bootstrap build bench clean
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

clean:
	rm -rf build build-* out
