"""How the default `mocapfill repair` scales with the number of markers.

    python benchmarks/bench_markers.py [--markers 50,100,200,400,1000,3000] [--frames 30,300,3000]
                                       [--timeout 600] [--out docs/results/marker-scaling]

Recordings of M markers: bodies of the 44 markers of HDM_mm_01-02_03_120.c3d side by side, each
moved 3 m from the last and taken from its own stretch of the trial (F frames starting 13 frames
later than the last body's, so no two move alike), cut to M markers and damaged the realistic way (a fifth of
the markers lose half their frames in Algorithm-1 gaps, `mask --ratio 0.5 --units-frac 0.2`),
written as mocapfill HDF5 and repaired by the command line in a subprocess with its defaults
(`local`, --validate, plots), one process, one BLAS thread.

Printed per frame count: the wall time and peak resident memory of each run, and the least-squares
line a + b M through all runs of that frame count (a: start-up, reading and writing; b: seconds
per marker), measured in this run, with each run's ratio to it: a linear cost keeps every ratio
near 1, a quadratic one puts the middle runs below the line and the ends above it. The target is
3000 markers x 300 frames in under 60 s. With --out, the same text goes to DIR/summary.md with the
command, mocapfill's version and commit, the method versions and the machine.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapfill import formats, masking
from mocapfill.formats import hdf5

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
CLI = [sys.executable, "-m", "mocapfill.cli"]


def recording(markers: int, frames: int, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    base = formats.read(DATA / "HDM_mm_01-02_03_120.c3d")
    P = base.values.reshape(base.frames, -1, 3)
    copies = -(-markers // P.shape[1])
    if len(P) < frames + 13 * copies:  # too short for the windows: it runs forwards then back
        P = np.concatenate([P, P[::-1]] * ((frames + 13 * copies) // len(P) + 1))
    tiled = np.concatenate([P[13 * k:13 * k + frames] + np.array([3000.0 * k, 0.0, 0.0]) for k in range(copies)],
                           axis=1)[:, :markers]
    values = tiled.reshape(frames, -1)
    labels = [f"C{k // P.shape[1]:03d}_{base.names[k % P.shape[1]]}" for k in range(markers)]
    groups = [np.arange(3 * m, 3 * m + 3) for m in range(markers)]
    removed = masking.removal_mask(values, groups, 0.5, np.random.default_rng(seed), units_frac=0.2)
    return np.where(removed, np.nan, values), labels


def peak_rss_of(cmd: list[str], timeout: float) -> tuple[float, float, int]:
    """Wall seconds, peak resident MB (of the process and its children) and exit status."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.perf_counter()
    proc = subprocess.Popen(["/usr/bin/time", "-f", "%M", *cmd], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=env, text=True)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return float("inf"), float("nan"), -1
    seconds = time.perf_counter() - start
    lines = [x for x in err.strip().splitlines() if x.strip().isdigit()]
    return seconds, (int(lines[-1]) / 1024 if lines else float("nan")), proc.returncode


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--markers", default="50,100,200,400,1000,3000")
    parser.add_argument("--frames", default="30,300,3000")
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--out", default=None, help="Also write DIR/summary.md.")
    args = parser.parse_args()
    from mocapfill.report import provenance
    made_by = provenance(["local"])  # before the runs: the code that is measured
    lines = []

    def say(text):
        print(text, flush=True)
        lines.append(text)

    counts = [int(m) for m in args.markers.split(",")]
    for frames in [int(f) for f in args.frames.split(",")]:
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            for m in counts:
                values, labels = recording(m, frames)
                path = Path(tmp) / f"m{m}_f{frames}.h5"
                hdf5.save(path, values, labels, 120.0, "mm", "markers")
                seconds, mb, rc = peak_rss_of([*CLI, "repair", str(path), "-o", str(Path(tmp) / f"out{m}")],
                                              args.timeout)
                rows.append((m, seconds, mb, rc, int(np.isnan(values).sum())))
                say(f"  frames {frames:5d}  markers {m:5d}: {seconds:8.2f} s  peak {mb:8.0f} MB  exit {rc}  "
                    f"({rows[-1][4]} values missing)")
        done = [r for r in rows if np.isfinite(r[1]) and r[3] == 0]
        if not done:
            continue
        m_done = np.array([r[0] for r in done], float)
        t_done = np.array([r[1] for r in done])
        b, a = np.polyfit(m_done, t_done, 1) if len(done) > 1 else (t_done[0] / m_done[0], 0.0)
        say(f"frames {frames}: least-squares line {a:.2f} s + {1000 * b:.2f} ms per marker")
        say("  markers  seconds  linear  ratio  peak MB")
        for m, seconds, mb, rc, _ in rows:
            line = a + b * m
            say(f"  {m:7d}  {seconds:7.2f}  {line:6.2f}  {seconds / line:5.2f}  {mb:7.0f}"
                  + ("" if rc == 0 else f"  (exit {rc})"))
        if frames == 300 and 3000 in counts:
            t = next(r[1] for r in rows if r[0] == 3000)
            say(f"target: 3000 markers x 300 frames in under 60 s: {t:.1f} s, "
                f"{'met' if t < 60 else 'missed'}")
    if args.out:
        from mocapfill.report import write_result
        write_result(args.out, "Repair cost against the number of markers", "bench_markers.py", sys.argv[1:], made_by,
                     ["```", *lines, "```"])


if __name__ == "__main__":
    sys.exit(main())
