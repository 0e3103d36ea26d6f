"""The Bayesian factor-model baselines on the shared VB skeleton: SS-GP, IBP-GP and AR1.

Each: the bound never decreases across its closed-form updates, each closed-form step is a
coordinate maximum (perturbing its result lowers the bound), recovery of data drawn from the
model's own generative process, equal seeds give equal fits. (Their only gradients, those of the
time-GP hyper-parameter objective, are checked in test_mgpds.py.)"""

import numpy as np
import pytest
from scipy.special import digamma

from mocapfill import methods
from mocapfill.methods import gaussian_chain

from test_mgpds import model_data


def run_with_monitor(model, Y, seed=0):
    values, steps = [], []

    def monitor(step, state):
        model._refresh(state)
        values.append(model.bound(state))
        steps.append(step)

    completion = model._fit(Y, np.random.default_rng(seed), None, monitor=monitor)
    return completion, np.array(values), steps


@pytest.mark.parametrize("name, extra", [("ssgp", {"n_freq": 3}), ("ibpgp", {"n_freq": 3}), ("ar1", {})])
def test_bound_never_decreases(name, extra):
    clean, Y, rng = model_data(1)
    Y[rng.random(Y.shape) < 0.5] = np.nan
    model = methods.get(name)(n_factors=5, max_iter=15, **extra)
    c, values, steps = run_with_monitor(model, Y)
    drops = np.diff(values)
    assert drops.min() > -1e-8 * np.abs(values).max(), [(steps[i + 1], drops[i]) for i in np.argsort(drops)[:3]]
    assert values[-1] > values[0] + 1.0
    assert c.trace[-1] == pytest.approx(values[-1], rel=1e-12)  # the trace is this bound


def sparse_model_data(seed=2, N=20, T=30, D=6, K=4, on=0.6, noise=0.05):
    """Spike-and-slab loadings (a fraction `on` active) on GP-in-time factors."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    Kt = np.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 0.1 ** 2) + 1e-8 * np.eye(T)
    F = np.einsum("ts,sdk->tdk", np.linalg.cholesky(Kt), rng.normal(size=(T, D, K)))
    W = rng.normal(size=(N, K)) * (rng.random((N, K)) < on)
    clean = np.einsum("nk,tdk->ntd", W, F)
    return clean, clean + noise * rng.normal(size=clean.shape), rng


@pytest.mark.parametrize("name", ["ssgp", "ibpgp"])
def test_spike_and_slab_recovery_and_pruning(name):
    """4 sparse factors in 8, half the entries hidden: with the defaults the fill is at the noise
    level and far below svt (either stop), and at least the 3 surplus factors are switched off everywhere;
    run to convergence from open gates without the warm-up, the gates keep exactly 4 (the
    warm-up leaves a split fifth factor that is absorbed only slowly)."""
    clean, Y, rng = sparse_model_data()
    hidden = rng.random(Y.shape) < 0.5
    Y[hidden] = np.nan
    svt = methods.get("svt")().fit(Y, np.random.default_rng(0)).mean
    for stop in ("heldout", "bound"):
        c = methods.get(name)(n_factors=8, max_iter=60, stop=stop).fit(Y, np.random.default_rng(0))
        err = np.sqrt(np.mean((c.mean - clean)[hidden] ** 2))
        assert err < 1.5 * 0.05 and err < np.sqrt(np.mean((svt - clean)[hidden] ** 2)) / 3, err
    assert c.info["active_factors"] <= 5  # the pruning is the converged posterior's (stop="bound")
    assert np.isfinite(c.variance).all() and (c.variance[hidden] > 0).all()
    c = methods.get(name)(n_factors=8, max_iter=150, warmup=0, stop="bound").fit(Y, np.random.default_rng(0))
    assert c.info["active_factors"] == 4
    off = c.info["activation"].max(axis=0) < 0.5
    assert (np.abs(c.info["loadings"][:, off]) < 1e-3).all()


def _state_after(model, Y, iterations=4):
    """A fitted state, for poking at single updates."""
    model.max_iter = iterations
    holder = {}

    def monitor(step, state):
        holder["s"] = state

    model._fit(Y, np.random.default_rng(0), None, monitor=monitor)
    return holder["s"]


@pytest.mark.parametrize("name", ["ssgp", "ibpgp"])
def test_each_loading_update_is_a_coordinate_maximum(name):
    """After the closed-form q(h_nj, what_nj) of one factor j, moving omega, m or s of that factor
    either way lowers the bound: the update is the maximum, not merely an increase."""
    clean, Y, rng = sparse_model_data(N=10, T=15, D=4)
    Y[rng.random(Y.shape) < 0.4] = np.nan
    model = methods.get(name)(n_factors=5, n_inducing=5, n_freq=2)
    s = _state_after(model, Y)
    A = model._masked_f2(s)
    b = s.Y @ s.mf
    j = 2
    model._update_loading(s, j, A, b, model._log_pi(s))

    def bound():
        model._set_moments(s)
        model._refresh(s)
        return model.bound(s)

    best = bound()
    for field, step in (("omega", 0.02), ("m_hat", 0.05), ("s_hat", 0.2)):
        for sign in (-1, 1):
            saved = getattr(s, field).copy()
            moved = saved.copy()
            moved[:, j] = saved[:, j] * (1 + sign * step) if field == "s_hat" else saved[:, j] + sign * step
            if field == "omega":
                moved[:, j] = np.clip(moved[:, j], 1e-9, 1 - 1e-9)
            setattr(s, field, moved)
            assert bound() < best, (field, sign)
            setattr(s, field, saved)
    assert abs(bound() - best) < 1e-9 * abs(best)


def test_ibp_multinomial_bound_is_a_lower_bound():
    """The Doshi-Velez et al. (2009) bound on <ln(1 - prod_k v_k)> against Monte Carlo over q(v)."""
    model = methods.get("ibpgp")(n_factors=6)

    class S:
        K = 6
    s = S()
    rng = np.random.default_rng(0)
    s.tau1, s.tau2 = 1 + 4 * rng.random(6), 0.5 + 2 * rng.random(6)
    ln_pi, bound = model._log_pi(s)
    v = rng.beta(s.tau1, s.tau2, size=(400000, 6))
    exact = np.log1p(-np.cumprod(v, axis=1)).mean(0)
    assert (bound <= exact + 3e-3).all(), (bound, exact)
    assert (exact - bound < 0.3).all()  # and not vacuous
    np.testing.assert_allclose(ln_pi, np.log(np.cumprod(v, axis=1)).mean(0), atol=5e-3)
    np.testing.assert_allclose(ln_pi, np.cumsum(digamma(s.tau1) - digamma(s.tau1 + s.tau2)))


def dense_chain(diag, off, b):
    T, _, K, _ = diag.shape
    block = np.diag(off[b]) if off.ndim == 2 else off[b]
    J = np.zeros((T * K, T * K))
    for t in range(T):
        J[t * K:(t + 1) * K, t * K:(t + 1) * K] = diag[t, b]
        if t < T - 1:
            J[t * K:(t + 1) * K, (t + 1) * K:(t + 2) * K] = block
            J[(t + 1) * K:(t + 2) * K, t * K:(t + 1) * K] = block.T
    return J


def random_chain(rng, T=6, B=3, K=4, full=False):
    A = rng.normal(size=(T, B, K, K))
    diag = A @ A.transpose(0, 1, 3, 2) + 4 * np.eye(K)
    off = 0.5 * rng.normal(size=(B, K, K)) if full else -(0.5 + rng.random((B, K)))
    return diag, off, rng.normal(size=(T, B, K))


@pytest.mark.parametrize("full,K", [(False, 4), (True, 4), (False, gaussian_chain.LAPACK_K + 1),
                                    (True, gaussian_chain.LAPACK_K + 1)])
def test_gaussian_chain_smoother_against_the_dense_inverse(full, K):
    """Both inverses: numpy's batched LU for small blocks, LAPACK's Cholesky-based from LAPACK_K."""
    rng = np.random.default_rng(0)
    diag, off, rhs = random_chain(rng, K=K, full=full)
    T, B, K = rhs.shape
    mean, cov, cross, logdet = gaussian_chain.smooth(diag, off, rhs)
    full_cross = gaussian_chain.smooth(diag, off, rhs, full_cross=True)[2]
    for b in range(B):
        J = dense_chain(diag, off, b)
        Sigma = np.linalg.inv(J)
        np.testing.assert_allclose(mean[:, b].ravel(), Sigma @ rhs[:, b].ravel(), atol=1e-12)
        for t in range(T):
            np.testing.assert_allclose(cov[t, b], Sigma[t * K:(t + 1) * K, t * K:(t + 1) * K], atol=1e-12)
            if t < T - 1:
                np.testing.assert_allclose(cross[t, b], np.diag(Sigma[t * K:(t + 1) * K, (t + 1) * K:(t + 2) * K]),
                                           atol=1e-12)
                np.testing.assert_allclose(full_cross[t, b], Sigma[t * K:(t + 1) * K, (t + 1) * K:(t + 2) * K],
                                           atol=1e-12)
        assert abs(logdet[b] - np.linalg.slogdet(J)[1]) < 1e-10


def test_gaussian_chain_sampler_matches_the_dense_moments():
    """Forward-filtering backward-sampling draws from the whole joint: the sample mean and
    covariance of 40 000 draws match J^-1 h and J^-1, lag-two covariances included."""
    rng = np.random.default_rng(1)
    diag, off, rhs = random_chain(rng, T=4, B=2, K=3, full=True)
    S = 40000
    for b in range(2):
        # S independent copies of chain b side by side in the batch axis: S draws at once
        x = gaussian_chain.sample(np.repeat(diag[:, b:b + 1], S, axis=1), np.repeat(off[b:b + 1], S, axis=0),
                                  np.repeat(rhs[:, b:b + 1], S, axis=1), rng)
        x = x.transpose(1, 0, 2).reshape(S, -1)
        J = dense_chain(diag, off, b)
        Sigma = np.linalg.inv(J)
        se = np.sqrt(np.diag(Sigma) / S)
        assert (np.abs(x.mean(0) - Sigma @ rhs[:, b].ravel()) < 5 * se).all()
        np.testing.assert_allclose(np.cov(x.T), Sigma, atol=5 * np.sqrt(2 / S) * np.diag(Sigma).max())


def random_walk_data(seed=3, N=20, T=30, D=6, K=3, lam=400.0, noise=0.05):
    """The AR1 model's own generative process: random-walk factors with a random start."""
    rng = np.random.default_rng(seed)
    F = np.cumsum(rng.normal(size=(T, D, K)) / np.sqrt(lam), axis=0) + rng.normal(size=(1, D, K))
    W = rng.normal(size=(N, K))
    clean = np.einsum("nk,tdk->ntd", W, F)
    return clean, clean + noise * rng.normal(size=clean.shape), rng


def test_ar1_recovery_and_its_precisions():
    """Half hidden: the fill is below the noise level, far below svt, and the learned random-walk
    precisions of the 3 used factors are of the order of the true 400 (at convergence:
    stop="bound")."""
    clean, Y, rng = random_walk_data()
    hidden = rng.random(Y.shape) < 0.5
    Y[hidden] = np.nan
    model = methods.get("ar1")(n_factors=6, max_iter=80, stop="bound")
    holder = {}
    c = model._fit(Y, np.random.default_rng(0), None, monitor=lambda step, s: holder.update(s=s))
    err = np.sqrt(np.mean((c.mean - clean)[hidden] ** 2))
    svt = methods.get("svt")().fit(Y, np.random.default_rng(0)).mean
    assert err < 0.05 and err < np.sqrt(np.mean((svt - clean)[hidden] ** 2)) / 3, err
    s = holder["s"]
    used = np.argsort(-(s.mw ** 2).sum(0))[:3]
    # the loadings' scale is free (ARD), so compare lambda * |w|^2, invariant to it
    scale = (s.mw[:, used] ** 2).mean(0)
    lam = np.median(s.lam[:, used], axis=0) * scale
    assert ((lam > 400 / 4) & (lam < 400 * 4)).all(), lam
    assert (np.diff(c.trace) > -1e-8 * np.abs(c.trace).max()).all()


def test_ar1_normal_gamma_update_is_a_coordinate_maximum():
    clean, Y, rng = random_walk_data(N=8, T=12, D=3)
    Y[rng.random(Y.shape) < 0.4] = np.nan
    model = methods.get("ar1")(n_factors=4)
    s = _state_after(model, Y)
    model._update_eta(s)
    best = model.bound(s)
    for field, factor in (("ng_mean", None), ("ng_rate", 1.05), ("ng_rate", 0.95)):
        saved = getattr(s, field).copy()
        setattr(s, field, saved + 0.05 if factor is None else saved * factor)
        s.lam = s.ng_shape / s.ng_rate
        assert model.bound(s) < best, field
        setattr(s, field, saved)
        s.lam = s.ng_shape / s.ng_rate


@pytest.mark.parametrize("name", ["ssgp", "ibpgp", "ar1"])
def test_equal_seeds_equal_fits(name):
    clean, Y, rng = model_data(3, N=8, T=12, D=3)
    Y[rng.random(Y.shape) < 0.3] = np.nan
    extra = {"n_inducing": 5} if name != "ar1" else {}
    a = methods.get(name)(n_factors=4, max_iter=6, **extra).fit(Y, np.random.default_rng(5))
    b = methods.get(name)(n_factors=4, max_iter=6, **extra).fit(Y, np.random.default_rng(5))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.variance, b.variance)
    assert a.trace == b.trace and len(a.trace) >= 1
