"""Repetitions against unique windows: when does the Multi-GPDS's shared dictionary beat
interpolation?

In the Multi-GPDS, frame t of sequence n is F_t w_n: a marker missing there is predicted from the
sequence's loadings w_n and the factor values at (t, i), which the other sequences observing
(t, i) determine. The other markers of the same frame enter only through w_n. So the model
gains from the dictionary as far as the sequences repeat one another at the same t, as the
thesis's HDM05 clips do (168 clips of 8 actions, each one repetition resampled to 70 frames),
and fixed-time windows of a long trial do not.

This script draws N = 35 sequences of T = 70 frames of 20 synthetic 'markers' (60 coordinates,
a fixed random linear map of a 4-dimensional smooth latent path, noise sd 0.01), in one of two
settings:
- repeat: every sequence is one base path, shifted and warped in time (a few frames) plus a
  small fresh deviation: repetitions of one movement;
- unique: every sequence has its own path: windows of a trial that never repeats itself.
It removes 60 % of every marker by Algorithm 1 (lambda 2, per sequence, whole markers), fits
interp, mgpds and multigp with their defaults on the normalised data (thesis 6.3.1.3), and prints
the normalised RMSE over the removed values.

    python benchmarks/bench_repetitions.py --seeds 1,2,3

Per draw, mgpds took 2.0-2.4 min and multigp 1.3-1.6 min on one core of the development machine.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from mocapfill import masking, methods, sequences

N, T, MARKERS, LATENT = 35, 70, 20, 4
METHODS = ("interp", "mgpds", "multigp")


def draw(setting: str, rng: np.random.Generator) -> np.ndarray:
    """[N, T, 3 * MARKERS] complete sequences of the setting."""
    t = np.arange(T, dtype=float)
    chol = np.linalg.cholesky(np.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 10.0 ** 2) + 1e-8 * np.eye(T))
    body = rng.normal(size=(3 * MARKERS, LATENT))

    def path():  # a smooth latent path: SE kernel, length-scale 10 frames
        return chol @ rng.normal(size=(T, LATENT))

    base = path()

    def repetition():
        shift = rng.normal(0, 2.0) + 2.0 * np.sin(np.pi * t / T) * rng.normal()
        warped = np.stack([np.interp(t + shift, t, base[:, q]) for q in range(LATENT)], axis=1)
        return warped + 0.1 * path()

    paths = [repetition() if setting == "repeat" else path() for _ in range(N)]
    return np.stack([p @ body.T for p in paths]) + 0.01 * rng.normal(size=(N, T, 3 * MARKERS))


def run(setting: str, seed: int) -> dict:
    rng = np.random.default_rng([seed, 0 if setting == "repeat" else 1])
    truth = draw(setting, rng)
    groups = [np.arange(3 * k, 3 * k + 3) for k in range(MARKERS)]
    removed = np.stack([masking.removal_mask(y, groups, 0.6, rng) for y in truth])
    # each sequence one recording, normalised as the pipeline does (thesis 6.3.1.3)
    damaged = sequences.build(list(np.where(removed, np.nan, truth)))
    out = {}
    for name in METHODS:
        started = time.perf_counter()
        with threadpool_limits(limits=1):
            fill = methods.get(name)().fit(damaged.Y, np.random.default_rng(seed)).mean
        error = (damaged.denormalise(fill) - truth)[removed]
        out[name] = (float(np.sqrt(np.mean(error ** 2))) / damaged.scale, time.perf_counter() - started)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="1", help="comma-separated seeds (default 1)")
    parser.add_argument("--settings", default="repeat,unique")
    args = parser.parse_args()
    print("| setting | seed | " + " | ".join(METHODS) + " | mgpds / interp |")
    print("|---|---:|" + "---:|" * (len(METHODS) + 1))
    for setting in args.settings.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            res = run(setting, seed)
            cells = " | ".join(f"{res[m][0]:.3f} ({res[m][1]:.0f} s)" for m in METHODS)
            print(f"| {setting} | {seed} | {cells} | {res['mgpds'][0] / res['interp'][0]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
