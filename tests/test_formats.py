"""Readers and writers: what counts as missing, exact round trips, and an independent reader."""
import hashlib
import json
import warnings

import c3d
import ezc3d
import numpy as np
import pytest

from mocapfill import formats
from mocapfill.errors import InputError
from mocapfill.formats import bvh as bvh_format
from mocapfill.formats import c3d as c3d_format

from conftest import fixture


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def ezc3d_points(path):
    """[frames, markers, 3] with NaN where ezc3d reports a missing (or (0,0,0)) point."""
    c = ezc3d.c3d(str(path))
    p = np.transpose(c["data"]["points"][:3], (2, 1, 0)).astype(np.float64)
    p[np.all(p == 0, axis=2)] = np.nan
    return c, p


# ---------------------------------------------------------------- C3D

def test_c3d_reader_matches_c3d_package_frames():
    """Our vectorised decoding of the data section equals c3d.Reader.read_frames, point for point."""
    for name in ("hdm_mm_200.c3d", "rolling_200.c3d", "int_analog.c3d"):
        rec = formats.read(fixture(name))
        with open(fixture(name), "rb") as h, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            frames = np.array([p for _, p, _ in c3d.Reader(h).read_frames()])
        xyz = frames[:, :, :3].astype(np.float64)
        bad = (frames[:, :, 3] < 0) | np.all(xyz == 0, axis=2)
        xyz[bad] = np.nan
        expected = xyz.reshape(len(frames), -1)
        np.testing.assert_array_equal(np.isnan(rec.values), np.isnan(expected))
        if rec.source["is_float"]:
            np.testing.assert_array_equal(rec.values, expected)
        else:  # c3d scales int16 words in float32; we scale in float64
            np.testing.assert_allclose(rec.values, expected, rtol=2e-7)


def test_c3d_three_missing_conventions(tmp_path):
    """A negative residual, (0,0,0) and NaN coordinates all read as missing; nothing else does."""
    with open(fixture("hdm_mm_200.c3d"), "rb") as h, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(h)
        writer = c3d.Writer.from_reader(reader, conversion="copy_metadata")
        frames = [(p.copy(), a) for _, p, a in reader.read_frames()]
    frames[10][0][5, 3] = -1.0                  # negative residual, coordinates kept
    frames[11][0][6, :3] = 0.0                  # (0, 0, 0) with a valid residual
    frames[12][0][7, :3] = [np.nan, 1.0, 2.0]   # NaN coordinate
    writer.add_frames(frames)
    path = tmp_path / "conventions.c3d"
    with open(path, "wb") as out:
        writer.write(out)
    rec = formats.read(path)
    missing = np.isnan(rec.values).reshape(rec.frames, -1, 3)
    assert missing[10, 5].all() and missing[11, 6].all() and missing[12, 7].all()
    assert missing.any(axis=2).sum() == 3


def test_c3d_labels_rate_units_and_prefix():
    rec = formats.read(fixture("cmu_85_02_200.c3d"))
    assert rec.labels[0] == "Male:LFWT" and rec.names[0] == "LFWT"
    assert rec.rate == 120.0 and rec.units == "mm" and rec.frames == 200 and len(rec.labels) == 41


def test_c3d_unchanged_write_is_byte_identical(tmp_path):
    for name in ("hdm_mm_200.c3d", "rolling_200.c3d", "int_analog.c3d"):
        rec = formats.read(fixture(name))
        formats.write(rec, tmp_path / name)
        assert digest(tmp_path / name) == digest(fixture(name))


@pytest.mark.parametrize("name", ["rolling_200.c3d", "int_analog.c3d"])
def test_c3d_fill_changes_only_gaps_and_ezc3d_agrees(tmp_path, name):
    rec = formats.read(fixture(name))
    values = rec.values.copy()
    if not np.isnan(values).any():  # make gaps to fill
        values[20:40, 3:6] = np.nan
        rec = rec.with_values(values)
        rec.original = values.copy()
    rng = np.random.default_rng(1)
    filled = np.where(np.isnan(rec.values), rng.uniform(-500, 500, rec.values.shape).round(1), rec.values)
    out = tmp_path / "filled.c3d"
    formats.write(rec.with_values(filled), out)
    back = formats.read(out)
    assert not np.isnan(back.values).any()
    np.testing.assert_allclose(back.values, filled, atol=0.051 if name.startswith("int") else 1e-3)
    # the independent reader: labels, rate, frame count, observed values to float32 precision, no gap left
    c_in, p_in = ezc3d_points(fixture(name))
    c_out, p_out = ezc3d_points(out)
    assert c_in["parameters"]["POINT"]["LABELS"]["value"] == c_out["parameters"]["POINT"]["LABELS"]["value"]
    assert c_in["header"]["points"]["frame_rate"] == c_out["header"]["points"]["frame_rate"]
    assert p_in.shape == p_out.shape and not np.isnan(p_out).any()
    observed = ~np.isnan(rec.original.reshape(p_in.shape))
    np.testing.assert_array_equal(p_in[observed], p_out[observed])
    # analog samples and every parameter byte are untouched
    np.testing.assert_array_equal(c_in["data"]["analogs"], c_out["data"]["analogs"])
    start = rec.source["start"]
    assert fixture(name).read_bytes()[:start] == out.read_bytes()[:start]
    assert (c_out["data"]["meta_points"]["residuals"] >= 0).all()


def test_c3d_removed_points_are_invalid(tmp_path):
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    damaged = rec.values.copy()
    damaged[50:60, 0:3] = np.nan
    formats.write(rec.with_values(damaged), tmp_path / "d.c3d")
    c = ezc3d.c3d(str(tmp_path / "d.c3d"))
    assert (c["data"]["meta_points"]["residuals"][0, 0, 50:60] < 0).all()
    assert np.isnan(formats.read(tmp_path / "d.c3d").values[50:60, 0:3]).all()


def test_dec_float_encoding_inverts_c3d_decoder():
    from c3d.c3d import DEC_to_IEEE_BYTES
    values = np.array([0.0, 1.0, -1.0, 123.456, -9876.5, 1e-3, 3.5e4], dtype=np.float32)
    back = DEC_to_IEEE_BYTES(c3d_format._ieee_to_dec_bytes(values).tobytes())
    np.testing.assert_array_equal(back, values)


def test_c3d_truncated_and_garbage(tmp_path):
    data = fixture("hdm_mm_200.c3d").read_bytes()
    (tmp_path / "t.c3d").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        formats.read(tmp_path / "t.c3d")
    (tmp_path / "g.c3d").write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(InputError, match="g.c3d"):
        formats.read(tmp_path / "g.c3d")


# ---------------------------------------------------------------- CSV

def test_csv_without_header_numbers_markers_and_finds_nan():
    rec = formats.read(fixture("gait-raw.csv"))
    assert rec.labels[:2] == ["M001", "M002"] and len(rec.labels) == 13
    assert rec.rate is None and rec.frames == 142
    assert 0.04 < np.isnan(rec.values).mean() < 0.07
    assert formats.read(fixture("gait-raw.csv"), rate=100.0).rate == 100.0


def test_csv_header_and_time_column():
    rec = formats.read(fixture("gait-header.csv"))
    assert rec.labels[0] == "P01" and len(rec.labels) == 13
    assert rec.rate == pytest.approx(100.0)
    raw = formats.read(fixture("gait-raw.csv"))
    np.testing.assert_array_equal(np.isnan(rec.values), np.isnan(raw.values))
    np.testing.assert_array_equal(np.nan_to_num(rec.values), np.nan_to_num(raw.values))


def test_csv_missing_tokens_and_frame_column(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("Frame,A_X,A_Y,A_Z,B_X,B_Y,B_Z\n1,1,2,3,,nan,NaN\n2,1.5,2.5,3.5,4,5,6\n3,2,3,4,5,6,7\n")
    rec = formats.read(path)
    assert rec.labels == ["A", "B"] and rec.rate is None
    assert np.isnan(rec.values[0, 3:]).all() and not np.isnan(rec.values[1:]).any()


def test_csv_write_keeps_observed_tokens(tmp_path):
    rec = formats.read(fixture("gait-header.csv"))
    filled = np.where(np.isnan(rec.values), 1234.5, rec.values)
    formats.write(rec.with_values(filled), tmp_path / "out.csv")
    before = fixture("gait-header.csv").read_text().splitlines()
    after = (tmp_path / "out.csv").read_text().splitlines()
    assert before[0] == after[0] and len(before) == len(after)
    for b, a in zip(before, after):
        for tb, ta in zip(b.split(","), a.split(",")):
            assert ta == tb or (tb.strip().lower() in ("", "nan") and ta == "1234.5")
    back = formats.read(tmp_path / "out.csv")
    np.testing.assert_array_equal(back.values, filled)


@pytest.mark.parametrize("text, problem", [
    ("1,2,3\n4,5\n", "line 2 has 2 cells"),
    ("1,2,3\n4,abc,6\n", "'abc' is not a number"),
    ("A_X,A_Y,A_Z\n", "no data rows"),
    ("1,2,3,4,5\n", "whole number of markers"),
])
def test_csv_errors_name_the_problem(tmp_path, text, problem):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=problem) as info:
        formats.read(path)
    assert "bad.csv" in str(info.value) and "\n" not in str(info.value)


# ---------------------------------------------------------------- BVH

def test_bvh_reads_channels_in_order():
    rec = formats.read(fixture("mocapbank_120.bvh"))
    assert rec.kind == "channels" and rec.frames == 120 and rec.channels == 60
    assert rec.labels[:4] == ["Hips_Xposition", "Hips_Yposition", "Hips_Zposition", "Hips_Zrotation"]
    assert rec.rate == pytest.approx(30.0, rel=1e-3)
    groups = rec.unit_groups("marker")
    assert len(groups[0]) == 6 and all(len(g) == 3 for g in groups[1:])


def test_bvh_round_trip_and_fill_keeps_hierarchy(tmp_path):
    rec = formats.read(fixture("mocapbank_120.bvh"))
    formats.write(rec, tmp_path / "same.bvh")
    assert (tmp_path / "same.bvh").read_bytes() == fixture("mocapbank_120.bvh").read_bytes()
    damaged = rec.values.copy()
    damaged[30:40, 3] = np.nan
    formats.write(rec.with_values(damaged), tmp_path / "nan.bvh")
    holey = formats.read(tmp_path / "nan.bvh")
    assert np.isnan(holey.values[30:40, 3]).all() and np.isnan(holey.values).sum() == 10
    filled = np.where(np.isnan(holey.values), rec.values, holey.values)
    formats.write(holey.with_values(filled), tmp_path / "filled.bvh")
    text = (tmp_path / "filled.bvh").read_text()
    source = fixture("mocapbank_120.bvh").read_text()
    assert text.split("MOTION")[0] == source.split("MOTION")[0]
    np.testing.assert_allclose(formats.read(tmp_path / "filled.bvh").values, rec.values, atol=1e-6)


def test_bvh_unwrap_and_rewrap():
    raw = np.array([[170.0], [179.0], [-178.0], [np.nan], [np.nan], [-170.0]])
    unwrapped = bvh_format.unwrap_degrees(raw)
    np.testing.assert_allclose(unwrapped[[0, 1, 2, 5], 0], [170, 179, 182, 190])
    filled = np.array([[170.0], [179.0], [182.0], [185.0], [188.0], [190.0]])
    wrapped = bvh_format.rewrap_like(filled, raw)
    assert abs(wrapped[3, 0] - (185 - 360)) < 1e-9 and abs(wrapped[4, 0] - (188 - 360)) < 1e-9


@pytest.mark.parametrize("mutate, problem", [
    (lambda t: t.replace("{", "", 1), "unbalanced|unexpected|outside"),
    (lambda t: t.replace("CHANNELS 6", "CHANNELS 7", 1), "CHANNELS"),
    (lambda t: t.replace("OFFSET -0.1728 10.2870 0.1254", "", 1), "has no OFFSET"),
    (lambda t: t.replace("Frames: 120", "Frames: 121", 1), "declares 121 frames"),
])
def test_bvh_broken_hierarchy(tmp_path, mutate, problem):
    path = tmp_path / "broken.bvh"
    path.write_text(mutate(fixture("mocapbank_120.bvh").read_text()))
    with pytest.raises(InputError, match=problem):
        formats.read(path)


# ---------------------------------------------------------------- HDF5 and dispatch

def test_hdf5_round_trip(tmp_path):
    rec = formats.read(fixture("rolling_200.c3d"))
    from mocapfill.formats import hdf5
    hdf5.save(tmp_path / "r.h5", rec.values, rec.labels, rec.rate, rec.units, rec.kind, source=rec.path)
    back = formats.read(tmp_path / "r.h5")
    np.testing.assert_array_equal(np.isnan(back.values), np.isnan(rec.values))
    np.testing.assert_array_equal(np.nan_to_num(back.values), np.nan_to_num(rec.values))
    assert back.labels == rec.labels and back.rate == rec.rate and back.kind == "markers"
    filled = np.nan_to_num(back.values)
    formats.write(back.with_values(filled), tmp_path / "f.h5")
    np.testing.assert_array_equal(formats.read(tmp_path / "f.h5").values, filled)


def test_dispatch_errors(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        formats.read(tmp_path.joinpath("d.c3d").mkdir() or tmp_path / "d.c3d")
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(InputError, match="is empty"):
        formats.read(tmp_path / "e.csv")
    (tmp_path / "x.doc").write_text("text")
    with pytest.raises(InputError, match="unknown file type '.doc'; it reads C3D"):
        formats.read(tmp_path / "x.doc")
    for name, what in (("scene.fbx", "Autodesk FBX"), ("trial.mat", "MATLAB")):  # named, with what is read
        (tmp_path / name).write_bytes(b"\x00" * 16)
        with pytest.raises(InputError, match=f"{what} files .* are not read by mocapfill; it reads C3D .*TRC"):
            formats.read(tmp_path / name)
    with pytest.raises(InputError, match="no such file"):
        formats.read(tmp_path / "none.c3d")


@pytest.mark.parametrize("name", ["hdm_mm_200.c3d", "rolling_200.c3d", "cmu_85_02_200.c3d", "int_analog.c3d"])
def test_c3d_written_by_ezc3d_reads_as_its_source_and_repairs_in_place(tmp_path, name):
    """ezc3d (pyomeca, Kinetics Toolkit, biorbd) writes -1.0 in the header's scale word for float
    data whatever POINT:SCALE says; the parameters are authoritative, so the file reads."""
    written = tmp_path / name
    ezc3d.c3d(str(fixture(name))).write(str(written))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open(written, "rb") as handle:
            try:
                c3d.Reader(handle)
                strict = True
            except AssertionError:
                strict = False
    source, copy = formats.read(fixture(name)), formats.read(written)
    assert copy.names == source.names and copy.rate == source.rate and copy.frames == source.frames
    np.testing.assert_array_equal(np.isnan(copy.values), np.isnan(source.values))
    np.testing.assert_allclose(copy.values, source.values, atol=0.051, equal_nan=True)
    assert strict or copy.source["header_notes"]  # a mismatch the package refuses is noted, not fatal
    # a fill is written into the ezc3d file without touching its header or parameters
    values = copy.values.copy()
    values[10:20, 0:3] = np.nan
    damaged = copy.with_values(values)
    damaged.original = values.copy()
    out = tmp_path / "filled.c3d"
    formats.write(damaged.with_values(copy.values), out)
    start = copy.source["start"]
    assert out.read_bytes()[:start] == written.read_bytes()[:start]
    np.testing.assert_allclose(formats.read(out).values, copy.values, atol=0.051, equal_nan=True)


def test_clinical_c3d_fills_markers_only_and_keeps_model_outputs_byte_identical(tmp_path):
    """Plug-in Gait stores angles, forces, moments and powers (POINT:ANGLES, ...) and virtual
    points (modelled markers, segment axes) as points: only the markers are the recording."""
    from conftest import run_cli, shared
    src = shared("gait/treadmill_events.c3d")
    rec = formats.read(src)
    assert (len(rec.names), rec.source["model_outputs"], rec.source["virtual_points"]) == (26, 46, 52)
    assert "RKneeAngles" not in rec.names and "PELO" not in rec.names and "RASIS" in rec.names
    info = run_cli("info", "--json", src)
    entry = __import__("json").loads(info.stdout)[0]
    assert (entry["markers"], entry["model_outputs"], entry["virtual_points"]) == (26, 46, 52)
    # damage the markers, repair: every byte outside the markers' point words stays the source's
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.2", "--units-frac", "0.3", "--seed", "3").returncode == 0
    assert run_cli("repair", masked / src.name, "-o", repaired, "--no-plots", "--no-validate").returncode == 0
    before, after = np.frombuffer(src.read_bytes(), np.uint8), np.frombuffer((repaired / src.name).read_bytes(), np.uint8)
    lay = rec.source
    item = lay["dtype"].itemsize
    allowed = np.zeros(before.size, dtype=bool)
    frame = np.arange(lay["frames"])[:, None] * lay["frame_words"]
    for point in lay["markers"]:
        words = lay["start"] + (frame + 4 * point + np.arange(4)[None]) * item
        allowed[(words[..., None] + np.arange(item)).ravel()] = True
    changed = np.flatnonzero(before != after)
    assert changed.size > 0 and allowed[changed].all()
    filled = formats.read(repaired / src.name)
    assert not np.isnan(filled.values).any()
    from mocapfill.damage import read_truth
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    error = np.sqrt(np.mean((filled.values - truth)[removed] ** 2))
    assert error < 3.0, error  # mm, over the removed values (1.4 mm when written)


def test_scalars_stored_as_points_are_model_outputs():
    """The Oxford foot model's ArchHeight (a height in Z, X = Y = 0 in every frame) is listed in no
    model-output group: it is told from the data, never damaged by `mask` nor filled, and the
    rule catches no marker of the shared trials."""
    from conftest import shared
    from mocapfill.formats.c3d import is_scalar_point
    rec = formats.read(shared("gait/biomechzoo-straight/HC030A05.c3d"))
    assert "RArchHeight" not in rec.names and "LArchHeight" not in rec.names and "RHEE" in rec.names
    assert len(rec.names) == 65
    for name in ("HDM_mm_01-02_03_120.c3d", "85_02.c3d", "03_rolling.c3d"):
        other = formats.read(shared(name))
        points = other.values.reshape(other.frames, -1, 3)
        assert not any(is_scalar_point(points[:, m]) for m in range(points.shape[1])), name
    height = np.zeros((5, 3))
    height[:, 2] = [16.5, 16.6, np.nan, 17.4, 16.0]
    height[2] = np.nan
    assert is_scalar_point(height) and not is_scalar_point(height[:1])
    moving = height.copy()
    moving[:, 0] = [0.0, 0.0, np.nan, 0.1, 0.0]
    assert not is_scalar_point(moving)


TRC_FILES = ["formats/trc/opensim-core_dataWithBlanksForMissingMarkers.trc", "formats/trc/opensim-core_markers_walk.trc",
             "formats/trc/pose2sim_S00_P01_T02_Participants1-2_P1_0-100.trc", "gait/motion_capture_run.trc",
             "gait/subject01_walk1.trc"]


@pytest.mark.parametrize("name", TRC_FILES)
def test_trc_reads_every_shared_export_and_writes_it_back_byte_identical(tmp_path, name):
    from conftest import shared
    src = shared(name)
    rec = formats.read(src)
    expected = {"opensim-core_dataWithBlanksForMissingMarkers.trc": (464, 40, 250.0, "mm", 45015),
                "opensim-core_markers_walk.trc": (238, 41, 100.0, "mm", 0),
                "pose2sim_S00_P01_T02_Participants1-2_P1_0-100.trc": (100, 21, 60.0, "m", 0),
                "motion_capture_run.trc": (510, 42, 100.0, "mm", 0), "subject01_walk1.trc": (151, 41, 60.0, "mm", 0)}
    frames, markers, rate, units, empty = expected[src.name]
    assert (rec.format, rec.frames, len(rec.names), rec.rate, rec.units) == ("trc", frames, markers, rate, units)
    assert int(np.isnan(rec.values).sum()) == empty
    formats.write(rec, tmp_path / src.name)
    assert (tmp_path / src.name).read_bytes() == src.read_bytes()
    # the same file named .txt is still a TRC
    (tmp_path / "copy.txt").write_bytes(src.read_bytes())
    assert formats.read(tmp_path / "copy.txt").format == "trc"


def test_trc_repair_changes_only_the_gap_cells(tmp_path):
    """A complete TRC masked and repaired: every header line and every observed cell is the
    source's byte for byte; only the removed cells carry new numbers, close to the truth."""
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    src = shared("gait/motion_capture_run.trc")
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.3", "--units-frac", "0.3", "--seed", "2").returncode == 0
    damaged = (masked / src.name).read_text().splitlines()
    assert run_cli("repair", masked / src.name, "-o", repaired, "--no-plots").returncode == 0
    before, after = src.read_text().splitlines(), (repaired / src.name).read_text().splitlines()
    assert len(before) == len(after) == len(damaged) and before[:6] == after[:6]
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    rows = formats.read(src).source["rows_at"]
    for r, i in enumerate(rows):
        a, b, d = before[i].split("\t"), after[i].split("\t"), damaged[i].split("\t")
        for c in range(len(a)):
            if c >= 2 and c - 2 < removed.shape[1] and removed[r, c - 2]:
                assert d[c] == "" and b[c] != ""
            else:
                assert a[c] == b[c]
    filled = formats.read(repaired / src.name).values
    assert np.sqrt(np.mean((filled - truth)[removed] ** 2)) < 10.0  # mm


def test_trc_with_blank_cells_is_filled_in_place(tmp_path):
    from conftest import shared
    src = shared("formats/trc/opensim-core_dataWithBlanksForMissingMarkers.trc")
    rec = formats.read(src)
    filled = np.where(np.isnan(rec.values), 123.5, rec.values)
    formats.write(rec.with_values(filled), tmp_path / src.name)
    back = formats.read(tmp_path / src.name)
    np.testing.assert_allclose(back.values, filled)
    assert (tmp_path / src.name).read_text().splitlines()[:6] == src.read_text().splitlines()[:6]


def qtm_text(values: np.ndarray, names: list[str], frame_time: bool = True, rate: float = 120.0,
             stated_frames: int | None = None) -> str:
    """A QTM TSV export in the newer layout (TRAJECTORY_TYPES, a Frame/Time column header), with
    unseen markers written as QTM writes them, 0.000 0.000 0.000."""
    head = [f"NO_OF_FRAMES\t{stated_frames or len(values)}", "NO_OF_CAMERAS\t8", f"NO_OF_MARKERS\t{len(names)}",
            f"FREQUENCY\t{rate:g}", "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--",
            "TIME_STAMP\t2026-12-18, 01:00:00\t1.0", "DATA_INCLUDED\t3D", "MARKER_NAMES\t" + "\t".join(names),
            "TRAJECTORY_TYPES\t" + "\t".join(["Measured"] * len(names))]
    if frame_time:
        head.append("Frame\tTime\t" + "\t".join(f"{n} {a}" for n in names for a in "XYZ"))
    rows = []
    for f, row in enumerate(np.nan_to_num(values, nan=0.0)):
        cells = [f"{v:.3f}" for v in row]
        rows.append("\t".join(([str(f + 1), f"{f / rate:.5f}"] if frame_time else []) + cells))
    return "\r\n".join(head + rows) + "\r\n"


def test_qtm_tsv_reads_the_shared_export_and_a_newer_layout(tmp_path):
    from conftest import shared
    src = shared("formats/qualisys-tsv/scmocap2_mocap.tsv")  # GPL-3.0: read in place, never copied
    rec = formats.read(src)
    assert (rec.format, rec.frames, len(rec.names), rec.rate, rec.names[0]) == ("qtm", 210, 62, 120.0, "P1Head_FL")
    assert rec.source["header_notes"] == ["the header says NO_OF_FRAMES 5520; the file holds 210"]
    formats.write(rec, tmp_path / "same.tsv")
    assert (tmp_path / "same.tsv").read_bytes() == src.read_bytes()
    # the newer layout, built from a fixture: Frame/Time columns, CRLF, zeros for unseen markers
    base = formats.read(fixture("hdm_mm_200.c3d"))
    values = np.round(base.values, 3)
    values[50:90, 3:6] = np.nan
    path = tmp_path / "newer.txt"
    path.write_text(qtm_text(values, base.names), newline="")
    rec = formats.read(path)
    assert rec.format == "qtm" and rec.names == base.names and rec.rate == 120.0
    np.testing.assert_array_equal(np.isnan(rec.values), np.isnan(values))
    np.testing.assert_allclose(rec.values, values, equal_nan=True)
    filled = np.where(np.isnan(rec.values), 7.25, rec.values)
    formats.write(rec.with_values(filled), tmp_path / "filled.txt")
    back = (tmp_path / "filled.txt").read_bytes().split(b"\r\n")
    source = path.read_bytes().split(b"\r\n")
    changed = [k for k, (a, b) in enumerate(zip(source, back)) if a != b]
    assert len(back) == len(source) and changed == [12 + f for f in range(50, 90)]  # only the gap rows
    np.testing.assert_allclose(formats.read(tmp_path / "filled.txt").values, filled)


def test_nexus_csv_reads_trajectories_and_keeps_every_other_block(tmp_path):
    from conftest import shared
    src = shared("formats/vicon-csv/pyomeca_markers.csv")
    rec = formats.read(src)
    assert (rec.format, rec.frames, len(rec.names), rec.rate, rec.units) == ("nexus", 580, 51, 100.0, "mm")
    assert rec.labels[0] == "boite:gauche_ext" and rec.labels[8] == "Daphnee:ASISr"
    assert int(np.isnan(rec.values).reshape(580, 51, 3).any(axis=2).sum()) == 305  # as the data README says
    formats.write(rec, tmp_path / "same.csv")
    assert (tmp_path / "same.csv").read_bytes() == src.read_bytes()
    # a Devices block before and the Model Outputs block of another export after: both stay as
    # they are, only the trajectory gaps change
    devices = "Devices\r\n1000\r\n,,Force Plate 1 - Force\r\nFrame,Sub Frame,Fx\r\n,,N\r\n1,0,1.5\r\n\r\n"
    outputs = shared("formats/vicon-csv/pycgm_Movement_trial.csv").read_text().splitlines()[:8]
    path = tmp_path / "blocks.csv"
    path.write_bytes(devices.encode() + src.read_bytes() + ("\r\n".join(outputs) + "\r\n").encode())
    rec = formats.read(path)
    assert rec.frames == 580 and rec.source["other_blocks"] == ["Devices", "Model Outputs"]
    filled = np.where(np.isnan(rec.values), 5.5, rec.values)
    formats.write(rec.with_values(filled), tmp_path / "filled.csv")
    before, after = path.read_bytes().split(b"\r\n"), (tmp_path / "filled.csv").read_bytes().split(b"\r\n")
    rows = {rec.source["rows_at"][r] for r in np.flatnonzero(np.isnan(rec.values).any(axis=1))}  # lines with a gap
    assert len(before) == len(after) and all((a == b) != (k in rows) for k, (a, b) in enumerate(zip(before, after)))
    np.testing.assert_allclose(formats.read(tmp_path / "filled.csv").values, filled)


def test_nexus_files_without_markers_say_what_they_hold(tmp_path):
    from conftest import run_cli, shared
    r = run_cli("info", shared("formats/vicon-csv/pycgm_Movement_trial.csv"))
    assert r.returncode == 2 and "looks like a Vicon Nexus CSV export, but has no Trajectories block: it holds " \
        "Model Outputs only" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_legacy_vicon_ascii_fills_markers_and_keeps_model_outputs(tmp_path):
    """The legacy TRAJECTORIES export mixes markers, segment axis points and Plug-in-Gait angles
    in one block: the 35 markers and 4 unlabelled trajectories are read (and filled), the rest is
    counted apart and kept byte for byte."""
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    src = shared("formats/vicon-csv/pycgm_Sample_Static.csv")
    rec = formats.read(src)
    assert (rec.format, rec.frames, len(rec.names), rec.rate, rec.units) == ("nexus", 275, 39, 100.0, "mm")
    assert (rec.source["model_outputs"], rec.source["virtual_points"]) == (26, 76)
    assert rec.names[:2] == ["LFHD", "RFHD"] and "*111" in rec.names and "PELO" not in rec.names
    formats.write(rec, tmp_path / "same.csv")
    assert (tmp_path / "same.csv").read_bytes() == src.read_bytes()
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.2", "--units-frac", "0.3", "--seed", "2").returncode == 0
    assert run_cli("repair", masked / src.name, "-o", repaired, "--no-plots", "--no-validate").returncode == 0
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    before = [line.split(",") for line in src.read_text().splitlines()]
    after = [line.split(",") for line in (repaired / src.name).read_text().splitlines()]
    changed = {(i, c) for i, (a, b) in enumerate(zip(before, after)) for c in range(len(a)) if a[c] != b[c]}
    columns = rec.source["columns"]
    assert len(before) == len(after) and changed <= {(rec.source["rows_at"][r], int(columns[c]))
                                                     for r, c in zip(*np.nonzero(removed))}
    out = formats.read(repaired / src.name).values
    assert np.sqrt(np.mean((out - truth)[removed] ** 2)) < 0.5  # a static trial (0.03 mm measured)


@pytest.mark.parametrize("name, frames, channels, rate, units", [
    ("opensim-core_coordinates.sto", 1350, 31, 1000.0, "rad"), ("opensim-core_subject01_walk1_ik.mot", 73, 164, 60.0, "deg")])
def test_opensim_mot_and_sto_read_as_channels_and_repair_in_place(tmp_path, name, frames, channels, rate, units):
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    src = shared(f"formats/opensim-mot-sto/{name}")
    rec = formats.read(src)
    assert (rec.format, rec.kind, rec.frames, len(rec.labels), rec.units) == ("opensim", "channels", frames, channels, units)
    assert rec.rate == pytest.approx(rate) and len(set(rec.labels)) == channels  # duplicate names made unique
    formats.write(rec, tmp_path / name)
    assert (tmp_path / name).read_bytes() == src.read_bytes()
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.2", "--unit", "channel", "--units-frac", "0.2",
                   "--seed", "1").returncode == 0
    assert run_cli("repair", masked / name, "-o", repaired, "--no-plots", "--no-validate").returncode == 0
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    source, out = src.read_text().splitlines(), (repaired / name).read_text().splitlines()
    rows = rec.source["rows_at"]
    changed = {k for k, (a, b) in enumerate(zip(source, out)) if a != b}
    assert len(source) == len(out) and changed == {rows[r] for r in np.flatnonzero(removed.any(axis=1))}
    filled = formats.read(repaired / name).values
    assert not np.isnan(filled[removed]).any()
    # the channels' PCHIP fills are no worse than the straight line across each gap
    damaged = np.where(removed, np.nan, truth)
    frames_ = np.arange(len(truth))
    line = np.column_stack([np.interp(frames_, frames_[~np.isnan(c)], c[~np.isnan(c)]) for c in damaged.T])
    assert np.sqrt(np.mean((filled - truth)[removed] ** 2)) <= 1.1 * np.sqrt(np.mean((line - truth)[removed] ** 2))


def test_opensim_mot_marker_columns_are_filled_as_markers(tmp_path):
    """The IK .mot's 42 `*_tx/ty/tz` points (41 markers and the pelvis origin, in metres) are
    fitted as markers, apart from its 38 coordinates: far better than a spline through each
    column, observed cells unchanged, and the estimate given per unit, never m and deg added."""
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    from scipy.interpolate import PchipInterpolator
    name = "opensim-core_subject01_walk1_ik.mot"
    src = shared(f"formats/opensim-mot-sto/{name}")
    rec = formats.read(src)
    assert len(rec.marker_columns) == 42 and rec.marker_columns["R.ASIS"] == tuple(rec.labels.index(f"R.ASIS_t{a}")
                                                                                  for a in "xyz")
    said = json.loads(run_cli("info", src, "--json").stdout)[0]
    assert (said["markers"], said["channels"], said["marker_units"]) == (42, 38, "m")
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.4", "--units-frac", "0.3").returncode == 0
    done = run_cli("repair", masked / name, "-o", repaired, "--no-plots")
    assert done.returncode == 0, done.stderr
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    out = formats.read(repaired / name).values
    assert np.array_equal(out[~removed], truth[~removed]) and not np.isnan(out).any()
    points = np.array([c for xyz in rec.marker_columns.values() for c in xyz])
    hit = removed[:, points]
    assert hit.sum() > 500  # markers were damaged, whole (a marker's XYZ go missing together)
    frames = np.arange(len(truth))
    spline = out.copy()
    for c in points[removed[:, points].any(axis=0)]:
        known = ~removed[:, c]
        spline[~known, c] = PchipInterpolator(frames[known], truth[known, c])(frames[~known])
    error = {k: 1000 * np.sqrt(np.mean((v[:, points] - truth[:, points])[hit] ** 2)) for k, v in
             (("markers", out), ("spline", spline))}
    assert error["markers"] < 0.3 * error["spline"], error  # 3.6 mm against 24.5 measured
    check = json.loads((repaired / "report.json").read_text())["files"][0]["validation"]
    assert check["rmse"] is None and set(check["by_units"]) == {"m", "deg"}
    assert done.stdout.strip().endswith(" deg") and " m; " in done.stdout


@pytest.mark.parametrize("name, frames, markers, units, untracked", [
    ("gliderstudio_V4_throw_003.csv", 354, 5, "mm", 86), ("hmv-s16_sample_optitrack_take.csv", 250, 12, "m", 0)])
def test_motive_csv_fills_markers_and_keeps_rigid_bodies(tmp_path, name, frames, markers, units, untracked):
    """Both Motive 1.2x layouts: labelled, rigid-body and unlabelled markers read (the poses and
    quality columns kept), an untracked rigid body noted, and a masked copy repaired with only its
    gap cells changed, the rigid-body columns byte-identical."""
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    src = shared(f"formats/optitrack-csv/{name}")
    rec = formats.read(src)
    assert (rec.format, rec.frames, len(rec.names), rec.units, rec.rate) == ("motive", frames, markers, units, 120.0)
    notes = " ".join(rec.source["header_notes"])
    assert (f"untracked (identity at the origin) in {untracked} of" in notes) == bool(untracked)
    formats.write(rec, tmp_path / name)
    assert (tmp_path / name).read_bytes() == src.read_bytes()
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.2", "--seed", "3").returncode == 0
    done = run_cli("repair", masked / name, "-o", repaired, "--no-plots", "--no-validate")
    assert done.returncode == 0, done.stderr
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    columns = set(rec.source["columns"].tolist())
    before = [line.split(",") for line in (masked / name).read_text().splitlines()]
    after = [line.split(",") for line in (repaired / name).read_text().splitlines()]
    assert len(before) == len(after)
    changed = {(i, c) for i, (a, b) in enumerate(zip(before, after)) for c in range(len(a)) if a[c] != b[c]}
    rows = rec.source["rows_at"]
    out = formats.read(repaired / name).values
    # the removed values and the file's own gaps (but markers never seen: those stay empty)
    filled = np.isnan(formats.read(masked / name).values) & ~np.isnan(out)
    gaps = {(rows[r], int(rec.source["columns"][c])) for r, c in zip(*np.nonzero(filled))}
    assert changed == gaps and all(c in columns for _, c in changed)
    assert not np.isnan(out[removed]).any() and removed.sum() > 100
    frames_ = np.arange(frames)  # the fill is no worse than a straight line across each gap
    damaged = np.where(removed, np.nan, truth)
    line = np.column_stack([np.interp(frames_, frames_[~np.isnan(c)], c[~np.isnan(c)]) if (~np.isnan(c)).sum() > 1
                            else c for c in damaged.T])
    assert np.sqrt(np.mean((out - truth)[removed] ** 2)) <= np.sqrt(np.nanmean((line - truth)[removed] ** 2))


def test_units_fits_in_mm_whatever_the_files_units(tmp_path):
    """The same trial in m and in mm gets the same fills (the methods work in mm: PMM's 200-mm
    weight scale put the metres fills up to 24 mm off before); --units says what a plain CSV is
    in, a file that states its units keeps them, and info says when a file does not say."""
    import dataclasses
    from conftest import run_cli
    from mocapfill import methods, pipeline
    mm = formats.read(fixture("gait-header.csv"))
    assert mm.units == "mm" and any("does not state its units" in n for n in mm.source["header_notes"])
    metres = dataclasses.replace(mm, values=mm.values / 1000, original=mm.original / 1000, units="m")
    unstated = dataclasses.replace(metres, units="mm")  # the same metres, taken for mm as before
    gaps = np.isnan(mm.values)
    for name in ("pmm", "local"):
        fills = [pipeline.complete([r], [r.values], methods.get(name)(), np.random.default_rng(0),
                                   pipeline.Processing()).values[0] for r in (mm, metres, unstated)]
        apart = [np.abs(f[gaps] * 1000 - fills[0][gaps]).max() for f in fills[1:]]
        assert np.array_equal(fills[1][~gaps], metres.values[~gaps])  # observed values untouched
        assert apart[0] < 1e-6 and apart[1] > 10.0, (name, apart)
    lines = fixture("gait-header.csv").read_text().splitlines()
    scaled = [lines[0]] + [",".join([row.split(",")[0]] + [f"{float(x) / 1000:.6f}" if x else x
                                                           for x in row.split(",")[1:]]) for row in lines[1:]]
    (tmp_path / "walk.csv").write_text("\n".join(scaled) + "\n")
    said = run_cli("info", tmp_path / "walk.csv", "--units", "m", "--json")
    assert said.returncode == 0 and json.loads(said.stdout)[0]["units"] == "m" and "notes" not in json.loads(said.stdout)[0]
    done = run_cli("repair", tmp_path / "walk.csv", "-o", tmp_path / "out", "--units", "m", "--no-plots")
    assert done.returncode == 0 and done.stdout.strip().endswith(" m")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["files"][0]["validation"]["units"] == "m"
    stated = run_cli("info", fixture("hdm_mm_200.c3d"), "--units", "m", "--json")
    assert json.loads(stated.stdout)[0]["units"] == "mm"  # the file says mm


def test_amc_joint_positions_equal_the_hdm05_c3d_on_every_clip():
    """Forward kinematics of every HDM05 cut clip's ASF/AMC gives the 31 joint positions of its
    C3D (computed independently, data README) within 1 mm, bones in the same order."""
    from conftest import shared
    folder = shared("hdm05-cuts")
    worst, clips = 0.0, sorted(folder.glob("*.c3d"))
    assert len(clips) == 188
    for clip in clips:
        positions = formats.read(folder / "amc" / f"{clip.stem}.amc", amc="positions")
        truth = formats.read(clip)
        assert positions.names == truth.names and positions.units == "mm" and positions.rate == 120.0
        worst = max(worst, float(np.abs(positions.values - truth.values).max()))
    assert worst < 1.0, worst


def test_amc_angles_round_trip_repair_and_messages(tmp_path):
    """The CMU clip (CRLF, a comment inserted, 3-digit exponents, trailing spaces) reads as its dof
    channels and writes back byte for byte; a masked copy repairs with only its gap tokens
    changed; the skeleton is found by name; positions are not written back."""
    import shutil
    from conftest import run_cli, shared
    from mocapfill.damage import read_truth
    folder = tmp_path / "clips"
    folder.mkdir()
    for name in ("fairmotion_11.asf", "fairmotion_11_01.amc"):
        shutil.copyfile(shared(f"formats/asf-amc/{name}"), folder / name)
    src = folder / "fairmotion_11_01.amc"
    rec = formats.read(src)
    assert (rec.format, rec.kind, rec.frames, rec.units, rec.rate) == ("amc", "channels", 597, "deg", 120.0)
    assert rec.labels[:7] == ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz", "lowerback.rx"]
    formats.write(rec, tmp_path / "same.amc")
    assert (tmp_path / "same.amc").read_bytes() == src.read_bytes()
    masked, repaired = tmp_path / "masked", tmp_path / "repaired"
    assert run_cli("mask", src, "-o", masked, "--ratio", "0.2", "--unit", "channel", "--units-frac", "0.2",
                   "--seed", "4").returncode == 0
    assert (masked / "fairmotion_11.asf").read_bytes() == (folder / "fairmotion_11.asf").read_bytes()  # beside it
    done = run_cli("repair", masked / src.name, "-o", repaired, "--no-plots", "--no-validate")
    assert done.returncode == 0, done.stderr
    truth, removed = read_truth(masked / f"{src.stem}.truth.h5")
    before, after = src.read_bytes().split(b"\r\n"), (repaired / src.name).read_bytes().split(b"\r\n")
    changed = {k for k, (a, b) in enumerate(zip(before, after)) if a != b}
    lines = {int(rec.source["where"][r, 0, c]) for r, c in zip(*np.nonzero(removed))}
    assert len(before) == len(after) and changed == lines
    out = formats.read(repaired / src.name).values
    assert not np.isnan(out[removed]).any()
    # positions: bones in breadth-first order, and never written into an AMC
    positions = formats.read(src, amc="positions")
    assert positions.kind == "markers" and positions.names[:4] == ["root", "lhipjoint", "rhipjoint", "lowerback"]
    with pytest.raises(InputError, match="cannot be written back"):
        formats.write(positions, tmp_path / "p.amc")
    (folder / "other.asf").write_bytes((folder / "fairmotion_11.asf").read_bytes())
    assert formats.read(src).source["skeleton"].endswith("fairmotion_11.asf")  # the longest prefix wins
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copyfile(src, lonely / "walk.amc")
    with pytest.raises(InputError, match="needs its ASF skeleton beside it"):
        formats.read(lonely / "walk.amc")
