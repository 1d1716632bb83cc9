"""Compact coded LTMs (recovery/code_pruning.h): backward elimination against the data with an
NNLS refit, weight rounding, and the size report against the float32 band."""
import os

import numpy as np
import pytest
import scipy.optimize

import vitrail
import vitrail.simulate as sim


@pytest.fixture(scope="module")
def case():
    g = vitrail.BandGeometry(camera_size=(24, 24), light_size=(12, 12), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=48, shift=1, epsilon=0.02, seed=0, epochs=4)
    L = sim.patterns("gaussian", 60, light_size=g.light_size, channels=1, seed=3)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    full = vitrail.recover_sparse(Y, L, g, D, prune=False)
    return g, target, D, L, Y, full


def natural_lights(size, count, seed):
    """Smooth, positive, coloured light fields (natural-like, not the acquisition's patterns)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    out = np.zeros((count, size, size, 3))
    for i in range(count):
        for _ in range(5):
            cx, cy, s = rng.random(), rng.random(), 0.1 + 0.4 * rng.random()
            out[i] += rng.random(3) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))[..., None]
        out[i] += 0.3 * rng.random(3)
    return out.astype(np.float32)


def row_design(ltm, L, x, y, terms):
    """B (terms x P): each term's shifted atom times the window's light series (oracle, numpy)."""
    codes = ltm.codes()
    atoms, g = codes["atoms"], ltm.geometry
    w, wd = g.window, atoms.shape[1]
    off, h = (w - wd) // 2, w // 2
    ax, ay = g.anchor(x, y)
    P, Hl, Wl = L.shape[0], L.shape[1], L.shape[2]
    window = np.zeros((w, w, P))
    for i in range(w):
        for j in range(w):
            u, v = ax - h + j, ay - h + i
            if 0 <= u < Wl and 0 <= v < Hl:
                window[i, j] = L[:, v, u, 0]
    rows = []
    for k, dx, dy in terms:
        cells = np.zeros((w, w))
        cells[off + dy:off + dy + wd, off + dx:off + dx + wd] = atoms[k]
        rows.append(np.tensordot(cells, window, axes=([0, 1], [0, 1])))
    return np.array(rows, dtype=np.float64)


def row_terms(ltm, r):
    c = ltm.codes()
    a, b = int(c["row_start"][r]), int(c["row_start"][r + 1])
    return list(zip(c["atom"][a:b], c["dx"][a:b], c["dy"][a:b])), c["weight"][a:b].astype(np.float64)


def test_kept_weights_are_the_nnls_refit_of_the_kept_support(case):
    g, target, D, L, Y, full = case
    pruned = vitrail.prune_codes(full, Y, L, weight_bits=23, keep_mass=False)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(12):
        x, y, c = int(rng.integers(24)), int(rng.integers(24)), int(rng.integers(3))
        terms, weights = row_terms(pruned, (y * 24 + x) * 3 + c)
        if not terms:
            continue
        B = row_design(pruned, L, x, y, terms)
        ref, _ = scipy.optimize.nnls(B.T, Y[:, y, x, c].astype(np.float64))
        np.testing.assert_allclose(weights, ref, rtol=2e-4, atol=1e-6 * ref.max())
        checked += 1
    assert checked >= 8


def test_keep_mass_restores_each_rows_full_fit_mass(case):
    """keep_mass scales each pruned row (one slot per row here) back to the mass of the full
    support's NNLS refit: the same support, the refit's weights times one factor per row."""
    g, target, D, L, Y, full = case
    raw = vitrail.prune_codes(full, Y, L, weight_bits=23, keep_mass=False)
    kept = vitrail.prune_codes(full, Y, L, weight_bits=23)
    assert np.array_equal(raw.codes()["row_start"], kept.codes()["row_start"])
    atoms = full.codes()["atoms"].astype(np.float64)
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        # Interior pixels: every shifted atom lies on the light plane, so its mass is its sum.
        x, y, c = int(rng.integers(8, 16)), int(rng.integers(8, 16)), int(rng.integers(3))
        r = (y * 24 + x) * 3 + c
        terms, w_raw = row_terms(raw, r)
        _, w_kept = row_terms(kept, r)
        full_terms, _ = row_terms(full, r)
        if not terms or len(terms) == len(full_terms):
            continue
        ratio = w_kept / w_raw
        np.testing.assert_allclose(ratio, ratio[0], rtol=1e-6)
        B = row_design(full, L, x, y, full_terms)
        ref, _ = scipy.optimize.nnls(B.T, Y[:, y, x, c].astype(np.float64))
        mass = lambda ts, w: sum(atoms[k].sum() * wi for (k, _, _), wi in zip(ts, w))
        assert mass(terms, w_kept) == pytest.approx(mass(full_terms, ref), rel=2e-4)
        checked += 1
    assert checked >= 8


@pytest.mark.parametrize("opts", [dict(), dict(coupled=True), dict(shift=1, shift_mode="joint"),
                                  dict(shift=1, frames=20)])
def test_pruning_in_the_solves_equals_prune_codes_on_the_data(case, opts):
    """recover_sparse prunes each row from the quadratic its solve left in the solver (Q = A_F G
    A_F^T from the column cache), prune_codes from the observations (B B^T): the same problem to
    rounding, so the same terms and rounded weights and the same figures. A missing observation
    exercises the masked Gram; mu unbounded, as prune_codes takes no caps."""
    g, target, D, L, Y, full = case
    opts = dict(opts)
    if "frames" in opts:  # fewer frames than support cells: auto solves the centre window alone,
        n = opts.pop("frames")  # inside the enlarged output window
        L, Y = L[:n], Y[:n]
        opts["ensemble"] = 0  # one recovery (3 P < nu would average 16 by default): pruning is per solve
    if opts.get("coupled"):
        L = np.repeat(L, 3, axis=3) * np.array([1.0, 0.8, 0.6], np.float32)
        band = target.ltm.band()[:, :, :, None] * np.array([0.3, 0.5, 0.2], np.float32)[None, None, None, :, None, None]
        Y = sim.observe(vitrail.Ltm.from_band(np.ascontiguousarray(band), g, True), L, noise=0.01, seed=6)
    Y = Y.copy()
    Y[5, 3, 4, 1] = np.nan
    pruned = vitrail._vitrail.recover_sparse(Y, L, g, D, mu="unbounded", **opts)
    unpruned = vitrail._vitrail.recover_sparse(Y, L, g, D, mu="unbounded", prune=False, **opts)
    ref = vitrail.prune_codes(unpruned, Y, L)
    if opts.get("shift") and "shift_mode" not in opts:
        assert pruned.metadata["shift_mode"] == "centre" and pruned.geometry.window == 11
    assert pruned.metadata["prune"] == 1 and pruned.metadata["pruned_elimination"] == 1
    assert pruned.metadata["mean_terms"] < (0.75 if L.shape[0] > 20 else 0.95) * unpruned.metadata["mean_terms"]
    a, b = pruned.codes(), ref.codes()
    for key in ("row_start", "atom", "dx", "dy", "weight"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("pruned_terms_before", "pruned_resolved_directions", "mean_terms"):
        assert pruned.metadata[key] == ref.metadata[key], key
    assert pruned.metadata["mean_weight_bits"] == pytest.approx(ref.metadata["mean_weight_bits"], rel=1e-6)
    # The RSS increase is relative to the full fit's RSS, which 20 frames nearly interpolate:
    # there the two Gram forms' rounding shows in it.
    rel = 1e-6 if L.shape[0] > 20 else 0.05
    assert pruned.metadata["pruned_mean_rss_increase"] == pytest.approx(ref.metadata["pruned_mean_rss_increase"],
                                                                       rel=rel, abs=1e-12)


def test_pruning_in_the_solves_keeps_a_fixed_cap(case):
    g, target, D, L, Y, full = case
    pruned = vitrail.recover_sparse(Y, L, g, D, mu=0.5)
    codes = pruned.codes()
    starts = codes["row_start"].astype(np.int64)
    masses = np.add.reduceat(codes["weight"].astype(np.float64), starts[:-1][np.diff(starts) > 0])
    assert masses.max() <= 0.5 and masses.max() > 0.45  # the cap binds, and holds after the refit
    assert pruned.metadata["mean_terms"] < 0.75 * vitrail.recover_sparse(Y, L, g, D, mu=0.5, prune=False).metadata["mean_terms"]


def test_caps_that_do_not_bind_prune_as_no_caps(case):
    """A cap above every row's mass changes no solve, and pruning refits such rows by the same
    downdates as uncapped ones: the same codes as mu unbounded (to a rounding step in rare rows)."""
    g, target, D, L, Y, full = case
    free = vitrail.recover_sparse(Y, L, g, D, mu="unbounded")
    slack = vitrail.recover_sparse(Y, L, g, D, mu=50.0)
    a, b = free.decode().band(), slack.decode().band()
    gap = np.abs(a - b).reshape(*a.shape[:3], -1).max(axis=3) / np.abs(a).max()
    assert (gap > 1e-3).mean() <= 0.005, (gap > 1e-3).mean()
    assert slack.metadata["mean_terms"] == pytest.approx(free.metadata["mean_terms"], rel=0.01)


def test_fewer_terms_no_relit_psnr_loss_and_a_smaller_file(case, tmp_path):
    g, target, D, L, Y, full = case
    compact = vitrail.recover_sparse(Y, L, g, D)  # the default: pruned
    assert compact.metadata["prune"] == 1 and full.metadata["prune"] == 0
    assert compact.metadata["mean_terms"] < 0.75 * full.metadata["mean_terms"]
    assert compact.metadata["pruned_mean_terms_before"] == pytest.approx(full.metadata["mean_terms"])
    lights = natural_lights(12, 4, seed=5)
    truth = target.ltm.relight_stack(lights)

    def psnr(ltm):
        out = ltm.relight_stack(lights)
        return np.mean([vitrail.psnr(out[i], truth[i]) for i in range(len(lights))])

    assert psnr(compact) >= psnr(full) - 0.5, (psnr(compact), psnr(full))
    # Pruning trades fine structure the data cannot confirm (measured here: -1.3 dB of T's SNR)
    # for a third of the terms; relit PSNR (above) is what it must keep.
    assert vitrail.snr(target.ltm, compact) >= vitrail.snr(target.ltm, full) - 1.5
    full.save(tmp_path / "full.exr")
    compact.save(tmp_path / "compact.exr")
    rf, rc = vitrail.storage_report(tmp_path / "full.exr"), vitrail.storage_report(tmp_path / "compact.exr")
    assert rc["file_bytes"] < 0.7 * rf["file_bytes"]
    assert rc["bytes_per_term"] < rf["bytes_per_term"]  # rounded (HALF) weights compress
    # The container's promise: a coded LTM within 1/8 of the float32 band at <= 0.5 dB relit
    # PSNR loss (above), dictionary and headers included (measured here: 0.111).
    assert rc["ratio"] <= 1 / 8, rc


def test_storage_report_agrees_with_the_file_and_the_band(case, tmp_path):
    g, target, D, L, Y, full = case
    path = tmp_path / "c.exr"
    full.save(path)
    r = vitrail.storage_report(path)
    assert r["file_bytes"] == os.path.getsize(path)
    assert r["band_bytes"] == full.band().nbytes == 24 * 24 * 3 * 81 * 4
    assert r["ratio"] == pytest.approx(r["file_bytes"] / r["band_bytes"])
    assert r["bytes_per_pixel"] == pytest.approx(r["file_bytes"] / 576)
    assert r["terms"] == len(full.codes()["weight"])
    assert r["terms_per_row"] == pytest.approx(full.metadata["mean_terms"])
    assert r["codes_bytes"] + r["dictionary_bytes"] + r["header_bytes"] <= r["file_bytes"]
    assert "B/pixel" in vitrail.format_storage_report(r)
    banded = tmp_path / "b.exr"
    full.decode().save(banded)
    rb = vitrail.storage_report(banded)
    assert rb["kind"] == "banded" and "terms" not in rb and rb["band_bytes"] == r["band_bytes"]
    dict_path = tmp_path / "d.exr"
    vitrail.save_dictionary_exr(D, str(dict_path))
    with pytest.raises(ValueError, match="not an LTM"):
        vitrail.storage_report(dict_path)


def test_significance_zero_never_fits_worse_than_the_solver(case):
    """Refitting the full support by NNLS can only lower each row's residual."""
    g, target, D, L, Y, full = case
    refit = vitrail.prune_codes(full, Y, L, significance=0.0, weight_bits=23)
    assert refit.metadata["mean_terms"] <= full.metadata["mean_terms"]
    P = Y.shape[0]
    obs = Y.reshape(P, -1, 3)
    res_full = ((full.relight_stack(L).reshape(P, -1, 3) - obs) ** 2).sum(axis=0)
    res_refit = ((refit.relight_stack(L).reshape(P, -1, 3) - obs) ** 2).sum(axis=0)
    assert (res_refit <= res_full * (1 + 1e-4) + 1e-9).all()


def test_max_terms_and_caps_are_honoured(case):
    g, target, D, L, Y, full = case
    capped = vitrail.recover_sparse(Y, L, g, D, mu=0.2, max_terms=3)
    codes = capped.codes()
    counts = np.diff(codes["row_start"].astype(np.int64))
    assert counts.max() <= 3
    starts = codes["row_start"][:-1].astype(np.int64)
    masses = np.where(counts > 0, np.add.reduceat(codes["weight"].astype(np.float64), np.minimum(starts, len(codes["weight"]) - 1)), 0)
    assert masses.max() <= 0.2 * (1 + 1e-3)  # the l1 cap of eq. (10) survives the refit
    assert (codes["weight"] > 0).all()


def test_weight_rounding_keeps_the_requested_mantissa(case):
    g, target, D, L, Y, full = case
    for bits in (0, 4, 7):
        r = vitrail.prune_codes_by_weight(full, weight_bits=bits)
        wt, ref = r.codes()["weight"], full.codes()["weight"]
        assert len(wt) == len(ref)
        assert (wt.view(np.uint32) & np.uint32((1 << (23 - bits)) - 1) == 0).all()
        assert (np.abs(wt / ref - 1) <= 2.0 ** -(bits + 1) * (1 + 1e-6)).all()


def test_top_k_by_weight_keeps_the_largest(case):
    g, target, D, L, Y, full = case
    top = vitrail.prune_codes_by_weight(full, max_terms=2)
    for r in range(0, 24 * 24 * 3, 97):
        _, w_full = row_terms(full, r)
        _, w_top = row_terms(top, r)
        assert sorted(w_top, reverse=True) == sorted(w_full, reverse=True)[:2]
    assert top.metadata["mean_terms"] <= 2


def test_missing_frames_are_left_out_not_propagated(case):
    g, target, D, L, Y, full = case
    Y2 = Y.copy()
    Y2[3, 4, 5, 1] = np.nan
    out = vitrail.prune_codes(full, Y2, L)
    assert np.isfinite(out.codes()["weight"]).all()
    assert np.isfinite(out.band()).all()


def test_bad_input_names_the_problem(case):
    g, target, D, L, Y, full = case
    with pytest.raises(ValueError, match="banded"):
        vitrail.prune_codes(full.decode(), Y, L)
    with pytest.raises(ValueError, match="weight_bits"):
        vitrail.prune_codes(full, Y, L, weight_bits=24)
    with pytest.raises(ValueError, match="significance"):
        vitrail.prune_codes(full, Y, L, significance=-1)
    with pytest.raises(ValueError, match="max_terms"):
        vitrail.prune_codes_by_weight(full, max_terms=-2)
    with pytest.raises(ValueError, match="illumination"):
        vitrail.prune_codes(full, Y, L[:10])
    with pytest.raises(ValueError, match="channel"):
        vitrail.prune_codes(full, Y[..., :1], L)
    with pytest.raises(vitrail.Cancelled):
        vitrail.prune_codes(full, Y, L, progress=lambda f: False)
    seen = []
    vitrail.recover_sparse(Y[:20], L[:20], g, D, progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(a <= b for a, b in zip(seen, seen[1:]))


def test_redundant_natural_light_keeps_every_term():
    """Sky frames repeat one scene: they resolve about a quarter of a window's directions, and a
    term they cannot see is cheap to remove only because it is unseen. Pruning then only refits
    and rounds (metadata pruned_elimination 0), and relighting by a light the skies never showed
    (a checkerboard) loses nothing; under the Gaussian patterns of `case` elimination runs."""
    n = 24
    g = vitrail.BandGeometry(camera_size=(n, n), light_size=(n, n), window=9)
    sample = sim.glass(g, channels=3, material="heterogeneous", seed=1)
    target = sim.glass(g, channels=3, material="heterogeneous", seed=2)
    D = vitrail.learn_dictionary(sample.ltm, atoms=48, shift=1, epsilon=0.02, seed=0, epochs=4)
    L, _ = sim.natural_illumination((n, n), 60, hdri="sunrise", hours=(7, 19), seed=3, samples=2)
    Y = sim.observe(target.ltm, L, noise=0.01, seed=4)
    full = vitrail.recover_sparse(Y, L, g, D, prune=False)
    compact = vitrail.recover_sparse(Y, L, g, D)
    assert compact.metadata["pruned_elimination"] == 0
    assert compact.metadata["pruned_resolved_directions"] < 0.5 * min(60, 81)
    assert compact.metadata["mean_terms"] >= 0.95 * full.metadata["mean_terms"]
    yy, xx = np.mgrid[0:n, 0:n]
    board = np.repeat((((yy // 3) + (xx // 3)) % 2).astype(np.float32)[..., None], 3, axis=2)
    truth = target.ltm.relight(board)
    assert vitrail.psnr(compact.relight(board), truth) >= vitrail.psnr(full.relight(board), truth) - 0.1


def test_controlled_patterns_run_the_elimination(case):
    g, target, D, L, Y, full = case
    pruned = vitrail.prune_codes(full, Y, L)
    assert pruned.metadata["pruned_elimination"] == 1
    assert pruned.metadata["pruned_resolved_directions"] == 60  # min(P, nu): every direction
    forced = vitrail.prune_codes(full, Y, L, min_resolved_fraction=2.0)  # demand more than exists
    assert forced.metadata["pruned_elimination"] == 0
    assert forced.metadata["mean_terms"] > pruned.metadata["mean_terms"]


@pytest.mark.parametrize("bits", [24, -2, "fast", True, 7.0])
def test_bad_weight_bits_are_named(case, bits):
    g, target, D, L, Y, full = case
    with pytest.raises(ValueError, match="weight_bits must be 'auto' or an int in \\[0, 23\\]"):
        vitrail.prune_codes(full, Y, L, weight_bits=bits)
