# VITRAIL — the two commands of the README, and a few more.
#   make demo    the main job end to end on built-in data (writes out/demo/)
#   make test    the whole test suite (GoogleTest + pytest)
# Each first runs scripts/bootstrap.sh: apt packages, .venv, incremental build.
PY := .venv/bin/python
OUT ?= out/demo

.PHONY: demo test bootstrap build bench clean
bootstrap:
	@scripts/bootstrap.sh

build: bootstrap

demo: bootstrap
	$(PY) examples/slab_demo.py --out $(OUT)

test: bootstrap
	@scripts/run_tests.sh

bench: bootstrap
	$(PY) bench/bench_nnls.py

clean:
	rm -rf build build-* out
