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
import signal
import sys
import threading
import traceback
from typing import Sequence

from ..io import InputError
from ._console import PROG, _err, _one_line, _UsageError
from ._help import (BACKENDS_EPILOG, BENCH_EPILOG, COMPARE_EPILOG, COMPARE_PNG, DEMO_EPILOG, INTERPOLATE_EPILOG,
                    TRAJECTORY_EPILOG)
from ._options import DEFAULT_STEPS, _positive_int, _steps_int
from ._output import TARGET_CHUNK_POSES
from ._progress import _progress_clear
from . import convert, resample
from .backends import cmd_backends
from .compare import cmd_compare
from .demo import cmd_demo
from .interpolate import cmd_interpolate
from .trajectory import cmd_trajectory


class _Terminated(BaseException):
    """SIGTERM, turned into an exception so that temporary files are removed."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise _UsageError(f"{message} (see '{self.prog} --help')")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str):
        super().__init__(prog, max_help_position=30, width=100)


def build_parser() -> argparse.ArgumentParser:
    from ..interpolation import METHODS, POSITION_METHODS, TRAJECTORY_METHODS

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show a traceback on errors")

    parser = _Parser(prog=PROG, formatter_class=_Formatter, parents=[],
                     description="Batched quaternion pose interpolation (slerp and friends) on files.",
                     epilog="examples:\n  quatpose demo --small\n  quatpose interpolate poses.npz -o out.npz --steps 32\n"
                            "  quatpose backends\n\nRun 'quatpose COMMAND --help' for the file formats.")
    from .. import __version__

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
                       help="compute and output dtype of the poses, t stays float64 (default: the input's; "
                            "float64 for CSV)")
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
    output_options(p, f"poses per chunk (default {TARGET_CHUNK_POSES:,}): whole pairs while they fit, else "
                      "slices of one pair's steps")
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
    output_options(p, f"samples per chunk (default {TARGET_CHUNK_POSES:,}): whole trajectories while they fit, "
                      "else slices of one trajectory's samples")
    p.set_defaults(func=cmd_trajectory)
    resample.add_command(add)  # the trajectory-file commands declare their own options
    convert.add_command(add)

    p = add("demo", "The lecture's example, a million-pose benchmark checked against the reference, pictures.",
            DEMO_EPILOG)
    p.add_argument("--small", action="store_true", help="10,000 pairs instead of 1,000,000 (also QUATPOSE_DEMO_SMALL=1)")
    p.add_argument("--backend", default="auto", metavar="B", help="backend for the benchmark (default auto)")
    p.add_argument("--out", default="", metavar="DIR", help="folder for the pictures (default: the current folder)")
    p.add_argument("--force", action="store_true", help="overwrite the pictures if they exist")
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

    from .. import bench  # the harness's options, shared with bench/run_bench.py

    p = add("bench", "Benchmark every backend against the memory roofline and the peers (bench/README.md).",
            BENCH_EPILOG)
    bench.add_arguments(p)
    p.set_defaults(func=lambda args: bench.run(args))
    return parser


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
