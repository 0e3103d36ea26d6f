"""Whole recordings from ../shared/data: the foundation's acceptance checks (marked slow)."""
import json

import ezc3d
import numpy as np
import pandas as pd
import pytest

from mocapfill import formats

from conftest import run_cli, shared

pytestmark = pytest.mark.slow


def test_mask_and_interp_repair_of_hdm_mm(tmp_path):
    """mask --ratio 0.5 --seed 0 then repair --method interp: ezc3d reads no missing marker and the
    observed coordinates exactly as in the input."""
    src = shared("HDM_mm_01-02_03_120.c3d")
    r = run_cli("mask", src, "-o", tmp_path / "m", "--ratio", "0.5", "--seed", "0")
    assert r.returncode == 0, r.stderr
    masked = tmp_path / "m" / src.name
    r = run_cli("repair", masked, "-o", tmp_path / "r", "--method", "interp")
    assert r.returncode == 0, r.stderr
    out = ezc3d.c3d(str(tmp_path / "r" / src.name))
    points = out["data"]["points"][:3]
    assert not np.isnan(points).any() and not np.all(points == 0, axis=0).any()
    source = ezc3d.c3d(str(src))
    damaged = formats.read(masked).values.reshape(-1, 44, 3).transpose(2, 1, 0)
    observed = ~np.isnan(damaged)
    assert 0.49 < 1 - observed.mean() < 0.51
    np.testing.assert_array_equal(points[observed], source["data"]["points"][:3][observed])
    assert out["parameters"]["POINT"]["LABELS"]["value"] == source["parameters"]["POINT"]["LABELS"]["value"]
    assert out["header"]["points"]["frame_rate"] == source["header"]["points"]["frame_rate"]


def test_benchmark_thesis_ordering_on_hdm_mm(tmp_path):
    """At ratio 0.6, SVT and FPC fill the removed entries better than interpolation (thesis
    Table 6.5's ordering) once the trial is cut into overlapping 1-second segments, which gives
    the N x (T.D) matrix the shifted repetitions its low rank comes from. Frames 1000-2000 of the
    trial, as a CSV (measured here: svt 0.63, fpc 0.52 against interp 0.82; the first 2000 frames
    took twice the time for the same ordering)."""
    rec = formats.read(shared("HDM_mm_01-02_03_120.c3d"))
    src = tmp_path / "hdm_mm_1000_2000.csv"
    header = ",".join(["Time"] + [f"{m}_{a}" for m in rec.names for a in "XYZ"])
    rows = [",".join([f"{k / rec.rate:.5f}"] + [f"{x:.3f}" for x in row]) for k, row in enumerate(rec.values[1000:2000])]
    src.write_text("\n".join([header] + rows) + "\n")
    r = run_cli("benchmark", src, "-o", tmp_path / "b", "--methods", "interp,svt,fpc", "--ratios", "0.6",
                "--repetitions", "1", "--segment-seconds", "1", "--overlap", "0.9", "--fps", "30", "--jobs", "2")
    assert r.returncode == 0, r.stderr
    table = pd.read_csv(tmp_path / "b" / "results.csv").set_index("method")
    assert table.loc["svt", "rmse"] < table.loc["interp", "rmse"]
    assert table.loc["fpc", "rmse"] < table.loc["interp", "rmse"]
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["cells"]["rmse"]["fpc"]["0.6"]["mean"] == pytest.approx(table.loc["fpc", "rmse"])


def test_every_example_recording_reads():
    """`make demo` repairs examples/*.c3d, *.csv and *.bvh: each must be a recording."""
    from conftest import ROOT
    found = [p for ext in ("*.c3d", "*.csv", "*.bvh") for p in (ROOT / "examples").glob(ext)]
    assert found
    for path in found:
        assert formats.read(path, rate=100.0).frames > 0
