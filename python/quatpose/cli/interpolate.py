"""``quatpose interpolate``: N pose pairs of a file at M steps, written chunk by chunk."""
from __future__ import annotations

import os
import time
from typing import Callable, Iterator

import numpy as np

from .. import io as qio
from ..io import InputError
from ._bad_rows import _bad_row_error, _repaired_frames
from ._console import _one_line
from ._library import _backend_info, _check_backend_name, _interpolation
from ._options import DEFAULT_STEPS, _times_list
from ._output import (_Block, _check_fits, _chunk_shape, _even_times, _member, _output_kind, _sample_slices,
                      _say_written, _write_output)


def _interpolated_blocks(src: qio.PairSource, chunk: qio.PairChunk, times: Callable[[int, int], np.ndarray],
                         m: int, args, dtype: np.dtype, members: list[str]) -> Iterator[_Block]:
    """The blocks of one chunk of pairs: its samples in slices of at most --chunk poses."""
    ip = _interpolation()
    name = os.path.basename(src.path)

    def label(member: str, i: int) -> str:
        return f"{member} at {chunk.where(i)}"

    if src.has_positions:
        bad = _bad_row_error(name, [("p0", chunk.p0), ("p1", chunk.p1)], "positions", label, dtype, args.scalar_first)
        if bad:
            raise bad
    r0, r1 = chunk.r0, chunk.r1
    frames = src.kind == "frames"
    if frames and args.orthonormalize:
        r0, r1 = _repaired_frames(name, [("frames0", r0), ("frames1", r1)], label)
    for start, stop in _sample_slices(m, args):
        t = times(start, stop)
        try:
            poses = ip.interpolate(r0, r1, t=t, p0=chunk.p0, p1=chunk.p1, frames=frames, method=args.method,
                                   seq=args.seq, backend=args.backend)
        except ValueError as exc:  # the backend was resolved up front (_backend_info), so this is about the data
            named = [("frames0", r0), ("frames1", r1)] if frames else [("q0", r0), ("q1", r1)]
            found = _bad_row_error(name, named, src.kind, label, dtype, args.scalar_first)
            span = f"pairs {chunk.start}..{chunk.start + len(chunk) - 1}"
            raise found or InputError(f"{name}: {span}: {_one_line(exc)}") from None
        yield chunk.start, start, t, {key: _member(key, poses, None, dtype, args) for key in members}


def cmd_interpolate(args) -> int:
    started = time.perf_counter()
    _check_backend_name(args.backend)
    out_kind = _output_kind(args.output)
    qio.check_output_path(args.output, force=args.force, inputs=[args.input])
    if args.times is not None:
        listed = _times_list(args.times)
        m = len(listed)

        def times(start: int, stop: int) -> np.ndarray:
            return listed[start:stop]
    else:
        m = args.steps or DEFAULT_STEPS

        def times(start: int, stop: int) -> np.ndarray:
            return _even_times(0.0, 1.0, m, start, stop)
    from .._validation import euler_sequence

    if args.method == "euler-lerp":
        euler_sequence(args.seq)
    src = qio.open_pairs(args.input, scalar_first=args.scalar_first)
    dtype = np.dtype(args.dtype) if args.dtype else src.file_dtype
    n = src.n
    rows, step = _chunk_shape(m, args)
    backend = _backend_info(args.backend, dtype, min(n, rows) * step)
    members = ["q"] + (["p"] if src.has_positions else []) + (["R"] if args.matrices else [])
    _check_fits(args, out_kind, (n, m), members, dtype, f"{n:,} pairs x {m:,} steps")

    def blocks() -> Iterator[_Block]:
        for chunk in src.chunks(rows, dtype):
            yield from _interpolated_blocks(src, chunk, times, m, args, dtype, members)

    written = _write_output(args, out_kind, [args.input], (n, m), dtype, members, times, blocks(), "pair", "poses")
    _say_written(args, written, f"{n:,} pairs x {m} steps", n * m, f"{dtype.name}, {args.method}", started, backend)
    return 0
