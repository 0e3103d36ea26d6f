"""The method contract and the first methods: interp, svt, fpc."""
import numpy as np
import pytest

from mocapfill import methods
from mocapfill.errors import MethodError, UsageError
from mocapfill.methods.interpolation import laplace_fill


def low_rank_tensor(rng, N=40, T=30, D=10, rank=3, noise=0.0):
    W = rng.normal(size=(N, rank))
    F = rng.normal(size=(rank, T * D))
    Y = (W @ F).reshape(N, T, D)
    return Y + noise * rng.normal(size=Y.shape)


def test_registry_lists_the_first_methods():
    assert {"interp", "svt", "fpc"} <= set(methods.names())
    with pytest.raises(UsageError, match="unknown method"):
        methods.get("nope")


def test_laplace_fill_is_exact_on_lines_and_extrapolates_linearly():
    t = np.arange(50.0)
    line = 3.0 * t - 7.0
    x = line.copy()
    x[5:15] = np.nan
    x[:3] = np.nan
    x[44:] = np.nan
    np.testing.assert_allclose(laplace_fill(x[None])[0], line, atol=1e-9)


def test_laplace_fill_degenerate_columns():
    X = np.full((3, 6), np.nan)
    X[1, 2] = 4.0
    X[2] = [1, np.nan, 3, np.nan, np.nan, 6]
    out = laplace_fill(X)
    np.testing.assert_array_equal(out[0], 0.0)
    np.testing.assert_array_equal(out[1], 4.0)
    assert np.isfinite(out).all() and out[2, 0] == 1 and out[2, 5] == 6


def test_laplace_fill_is_smooth_inside_a_gap():
    """Inside a gap the fill stays between the two bordering values (no overshoot on a step)."""
    x = np.r_[np.zeros(20), np.full(10, np.nan), np.ones(20)]
    out = laplace_fill(x[None])[0]
    assert (out[20:30] > -0.1).all() and (out[20:30] < 1.1).all()
    assert (np.diff(out[19:31]) >= -1e-9).all()


@pytest.mark.parametrize("name", ["interp", "svt", "fpc"])
def test_contract_observed_kept_everything_finite_and_deterministic(name):
    rng = np.random.default_rng(0)
    Y = low_rank_tensor(rng, N=12, T=20, D=6)
    Y[rng.random(Y.shape) < 0.5] = np.nan
    method = methods.get(name)()
    a = method.fit(Y, np.random.default_rng(5))
    b = method.fit(Y, np.random.default_rng(5))
    assert np.isfinite(a.mean).all() and a.mean.shape == Y.shape
    observed = ~np.isnan(Y)
    np.testing.assert_array_equal(a.mean[observed], Y[observed])
    np.testing.assert_array_equal(a.mean, b.mean)


@pytest.mark.parametrize("name", ["svt", "fpc"])
def test_nuclear_norm_methods_recover_a_low_rank_matrix(name):
    """Rank 3, 40 x 300, half the entries missing at random: recovered to a few percent."""
    rng = np.random.default_rng(1)
    truth = low_rank_tensor(rng)
    Y = truth.copy()
    hidden = rng.random(Y.shape) < 0.5
    Y[hidden] = np.nan
    out = methods.get(name)().fit(Y, rng).mean
    rel = np.linalg.norm((out - truth)[hidden]) / np.linalg.norm(truth[hidden])
    assert rel < 0.05, rel
    # and far better than interpolating each column in time, which knows nothing of the rank
    interp = methods.get("interp")().fit(Y, rng).mean
    assert np.linalg.norm((interp - truth)[hidden]) > 5 * np.linalg.norm((out - truth)[hidden])


def test_svt_trace_is_the_relative_residual_and_falls():
    rng = np.random.default_rng(2)
    Y = low_rank_tensor(rng)
    Y[rng.random(Y.shape) < 0.3] = np.nan
    c = methods.get("svt")().fit(Y, rng)
    assert c.trace[-1] < c.trace[0] and c.trace[-1] < 1e-3


def test_method_errors():
    with pytest.raises(MethodError, match="nothing is observed"):
        methods.get("interp")().fit(np.full((2, 5, 3), np.nan), np.random.default_rng(0))
    with pytest.raises(MethodError, match="expected Y"):
        methods.get("svt")().fit(np.zeros((5, 3)), np.random.default_rng(0))


def test_params_are_literals_never_code():
    svt = methods.get("svt")
    assert svt.from_params({"rank": "8", "tol": "1e-3"}).get_params()["rank"] == 8
    with pytest.raises(UsageError, match="expected an integer"):
        svt.from_params({"rank": "__import__('os').system('echo pwned')"})
    with pytest.raises(UsageError, match="no such parameter"):
        svt.from_params({"ranks": "3"})
    with pytest.raises(UsageError, match="must be positive"):
        svt.from_params({"rank": "-1"})


def test_python_api_example_runs_and_repairs(tmp_path):
    """docs/api.md's example, run as written from the repository's root (its outputs in a
    temporary folder), then its pieces checked; the registry is complete on import."""
    import re
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    import mocapfill
    from conftest import fixture
    root = Path(__file__).resolve().parent.parent
    code = re.search(r"```python\n(.*?)```", (root / "docs" / "api.md").read_text(), re.S).group(1)
    shutil.copytree(root / "fixtures", tmp_path / "fixtures")
    ran = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert ran.returncode == 0, ran.stderr
    assert "left missing" in ran.stdout and (tmp_path / "rolling_200-repaired.c3d").exists()
    assert (tmp_path / "bench" / "summary.md").exists()
    trial = mocapfill.read(fixture("rolling_200.c3d"))
    done = mocapfill.fill(trial)
    seen = ~np.isnan(trial.values)
    assert np.array_equal(done.recording.values[seen], trial.values[seen]) and not np.isnan(done.recording.values).any()
    assert done.sd.shape == trial.values.shape and (done.sd[~seen] > 0).all()
    assert done.report["filled"] == int((~seen).sum()) and done.report["method_version"] == methods.get("local").version
    joint = mocapfill.fill(trial, method="svt", max_iter=20)
    assert joint.sd is None and not np.isnan(joint.recording.values).any()
    mocapfill.write(done.recording, tmp_path / "out.c3d")
    assert np.array_equal(mocapfill.read(tmp_path / "out.c3d").values, done.recording.values.astype(np.float32))
    fresh = subprocess.run([sys.executable, "-c", "from mocapfill import methods; print(len(methods.REGISTRY))"],
                           capture_output=True, text=True)
    assert int(fresh.stdout) == len(methods.names()) >= 17
