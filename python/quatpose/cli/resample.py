"""``quatpose resample IN -o OUT (--rate HZ | --times FILE | --like REF)``: a trajectory at another clock."""
from __future__ import annotations

import argparse
import math
import os
import time
from typing import Callable, Iterator

import numpy as np

from . import convert as conv
from .. import _trajectory_formats as tf
from ._console import PROG, _UsageError, _out
from ._help import BEHAVIOUR
from ._library import _check_backend_name
from ._options import _finite_float, _positive_int
from ._output import TARGET_CHUNK_POSES
from ._progress import _Progress, _progress_enabled
from .. import io as qio

RESAMPLE_EPILOG = f"""\
The common job "give me this trajectory at the camera's / IMU's timestamps": IN's poses are
interpolated (quatpose.interpolation.Trajectory) at the times of a clock:
  --rate HZ     t0 + k / HZ for k = 0, 1, ... while <= the end (each time computed exactly so,
                not by adding a rounded step), t0 and the end IN's first and last times or
                --start / --end; from a EuRoC IN the nanoseconds are ns0 + round(k * 1e9 / HZ)
  --times FILE  the times in FILE, one per line (seconds, '#' comments), strictly increasing
  --like REF    the times of the trajectory file REF (any format below; a EuRoC REF's
                nanoseconds are written exactly to a EuRoC OUT)
--outside: times outside IN's raise an error (default), are held at the end pose (clamp),
or continue the end segments (extrapolate).  --method slerp or squad for rotations
(screw when this quatpose has sclerp), --positions linear or catmull-rom.  The clock is
computed and written in chunks of --chunk samples (a --times or --like clock is read
whole); IN is read whole.

{conv.TRAJECTORY_FORMATS}
{BEHAVIOUR}
examples:
  quatpose resample groundtruth.txt -o gt_200hz.txt --rate 200
  quatpose resample data.csv -o at_camera.csv --like cam_poses.csv --to euroc --method squad
  quatpose resample 00.txt --kitti-times times.txt -o imu.npz --times imu_times.txt --outside clamp
"""


def _rate(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive rate in Hz, got {text!r}")
    return value


def add_command(add: Callable[[str, str, str], argparse.ArgumentParser]) -> None:
    from ..interpolation import OUTSIDE_MODES, POSITION_METHODS

    p = add("resample", "Resample a trajectory file to a clock: a rate, a times file or another trajectory's times.",
            RESAMPLE_EPILOG)
    p.add_argument("input", metavar="IN", help="trajectory file")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="trajectory file to write")
    clock = p.add_mutually_exclusive_group(required=True)
    clock.add_argument("--rate", type=_rate, metavar="HZ", help="a clock at HZ samples per second")
    clock.add_argument("--times", metavar="FILE", help="the times in FILE, one per line (seconds)")
    clock.add_argument("--like", metavar="REF", help="the times of trajectory file REF")
    p.add_argument("--start", type=_finite_float, default=None, metavar="T", help="--rate: the first time (default: IN's)")
    p.add_argument("--end", type=_finite_float, default=None, metavar="T", help="--rate: the last time at most (default: IN's)")
    p.add_argument("--method", choices=("slerp", "squad", "screw"), default="slerp",
                   help="rotations: slerp (C0), squad (C1), screw (needs quatpose.sclerp)")
    p.add_argument("--positions", choices=POSITION_METHODS, default="linear", help="positions: linear or catmull-rom")
    p.add_argument("--outside", choices=OUTSIDE_MODES, default="raise",
                   help="times outside IN's: raise (default), clamp (hold the end pose) or extrapolate")
    p.add_argument("--backend", default="auto", metavar="B", help="auto (default), numpy, warp, opencl, drjit")
    p.add_argument("--chunk", type=_positive_int, default=None, metavar="N",
                   help=f"samples per chunk (default {TARGET_CHUNK_POSES:,})")
    conv.add_format_options(p)
    p.set_defaults(func=cmd_resample)


class _Clock:
    """The sample times, in chunks: ``times`` (float64 seconds) and ``times_ns`` (int64 or None) of k0:k1."""

    def __init__(self, n: int, times: Callable[[int, int], np.ndarray],
                 times_ns: Callable[[int, int], np.ndarray] | None, first: float, last: float):
        self.n, self.times, self.times_ns, self.first, self.last = n, times, times_ns, first, last

    @classmethod
    def rate(cls, rate: float, t0: float, end: float, ns: tuple[int, int] | None) -> "_Clock":
        """t0 + k / rate while <= end; with ``ns`` = (first, last) nanoseconds, first + round(k * 1e9 / rate)
        while <= last, sampled at those nanoseconds' seconds (so OUT reads back as it was sampled)."""

        def times_ns(k0: int, k1: int) -> np.ndarray:
            return ns[0] + np.rint(np.arange(k0, k1, dtype=np.float64) * 1e9 / rate).astype(np.int64)

        def times(k0: int, k1: int) -> np.ndarray:
            if ns is not None:
                return tf._seconds(times_ns(k0, k1))
            return t0 + np.arange(k0, k1, dtype=np.float64) / rate

        def within(k: int) -> bool:
            return bool(times_ns(k, k + 1)[0] <= ns[1]) if ns is not None else t0 + k / rate <= end

        count = math.floor((end - t0) * rate) + 1 if end >= t0 else 0
        while count > 0 and not within(count - 1):  # the rounding of (end - t0) * rate, either way
            count -= 1
        while within(count):
            count += 1
        last = float(times(count - 1, count)[0]) if count else t0
        return cls(count, times, None if ns is None else times_ns, t0, last)

    @classmethod
    def given(cls, t: np.ndarray, ns: np.ndarray | None) -> "_Clock":
        return cls(len(t), lambda k0, k1: t[k0:k1], None if ns is None else (lambda k0, k1: ns[k0:k1]),
                   float(t[0]) if len(t) else 0.0, float(t[-1]) if len(t) else 0.0)


def _outside_error(clock: _Clock, times: np.ndarray, what: str, in_name: str, sample: np.ndarray | None) -> None:
    lo, hi = float(times[0]), float(times[-1])
    if sample is None:  # a --rate clock: its ends
        first, last = clock.first, clock.last
        if lo <= first and last <= hi:
            return
        bad = first if first < lo else last
        raise qio.InputError(f"{what}: the clock from {first!r} to {last!r} goes outside {in_name}'s times "
                             f"[{lo!r}, {hi!r}] (at {bad!r}); use --outside clamp or --outside extrapolate, or "
                             "--start / --end within them")
    outside = (sample < lo) | (sample > hi)
    if outside.any():
        i = int(np.argmax(outside))
        raise qio.InputError(f"{what}: {int(outside.sum()):,} of {len(sample):,} times are outside {in_name}'s times "
                             f"[{lo!r}, {hi!r}], the first {float(sample[i])!r} (time {i + 1}); use --outside clamp "
                             "or --outside extrapolate")


def cmd_resample(args) -> int:
    started = time.perf_counter()
    from .. import interpolation as ip

    _check_backend_name(args.backend)
    if args.method not in ip.TRAJECTORY_METHODS:
        raise _UsageError(f"--method {args.method} is not available yet in this quatpose (it needs quatpose.sclerp); "
                              f"use {' or '.join(ip.TRAJECTORY_METHODS)}")
    if (args.start is not None or args.end is not None) and args.rate is None:
        raise _UsageError("--start and --end go with --rate")
    clock_file = args.times or args.like
    inputs = [args.input] + [f for f in (clock_file, args.kitti_times) if f]
    in_name = os.path.basename(args.input)
    src = conv.open_input(args, args.input)
    fmt = conv.output_format(args, inputs, src.format)
    conv.check_positions(fmt, src.has_positions, in_name)
    reading = _Progress(src.size, _progress_enabled(args), f"bytes of {in_name} read")
    try:
        data = src.read(reading.update)
    finally:
        reading.close()
    if len(data.times) < 2:
        raise qio.InputError(f"{in_name} has {len(data.times)} pose(s); resampling needs at least 2")

    if args.rate is not None:
        start = data.times[0] if args.start is None else args.start
        end = data.times[-1] if args.end is None else args.end
        ns = None
        if data.times_ns is not None and args.start is None:  # a EuRoC IN: a clock of whole nanoseconds
            last = data.times_ns[-1] if args.end is None else tf.nanoseconds(np.array([end]))[0]
            ns = (int(data.times_ns[0]), int(last))
        clock = _Clock.rate(args.rate, float(start), float(end), ns)
        if clock.n == 0:
            raise _UsageError(f"--end {end!r} is before the clock's start {float(start)!r}")
        what, sample = f"--rate {args.rate:g}", None
    elif args.times is not None:
        sample = tf._read_times_file(args.times)
        clock, what = _Clock.given(sample, None), f"--times {os.path.basename(args.times)}"
    else:
        ref = tf.read_trajectory(args.like)
        if ref.format == "kitti":
            raise qio.InputError(f"--like {os.path.basename(args.like)}: a KITTI file holds no times; pass them "
                                 "with --times FILE")
        sample = ref.times
        clock, what = _Clock.given(sample, ref.times_ns), f"--like {os.path.basename(args.like)}"
    if clock.n == 0:
        raise qio.InputError(f"{what}: no times")
    if args.outside == "raise":
        _outside_error(clock, data.times, what, in_name, sample)

    traj = ip.Trajectory(data.times, data.q, data.p, method=args.method, positions=args.positions,
                         outside=args.outside, backend=args.backend)
    chunk = args.chunk or TARGET_CHUNK_POSES
    progress = _Progress(clock.n, _progress_enabled(args), "poses")

    def chunks() -> Iterator[tf.TrajectoryChunk]:
        for k0 in range(0, clock.n, chunk):
            k1 = min(clock.n, k0 + chunk)
            t = clock.times(k0, k1)
            poses = traj(t)
            progress.update(k1 - k0)
            yield tf.TrajectoryChunk(t, poses.q[0], None if poses.p is None else poses.p[0],
                                     None if clock.times_ns is None else clock.times_ns(k0, k1))

    try:
        conv.write_output(args, fmt, clock.n, chunks(), positions=data.p is not None, dtype=data.q.dtype,
                          inputs=inputs)
    finally:
        progress.close()
    if not args.quiet:
        seconds = time.perf_counter() - started
        _out(f"{PROG}: wrote {args.output}: {clock.n:,} poses at {what} from {len(data.times):,} of {in_name} "
                 f"({src.format} -> {fmt}, {args.method}, outside {args.outside}) in {seconds:.2f} s")
    return 0
