"""Kill -9 at random moments, resume, and the safety rules (names, read-only inputs, no pickle)."""
import builtins
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mocapfill import formats
from mocapfill.outputs import output_names

from conftest import ROOT, fixture, run_cli

pytestmark = pytest.mark.slow


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "mocapfill.cli", *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def kill_when(proc, condition, extra_delay, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None and not condition():
        time.sleep(0.02)
    time.sleep(extra_delay)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def many_inputs(tmp_path, count=12, damaged_markers=6):
    folder = tmp_path / "archive"
    folder.mkdir()
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    rng = np.random.default_rng(0)
    for k in range(count):
        damaged = rec.values.copy()
        for m in rng.choice(41, size=damaged_markers, replace=False):
            a = int(rng.integers(0, 150))
            damaged[a:a + 40, 3 * m:3 * m + 3] = np.nan
        formats.write(rec.with_values(damaged), folder / f"trial{k:02d}.c3d")
    return sorted(str(p) for p in folder.glob("*.c3d"))


def visible(folder):
    return sorted(p for p in Path(folder).iterdir() if not p.name.startswith("."))


def test_kill_a_200_file_repair_halfway_then_skip_existing_gives_identical_files(tmp_path):
    """The default method with --jobs 2 on a 200-file archive, killed (SIGKILL, whole process
    group) once half the outputs exist: whatever exists under a final name is complete, and after
    one of those is deleted too, the rerun with --skip-existing leaves every output (files and
    uncertainty; plots and validation are off for time, and tested in test_cli and
    test_reliability) identical to an uninterrupted run."""
    inputs = many_inputs(tmp_path, 200, damaged_markers=2)  # two gaps a file: 0.11 s a file against 0.18 with six
    args = ["repair", *inputs, "--jobs", "2", "--no-plots", "--no-validate"]  # validation: other tests
    ref = run_cli(*args, "-o", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "out"
    proc = start(*args, "-o", out)
    kill_when(proc, lambda: out.exists() and len(list(out.glob("trial*.c3d"))) >= 100, 0.0, timeout=300)
    done = [p for p in visible(out) if p.suffix == ".c3d"] if out.exists() else []
    assert 0 < len(done) < len(inputs), "the kill should land mid-run"
    for p in done:  # whatever exists under a final name is complete
        assert digest(p) == digest(tmp_path / "ref" / p.name)
    done[0].unlink()  # and one finished output is lost: it is refitted alone, to the same bytes
    again = run_cli(*args, "-o", out, "--skip-existing")
    assert again.returncode == 0, again.stderr
    assert not list(out.glob(".*.part"))
    outputs = [p for p in visible(tmp_path / "ref") if not p.name.startswith("report.")]
    assert len(outputs) == 2 * len(inputs)  # repaired file and uncertainty of each
    for p in outputs:
        assert digest(out / p.name) == digest(p), p.name


def test_kill_a_joint_repair_then_skip_existing_gives_identical_files(tmp_path):
    """Files of one marker set fitted jointly (a group): killed after the first outputs appear,
    the rerun refits the group and writes the same bytes."""
    inputs = many_inputs(tmp_path, 12)
    args = ["repair", *inputs, "--method", "svt", "--param", "max_iter=200", "--no-plots"]
    ref = run_cli(*args, "-o", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "out"
    proc = start(*args, "-o", out)
    kill_when(proc, lambda: out.exists() and len(list(out.glob("trial*.c3d"))) >= 3, 0.0)
    again = run_cli(*args, "-o", out, "--skip-existing")
    assert again.returncode == 0, again.stderr
    for p in visible(tmp_path / "ref"):
        if p.suffix == ".c3d":
            assert digest(out / p.name) == digest(p), p.name


def test_kill_a_benchmark_then_resume_gives_the_same_results(tmp_path):
    args = ["benchmark", fixture("cmu_85_02_200.c3d"), "--methods", "svt,interp", "--ratios", "0.5,0.6",
            "--repetitions", "4", "--segment-seconds", "0.25", "--overlap", "0.5", "--param", "svt.max_iter=300"]
    ref = run_cli(*args, "-o", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "out"
    proc = start(*args, "-o", out)
    kill_when(proc, lambda: (out / "cells").exists() and len(list((out / "cells").glob("*.json"))) >= 4, 0.05)
    cells = list((out / "cells").glob("*.json"))
    assert 0 < len(cells) < 16 and not (out / "results.csv").exists()
    again = run_cli(*args, "-o", out)
    assert again.returncode == 0, again.stderr
    a = pd.read_csv(tmp_path / "ref" / "results.csv").drop(columns="seconds")
    b = pd.read_csv(out / "results.csv").drop(columns="seconds")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # a changed option recomputes instead of mixing: nothing of the old grid is reused
    changed = run_cli(*args[:-1], "svt.max_iter=200", "-o", out)
    assert changed.returncode == 0
    import json
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cells_reused"] == 8  # the interp cells are unchanged, the svt ones are new


def test_output_names_never_leave_the_directory(tmp_path):
    names = ["../../etc/passwd.c3d", "/abs/path/x.c3d", ".hidden.c3d", "..c3d", "a\nb.c3d", "x.c3d", "X.c3d",
             "sub/dir/x.c3d", "name with spaces.csv"]
    targets = output_names(names, tmp_path / "out")
    resolved = {t.resolve().parent for t in targets.values()}
    assert resolved == {(tmp_path / "out").resolve()}
    assert len({t.name.lower() for t in targets.values()}) == len(names)
    assert not any(t.name.startswith(".") for t in targets.values())


def test_inputs_are_opened_read_only(tmp_path, monkeypatch):
    """Every open of an input during a repair is a read; the input's bytes do not change."""
    from mocapfill.repair import RepairOptions, run
    src = tmp_path / "in.c3d"
    shutil.copyfile(fixture("rolling_200.c3d"), src)
    before = digest(src)
    seen = []
    real_open = builtins.open

    def spy(file, mode="r", *args, **kwargs):
        if str(file) == str(src):
            seen.append(mode)
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spy)
    run([str(src)], tmp_path / "out", RepairOptions())
    assert seen and all(set(m) <= {"r", "b", "t"} for m in seen), seen
    assert digest(src) == before


def test_no_pickle_is_ever_loaded():
    """No module of the package can unpickle: no pickle import, no np.load."""
    for path in (ROOT / "mocapfill").rglob("*.py"):
        text = path.read_text()
        assert "import pickle" not in text and "np.load(" not in text and "allow_pickle" not in text, path


def test_same_inputs_options_and_seed_give_byte_identical_files(tmp_path):
    """mask (damaged copy and truth file) and repair, run twice: the same bytes."""
    src = fixture("hdm_mm_200.c3d")
    for run_dir in ("a", "b"):
        r = run_cli("mask", src, fixture("gait-header.csv"), "-o", tmp_path / run_dir / "m", "--ratio", "0.4",
                    "--seed", "3", "--units-frac", "0.5")
        assert r.returncode == 0, r.stderr
        r = run_cli("repair", tmp_path / run_dir / "m" / "hdm_mm_200.c3d", "-o", tmp_path / run_dir / "r",
                    "--method", "pmm")
        assert r.returncode == 0, r.stderr
        r = run_cli("repair", tmp_path / run_dir / "m" / "hdm_mm_200.c3d", "-o", tmp_path / run_dir / "d")
        assert r.returncode == 0, r.stderr
    for rel in ("m/hdm_mm_200.c3d", "m/hdm_mm_200.truth.h5", "m/gait-header.csv", "m/gait-header.truth.h5",
                "r/hdm_mm_200.c3d", "r/hdm_mm_200.png", "d/hdm_mm_200.c3d", "d/hdm_mm_200.png"):
        assert digest(tmp_path / "a" / rel) == digest(tmp_path / "b" / rel), rel
    # the uncertainty file names its source (a/... or b/...): its values are what must agree
    a, b = (formats.read(tmp_path / d / "d" / "hdm_mm_200.uncertainty.h5").values for d in "ab")
    assert np.array_equal(a, b, equal_nan=True)
