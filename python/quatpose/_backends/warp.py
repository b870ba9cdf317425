"""The NVIDIA Warp backend (``backend="warp"``, ``"warp:cpu"``, ``"warp:cuda"``, ``"warp:cuda:0"``).

Host side of the kernels in :mod:`quatpose.kernels.warp_kernels`: the function
table is built from the op spec (:mod:`quatpose.ops`), every entry one call of
the generic :func:`_run`, which allocates the outputs the spec names and calls
:func:`_launch`, which

* on the CPU aliases the caller's NumPy arrays (inputs) and new NumPy arrays
  (outputs; large ones on memory recycled by :mod:`._pool`) as flat Warp
  arrays, without copying, launches, and returns the NumPy outputs Warp wrote
  into;
* on CUDA copies the inputs to the device, launches, and copies the outputs
  back into the NumPy arrays;
* takes ``wp.array`` inputs (native arrays, see :mod:`quatpose._native`)
  as they are, on their device, and writes into ``wp.empty`` outputs there,
  with no host copy either way;
* passes the kernels that check a bad-index flag (one ``int32`` per thread and
  device, reset to ``INT32_MAX`` before each launch) and raises
  :class:`BadInput` with the index the kernel left in it.

Large CPU batches are split into one contiguous slice per CPU
(``QUATPOSE_WARP_THREADS`` overrides the count), launched from a thread pool:
Warp runs each CPU launch on a single thread, but the call into the compiled
kernel releases the GIL, so the slices run in parallel (8M float32 slerps on
2 cores: 1.9x).  A call costs about 40-50 µs on the CPU besides the kernel
(Warp's array wrappers and launch, ~5 µs per array and ~12 µs per launch).

Importing this module imports Warp but does not initialise it: that happens in
:func:`open_device`, which runs ``wp.init()`` with Warp's log level raised to
warnings (no banner; the level is restored afterwards) and without the native
library's "Could not find or load the NVIDIA CUDA driver" line on a host
without CUDA (a missing GPU is reported by ``"warp:cuda"`` and
``quatpose.backends_unavailable()``, not printed), and loads the kernel
module on the device (compiled once, 5-10 s, then read from Warp's kernel
cache), so no op call compiles or reloads anything.
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import _pool
from ._host import cpu_name
from ..ops import Op, function_table, kernel_scalars
from ._table import BackendUnavailable, BadInput, float32_and_float64

try:  # the registry turns an ImportError into "cannot import it"; keep ours more specific
    import warp as wp
except ImportError as _exc:  # pragma: no cover - exercised only where warp-lang is missing
    wp = None
    _IMPORT_ERROR: ImportError | None = _exc
else:
    _IMPORT_ERROR = None

__all__ = ["NAME", "open_device", "describe", "supports_dtype"]

NAME = "warp"

INT32_MAX = 2**31 - 1

#: Elements per CPU thread: Warp runs CPU threads one after the other and each
#: thread's loop over its block is what LLVM vectorizes, so blocks are long.
CPU_BLOCK = 1024

_init_lock = threading.Lock()


@dataclass(frozen=True)
class WarpDevice:
    """What :func:`open_device` returns: the Warp device and how to launch on it."""

    device: Any  # warp.context.Device
    alias: str  # "cpu", "cuda:0", ...
    is_cpu: bool
    block: int  # elements per thread (CPU_BLOCK on the CPU, 1 on CUDA)


_KERNELS = None  # quatpose.kernels.warp_kernels, imported by open_device (it needs warp)


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        from quatpose.kernels import warp_kernels

        _KERNELS = warp_kernels
    return _KERNELS


class _QuietWarp:
    """Raise Warp's log level to warnings while it initialises and loads our module, then restore it.

    That hides the init banner and the "Module ... load" lines (Warp >= 1.12 uses
    ``config.log_level``; older releases have ``config.quiet``).  A level the user
    set is restored afterwards, so their later launches log as they asked.
    """

    def __enter__(self):
        self.saved = getattr(wp.config, "log_level", None), getattr(wp.config, "quiet", None)
        if self.saved[0] is not None:
            wp.config.log_level = max(self.saved[0], wp.LOG_WARNING)
        if self.saved[1] is not None:
            wp.config.quiet = True

    def __exit__(self, *exc):
        if self.saved[0] is not None:
            wp.config.log_level = self.saved[0]
        if self.saved[1] is not None:
            wp.config.quiet = self.saved[1]


NO_DRIVER_NOTICE = b"Could not find or load the NVIDIA CUDA driver"
"""What Warp's native library prints (C ``fprintf`` to file descriptor 2, whatever ``wp.config`` says) from
``wp.init()`` on a host without libcuda."""


@contextlib.contextmanager
def _without_no_driver_notice():
    """Run the body with file descriptor 2 captured, then write back every line but :data:`NO_DRIVER_NOTICE`'s.

    Only that line is held back: any other native message (a driver that is too old, a failed entry point)
    and anything Python wrote to stderr meanwhile reaches stderr as it came, once the body is done.
    """
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no file descriptor 2 to write to: nothing to filter
        yield
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            kept = b"".join(line for line in captured.read().splitlines(keepends=True) if NO_DRIVER_NOTICE not in line)
            while kept:
                kept = kept[os.write(2, kept):]


def open_device(spec: str | None) -> WarpDevice:
    """``None``: Warp's preferred device (the first CUDA GPU, else the CPU); else ``"cpu"``, ``"cuda"``, ``"cuda:N"``."""
    if wp is None:
        raise BackendUnavailable(f"warp-lang is not installed ({_IMPORT_ERROR}); install it with: pip install warp-lang")
    if spec is not None and not (spec == "cpu" or spec == "cuda" or (spec.startswith("cuda:") and spec[5:].isdigit())):
        raise BackendUnavailable(
            f"unknown Warp device {spec!r}; use 'warp' (Warp's preferred device), 'warp:cpu', 'warp:cuda' or 'warp:cuda:N'"
        )
    try:
        with _init_lock, _QuietWarp(), _without_no_driver_notice():
            wp.init()
    except Exception as exc:  # a broken install (missing native library, ...)
        raise BackendUnavailable(f"Warp failed to initialise ({exc}); reinstall it with: pip install --force-reinstall warp-lang") from None
    if spec is None:
        device = wp.get_preferred_device()
    else:
        known = [str(d) for d in wp.get_devices()]
        name = "cuda:0" if spec == "cuda" else spec
        if name not in known:
            if name.startswith("cuda") and not wp.is_cuda_available():
                reason = "Warp found no CUDA device (no NVIDIA driver or GPU here)"
                fix = "use 'warp:cpu', or run on a machine with an NVIDIA GPU and driver"
            else:
                reason = f"Warp has no device {name!r} here (it sees {', '.join(known)})"
                fix = f"use one of {', '.join(repr('warp:' + k) for k in known)}"
            raise BackendUnavailable(f"{reason}; {fix}")
        device = wp.get_device(name)
    if device.is_cpu and not wp.is_cpu_available():
        raise BackendUnavailable(
            "Warp's CPU kernels need its bundled compiler (warp-clang), which is missing; "
            "reinstall it with: pip install --force-reinstall warp-lang"
        )
    try:
        with _init_lock, _QuietWarp():
            wp.load_module(_kernels(), device=device)
    except Exception as exc:
        raise BackendUnavailable(
            f"compiling quatpose's Warp kernels for {device} failed: {exc}; clear Warp's kernel cache "
            "(python -c 'import warp; warp.clear_kernel_cache()'), reinstall warp-lang "
            "(pip install --force-reinstall warp-lang), or use another backend"
        ) from None
    return WarpDevice(device=device, alias=str(device), is_cpu=device.is_cpu, block=CPU_BLOCK if device.is_cpu else 1)


def describe(device: WarpDevice) -> str:
    """``"Warp 1.19.0, cpu (Intel(R) Xeon(R) ..., 2 threads), fp64"`` or ``"Warp 1.19.0, cuda:0 (NVIDIA H100 ..., sm_90), fp64"``."""
    d = device.device
    if device.is_cpu:
        threads = cpu_threads()
        return f"Warp {wp.config.version}, cpu ({cpu_name()}, {threads} thread{'s' if threads > 1 else ''}), fp64"
    return f"Warp {wp.config.version}, {d.alias} ({d.name}, sm_{d.arch}), fp64"


supports_dtype = float32_and_float64


# ----------------------------------------------------------------------------------
# launching

#: Largest flat index a kernel computes is (elements * scalars per element) < 2**31.
_INDEX_LIMIT = 2**31 - 1


_tls = threading.local()  # per-thread bad-index flags, reused from call to call

ENV_THREADS = "QUATPOSE_WARP_THREADS"
"""Environment variable: threads for Warp CPU launches (default: the CPUs this process may use; 1: Warp's own single thread)."""

#: Smallest slice worth a thread of its own (a launch costs ~12 µs; 64K slerps ~0.6 ms).
PARALLEL_MIN_ELEMENTS = 1 << 16

_executor_lock = threading.Lock()
_executors: dict[tuple[int, int], ThreadPoolExecutor] = {}  # by (pid, threads): a forked child gets new threads


def cpu_threads() -> int:
    """How many threads a large Warp CPU launch is split over (``$QUATPOSE_WARP_THREADS``)."""
    try:
        wanted = int(os.environ.get(ENV_THREADS, "0"))
    except ValueError:
        wanted = 0
    if wanted >= 1:
        return wanted
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _executor(threads: int) -> ThreadPoolExecutor:
    key = (os.getpid(), threads)
    with _executor_lock:
        pool = _executors.get(key)
        if pool is None:
            pool = _executors[key] = ThreadPoolExecutor(threads, thread_name_prefix="quatpose-warp")
        return pool


def _scalar_type(dtype):
    if not isinstance(dtype, np.dtype):  # a wp.array's own dtype
        return dtype
    return wp.float32 if dtype == np.float32 else wp.float64


def _alias(a: np.ndarray, scalar, dev):
    """A flat Warp array over the memory of the C-contiguous host array ``a`` (no copy)."""
    return wp.array(ptr=a.ctypes.data, shape=(a.size,), dtype=scalar, device=dev)


def _flag(device: WarpDevice):
    """(host array, its Warp view, device array) of this thread's bad-index flag on ``device``,
    reset to INT32_MAX; on the CPU the device array is the view (the kernel writes into ``host``)."""
    flags = getattr(_tls, "flags", None)
    if flags is None:
        flags = _tls.flags = {}
    entry = flags.get(device.alias)
    if entry is None:
        host = np.full(1, INT32_MAX, dtype=np.int32)
        view = _alias(host, wp.int32, "cpu")
        dev_flag = view if device.is_cpu else wp.array(host, dtype=wp.int32, device=device.device)
        entry = flags[device.alias] = (host, view, dev_flag)
    host, _, dev_flag = entry
    if device.is_cpu:
        host[0] = INT32_MAX
    else:
        dev_flag.fill_(INT32_MAX)
    return entry


def _launch(device: WarpDevice, op: str, n: int, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray],
            params: Sequence[Any] = (), check: bool | None = None, *, shared: Sequence[np.ndarray] = (),
            grid_m: int | None = None) -> None:
    """Run kernel ``op`` over ``n`` elements, writing into the NumPy ``outputs``.

    ``inputs``/``outputs`` have the batch axis first (length ``n``); ``shared``
    are inputs not split along the batch (slerp_grid's times).  ``params`` are
    the op's scalar parameters after ``n, blk`` (and before ``check``);
    ``check`` is None for kernels without a flag.  Batches whose flat indices
    would overflow int32 run in chunks; on the CPU, batches of NumPy arrays of at
    least ``2 * PARALLEL_MIN_ELEMENTS`` outputs run as one slice per thread of
    :func:`cpu_threads`.  The smallest bad index of any chunk is raised.
    """
    if n == 0:
        return
    scalar = _scalar_type((inputs or shared)[0].dtype)
    kernel = _KERNELS.INSTANCES[(op, scalar)]
    per_element = max(math.prod(a.shape[1:]) for a in (*inputs, *outputs))
    chunk = max(1, _INDEX_LIMIT // per_element - 1)
    host = device.is_cpu and isinstance((inputs or shared)[0], np.ndarray)
    per_row = grid_m or 1  # outputs per batch row (a grid row is one pair's times)
    threads = cpu_threads() if host and n * per_row >= PARALLEL_MIN_ELEMENTS * 2 else 1
    if threads > 1:
        # Warp runs a CPU launch on one thread; contiguous slices launched from several Python
        # threads run in parallel (the ctypes call into the kernel releases the GIL).
        align = CPU_BLOCK if grid_m is None else 1
        step = -(-n // (threads * align)) * align
        chunk = min(chunk, max(step, -(-PARALLEL_MIN_ELEMENTS // per_row)))
    ranges = [(start, min(n, start + chunk)) for start in range(0, n, chunk)]

    def run(lo_hi):
        lo, hi = lo_hi
        whole = lo == 0 and hi == n
        return _launch_chunk(device, kernel, hi - lo, inputs if whole else [a[lo:hi] for a in inputs],
                             outputs if whole else [a[lo:hi] for a in outputs], params, check, shared, grid_m, scalar)

    if threads > 1 and len(ranges) > 1:
        found = list(_executor(threads).map(run, ranges))  # every slice runs; the smallest bad index wins
    else:
        found = []
        for r in ranges:  # in order: the first bad index found is the smallest
            found.append(run(r))
            if found[-1] is not None:
                break
    for (lo, _), bad in zip(ranges, found):
        if bad is not None:
            raise BadInput(lo + bad)


def _launch_chunk(device, kernel, n, inputs, outputs, params, check, shared, grid_m, scalar):
    dev = device.device
    native = not isinstance((inputs or shared)[0], np.ndarray)  # wp.arrays: used in place, outputs stay there
    if native:
        ins = [a.flatten() for a in (*inputs, *shared)]
        outs = [a.flatten() for a in outputs]
    elif device.is_cpu:
        ins = [_alias(a, scalar, dev) for a in (*inputs, *shared)]
        outs = [_alias(a, scalar, dev) for a in outputs]
    else:
        ins = [wp.array(a.reshape(-1), dtype=scalar, device=dev) for a in (*inputs, *shared)]
        outs = [wp.empty(a.size, dtype=scalar, device=dev) for a in outputs]
    if grid_m is None:
        blk = device.block
        head = [n, blk]
        dim = (n + blk - 1) // blk
    else:  # slerp_grid: n pairs x grid_m times; each thread one pair and a block of times
        blk = min(grid_m, CPU_BLOCK) if device.is_cpu else 1
        mblocks = (grid_m + blk - 1) // blk
        head = [n, grid_m, mblocks, blk]
        dim = n * mblocks
    args = [*ins, *head, *params]
    if check is not None:
        args.append(1 if check else 0)
        flag_host, flag_view, flag = _flag(device)
        outs.append(flag)
    wp.launch(kernel, dim=dim, inputs=args, outputs=outs, device=dev)
    if not device.is_cpu and (check or not native):  # results and flag back to the host, one synchronization
        if not native:
            for a, w in zip(outputs, outs):
                wp.copy(_alias(a, scalar, "cpu"), w)
        if check:
            wp.copy(flag_view, flag)
        wp.synchronize_device(dev)
    if check and flag_host[0] != INT32_MAX:
        return int(flag_host[0])
    return None


def _empty(n: int, shape: tuple[int, ...], like):
    """A new (n, *shape) array of ``like``'s kind: NumPy (large ones recycled, :mod:`._pool`),
    or a ``wp.array`` on ``like``'s device."""
    if isinstance(like, np.ndarray):
        return _pool.empty((n, *shape), like.dtype)
    return wp.empty((n, *shape), dtype=like.dtype, device=like.device)


def _run(device, op: Op, args: tuple, check: bool | None):
    """The generic launch of the function table: kernel ``op.name`` over the batch, outputs as ``op`` says."""
    arrays = [a for a, arg in zip(args, op.args) if arg.is_array and not arg.shared]
    shared = [a for a, arg in zip(args, op.args) if arg.shared]
    options = {arg.name: a for a, arg in zip(args, op.args) if not arg.is_array}
    x, n = arrays[0], len(arrays[0])
    m = len(shared[0]) if shared else None  # a grid's times
    outs = [_empty(n, shape if m is None else (m, *shape), x) for shape in op.outputs]
    if m != 0:
        _launch(device, op.name, n, arrays, outs, kernel_scalars(op, options), check, shared=shared, grid_m=m)
    return outs[0] if len(outs) == 1 else tuple(outs)


globals().update(function_table(_run))
