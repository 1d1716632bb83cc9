"""Fixtures of the add-on tests. They run under bpy 5.0.1 (Blender as a Python module) with Cycles
on the CPU, one module per fresh interpreter (tests/python/test_blender_addon.py starts them), so
Blender state never leaks from one module into another."""
from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

bpy = pytest.importorskip("bpy")

import scenes  # noqa: E402


@pytest.fixture(scope="module")
def addon():
    """The add-on, loaded from blender_addon/ and registered for the module's tests."""
    import blender_addon

    blender_addon.register()
    yield blender_addon
    blender_addon.unregister()


@pytest.fixture(scope="module")
def ltm_file(tmp_path_factory):
    """(path, Ltm): a 32x32-camera, 16x16-light, window 5, RGB simulated stained glass."""
    path = str(tmp_path_factory.mktemp("ltm") / "window.exr")
    return path, scenes.make_ltm(path)


@pytest.fixture
def scene(addon):
    """An empty scene set up for Cycles on the CPU (factory settings, nothing else)."""
    return scenes.empty_scene()
