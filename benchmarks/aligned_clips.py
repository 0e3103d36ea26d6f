"""A diagnostic, not a product feature: do the factor models of the thesis gain from cut clips
aligned in time? The Multi-GPDS predicts frame t of a clip from the other clips at the same t
(eq. 6.7), and the thesis resamples the clips to one length without aligning them (6.3.1.3).

Oracle alignment, on the complete clips: each of the 160 clips of the 8 classes is resampled to
T = 70 frames, then time-warped by dynamic time warping onto its class's medoid (the clip with the
least summed DTW distance to the others, each clip centred on its mean); the warped clip is the
complete clip read at the warped times. Both sets, linear and aligned, are then damaged by
Algorithm 1 at the ratio (on the 70-frame clips, the same mask for both) and filled by each method
(benchmark.run_cell), normalised RMSE over the removed entries. A development seed by default.

    python benchmarks/aligned_clips.py [--methods interp,multigp,mgpds,pcd-ar1] [--ratio 0.6] [--seed 7]
"""
import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from repetitions_repair import cut_clips  # noqa: E402

from mocapfill import benchmark, pipeline  # noqa: E402

T = 70
GIBBS = {"n_samples": "600", "n_average": "300"}  # as in docs/results/hdm05-cuts-10-masks-all-methods


def resampled(values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """values [frames, channels] read at fractional frame times (linear interpolation)."""
    frames = np.arange(len(values))
    return np.stack([np.interp(times, frames, values[:, c]) for c in range(values.shape[1])], axis=1)


def dtw(a: np.ndarray, b: np.ndarray, band: float = 0.3) -> tuple[float, list[tuple[int, int]]]:
    """Dynamic time warping of a [n, d] onto b [m, d] within a band of band * max(n, m) frames:
    the summed squared distance along the best path, and the path's (i, j) pairs."""
    n, m = len(a), len(b)
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    width = int(band * max(n, m))
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(max(1, i - width), min(m, i + width) + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    i, j, path = n, m, []
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        step = int(np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]]))
        i, j = (i - 1, j - 1) if step == 0 else ((i - 1, j) if step == 1 else (i, j - 1))
    return float(acc[n, m]), path[::-1]


def aligned_clips(recordings, classes) -> list[np.ndarray]:
    """Each complete clip warped onto its class medoid, T frames."""
    linear = [resampled(r.values, np.linspace(0, r.frames - 1, T)) for r in recordings]
    centred = [x - x.mean(axis=0) for x in linear]
    out = [None] * len(recordings)
    for name in sorted(set(classes)):
        members = [k for k, c in enumerate(classes) if c == name]
        dist = np.zeros((len(members), len(members)))
        for a in range(len(members)):
            for b in range(a + 1, len(members)):
                dist[a, b] = dist[b, a] = dtw(centred[members[a]], centred[members[b]])[0]
        medoid = members[int(np.argmin(dist.sum(axis=1)))]
        for k in members:
            i, j = np.array(dtw(centred[k], centred[medoid])[1]).T
            warped = np.bincount(j, weights=i, minlength=T) / np.bincount(j, minlength=T)  # mean clip frame per medoid frame
            out[k] = resampled(recordings[k].values, warped * (recordings[k].frames - 1) / (T - 1))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", default="interp,multigp,mgpds,pcd-ar1")
    ap.add_argument("--ratio", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    paths, classes, _ = cut_clips()
    recordings = benchmark.load(paths, benchmark.BenchmarkOptions())
    sets = {"linear": [resampled(r.values, np.linspace(0, r.frames - 1, T)) for r in recordings],
            "aligned": aligned_clips(recordings, classes)}
    options = benchmark.BenchmarkOptions(processing=pipeline.Processing(length=T), classes=tuple(classes))
    print(f"{len(paths)} clips, T = {T}, ratio {args.ratio}, seed {args.seed}")
    print("| method | linear | aligned | aligned / linear |\n|---|---:|---:|---:|")
    for name in args.methods.split(","):
        params = GIBBS if name.startswith(("pcd", "bcd")) else {}
        scores = {}
        for kind, values in sets.items():
            clips = [dataclasses.replace(r, values=v, source=None, original=None) for r, v in zip(recordings, values)]
            started = time.perf_counter()
            scores[kind] = benchmark.run_cell(clips, name, params, args.ratio, args.seed, options)["rmse"]
            print(f"  ({name} {kind}: {time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
        print(f"| {name} | {scores['linear']:.4f} | {scores['aligned']:.4f} | "
              f"{scores['aligned'] / scores['linear']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
