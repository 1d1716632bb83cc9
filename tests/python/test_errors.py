"""Error mapping (error.h): InvalidArgument -> ValueError, OutOfRange -> IndexError, the rest ->
vitrail.Error; messages name the argument, what was expected and what was given."""
from __future__ import annotations

import numpy as np
import pytest

import oracles
import vitrail


def geom(camera=(7, 5), light=(3, 11), window=3, affine=None):
    return vitrail.BandGeometry(camera_size=camera, light_size=light, window=window, affine=affine)


def test_exception_hierarchy():
    assert issubclass(vitrail.Error, RuntimeError)
    assert issubclass(vitrail.Cancelled, vitrail.Error)
    assert issubclass(vitrail.FormatError, vitrail.Error)
    assert issubclass(vitrail.IoError, OSError)
    assert issubclass(vitrail.VitrailWarning, UserWarning)


# --- geometry -------------------------------------------------------------------------------

@pytest.mark.parametrize("kw,match", [
    (dict(window=4), r"positive odd number, got 4"),
    (dict(window=0), r"positive odd number, got 0"),
    (dict(window=-5), r"positive odd number, got -5"),
    (dict(camera=(0, 5)), r"camera size must be positive, got 0x5"),
    (dict(camera=(7, -1)), r"camera size must be positive, got 7x-1"),
    (dict(light=(3, 0)), r"light size must be positive, got 3x0"),
    (dict(affine=(1.0, 0.0, float("nan"), 0.0, 1.0, 0.0)), r"non-finite"),
])
def test_geometry_value_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        geom(**kw)


def test_geometry_type_errors():
    with pytest.raises(TypeError):
        vitrail.BandGeometry(camera_size=(7, 5), light_size=(3, 11))  # window is required
    with pytest.raises(TypeError):
        vitrail.BandGeometry((7, 5), (3, 11), 3)  # keyword-only
    with pytest.raises(TypeError):
        geom(affine=(1.0, 0.0, 0.0))  # six coefficients


@pytest.mark.parametrize("x,y", [(-1, 0), (7, 0), (0, 5), (3, -2)])
def test_pixel_out_of_range_is_index_error_naming_pixel_and_size(x, y):
    with pytest.raises(IndexError, match=rf"\({x}, {y}\) outside 7x5"):
        geom().anchor(x, y)


# --- Ltm.from_band --------------------------------------------------------------------------

def test_from_band_wrong_ndim_names_the_shape():
    g = geom()
    with pytest.raises(ValueError, match=r"\(H_c, W_c, C, w, w\), got \(5, 7, 1, 3\)"):
        vitrail.Ltm.from_band(np.zeros((5, 7, 1, 3), np.float32), g)
    with pytest.raises(ValueError, match=r"\(H_c, W_c, C, C, w, w\), got \(5, 7, 3, 3, 3\)"):
        vitrail.Ltm.from_band(np.zeros((5, 7, 3, 3, 3), np.float32), g, True)


@pytest.mark.parametrize("shape", [(7, 5, 1, 3, 3), (5, 7, 1, 5, 5), (5, 7, 1, 3, 1), (5, 6, 3, 3, 3),
                                   (4, 7, 1, 3, 3)])
def test_from_band_wrong_shape_names_shape_and_geometry(shape):
    g = geom()
    shape_text = "(" + ", ".join(map(str, shape)) + ")"
    with pytest.raises(ValueError, match=rf"band shape {shape_text.replace('(', r'[(]').replace(')', r'[)]')} "
                                         r"does not fit BandGeometry\(camera=7x5, light=3x11, window=3\)"):
        vitrail.Ltm.from_band(np.zeros(shape, np.float32), g)


def test_from_band_coupled_needs_square_channel_slots():
    g = geom()
    with pytest.raises(ValueError, match=r"\(5, 7, 3, 2, 3, 3\)"):
        vitrail.Ltm.from_band(np.zeros((5, 7, 3, 2, 3, 3), np.float32), g, True)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_from_band_rejects_non_finite_weights(bad, rng):
    g = geom((6, 5), (6, 5), 3)
    band = oracles.random_band(g, 3, rng, density=1.0)
    band[2, 4, 1, 1, 1] = bad
    with pytest.raises(ValueError, match=r"pixel \(x=4, y=2\), channel 1, cell \(1, 1\) is not finite"):
        vitrail.Ltm.from_band(band, g)


@pytest.mark.parametrize("pixel,cell", [((0, 0), (0, 0)), ((5, 4), (2, 2)), ((5, 0), (0, 1)), ((0, 4), (1, 0))])
def test_from_band_rejects_weights_on_structural_zeros(pixel, cell, rng):
    g = geom((6, 5), (6, 5), 3)
    band = oracles.random_band(g, 2, rng, density=1.0)
    x, y = pixel
    i, j = cell
    assert not g.cell_inside(x, y, i, j)
    band[y, x, 1, i, j] = 0.25
    with pytest.raises(ValueError, match=rf"pixel \(x={x}, y={y}\), channel 1, cell \({i}, {j}\) lies outside "
                                         r"the light plane but holds 0.25"):
        vitrail.Ltm.from_band(band, g)
    band[y, x, 1, i, j] = 0.0
    vitrail.Ltm.from_band(band, g)  # the repaired band is accepted


def test_from_band_rejects_non_real_dtypes():
    g = geom()
    with pytest.raises(TypeError, match=r"real-valued array, got dtype complex128"):
        vitrail.Ltm.from_band(np.zeros((5, 7, 1, 3, 3), np.complex128), g)
    with pytest.raises(TypeError):
        vitrail.Ltm.from_band(np.array([["a"]]), g)


# --- relight ----------------------------------------------------------------------------------

def test_relight_negative_threads_is_value_error(rng):
    g = geom()
    ltm = vitrail.Ltm.from_band(oracles.random_band(g, 1, rng), g)
    with pytest.raises(ValueError, match=r"threads must be >= 0.*got -1"):
        ltm.relight(np.zeros((11, 3, 1), np.float32), threads=-1)


def test_relight_complex_light_is_type_error(rng):
    g = geom()
    ltm = vitrail.Ltm.from_band(oracles.random_band(g, 1, rng), g)
    with pytest.raises(TypeError, match="Ltm.relight: light"):
        ltm.relight(np.zeros((11, 3, 1), np.complex64))


# --- recover_banded -------------------------------------------------------------------------

def test_recover_banded_argument_errors():
    g = geom((4, 3), (4, 3), 3)
    Y = np.zeros((12, 3, 4, 1), np.float32)
    L = np.ones((12, 3, 4, 1), np.float32)
    with pytest.raises(ValueError, match=r"no observations \(P = 0\)"):
        vitrail.recover_banded(Y[:0], L[:0], g)
    with pytest.raises(ValueError, match=r"threads must be >= 0"):
        vitrail.recover_banded(Y, L, g, threads=-2)
    with pytest.raises(ValueError, match=r"Y \(observations\): expected shape \(P, H, W, C\), got \(3, 4, 1\)"):
        vitrail.recover_banded(Y[0], L, g)
    with pytest.raises(ValueError, match=r"L \(illuminations\): expected shape \(P, H, W, C\)"):
        vitrail.recover_banded(Y, L[..., 0], g)
    with pytest.raises(TypeError, match=r"recover_banded: Y"):
        vitrail.recover_banded(Y.astype(np.complex64), L, g)
    with pytest.raises(TypeError):
        vitrail.recover_banded(Y, L, "not a geometry")


def test_errors_leave_no_partial_state(rng):
    # A failed call must not poison later ones (workspace reuse, GIL handling).
    g = geom((4, 3), (4, 3), 3)
    L = rng.standard_normal((12, 3, 4, 1)).astype(np.float32)
    Y = np.abs(rng.standard_normal((12, 3, 4, 1))).astype(np.float32)
    Lbad = L.copy()
    Lbad[0, 0, 0, 0] = np.nan
    for _ in range(3):
        with pytest.raises(ValueError):
            vitrail.recover_banded(Y, Lbad, g)
    ltm = vitrail.recover_banded(Y, L, g)
    assert np.all(np.isfinite(ltm.band()))
