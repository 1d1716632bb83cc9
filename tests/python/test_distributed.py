"""Tiled recovery on Dask distributed (vitrail.recover_tiled(client=...), vitrail recover --scheduler):
the file a 2-worker LocalCluster writes is byte-identical to a local tiled run's, whatever the
inputs; a worker killed with SIGKILL mid-job and a client killed mid-job lose nothing; failures
name the tile, the worker and the cause."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim

distributed = pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)

# Workers unpickle the test's sources by value: this module is not importable there.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def banded_problem(seed=1, camera=(40, 30), light=(20, 15), window=5, P=40):
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=window)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=seed).ltm
    L = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=seed + 1)
    Y = sim.observe(truth, L, noise=0.01, seed=seed + 2)
    return g, Y, L


def sparse_problem(seed=4, camera=(24, 20), light=(12, 10), P=30, K=6):
    g = vitrail.BandGeometry(camera_size=camera, light_size=light, window=3)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=seed).ltm
    rng = np.random.default_rng(seed)
    atoms = rng.random((K, 3, 3)).astype(np.float32) ** 2 + 0.01
    D = vitrail.Dictionary.from_atoms(atoms / atoms.sum(axis=(1, 2), keepdims=True), "test material")
    L = sim.patterns("uniform", P, light_size=g.light_size, channels=1, seed=seed + 1)
    Y = sim.observe(truth, L, noise=0.01, seed=seed + 2)
    return g, Y, L, D


class SlowSource:
    """A picklable stack source whose reads take `delay` seconds (so a job can be interrupted),
    and that fails on Dask workers when `fail_on_workers` names a file."""

    def __init__(self, stack, delay=0.0, fail_on_workers=None):
        self.stack, self.delay, self.fail_on_workers = np.ascontiguousarray(stack, np.float32), delay, fail_on_workers
        self.frames, self.channels = stack.shape[0], stack.shape[3]
        self.size = (stack.shape[2], stack.shape[1])

    def read(self, frame, x, y, width, height):
        if self.fail_on_workers:
            try:
                distributed.get_worker()
            except ValueError:
                pass  # the client: reads fine
            else:
                raise OSError(f"cannot read image '{self.fail_on_workers}': No such file or directory")
        time.sleep(self.delay)
        out = np.zeros((height, width, self.channels), np.float32)
        H, W = self.stack.shape[1:3]
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + width, W), min(y + height, H)
        out[y0 - y:y1 - y, x0 - x:x1 - x] = self.stack[frame, y0:y1, x0:x1]
        return out

    def describe(self, frame):
        return f"slow frame {frame}"


def local_and_cluster(client, tmp_path, Y, L, g, **options):
    local, remote = tmp_path / "local.exr", tmp_path / "cluster.exr"
    a = vitrail.recover_tiled(Y, L, g, local, **options)
    b = vitrail.recover_tiled(Y, L, g, remote, client=client, **options)
    return a, b, local.read_bytes(), remote.read_bytes()


def test_banded_cluster_file_is_byte_identical_to_the_local_tiled_run(client, tmp_path):
    g, Y, L = banded_problem()
    a, b, local, remote = local_and_cluster(client, tmp_path, Y, L, g, tile=16)
    assert remote == local
    assert b["tiles"] == a["tiles"] == 6 and b["tiles_computed"] == 6
    assert sum(b["workers"].values()) == 6
    assert b["metadata"] == a["metadata"]
    assert not (tmp_path / "cluster.exr.partial").exists()


@pytest.mark.parametrize("kind", ["homography", "dense"])
def test_calibrated_maps_travel_to_the_workers(client, tmp_path, kind):
    """A calibrated geometry (a tilted camera's homography with a horizon through the frame, or
    the dense map it gives, with NaN pixels) pickles to the workers: the file is the local one."""
    H = np.array([[0.5, 0.02, 0.3], [0.01, 0.45, -2.0], [0.0, 0.02, 0.6]])
    H[2] = [0.0, 0.03, -0.3]  # w' = 0.03 (y + 1/2) - 0.3: rows 0-9 see no light plane
    g = vitrail.BandGeometry(camera_size=(40, 30), light_size=(20, 15), window=5, homography=H)
    if kind == "dense":
        uv = g.light_positions().astype(np.float32)
        uv[20:23, 5:9] = np.nan
        g = vitrail.BandGeometry(camera_size=(40, 30), light_size=(20, 15), window=5, camera_to_light=uv)
    assert g.blind_pixels > 0
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=7).ltm
    L = sim.patterns("gaussian", 40, light_size=g.light_size, channels=1, seed=8)
    Y = sim.observe(truth, L, noise=0.01, seed=9)
    a, b, local, remote = local_and_cluster(client, tmp_path, Y, L, g, tile=16)
    assert remote == local and b["tiles_computed"] == a["tiles"] == 6
    assert vitrail.load(tmp_path / "cluster.exr").geometry == g


@pytest.mark.parametrize("mu", ["auto", 0.8])
def test_sparse_cluster_file_is_byte_identical_including_mu_auto_across_workers(client, tmp_path, mu):
    g, Y, L, D = sparse_problem()
    a, b, local, remote = local_and_cluster(client, tmp_path, Y, L, g, tile=8, method="sparse", dictionary=D,
                                            mu=mu, shift=1)
    assert remote == local
    if mu == "auto":
        # Both passes ran on the workers; the bounds of pass 2 came from every first-pass tile.
        assert b["first_pass_tiles_computed"] == b["tiles"] == 9
        assert b["rows_capped"] == a["rows_capped"] > 0


def test_capture_manifest_is_reopened_on_the_workers(client, tmp_path):
    g, Y, L = banded_problem(camera=(24, 16), light=(12, 8), window=3, P=14)
    for p in range(Y.shape[0]):
        vitrail.write_image(tmp_path / f"obs_{p:03d}.exr", Y[p])
        vitrail.write_image(tmp_path / f"light_{p:03d}.exr", np.repeat(L[p], 3, axis=2))
    m = vitrail.init_manifest(tmp_path, window=3, out=tmp_path / "capture.toml")
    local, remote = tmp_path / "l.exr", tmp_path / "c.exr"
    vitrail.recover_tiled(m.observations, m.illuminations, m.geometry, local, tile=8)
    report = vitrail.recover_tiled(m.observations, m.illuminations, m.geometry, remote, tile=8, client=client)
    assert remote.read_bytes() == local.read_bytes()
    assert report["tiles_computed"] == 6
    # A bound source with no recipe (here: a manifest never saved) is refused, saying what works.
    unsaved = vitrail.init_manifest(tmp_path, window=3)
    with pytest.raises(TypeError, match="cannot reopen"):
        vitrail.recover_tiled(unsaved.observations, unsaved.illuminations, unsaved.geometry, tmp_path / "u.exr",
                              tile=8, client=client)


def test_a_worker_killed_mid_job_still_gives_the_identical_file(client, tmp_path):
    g, Y, L = banded_problem(camera=(48, 32), light=(24, 16), window=3, P=20)
    local = tmp_path / "local.exr"
    vitrail.recover_tiled(Y, L, g, local, tile=8)
    out, scratch = tmp_path / "cluster.exr", tmp_path / "cluster.exr.partial"
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_one_worker(fraction):
        tiles = [n for n in os.listdir(scratch) if n.endswith(".vtile")] if scratch.exists() else []
        if len(tiles) >= 3 and not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])
        return True

    report = vitrail.recover_tiled(SlowSource(Y, delay=0.004), L, g, out, tile=8, client=client,
                                   progress=kill_one_worker)
    assert killed, "the job finished before a worker could be killed"
    assert out.read_bytes() == local.read_bytes()
    assert report["tiles_computed"] + report["tiles_reused"] == report["tiles"] == 24
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it for the next tests


CLIENT_SCRIPT = textwrap.dedent("""
    import sys, time, json
    import numpy as np
    import distributed, vitrail, vitrail.simulate as sim
    sys.path.insert(0, sys.argv[3])
    from test_distributed import SlowSource, banded_problem
    import cloudpickle, test_distributed
    cloudpickle.register_pickle_by_value(test_distributed)
    g, Y, L = banded_problem(camera=(48, 32), light=(24, 16), window=3, P=20)
    client = distributed.Client(sys.argv[1], timeout=10)
    delay = 0.01 if sys.argv[4] == "slow" else 0.0
    r = vitrail.recover_tiled(SlowSource(Y, delay=delay), L, g, sys.argv[2], tile=8, client=client)
    r.pop("metadata")
    print(json.dumps(r))
""")


def test_a_client_killed_mid_job_resumes_from_the_finished_tiles(client, tmp_path):
    script = tmp_path / "client.py"
    script.write_text(CLIENT_SCRIPT)
    out, scratch = tmp_path / "w.exr", tmp_path / "w.exr.partial"
    here = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    cmd = [sys.executable, str(script), client.scheduler.address, str(out), here]
    proc = subprocess.Popen(cmd + ["slow"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if scratch.exists() and len([n for n in os.listdir(scratch) if n.endswith(".vtile")]) >= 4:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the client finished before it could be killed: " + proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    done = subprocess.run(cmd + ["fast"], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["tiles_reused"] >= 4 and report["tiles_reused"] + report["tiles_computed"] == 24, report
    g, Y, L = banded_problem(camera=(48, 32), light=(24, 16), window=3, P=20)
    vitrail.recover_tiled(Y, L, g, tmp_path / "local.exr", tile=8)
    assert out.read_bytes() == (tmp_path / "local.exr").read_bytes()


def test_a_worker_that_cannot_read_names_the_file_the_tile_and_the_worker(client, tmp_path):
    g, Y, L = banded_problem()
    source = SlowSource(Y, fail_on_workers="/shared/capture/obs_007.exr")
    with pytest.raises(OSError) as info:
        vitrail.recover_tiled(source, L, g, tmp_path / "x.exr", tile=16, client=client)
    text = str(info.value)
    assert "obs_007.exr" in text and "tile " in text and "camera x=" in text and "worker tcp://" in text, text
    assert not (tmp_path / "x.exr").exists()


def test_cancel_keeps_the_finished_tiles_for_a_resume(client, tmp_path):
    g, Y, L = banded_problem(camera=(48, 32), light=(24, 16), window=3, P=20)
    out, scratch = tmp_path / "c.exr", tmp_path / "c.exr.partial"
    calls = []

    def stop_after_two_tiles(fraction):
        calls.append(fraction)
        return len(calls) < 4

    with pytest.raises(vitrail.Cancelled, match="kept for a resume"):
        vitrail.recover_tiled(SlowSource(Y, delay=0.004), L, g, out, tile=8, client=client,
                              progress=stop_after_two_tiles)
    assert not out.exists() and scratch.exists()
    report = vitrail.recover_tiled(SlowSource(Y), L, g, out, tile=8, client=client)
    assert report["tiles_reused"] >= 2
    vitrail.recover_tiled(Y, L, g, tmp_path / "local.exr", tile=8)
    assert out.read_bytes() == (tmp_path / "local.exr").read_bytes()


def test_a_scheduler_that_does_not_answer_fails_clearly_within_10_s():
    from vitrail.distributed import connect
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match="no Dask scheduler answered at 'tcp://127.0.0.1:9'"):
        connect("tcp://127.0.0.1:9", timeout=3)
    assert time.perf_counter() - start < 10


def test_cli_scheduler_local_matches_the_local_tiled_run(tmp_path):
    sim_dir = tmp_path / "sim"
    run = lambda *a: subprocess.run([sys.executable, "-m", "vitrail", *a], capture_output=True, text=True,
                                    timeout=300, env=dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p)))
    r = run("simulate", "--out", str(sim_dir), "--camera", "24", "16", "--light", "12", "8", "--window", "3",
            "--patterns", "20", "--seed", "3")
    assert r.returncode == 0, r.stderr
    manifest = str(sim_dir / "manifest.json")
    a = run("recover", "--manifest", manifest, "--tile", "8", "-o", str(tmp_path / "local.exr"))
    assert a.returncode == 0, a.stderr
    b = run("recover", "--manifest", manifest, "--tile", "8", "--scheduler", "local:2", "-o",
            str(tmp_path / "cluster.exr"))
    assert b.returncode == 0, b.stderr
    assert "2 Dask worker(s)" in b.stderr
    assert (tmp_path / "cluster.exr").read_bytes() == (tmp_path / "local.exr").read_bytes()
    start = time.perf_counter()
    c = run("recover", "--manifest", manifest, "--scheduler", "tcp://127.0.0.1:9", "-o", str(tmp_path / "n.exr"))
    assert c.returncode == 1 and "no Dask scheduler answered" in c.stderr, c.stderr
    assert time.perf_counter() - start < 10 + 5  # the connection's 8 s, plus the interpreter's start
