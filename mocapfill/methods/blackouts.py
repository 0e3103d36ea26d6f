"""Black-outs: runs of frames in which every marker is missing (the subject behind a wall, a
camera system dropping frames). No neighbour is seen there, so the markers' spatial structure
cannot help; what is left is the motion on both sides.

Each interior black-out [a, b) is filled by interpolating splines of orders 1, 3 and 5 through
the frames around it (a window of max(2 L, 12) frames on each side, L = b - a), each coordinate
through the same knots, so the body moves as one. The orders are weighted by their errors on
pretend black-outs of the same length and window placed near the real one, where the frames are
not empty (weight 1 / RMS^2, local's weighting): a quintic carries the velocity and curvature of
a short black-out through it, a long one is better bridged by a cubic or the line. The sd is the
pretend black-outs' RMS error of the weighted fill, per frame of the gap and scaled per
coordinate (where none can be placed, how far the orders' fills disagree: a rough sd). Measured on
the shared trials (docs/results/blackouts): 0.57-0.60 x interp on 0.4-s black-outs, 0.78-0.83 x
on 1-s ones, where the line the default drew before was 1.45-1.76 x.

A black-out at a trial's start or end (nothing on one side) keeps the nearest frame; one with
fewer than three frames on either side in its window (black-outs a frame apart) gets the line.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy.interpolate import make_interp_spline

from ..recording import runs_of_true

ORDERS = (1, 3, 5)
PRETEND_TRIES = 8
MIN_WINDOW = 12  # frames on each side, at least


def _spline(values: np.ndarray, knots_ok: np.ndarray, a: int, b: int, k: int, window: int) -> np.ndarray | None:
    """Order-k interpolating spline through the usable frames within `window` of [a, b), at a..b-1."""
    lo, hi = max(0, a - window), min(len(values), b + window)
    frames = np.arange(lo, hi)
    knots = frames[knots_ok[lo:hi] & ((frames < a) | (frames >= b))]
    if (knots < a).sum() < 3 or (knots >= b).sum() < 3 or knots.size <= k:
        return None
    return make_interp_spline(knots, values[knots], k=k, axis=0)(np.arange(a, b))


def _pretend_starts(a: int, b: int, window: int, usable: np.ndarray, scored: np.ndarray) -> list[int]:
    """Up to PRETEND_TRIES starts s of pretend black-outs [s, s + L) nearest the real one, alternating
    before and after it, whose frames are usable knots and hold observed values to score (their
    windows may hold other black-outs: the splines pass through the frames that are there)."""
    L, T = b - a, len(usable)
    out, step = [], max(1, (L + window) // 2)
    for j in range(1, 1 + 4 * T // step):
        for s in (a - j * step - L, b + j * step):
            if len(out) >= PRETEND_TRIES:
                return out
            if s >= 3 and s + L + 3 <= T and usable[s:s + L].all() and scored[s:s + L].any():
                out.append(s)
    return out


def fill(values: np.ndarray, truth: np.ndarray, empty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """values [T, C]: every frame but the `empty` ones known (observed or already filled);
    truth [T, C]: the observed values (NaN elsewhere), which the pretend black-outs are scored
    on. Returns values and sd [T, C] with the empty frames filled (sd NaN where no pretend
    black-out could be scored: the caller keeps its own)."""
    if np.isnan(values[~empty]).any():
        raise ValueError("every frame but the black-outs must be known")
    values = values.copy()
    sd = np.full(values.shape, np.nan)
    T = len(values)
    usable = ~empty
    scored = ~np.isnan(truth)
    frames = np.arange(T)
    for a, b in runs_of_true(empty):
        L = b - a
        window = max(2 * L, MIN_WINDOW)
        fills = {k: _spline(values, usable, a, b, k, window) for k in ORDERS} if 0 < a and b < T else {}
        fills = {k: f for k, f in fills.items() if f is not None}
        if not fills:  # a trial end, or no frames to bridge from: the nearest frames' line
            ok = np.flatnonzero(usable)
            if ok.size:
                for c in range(values.shape[1]):
                    values[a:b, c] = np.interp(frames[a:b], ok, values[ok, c])
            continue
        errors = {k: [] for k in fills}
        starts = _pretend_starts(a, b, window, usable, scored.any(axis=1))
        for s in starts:
            knots = usable.copy()
            knots[s:s + L] = False
            for k in fills:
                guess = _spline(values, knots, s, s + L, k, window)
                errors[k].append(np.full((L, values.shape[1]), np.nan) if guess is None else guess - truth[s:s + L])
        rms = {k: float(np.sqrt(np.nanmean(np.square(errors[k])))) if errors[k] and
               np.isfinite(np.square(errors[k])).any() else None for k in fills}
        if all(r is not None for r in rms.values()):
            weights = {k: 1.0 / max(r, 1e-12) ** 2 for k, r in rms.items()}
        else:  # nothing to score on: the cubic (the best single order across black-out lengths)
            weights = {3 if 3 in fills else min(fills): 1.0}
        total = sum(weights.values())
        values[a:b] = sum(w / total * fills[k] for k, w in weights.items())
        if all(r is not None for r in rms.values()):
            # the weighted fill's error on the pretend black-outs: per frame of the gap, scaled
            # per coordinate by that coordinate's share
            e = sum(w / total * np.array(errors[k]) for k, w in weights.items())  # [tries, L, C]
            with warnings.catch_warnings():  # a coordinate never observed where it was pretended: no share
                warnings.simplefilter("ignore", RuntimeWarning)
                per_frame = np.sqrt(np.nanmean(e ** 2, axis=(0, 2)))
                per_coord = np.sqrt(np.nanmean(e ** 2, axis=(0, 1)))
            share = per_coord / max(float(np.sqrt(np.nanmean(e ** 2))), 1e-12)
            sd[a:b] = per_frame[:, None] * np.where(np.isfinite(share), share, 1.0)[None, :]
        elif len(fills) > 1:  # nothing scored: how far the orders' fills disagree, a rough sd
            stack = np.stack(list(fills.values()))
            sd[a:b] = np.sqrt(np.mean((stack - values[a:b]) ** 2, axis=0))
    return values, sd
