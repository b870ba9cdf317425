"""The ``quatpose`` command line: interpolate pose files, keyframe trajectories, demo, compare, backends.

``main(argv)`` returns the exit status: 0 on success, 2 on bad usage or bad
input (one line ``quatpose: error: ...`` on stderr; a traceback only with
``--debug``), 130 when interrupted (SIGINT) and 143 on SIGTERM, with no
partial output left behind, 1 on an internal error.  Input files are never
unpickled and an existing output is kept unless ``--force``.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from . import io as qio
from .io import InputError

PROG = "quatpose"
DEFAULT_STEPS = 16
TARGET_CHUNK_POSES = 1 << 20  # poses per chunk by default (~32 MiB of float64 quaternions)
DEMO_FRAMES_PNG = "quatpose_demo_frames.png"
DEMO_METRICS_PNG = "quatpose_demo_metrics.png"
COMPARE_PNG = "quatpose_compare.png"
METHOD_COLORS = {"slerp": "tab:blue", "nlerp": "tab:orange", "frame-lerp": "tab:red", "euler-lerp": "tab:purple"}


class _UsageError(Exception):
    """Bad command-line usage (exit 2)."""


class _Terminated(BaseException):
    """SIGTERM, turned into an exception so that temporary files are removed."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise _UsageError(f"{message} (see '{self.prog} --help')")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str):
        super().__init__(prog, max_help_position=30, width=100)


# --------------------------------------------------------------------------- help texts

PAIR_FORMATS = """\
input formats (IN):
  .npz  q0, q1        (N, 4) quaternions (x, y, z, w); (w, x, y, z) with --scalar-first
        or frames0, frames1  (N, 3, 3): row k is the k-th axis vector of the frame in the
                      reference frame F's coordinates (frames0[i, 0] is G's x axis)
        p0, p1        (N, 3) positions, optional
        No other arrays; object (pickled) arrays are refused, never loaded.  Members saved
        with numpy.savez are memory-mapped, numpy.savez_compressed ones are decompressed as
        a stream; either way the input is processed in chunks of --chunk pairs.
  .csv  a header line naming the columns (any order, case-insensitive), one line per pair:
          q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w[,p0_x,p0_y,p0_z,p1_x,p1_y,p1_z]
        or frames: f0_<axis><component> and f1_<axis><component> for axis, component in
        x, y, z (f0_xy = y component of G's x axis = frames0[i, 0, 1]):
          f0_xx,f0_xy,f0_xz,f0_yx,f0_yy,f0_yz,f0_zx,f0_zy,f0_zz,f1_xx,...,f1_zz[,p0_x,...]
        Blank lines are skipped; a leading '#' on the header is ignored.  Columns are named,
        so --scalar-first does not change how a CSV is read (only how one is written).
"""

OUTPUT_FORMATS = """\
output formats (OUT, chosen by its extension; written to a temporary file in the same
folder and renamed when complete):
  .npz  t (M,)   q (N, M, 4)   p (N, M, 3) if positions were given
        R (N, M, 3, 3) rotation matrices with --matrices (columns = rotated axes;
        for frame-lerp: of the nearest rotations)
        Uncompressed, each array streamed chunk by chunk.
  .csv  one line per (pair, step):
          pair,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z][,R_00,R_01,...,R_22]
        (q_w,q_x,q_y,q_z with --scalar-first; R_ij = row i, column j), 17 significant digits
        for float64, 9 for float32.
"""

BEHAVIOUR = """\
exit status: 0 success, 2 bad usage or bad input (one line on stderr; --debug for a
traceback), 130 interrupted (no partial output is left), 1 internal error.
"""

INTERPOLATE_EPILOG = f"""\
methods: slerp (constant angular speed on the geodesic), nlerp (same path, not constant
speed), frame-lerp (convex combination of the frame vectors: not orthonormal in between;
q is that of the nearest rotation), euler-lerp (convex combination of Euler angles in
--seq: depends on the reference frame).

{PAIR_FORMATS}
{OUTPUT_FORMATS}
{BEHAVIOUR}
examples:
  quatpose interpolate poses.npz -o out.npz --steps 32 --matrices
  quatpose interpolate poses.csv -o out.csv --method nlerp --backend opencl --dtype float32
"""

TRAJECTORY_EPILOG = f"""\
keyframe format (KEYS, .npz):
  times   (K,) shared by all trajectories, or (B, K) one row per trajectory; strictly
          increasing, K >= 2
  q       (B, K, 4) or (K, 4) (one trajectory) keyframe quaternions (x, y, z, w), any signs
          (each keyframe is flipped to the previous one's hemisphere); (w, x, y, z) with
          --scalar-first.  Or frames (B, K, 3, 3) / (K, 3, 3), row k = k-th axis vector.
  p       (B, K, 3) or (K, 3) keyframe positions, optional
sample times: --times T [T ...] (shared by all trajectories), or --steps M: M evenly spaced
times from the first to the last keyframe time of each trajectory (then t is (B, M) when
times is (B, K)).  Samples outside a trajectory's keyframe times hold its end pose.

output (.npz): t (M,) or (B, M), q (B, M, 4), p (B, M, 3) with positions, R (B, M, 3, 3) with
--matrices, omega (B, M, 3) with --angular-velocity (rad per unit time, world frame).
(.csv): trajectory,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z][,R_00..R_22][,omega_x,omega_y,omega_z]

{BEHAVIOUR}
examples:
  quatpose trajectory keys.npz -o path.npz --steps 200 --method squad --positions catmull-rom
  quatpose trajectory keys.npz -o path.csv --times 0 0.5 1 1.5 2 --angular-velocity
"""

DEMO_EPILOG = f"""\
Prints the lecture's example (G = F, H = -90 degrees about y) step by step, then times
1,000,000 random pose pairs x 32 steps on the default backend ("auto") and checks a sample
of 1000 pairs against the NumPy reference.  Writes {DEMO_FRAMES_PNG} (frames drawn as
axis triads for slerp, frame-lerp and euler-lerp) and {DEMO_METRICS_PNG} (quality metrics)
into the current folder (needs matplotlib: pip install 'quatpose[plot]').
--small (or QUATPOSE_DEMO_SMALL=1 in the environment) uses 10,000 pairs.

example:
  quatpose demo --small
"""

COMPARE_EPILOG = f"""\
Interpolates the pairs of IN (same formats as 'quatpose interpolate'; at most --limit pairs)
or, without IN, embedded example pairs, with every method, and prints a table of quality
metrics: orthonormality error of the frames (max |F F^T - I|), angular-speed uniformity
(max/min angle between consecutive samples; 1 is perfect), deviation from the geodesic
(degrees) and dependence on the reference frame F (degrees; F rotated by a fixed rotation).
Writes the picture {COMPARE_PNG} (or --png PATH).

examples:
  quatpose compare
  quatpose compare poses.npz --steps 32 --png cmp.png
"""

BACKENDS_EPILOG = """\
Lists the backends that run here with their default device, the ones that cannot run and
why, the devices found, and the versions of numpy, warp-lang, drjit and pyopencl.

example:
  quatpose backends
"""


# --------------------------------------------------------------------------- parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _steps_int(text: str) -> int:
    value = _positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2 steps (both ends are included), got {value}")
    return value


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _times_list(values: Sequence[str]) -> np.ndarray:
    """``--times 0 0.5,1`` -> array([0, 0.5, 1]) (spaces or commas); _UsageError for anything else."""
    out = []
    for value in values:
        for part in str(value).split(","):
            if part.strip():
                try:
                    out.append(_finite_float(part.strip()))
                except argparse.ArgumentTypeError as exc:
                    raise _UsageError(f"argument --times: {exc}") from None
    if not out:
        raise _UsageError("argument --times: needs at least one time")
    return np.array(out, dtype=np.float64)


def build_parser() -> argparse.ArgumentParser:
    from .interpolation import METHODS, POSITION_METHODS, TRAJECTORY_METHODS

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show a traceback on errors")

    parser = _Parser(prog=PROG, formatter_class=_Formatter, parents=[],
                     description="Batched quaternion pose interpolation (slerp and friends) on files.",
                     epilog="examples:\n  quatpose demo --small\n  quatpose interpolate poses.npz -o out.npz --steps 32\n"
                            "  quatpose backends\n\nRun 'quatpose COMMAND --help' for the file formats.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"quatpose {__version__}")
    parser.add_argument("--debug", action="store_true", default=False, help="show a traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def add(name: str, help_: str, epilog: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=help_, epilog=epilog, parents=[common],
                              formatter_class=_Formatter)

    def output_options(p: argparse.ArgumentParser, chunk_help: str) -> None:
        p.add_argument("-o", "--output", required=True, metavar="OUT", help="output file, .npz or .csv")
        p.add_argument("--backend", default="auto", metavar="B",
                       help="auto (default), numpy, warp, opencl, drjit, optionally with :device")
        p.add_argument("--dtype", choices=("float32", "float64"), default=None,
                       help="compute and output dtype (default: the input's; float64 for CSV)")
        p.add_argument("--scalar-first", action="store_true", help="quaternions are (w, x, y, z) in and out")
        p.add_argument("--matrices", action="store_true", help="also write the rotation matrices R")
        p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
        p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
        p.add_argument("--chunk", type=_positive_int, default=None, metavar="N", help=chunk_help)

    p = add("interpolate", "Interpolate N pose pairs (G, H) at M steps from a file.", INTERPOLATE_EPILOG)
    p.add_argument("input", metavar="IN", help="pose pairs, .npz or .csv (formats below)")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--steps", type=_steps_int, default=None, metavar="M",
                      help=f"M evenly spaced times on [0, 1], both ends included (default {DEFAULT_STEPS})")
    when.add_argument("--times", nargs="+", metavar="T",
                      help="explicit times instead (0 = G, 1 = H; others extrapolate), e.g. --times 0 0.5 1")
    p.add_argument("--method", choices=METHODS, default="slerp", help="interpolation method (default slerp)")
    p.add_argument("--seq", default="xyz", help="Euler sequence for euler-lerp (default xyz, SciPy's strings)")
    p.add_argument("--orthonormalize", action="store_true",
                   help="frames input: use the nearest rotation of frames that are not quite orthonormal")
    output_options(p, f"pairs per chunk (default: about {TARGET_CHUNK_POSES:,} poses per chunk)")
    p.set_defaults(func=cmd_interpolate)

    p = add("trajectory", "Sample keyframe trajectories (B trajectories of K keyframes).", TRAJECTORY_EPILOG)
    p.add_argument("keys", metavar="KEYS", help="keyframes, .npz (format below)")
    when = p.add_mutually_exclusive_group(required=True)
    when.add_argument("--times", nargs="+", metavar="T", help="sample times, e.g. --times 0 0.25 0.5")
    when.add_argument("--steps", type=_steps_int, metavar="M",
                      help="M evenly spaced samples from the first to the last keyframe time")
    p.add_argument("--method", choices=TRAJECTORY_METHODS, default="slerp", help="rotations: slerp (C0) or squad (C1)")
    p.add_argument("--positions", choices=POSITION_METHODS, default="linear", help="positions: linear or catmull-rom")
    p.add_argument("--angular-velocity", action="store_true", help="also write omega (rad per unit time)")
    output_options(p, f"trajectories per chunk (default: about {TARGET_CHUNK_POSES:,} samples per chunk)")
    p.set_defaults(func=cmd_trajectory)

    p = add("demo", "The lecture's example, a million-pose benchmark checked against the reference, pictures.",
            DEMO_EPILOG)
    p.add_argument("--small", action="store_true", help="10,000 pairs instead of 1,000,000 (also QUATPOSE_DEMO_SMALL=1)")
    p.add_argument("--backend", default="auto", metavar="B", help="backend for the benchmark (default auto)")
    p.set_defaults(func=cmd_demo)

    p = add("compare", "The methods side by side: quality metrics as a table and a picture.", COMPARE_EPILOG)
    p.add_argument("input", metavar="IN", nargs="?", default=None, help="pose pairs (.npz or .csv), optional")
    p.add_argument("--steps", type=_steps_int, default=DEFAULT_STEPS, metavar="M", help=f"samples per pair (default {DEFAULT_STEPS})")
    p.add_argument("--seq", default="xyz", help="Euler sequence for euler-lerp (default xyz)")
    p.add_argument("--backend", default="auto", metavar="B", help="backend (default auto)")
    p.add_argument("--scalar-first", action="store_true", help="IN holds (w, x, y, z) quaternions")
    p.add_argument("--limit", type=_positive_int, default=10000, metavar="N", help="use at most N pairs of IN (default 10000)")
    p.add_argument("--png", default=COMPARE_PNG, metavar="PATH", help=f"picture to write (default {COMPARE_PNG})")
    p.add_argument("--force", action="store_true", help="overwrite the picture if it exists")
    p.set_defaults(func=cmd_compare)

    p = add("backends", "What can run here: backends, devices, versions.", BACKENDS_EPILOG)
    p.set_defaults(func=cmd_backends)

    from . import bench  # the harness's options, shared with bench/run_bench.py

    p = add("bench", "Benchmark every backend against the memory roofline and the peers (bench/README.md).",
            "examples:\n  quatpose bench --tiny\n  quatpose bench --ops slerp --dtypes float32 --sizes 1e6,8e6\n")
    bench.add_arguments(p)
    p.set_defaults(func=lambda args: bench.run(args))
    return parser


# --------------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``quatpose`` command line; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    with _sigterm_as_exception():
        try:
            parser = build_parser()
            try:
                args = parser.parse_args(argv)
            except SystemExit as exc:  # --help, --version
                return int(exc.code or 0) if not isinstance(exc.code, str) else 2
            debug = bool(getattr(args, "debug", False))
            if not getattr(args, "command", None):
                raise _UsageError("missing command: interpolate, trajectory, demo, compare or backends (see 'quatpose --help')")
            return int(args.func(args) or 0)
        except KeyboardInterrupt:
            _progress_clear()
            _err("interrupted")
            return 130
        except _Terminated:
            _progress_clear()
            _err("terminated")
            return 143
        except (_UsageError, InputError, ValueError) as exc:
            _progress_clear()
            if debug:
                traceback.print_exc()
            _err(f"error: {_one_line(exc)}")
            return 2
        except Exception as exc:  # a bug or an environment problem (disk full): say so in one line
            _progress_clear()
            if debug:
                traceback.print_exc()
            hint = "" if debug else " (run with --debug for a traceback)"
            _err(f"error: {type(exc).__name__}: {_one_line(exc)}{hint}")
            return 1


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _err(message: str) -> None:
    try:
        sys.stderr.write(f"{PROG}: {message}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _out(message: str = "") -> None:
    sys.stdout.write(message + "\n")
    sys.stdout.flush()


@contextlib.contextmanager
def _sigterm_as_exception():
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise _Terminated()

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not allowed here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# --------------------------------------------------------------------------- progress


_active_progress: list["_Progress"] = []


def _progress_clear() -> None:
    for p in list(_active_progress):
        p.close()


class _Progress:
    """A one-line progress bar on stderr, drawn only on a terminal, at most 10 times a second."""

    def __init__(self, total: int, enabled: bool, label: str = "poses"):
        self.total = max(1, int(total))
        self.label = label
        self.done = 0
        self.start = time.perf_counter()
        self.last = 0.0
        self.drawn = False
        self.enabled = bool(enabled)
        if self.enabled:
            _active_progress.append(self)

    def update(self, n: int) -> None:
        if not self.enabled:
            return
        self.done += int(n)
        now = time.perf_counter()
        if now - self.last < 0.1 and self.done < self.total:
            return
        self.last = now
        frac = min(1.0, self.done / self.total)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        elapsed = now - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        line = f"\r[{bar}] {frac * 100:5.1f}%  {self.done:,}/{self.total:,} {self.label}  {elapsed:5.1f} s  eta {eta:5.1f} s"
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(line)
            sys.stderr.flush()
            self.drawn = True

    def close(self) -> None:
        if self in _active_progress:
            _active_progress.remove(self)
        if self.drawn:
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.write("\r\033[K")
                sys.stderr.flush()
            self.drawn = False


def _progress_enabled(args) -> bool:
    if getattr(args, "quiet", False):
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


# --------------------------------------------------------------------------- shared helpers


def _output_kind(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npz", ".csv"):
        raise InputError(f"unsupported output format {ext or '(no extension)'!r} for {path}: use .npz or .csv")
    return ext[1:]


def _backend_info(backend: str, dtype: Any, work: int) -> tuple[str, str]:
    """(name, device description) of the backend that runs ``work`` elements (ValueError if it cannot run)."""
    registry = _registry()

    module, device = registry.resolve(backend, np.dtype(dtype), max(1, int(work)))
    return getattr(module, "NAME", module.__name__.rsplit(".", 1)[-1]), module.describe(device)


def _check_backend_name(backend: str) -> None:
    registry = _registry()

    registry.split(backend)


def _rate(count: int, seconds: float) -> str:
    if seconds <= 0:
        return "n/a"
    r = count / seconds
    if r >= 1e6:
        return f"{r / 1e6:.1f} M"
    if r >= 1e3:
        return f"{r / 1e3:.1f} k"
    return f"{r:.0f} "


def _registry():
    """The backend registry module, imported on first use to keep ``quatpose --help`` fast."""
    from . import _backends

    return _backends


def _interpolation():
    from . import interpolation

    return interpolation


def _format_values(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.asarray(a, dtype=np.float64).reshape(-1)) + "]"


@np.errstate(invalid="ignore", over="ignore")  # non-finite or huge frames: NaN or inf deviations, refused
def _bad_row_error(src_name: str, named: Sequence[tuple[str, np.ndarray]], kind: str, label: Callable[[str, int], str],
                   dtype: np.dtype, scalar_first: bool) -> InputError | None:
    """The message for the first row that ``kind`` refuses in ``named`` ((member, (n, ...) rows)), else None.

    ``kind`` is "quaternions" or "frames" (rows the library refused: this only
    finds the row, to name it in the file) or "positions" (which the library
    does not check: they are data).  The first row is the smallest index, then
    the first member, as the kernels report it; ``label(member, row)`` names it
    (``q1 at pair 3 (line 5)``, ``q[1, 2]``).
    """
    ip = _interpolation()
    from ._validation import ORTHONORMAL_TOL
    from .reference import matrix_is_bad

    tol = ORTHONORMAL_TOL[np.dtype(dtype)]

    def refused(rows: np.ndarray) -> np.ndarray:
        if kind == "quaternions":
            return ip._bad_quaternions(rows)
        if kind == "frames":  # the rotation matrix of a frame is its transpose
            return matrix_is_bad(np.swapaxes(rows, -1, -2), tol)
        return ~np.isfinite(rows).all(axis=-1)

    hits = [(int(np.argmax(bad)), k) for k, bad in enumerate(refused(rows) for _, rows in named) if bad.any()]
    if not hits:
        return None
    i, k = min(hits)
    member, row = named[k][0], named[k][1][i]
    where = label(member, i)
    if not np.isfinite(row).all():
        why = "is non-finite (NaN or inf)"
    elif kind == "quaternions":
        why = "is zero"
    else:
        deviation = float(ip.orthonormality_error(row))
        if deviation > tol:
            why = f"is not orthonormal (max |F F^T - I| = {deviation:.3g} > {tol:g}; --orthonormalize accepts it)"
        else:
            why = f"is left-handed (det = {np.linalg.det(row.astype(np.float64)):.3g}), not a rotation"
    if kind == "frames":
        return InputError(f"{src_name}: {where} {why}")
    shown = qio.to_scalar_first(row) if kind == "quaternions" and scalar_first else row
    suffix = "; rotations need finite, nonzero quaternions" if kind == "quaternions" else ""
    return InputError(f"{src_name}: {where} {why}: {_format_values(shown)}{suffix}")


_MEMBER_TRAILING = {"q": (4,), "p": (3,), "R": (3, 3), "omega": (3,)}


def _member(key: str, poses: Any, omega: np.ndarray | None, dtype: np.dtype, args) -> np.ndarray:
    """Output member ``key`` (q, p, R or omega) of one chunk, in ``dtype``; q in --scalar-first order."""
    if key == "q":
        q = np.asarray(poses.q, dtype=dtype)
        return qio.to_scalar_first(q) if args.scalar_first else q
    if key == "R":
        return np.asarray(poses.to_matrix(backend=args.backend), dtype=dtype)
    return np.asarray(poses.p if key == "p" else omega, dtype=dtype)


def _check_fits(output: str, out_kind: str, rows: int, m: int, members: Sequence[str], dtype: np.dtype,
                chunk_rows: int, what: str, times_rows: int = 1) -> None:
    """Refuse up front a request whose output cannot fit on disk or whose chunk cannot fit in memory:
    ``rows`` items (pairs, trajectories) x ``m`` poses of ``members``, ``chunk_rows`` items at once."""
    values = sum(math.prod(_MEMBER_TRAILING[key]) for key in members)  # per pose
    if out_kind == "npz":
        output_bytes = (rows * values + times_rows) * m * dtype.itemsize
    else:  # text: at least a digit and a separator per value, the index, step and t columns included
        output_bytes = rows * m * (values + 3) * 2
    chunk = min(rows, chunk_rows)
    resident = (chunk * values + min(times_rows, chunk)) * m * dtype.itemsize + m * 8  # + the float64 times
    qio.check_request_fits(output, what=what, output_bytes=output_bytes, resident_bytes=resident)


def _replayable(produce: Callable[[], Iterator[Any]], keep: bool) -> Callable[[], Iterator[Any]]:
    """Each call is a pass over ``produce()``; with ``keep`` (one chunk) later calls replay the first pass."""
    kept: list = []

    def passes() -> Iterator[Any]:
        if kept:
            yield from kept
            return
        for item in produce():
            if keep:
                kept.append(item)
            yield item

    return passes


# --------------------------------------------------------------------------- interpolate


def _repaired_frames(src_name: str, named: Sequence[tuple[str, np.ndarray]],
                     label: Callable[[str, int], str]) -> list[np.ndarray]:
    """The nearest rotation of every frame of each member (--orthonormalize); the first frame it
    cannot repair (smallest row, then the first member) as an InputError naming it in the file."""
    from ._validation import nearest_rotation

    repaired = [nearest_rotation(rows, check=False) for _, rows in named]  # NaN where not repairable
    hits = [(int(np.argmax(bad)), k) for k, bad in enumerate(~np.isfinite(r).all(axis=(-2, -1)) for r in repaired)
            if bad.any()]
    if hits:
        i, k = min(hits)
        member, row = named[k][0], named[k][1][i]
        why = ("is non-finite (NaN or inf)" if not np.isfinite(row).all() else
               "has no unique nearest rotation (rank < 2, or a reflection whose two smallest singular values are equal)")
        raise InputError(f"{src_name}: {label(member, i)} {why}; --orthonormalize cannot repair it")
    return repaired


def _interpolate_chunk(src: qio.PairSource, chunk: qio.PairChunk, t: np.ndarray, args, dtype: np.dtype):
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
    try:
        return ip.interpolate(r0, r1, t=t, p0=chunk.p0, p1=chunk.p1, frames=frames, method=args.method,
                              seq=args.seq, backend=args.backend)
    except ValueError as exc:  # the backend was resolved up front (_backend_info), so this is about the data
        members = [("frames0", r0), ("frames1", r1)] if frames else [("q0", r0), ("q1", r1)]
        found = _bad_row_error(name, members, src.kind, label, dtype, args.scalar_first)
        span = f"pairs {chunk.start}..{chunk.start + len(chunk) - 1}"
        raise found or InputError(f"{name}: {span}: {_one_line(exc)}") from None


def cmd_interpolate(args) -> int:
    started = time.perf_counter()
    _check_backend_name(args.backend)
    out_kind = _output_kind(args.output)
    qio.check_output_path(args.output, force=args.force, inputs=[args.input])
    times = _times_list(args.times) if args.times is not None else None
    from ._validation import euler_sequence

    if args.method == "euler-lerp":
        euler_sequence(args.seq)
    src = qio.open_pairs(args.input, scalar_first=args.scalar_first)
    dtype = np.dtype(args.dtype) if args.dtype else src.file_dtype
    n = src.n
    m = len(times) if times is not None else args.steps or DEFAULT_STEPS
    chunk_pairs = args.chunk or max(1, TARGET_CHUNK_POSES // m)
    backend_name, backend_desc = _backend_info(args.backend, dtype, min(n, chunk_pairs) * m)
    members = ["q"] + (["p"] if src.has_positions else []) + (["R"] if args.matrices else [])
    _check_fits(args.output, out_kind, n, m, members, dtype, chunk_pairs, f"{n:,} pairs x {m:,} steps")
    t = (times if times is not None else np.linspace(0.0, 1.0, m)).astype(dtype)
    single = n <= chunk_pairs
    # The .npz members are written one after another, so with several chunks each member computes them
    # again: memory stays bounded by a chunk (one chunk is kept and reused).
    passes = 1 if (out_kind == "csv" or single) else len(members)
    progress = _Progress(n * m * passes, _progress_enabled(args))

    def produce() -> Iterator[tuple[int, Any, None]]:
        for chunk in src.chunks(chunk_pairs, dtype):
            poses = _interpolate_chunk(src, chunk, t, args, dtype)
            progress.update(len(chunk) * m)
            yield chunk.start, poses, None

    computed = _replayable(produce, keep=single)
    try:
        with qio.atomic_output(args.output, force=args.force, inputs=[args.input]) as f:
            if out_kind == "npz":
                with qio.NpzStreamWriter(f) as writer:
                    writer.write_array("t", dtype, (m,), [t])
                    for key in members:
                        writer.write_array(key, dtype, (n, m) + _MEMBER_TRAILING[key],
                                           (_member(key, pz, om, dtype, args) for _, pz, om in computed()))
            else:
                cols = qio.csv_output_columns(positions=src.has_positions, matrices=args.matrices,
                                              scalar_first=args.scalar_first)
                writer = qio.CsvPoseWriter(f, cols, dtype)
                for start, pz, om in computed():
                    writer.write(start, t, *(_member(key, pz, om, dtype, args) for key in members))
                writer.close()
    finally:
        progress.close()
    seconds = time.perf_counter() - started
    if not args.quiet:
        _out(f"{PROG}: wrote {args.output}: {n:,} pairs x {m} steps = {n * m:,} poses ({dtype.name}, {args.method}) "
             f"in {seconds:.2f} s, {_rate(n * m, seconds)}poses/s; backend {backend_name}: {backend_desc}")
    return 0


# --------------------------------------------------------------------------- trajectory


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
    if args.times is not None:
        sample = _times_list(args.times)
        per_traj = False
        m = len(sample)
    else:
        m = args.steps
        per_traj = not src.shared_times
        sample = None
    chunk_b = args.chunk or max(1, TARGET_CHUNK_POSES // m)
    backend_name, backend_desc = _backend_info(args.backend, dtype, min(b, chunk_b) * m)
    members = ["q"] + (["p"] if src.has_positions else []) + (["R"] if args.matrices else []) \
        + (["omega"] if args.angular_velocity else [])
    _check_fits(args.output, out_kind, b, m, members, dtype, chunk_b, f"{b:,} trajectories x {m:,} samples",
                times_rows=b if per_traj else 1)
    single = b <= chunk_b
    # as in cmd_interpolate; per-trajectory times are one more member computed from the chunks
    passes = 1 if (out_kind == "csv" or single) else len(members) + int(per_traj)
    progress = _Progress(b * m * passes, _progress_enabled(args), "samples")

    def sample_times(times: np.ndarray) -> np.ndarray:
        if sample is not None:
            return sample.astype(np.float64)
        if times.ndim == 1:
            return np.linspace(float(times[0]), float(times[-1]), m)
        return np.linspace(times[:, 0].astype(np.float64), times[:, -1].astype(np.float64), m, axis=-1)

    def produce() -> Iterator[tuple[int, Any, np.ndarray | None]]:
        for start, times, rot, pos in src.chunks(chunk_b, dtype):

            def label(member: str, i: int) -> str:  # i: flat over this chunk's (trajectory, keyframe)
                return f"{member}[{start + i // src.k}, {i % src.k}]"

            if pos is not None:
                bad = _bad_row_error(name, [("p", pos.reshape(-1, 3))], "positions", label, dtype, args.scalar_first)
                if bad:
                    raise bad
            try:
                q = ip.from_frames(rot, backend=args.backend) if src.kind == "frames" else rot
                traj = ip.Trajectory(times, q, pos, method=args.method, positions=args.positions, backend=args.backend)
                s = sample_times(times)
                poses = traj(s)
                omega = traj.angular_velocity(s) if args.angular_velocity else None
            except ValueError as exc:  # the backend was resolved up front (_backend_info), so this is about the data
                member = "q" if src.kind == "quaternions" else "frames"
                found = _bad_row_error(name, [(member, rot.reshape((-1,) + rot.shape[2:]))], src.kind, label, dtype,
                                       args.scalar_first)
                span = f"trajectories {start}..{start + len(rot) - 1}"
                raise found or InputError(f"{name}: {span}: {_one_line(exc)}") from None
            progress.update(len(rot) * m)
            yield start, poses, omega

    computed = _replayable(produce, keep=single)
    try:
        with qio.atomic_output(args.output, force=args.force, inputs=[args.keys]) as f:
            if out_kind == "npz":
                with qio.NpzStreamWriter(f) as writer:
                    if per_traj:
                        writer.write_array("t", dtype, (b, m), (np.asarray(pz.t, dtype) for _, pz, _ in computed()))
                    else:
                        writer.write_array("t", dtype, (m,), [sample.astype(dtype) if sample is not None
                                                              else sample_times(src.times).astype(dtype)])
                    for key in members:
                        writer.write_array(key, dtype, (b, m) + _MEMBER_TRAILING[key],
                                           (_member(key, pz, om, dtype, args) for _, pz, om in computed()))
            else:
                cols = qio.csv_output_columns(positions=src.has_positions, matrices=args.matrices,
                                              scalar_first=args.scalar_first, index="trajectory",
                                              angular_velocity=args.angular_velocity)
                writer = qio.CsvPoseWriter(f, cols, dtype)
                for start, pz, om in computed():
                    writer.write(start, pz.t, *(_member(key, pz, om, dtype, args) for key in members))
                writer.close()
    finally:
        progress.close()
    seconds = time.perf_counter() - started
    if not args.quiet:
        _out(f"{PROG}: wrote {args.output}: {b:,} trajectories x {m} samples = {b * m:,} poses "
             f"({dtype.name}, {args.method}, {args.positions} positions) in {seconds:.2f} s, "
             f"{_rate(b * m, seconds)}poses/s; backend {backend_name}: {backend_desc}")
    return 0


# --------------------------------------------------------------------------- metrics shared by demo and compare


def _step_angles(q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between consecutive samples, (..., M-1), sign-blind."""
    return _interpolation()._rotation_angle(q[..., 1:, :], q[..., :-1, :])


# A fixed rotation of the reference frame for frame_dependence: 70 degrees about (1, 2, 3)/|.|.
def _frame_change(dtype=np.float64) -> np.ndarray:
    import quatpose

    return quatpose.from_axis_angle(np.array([1.0, 2.0, 3.0]), np.deg2rad(70.0), backend="numpy").astype(dtype)


def _method_metrics(q0: np.ndarray, q1: np.ndarray, steps: int, seq: str, backend: str) -> dict[str, dict[str, float]]:
    """Per method: max orthonormality error, worst speed ratio, max geodesic deviation (deg), max frame dependence (deg)."""
    ip = _interpolation()
    out = {}
    for method in ip.METHODS:
        poses = ip.interpolate(q0, q1, steps, method=method, seq=seq, backend=backend)
        ortho = float(np.max(ip.orthonormality_error(poses)))
        ratio = ip.angular_speed_uniformity(poses)
        geo = ip.geodesic_deviation(poses, q0, q1)
        dep = ip.frame_dependence(method, q0, q1, steps, _frame_change(q0.dtype), seq=seq, backend=backend)
        out[method] = {
            "orthonormality error": ortho,
            "speed max/min": float(np.max(ratio)),
            "geodesic deviation (deg)": float(np.rad2deg(np.max(geo))),
            "frame dependence (deg)": float(np.rad2deg(np.max(dep))),
        }
    return out


def _print_metric_table(metrics: dict[str, dict[str, float]]) -> None:
    methods = list(metrics)
    cols = list(next(iter(metrics.values())))
    widths = [len(c) + 3 for c in cols]
    _out("method".ljust(12) + "".join(c.rjust(w) for c, w in zip(cols, widths)))
    for method in methods:
        row = method.ljust(12)
        for c, w in zip(cols, widths):
            value = metrics[method][c]
            text = "inf" if math.isinf(value) else f"{value:.3g}"
            row += text.rjust(w)
        _out(row)


# --------------------------------------------------------------------------- pictures


def _matplotlib():
    """(Figure, FigureCanvasAgg) without touching pyplot's global state; InputError if not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False) if "matplotlib.pyplot" not in sys.modules else None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise InputError("the pictures need matplotlib: pip install 'quatpose[plot]' (or pip install matplotlib)") from None
    return Figure, FigureCanvasAgg


def _save_png(fig, canvas_cls, path: str, force: bool) -> None:
    canvas_cls(fig)
    with qio.atomic_output(path, force=force) as f:
        fig.savefig(f, format="png", dpi=110)


# The two cases of the frames picture: (title, q0, q1)
def _demo_cases() -> list[tuple[str, np.ndarray, np.ndarray]]:
    import quatpose

    g = np.array([0.0, 0.0, 0.0, 1.0])
    h1 = quatpose.from_axis_angle(np.array([0.0, 1.0, 0.0]), -np.pi / 2, backend="numpy")
    g2 = quatpose.from_euler("xyz", np.deg2rad([20.0, 10.0, 0.0]), backend="numpy")
    h2 = quatpose.from_euler("xyz", np.deg2rad([150.0, 60.0, 120.0]), backend="numpy")
    return [
        ("lecture example: G = F, H = -90° about y", g, h1),
        ("a general pair: G = xyz(20°, 10°, 0°), H = xyz(150°, 60°, 120°)", g2, h2),
    ]


def _projector(azim_deg: float, elev_deg: float) -> np.ndarray:
    """(2, 3) orthographic projection for a camera at azimuth/elevation (matplotlib's convention)."""
    a, e = np.deg2rad(azim_deg), np.deg2rad(elev_deg)
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.array([-np.sin(e) * np.cos(a), -np.sin(e) * np.sin(a), np.cos(e)])
    return np.stack([right, up])


def _draw_frames_png(path: str, force: bool) -> None:
    Figure, Canvas = _matplotlib()
    ip = _interpolation()
    methods = ("slerp", "frame-lerp", "euler-lerp")
    verdicts = {"slerp": "orthonormal, constant speed, on the geodesic", "frame-lerp": "the axes shrink and shear",
                "euler-lerp": "orthonormal, but uneven speed and off the geodesic"}
    cases = _demo_cases()
    views = [(-115.0, 15.0), (-120.0, 20.0)]  # per case: camera azimuth, elevation (degrees)
    steps = 7
    spacing = 2.4
    colors = ("tab:red", "tab:green", "tab:blue")
    fig = Figure(figsize=(17, 8))
    fig.suptitle("Interpolated frames from G (t = 0) to H (t = 1) drawn as axis triads: x red, y green, z blue "
                 "(orthographic view; unit axes have length 1)", fontsize=13)
    for col, ((title, q0, q1), view) in enumerate(zip(cases, views)):
        proj = _projector(*view)
        for row, method in enumerate(methods):
            poses = ip.interpolate(q0, q1, steps, method=method, backend="numpy")
            axes = poses.axes()[0]  # (M, 3, 3), row k = k-th axis vector in F's coordinates
            ortho = float(np.max(ip.orthonormality_error(poses)[0]))
            ratio = float(ip.angular_speed_uniformity(poses)[0])
            geo = float(np.rad2deg(ip.geodesic_deviation(poses, q0, q1)[0]))
            ax = fig.add_subplot(len(methods), len(cases), row * len(cases) + col + 1)
            ax.plot([0, spacing * (steps - 1)], [0, 0], color="0.75", linestyle="--", linewidth=1, zorder=0)
            for j in range(steps):
                ox = spacing * j
                order = np.argsort([-(np.cross(proj[0], proj[1]) @ axes[j, k]) for k in range(3)])
                for k in order:  # farthest first, so nearer axes are drawn on top
                    d = proj @ axes[j, k]
                    ax.annotate("", xy=(ox + d[0], d[1]), xytext=(ox, 0),
                                arrowprops=dict(arrowstyle="-|>", color=colors[k], lw=2.2, mutation_scale=12,
                                                shrinkA=0, shrinkB=0))
                lengths = np.linalg.norm(axes[j], axis=1)
                label = f"t={poses.t[j]:.2f}"
                if method == "frame-lerp":
                    label += f"\n|x|={lengths[0]:.2f} |z|={lengths[2]:.2f}"
                ax.text(ox, -1.25, label, ha="center", va="top", fontsize=8, color="0.25")
            ax.set_xlim(-1.3, spacing * (steps - 1) + 1.3)
            ax.set_ylim(-1.75, 1.25)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_color("0.85")
            verdict = verdicts[method]
            if method == "euler-lerp" and geo < 1e-6 and ratio < 1 + 1e-9:
                verdict = "here the same as slerp (a rotation about one axis of F)"
            ax.set_title(f"{method}: {verdict}\nmax orthonormality error {ortho:.2g}, "
                         f"speed max/min {ratio:.3g}, max off-geodesic {geo:.1f}°", fontsize=10)
        fig.text(0.255 + 0.49 * col, 0.905, title, ha="center", fontsize=12, weight="bold")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.83, bottom=0.01, wspace=0.04, hspace=0.42)
    _save_png(fig, Canvas, path, force)


def _draw_metrics_png(path: str, force: bool) -> None:
    Figure, Canvas = _matplotlib()
    ip = _interpolation()
    title, q0, q1 = _demo_cases()[1]
    steps = 33
    fig = Figure(figsize=(13, 9))
    fig.suptitle(f"Quality of the four methods, {steps} samples, {title}", fontsize=12)
    ax_speed = fig.add_subplot(2, 2, 1)
    ax_ortho = fig.add_subplot(2, 2, 2)
    ax_geo = fig.add_subplot(2, 2, 3)
    ax_dep = fig.add_subplot(2, 2, 4)
    deps = {}
    for method in ip.METHODS:
        poses = ip.interpolate(q0, q1, steps, method=method, backend="numpy")
        color = METHOD_COLORS[method]
        step = np.rad2deg(_step_angles(poses.q[0]))
        ax_speed.plot(np.arange(1, steps), step, marker=".", color=color, label=method)
        ortho = np.maximum(ip.orthonormality_error(poses)[0], 1e-17)
        ax_ortho.semilogy(poses.t, ortho, marker=".", color=color, label=method)
        geo = ip.geodesic_deviation(poses.q[0][:, None, :], q0, q1)
        ax_geo.plot(poses.t, np.rad2deg(geo), marker=".", color=color, label=method)
        deps[method] = float(np.rad2deg(ip.frame_dependence(method, q0, q1, steps, _frame_change(), backend="numpy")[0]))
    ax_speed.set_title("angular step between consecutive samples (constant = uniform speed)")
    ax_speed.set_xlabel("sample index")
    ax_speed.set_ylabel("step angle (degrees)")
    ax_ortho.set_title("orthonormality error of the frames, max |F Fᵀ − I|")
    ax_ortho.set_xlabel("t")
    ax_ortho.set_ylabel("error (log scale; 1e-17 = exact)")
    ax_geo.set_title("distance from the geodesic G → H")
    ax_geo.text(0.5, 0.1, "slerp, nlerp and frame-lerp stay on the geodesic (0°)", transform=ax_geo.transAxes,
                ha="center", fontsize=9, color="0.3", bbox=dict(facecolor="white", edgecolor="none", alpha=0.8))
    ax_geo.set_xlabel("t")
    ax_geo.set_ylabel("degrees")
    names = list(deps)
    values = [max(deps[n], 1e-16) for n in names]
    bars = ax_dep.bar(names, values, color=[METHOD_COLORS[n] for n in names])
    ax_dep.set_yscale("log")
    ax_dep.set_ylim(1e-16, 1e3)
    for bar, n in zip(bars, names):
        ax_dep.text(bar.get_x() + bar.get_width() / 2, bar.get_height() * 2, f"{deps[n]:.2g}°", ha="center", fontsize=9)
    ax_dep.set_title("dependence on the reference frame F (F rotated 70°): max angle")
    ax_dep.set_ylabel("degrees (log scale)")
    for ax in (ax_speed, ax_ortho, ax_geo):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.91, bottom=0.07, wspace=0.22, hspace=0.32)
    _save_png(fig, Canvas, path, force)


def _draw_compare_png(path: str, force: bool, metrics: dict[str, dict[str, float]], label: str, q_first: tuple,
                      steps: int, seq: str, backend: str) -> None:
    Figure, Canvas = _matplotlib()
    ip = _interpolation()
    fig = Figure(figsize=(14, 8))
    fig.suptitle(f"quatpose compare: {label}", fontsize=12)
    cols = list(next(iter(metrics.values())))
    methods = list(metrics)
    for i, c in enumerate(cols):
        ax = fig.add_subplot(2, 3, i + 1 if i < 2 else i + 2)
        values = [metrics[m][c] for m in methods]
        floor = 1.0 if c == "speed max/min" else 1e-17
        shown = [min(max(v, floor), 1e300) if math.isfinite(v) else 1e300 for v in values]
        bars = ax.bar(methods, shown, color=[METHOD_COLORS[m] for m in methods])
        ax.set_yscale("log")
        for bar, v in zip(bars, values):
            ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height(), f"{v:.2g}", ha="center", va="bottom", fontsize=8)
        ax.set_title(c + " (max over pairs)", fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
    ax = fig.add_subplot(1, 3, 3)
    index, q0, q1 = q_first
    for method in methods:
        poses = ip.interpolate(q0, q1, steps, method=method, seq=seq, backend=backend)
        wide = method == "slerp"
        ax.plot(np.arange(1, steps), np.rad2deg(_step_angles(poses.q[0])), marker=".", color=METHOD_COLORS[method],
                label=method, linewidth=4 if wide else 1.5, alpha=0.6 if wide else 1.0, zorder=1 if wide else 2)
    ax.set_title(f"pair {index}: angular step per sample (flat = uniform speed)", fontsize=10)
    ax.set_xlabel("sample index")
    ax.set_ylabel("degrees")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.9, bottom=0.08, wspace=0.3, hspace=0.35)
    _save_png(fig, Canvas, path, force)


# --------------------------------------------------------------------------- demo


def cmd_demo(args) -> int:
    import quatpose

    ip = _interpolation()
    small = args.small or os.environ.get("QUATPOSE_DEMO_SMALL", "").strip().lower() not in ("", "0", "false", "no")
    _check_backend_name(args.backend)
    # The demo's pictures are its own regenerated artefacts with fixed names, so a
    # second run replaces them (still atomically) instead of refusing.
    for png in (DEMO_FRAMES_PNG, DEMO_METRICS_PNG):
        qio.check_output_path(png, force=True)
    try:
        _matplotlib()
        plots = True
    except InputError as exc:
        plots = False
        plot_reason = str(exc)

    # 1. the lecture's example
    title, q0, q1 = _demo_cases()[0]
    _out("1. The lecture's example: G = F (the identity), H = -90° about y; slerp in 5 steps:")
    poses = ip.interpolate(q0, q1, 5, method="slerp", backend="numpy")
    x_axes = quatpose.rotate(poses.q[0], np.array([1.0, 0.0, 0.0]), backend="numpy")
    _out("     t    quaternion (x, y, z, w)               rotated x axis")
    for j in range(5):
        qv = poses.q[0, j]
        xv = x_axes[j]
        _out(f"  {poses.t[j]:5.2f}   ({qv[0]:+.4f}, {qv[1]:+.4f}, {qv[2]:+.4f}, {qv[3]:+.4f})   "
             f"({xv[0]:+.4f}, {xv[1]:+.4f}, {xv[2]:+.4f})")
    fl = ip.interpolate(q0, q1, 5, method="frame-lerp", backend="numpy")
    mid = fl.frames[0, 2, 0]
    _out(f"   frame-lerp at t = 0.5 gives the x axis ({mid[0]:+.4f}, {mid[1]:+.4f}, {mid[2]:+.4f}) of length "
         f"{np.linalg.norm(mid):.4f}: not a rotation (orthonormality error "
         f"{np.max(ip.orthonormality_error(fl)):.3f}).")
    _, g2, h2 = _demo_cases()[1]
    el = ip.interpolate(g2, h2, 33, method="euler-lerp", backend="numpy")
    sl = ip.interpolate(g2, h2, 33, method="slerp", backend="numpy")
    dep = ip.frame_dependence("euler-lerp", g2, h2, 33, _frame_change(), backend="numpy")[0]
    _out(f"   euler-lerp on a general pair: {np.rad2deg(ip.geodesic_deviation(el, g2, h2)[0]):.1f}° off the geodesic, "
         f"speed max/min {ip.angular_speed_uniformity(el)[0]:.2f} (slerp: "
         f"{ip.angular_speed_uniformity(sl)[0]:.6f}), and {np.rad2deg(dep):.1f}° different when F is rotated.")

    # 2. throughput
    n = 10_000 if small else 1_000_000
    m = 32
    dtype = np.dtype(np.float32)
    rng = np.random.default_rng(2024)
    _out("")
    _out(f"2. {n:,} random pose pairs x {m} steps (rotations and positions, {dtype.name}), backend {args.backend!r}:")
    a = quatpose.random(n, dtype=dtype, seed=rng)
    b = quatpose.random(n, dtype=dtype, seed=rng)
    pa = rng.uniform(-1, 1, (n, 3)).astype(dtype)
    pb = rng.uniform(-1, 1, (n, 3)).astype(dtype)
    chunk = min(n, 1 << 16)
    name, desc = _backend_info(args.backend, dtype, chunk * m)
    sample = np.sort(rng.choice(n, size=min(1000, n), replace=False))
    ip.interpolate(a[:chunk], b[:chunk], m, p0=pa[:chunk], p1=pb[:chunk], backend=args.backend)  # warm-up (kernel build)
    got_q = np.empty((len(sample), m, 4), dtype)
    got_p = np.empty((len(sample), m, 3), dtype)
    elapsed = 0.0
    progress = _Progress(n * m, _progress_enabled(args))
    try:
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            t0 = time.perf_counter()
            res = ip.interpolate(a[start:stop], b[start:stop], m, p0=pa[start:stop], p1=pb[start:stop],
                                 backend=args.backend)
            elapsed += time.perf_counter() - t0
            sel = (sample >= start) & (sample < stop)
            got_q[sel] = res.q[sample[sel] - start]
            got_p[sel] = res.p[sample[sel] - start]
            progress.update((stop - start) * m)
    finally:
        progress.close()
    ref = ip.interpolate(a[sample].astype(np.float64), b[sample].astype(np.float64), m,
                         p0=pa[sample].astype(np.float64), p1=pb[sample].astype(np.float64), backend="numpy")
    err_q = float(np.max(np.abs(got_q.astype(np.float64) - ref.q)))
    err_p = float(np.max(np.abs(got_p.astype(np.float64) - ref.p)))
    _out(f"   {n * m:,} poses in {elapsed:.3f} s: {_rate(n * m, elapsed)}poses/s on {name} ({desc}); "
         f"chunks of {chunk:,} pairs, after one warm-up call")
    _out(f"   checked against the NumPy reference (float64) on {len(sample):,} sampled pairs: "
         f"max |dq| = {err_q:.2e}, max |dp| = {err_p:.2e}")
    if not (err_q <= 1e-5 and err_p <= 1e-5):
        raise RuntimeError(f"the {name} backend disagrees with the reference: max |dq| = {err_q:.3g}")

    # 3. pictures
    _out("")
    if not plots:
        _out(f"3. Pictures skipped: {plot_reason}")
        return 0
    _draw_frames_png(DEMO_FRAMES_PNG, force=True)
    _draw_metrics_png(DEMO_METRICS_PNG, force=True)
    here = os.getcwd()
    _out(f"3. Wrote {os.path.join(here, DEMO_FRAMES_PNG)} (frames along the path: slerp, frame-lerp, euler-lerp)")
    _out(f"   and {os.path.join(here, DEMO_METRICS_PNG)} (angular step, orthonormality, geodesic distance, frame dependence)")
    return 0


# --------------------------------------------------------------------------- compare


def cmd_compare(args) -> int:
    import quatpose

    ip = _interpolation()
    _check_backend_name(args.backend)
    from ._validation import euler_sequence

    euler_sequence(args.seq)
    qio.check_output_path(args.png, force=args.force, inputs=[args.input] if args.input else [])
    _matplotlib()
    if args.input:
        src = qio.open_pairs(args.input, scalar_first=args.scalar_first)
        if src.n == 0:
            raise InputError(f"{os.path.basename(args.input)} holds no pose pairs")
        chunk = next(iter(src.chunks(args.limit, np.float64)))
        q0, q1 = chunk.r0, chunk.r1
        if src.kind == "frames":
            q0 = ip.from_frames(q0, backend=args.backend)
            q1 = ip.from_frames(q1, backend=args.backend)
        label = f"{len(q0):,} pairs of {os.path.basename(args.input)}"
        if len(q0) < src.n:
            label += f" (first {len(q0):,} of {src.n:,})"
    else:
        cases = _demo_cases()
        rnd0 = quatpose.random(200, seed=7)
        rnd1 = quatpose.random(200, seed=8)
        q0 = np.concatenate([np.stack([c[1] for c in cases]), rnd0])
        q1 = np.concatenate([np.stack([c[2] for c in cases]), rnd1])
        label = "embedded data: the lecture's example, a general pair and 200 random pairs"
    label += f", {args.steps} samples each"
    metrics = _method_metrics(q0, q1, args.steps, args.seq, args.backend)
    _out(f"Methods compared on {label} (max over pairs):")
    _print_metric_table(metrics)
    shown = 0 if args.input else 1  # embedded: the general pair (in the lecture's example euler-lerp is slerp)
    _draw_compare_png(args.png, args.force, metrics, label, (shown, q0[shown:shown + 1], q1[shown:shown + 1]),
                      args.steps, args.seq, args.backend)
    _out(f"Wrote {os.path.abspath(args.png)}")
    return 0


# --------------------------------------------------------------------------- backends


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def cmd_backends(args) -> int:
    import platform

    import quatpose
    registry = _registry()

    _out(f"quatpose {quatpose.__version__}, Python {platform.python_version()} on {platform.system()} {platform.machine()}")
    _out("versions: " + ", ".join(f"{d} {_version(d)}" for d in ("numpy", "warp-lang", "drjit", "pyopencl", "matplotlib")))
    found = quatpose.backends()
    missing = quatpose.backends_unavailable()
    _out("")
    _out("backends that run here (default device):")
    for name, desc in found.items():
        dtypes = []
        with contextlib.suppress(Exception):
            module, device = registry.resolve(name, np.dtype(np.float32), 1)
            dtypes = [d for d in ("float32", "float64") if module.supports_dtype(device, np.dtype(d))]
        _out(f"  {name:<8} {desc}" + (f"  [{', '.join(dtypes)}]" if dtypes else ""))
    if missing:
        _out("backends that cannot run here:")
        for name, why in missing.items():
            _out(f"  {name:<8} {_one_line(why)}")
    for dtype in ("float32", "float64"):
        with contextlib.suppress(Exception):
            big, _ = _backend_info("auto", dtype, registry.AUTO_MIN_BATCH)
            _out(f'"auto" for {dtype}: {big} for batches of >= {registry.AUTO_MIN_BATCH:,} elements, numpy below')
    devices = _device_listing(found)
    if devices:
        _out("")
        _out("devices:")
        for line in devices:
            _out(f"  {line}")
    return 0


def _device_listing(found: dict[str, str]) -> list[str]:
    lines: list[str] = []
    if "opencl" in found:
        with contextlib.suppress(Exception):
            import pyopencl as cl

            for i, platform_ in enumerate(cl.get_platforms()):
                for j, dev in enumerate(platform_.get_devices()):
                    kind = ("gpu" if dev.type & cl.device_type.GPU else "cpu" if dev.type & cl.device_type.CPU
                            else "accelerator" if dev.type & cl.device_type.ACCELERATOR else "other")
                    lines.append(f"opencl:{i}:{j}  {platform_.name.strip()}: {dev.name.strip()} ({kind}, "
                                 f"{dev.max_compute_units} compute units)")
    if "warp" in found:
        with contextlib.suppress(Exception):
            import warp as wp

            for dev in wp.get_devices():
                lines.append(f"warp:{dev.alias}  {dev.name}")
    if "drjit" in found:
        with contextlib.suppress(Exception):
            import drjit as dr

            for label, backend in (("llvm", dr.JitBackend.LLVM), ("cuda", dr.JitBackend.CUDA)):
                if dr.has_backend(backend):
                    lines.append(f"drjit:{label}  Dr.Jit {label.upper()} backend")
    return lines


if __name__ == "__main__":
    sys.exit(main())
