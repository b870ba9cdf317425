"""Mutation fuzzing of every input format through the command line (issue 15).

From a valid seed file of each format (``FORMATS``: a new reader joins by adding
a seed maker there), every case applies one mutation — byte flips, overwrites,
insertions, deletions, truncation, duplicated ranges, an empty file; for
``.npz``: duplicated, dropped, swapped, renamed or recompressed zip entries,
hostile ``.npy`` headers (huge, negative and wrong shapes, code, odd dtypes,
lying lengths), changed numbers and resized members with a correct CRC, lying
zip directory and entry fields; for CSV: NaN/inf and malformed numbers, very
long lines, non-UTF-8 bytes, BOMs, line endings, missing, extra and renamed
columns — and runs ``quatpose.cli.main`` in-process.  The contract:

* exit 0, and the output equals the library's result (NumPy backend) on the
  input as an independent reader parses it (zipfile and NumPy's ``.npy``
  reader for ``.npz``; the library's own reader for CSV), or
* exit 2 and one line ``quatpose: error: ...`` that names no exception type;

never a traceback, exit 1, an escaping exception, a warning, a case over 10 s,
more than ``PEAK_LIMIT`` of peak memory above the process's baseline, an
output or temporary file left after a refusal, or code from a header run.  The
library's readers (``open_pairs``, ``open_keyframes``) get the same inputs:
they return the arrays or raise ``InputError`` naming the file, nothing else.

Case ``i`` of a format is reproducible alone: its mutation comes from
``random.Random(f"{format}:{i}")``.  CI runs ``CASES`` per format;
``QUATPOSE_MUTATION_SOAK=1`` runs 10,000, and ``QUATPOSE_MUTATION_TABLE=path``
appends each format's row of the docs/errors.md table to ``path``.  The
named hostile cases, and a few through the real command in a process of its
own under a memory limit, are in ``tests/test_hostile_files.py``.
"""
from __future__ import annotations

import contextlib
import faulthandler
import functools
import importlib.util
import io
import os
import random
import re
import struct
import time
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

import quatpose
from quatpose import interpolation as ip
from quatpose import io as qio
from quatpose import cli
from test_hostile_files import _npy, _npy_parts, _raw_npy, _zip

SOAK = bool(os.environ.get("QUATPOSE_MUTATION_SOAK"))
CASES = int(os.environ.get("QUATPOSE_MUTATION_CASES", 10_000 if SOAK else 250))
TABLE = os.environ.get("QUATPOSE_MUTATION_TABLE")
TIME_LIMIT = 10.0  # seconds per case
PEAK_LIMIT = 64 << 20  # bytes of peak RSS above the process's baseline, per case (the seeds are a few kB)
STEPS = ("--steps", "3")
SAMPLES = ("--times", "0.3", "1.1", "2.6", "9")
EXCEPTION_NAME = re.compile(r"\b[A-Z][A-Za-z]*(Error|Exception|Warning)\b")


# --------------------------------------------------------------------------- seeds


def _pairs(n=20, seed=0):
    q0, q1 = quatpose.random(n, seed=seed), quatpose.random(n, seed=seed + 1)
    rng = np.random.default_rng(seed)
    return q0, q1, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def seed_npz_stored(path: Path) -> None:
    q0, q1, p0, p1 = _pairs()
    np.savez(path, q0=q0, q1=q1, p0=p0, p1=p1)


def seed_npz_compressed(path: Path) -> None:
    q0, q1, p0, p1 = _pairs(seed=2)
    np.savez_compressed(path, q0=q0, q1=q1, p0=p0, p1=p1)


def seed_npz_mixed(path: Path) -> None:
    """Frames in Fortran order (one deflated, one stored), big-endian float32 and int16 positions."""
    q0, q1, p0, p1 = _pairs(seed=4)
    f0, f1 = (np.asfortranarray(np.swapaxes(quatpose.to_matrix(q, backend="numpy"), -1, -2)) for q in (q0, q1))
    path.write_bytes(_zip([("frames0.npy", _npy(f0), zipfile.ZIP_DEFLATED),
                           ("frames1.npy", _npy(f1), zipfile.ZIP_STORED),
                           ("p0.npy", _npy(p0.astype(">f4")), zipfile.ZIP_STORED),
                           ("p1.npy", _npy(np.round(p1 * 100).astype("<i2")), zipfile.ZIP_DEFLATED)]))


def seed_npz_keyframes(path: Path) -> None:
    b, k = 3, 6
    rng = np.random.default_rng(6)
    times = np.cumsum(rng.uniform(0.2, 1.0, (b, k)), axis=1)
    np.savez(path, times=times, q=quatpose.random((b, k), seed=6), p=rng.normal(size=(b, k, 3)))


def seed_csv(path: Path) -> None:
    q0, q1, p0, p1 = _pairs(seed=8)
    columns = qio.CSV_QUATERNION_COLUMNS + qio.CSV_POSITION_COLUMNS
    rows = np.concatenate([q0, q1, p0, p1], axis=1)
    lines = [",".join(columns)] + [",".join(f"{x:.17g}" for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- independent readers and expectations


def _npz_arrays(path: Path) -> dict[str, np.ndarray]:
    """Each entry through zipfile and NumPy's .npy reader (``numpy.load`` itself refuses a zip with data
    before it, which zip readers accept)."""
    with zipfile.ZipFile(path) as zf, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # NumPy's note on Python 2 headers
        return {name[:-4]: np.lib.format.read_array(zf.open(name), allow_pickle=False) for name in zf.namelist()
                if not name.endswith("/")}


def _csv_arrays(path: Path) -> dict[str, np.ndarray]:
    """The library's reader: for CSV the "parsed input" is what it read (its parsing has its own tests)."""
    src = qio.open_pairs(path)
    chunks = list(src.chunks(1 << 20))
    key, tail = ("q", (4,)) if src.kind == "quaternions" else ("frames", (3, 3))

    def rows(name: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.concatenate([getattr(c, name) for c in chunks]) if chunks else np.empty((0,) + shape)

    arrays = {f"{key}0": rows("r0", tail), f"{key}1": rows("r1", tail)}
    if src.has_positions:
        arrays.update(p0=rows("p0", (3,)), p1=rows("p1", (3,)))
    return arrays


def _expected_pairs(arrays: dict[str, np.ndarray], dtype: np.dtype) -> dict[str, np.ndarray]:
    frames = "frames0" in arrays
    r0, r1 = (arrays[k] for k in (("frames0", "frames1") if frames else ("q0", "q1")))
    positions = [arrays[k].astype(dtype) for k in ("p0", "p1")] if "p0" in arrays else [None, None]
    poses = ip.interpolate(r0.astype(dtype), r1.astype(dtype), t=np.linspace(0, 1, 3).astype(dtype),
                           p0=positions[0], p1=positions[1], frames=frames, backend="numpy")
    return {"q": poses.q} | ({"p": poses.p} if poses.p is not None else {})


def _expected_keyframes(arrays: dict[str, np.ndarray], dtype: np.dtype) -> dict[str, np.ndarray]:
    p = arrays["p"].astype(dtype) if "p" in arrays else None
    # as the command does: times in float64 whatever the dtype, samples outside the keys held (outside="clamp")
    traj = ip.Trajectory(arrays["times"].astype(np.float64), arrays["q"].astype(dtype), p, outside="clamp",
                         backend="numpy")
    poses = traj(np.array([float(s) for s in SAMPLES[1:]]))
    return {"q": poses.q} | ({"p": poses.p} if poses.p is not None else {})


def _read_with_library(fmt: "Format", path: Path) -> None:
    """Open and read the whole input with the library's reader: InputError is the only failure allowed."""
    if fmt.command == "trajectory":
        src = qio.open_keyframes(path)
        for _ in src.chunks(2):
            pass
    else:
        for _ in qio.open_pairs(path).chunks(7):
            pass


# --------------------------------------------------------------------------- mutations

SPECIAL_FLOATS = (np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308, -3e38, 5e-324, 1e-40, 1.0, 7.5)


def _span(rng: random.Random, size: int, longest: int = 16) -> tuple[int, int]:
    start = rng.randrange(max(1, size))
    return start, min(size, start + rng.randint(1, longest))


def m_flip(seed: "Seed", rng: random.Random) -> tuple[bytes, str]:
    data = bytearray(seed.data)
    where = [rng.randrange(len(data)) for _ in range(rng.randint(1, 8))]
    for pos in where:
        data[pos] ^= 1 << rng.randrange(8)
    return bytes(data), f"bit flips at {where}"


def m_overwrite(seed, rng):
    data = bytearray(seed.data)
    where = [rng.randrange(len(data)) for _ in range(rng.randint(1, 8))]
    for pos in where:
        data[pos] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
    return bytes(data), f"bytes overwritten at {where}"


def m_edits(seed, rng):
    """1-8 byte changes, deletions and insertions (the issue's own experiment)."""
    data = bytearray(seed.data)
    for _ in range(rng.randint(1, 8)):
        kind, pos = rng.randrange(3), rng.randrange(len(data) or 1)
        if kind == 0 and data:
            data[pos] = rng.randrange(256)
        elif kind == 1 and data:
            del data[pos]
        else:
            data.insert(pos, rng.randrange(256))
    return bytes(data), "byte edits"


def m_insert(seed, rng):
    data = bytearray(seed.data)
    pos = rng.randrange(len(data) + 1)
    data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    return bytes(data), f"random bytes inserted at {pos}"


def m_delete(seed, rng):
    data = bytearray(seed.data)
    start, stop = _span(rng, len(data), 64)
    del data[start:stop]
    return bytes(data), f"bytes {start}:{stop} deleted"


def m_truncate(seed, rng):
    cut = rng.randrange(len(seed.data))
    return seed.data[:cut], f"truncated to {cut} bytes"


def m_duplicate_range(seed, rng):
    start, stop = _span(rng, len(seed.data), 256)
    pos = rng.randrange(len(seed.data) + 1)
    return seed.data[:pos] + seed.data[start:stop] + seed.data[pos:], f"bytes {start}:{stop} copied to {pos}"


def m_empty(seed, rng):
    return b"", "empty file"


BYTE_MUTATIONS = (m_flip, m_overwrite, m_edits, m_insert, m_delete, m_truncate, m_duplicate_range, m_empty)


# zip structure: entries rebuilt with correct CRCs, or fields of the zip directory changed in place

def m_zip_duplicate(seed, rng):
    entries = list(seed.entries)
    i, j = rng.randrange(len(entries)), rng.randrange(len(entries))
    entries.insert(rng.randrange(len(entries) + 1), (entries[i][0], entries[j][1], entries[j][2]))
    return _zip(entries), f"entry {entries[i][0]} duplicated (with the data of {entries[j][0]})"


def m_zip_drop(seed, rng):
    entries = list(seed.entries)
    gone = entries.pop(rng.randrange(len(entries)))
    return _zip(entries), f"entry {gone[0]} dropped"


def m_zip_swap(seed, rng):
    entries = list(seed.entries)
    i, j = rng.sample(range(len(entries)), 2)
    (a, da, ma), (b, db, mb) = entries[i], entries[j]
    entries[i], entries[j] = (a, db, mb), (b, da, ma)
    return _zip(entries), f"the data of {a} and {b} swapped"


def m_zip_reorder(seed, rng):
    entries = list(seed.entries)
    rng.shuffle(entries)
    return _zip(entries, zip64=rng.random() < 0.5), "entries reordered (zip64 now and then)"


def m_zip_rename(seed, rng):
    entries = list(seed.entries)
    i = rng.randrange(len(entries))
    base = entries[i][0][:-4]
    new = rng.choice((f"{base}", f"{base.upper()}.npy", f"{base}.npy.npy", f"../{base}.npy", f"dir/{base}.npy",
                      f"{base}\u00fc.npy", f"{base}.txt", "readme", f"{base}/", "x.npy", f" {base}.npy"))
    entries[i] = (new, entries[i][1], entries[i][2])
    return _zip(entries), f"entry {base}.npy renamed {new!r}"


def m_zip_recompress(seed, rng):
    entries = [(n, d, zipfile.ZIP_DEFLATED if m == zipfile.ZIP_STORED else zipfile.ZIP_STORED)
               if rng.random() < 0.5 else (n, d, m) for n, d, m in seed.entries]
    return _zip(entries), "entries recompressed"


def m_zip_extra_entry(seed, rng):
    entries = list(seed.entries)
    extra = rng.choice((("notes.txt", b"hello", zipfile.ZIP_STORED), ("sub/", b"", zipfile.ZIP_STORED),
                        ("extra.npy", _npy(np.ones((2, 2))), zipfile.ZIP_DEFLATED)))
    entries.insert(rng.randrange(len(entries) + 1), extra)
    return _zip(entries), f"entry {extra[0]} added"


def m_zip_wrap(seed, rng):
    junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))
    if rng.random() < 0.5:
        return junk + seed.data, f"{len(junk)} bytes prepended"
    return seed.data + junk, f"{len(junk)} bytes appended"


_CENTRAL_FIELDS = {"flags": (8, "<H"), "method": (10, "<H"), "crc": (16, "<I"), "compressed size": (20, "<I"),
                   "size": (24, "<I"), "name length": (28, "<H"), "extra length": (30, "<H"),
                   "comment length": (32, "<H"), "entry offset": (42, "<I")}
_LOCAL_FIELDS = {"flags": (6, "<H"), "method": (8, "<H"), "crc": (14, "<I"), "compressed size": (18, "<I"),
                 "size": (22, "<I"), "name length": (26, "<H"), "extra length": (28, "<H")}
_END_FIELDS = {"entries here": (8, "<H"), "entries": (10, "<H"), "directory size": (12, "<I"),
               "directory offset": (16, "<I"), "comment length": (20, "<H")}


def _field_value(rng, fmt, data, old):
    top = 0xFFFF if fmt == "<H" else 0xFFFFFFFF
    value = rng.choice((0, 1, top, top // 2, len(data), len(data) + 1, old + 1, old - 1, old + 30, rng.randrange(top + 1)))
    return min(max(value, 0), top)


def m_zip_field(seed, rng):
    """One field of the end record, a central directory entry or a local entry header set to a hostile value."""
    data = bytearray(seed.data)
    end = data.rfind(b"PK\x05\x06")
    where = rng.randrange(3)
    if where == 0:
        name, (offset, fmt) = rng.choice(list(_END_FIELDS.items()))
        at = end + offset
    else:
        signature, fields = (b"PK\x01\x02", _CENTRAL_FIELDS) if where == 1 else (b"PK\x03\x04", _LOCAL_FIELDS)
        starts = [m.start() for m in re.finditer(re.escape(signature), bytes(data))]
        name, (offset, fmt) = rng.choice(list(fields.items()))
        at = rng.choice(starts) + offset
    old = struct.unpack_from(fmt, data, at)[0]
    value = _field_value(rng, fmt, data, old)
    struct.pack_into(fmt, data, at, value)
    part = ("end record", "directory entry", "entry header")[where]
    return bytes(data), f"{part} field {name} {old} -> {value}"


def m_zip_directory_bytes(seed, rng):
    data = bytearray(seed.data)
    start = struct.unpack_from("<I", data, data.rfind(b"PK\x05\x06") + 16)[0]
    where = [rng.randrange(start, len(data)) for _ in range(rng.randint(1, 8))]
    for pos in where:
        data[pos] = rng.randrange(256)
    return bytes(data), f"zip directory bytes overwritten at {where}"


ZIP_MUTATIONS = (m_zip_duplicate, m_zip_drop, m_zip_swap, m_zip_reorder, m_zip_rename, m_zip_recompress,
                 m_zip_extra_entry, m_zip_wrap, m_zip_field, m_zip_directory_bytes)


# .npy members: hostile headers, changed numbers and sizes, all with a correct CRC

def _hostile_headers(header: dict) -> list[str]:
    shape, descr, fortran = header["shape"], header["descr"], header["fortran_order"]
    n = shape[0]
    rest = shape[1:]

    def h(descr=repr(descr), fortran=repr(fortran), shape=repr(shape), extra=""):
        return f"{{'descr': {descr}, 'fortran_order': {fortran}, 'shape': {shape}, {extra}}}"

    shapes = [(10 ** 12,) + rest, (2 ** 63,) + rest, (2 ** 64 + n,) + rest, (-1,) + rest, (-n,) + rest,
              (n, -4), (), (0,) + rest, (n,), shape + (1,), (1,) + shape, (n * 2,) + rest, (n // 2,) + rest,
              (10 ** 30,), (n, 2, 2), (n * 4,)]
    return ([h(shape=repr(s)) for s in shapes]
            + [h(shape=s) for s in (repr(list(shape)), f"({float(n)}, 4)", "(True, 4)", f"('{n}', 4)",
                                    f"({shape!r},)", "(" * 20 + "1" + ",)" * 20, f"({n}L, {rest[0] if rest else 1}L)",
                                    "(" + "9" * 40 + ",)")]
            + [h(descr=repr(d)) for d in ("<f4", ">f8", "<f2", "<i8", "<u2", "|u1", "<c16", "|O", "|b1", "<M8[ns]",
                                          "|V32", "<U8", "float64", "f8,f8", "", "garbage", "<f8[2]")]
            + [h(descr="[('a', '<f8'), ('b', '<f8')]"), h(descr="('<f8', (4,))"), h(fortran=repr(not fortran)),
               h(fortran="0"), h(fortran="'False'"), h(extra="'extra': 1, "),
               f"{{'descr': {descr!r}, 'shape': {shape!r}}}",
               f"{{'descr': __import__('os').system('touch PWNED'), 'fortran_order': False, 'shape': {shape!r}, }}",
               f"{{'descr': {descr!r}, 'fortran_order': False, 'shape': {shape!r}, '__class__': open('PWNED', 'w')}}",
               f'{{"descr": "{descr}", "fortran_order": false, "shape": {list(shape)}}}',
               h()[:-10], h() + " junk", h().replace("'", '"'), "[1, 2, 3]", "",
               h(descr="'<f\\x38'"), h(extra="'\u00fc': 1, "), h(extra="'descr': '|O', ")])


def m_npy_header(seed, rng):
    entries = list(seed.entries)
    i = rng.randrange(len(entries))
    name, payload, method = entries[i]
    header, data = _npy_parts(payload)
    text = rng.choice(_hostile_headers(header))
    version = rng.choice(((1, 0), (1, 0), (2, 0), (3, 0), (9, 9), (0, 0)))
    body = _raw_npy(text, data, version)
    if rng.random() < 0.25:  # the length field lies
        size_format = "<H" if version[0] == 1 else "<I"
        true = struct.unpack_from(size_format, body, 8)[0]
        lie = rng.choice((0, 1, true - 16, true + 16, 0xFFFF, 10_001, 2 ** 31 - 1 if size_format == "<I" else 0xFFFF))
        body = body[:8] + struct.pack(size_format, max(0, lie)) + body[8 + struct.calcsize(size_format):]
        text += f" (length field {lie})"
    entries[i] = (name, body, method)
    return _zip(entries), f"{name} header {version} {text!r}"


def m_npy_numbers(seed, rng):
    entries = list(seed.entries)
    i = rng.randrange(len(entries))
    name, payload, method = entries[i]
    header, data = _npy_parts(payload)
    dtype = np.dtype(header["descr"])
    values = bytearray(data)
    count = len(values) // dtype.itemsize
    where = [rng.randrange(count) for _ in range(rng.randint(1, 6))]
    for k in where:
        if dtype.kind == "f":
            with np.errstate(over="ignore"):
                word = np.array(rng.choice(SPECIAL_FLOATS), dtype=dtype).tobytes()
        else:
            word = bytes(rng.randrange(256) for _ in range(dtype.itemsize))
        values[k * dtype.itemsize:(k + 1) * dtype.itemsize] = word
    entries[i] = (name, payload[:len(payload) - len(data)] + bytes(values), method)
    return _zip(entries), f"{name} values {where} changed"


def m_npy_resize(seed, rng):
    entries = list(seed.entries)
    i = rng.randrange(len(entries))
    name, payload, method = entries[i]
    k = rng.randint(1, 64)
    payload = payload[:-k] if rng.random() < 0.5 else payload + bytes(rng.randrange(256) for _ in range(k))
    entries[i] = (name, payload, method)
    return _zip(entries), f"{name} resized by {k} bytes"


NPY_MUTATIONS = (m_npy_header, m_npy_numbers, m_npy_resize)


# CSV text

BAD_NUMBERS = ("nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e309", "-1e309", "1e-320", "-0", "0", "", " ",
               "1e", "0x10", "1_0", "\uff11", "1.5.2", "--1", "+1", "1d5", '"1"', "'1'", "1 2", "nan(0x1)",
               "1" * 400, "0." + "9" * 5000, "\x00", "\t", "1;2", "e5", ".", "+", "1e99999", "-", "true")


def _text_lines(seed) -> list[str]:
    return seed.data.decode().splitlines()


def _join(lines: list[str], ending: str = "\n") -> bytes:
    return (ending.join(lines) + ending).encode("utf-8", "surrogateescape")


def m_csv_number(seed, rng):
    lines = _text_lines(seed)
    changes = []
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(1, len(lines))
        cells = lines[i].split(",")
        j = rng.randrange(len(cells))
        cells[j] = rng.choice(BAD_NUMBERS)
        lines[i] = ",".join(cells)
        changes.append((i + 1, j, cells[j][:12]))
    return _join(lines), f"numbers changed {changes}"


def m_csv_long_line(seed, rng):
    lines = _text_lines(seed)
    i = rng.randrange(len(lines))
    long = rng.choice(("1" * 200_000, "," * 100_000, " " * 500_000, ",".join(["0.5"] * 20_000),
                       "0." + "3" * 200_000, "#" + "x" * 300_000))
    if rng.random() < 0.5:
        lines[i] = long
    else:
        lines.insert(i, long)
    return _join(lines), f"a line of {len(long):,} characters at line {i + 1}"


def m_csv_not_utf8(seed, rng):
    data = bytearray(seed.data)
    pos = rng.randrange(len(data) + 1)
    junk = rng.choice((b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xe9", b"\x00", b"\xfe\xff", b"\xef\xbb\xbf",
                       b"\x80\x80\x80"))
    data[pos:pos] = junk
    return bytes(data), f"bytes {junk!r} inserted at {pos}"


def m_csv_encoding(seed, rng):
    text = seed.data.decode()
    how = rng.randrange(5)
    if how == 0:
        return b"\xef\xbb\xbf" + seed.data, "UTF-8 BOM"
    if how == 1:
        return text.encode("utf-16"), "UTF-16 with BOM"
    if how == 2:
        return text.replace("\n", "\r\n").encode(), "CRLF line ends"
    if how == 3:
        return text.replace("\n", "\r").encode(), "CR line ends"
    return text.encode("utf-32"), "UTF-32"


def m_csv_structure(seed, rng):
    lines = _text_lines(seed)
    header = lines[0].split(",")
    how = rng.randrange(14)
    i = rng.randrange(1, len(lines))
    if how == 0:
        cells = lines[i].split(",")
        del cells[rng.randrange(len(cells))]
        lines[i] = ",".join(cells)
    elif how == 1:
        lines[i] += ",1.0"
    elif how == 2:
        lines.insert(i, lines[0])
    elif how == 3:
        del lines[0]
    elif how == 4:  # columns are named: a permutation of header and rows together is the same file
        order = list(range(len(header)))
        rng.shuffle(order)
        lines = [",".join(line.split(",")[k] for k in order) if len(line.split(",")) == len(order) else line
                 for line in lines]
    elif how == 5:
        lines[0] = lines[0].upper()
    elif how == 6:
        lines[0] = "# " + lines[0]
    elif how == 7:
        for _ in range(rng.randint(1, 5)):
            lines.insert(rng.randrange(1, len(lines) + 1), rng.choice(("", "   ", ",,,", "\t")))
    elif how == 8:
        header[rng.randrange(len(header))] = rng.choice(("q0_v", "p2_x", "", "q0_x", "Q1_W "))
        lines[0] = ",".join(header)
    elif how == 9:
        lines = lines[: rng.randint(0, len(lines))]
    elif how == 10:
        body = lines[1:]
        rng.shuffle(body)
        lines = lines[:1] + body * rng.randint(1, 50)
    elif how == 11:
        lines[i] = '"' + lines[i]
    elif how == 12:
        lines[i] = lines[i].replace(",", ", ")
    else:
        lines[i] = "# a comment"
    return _join(lines), f"structure change {how} at line {i + 1}"


TEXT_MUTATIONS = (m_csv_number, m_csv_long_line, m_csv_not_utf8, m_csv_encoding, m_csv_structure)


# --------------------------------------------------------------------------- the formats


@dataclass(frozen=True)
class Format:
    """A reader under test: its seed maker, command, independent reader, expected result, mutation families."""

    suffix: str
    make: Callable[[Path], None]
    command: str  # "interpolate" or "trajectory"
    arrays: Callable[[Path], dict[str, np.ndarray]]
    expected: Callable[[dict[str, np.ndarray], np.dtype], dict[str, np.ndarray]]
    families: tuple[tuple[Callable, ...], ...]


NPZ_FAMILIES = (BYTE_MUTATIONS, ZIP_MUTATIONS, NPY_MUTATIONS)
FORMATS = {
    "npz-stored": Format(".npz", seed_npz_stored, "interpolate", _npz_arrays, _expected_pairs, NPZ_FAMILIES),
    "npz-compressed": Format(".npz", seed_npz_compressed, "interpolate", _npz_arrays, _expected_pairs, NPZ_FAMILIES),
    "npz-mixed": Format(".npz", seed_npz_mixed, "interpolate", _npz_arrays, _expected_pairs, NPZ_FAMILIES),
    "npz-keyframes": Format(".npz", seed_npz_keyframes, "trajectory", _npz_arrays, _expected_keyframes,
                            NPZ_FAMILIES),
    "csv": Format(".csv", seed_csv, "interpolate", _csv_arrays, _expected_pairs, (BYTE_MUTATIONS, TEXT_MUTATIONS)),
}


@dataclass
class Seed:
    data: bytes
    entries: list[tuple[str, bytes, int]] | None  # the zip entries of an .npz seed


def _seed(fmt: Format, folder: Path) -> Seed:
    path = folder / f"seed{fmt.suffix}"
    fmt.make(path)
    data = path.read_bytes()
    path.unlink()
    entries = None
    if fmt.suffix == ".npz":
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            entries = [(i.filename, zf.read(i), i.compress_type) for i in zf.infolist()]
    return Seed(data, entries)


# --------------------------------------------------------------------------- running one case


def _bench_memory():
    """bench/memory.py, whose peak-RSS helpers (reset VmHWM, read /proc/self/status) the cases use."""
    spec = importlib.util.spec_from_file_location("bench_memory", Path(__file__).parents[1] / "bench" / "memory.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MEMORY = _bench_memory()


def _rss() -> tuple[int, int]:
    """(VmRSS, VmHWM) of this process in bytes."""
    return MEMORY._status_kib("VmRSS") * 1024, MEMORY._status_kib("VmHWM") * 1024


def _argv(fmt: Format, path: Path, out: Path, extra: tuple[str, ...]) -> list[str]:
    when = SAMPLES if fmt.command == "trajectory" else STEPS
    return [fmt.command, str(path), "-o", str(out), *when, "--backend", "numpy", "--chunk", "7", *extra]


def _read_output(out: Path, fmt: Format) -> dict[str, np.ndarray]:
    if out.suffix == ".npz":
        return _npz_arrays(out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an output of no pairs: NumPy notes that it holds no data
        table = np.loadtxt(out, delimiter=",", skiprows=1, ndmin=2)
    header = out.read_text().splitlines()[0].split(",")
    m = len(SAMPLES) - 1 if fmt.command == "trajectory" else int(STEPS[1])
    rows = len(table) // m
    got = {"q": table[:, 3:7].reshape(rows, m, 4)}
    if "p_x" in header:
        got["p"] = table[:, 7:10].reshape(rows, m, 3)
    return got


def run_case(fmt: Format, data: bytes, folder: Path, out_suffix: str,
             extra: tuple[str, ...] = ()) -> tuple[int, str, float, int | None, list[str]]:
    """Run one input through the library's reader and the command (``extra`` arguments); (exit status,
    stderr, seconds of the command, peak bytes above the baseline of both or None, contract violations)."""
    path = folder / f"in{fmt.suffix}"
    out = folder / f"out{out_suffix}"
    path.write_bytes(data)
    problems = []
    library_refused = False
    measured = MEMORY._reset_peak()
    before, _ = _rss()
    try:
        _read_with_library(fmt, path)
    except qio.InputError as exc:
        library_refused = True
        if path.name not in str(exc):
            problems.append(f"the library's InputError does not name the file: {exc}")
    except Exception as exc:  # the contract: nothing but InputError
        problems.append(f"the library's reader raised {type(exc).__name__}: {exc}")
    stdout, stderr = io.StringIO(), io.StringIO()
    started = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(stdout), \
            contextlib.redirect_stderr(stderr):
        warnings.simplefilter("always")
        try:
            rc = cli.main(_argv(fmt, path, out, extra))
        except BaseException as exc:  # whatever escapes main breaks the contract
            rc = None
            problems.append(f"main raised {type(exc).__name__}: {exc}")
    seconds = time.perf_counter() - started
    peak = _rss()[1] - before if measured else None
    err = stderr.getvalue()
    problems += [f"warning: {w.category.__name__}: {w.message}" for w in caught]
    if seconds > TIME_LIMIT:
        problems.append(f"took {seconds:.1f} s")
    if peak is not None and peak > PEAK_LIMIT:
        problems.append(f"peak memory {peak / 2 ** 20:.0f} MiB above the baseline")
    if (folder / "PWNED").exists():
        problems.append("code in a header ran")
    left = sorted(os.listdir(folder))
    if rc == 2:
        lines = err.strip().splitlines()
        if len(lines) != 1 or not lines[0].startswith("quatpose: error: "):
            problems.append(f"exit 2 without exactly one error line: {err!r}")
        elif EXCEPTION_NAME.search(lines[0]):
            problems.append(f"the error line names an exception: {lines[0]}")
        if left != [path.name]:
            problems.append(f"left behind after a refusal: {left}")
    elif rc == 0:
        if library_refused:
            problems.append("exit 0 on an input the library's reader refuses")
        problems += _check_result(fmt, path, out)
        if left != sorted([path.name, out.name]):
            problems.append(f"files after success: {left}")
    elif rc is not None:
        problems.append(f"exit {rc}: {err.strip()}")
    if "Traceback" in err:
        problems.append("a traceback on stderr")
    with contextlib.suppress(FileNotFoundError):
        out.unlink()
    for name in os.listdir(folder):
        if name != path.name:
            os.unlink(folder / name)
    return rc, err.strip(), seconds, peak, problems


def _check_result(fmt: Format, path: Path, out: Path) -> list[str]:
    """Exit 0: the output must be the library's result on the input as the independent reader parses it."""
    try:
        arrays = fmt.arrays(path)
    except Exception as exc:  # whatever the independent reader refuses
        return [f"exit 0 on an input the independent reader refuses ({type(exc).__name__}: {exc})"]
    got = _read_output(out, fmt)
    try:
        with np.errstate(invalid="ignore", over="ignore"):  # as the reader casts (io._quietly)
            expected = fmt.expected(arrays, got["q"].dtype)
    except Exception as exc:  # whatever the library refuses
        return [f"exit 0 on an input the library refuses ({type(exc).__name__}: {exc})"]
    problems = []
    for key, want in expected.items():
        tol = 1e-12 if got["q"].dtype == np.float64 else 2e-6
        if key not in got or got[key].shape != want.shape:
            problems.append(f"output {key}: shape {getattr(got.get(key), 'shape', None)}, expected {want.shape}")
        elif not np.allclose(got[key], want, rtol=tol, atol=tol, equal_nan=False):
            problems.append(f"output {key} differs from the library's result")
    return problems


# --------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def warm():
    """The numpy backend and the command's imports loaded, so the first case's peak memory is its own;
    one argument parser for all cases (building one is 40% of a case: argparse's gettext look-ups)."""
    quatpose.slerp(quatpose.random(2, seed=0), quatpose.random(2, seed=1), 0.5, backend="numpy")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(cli, "build_parser", functools.lru_cache(cli.build_parser))
        yield


@pytest.mark.parametrize("name", list(FORMATS))
def test_mutations(tmp_path, monkeypatch, name, warm):
    monkeypatch.chdir(tmp_path)  # where the code of a hostile header would leave its marker file
    fmt = FORMATS[name]
    seed = _seed(fmt, tmp_path)
    rc, err, _, _, problems = run_case(fmt, seed.data, tmp_path, ".npz")
    assert rc == 0 and not problems, f"the seed itself: {err} {problems}"
    counts = {0: 0, 2: 0, "other": 0}
    worst_time = worst_peak = 0.0
    failures = []
    try:
        for i in range(CASES):
            rng = random.Random(f"{name}:{i}")
            mutation = rng.choice(rng.choice(fmt.families))
            data, what = mutation(seed, rng)
            faulthandler.dump_traceback_later(120, exit=True)  # a hang kills the run with the stacks
            out_suffix = ".csv" if i % 5 == 4 else ".npz"
            extra = ("--dtype", "float32") if i % 7 == 3 and out_suffix == ".npz" else ()
            rc, err, seconds, peak, problems = run_case(fmt, data, tmp_path, out_suffix, extra)
            counts[rc if rc in (0, 2) and not problems else "other"] += 1
            worst_time = max(worst_time, seconds)
            worst_peak = max(worst_peak, peak or 0)
            if problems:
                failures.append(f"case {i} ({mutation.__name__}: {what[:200]}): exit {rc}, {err[:300]!r}: {problems}")
    finally:
        faulthandler.cancel_dump_traceback_later()
    if TABLE:
        with open(TABLE, "a") as f:
            f.write(f"| {name} | {CASES:,} | {counts[0]:,} | {counts[2]:,} | {counts['other']} | "
                    f"{worst_time:.2f} s | {worst_peak / 2 ** 20:.1f} MiB |\n")
    assert not failures, f"{len(failures)} of {CASES} cases broke the contract:\n" + "\n".join(failures[:15])
    assert counts[0] > 0 and counts[2] > 0, counts  # both outcomes are exercised

