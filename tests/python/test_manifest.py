"""Capture manifests (vitrail.load_manifest / init_manifest, TOML and JSON) and their file-backed stack
sources. Oracles: OCIO's own processors (vitrail.convert_color_space), the IEC sRGB curve, crops of whole
reads, and the same capture described in TOML and in JSON."""
from __future__ import annotations

import json

import numpy as np
import pytest

import vitrail

P = 4


def _srgb_encode(linear):
    """Linear grey or RGB to sRGB codes through OCIO (grey as R = G = B)."""
    rgb = np.repeat(linear, 3, axis=2) if linear.shape[2] == 1 else linear
    enc = vitrail.convert_color_space(np.ascontiguousarray(rgb, np.float32), "Linear Rec.709", "sRGB")
    return enc[:, :, :1] if linear.shape[2] == 1 else enc


@pytest.fixture()
def capture(tmp_path):
    """P pairs: RGB EXR observations 12x10 (pair 2 a 3-exposure 16-bit sRGB PNG bracket), grey 16-bit sRGB
    PNG illuminations 6x5 (pair 1 taken at exposure 2 s... of 1 s units), and the TOML/JSON manifests."""
    r = np.random.default_rng(1)
    obs = (r.random((P, 10, 12, 3)) * 0.2).astype(np.float32)
    light = r.random((P, 5, 6, 1)).astype(np.float32)
    for p in range(P):
        vitrail.write_image(tmp_path / f"light_{p}.png", _srgb_encode(light[p]), pixel_type="uint16")
        if p != 2:
            vitrail.write_image(tmp_path / f"obs_{p}.exr", obs[p])
    for k, ev in enumerate([0, 2, 4]):
        vitrail.write_image(tmp_path / f"obs_2_{k}.png", _srgb_encode(np.clip(obs[2] * 2.0 ** ev, 0, 1)),
                            pixel_type="uint16")
    toml = """
working_space = "ACEScg"
[geometry]
camera_size = [12, 10]
light_size = [6, 5]
window = 3
[[pairs]]
observation = "obs_0.exr"
illumination = "light_0.png"
[[pairs]]
observation = { file = "obs_1.exr", exposure = 2.0 }
illumination = "light_1.png"
[[pairs]]
observation = { bracket = ["obs_2_0.png", "obs_2_1.png", "obs_2_2.png"], exposures = [1.0, 4.0, 16.0] }
illumination = "light_2.png"
[[pairs]]
observation = "obs_3.exr"
illumination = "light_3.png"
skip = "the sun behind the window"
"""
    (tmp_path / "capture.toml").write_text(toml)
    doc = {"working_space": "ACEScg",
           "geometry": {"camera_size": [12, 10], "light_size": [6, 5], "window": 3},
           "pairs": [{"observation": "obs_0.exr", "illumination": "light_0.png"},
                     {"observation": {"file": "obs_1.exr", "exposure": 2.0}, "illumination": "light_1.png"},
                     {"observation": {"bracket": [{"file": f"obs_2_{k}.png", "exposure": 4.0 ** k} for k in range(3)]},
                      "illumination": "light_2.png"},
                     {"observation": "obs_3.exr", "illumination": "light_3.png",
                      "skip": "the sun behind the window"}]}
    (tmp_path / "capture.json").write_text(json.dumps(doc))
    return tmp_path, obs, light


def test_toml_and_json_describe_the_same_capture(capture):
    d, obs, light = capture
    t, j = vitrail.load_manifest(d / "capture.toml"), vitrail.load_manifest(d / "capture.json")
    assert isinstance(t, vitrail.Manifest)
    assert t.frames == j.frames == 3 and len(t.pairs) == 4
    assert t.skipped == [(3, "the sun behind the window")]
    assert t.geometry.camera_size == (12, 10) and t.geometry.window == 3
    assert t.working_space == "ACEScg"
    Yt, Lt = t.read_stacks()
    Yj, Lj = j.read_stacks()
    np.testing.assert_array_equal(Yt, Yj)
    np.testing.assert_array_equal(Lt, Lj)
    assert Yt.shape == (3, 10, 12, 3) and Lt.shape == (3, 5, 6, 1)
    assert t.observations.shape == (3, 10, 12, 3) and len(t.illuminations) == 3


def test_frames_are_converted_into_the_working_space_by_ocio(capture):
    d, obs, light = capture
    m = vitrail.load_manifest(d / "capture.toml")
    Y, L = m.read_stacks(threads=2)
    # EXR (scene-linear Rec.709 by the file rules) -> ACEScg: OCIO's own processor is the oracle.
    np.testing.assert_allclose(Y[0], vitrail.convert_color_space(obs[0], "Linear Rec.709", "ACEScg"), rtol=1e-6, atol=1e-7)
    # Divided by its exposure (2 s).
    np.testing.assert_allclose(Y[1], vitrail.convert_color_space(obs[1], "Linear Rec.709", "ACEScg") / 2, rtol=1e-6, atol=1e-7)
    # The bracket merged back to the linear values (16-bit codes), in ACEScg.
    np.testing.assert_allclose(Y[2], vitrail.convert_color_space(obs[2], "Linear Rec.709", "ACEScg"), rtol=2e-4, atol=2e-5)
    # Grey sRGB PNG: decoded (IEC curve, to OCIO's toe accuracy of 1e-5 and 16-bit codes) and grey stays grey.
    codes = vitrail.read_image(d / "light_0.png")
    iec = np.where(codes <= 0.04045, codes / 12.92, ((codes + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(L[0], iec, atol=2e-5)
    np.testing.assert_allclose(L[0], light[0], atol=1e-4)


def test_region_reads_equal_crops_of_whole_reads(capture):
    d, _, _ = capture
    m = vitrail.load_manifest(d / "capture.toml")
    src = m.observations
    assert isinstance(src, vitrail.StackSource)
    for frame in range(src.frames):
        whole = src.read(frame)
        np.testing.assert_array_equal(src.read(frame, (3, 2, 7, 6)), whole[2:8, 3:10])
        np.testing.assert_array_equal(src.read(frame, 3, 2, 7, 6), whole[2:8, 3:10])  # StackSource's signature
        edge = src.read(frame, (-2, 8, 5, 4))
        assert np.all(edge[:, :2] == 0) and np.all(edge[2:] == 0)
        np.testing.assert_array_equal(edge[:2, 2:], whole[8:10, 0:3])
    np.testing.assert_array_equal(src.read_all(region=(1, 1, 4, 4)), src.read_all()[:, 1:5, 1:5])
    with pytest.raises(IndexError):
        src.read(3)
    assert "obs_2_2.png" in src.describe(2) and src.pair_index(2) == 2


def test_problems_name_the_entry_and_the_file(capture):
    d, _, _ = capture
    text = (d / "capture.toml").read_text()

    def problems(new_text):
        (d / "bad.toml").write_text(new_text)
        with pytest.raises(vitrail.FormatError) as e:
            vitrail.load_manifest(d / "bad.toml")
        return str(e.value)

    e = problems(text.replace('"obs_0.exr"', '"gone.exr"'))
    assert "pairs[0].observation" in e and "gone.exr" in e and "no such file" in e
    e = problems(text.replace("camera_size = [12, 10]", "camera_size = [12, 11]"))
    assert "is 12x10 (W x H) but the camera (geometry.camera_size) is 12x11" in e
    e = problems(text.replace("exposures = [1.0, 4.0, 16.0]", "exposures = [1.0, 4.0]"))
    assert "the bracket has 3 file(s) but 'exposures' has 2" in e
    e = problems(text.replace(", exposures = [1.0, 4.0, 16.0]", ""))
    assert "missing exposure data" in e and "obs_2_0.png" in e
    e = problems(text.replace('working_space = "ACEScg"', 'working_space = "ACES-cg"'))
    assert "unknown colour space 'ACES-cg'" in e and "'ACEScg'" in e  # lists the known ones
    e = problems(text.replace('illumination = "light_1.png"\n', ""))
    assert "pairs[1]: missing 'illumination'" in e
    with pytest.raises(OSError, match="nowhere.toml"):
        vitrail.load_manifest(d / "nowhere.toml")
    # check=False loads the structure; check() then lists every file problem at once.
    (d / "obs_0.exr").unlink()
    (d / "light_1.png").unlink()
    m = vitrail.load_manifest(d / "capture.toml", check=False)
    found = m.check()
    assert len(found) == 2 and "obs_0.exr" in found[0] and "light_1.png" in found[1]


def test_init_manifest_pairs_a_folder_in_natural_order(tmp_path):
    r = np.random.default_rng(2)
    for p in (1, 2, 10):
        vitrail.write_image(tmp_path / f"obs_{p}.exr", r.random((4, 6, 3), dtype=np.float32))
        vitrail.write_image(tmp_path / f"light_{p}.exr", r.random((2, 3, 1), dtype=np.float32))
    m = vitrail.init_manifest(tmp_path, observations="obs_*.exr", illuminations="light_*.exr", window=3,
                              out=tmp_path / "capture.json")
    assert [p["observation"]["files"][0]["file"].rsplit("/", 1)[1] for p in m.pairs] == \
        ["obs_1.exr", "obs_2.exr", "obs_10.exr"]
    assert json.loads((tmp_path / "capture.json").read_text())["pairs"][2]["observation"] == "obs_10.exr"
    np.testing.assert_array_equal(m.observations.read(2), vitrail.read_image(tmp_path / "obs_10.exr"))
    with pytest.raises(ValueError, match="match the observations pattern 'obs_\\*' but 3"):
        vitrail.write_image(tmp_path / "obs_11.exr", r.random((4, 6, 3), dtype=np.float32))
        vitrail.init_manifest(tmp_path, observations="obs_*", illuminations="light_*.exr")


def test_conversion_matches_ocioconvert(capture, tmp_path):
    """OCIO's own command line tool, on the same config, is the oracle of the working-space conversion."""
    import os
    import shutil
    import subprocess

    if shutil.which("ocioconvert") is None:
        pytest.skip("ocioconvert not installed")
    d, obs, _ = capture
    env = dict(os.environ, OCIO=vitrail.ColorConfig.builtin_path())
    subprocess.run(["ocioconvert", str(d / "obs_0.exr"), "Linear Rec.709", str(tmp_path / "o.exr"), "ACEScg"],
                   check=True, env=env, capture_output=True)
    m = vitrail.load_manifest(d / "capture.toml")
    np.testing.assert_allclose(m.observations.read(0), vitrail.read_image(tmp_path / "o.exr"), rtol=1e-6, atol=1e-7)
    # And the round trip through the working space is exact to float tolerance.
    back = vitrail.convert_color_space(m.observations.read(0), "ACEScg", "Linear Rec.709")
    np.testing.assert_allclose(back, obs[0], rtol=1e-6, atol=1e-7)
