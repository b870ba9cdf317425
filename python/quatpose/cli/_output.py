"""The one write path of interpolate and trajectory: chunked poses into .npz or .csv, written atomically."""
from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Iterator

import numpy as np

from .. import io as qio
from ..io import InputError
from ._console import PROG, _out, _rate
from ._progress import _Progress, _progress_enabled

# Poses per chunk by default: what bounds the peak memory of interpolate and trajectory
# (bench/README.md, "Memory of the command line", has the measured peaks).
TARGET_CHUNK_POSES = 1 << 19


def _output_kind(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npz", ".csv"):
        raise InputError(f"unsupported output format {ext or '(no extension)'!r} for {path}: use .npz or .csv")
    return ext[1:]


_MEMBER_TRAILING = {"q": (4,), "p": (3,), "R": (3, 3), "omega": (3,)}


# One chunk of output: (first row (pair or trajectory), first sample, float64 times (S,) shared by the
# rows or (R, S), {member: (R, S, ...) array in the output dtype} for q, p, R, omega).
_Block = tuple[int, int, np.ndarray, dict[str, np.ndarray]]


def _member(key: str, poses: Any, omega: np.ndarray | None, dtype: np.dtype, args) -> np.ndarray:
    """Output member ``key`` (q, p, R or omega) of one chunk, in ``dtype``; q in --scalar-first order."""
    if key == "q":
        q = np.asarray(poses.q, dtype=dtype)
        return qio.to_scalar_first(q) if args.scalar_first else q
    if key == "R":
        return np.asarray(poses.to_matrix(backend=args.backend), dtype=dtype)
    return np.asarray(poses.p if key == "p" else omega, dtype=dtype)


def _chunk_shape(m: int, args) -> tuple[int, int]:
    """(rows, samples) per chunk of --chunk poses: whole rows while they fit, else slices of one row."""
    poses = args.chunk or TARGET_CHUNK_POSES
    return max(1, poses // m), min(m, poses)


def _check_fits(args, out_kind: str, shape: tuple[int, int], members: list[str], dtype: np.dtype, what: str,
                per_row_times: bool = False) -> None:
    """Refuse up front a request whose output cannot fit on disk or whose chunk cannot fit in memory.

    ``shape`` is (rows, samples per row) of poses with ``members``; times are float64, one row of
    them or one per row (``per_row_times``).  A .npz needs room for its largest member twice while it
    is written (each member is a temporary .npy until qio.NpzBlockWriter copies it in).  A .csv line
    takes at least a digit and a separator per value, the pair, step and t columns included.
    """
    n, m = shape
    values = sum(math.prod(_MEMBER_TRAILING[key]) for key in members)  # per pose
    time_rows = n if per_row_times else 1
    if out_kind == "npz":
        sizes = [time_rows * m * 8] + [n * m * math.prod(_MEMBER_TRAILING[key]) * dtype.itemsize for key in members]
        output_bytes, disk_bytes = sum(sizes), sum(sizes) + max(sizes)
    else:
        output_bytes = disk_bytes = n * m * (values + 3) * 2
    rows, step = _chunk_shape(m, args)
    resident = min(n, rows) * step * values * dtype.itemsize + min(time_rows, rows) * step * 8
    qio.check_request_fits(args.output, what=what, output_bytes=output_bytes, disk_bytes=disk_bytes,
                           resident_bytes=resident)


def _sample_slices(m: int, args) -> Iterator[tuple[int, int]]:
    """(start, stop) of each chunk's samples along a row of ``m``."""
    step = _chunk_shape(m, args)[1]
    return ((start, min(m, start + step)) for start in range(0, m, step))


def _even_times(first: Any, last: Any, m: int, start: int, stop: int) -> np.ndarray:
    """Samples ``start:stop`` of ``np.linspace(first, last, m)`` (first, last: scalars, or (R,) for (R, S)),
    computed as linspace computes each sample, so the slices of a chunked run are the unchunked numbers."""
    first = np.asarray(first, np.float64)[..., None]
    last = np.asarray(last, np.float64)[..., None]
    t = np.arange(start, stop, dtype=np.float64) * ((last - first) / (m - 1)) + first
    if stop == m:
        t[..., -1] = last[..., 0]
    return t


def _write_output(args, out_kind: str, inputs: list[str], shape: tuple[int, int], dtype: np.dtype,
                  members: list[str], shared_times: Callable[[int, int], np.ndarray] | None,
                  blocks: Iterator[_Block], csv_index: str, progress_label: str) -> list[str]:
    """Write each block of every member as it comes (each chunk is computed once); the members written.

    ``shared_times(start, stop)`` gives samples of the .npz's (M,) ``t``; without it ``t`` is (N, M),
    from the blocks.  Times are written in float64 whatever ``dtype``.  The progress bar counts the
    N x M poses as ``progress_label``.
    """
    n, m = shape
    with _Progress(n * m, _progress_enabled(args), progress_label) as progress, \
            qio.atomic_output(args.output, force=args.force, inputs=inputs) as f:
        if out_kind == "npz":
            layout = {"t": (np.float64, (m,) if shared_times else (n, m))}
            layout.update({key: (dtype, (n, m) + _MEMBER_TRAILING[key]) for key in members})
            with qio.NpzBlockWriter(args.output, layout) as writer:
                if shared_times is not None:
                    for start, stop in _sample_slices(m, args):
                        writer.write("t", (start,), shared_times(start, stop))
                for row, first_step, t, values in blocks:
                    if shared_times is None:
                        writer.write("t", (row, first_step), t)
                    for key in members:
                        writer.write(key, (row, first_step), values[key])
                    progress.update(values["q"].shape[0] * values["q"].shape[1])
                writer.finish(f)
        else:
            cols = qio.csv_output_columns(positions="p" in members, matrices="R" in members,
                                          scalar_first=args.scalar_first, index=csv_index,
                                          angular_velocity="omega" in members)
            writer = qio.CsvPoseWriter(f, cols, dtype)
            for row, first_step, t, values in blocks:
                writer.write(row, t, *(values[key] for key in members), first_step=first_step)
                progress.update(values["q"].shape[0] * values["q"].shape[1])
            writer.close()
    return ["t"] + members


def _say_written(args, written: list[str], counted: str, poses: int, details: str, started: float,
                 backend: tuple[str, str]) -> None:
    """The closing line of interpolate and trajectory (none with --quiet): what was written, how fast, where."""
    seconds = time.perf_counter() - started
    if not args.quiet:
        _out(f"{PROG}: wrote {args.output} ({', '.join(written)}): {counted} = {poses:,} poses ({details}) in "
             f"{seconds:.2f} s, {_rate(poses, seconds)}poses/s; backend {backend[0]}: {backend[1]}")
