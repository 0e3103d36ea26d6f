"""The archive tool's promises (issue: "an archive tool people can leave running"), case by case
A-L: nothing is written outside the output folder, a batch never stops at a bad file, real-data
oddities are read right or refused with one line, C3D writes touch only point words, reruns are
byte-identical, names never collide, blocked or full targets fail cleanly, one run per folder,
and absurd rates are refused. Every case is built here from a fixture."""
import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from mocapfill import formats
from mocapfill.formats import hdf5

from conftest import fixture, run_cli, shared


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def one_line(result, name):
    """Exit 2, a single 'mocapfill: ...' line on stderr naming `name`, no traceback or warning text."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert len(lines) == 1 and lines[0].startswith("mocapfill: ") and name in lines[0], lines
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr
    return lines[0]


def nothing_in(folder):
    return not Path(folder).exists() or not any(Path(folder).iterdir())


def damaged_copy(src, dest, seed=0, markers=6, length=30):
    """A copy of a C3D fixture with a few marker gaps (written by mocapfill, so only points change)."""
    rec = formats.read(src)
    values = rec.values.copy()
    rng = np.random.default_rng(seed)
    for m in rng.choice(len(rec.labels), size=markers, replace=False):
        a = int(rng.integers(1, rec.frames - length - 1))
        values[a:a + length, 3 * m:3 * m + 3] = np.nan
    formats.write(rec.with_values(values), dest)
    return Path(dest)


# --- A. HDF5 objects stored outside the file ------------------------------------------------------

def _original_h5(folder):
    rec = formats.read(fixture("hdm_mm_200.c3d"))
    values = rec.values[:60].copy()
    values[10:20, 0:3] = np.nan
    path = folder / "original.h5"
    hdf5.save(path, values, rec.labels, rec.rate, rec.units, rec.kind)
    return path, values, rec


def _linked_trials(folder):
    """trial files whose /values is an external link, a virtual dataset, external raw storage."""
    original, values, rec = _original_h5(folder)
    trials = {}
    link = folder / "link.h5"
    hdf5.save(link, values, rec.labels, rec.rate, rec.units, rec.kind)
    with h5py.File(link, "r+") as f:
        del f["values"]
        f["values"] = h5py.ExternalLink("original.h5", "/values")
    trials["external link"] = link
    virtual = folder / "virtual.h5"
    hdf5.save(virtual, values, rec.labels, rec.rate, rec.units, rec.kind)
    with h5py.File(virtual, "r+") as f:
        del f["values"]
        layout = h5py.VirtualLayout(shape=values.shape, dtype="f8")
        layout[...] = h5py.VirtualSource(str(original), "values", shape=values.shape)
        f.create_virtual_dataset("values", layout, fillvalue=np.nan)
    trials["virtual dataset"] = virtual
    raw = folder / "raw.bin"
    raw.write_bytes(values.astype("<f8").tobytes())
    external = folder / "external.h5"
    hdf5.save(external, values, rec.labels, rec.rate, rec.units, rec.kind)
    with h5py.File(external, "r+") as f:
        del f["values"]
        f.create_dataset("values", shape=values.shape, dtype="<f8", external=[(str(raw), 0, raw.stat().st_size)])
    trials["external raw storage"] = external
    return trials, [original, raw]


@pytest.mark.parametrize("kind", ["external link", "virtual dataset", "external raw storage"])
def test_hdf5_data_stored_outside_the_file_is_refused_and_never_written_through(tmp_path, kind):
    trials, others = _linked_trials(tmp_path)
    trial = trials[kind]
    before = {p: digest(p) for p in [trial, *others]}
    with h5py.File(trial, "r") as f:  # the case is what it says: h5py reads the other file's values
        assert np.isnan(f["values"][()]).sum() == 30
    assert one_line(run_cli("info", trial), trial.name)
    for command in (["repair"], ["mask", "--ratio", "0.5"]):
        out = tmp_path / f"out-{command[0]}"
        line = one_line(run_cli(*command, trial, "-o", out), trial.name)
        assert "stored in the file itself" in line
        assert nothing_in(out)
    assert {p: digest(p) for p in before} == before  # neither the trial nor the file it names changed


def test_hdf5_outputs_are_new_files_that_keep_the_source_layout(tmp_path):
    original, values, rec = _original_h5(tmp_path)
    with h5py.File(original, "r+") as f:
        f.create_dataset("notes", data=np.arange(5))
        f.attrs["operator"] = "lab A"
    before = digest(original)
    r = run_cli("repair", original, "-o", tmp_path / "out", "--no-plots")
    assert r.returncode == 0, r.stderr
    assert digest(original) == before
    with h5py.File(tmp_path / "out" / "original.h5", "r") as f:
        links = []
        f.visititems_links(lambda name, link: links.append(type(link).__name__))
        assert set(links) == {"HardLink"} and not f["values"].is_virtual and not f["values"].external
        assert list(f["notes"][()]) == [0, 1, 2, 3, 4] and f.attrs["operator"] == "lab A"
        repaired = f["values"][()]
    seen = ~np.isnan(values)
    assert np.array_equal(repaired[seen], values[seen]) and np.isfinite(repaired).all()


# --- B. one bad file never stops the batch -------------------------------------------------------

def test_a_batch_goes_on_past_an_all_missing_file_and_a_failing_fit(tmp_path, monkeypatch):
    from mocapfill import repair
    good = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "good.c3d")
    allmissing = tmp_path / "allmissing.csv"
    allmissing.write_text("\n".join(",".join(["NaN"] * 9) for _ in range(20)) + "\n")
    other = tmp_path / "other.csv"
    shutil.copyfile(fixture("gait-raw.csv"), other)
    crash = tmp_path / "crash.c3d"
    damaged_copy(fixture("hdm_mm_200.c3d"), crash)
    real = repair._fit_group

    def flaky(recordings, *args):  # a bug in a method, on one file only
        if recordings[0].path.endswith("crash.c3d"):
            raise ValueError("need at least one array to concatenate")
        return real(recordings, *args)

    monkeypatch.setattr(repair, "_fit_group", flaky)
    out = tmp_path / "out"
    report = repair.run([str(good), str(allmissing), str(crash), str(other)], out,
                        repair.RepairOptions(rate=100.0, plots=False))
    status = {Path(f["input"]).name: f for f in report["files"]}
    assert status["good.c3d"]["status"] == "ok" and status["other.csv"]["status"] == "ok"
    assert status["other.csv"]["filled"] > 0 and status["good.c3d"]["filled"] > 0
    assert status["allmissing.csv"]["status"] == "ok" and status["allmissing.csv"]["filled"] == 0
    assert "nothing is observed" in status["allmissing.csv"]["note"]
    assert (out / "allmissing.csv").read_bytes() == allmissing.read_bytes()  # reported, written unchanged
    assert status["crash.c3d"]["status"] == "failed"
    assert "crash.c3d" in status["crash.c3d"]["error"] and "internal error (ValueError" in status["crash.c3d"]["error"]
    assert not (out / "crash.c3d").exists()
    written = json.loads((out / "report.json").read_text())
    assert written["succeeded"] == 3 and written["failed"] == 1


def test_the_command_exits_1_and_names_the_failed_file(tmp_path):
    good = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "good.c3d")
    allmissing = tmp_path / "allmissing.csv"
    allmissing.write_text("\n".join(",".join([""] * 9) for _ in range(20)) + "\n")
    bad = tmp_path / "bad.csv"
    bad.write_text("Time,A_X,A_Y,B_X,B_Y,C_X,C_Y\n0,1,2,3,4,5,6\n0.01,1,2,3,4,5,6\n")
    other = tmp_path / "other.csv"
    shutil.copyfile(fixture("gait-raw.csv"), other)
    r = run_cli("repair", good, allmissing, bad, other, "-o", tmp_path / "out", "--rate", "100", "--no-plots")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert [line for line in r.stderr.splitlines() if line.strip()] == [next(
        line for line in r.stderr.splitlines() if "bad.csv" in line)]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [f["status"] for f in report["files"]] == ["ok", "ok", "failed", "ok"]
    assert (tmp_path / "out" / "other.csv").exists() and (tmp_path / "out" / "good.c3d").exists()


# --- C, D, E. real-data oddities ------------------------------------------------------------------

def _nul_padded(src, dest):
    """The C3D with the space padding of every POINT label replaced by NUL bytes."""
    rec = formats.read(src)
    data = bytearray(Path(src).read_bytes())
    params = slice(512, rec.source["start"])
    section = bytes(data[params])
    width = 32
    for label in rec.labels:
        padded = label.ljust(width).encode()
        at = section.find(padded)
        assert at >= 0, label
        section = section[:at] + label.encode() + b"\x00" * (width - len(label)) + section[at + width:]
    data[params] = section
    Path(dest).write_bytes(bytes(data))
    return Path(dest)


def test_nul_padded_c3d_labels_read_mask_and_repair(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    src = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "spaces.c3d")
    trial = _nul_padded(src, tmp_path / "nul.c3d")
    assert b"LRFHD\x00\x00" in trial.read_bytes()
    assert formats.read(trial).labels == formats.read(src).labels
    for command in (["repair", "--no-plots"], ["mask", "--ratio", "0.3"]):
        r = run_cli(*command, trial, "-o", tmp_path / command[0])
        assert r.returncode == 0, r.stderr
    repaired = tmp_path / "repair" / "nul.c3d"
    reference = run_cli("repair", "--no-plots", src, "-o", tmp_path / "ref")
    assert reference.returncode == 0
    assert np.array_equal(formats.read(repaired).values, formats.read(tmp_path / "ref" / "spaces.c3d").values)
    assert ezc3d.c3d(str(repaired))["parameters"]["POINT"]["LABELS"]["value"][0].strip("\x00 ") == "LRFHD"
    truth = formats.read(tmp_path / "mask" / "nul.truth.h5")
    assert truth.labels == formats.read(src).labels


def test_a_short_complete_clip_is_nothing_to_fill_not_an_error(tmp_path):
    clip = tmp_path / "short.csv"
    clip.write_text("\n".join(",".join(f"{10 * r + c:.1f}" for c in range(9)) for r in range(5)) + "\n")
    r = run_cli("repair", clip, "-o", tmp_path / "out", "--rate", "100")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "short.csv").read_bytes() == clip.read_bytes()
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["files"][0]["filled"] == 0 and report["files"][0]["status"] == "ok"


def test_a_trailing_delimiter_is_not_a_time_column(tmp_path):
    plain = tmp_path / "plain.csv"
    shutil.copyfile(fixture("gait-raw.csv"), plain)
    trailing = tmp_path / "trailing.csv"
    trailing.write_text("".join(line.rstrip("\n") + ",\n" for line in plain.read_text().splitlines(True)))
    a, b = formats.read(plain, rate=100.0), formats.read(trailing, rate=100.0)
    assert b.labels == a.labels and b.rate == 100.0
    assert np.array_equal(a.values, b.values, equal_nan=True)
    for path in (plain, trailing):
        r = run_cli("repair", path, "-o", tmp_path / path.stem, "--rate", "100", "--no-plots")
        assert r.returncode == 0, r.stderr
    fixed_a = formats.read(tmp_path / "plain" / "plain.csv", rate=100.0).values
    written = tmp_path / "trailing" / "trailing.csv"
    assert np.array_equal(formats.read(written, rate=100.0).values, fixed_a)
    assert all(line.endswith(",") for line in written.read_text().splitlines())
    # the same with a header: its last cell is empty too
    header = tmp_path / "header.csv"
    header.write_text("".join(line.rstrip("\n") + ",\n" for line in fixture("gait-header.csv").read_text().splitlines(True)))
    assert formats.read(header).labels == formats.read(fixture("gait-header.csv")).labels


@pytest.mark.parametrize("header", ["Time,A_X,A_Y,B_X,B_Y,C_X,C_Y", "A_X,B_Y,C_Z", "X,Y,Z,Q,R,S"])
def test_a_header_whose_axes_are_not_xyz_triples_is_refused(tmp_path, header):
    path = tmp_path / "odd.csv"
    width = len(header.split(","))
    path.write_text(header + "\n" + "\n".join(",".join(str(r + c) for c in range(width)) for r in range(4)) + "\n")
    for command in (["info"], ["repair", "-o", tmp_path / "out", "--rate", "100"]):
        line = one_line(run_cli(*command, path), "odd.csv")
        assert "not one marker's X, Y and Z" in line
    assert nothing_in(tmp_path / "out")


def test_headers_in_the_accepted_shapes_name_their_markers(tmp_path):
    for header, names in (("LASI_X,LASI_Y,LASI_Z,RASI X,RASI Y,RASI Z", ["LASI", "RASI"]),
                          ("X_LASI,Y_LASI,Z_LASI,LASIx,LASIy,LASIz", ["LASI", "LASI.2"]),
                          ("LASI,,,RASI,RASI,RASI", ["LASI", "RASI"])):
        path = tmp_path / "ok.csv"
        path.write_text(header + "\n1,2,3,4,5,6\n2,3,4,5,6,7\n")
        assert formats.read(path).labels == names


# --- F. C3D sections that overlap; writes that touch only point words ------------------------------

def test_a_c3d_whose_data_overlaps_its_parameters_is_refused(tmp_path):
    data = bytearray(fixture("rolling_200.c3d").read_bytes())
    data[16:18] = struct.pack("<H", 2)  # header word 9: the data section starts at block 2
    trial = tmp_path / "overlap.c3d"
    trial.write_bytes(bytes(data))
    before = digest(trial)
    line = one_line(run_cli("info", trial), "overlap.c3d")
    assert "overlaps the parameter section" in line
    for command in (["repair"], ["mask", "--ratio", "0.5"]):
        one_line(run_cli(*command, trial, "-o", tmp_path / command[0]), "overlap.c3d")
        assert nothing_in(tmp_path / command[0])
    assert digest(trial) == before


def test_a_repaired_c3d_differs_only_in_the_point_words_of_missing_points(tmp_path):
    src = fixture("rolling_200.c3d")  # real occlusions
    rec = formats.read(src)
    r = run_cli("repair", src, "-o", tmp_path / "out", "--no-plots")
    assert r.returncode == 0, r.stderr
    a = np.frombuffer(src.read_bytes(), np.uint8)
    b = np.frombuffer((tmp_path / "out" / "rolling_200.c3d").read_bytes(), np.uint8)
    assert a.size == b.size
    lay = rec.source
    item = lay["dtype"].itemsize
    missing = np.isnan(rec.values.reshape(rec.frames, -1, 3)).any(axis=2)
    allowed = np.zeros(a.size, bool)
    frames, points = np.nonzero(missing)
    offsets = lay["start"] + (frames * lay["frame_words"] + 4 * points) * item
    allowed[(offsets[:, None] + np.arange(4 * item)).ravel()] = True
    changed = a != b
    assert changed.any() and not (changed & ~allowed).any()


# --- G. reruns and --skip-existing are byte-identical -------------------------------------------------

def test_skip_existing_after_a_deleted_output_gives_identical_bytes_and_refuses_foreign_outputs(tmp_path):
    one = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "one.c3d", seed=1)
    two = damaged_copy(fixture("hdm_mm_200.c3d"), tmp_path / "two.c3d", seed=2)
    out = tmp_path / "out"
    assert run_cli("repair", one, two, "-o", out).returncode == 0
    first = {p.name: digest(p) for p in out.iterdir() if p.is_file() and not p.name.startswith("report")}
    (out / "two.c3d").unlink()  # the one-task rerun gets the BLAS threads the two-task run had
    again = run_cli("repair", one, two, "-o", out, "--skip-existing")
    assert again.returncode == 0, again.stderr
    assert {p: digest(out / p) for p in first} == first
    report = json.loads((out / "report.json").read_text())
    assert "kept from an earlier run" in report["files"][0]["note"]
    assert report["files"][0]["digest"]["input"] == digest(one)
    # an output that belongs to another recording is recomputed, not reported as kept
    shutil.copyfile(out / "one.c3d", tmp_path / "saved.c3d")
    shutil.copyfile(fixture("rolling_200.c3d"), out / "one.c3d")
    third = run_cli("repair", one, two, "-o", out, "--skip-existing")
    assert third.returncode == 0, third.stderr
    assert digest(out / "one.c3d") == digest(tmp_path / "saved.c3d")
    report = json.loads((out / "report.json").read_text())
    assert "recomputed" in report["files"][0]["note"] and report["files"][0]["filled"] > 0
    # and so is one made with other options
    fourth = run_cli("repair", one, "-o", out, "--skip-existing", "--method", "spline")
    assert "recomputed" in json.loads((out / "report.json").read_text())["files"][0]["note"]
    assert fourth.returncode == 0 and digest(out / "one.c3d") != digest(tmp_path / "saved.c3d")


def test_a_file_gets_the_same_bytes_alone_and_in_any_batch(tmp_path):
    one = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "one.c3d", seed=1)
    two = damaged_copy(fixture("hdm_mm_200.c3d"), tmp_path / "two.c3d", seed=2)
    alone = run_cli("repair", one, "-o", tmp_path / "alone", "--no-plots")
    batch = run_cli("repair", two, one, "-o", tmp_path / "batch", "--no-plots", "--jobs", "2")
    assert alone.returncode == 0 and batch.returncode == 0
    for name in ("one.c3d", "one.uncertainty.h5"):
        a, b = (formats.read(tmp_path / d / name).values for d in ("alone", "batch"))
        assert np.array_equal(a, b, equal_nan=True), name
    assert digest(tmp_path / "alone" / "one.c3d") == digest(tmp_path / "batch" / "one.c3d")


# --- H. output names never collide -------------------------------------------------------------------

def test_same_stem_different_formats_get_separate_side_files(tmp_path):
    walk_c3d = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "walk.c3d")
    walk_csv = tmp_path / "walk.csv"
    shutil.copyfile(fixture("gait-raw.csv"), walk_csv)
    masked = tmp_path / "masked"
    r = run_cli("mask", fixture("hdm_mm_200.c3d"), fixture("gait-header.csv"), "-o", masked, "--ratio", "0.3")
    assert r.returncode == 0
    shutil.copyfile(fixture("hdm_mm_200.c3d"), tmp_path / "g.c3d")
    shutil.copyfile(fixture("gait-header.csv"), tmp_path / "g.csv")
    r = run_cli("mask", tmp_path / "g.c3d", tmp_path / "g.csv", "-o", tmp_path / "m2", "--ratio", "0.3")
    assert r.returncode == 0, r.stderr
    truths = re.findall(r"truth in (\S+)", r.stdout)
    assert len(set(truths)) == 2
    for line, truth in zip(r.stdout.splitlines(), truths):
        source = line.split(" -> ")[0]
        assert formats.read(truth).values.shape == formats.read(source).values.shape
    r = run_cli("repair", walk_c3d, walk_csv, "-o", tmp_path / "out", "--rate", "100")
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    sides = [f[k] for f in report["files"] for k in ("output", "uncertainty", "plot")]
    assert len(set(sides)) == 6 and all(Path(p).exists() for p in sides)
    assert formats.read(report["files"][1]["uncertainty"]).values.shape == formats.read(walk_csv, rate=100).values.shape


def test_the_same_input_given_twice_is_one_input(tmp_path):
    trial = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "t.c3d")
    r = run_cli("repair", trial, trial, str(trial).replace("/t.c3d", "/./t.c3d"), "-o", tmp_path / "out",
                "--no-plots")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if not p.name.startswith(".")) == \
        ["report.json", "report.md", "t.c3d", "t.uncertainty.h5"]
    assert len(json.loads((tmp_path / "out" / "report.json").read_text())["files"]) == 1


# --- I. targets that are directories, unwritable folders ----------------------------------------------

def test_an_output_or_side_file_that_is_a_directory_fails_that_file_only(tmp_path):
    a = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "a.c3d")
    b = damaged_copy(fixture("hdm_mm_200.c3d"), tmp_path / "b.c3d")
    out = tmp_path / "out"
    (out / "a.c3d").mkdir(parents=True)
    r = run_cli("repair", a, "-o", out)
    assert "a.c3d exists and is a directory" in one_line(r, "a.c3d")
    assert sorted(p.name for p in out.iterdir()) == ["a.c3d"]  # no side file, no report
    (out / "a.c3d").rmdir()
    (out / "a.png").mkdir()
    r = run_cli("repair", a, b, "-o", out)
    assert r.returncode == 1 and "a.png exists and is a directory" in r.stderr
    assert not (out / "a.c3d").exists() and not (out / "a.uncertainty.h5").exists()
    assert (out / "b.c3d").exists() and (out / "b.png").exists()
    assert json.loads((out / "report.json").read_text())["files"][0]["status"] == "failed"


def test_a_report_that_is_a_directory_stops_the_run_before_anything_is_written(tmp_path):
    a = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "a.c3d")
    out = tmp_path / "out"
    (out / "report.json").mkdir(parents=True)
    line = one_line(run_cli("repair", a, "-o", out), "report.json")
    assert "is a directory" in line
    assert sorted(p.name for p in out.iterdir()) == ["report.json"]


@contextlib.contextmanager
def read_only_folder(path):
    """A folder nothing can be written into, even by root: a read-only tmpfs where we may mount
    one, else a folder without write permission (enough for an ordinary user)."""
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(path)],
                             capture_output=True).returncode == 0
    if not mounted:
        path.chmod(0o555)
    try:
        yield path
    finally:
        if mounted:
            subprocess.run(["umount", str(path)], check=False)
        else:
            path.chmod(0o755)


def test_mask_and_repair_into_a_read_only_folder_fail_with_one_line(tmp_path, monkeypatch):
    with read_only_folder(tmp_path / "ro") as ro:
        try:
            (ro / "probe").write_text("x")
            writable = True  # root without the right to mount: read-only only by simulation below
        except OSError:
            writable = False
        if not writable:
            for command in (["mask", "--ratio", "0.5"], ["repair"]):
                line = one_line(run_cli(*command, fixture("hdm_mm_200.c3d"), "-o", ro), str(ro))
                assert "cannot write" in line
            assert not any(ro.iterdir())
            return
        (ro / "probe").unlink()
        from mocapfill import damage, errors, outputs, repair

        def refuse(path, *args, **kwargs):  # what open() says in a read-only folder
            raise PermissionError(13, "Permission denied", str(path))

        monkeypatch.setattr(outputs, "open", refuse, raising=False)  # the lock is the first write
        for run in (lambda: damage.run([str(fixture("hdm_mm_200.c3d"))], ro, damage.MaskOptions(ratio=0.5)),
                    lambda: repair.run([str(fixture("hdm_mm_200.c3d"))], ro, repair.RepairOptions())):
            with pytest.raises(errors.UsageError, match="cannot write in the output directory"):
                run()
        assert not any(ro.iterdir())


# --- J. a full disk ---------------------------------------------------------------------------------

# the command line with the disk "full" after `limit` files: every fsync past it fails with
# ENOSPC, as a full disk makes it fail (used where no small tmpfs can be mounted)
FULL_AFTER = """
import errno, os, sys
calls, real = [0], os.fsync
def fsync(fd):
    calls[0] += 1
    if calls[0] > int(os.environ["FULL_AFTER"]):
        raise OSError(errno.ENOSPC, "No space left on device")
    return real(fd)
os.fsync = fsync
from mocapfill.cli import main
sys.argv[0] = "mocapfill"
main()
"""


def test_a_full_disk_is_one_line_and_no_partial_file(tmp_path):
    """A real 400 KB tmpfs where this user may mount one; elsewhere the same commands with every
    write after the fourth failing as on a full disk."""
    folder = tmp_path / "small"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(folder)],
                             capture_output=True).returncode == 0
    env = dict(os.environ, FULL_AFTER="4")
    env.pop("MOCAPFILL_DEBUG", None)
    try:
        trials = [damaged_copy(fixture("rolling_200.c3d"), tmp_path / f"t{k}.c3d", seed=k) for k in range(3)]
        for command in (["repair"], ["mask", "--ratio", "0.5"]):
            out = folder / command[0]
            argv = [*command, *map(str, trials), "-o", str(out)]
            r = subprocess.run([sys.executable, "-m", "mocapfill.cli", *argv] if mounted else
                               [sys.executable, "-c", FULL_AFTER, *argv], capture_output=True, text=True, env=env)
            assert r.returncode in (1, 2), (r.returncode, r.stderr)
            assert "Traceback" not in r.stderr and r.returncode != 139
            lines = [line for line in r.stderr.splitlines() if line.strip()]
            assert lines and all(line.startswith("mocapfill: ") and "No space left on device" in line for line in lines)
            assert not list(out.rglob(".*.part"))
            for p in out.glob("*.c3d"):  # whatever was written is whole
                assert formats.read(p).frames == 200
            shutil.rmtree(out, ignore_errors=True)
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=False)


def test_disk_full_in_any_write(tmp_path, monkeypatch):
    """Every writer goes through formats.write_bytes: a full disk there fails that file only."""
    import os

    from mocapfill import repair
    a = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "a.c3d")
    b = damaged_copy(fixture("hdm_mm_200.c3d"), tmp_path / "b.c3d")
    real = os.fsync
    calls = []

    def full(fd):
        calls.append(fd)
        if len(calls) == 2:  # a's second file (its plot): the disk is full for a moment
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    monkeypatch.setattr(os, "fsync", full)
    report = repair.run([str(a), str(b)], tmp_path / "out", repair.RepairOptions())
    first, second = report["files"]
    assert first["status"] == "failed" and "a.png: cannot be written (No space left on device)" in first["error"]
    assert second["status"] == "ok"
    names = sorted(p.name for p in (tmp_path / "out").iterdir() if not p.name.startswith("."))
    assert names == ["b.c3d", "b.png", "b.uncertainty.h5", "report.json", "report.md"]  # nothing of a's left


# --- K. two runs into one folder ------------------------------------------------------------------

def test_a_second_run_into_a_busy_folder_is_refused_and_touches_nothing(tmp_path):
    from mocapfill.outputs import output_folder
    out = tmp_path / "out"
    trial = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "t.c3d")
    with output_folder(out):
        part = out / ".t.c3d.abc.part"  # the first run's file in progress
        part.write_bytes(b"half")
        for command in (["repair"], ["mask", "--ratio", "0.5"], ["benchmark", "--methods", "interp", "--ratios", "0.5",
                                                                 "--repetitions", "1"]):
            line = one_line(run_cli(*command, trial, "-o", out), str(out))
            assert "another mocapfill run" in line
        assert part.read_bytes() == b"half" and sorted(p.name for p in out.iterdir()) == [".mocapfill.lock", part.name]
    assert not (out / ".mocapfill.lock").exists()  # the lock goes with its run
    part.unlink()
    assert run_cli("repair", trial, "-o", out).returncode == 0


def test_two_real_runs_into_one_folder(tmp_path):
    trials = [damaged_copy(fixture("rolling_200.c3d"), tmp_path / f"t{k}.c3d", seed=k) for k in range(3)]
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "mocapfill.cli", "repair", *map(str, trials), "-o", str(out),
                              "--no-validate"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / ".mocapfill.lock").exists() and time.time() < deadline:
        time.sleep(0.01)
    second = run_cli("repair", *trials, "-o", out, "--no-validate")
    stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    assert "another mocapfill run" in one_line(second, str(out))
    assert len(list(out.glob("t*.png"))) == 3 and len(list(out.glob("t*.c3d"))) == 3


# --- L. extreme values --------------------------------------------------------------------------------

def test_absurd_rates_and_inconsistent_files_are_refused_with_one_line(tmp_path):
    bvh = fixture("mocapbank_120.bvh").read_text()
    cases = {}
    cases["tiny.bvh"] = re.sub(r"Frame Time:\s*\S+", "Frame Time: 5e-324", bvh)
    times = "\n".join(f"{k * 5e-324:.6g},1,2,3" for k in range(1, 6))
    cases["tiny-step.csv"] = "Time,A_X,A_Y,A_Z\n" + times + "\n"
    data = bytearray(fixture("rolling_200.c3d").read_bytes())
    rate = struct.pack("<f", 175.0)
    data[20:24] = struct.pack("<f", 1e-30)  # header words 11-12: the frame rate, and POINT:RATE
    at = data.index(rate, data.index(b"RATE", 512))
    data[at:at + 4] = struct.pack("<f", 1e-30)
    cases["slow.c3d"] = bytes(data)
    rec = formats.read(fixture("mocapbank_120.bvh"))
    channels = tmp_path / "channels.h5"
    hdf5.save(channels, rec.values[:10, :12], rec.labels[:12], 30.0, "bvh", "channels",
              joint_of_channel=[f"J{k}" for k in range(30)])
    empty = tmp_path / "empty.h5"
    hdf5.save(empty, np.zeros((0, 6)), ["A", "B"], 100.0, "mm", "markers")
    for name, content in cases.items():
        path = tmp_path / name
        (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    expected = {"tiny.bvh": "outside", "tiny-step.csv": "outside", "slow.c3d": "outside",
                "channels.h5": "names 30 joints for 12 channels", "empty.h5": "holds no frames"}
    for name, words in expected.items():
        path = tmp_path / name
        assert words in one_line(run_cli("info", path), name)
        for command in (["repair", "--method", "svt"], ["mask", "--ratio", "0.5"]):
            out = tmp_path / f"out-{name}-{command[0]}"
            assert words in one_line(run_cli(*command, path, "-o", out), name)
            assert nothing_in(out)
    assert "outside" in one_line(run_cli("info", fixture("gait-raw.csv"), "--rate", "1e9"), "--rate")


def test_a_fit_that_would_not_fit_in_memory_fails_that_file_with_one_line(tmp_path, monkeypatch):
    from mocapfill import pipeline, repair
    trial = damaged_copy(fixture("rolling_200.c3d"), tmp_path / "t.c3d")
    monkeypatch.setattr(pipeline, "available_memory", lambda: 2**20)
    report = repair.run([str(trial)], tmp_path / "out", repair.RepairOptions())
    error = report["files"][0]["error"]
    assert report["files"][0]["status"] == "failed" and "t.c3d" in error and "GiB available" in error
    assert nothing_in(tmp_path / "out")


# --- M. many markers: neighbourhoods, correct ------------------------------------------------------------

def test_a_trial_with_many_markers_is_filled_by_neighbourhoods_as_well_as_whole(monkeypatch):
    """Above WHOLE_TRIAL markers `local` fills neighbourhood by neighbourhood; on four bodies (four
    200-frame windows of a real trial side by side, 176 markers) its error stays within 1.5 times
    the whole-trial fill's."""
    from mocapfill import masking
    from mocapfill.methods import local
    base = formats.read(shared("HDM_mm_01-02_03_120.c3d")).values
    P = base.reshape(len(base), -1, 3)
    truth = np.concatenate([P[300 * k:300 * k + 200] + np.array([3000.0 * k, 0, 0]) for k in range(4)],
                           axis=1).reshape(200, -1)
    groups = [np.arange(3 * m, 3 * m + 3) for m in range(truth.shape[1] // 3)]
    removed = masking.removal_mask(truth, groups, 0.5, np.random.default_rng(0), units_frac=0.2)
    damaged = np.where(removed, np.nan, truth)
    parts = local.local_fill(damaged)
    monkeypatch.setattr(local, "WHOLE_TRIAL", 10**6)
    whole = local.local_fill(damaged)
    err = {name: np.sqrt(np.mean((r.values[removed] - truth[removed]) ** 2)) for name, r in
           (("parts", parts), ("whole", whole))}
    assert np.isfinite(parts.values).all() and np.array_equal(parts.values[~removed], truth[~removed])
    assert (parts.sd[removed] > 0).all() and (parts.sd[~removed] == 0).all()
    assert err["parts"] < 1.5 * err["whole"], err


# --- fills a user can trust (issue 21, the parts done so far) ----------------------------------------

def test_validate_never_changes_the_written_fills_on_a_real_trial(tmp_path):
    """03_rolling's real occlusions: --validate and --no-validate write the same bytes."""
    src = fixture("rolling_200.c3d")
    for flag in ("--validate", "--no-validate"):
        r = run_cli("repair", src, "-o", tmp_path / flag.strip("-"), flag, "--no-plots")
        assert r.returncode == 0, r.stderr
    assert digest(tmp_path / "validate" / "rolling_200.c3d") == digest(tmp_path / "no-validate" / "rolling_200.c3d")
    report = json.loads((tmp_path / "validate" / "report.json").read_text())
    assert report["files"][0]["validation"]["rmse"] > 0
    bins = report["files"][0]["bins"]  # per gap length: the file's gaps, their sd, the estimate
    assert sum(b["missing"] for b in bins.values()) == report["files"][0]["missing_before"]
    assert all(b["mean_sd"] > 0 for b in bins.values() if b["filled"])
    assert any(b["validation_rmse"] is not None for b in bins.values())


@pytest.mark.parametrize("method", ["local", "pmm", "kalman", "spline"])
def test_every_single_trial_method_gives_a_file_the_same_bytes_alone_and_in_a_batch(tmp_path, method):
    gait = tmp_path / "gait.csv"
    shutil.copyfile(fixture("gait-raw.csv"), gait)
    rolling = fixture("rolling_200.c3d")
    args = ["--method", method, "--rate", "100", "--no-plots"]
    assert run_cli("repair", gait, *args, "-o", tmp_path / "alone").returncode == 0
    assert run_cli("repair", rolling, gait, *args, "-o", tmp_path / "batch").returncode in (0, 1)
    assert digest(tmp_path / "alone" / "gait.csv") == digest(tmp_path / "batch" / "gait.csv")


def test_score_gives_the_rmse_over_the_removed_values_per_gap_length(tmp_path):
    from mocapfill.scoring import GAP_BINS
    r = run_cli("mask", fixture("hdm_mm_200.c3d"), "-o", tmp_path / "m", "--ratio", "0.4", "--units-frac", "0.3")
    assert r.returncode == 0, r.stderr
    assert run_cli("repair", tmp_path / "m" / "hdm_mm_200.c3d", "-o", tmp_path / "r", "--no-plots").returncode == 0
    with h5py.File(tmp_path / "m" / "hdm_mm_200.truth.h5") as f:
        truth, removed = f["values"][()], f["removed"][()]
    repaired = formats.read(tmp_path / "r" / "hdm_mm_200.c3d").values
    expected = np.sqrt(np.mean((repaired[removed] - truth[removed]) ** 2))
    out = run_cli("score", tmp_path / "m" / "hdm_mm_200.truth.h5", tmp_path / "r" / "hdm_mm_200.c3d",
                  tmp_path / "m" / "hdm_mm_200.c3d", "--json")
    assert out.returncode == 0, out.stderr
    files = json.loads(out.stdout)["files"]
    assert files[0]["rmse"] == pytest.approx(expected, rel=1e-12) and files[0]["values"] == int(removed.sum())
    assert files[1]["rmse"] is None and files[1]["unfilled"] == int(removed.sum())  # the damaged copy
    bins = files[0]["bins"]
    assert sum(b["values"] for b in bins.values()) == int(removed.sum()) and list(bins) == [b[0] for b in GAP_BINS]
    # a bin's RMSE is over the values of the gaps of that length: check one by hand
    marker = int(np.flatnonzero(removed.any(axis=0))[0]) // 3
    gap = removed[:, 3 * marker]
    start = int(np.flatnonzero(gap)[0])
    stop = start + int(np.argmin(gap[start:])) if not gap[start:].all() else len(gap)
    label = next(b[0] for b in GAP_BINS if stop - start >= b[1] and (b[2] is None or stop - start < b[2]))
    assert bins[label]["gaps"] >= 1 and bins[label]["values"] >= 3 * (stop - start)
    text = run_cli("score", tmp_path / "m" / "hdm_mm_200.truth.h5", tmp_path / "r" / "hdm_mm_200.c3d")
    assert text.returncode == 0 and f"RMSE {expected:.4g} mm" in text.stdout
    wrong = run_cli("score", tmp_path / "m" / "hdm_mm_200.truth.h5", fixture("gait-raw.csv"))
    assert "not a repair of that recording" in one_line(wrong, "gait-raw.csv")


def test_max_gap_and_ends_leave_those_gaps_as_the_source_had_them(tmp_path):
    from mocapfill.recording import runs_of_true
    src = fixture("rolling_200.c3d")
    rec = formats.read(src)
    r = run_cli("repair", src, "-o", tmp_path / "out", "--max-gap", "40", "--ends", "leave", "--no-plots")
    assert r.returncode == 0, r.stderr
    out = formats.read(tmp_path / "out" / "rolling_200.c3d")
    missing = np.isnan(rec.values).reshape(rec.frames, -1, 3).any(axis=2)
    left = np.isnan(out.values).reshape(rec.frames, -1, 3).any(axis=2)
    expected_left = np.zeros_like(missing)
    for m in range(missing.shape[1]):
        for a, b in runs_of_true(missing[:, m]):
            if a == 0 or b == rec.frames or b - a > 40:
                expected_left[a:b, m] = True
    assert np.array_equal(left, expected_left) and expected_left.any() and (missing & ~expected_left).any()
    # a point left missing keeps the source's bytes (its negative residual): only filled points changed
    lay = rec.source
    item = lay["dtype"].itemsize
    a = np.frombuffer(src.read_bytes(), np.uint8)
    b = np.frombuffer((tmp_path / "out" / "rolling_200.c3d").read_bytes(), np.uint8)
    frames, points = np.nonzero(expected_left)
    offsets = lay["start"] + (frames * lay["frame_words"] + 4 * points) * item
    words = (offsets[:, None] + np.arange(4 * item)).ravel()
    assert np.array_equal(a[words], b[words])
    entry = json.loads((tmp_path / "out" / "report.json").read_text())["files"][0]
    assert entry["limited"]["max_gap"] + entry["limited"]["ends"] == int(np.isnan(out.values).sum())
    assert "--max-gap 40" in entry["note"] and "--ends leave" in entry["note"]
    # in CSV, a cell left missing keeps its token
    gait = tmp_path / "gait.csv"
    shutil.copyfile(fixture("gait-raw.csv"), gait)
    r = run_cli("repair", gait, "-o", tmp_path / "g", "--rate", "100", "--max-gap", "0.1s", "--no-plots")
    assert r.returncode == 0, r.stderr
    before, after = gait.read_text().splitlines(), (tmp_path / "g" / "gait.csv").read_text().splitlines()
    kept = formats.read(tmp_path / "g" / "gait.csv", rate=100).values
    for row in np.flatnonzero(np.isnan(kept).any(axis=1)):
        cells_before, cells_after = before[row].split(","), after[row].split(",")
        for c in np.flatnonzero(np.isnan(kept[row])):
            assert cells_after[c] == cells_before[c]
    assert run_cli("repair", gait, "-o", tmp_path / "bad", "--max-gap", "-3").returncode == 2


def test_max_sd_with_the_default_method_leaves_exactly_the_uncertain_fills(tmp_path):
    src = fixture("rolling_200.c3d")
    assert run_cli("repair", src, "-o", tmp_path / "all", "--no-plots").returncode == 0
    sd = formats.read(tmp_path / "all" / "rolling_200.uncertainty.h5").values
    gaps = np.isnan(formats.read(src).values)
    limit = float(np.median(sd[gaps]))
    assert run_cli("repair", src, "-o", tmp_path / "cap", "--no-plots", "--max-sd", limit).returncode == 0
    capped = formats.read(tmp_path / "cap" / "rolling_200.c3d").values
    withheld = (gaps & (sd > limit)).reshape(len(sd), -1, 3).any(axis=2)
    assert withheld.any() and np.isnan(capped.reshape(len(sd), -1, 3)[withheld]).all()
    full = formats.read(tmp_path / "all" / "rolling_200.c3d").values
    keep = ~np.repeat(withheld, 3, axis=1)
    assert np.array_equal(capped[keep], full[keep], equal_nan=True)


def test_no_seams_at_the_ends_of_fills_on_real_gaps_and_masked_trials(tmp_path):
    """Every filled interior gap steps into and out of its fill by no more than the marker's
    largest observed frame-to-frame step (03_rolling's real occlusions; a masked HDM05 excerpt)."""
    from mocapfill.scoring import seam_ratios
    r = run_cli("mask", fixture("hdm_mm_200.c3d"), "-o", tmp_path / "m", "--ratio", "0.5", "--units-frac", "0.3",
                "--seed", "4")
    assert r.returncode == 0, r.stderr
    for src in (fixture("rolling_200.c3d"), tmp_path / "m" / "hdm_mm_200.c3d"):
        out = tmp_path / f"r-{src.stem}"
        assert run_cli("repair", src, "-o", out, "--no-plots").returncode == 0
        ratios = seam_ratios(formats.read(src).values, formats.read(out / src.name).values)
        assert ratios.size > 5 and ratios.max() <= 1.0, ratios.max()


def test_ease_seams_shifts_only_the_fills_that_step_too_far():
    from mocapfill.methods.local import ease_seams
    from mocapfill.scoring import seam_ratios
    t = np.arange(100, dtype=float)
    X = np.stack([t, np.sin(t / 10), np.zeros(100), t, t, t], axis=1)  # marker 0 moves 1 per frame
    X[95:, 0] += 1.0  # and once 2: its largest observed step
    truth = X[20:80, 0:3].copy()
    X[20:80, 0:3] = np.nan
    good = X.copy()
    good[20:80, 0:3] = truth
    jumped = good.copy()
    jumped[20:80, 2] += 5.0  # a fill 5 away from the data: a seam at both ends
    assert seam_ratios(X, jumped).max() > 2
    eased = ease_seams(X, jumped)
    assert seam_ratios(X, eased).max() <= 1.0
    assert np.abs(eased[45:55, 2] - 5.0).max() < 1e-12  # the middle of the fill is left alone
    assert np.abs(np.diff(eased[20:80, 2])).max() <= 0.5 + 1e-9  # the shift fades, a quarter of the largest step a frame
    assert np.array_equal(ease_seams(X, good), good)  # a fill within the bound is untouched


def test_a_bvh_gap_left_by_max_gap_keeps_its_nan_tokens_and_the_report_has_bins(tmp_path):
    lines = fixture("mocapbank_120.bvh").read_text().splitlines(True)
    at = next(k for k, line in enumerate(lines) if line.strip().lower().startswith("frame time")) + 1
    for k in range(at + 10, at + 40):  # the root's first channel, 30 frames: a long gap
        tokens = lines[k].split()
        tokens[0] = "nan"
        lines[k] = " ".join(tokens) + "\n"
    for k in range(at + 60, at + 64):  # and a short one on the second channel
        tokens = lines[k].split()
        tokens[1] = "nan"
        lines[k] = " ".join(tokens) + "\n"
    src = tmp_path / "gappy.bvh"
    src.write_text("".join(lines))
    r = run_cli("repair", src, "-o", tmp_path / "out", "--max-gap", "10", "--no-plots")
    assert r.returncode == 0, r.stderr
    out = (tmp_path / "out" / "gappy.bvh").read_text().splitlines()
    assert all(out[k].split()[0] == "nan" for k in range(at + 10, at + 40))
    assert all(out[k].split()[1] != "nan" for k in range(at + 60, at + 64))
    entry = json.loads((tmp_path / "out" / "report.json").read_text())["files"][0]
    assert entry["limited"]["max_gap"] == 30 and entry["filled"] == 4
    bins = entry["bins"]
    assert list(bins) == ["<10", "10-49", "50-199", "200+"]
    # (BVH joint channels get a spline from `local`, which has no sd)
    assert bins["<10"]["missing"] == 4 and bins["<10"]["filled"] == 4 and bins["<10"]["mean_sd"] is None
    assert bins["10-49"]["missing"] == 30 and bins["10-49"]["filled"] == 0 and bins["10-49"]["gaps"] == 1
    assert "Gaps by length" in (tmp_path / "out" / "report.md").read_text()


def test_side_by_side_calls_of_one_run_share_a_pair_of_workers(monkeypatch):
    """Within map_tasks' in-process run, side_by_side starts its two worker processes once (a
    --cycles repair asks for two to four pairs a group); they end with the run."""
    from mocapfill import parallel
    monkeypatch.setattr(parallel, "task_has_cores", lambda: True)

    def task():
        return [set(parallel.side_by_side(os.getpid, [()] * 4)) for _ in range(3)]
    calls = parallel.map_tasks(task, [()])[0]
    workers = set().union(*calls)
    assert 1 <= len(workers) <= 2 and os.getpid() not in workers
    assert parallel._pair["pool"] is None and not parallel._pair["open"]
    # outside a run, each call has its own pair
    assert os.getpid() not in parallel.side_by_side(os.getpid, [()] * 2)
    assert parallel._pair["pool"] is None
