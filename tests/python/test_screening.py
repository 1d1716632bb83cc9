"""Frame screening (vitrail.screen_frames): the night and sun-behind frames a test plants are
found, and no others; saturated observations; user overrides; clear errors."""
import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim


@pytest.fixture(scope="module")
def ensemble():
    night, behind = [4, 31], [9, 50]
    L, info = sim.natural_illumination((16, 16), 60, hdri="sunrise", hours=(7, 19), night_frames=night,
                                       sun_behind_frames=behind, seed=5, samples=2)
    return L, info, night, behind


def test_finds_exactly_the_planted_frames(ensemble):
    L, info, night, behind = ensemble
    assert info.planted("night") == night and info.planted("sun_behind") == behind
    r = vitrail.screen_frames(L)
    assert r.rejected == {4: "dark", 31: "dark", 9: "sun_behind", 50: "sun_behind"}
    assert r.kept == [p for p in range(60) if p not in night + behind]
    # The scores behind the verdicts: night is orders of magnitude darker, the sun's disc
    # orders of magnitude above its frame's mean; ordinary frames are neither.
    for p in night:
        assert r.frames[p]["brightness"] < 1e-2
    for p in behind:
        assert r.frames[p]["peak_to_mean"] > 100 and r.frames[p]["peak_score"] > 5
    ordinary = [r.frames[p] for p in r.kept]
    assert max(f["peak_to_mean"] for f in ordinary) < 10
    assert min(f["brightness"] for f in ordinary) > 0.2
    Lk = r.apply(L)
    assert Lk.shape == (56, 16, 16, 3) and np.array_equal(Lk[4], L[5])


def test_numpy_oracle_for_the_scores(ensemble):
    L, _, _, _ = ensemble
    r = vitrail.screen_frames(L)
    lum = L @ np.array([0.2126, 0.7152, 0.0722])
    means = lum.reshape(60, -1).mean(axis=1)
    peaks = lum.reshape(60, -1).max(axis=1)
    np.testing.assert_allclose([f["brightness"] for f in r.frames], means / np.median(means), rtol=1e-5)
    np.testing.assert_allclose([f["peak_to_mean"] for f in r.frames], peaks / means, rtol=1e-5)
    assert r.median_luminance == pytest.approx(np.median(means), rel=1e-6)


def test_saturated_observations_and_overrides(ensemble):
    L, _, night, behind = ensemble
    g = vitrail.BandGeometry(camera_size=(8, 8), light_size=(16, 16), window=5)
    slab = sim.glass(g, channels=3, seed=3)
    Y = sim.observe(slab.ltm, L, noise=0.0)
    clip = float(np.percentile(Y[[p for p in range(60) if p not in night + behind]], 99.9)) * 1.5
    Yc = np.minimum(Y, clip)
    r = vitrail.screen_frames(L, Yc, observation_clip=clip, max_peak_to_mean=1e9)
    # With the peak test off, the sun frames are still caught: they saturate the camera.
    assert r.rejected == {4: "dark", 31: "dark", 9: "saturated", 50: "saturated"}
    assert r.frames[9]["observation_saturation"] > 1e-3
    r = vitrail.screen_frames(L, Yc, observation_clip=clip, override={9: True, 0: False})
    assert r.rejected[0] == "rejected by user" and 9 in r.kept
    assert r.frames[9]["reason"] == "kept by user: saturated"
    # Missing observations are ignored, not fatal.
    Yn = Y.copy()
    Yn[2, 3, 3, 1] = np.nan
    assert 2 in vitrail.screen_frames(L, Yn).kept


def test_duplicates_are_optional():
    L, _ = sim.natural_illumination((8, 8), 12, hdri="city", hours=(9, 17), seed=2, samples=1)
    L = np.concatenate([L, 1.7 * L[3:4]])
    assert vitrail.screen_frames(L).rejected == {}
    r = vitrail.screen_frames(L, duplicate_tolerance=1e-4)
    assert r.rejected == {12: "duplicate"} and r.frames[12]["duplicate_of"] == 3


def test_bad_input_names_the_problem(ensemble):
    L, _, _, _ = ensemble
    with pytest.raises(ValueError, match="out of range"):
        vitrail.screen_frames(L, override={60: True})
    with pytest.raises(ValueError, match="observations"):
        vitrail.screen_frames(L, np.zeros((3, 4, 4, 3), np.float32))
    bad = L.copy()
    bad[7, 2, 3, 0] = np.inf
    with pytest.raises(ValueError, match=r"frame 7 pixel \(x=3, y=2\) channel 0"):
        vitrail.screen_frames(bad)
    with pytest.raises(ValueError, match="max_peak_to_mean"):
        vitrail.screen_frames(L, max_peak_to_mean=0.5)


def test_a_clip_level_counts_values_clipped_in_float32():
    """float32(0.7) is below 0.7: observations clipped with np.minimum(Y, 0.7) must still count
    as saturated (they once did not, whenever the level rounded down)."""
    assert np.float32(0.7) < 0.7
    rng = np.random.default_rng(0)
    L = rng.uniform(0.5, 1.0, (6, 4, 4, 3)).astype(np.float32)
    Y = rng.uniform(0.0, 0.6, (6, 4, 4, 3)).astype(np.float32)
    Y[2, :2] = 5.0
    Yc = np.minimum(Y, 0.7)
    assert Yc.dtype == np.float32 and (Yc[2] == np.float32(0.7)).mean() == 0.5
    r = vitrail.screen_frames(L, Yc, observation_clip=0.7, max_saturated=0.25)
    assert r.frames[2]["observation_saturation"] == 0.5
    assert r.rejected == {2: "saturated"}
