"""Repetitions: C3D events, cut tables, the cycle finder, cycle pieces and the body frame
(cycles.py, bodyframe.py, sequences.build(spans=...), `--cycles` and `--frame`)."""
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import fixture, run_cli, shared
from mocapfill import bodyframe, cycles, formats, sequences
from mocapfill.errors import InputError, UsageError
from mocapfill.recording import Recording


def _recording(values, rate=120.0, events=None, path="trial.c3d"):
    labels = [f"M{i}" for i in range(values.shape[1] // 3)]
    return Recording(values, labels, rate, "mm", "markers", path=path, events=events)


def _body(frames, rate, period, rng, still=0):
    """A 10-marker 'body' whose limbs circle with `period` seconds, walking forward and turning;
    the first `still` frames wander without repeating (a smoothed random walk)."""
    t = np.arange(frames) / rate
    base = rng.normal(size=(10, 3)) * [150, 150, 500] + [0, 0, 1000]
    phase = 2 * np.pi * t / period
    limbs = np.zeros((frames, 10, 3))
    for m in range(4, 10):
        limbs[:, m, 0] = 200 * np.cos(phase + m)
        limbs[:, m, 2] = 150 * np.sin(2 * phase + m) * (m % 2)
    if still:
        walk = np.cumsum(rng.normal(0, 5, (still, 10, 3)), axis=0)
        kernel = np.ones(25) / 25
        walk = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), 0, walk)
        limbs[:still] = walk * 8
    heading = 0.3 * t
    pos = base + limbs
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x, y = pos[..., 0] * c - pos[..., 1] * s, pos[..., 0] * s + pos[..., 1] * c
    out = np.stack([x + 400 * t[:, None], y, pos[..., 2]], axis=2)
    return out.reshape(frames, -1)


# ---------------------------------------------------------------- events

def test_events_of_the_treadmill_trial_give_ten_cycles_per_side():
    r = formats.read(shared("gait/treadmill_events.c3d"))
    assert {e[0] for e in r.events} == {"Foot Strike", "Foot Off"}
    for side in ("Left", "Right"):
        found = cycles.from_events(r, "Foot Strike", side)
        assert len(found.spans) == 10
        lengths = np.diff(np.array(found.spans), axis=1).ravel()
        assert 105 <= lengths.min() and lengths.max() <= 120  # 1.05-1.20 s strides at 100 Hz
        starts = [a for a, _ in found.spans]
        strikes = sorted(e[2] for e in r.events if e[0] == "Foot Strike" and e[1] == side)
        assert starts == strikes[:-1]
    # checked against the parameters read directly: TIMES (minutes, seconds) from frame 1
    import c3d
    with open(shared("gait/treadmill_events.c3d"), "rb") as handle:
        reader = c3d.Reader(handle)
        times = reader.get("EVENT:TIMES").float_array.reshape(-1, 2)
        labels = [x.strip() for x in reader.get("EVENT:LABELS").string_array]
        first = int(reader.first_frame)
    assert first == 45
    seconds = [60 * m + s for (m, s), label in zip(times, labels) if label == "Foot Strike"]
    assert sorted(e[2] for e in r.events if e[0] == "Foot Strike") == sorted(round(t * 100) + 1 - first for t in seconds)


def test_events_walk_and_biomechzoo_trials():
    walk = formats.read(shared("gait/walk.c3d"))
    assert len(cycles.from_events(walk, "Foot Strike", "Left").spans) == 1
    one = formats.read(shared("gait/biomechzoo-straight/HC002D06.c3d"))  # one strike per side
    single = cycles.from_events(one, "Foot Strike", "Left")  # the label once: no cycle, not an error
    assert not single.found and single.note == "one 'Foot Strike' event (Left) only: no cycle"
    none = formats.read(shared("gait/biomechzoo-straight/HC031A06.c3d"))
    with pytest.raises(InputError, match="has no events"):
        cycles.from_events(none, "Foot Strike")


def test_events_bad_label_and_events_outside_the_frames():
    values = np.zeros((100, 3))
    r = _recording(values, events=[("Foot Strike", "Left", 10), ("Foot Strike", "Left", 60)])
    with pytest.raises(InputError, match="no event 'Heel'.*Foot Strike:Left"):
        cycles.from_events(r, "Heel")
    with pytest.raises(InputError, match="outside"):
        cycles.from_events(_recording(values, events=[("Foot Strike", "", 10), ("Foot Strike", "", 130)]), "Foot Strike")
    with pytest.raises(InputError, match="at least 4"):
        cycles.from_events(_recording(values, events=[("Foot Strike", "", 10), ("Foot Strike", "", 12)]), "Foot Strike")
    # no context given and both sides present: one side only (the two sides' cycles overlap in time)
    both = _recording(values, events=[("S", "Left", 0), ("S", "Left", 50), ("S", "Right", 25), ("S", "Right", 75)])
    assert cycles.from_events(both, "S").spans == [(0, 50)]


# ---------------------------------------------------------------- cut tables

def test_cut_table_frames_seconds_and_classes(tmp_path):
    table = tmp_path / "cuts.csv"
    table.write_text("path,start,stop,class\ntrial.c3d,0,40,a\ntrial.c3d,0.5s,1.0s,b\nother.c3d,3,9,\n")
    parsed = cycles.read_table(str(table))
    r = _recording(np.zeros((200, 3)), rate=100.0)
    found = cycles.find(r, cycles.parse(f"table:{table}"), parsed)
    assert found.spans == [(0, 40), (50, 100)] and found.classes == ["a", "b"]
    assert found.movement == "b"  # the class of most of its cycle frames (50 against 40)
    assert cycles.Cycles([(0, 40)], [None]).movement is None
    with pytest.raises(InputError, match="other.c3d, not among"):
        cycles.check_table_files(parsed, ["trial.c3d"])
    cycles.check_table_files(parsed, ["x/trial.c3d", "other.c3d"])
    short = _recording(np.zeros((30, 3)), rate=100.0)
    with pytest.raises(InputError, match="outside the trial's 30 frames"):
        cycles.find(short, cycles.parse(f"table:{table}"), parsed)
    bad = tmp_path / "bad.csv"
    bad.write_text("path,begin,end\ntrial.c3d,0,4\n")
    with pytest.raises(InputError, match="path,start,stop"):
        cycles.read_table(str(bad))
    bad.write_text("path,start,stop\ntrial.c3d,zero,4\n")
    with pytest.raises(InputError, match="line 2"):
        cycles.read_table(str(bad))
    with pytest.raises(InputError, match="overlap"):
        cycles._checked(r, [(0, 50), (40, 90)], [None, None], "table")


def test_spec_parsing():
    assert cycles.parse("events:Foot Strike:Left") == cycles.CycleSpec("events", "Foot Strike", "Left")
    assert cycles.parse("auto").kind == "auto" and cycles.parse(None) is None
    for bad in ("events:", "table:", "cycles", "events:a:b:c"):
        with pytest.raises(UsageError):
            cycles.parse(bad)


# ---------------------------------------------------------------- the finder

@pytest.mark.parametrize("period", [0.6, 1.1, 2.3])
def test_finder_recovers_known_periods(period):
    rng = np.random.default_rng(int(period * 10))
    rate = 120.0
    still = int(6 * rate)
    values = _body(int(still + 14 * period * rate), rate, period, rng, still=still)
    values += rng.normal(0, 2, values.shape)
    values[rng.random(values.shape[0]) < 0.05, 12:15] = np.nan  # gaps do not stop the finder
    found = cycles.find_repetitions(_recording(values, rate))
    lengths = np.diff(np.array(found.spans), axis=1).ravel() / rate
    assert len(found.spans) >= 11
    assert np.all(np.abs(lengths - period) < 0.1 * period)
    assert abs(np.median(lengths) - period) < 0.03 * period
    assert min(a for a, _ in found.spans) >= still - period * rate  # none invented in the wander
    # cuts at matching phase: the limbs are at the same place at every cut
    cuts = np.array([a for a, _ in found.spans])
    clean = _body(len(values), rate, period, np.random.default_rng(int(period * 10)), still=still)
    phase = (cuts / rate / period) % 1.0
    spread = np.angle(np.exp(2j * np.pi * phase) / np.exp(2j * np.pi * phase[0])) / (2 * np.pi)
    assert np.abs(spread).max() < 0.06
    assert clean.shape == values.shape


def test_finder_reports_no_repetition_on_motion_without_any():
    rng = np.random.default_rng(3)
    values = _body(2400, 120.0, 1.0, rng, still=2400)
    found = cycles.find_repetitions(_recording(values))
    assert not found.found and found.note == "no repetitions found"


def test_finder_refuses_a_ten_frame_trial():
    with pytest.raises(InputError, match="too short to find repetitions"):
        cycles.find_repetitions(_recording(np.ones((10, 6))))


# ---------------------------------------------------------------- cycle pieces and body frame

def test_cycle_pieces_are_exactly_inverse_and_leave_the_rest_out():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 6)), rng.normal(size=(250, 6))
    spans = [[(10, 60), (60, 117), (150, 190)], [(0, 31)]]
    seqs = sequences.build([a, b], spans=spans, length=60)  # every cycle upsampled: exactly inverse
    assert seqs.Y.shape == (4, 60, 6)
    back, _ = seqs.to_frames(seqs.Y)
    for values, out, s in zip([a, b], back, spans):
        inside = np.zeros(len(values), bool)
        for lo, hi in s:
            inside[lo:hi] = True
        np.testing.assert_allclose(out[inside], values[inside], atol=1e-9)
        assert np.isnan(out[~inside]).all()
    # cycles longer than T: the inverse passes exactly through the frames kept
    seqs = sequences.build([a], spans=[[(0, 100), (100, 190)]], length=45)
    back, _ = seqs.to_frames(seqs.Y)
    for lo, hi in [(0, 100), (100, 190)]:
        kept = lo + sequences.Resampler(hi - lo, 45).kept
        np.testing.assert_allclose(back[0][kept], a[kept], atol=1e-9)


def test_body_frame_recovers_a_rigid_body_and_round_trips():
    rng = np.random.default_rng(1)
    frames, markers = 400, 12
    shape = rng.normal(size=(markers, 3)) * [200, 200, 600]
    theta = np.cumsum(rng.normal(0, 0.05, frames))
    centre = np.cumsum(rng.normal(0, 10, (frames, 3)), axis=0)
    c, s = np.cos(theta), np.sin(theta)
    rot = np.zeros((frames, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1
    truth = (np.einsum("fij,mj->fmi", rot, shape) + centre[:, None, :]).reshape(frames, -1)
    seen = truth.copy()
    gone = rng.random((frames, markers)) < 0.3
    gone[100:130, :11] = True  # a second with one marker only: centre and heading interpolated
    seen.reshape(frames, markers, 3)[gone] = np.nan
    frame = bodyframe.estimate(seen)
    assert frame.up == 2
    body = frame.to_body(truth).reshape(frames, markers, 3)
    usable = (~gone).sum(axis=1) >= 2
    assert np.abs(body[usable] - body[usable].mean(axis=0)).max() < 1e-6  # a rigid body stands still
    np.testing.assert_allclose(frame.to_lab(frame.to_body(seen)), seen, atol=1e-9)
    var = rng.random(truth.shape)
    lab = frame.variance_to_lab(var).reshape(frames, markers, 3)
    v = var.reshape(frames, markers, 3)
    np.testing.assert_allclose(lab.sum(axis=2), v.sum(axis=2))  # a rotation keeps the total variance
    np.testing.assert_allclose(lab[..., 2], v[..., 2])


def test_body_frame_fill_maps_back_to_the_lab():
    from mocapfill import methods, pipeline
    r = formats.read(fixture("hdm_mm_200.c3d"))
    values = r.values.copy()
    values[50:80, 3:6] = np.nan
    lab = pipeline.complete([r], [values], methods.get("interp")(), np.random.default_rng(0), pipeline.Processing())
    body = pipeline.complete([r], [values], methods.get("interp")(), np.random.default_rng(0),
                             pipeline.Processing(frame="body"))
    seen = ~np.isnan(values)
    np.testing.assert_allclose(body.values[0][seen], values[seen], atol=1e-9)  # observed values kept exactly
    assert not np.isnan(body.values[0]).any()
    # interpolation in the body frame differs from the lab's (the body moves), but stays near it
    diff = np.abs(body.values[0] - lab.values[0])[~seen]
    assert 0 < diff.max() < 200


# ---------------------------------------------------------------- the command line

def test_a_cut_tables_classes_reach_the_shared_dynamics(tmp_path, monkeypatch):
    """repair --cycles table:FILE.csv gives local each file's class (its cycles' movement), in
    the group's order, so the files of a movement share their dynamics model; and each file's
    frame rate, over which the model's body frame is averaged."""
    from mocapfill.methods.local import Local
    from mocapfill.repair import RepairOptions
    from mocapfill.repair import run as repair_run
    seen = []
    real = Local.shared_dynamics

    def spy(self, Xs, movements=None, rates=None):
        seen.append((list(movements), list(rates)))
        return real(self, Xs, movements, rates)
    monkeypatch.setattr(Local, "shared_dynamics", spy)
    src = fixture("gait-header.csv")
    frames = formats.read(src).frames
    paths = []
    for name in ("a", "b", "c"):
        (tmp_path / f"{name}.csv").write_bytes(src.read_bytes())
        paths.append(str(tmp_path / f"{name}.csv"))
    table = tmp_path / "cuts.csv"
    table.write_text(f"path,start,stop,class\na.csv,0,{frames},walk\nb.csv,0,{frames},run\nc.csv,0,{frames},walk\n")
    repair_run(paths, tmp_path / "out", RepairOptions(plots=False, validate=False, cycles=f"table:{table}"))
    assert seen == [(["walk", "run", "walk"], [formats.read(src).rate] * 3)]


def test_repair_with_a_cut_table_fits_cycles_and_fills_the_rest(tmp_path):
    src = fixture("hdm_mm_200.c3d")
    table = tmp_path / "cuts.csv"
    table.write_text("path,start,stop\n" + "".join(f"hdm_mm_200.c3d,{a},{a + 40}\n" for a in range(20, 180, 40)))
    masked = tmp_path / "m"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.3", "--seed", "2").returncode == 0
    damaged = masked / "hdm_mm_200.c3d"
    out = tmp_path / "out"
    done = run_cli("repair", damaged, "-o", out, "--method", "interp", "--cycles", f"table:{table}", "--no-plots")
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["cycles"] == f"table:{table}" and "4 cycles from table" in report["files"][0]["note"]
    repaired = formats.read(out / "hdm_mm_200.c3d").values
    assert not np.isnan(repaired).any()
    truth = formats.read(src).values
    gone = np.isnan(formats.read(damaged).values)
    assert np.sqrt(np.mean((repaired - truth)[gone] ** 2)) < 60


def test_cycles_bad_input_on_the_command_line(tmp_path):
    src = fixture("hdm_mm_200.c3d")
    gone = run_cli("repair", src, "-o", tmp_path / "o1", "--method", "interp", "--cycles", "events:Foot Strike")
    assert gone.returncode == 2 and gone.stderr.count("\n") == 1 and "has no events" in gone.stderr
    assert not (tmp_path / "o1").exists()
    table = tmp_path / "cuts.csv"
    table.write_text("path,start,stop\nelsewhere.c3d,0,40\n")
    named = run_cli("repair", src, "-o", tmp_path / "o2", "--method", "interp", "--cycles", f"table:{table}")
    assert named.returncode == 2 and "elsewhere.c3d, not among the files given" in named.stderr
    pmm = run_cli("repair", src, "-o", tmp_path / "o3", "--method", "pmm", "--cycles", "auto")
    assert pmm.returncode == 2 and "--cycles needs local" in pmm.stderr and not (tmp_path / "o3").exists()
    # in a batch, the file without the events fails and the other is repaired
    events = shared("gait/walk.c3d")
    batch = run_cli("repair", events, src, "-o", tmp_path / "o4", "--method", "interp", "--per-file",
                    "--cycles", "events:Foot Strike:Left", "--no-plots", "--no-validate")
    assert batch.returncode == 1, batch.stderr
    report = json.loads((tmp_path / "o4" / "report.json").read_text())
    status = {f["input"]: (f["status"], f["error"]) for f in report["files"]}
    assert status[str(events)][0] == "ok" and "has no events" in status[str(src)][1]


# ---------------------------------------------------------------- predictions across repetitions

def _repetitions(count, length, rng, markers=8):
    """`count` repetitions of one movement: each a smooth loop, its own tempo (a warp of time),
    place in the room and heading, plus noise."""
    from mocapfill.methods import repetitions  # noqa: F401 (imported where used)
    base = rng.normal(size=(markers, 3)) * [150, 150, 400] + [0, 0, 900]
    amp = rng.normal(size=(markers, 3)) * 80
    out = []
    for k in range(count):
        L = length + int(rng.integers(-length // 6, length // 6 + 1))
        u = np.linspace(0, 1, L)
        warp = u + 0.06 * np.sin(2 * np.pi * u) * rng.uniform(-1, 1)
        phase = 2 * np.pi * warp
        pos = base + amp * np.sin(phase)[:, None, None] + 0.5 * amp * np.cos(2 * phase)[:, None, None]
        turn = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(turn), np.sin(turn)
        x, y = pos[..., 0] * c - pos[..., 1] * s, pos[..., 0] * s + pos[..., 1] * c
        xyz = np.stack([x, y, pos[..., 2]], axis=2) + rng.normal(0, 500, 3) * [1, 1, 0]
        out.append(xyz.reshape(L, -1) + rng.normal(0, 1.0, (L, 3 * markers)))
    return out


def test_repetitions_predict_a_marker_missing_with_its_neighbours():
    from mocapfill.methods import repetitions
    rng = np.random.default_rng(5)
    truth = _repetitions(12, 90, rng)
    damaged = [t.copy() for t in truth]
    damaged[0][20:60, :] = np.nan  # every marker of the first repetition gone for 40 frames
    damaged[0][20:60, 3:6] = truth[0][20:60, 3:6]  # but one: no rigid frame, no PCA neighbourhood
    spans = [[(0, len(t))] for t in truth]
    pred, check = repetitions.predictions(damaged, spans, rates=[120.0] * 12)
    gone = np.isnan(damaged[0])
    error = np.sqrt(np.mean((pred[0] - truth[0])[gone] ** 2))
    spread = np.std(truth[0][:, 6:], axis=0).mean()
    assert error < 0.1 * spread, (error, spread)
    # the cross-fitted checks differ from the in-sample predictions at observed frames and do
    # not flatter: their error there is at least the predictions'
    seen = ~np.isnan(damaged[1])
    in_sample = np.sqrt(np.mean((pred[1] - truth[1])[seen] ** 2))
    crossed = np.sqrt(np.mean((check[1] - truth[1])[seen] ** 2))
    assert crossed >= in_sample * 0.98 and not np.allclose(check[1], pred[1])


def test_time_warp_aligns_a_known_warp():
    from mocapfill.methods.repetitions import _warp
    T = 60
    t = np.linspace(0, 1, T)
    a = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), np.sin(4 * np.pi * t)], axis=1)
    warped_t = t + 0.08 * np.sin(2 * np.pi * t)  # the same movement at another tempo
    b = np.stack([np.sin(2 * np.pi * warped_t), np.cos(2 * np.pi * warped_t), np.sin(4 * np.pi * warped_t)], axis=1)
    Z = np.stack([a, b])
    seen = np.ones(Z.shape, bool)
    onto_a, cost = _warp(Z, seen, np.array([0]), np.array([1]))
    plain = np.sqrt(np.mean((b - a) ** 2))
    aligned = np.sqrt(np.mean((onto_a[0] - a) ** 2))
    assert aligned < 0.25 * plain and cost[0] < plain ** 2


def test_local_uses_the_other_repetitions_where_neighbours_are_missing():
    from mocapfill.methods import repetitions
    from mocapfill.methods.local import Local
    rng = np.random.default_rng(8)
    truth = _repetitions(10, 100, rng)
    damaged = [t.copy() for t in truth]
    for k, d in enumerate(damaged):  # each repetition loses every marker but two for a while
        lo = 10 + 7 * k
        d[lo:lo + 30, 6:] = np.nan
    spans = [[(0, len(t))] for t in truth]
    across = repetitions.predictions(damaged, spans, rates=[120.0] * 10)
    method = Local()
    alone = [method.fill_trial(d).values for d in damaged]
    helped = [method.fill_trial(d, across=(a, c)).values for d, a, c in zip(damaged, *across)]
    gone = np.concatenate([np.isnan(d) for d in damaged])

    def err(fills):
        return np.sqrt(np.mean((np.concatenate(fills) - np.concatenate(truth))[gone] ** 2))
    assert err(helped) < 0.5 * err(alone), (err(helped), err(alone))


def test_body_frames_of_trials_are_turned_to_face_one_way():
    rng = np.random.default_rng(2)
    shape = rng.normal(size=(9, 3)) * [300, 100, 600]
    trials = []
    for turn in (0.0, 1.0, -2.5):
        c, s = np.cos(turn), np.sin(turn)
        x, y = shape[:, 0] * c - shape[:, 1] * s, shape[:, 0] * s + shape[:, 1] * c
        still = np.stack([x, y, shape[:, 2]], axis=1).reshape(-1)
        trials.append(np.tile(still, (50, 1)) + rng.normal(0, 0.5, (50, 27)))
    frames = bodyframe.aligned([bodyframe.estimate(t) for t in trials])
    bodies = [f.to_body(t).reshape(50, 9, 3).mean(axis=0) for f, t in zip(frames, trials)]
    for other in bodies[1:]:
        assert np.abs(other - bodies[0]).max() < 3.0


def test_benchmark_with_cycles_damages_each_cycle_and_reports_them(tmp_path):
    src = fixture("hdm_mm_200.c3d")
    table = tmp_path / "cuts.csv"
    table.write_text("path,start,stop,class\n" + "".join(
        f"hdm_mm_200.c3d,{a},{a + 45},{'a' if k % 2 else 'b'}\n" for k, a in enumerate(range(10, 190, 45))))
    out = tmp_path / "bench"
    done = run_cli("benchmark", src, "-o", out, "--methods", "interp", "--ratios", "0.5", "--repetitions", "1",
                   "--cycles", f"table:{table}", "--stl")
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cycles"] == [{"file": str(src), "cycles": 4, "note": "4 cycles from table"}]
    assert summary["options"]["length"] == 45 and summary["options"]["cycles"] == f"table:{table}"
    assert set(summary["classes"]) and "a" in json.dumps(summary["classes"])
    # each cycle is a recording of its own, so Algorithm 1 damages each one on its own
    from mocapfill import benchmark
    from mocapfill.damage import MaskOptions, damage
    recordings, classes, _ = benchmark.cut_cycles([formats.read(src)], f"table:{table}", None)
    assert [r.frames for r in recordings] == [45] * 4 and classes == ("b", "a", "b", "a")
    for k, r in enumerate(recordings):
        removed = damage(r, MaskOptions(ratio=0.5), np.random.default_rng(k))
        per_marker = removed.reshape(45, -1, 3).any(axis=2).mean(axis=0)
        assert np.all(np.abs(per_marker - 0.5) < 0.15)
    # local is scored as repair --cycles runs it: each cycle also filled from the others
    assert summary["options"]["params"] == {}  # interp alone: nothing to set
    options = benchmark.BenchmarkOptions(methods=("interp", "local"), cycles="files")
    assert benchmark.method_params(options) == {"interp": {}, "local": {"repetitions": "True"}}
    told = benchmark.BenchmarkOptions(methods=("local",), cycles="files", params=(("local", "repetitions", "False"),))
    assert benchmark.method_params(told) == {"local": {"repetitions": "False"}}
    assert benchmark.method_params(benchmark.BenchmarkOptions(methods=("local",))) == {"local": {}}
    bad = run_cli("benchmark", src, "-o", tmp_path / "b2", "--methods", "interp", "--ratios", "0.5",
                  "--repetitions", "1", "--cycles", "events:Foot Strike")
    assert bad.returncode == 2 and "has no events" in bad.stderr and not (tmp_path / "b2").exists()


def test_repair_of_clips_fills_from_the_other_clips(tmp_path):
    """Four damaged copies of one clip, repaired with --cycles files: where one copy lost a marker
    the others observe it, so the fills from the other repetitions must beat local's own
    (measured: 1.1 against 2.1 mm)."""
    import shutil
    from mocapfill.damage import MaskOptions
    from mocapfill.damage import run as mask_run
    src = fixture("hdm_mm_200.c3d")
    names = [f"{k}.c3d" for k in "abcd"]
    for seed, name in enumerate(names):
        shutil.copyfile(src, tmp_path / name)
        mask_run([str(tmp_path / name)], tmp_path / f"m{seed}", MaskOptions(ratio=0.5, units_frac=1.0, seed=seed))
    damaged = [tmp_path / f"m{seed}" / name for seed, name in enumerate(names)]
    truth = formats.read(src).values
    gone = [np.isnan(formats.read(d).values) for d in damaged]
    errors = {}
    for key, extra in (("local", ["--jobs", "2"]), ("clips", ["--cycles", "files"])):
        out = tmp_path / key
        done = run_cli("repair", *damaged, "-o", out, "--no-plots", "--no-validate", *extra)
        assert done.returncode == 0, done.stderr
        fills = [formats.read(out / d.name).values for d in damaged]
        diff = np.concatenate([(f - truth)[g] for f, g in zip(fills, gone)])
        errors[key] = float(np.sqrt(np.mean(diff ** 2)))
    assert errors["clips"] < 0.7 * errors["local"], errors


def test_clips_with_markers_in_another_order_are_written_in_their_own(tmp_path):
    """Files of one marker set fitted together are put in the first file's marker order; each is
    still written in its own (the clinical archive's trials list their markers in different
    orders, and --cycles files wrote none of those before)."""
    source_path = fixture("gait-header.csv")
    lines = source_path.read_text().splitlines()
    header, rows = lines[0].split(","), [line.split(",") for line in lines[1:]]
    order = [0] + [c for m in reversed(range((len(header) - 1) // 3)) for c in (1 + 3 * m, 2 + 3 * m, 3 + 3 * m)]
    paths = []
    for name, cols in (("a.csv", list(range(len(header)))), ("b.csv", order)):
        out = [[header[c] for c in cols]]
        for k, row in enumerate(rows):
            cells = [row[c] for c in cols]
            if 40 <= k < 70:  # one marker lost for 30 frames, another in the second file
                gone = 1 if name == "a.csv" else 4
                cells[gone:gone + 3] = ["", "", ""]
            out.append(cells)
        (tmp_path / name).write_text("\n".join(",".join(r) for r in out) + "\n")
        paths.append(tmp_path / name)
    done = run_cli("repair", *paths, "-o", tmp_path / "out", "--no-plots", "--no-validate", "--cycles", "files")
    assert done.returncode == 0, done.stderr
    truth = formats.read(source_path)
    for path in paths:
        source, repaired = formats.read(path), formats.read(tmp_path / "out" / path.name)
        assert repaired.labels == source.labels  # the file's own order
        seen = ~np.isnan(source.values)
        assert np.array_equal(repaired.values[seen], source.values[seen])
        assert not np.isnan(repaired.values).any()
        index = [truth.names.index(n) for n in source.names]
        expected = truth.values.reshape(truth.frames, -1, 3)[:, index].reshape(truth.frames, -1)
        known = ~seen & ~np.isnan(expected)  # the removed 30 frames (the fixture has gaps of its own)
        assert known.sum() == 90 and np.sqrt(np.mean((repaired.values - expected)[known] ** 2)) < 20.0


def test_repetitions_of_another_movement_are_not_averaged_in():
    from mocapfill.methods import repetitions
    rng = np.random.default_rng(11)
    same = _repetitions(6, 90, rng)
    other = _repetitions(6, 90, np.random.default_rng(99))  # another movement of other markers' paths
    values = [v.copy() for v in same + other]
    values[0][30:50, 6:9] = np.nan
    gone = np.isnan(values[0])

    def error(subset):
        pred, _ = repetitions.predictions(subset, [[(0, len(v))] for v in subset], rates=[120.0] * len(subset))
        return np.sqrt(np.mean((pred[0] - same[0])[gone] ** 2))
    mixed, alone, wrong = error(values), error(values[:6]), error([values[0]] + values[6:])
    # the other movement's cycles are left out: mixed as good as the same movement alone (the set's
    # common length and frames differ a little), and from the other movement alone no prediction
    assert mixed < 1.2 * alone + 1.0 and np.isnan(wrong), (mixed, alone, wrong)


def test_files_are_grouped_into_the_movements_they_repeat():
    """Without a cut table, repetitions.movement_classes groups clips of three movements (each
    clip its own tempo, place and heading; damaged) into those three, and one movement into no
    classes at all."""
    from mocapfill.methods import repetitions
    clips, truth = [], []
    for movement, seed in enumerate((11, 99, 7)):
        rng = np.random.default_rng(seed)
        for v in _repetitions(6, 90, rng):
            v = v.copy()
            start = int(rng.integers(0, 40))
            v[start:start + 40, : 3 * int(rng.integers(1, 5))] = np.nan  # a gap in up to four markers
            clips.append(v)
            truth.append(movement)
    order = np.random.default_rng(0).permutation(len(clips))  # the files in no particular order
    clips, truth = [clips[i] for i in order], [truth[i] for i in order]
    spans = [[(0, len(v))] for v in clips]
    found = repetitions.movement_classes(clips, spans, rates=[120.0] * len(clips))
    pairs = {(t, f) for t, f in zip(truth, found)}
    assert len(pairs) == 3 and len({f for _, f in pairs}) == 3, pairs  # one class a movement
    one = [c for c, t in zip(clips, truth) if t == 0]
    one_spans = [[(0, len(v))] for v in one]
    assert repetitions.movement_classes(one, one_spans, rates=[120.0] * len(one)) == [None] * len(one)
    assert repetitions.movement_classes(one[:1], one_spans[:1]) == [None]


def test_a_movement_whose_repetitions_vary_along_a_chain_stays_one_movement():
    """The grouping's rule on difference ratios (repetitions._groups): a movement of 16 clips, each
    close to the next (ratio 0.42) but the first and last far apart (2.1), the median pair at
    0.9 (HDM05's kicks: 0.37 to the nearest kick, 1.0 at the median), and a compact movement of
    10 (0.2), the two unrelated (2.0). Average linkage on the ratios, cut at the same-movement
    level, splits the chain; shared nearest neighbours keep it whole, and the other apart."""
    from scipy.cluster import hierarchy
    from scipy.spatial.distance import squareform

    from mocapfill.methods import repetitions
    chain = np.arange(16)
    ratio = np.full((26, 26), 2.0)
    ratio[:16, :16] = 0.3 + 0.12 * np.abs(chain[:, None] - chain[None, :])
    ratio[16:, 16:] = 0.2
    np.fill_diagonal(ratio, 0.0)
    label = repetitions._groups(ratio)
    assert len(set(label[:16])) == 1 and len(set(label[16:])) == 1 and label[0] != label[16], label
    averaged = hierarchy.fcluster(hierarchy.linkage(squareform(ratio), "average"), repetitions.SAME_MOVEMENT,
                                  "distance")
    assert len(set(averaged[:16])) > 1  # what the rule replaces splits it


def test_repair_cycles_files_reports_the_movements_it_found(tmp_path):
    """`repair --cycles files` without a cut table: clips of two movements (one per file, every
    marker damaged) are grouped by their likeness, each file told its movement in report.json;
    the observed values are kept."""
    paths, movement = [], {}
    for m, seed in enumerate((11, 99)):
        for k, v in enumerate(_repetitions(4, 90, np.random.default_rng(seed))):
            v = v.copy()
            for marker in range(8):  # every marker loses a block of frames
                start = 5 + (7 * marker + 11 * k) % 50
                v[start:start + 25, 3 * marker:3 * marker + 3] = np.nan
            head = "Time," + ",".join(f"M{i}_{a}" for i in range(8) for a in "XYZ")
            rows = [f"{t / 120:.4f}," + ",".join("" if np.isnan(x) else f"{x:.4f}" for x in row) for t, row in enumerate(v)]
            path = tmp_path / f"m{m}_{k}.csv"
            path.write_text("\n".join([head] + rows) + "\n")
            paths.append(path)
            movement[path.name] = m
    done = run_cli("repair", *paths, "-o", tmp_path / "out", "--no-plots", "--no-validate", "--cycles", "files")
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    said = {Path(f["input"]).name: f["note"] for f in report["files"]}
    found = {name: note.split(" found by")[0] for name, note in said.items()}
    assert all(" of 2" in f for f in found.values()), said
    assert len(set(found.values())) == 2 and all(
        (found[a] == found[b]) == (movement[a] == movement[b]) for a in found for b in found), found
    source, repaired = formats.read(paths[0]), formats.read(tmp_path / "out" / paths[0].name)
    seen = ~np.isnan(source.values)
    assert not np.isnan(repaired.values).any() and np.allclose(repaired.values[seen], source.values[seen], atol=1e-4)


def test_frames_outside_the_cycles_are_filled_per_file_at_their_own_length(tmp_path):
    """A joint fit of two files' cycles; the frames outside them come from `local` on each file
    whole (the two files have different lengths: nothing may resample one to the other's)."""
    from mocapfill import repair
    src = formats.read(fixture("hdm_mm_200.c3d"))
    long_values = src.values.copy()
    short_values = src.values[:150].copy()
    long_values[5:15, 0:3] = np.nan    # outside the cycles
    short_values[140:148, 3:6] = np.nan
    recordings = [dataclasses_replace(src, long_values, "long.c3d"), dataclasses_replace(src, short_values, "short.c3d")]
    spans = [[(20, 60), (60, 100)], [(30, 70), (70, 110)]]
    filled = repair._fill_cycles(recordings, [r.values for r in recordings], __import__("mocapfill").methods.get("interp")(),
                                 0, repair.REPAIR_PROCESSING, spans)
    for r, values in zip(recordings, filled.values):
        assert values.shape == r.values.shape and not np.isnan(values).any()
        seen = ~np.isnan(r.values)
        np.testing.assert_array_equal(values[seen], r.values[seen])
    # outside the cycles: exactly local's fill of that file alone, given the cycles' fills
    from mocapfill import methods, pipeline
    inside = [np.zeros(r.frames, bool) for r in recordings]
    for mask, s in zip(inside, spans):
        for a, b in s:
            mask[a:b] = True
    for r, values, mask in zip(recordings, filled.values, inside):
        given = np.where(mask[:, None], values, r.values)
        alone = pipeline.complete([r], [given], methods.get("local")(), np.random.default_rng(0), pipeline.Processing())
        np.testing.assert_allclose(values[~mask], alone.values[0][~mask], atol=1e-9)


def dataclasses_replace(recording, values, path):
    import dataclasses
    return dataclasses.replace(recording, values=values, original=values.copy(), path=path)


def _warp_by_loops(own, own_seen, Z, seen, n, m, band):
    """One pair's time warp written as the textbook double loop: a frame pair's cost is the mean
    squared difference over the coordinates both observe; cells outside the band or with nothing
    in common cost 1e3 (largest real cost + 1); steps diagonal, then along t, then along u."""
    T = Z.shape[1]
    dist = np.full((T, T), np.nan)
    for t in range(T):
        for u in range(T):
            both = own_seen[n, t] & seen[m, u]
            if both.any() and abs(t - u) <= band:
                dist[t, u] = np.mean((own[n, t, both] - Z[m, u, both]) ** 2)
    return dist


def _dtw_by_loops(dist, big):
    T = dist.shape[0]
    cost = np.where(np.isnan(dist), 1e3 * (big + 1.0), dist)
    acc = np.full((T, T), np.inf)
    for t in range(T):
        for u in range(T):
            before = [acc[t - 1, u - 1] if t and u else np.inf, acc[t - 1, u] if t else np.inf,
                      acc[t, u - 1] if u else np.inf]
            acc[t, u] = cost[t, u] + (min(before) if t or u else 0.0)
    path, (t, u) = [(T - 1, T - 1)], (T - 1, T - 1)
    while t or u:
        options = [acc[t - 1, u - 1] if t and u else np.inf, acc[t - 1, u] if t else np.inf,
                   acc[t, u - 1] if u else np.inf]
        step = int(np.argmin(options))
        t, u = (t - 1, u - 1) if step == 0 else (t - 1, u) if step == 1 else (t, u - 1)
        path.append((t, u))
    return path


def test_time_warp_of_many_pairs_matches_the_textbook_double_loop():
    from mocapfill.methods import repetitions
    rng = np.random.default_rng(11)
    N, T, C = 4, 23, 6
    Z = np.cumsum(rng.normal(size=(N, T, C)), axis=1)
    seen = rng.random((N, T, C)) > 0.3
    seen[1, 5:9] = False  # frames of a cycle that observe nothing
    Z0 = np.where(seen, Z, 0.0)
    # two groups of pairs (folds), the second using only some frames of each cycle n as its own
    pairs_n, pairs_m = np.array([0, 0, 1, 2, 3, 3, 1, 0, 2]), np.array([1, 2, 0, 3, 2, 1, 0, 1, 1])
    groups = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1])
    own_frames = np.ones((len(pairs_n), T), bool)
    own_frames[groups == 1] = np.arange(T) % 5 != 2
    warped, cost = repetitions._warp(Z0, seen, pairs_n, pairs_m, own_frames, groups)
    band = int(np.ceil(repetitions.BAND * T))
    dists = [_warp_by_loops(Z0, seen & own[None, :, None], Z0, seen, n, m, band)
             for n, m, own in zip(pairs_n, pairs_m, own_frames)]
    for p, (n, m) in enumerate(zip(pairs_n, pairs_m)):
        path = _dtw_by_loops(dists[p], max(np.nanmax(d) for d, g in zip(dists, groups) if g == groups[p]))
        sums, counts = np.zeros((T, C)), np.zeros((T, C))
        real = []
        for t, u in path:
            sums[t] += np.where(seen[m, u], Z0[m, u], 0.0)
            counts[t] += seen[m, u]
            if not np.isnan(dists[p][t, u]):
                real.append(dists[p][t, u])
        expect = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        np.testing.assert_allclose(warped[p], expect, rtol=1e-12, atol=1e-12)
        assert cost[p] == pytest.approx(np.mean(real), rel=1e-12)


def test_a_file_with_an_unlabelled_trajectory_joins_its_repetitions(tmp_path):
    """`repair --cycles`: a file that also holds an unlabelled trajectory (Vicon's `*N`) is fitted
    with the files of its labelled markers (repair.cycle_groups), and its extra point is filled
    on its own afterwards, the file written whole in its own order. Before, its different marker
    set made it a group alone (one gait trial lost the other eleven's repetitions)."""
    import json
    lines = fixture("gait-header.csv").read_text().splitlines()
    header, rows = lines[0].split(","), [line.split(",") for line in lines[1:]]
    paths = []
    for k, name in enumerate(("a.csv", "b.csv", "c.csv")):
        out_rows = []
        for t, row in enumerate(rows):
            cells = list(row)
            if 40 + 10 * k <= t < 70 + 10 * k:  # each file loses another marker for 30 frames
                cells[1 + 3 * k:4 + 3 * k] = ["", "", ""]
            if name == "c.csv":  # and one file has an unlabelled point beside P05, with a gap
                extra = [f"{float(v) + 50.0:.4f}" if v else "" for v in row[13:16]]
                cells += ["", "", ""] if 100 <= t < 120 else extra
            out_rows.append(cells)
        head = header + (["*99_X", "*99_Y", "*99_Z"] if name == "c.csv" else [])
        (tmp_path / name).write_text("\n".join(",".join(r) for r in [head] + out_rows) + "\n")
        paths.append(tmp_path / name)
    done = run_cli("repair", *paths, "-o", tmp_path / "out", "--no-plots", "--no-validate", "--cycles", "files")
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert len({f["group"] for f in report["files"]}) == 1, [f["group"] for f in report["files"]]
    source, repaired = formats.read(paths[2]), formats.read(tmp_path / "out" / "c.csv")
    assert repaired.labels == source.labels and not np.isnan(repaired.values).any()
    seen = ~np.isnan(source.values)
    assert np.array_equal(repaired.values[seen], source.values[seen])
    star = 3 * source.names.index("*99")
    truth = np.array([[float(v) + 50.0 if v else np.nan for v in row[13:16]] for row in rows[100:120]])
    assert np.sqrt(np.nanmean((repaired.values[100:120, star:star + 3] - truth) ** 2)) < 20.0


def test_local_given_repetitions_as_sequences_fills_from_the_others():
    """`local` with repetitions=True (a benchmark of clips: each sequence one repetition) fills
    each sequence also from the others, as `repair --cycles files` does, and says its sequences
    are not independent (so --stl refits each class)."""
    from mocapfill.methods import FitContext
    from mocapfill.methods.local import Local
    from mocapfill.sequences import Resampler
    rng = np.random.default_rng(8)
    T = 90
    truth = np.stack([Resampler(len(t), T).forward(t) for t in _repetitions(10, 100, rng)])
    Y = truth.copy()
    for k in range(len(Y)):  # each repetition loses every marker but two for a while
        lo = 10 + 6 * k
        Y[k, lo:lo + 30, 6:] = np.nan
    context = FitContext(sequence_rates=np.full(len(Y), 120.0))
    alone, helped = Local(), Local(repetitions=True)
    assert alone.independent_sequences and not helped.independent_sequences
    gone = np.isnan(Y)

    def err(method):
        fill = method.fit(Y, np.random.default_rng(0), context).mean
        return np.sqrt(np.mean((fill - truth)[gone] ** 2))
    assert err(helped) < 0.5 * err(alone)
