"""The benchmark's protocol pieces: classes, STL/MTL, factor sharing, k-NN, statistics, Dask."""
import json

import numpy as np
import pandas as pd
import pytest

from mocapfill import benchmark, methods, report
from mocapfill.errors import InputError, UsageError

from conftest import ROOT, fixture, run_cli


def test_classes_from_a_manifest_or_a_pattern(tmp_path):
    paths = [str(fixture("hdm_mm_200.c3d")), str(fixture("cmu_85_02_200.c3d"))]
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"path,class\n{paths[0]},walk\ncmu_85_02_200.c3d,dance\n")
    assert benchmark.classes_for(paths, str(manifest)) == ("walk", "dance")
    assert benchmark.classes_for(paths, pattern=r"^([a-z]+)_") == ("hdm", "cmu")
    assert benchmark.classes_for(paths, pattern=r"\d+") == ("200", "85")
    with pytest.raises(UsageError, match="does not match"):
        benchmark.classes_for(paths, pattern="zzz")
    manifest.write_text("path,class\nother.c3d,x\n")
    with pytest.raises(InputError, match="gives no class"):
        benchmark.classes_for(paths, str(manifest))
    shipped = benchmark.classes_for([str(ROOT.parent / "shared" / "data" / "HDM_mm_01-02_03_120.c3d")],
                                    str(ROOT / "examples" / "manifests" / "hdm05_classes.csv"))
    assert shipped == ("scene01-02",)


def test_sharing_distances_follow_eq_6_46():
    W = np.array([[1.0, -2.0], [1.0, 2.0], [0.0, 0.0]])
    d = benchmark.sharing_distances(W, ["a", "a", "b"], ["a", "b"])
    assert d[0, 0] == 0.0  # |w| equal within class a
    assert d[0, 1] == pytest.approx(np.sqrt(5.0)) and d[1, 0] == d[0, 1]


def test_knn_error():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0] * 6, [10.0] * 6])
    labels = ["a"] * 5 + ["b"] * 5
    truth = np.concatenate([c + rng.normal(size=(5, 6)) for c in centres]).reshape(10, 2, 3)
    assert benchmark.knn_error(truth, truth, labels) == 0.0
    swapped = truth[::-1].copy()  # every query sits in the other cluster
    assert benchmark.knn_error(swapped, truth, labels) == 1.0


def test_paired_t_test_bolds_only_a_separated_best():
    rows = []
    rng = np.random.default_rng(1)
    for k in range(10):
        base = rng.normal(1.0, 0.2)
        rows += [{"method": "a", "ratio": 0.5, "repetition": k, "rmse": base, "unfilled": 0.0},
                 {"method": "b", "ratio": 0.5, "repetition": k, "rmse": base + 0.05, "unfilled": 0.0},
                 {"method": "c", "ratio": 0.5, "repetition": k, "rmse": base + rng.normal(0, 0.3), "unfilled": 0.0}]
    table = pd.DataFrame(rows).assign(rmse_units=lambda t: t.rmse, seconds=1.0)
    s = report.summarise(table, ["a", "b"], [0.5])
    assert s["best"]["0.5"]["method"] == "a" and s["best"]["0.5"]["significant"]  # paired: b is always worse
    s = report.summarise(table, ["a", "b", "c"], [0.5])
    assert not s["best"]["0.5"]["significant"] or s["best"]["0.5"]["p_values"]["c"] < 0.05


def test_summary_reports_paired_differences_and_iterations():
    """The claims are orderings: summary.md gives each method's paired difference from the best
    (mean, std, repetitions lost, p) and, for iterative methods, iterations and convergence."""
    rng = np.random.default_rng(2)
    rows = []
    for k in range(8):
        base = rng.normal(1.0, 0.2)
        worse_by = 0.05 if k < 6 else -0.01  # b loses 6 of 8
        rows += [{"method": "a", "ratio": 0.5, "repetition": k, "rmse": base, "unfilled": 0.0},
                 {"method": "b", "ratio": 0.5, "repetition": k, "rmse": base + worse_by, "unfilled": 0.0,
                  "iterations": 300 if k % 2 else 120, "converged": k % 2 == 0}]
    table = pd.DataFrame(rows, columns=benchmark.COLUMNS + benchmark.ITERATION_COLUMNS).assign(
        rmse_units=lambda t: t.rmse, seconds=1.0)
    s = report.summarise(table, ["a", "b"], [0.5])
    pair = s["paired"]["0.5"]["b"]
    assert s["best"]["0.5"]["method"] == "a"
    assert pair["worse"] == 6 and pair["n"] == 8
    assert pair["diff_mean"] == pytest.approx((6 * 0.05 - 2 * 0.01) / 8)
    assert pair["p"] == s["best"]["0.5"]["p_values"]["b"]
    assert s["iterations"] == {"b": {"0.5": {"median": 210.0, "max": 300, "converged": 4, "checked": 8, "n": 8}}}
    text = report.render_summary(s)
    assert "| b | +0.035(" in text and "[6/8, p " in text
    assert "| b | 210 (300) [4/8 converged] |" in text and "| a | 210" not in text


def test_stl_mtl_sharing_and_classify_outputs(tmp_path):
    args = ["benchmark", fixture("hdm_mm_200.c3d"), fixture("cmu_85_02_200.c3d"), "--common-markers",
            "--methods", "interp,svt", "--ratios", "0.5", "--repetitions", "2", "--segment-seconds", "0.25",
            "--class-pattern", "^([a-z]+)", "--stl", "--classify", "--param", "svt.max_iter=60", "-o", tmp_path / "b"]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    classes = summary["classes"]
    assert classes["names"] == ["cmu", "hdm"]
    for kind in ("stl", "mtl"):
        assert np.isfinite(classes[kind]["svt"]["hdm"]["0.5"]["mean"])
    assert np.array(classes["sharing"]["svt"]).shape == (2, 2) and "interp" not in classes["sharing"]
    assert set(classes["knn"]) == {"interp", "svt"}
    md = (tmp_path / "b" / "summary.md").read_text()
    assert "| svt | hdm | STL |" in md and "Excess 3-NN" in md
    # what produced the figures: version, commit, the methods' versions, the parameters given
    assert f"- method versions: interp {methods.get('interp').version}, svt {methods.get('svt').version}" in md
    assert "- mocapfill " in md and ", commit " in md and "- parameters: svt: max_iter=60" in md
    assert summary["options"]["params"] == {"svt": {"max_iter": "60"}}  # as given
    assert (tmp_path / "b" / "sharing_svt.png").read_bytes()[:4] == b"\x89PNG"
    bad = run_cli("benchmark", fixture("hdm_mm_200.c3d"), "--stl", "-o", tmp_path / "d")
    assert bad.returncode == 2 and "--stl and --classify need classes" in bad.stderr


def test_progress_is_silent_in_pipes(tmp_path):
    r = run_cli("benchmark", fixture("hdm_mm_200.c3d"), "--methods", "interp", "--ratios", "0.5",
                "--repetitions", "2", "-o", tmp_path / "b")
    assert r.returncode == 0 and r.stderr == ""


def test_progress_bar_on_a_terminal(monkeypatch, capsys):
    from mocapfill import cli
    monkeypatch.setattr(cli.sys.stderr, "isatty", lambda: True, raising=False)
    bar = cli.Progress("benchmark")
    bar.enabled = True
    bar(3, 10)
    bar(10, 10)
    err = capsys.readouterr().err
    assert "3/10" in err and "10/10" in err and "left" in err


@pytest.mark.slow
def test_dask_cluster_gives_the_same_cells_as_jobs_1(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the test extra installs distributed")
    args = ["benchmark", fixture("cmu_85_02_200.c3d"), "--methods", "interp,fpc", "--ratios", "0.5,0.6",
            "--repetitions", "2", "--segment-seconds", "0.25", "--param", "fpc.max_iter=80"]
    local = run_cli(*args, "-o", tmp_path / "local")
    assert local.returncode == 0, local.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                                  dashboard_address=None) as cluster:
        remote = run_cli(*args, "-o", tmp_path / "dask", "--scheduler", cluster.scheduler_address)
        assert remote.returncode == 0, remote.stderr
        # two marker sets: two groups, fitted on the cluster; and the default method, file by file
        repaired = run_cli("repair", fixture("rolling_200.c3d"), fixture("gait-header.csv"),
                           "--method", "fpc", "--param", "max_iter=40", "-o", tmp_path / "rd",
                           "--scheduler", cluster.scheduler_address)
        assert repaired.returncode == 0, repaired.stderr
        default = run_cli("repair", fixture("rolling_200.c3d"), fixture("gait-header.csv"), "--rate", "100",
                          "-o", tmp_path / "dd", "--scheduler", cluster.scheduler_address)
        assert default.returncode == 0, default.stderr
    a = pd.read_csv(tmp_path / "local" / "results.csv").drop(columns="seconds")
    b = pd.read_csv(tmp_path / "dask" / "results.csv").drop(columns="seconds")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    here = run_cli("repair", fixture("rolling_200.c3d"), fixture("gait-header.csv"),
                   "--method", "fpc", "--param", "max_iter=40", "-o", tmp_path / "rl")
    assert here.returncode == 0
    here_default = run_cli("repair", fixture("rolling_200.c3d"), fixture("gait-header.csv"), "--rate", "100",
                           "-o", tmp_path / "dl", "--jobs", "2")
    assert here_default.returncode == 0
    for name in ("rolling_200.c3d", "gait-header.csv"):
        assert (tmp_path / "rd" / name).read_bytes() == (tmp_path / "rl" / name).read_bytes()
    for name in ("rolling_200.c3d", "gait-header.csv", "rolling_200.uncertainty.h5", "gait-header.uncertainty.h5"):
        assert (tmp_path / "dd" / name).read_bytes() == (tmp_path / "dl" / name).read_bytes()


def test_scheduler_that_does_not_answer(tmp_path):
    r = run_cli("benchmark", fixture("cmu_85_02_200.c3d"), "--methods", "interp", "--ratios", "0.5",
                "--repetitions", "2", "-o", tmp_path / "b", "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and "--scheduler" in r.stderr and "nothing listens on port 9" in r.stderr
    assert not (tmp_path / "b").exists()


def test_a_closed_scheduler_port_is_refused_without_waiting_for_dask():
    """A refused connection fails at once (Dask's client would retry for 20 s); addresses this
    cannot judge are left to Dask."""
    from mocapfill.parallel import _refuse_closed_port
    for address in ("tcp://127.0.0.1:9", "127.0.0.1:9"):
        with pytest.raises(UsageError, match="nothing listens on port 9 of 127.0.0.1"):
            _refuse_closed_port(address)
    for address in ("tls://127.0.0.1:9", "inproc://x", "tcp://127.0.0.1", "tcp://127.0.0.1:notaport"):
        _refuse_closed_port(address)


@pytest.mark.parametrize("name", ["interp", "spline", "local"])
def test_a_class_alone_gets_the_fills_of_the_joint_fit_for_per_sequence_methods(name):
    """--stl does not refit methods marked independent_sequences: check that refitting one
    recording alone (its own normalisation) gives the fills it gets beside another."""
    from mocapfill import formats, pipeline
    assert methods.get(name).independent_sequences
    recs = pipeline.match_markers([formats.read(fixture("hdm_mm_200.c3d")), formats.read(fixture("cmu_85_02_200.c3d"))],
                                  common=True)
    rng = np.random.default_rng(5)
    damaged = []
    for r in recs:  # three 8-frame gaps per marker (isolated one-frame holes made local slow here)
        v = r.values.copy().reshape(r.frames, -1, 3)
        for m in range(v.shape[1]):
            for start in rng.integers(5, r.frames - 13, 3):
                v[start:start + 8, m] = np.nan
        damaged.append(v.reshape(r.frames, -1))
    processing = pipeline.Processing(segment_seconds=0.25)
    joint = pipeline.complete(recs, damaged, methods.get(name)(), np.random.default_rng(0), processing)
    alone = pipeline.complete(recs[:1], damaged[:1], methods.get(name)(), np.random.default_rng(0), processing)
    gaps = np.isnan(damaged[0])
    np.testing.assert_allclose(alone.values[0][gaps], joint.values[0][gaps], rtol=1e-9, atol=1e-6)


def test_a_cell_records_whether_an_iterative_fit_converged():
    """Cells of iterative methods carry their iteration count and convergence (the GP factor
    models stop at their cap on real recordings); a method without iterations has neither."""
    from mocapfill import formats
    recs = [formats.read(fixture("hdm_mm_200.c3d"))]
    options = benchmark.BenchmarkOptions(methods=("vbmc", "interp"), ratios=(0.5,), repetitions=1,
                                         processing=benchmark.pipeline.Processing(segment_seconds=0.25))
    capped = benchmark.run_cell(recs, "vbmc", {"max_iter": 3, "n_factors": 4}, 0.5, 1, options)
    assert capped["iterations"] == 3 and capped["converged"] is False
    free = benchmark.run_cell(recs, "vbmc", {"max_iter": 500, "n_factors": 4, "tol": 1e-2}, 0.5, 1, options)
    assert free["iterations"] < 500 and free["converged"] is True
    plain = benchmark.run_cell(recs, "interp", {}, 0.5, 1, options)
    assert "iterations" not in plain and "converged" not in plain


@pytest.mark.parametrize("name,loose", [("svt", {"tol": 1e-3}), ("fpc", {})])
def test_the_gradient_baselines_say_whether_they_converged(name, loose):
    """On an exactly rank-2 matrix, half observed: stopped at a cap of 2 iterations, not
    converged; given 1000, SVT meets its residual test and FPC ends its continuation first."""
    rng = np.random.default_rng(0)
    Y = (rng.normal(size=(30, 2)) @ rng.normal(size=(2, 200))).reshape(30, 20, 10)
    Y[rng.random(Y.shape) < 0.5] = np.nan
    capped = methods.get(name)(max_iter=2).fit(Y, np.random.default_rng(0))
    assert capped.info["iterations"] == 2 and capped.info["converged"] is False
    free = methods.get(name)(max_iter=1000, **loose).fit(Y, np.random.default_rng(0))
    assert free.info["iterations"] < 1000 and free.info["converged"] is True


def test_provenance_names_the_processor_by_family_model_and_vector_unit(tmp_path):
    # two VMs that both say "AMD EPYC" ran the same benchmark 3 x apart: the summary must tell them apart
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n"
                    "model name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 avx512f\n\nprocessor\t: 1\ncpu family\t: 9\n")
    assert report._cpu("x86_64", str(info)) == "AMD EPYC (family 26 model 2, AVX-512)"
    info.write_text("model name\t: Some CPU\nflags\t\t: fpu sse2 avx2\n")
    assert report._cpu("x86_64", str(info)) == "Some CPU (AVX2)"
    assert report._cpu("x86_64", str(tmp_path / "missing")) == "x86_64"
