"""Image files through OpenImageIO (vitrail.read_image / write_image / image_info / write_preview) and
HDR bracket merging (vitrail.merge_brackets). Oracles: OIIO's own iinfo/oiiotool, exact round trips,
crops of whole reads, OCIO's processors (vitrail.to_display / convert_colorspace) and a known HDR truth."""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

import vitrail

rng = np.random.default_rng(0)


def _codes(image):
    """8-bit codes of an image read back as [0, 1] floats."""
    return np.round(image * 255)


@pytest.mark.parametrize("name", ["a.exr", "a.tif", "a.hdr"])
def test_float_formats_round_trip(tmp_path, name):
    img = (rng.random((11, 13, 3), dtype=np.float32) * 20).astype(np.float32)
    path = tmp_path / name
    vitrail.write_image(path, img)
    back = vitrail.read_image(path)
    assert back.dtype == np.float32 and back.shape == (11, 13, 3)
    if name == "a.hdr":  # RGBE: 8-bit mantissas under the pixel's largest channel's exponent
        assert np.all(np.abs(back - img) <= img.max(axis=2, keepdims=True) / 128)
    else:
        np.testing.assert_array_equal(back, img)
    info = vitrail.image_info(path)
    assert info["size"] == (13, 11) and info["channels"] == 3


def test_iinfo_agrees_with_image_info(tmp_path):
    if shutil.which("iinfo") is None:
        pytest.skip("iinfo not installed")
    img = rng.random((7, 9, 4), dtype=np.float32)
    path = tmp_path / "t.exr"
    vitrail.write_image(path, img, pixel_type="half", tile=4, color_space="ACEScg")
    text = subprocess.run(["iinfo", "-v", str(path)], capture_output=True, text=True, check=True).stdout
    assert "9 x    7, 4 channel, half openexr" in text and "tile size: 4 x 4" in text
    info = vitrail.image_info(path)
    assert info["pixel_type"] == "half" and info["tiled"] and info["tile"] == (4, 4)
    assert info["channel_names"] == ["R", "G", "B", "A"] and info["alpha_channel"] == 3
    assert info["color_space"] == "ACEScg"
    np.testing.assert_array_equal(vitrail.read_image(path), img.astype(np.float16).astype(np.float32))


def test_eight_bit_codes_match_oiiotool(tmp_path):
    if shutil.which("oiiotool") is None:
        pytest.skip("oiiotool not installed")
    img = rng.random((5, 6, 3), dtype=np.float32)
    vitrail.write_image(tmp_path / "f.exr", img)
    subprocess.run(["oiiotool", str(tmp_path / "f.exr"), "-d", "uint8", "-o", str(tmp_path / "o.png")], check=True)
    vitrail.write_image(tmp_path / "v.png", img)
    np.testing.assert_array_equal(vitrail.read_image(tmp_path / "v.png"), vitrail.read_image(tmp_path / "o.png"))
    np.testing.assert_array_equal(_codes(vitrail.read_image(tmp_path / "v.png")), np.round(img * 255))


@pytest.mark.parametrize("tile", [0, 8])
def test_region_reads_equal_crops(tmp_path, tile):
    img = rng.random((21, 19, 3), dtype=np.float32)
    path = tmp_path / "r.exr"
    vitrail.write_image(path, img, tile=tile)
    whole = vitrail.read_image(path)
    for x, y, w, h in [(0, 0, 19, 21), (3, 4, 9, 8), (15, 17, 10, 10), (-2, -3, 5, 6)]:
        part = vitrail.read_image(path, region=(x, y, w, h))
        padded = np.zeros((21 + 40, 19 + 40, 3), np.float32)
        padded[20:41, 20:39] = whole
        np.testing.assert_array_equal(part, padded[20 + y:20 + y + h, 20 + x:20 + x + w])
    assert vitrail.read_image(path, channels=1, region=(1, 1, 2, 2)).shape == (2, 2, 1)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(OSError, match="missing.png.*no such file"):
        vitrail.read_image(tmp_path / "missing.png")
    (tmp_path / "junk.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(OSError, match="junk.jpg"):
        vitrail.image_info(tmp_path / "junk.jpg")
    with pytest.raises(OSError, match="does not exist"):
        vitrail.write_image(tmp_path / "no" / "x.exr", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="expected shape"):
        vitrail.write_image(tmp_path / "x.exr", np.zeros((2, 2, 2, 3), np.float32))
    vitrail.write_image(tmp_path / "x.exr", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="4 channel"):
        vitrail.read_image(tmp_path / "x.exr", channels=4)


def test_preview_is_ocio_display_view_quantised(tmp_path):
    img = (rng.random((8, 10, 3), dtype=np.float32) * 3).astype(np.float32)
    for view in ["Standard", "ACES 1.0 SDR-video"]:
        vitrail.write_preview(img, tmp_path / "p.png", color_space="ACEScg", display="sRGB", view=view)
        expect = vitrail.to_display(img, src="ACEScg", display="sRGB", view=view)
        got = vitrail.read_image(tmp_path / "p.png")
        np.testing.assert_array_equal(_codes(got), np.round(expect * 255))
    grey = img[:, :, :1]
    vitrail.write_preview(grey, tmp_path / "g.png")
    got = vitrail.read_image(tmp_path / "g.png")
    expect = vitrail.to_display(np.repeat(grey, 3, axis=2), src="Linear Rec.709", display="sRGB", view="Standard")
    np.testing.assert_array_equal(_codes(got), np.round(expect * 255))
    with pytest.raises(ValueError, match="Standard"):
        vitrail.write_preview(img, tmp_path / "q.png", view="Filmic")


def _bracket(truth, stops, shot=0.0, read=0.0, seed=1):
    """Exposures 2**stop of a linear truth, Poisson-Gaussian noise (variance shot * v + read**2), clipped at 1."""
    r = np.random.default_rng(seed)
    shots = []
    for ev in stops:
        v = truth * np.float32(2.0 ** ev)
        v = v + np.sqrt(shot * np.maximum(v, 0) + read ** 2) * r.standard_normal(v.shape)
        shots.append(np.clip(v, 0, 1).astype(np.float32))
    return shots


def test_merge_brackets_recovers_a_known_hdr_image():
    truth = (2.0 ** rng.uniform(-6, 8, (20, 24, 1)) * np.array([0.7, 1.0, 0.5])).astype(np.float32)
    stops = [-4, -2, 0, 2, 4]
    shots = _bracket(truth, stops)
    merged, report = vitrail.merge_brackets(shots, [2.0 ** s for s in stops])
    saturated = truth.max(axis=2) * 2.0 ** -4 >= 0.98
    assert report["saturated_pixels"] == int(saturated.sum()) > 0
    np.testing.assert_allclose(merged[~saturated], truth[~saturated], rtol=1e-5)
    assert np.all(merged[saturated] <= truth[saturated] * (1 + 1e-6))  # clipped: a lower bound

    noisy = _bracket(truth, stops, shot=2e-4, read=2e-3, seed=2)
    merged, _ = vitrail.merge_brackets(noisy, [2.0 ** s for s in stops], shot_noise=2e-4, read_noise=2e-3)
    ok = truth.max(axis=2) * 2.0 ** -4 < 0.8
    rel = np.abs(merged[ok] - truth[ok]) / truth[ok]
    assert np.sqrt(np.mean(rel ** 2)) < 0.03  # stated tolerance at this noise: 3 % RMS
    # Better than the best single exposure (the longest one below 0.8) alone.
    best = np.zeros_like(truth)
    for shot, ev in zip(noisy, stops):
        use = (truth.max(axis=2) * 2.0 ** ev < 0.8)[..., None]
        best = np.where(use, shot / np.float32(2.0 ** ev), best)
    single = np.abs(best[ok] - truth[ok]) / truth[ok]
    assert np.sqrt(np.mean(rel ** 2)) < np.sqrt(np.mean(single ** 2))


def test_merge_brackets_linearises_srgb_through_ocio():
    truth = (rng.random((6, 7, 3)) * 1.5).astype(np.float32)
    stops = [-1, 0, 1]
    shots = _bracket(truth, stops)
    encoded = [vitrail.convert_color_space(s, "Linear Rec.709", "sRGB") for s in shots]
    merged, _ = vitrail.merge_brackets(encoded, [2.0 ** s for s in stops], color_space="sRGB")
    unsat = truth.max(axis=2) * 0.5 < 0.98 ** 2.2  # the shortest exposure is below the threshold in codes
    np.testing.assert_allclose(merged[unsat], truth[unsat], rtol=2e-4, atol=1e-6)
    with pytest.raises(ValueError, match="exposure"):
        vitrail.merge_brackets(shots, [1.0, 2.0])
    with pytest.raises(ValueError, match="image 1"):
        vitrail.merge_brackets([shots[0], shots[1][:3]], [1.0, 2.0])
