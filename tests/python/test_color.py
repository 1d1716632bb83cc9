"""Colour management: ocio_configs/vitrail.ocio and vitrail.ColorConfig / convert_color_space / to_display.

Oracles: the published matrices, a numpy derivation from primaries (independent of the config's
generator), the IEC 61966-2-1 and ACEScct formulas, ``ociocheck`` on the config and
``ocioconvert`` (OpenColorIO's own command-line tool) on a small image.
"""
from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import vitrail

ROOT = Path(__file__).resolve().parents[2]
CONFIG_FILE = ROOT / "ocio_configs" / "vitrail.ocio"

pytestmark = pytest.mark.skipif(not hasattr(vitrail, "ColorConfig"),
                                reason="vitrail.ColorConfig not exported (bindColor not wired into _vitrail)")


@pytest.fixture(scope="module")
def cfg():
    return vitrail.ColorConfig.builtin()


# --- oracles -------------------------------------------------------------------------------

D65 = (0.3127, 0.3290)
PRIMARIES = {
    "Linear Rec.709": ((0.64, 0.33), (0.30, 0.60), (0.15, 0.06), D65),
    "Linear Rec.2020": ((0.708, 0.292), (0.170, 0.797), (0.131, 0.046), D65),
    "Linear DCI-P3 D65": ((0.680, 0.320), (0.265, 0.690), (0.150, 0.060), D65),
    "Linear ProPhoto RGB": ((0.7347, 0.2653), (0.1596, 0.8404), (0.0366, 0.0001), (0.3457, 0.3585)),
    "ACES2065-1": ((0.7347, 0.2653), (0.0, 1.0), (0.0001, -0.0770), (0.32168, 0.33767)),
    "ACEScg": ((0.713, 0.293), (0.165, 0.830), (0.128, 0.044), (0.32168, 0.33767)),
}
BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])


def white_xyz(xy):
    x, y = xy
    return np.array([x / y, 1.0, (1 - x - y) / y])


def to_xyz_d65(space):
    """RGB -> XYZ D65 of a linear space, Bradford-adapted if its white is not D65."""
    *rgb, white = PRIMARIES[space]
    p = np.stack([white_xyz(c) for c in rgb], axis=1)
    m = p * np.linalg.solve(p, white_xyz(white))
    if white != D65:
        gain = (BRADFORD @ white_xyz(D65)) / (BRADFORD @ white_xyz(white))
        m = np.linalg.inv(BRADFORD) @ np.diag(gain) @ BRADFORD @ m
    return m


def srgb_encode_iec(x):
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.abs(x) ** (1 / 2.4) - 0.055)


def matrix_of(cfg, src, dst):
    """The 3x3 matrix a linear conversion applies (columns = images of the unit vectors)."""
    return cfg.processor(src, dst).apply(np.eye(3, dtype=np.float32)).T.astype(np.float64)


def rel_err(a, b):
    """Largest error relative to each pixel's largest magnitude (floored at 1e-3)."""
    scale = np.maximum(np.abs(b).max(axis=-1, keepdims=True), 1e-3)
    return float((np.abs(a - b) / scale).max())


# --- the config file -----------------------------------------------------------------------

def test_ociocheck_accepts_the_config():
    exe = shutil.which("ociocheck")
    if exe is None:
        pytest.skip("ociocheck not installed (Debian: apt-get install opencolorio-tools)")
    r = subprocess.run([exe, "--iconfig", str(CONFIG_FILE)], capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "ERROR" not in out, out
    assert "WARNING" not in out, out
    assert re.search(r"\*\* Validation \*\*\s*passed", out), out


def test_config_is_what_its_generator_writes():
    spec = importlib.util.spec_from_file_location("generate_vitrail_ocio", ROOT / "ocio_configs" / "generate_vitrail_ocio.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert CONFIG_FILE.read_text(encoding="utf-8") == gen.build(), \
        "vitrail.ocio differs from its generator: run python3 ocio_configs/generate_vitrail_ocio.py -o ocio_configs/vitrail.ocio"


def test_names_roles_displays_views(cfg):
    for name in ["Linear Rec.709", "Linear Rec.2020", "ACEScg", "ACES2065-1", "sRGB", "Non-Color",
                 "Linear CIE-XYZ D65", "Linear Rec.709 (camera raw, D65)", "Display P3", "Adobe RGB (1998)",
                 "ACEScct"]:
        assert name in cfg.color_spaces
        assert name in cfg
        assert cfg.color_space_description(name)
    roles = cfg.roles
    assert roles["scene_linear"] == "Linear Rec.709"
    assert roles["reference"] == roles["cie_xyz_d65_interchange"] == "Linear CIE-XYZ D65"
    assert roles["aces_interchange"] == "ACES2065-1"
    assert roles["data"] == "Non-Color"
    assert roles["default"] == roles["texture_paint"] == "Linear Rec.709"
    assert roles["color_picking"] == "sRGB"
    assert cfg.displays == ["sRGB", "Display P3"] and cfg.default_display == "sRGB"
    assert cfg.views("sRGB") == ["Standard", "ACES 1.0 SDR-video", "Raw"]
    assert cfg.default_view("Display P3") == "Standard"
    assert cfg.is_data("Non-Color") and not cfg.is_data("sRGB")
    assert cfg.canonical_name("Linear") == "Linear Rec.709"  # Blender 3's name
    assert cfg.color_space_from_filepath("capture/frame_0001.exr") == "Linear Rec.709"
    assert cfg.color_space_from_filepath(Path("photo.JPG")) == "sRGB"


# --- conversions ---------------------------------------------------------------------------

def test_rec709_to_xyz_is_the_published_matrix(cfg):
    known = np.array([[0.4123908, 0.3575843, 0.1804808],
                      [0.2126390, 0.7151687, 0.0721923],
                      [0.0193308, 0.1191948, 0.9505322]])
    m = matrix_of(cfg, "Linear Rec.709", "Linear CIE-XYZ D65")
    np.testing.assert_allclose(m, known, atol=1e-6)
    # Luminance of Rec.709 white is 1.
    y = vitrail.convert_color_space([1.0, 1.0, 1.0], "Linear Rec.709", "Linear CIE-XYZ D65", config=cfg)[1]
    assert abs(y - 1.0) <= 1e-6


def test_rec709_to_acescg_is_the_published_bradford_matrix(cfg):
    # The published last entry (0.8698151) is 5e-7 above the exact one; see the derivation test.
    known = np.array([[0.6130974, 0.3395231, 0.0473795],
                      [0.0701937, 0.9163539, 0.0134524],
                      [0.0206156, 0.1095698, 0.8698151]])
    np.testing.assert_allclose(matrix_of(cfg, "Linear Rec.709", "ACEScg"), known, atol=1e-5)


@pytest.mark.parametrize("space", sorted(PRIMARIES))
def test_linear_spaces_match_a_derivation_from_primaries(cfg, space):
    m = to_xyz_d65(space)
    np.testing.assert_allclose(matrix_of(cfg, space, "Linear CIE-XYZ D65"), m, atol=1e-6)
    np.testing.assert_allclose(matrix_of(cfg, "Linear Rec.709", space),
                               np.linalg.inv(m) @ to_xyz_d65("Linear Rec.709"), atol=2e-6)


# A float32 log value holds linear values to about 17.52 ln2 2^-24 = 7e-7 relative per ulp
# (ACEScct), so log spaces get 3e-6 (camera logs, OCIO built-ins, 1e-5); the rest 1e-6.
@pytest.mark.parametrize("space,tol", [
    ("ACEScg", 1e-6), ("Linear Rec.2020", 1e-6), ("Linear CIE-XYZ D65", 1e-6), ("sRGB", 1e-6),
    ("ACES2065-1", 1e-6), ("Display P3", 1e-6), ("Adobe RGB (1998)", 1e-6), ("Linear ProPhoto RGB", 1e-6),
    ("Rec.1886", 1e-6), ("ACEScct", 3e-6), ("S-Log3 S-Gamut3.Cine", 1e-5), ("ARRI LogC3 (EI800)", 1e-5),
    ("Log3G10 REDWideGamutRGB", 1e-5)])
def test_round_trip_through_space_is_exact(cfg, rng, space, tol):
    x = rng.uniform(0.0, 4.0, size=(64, 64, 3)).astype(np.float32)
    there = vitrail.convert_color_space(x, "Linear Rec.709", space, config=cfg)
    back = vitrail.convert_color_space(there, space, "Linear Rec.709", config=cfg)
    assert back.dtype == np.float32 and back.shape == x.shape
    assert rel_err(back, x) <= tol


def test_camera_raw_space_is_linear_rec709(cfg, rng):
    x = rng.uniform(0.0, 4.0, size=(100, 3)).astype(np.float32)
    np.testing.assert_allclose(cfg.convert(x, "Linear Rec.709 (camera raw, D65)", "Linear Rec.709"), x, rtol=1e-6)


def test_srgb_encoding_is_the_piecewise_formula(cfg):
    enc = cfg.processor("Linear Rec.709", "sRGB")
    pts = np.array([0.0031308, 0.18], dtype=np.float32)
    got = enc.apply(np.repeat(pts[:, None], 3, axis=1))[:, 0]
    np.testing.assert_allclose(got, [12.92 * 0.0031308, 1.055 * 0.18 ** (1 / 2.4) - 0.055], rtol=1e-6)
    # Everywhere: exact on the power branch; OCIO's C1 toe is within 1e-5 of the IEC line below.
    x = np.linspace(0, 1, 20001, dtype=np.float32)
    got = enc.apply(np.repeat(x[:, None], 3, axis=1))[:, 0]
    want = srgb_encode_iec(x)
    power = x >= 0.0031308
    np.testing.assert_allclose(got[power], want[power], rtol=1e-6, atol=1e-7)
    assert np.abs(got[~power] - want[~power]).max() <= 1e-5


def test_acescct_is_the_specification(cfg):
    x = np.array([0.0, 0.001, 0.0078125, 0.18, 1.0, 64.0], dtype=np.float32)
    got = cfg.convert(np.repeat(x[:, None], 3, axis=1), "ACEScg", "ACEScct")[:, 0]
    xd = x.astype(np.float64)
    with np.errstate(divide="ignore"):
        want = np.where(xd <= 0.0078125, 10.5402377416545 * xd + 0.0729055341958355, (np.log2(xd) + 9.72) / 17.52)
    np.testing.assert_allclose(got, want, atol=1e-6)


@pytest.mark.parametrize("space", ["Linear Rec.2020", "Linear DCI-P3 D65", "ACEScg", "ACES2065-1",
                                   "Linear ProPhoto RGB", "sRGB", "Display P3", "Adobe RGB (1998)"])
def test_white_stays_white(cfg, space):
    # Bradford adaptation maps white onto white: RGB (1,1,1) stays (1,1,1) in every RGB space,
    # including the ACES ones whose white (x 0.32168, y 0.33767) is not D65.
    np.testing.assert_allclose(vitrail.convert_color_space([1, 1, 1], "Linear Rec.709", space, config=cfg),
                               [1, 1, 1], atol=1e-6)


def test_white_in_xyz_is_d65(cfg):
    got = cfg.convert([1, 1, 1], "Linear Rec.709", "Linear CIE-XYZ D65")
    np.testing.assert_allclose(got, white_xyz(D65), atol=1e-6)


def test_non_color_is_passed_through_untouched(cfg):
    x = np.array([[0.25, -3.0, 1e20], [np.inf, np.nan, 7.0]], dtype=np.float32)
    for other in ["sRGB", "ACEScg", "Linear CIE-XYZ D65"]:
        for src, dst in [("Non-Color", other), (other, "Non-Color")]:
            assert cfg.processor(src, dst).is_noop
            y = cfg.convert(x, src, dst)
            assert y.tobytes() == x.tobytes()


def test_alpha_and_shapes(cfg, rng):
    rgba = rng.uniform(-1, 4, size=(5, 7, 4)).astype(np.float32)
    out = cfg.convert(rgba, "Linear Rec.709", "sRGB")
    assert out.shape == rgba.shape and out.dtype == np.float32
    assert out[..., 3].tobytes() == rgba[..., 3].tobytes()
    np.testing.assert_array_equal(out[..., :3], cfg.convert(rgba[..., :3], "Linear Rec.709", "sRGB"))
    assert cfg.convert(np.ones(3, dtype=np.float64), "Linear Rec.709", "ACEScg").shape == (3,)
    assert cfg.convert(np.ones((2, 3, 4, 3), dtype=np.int32), "Linear Rec.709", "ACEScg").shape == (2, 3, 4, 3)
    src = np.full((4, 4, 3), 0.5, dtype=np.float32)
    cfg.convert(src, "Linear Rec.709", "sRGB")
    assert (src == 0.5).all()  # the input is never modified
    with pytest.raises(ValueError, match=r"C = 3 .* or 4"):
        cfg.convert(np.zeros((4, 4, 2), np.float32), "Linear Rec.709", "sRGB")
    with pytest.raises(TypeError):
        cfg.convert(np.zeros((4, 4, 3), np.complex64), "Linear Rec.709", "sRGB")


def test_processor_is_shared_safely_across_threads(cfg, rng):
    x = rng.uniform(0, 4, size=(128, 96, 3)).astype(np.float32)
    p = cfg.processor("ACES2065-1", "sRGB")
    want = p.apply(x, threads=1)
    results = [None] * 4

    def work(i):
        results[i] = p.apply(x)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        np.testing.assert_array_equal(r, want)


def test_to_display_gives_unit_range_float32(cfg):
    img = np.array([[[0.18, 0.5, 1.0, 0.5], [4.0, -1.0, np.nan, 2.0]]], dtype=np.float32)
    out = vitrail.to_display(img, config=cfg)
    assert out.dtype == np.float32 and out.shape == img.shape
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    np.testing.assert_allclose(out[0, 0, :3], srgb_encode_iec([0.18, 0.5, 1.0]), rtol=1e-6)
    assert out[0, 1, 0] == 1 and out[0, 1, 1] == 0 and out[0, 1, 2] == 0  # clamped, NaN -> 0
    raw = vitrail.to_display(img, view="Raw", config=cfg)
    np.testing.assert_array_equal(raw, np.nan_to_num(np.clip(img, 0, 1), nan=0.0))
    aces = cfg.to_display(np.full((1, 1, 3), 0.18, np.float32), view="ACES 1.0 SDR-video")
    assert 0.34 < aces[0, 0, 0] < 0.37  # ACES 1.0 puts mid grey near 0.356 on sRGB
    p3 = vitrail.to_display(img[..., :3], display="Display P3", config=cfg)
    assert p3.min() >= 0 and p3.max() <= 1


# --- errors --------------------------------------------------------------------------------

def test_unknown_space_lists_the_available_ones(cfg):
    with pytest.raises(ValueError, match=r"unknown colour space 'Linear Rec\.710'.*available:.*'ACEScg'"):
        cfg.processor("Linear Rec.710", "ACEScg")
    with pytest.raises(ValueError, match="'sRGB'"):
        vitrail.convert_color_space(np.zeros((2, 2, 3)), "Linear Rec.709", "srgb-ish", config=cfg)
    with pytest.raises(ValueError, match=r"unknown display 'Cinema'.*'Display P3'"):
        vitrail.to_display(np.zeros((1, 1, 3)), display="Cinema", config=cfg)
    with pytest.raises(ValueError, match=r"unknown view 'AgX'.*'Standard'"):
        vitrail.to_display(np.zeros((1, 1, 3)), view="AgX", config=cfg)
    with pytest.raises(TypeError, match="ColorConfig"):
        vitrail.convert_color_space(np.zeros(3), "sRGB", "ACEScg", config="vitrail.ocio")


def test_unreadable_config_is_oserror_and_invalid_is_format_error(tmp_path):
    missing = tmp_path / "missing.ocio"
    with pytest.raises(OSError, match=re.escape(str(missing))):
        vitrail.ColorConfig(missing)
    with pytest.raises(vitrail.IoError):
        vitrail.ColorConfig(tmp_path)
    garbage = tmp_path / "garbage.ocio"
    garbage.write_text("this: [is not, an OCIO config\n")
    with pytest.raises(vitrail.FormatError, match=re.escape(str(garbage))):
        vitrail.ColorConfig(garbage)
    too_new = tmp_path / "blender5.ocio"
    too_new.write_text("ocio_profile_version: 2.4\nroles: {}\ncolorspaces: []\n")
    with pytest.raises(vitrail.FormatError, match="2.4"):
        vitrail.ColorConfig(str(too_new))


def test_default_config_follows_vitrail_ocio_then_ocio(tmp_path, monkeypatch):
    copy = tmp_path / "copy.ocio"
    shutil.copy(vitrail.ColorConfig.builtin_path(), copy)
    monkeypatch.delenv("VITRAIL_OCIO", raising=False)
    monkeypatch.delenv("OCIO", raising=False)
    assert vitrail.ColorConfig.current_path() == (vitrail.ColorConfig.builtin_path(), "builtin")
    assert vitrail.ColorConfig().path == vitrail.ColorConfig.builtin_path()
    monkeypatch.setenv("OCIO", str(copy))
    assert vitrail.ColorConfig().path == str(copy)
    monkeypatch.setenv("VITRAIL_OCIO", str(tmp_path / "nowhere.ocio"))
    with pytest.raises(OSError, match="VITRAIL_OCIO"):
        vitrail.convert_color_space(np.zeros(3), "sRGB", "ACEScg")


# --- OpenColorIO's own tool as an oracle ---------------------------------------------------

def _write_pfm(path, img):
    """Portable float map (OIIO reads it; rows are stored bottom to top)."""
    h, w, _ = img.shape
    with open(path, "wb") as f:
        f.write(b"PF\n%d %d\n-1.0\n" % (w, h))
        f.write(np.ascontiguousarray(img[::-1], dtype="<f4").tobytes())


def _dump_pixels(path, shape):
    """Pixels of an image as printed by `oiiotool --dumpdata` (x, y from the top-left)."""
    out = subprocess.run(["oiiotool", "--dumpdata", str(path)], capture_output=True, text=True, timeout=60,
                         check=True).stdout
    img = np.full(shape, np.nan, dtype=np.float64)
    for m in re.finditer(r"Pixel \((\d+), (\d+)\):((?:\s+[-+0-9.eE]+|\s+nan|\s+inf)+)", out):
        x, y = int(m.group(1)), int(m.group(2))
        img[y, x] = [float(v) for v in m.group(3).split()]
    return img


# Two calls (each tool starts in about a second): curve + matrices + log; Bradford matrices.
@pytest.mark.parametrize("src,dst", [("sRGB", "ACEScct"), ("ACES2065-1", "Linear Rec.2020")])
def test_matches_ocioconvert(tmp_path, rng, cfg, src, dst):
    if shutil.which("ocioconvert") is None or shutil.which("oiiotool") is None:
        pytest.skip("ocioconvert/oiiotool not installed (Debian: opencolorio-tools, openimageio-tools)")
    img = rng.uniform(0.0, 2.0, size=(6, 5, 3)).astype(np.float32)
    _write_pfm(tmp_path / "in.pfm", img)
    env = dict(os.environ, OCIO=str(cfg.path))
    r = subprocess.run(["ocioconvert", str(tmp_path / "in.pfm"), src, str(tmp_path / "out.exr"), dst],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    theirs = _dump_pixels(tmp_path / "out.exr", img.shape)
    assert np.isfinite(theirs).all(), "could not parse oiiotool --dumpdata"
    ours = cfg.convert(img, src, dst)
    # ocioconvert uses OCIO's default optimisation (fast pow/log approximations); we are lossless.
    assert rel_err(ours, theirs) <= 1e-5


def test_the_old_spellings_still_work_with_a_deprecation_warning(tmp_path):
    """One spelling, color_space; code written against colorspace keeps working, warned."""
    x = np.array([[[0.2, 0.5, 0.8]]], np.float32)
    with pytest.warns(DeprecationWarning, match="convert_color_space"):
        old = vitrail.convert_colorspace(x, "Linear Rec.709", "ACEScg")
    np.testing.assert_array_equal(old, vitrail.convert_color_space(x, "Linear Rec.709", "ACEScg"))
    with pytest.warns(DeprecationWarning, match="color_space"):
        vitrail.write_image(str(tmp_path / "a.exr"), x, colorspace="ACEScg")
    assert vitrail.image_info(str(tmp_path / "a.exr"))["color_space"] == "ACEScg"
    with pytest.raises(TypeError):
        vitrail.write_image(str(tmp_path / "b.exr"), x, colorspace="ACEScg", color_space="ACEScg")
