"""Natural illumination (vitrail.simulate.natural_illumination) and recovery under it (issue 4):
real HDRIs behind a window over a day, ill-conditioned per channel; frame screening; eq. (10)
per channel and the coupled eq. (12)."""
import numpy as np
import pytest

import vitrail
import vitrail.simulate as sim

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


def test_ensemble_shapes_units_and_metadata():
    L, info = sim.natural_illumination((12, 10), 20, hdri="courtyard", hours=(8, 18), seed=1, samples=2,
                                       condition_window=5)
    assert L.shape == (20, 10, 12, 3) and L.dtype == np.float32 and L.flags.c_contiguous
    assert np.isfinite(L).all() and (L >= 0).all()
    assert len(info) == 20 and [f["index"] for f in info] == list(range(20))
    assert all(8 <= f["solar_hour"] < 18 and not f["night"] for f in info)
    hours = [f["hours"] for f in info]
    assert all(a < b for a, b in zip(hours, hours[1:]))
    np.testing.assert_allclose([f["mean_radiance"] for f in info], L.mean(axis=(1, 2)), rtol=1e-4)
    md = info.metadata
    assert md["source"] == "hdri" and md["hdri"] == "courtyard" and md["condition_window"] == 5
    assert set(md["condition_number"]) == {"R", "G", "B"}
    # The same ensemble in one channel is its Rec.709 luminance.
    Y1, info1 = sim.natural_illumination((12, 10), 20, hdri="courtyard", hours=(8, 18), seed=1, samples=2,
                                         channels=1, condition_window=5)
    np.testing.assert_allclose(Y1[..., 0], L @ LUMA, rtol=1e-5, atol=1e-7)
    assert set(info1.metadata["condition_number"]) == {"Y"}
    # Reproducible from the seed alone; another seed, another weather.
    again, _ = sim.natural_illumination((12, 10), 20, hdri="courtyard", hours=(8, 18), seed=1, samples=2)
    assert np.array_equal(again, L)
    other, _ = sim.natural_illumination((12, 10), 20, hdri="courtyard", hours=(8, 18), seed=2, samples=2)
    assert not np.array_equal(other, L)


def test_condition_numbers_are_real_skies_and_the_knob_moves_one_channel():
    L, info = sim.natural_illumination((16, 16), 105, hdri="sunrise", hours=(7, 19), seed=3, samples=2)
    cond = info.metadata["condition_number"]
    for c in "RGB":
        assert 1e4 <= cond[c] <= 1e10, cond  # ill-conditioned, as real time-lapses are
    # numpy oracle: the Gram's eigenvalues of one window.
    win = L[:, 3:12, 5:14, 2].reshape(105, -1)
    ev = np.linalg.eigvalsh(win.T.astype(np.float64) @ win.astype(np.float64))
    direct = sim.condition_numbers(L, window=9, max_windows=64)[2]  # every window of the plane
    assert direct["windows"] == 64
    assert direct["min"] <= ev[-1] / ev[0] <= direct["max"]
    Lr, info_r = sim.natural_illumination((16, 16), 105, hdri="sunrise", hours=(7, 19), seed=3, samples=2,
                                          channel_contrast=(0.1, 1.0, 1.0))
    cr = info_r.metadata["condition_number"]
    assert cr["R"] > 20 * cond["R"] and cr["B"] == pytest.approx(cond["B"], rel=1e-6)


def test_light_plane_matches_a_numpy_gnomonic_oracle():
    rng = np.random.default_rng(4)
    env = rng.uniform(0.1, 2.0, size=(64, 128, 3)).astype(np.float32)
    normal, up, fov = (0.3, -0.9, 0.2), (0.0, 0.0, 1.0), 50.0
    got = sim.light_plane(env, (9, 7), normal=normal, up=up, fov=fov, samples=1)
    n = np.array(normal) / np.linalg.norm(normal)
    u = np.array(up) - np.dot(up, n) * n
    u /= np.linalg.norm(u)
    r = np.cross(n, u)
    tx, ty = np.tan(np.radians(fov / 2)), np.tan(np.radians(fov / 2)) * 7 / 9
    want = np.zeros((7, 9, 3))
    for i in range(7):
        for j in range(9):
            d = n + (2 * (j + 0.5) / 9 - 1) * tx * r + (1 - 2 * (i + 0.5) / 7) * ty * u
            d /= np.linalg.norm(d)
            uu = 0.5 - np.arctan2(d[1], d[0]) / (2 * np.pi)  # Blender's equirectangular mapping
            vv = 0.5 + np.arcsin(d[2]) / np.pi
            fx, fy = uu * 128 - 0.5, (1 - vv) * 64 - 0.5
            x0, y0 = int(np.floor(fx)), int(np.floor(fy))
            sx, sy = fx - x0, fy - y0
            x0m, x1 = x0 % 128, (x0 + 1) % 128
            y0c, y1c = min(max(y0, 0), 63), min(max(y0 + 1, 0), 63)
            want[i, j] = ((env[y0c, x0m] * (1 - sx) + env[y0c, x1] * sx) * (1 - sy)
                          + (env[y1c, x0m] * (1 - sx) + env[y1c, x1] * sx) * sy)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_bundled_hdris_read_as_blender_reads_them():
    bpy = pytest.importorskip("bpy")
    path = sim.hdri_path("forest")
    ours = sim.load_hdri("forest")
    img = bpy.data.images.load(path)
    try:
        w, h = img.size
        px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, img.channels)[::-1, :, :3]
    finally:
        bpy.data.images.remove(img)
    assert ours.shape == (h, w, 3) == (512, 1024, 3)
    np.testing.assert_allclose(ours, np.maximum(px, 0), rtol=1e-3, atol=1e-6)
    with pytest.raises(ValueError, match="unknown bundled HDRI"):
        sim.hdri_path("moon")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        sim.load_hdri("/nonexistent/sky.exr")


def test_bad_options_name_the_problem():
    with pytest.raises(ValueError, match="night frame 30 is out of range"):
        sim.natural_illumination((8, 8), 30, night_frames=[30])
    with pytest.raises(ValueError, match="both as night and as sun-behind"):
        sim.natural_illumination((8, 8), 30, night_frames=[2], sun_behind_frames=[2])
    with pytest.raises(ValueError, match="fov"):
        sim.natural_illumination((8, 8), 5, fov=175)
    with pytest.raises(ValueError, match="source"):
        sim.natural_illumination((8, 8), 5, source="moon")
    with pytest.raises(TypeError, match="unknown option"):
        vitrail._vitrail.natural_schedule({"frame": 3})


# ------------------------------------------------------------------------------------------
# Recovery under natural light (the judged figures), on one shared acquisition.

N = 32          # camera = light plane = 32 x 32, window 9
P_KEPT = 105
NIGHT, SUN_BEHIND = [6, 41, 88], [17, 63]


def projected_line(n, width=1):
    img = np.zeros((n, n, 3), np.float32)
    img[:, n // 2 - width // 2: n // 2 - width // 2 + width] = 1.0
    return img


def checkerboard(n, cell=4):
    yy, xx = np.mgrid[0:n, 0:n]
    return np.repeat((((yy // cell) + (xx // cell)) % 2).astype(np.float32)[..., None], 3, axis=2)


@pytest.fixture(scope="module")
def natural():
    g = vitrail.BandGeometry(camera_size=(N, N), light_size=(N, N), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)   # the dictionary's slab
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)   # another slab, same glass
    D = vitrail.learn_dictionary(sample.ltm, atoms=256, shift=1, epsilon=0.02, seed=0, epochs=6)
    P = P_KEPT + len(NIGHT) + len(SUN_BEHIND)
    L, info = sim.natural_illumination((N, N), P, hdri="sunrise", hours=(7, 19), night_frames=NIGHT,
                                       sun_behind_frames=SUN_BEHIND, seed=3, samples=2)
    return g, target, D, L, info


def test_screening_removes_exactly_the_planted_frames_then_relighting_reaches_the_figures(natural):
    g, target, D, L, info = natural
    report = vitrail.screen_frames(L)
    assert report.rejected == {**{p: "dark" for p in NIGHT}, **{p: "sun_behind" for p in SUN_BEHIND}}
    Lk = report.apply(L)
    assert len(Lk) == P_KEPT
    Y = sim.observe(target.ltm, Lk, noise=0.01, seed=4)
    est = vitrail.recover_sparse(Y, Lk, g, D)  # eq. (10) per channel, mu="auto"
    assert est.metadata["solver_failures"] == 0
    line, board = projected_line(N), checkerboard(N)
    p_line = vitrail.psnr(est.relight(line), target.ltm.relight(line))
    p_board = vitrail.psnr(est.relight(board), target.ltm.relight(board))
    # The paper: 28.95-32.95 dB (Fig. 16). Measured here: 34.4 and 31.5 dB (unscreened: 22.2 and 19.1).
    assert p_line >= 33.0, p_line
    assert p_board >= 30.0, p_board
    # Unscreened, the sun-behind and night frames poison the same recovery.
    Yall = sim.observe(target.ltm, L, noise=0.01, seed=4)
    raw = vitrail.recover_sparse(Yall, L, g, D)
    assert vitrail.psnr(raw.relight(line), target.ltm.relight(line)) < p_line - 3


def _white_transport(ltm, g):
    """The transport a coupled LTM applies to spectrally uniform (white) light: its slots summed."""
    if ltm.coupling == vitrail.Coupling.COUPLED:
        return vitrail.Ltm.from_band(np.ascontiguousarray(ltm.band().sum(axis=3)), g)
    return ltm


def test_coupled_eq12_beats_per_channel_eq10_when_channels_are_conditioned_differently(natural):
    """Eq. (12)'s premise (Appendix): spectrally uniform light — the glass transports the
    luminance of the incident light to each output channel. With the red channel's detail cut to
    15% (its window Grams ~100x worse conditioned), eq. (10) reads each output's own light
    channel and fails; eq. (12) reads the stacked RGB window and keeps every channel."""
    g, target, D, _, _ = natural
    L, info = sim.natural_illumination((N, N), P_KEPT, hdri="sunrise", hours=(7, 19), seed=3, samples=2,
                                       channel_contrast=(0.15, 1.0, 1.0))
    cond = info.metadata["condition_number"]
    assert cond["R"] > 10 * cond["G"]
    band = target.ltm.band()[:, :, :, None]                          # (H, W, C, 1, w, w)
    coupled_truth = vitrail.Ltm.from_band(np.ascontiguousarray(band * LUMA[None, None, None, :, None, None]), g, True)
    Y = sim.observe(coupled_truth, L, noise=0.01, seed=5)
    e10 = vitrail.recover_sparse(Y, L, g, D)
    e12 = vitrail.recover_sparse(Y, L, g, D, coupled=True)
    assert e12.coupling == vitrail.Coupling.COUPLED and e12.metadata["method"] == "eq12-coupled"
    s10 = vitrail.snr(target.ltm, _white_transport(e10, g))
    s12 = vitrail.snr(target.ltm, _white_transport(e12, g))
    assert s12 > s10 + 5, (s10, s12)  # measured: -1.5 dB against 8.3 dB

    def red(ltm):
        return vitrail.Ltm.from_band(np.ascontiguousarray(_white_transport(ltm, g).band()[:, :, :1]), g)
    assert vitrail.snr(red(target.ltm), red(e12)) > vitrail.snr(red(target.ltm), red(e10)) + 5


def test_blender_sky_time_lapse_puts_the_sun_where_asked_and_caches(tmp_path):
    pytest.importorskip("bpy")
    from vitrail import blender_sky

    kw = dict(source="blender_sky", days=1e-5, start_hour=10.0, sky_size=(64, 32), sky_samples=4,
              cache_dir=str(tmp_path), weather_variability=0.0, samples=1, condition_window=1)
    L, info = sim.natural_illumination((8, 8), 2, **kw)
    assert info.metadata["source"] == "blender_sky" and info.metadata["hdri"] == "blender:MULTIPLE_SCATTERING"
    assert L.shape == (2, 8, 8, 3) and np.isfinite(L).all() and (L > 0).all()
    assert len(list(tmp_path.glob("sky/sky-*.npy"))) == 1  # both frames share one render
    el, az = info[0]["sun_elevation"], info[0]["sun_azimuth"]
    sky = sim.sky_hdri(el, az, size=(64, 32), samples=4, turbidity=info[0]["turbidity"], cache_dir=str(tmp_path))
    assert len(list(tmp_path.glob("sky/sky-*.npy"))) == 1  # a cache hit
    # The sky is brightest on the sun's side (its glow; a high sun brightens the horizon below
    # it), in the equirectangular mapping the light-plane sampler reads.
    lum = sky @ LUMA
    elev = ((1 - (np.arange(32) + 0.5) / 32) - 0.5) * 180
    lum[elev < 5] = 0
    i, j = np.unravel_index(np.argmax(lum), lum.shape)
    phi = (0.5 - (j + 0.5) / 64) * 2 * np.pi
    found = np.array([np.cos(np.radians(elev[i])) * np.cos(phi), np.cos(np.radians(elev[i])) * np.sin(phi),
                      np.sin(np.radians(elev[i]))])
    found_az = np.degrees(np.arctan2(found[0], found[1])) % 360
    assert abs((found_az - az + 180) % 360 - 180) < 12, (el, az, found_az)  # glow on the sun's side
    with pytest.raises(ValueError, match="sky_type"):
        blender_sky.render_sky(30, 100, sky_type="NISHITA", cache_dir=str(tmp_path))


def test_auto_shift_mode_counts_the_directions_natural_light_resolves(natural):
    """Eq. (11)'s auto mode asks whether the data out-number the material's support cells; 105
    sky frames of one scene resolve only ~20 directions of light, so it fits the centre window
    (the joint cone of translated atoms would lose ~2 dB here), while 105 Gaussian patterns
    resolve the whole window."""
    g, target, D, L, _ = natural
    Lk = vitrail.screen_frames(L).apply(L)
    Y = sim.observe(target.ltm, Lk, noise=0.01, seed=4)
    est = vitrail.recover_sparse(Y, Lk, g, D, shift=1)
    md = est.metadata
    assert md["resolved_frames"] < md["support_cells"] < 105 and md["shift_mode"] == "centre"
    line = projected_line(N)
    assert vitrail.psnr(est.relight(line), target.ltm.relight(line)) >= 33.0
    G = sim.patterns("gaussian", 105, light_size=(N, N), channels=1, seed=7)
    small = vitrail.BandGeometry(camera_size=(8, 8), light_size=(N, N), window=9,
                                 affine=(1.0, 0, 12.0, 0, 1.0, 12.0))  # the crop [12:20] of the slab
    sub = vitrail.Ltm.from_band(np.ascontiguousarray(target.ltm.band()[12:20, 12:20]), small)
    eg = vitrail.recover_sparse(sim.observe(sub, G, noise=0.01, seed=8), G, small, D, shift=1)
    assert eg.metadata["resolved_frames"] == 81 and eg.metadata["shift_mode"] == "joint"
