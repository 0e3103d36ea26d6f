"""Speed and memory of the default `mocapfill repair`, as a user runs it (the command line in a
subprocess, --validate and the plots on).

    python benchmarks/bench_repair.py [--files 200] [--jobs 2] [--skip-long] [--skip-archive] [--out DIR]

1. One long trial: the first 5000 frames and 41 markers of HDM_bd_05-01_01_120.c3d with realistic
   damage (`mask --ratio 0.5 --units-frac 0.2 --segment-seconds 2`). Prints the wall time of the
   default repair against the 60-s target, and, measured in the same run on the same file, the
   repair with `--method interp` (reading, writing, validation and plots around the cheapest fill:
   the floor the default cannot go below), with `--method pmm` and with `--method lds` (the trial's
   linear dynamical system alone, against the target of 5 x pmm's time). Then the same frames with
   every marker damaged (`--units-frac 1`, heavy damage, where the default fits that LDS and checks
   it on refitted folds): the default and `--method lds` again.
2. An archive: N damaged excerpts (600 to 1200 frames) cut from the three shared trials, repaired
   in one command with `--jobs`. The peak resident memory of the whole process tree (the command and
   its workers, polled every 50 ms from /proc) is printed for N/10 files and for N files, and for
   `jobs` copies of the archive's largest file (every worker holding the largest group at once).
   Memory bounded means the N-file peak does not grow with N: its ratio to the N/10-file peak,
   measured in the same run, is printed (it would be about 10 if the archive were held).
With --out, what it printed goes to DIR/summary.md with the command and what produced it.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import c3d
import numpy as np

from mocapfill import formats
from mocapfill.damage import MaskOptions
from mocapfill.damage import run as mask_run
from mocapfill.report import provenance, write_result

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
CLI = [sys.executable, "-m", "mocapfill.cli"]
PRINTED: list[str] = []


def say(line: str) -> None:
    print(line, flush=True)
    PRINTED.append(line)


def tree_rss(root: int) -> int:
    """Resident bytes of a process and all its descendants."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1]) * 1024
        except OSError:
            pass
    return total


def run_measured(args: list[str]) -> tuple[float, int]:
    """Wall seconds and peak tree RSS (bytes) of `mocapfill ARGS`."""
    started = time.perf_counter()
    proc = subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = [0]

    def poll():
        while proc.poll() is None:
            peak[0] = max(peak[0], tree_rss(proc.pid))
            time.sleep(0.05)

    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    _, err = proc.communicate()
    watcher.join()
    seconds = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"mocapfill {' '.join(args)} failed ({proc.returncode}): {err.strip()}")
    return seconds, peak[0]


def cut_c3d(source: Path, target: Path, first: int, count: int, markers: int | None = None):
    """Frames first..first+count-1 (and the first `markers` points) of a C3D as a new C3D."""
    with open(source, "rb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(handle)
        labels = [label.strip() for label in reader.point_labels][:markers]
        frames = [p[:markers] for i, (_, p, _) in enumerate(reader.read_frames()) if first <= i < first + count]
        writer = c3d.Writer(point_rate=reader.point_rate, point_scale=-1.0)
        writer.add_frames([(p, np.zeros((0, 0))) for p in frames])
        writer.set_point_labels(labels)
        with open(target, "wb") as out:
            writer.write(out)


def long_trial(tmp: Path):
    cut_c3d(DATA / "HDM_bd_05-01_01_120.c3d", tmp / "long.c3d", 0, 5000, markers=41)
    mask_run([str(tmp / "long.c3d")], tmp / "masked", MaskOptions(ratio=0.5, units_frac=0.2, segment_seconds=2, seed=0))
    masked = tmp / "masked" / "long.c3d"
    r = formats.read(masked)
    say(f"1. one trial: {r.frames} frames x {len(r.names)} markers at {r.rate:g} Hz, "
        f"{100 * np.isnan(r.values).mean():.1f} % missing")
    default, _ = run_measured(["repair", str(masked), "-o", str(tmp / "d")])
    floor, _ = run_measured(["repair", str(masked), "-o", str(tmp / "i"), "--method", "interp"])
    pmm, _ = run_measured(["repair", str(masked), "-o", str(tmp / "p"), "--method", "pmm"])
    lds, _ = run_measured(["repair", str(masked), "-o", str(tmp / "l"), "--method", "lds"])
    say(f"   default repair {default:.1f} s (target 60 s); same run: --method interp {floor:.1f} s "
        f"(the floor), --method pmm {pmm:.1f} s; default / floor = {default / floor:.1f}")
    say(f"   --method lds {lds:.1f} s = {lds / pmm:.1f} x pmm (target 5 x)")
    mask_run([str(tmp / "long.c3d")], tmp / "heavy", MaskOptions(ratio=0.5, units_frac=1.0, segment_seconds=2, seed=0))
    heavy = tmp / "heavy" / "long.c3d"
    h = formats.read(heavy)
    say(f"   every marker damaged: {100 * np.isnan(h.values).mean():.1f} % missing")
    default, peak = run_measured(["repair", str(heavy), "-o", str(tmp / "hd")])
    floor, _ = run_measured(["repair", str(heavy), "-o", str(tmp / "hi"), "--method", "interp"])
    lds, _ = run_measured(["repair", str(heavy), "-o", str(tmp / "hl"), "--method", "lds"])
    say(f"   default repair {default:.1f} s (target 60 s), peak memory {peak / 2 ** 20:.0f} MB (its fill and "
        f"validation fit side by side); same run: --method interp {floor:.1f} s, --method lds {lds:.1f} s")


def archive(tmp: Path, count: int, jobs: int):
    rng = np.random.default_rng(0)
    names = ("HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d")
    frames = {n: formats.read(DATA / n).frames for n in names}
    clean = tmp / "clean"
    clean.mkdir()
    lengths = {}
    for k in range(count):
        name = names[k % 3]
        length = int(rng.integers(600, min(1200, frames[name]) + 1))
        start = int(rng.integers(0, frames[name] - length + 1))
        cut_c3d(DATA / name, clean / f"trial_{k:03d}.c3d", start, length)
        lengths[f"trial_{k:03d}.c3d"] = length
    files = sorted(clean.glob("*.c3d"))
    mask_run([str(f) for f in files], tmp / "archive", MaskOptions(ratio=0.5, units_frac=0.2, segment_seconds=2, seed=1))
    damaged = sorted((tmp / "archive").glob("*.c3d"))
    say(f"2. archive: {count} damaged trials of 600-1200 frames, --jobs {jobs}")
    largest = max(damaged, key=lambda f: lengths[f.name])
    # the bound: `jobs` copies of the largest file with --jobs, so every worker holds the largest
    # group at once (plus the parent, which holds no recording)
    worst = tmp / "worst"
    worst.mkdir()
    copies = []
    for j in range(jobs):
        copies.append(worst / f"copy{j}_{largest.name}")
        copies[-1].write_bytes(largest.read_bytes())
    one_s, one = run_measured(["repair", *map(str, copies), "-o", str(tmp / "one"), "--jobs", str(jobs)])
    bound = one  # for comparison: a worker's memory also keeps its high-water mark across files
    tenth = max(2, count // 10)
    few_s, few = run_measured(["repair", *map(str, damaged[:tenth]), "-o", str(tmp / "few"), "--jobs", str(jobs)])
    all_s, peak = run_measured(["repair", *map(str, damaged), "-o", str(tmp / "all"), "--jobs", str(jobs)])
    mb = 1 / 2 ** 20
    say(f"   {jobs} copies of the largest file ({lengths[largest.name]} frames), --jobs {jobs}: "
          f"{one * mb:.0f} MB peak, {one_s:.1f} s (every worker at the largest file once)")
    say(f"   {tenth} files: {few * mb:.0f} MB peak, {few_s:.1f} s; {count} files: {peak * mb:.0f} MB peak, {all_s:.1f} s "
          f"({all_s / count:.2f} s per file)")
    say(f"   {count}-file peak / {tenth}-file peak = {peak / few:.2f} (holding every file would make it "
          f"about {count / tenth:.0f}); {count}-file peak / the two-copy peak = {peak / bound:.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--skip-long", action="store_true")
    ap.add_argument("--skip-archive", action="store_true")
    ap.add_argument("--out", help="write what it prints to OUT/summary.md (docs/results/repair-speed)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.skip_long:
            long_trial(tmp)
        if not args.skip_archive:
            archive(tmp, args.files, args.jobs)
    if args.out:
        write_result(args.out, "Repair speed and memory", "bench_repair.py", sys.argv[1:],
                     provenance(["local", "interp", "pmm", "lds"]), ["```", *PRINTED, "```"])


if __name__ == "__main__":
    main()
