"""Cutting, resampling, normalising, and their inverses."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapfill import sequences


@settings(max_examples=200, deadline=None)
@given(frames=st.integers(1, 3000), seg=st.integers(2, 400), overlap_frac=st.floats(0, 0.9))
def test_cut_covers_every_frame(frames, seg, overlap_frac):
    overlap = int(overlap_frac * seg)
    pieces = sequences.cut(frames, seg, overlap)
    covered = np.zeros(frames, dtype=int)
    for a, b in pieces:
        assert 0 <= a < b <= frames
        covered[a:b] += 1
    assert covered.min() >= 1
    if overlap == 0:
        assert covered.max() == 1


@settings(max_examples=200, deadline=None)
@given(L=st.integers(1, 120), T=st.integers(2, 120), seed=st.integers(0, 1000))
def test_resampler_inverses(L, T, seed):
    """Upsampling then the inverse gives the frames back; the inverse of a subsampling passes
    through the kept frames."""
    rng = np.random.default_rng(seed)
    r = sequences.Resampler(L, T)
    x = rng.normal(size=(L, 3))
    if L <= T:
        np.testing.assert_allclose(r.inverse(r.forward(x)), x, atol=1e-8)
    z = rng.normal(size=(T, 3))
    if L >= T:
        np.testing.assert_allclose(r.forward(r.inverse(z)), z, atol=1e-12)


def test_interpolated_point_next_to_missing_frame_stays_missing():
    x = np.arange(10.0)[:, None]
    x[4] = np.nan
    r = sequences.Resampler(10, 19)  # points halfway between frames
    y = r.forward(x)
    assert np.isnan(y[7:10, 0]).all()   # positions 3.5, 4.0, 4.5 depend on frame 4
    assert np.isfinite(y[[6, 10], 0]).all()
    assert np.isnan(y).sum() == 3


def test_subsampling_drops_at_regular_intervals():
    x = np.arange(120.0)[:, None]
    y = sequences.Resampler(120, 30).forward(x)
    steps = np.diff(y[:, 0])
    assert steps.min() >= 4 and steps.max() <= 5


def test_normalisation_uses_observed_only_and_inverts_exactly():
    rng = np.random.default_rng(0)
    a = rng.normal(5.0, 3.0, size=(200, 6))
    b = rng.normal(-2.0, 3.0, size=(150, 6))
    a[10:50, 2] = np.nan
    s = sequences.build([a, b], length=100)
    assert s.Y.shape == (2, 100, 6)
    observed = s.Y[~np.isnan(s.Y)]
    assert abs(np.nanmean(s.Y[..., 0])) < 1e-12 and abs(np.sqrt(np.mean(observed ** 2)) - 1) < 1e-12
    np.testing.assert_allclose(s.denormalise(s.normalise(a)), a, equal_nan=True)


@pytest.mark.parametrize("overlap", [0, 30])
def test_to_frames_round_trip_on_complete_data(overlap):
    """Complete data through cut -> resample (upsampling) -> normalise and back is the identity."""
    rng = np.random.default_rng(1)
    t = np.linspace(0, 6, 500)[:, None]
    a = np.sin(t * np.arange(1, 5)) * 100 + rng.normal(size=(500, 4))
    # T = 150: every piece (93 to 140 frames) is upsampled, so nothing is lost
    s = sequences.build([a, a[:333]], length=150, segment_frames=[120, 120], overlap=[overlap, overlap])
    back, _ = s.to_frames(s.Y)
    np.testing.assert_allclose(back[0], a, atol=1e-8)
    np.testing.assert_allclose(back[1], a[:333], atol=1e-8)


def test_overlapping_pieces_blend_without_seam():
    """Two different fills of an overlap meet continuously: the tent weights move smoothly from
    one piece to the other."""
    a = np.zeros((200, 1))
    s = sequences.build([a], length=100, segment_frames=[100], overlap=[50])
    Z = np.zeros_like(s.Y)
    Z[0] = 1.0 / s.scale
    back, _ = s.to_frames(Z)
    jumps = np.abs(np.diff(back[0][:, 0]))
    assert jumps.max() < 0.05


def test_methods_are_told_each_sequences_rate_as_resampled():
    """FitContext.sequence_rates: a 240-frame file at 120 Hz resampled to T = 60 is 30 Hz; a
    120-frame one at 100 Hz, 50 Hz (local's shared LDS averages its body frame over a second)."""
    from mocapfill import methods, pipeline
    from mocapfill.recording import Recording
    seen = {}

    class Spy(methods.Method):
        def _fit(self, Y, rng, context):
            seen["rates"] = context.sequence_rates
            return methods.Completion(mean=np.nan_to_num(Y))
    rng = np.random.default_rng(0)
    recordings = [Recording(rng.normal(size=(n, 6)), ["a", "b"], rate, "mm", "markers")
                  for n, rate in ((240, 120.0), (120, 100.0))]
    pipeline.complete(recordings, [r.values for r in recordings], Spy(), rng, pipeline.Processing(length=60))
    np.testing.assert_allclose(seen["rates"], [30.0, 50.0])
