"""pmm, kalman and spline: faithful to their published descriptions, and honest when they cannot work."""
import numpy as np
import pytest

from mocapfill import formats, methods, pipeline
from mocapfill.errors import MethodError
from mocapfill.methods import FitContext
from mocapfill.methods.practitioners import kalman_smooth, marker_distances, pmm_fill, spline_fill

from conftest import fixture, rmse, shared


def hdm_with_gap(marker=33, start=30, stop=170):
    """CMU 85_02 (the subject moves throughout): one marker loses 140 frames (1.2 s)."""
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    damaged = rec.values.copy()
    damaged[start:stop, 3 * marker:3 * marker + 3] = np.nan
    return rec, damaged


@pytest.mark.parametrize("strategy", ["local", "joint"])
@pytest.mark.parametrize("marker", [5, 20, 33, 40])
def test_pmm_fills_one_marker_from_its_observed_neighbours(strategy, marker):
    """A 1.2 s gap in one marker of a real trial, every other marker observed: the weighted PCA
    recovers it to a few mm, where interpolation along time is off by centimetres."""
    rec, damaged = hdm_with_gap(marker)
    filled, reason = pmm_fill(damaged, strategy=strategy)
    assert reason is None and not np.isnan(filled).any()
    gap = np.isnan(damaged)
    err_pmm = rmse(filled[gap], rec.values[gap])
    interp = methods.get("interp")().fit(damaged[None], np.random.default_rng(0)).mean[0]
    err_interp = rmse(interp[gap], rec.values[gap])
    assert err_pmm < 10.0 and err_pmm < err_interp / 2, (err_pmm, err_interp)
    np.testing.assert_array_equal(filled[~gap], damaged[~gap])


def test_pmm_gaps_in_several_markers_at_once():
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    damaged = rec.values.copy()
    damaged[20:80, 3 * 5:3 * 6] = np.nan
    damaged[50:120, 3 * 20:3 * 21] = np.nan  # overlaps the first gap in time
    damaged[150:190, 3 * 30:3 * 31] = np.nan
    for strategy in ("local", "joint"):
        filled, reason = pmm_fill(damaged, strategy=strategy)
        gap = np.isnan(damaged)
        assert reason is None and rmse(filled[gap], rec.values[gap]) < 25.0


def test_pmm_without_a_complete_frame_says_so_and_fills_nothing():
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    damaged = rec.values.copy()
    for m in range(44):  # frame f lacks marker f mod 44: no frame is complete
        damaged[m::44, 3 * m:3 * m + 3] = np.nan
    assert np.isnan(damaged).any(axis=1).all()
    completion = methods.get("pmm")(strategy="joint").fit(damaged[None], np.random.default_rng(0))
    assert "no complete frame" in completion.info["unfilled"]
    assert np.isnan(completion.mean).sum() == np.isnan(damaged).sum()


def test_pmm_refuses_bvh_channels():
    Y = np.zeros((1, 10, 6))
    Y[0, 2:4, 0] = np.nan
    with pytest.raises(MethodError, match="marker coordinates"):
        methods.get("pmm")().fit(Y, np.random.default_rng(0), FitContext(kind="channels"))


def test_pmm_weight_scale_is_in_data_units():
    """The same trial normalised (as the pipeline does) gives the same fill as in mm."""
    rec, damaged = hdm_with_gap()
    through = pipeline.complete([rec], [damaged], methods.get("pmm")(), np.random.default_rng(0), pipeline.Processing())
    direct, _ = pmm_fill(damaged)
    np.testing.assert_allclose(through.values[0], direct, atol=1e-6)


def test_pmm_distances_observed_or_as_under_octave():
    """A marker 100 mm from another, missing in half the frames: 100 mm over the frames where both
    are seen; 50 under Octave's reading of the published code (the missing frames count 0)."""
    X = np.zeros((10, 6))
    X[:, 3] = 100.0
    X[:5, :3] = np.nan
    np.testing.assert_allclose(marker_distances(X, np.array([0])), [[0.0, 100.0]])
    np.testing.assert_allclose(marker_distances(X, np.array([0]), distances="octave"), [[0.0, 50.0]])


def _peer_scores() -> dict:
    """The original PredictMissingMarkers' RMSE on each peer mask, from the table of its README."""
    table = {}
    for line in shared("peer-masks/README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].endswith("_s0"):
            table[cells[0]] = float(cells[1])
    return table


def test_pmm_reproduces_the_original_on_its_peer_masks():
    """On the damaged copies the original was run on (under GNU Octave), `distances=octave` gives
    its RMSE within 1 %; the paper's mean distance (MATLAB's reading, the default) does not (5.83
    against 4.94 mm on HDM_mm), so the test can tell the two apart."""
    stem = "HDM_mm_01-02_03_120_r50_m20_s0"
    original = _peer_scores()[stem]
    rec = formats.read(shared(f"peer-masks/{stem}.c3d"))
    with np.load(shared(f"peer-masks/{stem}.npz")) as z:
        truth, removed = z["truth"], z["removed"]
    F = rec.frames

    def score(**options):
        filled, reason = pmm_fill(rec.values.reshape(F, -1), **options)
        assert reason is None
        return np.sqrt(np.mean((filled.reshape(truth.shape) - truth)[removed] ** 2))

    assert abs(score(distances="octave") / original - 1) < 0.01
    assert abs(score() / original - 1) > 0.1


def _naive_rts(Z, m, V, Q, r, p0):
    """Textbook covariance-form Kalman filter and RTS smoother with an explicit H per frame."""
    T, d = Z.shape[0], V.shape[1]
    xs, Ps, xp, Pp = [], [], [], []
    x, P = np.zeros(d), p0 * np.eye(d)
    for t in range(T):
        P_pred = P + Q if t else P
        x_pred = x
        o = ~np.isnan(Z[t])
        if o.any():
            H = V[o]
            K = P_pred @ H.T @ np.linalg.inv(H @ P_pred @ H.T + r * np.eye(o.sum()))
            x, P = x_pred + K @ (Z[t, o] - H @ x_pred - m[o]), (np.eye(d) - K @ H) @ P_pred
        else:
            x, P = x_pred, P_pred
        xs.append(x)
        Ps.append(P)
        xp.append(x_pred)
        Pp.append(P_pred)
    sx, sP = list(xs), list(Ps)
    for t in range(T - 2, -1, -1):
        J = Ps[t] @ np.linalg.inv(Pp[t + 1])
        sx[t] = xs[t] + J @ (sx[t + 1] - xp[t + 1])
        sP[t] = Ps[t] + J @ (sP[t + 1] - Pp[t + 1]) @ J.T
    return np.array(sx) @ V.T + m, np.einsum("ci,tij,cj->tc", V, np.array(sP), V) + r


def test_kalman_smoother_equals_the_textbook_filter():
    """The information-form filter (no per-frame D x D inverse) is the covariance-form RTS smoother."""
    rng = np.random.default_rng(0)
    T, D, d = 40, 9, 3
    V = np.linalg.qr(rng.normal(size=(D, d)))[0]
    m = rng.normal(size=D)
    Q = np.diag([0.5, 0.2, 0.1])
    x = np.cumsum(rng.multivariate_normal(np.zeros(d), Q, size=T), axis=0)
    Z = x @ V.T + m + 0.1 * rng.normal(size=(T, D))
    Z[rng.random((T, D)) < 0.4] = np.nan
    Z[10:15] = np.nan  # frames with nothing observed
    mine, var = kalman_smooth(Z, m, V, Q, 0.01, initial_variance=10.0)
    ref, ref_var = _naive_rts(Z, m, V, Q, 0.01, 10.0)
    np.testing.assert_allclose(mine, ref, atol=1e-9)
    np.testing.assert_allclose(var, ref_var, atol=1e-9)
    truth = x @ V.T + m
    gap = np.isnan(Z)
    assert rmse(mine[gap], truth[gap]) < 0.5 * np.std(truth[gap])


def test_kalman_on_a_real_gap_and_its_variance():
    rec, damaged = hdm_with_gap()
    c = methods.get("kalman")().fit(damaged[None], np.random.default_rng(0))
    gap = np.isnan(damaged)
    assert rmse(c.mean[0][gap], rec.values[gap]) < 30.0
    assert (c.variance[0][gap] > 0).all() and (c.variance[0][~gap] == 0).all()


def test_kalman_without_complete_frames_says_so():
    Y = np.ones((1, 20, 6)) + np.arange(20)[None, :, None]
    Y[0, ::2, 0] = np.nan
    Y[0, 1::2, 3] = np.nan
    c = methods.get("kalman")().fit(Y, np.random.default_rng(0))
    assert "0 frames have every marker observed" in c.info["unfilled"]


def test_spline_exact_on_cubics_and_linear_at_the_ends():
    t = np.arange(40.0)
    cubic = 0.01 * t ** 3 - 0.3 * t ** 2 + 2 * t + 5
    x = cubic.copy()
    x[15:25] = np.nan
    np.testing.assert_allclose(spline_fill(x)[15:25], cubic[15:25], rtol=1e-9)
    y = cubic.copy()
    y[35:] = np.nan
    filled = spline_fill(y)
    assert np.allclose(np.diff(filled[34:], 2), 0.0)  # a straight line after the last observation
    z = np.r_[np.zeros(10), np.full(5, np.nan), np.ones(10)]
    p = spline_fill(z, kind="pchip")
    assert (np.diff(p) >= -1e-12).all()  # PCHIP does not overshoot a step


def test_single_trial_methods_repair_at_native_rate(tmp_path):
    """`repair --method pmm` ignores segmenting and resampling: the file is one sequence of its
    own length, so the fill equals pmm on the raw frames (without --validate, which hides some
    observed values from the fit)."""
    from mocapfill.repair import RepairOptions, run
    rec, damaged = hdm_with_gap()
    formats.write(rec.with_values(damaged), tmp_path / "gap.c3d")
    report = run([str(tmp_path / "gap.c3d")], tmp_path / "out",
                 RepairOptions(method="pmm", processing=pipeline.Processing(segment_seconds=0.5, fps=30),
                               validate=False))
    assert report["files"][0]["status"] == "ok"
    out = formats.read(tmp_path / "out" / "gap.c3d").values
    direct, _ = pmm_fill(formats.read(tmp_path / "gap.c3d").values)
    np.testing.assert_allclose(out, direct, atol=1e-3)  # C3D stores float32


def test_repair_reports_what_pmm_left_unfilled(tmp_path):
    """No complete frame: pmm fills nothing, the file is still written (observed values intact),
    and the line and the report name the reason and the markers left missing."""
    from click.testing import CliRunner
    from mocapfill.cli import main
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    damaged = rec.values.copy()
    for m in range(41):
        damaged[m::41, 3 * m:3 * m + 3] = np.nan
    formats.write(rec.with_values(damaged), tmp_path / "holes.c3d")
    r = CliRunner().invoke(main, ["repair", str(tmp_path / "holes.c3d"), "-o", str(tmp_path / "out"),
                                  "--method", "pmm", "--param", "strategy='joint'"])
    assert r.exit_code == 0, r.stderr
    assert "holes.c3d" in r.output and "no complete frame" in r.output
    import json
    report = json.loads((tmp_path / "out" / "report.json").read_text())["files"][0]
    assert report["left_missing"] == np.isnan(damaged).sum() and len(report["unfilled"]) == 41
    assert "unfilled frames" in (tmp_path / "out" / "report.md").read_text()


def test_principal_axes_of_data_with_zero_columns_are_those_of_the_whole():
    """principal_axes decomposes only the columns that are not all zero (PMM's dropped markers):
    the result is still a full eigendecomposition of the Gram matrix, in descending order, and its
    leading axes are those of numpy's eigh of the whole (the same signs), so the fills are unchanged."""
    from mocapfill.methods.practitioners import principal_axes
    rng = np.random.default_rng(4)
    X = rng.normal(size=(60, 45)) * rng.uniform(0.1, 3.0, size=45)
    X[:, rng.random(45) < 0.6] = 0.0
    V, sv = principal_axes(X)
    G = X.T @ X / (len(X) - 1)
    np.testing.assert_allclose(G @ V, V * sv ** 2, atol=1e-12)
    np.testing.assert_allclose(V.T @ V, np.eye(45), atol=1e-12)
    assert np.all(np.diff(sv) <= 1e-12)
    evals, W = np.linalg.eigh(G)
    W = W[:, ::-1]
    W = W * np.where(W[np.abs(W).argmax(axis=0), np.arange(45)] < 0, -1.0, 1.0)
    rank = int((X != 0).any(axis=0).sum())
    np.testing.assert_allclose(sv[:rank], np.sqrt(evals[::-1][:rank]), rtol=1e-10)
    np.testing.assert_allclose(V[:, :rank], W[:, :rank], atol=1e-10)
