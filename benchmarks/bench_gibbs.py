"""Speed of one Gibbs sweep of the CP tensor models at the thesis's HDM05 size
(N = 168, T = 70, D = 93 = 31 markers x 3, N_h = 64), 60 % missing.

    python benchmarks/bench_gibbs.py [--missing markers|entries] [--methods pcd-ar1,bcd-ar1,bcd-lds]

`--missing markers` (default) hides whole markers over gaps, as Algorithm 1 does on a motion
capture trial (a marker's three coordinates are missing together); `--missing entries` hides
entries independently, the worst case for the sampler (no two dimensions share an observation
pattern). In the same run it times the two dense BLAS products of the sweep's shape that bound
it from below, E = O^T[N*Gr, T] @ Zp[T, P] and F = O[T*Gr, N] @ Wp[N, P] (Gr the observation
groups of the dimensions, P = N_h(N_h+1)/2), and prints the ratio. Target: a sweep well under
a second on 2 cores.
"""
import argparse
import resource
import time

import numpy as np

from mocapfill import masking
from mocapfill.methods import get


def damaged_data(N, T, D, missing, rng):
    Y = rng.normal(size=(N, T, D))
    if missing == "entries":
        Y[rng.random(Y.shape) < 0.6] = np.nan
        return Y
    markers = [list(range(3 * k, 3 * k + 3)) for k in range(D // 3)]
    for n in range(N):
        Y[n][masking.removal_mask(Y[n], markers, 0.6, rng)] = np.nan
    return Y


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=168)
    ap.add_argument("--T", type=int, default=70)
    ap.add_argument("--D", type=int, default=93)
    ap.add_argument("--K", type=int, default=64)
    ap.add_argument("--missing", choices=["markers", "entries"], default="markers")
    ap.add_argument("--methods", default="pcd-ar1,bcd-ar1,bcd-lds")
    ap.add_argument("--sweeps", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    N, T, D, K = args.N, args.T, args.D, args.K
    Y = damaged_data(N, T, D, args.missing, rng)
    print(f"size N={N} T={T} D={D} Nh={K}, {np.isnan(Y).mean():.0%} missing ({args.missing})")

    first = None
    for name in args.methods.split(","):
        model = get(name)(n_factors=K)
        s = model._init(Y, np.random.default_rng(1))
        if first is None:
            first = s
            Gr, P = s.O_group.shape[2], K * (K + 1) // 2
            E_in = s.O_group.transpose(0, 2, 1).reshape(N * Gr, T).copy()
            F_in = s.O_group.transpose(1, 2, 0).reshape(T * Gr, N).copy()
            Zp, Wp = rng.normal(size=(T, P)), rng.normal(size=(N, P))
            E_in @ Zp  # warm up
            started = time.perf_counter()
            for _ in range(3):
                E_in @ Zp
                F_in @ Wp
            bound = (time.perf_counter() - started) / 3
            print(f"{Gr} observation groups of the {D} dimensions; bounding products E ({N * Gr}x{T} @ {T}x{P}) "
                  f"and F ({T * Gr}x{N} @ {N}x{P}): {bound:.3f} s")
        sweep_rng = np.random.default_rng(2)
        model._sweep(s, sweep_rng)  # warm up
        started = time.perf_counter()
        for _ in range(args.sweeps):
            model._sweep(s, sweep_rng)
        seconds = (time.perf_counter() - started) / args.sweeps
        print(f"{name}: one sweep {seconds:.3f} s (ratio to the products {seconds / bound:.2f}); "
              f"{model.n_samples} samples = {seconds * model.n_samples / 60:.1f} min per fit")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory: {peak:.0f} MB")


if __name__ == "__main__":
    main()
