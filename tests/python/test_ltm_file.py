"""LTM files on OpenEXR: round trips, region reads, what EXR tools see, atomic saves, malformed input.

The layout is specified in docs/ltm_file_format.md; the C++ suite (tests/cpp/test_ltm_file.cpp)
covers the same ground with fault injection and random corruption.
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import vitrail

HAVE_EXRHEADER = shutil.which("exrheader") is not None
HAVE_OIIOTOOL = shutil.which("oiiotool") is not None


def random_codes(geometry, channels, rng, *, atoms=7, atom_window=3, max_terms=5, coupled=False):
    """A coded Ltm with random atoms, shifts within the window and non-negative weights."""
    a = rng.random((atoms, atom_window, atom_window)).astype(np.float32)
    a /= a.sum(axis=(1, 2), keepdims=True)
    offset = (geometry.window - atom_window) // 2
    w, h = geometry.camera_size
    rows = w * h * channels * (channels if coupled else 1)
    counts = rng.integers(0, max_terms + 1, rows)
    row_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint64)
    n = int(row_start[-1])
    return vitrail.Ltm.from_codes(a, row_start, rng.integers(0, atoms, n), rng.integers(-offset, offset + 1, n),
                                  rng.integers(-offset, offset + 1, n), rng.random(n).astype(np.float32) * 2,
                                  geometry, channels, coupled)


def assert_same_codes(a, b):
    ca, cb = a.codes(), b.codes()
    assert ca.keys() == cb.keys()
    for k in ca:
        assert ca[k].dtype == cb[k].dtype and np.array_equal(ca[k].view(np.uint8), cb[k].view(np.uint8)), k


@pytest.mark.parametrize("coupled", [False, True], ids=["per-channel", "coupled"])
@pytest.mark.parametrize("channels", [1, 3])
def test_banded_round_trip_is_bit_exact(tmp_path, geometry, make_ltm, rng, channels, coupled):
    ltm, band = make_ltm(geometry, channels, rng, coupled=coupled)
    ltm.set_metadata("method", "eq7")
    path = tmp_path / "band.exr"
    ltm.save(path)
    back = vitrail.load(path)
    assert back.kind == "banded" and back.geometry == geometry and back.channels == channels
    assert back.coupling == ltm.coupling
    assert np.array_equal(back.band().view(np.uint32), band.view(np.uint32))
    assert back.metadata == {"method": "eq7"}
    light = rng.random((*geometry.light_size[::-1], channels), dtype=np.float32)
    assert np.array_equal(back.relight(light), ltm.relight(light))


@pytest.mark.parametrize("coupled", [False, True], ids=["per-channel", "coupled"])
def test_coded_round_trip_is_bit_exact(tmp_path, rng, coupled):
    g = vitrail.BandGeometry(camera_size=(13, 9), light_size=(7, 5), window=5)
    ltm = random_codes(g, 3, rng, coupled=coupled)
    ltm.save(str(tmp_path / "codes.exr"), compression="rle", code_tile=4)
    back = vitrail.load(str(tmp_path / "codes.exr"))
    assert back.kind == "coded" and back.geometry == g and back.coupling == ltm.coupling
    assert_same_codes(ltm, back)
    light = rng.random((5, 7, 3), dtype=np.float32)
    assert np.array_equal(back.relight(light), ltm.relight(light))


def _with_weights(ltm, weight):
    c = ltm.codes()
    return vitrail.Ltm.from_codes(c["atoms"], c["row_start"], c["atom"], c["dx"], c["dy"], weight, ltm.geometry,
                                  ltm.channels, ltm.coupling == "coupled")


def _channel_types(path):
    return dict(ch.split(":") for ch in vitrail.inspect(str(path))["parts"][0]["channels"])


@pytest.mark.parametrize("atoms", [7, 1100], ids=["half-atoms", "uint-atoms"])
def test_half_weights_are_stored_as_half_and_round_trip(tmp_path, rng, atoms):
    """Weights that are all half floats (as compact codes' rounded weights are) go to a HALF
    channel, losslessly; one weight off the half grid keeps the whole part FLOAT."""
    g = vitrail.BandGeometry(camera_size=(13, 9), light_size=(7, 5), window=5)
    ltm = random_codes(g, 3, rng, atoms=atoms)
    w16 = ltm.codes()["weight"].astype(np.float16).astype(np.float32)
    assert not np.array_equal(w16, ltm.codes()["weight"])  # the random weights were not half floats
    half = _with_weights(ltm, w16)
    half.save(str(tmp_path / "half.exr"))
    assert vitrail.inspect(str(tmp_path / "half.exr"))["format_version"] == 2
    types = _channel_types(tmp_path / "half.exr")
    assert types["weight"] == "half" and types["atom"] == ("half" if atoms <= 1024 else "uint")
    back = vitrail.load(str(tmp_path / "half.exr"))
    assert_same_codes(half, back)
    light = rng.random((5, 7, 3), dtype=np.float32)
    assert np.array_equal(back.relight(light), half.relight(light))
    region = vitrail.load_region(str(tmp_path / "half.exr"), 3, 2, 6, 5)
    assert np.array_equal(region.decode().band(), back.decode().band()[2:7, 3:9])

    off = w16.copy()
    off[len(off) // 2] = np.nextafter(off[len(off) // 2], np.float32(1))
    mixed = _with_weights(ltm, off)
    mixed.save(str(tmp_path / "mixed.exr"))
    assert _channel_types(tmp_path / "mixed.exr")["weight"] == "float"
    assert_same_codes(mixed, vitrail.load(str(tmp_path / "mixed.exr")))
    assert os.path.getsize(tmp_path / "half.exr") < os.path.getsize(tmp_path / "mixed.exr")


def test_metadata_round_trip_keeps_types(tmp_path, rng):
    g = vitrail.BandGeometry(camera_size=(4, 3), light_size=(4, 3), window=3)
    ltm = random_codes(g, 1, rng)
    md = {"P": 180, "big": 2**40, "neg": -(2**62), "snr": 31.25, "whole": 2.0, "inf": float("inf"),
          "method": "eq10", "empty": "", "accents": "Rosace — Lausanne ✓"}
    for k, v in md.items():
        ltm.set_metadata(k, v)
    ltm.save(tmp_path / "m.exr")
    back = vitrail.load(tmp_path / "m.exr").metadata
    assert back == md
    assert {k: type(v) for k, v in back.items()} == {k: type(v) for k, v in md.items()}


REGIONS = [(0, 0, 1, 1), (22, 16, 1, 1), (0, 0, 23, 17), (0, 14, 23, 3), (18, 0, 5, 17), (5, 6, 7, 4), (11, 8, 12, 9)]


@pytest.mark.parametrize("kind", ["banded", "coded"])
def test_region_reads_equal_the_same_region_of_a_whole_read(tmp_path, rng, make_ltm, kind):
    g = vitrail.BandGeometry(camera_size=(23, 17), light_size=(11, 9), window=5)
    ltm = make_ltm(g, 3, rng)[0] if kind == "banded" else random_codes(g, 3, rng)
    path = tmp_path / "r.exr"
    ltm.save(path, mosaic_tile=10, code_tile=4)  # many tiles even at this size
    whole = vitrail.load(path)
    band = whole.band()
    light = rng.random((9, 11, 3), dtype=np.float32)
    lit = whole.relight(light)
    for x0, y0, w, h in REGIONS:
        crop = vitrail.load_region(path, x0, y0, w, h)
        assert crop.kind == kind
        assert crop.geometry.camera_size == (w, h) and crop.geometry.light_size == g.light_size
        assert np.array_equal(crop.band(), band[y0:y0 + h, x0:x0 + w])
        assert np.array_equal(crop.relight(light), lit[y0:y0 + h, x0:x0 + w])
        assert crop.metadata["region_x0"] == x0 and crop.metadata["region_y0"] == y0
    with pytest.raises(IndexError):
        vitrail.load_region(path, 20, 0, 4, 1)
    with pytest.raises(IndexError):
        vitrail.load_region(path, 0, 0, 0, 1)


def test_inspect_reads_the_headers(tmp_path, rng):
    g = vitrail.BandGeometry(camera_size=(16, 12), light_size=(8, 6), window=5, affine=(0.5, 0, 0.25, 0, 0.5, 0))
    ltm = random_codes(g, 3, rng, coupled=True)
    ltm.set_metadata("color_space", "ACEScg")
    ltm.save(tmp_path / "c.exr")
    info = vitrail.inspect(tmp_path / "c.exr")
    assert info["kind"] == "coded" and info["format_version"] == vitrail.FORMAT_VERSION == 2
    assert info["geometry"] == g and tuple(info["affine"]) == (0.5, 0, 0.25, 0, 0.5, 0)
    assert info["camera_size"] == (16, 12) and info["light_size"] == (8, 6) and info["window"] == 5
    assert info["channels"] == 3 and info["coupling"] == "coupled"
    assert info["atom_count"] == 7 and info["atom_window"] == 3 and info["shift"] == 1
    assert info["terms"] == len(ltm.codes()["weight"])
    assert info["color_space"] == "ACEScg" and info["units"] == "relative transmittance"
    assert [p["name"] for p in info["parts"]] == ["codes", "dictionary"]
    assert info["parts"][0]["type"] == "deeptile"
    assert info["parts"][0]["channels"] == ["atom:half", "dx:half", "dy:half", "row:uint", "weight:float"]
    assert info["header_bytes"] + sum(p["bytes"] for p in info["parts"]) == info["file_bytes"]
    assert info["attributes"]["vitrail:kind"] == "coded"


def _saved_pair(tmp_path, rng, make_ltm):
    g = vitrail.BandGeometry(camera_size=(12, 10), light_size=(6, 5), window=3)
    banded, _ = make_ltm(g, 3, rng)
    banded.set_metadata("method", "eq7")
    banded.save(tmp_path / "banded.exr")
    coded = random_codes(g.with_window(5), 3, rng)
    coded.save(tmp_path / "coded.exr")
    return tmp_path / "banded.exr", tmp_path / "coded.exr"


@pytest.mark.skipif(not HAVE_EXRHEADER, reason="exrheader (Debian package openexr) not installed")
def test_exrheader_lists_parts_and_attributes(tmp_path, rng, make_ltm):
    banded, coded = _saved_pair(tmp_path, rng, make_ltm)
    out = subprocess.run(["exrheader", str(banded)], capture_output=True, text=True, check=True).stdout
    assert 'name (type string): "band"' in out
    assert "vitrail:formatVersion (type int): 1" in out
    assert 'vitrail:kind (type string): "banded"' in out
    assert "vitrail:window (type int): 3" in out
    assert 'vitrail:meta:method (type string): "eq7"' in out
    assert "tiledimage" in out and "R, 32-bit floating-point" in out
    out = subprocess.run(["exrheader", str(coded)], capture_output=True, text=True, check=True).stdout
    assert "part 0" in out and "part 1" in out
    assert 'name (type string): "codes"' in out and 'type (type string): "deeptile"' in out
    assert 'name (type string): "dictionary"' in out
    assert "weight, 32-bit floating-point" in out and "row, 32-bit unsigned integer" in out
    assert "vitrail:atomCount (type int): 7" in out


@pytest.mark.skipif(not HAVE_OIIOTOOL, reason="oiiotool (openimageio-tools) not installed")
def test_oiiotool_lists_parts_and_attributes(tmp_path, rng, make_ltm):
    banded, coded = _saved_pair(tmp_path, rng, make_ltm)
    out = subprocess.run(["oiiotool", "--info", "-v", str(banded)], capture_output=True, text=True, check=True).stdout
    assert "36 x   30, 3 channel, float openexr" in out  # the 12x10 camera, 3x3 windows
    assert 'vitrail:kind: "banded"' in out and "vitrail:formatVersion: 1" in out
    assert "vitrail:cameraWidth: 12" in out and 'vitrail:meta:method: "eq7"' in out
    out = subprocess.run(["oiiotool", "--info", "-v", "-a", str(coded)], capture_output=True, text=True).stdout
    assert "subimages: 2" in out or "2 subimages" in out
    assert '"codes"' in out and '"dictionary"' in out
    assert 'vitrail:kind: "coded"' in out


def test_failed_saves_leave_no_file_and_keep_the_old_one(tmp_path, rng, make_ltm):
    g = vitrail.BandGeometry(camera_size=(6, 4), light_size=(6, 4), window=3)
    ltm, _ = make_ltm(g, 1, rng)
    path = tmp_path / "ltm.exr"
    ltm.save(path)
    before = path.read_bytes()
    bad, _ = make_ltm(g, 1, rng)
    bad.set_metadata("k" * 300, 1)  # not a valid attribute name: refused before writing
    with pytest.raises(ValueError):
        bad.save(path)
    with pytest.raises(OSError):
        ltm.save(tmp_path / "missing" / "ltm.exr")
    with pytest.raises(OSError):
        ltm.save(tmp_path)  # a directory
    with pytest.raises(ValueError):
        ltm.save(path, compression="dwaa")  # lossy codecs are refused
    assert sorted(os.listdir(tmp_path)) == ["ltm.exr"]
    assert path.read_bytes() == before
    if os.geteuid() != 0:  # root ignores permissions
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(OSError):
                ltm.save(ro / "ltm.exr")
            assert os.listdir(ro) == []
        finally:
            ro.chmod(0o700)


def test_unreadable_files_raise_oserror(tmp_path):
    with pytest.raises(OSError, match="nope.exr"):
        vitrail.load(tmp_path / "nope.exr")
    with pytest.raises(OSError):
        vitrail.inspect(tmp_path)


def _int_attr(data: bytes, name: str, value: int) -> bytes:
    key = name.encode() + b"\0int\0"
    at = data.index(key) + len(key) + 4
    return data[:at] + struct.pack("<i", value) + data[at + 4:]


def _corpus(tmp_path, rng, make_ltm):
    """(name, bytes) of malformed files: each must give vitrail.FormatError."""
    banded, coded = _saved_pair(tmp_path, rng, make_ltm)
    out = []
    for label, data in (("banded", banded.read_bytes()), ("coded", coded.read_bytes())):
        for cut in (0, 3, 4, 7, 8, 60, 300, len(data) // 4, len(data) // 2, len(data) - 64, len(data) - 1):
            out.append((f"{label}-truncated-{cut}", data[:cut]))
        out.append((f"{label}-wrong-magic", b"\x76\x2f\x31\x00" + data[4:]))
        out.append((f"{label}-version-1", data[:4] + b"\x01" + data[5:]))
        out.append((f"{label}-format-version-3", _int_attr(data, "vitrail:formatVersion", 3)))
        out.append((f"{label}-format-version-0", _int_attr(data, "vitrail:formatVersion", 0)))
        out.append((f"{label}-no-format-version", data.replace(b"vitrail:formatVersion", b"vitrail:formatVersioN", 1)))
        out.append((f"{label}-no-window", data.replace(b"vitrail:window\0", b"vitrail:wiNdow\0", 1)))
        out.append((f"{label}-no-kind", data.replace(b"vitrail:kind\0", b"vitrail:kiNd\0", 1)))
        out.append((f"{label}-no-coupling", data.replace(b"vitrail:coupling\0", b"vitrail:couplinG\0", 1)))
        out.append((f"{label}-camera-width", _int_attr(data, "vitrail:cameraWidth", 11)))
        out.append((f"{label}-camera-height-0", _int_attr(data, "vitrail:cameraHeight", 0)))
        out.append((f"{label}-light-width-negative", _int_attr(data, "vitrail:lightWidth", -6)))
        out.append((f"{label}-window-even", _int_attr(data, "vitrail:window", 4)))
        out.append((f"{label}-channels-64", _int_attr(data, "vitrail:channels", 64)))
        out.append((f"{label}-trailing-bytes", data + b"\0" * 16))
        flipped = bytearray(data)
        for k in range(0, min(len(flipped), 2000), 97):  # through the headers
            flipped[k] ^= 0x5A
        out.append((f"{label}-header-bytes-flipped", bytes(flipped)))
        flipped = bytearray(data)
        for k in range(len(flipped) // 2, len(flipped), 131):  # through the tiles
            flipped[k] ^= 0xFF
        out.append((f"{label}-tile-bytes-flipped", bytes(flipped)))
    coded_bytes = coded.read_bytes()
    out.append(("coded-atom-count", _int_attr(coded_bytes, "vitrail:atomCount", 6)))
    out.append(("coded-max-shift", _int_attr(coded_bytes, "vitrail:maxShift", 0)))
    out.append(("coded-term-count", _int_attr(coded_bytes, "vitrail:termCount", 5)))
    out.append(("coded-chunk-count", _int_attr(coded_bytes, "chunkCount", 1 << 28)))  # multi-part files only
    out.append(("empty", b""))
    out.append(("text", b"this is not an EXR file\n" * 10))
    out.append(("png-magic", b"\x89PNG\r\n\x1a\n" + bytes(100)))
    return out


def _plain_exrs(tmp_path):
    """EXR files written by oiiotool: valid OpenEXR, not VITRAIL."""
    if not HAVE_OIIOTOOL:
        return []
    made = []
    for name, extra in (("plain-rgb.exr", []), ("plain-tiled.exr", ["--tile", "16", "16"]),
                        ("plain-half.exr", ["-d", "half"])):
        path = tmp_path / name
        subprocess.run(["oiiotool", "--pattern", "constant:color=0.25,0.5,0.75", "32x24", "3", *extra,
                        "-o", str(path)], check=True, capture_output=True)
        made.append(path)
    return made


# Runs in a child process, so that a crash or a hang fails the test instead of killing pytest.
CHECKER = textwrap.dedent("""
    import sys, vitrail
    for path in sys.argv[1:]:
        for reader in ("load", "load_region", "inspect", "load_dictionary_exr"):
            try:
                if reader == "load_region":
                    vitrail.load_region(path, 0, 0, 1, 1)
                else:
                    getattr(vitrail, reader)(path)
                print(path, reader, "LOADED")
            except vitrail.FormatError as e:
                assert path in str(e), (path, str(e))
                print(path, reader, "FormatError")
            except BaseException as e:
                print(path, reader, "OTHER", type(e).__name__, e)
""")


def test_malformed_files_give_format_error(tmp_path, rng, make_ltm):
    files = []
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for name, data in _corpus(tmp_path, rng, make_ltm):
        path = corpus / (name + ".exr")
        path.write_bytes(data)
        files.append(path)
    files += _plain_exrs(corpus)
    run = subprocess.run([sys.executable, "-c", CHECKER, *map(str, files)], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert run.returncode == 0, run.stderr[-3000:]
    results = [line.rsplit(" ", 2) if "OTHER" not in line else line.split(" ", 2) for line in run.stdout.splitlines()]
    assert len(results) == 4 * len(files)
    # inspect reads headers only: it cannot see corrupted tiles.
    bad = [line for line in run.stdout.splitlines()
           if not line.endswith("FormatError") and not ("tile-bytes-flipped" in line and " inspect " in line)]
    assert not bad, "\n".join(bad)


def test_load_dispatches_on_kind(tmp_path, rng):
    atoms = rng.random((5, 3, 3)).astype(np.float32)
    d = vitrail.Dictionary.from_atoms(atoms, "test glass")
    vitrail.save_dictionary_exr(d, tmp_path / "d.exr")
    back = vitrail.load(tmp_path / "d.exr")
    assert isinstance(back, vitrail.Dictionary)
    assert np.allclose(back.atoms, d.atoms, rtol=0, atol=1e-7) and back.metadata == d.metadata
    assert vitrail.inspect(tmp_path / "d.exr")["kind"] == "dictionary"
    with pytest.raises(vitrail.FormatError, match="dictionary"):
        vitrail.load_ltm(tmp_path / "d.exr")


def test_coded_files_are_small(tmp_path, rng):
    """Bytes per camera pixel of a coded file against the float32 band (<= 8 terms a row)."""
    g = vitrail.BandGeometry(camera_size=(64, 64), light_size=(32, 32), window=11)
    ltm = random_codes(g, 3, rng, atoms=256, atom_window=9, max_terms=8)
    ltm.save(tmp_path / "c.exr")
    info = vitrail.inspect(tmp_path / "c.exr")
    per_pixel = info["file_bytes"] / (64 * 64)
    band9 = 3 * 81 * 4
    print(f"coded: {per_pixel:.1f} bytes/pixel, float32 9x9 band {band9} bytes/pixel ({per_pixel / band9:.3f})")
    assert per_pixel <= band9 / 8
