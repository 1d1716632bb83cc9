"""Level-of-detail pyramid (relight/lod.h): 2x2 pooling on the camera and light sides keeps T banded
and its rows' mass, relights block-constant light exactly, and a window far from the camera takes
a coarser level whose render stays within a stated PSNR of the full-resolution one."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

import vitrail
import vitrail.simulate as sim

FAR_PSNR_DB = 40.0  # stated bound: chosen-level render vs the box-filtered full-resolution render


@pytest.fixture(scope="module")
def window():
    g = vitrail.BandGeometry(camera_size=(128, 128), light_size=(64, 64), window=9)
    return sim.glass(g, channels=3, material="heterogeneous", seed=4)


def box(img, k):
    for _ in range(k):
        H, W, C = img.shape
        img = img.reshape(H // 2, 2, W // 2, 2, C).mean(axis=(1, 3))
    return img


def sky(rng, size=64):
    """A smooth sky-like light: a vertical gradient, a bright sun lobe and soft clouds."""
    v, u = np.mgrid[0:size, 0:size] / size
    base = np.stack([0.4 + 0.3 * v, 0.5 + 0.3 * v, 0.9 - 0.2 * v], -1)
    sun = 4.0 * np.exp(-((u - 0.7) ** 2 + (v - 0.25) ** 2) / 0.01)[..., None]
    clouds = gaussian_filter(rng.random((size, size)), 4)[..., None]
    return (base + sun + 0.5 * clouds).astype(np.float32)


def footprint(distance_m, window_width_m=1.0, focal_px=1000.0, ltm_width_px=128):
    """Screen pixels per LTM camera pixel for a pinhole camera facing the window."""
    return focal_px * window_width_m / distance_m / ltm_width_px


def test_far_window_uses_a_coarser_level_within_the_stated_psnr(window, rng):
    pyr = vitrail.lod_pyramid(window.ltm, levels=4)
    assert len(pyr) == 4
    near, far = pyr.choose_level(footprint(4.0)), pyr.choose_level(footprint(40.0))
    assert near == 0 and far == 2
    light = sky(rng)
    full = window.ltm.relight(light)
    y_far = pyr.relight(light, far)  # the light is pooled to the level's size
    assert y_far.shape == (32, 32, 3)
    psnr = vitrail.psnr(box(full, far), y_far)
    assert psnr > FAR_PSNR_DB, psnr
    # Manual override, and the same level from the Ltm method.
    assert pyr.choose_level(footprint(40.0), override=1) == 1
    np.testing.assert_array_equal(window.ltm.level(2).band(), pyr[2].band())


def test_pooling_keeps_mass_and_band_and_relights_block_constant_light_exactly(window, rng):
    t1 = vitrail.coarsen(window.ltm)
    g1 = t1.geometry
    assert g1.camera_size == (64, 64) and g1.light_size == (32, 32) and g1.window == 5
    assert g1.affine is None  # even sizes: the default map carries over
    mass0 = window.ltm.band().sum(axis=(3, 4))
    np.testing.assert_allclose(t1.band().sum(axis=(3, 4)), box(mass0, 1), atol=1e-6)
    coarse_light = rng.random((32, 32, 3)).astype(np.float32)
    fine_light = np.repeat(np.repeat(coarse_light, 2, axis=0), 2, axis=1)
    np.testing.assert_allclose(vitrail.pool_light(fine_light, 1), coarse_light, atol=1e-7)
    np.testing.assert_allclose(t1.relight(coarse_light), box(window.ltm.relight(fine_light), 1), atol=2e-5)
    assert t1.metadata["lod_level"] == 1 and t1.metadata["lod_source_window"] == 9


def test_odd_sizes_and_coded_ltms(rng):
    g = vitrail.BandGeometry(camera_size=(45, 37), light_size=(23, 19), window=7)
    truth = sim.glass(g, channels=1, material="heterogeneous", seed=2).ltm
    c = truth.coarsen()
    assert c.geometry.camera_size == (23, 19) and c.geometry.light_size == (12, 10)
    assert c.geometry.affine is not None  # odd sizes: the exact map is carried as an affine one
    light = rng.random((12, 10, 1)).astype(np.float32).transpose(1, 0, 2).copy()
    fine_light = np.repeat(np.repeat(light, 2, axis=0), 2, axis=1)[:19, :23]
    fine = truth.relight(fine_light)
    fine = np.pad(fine, ((0, 1), (0, 1), (0, 0)), mode="edge")  # odd edge: pooled over fewer pixels
    np.testing.assert_allclose(c.relight(light), box(fine, 1), atol=2e-5)
    # A coded LTM pools as its decoded band does.
    D = vitrail.learn_dictionary(truth, atoms=16, shift=0, epochs=2, seed=0)
    coded = vitrail.fit_coded(truth, D, max_nonzeros=4)
    np.testing.assert_allclose(coded.coarsen().band(), coded.decode().coarsen().band(), atol=1e-6)


def test_level_choice_and_errors():
    assert [vitrail.choose_level(f, 5) for f in (4, 1, 0.6, 0.5, 0.26, 0.25, 0.01)] == [0, 0, 0, 1, 1, 2, 4]
    assert vitrail.choose_level(0.5, 5, bias=-1) == 0
    with pytest.raises(IndexError, match="override level 5"):
        vitrail.choose_level(0.5, 5, override=5)
    with pytest.raises(ValueError, match="footprint"):
        vitrail.choose_level(0.0, 5)
    g = vitrail.BandGeometry(camera_size=(1, 1), light_size=(1, 1), window=1)
    single = vitrail.Ltm.from_band(np.ones((1, 1, 1, 1, 1), np.float32), g)
    with pytest.raises(ValueError, match="single pixel"):
        single.coarsen()
    pyr = vitrail.lod_pyramid(single.decode(), levels=1)
    with pytest.raises(IndexError):
        pyr.level(1)
    with pytest.raises(vitrail.Cancelled):
        vitrail.lod_pyramid(vitrail.Ltm.from_band(np.ones((8, 8, 1, 1, 1), np.float32),
                                                  vitrail.BandGeometry(camera_size=(8, 8), light_size=(8, 8), window=1)),
                            levels=3, progress=lambda f: False)
