"""Algorithm 1 from Python: the positive-Lasso homotopy coder (against sklearn), the pooling of the
training set, learning, and the Dictionary type with its file format. Generated data only."""
from __future__ import annotations

import os

import numpy as np
import pytest

import vitrail


# ----------------------------------------------------------------------------- helpers


def random_atoms(rng, K, nu, density=0.3):
    """(K, nu) non-negative atoms of unit l2 norm (the paper's row convention)."""
    D = np.where(rng.random((K, nu)) < density, rng.random((K, nu)), 0.0)
    D[np.arange(K), rng.integers(0, nu, K)] += 0.5
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def blob_atoms(rng, w=9):
    """Eight compact non-negative blobs in w x w (Gaussians cut at 2 sigma), unit l2, (8, w*w)."""
    centres = [(2, 2), (2, 6), (6, 2), (6, 6), (4, 4), (1, 4), (4, 7), (7, 4)]
    ii, jj = np.mgrid[0:w, 0:w]
    atoms = []
    for cy, cx in centres:
        sy, sx = rng.uniform(0.6, 1.4, 2)
        r2 = ((ii - cy) / sy) ** 2 + ((jj - cx) / sx) ** 2
        a = np.where(r2 < 4, np.exp(-0.5 * r2), 0.0).ravel()
        atoms.append(a / np.linalg.norm(a))
    return np.array(atoms)


def blob_signals(rng, atoms, n):
    """Sparse non-negative combinations of 1-3 atoms plus tiny noise, (n, w, w) float32."""
    K, nu = atoms.shape
    w = int(round(np.sqrt(nu)))
    X = np.zeros((n, nu))
    for s in range(n):
        for k in rng.integers(0, K, rng.integers(1, 4)):
            X[s] += rng.uniform(0.2, 1.2) * atoms[k]
    X = np.maximum(X + rng.uniform(-0.001, 0.001, X.shape), 0)
    return X.reshape(n, w, w).astype(np.float32)


def uniform_ltm(ltf, camera=4, light=40):
    """An Ltm whose every pixel holds the same w x w LTF; on a light plane large enough that no
    window reaches its edge."""
    w = ltf.shape[0]
    g = vitrail.BandGeometry(camera_size=(camera, camera), light_size=(light, light), window=w)
    band = np.broadcast_to(ltf.astype(np.float32), (camera, camera, 1, w, w)).copy()
    return vitrail.Ltm.from_band(band, g)


def two_blobs(w=9):
    f = np.zeros((w, w), np.float32)
    f[1:3, 1:3] = 1.0  # 4 cells, brighter
    f[5:8, 5:8] = 0.5  # 9 cells: the larger component
    return f


def lasso_objective(D, b, a, lam):
    return 0.5 * np.sum((b - a @ D) ** 2) + lam * np.sum(a)


# ----------------------------------------------------------------------------- homotopy coder


def test_homotopy_meets_the_error_bound_and_is_optimal_at_its_lambda(rng):
    D = random_atoms(rng, 120, 49)
    for _ in range(10):
        b = rng.random(3) @ D[rng.integers(0, 120, 3)] + 0.02 * rng.random(49)
        eps = 0.1 * np.linalg.norm(b)
        a, rep = vitrail.lasso_homotopy(D, b, epsilon=eps)
        assert rep["info"] == "success" and rep["stop"] == "epsilon"
        assert np.all(a >= 0)
        r = b - a @ D
        assert np.linalg.norm(r) <= eps * (1 + 1e-9)
        assert np.linalg.norm(r) == pytest.approx(eps, rel=1e-8)  # min ||a||_1 sits on the bound
        # Positive-Lasso optimality at the final lambda: c = D r equals lambda on the support,
        # and is at most lambda elsewhere.
        lam, c = rep["lambda"], D @ r
        on = a > 0
        assert np.allclose(c[on], lam, rtol=1e-8, atol=1e-12)
        assert np.all(c[~on] <= lam * (1 + 1e-8))
        assert rep["kkt_violation"] < 1e-9


def test_homotopy_matches_sklearn_positive_lasso(rng):
    sklearn_linear = pytest.importorskip("sklearn.linear_model")
    K, nu = 60, 36
    D = random_atoms(rng, K, nu, density=0.4)
    for _ in range(5):
        b = rng.random(nu)
        lam0 = np.max(D @ b)
        lam = rng.uniform(0.02, 0.3) * lam0
        a, rep = vitrail.lasso_homotopy(D, b, lambda_=lam)
        assert rep["stop"] == "lambda" and rep["lambda"] == pytest.approx(lam)
        # sklearn minimises 1/(2 n) ||y - X w||^2 + alpha ||w||_1 with n = nu samples.
        sk = sklearn_linear.Lasso(alpha=lam / nu, positive=True, fit_intercept=False, tol=1e-14, max_iter=200000)
        sk.fit(D.T, b)
        ours, theirs = lasso_objective(D, b, a, lam), lasso_objective(D, b, sk.coef_, lam)
        assert ours <= theirs + 1e-10 * max(1.0, abs(theirs))
        assert ours == pytest.approx(theirs, rel=1e-8, abs=1e-12)
    # The epsilon stop is the penalised solution at the lambda it reports.
    b = rng.random(4) @ D[rng.integers(0, K, 4)] + 0.05 * rng.random(nu)
    a, rep = vitrail.lasso_homotopy(D, b, epsilon=0.1 * np.linalg.norm(b))
    assert rep["stop"] == "epsilon" and rep["lambda"] > 0
    sk = sklearn_linear.Lasso(alpha=rep["lambda"] / nu, positive=True, fit_intercept=False, tol=1e-14,
                              max_iter=200000).fit(D.T, b)
    assert lasso_objective(D, b, a, rep["lambda"]) == pytest.approx(
        lasso_objective(D, b, sk.coef_, rep["lambda"]), rel=1e-8)


def test_homotopy_caps_the_nonzeros(rng):
    D = random_atoms(rng, 200, 81, density=0.2)
    b = rng.random(81)
    a, rep = vitrail.lasso_homotopy(D, b, max_nonzeros=5)
    assert rep["stop"] == "max-nonzeros"
    assert np.count_nonzero(a) == 5
    assert rep["kkt_violation"] < 1e-9
    with pytest.raises(ValueError):
        vitrail.lasso_homotopy(D, b[:10])


# ----------------------------------------------------------------------------- training set


def test_training_set_keeps_the_largest_component_with_every_lossless_shift():
    ltm = uniform_ltm(two_blobs())
    X, support = vitrail.training_set(ltm, shift=2)
    assert support == 3
    # The 3x3 blob at rows/cols 5..7 moves by dy, dx in [-2, 1] (+2 would push it out): 16 copies.
    assert X.shape == (16 * 16, 9, 9)
    comp = np.zeros((9, 9), np.float32)
    comp[5:8, 5:8] = 0.5
    comp /= np.linalg.norm(comp)
    expected = [np.roll(np.roll(comp, dy, 0), dx, 1) for dy in range(-2, 2) for dx in range(-2, 2)]
    for p in range(16):
        got = X[16 * p:16 * (p + 1)]
        np.testing.assert_allclose(got, np.array(expected), atol=1e-6)
    # No mass left the window, every vector has unit l2 norm, the small blob is gone.
    np.testing.assert_allclose(X.reshape(len(X), -1).sum(axis=1), comp.sum(), rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(X.reshape(len(X), -1), axis=1), 1.0, rtol=1e-5)
    assert np.all(X[:, 1:3, 1:3] == 0)
    X0, _ = vitrail.training_set(ltm, shift=0)
    assert X0.shape == (16, 9, 9)


def test_training_set_threshold_and_connectivity():
    f = np.zeros((9, 9), np.float32)
    f[4, 4] = 1.0
    f[4, 5] = 0.3
    f[4, 6] = 0.1  # below 0.25 of the peak: zeroed, and it cuts the chain
    f[4, 7] = 0.9
    f[3, 3] = 0.26  # diagonal neighbour of the peak
    ltm = uniform_ltm(f)
    X8, _ = vitrail.training_set(ltm, shift=0, threshold=0.25)
    X4, _ = vitrail.training_set(ltm, shift=0, threshold=0.25, connectivity=4)
    assert np.count_nonzero(X8[0]) == 3 and X8[0, 3, 3] > 0 and X8[0, 4, 6] == 0 and X8[0, 4, 7] == 0
    assert np.count_nonzero(X4[0]) == 2 and X4[0, 3, 3] == 0
    Xlow, _ = vitrail.training_set(ltm, shift=0, threshold=0.05, connectivity=4)
    assert np.count_nonzero(Xlow[0]) == 4
    with pytest.raises(ValueError):
        vitrail.training_set(ltm, threshold=1.5)
    with pytest.raises(ValueError):
        vitrail.training_set(ltm, connectivity=6)


def test_training_set_subsamples_reproducibly_and_checks_its_inputs():
    ltm = uniform_ltm(two_blobs())
    a, _ = vitrail.training_set(ltm, shift=2, max_training=40, seed=1)
    b, _ = vitrail.training_set(ltm, shift=2, max_training=40, seed=1)
    c, _ = vitrail.training_set(ltm, shift=2, max_training=40, seed=2)
    assert a.shape == (40, 9, 9)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    other = uniform_ltm(np.ones((7, 7), np.float32))
    with pytest.raises(ValueError, match="window"):
        vitrail.training_set([ltm, other])
    with pytest.raises(TypeError):
        vitrail.training_set([ltm, "not an ltm"])
    with pytest.raises(ValueError):
        vitrail.training_set([])


# ----------------------------------------------------------------------------- learning


@pytest.mark.parametrize("batch_size", [0, 256], ids=["full-batch", "mini-batch"])
def test_learning_recovers_known_atoms_up_to_permutation(rng, batch_size):
    truth = blob_atoms(rng)
    X = blob_signals(rng, truth, 3000)
    d = vitrail.learn_dictionary(X, atoms=8, epsilon=0.02, batch_size=batch_size, epochs=30, tolerance=1e-5, seed=3)
    learned = d.atoms.reshape(8, -1).astype(np.float64)
    learned /= np.linalg.norm(learned, axis=1, keepdims=True)
    cos = truth @ learned.T
    assert np.all(cos.max(axis=1) > 0.95), cos.max(axis=1)


def test_full_batch_history_never_increases_under_the_update(rng):
    X = blob_signals(rng, blob_atoms(rng), 600)
    d = vitrail.learn_dictionary(X, atoms=12, batch_size=0, epochs=6, tolerance=0.0)
    assert len(d.history) == 6
    for h in d.history:
        assert h["updated"] <= h["objective"] + 1e-12
        assert h["samples"] == 600 and h["nonzeros"] > 0
    assert d.metadata["schedule"] == "full-batch"


def test_learning_from_ltms_gives_unit_mass_atoms_and_provenance(rng):
    w, side = 7, 20
    ii, jj = np.mgrid[0:w, 0:w]
    s = rng.uniform(0.6, 1.2, (side, side, 2))[..., None, None]
    cy, cx = (3 + rng.uniform(-0.5, 0.5, (2, side, side, 2)))[..., None, None]
    r2 = ((ii - cy) ** 2 + (jj - cx) ** 2) / s ** 2
    band = np.where(r2 < 6, np.exp(-0.5 * r2), 0).astype(np.float32)
    # Shifted onto a larger light plane, so that no window has structural zeros.
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(side + 10, side + 10), window=w,
                             affine=(1.0, 0.0, 5.0, 0.0, 1.0, 5.0))
    ltm = vitrail.Ltm.from_band(band, g)
    seen = []
    d = vitrail.learn_dictionary([ltm, ltm], atoms=24, shift=1, material="test glass", epochs=3, batch_size=512,
                                 progress=lambda f: seen.append(f))
    assert isinstance(d, vitrail.Dictionary) and len(d) == d.size == 24 and d.window == w
    A = d.atoms
    assert A.shape == (24, w, w) and A.dtype == np.float32 and not A.flags.writeable
    assert np.all(A >= 0)
    np.testing.assert_allclose(A.reshape(24, -1).sum(axis=1), 1.0, rtol=1e-5)
    md = d.metadata
    for key in ("material", "atoms", "window", "support", "shift", "training_size", "snr_db", "residual",
                "mean_nonzeros", "iterations", "epochs", "library_version", "epsilon"):
        assert key in md, key
    assert md["material"] == "test glass" and md["shift"] == 1 and md["atoms"] == 24
    assert md["library_version"] == vitrail.__version__
    assert md["training_ltfs"] == 2 * side * side * 2
    assert seen and seen[-1] == 1.0 and seen == sorted(seen)
    assert [h["epoch"] for h in d.history] == list(range(1, len(d.history) + 1))
    assert "Dictionary(atoms=24" in repr(d)


def test_encode_decode_and_refit(rng):
    truth = blob_atoms(rng)
    X = blob_signals(rng, truth, 500)
    d = vitrail.Dictionary.from_atoms(truth.reshape(8, 9, 9))
    codes, info = d.encode(X, epsilon=0.05, return_info=True)
    assert codes.shape == (500, 8) and codes.dtype == np.float32 and np.all(codes >= 0)
    rec = d.decode(codes)
    np.testing.assert_allclose(rec, np.einsum("nk,kij->nij", codes, d.atoms), rtol=1e-5, atol=1e-7)
    res = np.linalg.norm((X - rec).reshape(500, -1), axis=1)
    norms = np.linalg.norm(X.reshape(500, -1), axis=1)
    np.testing.assert_allclose(res, info["residual"], rtol=1e-4, atol=1e-6)
    assert np.all(res <= 0.05 * norms * (1 + 1e-4))
    # Unit-mass atoms: ||alpha||_1 is the reconstruction's total mass.
    np.testing.assert_allclose(codes.sum(axis=1), rec.reshape(500, -1).sum(axis=1), rtol=1e-4)
    assert set(info["stop"]) <= {"epsilon", "zero"}
    # Capped codes; the refit keeps the support (or a subset) and lowers the residual.
    capped = d.encode(X, epsilon=0.0, max_nonzeros=1)
    refit = d.encode(X, epsilon=0.0, max_nonzeros=1, refit=True)
    assert np.all(np.count_nonzero(capped, axis=1) <= 1)
    assert np.all((refit > 0) <= (capped > 0))
    err = lambda c: np.linalg.norm((X - d.decode(c)).reshape(500, -1), axis=1)  # noqa: E731
    assert np.all(err(refit) <= err(capped) + 1e-6)
    with pytest.raises(ValueError):
        d.encode(np.zeros((3, 5, 5), np.float32))


def test_learning_can_be_cancelled_and_checks_its_arguments(rng):
    X = blob_signals(rng, blob_atoms(rng), 400)
    with pytest.raises(vitrail.Cancelled):
        vitrail.learn_dictionary(X, atoms=8, batch_size=50, progress=lambda f: False)

    def boom(f):
        raise KeyError("from the callback")

    with pytest.raises(KeyError):
        vitrail.learn_dictionary(X, atoms=8, batch_size=50, progress=boom)
    with pytest.raises(ValueError):
        vitrail.learn_dictionary(X, atoms=8, epsilon=1.5)
    with pytest.raises(ValueError):
        vitrail.learn_dictionary(X, atoms=0)
    with pytest.raises(ValueError):
        vitrail.learn_dictionary(np.zeros((10, 9, 9), np.float32), atoms=4)  # nothing to learn from
    with pytest.raises(TypeError):
        vitrail.learn_dictionary("glass.exr")


# ----------------------------------------------------------------------------- Dictionary type and files


def test_from_atoms_normalises_and_names_bad_atoms():
    atoms = np.zeros((3, 3, 3), np.float32)
    atoms[0, 1, 1] = 2.0
    atoms[1] = 1.0
    atoms[2, 0, 0] = 0.25
    d = vitrail.Dictionary.from_atoms(atoms, material="glass")
    np.testing.assert_allclose(d.atoms.reshape(3, -1).sum(axis=1), 1.0, rtol=1e-6)
    assert d.atoms[0, 1, 1] == 1.0 and d.metadata["material"] == "glass"
    for index, bad in ((1, -1.0), (2, np.nan), (0, np.inf)):
        a = atoms.copy()
        a[index, 2, 2] = bad
        with pytest.raises(ValueError, match=f"atom {index}"):
            vitrail.Dictionary.from_atoms(a)
    a = atoms.copy()
    a[2] = 0
    with pytest.raises(ValueError, match="atom 2"):
        vitrail.Dictionary.from_atoms(a)
    with pytest.raises(ValueError):
        vitrail.Dictionary.from_atoms(np.ones((2, 4, 4), np.float32))  # even window
    with pytest.raises(ValueError):
        vitrail.Dictionary.from_atoms(np.ones((2, 9), np.float32))


def test_save_load_round_trip_is_bit_exact(rng, tmp_path):
    X = blob_signals(rng, blob_atoms(rng), 300)
    d = vitrail.learn_dictionary(X, atoms=9, batch_size=0, epochs=3, material="round trip")
    d.set_metadata("note", "ünïcode and \x00 bytes")
    path = str(tmp_path / "glass.vtd")
    d.save(path)
    e = vitrail.load_dictionary(path)
    assert e == d
    assert np.array_equal(d.atoms.view(np.uint32), e.atoms.view(np.uint32))
    assert e.metadata == d.metadata and e.history == d.history
    vitrail.save_dictionary(e, path)
    assert vitrail.load_dictionary(path) == d
    # from_atoms keeps atoms already of unit mass bit for bit.
    f = vitrail.Dictionary.from_atoms(np.array(d.atoms))
    assert np.array_equal(f.atoms.view(np.uint32), d.atoms.view(np.uint32))


def test_corrupt_truncated_and_foreign_files_raise_format_error(tmp_path):
    d = vitrail.Dictionary.from_atoms(np.full((4, 5, 5), 0.1, np.float32), material="glass")
    path = tmp_path / "d.vtd"
    d.save(str(path))
    data = path.read_bytes()
    bad = {
        "truncated-header": data[:12],
        "truncated-body": data[: len(data) // 2],
        "truncated-checksum": data[:-3],
        "wrong-magic": b"NOTADICT" + data[8:],
        "bit-flip": data[:-20] + bytes([data[-20] ^ 0x04]) + data[-19:],
        "future-version": data[:8] + bytes([9, 0, 0, 0]) + data[12:],
        "empty": b"",
    }
    for name, content in bad.items():
        p = tmp_path / f"{name}.vtd"
        p.write_bytes(content)
        with pytest.raises(vitrail.FormatError, match=str(p).replace("\\", "\\\\")):
            vitrail.load_dictionary(str(p))
    with pytest.raises(OSError):
        vitrail.load_dictionary(str(tmp_path / "missing.vtd"))
    with pytest.raises(OSError):
        d.save(os.path.join(str(tmp_path), "no-such-dir", "d.vtd"))


def test_progress_error_on_the_final_report_propagates():
    """A callback that raises on its last report (1.0) must not be swallowed."""
    import vitrail.simulate as sim
    g = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=9)
    ltm = sim.glass(g, channels=1, seed=1).ltm

    def cb(f):
        if f >= 1.0:
            raise RuntimeError("boom at the end")

    with pytest.raises(RuntimeError, match="boom at the end"):
        vitrail.learn_dictionary(ltm, atoms=8, epochs=1, progress=cb)
