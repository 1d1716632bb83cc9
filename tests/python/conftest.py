"""Shared fixtures of the Python test suite (the package is imported as ``import vitrail``)."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import oracles  # noqa: E402


@pytest.fixture
def rng(request):
    """A numpy Generator seeded from the test's name, so each test has its own stable data."""
    seed = sum(ord(ch) * (i + 1) for i, ch in enumerate(request.node.nodeid)) % (2**32)
    return np.random.default_rng(seed)


@pytest.fixture
def make_ltm():
    """make_ltm(geometry, channels, rng, coupled=False, density=0.7) -> (Ltm, band)."""
    import vitrail

    def _make(geometry, channels, rng, coupled=False, density=0.7):
        band = oracles.random_band(geometry, channels, rng, density=density, coupled=coupled)
        return vitrail.Ltm.from_band(band, geometry, coupled), band

    return _make


def _geometries():
    """(id, kwargs) of the geometries the relighting and recovery tests sweep over."""
    return [
        ("finer-camera-int", dict(camera_size=(12, 8), light_size=(6, 4), window=3)),
        ("non-integer-ratio", dict(camera_size=(7, 5), light_size=(3, 11), window=3)),
        ("coarser-camera", dict(camera_size=(4, 3), light_size=(10, 9), window=5)),
        ("equal-sizes", dict(camera_size=(6, 5), light_size=(6, 5), window=3)),
        ("w1", dict(camera_size=(9, 7), light_size=(5, 4), window=1)),
        ("window-wider-than-light", dict(camera_size=(5, 4), light_size=(3, 2), window=7)),
        ("affine-translate", dict(camera_size=(8, 6), light_size=(8, 6), window=3,
                                  affine=(1.0, 0.0, -2.5, 0.0, 1.0, 1.75))),
        ("affine-scale-shear", dict(camera_size=(10, 8), light_size=(7, 6), window=5,
                                    affine=(0.5, 0.25, 0.125, -0.125, 0.75, 0.5))),
        ("affine-off-plane", dict(camera_size=(6, 6), light_size=(5, 5), window=3,
                                  affine=(1.0, 0.0, -4.0, 0.0, 1.0, 3.0))),
    ]


GEOMETRIES = _geometries()


@pytest.fixture(params=[kw for _, kw in GEOMETRIES], ids=[i for i, _ in GEOMETRIES])
def geometry(request):
    import vitrail

    return vitrail.BandGeometry(**request.param)
