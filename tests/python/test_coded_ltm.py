"""Coded LTMs (codes against a shared dictionary, with window shifts): relighting straight from
the codes must equal relighting the decoded band, and decoding must place shifted atoms where
the convention says."""
import os
import subprocess
import sys

import numpy as np
import pytest

import vitrail


def random_coded(rng, camera, light, window, wd, K, channels, terms_per_row=3, coupled=False, affine=None):
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window, affine=affine)
    atoms = rng.random((K, wd, wd)).astype(np.float32)
    atoms /= atoms.sum(axis=(1, 2), keepdims=True)
    S = channels if coupled else 1
    rows = camera[0] * camera[1] * channels * S
    counts = rng.integers(0, terms_per_row + 1, size=rows)
    row_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint64)
    n = int(row_start[-1])
    o = (window - wd) // 2
    atom = rng.integers(0, K, size=n)
    dx = rng.integers(-o, o + 1, size=n)
    dy = rng.integers(-o, o + 1, size=n)
    weight = rng.random(n).astype(np.float32)
    ltm = vitrail.Ltm.from_codes(atoms, row_start, atom, dx, dy, weight, g, channels, coupled=coupled)
    return g, ltm, (atoms, row_start, atom, dx, dy, weight)


@pytest.mark.parametrize("camera,light", [((24, 20), (12, 10)), ((9, 7), (13, 11)), ((16, 16), (16, 16))])
@pytest.mark.parametrize("coupled", [False, True])
def test_coded_relight_equals_decoded_relight(camera, light, coupled):
    rng = np.random.default_rng(7)
    g, ltm, _ = random_coded(rng, camera, light, window=9, wd=5, K=12, channels=3, coupled=coupled)
    assert ltm.kind == "coded"
    dense = ltm.decode()
    assert dense.kind == "banded"
    light_img = rng.random((light[1], light[0], 3)).astype(np.float32)
    a = ltm.relight(light_img)
    b = dense.relight(light_img)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(ltm.band(), dense.band())


# Every kernel of the codes path: unshifted atoms whose window fills 2, 4, 7 or 11 vectors (the
# window held in registers, the last vector masked), 11 × 11 atoms (16 vectors: the general
# kernel), shifted atoms; affine maps whose anchors leave the plane (clipped windows); grey light.
@pytest.mark.parametrize("window,wd", [(3, 3), (5, 5), (7, 7), (9, 9), (11, 11), (9, 7), (11, 5)])
@pytest.mark.parametrize("affine", [None, (1.0, 0.0, -3.5, 0.0, 1.0, 2.25), (0.5, 0.25, -0.75, -0.125, 0.75, 1.5)])
@pytest.mark.parametrize("light_channels", [3, 1])
def test_every_codes_kernel_equals_the_decoded_band(window, wd, affine, light_channels):
    rng = np.random.default_rng(window * 31 + wd)
    # Large enough that relight uses a second thread even for 3 x 3 atoms (it keeps one for frames
    # under 2 x 2.5e5 streamed multiply-adds, a register kernel's counted a quarter each:
    # 127 x 97 x 3 rows x 3.5 terms x 16 floats / 4 = 5.2e5 for 3 x 3 atoms in AVX-512 vectors).
    camera, light = (127, 97), (61, 45)
    g, ltm, _ = random_coded(rng, camera, light, window=window, wd=wd, K=40, channels=3, terms_per_row=7, affine=affine)
    light_img = rng.random((light[1], light[0], light_channels)).astype(np.float32)
    a = ltm.relight(light_img, threads=1)
    b = ltm.decode().relight(light_img, threads=1)
    assert np.abs(b).max() > 0
    np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6 * np.abs(b).max())
    # Rows are split among threads by camera rows: the same bits on one thread or two.
    np.testing.assert_array_equal(ltm.relight(light_img, threads=2), a)


# Dictionaries that leave cells unused: the register kernels keep only the cells some atom
# weighs (the dictionary's support) and gather only those of each window. A border ring and a
# hole mid-row (runs broken), an 11 x 11 dictionary whose support fits the registers (it would
# not whole), a support reaching one corner through a single atom, and an all-zero dictionary.
SUPPORTS = {
    "ring_and_hole": (9, lambda m: m.__setitem__((slice(1, 8), slice(1, 8)), True) or m.__setitem__((4, 3), False)),
    "11x11_centre": (11, lambda m: m.__setitem__((slice(3, 8), slice(2, 9)), True)),
    "one_corner": (9, lambda m: m.__setitem__((slice(3, 6), slice(3, 6)), True)),
    "all_zero": (9, lambda m: None),
}


@pytest.mark.parametrize("support", sorted(SUPPORTS))
@pytest.mark.parametrize("light_channels", [3, 1])
def test_codes_kernels_on_a_dictionary_support_equal_the_decoded_band(support, light_channels):
    wd, fill = SUPPORTS[support]
    rng = np.random.default_rng(len(support) * 7 + light_channels)
    camera, light = (61, 45), (29, 21)
    g, ltm, (atoms, row_start, atom, dx, dy, weight) = random_coded(rng, camera, light, window=wd, wd=wd, K=40,
                                                                   channels=3, terms_per_row=7)
    mask = np.zeros((wd, wd), bool)
    fill(mask)
    atoms = atoms * mask
    if support == "one_corner":
        atoms[5, 0, wd - 1] = 0.5  # one atom alone reaches the top-right corner
    ltm = vitrail.Ltm.from_codes(atoms, row_start, atom, dx, dy, weight, g, 3)
    light_img = rng.random((light[1], light[0], light_channels)).astype(np.float32)
    a = ltm.relight(light_img, threads=1)
    dense = ltm.decode()
    b = dense.relight(light_img, threads=1)
    # An explicit product of the decoded band as a third opinion (numpy, not our kernels).
    band = dense.band().reshape(camera[1], camera[0], 3, wd, wd)
    pad = wd // 2
    planes = np.pad(np.broadcast_to(light_img, (light[1], light[0], 3)), ((pad, pad), (pad, pad), (0, 0)))
    ax = ((2 * np.arange(camera[0]) + 1) * light[0]) // (2 * camera[0])
    ay = ((2 * np.arange(camera[1]) + 1) * light[1]) // (2 * camera[1])
    ref = np.zeros((camera[1], camera[0], 3))
    for y in range(camera[1]):
        for x in range(camera[0]):
            win = planes[ay[y]:ay[y] + wd, ax[x]:ax[x] + wd, :].astype(np.float64)
            ref[y, x] = np.einsum("cij,ijc->c", band[y, x], win)
    scale = max(np.abs(ref).max(), 1e-30)
    np.testing.assert_allclose(b, ref, rtol=2e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(a, ref, rtol=2e-5, atol=1e-6 * scale)
    if support == "all_zero":
        assert not a.any()
    else:
        assert np.abs(ref).max() > 0
    np.testing.assert_array_equal(ltm.relight(light_img, threads=2), a)


def test_decode_places_shifted_atom_by_convention():
    rng = np.random.default_rng(3)
    g = vitrail.BandGeometry(camera_size=(8, 8), light_size=(8, 8), window=7)
    atoms = np.zeros((1, 3, 3), np.float32)
    atoms[0, 0, 2] = 1.0  # top-right cell of the atom
    rows = 8 * 8
    row_start = np.zeros(rows + 1, np.uint64)
    row_start[1 + (4 * 8 + 4):] = 1  # one term at pixel (x=4, y=4)
    ltm = vitrail.Ltm.from_codes(atoms, row_start, [0], [1], [-2], [0.5], g, 1)
    band = ltm.band()
    # atom cell (0, 2) -> window cell (0 + o + dy, 2 + o + dx) with o = (7 - 3) // 2 = 2
    expect = np.zeros((7, 7), np.float32)
    expect[0 + 2 - 2, 2 + 2 + 1] = 0.5
    np.testing.assert_array_equal(band[4, 4, 0], expect)
    assert band.sum() == pytest.approx(0.5)


def test_from_codes_rejects_bad_terms():
    g = vitrail.BandGeometry(camera_size=(2, 1), light_size=(2, 1), window=5)
    atoms = np.full((2, 3, 3), 1 / 9, np.float32)
    ok = dict(atoms=atoms, row_start=[0, 1, 1], atom=[1], dx=[0], dy=[0], weight=[1.0], geometry=g, channels=1)
    vitrail.Ltm.from_codes(**ok)
    with pytest.raises(ValueError, match="atom 2"):
        vitrail.Ltm.from_codes(**{**ok, "atom": [2]})
    with pytest.raises(ValueError, match="shifts by"):
        vitrail.Ltm.from_codes(**{**ok, "dx": [2]})
    with pytest.raises(ValueError, match="weight"):
        vitrail.Ltm.from_codes(**{**ok, "weight": [-1.0]})
    with pytest.raises(ValueError, match="row index"):
        vitrail.Ltm.from_codes(**{**ok, "row_start": [0, 1]})
    with pytest.raises(ValueError, match="negative or non-finite"):
        bad = atoms.copy()
        bad[1, 0, 0] = -1
        vitrail.Ltm.from_codes(**{**ok, "atoms": bad})


def test_the_avx2_kernels_still_pass_where_avx512_ones_are_chosen():
    """Where the CPU has AVX-512 the unshifted codes kernels run in 16-float vectors, and the AVX2
    ones (the only ones on other CPUs) would go untested; VITRAIL_MAX_ISA=avx2 selects them. Rerun
    the kernel tests above in a process under that cap: every case must still equal the band."""
    env = dict(os.environ, VITRAIL_MAX_ISA="avx2")
    tests = [f"{os.path.abspath(__file__)}::{name}" for name in
             ("test_every_codes_kernel_equals_the_decoded_band",
              "test_codes_kernels_on_a_dictionary_support_equal_the_decoded_band")]
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "50 passed" in run.stdout, run.stdout[-3000:]
