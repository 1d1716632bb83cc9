"""vitrail.plan_capture and ``vitrail plan``: the expected relit error against a Monte Carlo of
the estimator it describes, its properties (more frames never hurt, repeats add little), its
frame choice, its target verdicts, what it predicts against real recoveries, and clear errors."""
import json

import numpy as np
import pytest

import natural_like
import vitrail
import vitrail.simulate as sim
from vitrail import cli


def random_atoms(K, w, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.random((K, w, w)) ** 4
    return np.ascontiguousarray(a / a.sum(axis=(1, 2), keepdims=True), dtype=np.float32)


def test_expected_error_is_the_linear_estimates_error_by_monte_carlo():
    """The model, restated: t ~ N(0, M) with M = DᵀD/K, y = Aᵀt + e with e ~ N(0, σ²), σ² =
    noise² × the mean power a frame gives, the linear estimate t̂ = MA(AᵀMA + σ²)⁻¹y; the plan's
    expected relit SNR of each test light equals that estimate's, sampled."""
    w, P, noise = 3, 5, 0.05
    D = vitrail.Dictionary.from_atoms(random_atoms(12, w))
    M = np.asarray(D.atoms, float).reshape(12, 9)
    M = M.T @ M / 12
    rng = np.random.default_rng(1)
    L = rng.random((P, 3, 3, 1)).astype(np.float32)
    g = vitrail.BandGeometry(camera_size=(3, 3), light_size=(3, 3), window=w)
    plan = vitrail.plan_capture(L, g, D, noise=noise, windows=1)
    assert [p.anchor for p in plan.windows] == [(1, 1)]
    A = L[..., 0].reshape(P, 9).T.astype(float)
    sigma2 = noise ** 2 * np.mean(np.einsum("ip,ij,jp->p", A, M, A))
    n = 200_000
    t = rng.multivariate_normal(np.zeros(9), M, size=n)
    y = t @ A + rng.normal(0, np.sqrt(sigma2), (n, P))
    est = y @ np.linalg.solve(A.T @ M @ A + sigma2 * np.eye(P), (M @ A).T)
    i, j = np.mgrid[0:3, 0:3]
    for name, l in (("floodlight", np.ones(9)), ("checkerboard", (((i // 2) + (j // 2)) % 2).ravel()),
                    ("line", (j == 1).ravel().astype(float))):
        sampled = 10 * np.log10(((t @ l) ** 2).mean() / (((t - est) @ l) ** 2).mean())
        assert plan.windows[0].expected_db[name] == pytest.approx(sampled, abs=0.1), name
        assert plan.expected_db[name] == pytest.approx(plan.windows[0].expected_db[name])


def test_more_frames_never_hurt_and_repeats_add_little():
    g = vitrail.BandGeometry(camera_size=(12, 12), light_size=(12, 12), window=5)
    L = natural_like.frames(g.light_size, 40, seed=2)
    plan = vitrail.plan_capture(L, g)
    dbs = [c["expected_db"] for c in plan.curve]
    for a, b in zip(dbs, dbs[1:]):
        assert all(b[k] >= a[k] - 1e-9 for k in a), (a, b)
    assert plan.curve[-1]["frames"] == len(L) and plan.curve[-1]["expected_db"] == plan.expected_db
    # The same frames twice: the same directions, only the noise averaged (3 dB at most).
    twice = vitrail.plan_capture(np.concatenate([L, L]), g)
    assert twice.resolved == plan.resolved
    for k in plan.expected_db:
        assert plan.expected_db[k] <= twice.expected_db[k] <= plan.expected_db[k] + 3.01
    # The greedy choice starts from the same frame (either copy), and a repeat of the frame just
    # taken is worth less than it was.
    assert twice.keep[0] % len(L) == plan.keep[0]
    assert twice.keep[1] % len(L) != twice.keep[0] % len(L)


def test_directions_and_uniform_light():
    """Random patterns resolve min(P, ν); a few zero-mean ones leave uniform light unseen,
    positive ones of the same count show it."""
    g = vitrail.BandGeometry(camera_size=(12, 12), light_size=(12, 12), window=5)
    for P in (8, 40):
        L = sim.patterns("gaussian", P, light_size=g.light_size, channels=1, seed=P)
        zero_mean = vitrail.plan_capture(L, g)
        positive = vitrail.plan_capture(np.abs(L), g)
        assert zero_mean.resolved == min(P, 25) == positive.resolved
        assert positive.min_uniform_seen > 0.8
        if P < 25:
            assert zero_mean.min_uniform_seen < 0.5
            assert positive.expected_db["floodlight"] > zero_mean.expected_db["floodlight"] + 10


def test_kept_frames_give_what_all_frames_give():
    g = vitrail.BandGeometry(camera_size=(12, 12), light_size=(12, 12), window=5)
    L = natural_like.frames(g.light_size, 50, seed=3)
    plan = vitrail.plan_capture(L, g, tolerance_db=0.5)
    assert len(set(plan.keep)) == len(plan.keep) < len(L)
    for k in plan.expected_db:
        assert plan.keep_expected_db[k] >= plan.expected_db[k] - 0.5
    # Planned again on its own the subset agrees (its noise, relative to its own mean frame
    # power, moves a little).
    again = vitrail.plan_capture(np.ascontiguousarray(L[sorted(plan.keep)]), g)
    for k in plan.expected_db:
        assert again.expected_db[k] == pytest.approx(plan.keep_expected_db[k], abs=0.3)


def test_targets_met_unreachable_and_extrapolated():
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(16, 16), window=5)
    big = vitrail.BandGeometry(camera_size=(24, 24), light_size=(24, 24), window=5)
    D = vitrail.learn_dictionary(sim.glass(big, channels=1, material="heterogeneous", seed=4).ltm, atoms=32,
                                 shift=1, epsilon=0.02, seed=0, epochs=3)
    L = natural_like.frames(g.light_size, 60, seed=5)
    days = np.arange(60) // 20
    plan = vitrail.plan_capture(L, g, D, frame_days=days)
    have, floor = plan.expected_db["checkerboard"], plan.floor_db["checkerboard"]
    assert np.isfinite(floor) and have < floor
    met = vitrail.plan_capture(L, g, D, frame_days=days, target_db=have - 1)
    assert met.met and met.more_for_target == 0 and "met" in met.verdict
    beyond = vitrail.plan_capture(L, g, D, frame_days=days, target_db=floor + 1)
    assert beyond.met is False and beyond.more_for_target is None and "floor" in beyond.verdict
    ahead = vitrail.plan_capture(L, g, D, frame_days=days, target_db=have + 1)
    assert ahead.met is False and ahead.more_for_target > 0 and "more days" in ahead.verdict
    # The extrapolation is the curve's log-linear trend.
    x = np.log([c["amount"] for c in plan.curve])
    y = [c["expected_db"]["checkerboard"] for c in plan.curve]
    slope, intercept = np.polyfit(x, y, 1)
    assert ahead.more_for_target == pytest.approx(np.exp((have + 1 - intercept) / slope) - 3, rel=1e-6)


def test_predictions_follow_real_recoveries():
    """Eq. (10) on a slab under the first 8, 25 and 60 sky frames: the plan orders them as the
    recoveries do, and lands within 5 dB of them under every test light."""
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(16, 16), window=5)
    big = vitrail.BandGeometry(camera_size=(32, 32), light_size=(32, 32), window=5)
    D = vitrail.learn_dictionary(sim.glass(big, channels=3, material="heterogeneous", seed=21).ltm, atoms=48,
                                 shift=1, epsilon=0.02, seed=0, epochs=4)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=22).ltm
    i, j = np.mgrid[0:16, 0:16]
    lights = {"checkerboard": (((i // 2) + (j // 2)) % 2).astype(np.float32), "floodlight": np.ones((16, 16), np.float32)}
    predicted, actual = [], []
    sky = natural_like.frames(g.light_size, 60, seed=4)
    for P in (8, 25, 60):  # the first P frames: each capture holds the one before
        L = np.ascontiguousarray(sky[:P])
        Y = sim.observe(truth, L, noise=0.01, seed=3)
        ltm = vitrail.recover_sparse(Y, L, g, D)
        plan = vitrail.plan_capture(L, g, D, noise=0.01, lights={"board": lights["checkerboard"]})
        row = {}
        for name, img in lights.items():
            l = np.ascontiguousarray(np.repeat(img[..., None], 3, axis=-1))
            ref, out = truth.relight(l).astype(float)[3:-3, 3:-3], ltm.relight(l).astype(float)[3:-3, 3:-3]
            row[name] = 10 * np.log10((ref ** 2).sum() / ((ref - out) ** 2).sum())
        actual.append(row)
        predicted.append({"checkerboard": plan.expected_db["board"], "floodlight": plan.expected_db["floodlight"]})
    for name in lights:
        p = [r[name] for r in predicted]
        a = [r[name] for r in actual]
        assert p == sorted(p) and a == sorted(a), (name, p, a)
        assert max(abs(x - y) for x, y in zip(p, a)) < 5, (name, p, a)


@pytest.mark.parametrize("bad, message", [
    (dict(L=np.zeros((4, 8, 9, 1))), "illuminations are 9x8"),
    (dict(noise=0), "noise must be a positive"),
    (dict(frame_days=np.zeros(3)), "frame_days has shape"),
    (dict(target_db=10, target_light="sunset"), "target_light 'sunset'"),
    (dict(lights={"spot": np.ones((3, 3))}), "test light 'spot' has shape"),
])
def test_bad_input_is_named(bad, message):
    g = vitrail.BandGeometry(camera_size=(8, 8), light_size=(8, 8), window=5)
    L = bad.pop("L", np.random.default_rng(0).random((6, 8, 8, 1)))
    with pytest.raises(ValueError, match=message):
        vitrail.plan_capture(L, g, **bad)
    with pytest.raises(ValueError, match="frame 2 holds a non-finite"):
        L = np.random.default_rng(0).random((6, 8, 8, 1))
        L[2, 1, 1] = np.nan
        vitrail.plan_capture(L, g)
    with pytest.raises(ValueError, match="atoms are 3x3"):
        vitrail.plan_capture(np.random.default_rng(0).random((6, 8, 8, 1)), g,
                             vitrail.Dictionary.from_atoms(random_atoms(4, 3)))


def test_command_line(capsys, tmp_path):
    L = natural_like.frames((12, 12), 30, seed=6)
    np.save(tmp_path / "L.npy", L)
    code = cli.main(["plan", "--illuminations", str(tmp_path / "L.npy"), "--window", "5", "--target", "60",
                     "--frames-per-day", "10", "--keep-out", str(tmp_path / "keep.txt")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "resolved directions per window" in out and "after day 3" in out and "target 60 dB" in out
    keep = [int(v) for v in (tmp_path / "keep.txt").read_text().split()]
    plan = vitrail.plan_capture(L, vitrail.BandGeometry(camera_size=(12, 12), light_size=(12, 12), window=5),
                                frame_days=np.arange(30) // 10, target_db=60)
    assert keep == sorted(plan.keep)
    code = cli.main(["plan", "--illuminations", str(tmp_path / "L.npy"), "--window", "5", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0 and json.loads(out)["frames"] == 30
    code = cli.main(["plan", "--window", "5"])
    _, err = capsys.readouterr()
    assert code == 2 and "--illuminations or --manifest" in err
