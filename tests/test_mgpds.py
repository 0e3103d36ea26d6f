"""Multi-GPDS and Multi-GP: gradients, a bound that never decreases, recovery of data drawn from
the model, and the method contract."""
import numpy as np
import pytest

from mocapfill import methods
from mocapfill.errors import MethodError
from mocapfill.methods.gpfactor import GPDSPrior, TimeGPPrior, collapsed_objective

from test_gp import fd, rel_err


def model_data(seed=0, N=20, T=30, D=6, K=3, noise=0.05):
    """Data from the model's own generative process: smooth factors (a GP in time, sampled),
    Gaussian loadings, Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    Kt = np.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 0.1 ** 2) + 1e-8 * np.eye(T)
    F = np.einsum("ts,sdk->tdk", np.linalg.cholesky(Kt), rng.normal(size=(T, D, K)))
    W = rng.normal(size=(N, K))
    clean = np.einsum("nk,tdk->ntd", W, F)
    return clean, clean + noise * rng.normal(size=clean.shape), rng


@pytest.mark.parametrize("prior_class, Q", [(GPDSPrior, 1), (GPDSPrior, 2), (TimeGPPrior, 1)])
def test_collapsed_objective_gradient(prior_class, Q):
    """Every analytic gradient of the hyper-parameter objective (eq. 6.44) against central
    finite differences at random points."""
    rng = np.random.default_rng(7)
    T, D, M = 12, 4, 5
    t = np.linspace(0, 1, T)
    F = rng.normal(size=(T, D))
    prior = prior_class(t, M, Q, F, rng)
    theta = prior.pack() + 0.1 * rng.normal(size=prior.pack().shape)
    value, grad = collapsed_objective(prior, theta, 1.7, F)
    numeric = fd(lambda x: collapsed_objective(prior, x, 1.7, F, want_grad=False)[0], theta, eps=1e-6)
    assert rel_err(grad, numeric) < 1e-5, rel_err(grad, numeric)


def fd4(f, x, h):
    """Fourth-order central differences: truncation O(h^4), so h can be large enough that the
    objective's round-off (values of 1e6 nats) does not swamp the difference."""
    g = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * h)
    return g


@pytest.mark.parametrize("prior_class", [GPDSPrior, TimeGPPrior])
@pytest.mark.parametrize("eta", [1e3, 1e4])
def test_collapsed_objective_gradient_where_the_direct_form_fails(prior_class, eta):
    """At the thesis's size (T = 70, M = 20) and the factor precisions real recordings reach
    (eta 1e3..2e4 on HDM05), K_MM and K_MM + eta Psi2 are ill-conditioned. The direct form of
    eq. 6.44 fails here with relative errors of 6e3 and 5e5 (GPDS) and 3e-4 (Multi-GP at eta
    1e4); the whitened form must still agree with finite differences."""
    rng = np.random.default_rng(0)
    T, D, M = 70, 30, 20
    t = np.linspace(0, 1, T)
    F = np.sin(2 * np.pi * t[:, None] * rng.uniform(0.5, 1.5, D) + rng.uniform(0, 6, D)) + 0.02 * rng.normal(size=(T, D))
    prior = prior_class(t, M, 1, F, np.random.default_rng(5))
    theta = prior.pack()
    value, grad = collapsed_objective(prior, theta, eta, F)
    numeric = fd4(lambda x: collapsed_objective(prior, x, eta, F, want_grad=False)[0], theta, 1e-3)
    assert rel_err(grad, numeric) < 1e-5, rel_err(grad, numeric)


@pytest.mark.parametrize("name", ["mgpds", "multigp"])
def test_whitened_inducing_posterior_is_eqs_6_29_to_6_35(name):
    """q(u), <phi>, <phi^T phi> and KL(q(u) || p(u)) as the model keeps them (whitened) against
    the textbook forms with explicit inverses, on a small well-conditioned problem."""
    clean, Y, rng = model_data(2)
    Y[rng.random(Y.shape) < 0.4] = np.nan
    model = methods.get(name)(n_factors=3, n_inducing=6)
    s = model._init(Y, np.random.default_rng(0))
    for _ in range(2):
        for step in (model._update_w, model._update_f, model._update_u, model._update_precisions):
            step(s)
    model._update_u(s)  # at the current eta
    F3 = s.mf.reshape(s.T, s.D, s.K)
    fphi = s.fphi = model._f_minus_phi(s)
    for j in range(s.K):
        psi0, psi1, psi2, Kmm, kl, _ = s.stats[j]
        eta = s.eta[j]
        A = np.linalg.inv(Kmm + eta * psi2)
        S_u = Kmm @ A @ Kmm                                   # eq. 6.30
        mu_u = eta * Kmm @ A @ psi1.T @ F3[:, :, j]           # eq. 6.31 (ERRATA)
        L = np.linalg.inv(s.white[j][0])  # whiten keeps L^-1
        np.testing.assert_allclose(L @ s.u_cov[j] @ L.T, S_u, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(L @ s.u_mean[j], mu_u, rtol=1e-7, atol=1e-10)
        Kinv = np.linalg.inv(Kmm)
        np.testing.assert_allclose(s.mphi[:, :, j], psi1 @ Kinv @ mu_u, rtol=1e-7, atol=1e-10)  # eq. 6.32
        KpK = Kinv @ psi2 @ Kinv
        phiphi = s.D * (psi0 - np.sum(Kinv * psi2) + np.sum(KpK * S_u)) + np.sum(mu_u * (KpK @ mu_u))
        ff = (s.mf[:, j] ** 2).sum() + s.var_f[:, j].sum()
        cross = np.sum(s.mf[:, j] * s.mphi[:, :, j].ravel())
        assert fphi[j] == pytest.approx(ff - 2 * cross + phiphi, rel=1e-9)
    # KL(q(u) || p(u)) of all factors: the bound's factor part less what does not involve u
    kl_u = 0.0
    for j in range(s.K):
        psi0, psi1, psi2, Kmm, kl, _ = s.stats[j]
        L = np.linalg.inv(s.white[j][0])  # whiten keeps L^-1
        S_u, mu_u, Kinv = L @ s.u_cov[j] @ L.T, L @ s.u_mean[j], np.linalg.inv(Kmm)
        kl_u += 0.5 * (s.D * (np.sum(Kinv * S_u) - s.M + np.linalg.slogdet(Kmm)[1] - np.linalg.slogdet(S_u)[1])
                       + np.sum(mu_u * (Kinv @ mu_u))) + kl
    from scipy.special import digamma
    e_ln_eta = digamma(s.eta_shape) - np.log(s.eta_rate)
    rest = np.sum(s.T * s.D / 2 * e_ln_eta - s.eta * s.fphi / 2) + 0.5 * s.logdet_f.sum() \
        + model._gamma_terms(s.eta_shape, s.eta_rate, s.eta)
    assert model._bound_factors(s) == pytest.approx(rest - kl_u, rel=1e-10, abs=1e-6)


@pytest.mark.parametrize("init", ["pca", "random"])
@pytest.mark.parametrize("name", ["mgpds", "multigp"])
def test_bound_never_decreases(name, init):
    """After every closed-form update and every hyper-parameter round the variational bound is
    at least what it was (to round-off), from either start."""
    clean, Y, rng = model_data(1)
    Y[rng.random(Y.shape) < 0.5] = np.nan
    model = methods.get(name)(n_factors=5, max_iter=15, n_freq=3, init=init)
    values = []

    def monitor(step, state):
        model._refresh(state)
        values.append(model.bound(state))

    model._fit(Y, np.random.default_rng(0), None, monitor=monitor)
    steps = np.diff(values)
    assert steps.min() > -1e-8 * np.abs(values).max(), steps.min()
    assert values[-1] > values[0]


@pytest.mark.parametrize("name", ["mgpds", "multigp", "ssgp"])
def test_a_hyper_parameter_round_that_lowers_the_bound_is_undone(name):
    """Force every round's hyper-parameters to an extreme (as L-BFGS reached on HDM05 segments,
    where round-off in an ill-conditioned K_MM made the bound fall by 6e5): the round must be
    undone and the bound must never fall; without the forcing nothing is undone."""
    clean, Y, rng = model_data(1)
    Y[rng.random(Y.shape) < 0.5] = np.nan
    kwargs = dict(n_factors=5, max_iter=12, n_freq=3, n_inducing=5)
    honest = methods.get(name)(**kwargs).fit(Y, np.random.default_rng(0))
    assert honest.info["hyper_rounds_undone"] == 0
    model = methods.get(name)(**kwargs)

    def extreme(s):
        for j, prior in enumerate(s.priors):
            theta = prior.pack()
            theta[:4] = 11.5  # log variances and length-scales near the box's edge
            prior.set(theta)
            model._set_statistics(s, j)

    model._optimise_hyper = extreme
    forced = model.fit(Y, np.random.default_rng(0))
    trace = np.array(forced.trace)
    assert forced.info["hyper_rounds_undone"] >= 1
    assert np.diff(trace).min() > -1e-8 * np.abs(trace).max()
    if name == "mgpds":
        # in the GPDS prior the forcing leaves K_MM ~ 1e5 x ones + 1e-6 I (condition 5e11), where
        # the bound means nothing: on one VM round-off read it as higher, the round was kept and
        # the bound then fell by 4e3. Undone whatever the bound reads
        rises = iter(range(10 ** 6))
        model.bound = lambda s: float(next(rises))
        assert model.fit(Y, np.random.default_rng(0)).info["hyper_rounds_undone"] >= 1


def test_bound_never_decreases_on_real_data():
    from mocapfill import formats, masking, pipeline
    from conftest import fixture
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    m = masking.removal_mask(rec.values, rec.unit_groups("marker"), 0.5, np.random.default_rng(0), segment_frames=40)
    seqs = pipeline.build_sequences([rec], [np.where(m, np.nan, rec.values)],
                                    pipeline.Processing(segment_seconds=40 / 120, overlap=0.5))
    model = methods.get("mgpds")(n_factors=6, max_iter=8, n_freq=4)
    values = []

    def monitor(step, state):
        model._refresh(state)
        values.append(model.bound(state))

    model._fit(seqs.Y, np.random.default_rng(0), None, monitor=monitor)
    assert np.diff(values).min() > -1e-8 * np.abs(values).max()


@pytest.mark.parametrize("init", ["pca", "random"])
@pytest.mark.parametrize("name", ["mgpds", "multigp"])
def test_recovery_of_data_from_the_model(name, init):
    """Half the entries missing: the fill is close to the noise level and far below svt, from
    either start."""
    clean, Y, rng = model_data(2)
    damaged = Y.copy()
    hidden = rng.random(Y.shape) < 0.5
    damaged[hidden] = np.nan
    c = methods.get(name)(n_factors=6, max_iter=60, init=init).fit(damaged, np.random.default_rng(0))
    err = np.sqrt(np.mean((c.mean - clean)[hidden] ** 2))
    svt = methods.get("svt")().fit(damaged, np.random.default_rng(0)).mean
    err_svt = np.sqrt(np.mean((svt - clean)[hidden] ** 2))
    assert err < 2.5 * 0.05 and err < err_svt / 2, (err, err_svt)
    assert np.isfinite(c.variance).all() and (c.variance[hidden] > 0).all()
    assert (np.diff(c.trace) > -1e-8 * np.abs(c.trace).max()).all()


def test_equal_seeds_equal_fits_and_errors():
    clean, Y, rng = model_data(3, N=8, T=12, D=3)
    Y[rng.random(Y.shape) < 0.3] = np.nan
    a = methods.get("mgpds")(n_factors=4, max_iter=6).fit(Y, np.random.default_rng(5))
    b = methods.get("mgpds")(n_factors=4, max_iter=6).fit(Y, np.random.default_rng(5))
    np.testing.assert_array_equal(a.mean, b.mean)
    # a random start is the seed's too, and another start than the singular vectors
    r1, r2 = (methods.get("mgpds")(n_factors=4, max_iter=6, init="random").fit(Y, np.random.default_rng(5))
              for _ in range(2))
    np.testing.assert_array_equal(r1.mean, r2.mean)
    assert not np.allclose(r1.mean, a.mean)
    with pytest.raises(MethodError, match="too short"):
        methods.get("mgpds")().fit(np.zeros((2, 2, 3)), np.random.default_rng(0))
    with pytest.raises(MethodError, match="n_inducing"):
        methods.get("mgpds")(n_inducing=12).fit(np.zeros((2, 12, 3)), np.random.default_rng(0))
    with pytest.raises(MethodError, match="n_factors"):
        methods.get("multigp")(n_factors=40).fit(np.zeros((2, 12, 3)), np.random.default_rng(0))


def test_vbmc_recovers_a_low_rank_matrix_and_its_rank():
    """VBMC (the same skeleton, spherical ARD priors): rank 3 in 10 initial factors, half missing,
    noise 0.05: the fill is below the noise level, the ARD keeps 3 columns, the bound never
    decreases, and it beats svt. The rank is the converged posterior's (stop="bound"): the fill
    stops improving before the ARD has pruned the last spare column."""
    rng = np.random.default_rng(1)
    clean = (rng.normal(size=(40, 3)) @ rng.normal(size=(3, 300))).reshape(40, 30, 10)
    Y = clean + 0.05 * rng.normal(size=clean.shape)
    hidden = rng.random(Y.shape) < 0.5
    Y[hidden] = np.nan
    model = methods.get("vbmc")(n_factors=10, max_iter=100, stop="bound")
    values = []

    def monitor(step, state):
        model._refresh(state)
        values.append(model.bound(state))

    c = model._fit(Y, np.random.default_rng(0), None, monitor=monitor)
    assert np.diff(values).min() > -1e-8 * np.abs(values).max()
    err = np.sqrt(np.mean((c.mean - clean)[hidden] ** 2))
    svt = methods.get("svt")().fit(Y, np.random.default_rng(0)).mean
    assert err < 0.05 and err < np.sqrt(np.mean((svt - clean)[hidden] ** 2)) / 2
    assert c.info["effective_rank"] == 3


def test_batched_posteriors_match_dense_inverses():
    """_solve_batch (packed precisions, chunks, two threads, rows sharing a precision) against
    np.linalg.inv one matrix at a time; and the packed helpers against their full forms."""
    from mocapfill.methods.spd import CHUNK
    from mocapfill.methods.spd import solve_batch as _solve_batch
    from mocapfill.methods.packed import inner_weights, packed_second_moments, unpack, upper_positions
    rng = np.random.default_rng(3)
    K, distinct = 6, 2 * CHUNK + 7
    A = rng.normal(size=(distinct, K, K + 2))
    full = A @ A.transpose(0, 2, 1)
    packed = full.reshape(distinct, K * K)[:, upper_positions(K)]
    np.testing.assert_array_equal(unpack(packed, K), full)
    B = rng.normal(size=(distinct, K, K))
    other = B @ B.transpose(0, 2, 1)
    assert np.isclose(np.sum(full * other),
                      np.sum(packed * other.reshape(distinct, -1)[:, upper_positions(K)] * inner_weights(K)))
    scale, diagonal = 0.7, rng.uniform(0.5, 2.0, K)
    prec = scale * full + np.diag(diagonal)
    inverse = rng.integers(0, distinct, size=3 * distinct)
    inverse[:distinct] = np.arange(distinct)
    rhs = rng.normal(size=(len(inverse), K))
    cov = np.linalg.inv(prec)[inverse]
    mean = np.einsum("xij,xj->xi", cov, rhs)
    logdet = -np.linalg.slogdet(prec)[1][inverse]
    variances = np.einsum("xii->xi", cov)
    for packed_out in (False, True):
        out = _solve_batch(packed, rhs, K, scale, diagonal, inverse=inverse, packed_out=packed_out)
        np.testing.assert_allclose(out[0], variances if packed_out else cov, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out[1], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out[2], logdet, rtol=1e-9, atol=1e-12)
        if packed_out:
            np.testing.assert_allclose(out[3], packed_second_moments(mean, cov), rtol=1e-9, atol=1e-12)
    # one row per precision (the second moments made in the factorising pass)
    cov_all, mean_all, logdet_all = _solve_batch(packed, rhs[:distinct], K, scale, diagonal)
    np.testing.assert_allclose(cov_all, np.linalg.inv(prec), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mean_all, np.linalg.solve(prec, rhs[:distinct, :, None])[..., 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(logdet_all, -np.linalg.slogdet(prec)[1], rtol=1e-9, atol=1e-12)
    var_all, mean_all, logdet_all, second_all = _solve_batch(packed, rhs[:distinct], K, scale, diagonal, packed_out=True)
    np.testing.assert_allclose(var_all, np.einsum("xii->xi", np.linalg.inv(prec)), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(second_all, packed_second_moments(mean_all, np.linalg.inv(prec)), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(logdet_all, -np.linalg.slogdet(prec)[1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("use_lapack", [True, False])
def test_spd_factor_solve_invert_against_dense(use_lapack):
    """spd.py's in-place Cholesky solve and inverse (the ctypes LAPACK loop and numpy's stand-in)
    against numpy, with rows of right-hand sides shared, a matrix owning no rows, only the upper
    triangles read (garbage below), and a clear error for a matrix that is not positive definite."""
    from mocapfill.methods import spd
    if use_lapack:
        assert spd.lapack_available()  # SciPy's cython_lapack pointers: the fast path is the one CI tests
    rng = np.random.default_rng(8)
    n, K = 9, 7
    A = rng.normal(size=(n, K, K + 3))
    prec = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(K)
    counts = np.array([1, 3, 0, 2, 1, 1, 4, 1, 2])
    starts = np.cumsum(counts) - counts
    rhs = rng.normal(size=(counts.sum(), K))
    mats = np.triu(prec) + np.tril(rng.normal(size=(n, K, K)), -1)  # the strict lower triangles unread
    solved = rhs.copy()
    logdet = spd.factor_solve_invert(mats, solved, starts, counts, use_lapack=use_lapack)
    inv = np.linalg.inv(prec)
    np.testing.assert_allclose(np.triu(mats), np.triu(inv), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(prec)[1], rtol=1e-12)
    owner = np.repeat(np.arange(n), counts)
    np.testing.assert_allclose(solved, np.einsum("xij,xj->xi", inv[owner], rhs), rtol=1e-10, atol=1e-12)
    bad = prec.copy()
    bad[4] -= 2 * np.linalg.eigvalsh(bad[4]).max() * np.eye(K)
    with pytest.raises(np.linalg.LinAlgError):
        spd.factor_solve_invert(bad, rhs.copy(), starts, counts, use_lapack=use_lapack)


@pytest.mark.parametrize("use_lapack", [True, False])
def test_spd_invert_against_dense(use_lapack):
    """spd.invert (the LDS chain's inverse): both triangles of the inverse from the upper one
    (garbage below), the log-determinants, and a clear error for a matrix not positive definite."""
    from mocapfill.methods import spd
    rng = np.random.default_rng(9)
    A = rng.normal(size=(5, 12, 15))
    prec = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(12)
    mats = np.triu(prec) + np.tril(rng.normal(size=prec.shape), -1)
    into = mats.copy()
    logdet = spd.invert(mats, use_lapack=use_lapack)
    np.testing.assert_allclose(mats, np.linalg.inv(prec), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(prec)[1], rtol=1e-12)
    out = np.full_like(into, np.nan)  # with out: the inverse there, the same numbers
    np.testing.assert_array_equal(spd.invert(into, use_lapack=use_lapack, out=out), logdet)
    np.testing.assert_array_equal(out, mats)
    if use_lapack:  # the chain's loop refuses a step outside its array
        with pytest.raises(IndexError):
            spd.StepInverse(into, out[None])(1)
    bad = prec.copy()
    bad[3] -= 2 * np.linalg.eigvalsh(bad[3]).max() * np.eye(12)
    with pytest.raises(np.linalg.LinAlgError):
        spd.invert(bad, use_lapack=use_lapack)


@pytest.mark.parametrize("use_lapack", [True, False])
def test_spd_gaussian_moments_against_dense(use_lapack):
    """spd.gaussian_moments (one pass per matrix: unpack, shift, factor, solve, invert, outer
    products, repack) against numpy: rows sharing a precision, a precision owning no row, rows
    written out of order, and a clear error for a matrix that is not positive definite."""
    from mocapfill.methods import spd
    from mocapfill.methods.packed import pack_upper, packed_second_moments
    rng = np.random.default_rng(9)
    n, K = 9, 7
    A = rng.normal(size=(n, K, K + 3))
    base = A @ A.transpose(0, 2, 1)
    packed = pack_upper(base, np.empty((n, K * (K + 1) // 2)))
    diagonal = rng.uniform(0.2, 2.0, K)
    prec = base + np.diag(diagonal)
    counts = np.array([1, 3, 0, 2, 1, 1, 4, 1, 2])
    starts = np.cumsum(counts) - counts
    X = counts.sum()
    rhs = rng.normal(size=(X, K))
    rows_out = rng.permutation(X)
    second, solved = np.full((X, packed.shape[1]), np.nan), rhs.copy()
    logdet = spd.gaussian_moments(packed, diagonal, solved, starts, counts, rows_out, second, use_lapack=use_lapack)
    cov = np.linalg.inv(prec)
    owner = np.repeat(np.arange(n), counts)
    mean = np.einsum("xij,xj->xi", cov[owner], rhs)
    np.testing.assert_allclose(solved, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(logdet, -np.linalg.slogdet(prec)[1], rtol=1e-12)
    expected = np.empty_like(second)
    expected[rows_out] = packed_second_moments(mean, cov[owner])
    np.testing.assert_allclose(second, expected, rtol=1e-10, atol=1e-12)
    bad = base.copy()
    bad[4] -= 2 * np.linalg.eigvalsh(prec[4]).max() * np.eye(K)
    with pytest.raises(np.linalg.LinAlgError):
        spd.gaussian_moments(pack_upper(bad, np.empty_like(packed)), diagonal, rhs.copy(), starts, counts,
                             rows_out, second, use_lapack=use_lapack)
    # shapes are checked at entry on both paths: a `second` two rows short, rows past rhs's end,
    # a triangle of the wrong size, a diagonal of the wrong length
    wrong = {"second": (packed, diagonal, rhs.copy(), starts, counts, rows_out, second[:-2]),
             "counts": (packed, diagonal, rhs.copy(), starts, counts + 1, rows_out, second),
             "packed": (packed[:, :-1], diagonal, rhs.copy(), starts, counts, rows_out, second[:, :-1]),
             "diagonal": (packed, diagonal[:-1], rhs.copy(), starts, counts, rows_out, second)}
    for name, args in wrong.items():
        with pytest.raises(ValueError):
            spd.gaussian_moments(*args, use_lapack=use_lapack)
    with pytest.raises(ValueError):
        spd.factor_solve_invert(np.ascontiguousarray(prec), rhs[:-2].copy(), starts, counts, use_lapack=use_lapack)


@pytest.mark.parametrize("name", ["mgpds", "multigp", "ssgp", "ibpgp"])
def test_inducing_points_auto_rule_and_override(name):
    """n_inducing="auto": one inducing point per 3.5 frames, at most 20, always fewer than T; an
    integer from --param overrides it, and nonsense is refused with the parameter's name."""
    from mocapfill.errors import UsageError
    cls = methods.get(name)
    auto = cls()
    assert auto.n_inducing == "auto"
    assert [auto._inducing_count(T) for T in (3, 4, 20, 30, 70, 500)] == [1, 1, 6, 9, 20, 20]
    assert cls.from_params({"n_inducing": "12"})._inducing_count(70) == 12
    assert cls.from_params({"n_inducing": "auto"})._inducing_count(70) == 20
    with pytest.raises(UsageError, match="n_inducing"):
        cls.from_params({"n_inducing": "many"})
    Y = np.random.default_rng(0).normal(size=(4, 20, 3))
    c = cls(n_factors=2, max_iter=2, n_freq=1, n_gd=1).fit(Y, np.random.default_rng(0))
    assert c.info["inducing_points"] == 6


def warped_factor_data(seed, N=20, T=40, D=9, K=3, noise=0.05, missing=0.6):
    """Sequences mixing K factors that are sinusoids of a warped time: slow, then fast, then slow
    (a tanh warp), so no stationary kernel in t suits them but an SE kernel on a latent X does."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    factors = []
    for j in range(K):
        centre, sharp = rng.uniform(0.3, 0.7), rng.uniform(8, 15)
        g = np.tanh(sharp * (t - centre))
        g = (g - g[0]) / (g[-1] - g[0])
        factors.append(np.sin(2 * np.pi * (2 + j) * g + rng.uniform(0, 2 * np.pi)))
    clean = np.einsum("nk,tk,kd->ntd", rng.normal(size=(N, K)), np.array(factors).T, rng.normal(size=(K, D))) / np.sqrt(K)
    removed = rng.random(clean.shape) < missing
    return clean, np.where(removed, np.nan, clean + noise * rng.normal(size=clean.shape)), removed


def test_gpds_prior_helps_on_factors_warped_in_time():
    """The thesis's claim for the GPDS prior, where its premise holds: with factors whose speed
    changes over time, Multi-GPDS fills below Multi-GP (here 0.053 against 0.058 over 4 data
    sets, 60 % missing), both near the noise level (0.05) and far below interp.
    The warp is one-dimensional, so `mgpds` gets Q = 1 (its default Q = 2 scored 0.057 here)."""
    settings = {"mgpds": {"n_factors": 6, "latent_dim": 1}, "multigp": {"n_factors": 6}, "interp": {}}
    rmse = {name: [] for name in settings}
    for seed in range(4):
        clean, Y, removed = warped_factor_data(seed)
        for name, values in rmse.items():
            fill = methods.get(name)(**settings[name]).fit(Y, np.random.default_rng(seed)).mean
            values.append(float(np.sqrt(np.mean((fill - clean)[removed] ** 2))))
    mean = {k: np.mean(v) for k, v in rmse.items()}
    assert mean["mgpds"] < 0.95 * mean["multigp"], rmse
    assert mean["mgpds"] < 0.08 and mean["interp"] > 5 * mean["mgpds"], rmse


def test_heldout_mask_holds_out_runs_of_whole_markers_like_the_gaps():
    """About a tenth of the observed (frame, marker) cells, only observed ones, the three
    coordinates of a marker together, in runs as long as the data's gaps (6 frames here); the
    same for a seed."""
    from mocapfill.methods.gpfactor import HELDOUT_FRACTION, heldout_mask, typical_gap
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(30, 50, 12))
    gone = np.zeros((30, 50, 4), dtype=bool)
    for n, u in zip(*np.nonzero(rng.random((30, 4)) < 0.7)):
        start = rng.integers(0, 44)
        gone[n, start:start + 6, u] = True
    Y[np.repeat(gone, 3, axis=2)] = np.nan
    assert typical_gap(gone) == 6
    held = heldout_mask(Y, np.random.default_rng(1), 3)
    np.testing.assert_array_equal(held, heldout_mask(Y, np.random.default_rng(1), 3))
    assert not (held & np.isnan(Y)).any()
    cells = held.reshape(30, 50, 4, 3)
    assert (cells.all(axis=3) == cells.any(axis=3)).all()
    share = cells[..., 0].sum() / (~gone).sum()
    assert HELDOUT_FRACTION - 0.005 <= share < HELDOUT_FRACTION + 0.02, share
    assert 4 <= typical_gap(cells[..., 0]) <= 12  # runs of 6, cut by a real gap or joined to another
    assert heldout_mask(np.full((2, 5, 3), np.nan), rng, 3).sum() == 0
    runs = np.zeros((1, 10, 1), dtype=bool)
    runs[0, 1:3] = runs[0, 5:9] = True  # a gap of 2 and one of 4: a typical missing value is in the 4
    assert typical_gap(runs) == 4 and typical_gap(~np.ones((1, 3, 1), dtype=bool)) == 1


def test_heldout_stop_runs_the_best_count_of_its_validation_fit():
    """stop="heldout" fits once without the held-out cells, then on all the data for the
    count that was best there: the same fit as stop="bound" with that max_iter."""
    clean, Y, rng = model_data(4, N=20, T=20, D=6)
    Y[rng.random(Y.shape) < 0.4] = np.nan
    c = methods.get("multigp")(n_factors=8, max_iter=40).fit(Y, np.random.default_rng(3))
    curve = c.info["heldout_rmse"]
    assert c.info["iterations"] == int(np.argmin(curve)) + 1 and len(curve) <= 40
    assert c.info["stopped"] in ("heldout", "bound", "cap")
    same = methods.get("multigp")(n_factors=8, max_iter=c.info["iterations"], stop="bound").fit(
        Y, np.random.default_rng(3))
    np.testing.assert_array_equal(c.mean, same.mean)


def idiosyncratic_data(seed, N=60, T=30, amp=0.3):
    """The model's data (rank 3, little noise) plus a smooth deviation of each sequence of its
    own, as every real repetition has; whole markers (3 coordinates) gone for half the sequence."""
    clean, _, rng = model_data(seed, N=N, T=T, D=9, K=3)
    t = np.linspace(0, 1, T)
    Kt = np.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 0.15 ** 2) + 1e-8 * np.eye(T)
    truth = clean + amp * np.einsum("ts,nsd->ntd", np.linalg.cholesky(Kt), rng.normal(size=(N, T, 9)))
    hidden = np.zeros(truth.shape, dtype=bool)
    for n in range(N):
        for d in range(0, 9, 3):
            if rng.random() < 0.8:
                start = rng.integers(0, T // 2)
                hidden[n, start:start + T // 2, d:d + 3] = True
    return truth, np.where(hidden, np.nan, truth + 0.02 * rng.normal(size=truth.shape)), hidden


def test_heldout_stop_fills_better_where_iterating_overfits():
    """With deviations no shared factor explains, iterating to the cap fits them into the
    factors and the fills get worse (the cut clips' case). The held-out stop is never worse; in
    the data sets where it stops early (3 of these 4) it fills better (0.384-0.405 against
    0.412-0.420), on average 4 % better (0.396 against 0.413)."""
    errors = {"heldout": [], "bound": []}
    early = []
    for seed in range(4):
        truth, Y, hidden = idiosyncratic_data(seed)
        for stop, values in errors.items():
            c = methods.get("multigp")(n_factors=20, max_iter=150, stop=stop).fit(Y, np.random.default_rng(0))
            values.append(float(np.sqrt(np.mean((c.mean - truth)[hidden] ** 2))))
            if stop == "heldout":
                early.append(c.info["iterations"] < 150)
    pairs = list(zip(errors["heldout"], errors["bound"], early))
    assert sum(early) >= 2 and all(h < b if e else h <= b for h, b, e in pairs), errors
    assert np.mean(errors["heldout"]) < 0.97 * np.mean(errors["bound"]), errors
