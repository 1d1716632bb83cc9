"""Operators: vitrail.relight, vitrail.recover (from a manifest), vitrail.learn_dictionary, and the
worker-thread job behind their modal form (progress, cancel)."""
from __future__ import annotations

import json
import os
import time

import bpy
import numpy as np
import pytest

import scenes
from blender_addon import node as node_mod, operators


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A 'vitrail simulate' capture: manifest.json + patterns.npy + observations.npy, and the truth."""
    import vitrail
    import vitrail.simulate as sim

    folder = tmp_path_factory.mktemp("capture")
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=3)
    truth = sim.glass(g, channels=3, seed=4, pane_size=8).ltm
    L = sim.patterns("gaussian", 24, light_size=g.light_size, channels=1, seed=5)
    Y = sim.observe(truth, L, noise=0.0, seed=6)
    np.save(folder / "patterns.npy", L)
    np.save(folder / "observations.npy", Y)
    manifest = {"format": "vitrail-simulation", "version": 1, "observations": "observations.npy",
                "illuminations": "patterns.npy", "camera_size": [16, 16], "light_size": [8, 8], "window": 3}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return str(folder / "manifest.json"), truth


def test_recover_operator_writes_the_ltm(addon, capture, tmp_path):
    import vitrail

    manifest, truth = capture
    out = str(tmp_path / "recovered.exr")
    assert bpy.ops.vitrail.recover(manifest=manifest, output=out) == {"FINISHED"}
    got = vitrail.load(out)
    assert vitrail.snr(truth, got) > 60.0  # noise-free data, P = 24 > nu = 9: exact recovery


def test_recover_operator_reads_a_capture_manifest(addon, capture, tmp_path):
    """A capture on disk (EXR files + TOML manifest, vitrail.load_manifest) through the library's
    manifest-based (tiled) recovery."""
    import vitrail

    if not hasattr(vitrail, "load_manifest"):
        pytest.skip("this vitrail build has no capture manifests (vitrail.load_manifest)")
    manifest, truth = capture
    folder = os.path.dirname(manifest)
    Y = np.load(os.path.join(folder, "observations.npy"))
    L = np.load(os.path.join(folder, "patterns.npy"))
    shots = tmp_path / "shots"
    shots.mkdir()
    for p in range(Y.shape[0]):
        vitrail.write_image(str(shots / f"obs_{p:03d}.exr"), Y[p])
        vitrail.write_image(str(shots / f"light_{p:03d}.exr"), np.repeat(L[p], 3, axis=-1))
    toml = str(shots / "capture.toml")
    vitrail.init_manifest(str(shots), window=3, out=toml)
    out = str(tmp_path / "from_capture.exr")
    assert bpy.ops.vitrail.recover(manifest=toml, output=out) == {"FINISHED"}
    assert vitrail.snr(truth, vitrail.load(out)) > 60.0


def test_recover_operator_reports_bad_input(addon, tmp_path):
    with pytest.raises(RuntimeError, match="manifest not found"):
        bpy.ops.vitrail.recover(manifest=str(tmp_path / "none.json"), output=str(tmp_path / "x.exr"))
    assert not os.path.exists(tmp_path / "x.exr")


def test_learn_dictionary_operator(addon, ltm_file, tmp_path):
    import vitrail

    path, _ltm = ltm_file
    out = str(tmp_path / "dict.exr")
    assert bpy.ops.vitrail.learn_dictionary(ltms=path, output=out, atoms=16, shift=0, epochs=1) == {"FINISHED"}
    D = vitrail.load_dictionary_exr(out)
    assert D.size == 16 and D.window == 5


def test_job_reports_progress_and_cancels_without_writing(addon, ltm_file, tmp_path):
    path, _ltm = ltm_file
    out = str(tmp_path / "dict.exr")
    fractions = []

    def work(progress):
        def spy(f):
            fractions.append(f)
            return progress(f)
        return operators.learn([path], out, atoms=16, shift=0, epochs=2, progress=spy)

    job = operators.Job("learn", work).start()
    assert job.wait(60) and job.error is None and not job.cancelled
    assert job.result.startswith("wrote") and os.path.isfile(out)
    assert fractions and fractions[-1] == pytest.approx(1.0) and job.fraction == pytest.approx(1.0)
    os.remove(out)

    started = []

    def slow(progress):
        def gate(f):
            started.append(f)
            time.sleep(0.01)
            return progress(f)
        return operators.learn([path], out, atoms=64, shift=1, epochs=50, progress=gate)

    job = operators.Job("learn", slow).start()
    deadline = time.time() + 30
    while not started and time.time() < deadline:
        time.sleep(0.01)
    job.cancel()                                    # what Esc does in the modal operator
    assert job.wait(60)
    assert job.cancelled and job.error is None and job.result is None
    assert not os.path.exists(out)


def test_relight_operator_relights_every_node(scene, ltm_file):
    path, _ltm = ltm_file
    scenes.env_world(scene, scenes.hdri("forest"))
    _obj, mat, vw = scenes.window(scene)
    vw.filepath = path
    before = node_mod.read_image(vw)
    scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 3.0
    assert bpy.ops.vitrail.relight(material=mat.name) == {"FINISHED"}
    np.testing.assert_allclose(node_mod.read_image(vw)[..., :3], 3.0 * before[..., :3], rtol=1e-5, atol=1e-7)
    with pytest.raises(RuntimeError, match="no Vitrail Window"):
        bpy.ops.vitrail.relight(material="nothing")


def test_vitrail_module_in_blender_has_the_same_api(addon):
    """The console's ``import vitrail`` is the library itself (same objects, same functions)."""
    import vitrail

    for name in ("load", "relight", "recover_banded", "recover_sparse", "learn_dictionary", "convert_color_space",
                 "Ltm", "BandGeometry", "ColorConfig"):
        assert hasattr(vitrail, name), name
