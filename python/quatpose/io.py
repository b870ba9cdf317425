"""Reading and writing pose files, streamed in chunks, never unpickling.

This is the file layer of the ``quatpose`` command line (:mod:`quatpose.cli`);
it is importable on its own.

Input formats
-------------
Pose pairs (``quatpose interpolate``), ``.npz``:
    ``q0``, ``q1``: (N, 4) quaternions (x, y, z, w), or (w, x, y, z) with
    ``scalar_first=True``; *or* ``frames0``, ``frames1``: (N, 3, 3) frames,
    where row k is the k-th axis vector of the frame in F's coordinates
    (``frames[i, 0]`` is the frame's x axis).  Optional ``p0``, ``p1``: (N, 3)
    positions.  Any real dtype (float16 is read as float32); no other arrays.

Pose pairs, ``.csv``: one header line naming the columns, then one line per
pair; comma-separated, columns in any order, names case-insensitive; blank
lines are skipped and a leading ``#`` on the header line is ignored (as
``numpy.savetxt`` writes it)::

    q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w[,p0_x,p0_y,p0_z,p1_x,p1_y,p1_z]

or, for frames, ``f0_<axis><component>`` and ``f1_<axis><component>`` for
axis and component in x, y, z (``f0_xy`` is the y component of the start
frame's x axis, i.e. ``frames0[i, 0, 1]``)::

    f0_xx,f0_xy,f0_xz,f0_yx,f0_yy,f0_yz,f0_zx,f0_zy,f0_zz,f1_xx,...,f1_zz[,p0_x,...,p1_z]

Columns are named, so ``scalar_first`` does not change how a CSV is read.
The text (UTF-8; lines end in ``\n``, ``\r\n`` or ``\r``) is parsed in
blocks of whole lines by pyarrow's C++ parser; a block it refuses is parsed
again line by line, in Python, to name the first bad line.

Keyframes (``quatpose trajectory``), ``.npz``: ``times`` (K,) shared by all
trajectories or (B, K) one row per trajectory, strictly increasing; ``q``
(B, K, 4) or (K, 4) (one trajectory), or ``frames`` (B, K, 3, 3) or
(K, 3, 3); optional ``p`` (B, K, 3) or (K, 3).

Output formats
--------------
``.npz`` (uncompressed, so it can be memory-mapped again): ``t`` (M,) (or
(B, M) for per-trajectory times) in float64 whatever the poses' dtype,
``q`` (N, M, 4), ``p`` (N, M, 3) when positions were given, ``R`` (N, M, 3, 3) rotation matrices (columns are the
rotated axes) with ``matrices=True``.  ``.csv``: one line per (pair, step):
``pair,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z][,R_00,R_01,...,R_22]``
(``q_w`` first with ``scalar_first``; ``R_ij`` is row i, column j), every
number with the fewest digits that read back to the same value: ``t`` as
float64, the poses in their dtype (float64 or float32).

Streaming and safety
--------------------
* Input is read in chunks of rows.  Members of an ``.npz`` that are stored
  uncompressed (``numpy.savez``) are memory-mapped; compressed members
  (``numpy.savez_compressed``) are decompressed as a stream, chunk by chunk
  (a compressed Fortran-order member is read whole).  The CRC-32 of every
  member is checked as it is read, so a corrupted file is refused even where
  the damage falls inside the numbers.  A CSV file is read twice: once to
  count its lines, once to parse them.
* Nothing in an ``.npz`` is trusted before it is checked: the zip
  directory's offsets and sizes against the file (every entry inside the
  archive, named once, not overlapping another, its local header agreeing),
  each ``.npy`` header parsed as a literal by a parser of its own (never
  evaluated; at most 10,000 bytes and 8 levels deep), its shape and dtype
  against the member's size.  Stored and deflated members are read (what
  ``numpy.savez`` and ``numpy.savez_compressed`` write).
* ``allow_pickle`` is never enabled: headers are parsed without unpickling
  and an array of Python objects is refused before any of its bytes are read.
* Output goes to a temporary file in the target's folder, written chunk by
  chunk, and is renamed over the target only when complete; every member of a
  chunk is written as it is computed (for ``.npz``: into one temporary ``.npy``
  per member next to the target, see :class:`NpzBlockWriter`, copied into the
  archive at the end).  On any error or interrupt the temporary files are
  removed.  An existing target is kept unless ``force=True``.

Every problem with a file raises :class:`InputError` (a ``ValueError``) with a
one-line message.
"""
from __future__ import annotations

import contextlib
import csv
import io as _io
import math
import os
import re
import secrets
import shutil
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from . import _validation as v

__all__ = [
    "InputError",
    "PairChunk",
    "PairSource",
    "KeyframeSource",
    "open_pairs",
    "open_keyframes",
    "atomic_output",
    "check_output_path",
    "check_request_fits",
    "NpzBlockWriter",
    "CsvPoseWriter",
    "CSV_QUATERNION_COLUMNS",
    "CSV_FRAME_COLUMNS",
    "CSV_POSITION_COLUMNS",
    "csv_output_columns",
    "to_scalar_last",
    "to_scalar_first",
]


class InputError(ValueError):
    """A file that cannot be used: unreadable, corrupt, wrong keys or shapes, bad CSV line, bad output path."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))  # always one line


# --------------------------------------------------------------------------- small helpers

CSV_QUATERNION_COLUMNS: tuple[str, ...] = tuple(f"q{i}_{c}" for i in (0, 1) for c in "xyzw")
CSV_FRAME_COLUMNS: tuple[str, ...] = tuple(f"f{i}_{a}{c}" for i in (0, 1) for a in "xyz" for c in "xyz")
CSV_POSITION_COLUMNS: tuple[str, ...] = tuple(f"p{i}_{c}" for i in (0, 1) for c in "xyz")

_SCALAR_LAST = [1, 2, 3, 0]  # (w, x, y, z) -> (x, y, z, w)
_SCALAR_FIRST = [3, 0, 1, 2]  # (x, y, z, w) -> (w, x, y, z)


def to_scalar_last(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (x, y, z, w) (a new array)."""
    return np.ascontiguousarray(q[..., _SCALAR_LAST])


def to_scalar_first(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) -> (w, x, y, z) (a new array)."""
    return np.ascontiguousarray(q[..., _SCALAR_FIRST])


def _size_text(size: int) -> str:
    """``7.28 TiB``: a byte count in binary units, as NumPy's MemoryError says it."""
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if size < 1024 or unit == "PiB":
            number = f"{size:.3g}" if size < 1000 else f"{size:,.0f}"
            return f"{size:,} bytes" if unit == "bytes" else f"{number} {unit}"
        size /= 1024


def _exc_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _default_dtype(dtypes: Iterable[np.dtype]) -> np.dtype:
    """float32 when every array is float32 or narrower floats, else float64."""
    dtypes = list(dtypes)
    if dtypes and all(d.kind == "f" and d.itemsize <= 4 for d in dtypes):
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def _check_real_dtype(label: str, dtype: np.dtype) -> None:
    if dtype.hasobject:
        raise InputError(
            f"{label} holds Python objects (a pickled array); quatpose never loads pickled data, "
            "save plain numeric arrays instead"
        )
    if dtype.kind not in "fiu" or dtype.fields is not None or dtype.subdtype is not None:
        raise InputError(f"{label} has dtype {dtype}; expected real numbers (float or integer)")


# --------------------------------------------------------------------------- npz members

# A .npz is trusted only as far as it was checked: the zip directory's offsets and sizes against the
# file and each other, every entry's local header, each .npy header (parsed as a literal, never
# evaluated), the claimed sizes against the header's shape and dtype, and every byte against the CRC-32.
_NPY_MAGIC = b"\x93NUMPY"
_NPY_HEADER_LIMIT = 10000  # bytes; numpy's own limit for loading an untrusted header
_NPY_NESTING_LIMIT = 8  # a real header nests 2 deep (the dict and its shape tuple)
_DEFLATE_MAX_RATIO = 1032  # deflate cannot expand its input more than about this
_LOCAL_HEADER = struct.Struct("<4s22xHH")  # signature, 22 bytes we take from the directory, name and extra lengths
_READ_BLOCK = 1 << 20


def _member_label(path: str, entry: str) -> str:
    return f"{os.path.basename(path)}: member {entry!r}"


@dataclass
class _Member:
    """One array of an ``.npz``: its checked header, where its bytes are, how to read its rows without unpickling."""

    path: str
    key: str
    info: zipfile.ZipInfo
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran: bool
    header_bytes: bytes  # .npy magic + header, for the CRC
    zip_offset: int  # where the entry's stored or deflated bytes start in the file
    data_offset: int | None  # absolute offset of the array data in the file when stored uncompressed

    @property
    def label(self) -> str:
        return _member_label(self.path, self.info.filename)

    def rows(self) -> "_RowReader":
        return _RowReader(self)


class _Inflater:
    """The decompressed bytes of one deflated entry, in order, at most what each read asks for in memory."""

    def __init__(self, path: str, offset: int, size: int, label: str):
        self._label = label
        self._file = open(path, "rb")
        self._file.seek(offset)
        self._left = size  # compressed bytes not read from the file yet
        self._z = zlib.decompressobj(-zlib.MAX_WBITS)

    def read(self, n: int) -> bytes:
        """The next ``n`` bytes, fewer only where the deflate stream ends; InputError for invalid data."""
        parts: list[bytes] = []
        have = 0
        while have < n and not self._z.eof:
            data = self._z.unconsumed_tail
            try:
                if not data and self._left:
                    data = self._file.read(min(self._left, _READ_BLOCK))
                    self._left = self._left - len(data) if data else 0
                piece = self._z.decompress(data, n - have)
            except zlib.error as exc:
                raise InputError(f"{self._label} is corrupted: its deflate data is invalid ({_exc_text(exc)})") from None
            except OSError as exc:
                raise InputError(f"{self._label} cannot be read: {exc.strerror or exc}") from None
            if not piece and not data:
                break
            parts.append(piece)
            have += len(piece)
        return b"".join(parts)

    def ended_exactly(self) -> bool:
        """The deflate stream is complete and ends at the entry's last compressed byte."""
        return self._z.eof and not self._z.unused_data and not self._z.unconsumed_tail and self._left == 0

    def close(self) -> None:
        self._file.close()


class _RowReader:
    """Sequential reader of the rows of one member (first axis); checks the CRC-32 at the end."""

    def __init__(self, member: _Member):
        self.member = member
        self.row_shape = member.shape[1:]
        self.row_bytes = math.prod(self.row_shape) * member.dtype.itemsize
        self.n = member.shape[0] if member.shape else 0
        self.pos = 0
        self._crc = 0
        self._whole: np.ndarray | None = None
        self._inflater: _Inflater | None = None
        self._mmap = None
        try:
            if member.data_offset is not None:
                self._crc = zlib.crc32(member.header_bytes)
                if self.n * self.row_bytes > 0:
                    self._mmap = np.memmap(member.path, dtype=member.dtype, mode="r", offset=member.data_offset,
                                           shape=member.shape, order="F" if member.fortran else "C")
            else:
                self._inflater = _Inflater(member.path, member.zip_offset, member.info.compress_size, member.label)
                self._inflate(len(member.header_bytes), "its .npy header")  # parsed already; read for the CRC
                if member.fortran:  # rows of a Fortran-order array are not contiguous in the stream
                    count = math.prod(member.shape)
                    data = self._inflate(count * member.dtype.itemsize, "its data")
                    self._whole = np.frombuffer(data, dtype=member.dtype).reshape(member.shape, order="F")
        except InputError:
            self.close()
            raise
        except (OSError, ValueError) as exc:  # the file changed since it was opened
            self.close()
            raise InputError(f"{member.label} cannot be read (truncated or corrupted file): {_exc_text(exc)}") from None

    def _inflate(self, size: int, what: str) -> bytes:
        data = self._inflater.read(size)
        if len(data) != size:
            raise InputError(f"{self.member.label} is corrupted: its deflate stream ends inside {what}")
        self._crc = zlib.crc32(data, self._crc)
        return data

    def read(self, count: int) -> np.ndarray:
        """The next ``count`` rows (fewer at the end) as a NumPy array (may be a read-only view)."""
        count = max(0, min(count, self.n - self.pos))
        start, stop = self.pos, self.pos + count
        self.pos = stop
        m = self.member
        if self._whole is not None:
            return self._whole[start:stop]
        if self._mmap is not None:
            block = self._mmap[start:stop]
            if not m.fortran:
                self._crc = zlib.crc32(memoryview(np.ascontiguousarray(block)).cast("B"), self._crc)
            return block
        if self._inflater is not None:
            data = self._inflate(count * self.row_bytes, "its data")
            return np.frombuffer(data, dtype=m.dtype).reshape((count,) + self.row_shape)
        return np.zeros((count,) + self.row_shape, m.dtype)  # a member without data bytes

    def finish(self) -> None:
        """Check the member's CRC-32 once all rows were read; raise InputError on a mismatch."""
        m = self.member
        try:
            if self._inflater is not None:
                if self._inflater.read(1):
                    raise InputError(f"{m.label} holds more data than its .npy header says (corrupted file)")
                if not self._inflater.ended_exactly():
                    raise InputError(f"{m.label} is corrupted: its deflate stream does not end where the zip directory says")
            elif self._mmap is not None and m.fortran:
                self._crc = _crc_of_range(m.path, m.data_offset, m.info.file_size - len(m.header_bytes), self._crc)
            if (self._crc & 0xFFFFFFFF) != m.info.CRC:
                raise InputError(f"{m.label} is corrupted: its CRC-32 does not match the zip directory")
        except OSError as exc:
            raise InputError(f"{m.label} cannot be read: {_exc_text(exc)}") from None
        finally:
            self.close()

    def close(self) -> None:
        if self._inflater is not None:
            with contextlib.suppress(OSError):
                self._inflater.close()
            self._inflater = None
        self._mmap = None


def _crc_of_range(path: str, offset: int, size: int, crc: int) -> int:
    """``crc`` continued over ``size`` bytes of ``path`` from ``offset``, read a block at a time."""
    with open(path, "rb") as f:
        f.seek(offset)
        while size > 0:
            block = f.read(min(size, _READ_BLOCK))
            if not block:
                raise OSError("the file is shorter than when it was opened")
            crc = zlib.crc32(block, crc)
            size -= len(block)
    return crc


_NPY_TOKEN = re.compile(r"""\s*(?:('[^'\\\n]*'|"[^"\\\n]*")|([+-]?\d+)(L?)|(True|False)|([{}()\[\]:,]))""")
_CLOSING = {"{": "}", "(": ")", "[": "]"}


def _npy_literal(text: str, long_integers: bool) -> Any:
    """The literal of a ``.npy`` header: dicts, tuples, lists, strings, integers, booleans; nothing is evaluated.

    ``long_integers``: accept Python 2's ``20L`` (NumPy does in format versions 1.0 and 2.0).  ValueError
    saying what is wrong for anything else (names, calls, operators, escapes, deep nesting).
    """
    text = text.rstrip()  # the padding spaces and the newline
    tokens: list[tuple[str, Any]] = []
    pos = 0
    while pos < len(text):
        match = _NPY_TOKEN.match(text, pos)
        if match is None:
            pos = len(text) - len(text[pos:].lstrip())
            raise ValueError(f"unexpected {text[pos:pos + 24]!r} at character {pos}")
        string, number, long_suffix, boolean, punct = match.groups()
        if string is not None:
            tokens.append(("value", string[1:-1]))
        elif number is not None:
            if long_suffix and not long_integers:
                raise ValueError(f"a Python 2 integer {number}L at character {pos} (only format versions 1.0 and 2.0)")
            if len(number) > 30:
                raise ValueError(f"a number of {len(number)} digits at character {pos}")
            tokens.append(("value", int(number)))
        elif boolean is not None:
            tokens.append(("value", boolean == "True"))
        else:
            tokens.append(("punct", punct))
        pos = match.end()

    def expect(i: int, what: str) -> tuple[str, Any]:
        if i >= len(tokens):
            raise ValueError(f"the header ends where {what} was expected")
        return tokens[i]

    def parse(i: int, depth: int) -> tuple[Any, int]:
        kind, token = expect(i, "a value")
        if kind == "value":
            return token, i + 1
        if token not in _CLOSING:
            raise ValueError(f"unexpected {token!r}")
        if depth >= _NPY_NESTING_LIMIT:
            raise ValueError(f"nested more than {_NPY_NESTING_LIMIT} deep")
        closing, items, i = _CLOSING[token], [], i + 1
        comma = False  # whether the last item was followed by a comma
        while expect(i, repr(closing)) != ("punct", closing):
            if items and not comma:
                raise ValueError(f"expected ',' or {closing!r}, got {expect(i, '')[1]!r}")
            item, i = parse(i, depth + 1)
            if token == "{":
                if expect(i, "':'") != ("punct", ":"):
                    raise ValueError(f"expected ':' after the key {item!r}")
                value, i = parse(i + 1, depth + 1)
                item = (item, value)
            items.append(item)
            comma = expect(i, repr(closing)) == ("punct", ",")
            i += comma
        if token == "[":
            return items, i + 1
        if token == "(":
            return (items[0] if len(items) == 1 and not comma else tuple(items)), i + 1
        keys = [k for k, _ in items]
        if not all(isinstance(k, str) for k in keys) or len(set(keys)) != len(keys):
            raise ValueError(f"the dict's keys must be distinct strings, got {keys}")
        return dict(items), i + 1

    value, end = parse(0, 0)
    if end != len(tokens):
        raise ValueError(f"unexpected {tokens[end][1]!r} after the header's dict")
    return value


_NPY_VERSIONS = {(1, 0): ("<H", "latin1"), (2, 0): ("<I", "latin1"), (3, 0): ("<I", "utf-8")}
_NPY_DESCR = re.compile(r"[<>|=]?[A-Za-z]\d*(\[\w+\])?")


def _parse_npy_header(head: bytes, path: str, entry: str) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """(shape, Fortran order, dtype, header length) of the ``.npy`` member ``entry`` that starts with ``head``.

    ``head`` holds the whole header when there is one (the first bytes of the member, up to the
    header limit); InputError ``bad .npy header in member ...`` for anything that is not a valid one.
    """

    def bad(why: str) -> InputError:
        return InputError(f"{os.path.basename(path)}: bad .npy header in member {entry!r}: {why}")

    if not head.startswith(_NPY_MAGIC):
        raise bad("it does not start with the .npy magic \\x93NUMPY (corrupted file)")
    version = tuple(head[6:8])
    if len(version) < 2 or version not in _NPY_VERSIONS:
        raise bad(f"unsupported .npy format version {'.'.join(map(str, version)) or 'missing'} (corrupted file?)")
    length_format, encoding = _NPY_VERSIONS[version]
    start = 8 + struct.calcsize(length_format)
    if len(head) < start:
        raise bad("the member ends inside the header (truncated or corrupted file)")
    length = struct.unpack_from(length_format, head, 8)[0]
    if length > _NPY_HEADER_LIMIT:
        raise bad(f"it claims {length:,} bytes, more than the {_NPY_HEADER_LIMIT:,} a .npy header may have")
    if start + length > len(head):
        raise bad("the member ends inside the header (truncated or corrupted file)")
    try:
        header = _npy_literal(head[start:start + length].decode(encoding), long_integers=version < (3, 0))
    except UnicodeDecodeError:
        raise bad(f"it is not {encoding} text") from None
    except ValueError as exc:
        raise bad(f"{exc}; expected a literal dict of 'descr', 'fortran_order' and 'shape'") from None
    if not isinstance(header, dict) or set(header) != {"descr", "fortran_order", "shape"}:
        got = sorted(header) if isinstance(header, dict) else type(header).__name__
        raise bad(f"expected a dict of 'descr', 'fortran_order' and 'shape', got {got}")
    shape, fortran, descr = header["shape"], header["fortran_order"], header["descr"]
    if not isinstance(shape, tuple) or not all(type(s) is int for s in shape):
        raise bad(f"'shape' must be a tuple of integers, got {shape!r}")
    if any(s < 0 for s in shape):
        raise bad(f"'shape' {shape} has a negative dimension")
    if not isinstance(fortran, bool):
        raise bad(f"'fortran_order' must be True or False, got {fortran!r}")
    if not isinstance(descr, str):
        raise InputError(f"{_member_label(path, entry)} has a structured dtype (named fields); "
                         "expected real numbers (float or integer)")
    try:
        if not _NPY_DESCR.fullmatch(descr):
            raise TypeError(descr)
        dtype = np.dtype(descr)
    except (TypeError, ValueError):
        raise bad(f"'descr' {descr!r} is not a NumPy type string such as '<f8'") from None
    return shape, fortran, dtype, start + length


def _npz_member(path: str, raw, info: zipfile.ZipInfo, directory_start: int) -> _Member:
    """The member of ``info``, its zip entry and .npy header checked against the file (no data read)."""
    name = os.path.basename(path)
    entry = info.filename
    label = _member_label(path, entry)
    if not entry.endswith(".npy"):
        raise InputError(f"{name} holds {entry!r}, which is not a .npy array")
    if info.flag_bits & 0x2041:  # traditional, strong, central-directory encryption
        raise InputError(f"{label} is encrypted")
    if info.flag_bits & 0x20:
        raise InputError(f"{label} holds patch data for another file (zip flag bit 5), not an array")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise InputError(f"{label} uses zip compression method {info.compress_type}; quatpose reads stored and "
                         "deflated members (numpy.savez, numpy.savez_compressed)")
    if not 0 <= info.header_offset <= directory_start - _LOCAL_HEADER.size:
        raise InputError(f"{label}: its entry offset {info.header_offset:,} is outside the archive's "
                         f"{directory_start:,} bytes of entries (truncated or corrupted file)")
    raw.seek(info.header_offset)
    local = raw.read(_LOCAL_HEADER.size)
    signature, name_size, extra_size = _LOCAL_HEADER.unpack(local.ljust(_LOCAL_HEADER.size, b"\0"))
    if signature != b"PK\x03\x04":
        raise InputError(f"{label}: bad zip entry header (truncated or corrupted file)")
    local_name = raw.read(name_size)
    if local_name != info.orig_filename.encode("utf-8" if info.flag_bits & 0x800 else "cp437"):
        raise InputError(f"{label}: its entry header names {local_name.decode('cp437')[:40]!r} "
                         "(corrupted or tampered archive)")
    zip_offset = info.header_offset + _LOCAL_HEADER.size + name_size + extra_size
    if zip_offset + info.compress_size > directory_start:
        raise InputError(f"{label} is truncated: its {info.compress_size:,} bytes run past the archive's entries "
                         "(truncated or corrupted file)")
    stored = info.compress_type == zipfile.ZIP_STORED
    if stored and info.compress_size != info.file_size:
        raise InputError(f"{label} is corrupted: stored, yet the zip directory gives it {info.compress_size:,} "
                         f"bytes in the file and {info.file_size:,} bytes of data")
    if not stored and info.file_size > info.compress_size * _DEFLATE_MAX_RATIO + 1024:  # + slack for tiny ones
        raise InputError(f"{label} is corrupted: the zip directory claims {_size_text(info.file_size)} of data "
                         f"from {info.compress_size:,} deflated bytes, more than deflate can expand")
    head_size = min(info.file_size, 12 + _NPY_HEADER_LIMIT)
    if stored:
        raw.seek(zip_offset)
        head = raw.read(head_size)
    else:
        inflater = _Inflater(path, zip_offset, info.compress_size, label)
        try:
            head = inflater.read(head_size)
        finally:
            inflater.close()
    shape, fortran, dtype, header_size = _parse_npy_header(head, path, entry)
    _check_real_dtype(label, dtype)
    data_size = math.prod(shape) * dtype.itemsize
    if header_size + data_size != info.file_size:
        raise InputError(f"{label}: its .npy header says {v._shape_str(shape)} {dtype} ({_size_text(data_size)} "
                         f"of data), the zip directory {_size_text(info.file_size - header_size)} "
                         "(truncated or corrupted file)")
    return _Member(path, entry[:-4], info, shape, dtype, fortran, head[:header_size], zip_offset,
                   zip_offset + header_size if stored else None)


def _open_npz(path: str) -> dict[str, _Member]:
    """The members of an ``.npz`` file, by key, its directory and headers checked (no data read)."""
    name = os.path.basename(path)
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise InputError(f"input file not found: {path}") from None
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if os.path.isdir(path):
        raise InputError(f"input is a folder, not a file: {path}")
    if size == 0:
        raise InputError(f"{name} is empty (0 bytes)")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            directory_start = zf.start_dir  # the entries lie before the central directory
    except PermissionError:
        raise InputError(f"cannot read {path}: permission denied") from None
    # NotImplementedError: a directory entry claims a zip version zipfile does not know
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
        with open(path, "rb") as f:
            magic = f.read(6)
        if magic == _NPY_MAGIC:
            raise InputError(f"{name} is a .npy file, not an .npz archive; save it with numpy.savez") from None
        raise InputError(f"{name} is not a valid .npz (zip) file: truncated or corrupted ({_exc_text(exc)})") from None
    members: dict[str, _Member] = {}
    extents: list[tuple[int, int, str]] = []
    try:
        with open(path, "rb") as raw:
            for info in infos:
                if info.filename.endswith("/"):  # a folder (ZipInfo.is_dir fails on an empty name)
                    continue
                member = _npz_member(path, raw, info, directory_start)
                if member.key in members:
                    raise InputError(f"{name} holds the member {info.filename!r} twice (corrupted or tampered archive)")
                members[member.key] = member
                extents.append((info.header_offset, member.zip_offset + info.compress_size, info.filename))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    extents.sort()
    for (_, end, first), (start, _, second) in zip(extents, extents[1:]):
        if start < end:
            raise InputError(f"{name}: members {first!r} and {second!r} overlap in the file (corrupted or tampered archive)")
    return members


def _quietly(chunks: Iterator[Any]) -> Iterator[Any]:
    """``chunks``, each made with NumPy's floating-point warnings off: casting a file's numbers to the
    compute dtype turns a signaling NaN or a value beyond float32 into NaN or inf, which the checks
    after reading name by row; NumPy's RuntimeWarning would only add a line to stderr naming nothing."""
    try:
        while True:
            with np.errstate(invalid="ignore", over="ignore"):
                chunk = next(chunks, None)
            if chunk is None:
                return
            yield chunk
    finally:
        chunks.close()


def _check_keys(name: str, members: dict[str, _Member], allowed: Sequence[str], expected: str) -> None:
    unknown = [k for k in members if k not in allowed]
    if unknown:
        raise InputError(f"{name}: unexpected array {unknown[0]!r} (expected {expected})")


# --------------------------------------------------------------------------- pose pairs


@dataclass
class PairChunk:
    """Rows ``start:start+len`` of a pair file, as float arrays in the compute dtype, scalar last."""

    start: int
    r0: np.ndarray  # (n, 4) quaternions or (n, 3, 3) frames
    r1: np.ndarray
    p0: np.ndarray | None
    p1: np.ndarray | None
    lines: np.ndarray | None = None  # CSV line number of each row

    def __len__(self) -> int:
        return len(self.r0)

    def where(self, i: int) -> str:
        """Human name of row ``i`` of this chunk: ``pair 17`` or ``pair 17 (line 19)``."""
        text = f"pair {self.start + i}"
        if self.lines is not None:
            text += f" (line {int(self.lines[i])})"
        return text


@dataclass
class PairSource:
    """An opened pair file: what it holds and a chunk iterator (one pass per call)."""

    path: str
    kind: str  # "quaternions" or "frames"
    n: int
    file_dtype: np.dtype
    has_positions: bool
    _chunks: Callable[[int, np.dtype], Iterator[PairChunk]] = field(repr=False)

    def chunks(self, size: int, dtype: Any = None) -> Iterator[PairChunk]:
        """Iterate over the file in chunks of ``size`` rows, cast to ``dtype`` (default: the file's)."""
        return _quietly(self._chunks(max(1, int(size)), np.dtype(dtype or self.file_dtype)))


def open_pairs(path: str, *, scalar_first: bool = False) -> PairSource:
    """Open a pose-pair file (``.npz`` or ``.csv``, see the module docstring) for chunked reading."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        return _open_pairs_npz(path, scalar_first)
    if ext == ".csv":
        return _open_pairs_csv(path)
    raise InputError(f"unsupported input format {ext or '(no extension)'!r} for {path}: use .npz or .csv")


_PAIR_EXPECTED = "q0, q1 or frames0, frames1, and optionally p0, p1"


def _open_pairs_npz(path: str, scalar_first: bool) -> PairSource:
    name = os.path.basename(path)
    members = _open_npz(path)
    _check_keys(name, members, ("q0", "q1", "frames0", "frames1", "p0", "p1"), _PAIR_EXPECTED)
    has_q = "q0" in members or "q1" in members
    has_f = "frames0" in members or "frames1" in members
    if has_q and has_f:
        raise InputError(f"{name}: give either q0, q1 or frames0, frames1, not both")
    if not has_q and not has_f:
        found = ", ".join(members) or "no arrays"
        raise InputError(f"{name}: missing the rotations: expected q0, q1 or frames0, frames1 (found {found})")
    kind = "quaternions" if has_q else "frames"
    keys = ("q0", "q1") if has_q else ("frames0", "frames1")
    trailing = (4,) if has_q else (3, 3)
    for key in keys:
        if key not in members:
            raise InputError(f"{name}: missing key {key!r} (found {', '.join(members)})")
    if ("p0" in members) != ("p1" in members):
        missing = "p1" if "p0" in members else "p0"
        raise InputError(f"{name}: missing key {missing!r}: positions need both p0 and p1")
    has_p = "p0" in members
    wanted = {k: trailing for k in keys}
    if has_p:
        wanted.update(p0=(3,), p1=(3,))
    n = None
    for key, tail in wanted.items():
        m = members[key]
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        if len(m.shape) != 1 + len(tail) or m.shape[1:] != tail:
            raise InputError(f"{name}: array {key!r} has shape {v._shape_str(m.shape)}, expected {want}")
        if n is None:
            n = m.shape[0]
        elif m.shape[0] != n:
            raise InputError(f"{name}: array {key!r} has {m.shape[0]} rows but {keys[0]!r} has {n}; all arrays need the same N")
    dtype = _default_dtype(members[k].dtype for k in keys)

    def chunks(size: int, out_dtype: np.dtype) -> Iterator[PairChunk]:
        readers = {k: members[k].rows() for k in wanted}
        try:
            for start in range(0, n, size):
                arrays = {k: np.array(r.read(size), dtype=out_dtype, order="C") for k, r in readers.items()}
                if kind == "quaternions" and scalar_first:
                    arrays = {k: (to_scalar_last(a) if k in keys else a) for k, a in arrays.items()}
                yield PairChunk(start, arrays[keys[0]], arrays[keys[1]], arrays.get("p0"), arrays.get("p1"))
            for r in readers.values():
                r.finish()
        finally:
            for r in readers.values():
                r.close()

    return PairSource(path, kind, int(n), dtype, has_p, chunks)


# Text of a CSV file is parsed in blocks of about this many bytes: enough for pyarrow to spread a
# block over its threads, little enough that a block's text and numbers stay a few MiB.
_CSV_BLOCK_BYTES = 8 << 20
# Rows of output formatted at a time: about 10 MiB of text at the widest (22 columns).
_CSV_WRITE_ROWS = 1 << 15
_UTF8_BOM = b"\xef\xbb\xbf"
# Bytes a number starts with, and the padding (spaces, tabs) a line may put before it.
_NUMBER_START = np.zeros(256, dtype=bool)
_NUMBER_START[np.frombuffer(b"0123456789+-.", dtype=np.uint8)] = True
_PADDING = np.zeros(256, dtype=bool)
_PADDING[np.frombuffer(b" \t", dtype=np.uint8)] = True
# Widest padding stepped over in NumPy; a line padded more is looked at on its own.
_MAX_PADDING = 64


def _arrow():
    """pyarrow and its CSV module, imported on first use: only CSV files need them, and importing
    them takes longer than the rest of quatpose's file layer."""
    import pyarrow
    import pyarrow.csv

    return pyarrow, pyarrow.csv


def _open_binary(path: str):
    try:
        if os.path.isdir(path):
            raise InputError(f"input is a folder, not a file: {path}")
        return open(path, "rb")
    except FileNotFoundError:
        raise InputError(f"input file not found: {path}") from None
    except PermissionError:
        raise InputError(f"cannot read {path}: permission denied") from None
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None


def _normalize_line_ends(text: bytes) -> bytes:
    if b"\r" in text:
        return text.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return text


def _text_blocks(path: str, block_bytes: int) -> Iterator[bytes]:
    """Consecutive blocks of whole lines of a file.

    ``\\r\\n`` and a lone ``\\r`` end a line as ``\\n`` does (as in Python's csv module), and all
    three become ``\\n``; only the file's last line may lack one.  A UTF-8 byte-order mark at the
    start is dropped.
    """
    with _open_binary(path) as f:
        data = f.read(block_bytes)
        if data.startswith(_UTF8_BOM):
            data = data[len(_UTF8_BOM):]
        while data:
            more = f.read(block_bytes)
            if not more:
                yield _normalize_line_ends(data)
                return
            # cut after the last line end; a final \r may be the first half of \r\n
            cut = max(data.rfind(b"\n"), data.rfind(b"\r", 0, len(data) - 1)) + 1
            if cut == 0:  # one line longer than a block: read on
                data += more
                continue
            yield _normalize_line_ends(data[:cut])
            data = data[cut:] + more


def _csv_fields(name: str, line: int, raw: bytes) -> list[str]:
    """The fields of one line, as Python's csv module splits them."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{name}, line {line}: not UTF-8 text (is this really a CSV file?)") from None
    try:
        return next(csv.reader([text], skipinitialspace=True), [])
    except csv.Error as exc:
        raise InputError(f"{name}, line {line}: {_exc_text(exc)}") from None


def _is_blank(raw: bytes) -> bool:
    """A line of nothing but whitespace and commas, skipped like an empty one."""
    try:
        fields = next(csv.reader([raw.decode("utf-8", "replace")]), [])
    except csv.Error:
        return False  # the parser names the line
    return all(not cell.strip() for cell in fields)


@dataclass
class _LineBlock:
    """The non-blank lines of one block of text: line ``numbers[i]`` is ``text[starts[i]:ends[i]]``."""

    text: bytes
    starts: np.ndarray
    ends: np.ndarray
    numbers: np.ndarray

    def line(self, i: int) -> bytes:
        return self.text[self.starts[i]:self.ends[i]]

    def take(self, which: np.ndarray | slice) -> "_LineBlock":
        """The lines that ``which`` (a mask or a slice of the lines) selects."""
        return _LineBlock(self.text, self.starts[which], self.ends[which], self.numbers[which])

    def joined(self) -> bytes:
        """The lines, one per ``\\n``-separated piece (runs of consecutive lines are sliced whole)."""
        if not len(self.numbers):
            return b""
        gaps = np.flatnonzero(self.starts[1:] != self.ends[:-1] + 1) + 1
        run_starts = self.starts[np.concatenate(([0], gaps))].tolist()
        run_ends = self.ends[np.concatenate((gaps - 1, [len(self.ends) - 1]))].tolist()
        return b"\n".join([self.text[s:e] for s, e in zip(run_starts, run_ends)])


def _blank_lines(text: bytes, codes: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Which lines of a block are blank (mask).  A line whose first byte after its padding can start
    a number is not; the few others (``nan``, a header, garbage) are looked at one by one."""
    blank = ends == starts
    head = starts.copy()  # first byte after the padding
    padded = np.flatnonzero(~blank & _PADDING[codes[starts]])
    for _ in range(_MAX_PADDING):
        if not len(padded):
            break
        head[padded] += 1
        inside = head[padded] < ends[padded]
        padded = padded[inside][_PADDING[codes[head[padded[inside]]]]]
    number = (head < ends) & _NUMBER_START[codes[np.minimum(head, len(codes) - 1)]]
    for i in np.flatnonzero(~blank & ~number).tolist():
        blank[i] = _is_blank(text[starts[i]:ends[i]])
    return blank


def _line_blocks(path: str) -> Iterator[_LineBlock]:
    """The non-blank lines of a file, block by block (line numbers count every line, blank or not)."""
    first = 1
    for text in _text_blocks(path, _CSV_BLOCK_BYTES):
        codes = np.frombuffer(text, dtype=np.uint8)
        ends = np.flatnonzero(codes == ord("\n"))
        if not text.endswith(b"\n"):
            ends = np.append(ends, len(text))
        starts = np.concatenate(([0], ends[:-1] + 1))
        blank = _blank_lines(text, codes, starts, ends)
        keep = ~blank
        yield _LineBlock(text, starts[keep], ends[keep], first + np.flatnonzero(keep))
        first += len(ends)


def _other_separator(text: str, fits: Callable[[list[str]], bool]) -> str | None:
    """The name of the separator (tabs, semicolons, spaces) that splits ``text`` into fields ``fits``
    accepts, or None: what a line meant as CSV used instead of commas."""
    for separator, what in (("\t", "tabs"), (";", "semicolons"), (None, "spaces")):
        fields = text.split(separator)
        if len(fields) > 1 and fits(fields):
            return what
    return None


def _header_names(fields: list[str]) -> list[str]:
    names = [c.strip().lower() for c in fields]
    if names and names[0].startswith("#"):
        names[0] = names[0].lstrip("#").strip()
    return names


def _csv_header(path: str, known: Sequence[str]) -> tuple[int, list[str]]:
    """The header line number and its lowercased column names."""
    name = os.path.basename(path)
    for block in _line_blocks(path):
        if not len(block.numbers):
            continue
        line, raw = int(block.numbers[0]), block.line(0)
        fields = _csv_fields(name, line, raw)
        names = _header_names(fields)
        if not any(c in known for c in names):
            separator = _other_separator(raw.decode("utf-8"), lambda f: any(c in known for c in _header_names(f)))
            if separator:
                raise InputError(f"{name}, line {line}: columns must be separated by commas, not {separator}")
            preview = ",".join(fields)[:60]
            raise InputError(
                f"{name}, line {line}: expected a header line naming the columns "
                f"(q0_x,q0_y,q0_z,q0_w,q1_x,... or f0_xx,...,f1_zz), got {preview!r}"
            )
        return line, names
    if os.path.getsize(path) == 0:
        raise InputError(f"{name} is empty (0 bytes)")
    raise InputError(f"{name} has no header line (only blank lines)")


def _parse_lines(name: str, block: _LineBlock, header: list[str]) -> np.ndarray:
    """The numbers of a block parsed line by line: slow, but it names the first line that is wrong."""
    values = np.empty((len(block.numbers), len(header)))
    for i, line in enumerate(block.numbers.tolist()):
        raw = block.line(i)
        fields = _csv_fields(name, line, raw)
        if len(fields) != len(header):
            separator = len(fields) == 1 and _other_separator(raw.decode("utf-8"), lambda f: len(f) == len(header))
            if separator:
                raise InputError(f"{name}, line {line}: columns must be separated by commas, not {separator}")
            raise InputError(f"{name}, line {line}: expected {len(header)} fields, got {len(fields)}")
        for j, (col, cell) in enumerate(zip(header, fields)):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise InputError(f"{name}, line {line}, column {col}: cannot parse {cell.strip()!r} as a number") from None
    return values


def _parse_block(name: str, block: _LineBlock, header: list[str]) -> np.ndarray:
    """The numbers of a block's lines, (lines, columns) float64, in header order.

    pyarrow parses the block; where it refuses, or counts other rows than there are lines (a quoted
    field across lines), the block is parsed again line by line, which names the bad line or, for
    what Python's csv module and ``float`` read but pyarrow does not (a quoted number after ``, ``,
    ``1_000``), gives the numbers.
    """
    pa, pcsv = _arrow()
    try:
        table = pcsv.read_csv(
            pa.py_buffer(block.joined()),
            read_options=pcsv.ReadOptions(column_names=header),
            parse_options=pcsv.ParseOptions(delimiter=","),
            convert_options=pcsv.ConvertOptions(column_types={c: pa.float64() for c in header}, null_values=[],
                                                quoted_strings_can_be_null=False),
        )
    except pa.ArrowInvalid:
        return _parse_lines(name, block, header)
    if table.num_rows != len(block.numbers):
        return _parse_lines(name, block, header)
    values = np.empty((table.num_rows, len(header)))
    for j in range(len(header)):
        values[:, j] = table.column(j).to_numpy()
    return values


def _regroup(pieces: Iterable[tuple[np.ndarray, np.ndarray]], size: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Consecutive (rows, line numbers) pieces regrouped into ``size`` rows each (the last may be fewer)."""
    pending: list[tuple[np.ndarray, np.ndarray]] = []
    have = 0
    for piece in pieces:
        pending.append(piece)
        have += len(piece[0])
        if have >= size:
            values = np.concatenate([v for v, _ in pending])
            lines = np.concatenate([ln for _, ln in pending])
            whole = have - have % size
            for i in range(0, whole, size):
                yield values[i:i + size], lines[i:i + size]
            pending = [(values[whole:], lines[whole:])]
            have -= whole
    if have:
        yield np.concatenate([v for v, _ in pending]), np.concatenate([ln for _, ln in pending])


def _open_pairs_csv(path: str) -> PairSource:
    name = os.path.basename(path)
    known = CSV_QUATERNION_COLUMNS + CSV_FRAME_COLUMNS + CSV_POSITION_COLUMNS
    header_line, header = _csv_header(path, known)
    seen = set()
    for col in header:
        if col in seen:
            raise InputError(f"{name}, line {header_line}: column {col!r} appears twice")
        seen.add(col)
        if col not in known:
            raise InputError(
                f"{name}, line {header_line}: unknown column {col!r} (expected q0_x..q1_w or f0_xx..f1_zz, "
                "and optionally p0_x..p1_z)"
            )
    has_q = any(c in seen for c in CSV_QUATERNION_COLUMNS)
    has_f = any(c in seen for c in CSV_FRAME_COLUMNS)
    if has_q and has_f:
        raise InputError(f"{name}, line {header_line}: give either quaternion columns (q0_x...) or frame columns (f0_xx...), not both")
    rot_cols = CSV_QUATERNION_COLUMNS if has_q else CSV_FRAME_COLUMNS
    missing = [c for c in rot_cols if c not in seen]
    if missing:
        raise InputError(f"{name}, line {header_line}: missing column {missing[0]!r}")
    has_p = any(c in seen for c in CSV_POSITION_COLUMNS)
    if has_p:
        missing = [c for c in CSV_POSITION_COLUMNS if c not in seen]
        if missing:
            raise InputError(f"{name}, line {header_line}: missing column {missing[0]!r} (positions need p0_x..p1_z)")
    kind = "quaternions" if has_q else "frames"
    index = {c: i for i, c in enumerate(header)}
    half = len(rot_cols) // 2
    take0 = [index[c] for c in rot_cols[:half]]
    take1 = [index[c] for c in rot_cols[half:]]
    takep0 = [index[c] for c in CSV_POSITION_COLUMNS[:3]] if has_p else []
    takep1 = [index[c] for c in CSV_POSITION_COLUMNS[3:]] if has_p else []
    shape = (4,) if has_q else (3, 3)
    n = sum(int(np.count_nonzero(block.numbers > header_line)) for block in _line_blocks(path))

    def parsed() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(numbers, line numbers) of the data lines, block by block."""
        left = n  # a file that grew since it was counted: the rest is ignored
        for block in _line_blocks(path):
            block = block.take(block.numbers > header_line).take(slice(0, left))
            if len(block.numbers):
                yield _parse_block(name, block, header), block.numbers
                left -= len(block.numbers)
            if not left:
                return

    def chunks(size: int, out_dtype: np.dtype) -> Iterator[PairChunk]:
        start = 0
        for values, lines in _regroup(parsed(), size):
            k = len(values)
            r0 = values[:, take0].reshape((k,) + shape).astype(out_dtype, copy=False)
            r1 = values[:, take1].reshape((k,) + shape).astype(out_dtype, copy=False)
            p0 = values[:, takep0].astype(out_dtype, copy=False) if has_p else None
            p1 = values[:, takep1].astype(out_dtype, copy=False) if has_p else None
            yield PairChunk(start, r0, r1, p0, p1, lines)
            start += k

    return PairSource(path, kind, n, np.dtype(np.float64), has_p, chunks)


# --------------------------------------------------------------------------- keyframes


@dataclass
class KeyframeSource:
    """An opened keyframe file: B trajectories of K keyframes, read in chunks of trajectories."""

    path: str
    kind: str  # "quaternions" or "frames"
    b: int
    k: int
    single: bool  # the file held one trajectory without a batch axis
    shared_times: bool  # times (K,) shared by all trajectories
    file_dtype: np.dtype
    has_positions: bool
    _chunks: Callable[[int, np.dtype], Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]]] = field(repr=False)
    times_range: tuple[float, float] = (0.0, 1.0)
    times: np.ndarray | None = None  # (K,) or (B, K), float64 (small: read whole and checked at open)

    def chunks(self, size: int, dtype: Any = None):
        """Iterate over (start, float64 times (K,) or (b, K), rotations (b, K, 4|3,3) and positions (b, K, 3)
        or None in ``dtype``)."""
        return _quietly(self._chunks(max(1, int(size)), np.dtype(dtype or self.file_dtype)))


_KEY_EXPECTED = "times, and q or frames, and optionally p"


def open_keyframes(path: str, *, scalar_first: bool = False) -> KeyframeSource:
    """Open a keyframe file (``.npz``, see the module docstring) for chunked reading."""
    path = os.fspath(path)
    name = os.path.basename(path)
    ext = os.path.splitext(path)[1].lower()
    if ext != ".npz":
        raise InputError(f"unsupported keyframe format {ext or '(no extension)'!r} for {path}: use .npz")
    members = _open_npz(path)
    _check_keys(name, members, ("times", "q", "frames", "p"), _KEY_EXPECTED)
    if "q" in members and "frames" in members:
        raise InputError(f"{name}: give either q or frames, not both")
    if "times" not in members:
        raise InputError(f"{name}: missing key 'times' (found {', '.join(members) or 'no arrays'})")
    if "q" not in members and "frames" not in members:
        raise InputError(f"{name}: missing key 'q' (or 'frames') (found {', '.join(members)})")
    kind = "quaternions" if "q" in members else "frames"
    rkey = "q" if kind == "quaternions" else "frames"
    tail = (4,) if kind == "quaternions" else (3, 3)
    rm = members[rkey]
    if rm.shape[-len(tail):] != tail or len(rm.shape) not in (len(tail) + 1, len(tail) + 2):
        want = ", ".join(map(str, tail))
        raise InputError(f"{name}: array {rkey!r} has shape {v._shape_str(rm.shape)}, expected (B, K, {want}) or (K, {want})")
    single = len(rm.shape) == len(tail) + 1
    b, k = (1, rm.shape[0]) if single else rm.shape[:2]
    tm = members["times"]
    if tm.shape == (k,):
        shared = True
    elif tm.shape == (b, k) and not single:
        shared = False
    else:
        want = f"({k},) or ({b}, {k})" if not single else f"({k},)"
        raise InputError(f"{name}: array 'times' has shape {v._shape_str(tm.shape)}, expected {want} to match {rkey!r} {v._shape_str(rm.shape)}")
    if k < 2:
        raise InputError(f"{name}: a trajectory needs at least 2 keyframes, got {k}")
    has_p = "p" in members
    if has_p:
        pm = members["p"]
        want_shape = (k, 3) if single else (b, k, 3)
        if pm.shape != want_shape:
            raise InputError(f"{name}: array 'p' has shape {v._shape_str(pm.shape)}, expected {v._shape_str(want_shape)}")
    dtype = _default_dtype([rm.dtype])
    # times are small next to the rotations (B*K values): read them whole and check them once
    reader = tm.rows()
    with np.errstate(invalid="ignore", over="ignore"):  # as in _quietly
        times = np.array(reader.read(tm.shape[0]), dtype=np.float64)
    reader.finish()
    try:
        v.check_increasing_times("times", times)
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None
    times_range = (float(np.min(times[..., 0])), float(np.max(times[..., -1])))

    def chunks(size: int, out_dtype: np.dtype):
        rr = rm.rows()
        pr = members["p"].rows() if has_p else None
        try:
            if single:
                rot = np.array(rr.read(k), dtype=out_dtype)[None]
                pos = np.array(pr.read(k), dtype=out_dtype)[None] if pr else None
                if kind == "quaternions" and scalar_first:
                    rot = to_scalar_last(rot)
                yield 0, times, rot, pos
            else:
                for start in range(0, b, size):
                    rot = np.array(rr.read(size), dtype=out_dtype)
                    if kind == "quaternions" and scalar_first:
                        rot = to_scalar_last(rot)
                    pos = np.array(pr.read(size), dtype=out_dtype) if pr else None
                    tt = times if shared else times[start:start + len(rot)]
                    yield start, tt, rot, pos
            rr.finish()
            if pr:
                pr.finish()
        finally:
            rr.close()
            if pr:
                pr.close()

    return KeyframeSource(path, kind, int(b), int(k), single, shared, dtype, has_p, chunks, times_range, times)


# --------------------------------------------------------------------------- output


def check_output_path(path: str, *, force: bool = False, inputs: Sequence[str] = ()) -> str:
    """Check that ``path`` can be written; return it.  InputError if its folder is missing or not writable,
    if it exists and ``force`` is false, or if it is one of ``inputs``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"output folder does not exist: {folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"output folder is not writable: {folder}")
    if os.path.isdir(path):
        raise InputError(f"output is a folder: {path}")
    for other in inputs:
        with contextlib.suppress(OSError):
            if os.path.exists(path) and os.path.samefile(path, other):
                raise InputError(f"output {path} is the input file; choose another output name")
    if os.path.lexists(path) and not force:
        raise InputError(f"output exists: {path} (use --force to overwrite)")
    return path


def _create_temporary(path: str, suffix: str, flags: int = os.O_WRONLY) -> tuple[int, str]:
    """(fd, name) of a new hidden file ``.<name of path>.<random><suffix>`` in ``path``'s folder."""
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    for _ in range(100):
        candidate = os.path.join(folder, f".{base}.{secrets.token_hex(4)}{suffix}")
        try:
            return os.open(candidate, flags | os.O_CREAT | os.O_EXCL, 0o666), candidate
        except FileExistsError:
            continue
        except PermissionError:
            raise InputError(f"output folder is not writable: {folder}") from None
        except OSError as exc:
            raise InputError(f"cannot create a file in {folder}: {exc.strerror or exc}") from None
    raise InputError(f"cannot create a temporary file in {folder}")


def _remove(name: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(name)


def check_request_fits(path: str, *, what: str, output_bytes: int, disk_bytes: int, resident_bytes: int) -> None:
    """Refuse (InputError) a request for ``what`` that cannot complete: an output of ``output_bytes``
    that takes ``disk_bytes`` while it is written beyond the free space of ``path``'s folder, or
    ``resident_bytes`` (what must be in memory at once) beyond the memory this process can still get."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        free = shutil.disk_usage(folder).free
    except OSError as exc:
        raise InputError(f"cannot read the free space of {folder}: {exc.strerror or exc}") from None
    if disk_bytes > free:
        writing = "" if disk_bytes == output_bytes else f" and needs {_size_text(disk_bytes)} while it is written"
        raise InputError(f"{what} would make {os.path.basename(path)} at least {_size_text(output_bytes)}{writing}, "
                         f"more than the {_size_text(free)} free in {folder}")
    available = _available_memory()
    if available is not None and resident_bytes > available:
        raise InputError(f"{what} needs {_size_text(resident_bytes)} in memory at once, more than the "
                         f"{_size_text(available)} available")


def _available_memory() -> int | None:
    """Bytes of memory this process can still allocate (None where the system does not say): the
    kernel's estimate of available memory, less under an address-space limit (``ulimit -v``)."""
    available = None
    with contextlib.suppress(OSError, ValueError, IndexError, StopIteration):
        with open("/proc/meminfo") as f:
            available = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    if available is None:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_AS)[0]
        if limit != resource.RLIM_INFINITY:
            with open("/proc/self/status") as f:
                used = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmSize:"))
            available = min(limit - used, available if available is not None else limit)
    except (ImportError, OSError, ValueError, StopIteration):
        pass
    return available


@contextlib.contextmanager
def atomic_output(path: str, *, force: bool = False, inputs: Sequence[str] = ()):
    """Yield a binary file object on a temporary file next to ``path``; rename it over ``path`` on success.

    On any exception (including KeyboardInterrupt) the temporary file is removed
    and the exception propagates.  The file gets the usual permissions (0666 minus
    the umask), not ``mkstemp``'s 0600.
    """
    path = check_output_path(path, force=force, inputs=inputs)
    fd, tmp = _create_temporary(path, ".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            fd = -1
            yield f
            f.flush()
            with contextlib.suppress(OSError):
                os.fsync(f.fileno())
        if not force and os.path.lexists(path):
            raise InputError(f"output exists: {path} (it appeared while writing; use --force to overwrite)")
        os.replace(tmp, path)
        tmp = None
    finally:
        if fd >= 0:
            with contextlib.suppress(OSError):
                os.close(fd)
        if tmp is not None:
            _remove(tmp)


def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    d = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": tuple(int(s) for s in shape)}
    buf = _io.BytesIO()
    try:
        np.lib.format.write_array_header_1_0(buf, d)
    except ValueError:
        buf = _io.BytesIO()
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue()


class NpzBlockWriter:
    """Write an uncompressed ``.npz`` whose members arrive as blocks, all members of a chunk at once.

    Each member is a temporary ``.npy`` file next to ``path`` (``.<name>.<random>.<key>.npy.tmp``),
    written in place block by block; :meth:`finish` copies them into the ``.npz`` (stored, so it can be
    memory-mapped again) and removes each as soon as it is copied, :meth:`close` removes whatever is
    left.  Plain file writes, not ``np.lib.format.open_memmap``: the dirty pages of a memory map count
    towards the process's resident memory until the kernel writes them back, so a map grows the peak
    RSS with the size of the output (bench/README.md, "Memory of the command line").

    >>> with atomic_output("out.npz") as f, NpzBlockWriter("out.npz", {"q": (np.float64, (n, m, 4))}) as w:
    ...     w.write("q", (row, step), block)   # doctest: +SKIP
    ...     w.finish(f)
    """

    def __init__(self, path: str, members: dict[str, tuple[Any, tuple[int, ...]]]):
        self._members: dict[str, tuple[np.dtype, tuple[int, ...], int]] = {}  # key -> dtype, shape, data offset
        self._files: dict[str, tuple[Any, str]] = {}  # key -> (file object, temporary name)
        self._written: dict[str, int] = {}
        try:
            for key, (dtype, shape) in members.items():
                dtype, shape = np.dtype(dtype), tuple(int(s) for s in shape)
                fd, name = _create_temporary(path, f".{key}.npy.tmp", os.O_RDWR)
                f = os.fdopen(fd, "w+b")
                self._files[key] = (f, name)
                header = _npy_header(dtype, shape)
                f.write(header)
                self._members[key] = (dtype, shape, len(header))
                self._written[key] = 0
        except BaseException:
            self.close()
            raise

    def write(self, key: str, start: tuple[int, ...], block: np.ndarray) -> None:
        """Member ``key``'s elements ``[start[0]:start[0] + block.shape[0], start[1]:..., ...]`` (axes
        after ``start`` from 0) are ``block``, cast to the member's dtype."""
        dtype, shape, data_offset = self._members[key]
        block = np.ascontiguousarray(block, dtype=dtype)
        first = tuple(start) + (0,) * (len(shape) - len(start))
        if block.ndim != len(shape) or any(a + b > s for a, b, s in zip(first, block.shape, shape)):
            raise RuntimeError(f"internal error: block {block.shape} at {first} does not fit {key!r} {shape}")
        if block.size == 0:
            return
        # Runs of consecutive elements: the block's sub-arrays below the last axis it does not span fully.
        partial = [a for a in range(len(shape)) if block.shape[a] != shape[a]]
        split = partial[-1] if partial else 0
        runs = block.reshape((-1,) + block.shape[split:])
        f = self._files[key][0]
        for i, lead in enumerate(np.ndindex(block.shape[:split])):
            index = tuple(a + b for a, b in zip(first, lead)) + first[split:]
            f.seek(data_offset + int(np.ravel_multi_index(index, shape)) * dtype.itemsize)
            f.write(memoryview(runs[i]).cast("B"))
        self._written[key] += block.size

    def finish(self, fileobj) -> None:
        """Copy every member (each must be complete) into the ``.npz`` written to ``fileobj``."""
        for key, (_, shape, _) in self._members.items():
            if self._written[key] != math.prod(shape):
                raise RuntimeError(f"internal error: {self._written[key]} elements of {key!r} written, "
                                   f"its shape {shape} holds {math.prod(shape)}")
        with zipfile.ZipFile(fileobj, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for key in self._members:
                f, name = self._files[key]
                with zf.open(key + ".npy", "w", force_zip64=True) as member:
                    f.seek(0)
                    shutil.copyfileobj(f, member, 1 << 20)
                f.close()
                _remove(name)
                del self._files[key]

    def close(self) -> None:
        for f, name in self._files.values():
            with contextlib.suppress(OSError):
                f.close()
            _remove(name)
        self._files.clear()

    def __enter__(self) -> "NpzBlockWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def csv_output_columns(*, positions: bool, matrices: bool, scalar_first: bool, index: str = "pair",
                       angular_velocity: bool = False) -> list[str]:
    """The header of a CSV pose output."""
    q = ["q_w", "q_x", "q_y", "q_z"] if scalar_first else ["q_x", "q_y", "q_z", "q_w"]
    cols = [index, "step", "t"] + q
    if positions:
        cols += ["p_x", "p_y", "p_z"]
    if matrices:
        cols += [f"R_{i}{j}" for i in range(3) for j in range(3)]
    if angular_velocity:
        cols += ["omega_x", "omega_y", "omega_z"]
    return cols


class CsvPoseWriter:
    """Write poses as CSV lines ``index,step,t,q...,p...,R...``, chunk by chunk.

    Every number gets the fewest significant digits that read back to the same value
    (pyarrow's formatting, C++): the poses in ``dtype``, ``t`` as float64 whatever ``dtype``,
    so absolute timestamps keep their digits next to float32 poses.
    """

    def __init__(self, fileobj, columns: Sequence[str], dtype: Any):
        self._f = fileobj
        self._columns = list(columns)
        self._dtype = np.dtype(dtype)
        self._f.write((",".join(self._columns) + "\n").encode())

    def write(self, first: int, t: np.ndarray, q: np.ndarray, *extra: np.ndarray | None, first_step: int = 0) -> None:
        """Rows for items ``first .. first+n-1``, steps ``first_step ..``: ``t`` (M,) or (n, M), ``q`` (n, M, 4),
        extras (n, M, ...)."""
        pa, pcsv = _arrow()
        n, m = q.shape[:2]
        if n == 0 or m == 0:
            return
        columns = [np.repeat(np.arange(first, first + n, dtype=np.int64), m),
                   np.tile(np.arange(first_step, first_step + m, dtype=np.int64), n),
                   np.ascontiguousarray(np.broadcast_to(np.asarray(t, np.float64), (n, m))).reshape(-1)]
        for block in (q,) + tuple(e for e in extra if e is not None):
            columns += list(np.ascontiguousarray(np.asarray(block, self._dtype).reshape(n * m, -1).T))
        table = pa.table(columns, names=self._columns)
        options = pcsv.WriteOptions(include_header=False)
        for offset in range(0, table.num_rows, _CSV_WRITE_ROWS):
            sink = pa.BufferOutputStream()
            pcsv.write_csv(table.slice(offset, _CSV_WRITE_ROWS), sink, options)
            self._f.write(sink.getvalue())

    def close(self) -> None:
        self._f.flush()


from ._trajectory_formats import TrajectoryData, read_trajectory, write_trajectory  # noqa: E402  (trajectory files)
__all__ += ["TrajectoryData", "read_trajectory", "write_trajectory"]
