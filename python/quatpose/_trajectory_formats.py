"""Trajectory files: one trajectory of timestamped poses (times, q, p), read and written in chunks.

Public as :func:`quatpose.io.read_trajectory` and :func:`quatpose.io.write_trajectory`.  In the
library times are float64 seconds, quaternions (x, y, z, w) as everywhere in quatpose, positions
(N, 3); a pose is T = [R(q) p; 0 1], the transform from the body frame to the world frame.

Formats (``format=``, else from the suffix, see :func:`trajectory_format`):

``"tum"``
    The TUM RGB-D benchmark's text format: one pose per line, ``timestamp tx ty tz qx qy qz qw``,
    separated by spaces (any whitespace is read), the timestamp in seconds; lines starting with
    ``#`` are comments, blank lines are skipped.  Written with a ``# timestamp tx ty tz qx qy qz qw``
    header line.
``"kitti"``
    The KITTI odometry poses: one pose per line, the 12 numbers of the row-major 3 × 4 matrix
    [R | t], separated by spaces; no times in the file: they come from a times file (``times=``,
    one time in seconds per line, as KITTI's ``times.txt``) or are the pose's index (0, 1, 2, ...).
    Rotations go through :func:`quatpose.from_matrix` with its float64 rule, max |RᵀR − I| <=
    ``quatpose.ORTHONORMAL_TOL`` (1e-5) and det R > 0: a file printed with 6 or more significant
    digits (KITTI's ``%e`` gives 7) passes, a scaled, sheared or mirrored matrix is refused naming
    its line.  The matrices are not orthonormalized first: on 6-decimal matrices the nearest
    rotation changes the quaternions by ~3e-13 rad at 40× the cost.  Written without the times
    (``times_file=`` writes them to a second file); the rotation written is R(q) of the unit q.
``"euroc"``
    The EuRoC MAV ground-truth CSV (``state_groundtruth_estimate0/data.csv``, ``vicon0/data.csv``):
    a header line ``#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],
    q_RS_y [],q_RS_z []`` (columns found by name, units and spaces ignored; other columns, such as
    the velocities and biases, are skipped), then comma-separated lines; quaternions scalar first
    (w, x, y, z) in the file.  Timestamps are integer nanoseconds: they are kept exactly as int64
    (:attr:`TrajectoryData.times_ns`) and converted to float64 seconds (exact where the value is
    representable, else within one rounding; at 1.4e9 s a float64 resolves 0.24 µs).  Written with
    those 8 columns; given ``times_ns`` (as a read returns it) the timestamps are written back
    byte for byte, else the seconds become the nanoseconds with the most trailing zeros that read
    back as the same float64 (1305031102.175304 s -> 1305031102175304000 ns).
``"npz"``
    quatpose's keyframe file (the input of ``quatpose trajectory``): ``times`` (K,) float64,
    ``q`` (K, 4) (or ``frames`` (K, 3, 3) when reading), optional ``p`` (K, 3); (1, K, ...) is read
    too.  q keeps its dtype.
``"csv"``
    The CSV of ``quatpose trajectory``: a header naming the columns (any order), then one line per
    pose, ``trajectory,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z]``; ``trajectory`` and ``step`` may be
    left out, but all lines must belong to one trajectory; the ``R_ij`` and ``omega_*`` columns that
    command can add are skipped.

Reading: text is parsed in blocks of :data:`BLOCK_BYTES` by NumPy.  Blocks of plain decimals, or
of fields that all have an exponent (KITTI's ``%e``), with 15 or fewer significant digits (what
trajectory tools write) take a fast path: the digits are read as integers by ``np.loadtxt`` and
scaled by a power of ten in one correctly rounded operation (Clinger's fast path), so the result has
the same bits as Python's ``float``; other blocks are parsed as floats by ``np.loadtxt``.  A block NumPy refuses is read again line by line to name
the bad line.  Every pose is checked: finite numbers, a nonzero quaternion, a valid KITTI rotation,
and times strictly increasing (a repeated or earlier time is refused naming its line: sort the file
or drop the repeated poses first); the message names the file and the line.  q is returned as in
the file (not normalized).

Writing goes to a temporary file renamed at the end (:func:`quatpose.io.atomic_output`); numbers are
written with the fewest digits that read back to the same float64 (``repr``; 9 significant digits
for float32 arrays), so a read → write → read round trip gives the same arrays.
"""
from __future__ import annotations

import contextlib
import io as _io
import os
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from . import _validation as v

FORMATS: tuple[str, ...] = ("tum", "kitti", "euroc", "npz", "csv")
"""Trajectory file formats, as ``format=`` names them."""

SUFFIXES: dict[str, str] = {".tum": "tum", ".kitti": "kitti", ".euroc": "euroc", ".npz": "npz", ".csv": "csv"}
"""Suffixes that name a format; ``.txt`` (TUM or KITTI) and ``.csv`` (EuRoC or quatpose's) are told apart
by their first line when reading."""

BLOCK_BYTES = 1 << 20  # text parsed per NumPy call: big enough to amortize the call, small enough for the cache
WRITE_ROWS = 1 << 16  # poses formatted per write

TUM_COLUMNS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
KITTI_COLUMNS = ("r11", "r12", "r13", "tx", "r21", "r22", "r23", "ty", "r31", "r32", "r33", "tz")
EUROC_HEADER = ("#timestamp [ns]", "p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]",
                "q_RS_w []", "q_RS_x []", "q_RS_y []", "q_RS_z []")
EUROC_COLUMNS = ("timestamp", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z")
CSV_COLUMNS = ("trajectory", "step", "t", "q_x", "q_y", "q_z", "q_w", "p_x", "p_y", "p_z")
_CSV_SKIPPED = tuple(f"r_{i}{j}" for i in range(3) for j in range(3)) + ("omega_x", "omega_y", "omega_z")

_POW10 = 10.0 ** np.arange(23)  # exact in float64 up to 1e22
_EXACT_INT = 2 ** 53  # integers below it are exact in float64
_NS = 10 ** 9


def _error(message: str) -> ValueError:
    """An InputError (quatpose.io re-exports this module, so it is imported when needed)."""
    from .io import InputError

    return InputError(message)


# --------------------------------------------------------------------------- results


class TrajectoryData(tuple):
    """What :func:`read_trajectory` returns: it unpacks as ``times, q, p`` and also carries

    ``times_ns``: the timestamps as int64 nanoseconds, exactly as in the file (EuRoC), else None;
    ``format``: the format that was read.
    """

    times_ns: np.ndarray | None
    format: str

    def __new__(cls, times: np.ndarray, q: np.ndarray, p: np.ndarray | None, *, times_ns: np.ndarray | None = None,
                format: str = "npz") -> "TrajectoryData":
        self = super().__new__(cls, (times, q, p))
        self.times_ns = times_ns
        self.format = format
        return self

    @property
    def times(self) -> np.ndarray:
        """(N,) float64 seconds."""
        return self[0]

    @property
    def q(self) -> np.ndarray:
        """(N, 4) quaternions (x, y, z, w), the file's values (EuRoC's reordered from w first)."""
        return self[1]

    @property
    def p(self) -> np.ndarray | None:
        """(N, 3) positions, or None (an .npz or .csv file without them)."""
        return self[2]


@dataclass
class TrajectoryChunk:
    """Consecutive poses of a trajectory file."""

    times: np.ndarray  # (n,) float64 seconds
    q: np.ndarray  # (n, 4) (x, y, z, w)
    p: np.ndarray | None  # (n, 3)
    times_ns: np.ndarray | None = None  # (n,) int64 (EuRoC)

    def __len__(self) -> int:
        return len(self.times)


@dataclass
class TrajectorySource:
    """An opened trajectory file; :meth:`chunks` reads it once, chunk by chunk."""

    path: str
    format: str
    has_positions: bool
    size: int  # bytes, for progress
    _chunks: Callable[[Callable[[int], None] | None], Iterator[TrajectoryChunk]]

    def chunks(self, progress: Callable[[int], None] | None = None) -> Iterator[TrajectoryChunk]:
        """The poses in file order; ``progress(nbytes)`` is called as the file is read."""
        return self._chunks(progress)

    def read(self, progress: Callable[[int], None] | None = None) -> TrajectoryData:
        """The whole trajectory."""
        parts = list(self.chunks(progress))
        if not parts:
            return TrajectoryData(np.zeros(0), np.zeros((0, 4)), np.zeros((0, 3)) if self.has_positions else None,
                                  format=self.format)

        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(c, name) for c in parts])

        return TrajectoryData(joined("times"), joined("q"), joined("p") if self.has_positions else None,
                              times_ns=None if parts[0].times_ns is None else joined("times_ns"), format=self.format)


# --------------------------------------------------------------------------- formats


def trajectory_format(path: str, format: str | None = None, *, writing: bool = False) -> str:
    """The format of ``path``: ``format`` when given, else from the suffix (see :data:`SUFFIXES`).

    Reading, a ``.txt`` file is TUM when its first pose line has 8 numbers and KITTI when it has
    12, and a ``.csv`` file is EuRoC when its first line starts with ``#timestamp``; writing, a
    ``.csv`` is quatpose's CSV and a ``.txt`` needs ``format``.
    """
    if format is not None:
        if not isinstance(format, str) or format.lower() not in FORMATS:
            listing = ", ".join(repr(f) for f in FORMATS)
            raise ValueError(f"Unknown trajectory format {format!r}; expected one of {listing}.")
        return format.lower()
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    name = os.path.basename(path)
    if suffix == ".txt":
        if writing:
            raise ValueError(f"Cannot tell the format to write {name} in from its suffix .txt: "
                             "pass format='tum' or format='kitti'.")
        return _sniff_txt(path)
    if suffix == ".csv" and not writing:
        return "euroc" if _first_line(path).lstrip().startswith("#timestamp") else "csv"
    if suffix in SUFFIXES:
        return SUFFIXES[suffix]
    known = ", ".join(sorted(SUFFIXES) + [".txt"])
    raise ValueError(f"Cannot tell the trajectory format of {name} from its suffix {suffix or '(none)'!r} "
                     f"(known: {known}): pass format= one of {', '.join(FORMATS)}.")


def _open_binary(path: str):
    """The file opened for reading, or InputError saying why not (quatpose.io's, imported when needed)."""
    from .io import _open_binary

    return _open_binary(path)


def _decoded(raw: bytes) -> str:
    return raw.decode("utf-8", "replace").lstrip("\ufeff")


def _first_line(path: str) -> str:
    """The first non-blank line of a text file (for sniffing)."""
    with _open_binary(path) as f:
        for raw in f:
            text = _decoded(raw).strip()
            if text:
                return text
    return ""


def _sniff_txt(path: str) -> str:
    name = os.path.basename(path)
    with _open_binary(path) as f:
        for number, raw in enumerate(f, start=1):
            text = _decoded(raw).split("#", 1)[0].strip()
            if not text:
                continue
            count = len(text.split())
            if count == len(TUM_COLUMNS):
                return "tum"
            if count == len(KITTI_COLUMNS):
                return "kitti"
            raise _error(f"{name}, line {number}: {count} fields, so neither TUM (8 numbers: timestamp tx ty tz qx "
                         "qy qz qw) nor KITTI (12 numbers: the 3 x 4 matrix [R | t]); pass the format")
    raise _error(f"{name} holds no poses (only blank or comment lines); pass the format")


# --------------------------------------------------------------------------- text parsing


@dataclass
class _Layout:
    """The data lines of a text format."""

    name: str  # the file's name, for messages
    columns: tuple[str, ...]  # names of the fields, for messages
    delimiter: str | None  # None: any whitespace
    integer_column: int | None = None  # a column of integers read exactly (EuRoC's nanoseconds)

    @property
    def ncols(self) -> int:
        return len(self.columns)

    def describe(self) -> str:
        sep = " " if self.delimiter is None else self.delimiter
        return sep.join(self.columns)


def _blocks(f, line: int, progress: Callable[[int], None] | None) -> Iterator[tuple[int, bytes]]:
    """(number of its first line, whole lines) of the rest of ``f``, about BLOCK_BYTES at a time."""
    rest = b""
    while True:
        data = f.read(BLOCK_BYTES)
        if progress is not None and data:
            progress(len(data))
        if not data:
            if rest.strip():
                yield line, rest + b"\n"
            return
        data = rest + data
        cut = data.rfind(b"\n") + 1
        if cut == 0:  # one line longer than a block
            rest = data
            continue
        block, rest = data[:cut], data[cut:]
        yield line, block
        line += block.count(b"\n")


def _data_lines(block: bytes, first_line: int) -> list[int]:
    """Line numbers of the pose lines of a block (what np.loadtxt keeps: not blank, not only a comment)."""
    return [first_line + i for i, raw in enumerate(block.split(b"\n")) if raw.split(b"#", 1)[0].strip()]


def _separators(b: np.ndarray, delimiter: str | None) -> np.ndarray:
    return b <= 32 if delimiter is None else (b <= 32) | (b == ord(delimiter))


def _integer_fields(text: bytes, width: int, delimiter: str | None, decimal: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(digits (n, width) int64, digits after the point (n, width), separator mask, field ends) of lines of
    ``width`` integer fields, each with at most one point where ``decimal`` (width,) says; None otherwise.

    The points are dropped and the digits parsed as integers by np.loadtxt (4-5x faster than its float
    parsing); a field's digits after its point are counted from the positions of the points and of the
    field ends in the bytes."""
    b = np.frombuffer(text, np.uint8)
    sep = _separators(b, delimiter)
    ends = np.flatnonzero(~sep[:-1] & sep[1:]) + 1  # blocks end with a newline
    if not len(ends):
        return np.zeros((0, width), np.int64), np.zeros((0, width), np.intp), sep, ends
    try:
        digits = np.loadtxt(_io.BytesIO(text.replace(b".", b"")), dtype=np.int64, delimiter=delimiter,
                            comments=None, ndmin=2, encoding="latin1")
    except (ValueError, OverflowError):
        return None
    if digits.shape[1:] != (width,) or digits.size != len(ends):
        return None
    points = np.flatnonzero(b == 46)
    field = np.flatnonzero(np.broadcast_to(decimal, digits.shape))  # one point in each decimal field, usually
    bounds = np.concatenate([[-1], ends])  # field f: the non-separators between bounds[f] and bounds[f + 1]
    if len(field) != len(points) or not ((points > bounds[field]) & (points < bounds[field + 1])).all():
        field = np.searchsorted(ends, points, side="right")  # the first field end after each point
        if len(points) > 1 and not (np.diff(field) > 0).all():  # two points in one field
            return None
    decimals = np.zeros(digits.size, np.intp)
    decimals[field] = ends[field] - points - 1
    decimals = decimals.reshape(digits.shape)
    if decimals[:, ~decimal].any():
        return None
    return digits, decimals, sep, ends


def _starts(sep: np.ndarray) -> np.ndarray:
    """Where the fields begin, from the separator mask."""
    return np.flatnonzero(np.concatenate([[not sep[0]], ~sep[1:] & sep[:-1]]))


def _fixed_point(block: bytes, ncols: int, delimiter: str | None, integer_column: int | None
                 ) -> tuple[np.ndarray, np.ndarray | None] | None:
    """(values (n, ncols) float64, the integer column (n,) int64 or None) of a block of plain decimals,
    ``-12.345`` or every field with an exponent, ``-1.234500e+01``; None for anything else (a comment,
    nan, more than 15 significant digits, mixed forms): parse that as floats.

    With m the digits as an integer (|m| < 2^53), k the digits after the point and e the exponent,
    |e - k| <= 22, the value m * 10^(e - k) is one correctly rounded multiplication or division of
    exact operands (Clinger's fast path): exactly Python's float(field)."""
    if b"#" in block:
        return None
    exponent = b"e" in block or b"E" in block
    if exponent and integer_column is not None:
        return None
    decimal = np.ones(ncols, bool)
    if integer_column is not None:
        decimal[integer_column] = False
    text = block
    if exponent:  # split "m.mmmme+xx" into the fields "m.mmmm" and "+xx"
        split = b" " if delimiter is None else delimiter.encode()
        text = block.replace(b"e", split).replace(b"E", split)
        decimal = np.repeat(decimal, 2)
        decimal[1::2] = False
    parsed = _integer_fields(text, len(decimal), delimiter, decimal)
    if parsed is None:
        return None
    digits, decimals, sep, ends = parsed
    power = -decimals
    if exponent:
        marks = np.flatnonzero((np.frombuffer(block, np.uint8) | 32) == ord("e"))
        # each e joins the two halves of one field: a mantissa ends right at it and an exponent starts after it
        if not (np.array_equal(ends[0::2], marks) and np.array_equal(_starts(sep)[1::2], marks + 1)):
            return None
        mantissas, power = digits[:, 0::2], digits[:, 1::2] - decimals[:, 0::2]
    else:
        mantissas = digits
    checked = mantissas[:, decimal[::2] if exponent else decimal]
    if (np.abs(power) > 22).any() or (checked >= _EXACT_INT).any() or (checked <= -_EXACT_INT).any():
        return None
    scale = _POW10[np.abs(power)]
    values = np.where(power >= 0, mantissas * scale, mantissas / scale)
    zero = mantissas == 0
    if zero.any():  # "-0.0" is -0.0: the sign of zero from the field's first byte
        starts = _starts(sep)[0::2] if exponent else _starts(sep)
        negative = (np.frombuffer(text, np.uint8)[starts] == 45).reshape(values.shape)
        values[zero & negative] = -0.0
    return values, None if integer_column is None else digits[:, integer_column].copy()


def _loadtxt(block: bytes, dtype: Any, delimiter: str | None, **options) -> np.ndarray:
    """np.loadtxt of whole lines, ``#`` comments, quiet about blocks of comments only."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "loadtxt: input contained no data")
        return np.loadtxt(_io.BytesIO(block), dtype=dtype, delimiter=delimiter, comments="#", encoding="latin1",
                          **options)


def _parse_block(layout: _Layout, block: bytes, first_line: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(values (n, ncols) float64, the integer column (n,) int64 or None) of a block of pose lines."""
    ic = layout.integer_column
    fast = _fixed_point(block, layout.ncols, layout.delimiter, ic)
    if fast is not None:
        return fast
    try:
        values = _loadtxt(block, np.float64, layout.delimiter, ndmin=2)
        if values.size and values.shape[1] != layout.ncols:
            raise ValueError(f"{values.shape[1]} columns")
        integers = None if ic is None else _loadtxt(block, np.int64, layout.delimiter, usecols=[ic], ndmin=1)
    except (ValueError, OverflowError) as exc:
        last = first_line + block.count(b"\n") - 1
        raise _bad_line(layout, block, first_line) or _error(
            f"{layout.name}, lines {first_line}..{last}: {' '.join(str(exc).split())}") from None
    return values.reshape(-1, layout.ncols), integers


def _is_number(text: str) -> bool:
    if "_" in text:  # Python's float takes 1_000, NumPy's parser does not
        return False
    try:
        float(text)
    except ValueError:
        return False
    return True


def _bad_line(layout: _Layout, block: bytes, first_line: int) -> ValueError | None:
    """The error for the first line of ``block`` that is not a pose line of ``layout`` (None if none is)."""
    for i, raw in enumerate(block.split(b"\n")):
        line = first_line + i
        content = raw.split(b"#", 1)[0].strip()
        if not content:
            continue
        try:
            text = content.decode("ascii")
        except UnicodeDecodeError:
            return _error(f"{layout.name}, line {line}: not ASCII text (is this really a trajectory file?)")
        fields = text.split() if layout.delimiter is None else [c.strip() for c in text.split(layout.delimiter)]
        if len(fields) != layout.ncols:
            return _error(f"{layout.name}, line {line}: expected {layout.ncols} fields ({layout.describe()}), "
                          f"got {len(fields)}")
        for number, (column, field) in enumerate(zip(layout.columns, fields)):
            if not _is_number(field):
                return _error(f"{layout.name}, line {line}, column {column}: cannot parse {field!r} as a number")
            if number == layout.integer_column and not field.lstrip("+-").isdigit():
                return _error(f"{layout.name}, line {line}, column {column}: expected integer nanoseconds, "
                              f"got {field!r}")
    return None


# --------------------------------------------------------------------------- checks


class _Checker:
    """Checks the poses of a file chunk by chunk: finite numbers, nonzero q, times strictly increasing."""

    def __init__(self, name: str, time_label: str = "timestamp"):
        self.name = name
        self.time_label = time_label
        self.previous: tuple[Any, Callable[[], str]] | None = None  # the last time so far, and where it was

    def check(self, where: Callable[[int], str], times: np.ndarray, q: np.ndarray,
              named: Sequence[tuple[str, np.ndarray]], times_ns: np.ndarray | None = None) -> None:
        """``where(i)`` names row i ("line 17"); ``named``: (name, values (n,) or (n, k)) that must be finite;
        with ``times_ns`` the order is checked on the exact nanoseconds (and their seconds must differ too)."""
        for label, values in named:
            bad = ~np.isfinite(values)
            if bad.ndim > 1:
                bad = bad.any(axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                shown = values[i].tolist() if values.ndim > 1 else float(values[i])
                raise _error(f"{self.name}, {where(i)}: {label} is {shown!r}; poses need finite numbers")
        zero = ~q.any(axis=-1)
        if zero.any():
            raise _error(f"{self.name}, {where(int(np.argmax(zero)))}: the quaternion is zero; "
                         "rotations need nonzero quaternions")
        if not len(times):
            return
        keys = times if times_ns is None else times_ns
        before = [] if self.previous is None else [self.previous[0]]
        sequence = np.concatenate([np.asarray(before, dtype=keys.dtype), keys])
        bad = ~(sequence[1:] > sequence[:-1])
        if bad.any():
            j = int(np.argmax(bad))
            i = j + 1 - len(before)  # the row of keys that is not after the one before it
            there = self.previous[1]() if i == 0 else where(i - 1)
            raise _error(f"{self.name}, {where(i)}: {self.time_label} {_plain(keys[i])} is not after the one before "
                         f"it, {_plain(sequence[j])} ({there}); a trajectory's times must increase (sort the file, "
                         "or drop the repeated poses)")
        if times_ns is not None:
            same = ~(np.diff(times) > 0)
            if same.any():
                i = int(np.argmax(same)) + 1
                raise _error(f"{self.name}, {where(i)}: timestamp {int(times_ns[i])} ns is too close to the one "
                             f"before to differ as float64 seconds ({float(times[i])!r})")
        last = len(keys) - 1
        self.previous = (keys[-1], lambda: where(last))


def _plain(value: Any) -> str:
    return str(int(value)) if isinstance(value, (int, np.integer)) else repr(float(value))


def _lines_of(block: bytes, first_line: int) -> Callable[[int], str]:
    """``where(i)`` for the pose rows of a block: computed only when a message needs it."""
    cache: list[list[int]] = []

    def where(i: int) -> str:
        if not cache:
            cache.append(_data_lines(block, first_line))
        return f"line {cache[0][i]}"

    return where


# --------------------------------------------------------------------------- readers


def open_trajectory(path: str, format: str | None = None, times: Any = None) -> TrajectorySource:
    """Open a trajectory file for chunked reading (see the module docstring for the formats)."""
    path = os.fspath(path)
    fmt = trajectory_format(path, format)
    if times is not None and fmt != "kitti":
        raise ValueError(f"`times` is for KITTI files, which hold none; a {fmt} file has its own timestamps.")
    if not os.path.exists(path):
        raise _error(f"input file not found: {path}")
    if fmt == "npz":
        return _open_npz(path)
    size = os.path.getsize(path) if os.path.isfile(path) else 0
    opener = {"tum": _tum_chunks, "kitti": _kitti_chunks, "euroc": _euroc_chunks, "csv": _csv_chunks}[fmt]
    return opener(path, size, times)


def read_trajectory(path: str, format: str | None = None, times: Any = None) -> TrajectoryData:
    """Read a trajectory file: ``times, q, p = read_trajectory("groundtruth.txt")``.

    ``format``: ``"tum"``, ``"kitti"``, ``"euroc"``, ``"npz"`` or ``"csv"`` (default: from the
    suffix, see :func:`trajectory_format`).  ``times``: for KITTI only, a times file (path, one
    time per line) or an array of N times; without it KITTI poses are timed 0, 1, 2, ...

    Returns a :class:`TrajectoryData`: ``times`` (N,) float64 seconds, strictly increasing; ``q``
    (N, 4) (x, y, z, w) as in the file; ``p`` (N, 3) (None for an .npz or .csv without
    positions); ``.times_ns`` the int64 nanoseconds of a EuRoC file.  A problem with the file
    raises :class:`quatpose.io.InputError` (a ValueError) naming the file and the line.
    """
    return open_trajectory(path, format, times).read()


def _text_source(path: str, size: int, fmt: str, has_positions: bool,
                 produce: Callable[[Any, Callable[[int], None] | None], Iterator[TrajectoryChunk]]) -> TrajectorySource:
    def chunks(progress):
        with _open_binary(path) as f:
            yield from produce(f, progress)

    return TrajectorySource(path, fmt, has_positions, size, chunks)


def _skip_bom(f) -> None:
    if f.read(3) != b"\xef\xbb\xbf":
        f.seek(0)


def _tum_chunks(path: str, size: int, times: Any) -> TrajectorySource:
    layout = _Layout(os.path.basename(path), TUM_COLUMNS, None)

    def produce(f, progress):
        _skip_bom(f)
        checker = _Checker(layout.name)
        for first, block in _blocks(f, 1, progress):
            values, _ = _parse_block(layout, block, first)
            t, p, q = values[:, 0], values[:, 1:4], values[:, 4:8]
            checker.check(_lines_of(block, first), t, q, [(c, values[:, i]) for i, c in enumerate(TUM_COLUMNS)])
            yield TrajectoryChunk(t, q, p)  # views of the block: read() concatenates them

    return _text_source(path, size, "tum", True, produce)


def _read_times_file(path: str) -> np.ndarray:
    """A times file: one time in seconds per line (``#`` comments), strictly increasing."""
    layout = _Layout(os.path.basename(path), ("time",), None)
    checker = _Checker(layout.name, "time")
    parts = []
    with _open_binary(os.fspath(path)) as f:
        _skip_bom(f)
        for first, block in _blocks(f, 1, None):
            t = _parse_block(layout, block, first)[0][:, 0]
            checker.check(_lines_of(block, first), t, np.ones((len(t), 1)), [("time", t)])
            parts.append(t)
    return np.concatenate(parts) if parts else np.zeros(0)


def _given_times(times: Any) -> np.ndarray:
    """KITTI's ``times=``: a times file or an array of seconds."""
    if isinstance(times, (str, os.PathLike)):
        return _read_times_file(times)
    t = v.as_numeric_array("times", times).astype(np.float64)
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (N,), got {v._shape_str(t.shape)}.")
    v.check_increasing_times("times", t)
    return t


def _kitti_chunks(path: str, size: int, times: Any) -> TrajectorySource:
    from . import _api
    from ._validation import ORTHONORMAL_TOL, matrix_deviation
    from .reference import matrix_is_bad

    layout = _Layout(os.path.basename(path), KITTI_COLUMNS, None)
    given = None if times is None else _given_times(times)
    tol = ORTHONORMAL_TOL[np.dtype(np.float64)]

    def produce(f, progress):
        _skip_bom(f)
        checker = _Checker(layout.name)
        done = 0
        for first, block in _blocks(f, 1, progress):
            values, _ = _parse_block(layout, block, first)
            where = _lines_of(block, first)
            n = len(values)
            if given is None:
                t = np.arange(done, done + n, dtype=np.float64)
            else:
                if done + n > len(given):
                    raise _error(f"{layout.name}, {where(len(given) - done)}: more poses than the {len(given)} times "
                                 "given")
                t = given[done:done + n]
            checker.check(where, t, np.ones((n, 1)), [(c, values[:, i]) for i, c in enumerate(KITTI_COLUMNS)])
            r = values[:, [0, 1, 2, 4, 5, 6, 8, 9, 10]].reshape(n, 3, 3)
            try:
                q = _api.from_matrix(r)
            except ValueError:
                i = int(np.argmax(matrix_is_bad(r, tol)))
                deviation = matrix_deviation(r[i])
                why = (f"is not orthonormal: max |R^T R - I| = {deviation:.3g} > {tol:g}" if deviation > tol
                       else f"is a reflection (det = {float(np.linalg.det(r[i])):.6g}), not a rotation")
                raise _error(f"{layout.name}, {where(i)}: the rotation R {why}") from None
            done += n
            yield TrajectoryChunk(np.array(t), q, values[:, [3, 7, 11]])
        if given is not None and done != len(given):
            raise _error(f"{layout.name} has {done} poses but {len(given)} times were given")

    return _text_source(path, size, "kitti", True, produce)


def _header_names(text: str) -> list[str]:
    """Column names of a CSV header: stripped, a leading ``#`` and ``[unit]`` suffixes dropped."""
    names = [c.strip() for c in text.split(",")]
    if names:
        names[0] = names[0].lstrip("#").strip()
    return [c.split("[", 1)[0].strip() for c in names]


def _read_header(f, name: str) -> tuple[int, str]:
    """(line number, text) of the first non-blank line."""
    _skip_bom(f)
    for number, raw in enumerate(iter(f.readline, b""), start=1):
        text = _decoded(raw).strip()
        if text:
            return number, text
    raise _error(f"{name} is empty" if f.tell() == 0 else f"{name} has no header line (only blank lines)")


def _columns(name: str, line: int, names: list[str], required: Sequence[str], what: str) -> dict[str, int]:
    index: dict[str, int] = {}
    for i, column in enumerate(names):
        if column in index:
            raise _error(f"{name}, line {line}: column {column!r} appears twice")
        index[column] = i
    missing = [c for c in required if c not in index]
    if missing:
        raise _error(f"{name}, line {line}: missing column {missing[0]!r} ({what})")
    return index


def _euroc_chunks(path: str, size: int, times: Any) -> TrajectorySource:
    name = os.path.basename(path)

    def produce(f, progress):
        line, header = _read_header(f, name)
        names = _header_names(header)
        index = _columns(name, line, names, EUROC_COLUMNS, f"a EuRoC header is {','.join(EUROC_HEADER)}")
        layout = _Layout(name, tuple(names), ",", integer_column=index["timestamp"])
        take_p = [index[c] for c in EUROC_COLUMNS[1:4]]
        take_q = [index[c] for c in ("q_RS_x", "q_RS_y", "q_RS_z", "q_RS_w")]
        checker = _Checker(name)
        for first, block in _blocks(f, line + 1, progress):
            values, ns = _parse_block(layout, block, first)
            t = _seconds(ns)
            p, q = values[:, take_p], values[:, take_q]
            named = [(names[i], values[:, i]) for i in take_p + take_q]
            checker.check(_lines_of(block, first), t, q, named, times_ns=ns)
            yield TrajectoryChunk(t, q, p, ns)

    return _text_source(path, size, "euroc", True, produce)


def _csv_chunks(path: str, size: int, times: Any) -> TrajectorySource:
    name = os.path.basename(path)
    with _open_binary(path) as f:
        line, header = _read_header(f, name)
    names = [c.lower() for c in _header_names(header)]
    known = CSV_COLUMNS + _CSV_SKIPPED
    unknown = [c for c in names if c not in known]
    if unknown:
        raise _error(f"{name}, line {line}: unknown column {unknown[0]!r} (expected {','.join(CSV_COLUMNS)}; "
                     "for a EuRoC file start the header with #timestamp or pass format='euroc')")
    index = _columns(name, line, names, ("t", "q_x", "q_y", "q_z", "q_w"), "a trajectory needs t and q_x..q_w")
    has_p = any(c in index for c in CSV_COLUMNS[7:])
    if has_p:
        _columns(name, line, names, CSV_COLUMNS[7:], "positions need p_x, p_y and p_z")

    def produce(f, progress):
        _read_header(f, name)
        layout = _Layout(name, tuple(names), ",")
        checker = _Checker(name, "t")
        take_q = [index[c] for c in CSV_COLUMNS[3:7]]
        take_p = [index[c] for c in CSV_COLUMNS[7:]] if has_p else []
        trajectory = None
        for first, block in _blocks(f, line + 1, progress):
            values, _ = _parse_block(layout, block, first)
            where = _lines_of(block, first)
            if "trajectory" in index and len(values):
                ids = values[:, index["trajectory"]]
                trajectory = ids[0] if trajectory is None else trajectory
                other = ids != trajectory
                if other.any():
                    raise _error(f"{name}, {where(int(np.argmax(other)))}: trajectory {ids[other][0]:g} after "
                                 f"trajectory {trajectory:g}; a trajectory file holds one trajectory")
            t = values[:, index["t"]]
            q = values[:, take_q]
            p = values[:, take_p] if has_p else None
            checker.check(where, t, q, [(names[i], values[:, i]) for i in [index["t"]] + take_q + take_p])
            yield TrajectoryChunk(t, q, p)

    return _text_source(path, size, "csv", has_p, produce)


def _open_npz(path: str) -> TrajectorySource:
    from . import io as qio
    from .interpolation import from_frames

    src = qio.open_keyframes(path)
    name = os.path.basename(path)
    if src.b != 1:
        raise _error(f"{name} holds {src.b} trajectories; a trajectory file holds one (read it with "
                     "quatpose.io.open_keyframes)")

    def chunks(progress):
        for _, _, rot, pos in src.chunks(1):
            rows = rot[0]
            if src.kind == "frames":
                try:
                    rows = from_frames(rows)
                except ValueError as exc:
                    raise _error(f"{name}: array 'frames': {' '.join(str(exc).split())}") from None
            t = np.asarray(src.times, np.float64).reshape(-1)
            p = None if pos is None else pos[0]
            checker = _Checker(f"array 'q' of {name}", "times")
            checker.check(lambda i: f"row {i}", t, rows, [("q", rows)] + ([] if p is None else [("p", p)]))
            if progress is not None:
                progress(os.path.getsize(path))
            yield TrajectoryChunk(t, rows, p)

    return TrajectorySource(path, "npz", src.has_positions, os.path.getsize(path), chunks)


def _seconds(ns: np.ndarray) -> np.ndarray:
    """int64 nanoseconds -> float64 seconds: whole seconds (exact) plus the fraction (exact when representable),
    of the magnitude, so that a time and its negative convert alike."""
    whole, rest = np.divmod(np.abs(ns), _NS)
    return np.copysign(whole.astype(np.float64) + rest.astype(np.float64) / _NS, ns)


def nanoseconds(times: np.ndarray) -> np.ndarray:
    """float64 seconds -> int64 nanoseconds: of the whole nanoseconds that read back as the same float64
    (:func:`_seconds`), the one with the most trailing zeros, so 1305031102.175304 s, which a float64 holds
    only to 0.24 µs, is 1305031102175304000 ns, not the 1305031102175303936 nearest to the float64;
    the nearest where none reads back."""
    size = np.abs(times)
    whole = np.floor(size)
    fraction = size - whole  # exact
    base = whole.astype(np.int64) * _NS
    sign = np.where(times < 0, -1, 1)
    ns = sign * (base + np.rint(fraction * _NS).astype(np.int64))
    found = np.zeros(len(ns), bool)
    for step in 10 ** np.arange(9, -1, -1):
        candidate = sign * (base + np.rint(fraction * (_NS / step)).astype(np.int64) * step)
        fits = ~found & (_seconds(candidate) == times)
        ns[fits] = candidate[fits]
        found |= fits
    return ns


# --------------------------------------------------------------------------- writers


def checked_arrays(times: Any, q: Any, p: Any, times_ns: Any = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The arrays of :func:`write_trajectory`, checked: times (N,) finite, strictly increasing; q (N, 4)
    finite and nonzero; p (N, 3) finite or None; times_ns (N,) integers within 1 µs of times, or None."""
    from .interpolation import _check_quaternions

    t = v.as_numeric_array("times", times).astype(np.float64)
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (N,), got {v._shape_str(t.shape)}.")
    n = len(t)
    qa = v.as_numeric_array("q", q)
    if qa.shape != (n, 4):
        raise ValueError(f"Expected `q` to have shape ({n}, 4) to match `times`, got {v._shape_str(qa.shape)}.")
    pa = None
    if p is not None:
        pa = v.as_numeric_array("p", p)
        if pa.shape != (n, 3):
            raise ValueError(f"Expected `p` to have shape ({n}, 3) to match `times`, got {v._shape_str(pa.shape)}.")
        bad = ~np.isfinite(pa).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"`p` is non-finite (NaN or inf) at index {i}: {pa[i].tolist()}.")
    v.check_increasing_times("times", t)
    dtype = v.compute_dtype([q] + ([p] if p is not None else []), [qa] + ([pa] if pa is not None else []))
    qa = qa.astype(dtype, copy=False)
    _check_quaternions([("q", qa)], (n,))
    ns = None
    if times_ns is not None:
        ns = np.asarray(times_ns)
        if ns.shape != (n,) or ns.dtype.kind not in "iu":
            raise ValueError(f"Expected `times_ns` to be integers of shape ({n},), got {ns.dtype} "
                             f"{v._shape_str(ns.shape)}.")
        ns = ns.astype(np.int64)
        v.check_increasing_times("times_ns", ns)
        off = np.abs(_seconds(ns) - t) > 1e-6
        if off.any():
            i = int(np.argmax(off))
            raise ValueError(f"`times_ns` disagrees with `times` at index {i}: {int(ns[i])} ns but "
                             f"{float(t[i])!r} s; pass the times_ns that belong to these times, or none.")
    return t, qa, None if pa is None else pa.astype(dtype, copy=False), ns


def _number_format(dtype: np.dtype) -> str:
    """The fewest digits that read back to the same value: repr for float64, 9 significant digits for float32."""
    return "%r" if np.dtype(dtype) == np.float64 else "%.9g"


class TextTrajectoryWriter:
    """Writes the poses of a text format (tum, kitti, euroc, csv) chunk by chunk to a binary file object."""

    def __init__(self, fileobj, fmt: str, *, positions: bool, dtype: Any = np.float64):
        if fmt in ("tum", "kitti", "euroc") and not positions:
            raise ValueError(f"The {fmt} format needs positions: pass `p` (N, 3).")
        self._f = fileobj
        self.format = fmt
        self.positions = positions
        self.rows = 0
        self._last_ns: int | None = None
        number = _number_format(dtype)
        if fmt == "tum":
            self._line = "%r" + f" {number}" * 7 + "\n"
            self._f.write(("# " + " ".join(TUM_COLUMNS) + "\n").encode())
        elif fmt == "kitti":
            self._line = " ".join([number] * 12) + "\n"
        elif fmt == "euroc":
            self._line = "%d" + f",{number}" * 7 + "\n"
            self._f.write((",".join(EUROC_HEADER) + "\n").encode())
        elif fmt == "csv":
            count = 7 if positions else 4
            self._line = "0,%d,%r" + f",{number}" * count + "\n"
            self._f.write((",".join(CSV_COLUMNS[:10 if positions else 7]) + "\n").encode())
        else:
            raise ValueError(f"{fmt} is not a text trajectory format")

    def write(self, chunk: TrajectoryChunk) -> None:
        """Append the chunk's poses (times float64 seconds; times_ns used for EuRoC when given)."""
        for start in range(0, len(chunk), WRITE_ROWS):
            part = slice(start, start + WRITE_ROWS)
            columns = self._columns(chunk, part)
            n = len(columns[0])
            table = np.empty((n, len(columns)), dtype=object)
            for i, column in enumerate(columns):
                table[:, i] = column.tolist()
            self._f.write(((self._line * n) % tuple(table.ravel().tolist())).encode())
            self.rows += n

    def _columns(self, chunk: TrajectoryChunk, part: slice) -> list[np.ndarray]:
        t, q = chunk.times[part], chunk.q[part]
        p = chunk.p[part] if self.positions else None
        if self.format == "tum":
            return [t, *p.T, *q.T]
        if self.format == "kitti":
            from . import _api

            r = np.asarray(_api.to_matrix(q), dtype=q.dtype)
            rt = np.concatenate([r, p[:, :, None]], axis=2)  # (n, 3, 4) = [R | t]
            return list(rt.reshape(len(t), 12).T)
        if self.format == "euroc":
            ns = chunk.times_ns[part] if chunk.times_ns is not None else nanoseconds(t)
            sequence = ns if self._last_ns is None else np.concatenate([[self._last_ns], ns])
            same = ~(np.diff(sequence) > 0)
            if same.any():
                i = int(np.argmax(same))
                pose = self.rows + i + (0 if self._last_ns is not None else 1)
                raise ValueError(f"The times in whole nanoseconds (as EuRoC writes them) do not increase at pose "
                                 f"{pose}: {_plain(sequence[i])} ns, then {_plain(sequence[i + 1])} ns.")
            if len(ns):
                self._last_ns = int(ns[-1])
            return [ns, *p.T, q[:, 3], q[:, 0], q[:, 1], q[:, 2]]
        steps = np.arange(self.rows, self.rows + len(t))
        return [steps, t, *q.T] + ([] if p is None else list(p.T))


def write_chunks(fileobj, path: str, fmt: str, n: int | None, chunks: Iterable[TrajectoryChunk], *,
                 positions: bool, dtype: Any, times_file=None) -> int:
    """Write the poses of ``chunks`` in format ``fmt`` to ``fileobj`` (the temporary file of ``path``), chunk
    by chunk, and their times, one per line, to the binary file ``times_file`` when given; the number of
    poses.  ``n``, their number, is needed for npz (its members are sized first), checked when given."""
    from .io import NpzBlockWriter

    def each(write: Callable[[TrajectoryChunk, int], None]) -> int:
        rows = 0
        for chunk in chunks:
            write(chunk, rows)
            if times_file is not None:
                write_times_file(times_file, np.asarray(chunk.times))
            rows += len(chunk)
        if n is not None and rows != n:
            raise RuntimeError(f"internal error: {rows} poses written, {n} expected")
        return rows

    if fmt != "npz":
        text = TextTrajectoryWriter(fileobj, fmt, positions=positions, dtype=dtype)
        return each(lambda chunk, rows: text.write(chunk))
    layout = {"times": (np.float64, (n,)), "q": (dtype, (n, 4))}
    if positions:
        layout["p"] = (dtype, (n, 3))
    with NpzBlockWriter(path, layout) as npz:

        def members(chunk: TrajectoryChunk, rows: int) -> None:
            for key in layout:
                npz.write(key, (rows,), getattr(chunk, key))

        rows = each(members)
        npz.finish(fileobj)
    return rows


def write_times_file(fileobj, times: np.ndarray) -> None:
    """One time in seconds per line (KITTI's times.txt)."""
    for start in range(0, len(times), WRITE_ROWS):
        part = times[start:start + WRITE_ROWS].tolist()
        fileobj.write((("%r\n" * len(part)) % tuple(part)).encode())


def write_trajectory(path: str, times: Any, q: Any, p: Any, format: str | None = None, *, times_ns: Any = None,
                     times_file: str | None = None, force: bool = False) -> None:
    """Write a trajectory file: ``write_trajectory("out.txt", times, q, p, format="tum")``.

    ``times`` (N,) float64 seconds, strictly increasing; ``q`` (N, 4) (x, y, z, w), written as given
    (KITTI: as the matrix R(q)); ``p`` (N, 3), or None for npz and csv.  ``format`` as in
    :func:`read_trajectory` (a ``.txt`` path needs it).  ``times_ns``: int64 nanoseconds for EuRoC
    (as :func:`read_trajectory` returns them), written instead of the rounded seconds.
    ``times_file``: for KITTI, also write the times there, one per line.  The file is written to a
    temporary file and renamed; an existing ``path`` (or ``times_file``) is kept unless ``force``.
    """
    from .io import atomic_output

    path = os.fspath(path)
    fmt = trajectory_format(path, format, writing=True)
    t, qa, pa, ns = checked_arrays(times, q, p, times_ns)
    if times_file is not None and fmt != "kitti":
        raise ValueError(f"`times_file` is for the kitti format, whose poses hold no times; {fmt} files have them.")
    if pa is None and fmt in ("tum", "kitti", "euroc"):
        raise ValueError(f"The {fmt} format needs positions: pass `p` (N, 3).")

    chunks = chunked(TrajectoryData(t, qa, pa, times_ns=ns))
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_output(path, force=force))
        g = None if times_file is None else stack.enter_context(atomic_output(times_file, force=force, inputs=[path]))
        write_chunks(f, path, fmt, len(t), chunks, positions=pa is not None, dtype=qa.dtype, times_file=g)


def chunked(data: TrajectoryData) -> Iterator[TrajectoryChunk]:
    """A whole trajectory in chunks of WRITE_ROWS poses."""
    t, q, p = data
    for start in range(0, len(t), WRITE_ROWS):
        part = slice(start, start + WRITE_ROWS)
        yield TrajectoryChunk(t[part], q[part], None if p is None else p[part],
                              None if data.times_ns is None else data.times_ns[part])
