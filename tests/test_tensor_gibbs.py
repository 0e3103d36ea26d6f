"""The Gibbs-sampled CP tensor models (pcd-ar1, bcd-ar1, bcd-lds).

Every conditional is checked twice: the precision and linear term the sampler builds against a
brute-force evaluation of its definition (Appendix D: sums over the observed entries, dense chain
precisions), and each sampling primitive against its closed-form moments over many draws. Then
recovery of data drawn from the model and reproducible chains."""
import numpy as np
import pytest

from mocapfill import methods
from mocapfill.methods import gaussian_chain, tensor_gibbs as tg


def small_state(name, seed=0, N=5, T=6, D=6, K=3):
    """A sampler state on random data whose dimensions 0-2 share one observation pattern (a marker)
    and 3-5 have their own."""
    rng = np.random.default_rng(seed)
    Y = rng.normal(size=(N, T, D))
    hide = rng.random((N, T, 4)) < 0.4
    mask = np.concatenate([np.repeat(hide[:, :, :1], 3, axis=2), hide[:, :, 1:]], axis=2)
    Y[mask] = np.nan
    model = methods.get(name)(n_factors=K, **({"state_dim": 2} if name == "bcd-lds" else {}))
    s = model._init(Y, rng)
    s.beta = 0.5 + rng.random(N)
    s.Lam_w = s.Lam_w + 0.3 * np.ones((K, K))
    s.mu_w = rng.normal(size=K)
    s.Lam_g = 2 * s.Lam_g
    s.mu_g = rng.normal(size=K)
    s.Lam_z = s.Lam_z + 0.2 * np.ones((K, K))
    s.mu_z = rng.normal(size=K)
    return model, s, Y, rng


def record(monkeypatch):
    """Replace the Gaussian draws by their means, recording what each was asked for."""
    calls = []

    def gaussian(precision, linear, rng):
        calls.append(("gaussian", precision.copy(), linear.copy()))
        return np.linalg.solve(precision, linear[..., None])[..., 0]

    def chain(diag, offdiag, rhs, rng):
        calls.append(("chain", diag.copy(), offdiag.copy(), rhs.copy()))
        return gaussian_chain.smooth(diag, offdiag, rhs)[0]

    monkeypatch.setattr(tg, "sample_gaussian", gaussian)
    monkeypatch.setattr(gaussian_chain, "sample", chain)
    return calls


def brute_row_conditional(Y, s, which, W, G, Z):
    """D.1-D.5 (w), D.16-D.20 (g), D.6-D.10 likelihood part (z): explicit sums over observed entries."""
    N, T, D = Y.shape
    K = W.shape[1]
    rows = {"w": N, "g": D, "z": T}[which]
    V = np.zeros((rows, K, K))
    b = np.zeros((rows, K))
    for n in range(N):
        for t in range(T):
            for i in range(D):
                if np.isnan(Y[n, t, i]):
                    continue
                u = {"w": Z[t] * G[i], "g": W[n] * Z[t], "z": W[n] * G[i]}[which]
                r = {"w": n, "g": i, "z": t}[which]
                V[r] += s.beta[n] * np.outer(u, u)
                b[r] += s.beta[n] * Y[n, t, i] * u
    return V, b


@pytest.mark.parametrize("name", ["bcd-ar1", "pcd-ar1", "bcd-lds"])
def test_loading_conditionals_match_their_definitions(name, monkeypatch):
    model, s, Y, rng = small_state(name)
    calls = record(monkeypatch)
    W0, G0, Z0 = s.W.copy(), s.G.copy(), s.Z.copy()
    model._sample_loadings(s, rng)
    kinds = [c[0] for c in calls]
    assert kinds[:2] == ["gaussian", "gaussian"]
    # w | G0, Z0
    V, b = brute_row_conditional(Y, s, "w", W0, G0, Z0)
    P0, h0 = model._row_prior(s, "w")
    np.testing.assert_allclose(calls[0][1], V + P0, atol=1e-10)
    np.testing.assert_allclose(calls[0][2], b + h0, atol=1e-10)
    # g | new W, Z0
    V, b = brute_row_conditional(Y, s, "g", s.W, G0, Z0)
    P0, h0 = model._row_prior(s, "g")
    np.testing.assert_allclose(calls[1][1], V + P0, atol=1e-10)
    np.testing.assert_allclose(calls[1][2], b + h0, atol=1e-10)
    # z | new W, new G: the likelihood part, then the temporal prior
    V, b = brute_row_conditional(Y, s, "z", s.W, s.G, Z0)
    T, K = s.T, s.K
    if name == "bcd-lds":
        # D.6-D.8: Lambda_z + V_t, Lambda_z C x_t + b_t, independent over t
        np.testing.assert_allclose(calls[2][1], V + s.Lam_z[None], atol=1e-10)
        np.testing.assert_allclose(calls[2][2], b + (s.X @ s.C.T) @ s.Lam_z, atol=1e-10)
        return
    _, diag, off, rhs = calls[2]
    Lam = s.Lam_z if name == "bcd-ar1" else s.lam_z * np.eye(K)
    mu = s.mu_z
    # the dense precision of z_1..z_T: likelihood blocks plus the random walk's quadratic form
    # (z_1 - mu)^T Lam (z_1 - mu) + sum_t (z_t - z_(t-1))^T Lam (z_t - z_(t-1))
    J = np.zeros((T * K, T * K))
    h = b.ravel().copy()
    for t in range(T):
        J[t * K:(t + 1) * K, t * K:(t + 1) * K] += V[t]
    J[:K, :K] += Lam
    h[:K] += Lam @ mu
    for t in range(1, T):
        D_ = np.zeros((K, T * K))
        D_[:, t * K:(t + 1) * K] = np.eye(K)
        D_[:, (t - 1) * K:t * K] = -np.eye(K)
        J += D_.T @ Lam @ D_
    np.testing.assert_allclose(dense_chain(diag[:, 0], off[0]), J, atol=1e-10)
    np.testing.assert_allclose(rhs[:, 0].ravel(), h, atol=1e-10)


def dense_chain(diag, off):
    """The dense precision of a chain given by its blocks."""
    T, K, _ = diag.shape
    J = np.zeros((T * K, T * K))
    block = np.diag(off) if off.ndim == 1 else off
    for t in range(T):
        J[t * K:(t + 1) * K, t * K:(t + 1) * K] = diag[t]
        if t < T - 1:
            J[t * K:(t + 1) * K, (t + 1) * K:(t + 2) * K] = block
            J[(t + 1) * K:(t + 2) * K, t * K:(t + 1) * K] = block.T
    return J




def test_lds_state_chain_matches_its_definition(monkeypatch):
    """x_1..x_T | z, C, A, mu_x, Lambda_x, Lambda_z (the joint of D.11-D.15): the dense precision of
    (x_1 - mu)^T Lx (x_1 - mu) + sum_t (x_t - A x_(t-1))^T Lx (...) + sum_t (z_t - C x_t)^T Lz (...)."""
    model, s, Y, rng = small_state("bcd-lds")
    Kx, K, T = s.Kx, s.K, s.T
    s.A = np.eye(Kx) + 0.1 * rng.normal(size=(Kx, Kx))
    s.C = rng.normal(size=(K, Kx))
    s.Lam_x = np.eye(Kx) + 0.2
    s.mu_x = rng.normal(size=Kx)
    A, C, Lx, Lz, mu, Z = s.A.copy(), s.C.copy(), s.Lam_x.copy(), s.Lam_z.copy(), s.mu_x.copy(), s.Z.copy()
    calls = record(monkeypatch)
    model._sample_lds(s, rng)
    _, diag, off, rhs = [c for c in calls if c[0] == "chain"][0]

    def pick(t):
        S = np.zeros((Kx, T * Kx))
        S[:, t * Kx:(t + 1) * Kx] = np.eye(Kx)
        return S

    J = pick(0).T @ Lx @ pick(0)
    h = pick(0).T @ Lx @ mu
    for t in range(T):
        J += (C @ pick(t)).T @ Lz @ (C @ pick(t))
        h += (C @ pick(t)).T @ Lz @ Z[t]
        if t:
            step = pick(t) - A @ pick(t - 1)
            J += step.T @ Lx @ step
    np.testing.assert_allclose(dense_chain(diag[:, 0], off[0]), J, atol=1e-10)
    np.testing.assert_allclose(rhs[:, 0].ravel(), h, atol=1e-10)


def assert_mean_within_se(draws, expected, k=5.0):
    """The sample mean of `draws` (first axis) is within k standard errors of `expected`."""
    se = draws.std(0) / np.sqrt(len(draws))
    assert (np.abs(draws.mean(0) - expected) <= k * se + 1e-12).all(), (draws.mean(0), expected, se)


def test_wishart_sampler_moments():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    scale = A @ A.T + np.eye(3)
    df = 7.0
    draws = np.stack([tg.sample_wishart(scale, df, rng) for _ in range(20000)])
    assert_mean_within_se(draws, df * scale)
    var = df * (scale ** 2 + np.outer(np.diag(scale), np.diag(scale)))
    np.testing.assert_allclose(draws.var(0), var, rtol=0.08)


def test_gaussian_sampler_moments():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2, 4, 4))
    P = A @ A.transpose(0, 2, 1) + np.eye(4)
    h = rng.normal(size=(2, 4))
    S = 40000  # the batch axis holds the draws
    draws = tg.sample_gaussian(np.repeat(P, S, axis=0), np.repeat(h, S, axis=0), rng).reshape(2, S, 4)
    for b in range(2):
        cov = np.linalg.inv(P[b])
        assert_mean_within_se(draws[b], cov @ h[b])
        np.testing.assert_allclose(np.cov(draws[b].T), cov, atol=5 * np.diag(cov).max() / np.sqrt(S))


def test_normal_wishart_posterior_moments():
    """(mu, Lambda) | rows: E[Lambda] = nu* W*, E[mu] = mu*, Cov(mu) = W*^-1 / (beta* (nu* - K - 1))."""
    rng = np.random.default_rng(2)
    K, n = 3, 12
    rows = rng.normal(size=(n, K)) + [1.0, -2.0, 0.5]
    mu0, beta0, W0_inv, nu0 = np.zeros(K), 1.0, np.eye(K), K
    draws = [tg.sample_normal_wishart(rows, mu0, beta0, W0_inv, nu0, rng) for _ in range(10000)]
    mus = np.stack([d[0] for d in draws])
    lams = np.stack([d[1] for d in draws])
    xbar = rows.mean(0)
    beta_n, nu_n = beta0 + n, nu0 + n
    mu_n = (beta0 * mu0 + n * xbar) / beta_n
    W_inv = W0_inv + (rows - xbar).T @ (rows - xbar) + beta0 * n / beta_n * np.outer(xbar - mu0, xbar - mu0)
    assert_mean_within_se(lams, nu_n * np.linalg.inv(W_inv))
    assert_mean_within_se(mus, mu_n)
    expected = W_inv / (beta_n * (nu_n - K - 1))
    # the standard error of a sample covariance entry is about max(diag) / sqrt(draws)
    np.testing.assert_allclose(np.cov(mus.T), expected, atol=5 * np.diag(expected).max() / np.sqrt(len(mus)))


def test_matrix_normal_regression_moments():
    """(C, Lambda) | y_t = C x_t + e: E[C] = M_n, E[Lambda] = nu W, and
    Cov(vec C) = K_n^-1 (x) E[Lambda^-1] with E[Lambda^-1] = W^-1 / (nu - p - 1)."""
    rng = np.random.default_rng(3)
    n, p, q = 15, 2, 3
    X = rng.normal(size=(n, q))
    C_true = rng.normal(size=(p, q))
    Yt = X @ C_true.T + 0.3 * rng.normal(size=(n, p))
    M0, K0, W0_inv, nu0 = np.zeros((p, q)), np.eye(q), np.eye(p), p
    draws = [tg.sample_matrix_normal_regression(Yt, X, M0, K0, W0_inv, nu0, rng) for _ in range(10000)]
    Cs = np.stack([d[0] for d in draws])
    lams = np.stack([d[1] for d in draws])
    K_n = K0 + X.T @ X
    M_n = (M0 @ K0 + Yt.T @ X) @ np.linalg.inv(K_n)
    scatter = W0_inv + M0 @ K0 @ M0.T - M_n @ K_n @ M_n.T + Yt.T @ Yt
    nu_n = nu0 + n
    assert_mean_within_se(Cs, M_n)
    assert_mean_within_se(lams, nu_n * np.linalg.inv(scatter))
    dev = (Cs - M_n).reshape(len(Cs), -1)          # row-major vec: index (row r, column c)
    expected = np.kron(scatter / (nu_n - p - 1), np.linalg.inv(K_n))
    np.testing.assert_allclose(np.cov(dev.T), expected, atol=5 * np.diag(expected).max() / np.sqrt(len(Cs)))


def cp_data(seed, temporal, N=24, T=30, D=9, K=3, noise=0.05):
    """Data from the models' own generative process: Gaussian w and g, z a random walk (ar1) or
    a 2-state rotation seen through C (lds), Gaussian noise."""
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(N, K))
    G = rng.normal(size=(D, K))
    if temporal == "ar1":
        Z = np.cumsum(0.2 * rng.normal(size=(T, K)), axis=0) + rng.normal(size=K)
    else:
        angle = 0.25
        A = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        x = np.zeros((T, 2))
        x[0] = [1.0, 0.0]
        for t in range(1, T):
            x[t] = A @ x[t - 1] + 0.02 * rng.normal(size=2)
        Z = x @ rng.normal(size=(K, 2)).T + 0.02 * rng.normal(size=(T, K))
    clean = np.einsum("nk,ik,tk->nti", W, G, Z)
    clean /= clean.std()
    return clean, clean + noise * rng.normal(size=clean.shape), rng


@pytest.mark.parametrize("name, temporal", [("pcd-ar1", "ar1"), ("bcd-ar1", "ar1"), ("bcd-lds", "lds")])
def test_recovery_of_data_from_the_model(name, temporal):
    """Rank 3 in 6 factors, half the entries hidden: the posterior-mean fill is close to the noise
    level and far below svt; the posterior variance is finite and positive; the trace is the
    log-likelihood of every sample."""
    clean, Y, rng = cp_data(1, temporal)
    hidden = rng.random(Y.shape) < 0.5
    Y[hidden] = np.nan
    extra = {"state_dim": 2} if name == "bcd-lds" else {}
    c = methods.get(name)(n_factors=6, n_samples=400, n_average=150, **extra).fit(Y, np.random.default_rng(0))
    err = np.sqrt(np.mean((c.mean - clean)[hidden] ** 2))
    svt = methods.get("svt")().fit(Y, np.random.default_rng(0)).mean
    err_svt = np.sqrt(np.mean((svt - clean)[hidden] ** 2))
    assert err < 0.05 and err < err_svt / 2, (err, err_svt)  # below the noise: the fill targets the clean data
    assert np.isfinite(c.variance).all() and (c.variance[hidden] > 0).all()
    assert len(c.trace) == 400 and np.mean(c.trace[-100:]) > np.mean(c.trace[:10])


@pytest.mark.parametrize("name", ["pcd-ar1", "bcd-ar1", "bcd-lds"])
def test_equal_seeds_equal_chains(name):
    clean, Y, rng = cp_data(2, "ar1", N=6, T=10, D=6)
    Y[rng.random(Y.shape) < 0.3] = np.nan
    extra = {"state_dim": 2} if name == "bcd-lds" else {}
    a = methods.get(name)(n_factors=4, n_samples=20, n_average=5, **extra).fit(Y, np.random.default_rng(9))
    b = methods.get(name)(n_factors=4, n_samples=20, n_average=5, **extra).fit(Y, np.random.default_rng(9))
    assert a.trace == b.trace
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.variance, b.variance)
