"""Degenerate data for every registered method: finite output, an honest 'unfilled' reason, or a
clear MethodError that says what to change; never NaN or inf without a reason."""
import numpy as np
import pytest

from mocapfill import formats, masking, methods, pipeline
from mocapfill.errors import MethodError
from mocapfill.recording import Recording

from conftest import fixture

METHODS = methods.names()


def base_recordings(scale=1.0, pieces=4):
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    values = rec.values * scale
    step = rec.frames // pieces
    return [Recording(values[k * step:(k + 1) * step], rec.labels, rec.rate, rec.units, "markers")
            for k in range(pieces)]


def damaged(recordings, seed=0, ratio=0.3, units_frac=0.3):
    out = []
    for j, r in enumerate(recordings):
        m = masking.removal_mask(r.values, r.unit_groups("marker"), ratio, np.random.default_rng([seed, j]),
                                 units_frac=units_frac)
        out.append(np.where(m, np.nan, r.values))
    return out


def fast(name, **extra):
    """Default hyper-parameters, with fewer iterations for the iterative ones (the cases are about
    robustness, not convergence)."""
    cls = methods.get(name)
    if "n_inducing" in cls.params():  # the GP factor models: a few VB iterations, one hyper round
        return cls.from_params({"max_iter": "5", "n_freq": "4", "n_factors": "8", **extra})
    if "n_samples" in cls.params():  # the Gibbs samplers: a short chain
        return cls.from_params({"n_samples": "30", "n_average": "10", "n_factors": "8", **extra})
    if "n_factors" in cls.params():  # the other VB factor models: a few iterations
        return cls.from_params({"max_iter": "5", "n_factors": "8", **extra})
    return cls.from_params({"max_iter": "60"} if "max_iter" in cls.params() else {})


def check(name, recordings, values, out=None, **extra):
    try:
        filled = pipeline.complete(recordings, values, fast(name, **extra), np.random.default_rng(0),
                                   pipeline.Processing())
    except MethodError as exc:
        assert str(exc).startswith(name) and "\n" not in str(exc)
        return "error"
    if out is not None:
        out.extend(filled.values)
    reason = pipeline.left_unfilled(filled)
    for v, f in zip(values, filled.values):
        assert not np.isinf(f).any()
        np.testing.assert_array_equal(f[~np.isnan(v)], v[~np.isnan(v)])
        if np.isnan(f).any():
            assert reason, f"{name} left NaN without saying why"
    return "unfilled" if reason else "filled"


@pytest.mark.parametrize("name", METHODS)
def test_a_marker_that_never_moves(name):
    recs = base_recordings()
    values = damaged(recs)
    for v in values:
        still = ~np.isnan(v[:, 0:3]).any(axis=1)
        v[still, 0:3] = [100.0, 200.0, 300.0]
    assert check(name, recs, values) in ("filled", "unfilled")


@pytest.mark.parametrize("name", METHODS)
def test_a_marker_seen_in_a_single_frame(name):
    recs = base_recordings()
    values = damaged(recs)
    for k, v in enumerate(values):
        v[:, 6:9] = np.nan
        if k == 0:
            v[10, 6:9] = recs[0].values[10, 6:9]
    assert check(name, recs, values) in ("filled", "unfilled")


@pytest.mark.parametrize("name", METHODS)
def test_a_sequence_with_nothing_observed(name):
    recs = base_recordings()
    values = damaged(recs)
    values[1][:] = np.nan
    assert check(name, recs, values) in ("filled", "unfilled", "error")


@pytest.mark.parametrize("name", METHODS)
def test_two_identical_sequences(name):
    recs = base_recordings()
    values = damaged(recs)
    values[1] = values[0].copy()
    recs[1] = recs[0]
    assert check(name, recs, values) in ("filled", "unfilled")


@pytest.mark.parametrize("name", METHODS)
@pytest.mark.parametrize("scale", [1e3, 1e-9])  # coordinates of about 10^6 mm and 10^-6 mm
def test_extreme_coordinate_scales(name, scale):
    """Finite fills at 10^3 and 10^-9 times the size. Normalisation makes the methods without
    physical hyper-parameters scale with the data (pmm's weight scale, which local's PCA part uses
    too, and kalman's observation noise are in mm, so they rightly are not scale-free; the VB factor
    models see inputs equal to round-off, which their non-convex iterations amplify, so only
    finiteness is asserted for
    them)."""
    outcomes, fills = [], []
    for s in (1.0, scale):
        recs = base_recordings(scale=s)
        out = []
        outcomes.append(check(name, recs, damaged(recs), out))
        fills.append(out)
    assert outcomes[0] == outcomes[1]
    if name not in ("pmm", "local", "kalman", "mgpds", "multigp", "vbmc", "ssgp", "ibpgp") and outcomes[0] != "error":
        for a, b in zip(*fills):
            np.testing.assert_allclose(b / scale, a, rtol=1e-6, atol=1e-6 * np.nanmax(np.abs(a)))


@pytest.mark.parametrize("name", METHODS)
def test_fewer_sequences_than_factors(name):
    recs = base_recordings(pieces=2)  # N = 2, far below the default 64 factors
    params = methods.get(name).params()
    extra = {}
    if "n_factors" in params:  # a short run: this is about sizes, not convergence
        # AR1's smoother costs K^3 per chain (29 s at K = 64 for two iterations): 16 is still 8 x N
        extra = {"n_factors": "16" if name == "ar1" else "64",
                 **({"n_samples": "3", "n_average": "2"} if "n_samples" in params else {"max_iter": "2"})}
    assert check(name, recs, damaged(recs), **extra) in ("filled", "unfilled")


@pytest.mark.parametrize("name", METHODS)
def test_a_single_short_sequence(name):
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    short = Recording(rec.values[:5], rec.labels, rec.rate, rec.units, "markers")
    values = short.values.copy()
    values[1:3, 0:6] = np.nan
    assert check(name, [short], [values]) in ("filled", "unfilled", "error")
