"""``quatpose convert IN OUT``: a trajectory file in another format; and the trajectory-file options and
output that ``quatpose resample`` shares (:mod:`quatpose.cli.resample`)."""
from __future__ import annotations

import argparse
import contextlib
import os
import time
from typing import Any, Callable, Iterable

import numpy as np

from .. import _trajectory_formats as tf
from ._console import PROG, _UsageError, _out
from ._help import BEHAVIOUR
from ._progress import _Progress, _progress_enabled
from .. import io as qio

TRAJECTORY_FORMATS = """\
trajectory formats (--from / --to, else from the file's suffix):
  tum    .tum, or .txt with 8 numbers per line: timestamp tx ty tz qx qy qz qw (seconds;
         '#' comments)
  kitti  .kitti, or .txt with 12 numbers per line: the row-major 3 x 4 matrix [R | t]; no
         times in the file: --kitti-times FILE (one time per line, KITTI's times.txt) or
         the pose index 0, 1, 2, ...; --out-times FILE writes an output's times
  euroc  .csv starting with '#timestamp': EuRoC's #timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],
         p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [] (other columns are skipped);
         integer nanoseconds, kept exactly from a EuRoC input
  npz    times (K,), q (K, 4) (x, y, z, w), p (K, 3): the keyframes of 'quatpose trajectory'
  csv    trajectory,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z]: the CSV of 'quatpose trajectory'
         (a .csv OUT is EuRoC when IN is EuRoC, else this)
Times must increase strictly; a bad line is named with its number.  Numbers are written
with the fewest digits that read back to the same float64.
"""

CONVERT_EPILOG = f"""\
{TRAJECTORY_FORMATS}
Outputs are written as IN is read, chunk by chunk (an .npz output: once IN is read whole).
{BEHAVIOUR}
examples:
  quatpose convert groundtruth.txt groundtruth.csv --to euroc
  quatpose convert 00.txt 00_tum.txt --from kitti --kitti-times times.txt --to tum
"""


def add_format_options(p: argparse.ArgumentParser) -> None:
    """--from, --to, --kitti-times, --out-times, --force, --quiet."""
    p.add_argument("--from", dest="from_format", choices=tf.FORMATS, default=None, metavar="F",
                   help="IN's format: tum, kitti, euroc, npz, csv (default: from its suffix)")
    p.add_argument("--to", dest="to_format", choices=tf.FORMATS, default=None, metavar="F",
                   help="OUT's format (default: from its suffix; a .txt needs --to)")
    p.add_argument("--kitti-times", default=None, metavar="FILE",
                   help="times of a KITTI input, one per line (default: the pose index)")
    p.add_argument("--out-times", default=None, metavar="FILE",
                   help="also write OUT's times, one per line (for a KITTI output, which has none)")
    p.add_argument("--force", action="store_true", help="overwrite OUT (and --out-times FILE) if they exist")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")


def add_command(add: Callable[[str, str, str], argparse.ArgumentParser]) -> None:
    p = add("convert", "Convert a trajectory file between TUM, KITTI, EuRoC, .npz and .csv.", CONVERT_EPILOG)
    p.add_argument("input", metavar="IN", help="trajectory file")
    p.add_argument("output", metavar="OUT", help="trajectory file to write")
    add_format_options(p)
    p.set_defaults(func=cmd_convert)


def _format(path: str, given: str | None, option: str, *, writing: bool) -> str:
    """The format of ``path`` (tf.trajectory_format), its refusal worded with the command-line option."""
    if given is None and os.path.splitext(path)[1].lower() not in tf.SUFFIXES and (
            writing or os.path.splitext(path)[1].lower() != ".txt"):
        raise _UsageError(f"cannot tell the trajectory format of {os.path.basename(path)} from its suffix: "
                              f"pass {option} (one of {', '.join(tf.FORMATS)})")
    return tf.trajectory_format(path, given, writing=writing)


def output_format(args, inputs: list[str], in_format: str) -> str:
    """OUT's format (a .csv OUT of a EuRoC IN is EuRoC); OUT (and --out-times) checked writable before
    anything is read."""
    given = args.to_format
    if given is None and in_format == "euroc" and os.path.splitext(args.output)[1].lower() == ".csv":
        given = "euroc"
    fmt = _format(args.output, given, "--to", writing=True)
    qio.check_output_path(args.output, force=args.force, inputs=inputs)
    if args.out_times is not None:
        qio.check_output_path(args.out_times, force=args.force, inputs=inputs + [args.output])
    return fmt


def open_input(args, path: str, *, kind: str = "IN") -> tf.TrajectorySource:
    fmt = _format(path, args.from_format, "--from", writing=False)
    if args.kitti_times is not None and fmt != "kitti":
        raise _UsageError(f"--kitti-times is for a KITTI {kind}; {os.path.basename(path)} is not one")
    return tf.open_trajectory(path, fmt, args.kitti_times)


def check_positions(fmt: str, has_positions: bool, name: str) -> None:
    if fmt in ("tum", "kitti", "euroc") and not has_positions:
        raise qio.InputError(f"{name} has no positions, which the {fmt} format needs")


def write_output(args, fmt: str, n: int | None, chunks: Iterable[tf.TrajectoryChunk], *, positions: bool,
                 dtype: Any, inputs: list[str]) -> int:
    """Write OUT (and --out-times) atomically, chunk by chunk (tf.write_chunks); the number of poses."""
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(qio.atomic_output(args.output, force=args.force, inputs=inputs))
        g = None if args.out_times is None else stack.enter_context(
            qio.atomic_output(args.out_times, force=args.force, inputs=inputs + [args.output]))
        return tf.write_chunks(f, args.output, fmt, n, chunks, positions=positions, dtype=dtype, times_file=g)


def cmd_convert(args) -> int:
    started = time.perf_counter()
    inputs = [args.input] + ([args.kitti_times] if args.kitti_times else [])
    src = open_input(args, args.input)
    fmt = output_format(args, inputs, src.format)
    check_positions(fmt, src.has_positions, os.path.basename(args.input))
    progress = _Progress(src.size, _progress_enabled(args), "bytes read")
    try:
        if fmt == "npz":  # the archive's members are sized up front: IN whole
            data = src.read(progress.update)
            n, dtype, chunks = len(data.times), data.q.dtype, tf.chunked(data)
        else:  # streamed: each chunk is written as it is read
            n, dtype, chunks = None, np.float64, src.chunks(progress.update)
        n = write_output(args, fmt, n, chunks, positions=src.has_positions, dtype=dtype, inputs=inputs)
    finally:
        progress.close()
    if not args.quiet:
        seconds = time.perf_counter() - started
        _out(f"{PROG}: wrote {args.output}: {n:,} poses ({src.format} -> {fmt}) in {seconds:.2f} s")
    return 0
