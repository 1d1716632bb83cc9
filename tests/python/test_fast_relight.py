"""PreparedRelighter (relight/prepared.h): every per-frame layout against a scipy.sparse product of
the same T (an external oracle) and against Ltm.relight, per precision.

Stated tolerances: float32 paths agree to 1e-5 of the image's peak (summation order only);
float16 band weights are rounded to 2^-11 relative, so |y16 - y| <= 2^-11 * (|T| l) per value;
int8 band weights sit on each row's grid of 255 steps from min(0, min w) to max(0, max w), so
|w8 - w| <= range / 510 per weight and |y8 - y| <= sum over the row's slots of range / 510 * sum |l|
over the cells the grid covers (the non-zero cells when the row is non-negative, else all);
the basis path stays within its reported ||T - T^||_F / ||T||_F on the relit frames.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import vitrail


def csr_of(ltm, light_channels):
    """T as a scipy CSR matrix: rows (y, x, c) of the output image, columns (v, u, c_l) of the light."""
    g = ltm.geometry
    band = np.asarray(ltm.band(), dtype=np.float64)
    (Wc, Hc), (Wl, Hl), w = g.camera_size, g.light_size, g.window
    C = ltm.channels
    coupled = ltm.coupling == vitrail.Coupling.COUPLED
    S = C if coupled else 1
    band = band.reshape(Hc, Wc, C, S, w, w)
    rows, cols, vals = [], [], []
    h = w // 2
    for y in range(Hc):
        for x in range(Wc):
            ax, ay = g.anchor(x, y)
            for c in range(C):
                for s in range(S):
                    lc = 0 if light_channels == 1 else (s if coupled else c)
                    for i in range(w):
                        for j in range(w):
                            u, v = ax - h + j, ay - h + i
                            val = band[y, x, c, s, i, j]
                            if val != 0 and 0 <= u < Wl and 0 <= v < Hl:
                                rows.append((y * Wc + x) * C + c)
                                cols.append((v * Wl + u) * light_channels + lc)
                                vals.append(val)
    return sp.csr_matrix((vals, (rows, cols)), shape=(Hc * Wc * C, Hl * Wl * light_channels))


def int8_bound(ltm, light, light_channels):
    """The int8 band path's stated bound per output value: for each slot row, (max(0, max w) -
    min(0, min w)) / 510 times the sum of |l| over the cells its grid covers (non-zero cells of a
    non-negative row; the whole in-plane window otherwise)."""
    g = ltm.geometry
    (Wc, Hc), (Wl, Hl), w = g.camera_size, g.light_size, g.window
    C = ltm.channels
    coupled = ltm.coupling == vitrail.Coupling.COUPLED
    S = C if coupled else 1
    band = np.asarray(ltm.band(), dtype=np.float64).reshape(Hc, Wc, C, S, w, w)
    lo, hi = np.minimum(band.min(axis=(-2, -1)), 0), np.maximum(band.max(axis=(-2, -1)), 0)
    step = (hi - lo) / 510
    h = w // 2
    padded = np.zeros((Hl + 2 * h, Wl + 2 * h, light_channels))
    padded[h:h + Hl, h:h + Wl] = np.abs(light)
    bound = np.zeros((Hc, Wc, C))
    for y in range(Hc):
        for x in range(Wc):
            ax, ay = g.anchor(x, y)
            if not (0 <= ax < Wl and 0 <= ay < Hl):
                continue  # windows centred off the plane are evaluated exactly, cell by cell
            win = padded[ay:ay + w, ax:ax + w]
            for c in range(C):
                for s in range(S):
                    lc = 0 if light_channels == 1 else (s if coupled else c)
                    covered = band[y, x, c, s] != 0 if lo[y, x, c, s] == 0 else np.ones((w, w), bool)
                    bound[y, x, c] += step[y, x, c, s] * win[..., lc][covered].sum()
    return bound


def random_coded(g, channels, rng, coupled=False, K=6, wd=3, max_terms=5):
    atoms = rng.random((K, wd, wd)).astype(np.float32) * (rng.random((K, wd, wd)) < 0.7)
    atoms[:, wd // 2, wd // 2] += 0.1
    atoms /= atoms.sum(axis=(1, 2), keepdims=True)
    Wc, Hc = g.camera_size
    S = channels if coupled else 1
    rows = Hc * Wc * channels * S
    counts = rng.integers(0, max_terms + 1, rows)
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint64)
    n = int(starts[-1])
    o = (g.window - wd) // 2
    return vitrail.Ltm.from_codes(atoms, starts, rng.integers(0, K, n), rng.integers(-o, o + 1, n),
                                  rng.integers(-o, o + 1, n), rng.random(n).astype(np.float32), g, channels,
                                  coupled=coupled)


GEOMETRIES = [
    dict(camera_size=(20, 14), light_size=(10, 7), window=7),
    dict(camera_size=(9, 7), light_size=(5, 11), window=5),
    dict(camera_size=(10, 10), light_size=(8, 8), window=5, affine=(0.9, 0.1, -1.5, -0.05, 0.8, 0.7)),
]


@pytest.mark.parametrize("gkw", GEOMETRIES, ids=["ratio-2", "non-integer", "affine-off-plane"])
@pytest.mark.parametrize("coupled", [False, True], ids=["per-channel", "coupled"])
@pytest.mark.parametrize("light_channels", [1, 3])
def test_exact_paths_equal_the_scipy_product(gkw, coupled, light_channels, rng):
    g = vitrail.BandGeometry(**gkw)
    ltm = random_coded(g, 3, rng, coupled=coupled)
    light = rng.random((g.light_size[1], g.light_size[0], light_channels)).astype(np.float32)
    T = csr_of(ltm, light_channels)
    oracle = (T @ light.astype(np.float64).ravel()).reshape(g.camera_size[1], g.camera_size[0], 3)
    scale = (abs(T) @ light.astype(np.float64).ravel()).reshape(oracle.shape)
    peak = float(np.abs(oracle).max())
    np.testing.assert_allclose(ltm.relight(light), oracle, atol=1e-5 * peak)
    for path in ["codes", "band", "planes"]:
        for precision in ["float32", "float16", "int8"]:
            r = vitrail.PreparedRelighter(ltm, path=path, precision=precision, threads=2)
            assert r.path == path and r.precision == precision
            y = r.relight(light)
            if precision == "float16" and path == "band":
                assert np.all(np.abs(y - oracle) <= 2.0**-11 * scale + 1e-6 * peak)
            elif precision == "int8" and path == "band":
                err = np.abs(y - oracle)
                assert np.all(err <= int8_bound(ltm, light, light_channels) + 1e-6 * peak)
                assert err.max() > 0  # the grid is really 8-bit
            else:
                np.testing.assert_allclose(y, oracle, atol=1e-5 * peak)
    # The banded form of the same T through the band path.
    np.testing.assert_allclose(vitrail.PreparedRelighter(ltm.decode(), path="band", precision="float32").relight(light), oracle,
                               atol=1e-5 * peak)


@pytest.mark.parametrize("window", [5, 11], ids=["registers", "wide-window"])
def test_int8_band_handles_negative_weights_and_reuses_out(window, rng):
    # A banded LTM with signed weights (a difference of transports): the rows' grids start below 0.
    # Dense rows: w = 11 keeps 121 cells a group, past the register kernels (generic loop).
    g = vitrail.BandGeometry(camera_size=(24, 16), light_size=(12, 8), window=window)
    base = np.asarray(random_coded(g, 3, rng).band())
    signed = np.where(base != 0, base - 0.5 * base.mean(), 0).astype(np.float32)
    ltm = vitrail.Ltm.from_band(signed, g)
    r = vitrail.PreparedRelighter(ltm, path="band", precision="int8")
    assert r.precision == "int8" and "int8" in repr(r)
    out = np.empty((16, 24, 3), np.float32)
    for light_channels in [1, 3]:
        light = rng.random((8, 12, light_channels)).astype(np.float32)
        ref = ltm.relight(light)
        assert r.relight(light, out) is out
        err = np.abs(out - ref)
        assert np.all(err <= int8_bound(ltm, light, light_channels) + 1e-6 * np.abs(ref).max())
    # int8 keeps to the band path; Auto keeps the exact basis rule.
    with pytest.raises(ValueError, match="int8"):
        vitrail.PreparedRelighter(ltm, path="basis", precision="int8", basis_tolerance=0.1)
    assert vitrail.PreparedRelighter(ltm, precision="int8", basis_tolerance=0.1).path != "basis"


def test_basis_path_keeps_its_reported_error_and_writes_into_out(rng):
    g = vitrail.BandGeometry(camera_size=(48, 48), light_size=(24, 24), window=7)
    ltm = random_coded(g, 1, rng, K=10, wd=5)
    lights = rng.random((4, 24, 24, 1)).astype(np.float32)
    for tol in [0.3, 0.05]:
        r = vitrail.PreparedRelighter(ltm, path="basis", basis_tolerance=tol)
        assert 0 < r.basis_rank <= g.nu and r.basis_rank % 8 == 0 or r.basis_rank == g.nu
        assert r.basis_error <= tol
        out = np.empty((48, 48, 1), np.float32)
        for light in lights:
            assert r.relight(light, out) is out
            ref = ltm.relight(light)
            # Relit error of a unit-mass-row LTM under [0, 1) light stays within a few times the T error.
            assert np.linalg.norm(out - ref) / np.linalg.norm(ref) <= 2 * tol
    full = vitrail.PreparedRelighter(ltm, path="basis", basis_tolerance=1e-7, precision="float32")
    assert full.basis_rank == g.nu
    np.testing.assert_allclose(full.relight(lights[0]), ltm.relight(lights[0]), atol=1e-4)


def test_auto_path_follows_the_cost_model_and_errors_are_clear(rng):
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=5)
    ltm = random_coded(g, 3, rng)
    r = ltm.prepare()
    assert r.precision == "float16"  # the default: half-precision weights (relative error <= 2^-11)
    costs = r.costs
    assert r.path == min(("codes", "band", "planes"), key=lambda p: costs[p])
    assert vitrail.PreparedRelighter(ltm.decode()).costs["planes"] == float("inf")
    with pytest.raises(ValueError, match="basis_tolerance|basis"):
        vitrail.PreparedRelighter(ltm, path="basis")
    with pytest.raises(ValueError, match="coded"):
        vitrail.PreparedRelighter(ltm.decode(), path="planes")
    with pytest.raises(ValueError, match="auto, codes, band, planes, basis"):
        vitrail.PreparedRelighter(ltm, path="fast")
    with pytest.raises(ValueError, match="float32, float16, int8"):
        vitrail.PreparedRelighter(ltm, precision="float64")
    with pytest.raises(ValueError, match="8x8"):
        r.relight(np.zeros((9, 8, 3), np.float32))
    with pytest.raises(ValueError, match="channel"):
        r.relight(np.zeros((8, 8, 2), np.float32))
    with pytest.raises(ValueError, match="out"):
        r.relight(np.zeros((8, 8, 3), np.float32), np.zeros((16, 16, 3), np.float64))
