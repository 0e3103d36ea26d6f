"""Scores of a repair against ground truth, and the gap-length bins that `score`, the repair
report and the uncertainty benchmark share: a missing value belongs to the gap (the run of
frames its marker is missing) it lies in, and gaps are binned by their length in frames."""
from __future__ import annotations

import numpy as np

from .recording import largest_steps, runs_of_true

# (label, shortest, longest + 1) in frames
GAP_BINS = (("<10", 1, 10), ("10-49", 10, 50), ("50-199", 50, 200), ("200+", 200, None))


def gap_lengths(missing: np.ndarray, groups: list[np.ndarray]) -> np.ndarray:
    """For every entry of `missing` [frames, channels], the length in frames of the gap of its
    unit (a marker's XYZ, see Recording.unit_groups) that it lies in; 0 where it is not missing."""
    out = np.zeros(missing.shape, dtype=np.int64)
    for cols in groups:
        unit = missing[:, cols].any(axis=1)
        for start, stop in runs_of_true(unit):
            block = out[start:stop, cols]
            out[start:stop, cols] = np.where(missing[start:stop, cols], stop - start, block)
    return out


def bin_of(lengths: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(label, mask of the entries whose gap falls in that bin) for every bin of GAP_BINS."""
    return [(label, (lengths >= lo) & (lengths < (hi if hi else np.iinfo(np.int64).max)))
            for label, lo, hi in GAP_BINS]


def count_gaps(missing: np.ndarray, groups: list[np.ndarray]) -> dict[str, int]:
    """How many gaps (per unit) fall in each bin."""
    counts = {label: 0 for label, _, _ in GAP_BINS}
    for cols in groups:
        for start, stop in runs_of_true(missing[:, cols].any(axis=1)):
            for label, lo, hi in GAP_BINS:
                if stop - start >= lo and (hi is None or stop - start < hi):
                    counts[label] += 1
    return counts


def score(truth: np.ndarray, removed: np.ndarray, repaired: np.ndarray, groups: list[np.ndarray]) -> dict:
    """RMSE of `repaired` against `truth` over exactly the `removed` entries, overall and per
    gap-length bin (gaps of the removed mask), with the counts of values scored and left unfilled."""
    lengths = gap_lengths(removed, groups)
    gaps = count_gaps(removed, groups)

    def part(mask):
        error = (repaired - truth)[mask]
        done = error[np.isfinite(error)]
        return {"values": int(mask.sum()), "unfilled": int(mask.sum() - done.size),
                "rmse": float(np.sqrt(np.mean(done ** 2))) if done.size else None}

    return {**part(removed), "bins": {label: {"gaps": gaps[label], **part(mask)} for label, mask in bin_of(lengths)}}


def seam_ratios(original: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """Per filled interior gap, the larger of its entry and exit step over the marker's largest
    observed frame-to-frame step."""
    F = len(original)
    P, Q = original.reshape(F, -1, 3), filled.reshape(F, -1, 3)
    seen = ~np.isnan(P).any(axis=2)
    ratios = []
    for m, largest in enumerate(largest_steps(P, seen)):
        if not (seen[1:, m] & seen[:-1, m]).any():
            continue
        for a, b in runs_of_true(~seen[:, m]):
            if a == 0 or b == F or np.isnan(Q[a:b, m]).any():
                continue
            step = max(np.linalg.norm(Q[a, m] - P[a - 1, m]), np.linalg.norm(P[b, m] - Q[b - 1, m]))
            ratios.append(step / max(largest, 1e-9))
    return np.array(ratios)


def rigid_pair_errors(original: np.ndarray, filled: np.ndarray, tolerance: float = 3.0) -> dict[str, list[float]]:
    """Distance errors of rigid pairs where one marker is filled, per gap-length bin."""
    F = len(original)
    P, Q = original.reshape(F, -1, 3), filled.reshape(F, -1, 3)
    seen = ~np.isnan(P).any(axis=2)
    M = P.shape[1]
    lengths = gap_lengths(~seen, [np.array([m]) for m in range(M)])
    errors = {label: [] for label, _, _ in GAP_BINS}
    for i in range(M):
        for j in range(i + 1, M):
            both = seen[:, i] & seen[:, j]
            if both.sum() < 50:
                continue
            d = np.linalg.norm(P[both, i] - P[both, j], axis=1)
            ref = np.median(d)
            if np.quantile(np.abs(d - ref), 0.99) > tolerance:
                continue
            one = (~seen[:, i] | ~seen[:, j]) & ~np.isnan(Q[:, [i, j]]).any(axis=(1, 2))
            if not one.any():
                continue
            err = np.abs(np.linalg.norm(Q[one, i] - Q[one, j], axis=1) - ref)
            length = np.maximum(lengths[one, i], lengths[one, j])
            for label, mask in bin_of(length):
                errors[label] += err[mask].tolist()
    return errors
