"""The default repair method `local`: each piece checked against what it must do exactly, then
against PredictMissingMarkers on a real excerpt with ground truth."""
import numpy as np
import pytest
from conftest import fixture
from scipy.spatial.transform import Rotation

from mocapfill import formats
from mocapfill.methods import local as L
from mocapfill.methods.practitioners import pmm_fill, pmm_predictions


def rigid_body_trial(frames=300, markers=8, seed=0):
    """Markers fixed on one body that turns and travels: positions [frames, 3M]."""
    rng = np.random.default_rng(seed)
    body = rng.normal(0, 100, (markers, 3))
    t = np.linspace(0, 3, frames)
    R = Rotation.from_rotvec(np.c_[np.sin(t), 0.5 * t, np.cos(2 * t)]).as_matrix()
    travel = np.c_[500 * t, 200 * np.sin(t), 1000 + 0 * t]
    return (np.einsum("tij,mj->tmi", R, body) + travel[:, None]).reshape(frames, 3 * markers)


def test_weighted_kabsch_recovers_rotations_and_centres():
    rng = np.random.default_rng(1)
    template = rng.normal(size=(5, 3))
    R = Rotation.random(20, random_state=2).as_matrix()
    shift = rng.normal(size=(20, 3))
    w = rng.uniform(0.5, 2, 5)
    centre0 = w @ template / w.sum()
    clouds = np.einsum("tij,kj->tki", R, template - centre0) + shift[:, None]
    R_hat, c_hat = L.weighted_kabsch(template, clouds, w)
    assert np.allclose(R_hat, R, atol=1e-10) and np.allclose(c_hat, shift, atol=1e-10)
    assert np.allclose(np.linalg.det(R_hat), 1.0)


def test_a_rigid_body_is_filled_exactly_and_meets_the_data_at_both_ends():
    truth = rigid_body_trial()
    X = truth.copy()
    X[100:160, 0:3] = np.nan   # one marker for 60 frames
    X[10:40, 6:9] = np.nan     # another, earlier
    result = L.local_fill(X)
    assert np.abs(result.values - truth).max() < 1e-6
    assert result.covered == result.gaps == 2
    # the posterior sd is 0 where observed and positive across the gaps
    assert (result.sd[~np.isnan(X)] == 0).all() and (result.sd[np.isnan(X)] >= 0).all()


def test_fills_are_continuous_with_the_observed_ends():
    """A skin marker drifts against its body: the fill still starts and ends on the data."""
    truth = rigid_body_trial(seed=3)
    drift = 15 * np.sin(np.linspace(0, 6, len(truth)))[:, None]
    truth[:, 0:3] += drift
    X = truth.copy()
    X[120:200, 0:3] = np.nan
    filled = L.local_fill(X).values[:, 0:3]
    truth = truth[:, 0:3]
    step = np.abs(np.diff(truth, axis=0)).max()
    assert np.abs(filled[120] - truth[119]).max() <= 2 * step
    assert np.abs(filled[199] - truth[200]).max() <= 2 * step
    # the body's motion is followed in the local frame: far better than the line across the gap
    line = np.linspace(truth[119], truth[200], 82)[1:-1]
    assert np.sqrt(np.mean((filled[120:200] - truth[120:200]) ** 2)) < 0.2 * np.sqrt(np.mean((line - truth[120:200]) ** 2))


def test_bridge_and_pretend_error():
    r = np.c_[np.arange(50.0), 2 * np.arange(50.0), np.zeros(50)]
    assert np.allclose(L._bridge_fill(r, 10, 20), r[10:20])   # linear residuals are bridged exactly
    assert L.pretend_error(r, 20, 25, reach=30) == pytest.approx(0.0, abs=1e-20)
    bumpy = r + np.where((np.arange(50) % 7 == 3)[:, None], 5.0, 0.0)
    assert L.pretend_error(bumpy, 20, 25, reach=30) > 0
    assert L.pretend_error(r[:3], 1, 2, reach=1) is None       # no room for a pretend gap


def test_pca_folds_give_out_of_sample_predictions():
    """With folds, a marker's prediction at a frame does not depend on its own value there."""
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    X = rec.values.copy()
    F, M = len(X), X.shape[1] // 3
    X[60:90, 0:3] = np.nan
    gaps = np.isnan(X).reshape(F, M, 3).any(axis=2)
    folds = (np.arange(F) * 8 // F) % 2 == 0
    base, _ = pmm_predictions(X, gaps, folds=folds)
    moved = X.copy()
    moved[150, 0:3] += 50.0
    again, _ = pmm_predictions(moved, gaps, folds=folds)
    assert np.allclose(base[150, 0:3], again[150, 0:3])
    in_sample, _ = pmm_predictions(moved, gaps)
    assert not np.allclose(in_sample[150, 0:3], base[150, 0:3])  # without folds it does depend


def test_heavy_damage_is_filled_completely_in_passes():
    truth = rigid_body_trial(markers=10, seed=4)
    rng = np.random.default_rng(5)
    X = truth.copy()
    for m in range(10):  # every marker misses a third of the trial somewhere
        s = int(rng.integers(0, 200))
        X[s:s + 100, 3 * m:3 * m + 3] = np.nan
    first = L._local_pass(X, 6, 2.0, 3.0, True, "marker", None, line=False)
    result = L.local_fill(X)
    assert np.isnan(first.values).any() and not np.isnan(result.values).any()
    assert result.covered == result.gaps
    # the later passes use earlier fills as neighbours: still a rigid body, still nearly exact
    assert np.sqrt(np.nanmean((result.values - truth) ** 2)) < 1.0


def test_gaps_no_pass_can_fill_get_the_line_across_them():
    # each marker is seen on 12 of 60 frames only, the six windows staggered: no gap has three
    # neighbours observed throughout it and no frame is complete, so the neighbour passes fill
    # nothing; version 2 stopped there and left every gap empty
    truth = rigid_body_trial(frames=60, markers=6, seed=2)
    X = truth.copy()
    for m in range(6):
        seen = np.zeros(60, dtype=bool)
        seen[10 * m:10 * m + 12] = True
        X[~seen, 3 * m:3 * m + 3] = np.nan
    first = L._local_pass(X, 6, 2.0, 3.0, True, "marker", None, line=False)
    assert np.isnan(first.values[np.isnan(X)]).all()
    result = L.local_fill(X)
    assert not np.isnan(result.values).any() and result.covered == result.gaps == 10
    np.testing.assert_array_equal(result.values[~np.isnan(X)], X[~np.isnan(X)])
    P = X.reshape(60, 6, 3)
    for m in range(6):  # the line across each gap (held at a trial end), exactly
        for s, e in [(0, 10 * m), (10 * m + 12, 60)]:
            if e > s:
                np.testing.assert_allclose(result.values[s:e, 3 * m:3 * m + 3], L._bridge_fill(P[:, m], s, e))


def test_beats_predict_missing_markers_on_a_real_excerpt():
    """HDM05 excerpt (200 frames, 44 markers): four markers lose 40-frame stretches while the
    others are seen; both methods fill the same gaps, `local` must be clearly closer."""
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    truth = rec.values
    X = truth.copy()
    for m, s in [(3, 20), (11, 70), (25, 120), (40, 150)]:
        X[s:s + 40, 3 * m:3 * m + 3] = np.nan
    removed = np.isnan(X)
    local = L.local_fill(X)
    pmm, _ = pmm_fill(X)
    rmse_local = np.sqrt(np.mean((local.values - truth)[removed] ** 2))
    rmse_pmm = np.sqrt(np.mean((pmm - truth)[removed] ** 2))
    assert rmse_local < 0.8 * rmse_pmm, (rmse_local, rmse_pmm)
    # the estimated error is of the right size: within a factor 4 of the true RMSE
    sd = np.sqrt(np.mean(local.sd[removed] ** 2))
    assert rmse_local / 4 < sd < 4 * rmse_local, (sd, rmse_local)


def test_a_frame_where_every_marker_is_missing():
    truth = rigid_body_trial(seed=6)
    X = truth.copy()
    X[150] = np.nan              # nothing seen in one frame
    X[140:170, 0:3] = np.nan     # and a marker's gap around it
    result = L.local_fill(X)
    assert not np.isnan(result.values).any()
    step = np.abs(np.diff(truth, axis=0)).max()
    assert np.abs(result.values[150] - truth[150]).max() < 2 * step   # the line between its neighbours
    others = np.ones(len(X), bool)
    others[150] = False
    assert np.abs(result.values[others] - truth[others]).max() < 1e-6    # the marker's gap still exact


def test_a_black_out_of_polynomial_motion_is_bridged_exactly():
    """Every coordinate a quintic in time: the quintic spline through the frames around a
    black-out reproduces it, the pretend black-outs say so (the line and the cubic miss them),
    and the fill carries the curvature the line cannot; at a trial's end the nearest frame is held."""
    from mocapfill.methods import blackouts
    t = np.arange(300) / 100.0
    coef = np.random.default_rng(3).normal(0, 50, (6, 12))
    truth = np.column_stack([np.polyval(c, t - 1.5) for c in coef.T])
    X = truth.copy()
    empty = np.zeros(len(X), bool)
    empty[120:160] = empty[280:] = True
    X[empty] = np.nan
    values, sd = blackouts.fill(X, X, empty)
    line = np.column_stack([np.interp(np.arange(300), np.flatnonzero(~empty), X[~empty, c]) for c in range(12)])
    assert np.abs(values[120:160] - truth[120:160]).max() < 1e-6 * np.abs(truth).max()
    assert np.abs(line[120:160] - truth[120:160]).max() > 1.0  # mm: the line misses it
    assert np.all(sd[120:160] < 1e-6 * np.abs(truth).max())    # and the pretend black-outs knew it
    assert np.array_equal(values[280:], np.repeat(X[279:280], 20, axis=0))


def test_black_outs_on_a_real_trial_beat_the_line_with_an_honest_sd():
    """CMU 85_02 excerpt (a dance), black-outs of 5-40 frames: local bridges them from the motion
    on both sides well below the line's error (0.38 x measured; it drew the line before, 1.6-1.9 x
    interp on the shared trials), and its +-2 sd band holds most true values (92 % measured)."""
    truth = formats.read(fixture("cmu_85_02_200.c3d")).values
    X = truth.copy()
    runs = [(20, 25), (60, 75), (110, 150), (175, 185)]
    for a, b in runs:
        X[a:b] = np.nan
    hidden = np.isnan(X) & ~np.isnan(truth)
    result = L.local_fill(X)
    kept = np.flatnonzero(~np.isnan(X).all(axis=1))
    line = np.column_stack([np.interp(np.arange(len(X)), kept, X[kept, c]) for c in range(X.shape[1])])
    err = np.sqrt(np.mean((result.values - truth)[hidden] ** 2))
    err_line = np.sqrt(np.mean((line - truth)[hidden] ** 2))
    assert err < 0.6 * err_line, (err, err_line)
    cover = np.mean(np.abs(result.values - truth)[hidden] <= 2 * result.sd[hidden])
    assert 0.8 < cover <= 1.0, cover


def _oscillating_markers(frames=400, markers=12, seed=0):
    """Markers driven by two smooth oscillations (the state of a 4-dimensional LDS; non-rigid):
    [frames, 3M] in mm."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 100.0
    phase = [2 * np.pi * f * t for f in rng.uniform(0.4, 1.1, 2)]
    states = np.column_stack([np.sin(phase[0]), np.cos(phase[0]), np.sin(phase[1]), np.cos(phase[1])])
    return 1000 + states @ rng.normal(0, 80, (4, 3 * markers))


def test_heavy_damage_brings_in_the_trials_dynamics():
    """Every marker losing half its frames (no intact marker) is heavy damage: `local` weighs a
    dynamics predictor with its neighbour-based fills by their pretend-gap scores, gap by gap. An
    exact predictor (the truth itself) is found out by its cross-fitted scores and takes the
    fills; a fifth of the markers damaged is not heavy, nor are black-outs alone, and the fill is
    exactly the one without the dynamics. (On the shared trials the LDS's gain is measured in docs/results/heavy-damage.)"""
    truth = _oscillating_markers()
    X = truth.copy().reshape(400, 12, 3)
    for m in range(12):  # 25-frame gaps every 50 frames, staggered: half the markers seen at each frame
        for start in range(5 + 4 * m, 370, 50):
            X[start:start + 25, m] = np.nan
    X = X.reshape(400, 36)
    assert L.heavily_damaged(X) and not np.isnan(X).all(axis=1).any()
    hidden = np.isnan(X)
    exact = L.local_fill(X, weighting="gap", dynamics=(truth, truth)).values
    without = L.local_fill(X, weighting="gap").values
    rmse = {name: np.sqrt(np.mean((out - truth)[hidden] ** 2)) for name, out in (("exact", exact), ("without", without))}
    assert rmse["exact"] < 0.01 * rmse["without"], rmse
    rmse["auto"] = np.sqrt(np.mean((L.Local().fill_trial(X).values - truth)[hidden] ** 2))  # the trial's own LDS
    assert rmse["auto"] < 0.6 * rmse["without"], rmse  # 18.4 against 42.7 mm measured
    light = truth.copy()
    light[100:140, 0:3] = light[200:230, 6:9] = np.nan
    assert not L.heavily_damaged(light)
    blackouts = truth.copy()
    blackouts[::4] = np.nan  # a quarter of the frames blacked out: not heavy, the rest is intact
    assert not L.heavily_damaged(blackouts)
    np.testing.assert_array_equal(L.Local().fill_trial(blackouts).values,
                                  L.Local(dynamics="off").fill_trial(blackouts).values)
    assert L.heavily_damaged(np.where(np.arange(400)[:, None] % 4 == 0, np.nan, X))  # black-outs and heavy damage
    np.testing.assert_array_equal(L.Local().fill_trial(light).values, L.Local(dynamics="off").fill_trial(light).values)


def test_lds_checks_are_cross_fitted():
    """lds.fill_trial's checks predict each observed entry from a model fitted without it: their
    error is far above the posterior mean's at those entries (which saw them), yet they track
    the data (well below the data's own spread)."""
    from mocapfill.methods import lds
    truth = formats.read(fixture("hdm_mm_200.c3d")).values
    X = truth.copy()
    rng = np.random.default_rng(2)
    for m in range(X.shape[1] // 3):
        a = int(rng.integers(0, 150))
        X[a:a + 30, 3 * m:3 * m + 3] = np.nan
    seen = ~np.isnan(X)
    fit = lds.fill_trial(X, checks=True)
    in_sample = np.sqrt(np.mean((fit.values - X)[seen] ** 2))
    crossed = np.sqrt(np.mean((fit.checks - X)[seen] ** 2))
    spread = np.sqrt(np.mean((X - np.nanmean(X, axis=0))[seen] ** 2))
    assert 3 * in_sample < crossed < 0.7 * spread, (in_sample, crossed, spread)  # 0.71, 6.4, 10.0 mm measured


def _every_marker_damaged(truth, shift):
    """The 400-frame, 12-marker trial with every marker losing 25 of every 50 frames, each
    marker's gaps 4 frames after the previous one's, all `shift` frames later (heavily damaged)."""
    X = truth.copy().reshape(400, 12, 3)
    for m in range(12):
        for start in range(5 + shift + 4 * m, 370, 50):
            X[start:start + 25, m] = np.nan
    return X.reshape(400, 36)


def test_files_share_one_lds_under_heavy_damage(monkeypatch):
    """With two or more files (--cycles), the heavily damaged ones get their dynamics predictor
    from one LDS fitted to all of them (lds.fill_shared), the lightly damaged ones none, and a
    file alone keeps its own; fill_trials given those pairs fits no LDS of its own."""
    from mocapfill.methods import lds
    truth = _oscillating_markers()
    heavy = [_every_marker_damaged(truth, shift) for shift in (0, 17)]
    light = truth.copy()
    light[100:140, 0:3] = np.nan
    method = L.Local()
    pairs = method.shared_dynamics([heavy[0], light, heavy[1]])
    assert pairs[1] is None and method.shared_dynamics([heavy[0]]) == [None]
    for (values, checks), X in zip((pairs[0], pairs[2]), heavy):
        assert np.isfinite(values[np.isnan(X)]).all() and np.isfinite(checks[~np.isnan(X)]).all()
    monkeypatch.setattr(lds, "fill_trials", lambda *a, **k: pytest.fail("local fitted its own LDS"))
    shared = method.fill_trials(heavy, dynamics=[pairs[0], pairs[2]])
    without = L.Local(dynamics="off").fill_trials(heavy)
    rmse = {name: np.sqrt(np.mean(np.concatenate([(f.values - truth)[np.isnan(X)] for f, X in zip(fills, heavy)]) ** 2))
            for name, fills in (("shared", shared), ("without", without))}
    assert rmse["shared"] < 0.6 * rmse["without"], rmse  # 8.1 against 40.3 mm measured


def test_the_files_of_a_movement_share_its_own_lds():
    """With a class per file (a cut table's), local asks fill_shared for a model per class (its
    `groups`), and gives each heavily damaged file its own fit's pair; without classes, one model
    for all."""
    from types import SimpleNamespace

    from mocapfill.methods import lds
    truth = _oscillating_markers()
    trials = [_every_marker_damaged(truth, shift) for shift in (0, 9, 17)]
    light = truth.copy()
    light[100:140, 0:3] = np.nan
    trials.append(light)
    calls = []

    def fake(datas, **options):  # what local asks for (the fit itself: test_lds)
        fits = [SimpleNamespace(values=np.full_like(d, k), checks=np.full_like(d, -k)) for k, d in enumerate(datas)]
        calls.append((len(datas), options.get("groups"), fits))
        return fits
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(lds, "fill_shared", fake)
        pairs = L.Local().shared_dynamics(trials, ["walk", "walk", "run", "walk"])
        assert L.Local().shared_dynamics(trials)[0] is not None
    assert [(n, groups) for n, groups, _ in calls] == [(4, ["walk", "walk", "run", "walk"]), (4, None)]
    fits = calls[0][2]
    for k in range(3):
        assert pairs[k][0] is fits[k].values and pairs[k][1] is fits[k].checks
    assert pairs[3] is None  # lightly damaged: no dynamics predictor


def test_template_fill_places_a_never_seen_marker_from_other_trials():
    """The same rigid body in two trials: a marker the target never sees is placed exactly."""
    donor = rigid_body_trial(seed=7)
    target_truth = rigid_body_trial(seed=7, frames=200)[::-1].copy()  # other poses of the same body
    X = target_truth.copy()
    X[:, 6:9] = np.nan
    X[50:60, 0:3] = np.nan  # a neighbour with a gap of its own
    placed, sd = L.template_fill(X, 2, [donor])
    assert np.abs(placed - target_truth[:, 6:9])[np.r_[0:50, 60:200]].max() < 1e-6
    assert (sd < 1e-6).all()
    assert L.template_fill(X, 2, [np.full_like(donor, np.nan)]) is None


def factor_data(F=400, D=15, K=3, seed=0, missing=0.25):
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(D, K))
    truth = rng.normal(size=(F, K)) @ W.T + 0.05 * rng.normal(size=(F, D)) + 10.0
    X = truth.copy()
    X[rng.random((F, D)) < missing] = np.nan
    return X, truth


def test_factor_em_never_lowers_the_likelihood_and_recovers_missing_entries():
    from mocapfill.methods import factor_frames as FF
    X, truth = factor_data()
    model = FF.fit(X, 3, iterations=60, tol=0)
    assert len(model.trace) == 61
    assert np.diff(model.trace).min() > -1e-8 * abs(model.trace[-1])
    # the likelihood is the Gaussian's: compare one frame with a dense evaluation
    from scipy.stats import multivariate_normal
    t = 7
    o = ~np.isnan(X[t])
    C = model.W @ model.W.T + np.diag(model.psi)
    dense = sum(multivariate_normal(model.mu[o2], C[np.ix_(o2, o2)]).logpdf(X[k, o2])
                for k in range(len(X)) for o2 in [~np.isnan(X[k])])
    assert FF.log_likelihood(X, model) == pytest.approx(dense, rel=1e-9)
    filled = np.where(np.isnan(X), model.predict(X), X)
    assert np.sqrt(np.mean((filled - truth)[np.isnan(X)] ** 2)) < 0.15  # noise 0.05, signal ~1.7
    assert o.any()


def test_factor_leave_out_by_woodbury_equals_a_direct_posterior():
    from mocapfill.methods import factor_frames as FF
    X, _ = factor_data(seed=1)
    model = FF.fit(X, 3, iterations=20)
    cols = np.arange(6, 9)
    direct = model.predict(X, drop=cols)[:, cols]
    assert np.allclose(FF.LeaveOut.of(model, X).predict(cols, 0, len(X)), direct, atol=1e-10)
    assert np.allclose(FF.LeaveOut.of(model, X).predict(cols, 100, 150), direct[100:150], atol=1e-10)


def test_reachable_rules_out_a_fill_faster_than_any_marker():
    x = np.zeros((10, 3))
    x[:, 0] = np.arange(10.0)  # 1 unit per frame
    x[3:7] = np.nan
    line = np.stack([np.arange(3.0, 7.0), np.zeros(4), np.zeros(4)], axis=1)
    assert L.reachable(line, x, 3, 7, speed=1.0)
    jump = line.copy()
    jump[1, 1] = 5.0  # 5 units off the path, 2 frames from either end
    assert not L.reachable(jump, x, 3, 7, speed=2.0)
    assert L.reachable(jump, x, 3, 7, speed=3.0)
    assert L.reachable(jump, x, 3, 7, speed=np.inf)
    assert L.max_speed(x.reshape(10, 1, 3), ~np.isnan(x).any(axis=1)[:, None]) == pytest.approx(1.0)


def test_no_fill_lands_where_no_marker_could_reach():
    """A 20-frame benchmark sequence (fixtures/local_blowup.npz) where the weighted PCA, fitted on
    a few frames, put a marker 45 m from its gap ends: every fill must now stay within twice the
    fastest observed marker speed of the gap's ends, and its error within the sequence's scale."""
    data = np.load(fixture("local_blowup.npz"))
    X, truth = data["damaged"], data["truth"]
    result = L.local_fill(X)
    P = X.reshape(len(X), -1, 3)
    seen = ~np.isnan(P).any(axis=2)
    speed = L.SPEED_MARGIN * L.max_speed(P, seen)
    filled = result.values.reshape(P.shape)
    for i, s, e in L.gaps_of(~seen):
        assert L.reachable(filled[s:e, i], P[:, i], s, e, speed) or np.isnan(filled[s:e, i]).all()
    error = np.linalg.norm((result.values - truth).reshape(P.shape), axis=2)[~seen]
    assert np.nanmax(error) < 600.0  # mm; 44 952 before the check, 300 with it
    assert np.sqrt(np.nanmean(error ** 2)) < 150.0  # 78 with it


def two_segment_trial(frames=900, still=250, seed=0):
    """A thigh (6 markers), a shank (4 markers) hinged at a knee, and a pelvis marker on a third
    body. For the first `still` frames the subject stays in place (a 17-degree sway of each
    joint); then the whole leg rolls and travels while the knee flexes and the pelvis marker swings
    on its own."""
    rng = np.random.default_rng(seed)
    sway = 0.3 * np.sin(np.arange(frames) / 15.0) * (np.arange(frames) < still)
    thigh = np.array([[0, 0, 0], [60, 20, -150], [-40, 30, -300], [30, -50, -380.0], [-60, -30, -100],
                      [50, 60, -250]])
    shank = np.array([[20, 40, -500], [-30, -20, -620], [40, 10, -750], [0, 60, -780.0]])
    pelvis = np.array([[0, 120, 150.0]])
    knee, hip = np.array([0, 0, -420.0]), np.array([0, 40, 60.0])
    t = np.clip(np.arange(frames) - still, 0, None) / 120.0
    roll = Rotation.from_rotvec(np.c_[1.5 * np.sin(0.7 * t) + sway, 0.3 * t, 0 * t]).as_matrix()
    flex = Rotation.from_rotvec(np.c_[1.2 * (1 - np.cos(t)) + sway, 0 * t, 0 * t]).as_matrix()
    swing = Rotation.from_rotvec(np.c_[1.6 * np.sin(1.3 * t) - sway, 0 * t, 0 * t]).as_matrix()
    travel = np.c_[300 * t, 0 * t, 800 + 0 * t]
    th = np.einsum("tij,mj->tmi", roll, thigh)
    sh = np.einsum("tij,tjk,mk->tmi", roll, flex, shank - knee) + np.einsum("tij,j->ti", roll, knee)[:, None]
    pv = np.einsum("tij,tjk,mk->tmi", roll, swing, pelvis - hip) + np.einsum("tij,j->ti", roll, hip)[:, None]
    P = np.concatenate([th, sh, pv], axis=1) + travel[:, None] + rng.normal(0, 0.3, (frames, 11, 3))
    return P.reshape(frames, 33)


def test_a_marker_seen_only_while_still_is_carried_by_its_own_segment():
    """03_rolling's knee marker, with ground truth: marker 0 (thigh) is seen only in the first
    frames, and its partners have staggered gaps, so no three are seen throughout its gap. Every
    marker looks rigid with it there; the template predictor's groups must include the thigh (the
    only partners that keep their distances through the roll) and carry it there."""
    truth = two_segment_trial()
    X = truth.copy()
    X[250:, 0:3] = np.nan
    for k, m in enumerate(range(1, 11)):  # staggered 120-frame gaps of every partner, two at a time
        a = 260 + 60 * k
        X[a:a + 120, 3 * m:3 * m + 3] = np.nan
    P, seen = X.reshape(len(X), 11, 3), ~np.isnan(X.reshape(len(X), 11, 3)).any(axis=2)
    spread = L.distance_spread(P)
    groups = L.rigid_groups(P, seen, spread, 0, 250, len(X), np.arange(250))
    assert any(set(g) <= {1, 2, 3, 4, 5} for g in groups)  # the thigh
    # the template predictor alone carries marker 0 on the thigh to within the noise
    floor = 1e-3 * np.median(spread[np.isfinite(spread)])
    fill, _, _ = L._template(P, seen, spread, floor, 0, 250, len(X), 3 * len(X), 2.0)
    assert np.sqrt(np.mean((fill - truth[250:, 0:3]) ** 2)) < 1.0
    error = {}
    for template in (False, True):
        filled = L.local_fill(X, template=template).values
        error[template] = np.sqrt(np.mean((filled[250:, 0:3] - truth[250:, 0:3]) ** 2))
    # weighed against the rigid frame of the partners' own fills, it lowers the error by more than half
    assert error[True] < 10.0 and error[True] < 0.4 * error[False], error
    # the thigh's shape is kept: marker 0's distance to marker 2, where 2 is seen, stays that of
    # the first frames
    filled = L.local_fill(X).values.reshape(len(X), 11, 3)
    seen2 = np.flatnonzero(seen[250:, 2]) + 250
    d = np.linalg.norm(filled[seen2, 0] - filled[seen2, 2], axis=1)
    error = np.abs(d - np.linalg.norm(truth[0, 0:3] - truth[0, 6:9]))
    assert np.median(error) < 5.0 and error.max() < 15.0  # of a 305-mm distance


def test_wander_error_is_the_residuals_distance_from_the_held_end():
    r = np.full((20, 3), np.nan)
    r[:8] = 1.0
    assert L.wander_error(r, 8, 20) == 0.0  # a constant residual: a held correction is exact
    r[:4] = 3.0  # half the observed frames 2 away in each coordinate from r[7]
    assert np.isclose(L.wander_error(r, 8, 20), 0.5 * 4.0)
    r[15:] = 0.0  # frames after the gap: measured from r[15], the nearer end there
    assert np.isclose(L.wander_error(r, 8, 15), (4 * 4.0 + 0 * 9) / 13)
    assert L.wander_error(np.full((5, 3), np.nan), 1, 3) is None


def test_column_medians_and_quantiles_are_numpys_to_the_bit():
    """nanstats replaces numpy's per-column nanmedian/nanquantile loops in rigid_groups: the same
    numbers, NaN and inf columns included."""
    import warnings

    from mocapfill.methods.nanstats import column_median, column_quantile
    rng = np.random.default_rng(4)
    for trial in range(300):
        a = rng.normal(size=(int(rng.integers(1, 40)), int(rng.integers(1, 9)))) * 10.0 ** rng.uniform(-3, 3)
        a[rng.random(a.shape) < rng.uniform(0, 0.9)] = np.nan
        if trial % 5 == 0:
            a[rng.random(a.shape) < 0.1] = np.inf
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
            assert np.array_equal(column_median(a), np.nanmedian(a, axis=0), equal_nan=True)
            for q in (0.9, 0.95):
                assert np.array_equal(column_quantile(a, q), np.nanquantile(a, q, axis=0), equal_nan=True)


def test_trials_filled_together_are_filled_as_alone():
    """Under heavy damage `local` fits each trial's LDS; fill_trials runs the fits of several
    trials side by side (a benchmark's clips, a file and its --validate copy): each trial gets the
    fill it gets alone, to the bit."""
    truth = formats.read(fixture("cmu_85_02_200.c3d")).values
    T, M = len(truth), truth.shape[1] // 3
    trials = []
    for offset in (0, 13):  # every marker losing 20-frame runs, staggered: heavily damaged
        X = truth.copy().reshape(T, M, 3)
        for m in range(M):
            for start in range(offset + 3 * (m % 10), T - 20, 40):
                X[start:start + 20, m] = np.nan
        trials.append(X.reshape(T, -1))
    method = L.Local()
    assert all(L.heavily_damaged(X) for X in trials)
    together = method.fill_trials(trials)
    for X, fill in zip(trials, together):
        alone = method.fill_trial(X)
        assert np.array_equal(fill.values, alone.values, equal_nan=True)
        assert np.array_equal(fill.sd, alone.sd, equal_nan=True)


def test_best_rotations_are_the_svd_kabsch_rotations_even_for_reflections_and_three_points():
    """Horn's quaternion rotations (whole-array steps) against the SVD's, R = V diag(1, 1,
    det(V U^T)) U^T: random H (half of them with det < 0, where the SVD's best orthogonal matrix
    is a reflection), three-point clouds (H of rank 2) and nearly collinear ones (sigma_2 / sigma_1
    from 1e-16 to 1e-2, where Horn's eigenvalue loses its digits and the SVD takes over: without
    it they fell 1.5e-8 short), each a proper rotation whose tr(R H) is at least the SVD's."""
    rng = np.random.default_rng(4)
    template = rng.normal(size=(1000, 3, 3))
    template -= template.mean(axis=1, keepdims=True)
    moved = template @ Rotation.random(1000, random_state=5).as_matrix().transpose(0, 2, 1)
    U, V = (np.linalg.qr(rng.normal(size=(5000, 3, 3)))[0] for _ in range(2))
    sigma = np.c_[np.ones(5000), 10 ** rng.uniform(-16, -2, (5000, 2))]
    cases = {"random": rng.normal(size=(2000, 3, 3)),
             "three points": np.einsum("tki,tkj->tij", template, moved + 0.05 * rng.normal(size=moved.shape)),
             "nearly collinear": U @ (sigma[:, :, None] * V)}
    assert (np.linalg.det(cases["random"]) < 0).mean() > 0.4
    for name, H in cases.items():
        R, R_svd = L.best_rotations(H), L._svd_rotations(H)
        assert np.allclose(np.einsum("tij,tjk->tik", R.transpose(0, 2, 1), R), np.eye(3), atol=1e-12), name
        assert np.allclose(np.linalg.det(R), 1.0), name
        score, score_svd = np.einsum("tij,tji->t", R, H), np.einsum("tij,tji->t", R_svd, H)  # tr(R H)
        assert (score >= score_svd - 1e-11 * np.abs(H).sum(axis=(1, 2))).all(), name
        if name != "nearly collinear":  # determined: the same rotation
            assert np.abs(R - R_svd).max() < 1e-9, name
