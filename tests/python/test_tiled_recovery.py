"""Tiled, out-of-core recovery (vitrail.recover_tiled): equal to a whole-image run, files read like
saved ones, and resumable after a real SIGKILL without redoing or losing tiles."""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def banded_problem(seed=1, camera=(40, 30), light=(20, 15), window=5, P=40, channels=3):
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window)
    truth = sim.glass(g, channels=channels, material="heterogeneous", seed=seed).ltm
    L = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=seed + 1)
    Y = sim.observe(truth, L, noise=0.01, seed=seed + 2)
    return g, Y, L


def sparse_problem(seed=4, camera=(24, 20), light=(12, 10), P=30, K=5):
    """A slab coded in a small dictionary of 3x3 atoms: K < P, so eq. (10)'s codes are unique."""
    rng = np.random.default_rng(seed)
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=3)
    atoms = rng.random((K, 3, 3)).astype(np.float32) ** 2 + 0.01
    atoms /= atoms.sum(axis=(1, 2), keepdims=True)
    D = vitrail.Dictionary.from_atoms(atoms, "test material")
    W, H = camera
    band = np.zeros((H, W, 3, 3, 3), np.float32)
    for y in range(H):
        for x in range(W):
            for c in range(3):
                for k in rng.choice(K, size=2, replace=False):
                    band[y, x, c] += rng.uniform(0.1, 0.5) * atoms[k]
    # Structural zeros: windows hanging off the light plane must be 0 there.
    truth = vitrail.Ltm.from_band(_clear_off_plane(band, g), g)
    L = sim.patterns("uniform", P, light_size=g.light_size, channels=1, seed=seed + 1)
    Y = sim.observe(truth, L, noise=0.01, seed=seed + 2)
    return g, Y, L, D


def _clear_off_plane(band, g):
    out = band.copy()
    H, W = band.shape[:2]
    w = g.window
    for y in range(H):
        for x in range(W):
            for i in range(w):
                for j in range(w):
                    if not g.cell_inside(x, y, i, j):
                        out[y, x, :, i, j] = 0
    return out


def test_banded_tiled_equals_whole_image_and_reads_like_a_saved_file(tmp_path):
    g, Y, L = banded_problem()
    whole = vitrail.recover_banded(Y, L, g)
    out = tmp_path / "tiled.exr"
    report = vitrail.recover_tiled(Y, L, g, out, tile=16)
    assert report["tiles"] == 3 * 2 and report["tiles_computed"] == 6 and report["tiles_reused"] == 0
    assert report["metadata"]["tiles_computed"] == 6
    assert not (tmp_path / "tiled.exr.partial").exists()
    tiled = vitrail.load(str(out))
    np.testing.assert_allclose(tiled.band(), whole.band(), rtol=0, atol=1e-5 * np.abs(whole.band()).max())
    assert tiled.metadata["solves"] == whole.metadata["solves"]
    assert tiled.metadata["method"] == "eq7-nnls" and tiled.metadata["tiles"] == 6
    # A tile read alone equals the same region of a whole read, bit for bit.
    part = vitrail.load_region(str(out), 16, 16, 16, 14)
    np.testing.assert_array_equal(part.band(), tiled.band()[16:30, 16:32])
    # The file is what saving the loaded LTM writes: same bytes, so every reader sees a saved file.
    again = tmp_path / "again.exr"
    tiled.save(str(again))
    assert again.read_bytes() == out.read_bytes()
    info = vitrail.inspect(str(out))
    assert info["kind"] == "banded" and info["metadata"]["recovery"] == "tiled"
    if shutil.which("iinfo"):
        text = subprocess.run(["iinfo", "-v", str(out)], capture_output=True, text=True, check=True).stdout
        assert "200 x 150" in text.replace("x  ", "x ")  # 40 x 30 camera pixels, 5 x 5 windows


@pytest.mark.filterwarnings("ignore::UserWarning")  # ill-conditioned windows: the dark cells, on purpose
def test_tiles_whose_light_is_dark_everywhere_are_zero_like_a_whole_image_run(tmp_path):
    g = vitrail.BandGeometry(camera_size=(40, 30), light_size=(20, 15), window=5)
    truth = sim.glass(g, channels=1, material="heterogeneous", seed=3).ltm
    L = sim.patterns("uniform", 30, light_size=g.light_size, channels=1, seed=4)
    L[:, :, :8] = 0  # the left of the light plane never lit: tiles there see no light at all
    Y = sim.observe(truth, L, noise=0.01, seed=5)
    whole = vitrail.recover_banded(Y, L, g)
    vitrail.recover_tiled(Y, L, g, tmp_path / "t.exr", tile=8)
    tiled = vitrail.load(str(tmp_path / "t.exr"))
    np.testing.assert_allclose(tiled.band(), whole.band(), rtol=0, atol=1e-5 * np.abs(whole.band()).max())
    assert not tiled.band()[:, :8].any()
    with pytest.raises(ValueError, match="zero"):
        vitrail.recover_tiled(Y, np.zeros_like(L), g, tmp_path / "z.exr", tile=8)


@pytest.mark.parametrize("mu,prune,shift", [("auto", False, 1), (0.7, False, 1), ("auto", True, 1), ("unbounded", True, 1),
                                            ("auto", True, 0), ("auto", False, 0)])
def test_sparse_tiled_equals_whole_image(tmp_path, mu, prune, shift):
    """shift 1 (eq. 11's average of translated windows) prunes in a pass over the data; shift 0
    prunes in the solves' loop, auto's first pass and its capped re-solves alike."""
    g, Y, L, D = sparse_problem()
    opts = dict(mu=mu, shift=shift, shift_mode="average", prune=prune)
    whole = vitrail._vitrail.recover_sparse(Y, L, g, D, **opts)  # the native call takes every option
    report = vitrail.recover_tiled(Y, L, g, tmp_path / "t.exr", method="sparse", dictionary=D, tile=8, **opts)
    tiled = vitrail.load(str(tmp_path / "t.exr"))
    assert tiled.kind == "coded" and tiled.geometry.window == 3 + 2 * shift
    a, b = tiled.decode().band(), whole.decode().band()
    row_gap = np.abs(a - b).reshape(*a.shape[:3], -1).max(axis=3) / np.abs(b).max()
    if not prune:
        # Unique minimisers (K < P): the codes agree to the solvers' KKT tolerance.
        assert row_gap.max() < 1e-5
    else:
        # Pruning is a per-row threshold test: a solve differing at the KKT tolerance (warm
        # starts restart at tile edges) can flip a term's removal in a rare row. The rest agree,
        # and so does the data fit.
        assert (row_gap > 1e-5).mean() <= 0.005
        fit = [np.sum((np.stack([t.relight(l) for l in L]) - Y) ** 2) for t in (tiled, whole)]
        assert abs(fit[0] - fit[1]) <= 1e-3 * fit[1]
        assert tiled.metadata["pruned_terms_before"] > len(tiled.codes()["weight"])
    # Compact codes' rounded weights are half floats: the streamed file stores them as HALF.
    channels = dict(ch.split(":") for ch in vitrail.inspect(str(tmp_path / "t.exr"))["parts"][0]["channels"])
    assert channels["weight"] == ("half" if prune else "float")
    assert tiled.metadata["mu_rule"] == whole.metadata["mu_rule"]
    assert tiled.metadata["prune"] == whole.metadata["prune"]
    if mu == "auto":
        # The global 99th percentile capped some rows, exactly those a whole-image run caps.
        assert report["rows_capped"] > 0 and report["first_pass_tiles_computed"] == report["tiles"]
        unbounded = vitrail._vitrail.recover_sparse(Y, L, g, D, **dict(opts, mu="unbounded"))
        gap = np.abs(unbounded.decode().band() - b).max()
        assert gap > 10 * (np.abs(a - b).max() if not prune else 1e-5 * np.abs(b).max()), \
            "capping must matter on this problem"


def test_stack_sources_python_objects_and_bound_sources(tmp_path):
    g, Y, L = banded_problem(camera=(20, 16), light=(10, 8), window=3, P=15, channels=1)

    class Frames:  # duck-typed source, counts what it is asked for
        def __init__(self, stack):
            self.stack, self.frames, self.channels = stack, stack.shape[0], stack.shape[3]
            self.size = (stack.shape[2], stack.shape[1])
            self.pixels_read = 0

        def read(self, frame, x, y, width, height):
            out = np.zeros((height, width, self.channels), np.float32)
            H, W = self.stack.shape[1:3]
            x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + width, W), min(y + height, H)
            out[y0 - y:y1 - y, x0 - x:x1 - x] = self.stack[frame, y0:y1, x0:x1]
            self.pixels_read += width * height
            return out

    src = Frames(Y)
    vitrail.recover_tiled(src, L, g, tmp_path / "a.exr", tile=8)
    vitrail.recover_tiled(Y, L, g, tmp_path / "b.exr", tile=8)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
    # Each observation pixel is read once per frame for the tiles, plus the small job fingerprint.
    assert src.pixels_read <= Y.shape[0] * (20 * 16 + 64)

    class Bad(Frames):
        def read(self, frame, x, y, width, height):
            return np.zeros((height, width + 1, 1), np.float32)

    with pytest.raises(ValueError, match=r"returned shape"):
        vitrail.recover_tiled(Bad(Y), L, g, tmp_path / "c.exr", tile=8)
    assert not (tmp_path / "c.exr").exists() and not (tmp_path / "c.exr.partial").exists()
    with pytest.raises(ValueError, match="illumination"):
        vitrail.recover_tiled(Y, L[:-1], g, tmp_path / "d.exr")


def test_the_next_tile_is_read_while_one_solves_and_its_errors_still_raise(tmp_path):
    """The local scheduler reads tile t + 1 in the background once tile t's regions are read:
    each region still read once, never two reads at a time, the same file; a read that fails in
    the background fails the job, with the source's own error, when that tile comes."""
    import threading

    g, Y, L = banded_problem(camera=(32, 24), light=(16, 12), window=3, P=15, channels=1)

    class Logged:  # duck-typed source: which thread asked for which region, and any overlap
        def __init__(self, stack, fail_at=None):
            self.stack, self.frames, self.channels = stack, stack.shape[0], stack.shape[3]
            self.size = (stack.shape[2], stack.shape[1])
            self.fail_at, self.log, self.busy, self.overlaps = fail_at, [], 0, 0
            self.lock = threading.Lock()

        def read(self, frame, x, y, width, height):
            with self.lock:
                self.busy += 1
                self.overlaps += self.busy > 1
            try:
                if self.fail_at == (x, y) and frame == 3:
                    raise OSError(f"frame {frame} unreadable")
                self.log.append(((x, y, width, height), threading.get_ident()))
                return np.ascontiguousarray(self.stack[frame, y:y + height, x:x + width])
            finally:
                with self.lock:
                    self.busy -= 1

    src = Logged(Y)
    vitrail.recover_tiled(src, L, g, tmp_path / "a.exr", tile=8, threads=1)
    vitrail.recover_tiled(Y, L, g, tmp_path / "b.exr", tile=8)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
    tiles = [(r, t) for r, t in src.log if r[2:] == (8, 8) and r[0] % 8 == 0 and r[1] % 8 == 0]  # not the job's probe
    regions = [r for r, _ in tiles]
    assert len(regions) == 12 * 15 and len(set(regions)) == 12, "every tile's region read once a frame"
    assert src.overlaps == 0, "reads never overlap each other"
    main = threading.get_ident()
    assert sum(t != main for _, t in tiles) == 11 * 15, "tiles 1 … 11 read ahead, off the caller's thread"

    with pytest.raises(OSError, match=r"frame 3 unreadable"):
        vitrail.recover_tiled(Logged(Y, fail_at=(8, 0)), L, g, tmp_path / "c.exr", tile=8, threads=1)
    assert not (tmp_path / "c.exr").exists()


def test_bad_method_options_are_refused_before_anything_is_written(tmp_path):
    g, Y, L, D = sparse_problem()
    Y3 = np.repeat(Y[..., :1], 3, axis=3)
    with pytest.raises(ValueError, match="coupled.*auto"):
        vitrail.recover_tiled(Y3, L, g, tmp_path / "a.exr", method="sparse", dictionary=D, coupled=True, mu="auto")
    with pytest.raises(ValueError, match="needs a dictionary"):
        vitrail.recover_tiled(Y, L, g, tmp_path / "a.exr", method="sparse")
    with pytest.raises(ValueError, match="method must be"):
        vitrail.recover_tiled(Y, L, g, tmp_path / "a.exr", method="dense")
    with pytest.raises(TypeError):
        vitrail.recover_tiled(Y, L, g, tmp_path / "a.exr", no_such_option=1)
    with pytest.raises(OSError, match="does not exist"):
        vitrail.recover_tiled(Y, L, g, tmp_path / "missing" / "a.exr")
    assert os.listdir(tmp_path) == []


def test_tile_geometry_windows_equal_the_full_geometrys():
    g = vitrail.BandGeometry(camera_size=(45, 31), light_size=(60, 23), window=5)
    for (x, y, w, h) in [(0, 0, 16, 16), (16, 16, 16, 15), (32, 0, 13, 16)]:
        t = vitrail.tile_geometry(g, x, y, w, h, margin=1)
        lx, ly = t["light"][:2]
        for j in range(h):
            for i in range(w):
                ax, ay = t["geometry"].anchor(i, j)
                assert (ax + lx, ay + ly) == g.anchor(i + x, j + y)


def test_cancel_keeps_finished_tiles_and_resumes(tmp_path):
    g, Y, L = banded_problem()
    out = tmp_path / "t.exr"
    calls = []

    def stop_midway(f):
        calls.append(f)
        return f < 0.5

    with pytest.raises(vitrail.Cancelled):
        vitrail.recover_tiled(Y, L, g, out, tile=8, progress=stop_midway)
    assert not out.exists()
    finished = [n for n in os.listdir(tmp_path / "t.exr.partial") if n.startswith("tile-")]
    assert 0 < len(finished) < 20
    report = vitrail.recover_tiled(Y, L, g, out, tile=8)
    assert report["tiles_reused"] == len(finished)
    assert report["tiles_computed"] == report["tiles"] - len(finished)
    vitrail.recover_tiled(Y, L, g, tmp_path / "u.exr", tile=8)
    assert out.read_bytes() == (tmp_path / "u.exr").read_bytes()
    assert calls == sorted(calls)


def test_corrupt_scratch_tile_is_redone_and_other_jobs_are_refused(tmp_path):
    g, Y, L = banded_problem(camera=(24, 16), light=(12, 8), window=3, P=20, channels=1)
    out = tmp_path / "t.exr"
    with pytest.raises(vitrail.Cancelled):
        vitrail.recover_tiled(Y, L, g, out, tile=8, progress=lambda f: f < 0.6)
    scratch = tmp_path / "t.exr.partial"
    tiles = sorted(n for n in os.listdir(scratch) if n.startswith("tile-"))
    assert len(tiles) >= 2
    victim = scratch / tiles[0]
    data = bytearray(victim.read_bytes())
    data[-3] ^= 0x40  # one flipped bit in the last row's weights
    victim.write_bytes(bytes(data))
    # Another job (other options, other data) over this scratch is refused, naming the difference.
    with pytest.raises(ValueError, match="another job.*tolerance"):
        vitrail.recover_tiled(Y, L, g, out, tile=8, tolerance=1e-6)
    with pytest.raises(ValueError, match="another job.*observation 0"):
        vitrail.recover_tiled(Y * 1.5, L, g, out, tile=8)
    report = vitrail.recover_tiled(Y, L, g, out, tile=8)
    assert report["tiles_corrupt"] == 1
    assert report["tiles_reused"] == len(tiles) - 1
    assert report["tiles_computed"] == report["tiles"] - len(tiles) + 1
    vitrail.recover_tiled(Y, L, g, tmp_path / "u.exr", tile=8)
    assert out.read_bytes() == (tmp_path / "u.exr").read_bytes()
    # resume=False starts over even when the scratch matches.
    with pytest.raises(vitrail.Cancelled):
        vitrail.recover_tiled(Y, L, g, out, tile=8, progress=lambda f: f < 0.6)
    report = vitrail.recover_tiled(Y, L, g, out, tile=8, resume=False)
    assert report["tiles_reused"] == 0 and report["tiles_computed"] == report["tiles"]


RECOVERY_SCRIPT = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import vitrail, vitrail.simulate as sim
    out = sys.argv[1]
    g = vitrail.BandGeometry(camera_size=(64, 48), light_size=(32, 24), window=5)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=5).ltm
    L = sim.patterns("gaussian", 40, light_size=g.light_size, channels=1, seed=6)
    Y = sim.observe(truth, L, noise=0.01, seed=7)
    slow = (lambda f: time.sleep(0.01)) if sys.argv[2] == "slow" else None
    r = vitrail.recover_tiled(Y, L, g, out, tile=8, threads=1, progress=slow)
    r.pop("metadata")
    print(json.dumps(r))
""")


def run_script(tmp_path, out, mode):
    script = tmp_path / "recover.py"
    script.write_text(RECOVERY_SCRIPT)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p), OMP_NUM_THREADS="1")
    return [sys.executable, str(script), str(out), mode], env


def test_sigkill_midway_then_rerun_finishes_without_redoing_tiles(tmp_path):
    out = tmp_path / "window.exr"
    scratch = tmp_path / "window.exr.partial"
    cmd, env = run_script(tmp_path, out, "slow")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    total = 8 * 6
    deadline = time.time() + 120
    finished = []
    while time.time() < deadline and proc.poll() is None:
        if scratch.exists():
            finished = [n for n in os.listdir(scratch) if n.startswith("tile-") and n.endswith(".vtile")]
            if len(finished) >= 5:
                break
        time.sleep(0.005)
    assert proc.poll() is None, "the recovery finished before it could be killed: " + proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists(), "a killed recovery must leave nothing under the final name"
    finished = sorted(n for n in os.listdir(scratch) if n.startswith("tile-") and n.endswith(".vtile"))
    assert 5 <= len(finished) < total
    before = {n: (scratch / n).stat().st_mtime_ns for n in finished}

    # What a kill while writing the file leaves (its temporary, under a dead pid) is cleared.
    stale = tmp_path / f".window.exr.tmp-{proc.pid}-0-1f2e"
    stale.write_bytes(b"half a file")

    # The same command again: finishes, reusing every finished tile and recomputing only the rest.
    cmd, env = run_script(tmp_path, out, "fast")
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["tiles"] == total
    assert report["tiles_reused"] == len(finished), report
    assert report["tiles_computed"] == total - len(finished), report
    assert report["tiles_corrupt"] == 0
    assert not scratch.exists()
    del before  # the tiles were reused, not rewritten: the counts above say so

    # The finished file equals an uninterrupted run's, byte for byte.
    fresh = tmp_path / "fresh.exr"
    cmd, env = run_script(tmp_path, fresh, "fast")
    subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=True)
    assert out.read_bytes() == fresh.read_bytes()
    assert not [n for n in os.listdir(tmp_path) if ".tmp" in n]


@pytest.mark.skipif(not hasattr(vitrail, "init_manifest"), reason="file-backed stack sources not built")
def test_file_backed_sources_from_a_capture_on_disk(tmp_path):
    """EXR frames on disk, read region by region through the capture manifest's FileStackSource."""
    g, Y, L = banded_problem(camera=(24, 16), light=(12, 8), window=3, P=14, channels=3)
    L3 = np.repeat(L, 3, axis=3)
    for p in range(Y.shape[0]):
        vitrail.write_image(tmp_path / f"obs_{p:03d}.exr", Y[p])
        vitrail.write_image(tmp_path / f"light_{p:03d}.exr", L3[p])
    m = vitrail.init_manifest(tmp_path, window=3)
    assert m.geometry.camera_size == g.camera_size and m.geometry.light_size == g.light_size
    report = vitrail.recover_tiled(m.observations, m.illuminations, m.geometry, tmp_path / "t.exr", tile=8)
    assert report["tiles"] == 6
    Yf, Lf = m.observations.read_all(), m.illuminations.read_all()
    whole = vitrail.recover_banded(Yf, Lf, m.geometry)
    tiled = vitrail.load(str(tmp_path / "t.exr"))
    np.testing.assert_allclose(tiled.band(), whole.band(), rtol=0, atol=1e-5 * np.abs(whole.band()).max())
