"""The benchmark harness (``quatpose bench``, ``python bench/run_bench.py``): method in bench/README.md.

For each op x backend x dtype x size it measures, in one run and interleaved:

* **end-to-end** throughput: NumPy arrays in and out through the public API
  (``quatpose.slerp(..., backend=...)``), validation and result allocation
  included: what a pipeline sees;
* **kernel-only** throughput: inputs and output already in the framework's own
  memory, the backend's own kernels, device synchronized before the clock stops
  (adapters in ``bench/native.py``);
* the **roofline**: a copy of the same byte count (pairwise ops) or a pure write
  of the output bytes (grid ops) in every framework; the best of them is the
  roofline and every result is also reported as a fraction of it;
* **peers**: SciPy ``Rotation``, numpy-quaternion, Warp's ``wp.quat_*``
  builtins, Dr.Jit's ``dr.slerp`` / ``dr.quat_to_matrix`` ...;
* **per-call overhead** at N = 1 and 100 (microseconds per call).

Bytes moved per element follow STREAM's convention: every byte the op must read
or write is counted once (no write-allocate traffic, no re-reads); a pairwise
float32 slerp is 16 + 16 + 4 read + 16 written = 52 B.

Output: ``<out>/<name>.json`` (everything, with machine, versions, date, git
commit), ``<out>/<name>.md`` (the issue's target table filled in, the tables at
the target size, overhead, what was skipped and why) and ``<out>/<name>.png``
(throughput against size per op and backend, rooflines drawn; float64 in
``<name>-float64.png``).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import gc
import importlib
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from quatpose import _backends as registry
from quatpose import io as qio
from quatpose._backends._host import cpu_name
from quatpose.io import InputError

SCHEMA = "quatpose-bench/1"

OPS: tuple[str, ...] = ("multiply", "rotate", "to_matrix", "from_matrix", "slerp", "slerp_grid", "interpolate")
"""Benchmarked ops, in report order."""

TITLES = {
    "multiply": "multiply",
    "rotate": "rotate",
    "to_matrix": "to_matrix",
    "from_matrix": "from_matrix",
    "slerp": "slerp pairwise",
    "slerp_grid": "slerp grid N×M",
    "interpolate": "interpolate + positions",
}
GRID_OPS = ("slerp_grid", "interpolate")

# (words read per element, words written per element) of the pairwise ops, in units of the dtype
PAIRWISE_WORDS = {
    "multiply": (8, 4),
    "rotate": (7, 3),
    "to_matrix": (4, 9),
    "from_matrix": (9, 4),
    "slerp": (9, 4),
}
# grid ops: (words read per pair, words written per output element); plus one word per time read
GRID_WORDS = {"slerp_grid": (8, 4), "interpolate": (14, 7)}

BACKENDS: tuple[str, ...] = ("numpy", "warp", "opencl", "drjit")
CPU_SPECS = {"numpy": "numpy", "warp": "warp:cpu", "opencl": "opencl", "drjit": "drjit:llvm"}
GPU_SPECS = {"warp": "warp:cuda", "opencl": "opencl:nvidia", "drjit": "drjit:cuda"}
KERNEL_BACKENDS = ("warp", "opencl", "drjit")

DEFAULT_SIZES = (1_000, 10_000, 100_000, 1_000_000, 8_000_000)
DEFAULT_GPU_SIZES = (10_000, 100_000, 1_000_000, 8_000_000, 100_000_000)
OVERHEAD_SIZES = (1, 100)
TARGET_SIZE = 8_000_000
GRID_M = 32
SCIPY_MAX = 1_000_000
QUATERNION_MAX = 10_000_000
ROOFLINE_MIN = 1_000
SEED = 20240611
RESERVE_BYTES = 3 << 30  # keep this much memory free

# the targets (CPU host, float32, end-to-end, TARGET_SIZE poses)
T_BEST = 0.8
T_DRJIT = 0.7
T_OPENCL = 0.5
T_WARP_VS_BUILTIN = 4.0
T_GRID = 0.6
T_SCIPY = 300.0
T_GPU = 0.8


# ------------------------------------------------------------------------------------ paths


def repo_root() -> Path | None:
    """The source checkout this package runs from (the one holding bench/native.py), if any."""
    here = Path(__file__).resolve()
    for candidate in (here.parents[2], Path.cwd()):
        if (candidate / "bench" / "native.py").is_file():
            return candidate
    return None


def load_native():
    """bench/native.py as a module (it lives in the checkout, not in the installed package)."""
    root = repo_root()
    if root is None:
        raise ImportError("bench/native.py not found: kernel-only numbers need a source checkout of quatpose "
                          "(run from its root)")
    name = "quatpose_bench_native"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, root / "bench" / "native.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


# ------------------------------------------------------------------------------------ options


def _size(text: str) -> int:
    s = text.strip().lower().replace("_", "").replace(",", "")
    mult = 1
    if s and s[-1] in "kmg":
        mult = {"k": 1_000, "m": 1_000_000, "g": 1_000_000_000}[s[-1]]
        s = s[:-1]
    try:
        value = float(s) * mult
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text!r} (e.g. 1000, 1e6, 8M)") from None
    if value < 1 or value != int(value):
        raise argparse.ArgumentTypeError(f"sizes are positive integers, got {text!r}")
    return int(value)


def _sizes(text: str) -> list[int]:
    return [_size(p) for p in text.split(",") if p.strip()]


def _names(allowed: Sequence[str], aliases: dict[str, str] | None = None):
    aliases = aliases or {}

    def parse(text: str) -> list[str]:
        out = []
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            part = aliases.get(part, part)
            base = part.split(":", 1)[0]
            if base not in allowed:
                raise argparse.ArgumentTypeError(f"unknown {part!r}; choose from {', '.join(allowed)}")
            out.append(part)
        return out

    return parse


def add_arguments(parser: argparse.ArgumentParser, default_out: Path | None = None) -> argparse.ArgumentParser:
    """The harness's options (shared by ``quatpose bench`` and bench/run_bench.py).

    ``default_out`` is the results folder without ``--out``: None for the current
    folder (``quatpose bench``); bench/run_bench.py passes the checkout's
    bench/results, the one place that writes into the checkout by default.
    """
    parser.add_argument("--sizes", type=_sizes, default=None, metavar="LIST",
                        help="comma-separated element counts, e.g. 1e3,1e6,8M (default "
                             f"{','.join(f'{s:.0e}'.replace('e+0', 'e') for s in DEFAULT_SIZES)}; per-call overhead is measured "
                             f"at {' and '.join(map(str, OVERHEAD_SIZES))} besides)")
    parser.add_argument("--ops", type=_names(OPS, {"grid": "slerp_grid", "slerp-grid": "slerp_grid"}), default=None,
                        metavar="LIST", help=f"ops to run (default all: {','.join(OPS)})")
    parser.add_argument("--backends", type=_names(BACKENDS), default=None, metavar="LIST",
                        help="backends, optionally with a device (warp:cpu, opencl:0:0, drjit:llvm); default "
                             "numpy,warp,opencl,drjit on the CPU, the CUDA devices with --gpu")
    parser.add_argument("--dtypes", type=_names(("float32", "float64")), default=None, metavar="LIST",
                        help="float32,float64 (default both)")
    parser.add_argument("--repeats", type=int, default=None, metavar="R",
                        help="timed samples per measurement (default 5; at least 3 for calls over "
                             "the per-measurement budget)")
    parser.add_argument("--tiny", action="store_true",
                        help="a seconds-long smoke run (sizes 1,100,1000, 2 repeats): proves the harness works")
    parser.add_argument("--gpu", action="store_true",
                        help="CUDA devices (warp:cuda, drjit:cuda, OpenCL on the NVIDIA platform); the roofline is "
                             "the device-to-device copy")
    parser.add_argument("--no-peers", action="store_true", help="skip SciPy, numpy-quaternion and the builtins")
    parser.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    parser.add_argument("--grid-m", type=int, default=None, metavar="M",
                        help=f"times per pair of the grid ops (default {GRID_M}): N = size / M pairs")
    parser.add_argument("--target-size", type=_size, default=None, metavar="N",
                        help=f"size of the target table (default {TARGET_SIZE:,}, else the largest run); the "
                             f"targets are defined at {TARGET_SIZE:,}, so only there do they get a verdict")
    parser.add_argument("--max-call-s", type=float, default=1.0, metavar="S",
                        help="skip a measurement whose single call is predicted (from the previous size) to take "
                             "longer than S seconds (default 1.0; the NumPy reference and SciPy at large sizes)")
    parser.add_argument("--out", default=default_out, metavar="DIR",
                        help=f"results folder, created if missing (default {default_out or 'the current folder'})")
    parser.add_argument("--name", default=None, metavar="NAME",
                        help="file name stem (default: cpu-<CPU>-<cores>c, or gpu-<GPU>)")
    parser.add_argument("--force", action="store_true", help="overwrite result files that exist")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def build_parser(default_out: Path | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="run_bench.py", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="Method and how to read the results: bench/README.md")
    return add_arguments(parser, default_out)


def main(argv: Sequence[str] | None = None, default_out: Path | None = None) -> int:
    """The harness as a script: exit status 0, or 2 with one line on stderr for bad options or outputs."""
    parser = build_parser(default_out)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ValueError as exc:  # InputError (an output that exists, ...) or a bad option value
        sys.stderr.write(f"{parser.prog}: error: {exc}\n")
        return 2


# ------------------------------------------------------------------------------------ config


@dataclass
class Config:
    sizes: list[int]
    ops: list[str]
    backends: list[str]
    dtypes: list[str]
    repeats: int
    gpu: bool
    peers: bool
    plot: bool
    grid_m: int
    target_size: int
    max_call_s: float
    out: Path
    name: str | None
    force: bool
    quiet: bool
    tiny: bool
    sample_s: float = 0.005  # a timed sample lasts at least this long (many calls when they are short)
    case_budget_s: float = 2.5  # per measurement: fewer repeats (at least 3) when calls are slow
    min_repeats: int = 3


def make_config(args: argparse.Namespace) -> Config:
    gpu = bool(args.gpu)
    tiny = bool(args.tiny)
    sizes = args.sizes or ([1_000] if tiny else list(DEFAULT_GPU_SIZES if gpu else DEFAULT_SIZES))
    cfg = Config(
        sizes=sorted(set(sizes)),
        ops=args.ops or list(OPS),
        backends=args.backends or (list(GPU_SPECS) if gpu else list(BACKENDS)),
        dtypes=args.dtypes or ["float32", "float64"],
        repeats=args.repeats or (2 if tiny else 5),
        gpu=gpu,
        peers=not args.no_peers,
        plot=not args.no_plot,
        grid_m=args.grid_m or (8 if tiny else GRID_M),
        target_size=args.target_size or TARGET_SIZE,
        max_call_s=args.max_call_s,
        out=Path(args.out) if args.out else Path.cwd(),
        name=args.name,
        force=bool(args.force),
        quiet=bool(args.quiet),
        tiny=tiny,
    )
    if tiny:
        cfg.sample_s, cfg.case_budget_s, cfg.min_repeats = 0.0005, 0.2, 1
    cfg.min_repeats = min(cfg.min_repeats, cfg.repeats)
    if cfg.repeats < 1:
        raise ValueError("--repeats must be at least 1")
    if cfg.grid_m < 2:
        raise ValueError("--grid-m must be at least 2")
    return cfg


# ------------------------------------------------------------------------------------ machine


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _available_memory() -> int:
    avail = _meminfo("MemAvailable")
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = 1 << 40
    return avail


def _cache_sizes() -> dict[str, str]:
    out = {}
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in text.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("L1d cache", "L2 cache", "L3 cache", "Hypervisor vendor", "Flags"):
                if key.strip() == "Flags":
                    flags = value.split()
                    value = " ".join(f for f in flags if f in ("avx2", "avx512f", "fma", "amx_tile"))
                out[key.strip()] = value.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _gpu_free() -> int | None:
    """Free memory of the first CUDA device (Warp's view of cudaMemGetInfo), or None when unknown."""
    try:
        import warp as wp

        return int(wp.get_device("cuda:0").free_memory)
    except Exception:  # noqa: BLE001 - no Warp, no CUDA: no check
        return None


def c_bytes_guess(role: str, nbytes: int, written: int) -> int:
    """Device memory a roofline case allocates (copy: source and destination; write: destination)."""
    return written if role == "write" else nbytes


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(root: Path | None) -> dict:
    if root is None:
        return {}
    def git(*a):
        return subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True, timeout=10).stdout.strip()
    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
        untracked = [p[3:] for p in git("status", "--porcelain").splitlines() if p.startswith("??")]
        return {"commit": commit, "dirty": dirty, "untracked": untracked, "describe": git("log", "-1", "--format=%h %s")}
    except (OSError, subprocess.SubprocessError):
        return {}


def _gpus() -> list[str]:
    """The NVIDIA GPUs as ``nvidia-smi`` lists them (name, memory, driver, max memory clock, PCIe link), or []."""
    fields = "name,memory.total,driver_version,clocks.max.memory,pcie.link.gen.max,pcie.link.width.max"
    try:
        out = subprocess.run(["nvidia-smi", f"--query-gpu={fields}", "--format=csv,noheader"], capture_output=True,
                             text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.strip() for line in out.splitlines() if line.strip()]


def machine_info(gpu: bool = False) -> dict:
    info = {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "memory_gib": round((_meminfo("MemTotal") or 0) / 2**30, 1),
        "memory_available_gib": round(_available_memory() / 2**30, 1),
    }
    info.update(_cache_sizes())
    if gpu:
        info["gpus"] = _gpus()
    return info


def versions() -> dict:
    v = {d: _version(d) for d in ("numpy", "warp-lang", "drjit", "pyopencl", "scipy", "numpy-quaternion", "matplotlib")}
    v["quatpose"] = _version("quatpose")
    try:
        import pyopencl as cl

        v["opencl_platforms"] = [f"{p.name.strip()}: {p.version.strip()}" for p in cl.get_platforms()]
        pocl = [re.search(r"PoCL\s+(\S+)", p.version) for p in cl.get_platforms()]
        v["pocl"] = next((m.group(1) for m in pocl if m), None)
    except Exception:  # noqa: BLE001 - informational
        pass
    return v


def _slug(text: str) -> str:
    text = re.sub(r"\((r|tm)\)", "", text.lower())
    return re.sub(r"[^a-z0-9]+", "-", text).strip("-")[:48]


# ------------------------------------------------------------------------------------ inputs


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def _matrices(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def geometry(op: str, size: int, grid_m: int) -> tuple[int, int]:
    """(pairs n, times m) of a measurement of ``size`` elements (m = 1 for pairwise ops)."""
    if op not in GRID_OPS:
        return size, 1
    m = min(grid_m, max(2, size))
    return max(1, size // m), m


def make_inputs(op: str, dtype: np.dtype, n: int, m: int) -> dict[str, np.ndarray]:
    """Fixed-seed inputs (unit quaternions, rotation matrices, times in [0, 1])."""
    rng = np.random.default_rng([SEED, OPS.index(op), n, m])
    dt = np.dtype(dtype)
    if op == "multiply":
        return {"a": _unit_quats(rng, n).astype(dt), "b": _unit_quats(rng, n).astype(dt)}
    if op == "rotate":
        return {"q": _unit_quats(rng, n).astype(dt), "v": rng.standard_normal((n, 3)).astype(dt)}
    if op == "to_matrix":
        return {"q": _unit_quats(rng, n).astype(dt)}
    if op == "from_matrix":
        return {"m": _matrices(_unit_quats(rng, n)).astype(dt)}
    if op == "slerp":
        return {"q0": _unit_quats(rng, n).astype(dt), "q1": _unit_quats(rng, n).astype(dt),
                "t": rng.random(n).astype(dt)}
    inputs = {"q0": _unit_quats(rng, n).astype(dt), "q1": _unit_quats(rng, n).astype(dt),
              "t": np.linspace(0.0, 1.0, m).astype(dt)}
    if op == "interpolate":
        inputs["p0"] = rng.standard_normal((n, 3)).astype(dt)
        inputs["p1"] = rng.standard_normal((n, 3)).astype(dt)
    return inputs


def byte_counts(op: str, n: int, m: int, itemsize: int) -> tuple[int, int, int]:
    """(elements, bytes read + written, bytes written), STREAM's convention (each byte once)."""
    if op in GRID_WORDS:
        per_pair, per_out = GRID_WORDS[op]
        elements = n * m
        written = elements * per_out * itemsize
        return elements, written + (n * per_pair + m) * itemsize, written
    r, w = PAIRWISE_WORDS[op]
    return n, n * (r + w) * itemsize, n * w * itemsize


def e2e_call(op: str, inputs: dict, backend: str) -> Callable[[], Any]:
    import quatpose as qp

    I = inputs
    if op == "multiply":
        return lambda: qp.multiply(I["a"], I["b"], backend=backend)
    if op == "rotate":
        return lambda: qp.rotate(I["q"], I["v"], backend=backend)
    if op == "to_matrix":
        return lambda: qp.to_matrix(I["q"], backend=backend)
    if op == "from_matrix":
        return lambda: qp.from_matrix(I["m"], backend=backend)
    if op == "slerp":
        return lambda: qp.slerp(I["q0"], I["q1"], I["t"], backend=backend)
    if op == "slerp_grid":
        a, b = I["q0"][:, None, :], I["q1"][:, None, :]
        return lambda: qp.slerp(a, b, I["t"], backend=backend)
    return lambda: qp.interpolate(I["q0"], I["q1"], t=I["t"], p0=I["p0"], p1=I["p1"], backend=backend)


WARP_ONE_THREAD = "warp (1 thread)"


def _one_warp_thread(fn: Callable[[], Any]) -> Callable[[], Any]:
    """``fn`` run with the Warp backend's CPU launches on one thread (``QUATPOSE_WARP_THREADS=1``)."""
    from quatpose._backends import warp as warp_backend

    def run():
        saved = os.environ.get(warp_backend.ENV_THREADS)
        os.environ[warp_backend.ENV_THREADS] = "1"
        try:
            return fn()
        finally:
            if saved is None:
                del os.environ[warp_backend.ENV_THREADS]
            else:
                os.environ[warp_backend.ENV_THREADS] = saved
    return run


def table_call(op: str, inputs: dict, dtype) -> tuple[str, tuple, dict] | None:
    """(function-table op, args, kwargs) of the kernel the public op runs; None for host compositions."""
    import quatpose as qp

    I = inputs
    check = {"check": True}
    if op == "multiply":
        return "multiply", (I["a"], I["b"]), {}
    if op == "rotate":
        return "rotate", (I["q"], I["v"]), check
    if op == "to_matrix":
        return "to_matrix", (I["q"],), check
    if op == "from_matrix":
        return "from_matrix", (I["m"], float(qp.ORTHONORMAL_TOL[np.dtype(dtype)])), check
    if op == "slerp":
        return "slerp", (I["q0"], I["q1"], I["t"]), check
    if op == "slerp_grid":
        return "slerp_grid", (I["q0"], I["q1"], I["t"]), check
    return None


# ------------------------------------------------------------------------------------ peers (NumPy level)


def scipy_call(op: str, inputs: dict) -> Callable[[], Any] | None:
    from scipy.spatial.transform import Rotation as R

    I = inputs
    if op == "multiply":
        return lambda: (R.from_quat(I["a"]) * R.from_quat(I["b"])).as_quat()
    if op == "rotate":
        return lambda: R.from_quat(I["q"]).apply(I["v"])
    if op == "to_matrix":
        return lambda: R.from_quat(I["q"]).as_matrix()
    if op == "from_matrix":
        return lambda: R.from_matrix(I["m"]).as_quat()
    if op == "slerp":
        def slerp():  # what scipy's Slerp does, vectorized over independent pairs
            r0 = R.from_quat(I["q0"])
            delta = (r0.inv() * R.from_quat(I["q1"])).as_rotvec()
            return (r0 * R.from_rotvec(delta * I["t"][:, None])).as_quat()
        return slerp
    if op == "slerp_grid":
        def grid():
            r0 = R.from_quat(I["q0"])
            delta = (r0.inv() * R.from_quat(I["q1"])).as_rotvec()
            steps = (delta[:, None, :] * I["t"][None, :, None]).reshape(-1, 3)
            r0m = R.from_quat(np.repeat(I["q0"], len(I["t"]), axis=0))
            return (r0m * R.from_rotvec(steps)).as_quat().reshape(len(I["q0"]), len(I["t"]), 4)
        return grid
    return None


def quaternion_call(op: str, inputs: dict, native: bool) -> Callable[[], Any] | None:
    """numpy-quaternion (float64 only): end-to-end from/to (x, y, z, w) float arrays, or (``native``) on its own
    quaternion arrays, converted once here."""
    import quaternion as Q

    I = inputs
    perm_in, perm_out = [3, 0, 1, 2], [1, 2, 3, 0]

    def qa(a):
        return Q.from_float_array(np.asarray(a, np.float64)[..., perm_in])

    def back(q):
        return Q.as_float_array(q)[..., perm_out]

    def rot(q, v):
        return Q.as_vector_part(q * v * np.conjugate(q))

    def f64(a):
        return np.asarray(a, np.float64)

    slerp = np.slerp_vectorized  # the ufunc numpy-quaternion registers (quaternion.slerp_evaluate is scalar)
    # op -> (its arguments as numpy-quaternion takes them, the call, the conversion back to (x, y, z, w) or None)
    table = {
        "multiply": (lambda: (qa(I["a"]), qa(I["b"])), lambda a, b: a * b, back),
        "rotate": (lambda: (qa(I["q"]), Q.from_vector_part(f64(I["v"]))), rot, None),
        "to_matrix": (lambda: (qa(I["q"]),), Q.as_rotation_matrix, None),
        "from_matrix": (lambda: (f64(I["m"]),), lambda m: Q.from_rotation_matrix(m, nonorthogonal=False), back),
        "slerp": (lambda: (qa(I["q0"]), qa(I["q1"]), f64(I["t"])), slerp, back),
        "slerp_grid": (lambda: (qa(I["q0"])[:, None], qa(I["q1"])[:, None], f64(I["t"])[None, :]), slerp, back),
    }
    if op not in table:
        return None
    arguments, call, convert = table[op]
    if native:  # converted once, here
        args = arguments()
        return lambda: call(*args)
    if convert is None:
        return lambda: call(*arguments())
    return lambda: convert(call(*arguments()))


# ------------------------------------------------------------------------------------ cases


class Skipped(Exception):
    """A measurement that does not run here; the message says why."""


@dataclass
class Case:
    op: str
    dtype: str
    size: int
    n: int
    m: int
    runner: str  # "warp", "scipy", "wp.quat_slerp", "np.copyto", ...
    role: str  # "backend" | "peer" | "copy" | "write"
    kind: str  # "e2e" | "kernel"
    framework: str
    elements: int
    bytes: int
    written: int
    fn: Callable[[], Any] | None = None
    status: str = "pending"  # ok | skipped | failed
    reason: str = ""
    device: str = ""
    calls: int = 1
    per_call: float = 0.0
    setup_s: float = 0.0
    repeats: int = 0
    samples: list = field(default_factory=list)

    @property
    def key(self) -> tuple:
        return (self.runner, self.role, self.kind)

    def record(self) -> dict:
        rec = {k: getattr(self, k) for k in ("op", "dtype", "size", "n", "m", "runner", "role", "kind", "framework",
                                             "elements", "bytes", "written", "status", "reason", "device", "calls",
                                             "repeats", "setup_s")}
        rec["title"] = TITLES[self.op]
        if self.samples:
            s = np.array(self.samples)
            med = float(np.median(s))
            rec.update(samples_s=[float(x) for x in s], median_s=med, min_s=float(s.min()), max_s=float(s.max()),
                       us_per_call=med * 1e6, rate=self.elements / med, rate_min=self.elements / float(s.max()),
                       rate_max=self.elements / float(s.min()), gbps=self.bytes / med / 1e9,
                       write_gbps=self.written / med / 1e9)
        return rec


def _time(fn: Callable[[], Any], calls: int) -> float:
    gc_was = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        return time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if not isinstance(exc, (Skipped, ValueError)) and type(exc).__name__ != "Skip":
        text = f"{type(exc).__name__}: {text}"
    return text[:400]


PRIME_BELOW_S = 0.05
"""Samples of calls shorter than this start with one untimed call of the same case (see bench/README.md)."""


def measure(cases: list[Case], cfg: Config, interleave: bool = True) -> None:
    """Warm up (compile), calibrate, then ``repeats`` samples per case.

    ``interleave``: the samples are taken in rounds over every case, the order
    rotated each round, so that slow drifts of a noisy machine spread over all
    of them; a sample of short calls is preceded by one untimed call (the
    framework's thread pool is awake, the previous framework's has gone quiet).
    Without it (per-call overhead at N = 1 and 100) each case runs its samples
    back to back: the steady-state cost of one call.
    """
    live = []
    for c in cases:
        if c.status != "pending":
            continue
        try:
            c.fn()  # warm-up: compiles / caches outside the timed region
            t = _time(c.fn, 1)
            if t < cfg.sample_s:  # short calls: time a loop of them per sample
                t = max(_time(c.fn, 3) / 3, 1e-8)
            c.calls = max(1, min(100_000, int(math.ceil(cfg.sample_s / t))))
            c.per_call = t
            if c.calls == 1 and t >= 0.1:  # a slow call after the warm-up: it is a sample already
                c.samples.append(t)
            per_sample = t * c.calls
            c.repeats = cfg.repeats if per_sample * cfg.repeats <= cfg.case_budget_s else \
                max(cfg.min_repeats, min(cfg.repeats, int(cfg.case_budget_s / per_sample)))
            live.append(c)
        except Exception as exc:  # noqa: BLE001 - a failing measurement is a result, not a crash
            c.status, c.reason, c.fn = "failed", _reason(exc), None

    def sample(c: Case) -> None:
        try:
            if interleave and c.per_call < PRIME_BELOW_S:
                c.fn()
            c.samples.append(_time(c.fn, c.calls) / c.calls)
        except Exception as exc:  # noqa: BLE001
            c.status, c.reason = "failed", _reason(exc)
            c.repeats = len(c.samples)

    if interleave:
        rounds = max((c.repeats for c in live), default=0)
        for r in range(rounds):
            k = r % max(1, len(live))
            for c in live[k:] + live[:k]:  # rotate the order every round
                if len(c.samples) < c.repeats:
                    sample(c)
    else:
        for c in live:
            while len(c.samples) < c.repeats:
                sample(c)
    for c in live:
        if c.status == "pending":
            c.status = "ok" if c.samples else "failed"
        c.fn = None


# ------------------------------------------------------------------------------------ the run


class Harness:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.log_start = time.perf_counter()
        self.backends: dict[str, dict] = {}  # name -> {"spec", "status", "reason", "device", per dtype}
        self.opened: dict[tuple[str, str], tuple[Any, Any]] = {}  # (name, dtype) -> (module, device)
        self.adapters: dict[str, Any] = {}
        self.native = None
        self.native_error = ""
        self.records: list[dict] = []
        self.last_call: dict[tuple, tuple[int, float]] = {}  # measurement -> (elements, s per call) at the last size
        self.drjit_peer_status: dict[str, str] = {}  # "float32:slerp" -> "ok" | reason
        self.peer_libs: dict[str, str] = {}

    # ---- logging
    def log(self, msg: str) -> None:
        if not self.cfg.quiet:
            sys.stderr.write(f"[{time.perf_counter() - self.log_start:6.1f}s] {msg}\n")
            sys.stderr.flush()

    # ---- set-up
    def spec_of(self, name: str) -> str:
        base = name.split(":", 1)[0]
        if ":" in name:
            return name
        return (GPU_SPECS if self.cfg.gpu else CPU_SPECS).get(base, base)

    def open_backends(self) -> None:
        try:
            self.native = load_native()
        except Exception as exc:  # noqa: BLE001
            self.native, self.native_error = None, _reason(exc)
            self.log(f"kernel-only adapters unavailable: {self.native_error}")
        for name in self.cfg.backends:
            base = name.split(":", 1)[0]
            spec = self.spec_of(name)
            info = {"spec": spec, "dtypes": {}}
            for dtype in self.cfg.dtypes:
                try:
                    module, device = registry.resolve(spec, np.dtype(dtype), 1)
                except (ValueError, TypeError) as exc:
                    info["dtypes"][dtype] = f"skipped: {_reason(exc)}"
                    continue
                self.opened[(base, dtype)] = (module, device)
                info["dtypes"][dtype] = "ok"
                try:
                    info["device"] = module.describe(device)
                except Exception:  # noqa: BLE001
                    info["device"] = str(device)
                if base not in self.adapters and self.native is not None:
                    try:
                        self.adapters[base] = self.native.ADAPTERS[base](module, device, self.cfg.gpu)
                    except Exception as exc:  # noqa: BLE001
                        info["adapter"] = f"unavailable: {_reason(exc)}"
            ok = [d for d, s in info["dtypes"].items() if s == "ok"]
            info["status"] = "ok" if ok else "skipped"
            if not ok:
                info["reason"] = "; ".join(f"{d}: {s}" for d, s in info["dtypes"].items())
            self.backends[base] = info
            self.log(f"backend {base} ({spec}): " + (info.get("device", "") if ok else info["reason"]))

    def open_peers(self) -> None:
        for lib, mod in (("scipy", "scipy.spatial.transform"), ("numpy-quaternion", "quaternion")):
            try:
                importlib.import_module(mod)
                self.peer_libs[lib] = "ok"
            except Exception as exc:  # noqa: BLE001
                self.peer_libs[lib] = f"skipped: {_reason(exc)} (pip install 'quatpose[bench]')"
                self.log(f"peer {lib}: {self.peer_libs[lib]}")
        if "drjit" in self.adapters:
            self.probe_drjit_peers()

    def probe_drjit_peers(self) -> None:
        """Run each Dr.Jit builtin peer on a few elements in a subprocess first: some abort the process."""
        native = self.native
        pending = [f"{d}:{op}" for d in self.cfg.dtypes for op in self.cfg.ops if op in native.DRJIT_PEERS
                   and ("drjit", d) in self.opened]
        kind = "cuda" if self.cfg.gpu else "llvm"
        script = str(Path(native.__file__))
        while pending:
            try:
                proc = subprocess.run([sys.executable, script, "--probe-drjit", kind, ",".join(pending)],
                                      capture_output=True, text=True, timeout=300)
                out, err, rc = proc.stdout, proc.stderr, proc.returncode
            except subprocess.TimeoutExpired as exc:
                out, err, rc = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or ""), \
                    "timed out after 300 s", -1
            done = [line[3:].strip() for line in out.splitlines() if line.startswith("ok ")]
            for item in done:
                self.drjit_peer_status[item] = "ok"
            pending = [p for p in pending if p not in done]
            if rc == 0 or not pending:
                break
            lines = [ln.strip() for ln in err.splitlines() if ln.strip()]
            why = next((ln for ln in lines if "LLVM ERROR" in ln), lines[-1] if lines else f"exit status {rc}")
            failed = pending.pop(0)
            self.drjit_peer_status[failed] = f"aborts the process (exit status {rc}): {why[:300]}"
            self.log(f"Dr.Jit peer {failed}: {self.drjit_peer_status[failed]}")

    # ---- cases of one (op, dtype, size)
    def build_cases(self, op: str, dtype: str, size: int, inputs: dict, n: int, m: int, overhead: bool) -> list[Case]:
        cfg = self.cfg
        dt = np.dtype(dtype)
        elements, nbytes, written = byte_counts(op, n, m, dt.itemsize)
        cases: list[Case] = []

        def add(runner, role, kind, framework, maker, device="", need=nbytes, cap=None):
            c = Case(op, dtype, size, n, m, runner, role, kind, framework, elements, nbytes, written, device=device)
            if role in ("copy", "write", "alloc"):
                c.bytes = c.written = 0  # set from what the roofline actually moved
            cases.append(c)
            try:
                if cap is not None and elements > cap:
                    raise Skipped(f"capped at {cap:,} elements (slow peer)")
                prev = self.last_call.get((op, dtype) + c.key)
                if prev and role not in ("copy", "write", "alloc"):
                    prev_elements, prev_s = prev
                    predicted = prev_s * elements / prev_elements
                    # only from a call long enough to be throughput-bound, not per-call overhead
                    if prev_s >= 0.05 and predicted > cfg.max_call_s:
                        raise Skipped(f"predicted {predicted:.1f} s per call > --max-call-s {cfg.max_call_s:g} "
                                      f"(from {prev_s:.2f} s at {prev_elements:,} elements)")
                avail = _available_memory()
                if need + RESERVE_BYTES > avail:
                    raise Skipped(f"needs ~{need / 2**30:.1f} GiB, {avail / 2**30:.1f} GiB available")
                if cfg.gpu and framework in KERNEL_BACKENDS:
                    free = _gpu_free()
                    device_need = (need if role in ("backend", "peer") else c_bytes_guess(role, nbytes, written))
                    if free is not None and device_need + RESERVE_BYTES > free:
                        raise Skipped(f"needs ~{device_need / 2**30:.1f} GiB of GPU memory, "
                                      f"{free / 2**30:.1f} GiB free")
                t_setup = time.perf_counter()
                made = maker()
                c.setup_s = time.perf_counter() - t_setup
                if isinstance(made, tuple):  # (fn, bytes moved) from a roofline
                    c.fn, moved = made
                    c.bytes = moved
                    c.written = moved if role in ("write", "alloc") else moved // 2
                else:
                    c.fn = made
            except Exception as exc:  # noqa: BLE001
                c.status = "skipped" if isinstance(exc, Skipped) or type(exc).__name__ == "Skip" else "failed"
                c.reason = _reason(exc)
            return c

        call = table_call(op, inputs, dt)
        for name in cfg.backends:
            base = name.split(":", 1)[0]
            if (base, dtype) not in self.opened:
                why = self.backends.get(base, {}).get("dtypes", {}).get(dtype, "not opened")
                for kind in ("e2e", "kernel"):
                    c = add(base, "backend", kind, base, lambda: None)
                    c.status, c.reason, c.fn = "skipped", why.replace("skipped: ", ""), None
                continue
            module, device = self.opened[(base, dtype)]
            desc = self.backends[base].get("device", "")
            spec = self.spec_of(name)
            add(base, "backend", "e2e", base, lambda: e2e_call(op, inputs, spec), desc, need=2 * nbytes)
            if base == "warp" and op == "slerp" and not cfg.gpu and not overhead:
                # the Warp target is for one CPU thread, like the wp.quat_slerp it is compared with
                add(WARP_ONE_THREAD, "backend", "e2e", base, lambda: _one_warp_thread(e2e_call(op, inputs, spec)),
                    desc.replace(f"{module.cpu_threads()} threads", "1 thread"), need=2 * nbytes)
            if call is None:
                c = add(base, "backend", "kernel", base, lambda: None)
                c.status, c.reason, c.fn = "skipped", "host composition (slerp grid + NumPy positions): end-to-end only", None
            elif base not in self.adapters:
                c = add(base, "backend", "kernel", base, lambda: None)
                c.status, c.reason, c.fn = "skipped", self.backends[base].get("adapter", self.native_error or "no adapter"), None
            else:
                adapter = self.adapters[base]
                add(base, "backend", "kernel", base, lambda: adapter.kernel(*call), desc, need=2 * nbytes)

        if cfg.peers and not overhead:
            self.add_peers(add, op, dtype, inputs, n, m, nbytes)

        if not overhead and size >= ROOFLINE_MIN and not cfg.gpu:
            # what a fresh NumPy result costs before any math: np.empty of the output bytes, first-touched
            def fresh(words=max(1, written // 4)):
                def run():
                    np.empty(words, np.float32).fill(0.0)
                return run, words * 4
            add("np.empty + first touch", "alloc", "e2e", "numpy", fresh, need=written)

        if not overhead and size >= ROOFLINE_MIN:
            role = "write" if op in GRID_OPS else "copy"
            count = written if role == "write" else nbytes
            for base, adapter in self.adapters.items():
                maker = adapter.write if role == "write" else adapter.copy
                try:
                    entries = maker(count)
                except Exception as exc:  # noqa: BLE001
                    c = add(f"{base} {role}", role, "kernel", base, lambda: None)
                    c.status, c.reason, c.fn = "failed", _reason(exc), None
                    continue
                for label, fn, moved in entries:
                    add(label, role, "kernel", base, lambda fn=fn, moved=moved: (fn, moved), need=0)
        return cases

    def add_peers(self, add, op, dtype, inputs, n, m, nbytes) -> None:
        dt = np.dtype(dtype)
        if op == "interpolate":
            return
        if self.peer_libs.get("scipy") == "ok":
            add("scipy", "peer", "e2e", "scipy", lambda: scipy_call(op, inputs), need=6 * nbytes, cap=SCIPY_MAX)
        if self.peer_libs.get("numpy-quaternion") == "ok":
            for kind in ("e2e", "kernel"):
                add("numpy-quaternion", "peer", kind, "numpy-quaternion",
                    lambda kind=kind: quaternion_call(op, inputs, native=kind == "kernel"), need=4 * nbytes,
                    cap=QUATERNION_MAX)
        warp = self.adapters.get("warp")
        if warp is not None and ("warp", dtype) in self.opened:
            try:
                entries = warp.peers(op, inputs, dt, n, m)
            except Exception as exc:  # noqa: BLE001
                c = add("wp.quat_*", "peer", "kernel", "warp", lambda: None)
                c.status, c.reason, c.fn = "failed", _reason(exc), None
                entries = []
            for label, fn in entries:
                add(label, "peer", "kernel", "warp", lambda fn=fn: fn, need=2 * nbytes)
        dr_ad = self.adapters.get("drjit")
        if dr_ad is not None and op in self.native.DRJIT_PEERS and ("drjit", dtype) in self.opened:
            label = self.native.DRJIT_PEERS[op]
            status = self.drjit_peer_status.get(f"{dtype}:{op}", "not probed")
            if status == "ok":
                add(label, "peer", "kernel", "drjit", lambda: dr_ad.peer_fn(op, inputs, dt, n, m), need=2 * nbytes)
            else:
                c = add(label, "peer", "kernel", "drjit", lambda: None)
                c.status, c.reason, c.fn = "failed", status, None

    def run_group(self, op: str, dtype: str, size: int, overhead: bool) -> None:
        t0 = time.perf_counter()
        n, m = geometry(op, size, self.cfg.grid_m)
        inputs = make_inputs(op, np.dtype(dtype), n, m)
        t1 = time.perf_counter()
        cases = self.build_cases(op, dtype, size, inputs, n, m, overhead)
        t2 = time.perf_counter()
        measure(cases, self.cfg, interleave=not overhead)
        t3 = time.perf_counter()
        recs = [c.record() for c in cases]
        for c in cases:
            if c.samples and not overhead:
                self.last_call[(op, dtype) + c.key] = (c.elements, float(np.median(c.samples)))
        annotate_rooflines(recs)
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        for r in recs:
            r["overhead"] = overhead
            r["load_1min"] = load
        self.records.extend(recs)
        del cases, inputs
        gc.collect()
        self.log(summary_line(op, dtype, size, recs)
                 + f" [inputs {t1 - t0:.1f} s, set-up {t2 - t1:.1f} s, timing {t3 - t2:.1f} s]")

    def run(self) -> dict:
        cfg = self.cfg
        started = _dt.datetime.now(_dt.timezone.utc)
        load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
        self.open_backends()
        machine = machine_info(cfg.gpu)
        mode = "gpu" if cfg.gpu else "cpu"
        # the GPU's default name needs the opened devices; checked before anything is measured
        name = cfg.name or default_name({"mode": mode, "machine": machine, "backends": self.backends})
        output_paths(cfg, name)
        if cfg.peers:
            self.open_peers()
        interrupted = False
        plan = [(s, True) for s in OVERHEAD_SIZES] + [(s, False) for s in cfg.sizes]
        try:
            for size, overhead in plan:
                for adapter in self.adapters.values():
                    adapter.release()
                for op in cfg.ops:
                    for dtype in cfg.dtypes:
                        self.run_group(op, dtype, size, overhead)
        except KeyboardInterrupt:
            interrupted = True
            self.log("interrupted: writing what was measured")
        for adapter in self.adapters.values():
            try:
                adapter.close()
            except Exception:  # noqa: BLE001
                pass
        elapsed = time.perf_counter() - self.log_start
        root = repo_root()
        result = {
            "schema": SCHEMA,
            "name": name,
            "date": started.isoformat(timespec="seconds"),
            "elapsed_s": round(elapsed, 1),
            "interrupted": interrupted,
            "mode": mode,
            "machine": machine,
            "load_avg_before": load_before,
            "load_avg_after": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "versions": versions(),
            "git": _git(root),
            "config": {"sizes": cfg.sizes, "overhead_sizes": list(OVERHEAD_SIZES), "ops": cfg.ops,
                       "backends": cfg.backends, "dtypes": cfg.dtypes, "repeats": cfg.repeats,
                       "min_repeats": cfg.min_repeats, "sample_s": cfg.sample_s, "case_budget_s": cfg.case_budget_s,
                       "grid_m": cfg.grid_m, "target_size": cfg.target_size, "max_call_s": cfg.max_call_s,
                       "peers": cfg.peers, "tiny": cfg.tiny, "seed": SEED, "scipy_max": SCIPY_MAX,
                       "quaternion_max": QUATERNION_MAX},
            "convention": "bytes: STREAM's convention, each byte the op reads or writes counted once; rate: elements "
                          "(output poses) per second; fraction: of the best copy of the same byte count (pairwise "
                          "ops) or of the best pure write of the same output bytes (grid ops), same size, same run",
            "backends": self.backends,
            "peer_libraries": self.peer_libs,
            "drjit_peers": self.drjit_peer_status,
            "native_adapters": "ok" if self.native is not None else self.native_error,
            "records": self.records,
        }
        result["targets"] = targets(result)
        return result


# ------------------------------------------------------------------------------------ analysis


def annotate_rooflines(recs: list[dict]) -> None:
    """Best copy / write of the group -> ``roofline_*`` fields and a fraction on every record."""
    best = {}
    for role in ("copy", "write"):
        ok = [r for r in recs if r["role"] == role and r.get("median_s")]
        if ok:
            top = max(ok, key=lambda r: r["gbps"])
            best[role] = (top["gbps"], f"{top['runner']}")
    fresh = next((r for r in recs if r["role"] == "alloc" and r.get("median_s")), None)
    for r in recs:
        if r["role"] in ("copy", "write", "alloc"):
            continue
        if fresh is not None and r["role"] == "backend":
            # elements per second at which np.empty + first touch alone delivers this op's output bytes
            r["fresh_output_rate"] = fresh["write_gbps"] * 1e9 / (r["written"] / r["elements"])
        role = "write" if r["op"] in GRID_OPS else "copy"
        if role not in best:
            continue
        gbps, who = best[role]
        r["roofline_kind"] = role
        r["roofline_gbps"] = gbps
        r["roofline_by"] = who
        per = r["written"] if role == "write" else r["bytes"]
        r["roofline_rate"] = gbps * 1e9 / (per / r["elements"]) if per else None
        if r.get("median_s"):
            r["fraction"] = (r["write_gbps"] if role == "write" else r["gbps"]) / gbps


def summary_line(op: str, dtype: str, size: int, recs: list[dict]) -> str:
    parts = []
    for r in recs:
        if r["role"] == "backend" and r.get("rate"):
            frac = f" {r['fraction']:.2f}" if r.get("fraction") is not None else ""
            parts.append(f"{r['runner']}/{r['kind'][0]} {r['rate'] / 1e6:.3g}{frac}")
    roof = next((r for r in recs if r.get("roofline_rate")), None)
    rl = f" | roofline {roof['roofline_rate'] / 1e6:.3g} M/s ({roof['roofline_gbps']:.3g} GB/s {roof['roofline_by']})" \
        if roof else ""
    return f"{op:<11} {dtype} N={size:>11,}: " + ", ".join(parts) + " M/s" + rl


def _find(records: list[dict], **want) -> list[dict]:
    return [r for r in records if all(r.get(k) == v for k, v in want.items())]


def _target_size(result: dict) -> int | None:
    sizes = sorted({r["size"] for r in result["records"] if not r.get("overhead")})
    want = result["config"]["target_size"]
    if want in sizes:
        return want
    return sizes[-1] if sizes else None


def _rate(rec: dict | None) -> float | None:
    return rec.get("rate") if rec else None


def targets(result: dict) -> list[dict]:
    """The issue's target table, filled in from this run (float32, target size).

    Each row's ``verdict`` is "pass" or "fail" only at N = TARGET_SIZE, where the
    targets are defined; at another size the values are shown with the verdict
    "not evaluated at this size" (``pass`` None), and "not measured" without a value.
    """
    recs = result["records"]
    size = _target_size(result)
    gpu = result["mode"] == "gpu"
    rows: list[dict] = []
    if size is None:
        return rows
    dtype = "float32"
    evaluated = size == TARGET_SIZE

    def one(op, runner, role="backend", kind="e2e", sz=size):
        found = [r for r in _find(recs, op=op, runner=runner, role=role, kind=kind, size=sz, dtype=dtype)
                 if r.get("median_s")]
        return found[0] if found else None

    def row(what, target, measured, ok, detail, kernel=None):
        if measured is None:
            ok, verdict = None, "not measured"
        elif not evaluated:
            ok, verdict = None, "not evaluated at this size"
        else:
            verdict = "pass" if ok else "fail"
        rows.append({"what": what, "target": target, "measured": measured, "kernel_only": kernel,
                     "pass": ok, "verdict": verdict, "detail": detail})

    def frac_row(what, target, recs_e2e, recs_k, threshold):
        e = [r for r in recs_e2e if r and r.get("fraction") is not None]
        k = [r for r in recs_k if r and r.get("fraction") is not None]
        if not e and not k:
            row(what, target, None, None, "not measured")
            return
        be = max(e, key=lambda r: r["fraction"]) if e else None
        bk = max(k, key=lambda r: r["fraction"]) if k else None
        ref = be or bk
        detail = (f"{ref['runner']}: {ref['rate'] / 1e6:.1f} M/s of a {ref['roofline_rate'] / 1e6:.0f} M/s roofline "
                  f"({ref['roofline_gbps']:.1f} GB/s, {ref['roofline_by']})")
        row(what, target, be["fraction"] if be else None,
            (be["fraction"] >= threshold) if be else None, detail,
            bk["fraction"] if bk else None)

    present = [b for b in KERNEL_BACKENDS + ("numpy",) if b in result["backends"]
               and result["backends"][b]["status"] == "ok"]
    note = f"N = {size:,}, float32, end-to-end (kernel-only alongside)"
    if gpu:
        for b in KERNEL_BACKENDS:
            if b in present:
                frac_row(f"slerp pairwise, {b} (GPU, kernel-only)", f"≥ {T_GPU} of the device-to-device copy",
                         [one("slerp", b, kind="kernel")], [one("slerp", b, kind="kernel")], T_GPU)
    else:
        frac_row("slerp pairwise, best backend", f"≥ {T_BEST} of roofline",
                 [one("slerp", b) for b in present], [one("slerp", b, kind="kernel") for b in present], T_BEST)
        frac_row("slerp pairwise, Dr.Jit", f"≥ {T_DRJIT} of roofline", [one("slerp", "drjit")],
                 [one("slerp", "drjit", kind="kernel")], T_DRJIT)
        frac_row("slerp pairwise, OpenCL on PoCL", f"≥ {T_OPENCL} of roofline", [one("slerp", "opencl")],
                 [one("slerp", "opencl", kind="kernel")], T_OPENCL)
        w, b = one("slerp", WARP_ONE_THREAD), one("slerp", "wp.quat_slerp", "peer", "kernel")
        if w and b:
            threaded = one("slerp", "warp")
            row("slerp pairwise, Warp CPU (one thread)", f"≥ {T_WARP_VS_BUILTIN:g}× wp.quat_slerp",
                w["rate"] / b["rate"], w["rate"] / b["rate"] >= T_WARP_VS_BUILTIN,
                f"warp on 1 thread {w['rate'] / 1e6:.1f} M/s vs wp.quat_slerp kernel {b['rate'] / 1e6:.1f} M/s"
                + (f" (warp on all CPUs: {threaded['rate'] / 1e6:.1f} M/s)" if threaded else ""))
        else:
            row("slerp pairwise, Warp CPU (one thread)", f"≥ {T_WARP_VS_BUILTIN:g}× wp.quat_slerp", None, None,
                "not measured")
    grid_kernel = [one("slerp_grid", b, kind="kernel") for b in present]
    frac_row("slerp grid N×M" + (f" (M = {result['config']['grid_m']})"), f"≥ {T_GRID} of the write roofline",
             grid_kernel if gpu else [one("slerp_grid", b) for b in present], grid_kernel, T_GRID)
    # against SciPy: its largest measured size (it is capped), each kernel backend at the target size
    sc = sorted([r for r in _find(recs, op="slerp", runner="scipy", role="peer", dtype=dtype)
                 if r.get("median_s") and not r.get("overhead")], key=lambda r: r["size"])
    kb = [b for b in KERNEL_BACKENDS if b in present]
    if sc and kb:
        s = sc[-1]
        ratios = {b: _rate(one("slerp", b)) / s["rate"] for b in kb if one("slerp", b)}
        kr = {b: _rate(one("slerp", b, kind="kernel")) / s["rate"] for b in kb if one("slerp", b, kind="kernel")}
        if ratios:
            worst = min(ratios.values())
            row("every backend against SciPy (slerp)", f"≥ {T_SCIPY:g}×", worst, worst >= T_SCIPY,
                f"SciPy {s['rate'] / 1e6:.2f} M/s at N = {s['size']:,}; "
                + ", ".join(f"{b} {v:.0f}×" for b, v in ratios.items()),
                min(kr.values()) if kr else None)
    else:
        row("every backend against SciPy (slerp)", f"≥ {T_SCIPY:g}×", None, None, "not measured")
    for r in rows:
        r["note"], r["size"] = note, size
    return rows


def _targets_heading(result: dict) -> str:
    """What the target table is of, and whether it has verdicts."""
    first = result["targets"][0]
    if first["size"] == TARGET_SIZE:
        return first["note"]
    return f"{first['note']}; the targets are defined at N = {TARGET_SIZE:,}, so no verdict at this size"


# ------------------------------------------------------------------------------------ output


def _fmt_rate(rate: float | None) -> str:
    if rate is None:
        return "–"
    m = rate / 1e6
    return f"{m:.3g}" if m < 1000 else f"{m:.0f}"


def _fmt_frac(f: float | None) -> str:
    return "–" if f is None else f"{f:.2f}"


def markdown(result: dict) -> str:
    recs = result["records"]
    mach = result["machine"]
    v = result["versions"]
    size = _target_size(result)
    lines = [f"# quatpose benchmark: {result['name']}", ""]
    git = result.get("git") or {}
    lines += [
        f"- date {result['date']}, {result['elapsed_s']:.0f} s, mode {result['mode']}"
        + (" (**interrupted**)" if result.get("interrupted") else ""),
        f"- machine: {mach.get('cpu')}, {mach.get('cores')} cores, {mach.get('memory_gib')} GiB"
        + (f", L2 {mach['L2 cache']}, L3 {mach['L3 cache']}" if "L3 cache" in mach else "")
        + (f", {mach['Hypervisor vendor']} VM" if "Hypervisor vendor" in mach else ""),
        *([f"- GPUs (nvidia-smi: name, memory, driver, max memory clock, PCIe gen, width): {'; '.join(mach['gpus'])}"]
          if mach.get("gpus") else []),
        f"- load average before / after: {_load(result.get('load_avg_before'))} / {_load(result.get('load_avg_after'))}",
        "- versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if isinstance(val, str) and val),
        f"- git: {git.get('describe', '?')}" + (" (uncommitted changes)" if git.get("dirty") or git.get("untracked") else ""),
        "- backends: " + "; ".join(f"{b}: {i.get('device') or i.get('reason')}" for b, i in result["backends"].items()),
        "",
        "Rates are millions of elements (output poses) per second, median of the repeats; bytes follow STREAM's "
        "convention (each byte read or written counted once); a fraction is of the roofline measured in the same run "
        "at the same size: the best copy of the same byte count (pairwise ops) or the best pure write of the output "
        "bytes (grid ops) in any framework.  e2e = NumPy in and out through `quatpose.<op>(..., backend=)`; "
        "kernel = inputs and output already in the framework's memory.  Method: bench/README.md.",
        "",
    ]
    if result["targets"]:
        lines += [f"## Targets ({_targets_heading(result)})", "",
                  "| what | target | measured (e2e) | kernel-only | verdict | detail |", "|---|---|---|---|---|---|"]
        for t in result["targets"]:
            unit = "×" if "×" in t["target"] else ""
            def f(x):
                return "–" if x is None else (f"{x:.0f}{unit}" if unit and x >= 10 else f"{x:.2f}{unit}")
            ok = f"**{t['verdict']}**" if t["pass"] is not None else t["verdict"]
            lines.append(f"| {t['what']} | {t['target']} | {f(t['measured'])} | {f(t['kernel_only'])} | {ok} | {t['detail']} |")
        lines.append("")
    backends = [b for b in result["backends"]]
    for dtype in result["config"]["dtypes"]:
        if size is None:
            break
        lines += [f"## All ops at N = {size:,}, {dtype}", "",
                  "Each backend cell: e2e M/s (fraction) / kernel M/s (fraction).  *fresh output*: the rate at "
                  "which `np.empty` + first touch alone (page faults) delivers the op's output bytes, a ceiling for "
                  "any e2e call that returns a new NumPy array.", "",
                  "| op | B/elem | roofline M/s (GB/s, by) | fresh output M/s | " + " | ".join(backends)
                  + " | best peer |",
                  "|---|---|---|---|" + "---|" * len(backends) + "---|"]
        for op in result["config"]["ops"]:
            g = _find(recs, op=op, dtype=dtype, size=size)
            if not g:
                continue
            any_rec = next((r for r in g if r.get("roofline_rate")), g[0])
            bpe = any_rec["bytes"] / max(1, any_rec["elements"]) if any_rec["role"] in ("backend", "peer") else None
            roof = (f"{_fmt_rate(any_rec.get('roofline_rate'))} ({any_rec['roofline_gbps']:.1f} {any_rec['roofline_kind']}, "
                    f"{any_rec['roofline_by']})") if any_rec.get("roofline_rate") else "–"
            cells = []
            for b in backends:
                e = next((r for r in g if r["runner"] == b and r["role"] == "backend" and r["kind"] == "e2e"), None)
                k = next((r for r in g if r["runner"] == b and r["role"] == "backend" and r["kind"] == "kernel"), None)
                cells.append(f"{_cell(e)} / {_cell(k)}")
            peers = [r for r in g if r["role"] == "peer" and r.get("rate")]
            bp = max(peers, key=lambda r: r["rate"]) if peers else None
            peer = f"{_fmt_rate(bp['rate'])} {bp['runner']} ({bp['kind']})" if bp else "–"
            fr = next((r.get("fresh_output_rate") for r in g if r.get("fresh_output_rate")), None)
            lines.append(f"| {TITLES[op]} | {'–' if bpe is None else f'{bpe:.1f}'} | {roof} | {_fmt_rate(fr)} | "
                         + " | ".join(cells) + f" | {peer} |")
        lines.append("")
    # peers at the target size (or their largest)
    peer_recs = [r for r in recs if r["role"] == "peer" and not r.get("overhead")]
    if peer_recs:
        lines += ["## Peers (float32; largest size each ran at)", "", "| op | peer | kind | N | M/s | fraction |",
                  "|---|---|---|---|---|---|"]
        seen = set()
        for r in sorted(peer_recs, key=lambda r: (OPS.index(r["op"]), r["runner"], r["kind"], -r["size"])):
            if r["dtype"] != "float32" or not r.get("rate"):
                continue
            key = (r["op"], r["runner"], r["kind"])
            if key in seen:
                continue
            seen.add(key)
            lines.append(f"| {TITLES[r['op']]} | {r['runner']} | {r['kind']} | {r['size']:,} | {_fmt_rate(r['rate'])} | "
                         f"{_fmt_frac(r.get('fraction'))} |")
        lines.append("")
    # overhead
    ov = [r for r in recs if r.get("overhead") and r["role"] == "backend" and r.get("median_s")]
    if ov:
        lines += ["## Per-call overhead (µs per call, median; e2e / kernel)", ""]
        sizes = sorted({r["size"] for r in ov})
        head = " | ".join(f"{b} N={s}" for s in sizes for b in backends)
        lines += ["| op | dtype | " + head + " |", "|---|---|" + "---|" * (len(sizes) * len(backends))]
        for op in result["config"]["ops"]:
            for dtype in result["config"]["dtypes"]:
                cells = []
                for s in sizes:
                    for b in backends:
                        e = next((r for r in ov if (r["op"], r["dtype"], r["size"], r["runner"], r["kind"]) ==
                                  (op, dtype, s, b, "e2e")), None)
                        k = next((r for r in ov if (r["op"], r["dtype"], r["size"], r["runner"], r["kind"]) ==
                                  (op, dtype, s, b, "kernel")), None)
                        cells.append(f"{_us(e)} / {_us(k)}")
                lines.append(f"| {TITLES[op]} | {dtype} | " + " | ".join(cells) + " |")
        grid_m = result["config"]["grid_m"]
        shapes = ", ".join(f"N = {s}: {geometry('slerp_grid', s, grid_m)[0]} pairs × {geometry('slerp_grid', s, grid_m)[1]} "
                           "times" for s in sizes)
        lines += ["", f"Grid ops run as pairs × times ({shapes}).", ""]
    # throughput vs size, slerp float32
    for op in ("slerp", "slerp_grid"):
        rs = [r for r in recs if r["op"] == op and r["dtype"] == "float32" and not r.get("overhead")
              and r["role"] == "backend"]
        if not rs:
            continue
        sizes = sorted({r["size"] for r in rs})
        lines += [f"## {TITLES[op]}, float32, against size (M/s, fraction of roofline)", "",
                  "| runner | " + " | ".join(f"{s:,}" for s in sizes) + " |", "|---|" + "---|" * len(sizes)]
        for b in backends:
            for kind in ("e2e", "kernel"):
                cells = []
                for s in sizes:
                    r = next((x for x in rs if x["runner"] == b and x["kind"] == kind and x["size"] == s), None)
                    cells.append(_cell(r))
                lines.append(f"| {b} {kind} | " + " | ".join(cells) + " |")
        roofs = []
        for s in sizes:
            r = next((x for x in rs if x["size"] == s and x.get("roofline_rate")), None)
            roofs.append(f"{_fmt_rate(r['roofline_rate'])} ({r['roofline_by']})" if r else "–")
        lines.append("| roofline | " + " | ".join(roofs) + " |")
        lines.append("")
    # skipped / failed
    bad: dict = {}
    for r in recs:
        if r["status"] in ("skipped", "failed"):
            generic = re.sub(r"\d[\d.,]*", "#", r["reason"])  # one line per kind of reason, numbers aside
            key = (r["runner"], r["kind"], r["status"], generic)
            entry = bad.setdefault(key, {"reason": r["reason"], "where": [], "distinct": set()})
            entry["where"].append(f"{r['op']}/{r['dtype']}/{r['size']:,}")
            entry["distinct"].add(r["reason"])
    if bad:
        lines += ["## Skipped and failed", ""]
        for (runner, kind, status, generic), entry in sorted(bad.items()):
            where = entry["where"]
            shown = ", ".join(where[:4]) + (f" and {len(where) - 4} more" if len(where) > 4 else "")
            reason = entry["reason"] + (" (e.g.)" if len(entry["distinct"]) > 1 else "")
            lines.append(f"- {runner} ({kind}) {status}: {reason} — {shown}")
        lines.append("")
    return "\n".join(lines)


def _load(x) -> str:
    return "?" if not x else " ".join(f"{v:.2f}" for v in x)


def _cell(r: dict | None) -> str:
    if r is None:
        return "–"
    if not r.get("rate"):
        return "skip" if r["status"] == "skipped" else "fail"
    f = r.get("fraction")
    return _fmt_rate(r["rate"]) + (f" ({f:.2f})" if f is not None else "")


def _us(r: dict | None) -> str:
    if r is None or not r.get("median_s"):
        return "–"
    us = r["median_s"] * 1e6
    return f"{us:.3g}" if us < 1000 else f"{us:.0f}"


COLORS = {"numpy": "tab:gray", "warp": "tab:green", "opencl": "tab:blue", "drjit": "tab:red"}
PEER_STYLE = {
    ("scipy", "e2e"): ("tab:purple", "v", "peer SciPy Rotation (e2e)"),
    ("numpy-quaternion", "e2e"): ("tab:brown", "^", "peer numpy-quaternion (e2e)"),
    ("numpy-quaternion", "kernel"): ("tab:brown", "x", "peer numpy-quaternion (native arrays)"),
    ("warp", "kernel"): ("tab:olive", "D", "peer Warp wp.quat_* builtins"),
    ("drjit", "kernel"): ("tab:pink", "P", "peer Dr.Jit builtins (dr.slerp, ...)"),
}


def plot(result: dict, path: Path, dtype: str, force: bool) -> bool:
    """Throughput against size per op (backends e2e and kernel, peers, roofline), plus the fractions at the
    target size; sizes below 10^3 (per-call overhead) are in the Markdown table instead."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:  # noqa: BLE001
        return False
    recs = [r for r in result["records"] if r["dtype"] == dtype and not r.get("overhead")]
    ops = [op for op in result["config"]["ops"] if any(r["op"] == op for r in recs)]
    if not ops:
        return False
    panels = len(ops) + 1  # + the fraction bars
    cols = min(4, panels)
    rows = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.8 * cols, 4.1 * rows + 1.1), squeeze=False)
    flat = axes.ravel()
    handles: dict = {}
    backends = list(result["backends"])
    for ax, op in zip(flat, ops):
        g = [r for r in recs if r["op"] == op]
        roof = {r["size"]: r["roofline_rate"] for r in g if r.get("roofline_rate")}
        if roof:
            xs = sorted(roof)
            ys = [roof[x] / 1e6 for x in xs]
            h, = ax.plot(xs, ys, color="black", lw=2.5, alpha=0.85, marker="_", ms=14)
            handles.setdefault("roofline (best copy of the same bytes; grid ops: best write)", h)
            ax.fill_between(xs, ys, [y * 3 for y in ys], color="black", alpha=0.07, lw=0)
        for b in backends:
            for kind, ls, mk in (("e2e", "-", "o"), ("kernel", "--", "s")):
                pts = sorted((r["size"], r["rate"]) for r in g if r["runner"] == b and r["role"] == "backend"
                             and r["kind"] == kind and r.get("rate"))
                if pts:
                    h, = ax.plot([p[0] for p in pts], [p[1] / 1e6 for p in pts], ls=ls, marker=mk, ms=4, lw=1.6,
                                 color=COLORS.get(b))
                    handles.setdefault(f"{b} {kind}", h)
        for fw in sorted({r["framework"] for r in g if r["role"] == "peer"}):
            for kind in ("e2e", "kernel"):
                pts = sorted((r["size"], r["rate"]) for r in g if r["framework"] == fw and r["role"] == "peer"
                             and r["kind"] == kind and r.get("rate"))
                if not pts:
                    continue
                color, mk, label = PEER_STYLE.get((fw, kind), ("tab:pink", "+", f"peer {fw} {kind}"))
                h, = ax.plot([p[0] for p in pts], [p[1] / 1e6 for p in pts], ls=":", marker=mk, ms=5, lw=1,
                             color=color)
                handles.setdefault(label, h)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(TITLES[op] + (f" (M = {result['config']['grid_m']})" if op in GRID_OPS else ""), fontsize=10)
        ax.set_xlabel("elements (output poses)", fontsize=8)
        ax.set_ylabel("M elements / s", fontsize=8)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(labelsize=7)
    # fractions of the roofline at the target size
    ax = flat[len(ops)]
    size = _target_size(result)
    width = 0.8 / max(1, len(backends))
    for i, b in enumerate(backends):
        for kind, alpha in (("e2e", 1.0), ("kernel", 0.35)):
            vals = []
            for op in ops:
                r = next((r for r in recs if (r["op"], r["runner"], r["role"], r["kind"], r["size"]) ==
                          (op, b, "backend", kind, size) and r.get("fraction") is not None), None)
                vals.append(r["fraction"] if r else 0.0)
            xs = [j + (i - (len(backends) - 1) / 2) * width for j in range(len(ops))]
            if kind == "kernel":
                ax.bar(xs, vals, width * 0.9, color=COLORS.get(b), alpha=alpha, edgecolor=COLORS.get(b), lw=0.8)
            else:
                ax.bar(xs, vals, width * 0.45, color=COLORS.get(b), alpha=alpha)
    ax.axhline(T_BEST, color="black", ls="--", lw=1)
    ax.text(len(ops) - 0.5, T_BEST, f"{T_BEST} target (at N = {TARGET_SIZE:,}) ", ha="right", va="bottom", fontsize=7)
    ax.set_xticks(range(len(ops)))
    ax.set_xticklabels([TITLES[op].replace(" pairwise", "").replace(" + positions", "+p").replace(" N×M", "")
                        for op in ops], rotation=35, ha="right", fontsize=7)
    ax.set_ylabel("fraction of roofline", fontsize=8)
    ax.set_title(f"at N = {size:,}: e2e (narrow), kernel (wide, pale)" if size else "fractions", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    for extra in flat[len(ops) + 1:]:
        extra.axis("off")
    fig.legend(list(handles.values()), list(handles.keys()), loc="lower center", ncol=5, fontsize=8, frameon=False)
    m = result["machine"]
    where = "; ".join(g.split(",")[0] for g in m.get("gpus", [])) or f"{m.get('cpu')}, {m.get('cores')} cores"
    fig.suptitle(f"quatpose {dtype}: throughput against size — {where} "
                 f"({result['mode']}, {result['date'][:10]}).  Solid: NumPy in and out through the public API "
                 f"(e2e); dashed: kernel-only on the framework's arrays; black: roofline (same run)", fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.96))
    try:
        with qio.atomic_output(path, force=force) as f:
            fig.savefig(f, format="png", dpi=110)
    finally:
        plt.close(fig)
    return True


def default_name(result: dict) -> str:
    if result["mode"] == "gpu":
        dev = next((i.get("device", "") for i in result["backends"].values() if i.get("device")), "gpu")
        m = re.search(r"\(([^,()]*NVIDIA[^,()]*|[^,()]*H100[^,()]*)", dev)
        return "gpu-" + _slug(m.group(1) if m else dev)
    mach = result["machine"]
    return f"cpu-{_slug(mach.get('cpu', 'cpu'))}-{mach.get('cores')}c"


def output_paths(cfg: Config, name: str) -> tuple[Path, Path, list[tuple[str, Path]]]:
    """(JSON, Markdown, [(dtype, PNG)]) of a run, the folder created; InputError for one that exists
    (without ``--force``) or cannot be written."""
    try:
        cfg.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the results folder {cfg.out}: {exc.strerror or exc}") from None
    js, md = cfg.out / f"{name}.json", cfg.out / f"{name}.md"
    pngs = [(dtype, cfg.out / (f"{name}.png" if i == 0 else f"{name}-{dtype}.png"))
            for i, dtype in enumerate(cfg.dtypes)] if cfg.plot else []
    for path in [js, md] + [png for _, png in pngs]:
        qio.check_output_path(str(path), force=cfg.force)
    return js, md, pngs


def write_outputs(result: dict, cfg: Config) -> list[Path]:
    """Write the JSON, the Markdown and the PNGs, each to a temporary file renamed when complete."""
    js, md, pngs = output_paths(cfg, result["name"])
    text = json.dumps(_clean(result), indent=1, allow_nan=False) + "\n"
    for path, content in ((js, text), (md, markdown(result))):
        with qio.atomic_output(str(path), force=cfg.force) as f:
            f.write(content.encode("utf-8"))
    return [js, md] + [png for dtype, png in pngs if plot(result, png, dtype, cfg.force)]


def _clean(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return _clean(x.item())
    return x


def run(args: argparse.Namespace) -> int:
    """Run the harness with parsed options; returns the exit status (0 when results were written)."""
    cfg = make_config(args)
    harness = Harness(cfg)
    harness.log(f"sizes {cfg.sizes} (+ overhead at {list(OVERHEAD_SIZES)}), ops {','.join(cfg.ops)}, "
                f"dtypes {','.join(cfg.dtypes)}, repeats {cfg.repeats}, mode {'gpu' if cfg.gpu else 'cpu'}")
    result = harness.run()
    paths = write_outputs(result, cfg)
    if not cfg.quiet:
        if result["targets"]:
            sys.stderr.write(f"targets ({_targets_heading(result)}):\n")
        for t in result["targets"]:
            ok = t["verdict"].upper() if t["pass"] is not None else t["verdict"]
            val = "-" if t["measured"] is None else f"{t['measured']:.3g}"
            sys.stderr.write(f"  {ok}  {t['what']}: {val} (target {t['target']}; {t['detail']})\n")
        sys.stderr.write(f"wrote {', '.join(str(p) for p in paths)} in {result['elapsed_s']:.0f} s\n")
    return 130 if result.get("interrupted") else 0


if __name__ == "__main__":  # python -m quatpose.bench
    sys.exit(main())
