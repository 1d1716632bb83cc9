"""The Blender add-on's tests (tests/blender/), each module in a fresh bpy interpreter.

bpy keeps global state (registered classes, handlers, data) for the life of the process, so
every tests/blender/test_*.py module runs in its own ``python -m pytest`` subprocess. Skipped
when bpy (Blender 5.0.1 as a Python module) is not installed. Under CI (the CI environment
variable set, as .ci/run's caller does) an inner skip fails the module: there, nothing may
silently stop running.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BLENDER_TESTS = os.path.join(ROOT, "tests", "blender")
MODULES = sorted(f for f in os.listdir(BLENDER_TESTS) if f.startswith("test_") and f.endswith(".py"))

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy is not installed")


@pytest.mark.parametrize("module", MODULES)
def test_blender_module(module):
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "2")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-ra", "-p", "no:cacheprovider", "--rootdir", BLENDER_TESTS,
                           os.path.join(BLENDER_TESTS, module)],
                          cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    lines = [l for l in proc.stdout.splitlines() if not l.startswith("Fra:")]
    assert proc.returncode == 0, f"tests/blender/{module} failed:\n" + "\n".join(lines[-150:])
    # -ra lists every inner skip; under CI, where everything the suite needs is installed, a skip
    # is a test that silently stopped running: fail on it (locally it is only reported).
    skipped = [l for l in lines if l.startswith("SKIPPED")]
    if skipped and os.environ.get("CI"):
        pytest.fail(f"tests/blender/{module} skipped tests under CI:\n" + "\n".join(skipped))
    for line in skipped:
        print(f"tests/blender/{module}: {line}")
