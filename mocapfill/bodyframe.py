"""A coordinate frame that moves with the body: per frame, a centre and a heading (rotation about
the vertical axis), estimated from the observed markers only, and the exact map there and back.

The estimate is a weighted two-way fit of `x[f, m] ~ c[f] + R(theta[f]) o[m]` on the observed
entries: `o[m]` is each marker's place in the body frame, `c` the centre, `theta` the heading.
Markers are weighted by how rigidly they keep their body-frame place (1 / (their residual
variance + a tenth of the median)), so the trunk and pelvis, which keep their shape, set the
frame and the swinging limbs barely move it; no marker names are needed, so the frame does not
depend on which pelvis markers a lab uses. A frame missing some markers uses the others (the fit
knows where each of them sits); a frame with fewer than two observed markers gets its centre and
heading interpolated from the frames around it.

`to_body` and `to_lab` are inverse to rounding: the frame is a function of the observed values
only, so the fills made in the body frame map back through the same rotation and translation.
"""
from __future__ import annotations

import dataclasses

import warnings

import numpy as np

ITERATIONS = 4
FLOOR = 0.1  # weight floor: a tenth of the median residual variance, so no single marker rules


@dataclasses.dataclass(frozen=True)
class BodyFrame:
    centre: np.ndarray   # [frames, 3], data units
    heading: np.ndarray  # [frames], radians about the up axis (unwrapped)
    up: int              # index of the vertical axis
    shape: np.ndarray | None = None  # [markers, 3] each marker's mean place in this frame (NaN: never seen)

    @property
    def horizontal(self) -> tuple[int, int]:
        """The two horizontal axes in right-handed order about `up` (Z: X, Y; Y: Z, X; X: Y, Z)."""
        return (self.up + 1) % 3, (self.up + 2) % 3

    def _rotate(self, xyz: np.ndarray, sign: float) -> np.ndarray:
        a, b = self.horizontal
        cos, sin = np.cos(self.heading)[:, None], np.sin(sign * self.heading)[:, None]
        out = xyz.copy()
        out[..., a] = cos * xyz[..., a] - sin * xyz[..., b]
        out[..., b] = sin * xyz[..., a] + cos * xyz[..., b]
        return out

    def to_body(self, values: np.ndarray) -> np.ndarray:
        """[frames, 3M] lab values -> body-frame values (NaN stays NaN)."""
        xyz = values.reshape(len(values), -1, 3) - self.centre[:, None, :]
        return self._rotate(xyz, -1.0).reshape(values.shape)

    def to_lab(self, values: np.ndarray) -> np.ndarray:
        """The inverse of `to_body`."""
        xyz = self._rotate(values.reshape(len(values), -1, 3), 1.0) + self.centre[:, None, :]
        return xyz.reshape(values.shape)

    def variance_to_lab(self, variance: np.ndarray) -> np.ndarray:
        """Per-coordinate variances of body-frame values as lab-frame variances (the diagonal of
        R diag(v) R^T; the frame itself is taken as known)."""
        v = variance.reshape(len(variance), -1, 3)
        a, b = self.horizontal
        cos2, sin2 = (np.cos(self.heading) ** 2)[:, None], (np.sin(self.heading) ** 2)[:, None]
        out = v.copy()
        out[..., a] = cos2 * v[..., a] + sin2 * v[..., b]
        out[..., b] = sin2 * v[..., a] + cos2 * v[..., b]
        return out.reshape(variance.shape)


def up_axis(values: np.ndarray) -> int:
    """The vertical axis: the one along which the body is tallest (the mean over frames of the
    spread of the observed markers). A standing or moving person is taller than wide; a trial of
    someone lying down throughout would be read with the wrong axis up."""
    xyz = values.reshape(len(values), -1, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames or axes with nothing observed
        spread = np.nanmean(np.nanmax(xyz, axis=1) - np.nanmin(xyz, axis=1), axis=0)
    if not np.isfinite(spread).any():
        return 2
    return int(np.nanargmax(spread))


def estimate(values: np.ndarray, up: int | None = None, smooth: int = 0) -> BodyFrame:
    """The body frame of one trial's marker values [frames, 3M] (NaN = missing); `smooth` > 1
    averages the centre and heading over that many frames (a frame that jitters with the
    estimate moves every fill with it)."""
    frames = len(values)
    xyz = values.reshape(frames, -1, 3)
    seen = np.isfinite(xyz).all(axis=2)  # [frames, markers]
    up = up_axis(values) if up is None else up
    a, b = (up + 1) % 3, (up + 2) % 3
    x = np.where(seen[..., None], xyz, 0.0)
    counts = seen.sum(axis=1)
    usable = counts >= 2
    if not usable.any():
        return BodyFrame(np.zeros((frames, 3)), np.zeros(frames), up, None)
    # start: each marker's offset from the centroid in the best-observed frame
    ref = int(np.argmax(counts))
    weight = np.ones(xyz.shape[1])
    centre = _weighted_centre(x, seen, weight, np.zeros_like(xyz[0]), np.zeros(frames), up)
    place = np.where(seen[ref][:, None], x[ref] - centre[ref], 0.0)
    known = seen[ref].copy()  # markers with a place so far
    heading = np.zeros(frames)
    n = seen.sum(axis=0)  # frames each marker is observed in
    observed = np.where(seen[..., None], xyz, np.nan).reshape(values.shape)
    for _ in range(ITERATIONS):
        w = np.where(known, weight, 0.0)
        heading = _heading(x - centre[:, None, :], seen, w, place, a, b)
        heading = _fill_frames(heading, usable)
        centre = _weighted_centre(x, seen, w, place, heading, up)
        centre = np.stack([_fill_frames(centre[:, k], usable) for k in range(3)], axis=1)
        body = np.where(seen[..., None], BodyFrame(centre, heading, up).to_body(observed).reshape(frames, -1, 3), 0.0)
        known = n > 0
        place = np.where(known[:, None], body.sum(axis=0) / np.maximum(n, 1)[:, None], 0.0)
        resid = np.where(seen, ((body - place) ** 2).sum(axis=2), 0.0)
        variance = resid.sum(axis=0) / np.maximum(n, 1)
        floor = FLOOR * float(np.median(variance[known])) if known.any() else 1.0
        weight = 1.0 / (variance + max(floor, 1e-12))
    if smooth > 1:
        centre = np.stack([_moving_average(centre[:, k], smooth) for k in range(3)], axis=1)
        heading = _moving_average(heading, smooth)
    shape = np.where(known[:, None], place, np.nan)
    return BodyFrame(centre, heading, up, shape)


def aligned(frames: list[BodyFrame]) -> list[BodyFrame]:
    """The frames of several trials of one marker set turned about the vertical so their mean
    shapes face the same way as the first's (each trial's heading is otherwise measured from its
    own best-observed frame, a different phase of the movement in each). A frame without a shape
    (a trial that observes nothing) is left as it is, and the first with one is the reference."""
    first = next((f for f in frames if f.shape is not None), None)
    if first is None:
        return list(frames)
    reference = first.shape
    a, b = first.horizontal
    out = []
    for f in frames:
        if f is first or f.shape is None:
            out.append(f)
            continue
        both = np.isfinite(reference).all(axis=1) & np.isfinite(f.shape).all(axis=1)
        if both.sum() < 2 or f.shape.shape != reference.shape:
            out.append(f)
            continue
        p, q = f.shape[both], reference[both]
        angle = np.arctan2((p[:, a] * q[:, b] - p[:, b] * q[:, a]).sum(), (p[:, a] * q[:, a] + p[:, b] * q[:, b]).sum())
        turned = BodyFrame(np.zeros((1, 3)), np.array([angle]), f.up)._rotate(f.shape[None], 1.0)[0]
        # x_body' = R(-angle') (x - c) with angle' = heading - angle: R(angle) rotates the old shape onto the reference
        out.append(BodyFrame(f.centre, f.heading - angle, f.up, turned))
    return out


def _moving_average(series: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average, the window shrinking at the ends (no padding bias)."""
    half = width // 2
    c = np.concatenate([[0.0], np.cumsum(series)])
    idx = np.arange(len(series))
    lo, hi = np.maximum(idx - half, 0), np.minimum(idx + half + 1, len(series))
    return (c[hi] - c[lo]) / (hi - lo)


def _weighted_centre(x, seen, weight, place, heading, up):
    """c[f] = sum_m w (x[f,m] - R(theta[f]) o[m]) / sum_m w over the markers observed at f."""
    rotated = BodyFrame(np.zeros((len(x), 3)), heading, up)._rotate(
        np.broadcast_to(place, x.shape).copy(), 1.0)
    w = np.where(seen, weight, 0.0)
    total = w.sum(axis=1)
    centre = (w[..., None] * (x - rotated)).sum(axis=1) / np.where(total > 0, total, 1.0)[:, None]
    return np.where(total[:, None] > 0, centre, np.nan)


def _heading(y, seen, w, place, a, b):
    """Per frame, the rotation about the up axis that best maps the places onto the observed
    offsets from the centre (weighted 2-D Procrustes), unwrapped over time."""
    ww = np.where(seen, w, 0.0)
    cross = (ww * (place[:, a] * y[..., b] - place[:, b] * y[..., a])).sum(axis=1)
    dot = (ww * (place[:, a] * y[..., a] + place[:, b] * y[..., b])).sum(axis=1)
    angle = np.arctan2(cross, dot)
    angle[(cross == 0) & (dot == 0)] = np.nan
    good = np.isfinite(angle)
    if good.any():
        angle[good] = np.unwrap(angle[good])
    return angle


def _fill_frames(series: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Interpolate a per-frame series over frames where it could not be estimated."""
    good = usable & np.isfinite(series)
    if good.all():
        return series
    if not good.any():
        return np.zeros_like(series)
    t = np.arange(len(series))
    out = series.copy()
    out[~good] = np.interp(t[~good], t[good], series[good])
    return out
