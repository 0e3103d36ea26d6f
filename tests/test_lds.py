"""`lds` (methods/lds.py) the strong way: its smoother and likelihood against the dense Gaussian,
EM never lowering the likelihood, recovery of a known LDS from data drawn from it, and the fill
of a black-out from the dynamics."""
import dataclasses
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mocapfill import bodyframe, formats, methods, pipeline
from mocapfill.damage import MaskOptions, damage, file_rng
from mocapfill.methods import lds
from mocapfill.recording import largest_steps

from conftest import fixture


def known_lds(rng, T=300, K=4, D=9, noise=0.01):
    """Two damped rotations (a known spectrum) seen through a random C, and a draw from it."""
    def rotation(angle, radius):
        return radius * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    A = np.zeros((K, K))
    A[:2, :2], A[2:, 2:] = rotation(0.15, 0.99), rotation(0.05, 0.97)
    p = lds.LDSParams(A=A, Q=0.02 * np.eye(K), C=rng.normal(size=(D, K)), mu=rng.normal(size=D),
                      r=noise * np.ones(D), m0=np.zeros(K), V0=np.eye(K))
    return p, draw(p, T, rng)


def draw(p, T, rng):
    """A sequence of T frames drawn from the LDS p."""
    K, D = p.C.shape[1], p.C.shape[0]
    x = np.zeros((T, K))
    x[0] = rng.multivariate_normal(p.m0, p.V0)
    for t in range(1, T):
        x[t] = p.A @ x[t - 1] + rng.multivariate_normal(np.zeros(K), p.Q)
    return x @ p.C.T + p.mu + rng.normal(size=(T, D)) * np.sqrt(p.r)


def test_smoother_and_likelihood_equal_the_dense_gaussian_conditional():
    rng = np.random.default_rng(0)
    p, Y = known_lds(rng, T=30, K=3 + 1, D=5)
    seen = rng.random(Y.shape) > 0.3
    seen[8:12] = False  # a black-out
    post = lds.e_step(p, np.where(seen, Y, 0.0), seen)
    T, K = post.mean.shape
    # the joint Gaussian of all states and observations, built directly
    P = [p.V0]
    for _ in range(1, T):
        P.append(p.A @ P[-1] @ p.A.T + p.Q)
    Sx = np.zeros((T * K, T * K))
    for s in range(T):
        for t in range(s, T):
            block = np.linalg.matrix_power(p.A, t - s) @ P[s]
            Sx[t * K:(t + 1) * K, s * K:(s + 1) * K] = block
            Sx[s * K:(s + 1) * K, t * K:(t + 1) * K] = block.T
    mx = np.concatenate([np.linalg.matrix_power(p.A, t) @ p.m0 for t in range(T)])
    H = np.kron(np.eye(T), p.C)
    Sy = H @ Sx @ H.T + np.kron(np.eye(T), np.diag(p.r))
    my = H @ mx + np.tile(p.mu, T)
    o = seen.ravel()
    Soo = Sy[np.ix_(o, o)]
    assert post.loglik == pytest.approx(multivariate_normal(my[o], Soo).logpdf(Y.ravel()[o]), abs=1e-8)
    gain = Sx @ H.T[:, o] @ np.linalg.inv(Soo)
    mean = mx + gain @ (Y.ravel()[o] - my[o])
    cov = Sx - gain @ H[o] @ Sx
    np.testing.assert_allclose(post.mean.ravel(), mean, atol=1e-10)
    for t in range(T):
        np.testing.assert_allclose(post.cov[t], cov[t * K:(t + 1) * K, t * K:(t + 1) * K], atol=1e-10)
        if t < T - 1:
            np.testing.assert_allclose(post.cross[t], cov[t * K:(t + 1) * K, (t + 1) * K:(t + 2) * K], atol=1e-10)
    # and the predicted observations: their dense conditional means and variances
    y_mean, y_var = lds.predict(p, post)
    cond = my + Sy[:, o] @ np.linalg.solve(Soo, Y.ravel()[o] - my[o])
    var = np.diag(Sy - Sy[:, o] @ np.linalg.solve(Soo, Sy[o]))
    np.testing.assert_allclose(y_mean.ravel()[~o], cond[~o], atol=1e-9)
    np.testing.assert_allclose(y_var.ravel()[~o], var[~o], atol=1e-9)


@pytest.mark.parametrize("ridge", [0.0, lds.RIDGE])
def test_em_never_lowers_the_likelihood_and_recovers_a_known_lds(ridge):
    """Plain maximum likelihood (ridge 0) and the default, with the prior on the rows of C: EM's
    objective (the log-likelihood, plus the log prior with one) never decreases, and A's spectrum
    and the fills are recovered. The noise r is recovered by plain EM; the prior, which shrinks
    C, leaves part of the signal to r (median 1.27 x the truth after 200 iterations), so it is not
    checked there."""
    rng = np.random.default_rng(1)
    truth, Y = known_lds(rng, T=600)
    seen = rng.random(Y.shape) > 0.2
    seen[200:230] = False
    # (with the prior, 80 iterations: its own recovery test, the plain one takes 200)
    params, post, trace = lds.fit_lds(np.where(seen, Y, 0.0), seen, state_dim=4, max_iter=200 if ridge == 0 else 80,
                                      tol=1e-10, ridge=ridge)
    assert (params.prior > 0) == (ridge > 0)
    steps = np.diff(trace)
    assert (steps >= -1e-7 * np.abs(np.array(trace[1:]))).all() and trace[-1] > trace[0]
    # the state is known up to a change of basis: A's spectrum is what can be recovered
    found = np.sort_complex(np.linalg.eigvals(params.A))
    expected = np.sort_complex(np.linalg.eigvals(truth.A))
    assert np.abs(found - expected).max() < 0.02, (found, expected)
    if ridge == 0:
        ratio = params.r / truth.r  # the noise per coordinate: 480 observations each
        assert abs(np.median(ratio) - 1) < 0.1 and (np.abs(np.log(ratio)) < np.log(2)).all(), ratio
    # the fitted model fills the missing entries about as well as the true one does
    oracle = lds.predict(truth, lds.e_step(truth, np.where(seen, Y, 0.0), seen))[0]
    fitted = lds.predict(params, post)[0]
    def err(m):
        return np.sqrt(np.mean((m - Y)[~seen] ** 2))
    assert err(fitted) < 1.15 * err(oracle), (err(fitted), err(oracle))


def test_the_m_step_with_the_prior_maximises_the_expected_objective():
    """Each coordinate's (c_d, mu_d, r_d) from Moments.params with a prior is the maximiser of its
    expected complete-data log-likelihood plus log N(c_d; 0, r_d / lambda I): any perturbation
    lowers it, and without the prior the maximiser is another (the plain least squares)."""
    rng = np.random.default_rng(4)
    p, Y = known_lds(rng, T=200)
    seen = rng.random(Y.shape) > 0.3
    Y0 = np.where(seen, Y, 0.0)
    m = lds.moments(Y0[:, None], seen[:, None], lds.e_step_batch(p, Y0[:, None], seen[:, None]))
    lam = 50.0
    fit = m.params(1e-12, prior=lam)
    K = p.A.shape[0]

    def objective(c, mu, r, d):
        w = np.r_[c, mu]
        quad = m.yy[d] - 2 * w @ m.u[d] + w @ m.S[d] @ w
        return (-0.5 * m.n[d] * np.log(r) - 0.5 * quad / r
                - 0.5 * K * np.log(2 * np.pi * r / lam) - 0.5 * lam * c @ c / r)
    for d in range(Y.shape[1]):
        best = objective(fit.C[d], fit.mu[d], fit.r[d], d)
        for _ in range(20):
            dc, dmu, dr = 1e-3 * rng.normal(size=K), 1e-3 * rng.normal(), np.exp(1e-2 * rng.normal())
            assert objective(fit.C[d] + dc, fit.mu[d] + dmu, fit.r[d] * dr, d) < best
    plain = m.params(1e-12)
    assert np.abs(plain.C - fit.C).max() > 1e-3 and (np.linalg.norm(fit.C, axis=1) < np.linalg.norm(plain.C, axis=1)).all()
    assert lds.log_prior(plain) == 0.0 and np.isfinite(lds.log_prior(fit))


def test_fits_side_by_side_are_the_fits_alone():
    """run_em takes several trials' EM steps in one batched pass (fill_trial's fit and check
    refits): each gets the numbers it gets alone, to the bit, whatever its iteration budget."""
    rng = np.random.default_rng(5)
    runs = []
    for k in range(3):
        Y = known_lds(rng, T=120)[1]
        seen = rng.random(Y.shape) > 0.1 + 0.2 * k
        runs.append((np.where(seen, Y, 0.0), seen))
    budgets = [12, 5, 9]
    together = lds.run_em([lds._EMRun(Y, s, 4, 1e-12, 2) for Y, s in runs], budgets)
    for (Y, seen), budget, (params, post, trace) in zip(runs, budgets, together):
        alone, alone_post, alone_trace = lds.fit_lds(Y, seen, 4, budget, 1e-12, chunks=2)
        assert len(trace) == budget + 1 and trace == alone_trace
        assert np.array_equal(params.C, alone.C) and np.array_equal(params.A, alone.A)
        assert np.array_equal(post.mean, alone_post.mean) and np.array_equal(post.cov, alone_post.cov)


def test_moments_of_batches_add_up_to_the_m_step_of_all():
    """The M step from Moments summed over batches of sequences (fill_shared's EM) is the M step of
    all the sequences at once."""
    rng = np.random.default_rng(7)
    p, Y = known_lds(rng, T=240)
    Yc, sc = lds.chunked(Y, rng.random(Y.shape) > 0.3, 4)  # four sequences of 60 frames
    Yc = np.where(sc, Yc, 0.0)
    whole = lds.m_step_batch(Yc, sc, lds.e_step_batch(p, Yc, sc), 1e-9)
    halves = [lds.moments(Yc[:, a:a + 2], sc[:, a:a + 2], lds.e_step_batch(p, Yc[:, a:a + 2], sc[:, a:a + 2]))
              for a in (0, 2)]
    split = (halves[0] + halves[1]).params(1e-9)
    for name in ("A", "Q", "C", "mu", "r", "m0", "V0"):
        np.testing.assert_allclose(getattr(split, name), getattr(whole, name), rtol=1e-8, atol=1e-12)


def short_trial_damage(trials, rng, last_start, blackout):
    """Each trial with a fifth of its entries missing and a black-out of `blackout` frames
    starting between frame 5 and `last_start`."""
    damaged = []
    for Y in trials:
        seen = rng.random(Y.shape) > 0.2
        start = rng.integers(5, last_start)
        seen[start:start + blackout] = False
        damaged.append(np.where(seen, Y, np.nan))
    return damaged


def test_one_lds_shared_by_short_trials_recovers_it_and_fills_better_than_their_own():
    """24 trials of 30 frames drawn from one known LDS (30 coordinates), a fifth of their entries
    missing and a black-out each: the shared model's EM never lowers the likelihood (with the
    prior on C, the likelihood plus log p(C)) and recovers the dynamics' spectrum either way;
    with the state dimension chosen from the data, as in a repair, it fills about as well as the
    true model and better than each trial's own LDS, which has 30 frames to learn from."""
    rng = np.random.default_rng(3)
    truth, _ = known_lds(rng, T=2, D=30)
    trials = [draw(truth, 30, rng) for _ in range(24)]
    damaged = short_trial_damage(trials, rng, 17, 8)
    for ridge in (0.0, lds.RIDGE):  # maximum likelihood, and with the prior on C (its objective)
        known_k = lds.fill_shared(damaged, state_dim=4, max_iter=60, tol=1e-10, frame="lab", ridge=ridge)
        trace = np.array(known_k[0].trace)
        assert (np.diff(trace) >= -1e-7 * np.abs(trace[1:])).all() and trace[-1] > trace[0]
        found = np.sort_complex(np.linalg.eigvals(known_k[0].params.A))
        expected = np.sort_complex(np.linalg.eigvals(truth.A))
        assert np.abs(found - expected).max() < 0.03, (ridge, found, expected)

    def err(fills):
        return np.sqrt(np.mean(np.concatenate([(f - Y)[np.isnan(d)] for f, Y, d in zip(fills, trials, damaged)]) ** 2))
    oracle = err([lds.predict(truth, lds.e_step(truth, np.nan_to_num(d), ~np.isnan(d)))[0] for d in damaged])
    own = err([f.values for f in lds.fill_trials(damaged, max_iter=60, tol=1e-10, frame="lab")])
    shared = err([f.values for f in lds.fill_shared(damaged, max_iter=60, tol=1e-10, frame="lab")])
    assert shared < 1.1 * oracle and shared < 0.85 * own, (shared, oracle, own)  # 0.353, 0.354, 0.463 measured


def test_groups_of_a_shared_fit_learn_their_own_dynamics_from_the_model_of_all():
    """Trials of two movements (two known LDSs, 4 states each) in one shared fit limited to 4
    states: one model for all cannot hold both, each group's model (EM continued from it on the
    group's pieces) can. Its EM never lowers the likelihood, and a trial of no group keeps the
    model of all."""
    rng = np.random.default_rng(5)
    a, _ = known_lds(rng, T=2, D=30)
    b, _ = known_lds(rng, T=2, D=30)
    b.A[:2, :2] = 0.97 * np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    models = [a] * 10 + [b] * 10
    trials = [draw(p, 40, rng) for p in models]
    damaged = short_trial_damage(trials, rng, 25, 10)
    labels = ["a"] * 10 + ["b"] * 9 + [None]
    one = lds.fill_shared(damaged, state_dim=4, frame="lab")
    grouped = lds.fill_shared(damaged, state_dim=4, frame="lab", groups=labels)

    def err(fills):  # over the trials of the two groups
        return np.sqrt(np.mean(np.concatenate([(f - Y)[np.isnan(d)] for f, Y, d in zip(fills, trials[:19], damaged)]) ** 2))
    oracle = err([lds.predict(p, lds.e_step(p, np.nan_to_num(d), ~np.isnan(d)))[0] for p, d in zip(models, damaged)])
    one_err, grouped_err = err([f.values for f in one]), err([f.values for f in grouped])
    assert grouped_err < 1.3 * oracle and grouped_err < 0.6 * one_err, (grouped_err, oracle, one_err)  # 0.395, 0.336, 1.025
    for k in (0, 10):
        trace = np.array(grouped[k].trace)
        assert len(trace) == lds.GROUP_ITER + 1 and (np.diff(trace) >= -1e-7 * np.abs(trace[1:])).all()
    assert grouped[0].params is grouped[9].params and grouped[0].params is not grouped[10].params
    assert np.array_equal(grouped[19].params.A, one[19].params.A) and np.array_equal(grouped[19].values, one[19].values)


def test_a_shared_fit_does_not_depend_on_which_way_a_trial_faces_in_the_room():
    """Trials of one movement facing different ways in the room: turning one of them about the
    vertical turns its fills with it and leaves the others' fills as they were, because each
    trial's body frame is turned to face as the first's (bodyframe.aligned) before the model is
    fitted. Without that, a trial's body frame faces the way it faced in its best-observed frame,
    and one model would learn every facing."""
    rng = np.random.default_rng(6)
    place = np.array([[0, 0, 1000], [250, 0, 1000], [0, 180, 1450], [-120, 60, 150], [120, -60, 150],
                      [40, 0, 1750]], float)

    def trial(facing, T=120):
        t = np.arange(T) / 60.0
        heading = facing + 0.6 * np.sin(0.7 * t + rng.uniform(0, 6))
        c, s = np.cos(heading), np.sin(heading)
        body = np.repeat(place[None], T, axis=0)
        body[:, 3:5, 0] += 150 * np.sin(2 * np.pi * 0.9 * t + rng.uniform(0, 6))[:, None] * np.array([1, -1])
        x = np.stack([c[:, None] * body[..., 0] - s[:, None] * body[..., 1],
                      s[:, None] * body[..., 0] + c[:, None] * body[..., 1], body[..., 2]], axis=2)
        x[..., :2] += np.stack([300 * t, 100 * np.sin(t)], axis=1)[:, None]
        X = (x + rng.normal(0, 2, x.shape)).reshape(T, -1)
        for m in rng.choice(6, 3, replace=False):
            a = rng.integers(5, 90)
            X[a:a + 25, 3 * m:3 * m + 3] = np.nan
        return X

    trials = [trial(f) for f in rng.uniform(-np.pi, np.pi, 5)]
    angle = 1.9
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    turned = list(trials)
    turned[3] = (trials[3].reshape(len(trials[3]), -1, 3) @ R.T).reshape(trials[3].shape)
    before = lds.fill_shared(trials, state_dim=4, max_iter=8)
    after = lds.fill_shared(turned, state_dim=4, max_iter=8)
    for k in (0, 1, 2, 4):
        assert np.allclose(after[k].values, before[k].values, atol=1e-6), k
    expected = (before[3].values.reshape(-1, 6, 3) @ R.T).reshape(before[3].values.shape)
    assert np.allclose(after[3].values, expected, atol=1e-6)


def test_the_shared_models_body_frame_is_averaged_over_a_second_of_each_trial(monkeypatch):
    """With the trials' rates, fill_shared estimates each body frame averaged over
    SHARED_FRAME_SECONDS of that trial (a frame estimated frame by frame from damaged clips
    jitters, and the model would learn the jitter as motion); without them, frame by frame. The
    fills change with the frame, and every trial's still map back into the room, onto what it
    observes."""
    rng = np.random.default_rng(8)
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    trials = []
    for a, b in ((0, 100), (100, 200)):
        X = rec.values[a:b].copy()
        for m in rng.choice(X.shape[1] // 3, 12, replace=False):
            s = rng.integers(0, 60)
            X[s:s + 30, 3 * m:3 * m + 3] = np.nan
        trials.append(X)
    asked = []
    estimate = lds.bodyframe.estimate
    monkeypatch.setattr(lds.bodyframe, "estimate", lambda v, *a, **k: asked.append(k.get("smooth")) or estimate(v, *a, **k))
    plain = lds.fill_shared(trials, state_dim=4, max_iter=5)
    smoothed = lds.fill_shared(trials, state_dim=4, max_iter=5, rates=[120.0, 60.0])
    assert asked == [1, 1, round(lds.SHARED_FRAME_SECONDS * 120), round(lds.SHARED_FRAME_SECONDS * 60)]
    assert not np.allclose(plain[0].values, smoothed[0].values)
    for fit, X in zip(smoothed, trials):  # in the room, where the trial is
        seen = ~np.isnan(X)
        assert np.sqrt(np.mean((fit.values - X)[seen] ** 2)) < 0.01 * np.nanstd(X)  # 0.001-0.0015 measured


def test_the_trials_of_a_movement_face_as_its_first_even_when_unlike_the_first_trial():
    """facing_one_way: trials turned to face as the first trial, then the trials of each group
    as the group's first. Five noisy turned copies of a lying body's shape, after a first trial
    whose shape matches every turn of theirs alike: turned to face that trial, they stay
    scattered; turned within their group, they agree to the noise."""
    from mocapfill.bodyframe import BodyFrame
    rng = np.random.default_rng(7)
    lying = np.array([[0, 0, 100], [800, 50, 150], [1600, -40, 120], [700, 300, 90], [700, -300, 90],
                      [1700, 0, 200]], float)
    # the first trial's horizontal layout q is orthogonal to the lying shape's p as complex
    # vectors (sum p conj(q) = 0): its best turn for a lying copy is set by the copy's noise
    p = lying[:, 0] + 1j * lying[:, 1]
    q = rng.normal(0, 300, 6) + 1j * rng.normal(0, 300, 6)
    q -= (q @ p.conj()) / (p @ p.conj()) * p
    first = np.c_[q.real, q.imag, np.linspace(0, 1700, 6)]

    def turned(shape, angle):
        c, s = np.cos(angle), np.sin(angle)
        return np.c_[c * shape[:, 0] - s * shape[:, 1], s * shape[:, 0] + c * shape[:, 1], shape[:, 2]]

    bodies = [BodyFrame(np.zeros((3, 3)), np.zeros(3), 2, first)]
    for angle in rng.uniform(-np.pi, np.pi, 5):
        shape = turned(lying + rng.normal(0, 5, lying.shape), angle)
        bodies.append(BodyFrame(np.zeros((3, 3)), np.full(3, -angle), 2, shape))

    def spread(frames):  # how far apart the group's turned shapes are, mm
        shapes = np.stack([f.shape for f in frames[1:]])
        return float(np.abs(shapes - shapes.mean(axis=0)).max())
    by_group = lds.facing_one_way(bodies, [None] + ["lying"] * 5)
    assert spread(by_group) < 30
    assert spread(lds.facing_one_way(bodies)) > 300
    assert by_group[0] is bodies[0] or np.array_equal(by_group[0].heading, bodies[0].heading)


def test_a_shared_fit_with_a_file_that_observes_nothing():
    """A file of the group with no observed value (a --cycles group's empty take) is left
    missing, without a warning, and the others are filled."""
    import warnings
    rng = np.random.default_rng(4)
    p, Y = known_lds(rng, T=150)
    X = Y.copy()
    X[40:70, :4] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fits = lds.fill_shared([X, np.full((60, Y.shape[1]), np.nan)], max_iter=5, checks=True, frame="lab")
    assert np.isfinite(fits[0].values).all() and np.isnan(fits[1].values).all()
    # in the body frame (turned to face as the first trial that observes something), first or not
    t = np.arange(80) / 60
    body = np.concatenate([np.c_[100 * np.sin(t + k), 100 * np.cos(1.3 * t + k), 800 * k + 30 * np.sin(2 * t)]
                           for k in range(4)], axis=1) + rng.normal(0, 3, (80, 12))
    body[20:40, 3:6] = np.nan
    for order in (1, -1):
        fits = lds.fill_shared([body, np.full((60, 12), np.nan)][::order], max_iter=3, checks=True)[::order]
        assert np.isfinite(fits[0].values).all() and np.isnan(fits[1].values).all(), order


def test_a_black_out_is_filled_from_the_dynamics():
    """Markers on circles (an exact LDS) lose every coordinate for half a second: the fill
    follows the circles, where the straight line across cuts through them."""
    rng = np.random.default_rng(2)
    T, M = 420, 8
    t = np.arange(T) / 120.0
    phase, radius = rng.uniform(0, 2 * np.pi, M), rng.uniform(100, 300, M)
    X = np.zeros((T, 3 * M))
    for m in range(M):
        X[:, 3 * m] = radius[m] * np.cos(2 * np.pi * 0.8 * t + phase[m])
        X[:, 3 * m + 1] = radius[m] * np.sin(2 * np.pi * 0.8 * t + phase[m])
        X[:, 3 * m + 2] = 1000 + 50 * np.sin(2 * np.pi * 1.6 * t + phase[m])
    X += rng.normal(size=X.shape)
    damaged = X.copy()
    damaged[200:260] = np.nan
    from mocapfill.recording import Recording
    rec = Recording(damaged, [f"M{m}" for m in range(M)], 120.0, "mm", "markers")
    done = pipeline.complete([rec], [damaged], methods.get("lds")(frame="lab"), np.random.default_rng(0),
                             pipeline.Processing())
    line = lds.bridged(X, ~np.isnan(damaged))
    fill_error = np.sqrt(np.mean((done.values[0] - X)[200:260] ** 2))
    line_error = np.sqrt(np.mean((line - X)[200:260] ** 2))
    assert fill_error < 3.0 < 30.0 < line_error, (fill_error, line_error)
    sd = done.sd[0][200:260]
    assert np.mean(np.abs(done.values[0] - X)[200:260] <= 2 * sd) > 0.8  # its sd covers the truth


def test_lds_repairs_a_real_trial_keeping_observed_values():
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    damaged = rec.values.copy()
    damaged[50:80, :12] = np.nan
    done = pipeline.complete([rec], [damaged], methods.get("lds")(max_iter=10), np.random.default_rng(0),
                             pipeline.Processing())
    seen = ~np.isnan(damaged)
    assert np.array_equal(done.values[0][seen], damaged[seen]) and not np.isnan(done.values[0]).any()
    assert (done.sd[0][~seen] > 0).all() and (done.sd[0][seen] == 0).all()
    assert np.sqrt(np.mean((done.values[0] - rec.values)[~seen] ** 2)) < 20.0
    # --validate fits lds without its checks (Method.for_validation): the same fills, another sd
    quick = pipeline.complete([rec], [damaged], methods.get("lds")(max_iter=10).for_validation(),
                              np.random.default_rng(0), pipeline.Processing())
    assert np.array_equal(quick.values[0], done.values[0]) and not np.allclose(quick.sd[0], done.sd[0])


def test_a_marker_seen_in_one_horizontal_coordinate_is_filled_in_the_body_frame():
    """A blank cell (one coordinate of a marker missing, the others there) crashed the body frame's
    LDS: turning about the vertical made both horizontal coordinates NaN where the model took them
    as observed (SVD did not converge). The model now leaves them out there; the observed ones are
    kept, and the lone coordinate is filled about as well as the whole marker would be."""
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    horizontal = [k for k in range(3) if k != bodyframe.up_axis(rec.values)]
    markers = np.arange(4, 10)
    lone = rec.values.copy()
    lone[50:80, :12] = np.nan
    whole = lone.copy()
    lone[100:140, 3 * markers + horizontal[0]] = np.nan
    whole[100:140, (3 * markers[:, None] + np.arange(3)).ravel()] = np.nan
    errors = []
    for damaged in (lone, whole):
        done = pipeline.complete([rec], [damaged], methods.get("lds")(max_iter=10), np.random.default_rng(0),
                                 pipeline.Processing())
        seen = ~np.isnan(damaged)
        assert np.array_equal(done.values[0][seen], damaged[seen]) and not np.isnan(done.values[0]).any()
        errors.append(np.sqrt(np.mean((done.values[0] - rec.values)[100:140, 3 * markers + horizontal[0]] ** 2)))
    assert errors[0] <= 1.05 * errors[1], errors  # 0.354 against 0.361 measured
    shared = lds.fill_shared([lone[:100], lone[100:]], max_iter=10)
    assert not any(np.isnan(f.values).any() for f in shared)


# the checks that calibrate `--method lds`'s sd in a trial without black-outs (LDS._fit)
AS_LDS = {"max_iter": lds.LDS().max_iter, "meet_data": True, "refits": lds.CALIBRATION_REFITS,
          "refit_iter": lds.CALIBRATION_REFIT_ITER}


def _coverage(name: str, options: MaskOptions, seeds=(0, 1, 2)) -> tuple[float, float]:
    """The share of the removed values within +-2 sd, the masks of `seeds` pooled (each drawn as
    `mocapfill mask` draws a file's), under the LDS's own sd and under the calibrated sd."""
    rec = formats.read(fixture(name))
    raw, calibrated = [], []
    for seed in seeds:
        X = np.where(damage(rec, dataclasses.replace(options, seed=seed), file_rng(seed, 0)), np.nan, rec.values)
        hidden = np.isnan(X)
        fit = lds.fill_trial(X, checks=True, **AS_LDS)
        err, sd = np.abs(fit.values - rec.values)[hidden], np.sqrt(fit.variance)[hidden]
        raw.append(err <= 2 * sd)
        calibrated.append(err <= 2 * sd * fit.sd_scale)
    return float(np.concatenate(raw).mean()), float(np.concatenate(calibrated).mean())


def test_the_sd_is_calibrated_on_cross_fitted_checks():
    """The LDS's own posterior sd is too small on real motion (every marker of a CMU dance
    excerpt damaged as `mocapfill mask --ratio 0.3 --segment-seconds 1` damages it: its +-2 sd
    holds 80 % of the true values); scaled so that the 90 % quantile of the refitted checks' |z|
    is a normal's (SD_QUANTILE), it holds 90-98 %, issue 24's band (96 % measured). The checks as
    `--method lds` makes them (LDS._fit: two folds, 20-iteration refits)."""
    raw, calibrated = _coverage("cmu_85_02_200.c3d", MaskOptions(ratio=0.3, segment_seconds=1.0))
    assert raw < 0.85 and 0.9 <= calibrated <= 0.98, (raw, calibrated)


def test_fewer_refits_give_the_same_checks_of_their_folds(monkeypatch):
    """`refits` folds of the checks are refitted, each exactly as when all are (its own EM run),
    the other folds left without checks, and `refit_iter` sets the refits' iterations, never the
    fill's; `lds` calibrates on two refits in a trial without black-outs (one from LONG_TRIAL_FRAMES
    frames) and on all of them in one whose black-outs get whole-frame checks, each of
    CALIBRATION_REFIT_ITER iterations (docs/results/lds-calibration)."""
    truth = formats.read(fixture("hdm_mm_200.c3d")).values
    X = truth.copy()
    X[40:70, :9] = np.nan
    X[120:150, 6:18] = np.nan
    every, two = lds.fill_trial(X, checks=True, max_iter=10), lds.fill_trial(X, checks=True, max_iter=10, refits=2)
    fold, _ = lds.check_folds(~np.isnan(X))
    seen = ~np.isnan(X)
    kept = seen & (fold < 2)
    assert np.array_equal(two.checks[kept], every.checks[kept]) and np.isnan(two.checks[seen & (fold >= 2)]).all()
    assert np.array_equal(two.values, every.values) and two.sd_scale != every.sd_scale
    shorter = lds.fill_trial(X, checks=True, max_iter=10, refits=2, refit_iter=5)
    assert np.array_equal(shorter.values, every.values) and not np.array_equal(shorter.checks[kept], two.checks[kept])
    for bad in ({"refits": 0}, {"refit_iter": 0}, {"refit_iter": 2.5}):
        with pytest.raises(ValueError):
            lds.fill_trial(X, checks=True, **bad)
    asked = []
    real = lds.fill_trial
    monkeypatch.setattr(lds, "fill_trial", lambda *a, **k: asked.append((k["refits"], k["refit_iter"])) or real(*a, **k))
    black, one_black = X.copy(), X.copy()
    black[90:100] = black[160:170] = np.nan  # whole-frame checks (blackout_blocks): four folds
    one_black[90:95] = np.nan  # too short a share of 200 frames for any whole-frame check: two
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    for damaged in (X, black, one_black):
        pipeline.complete([rec], [damaged], methods.get("lds")(max_iter=5), np.random.default_rng(0), pipeline.Processing())
    # a trial of LONG_TRIAL_FRAMES frames: one fold's checks are enough
    repeats = -(-lds.LONG_TRIAL_FRAMES // len(X))
    long = dataclasses.replace(rec, values=np.tile(rec.values, (repeats, 1)))
    pipeline.complete([long], [np.tile(X, (repeats, 1))], methods.get("lds")(max_iter=1), np.random.default_rng(0),
                      pipeline.Processing())
    assert asked == [(lds.CALIBRATION_REFITS, lds.CALIBRATION_REFIT_ITER), (lds.FOLDS, lds.CALIBRATION_REFIT_ITER),
                     (lds.CALIBRATION_REFITS, lds.CALIBRATION_REFIT_ITER), (1, lds.CALIBRATION_REFIT_ITER)]


def test_the_sd_is_calibrated_on_the_damaged_coordinates(monkeypatch):
    """With a fifth of the markers damaged, the checks of the intact markers are easier to
    predict than the damaged ones': calibrated on every coordinate's checks, the scale is smaller
    (on the CMU dance excerpt damaged as `mocapfill mask --ratio 0.5 --units-frac 0.2
    --segment-seconds 1` damages it, three masks pooled: 92.8 % within +-2 sd, against 97.8 % on
    the damaged coordinates' checks alone, which give 90-99 %)."""
    options = MaskOptions(ratio=0.5, units_frac=0.2, segment_seconds=1.0)
    raw, calibrated = _coverage("cmu_85_02_200.c3d", options)
    assert raw < 0.8 and 0.9 <= calibrated <= 0.99, (raw, calibrated)

    def every_coordinate(trial, folds, check_blackouts):  # check_z_scores without its choice of coordinates
        outside, inside = [], []
        for hide, (guess, guess_var) in folds:
            z = (guess - trial.data) / np.sqrt(guess_var)
            outside.append(z[hide & trial.seen & ~check_blackouts[:, None]])
            inside.append(z[hide & trial.seen & check_blackouts[:, None]])
        return outside, inside
    monkeypatch.setattr(lds, "check_z_scores", every_coordinate)
    assert _coverage("cmu_85_02_200.c3d", options)[1] < calibrated


def test_fills_meet_the_data_at_both_ends_of_each_gap():
    """The K states miss a slowly changing part of every coordinate, so the smoother's fill of a
    short black-out starts off the data (on a CMU dance excerpt, 4-frame black-outs: 1.4 mm off,
    where the line is 0.3 mm off). With the residual at the gap's ends bridged across it
    (meets_data, the method's default) the fill meets the data at both ends: its steps into and
    out of the gaps are those of the truth there, and it is no worse than the line."""
    truth = formats.read(fixture("cmu_85_02_200.c3d")).values
    X = truth.copy()
    starts = range(10, len(X) - 10, 25)
    for s in starts:
        X[s:s + 4] = np.nan
    seen = ~np.isnan(X)
    raw = lds.fill_trial(X)
    met = lds.fill_trial(X, meet_data=True)
    line = lds.bridged(truth, seen)

    def rmse(v):
        return np.sqrt(np.mean((v - truth)[~seen] ** 2))
    assert rmse(met.values) < 0.5 * rmse(raw.values) and rmse(met.values) <= rmse(line), \
        (rmse(met.values), rmse(raw.values), rmse(line))
    assert np.array_equal(met.values[seen], raw.values[seen])  # only the gaps move
    T, M = len(X), X.shape[1] // 3
    largest = largest_steps(X.reshape(T, M, 3), seen.reshape(T, M, 3).all(axis=2))  # per marker, mm

    def step(a, b):
        return np.linalg.norm((a - b).reshape(M, 3), axis=1)
    def worst(v):  # the largest step into or out of a gap, over the marker's largest observed step
        return max(max((step(v[s], X[s - 1]) / largest).max(), (step(X[s + 4], v[s + 3]) / largest).max()) for s in starts)
    # the truth's own steps there reach 1.02 x; the unbridged fill's 2.7 x
    assert worst(met.values) <= 1.25 < 2.0 <= worst(raw.values), (worst(met.values), worst(raw.values))


def test_black_out_checks_hide_whole_frames_like_the_black_outs():
    """A trial with black-outs gets checks of whole frames (blackout_blocks): blocks as long as
    the black-outs' length-weighted 75th percentile, as many as cover their share of the trial (at most a quarter),
    dealt to the folds in turn; a trial without black-outs gets none."""
    T, D = 1200, 12
    seen = np.ones((T, D), dtype=bool)
    assert (lds.blackout_blocks(seen) == -1).all()
    seen[::7, :3] = False  # marker gaps are not black-outs
    assert (lds.blackout_blocks(seen) == -1).all()
    for start in range(30, T - 12, 60):  # 12-frame black-outs, a fifth of the frames
        seen[start:start + 12] = False
    blocks = lds.blackout_blocks(seen)
    runs = lds.runs_of_true(blocks >= 0)
    assert {b - a for a, b in runs} == {12}
    assert 0.15 <= np.mean(blocks >= 0) <= 0.2 + 1e-9
    assert [int(blocks[a]) for a, _ in runs] == [k % lds.FOLDS for k in range(len(runs))]
    seen[:] = True  # three 12-frame black-outs to one of 24: the checks are as long as the hard quarter's
    for k, start in enumerate(range(30, T - 24, 60)):
        seen[start:start + (24 if k % 4 == 3 else 12)] = False
    black = ~seen.any(axis=1)
    assert lds.typical_gap(~black[:, None]) == 12
    assert {b - a for a, b in lds.runs_of_true(lds.blackout_blocks(seen) >= 0)} == {24}
    seen[:] = True
    seen[::2] = False  # black-outs on half the frames: the checks still hide at most a quarter
    assert np.mean(lds.blackout_blocks(seen) >= 0) <= lds.BLACKOUT_SHARE


def test_excursions_are_the_distance_moved_at_the_speed_around_the_run():
    """A black-out frame's excursion: the frames to the run's nearer observed end times the RMS
    frame step around the run; a run at the trial's start has one end."""
    T = 60
    data = np.zeros((T, 6))
    data[:, 0] = 2.0 * np.arange(T)  # one coordinate of six moves 2 units a frame
    data[:, 3] = np.where(np.arange(T) < 30, 0.0, 1.0 * np.arange(T))  # another from frame 30 on, 1 a frame
    hidden = np.zeros(T, dtype=bool)
    hidden[:4] = hidden[10:15] = hidden[40:48] = True
    u = lds.excursions(data, [(0, 4), (10, 15), (40, 48)], hidden)
    assert np.allclose(u[:4], np.array([4, 3, 2, 1]) * np.sqrt(4 / 6))
    assert np.allclose(u[10:15], np.array([1, 2, 3, 2, 1]) * np.sqrt(4 / 6))
    assert np.allclose(u[40:48], np.array([1, 2, 3, 4, 4, 3, 2, 1]) * np.sqrt(5 / 6))
    assert np.isnan(u[~hidden]).all()
    hidden[:] = True  # no observed step around a run: no excursion
    assert np.isnan(lds.excursions(data, [(10, 15)], hidden)).all()


def test_the_black_out_sd_grows_with_the_excursion_law_its_checks_follow():
    """Check blocks whose error / sd grows as excursion^0.8 frame by frame give the power 0.8
    back, the factor of each check entry, and a black-out frame's sd factor: (u / u0)^0.8, u0 the
    checks' median."""
    from types import SimpleNamespace
    rng = np.random.default_rng(3)
    T, D = 600, 6
    speed = np.repeat(rng.uniform(0.5, 4.0, T // 50), 50)  # the body's speed changes every 50 frames
    data = np.cumsum(speed[:, None] * np.ones((T, D)), axis=0)  # every coordinate steps `speed` a frame
    check = np.zeros(T, dtype=bool)
    blocks = [(20 + 50 * k, 20 + 50 * k + (10 if k % 2 else 25)) for k in range(T // 50 - 1)]
    for a, b in blocks:
        check[a:b] = True
    u = lds.excursions(data, blocks, check)
    for a, b in blocks:
        t = np.arange(a, b)
        assert np.allclose(u[a:b], np.minimum(t - a + 1, b - t) * speed[a])
    sd = 2.0
    folds = []
    for f in range(2):
        hide = np.zeros((T, D), dtype=bool)
        guess = data.copy()
        for k, (a, b) in enumerate(blocks):
            if k % 2 == f:
                hide[a:b] = True
                signs = np.where(rng.random((b - a, D)) < 0.5, -1.0, 1.0)
                guess[a:b] += signs * sd * 0.1 * u[a:b, None] ** 0.8  # |error| / sd exactly 0.1 u^0.8
        folds.append((hide, (guess, np.full((T, D), sd ** 2))))
    trial = SimpleNamespace(data=data, seen=np.ones((T, D), dtype=bool))
    power, reference, factors = lds._excursion_law(trial, folds, check)
    assert power == pytest.approx(0.8) and reference == pytest.approx(np.median(u[check]))
    for (hide, (guess, var)), factor in zip(folds, factors):
        z = ((guess - data) / np.sqrt(var))[hide]
        assert np.allclose(np.abs(z) / factor, 0.1 * reference ** 0.8)  # one |z| once shaped
    seen = np.ones((T, D), dtype=bool)
    seen[120:140] = seen[420:440] = False  # two black-outs, each within one speed
    shape = lds.blackout_shape(np.where(seen, data, np.nan), seen, power, reference)
    for a in (120, 420):
        t = np.arange(a, a + 20)
        assert np.allclose(shape[a:a + 20], (np.minimum(t - a + 1, a + 20 - t) * speed[a] / reference) ** 0.8)
    assert (shape[~(~seen).any(axis=1)] == 1).all()


def test_the_fill_and_its_validation_fit_side_by_side_write_the_same_bytes(tmp_path, monkeypatch):
    """A costly fit (Method.costly: lds) runs beside its --validate fit in two processes when the
    task has the machine's cores (repair._side_by_side): the files written are those of one after
    the other, to the byte. (On a one-core machine the two processes take turns on it.)"""
    import json

    from click.testing import CliRunner

    from mocapfill import parallel, repair
    from mocapfill.cli import main
    monkeypatch.setattr(parallel, "task_has_cores", lambda: True)

    def invoke(*args):
        result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    invoke("mask", fixture("hdm_mm_200.c3d"), "-o", tmp_path / "masked", "--ratio", "0.3", "--seed", "0")
    masked = tmp_path / "masked" / "hdm_mm_200.c3d"
    calls = []
    original = parallel.side_by_side
    monkeypatch.setattr(parallel, "side_by_side", lambda func, tasks: calls.append(func) or original(func, tasks))
    outputs = {}
    for mode, least in (("apart", 0), ("in turn", 10 ** 12)):
        monkeypatch.setattr(repair, "SIDE_BY_SIDE_VALUES", least)
        invoke("repair", masked, "-o", tmp_path / mode, "--method", "lds", "--param", "max_iter=5")
        outputs[mode] = [(tmp_path / mode / name).read_bytes() for name in ("hdm_mm_200.c3d", "hdm_mm_200.uncertainty.h5")]
        outputs[mode].append(json.loads((tmp_path / mode / "report.json").read_text())["files"][0]["validation"])
    assert calls == [repair._fill]  # the first repair only
    assert outputs["apart"] == outputs["in turn"]
