"""The Dr.Jit backend (``backend="drjit"``, ``"drjit:llvm"``, ``"drjit:cuda"``).

Each op traces the math of :mod:`quatpose.kernels.drjit_kernels` over Dr.Jit
arrays and evaluates its outputs and its bad-index flag with one ``dr.eval``,
so that it runs as one fused kernel:

* Inputs: the flat NumPy buffer becomes a Dr.Jit array (zero-copy on the LLVM
  backend, one host-to-device copy on CUDA) and the kernel reads the rows with
  packet gathers: the (N, k) -> SoA transposition happens in registers, inside
  the kernel.  Dr.Jit packetizes only 64-byte aligned sources, and large NumPy
  arrays start at 16 mod 64, so on LLVM rows are read from the 64-byte
  boundary below the array with a row offset (``_Launch._packet_view``).
* Outputs: packet scatters into one flat Dr.Jit array per output, returned to
  NumPy zero-copy on LLVM (``.numpy()`` is a view that keeps the Dr.Jit
  memory alive), one device-to-host copy on CUDA.
* ``check=True``: bad lanes do ``scatter_reduce(Min, flag, 0, index)`` into a
  one-element UInt32 array evaluated with the outputs; valid input costs no
  atomics and no extra pass.  With ``check=False`` bad rows are set to NaN.
* Kernels are cached by trace: every per-call value (data, sizes, ``tol``,
  ``M`` and ``1/M`` of the grid, row offsets) enters as an array, so a new
  batch or a new size reuses the compiled kernel.  Structural: the op, the
  dtype, the Euler sequence, and whether each input buffer is one Dr.Jit can
  read with aligned packet loads (a second kernel per op at most, compiled
  once and kept in Dr.Jit's memory and disk caches).
* ``FastMath`` is switched off while tracing: on CUDA it would turn float32
  division and square root into approximations; on LLVM it only folds ``x * 0``.
* Batches whose flat buffers would pass 2^31 entries (Dr.Jit sizes are
  32-bit) run as several launches.
* Dr.Jit tensors given to the public functions arrive as :class:`Rows` (flat
  Dr.Jit arrays, see :mod:`quatpose._native`) instead of NumPy arrays; the same
  traced kernel reads them in place and the outputs come back as tensors of
  the device's module, with no NumPy conversion.
"""
from __future__ import annotations

import ctypes
import importlib
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ._host import cpu_name
from ..ops import Op, function_table
from ._table import OPS, BackendUnavailable, BadInput, float32_and_float64

try:
    import drjit as dr
except ImportError as _exc:  # pragma: no cover - exercised where drjit is missing
    dr = None
    _IMPORT_ERROR = _exc
else:
    _IMPORT_ERROR = None

NAME = "drjit"

# Dr.Jit array sizes are 32-bit; keep every flat buffer of one launch below 2^31 entries.
_MAX_ENTRIES = 1 << 31


def _kernels():
    from quatpose.kernels import drjit_kernels

    return drjit_kernels


# --------------------------------------------------------------------------------------
# device


@dataclass
class DrJitDevice:
    """The opened Dr.Jit backend: ``kind`` is "llvm" or "cuda"."""

    kind: str
    module: object = field(repr=False)  # drjit.llvm or drjit.cuda

    def float_type(self, dtype):
        return self.module.Float64 if np.dtype(dtype) == np.float64 else self.module.Float

    @property
    def uint32(self):
        return self.module.UInt32


def _fix_llvm() -> str:
    return ("Dr.Jit's LLVM backend needs the LLVM shared library: install it (apt-get install libllvm15 on "
            "Debian/Ubuntu) or point DRJIT_LIBLLVM_PATH at an existing libLLVM.so")


def _smoke_test(module) -> None:
    x = module.Float([1.0, 2.0])
    y = x * 2.0 + 1.0
    dr.eval(y)
    if y.numpy().tolist() != [3.0, 5.0]:
        raise RuntimeError(f"smoke test gave {y.numpy().tolist()}")


def open_device(spec: str | None) -> DrJitDevice:
    """``None``: CUDA if Dr.Jit's CUDA backend starts, else LLVM; ``"llvm"`` / ``"cuda"`` explicitly."""
    if dr is None:
        raise BackendUnavailable(f"cannot import drjit ({_IMPORT_ERROR}); install it with: pip install drjit")
    wanted = None if spec is None else spec.strip().lower()
    if wanted not in (None, "llvm", "cuda"):
        raise BackendUnavailable(f"unknown Dr.Jit device {spec!r}; use 'drjit', 'drjit:llvm' or 'drjit:cuda'")
    kinds = ["cuda", "llvm"] if wanted is None else [wanted]
    reasons = []
    for kind in kinds:
        backend = dr.JitBackend.CUDA if kind == "cuda" else dr.JitBackend.LLVM
        try:
            ok = bool(dr.has_backend(backend))
        except Exception as exc:  # noqa: BLE001 - initialization errors come in many types
            ok, why = False, f"{type(exc).__name__}: {exc}"
        else:
            why = "it did not initialize"
        if ok:
            try:
                module = importlib.import_module(f"drjit.{kind}")
                _smoke_test(module)
            except Exception as exc:  # noqa: BLE001
                ok, why = False, f"a test kernel failed ({type(exc).__name__}: {exc})"
            else:
                return DrJitDevice(kind, module)
        if kind == "cuda":
            reasons.append(f"Dr.Jit's CUDA backend is unavailable ({why}): it needs an NVIDIA GPU and driver "
                           "(libcuda.so); use 'drjit:llvm' for the CPU")
        else:
            path = os.environ.get("DRJIT_LIBLLVM_PATH")
            where = f" (DRJIT_LIBLLVM_PATH={path})" if path else ""
            reasons.append(f"Dr.Jit's LLVM backend is unavailable{where} ({why}); {_fix_llvm()}")
    raise BackendUnavailable("; ".join(reasons))


def describe(device: DrJitDevice) -> str:
    if device.kind == "llvm":
        llvm = ".".join(str(v) for v in dr.detail.llvm_version())
        return f"Dr.Jit {dr.__version__} LLVM {llvm}, {cpu_name()} (cpu, {dr.thread_count()} threads), fp64"
    try:
        cc = int(dr.detail.cuda_compute_capability())
        arch = f"compute capability {cc // 10}.{cc % 10}"
    except Exception:  # noqa: BLE001 - informational only
        arch = "compute capability unknown"
    try:
        version = dr.detail.cuda_version()
        cuda = " " + (".".join(str(v) for v in version) if isinstance(version, tuple) else str(version))
    except Exception:  # noqa: BLE001
        cuda = ""
    return f"Dr.Jit {dr.__version__} CUDA{cuda}, NVIDIA GPU {arch} (cuda), fp64"


supports_dtype = float32_and_float64


# --------------------------------------------------------------------------------------
# launching


class Rows:
    """A Dr.Jit tensor's data as ``(n, *trailing)`` rows of a flat Dr.Jit array, what the ops take in place of NumPy.

    ``flat`` holds the backend's float type (``drjit.llvm.Float``...); slicing
    rows (the ops' chunking) is a view: ``start`` is the first row used.
    """

    def __init__(self, flat, shape, dtype, start: int = 0):
        self.flat, self.shape, self.dtype, self.start = flat, tuple(shape), np.dtype(dtype), start

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: slice) -> "Rows":
        lo, hi, _ = rows.indices(len(self))
        return Rows(self.flat, (max(0, hi - lo), *self.shape[1:]), self.dtype, self.start + lo)

    def values(self, F, uint32):
        """The entries of these rows as one flat array (``flat`` itself unless this is a part of it)."""
        size, width = math.prod(self.shape), math.prod(self.shape[1:])
        if self.start == 0 and len(self.flat) == size:
            return self.flat
        return dr.gather(F, self.flat, dr.arange(uint32, size) + self.start * width)


class _Launch:
    """One fused kernel over ``n`` lanes: inputs in, outputs and flag out with one dr.eval."""

    def __init__(self, device: DrJitDevice, dtype, n: int, check: bool):
        self.device = device
        self.dtype = np.dtype(dtype)
        self.F = device.float_type(dtype)
        self.n = n
        self.idx = dr.arange(device.uint32, n)
        self.check = check
        self.flag = _kernels().bad_flag(device.uint32) if check else None
        self._outs = []
        self._keep = []
        self.native = False  # Rows in: tensors out

    def array(self, a: np.ndarray):
        """A flat Dr.Jit view (LLVM) or copy (CUDA) of a C-contiguous NumPy array, or the values of Rows."""
        if isinstance(a, Rows):
            self.native = True
            return a.values(self.F, self.device.uint32)
        self._keep.append(a)  # alive until the kernel (or the host-to-device copy) is done
        return self.F(a.reshape(-1))

    def load(self, a: np.ndarray, width: int, index=None):
        """Components of ``a`` (n, width) at lanes ``index`` (default: lane i reads row i)."""
        if isinstance(a, Rows):  # already Dr.Jit memory: read in place from its first row
            self.native = True
            flat, shift = a.flat, a.start
        else:
            flat, shift = self._packet_view(a, width)
        index = self.idx if index is None else index
        index = index + dr.opaque(self.device.uint32, shift, 1)  # an array: same trace for any shift
        self._keep.append(a)
        return _kernels().load(self.F, self.F(flat), index, width)

    def _packet_view(self, a: np.ndarray, width: int):
        """(flat array starting at a 64-byte boundary, rows to skip) for rows of 2^k bytes.

        Dr.Jit turns a gather of ``width`` consecutive values into aligned packet loads
        plus an in-register transpose only when the source pointer is 64-byte aligned;
        otherwise it falls back to per-component hardware gathers, which are microcoded
        and ~2x slower overall on recent Intel CPUs.  Large NumPy arrays usually start at
        16 mod 64 (glibc's mmap chunk header), so the LLVM backend maps the memory from
        the 64-byte boundary just below the array and skips the rows before it.  The
        bytes between that boundary and the array lie in the same cache line (hence the
        same page) and are never used: only rows >= shift are read.  Needs the row size
        to divide the offset (float32 quaternions always; float64 ones at 32 mod 64).
        """
        flat = a.reshape(-1)
        if self.device.kind != "llvm" or a.size == 0:
            return flat, 0
        address = a.ctypes.data
        offset = address % 64
        row = width * a.itemsize
        if offset == 0 or row & (row - 1) or offset % row:
            return flat, 0
        # The view does not own the memory: load() keeps ``a`` alive until finish().
        raw = (ctypes.c_char * (a.nbytes + offset)).from_address(address - offset)
        return np.frombuffer(raw, dtype=a.dtype), offset // row

    def scalar(self, value: float):
        """A per-call scalar as a one-element array (never a literal: no recompilation)."""
        return dr.opaque(self.F, float(value), 1)

    def report(self, bad, index=None) -> None:
        if self.check:
            _kernels().report_bad(self.flag, self.idx if index is None else index, bad)

    def output_checked(self, comps, bad, shape) -> None:
        """An output whose bad elements are NaN without the check (with it they raise)."""
        self.output(comps if self.check else _kernels().nan_where(bad, comps), shape)

    def output(self, comps, shape) -> None:
        buf = dr.empty(self.F, self.n * len(comps))
        _kernels().store(self.F, buf, self.idx, comps)
        self._outs.append((buf, shape))

    def finish(self, offset: int = 0):
        """One dr.eval for all outputs and the flag (one fused kernel), then wait for it."""
        bufs = [b for b, _ in self._outs]
        if self.check:
            dr.eval(*bufs, self.flag)
        else:
            dr.eval(*bufs)
        dr.sync_thread()  # the inputs (views of NumPy memory) must outlive the kernel
        self._keep.clear()
        if self.check:
            first = int(self.flag.numpy()[0])
            if first != _kernels().NO_FLAG:
                raise BadInput(offset + first)
        if self.native:
            module = self.device.module
            tensor = module.TensorXf64 if self.dtype == np.float64 else module.TensorXf
            return [tensor(b, shape) for b, shape in self._outs]
        return [b.numpy().reshape(shape) for b, shape in self._outs]


def _concat(parts, axis=0):
    """np.concatenate, also for the tensors of a native launch (batches that needed several)."""
    if isinstance(parts[0], np.ndarray):
        return np.concatenate(parts, axis=axis)
    return dr.concat(parts, axis=axis)  # pragma: no cover - outputs past 2^31 entries


def _chunks(n: int, width: int):
    step = max(1, _MAX_ENTRIES // max(width, 1))
    return [(s, min(n, s + step)) for s in range(0, n, step)] or [(0, 0)]


def _elementwise(device, dtype, n, widest, body, check, empty_shapes):
    """Run ``body(launch, lo, hi)`` (which declares its outputs) over chunks; concatenate results."""
    if n == 0:
        return [np.empty(s, dtype) for s in empty_shapes]
    results = []
    with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
        for lo, hi in _chunks(n, widest):
            launch = _Launch(device, dtype, hi - lo, check)
            body(launch, lo, hi)
            results.append(launch.finish(offset=lo))
    if len(results) == 1:
        return results[0]
    return [_concat(parts) for parts in zip(*results)]


#: Kernel bodies (in quatpose.kernels.drjit_kernels) whose name is not the op's (a grid op: its pairwise body).
_BODY_NAMES = {"multiply": "multiply_rounded", "normalize": "normalize_robust", "sclerp_grid": "sclerp"}


def _run(device, op: Op, args: tuple, check: bool | None):
    """The generic launch of the function table: one fused kernel over the rows of the inputs.

    The body ``kernels.<op>(*components, **options)`` gets the components of each
    input row (one value per row for (n,) inputs such as t) and returns the
    output components (a tuple per output for several outputs), or with a
    ``check`` (True/False; None: the op has no bad elements) those and the bad mask.
    """
    body = getattr(_kernels(), _BODY_NAMES.get(op.name, op.name))
    if op.grid:
        return _run_grid(device, op, body, args, check)
    arrays = [a for a, arg in zip(args, op.args) if arg.is_array]
    options = {arg.name: a for a, arg in zip(args, op.args) if not arg.is_array}
    shapes = [tuple(shape) for shape in op.outputs]

    def launch(L, lo, hi):
        out = body(*(L.load(a[lo:hi], math.prod(a.shape[1:])) if len(a.shape) > 1 else L.array(a[lo:hi])
                     for a in arrays), **options)
        if check is not None:
            out, bad = out
            L.report(bad)
        parts = out if len(shapes) > 1 else (out,)
        for comps, shape in zip(parts, shapes):
            comps = comps if isinstance(comps, tuple) else (comps,)
            if check is None:
                L.output(comps, (hi - lo, *shape))
            else:
                L.output_checked(comps, bad, (hi - lo, *shape))

    x = arrays[0]
    outs = _elementwise(device, x.dtype, len(x), op.widest, launch, bool(check), [(0, *shape) for shape in shapes])
    return outs[0] if len(outs) == 1 else tuple(outs)


def _run_grid(device, op: Op, body, args: tuple, check: bool):
    """A grid op through its pairwise body: one lane per output (pair, time), the pair's rows gathered by
    lane (``kernels.grid_indices``), the shared times by their index; the reported bad index is the pair's."""
    K = _kernels()
    batched = [a for a, arg in zip(args, op.args) if arg.is_array and not arg.shared]
    (times,) = [a for a, arg in zip(args, op.args) if arg.shared]
    n, m = len(batched[0]), len(times)
    dtype = batched[0].dtype
    if n == 0 or m == 0:
        return tuple(np.empty((n, m, *shape), dtype) for shape in op.outputs)
    rows = max(1, _MAX_ENTRIES // (op.widest * m))
    results = []
    with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
        for lo in range(0, n, rows):
            hi = min(n, lo + rows)
            L = _Launch(device, dtype, (hi - lo) * m, check)
            pair, time = K.grid_indices(L.idx, m)
            comps = [L.load(a[lo:hi], math.prod(a.shape[1:]), pair) for a in batched]
            outs, bad = body(*comps, dr.gather(L.F, L.array(times), time))
            L.report(bad, index=pair)
            for out, shape in zip(outs, op.outputs):
                L.output_checked(out, bad, (hi - lo, m, *shape))
            results.append(L.finish(offset=lo))
    parts = results[0] if len(results) == 1 else [_concat(p) for p in zip(*results)]
    return tuple(parts)


# from_matrix (its bad mask and its NaN mask differ) and the slerp grid (its own lanes) are written out.
globals().update(function_table(_run, [name for name in OPS if name not in ("from_matrix", "slerp_grid")]))


def from_matrix(device, m, tol, check=False):
    K = _kernels()

    def body(L, lo, hi):
        out, bad, nonfinite = K.from_matrix(L.load(m[lo:hi], 9), L.scalar(tol))
        L.report(bad)
        L.output_checked(out, nonfinite, (hi - lo, 4))

    return _elementwise(device, m.dtype, len(m), 9, body, check, [(0, 4)])[0]


def slerp_grid(device, q0, q1, t, check=False):
    """out[n, m] = slerp(q0[n], q1[n], t[m]): one launch (per chunk of rows), one lane per
    pair and block of times (8; 1 for small grids, whose cost is the trace: see
    kernels.grid_shape): the pair's normalization, hemisphere and angle once per
    lane, then only the weights per output (kernels.slerp_grid_block),
    written to (N, M rounded up to whole blocks, 4) and, unless M is a multiple of the
    block, copied without the padding.
    M enters as an array, so it is not baked into the trace.
    """
    K = _kernels()
    n_pairs, m_times = len(q0), len(t)
    dtype = q0.dtype
    if n_pairs == 0 or m_times == 0:
        return np.empty((n_pairs, m_times, 4), dtype)
    size, blocks = K.grid_shape(n_pairs, m_times)  # times per lane, lanes per pair
    step = _MAX_ENTRIES // 4 - size  # times per launch at most (padded: whole blocks)
    rows = max(1, _MAX_ENTRIES // (4 * (m_times + size)))
    if m_times > step:  # M alone too large: split the times too
        parts = [slerp_grid(device, q0, q1, t[c:c + step], check) for c in range(0, m_times, step)]
        return _concat(parts, axis=1)
    results = []
    padded = blocks * size  # times per pair in the kernel's output, M rounded up
    # Structural: times all in [0, 1] (checked on the host, M values) leave the sincos
    # fallback for extrapolation out of the kernel (8 copies of it to trace per call).
    extrapolate = K.extrapolates(t)
    with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
        for lo in range(0, n_pairs, rows):
            hi = min(n_pairs, lo + rows)
            pairs = hi - lo
            L = _Launch(device, dtype, pairs * blocks, check)  # one lane per (pair, block of times)
            pair, block = K.grid_indices(L.idx, blocks)
            out, bad = K.slerp_grid_block(L.load(q0[lo:hi], 4, pair), L.load(q1[lo:hi], 4, pair), L.array(t),
                                          m_times, block, extrapolate, size)
            L.report(bad, index=pair)
            L.output(out, (pairs, padded, 4))
            out = L.finish(offset=lo)[0]
            if padded != m_times:  # drop the padding times (a copy)
                out = np.ascontiguousarray(out[:, :m_times]) if isinstance(out, np.ndarray) else out[:, :m_times]
            results.append(out)
    return results[0] if len(results) == 1 else _concat(results)
