"""The command line as a user meets it: outputs, exit codes, one-line errors, untouched inputs."""
import hashlib
import json
import shutil

import ezc3d
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mocapfill import formats
from mocapfill.cli import main

from conftest import fixture, run_cli


def invoke(*args, stdin=None):
    return CliRunner().invoke(main, [str(a) for a in args], input=stdin, catch_exceptions=False)


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def one_line_error(result, name):
    lines = [l for l in result.stderr.splitlines() if l.strip()]
    assert lines, "expected an error line"
    assert all(l.startswith("mocapfill: ") for l in lines)
    assert "Traceback" not in result.stderr and name in result.stderr
    return lines


def test_methods_and_info(tmp_path):
    out = invoke("methods", "--json")
    assert out.exit_code == 0
    assert {"interp", "svt", "fpc"} <= {m["name"] for m in json.loads(out.output)}
    out = invoke("info", fixture("rolling_200.c3d"), fixture("gait-raw.csv"), "--json")
    entries = json.loads(out.output)
    assert entries[0]["markers"] == 68 and entries[0]["gaps"] > 0 and entries[1]["rate"] is None
    text = invoke("info", fixture("mocapbank_120.bvh")).output
    assert "120 frames" in text and "60 channels" in text


def test_mask_then_repair_c3d_end_to_end(tmp_path, copy_fixture):
    src = copy_fixture("hdm_mm_200.c3d")
    before = digest(src)
    r = invoke("mask", src, "-o", tmp_path / "masked", "--ratio", "0.5", "--seed", "0")
    assert r.exit_code == 0, r.stderr
    masked = tmp_path / "masked" / "hdm_mm_200.c3d"
    truth = tmp_path / "masked" / "hdm_mm_200.truth.h5"
    with h5py.File(truth) as h:
        removed = h["removed"][()]
        values = h["values"][()]
        assert 0.45 < removed.mean() < 0.5
    np.testing.assert_array_equal(values, formats.read(src).values)
    r = invoke("repair", masked, "-o", tmp_path / "out", "--method", "interp")
    assert r.exit_code == 0, r.stderr
    out = tmp_path / "out" / "hdm_mm_200.c3d"
    c = ezc3d.c3d(str(out))
    points = c["data"]["points"][:3]
    assert not np.isnan(points).any() and not np.all(points == 0, axis=0).any()
    observed = ~removed.reshape(200, 44, 3).transpose(2, 1, 0)
    original = ezc3d.c3d(str(src))["data"]["points"][:3]
    np.testing.assert_array_equal(points[observed], original[observed])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["files"][0]["filled"] == removed.sum() and report["files"][0]["left_missing"] == 0
    assert "hdm_mm_200.c3d" in (tmp_path / "out" / "report.md").read_text()
    assert digest(src) == before


@pytest.mark.parametrize("name", ["gait-raw.csv", "gait-header.csv", "rolling_200.c3d"])
def test_repair_real_gaps_in_each_format(tmp_path, copy_fixture, name):
    src = copy_fixture(name)
    before = digest(src)
    r = invoke("repair", src, "-o", tmp_path / "out", "--rate", "100")
    assert r.exit_code == 0, r.stderr
    rec_in, rec_out = formats.read(src), formats.read(tmp_path / "out" / name)
    assert not np.isnan(rec_out.values).any()
    observed = ~np.isnan(rec_in.values)
    np.testing.assert_array_equal(rec_out.values[observed], rec_in.values[observed])
    assert digest(src) == before


def test_repair_bvh_with_nan_tokens(tmp_path):
    rec = formats.read(fixture("mocapbank_120.bvh"))
    damaged = rec.values.copy()
    damaged[40:60, 5:9] = np.nan
    formats.write(rec.with_values(damaged), tmp_path / "holes.bvh")
    r = invoke("repair", tmp_path / "holes.bvh", "-o", tmp_path / "out")
    assert r.exit_code == 0, r.stderr
    out = formats.read(tmp_path / "out" / "holes.bvh")
    assert not np.isnan(out.values).any()
    assert (tmp_path / "out" / "holes.bvh").read_text().split("MOTION")[0] == \
        fixture("mocapbank_120.bvh").read_text().split("MOTION")[0]
    assert np.abs(out.values[40:60, 5:9] - rec.values[40:60, 5:9]).max() < 30  # degrees, a smooth fill
    check = json.loads((tmp_path / "out" / "report.json").read_text())["files"][0]["validation"]
    assert check["rmse"] is None and set(check["by_units"]) == {"bvh", "deg"}  # positions and rotations apart


def _bad_inputs(tmp_path):
    data = fixture("hdm_mm_200.c3d").read_bytes()
    (tmp_path / "truncated.c3d").write_bytes(data[: len(data) // 3])
    (tmp_path / "corrupt.c3d").write_bytes(data[:512] + b"\xff" * 1024 + data[1536:])
    (tmp_path / "text.csv").write_text("1,2,3\n4,five,6\n")
    (tmp_path / "ragged.csv").write_text("1,2,3\n4,5,6,7\n")
    (tmp_path / "broken.bvh").write_text(fixture("mocapbank_120.bvh").read_text().replace("}", "", 3))
    (tmp_path / "empty.c3d").write_bytes(b"")
    (tmp_path / "folder.c3d").mkdir()
    return ["truncated.c3d", "corrupt.c3d", "text.csv", "ragged.csv", "broken.bvh", "empty.c3d", "folder.c3d"]


def test_each_bad_input_exits_2_with_one_line_and_no_output(tmp_path):
    for name in _bad_inputs(tmp_path):
        for command in (["repair"], ["mask", "--ratio", "0.5"]):
            out_dir = tmp_path / f"out-{name}-{command[0]}"
            r = invoke(*command, tmp_path / name, "-o", out_dir)
            assert r.exit_code == 2, (name, command, r.output, r.stderr)
            lines = one_line_error(r, name)
            assert len(lines) == 1, lines
            assert not out_dir.exists() or not any(out_dir.iterdir()), name
    r = invoke("info", tmp_path / "truncated.c3d")
    assert r.exit_code == 2 and "truncated" in r.stderr


def test_subprocess_error_has_no_traceback(tmp_path):
    (tmp_path / "bad.csv").write_text("1,2,3\n4,five,6\n")
    r = run_cli("repair", tmp_path / "bad.csv", "-o", tmp_path / "out")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "bad.csv" in r.stderr and "'five' is not a number" in r.stderr


def test_batch_with_a_bad_file_exits_1_and_repairs_the_rest(tmp_path, copy_fixture):
    good = copy_fixture("rolling_200.c3d")
    bad = tmp_path / "in" / "bad.c3d"
    bad.write_bytes(b"\x00" * 100)
    r = invoke("repair", good, bad, "-o", tmp_path / "out")
    assert r.exit_code == 1
    assert (tmp_path / "out" / "rolling_200.c3d").exists() and not (tmp_path / "out" / "bad.c3d").exists()
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [f["status"] for f in report["files"]] == ["ok", "failed"] and "bad.c3d" in report["files"][1]["error"]
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".") and p.name != ".mocapfill"]  # no temporary left


def test_paths_from_stdin_and_name_collisions(tmp_path, copy_fixture):
    a = copy_fixture("rolling_200.c3d")
    other = tmp_path / "other"
    other.mkdir()
    b = other / "rolling_200.c3d"
    shutil.copyfile(a, b)
    r = invoke("repair", "-", "-o", tmp_path / "out", "--per-file", stdin=f"{a}\n\n{b}\n")
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "out" / "rolling_200.c3d").exists() and (tmp_path / "out" / "rolling_200-2.c3d").exists()


def test_never_writes_over_an_input(tmp_path, copy_fixture):
    src = copy_fixture("rolling_200.c3d")
    before = digest(src)
    r = invoke("repair", src, "-o", src.parent)
    assert r.exit_code == 2 and "would overwrite an input" in r.stderr
    assert digest(src) == before


def test_files_are_grouped_by_marker_set(tmp_path):
    """Files with other markers are fitted in their own group: each group's files come out as if
    repaired alone (the group's seed is the run's seed plus its place)."""
    rec = formats.read(fixture("rolling_200.c3d"))
    damaged = rec.values.copy()
    damaged[50:90, :12] = np.nan  # the copy misses four more markers for 40 frames
    formats.write(rec.with_values(damaged), tmp_path / "again.c3d")
    hdm, cmu, again = fixture("rolling_200.c3d"), fixture("cmu_85_02_200.c3d"), tmp_path / "again.c3d"
    svt = ["--method", "svt", "--param", "max_iter=30", "--no-validate", "--no-plots"]
    r = invoke("repair", hdm, cmu, again, "-o", tmp_path / "all", *svt)
    assert r.exit_code == 0, r.stderr
    report = json.loads((tmp_path / "all" / "report.json").read_text())
    assert [f["group"] for f in report["files"]] == [0, 1, 0]
    assert invoke("repair", hdm, again, "-o", tmp_path / "g0", *svt).exit_code == 0
    assert invoke("repair", cmu, "-o", tmp_path / "g1", "--seed", "1", *svt).exit_code == 0
    for name, alone in [("rolling_200.c3d", "g0"), ("again.c3d", "g0"), ("cmu_85_02_200.c3d", "g1")]:
        assert (tmp_path / "all" / name).read_bytes() == (tmp_path / alone / name).read_bytes()
    # a joint fit of the two rolling files differs from fitting one alone (the grouping is real)
    assert invoke("repair", hdm, "-o", tmp_path / "solo", *svt).exit_code == 0
    assert (tmp_path / "solo" / "rolling_200.c3d").read_bytes() != (tmp_path / "g0" / "rolling_200.c3d").read_bytes()
    r = invoke("repair", fixture("hdm_mm_200.c3d"), cmu, "-o", tmp_path / "common", "--common-markers", *svt)
    assert r.exit_code == 0, r.stderr
    assert formats.read(tmp_path / "common" / "cmu_85_02_200.c3d").channels == 123  # written whole


def test_usage_errors(tmp_path):
    r = invoke("repair", fixture("rolling_200.c3d"), "-o", tmp_path / "o", "--method", "magic")
    assert r.exit_code == 2 and "unknown method" in r.stderr
    r = invoke("repair", fixture("rolling_200.c3d"), "-o", tmp_path / "o", "--method", "svt", "--param", "rank=abc")
    assert r.exit_code == 2 and "expected an integer" in r.stderr
    r = invoke("mask", fixture("rolling_200.c3d"), "-o", tmp_path / "o", "--ratio", "1.5")
    assert r.exit_code == 2 and "--ratio" in r.stderr
    r = invoke("repair", fixture("gait-raw.csv"), "-o", tmp_path / "o", "--method", "interp", "--segment-seconds", "0.5")
    assert r.exit_code == 2 and "--rate" in r.stderr


def test_benchmark_outputs_and_jobs_give_the_same_results(tmp_path):
    args = [fixture("hdm_mm_200.c3d"), fixture("cmu_85_02_200.c3d"), "--common-markers", "--methods", "interp,fpc",
            "--ratios", "0.5,0.6", "--repetitions", "2", "--segment-seconds", "0.5", "--param", "max_iter=50"]
    r1 = invoke("benchmark", *args, "-o", tmp_path / "b1", "--jobs", "1")
    assert r1.exit_code == 0, r1.stderr
    r2 = run_cli("benchmark", *args, "-o", tmp_path / "b2", "--jobs", "2")
    assert r2.returncode == 0, r2.stderr
    import pandas as pd
    a = pd.read_csv(tmp_path / "b1" / "results.csv")
    b = pd.read_csv(tmp_path / "b2" / "results.csv")
    assert list(a.columns) == ["method", "ratio", "repetition", "seed", "rmse", "rmse_units", "seconds", "removed_fraction",
                               "unfilled", "iterations", "converged"]
    assert len(a) == 2 * 2 * 2
    assert (a[a.method == "fpc"].iterations > 0).all() and a[a.method == "interp"].iterations.isna().all()
    pd.testing.assert_frame_equal(a.drop(columns="seconds"), b.drop(columns="seconds"), check_exact=True)
    for name in ("summary.md", "summary.json", "rmse_vs_ratio.png"):
        assert (tmp_path / "b1" / name).stat().st_size > 0
    assert (tmp_path / "b1" / "rmse_vs_ratio.png").read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((tmp_path / "b1" / "summary.json").read_text())
    assert set(summary["cells"]["rmse"]) == {"interp", "fpc"}
    # rmse is rmse_units over the normalisation scale: both are over the same removed entries
    assert (a.rmse_units > a.rmse).all() and (a.removed_fraction > 0.4).all()


def test_repair_per_file_jobs_give_identical_files(tmp_path, copy_fixture):
    a, b = copy_fixture("rolling_200.c3d"), copy_fixture("gait-header.csv")
    r1 = invoke("repair", a, b, "-o", tmp_path / "j1", "--per-file", "--method", "svt", "--param", "max_iter=30")
    r2 = run_cli("repair", a, b, "-o", tmp_path / "j2", "--per-file", "--jobs", "2", "--method", "svt",
                 "--param", "max_iter=30")
    assert r1.exit_code == 0 and r2.returncode == 0, r2.stderr
    for name in ("rolling_200.c3d", "gait-header.csv"):
        assert digest(tmp_path / "j1" / name) == digest(tmp_path / "j2" / name)


def test_repair_plot_shows_interior_gaps_before_trailing_ones():
    """The plot's choice: gaps with data on both sides, the file's median length first, then its
    90th percentile and its longest, one per marker; never a marker lost until the end
    (03_rolling's 11-s extrapolations) unless there is nothing else."""
    from mocapfill.recording import Recording
    from mocapfill.report import plot_gaps
    values = np.zeros((100, 12))
    values[60:, 0:3] = np.nan    # marker a: lost until the end (40 frames)
    values[10:30, 3:6] = np.nan  # marker b: an interior gap of 20 frames
    values[50:55, 6:9] = np.nan  # marker c: 5 frames
    values[70:78, 6:9] = np.nan  # and 8
    values[0:8, 9:12] = np.nan   # marker d: lost from the start
    values[40:47, 9:12] = np.nan  # and 7 frames inside
    rec = Recording(values, ["a", "b", "c", "d"], 100.0, "mm", "markers")
    # interior lengths 5, 7, 8, 20: the median (7, marker d), the 90th percentile (8, c), the longest (20, b)
    assert plot_gaps(rec, markers=3) == [(3, (40, 47)), (2, (70, 78)), (1, (10, 30))]
    values[:] = 0.0
    values[90:, 0:3] = np.nan
    assert plot_gaps(Recording(values, ["a", "b", "c", "d"], 100.0, "mm", "markers")) == [(0, (90, 100))]


def test_repair_writes_uncertainty_plots_and_honours_max_sd(tmp_path, copy_fixture):
    """A method with posterior variances: DIR/<stem>.uncertainty.h5 holds the sd of every filled
    value in data units (0 where observed), DIR/<stem>.png shows the most-repaired markers and
    report.md links it; --max-sd leaves exactly the fills above it missing and says so."""
    src = copy_fixture("cmu_85_02_200.c3d")
    r = invoke("mask", src, "-o", tmp_path / "masked", "--ratio", "0.3", "--units-frac", "0.3", "--seed", "1")
    assert r.exit_code == 0, r.stderr
    masked = tmp_path / "masked" / "cmu_85_02_200.c3d"
    damaged = formats.read(masked).values
    gaps = np.isnan(damaged)
    r = invoke("repair", masked, "-o", tmp_path / "out", "--method", "kalman")
    assert r.exit_code == 0, r.stderr
    sd = formats.read(tmp_path / "out" / "cmu_85_02_200.uncertainty.h5").values
    assert sd.shape == damaged.shape
    assert (sd[~gaps] == 0).all() and (sd[gaps] > 0).all() and np.isfinite(sd).all()
    png = tmp_path / "out" / "cmu_85_02_200.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "](cmu_85_02_200.png)" in (tmp_path / "out" / "report.md").read_text()
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["files"][0]["uncertainty"].endswith("cmu_85_02_200.uncertainty.h5")

    limit = float(np.median(sd[gaps]))
    r = invoke("repair", masked, "-o", tmp_path / "capped", "--method", "kalman", "--max-sd", limit, "--no-plots")
    assert r.exit_code == 0, r.stderr
    capped = formats.read(tmp_path / "capped" / "cmu_85_02_200.c3d").values
    full = formats.read(tmp_path / "out" / "cmu_85_02_200.c3d").values
    above = gaps & (sd > limit)
    # C3D stores points, so a withheld coordinate takes its marker's other coordinates with it
    withheld_points = above.reshape(len(sd), -1, 3).any(axis=2)
    assert np.isnan(capped).reshape(len(sd), -1, 3).all(axis=2)[withheld_points].all()
    kept = ~np.repeat(withheld_points, 3, axis=1)
    np.testing.assert_array_equal(capped[kept], full[kept])
    report = json.loads((tmp_path / "capped" / "report.json").read_text())
    assert report["files"][0]["withheld"] == int(above.sum()) > 0 and "--max-sd" in report["files"][0]["note"]
    assert not (tmp_path / "capped" / "cmu_85_02_200.png").exists()

    r = invoke("repair", masked, "-o", tmp_path / "no", "--method", "interp", "--max-sd", "5")
    assert r.exit_code == 2 and "posterior variances" in r.stderr and not (tmp_path / "no").exists()


def test_repair_validate_estimates_the_error_without_changing_observed_values(tmp_path, copy_fixture):
    """--validate (the default) hides about 3 % of the observed values in gap-shaped segments,
    reports the RMSE of their fills per file and per marker in data units, and still writes every
    observed value unchanged; the hidden values are chosen by the seed."""
    src = copy_fixture("rolling_200.c3d")
    rec = formats.read(src)
    r = invoke("repair", src, "-o", tmp_path / "out", "--method", "interp")
    assert r.exit_code == 0, r.stderr
    assert "estimated RMSE" in r.output
    out = formats.read(tmp_path / "out" / "rolling_200.c3d").values
    observed = ~np.isnan(rec.values)
    np.testing.assert_array_equal(out[observed], rec.values[observed].astype(np.float32))
    check = json.loads((tmp_path / "out" / "report.json").read_text())["files"][0]["validation"]
    assert 0.015 < check["values"] / observed.sum() < 0.05
    assert check["units"] == "mm" and 0 < check["rmse"] < 100 and check["filled"] == check["values"]
    per = np.array(list(check["per_marker"].values()))
    assert len(per) >= 3 and per.min() <= check["rmse"] <= per.max()  # a few markers, gaps as long as the real ones
    assert "estimated RMSE" in (tmp_path / "out" / "report.md").read_text()
    r = invoke("repair", src, "-o", tmp_path / "plain", "--method", "interp", "--no-validate")
    assert json.loads((tmp_path / "plain" / "report.json").read_text())["files"][0]["validation"] is None


def test_hard_cases_a_marker_never_seen_an_empty_frame_a_short_trial_one_file(tmp_path):
    """A marker one trial never observes is placed from the other trials of its marker set (or
    left missing and reported when none observes it); a frame with nothing observed, a trial
    shorter than one segment and a file alone are repaired like any other."""
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    truth = rec.values
    lost = truth.copy()
    lost[:, 0:3] = np.nan          # marker 0 never observed in this trial
    lost[100] = np.nan             # a frame where every marker is missing
    lost[60:90, 30:33] = np.nan    # and an ordinary gap
    formats.write(rec.with_values(lost), tmp_path / "lost.c3d")
    formats.write(rec.with_values(truth[::-1].copy()), tmp_path / "donor.c3d")  # other poses, marker 0 seen
    for method in ("local", "svt"):
        out = tmp_path / f"out-{method}"
        r = invoke("repair", tmp_path / "lost.c3d", tmp_path / "donor.c3d", "-o", out, "--method", method, "--no-plots")
        assert r.exit_code == 0, r.stderr
        filled = formats.read(out / "lost.c3d").values
        assert not np.isnan(filled).any()
        # placed from the donor to within a few centimetres (the true positions are known)
        err = np.sqrt(np.mean((filled[:, 0:3] - truth[:, 0:3]) ** 2))
        assert err < 30.0, (method, err)
        report = json.loads((out / "report.json").read_text())
        if method == "local":
            assert "placed from other trials" in report["files"][0]["note"]
    # alone, nobody observes marker 0: it stays missing, is reported, and the rest is repaired
    r = invoke("repair", tmp_path / "lost.c3d", "-o", tmp_path / "alone", "--no-plots")
    assert r.exit_code == 0, r.stderr
    alone = formats.read(tmp_path / "alone" / "lost.c3d").values
    assert np.isnan(alone[:, 0:3]).all() and not np.isnan(alone[:, 3:]).any()
    report = json.loads((tmp_path / "alone" / "report.json").read_text())
    assert "left missing: " in report["files"][0]["note"] and report["files"][0]["unfilled"]
    # a trial shorter than one 2-s segment (rolling_200: 1.1 s at 175 Hz, real gaps), fitted alone
    # by the default and by a segmenting method: everything observed somewhere in it is filled
    src = formats.read(fixture("rolling_200.c3d"))
    never = np.isnan(src.values).all(axis=0)
    for method in ("local", "fpc"):
        r = invoke("repair", fixture("rolling_200.c3d"), "-o", tmp_path / f"short-{method}", "--method", method)
        assert r.exit_code == 0, r.stderr
        out = formats.read(tmp_path / f"short-{method}" / "rolling_200.c3d").values
        assert not np.isnan(out[:, ~never]).any() and np.isnan(out[:, never]).all()


def test_a_joint_methods_fill_meets_the_data_at_both_ends_of_each_gap(tmp_path):
    """fpc fitted on 2-s segments at 30 fps and mapped back to 120 Hz: without the residual
    bridge the fill steps into the gap; with it the first and last filled frames are one frame's
    motion away from the observed ones."""
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    truth = rec.values
    X = truth.copy()
    X[70:130, 30:33] = np.nan
    formats.write(rec.with_values(X), tmp_path / "gap.c3d")
    r = invoke("repair", tmp_path / "gap.c3d", "-o", tmp_path / "o", "--method", "fpc", "--no-plots", "--no-validate")
    assert r.exit_code == 0, r.stderr
    out = formats.read(tmp_path / "o" / "gap.c3d").values[:, 30:33]
    truth = truth[:, 30:33]
    step = np.abs(np.diff(truth, axis=0)).max()
    assert np.abs(out[70] - truth[69]).max() <= 2 * step
    assert np.abs(out[129] - truth[130]).max() <= 2 * step
    from mocapfill import methods, pipeline
    raw = pipeline.complete([rec], [X], methods.get("fpc").from_params({}), np.random.default_rng(0),
                            pipeline.Processing(2.0, 0.5, None, 30.0)).values[0][:, 30:33]
    assert np.abs(raw[70] - truth[69]).max() > np.abs(out[70] - truth[69]).max()  # the bridge did it


def test_progress_within_a_file_on_a_terminal_and_not_in_a_pipe(tmp_path):
    """On a terminal the bar tells the step within the file (the fit, then the validation fit,
    local's gaps counted); in a pipe nothing is drawn. (The 2-s delay and the redraw interval are
    set to 0 here.)"""
    import os
    import pty
    import subprocess
    import sys
    env = dict(os.environ, MOCAPFILL_PROGRESS_AFTER="0", MOCAPFILL_PROGRESS_REDRAW="0", COLUMNS="200")
    args = [sys.executable, "-m", "mocapfill.cli", "repair", str(fixture("rolling_200.c3d")), "--no-plots"]
    master, slave = pty.openpty()
    run = subprocess.Popen(args + ["-o", str(tmp_path / "tty")], stdin=slave, stdout=slave, stderr=slave, env=env)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 1 << 16)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    assert run.wait(timeout=120) == 0
    text = seen.decode(errors="replace")
    assert "rolling_200.c3d: fill: local gap 1/" in text and "rolling_200.c3d: validation fit: local gap" in text
    piped = subprocess.run(args + ["-o", str(tmp_path / "pipe")], capture_output=True, text=True, env=env)
    assert piped.returncode == 0 and piped.stderr == "" and "\r" not in piped.stdout


def test_terminal_manners(tmp_path):
    """-v and -q after the subcommand, `-` fed a recording instead of paths, a reader that stops
    early (| head), methods --json, and one processing option given alone."""
    import subprocess
    import sys
    src = fixture("rolling_200.c3d")
    data = src.read_bytes()
    fed = subprocess.run([sys.executable, "-m", "mocapfill.cli", "info", "-"], input=data, capture_output=True)
    err = fed.stderr.decode()
    assert fed.returncode == 2 and len(err.strip().splitlines()) == 1 and "not a list of paths" in err
    many = "\n".join([str(src)] * 200)
    piped = subprocess.run(f"{sys.executable} -m mocapfill.cli info - | head -1", shell=True, input=many,
                           capture_output=True, text=True)
    assert piped.stdout.count("\n") == 1 and "rror" not in piped.stderr, piped.stderr
    quiet = run_cli("repair", src, "-o", tmp_path / "q", "--no-plots", "--no-validate", "-q")
    assert quiet.returncode == 0 and quiet.stdout == "" and (tmp_path / "q" / src.name).exists()
    loud = run_cli("info", src, "-v")
    assert loud.returncode == 0 and "rolling_200" in loud.stdout
    listed = json.loads(run_cli("methods", "--json").stdout)
    assert {m["name"]: m["has_variance"] for m in listed}["lds"] is True
    done = run_cli("repair", src, "-o", tmp_path / "f", "--method", "interp", "--fps", "60", "--no-plots",
                   "--no-validate")
    processing = json.loads((tmp_path / "f" / "report.json").read_text())["processing"]
    assert done.returncode == 0 and processing["fps"] == 60 and processing["segment_seconds"] == 2.0 \
        and processing["overlap"] == 0.5
