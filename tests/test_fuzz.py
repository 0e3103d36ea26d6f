"""Hostile and broken inputs: a deterministic corpus of at least 200 mutations per format, made
from the real fixtures, plus hypothesis-driven fuzzing of each reader.

Every input must either read into a consistent Recording (many mutations, such as a flipped digit,
leave a valid file) or raise InputError with a one-line message naming the file; nothing else may
be raised, no case may take more than a few seconds, and none may allocate more than a small
multiple of the file's size. Cases that cannot be valid (truncations, counts past the end of the
file, broken structure) must raise InputError.
"""
import re
import signal
import struct
import tracemalloc

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapfill import formats
from mocapfill.errors import InputError

from conftest import fixture

SECONDS = 5
MEMORY_FACTOR = 20
MEMORY_SLACK = 8 * 2**20


# ---------------------------------------------------------------- corpus makers

def _flip(data: bytes, positions, rng) -> bytes:
    b = bytearray(data)
    for p in positions:
        b[p] ^= int(rng.integers(1, 256))
    return bytes(b)


def c3d_corpus():
    """(name, bytes, must_fail) for C3D: truncations at every section boundary and at random
    offsets, flipped header and parameter bytes, bad processor types, huge and negative counts,
    blocks past the end, non-UTF-8 labels."""
    rng = np.random.default_rng(2024)
    cases = []
    for src in ("hdm_mm_200.c3d", "int_analog.c3d"):
        data = fixture(src).read_bytes()
        param_block = data[0]
        param_start = 512 * (param_block - 1)
        n_blocks = data[param_start + 2]
        data_start = 512 * (struct.unpack("<H", data[16:18])[0] - 1)
        boundaries = {0, 1, 2, 100, 511, 512, param_start + 4} | {param_start + 512 * k for k in range(n_blocks + 1)}
        boundaries |= {data_start, data_start + 1, data_start + 17, (data_start + len(data)) // 2, len(data) - 1}
        for cut in sorted(b for b in boundaries if 0 <= b < len(data)):
            cases.append((f"{src}-cut{cut}", data[:cut], cut < len(data) - 512))
        for cut in rng.integers(1, len(data) - 1, size=25):
            cases.append((f"{src}-randcut{cut}", data[:cut], cut < len(data) - 512))
        for k in range(25):
            cases.append((f"{src}-header{k}", _flip(data, rng.integers(0, 512, size=3), rng), False))
        for k in range(25):
            cases.append((f"{src}-params{k}", _flip(data, rng.integers(param_start, data_start, size=4), rng), False))
        for proc in (0, 1, 83, 87, 255):
            b = bytearray(data)
            b[param_start + 3] = proc
            cases.append((f"{src}-proc{proc}", bytes(b), False))
        for word, value, name in ((2, 0xFFFF, "points65535"), (5, 0xFFFF, "lastframe65535"), (4, 0, "firstframe0"),
                                  (9, 0xFFFF, "datablock65535"), (9, 0, "datablock0"), (1, 0xFF, "paramblock255")):
            b = bytearray(data)
            if word == 1:
                b[0] = value
            else:
                b[2 * (word - 1):2 * word] = struct.pack("<H", value)
            cases.append((f"{src}-{name}", bytes(b), name not in ("firstframe0",)))
        b = bytearray(data)
        b[param_start + 2] = 255  # parameter blocks running past the end of the file
        cases.append((f"{src}-nblocks255", bytes(b), False))
        # parameters claiming 2^31 frames (LONG_FRAMES as float) or -1 points (int16)
        for label, payload in ((b"USED", struct.pack("<h", -1)), (b"FRAMES", struct.pack("<h", -1)),
                               (b"USED", struct.pack("<H", 0x7FFF))):
            at = data.find(label, param_start, data_start)
            if at > 0:
                b = bytearray(data)
                value_at = at + len(label) + 2 + 1 + 1  # name, offset, dims=0 (type byte first)
                value_at = at + len(label) + 4
                b[value_at:value_at + 2] = payload
                cases.append((f"{src}-param-{label.decode()}-{payload.hex()}", bytes(b), False))
        at = data.find(b"LABELS", param_start, data_start)
        if at > 0:
            b = bytearray(data)
            b[at + 20:at + 40] = b"\xff\xfe\xfd" * 6 + b"\xc3("
            cases.append((f"{src}-nonutf8-labels", bytes(b), False))
        header = bytearray(data)
        header[2 * 4 - 2:2 * 5] = struct.pack("<HH", 1, 0xFFFF)
        cases.append((f"{src}-2^31frames", bytes(header) + b"", True))
    return cases


def csv_corpus():
    rng = np.random.default_rng(7)
    text = fixture("gait-header.csv").read_text()
    raw = fixture("gait-raw.csv").read_text()
    lines = text.splitlines()
    cases = []
    for k in range(30):  # ragged rows
        bad = list(lines)
        i = int(rng.integers(1, len(bad)))
        cells = bad[i].split(",")
        bad[i] = ",".join(cells[: int(rng.integers(1, len(cells) - 1))])
        cases.append((f"ragged{k}", "\n".join(bad), True))
    for k in range(30):  # text cells
        bad = list(lines)
        i = int(rng.integers(1, len(bad)))
        cells = bad[i].split(",")
        cells[int(rng.integers(1, len(cells)))] = ["abc", "1.2.3", "--", "0x1F", "1e", "NaNa"][k % 6]
        bad[i] = ",".join(cells)
        cases.append((f"text{k}", "\n".join(bad), True))
    cases.append(("only-header", lines[0] + "\n", True))
    cases.append(("only-header-no-newline", lines[0], True))
    cases.append(("million-columns", ",".join(["1"] * 1_000_000) + "\n", True))
    cases.append(("million-columns-header", ",".join(f"M{i}_X" for i in range(1_000_000)) + "\n1\n", True))
    cases.append(("two-columns", "1,2\n3,4\n", True))
    cases.append(("one-long-cell", "1," + "9" * 200_000 + ",3\n", False))
    cases.append(("garbage-cell", "1,2,3\n" + "x" * 100_000 + ",5,6\n", True))
    cases.append(("blank-lines", "\n\n\n", True))
    cases.append(("nul-bytes", "1,2,3\n4,\x00,6\n", True))
    for k in range(40):  # truncations at random offsets (some leave a valid file)
        cut = int(rng.integers(1, len(text)))
        cases.append((f"cut{k}", text[:cut], False))
    for k in range(60):  # random character flips
        b = list(raw)
        for p in rng.integers(0, len(b), size=3):
            b[p] = chr(int(rng.integers(32, 127)))
        cases.append((f"flip{k}", "".join(b), False))
    for k in range(30):  # random delimiters
        d = [";", "\t", " ", "|"][k % 4]
        cases.append((f"delim{k}", raw.replace(",", d, int(rng.integers(1, 50))), False))
    binary = [("nonutf8", b"1,2,3\n\xff\xfe,5,6\n", True), ("bom", b"\xef\xbb\xbf" + raw.encode(), False),
              ("crlf", raw.replace("\n", "\r\n").encode(), False), ("inf", b"1,2,inf\n4,5,6\n", False)]
    out = [(n, t.encode("utf-8"), f) for n, t, f in cases]
    return out + binary


def text_mutations(text: str, rng) -> list:
    """Mutations every text format must survive: truncations at random offsets and random
    character flips (either outcome allowed), bytes that are not UTF-8 and NULs (refused), a BOM,
    CRLF and mixed line endings (read)."""
    cases = [(f"cut{k}", text[:int(rng.integers(1, len(text)))].encode(), False) for k in range(40)]
    for k in range(50):
        b = list(text)
        for q in rng.integers(0, len(b), size=3):
            b[q] = chr(int(rng.integers(32, 127)))
        cases.append((f"flip{k}", "".join(b).encode(), False))
    lines = text.splitlines(keepends=True)
    middle = len(text.encode()) // 2
    return cases + [("nonutf8", text.encode() + b"\xff\xfe", True), ("bom", b"\xef\xbb\xbf" + text.encode(), False),
                    ("crlf", text.replace("\n", "\r\n").encode(), False),
                    ("mixed-endings", "".join(l.replace("\n", "\r\n") if i % 2 else l
                                              for i, l in enumerate(lines)).encode(), False),
                    ("nul", text.encode()[:middle] + b"\x00" + text.encode()[middle:], True)]


def fixture_lines(name: str) -> tuple[str, list[str]]:
    """A text fixture with its line endings made LF (the mutations add CRLF back), and its lines."""
    text = fixture(name).read_bytes().decode().replace("\r\n", "\n")
    return text, text.splitlines(keepends=True)


def header_truncations(lines: list[str], count: int) -> list:
    """The file cut at each of its first `count` lines and within it: all refused."""
    return [(f"head{k}-{cut}", "".join(lines[:k]) + lines[k][:cut], True)
            for k in range(count) for cut in (0, len(lines[k]) // 2)]


def row_mutations(lines: list[str], first_row: int, delimiter: str, rng, first_number: int = 0) -> list:
    """30 ragged data rows (cells too many, or a row that stops early) and 30 rows with text in a
    numeric cell (from column `first_number` on), among the data rows from `first_row`: all refused."""
    cases = []
    for k in range(60):
        bad = list(lines)
        i = int(rng.integers(first_row, len(bad)))
        cells = bad[i].rstrip("\n").split(delimiter)
        if k < 30:
            cells = cells + ["1.0"] * int(rng.integers(1, 4)) if k % 2 else cells[: int(rng.integers(1, len(cells) - 1))]
        else:
            cells[int(rng.integers(first_number, len(cells)))] = ["abc", "1.2.3", "--", "0x1F", "1e", "NaNa"][k % 6]
        bad[i] = delimiter.join(cells) + "\n"
        cases.append((f"{'ragged' if k < 30 else 'text'}{k}", "".join(bad), True))
    return cases


def trc_corpus():
    rng = np.random.default_rng(13)
    text = fixture("walk_40.trc").read_text()
    lines = text.splitlines(keepends=True)
    cases = []
    for k in range(6):  # truncation at every header line (and within it)
        for cut in (0, 1, len(lines[k]) // 2):
            cases.append((f"head{k}-{cut}", "".join(lines[:k]) + lines[k][:cut], True))
    cases += row_mutations(lines, 6, "\t", rng, first_number=2)
    for k in range(20):  # wrong header counts: read what is there
        bad = list(lines)
        values = bad[2].split("\t")
        bad[2] = bad[2].replace(values[4], str(int(rng.integers(0, 10**6))), 1) if len(values) > 4 else bad[2]
        cases.append((f"counts{k}", "".join(bad), False))
    for k in range(20):  # the X1/Y1/Z1 line broken
        bad = list(lines)
        cells = bad[4].rstrip("\n").split("\t")
        cells[int(rng.integers(2, len(cells)))] = ["Q7", "X", "Y99", ""][k % 4]
        bad[4] = "\t".join(cells) + "\n"
        cases.append((f"axes{k}", "".join(bad), k % 4 != 3 or None))
    cases = [(n, t, f if f is not None else False) for n, t, f in cases]
    dup = list(lines)
    dup[3] = dup[3].replace("L.Shoulder", "R.Shoulder", 1)
    cases.append(("duplicate-names", "".join(dup), False))
    cases.append(("million-columns", "".join(lines[:3]) + "Frame#\tTime" + "\tM" * 1_000_000 + "\n", True))
    cases.append(("no-rows", "".join(lines[:6]), True))
    cases.append(("not-frame-time", "".join(lines[:3]) + "Foo\tBar\n" + "".join(lines[4:]), True))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + text_mutations(text, rng)


def qtm_corpus():
    """Mutations of a QTM TSV export built from a fixture (the shared QTM file is GPL-3.0 and is
    never copied into the project)."""
    from test_formats import qtm_text
    rng = np.random.default_rng(17)
    base = formats.read(fixture("hdm_mm_200.c3d"))
    text = qtm_text(np.round(base.values[:30, :30], 3), base.names[:10]).replace("\r\n", "\n")
    lines = text.splitlines(keepends=True)
    cases = []
    for k in range(12):  # truncation at every header line (and within it)
        for cut in (0, len(lines[k]) // 2):
            cases.append((f"head{k}-{cut}", "".join(lines[:k]) + lines[k][:cut], k <= 9))
    cases += row_mutations(lines, 12, "\t", rng, first_number=2)
    for k in range(20):  # wrong counts in the header: read what is there
        bad = list(lines)
        bad[0] = f"NO_OF_FRAMES\t{int(rng.integers(0, 10**7))}\n"
        bad[2] = f"NO_OF_MARKERS\t{int(rng.integers(0, 500))}\n"
        cases.append((f"counts{k}", "".join(bad), False))
    for k in range(10):  # marker names: fewer or more than the columns hold
        bad = list(lines)
        names = bad[9].rstrip("\n").split("\t")
        bad[9] = "\t".join(names[:-1 - k % 3] if k % 2 else names + ["Extra"] * (1 + k % 3)) + "\n"
        cases.append((f"names{k}", "".join(bad), True))
    dup = list(lines)
    dup[9] = dup[9].replace(base.names[1], base.names[0], 1)
    cases.append(("duplicate-names", "".join(dup), False))
    cases.append(("no-names", "".join(lines[:9] + lines[10:]), True))
    cases.append(("million-names", "".join(lines[:9]) + "MARKER_NAMES" + "\tM" * 1_000_000 + "\n", True))
    cases.append(("no-rows", "".join(lines[:12]), True))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + text_mutations(text, rng)


def nexus_corpus():
    rng = np.random.default_rng(19)
    text, lines = fixture_lines("nexus_40.csv")
    cases = header_truncations(lines, 5)
    cases += row_mutations(lines, 5, ",", rng, first_number=2)
    for k in range(30):  # the rate, the X/Y/Z row, a name on a Y or Z column
        bad = list(lines)
        if k % 3 == 0:
            bad[1] = ["abc", "", "-5", "0"][k % 4] + bad[1][3:]
        elif k % 3 == 1:
            cells = bad[3].rstrip("\n").split(",")
            cells[int(rng.integers(2, 150))] = "Q"
            bad[3] = ",".join(cells) + "\n"
        else:
            cells = bad[2].rstrip("\n").split(",")
            cells[3 + 3 * int(rng.integers(0, 40))] = "Stray"
            bad[2] = ",".join(cells) + "\n"
        cases.append((f"header{k}", "".join(bad), k % 3 != 0 or k % 4 in (0, 1)))
    for block in ("Devices", "Joints", "Model Outputs", "Segments"):  # no Trajectories block
        cases.append((f"only-{block}", block + "".join(lines[0][12:]) + "".join(lines[1:]), True))
    cases.append(("legacy", "Title\nTRAJECTORIES\n100,Hz\nField #,LASI\n1,2,3,4\n", True))
    cases.append(("million-columns", "Trajectories\n100\n" + ",M" * 1_000_000 + "\n", True))
    cases.append(("no-rows", "".join(lines[:5]), True))
    cases.append(("blank-then-rows", "".join(lines[:5]) + "\n" + "".join(lines[5:]), True))
    dup = list(lines)
    dup[2] = dup[2].replace("gauche_int", "gauche_ext", 1)
    cases.append(("duplicate-names", "".join(dup), False))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + text_mutations(text, rng)


def motive_corpus():
    rng = np.random.default_rng(29)
    text, lines = fixture_lines("motive_40.csv")
    cases = header_truncations(lines, 7)
    cases += row_mutations(lines, 7, ",", rng, first_number=0)
    for k in range(20):  # a wrong frame count, rates that are not numbers: read what is there
        bad = list(lines)
        bad[0] = bad[0].replace("Total Exported Frames,250", f"Total Exported Frames,{int(rng.integers(0, 10**7))}")
        if k % 2:
            bad[0] = bad[0].replace("Export Frame Rate,120.000000", f"Export Frame Rate,{['x', '-1', '0', ''][k % 4]}")
        cases.append((f"counts{k}", "".join(bad), False))
    for k in range(20):  # a type, a name or a Position label changed: fewer markers, or refused
        bad = list(lines)
        row = (2, 3, 5)[k % 3]
        cells = bad[row].rstrip("\n").split(",")
        cells[int(rng.integers(2, len(cells)))] = ["Bone", "Stray", "", "Rotation", "Marker"][k % 5]
        bad[row] = ",".join(cells) + "\n"
        cases.append((f"labels{k}", "".join(bad), False))
    cases.append(("units", lines[0].replace("Meters", "Furlongs") + "".join(lines[1:]), True))
    cases.append(("no-markers", "".join(l.replace("Rigid Body Marker", "Bone Marker").replace(",Marker", ",Bone")
                                       for l in lines), True))
    cases.append(("no-frame-row", "".join(lines[:6] + lines[7:]), True))
    cases.append(("no-rows", "".join(lines[:7]), True))
    cases.append(("million-columns", "".join(lines[:6]) + "Frame,Time" + ",X" * 1_000_000 + "\n", True))
    dup = list(lines)
    dup[3] = dup[3].replace("Unlabeled:110", "Unlabeled:108")
    cases.append(("duplicate-names", "".join(dup), False))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + text_mutations(text, rng)


def opensim_corpus():
    rng = np.random.default_rng(23)
    text = fixture("coordinates_40.sto").read_text()
    lines = text.splitlines(keepends=True)
    end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    cases = header_truncations(lines, end + 2)
    cases += row_mutations(lines, end + 2, "\t", rng, first_number=0)
    for k in range(24):  # wrong header counts: read what is there
        bad = list(lines)
        bad[2] = f"nColumns={int(rng.integers(0, 10**6))}\n"
        bad[3] = f"nRows={['x', '-1', '1e9', '7'][k % 4]}\n"
        cases.append((f"counts{k}", "".join(bad), False))
    labels = lines[end + 1]
    no_time = "".join(lines[:end + 1]) + labels.replace("time", "t1me", 1) + "".join(lines[end + 2:])
    cases.append(("no-time-column", no_time, True))
    cases.append(("duplicate-labels", "".join(lines[:end + 1]) + labels.replace("pelvis_list", "pelvis_tilt", 1)
                  + "".join(lines[end + 2:]), False))
    cases.append(("no-endheader", "".join(lines[:end] + lines[end + 1:]), True))
    cases.append(("million-columns", "".join(lines[:end + 1]) + "time" + "\tc" * 1_000_000 + "\n0\n", True))
    cases.append(("time-backwards", "".join(lines[:end + 2]) + "".join(reversed(lines[end + 2:])), False))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + text_mutations(text, rng)


def bvh_corpus():
    rng = np.random.default_rng(11)
    text = fixture("mocapbank_120.bvh").read_text()
    cases = []
    for k in range(20):  # remove one brace
        positions = [i for i, ch in enumerate(text) if ch in "{}"]
        p = positions[int(rng.integers(0, len(positions)))]
        cases.append((f"brace{k}", text[:p] + text[p + 1:], True))
    for k in range(20):  # add a brace
        positions = [i for i, ch in enumerate(text.split("MOTION")[0]) if ch == "\n"]
        p = positions[int(rng.integers(0, len(positions)))]
        cases.append((f"extra-brace{k}", text[:p] + "\n{" + text[p:], True))
    for k, n in enumerate([0, 1, 2, 4, 5, 7, 9, -1, 100]):
        cases.append((f"channels{n}", text.replace("CHANNELS 6", f"CHANNELS {n}", 1), True))
    for k, n in enumerate([2, 4]):
        cases.append((f"joint-channels{n}", text.replace("CHANNELS 3", f"CHANNELS {n}", 1), True))
    offsets = [i for i in range(len(text)) if text.startswith("OFFSET", i)]
    for k in range(15):  # a joint without OFFSET
        p = offsets[int(rng.integers(0, len(offsets)))]
        end = text.index("\n", p)
        cases.append((f"no-offset{k}", text[:p] + text[end:], True))
    motion_at = text.index("MOTION")
    body_lines = text[motion_at:].splitlines()
    for k in range(30):  # non-numeric motion tokens
        lines = list(body_lines)
        i = int(rng.integers(3, len(lines)))
        tokens = lines[i].split()
        tokens[int(rng.integers(0, len(tokens)))] = ["x", "1.2.3", "--", "inf-", "#", "NaNx"][k % 6]
        lines[i] = " ".join(tokens)
        cases.append((f"token{k}", text[:motion_at] + "\n".join(lines), True))
    for k in range(25):  # rows with too few or too many values
        lines = list(body_lines)
        i = int(rng.integers(3, len(lines)))
        tokens = lines[i].split()
        lines[i] = " ".join(tokens[:-int(rng.integers(1, 5))] if k % 2 else tokens + ["0.0"])
        cases.append((f"width{k}", text[:motion_at] + "\n".join(lines), True))
    for frames in ("0", "-5", "121", "2147483648", "abc", "1e9"):
        cases.append((f"frames{frames}", text.replace("Frames: 120", f"Frames: {frames}", 1), True))
    for ft in ("0", "-0.03", "abc", "inf"):
        cases.append((f"frametime{ft}", re.sub(r"Frame Time:\s*\S+", f"Frame Time: {ft}", text, count=1), True))
    for k in range(40):
        cut = int(rng.integers(1, len(text) - 200))
        cases.append((f"cut{k}", text[:cut], True))
    for k in range(30):  # random flips anywhere
        b = list(text)
        for p in rng.integers(0, len(b), size=2):
            b[p] = chr(int(rng.integers(32, 127)))
        cases.append((f"flip{k}", "".join(b), False))
    cases.append(("no-motion", text[:motion_at], True))
    cases.append(("no-hierarchy", text[motion_at:], True))
    cases.append(("root-in-root", text.replace("JOINT Chest", "ROOT Chest", 1), True))
    out = [(n, t.encode("utf-8"), f) for n, t, f in cases]
    out.append(("nonutf8", text.encode()[:500] + b"\xff\xfe" + text.encode()[502:], True))
    return out


def hdf5_corpus(tmp_path):
    rng = np.random.default_rng(5)
    rec = formats.read(fixture("rolling_200.c3d"))
    from mocapfill.formats import hdf5
    good = tmp_path / "good.h5"
    hdf5.save(good, rec.values, rec.labels, rec.rate, rec.units, rec.kind)
    data = good.read_bytes()
    cases = []
    for k in range(60):
        cut = int(rng.integers(1, len(data) - 1))
        cases.append((f"cut{k}", data[:cut], True))
    for k in range(60):
        cases.append((f"flip{k}", _flip(data, rng.integers(0, min(len(data), 4096), size=4), rng), False))
    for k in range(60):
        cases.append((f"flipdata{k}", _flip(data, rng.integers(0, len(data), size=8), rng), False))

    def made(name, build, must_fail=True):
        path = tmp_path / f"{name}.h5"
        with h5py.File(path, "w") as h:
            build(h)
        cases.append((name, path.read_bytes(), must_fail))

    text = h5py.string_dtype("utf-8")
    made("empty", lambda h: None)
    made("no-labels", lambda h: h.create_dataset("values", data=np.zeros((5, 3))))
    made("no-values", lambda h: h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text))
    made("values-3d", lambda h: (h.create_dataset("values", data=np.zeros((2, 3, 3))),
                                 h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    made("values-text", lambda h: (h.create_dataset("values", data=np.array(["x"] * 3, dtype=object), dtype=text),
                                   h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    made("label-count", lambda h: (h.create_dataset("values", data=np.zeros((5, 6))),
                                   h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    made("bad-kind", lambda h: (h.create_dataset("values", data=np.zeros((5, 3))),
                                h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text),
                                h.attrs.__setitem__("kind", "sausages")))
    made("values-group", lambda h: (h.create_group("values"),
                                    h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    made("huge-shape", lambda h: (h.create_dataset("values", shape=(2**31, 3), dtype="f8", chunks=(1024, 3)),
                                  h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    made("huge-labels", lambda h: (h.create_dataset("values", data=np.zeros((2, 3))),
                                   h.create_dataset("labels", shape=(2**31,), dtype=text, chunks=(1024,))))
    made("int-values", lambda h: (h.create_dataset("values", data=np.zeros((5, 3), dtype=int)),
                                  h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text)))
    for k in range(15):
        made(f"rate{k}", lambda h, k=k: (h.create_dataset("values", data=np.zeros((5, 3))),
                                         h.create_dataset("labels", data=np.array(["a"], dtype=object), dtype=text),
                                         h.attrs.__setitem__("rate", [-1.0, np.nan, np.inf, 0.0, 1e300][k % 5])),
             must_fail=False)
    cases.append(("text-file", b"not an hdf5 file\n" * 10, True))
    cases.append(("pickle-like", b"\x80\x04\x95" + b"\x00" * 200, True))
    return cases


# ---------------------------------------------------------------- the check every case must pass

class Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise Timeout()


def check_case(path, must_fail):
    size = path.stat().st_size
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(SECONDS)
    tracemalloc.start()
    try:
        recording = formats.read(path)
    except InputError as exc:
        message = str(exc)
        assert "\n" not in message and str(path) in message, message
        return "error"
    except Timeout:
        pytest.fail(f"{path.name}: reading took more than {SECONDS} s")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < MEMORY_FACTOR * max(size, 1) + MEMORY_SLACK, f"{path.name}: peak {peak} bytes for {size}"
    assert not must_fail, f"{path.name} should not read"
    values = recording.values
    assert values.ndim == 2 and values.shape[0] >= 1
    assert not np.isinf(values).any()
    return "read"


def run_corpus(tmp_path, suffix, cases):
    assert len(cases) >= 200, len(cases)
    outcomes = []
    for name, data, must_fail in cases:
        path = tmp_path / f"case-{name}{suffix}"
        path.write_bytes(data)
        outcomes.append(check_case(path, must_fail))
        path.unlink()
    return outcomes


def test_c3d_corpus(tmp_path):
    cases = c3d_corpus()
    while len(cases) < 200:  # top up with more random truncations of the float fixture
        data = fixture("hdm_mm_200.c3d").read_bytes()
        cut = 37 * len(cases) % (len(data) - 600) + 1
        cases.append((f"topcut{len(cases)}", data[:cut], True))
    outcomes = run_corpus(tmp_path, ".c3d", cases)
    assert outcomes.count("error") >= 100


@pytest.mark.parametrize("suffix, corpus, refused", [
    (".csv", csv_corpus, 60), (".trc", trc_corpus, 60), (".tsv", qtm_corpus, 60), (".csv", nexus_corpus, 60),
    (".csv", motive_corpus, 60),
    (".sto", opensim_corpus, 60), (".bvh", bvh_corpus, 150)], ids=lambda v: getattr(v, "__name__", None))
def test_text_corpus(tmp_path, suffix, corpus, refused):
    outcomes = run_corpus(tmp_path, suffix, corpus())
    assert outcomes.count("error") >= refused


def amc_corpus():
    """Mutations of a CMU AMC excerpt, read with its (intact) ASF beside it."""
    rng = np.random.default_rng(31)
    text, lines = fixture_lines("fairmotion_11_01_12.amc")
    starts = [i for i, line in enumerate(lines) if line.strip().isdigit()]
    cases = [(f"head{k}", "".join(lines[:k]), True) for k in range(starts[0] + 1)]  # no bone line yet
    for k in range(70):  # a bone line broken: a value too many or too few, text, an unknown bone
        bad = list(lines)
        i = int(rng.integers(starts[0] + 1, len(bad)))
        words = bad[i].split()
        if not words or words[0].isdigit():
            continue
        kind = k % 4
        words = (words + ["1.0"] if kind == 0 else words[:-1] if kind == 1 and len(words) > 1 else
                 words[:1] + ["abc"] + words[2:] if kind == 2 and len(words) > 1 else ["nobone"] + words[1:])
        bad[i] = " ".join(words) + "\n"
        cases.append((f"bone{k}", "".join(bad), True))
    for k in range(30):  # a frame that lacks a bone
        bad = list(lines)
        f = int(rng.integers(0, len(starts) - 1))
        del bad[starts[f] + 1 + int(rng.integers(0, starts[f + 1] - starts[f] - 1))]
        cases.append((f"lacks{k}", "".join(bad), True))
    for k in range(20):  # nan tokens: missing values, read
        bad = list(lines)
        i = starts[int(rng.integers(0, len(starts)))] + 1 + int(rng.integers(0, 3))
        words = bad[i].split()
        words[1] = ["nan", "NaN", "inf"][k % 3]
        bad[i] = " ".join(words) + "\n"
        cases.append((f"nan{k}", "".join(bad), False))
    cases.append(("values-before-frame", lines[starts[0] + 1] + "".join(lines), True))
    cases.append(("no-frames", "".join(lines[:starts[0]]), True))
    cases.append(("million-values", "".join(lines[:starts[0] + 1]) + "root" + " 1" * 1_000_000 + "\n", True))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + latin1_allowed(text_mutations(text, rng))


def latin1_allowed(cases):
    """ASF/AMC are read as Latin-1 where they are not UTF-8 (HDM05's comments): such bytes may read."""
    return [(n, data, False if n == "nonutf8" else f) for n, data, f in cases]


def asf_corpus():
    """Mutations of the ASF beside an intact AMC."""
    rng = np.random.default_rng(37)
    text, lines = fixture_lines("fairmotion_11.asf")
    cases = []
    for k in range(40):  # a bone's line broken
        bad = list(lines)
        i = int(rng.integers(0, len(bad)))
        words = bad[i].split()
        if not words:
            continue
        words = words[:1] + [["abc", "", "1e999", "XYQ"][k % 4]] + words[2:]
        bad[i] = " ".join(w for w in words if w) + "\n"
        cases.append((f"line{k}", "".join(bad), False))
    hierarchy = next(i for i, line in enumerate(lines) if line.startswith(":hierarchy"))
    cases.append(("no-bones", "".join(l for l in lines if "begin" not in l and " end" not in l), True))
    cases.append(("bad-hierarchy", "".join(lines[:hierarchy + 2]) + "  root nobone\n  end\n", True))
    cases.append(("twice-in-hierarchy", "".join(lines[:hierarchy + 2]) + "  root lhipjoint lhipjoint\n  end\n", True))
    cases.append(("length-zero", text.replace("length 0.45", "length 0"), True))
    return [(n, t.encode("utf-8"), f) for n, t, f in cases] + latin1_allowed(text_mutations(text, rng))


def test_amc_and_asf_corpus(tmp_path):
    """An AMC is read with the ASF beside it: both mutated, one at a time."""
    asf, amc = fixture("fairmotion_11.asf").read_bytes(), fixture("fairmotion_11_01_12.amc").read_bytes()
    (tmp_path / "case.asf").write_bytes(asf)
    outcomes = run_corpus(tmp_path, ".amc", amc_corpus())  # case-<name>.amc: case.asf is its skeleton
    assert outcomes.count("error") >= 60
    skeletons = asf_corpus()
    outcomes = []
    for name, data, must_fail in skeletons:
        (tmp_path / "case.asf").write_bytes(data)
        (tmp_path / "case-walk.amc").write_bytes(amc)
        outcomes.append(check_case(tmp_path / "case-walk.amc", must_fail))
    assert len(skeletons) >= 100 and outcomes.count("error") >= 20


def test_hdf5_corpus(tmp_path):
    cases = hdf5_corpus(tmp_path)
    outcomes = run_corpus(tmp_path, ".h5", cases)
    assert outcomes.count("error") >= 60


# ---------------------------------------------------------------- hypothesis-driven fuzzing

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _mutations(base: bytes):
    return st.tuples(st.integers(0, len(base)), st.binary(max_size=64), st.integers(0, 64)).map(
        lambda t: base[: t[0]] + t[1] + base[t[0] + t[2]:])


@pytest.mark.parametrize("name, suffix", [("hdm_mm_200.c3d", ".c3d"), ("gait-header.csv", ".csv"),
                                          ("mocapbank_120.bvh", ".bvh"), ("walk_40.trc", ".trc"),
                                          ("nexus_40.csv", ".csv"), ("coordinates_40.sto", ".sto"),
                                          ("motive_40.csv", ".csv"), ("fairmotion_11_01_12.amc", ".amc")])
def test_hypothesis_mutations(tmp_path, name, suffix):
    base = fixture(name).read_bytes()
    if suffix == ".amc":  # read with its skeleton beside it
        (tmp_path / "fuzz.asf").write_bytes(fixture("fairmotion_11.asf").read_bytes())

    @FUZZ
    @given(data=_mutations(base))
    def check(data):
        path = tmp_path / f"fuzz{suffix}"
        path.write_bytes(data)
        check_case(path, must_fail=False)

    check()


def test_hypothesis_hdf5(tmp_path):
    rec = formats.read(fixture("rolling_200.c3d"))
    from mocapfill.formats import hdf5
    hdf5.save(tmp_path / "base.h5", rec.values, rec.labels, rec.rate, rec.units, rec.kind)
    base = (tmp_path / "base.h5").read_bytes()

    @FUZZ
    @given(data=_mutations(base))
    def check(data):
        path = tmp_path / "fuzz.h5"
        path.write_bytes(data)
        check_case(path, must_fail=False)

    check()


@FUZZ
@given(data=st.binary(max_size=3000))
def test_hypothesis_random_bytes_every_reader(tmp_path, data):
    for suffix in (".c3d", ".csv", ".bvh", ".h5", ".trc", ".sto"):
        path = tmp_path / f"random{suffix}"
        path.write_bytes(data)
        check_case(path, must_fail=False)
