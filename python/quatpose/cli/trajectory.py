"""``quatpose trajectory``: keyframe trajectories sampled at given or evenly spaced times."""
from __future__ import annotations

import os
import time
from typing import Iterator

import numpy as np

from .. import io as qio
from ..io import InputError
from ._bad_rows import _bad_row_error
from ._console import _one_line
from ._library import _backend_info, _check_backend_name, _interpolation
from ._options import _times_list
from ._output import (_Block, _check_fits, _chunk_shape, _even_times, _member, _output_kind, _sample_slices,
                      _say_written, _write_output)


def cmd_trajectory(args) -> int:
    started = time.perf_counter()
    ip = _interpolation()
    _check_backend_name(args.backend)
    out_kind = _output_kind(args.output)
    qio.check_output_path(args.output, force=args.force, inputs=[args.keys])
    src = qio.open_keyframes(args.keys, scalar_first=args.scalar_first)
    name = os.path.basename(src.path)
    dtype = np.dtype(args.dtype) if args.dtype else src.file_dtype
    b = src.b
    listed = _times_list(args.times) if args.times is not None else None
    m = len(listed) if listed is not None else args.steps

    def sample_times(times: np.ndarray, start: int, stop: int) -> np.ndarray:
        """Samples start:stop for keyframe times (K,) (shared: (S,)) or (R, K) (per trajectory: (R, S))."""
        if listed is not None:
            return listed[start:stop]
        return _even_times(times[..., 0], times[..., -1], m, start, stop)

    shared = listed is not None or src.shared_times
    rows, step = _chunk_shape(m, args)
    backend = _backend_info(args.backend, dtype, min(b, rows) * step)
    members = ["q"] + (["p"] if src.has_positions else []) + (["R"] if args.matrices else []) \
        + (["omega"] if args.angular_velocity else [])
    _check_fits(args, out_kind, (b, m), members, dtype, f"{b:,} trajectories x {m:,} samples", per_row_times=not shared)

    def blocks() -> Iterator[_Block]:
        for start, times, rot, pos in src.chunks(rows, dtype):

            def label(member: str, i: int) -> str:  # i: flat over this chunk's (trajectory, keyframe)
                return f"{member}[{start + i // src.k}, {i % src.k}]"

            if pos is not None:
                bad = _bad_row_error(name, [("p", pos.reshape(-1, 3))], "positions", label, dtype, args.scalar_first)
                if bad:
                    raise bad

            def refusal(exc: ValueError) -> InputError:  # the backend was resolved up front: this is the data
                member = "q" if src.kind == "quaternions" else "frames"
                found = _bad_row_error(name, [(member, rot.reshape((-1,) + rot.shape[2:]))], src.kind, label, dtype,
                                       args.scalar_first)
                return found or InputError(f"{name}: trajectories {start}..{start + len(rot) - 1}: {_one_line(exc)}")

            try:
                q = ip.from_frames(rot, backend=args.backend) if src.kind == "frames" else rot
                traj = ip.Trajectory(times, q, pos, method=args.method, positions=args.positions, outside="clamp",
                                     backend=args.backend)
            except ValueError as exc:
                raise refusal(exc) from None
            for first_step, stop in _sample_slices(m, args):
                s = sample_times(times, first_step, stop)
                try:
                    poses = traj(s)
                    omega = traj.angular_velocity(s) if args.angular_velocity else None
                except ValueError as exc:
                    raise refusal(exc) from None
                yield start, first_step, s, {key: _member(key, poses, omega, dtype, args) for key in members}

    def shared_times(start: int, stop: int) -> np.ndarray:
        return sample_times(src.times, start, stop)

    written = _write_output(args, out_kind, [args.keys], (b, m), dtype, members, shared_times if shared else None,
                            blocks(), "trajectory", "samples")
    _say_written(args, written, f"{b:,} trajectories x {m} samples", b * m,
                 f"{dtype.name}, {args.method}, {args.positions} positions", started, backend)
    return 0
