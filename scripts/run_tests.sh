#!/usr/bin/env bash
# Runs every test: the C++ suite through ctest, then the Python suite through pytest.
# Called by `make test` after bootstrap; fails if either fails.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${VITRAIL_BUILD_DIR:-build}
status=0
echo "== C++ tests (ctest) =="
ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$(nproc)" || status=1
echo "== Python tests (pytest) =="
.venv/bin/python -m pytest tests/python -q -ra ${PYTEST_ARGS:-} || status=1
exit $status
