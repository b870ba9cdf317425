"""The OpenCL C backend (backend name ``"opencl"``), through PyOpenCL.

One OpenCL C source, ``quatpose/kernels/opencl/quatpose.cl`` (with ``quat.h``),
is built once per (device, dtype) with ``-D REAL=float|double``, ``-D VW=n``, the
slerp kernels' blocks per work-item (:class:`_Blocks`) and ``-I <kernel folder>``,
and every op of :mod:`quatpose._backends._table` is one kernel of it.  ``VW`` is the number of batch elements a work-item handles: the
device's native vector width on CPUs (16 floats or 8 doubles with AVX-512: the
kernels are written over OpenCL vectors, since PoCL's work-group vectorizer
cannot widen code its early SLP pass has already partly vectorized), 1 on GPUs.

Devices: ``open_device(spec)`` with ``spec`` ``"P:D"`` (platform and device
indices, as ``clinfo -l`` lists them) or a case-insensitive substring of the
platform or device name, optionally followed by ``",layout=gpu"`` (or that
option alone, for the default device); ``None`` reads ``QUATPOSE_OPENCL_DEVICE``
(same forms) and otherwise takes the first device, GPUs before CPUs, on which a
test build of the real program succeeds.  Devices whose build fails are skipped
and the reason kept for the error message (the pip wheel's bundled PoCL, for
one, fails every build on some CPUs with ``unknown target CPU 'generic'``).

Layouts: GPUs get the *GPU layout*: ``VW=1``, work-groups of 256 work-items,
and the inputs copied in and the result copied out.  CPUs get the vector width
above, PoCL-sized work-groups and zero-copy buffers: the NumPy inputs are
wrapped in ``USE_HOST_PTR`` buffers and the kernel writes straight into the
NumPy result (the buffer is mapped once after the launch so the result is
visible as OpenCL requires).  ``layout=gpu`` gives a CPU device the GPU layout,
so that the GPU path (the scalar kernels, the range rounded up past the batch,
the copies) runs where no GPU is: the conformance suite runs it on PoCL
(``backend="opencl:layout=gpu"``).  The maps, copies and
the bad-index read are enqueued without blocking and waited for by one
``finish``.  Large NumPy results come from :mod:`._pool`, which recycles the
memory of results the caller has dropped: in a VM the first touch of fresh
pages costs about as much as the slerp kernel itself.
``pyopencl.array.Array`` inputs (native arrays, see :mod:`quatpose._native`)
are used in place: the kernel runs on their queue, in the program built for
their context (:func:`device_for`), and writes into arrays allocated on that
queue, which are returned; only the bad-index flag is read back.
Launches on one device are serialized by a lock (a ``pyopencl.Kernel`` is reused
across calls and its ``set_args`` is not thread-safe).
"""
from __future__ import annotations

import contextlib
import importlib.resources
import math
import os
import re
import tempfile
import threading
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pyopencl as cl
import pyopencl.array as cla

from . import _pool
from ..ops import Op, function_table, kernel_scalars
from ._table import OPS, BackendUnavailable, BadInput

__all__ = ["NAME", "open_device", "describe", "supports_dtype", "BuildError", "OpenCLDevice", *OPS]

NAME = "opencl"

ENV_DEVICE = "QUATPOSE_OPENCL_DEVICE"
"""Environment variable naming the default device: ``"P:D"`` or a name substring (``,layout=gpu`` allowed)."""

GPU_LAYOUT = "layout=gpu"
"""The device option that gives any device the GPU layout (see the module docstring)."""

INSTALL_FIX = (
    "install Debian's pocl-opencl-icd (apt-get install pocl-opencl-icd) or your GPU vendor's OpenCL ICD"
)

_INT_MAX = np.iinfo(np.int32).max
_mf = cl.mem_flags


class BuildError(RuntimeError):
    """The OpenCL program did not build; the message holds the options and the build log."""

    def __init__(self, message: str, options: list[str], log: str):
        super().__init__(message)
        self.options = list(options)
        self.log = log


# --------------------------------------------------------------------------------------
# kernel source

_kernel_files = contextlib.ExitStack()  # keeps an extracted copy alive when installed as a zip
_kernel_dir_path: str | None = None
_source_lock = threading.Lock()


def kernel_dir() -> str:
    """The folder holding ``quatpose.cl`` and ``quat.h`` (package data of ``quatpose.kernels``)."""
    global _kernel_dir_path
    with _source_lock:
        if _kernel_dir_path is None:
            resource = importlib.resources.files("quatpose.kernels") / "opencl"
            try:
                _kernel_dir_path = str(_kernel_files.enter_context(importlib.resources.as_file(resource)))
            except (TypeError, NotImplementedError, OSError):  # a zipped package on Python < 3.12
                folder = _kernel_files.enter_context(tempfile.TemporaryDirectory(prefix="quatpose-opencl-"))
                for name in ("quatpose.cl", "quat.h"):
                    with open(os.path.join(folder, name), "w", encoding="utf-8") as f:
                        f.write((resource / name).read_text(encoding="utf-8"))
                _kernel_dir_path = folder
        return _kernel_dir_path


def kernel_source() -> str:
    with open(os.path.join(kernel_dir(), "quatpose.cl"), encoding="utf-8") as f:
        return f.read()


def _build_program(context: cl.Context, device: cl.Device, source: str, options: list[str]) -> cl.Program:
    """Build ``source`` for ``device``; a failure raises :class:`BuildError` with the log.

    (Module-level so that tests can simulate a platform whose builds fail.)
    """
    program = cl.Program(context, source)
    try:
        return program.build(options=options, devices=[device])
    except cl.Error as exc:
        try:
            log = program.get_build_info(device, cl.program_build_info.LOG) or ""
        except cl.Error:
            log = ""
        log = log.strip() or str(exc).strip()
        raise BuildError(
            f"building quatpose.cl for {device.name!r} failed with options {' '.join(options)!r}:\n{log}",
            options,
            log,
        ) from None


class _Blocks(NamedTuple):
    """Work per work-item of the slerp kernels, stated only here: the program is built with
    :meth:`options` and the launches size their ranges by the same values."""

    slerp: int  # QP_SLERP_CHUNK: blocks of VW pairs of qp_slerp (32 x 16 floats: 8 KiB streams)
    grid_times: int  # QP_SLERP_BLOCKS: blocks of VW times of qp_slerp_grid
    grid_groups: int  # QP_GRID_GROUPS: groups of VW pairs of qp_slerp_grid (VW > 1 only)

    def options(self) -> list[str]:
        names = ("QP_SLERP_CHUNK", "QP_SLERP_BLOCKS", "QP_GRID_GROUPS")
        return [o for name, value in zip(names, self) for o in ("-D", f"{name}={value}")]


def _blocks(vw: int) -> _Blocks:
    """The blocks of a program built with ``VW=vw`` (one each on GPUs)."""
    return _Blocks(32, 2, 8) if vw > 1 else _Blocks(1, 1, 1)


def program_options(dtype, vw: int, *, correctly_rounded_divide_sqrt: bool) -> list[str]:
    """The options quatpose.cl is built with for ``dtype`` and ``VW=vw``, but for ``-I`` the kernel folder
    (``correctly_rounded_divide_sqrt``: the device reports it for float, so the build asks for it)."""
    real = "double" if np.dtype(dtype) == np.float64 else "float"
    options = ["-D", f"REAL={real}", "-D", f"VW={vw}", *_blocks(vw).options()]
    if real == "float":
        options.append("-cl-single-precision-constant")  # unsuffixed literals are float
    if correctly_rounded_divide_sqrt:
        options.append("-cl-fp32-correctly-rounded-divide-sqrt")
    return options


# --------------------------------------------------------------------------------------
# devices


def _type_name(device: cl.Device) -> str:
    t = device.type
    for flag, name in ((cl.device_type.GPU, "gpu"), (cl.device_type.CPU, "cpu"), (cl.device_type.ACCELERATOR, "accelerator")):
        if t & flag:
            return name
    return "other"


def _has_fp64(device: cl.Device) -> bool:
    return "cl_khr_fp64" in device.extensions.split()


class OpenCLDevice:
    """One OpenCL device with its context, queue, lock, and program / kernel caches."""

    def __init__(self, platform_index: int, device_index: int, platform: cl.Platform, device: cl.Device,
                 gpu_layout: bool = False, context: cl.Context | None = None):
        self.platform_index = platform_index
        self.device_index = device_index
        self.platform = platform
        self.device = device
        self.context = cl.Context([device]) if context is None else context
        self.queue = cl.CommandQueue(self.context, device)
        self.lock = threading.RLock()
        self.is_cpu = bool(device.type & cl.device_type.CPU)
        self.fp64 = _has_fp64(device)
        # every device but a CPU has the GPU layout (a CPU when asked, see GPU_LAYOUT)
        self.gpu_layout = gpu_layout or not self.is_cpu
        # CPU layout: zero-copy host buffers; GPU layout: copy in and out
        self.zero_copy = not self.gpu_layout
        self._programs: dict[np.dtype, cl.Program] = {}
        self._kernels: dict[tuple[np.dtype, str], cl.Kernel] = {}
        self.builds = 0  # number of programs built (tests check the cache)
        self.skipped: list[str] = []  # devices open_device tried before this one, and why they failed

    # ---- build configuration
    def vector_width(self, dtype) -> int:
        """Batch elements per work-item: the native SIMD width on CPUs, 1 in the GPU layout."""
        if self.gpu_layout:
            return 1
        if np.dtype(dtype) == np.float64:
            native = self.device.native_vector_width_double or self.device.preferred_vector_width_double
        else:
            native = self.device.native_vector_width_float or self.device.preferred_vector_width_float
        for width in (16, 8, 4):
            if native >= width:
                return width
        return 1

    def build_options(self, dtype) -> list[str]:
        folder = kernel_dir()
        rounded = bool(self.device.single_fp_config & cl.device_fp_config.CORRECTLY_ROUNDED_DIVIDE_SQRT)
        return [*program_options(dtype, self.vector_width(dtype), correctly_rounded_divide_sqrt=rounded),
                "-I", f'"{folder}"' if any(c.isspace() for c in folder) else folder]

    def program(self, dtype) -> cl.Program:
        dtype = np.dtype(dtype)
        with self.lock:
            program = self._programs.get(dtype)
            if program is None:
                if dtype == np.float64 and not self.fp64:
                    raise TypeError(f"{describe(self)} has no cl_khr_fp64: float64 is not supported")
                program = _build_program(self.context, self.device, kernel_source(), self.build_options(dtype))
                self._programs[dtype] = program
                self.builds += 1
            return program

    def kernel(self, dtype, name: str) -> cl.Kernel:
        key = (np.dtype(dtype), name)
        with self.lock:
            kernel = self._kernels.get(key)
            if kernel is None:
                kernel = cl.Kernel(self.program(dtype), name)
                self._kernels[key] = kernel
            return kernel

    # ---- launch geometry
    def local_size(self, items: int, kernel: cl.Kernel | None = None) -> int:
        """Work-items per group for a launch of ``items`` work-items.

        CPU layout: 16 work-items (each VW elements wide; measured best for slerp with PoCL
        on 2 AVX-512 cores, 4 and 64 are slower), fewer (4, then 1) when that would leave
        fewer than 4 groups per compute unit.  Only these three sizes, since PoCL compiles
        a kernel once per local size.  GPU layout: 256, capped by the kernel's limit.
        """
        if not self.gpu_layout:
            units = max(1, int(self.device.max_compute_units))
            for size in (16, 4):
                if items >= size * 4 * units:
                    return size
            return 1
        limit = int(self.device.max_work_group_size)
        if kernel is not None:
            limit = min(limit, int(kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, self.device)))
        size = 1
        while size * 2 <= min(256, limit):
            size *= 2
        return size

    # ---- memory
    def input_buffer(self, array: np.ndarray) -> cl.Buffer:
        if self.zero_copy:
            try:
                return cl.Buffer(self.context, _mf.READ_ONLY | _mf.USE_HOST_PTR, hostbuf=array)
            except (ValueError, TypeError, cl.Error):  # read-only NumPy array, odd alignment: copy
                pass
        return cl.Buffer(self.context, _mf.READ_ONLY | _mf.COPY_HOST_PTR, hostbuf=array)

    def output_buffer(self, array: np.ndarray) -> cl.Buffer:
        if self.zero_copy:
            return cl.Buffer(self.context, _mf.WRITE_ONLY | _mf.USE_HOST_PTR, hostbuf=array)
        return cl.Buffer(self.context, _mf.WRITE_ONLY, size=array.nbytes)

    def fetch_start(self, array: np.ndarray, buffer: cl.Buffer):
        """Enqueue :meth:`fetch` without waiting; call the returned function after ``queue.finish()``."""
        if self.zero_copy:
            mapped, _ = cl.enqueue_map_buffer(self.queue, buffer, cl.map_flags.READ, 0, array.shape, array.dtype,
                                              is_blocking=False)

            def done():
                if mapped.__array_interface__["data"][0] != array.__array_interface__["data"][0]:
                    np.copyto(array, mapped)
                mapped.base.release(self.queue)

            return done
        cl.enqueue_copy(self.queue, array, buffer, is_blocking=False)
        return lambda: None

    def __repr__(self) -> str:
        return f"<OpenCLDevice {self.platform_index}:{self.device_index} {describe(self)}>"


def _enumerate() -> tuple[list[tuple[int, int, cl.Platform, cl.Device]], list[str]]:
    """All (platform index, device index, platform, device), and problems met listing them."""
    problems: list[str] = []
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        return [], [f"no OpenCL platform found ({str(exc).strip()})"]
    found = []
    for p_index, platform in enumerate(platforms):
        try:
            devices = platform.get_devices()
        except cl.Error as exc:
            problems.append(f"platform {p_index} {platform.name!r}: no devices ({str(exc).strip()})")
            continue
        for d_index, device in enumerate(devices):
            found.append((p_index, d_index, platform, device))
    if not platforms:
        problems.append("no OpenCL platform found")
    return found, problems


def _preference(entry) -> int:
    device = entry[3]
    if device.type & cl.device_type.GPU:
        return 0
    if device.type & cl.device_type.CPU:
        return 1
    return 2


def _label(entry) -> str:
    p_index, d_index, platform, device = entry
    return f"{p_index}:{d_index} {platform.name.strip()} / {device.name.strip()} ({_type_name(device)})"


def _short(reason: str, limit: int = 300) -> str:
    lines = [line.strip() for line in reason.strip().splitlines() if line.strip()]
    text = " | ".join(lines[:4])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _select(spec: str, found):
    m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", spec)
    if m:
        p, d = int(m.group(1)), int(m.group(2))
        return [e for e in found if e[0] == p and e[1] == d]
    needle = spec.strip().lower()
    return [e for e in found if needle in e[3].name.lower() or needle in e[2].name.lower()]


def _split_spec(spec: str, origin: str) -> tuple[str | None, bool]:
    """``"0:1,layout=gpu"`` -> ``("0:1", True)``: the device selector (None: the default) and the layout option."""
    selector, *options = (part.strip() for part in spec.split(","))
    if selector == GPU_LAYOUT:
        selector, options = "", [selector, *options]
    unknown = [option for option in options if option != GPU_LAYOUT]
    if unknown:
        raise BackendUnavailable(
            f"unknown OpenCL device option {unknown[0]!r} in {spec!r} (from {origin}); the one option is "
            f"{GPU_LAYOUT!r}, as in 'opencl:0:0,{GPU_LAYOUT}' or 'opencl:{GPU_LAYOUT}'"
        )
    return selector or None, bool(options)


def open_device(spec: str | None = None) -> OpenCLDevice:
    """Open an OpenCL device (see the module docstring for ``spec``).

    Raises :class:`BackendUnavailable` saying what was tried and how to fix it.
    """
    origin = "spec"
    if spec is None:
        env = os.environ.get(ENV_DEVICE, "").strip()
        if env:
            spec, origin = env, f"${ENV_DEVICE}"
    gpu_layout = False
    if spec is not None:
        spec, gpu_layout = _split_spec(spec, origin)
    found, problems = _enumerate()
    if spec is not None:
        candidates = _select(spec, found)
        if not candidates:
            listed = "; ".join(_label(e) for e in found) or "none"
            raise BackendUnavailable(
                f"no OpenCL device matches {spec!r} (from {origin}; use 'P:D' indices or a name substring); "
                f"devices here: {listed}" + (f"; {'; '.join(problems)}" if problems else "")
            )
    else:
        candidates = sorted(found, key=_preference)  # stable: GPUs, then CPUs, then the rest
    tried = []
    for entry in candidates:
        p_index, d_index, platform, device = entry
        try:
            opened = OpenCLDevice(p_index, d_index, platform, device, gpu_layout=gpu_layout)
            opened.program(np.float32)  # the test build: the real program
            opened.skipped = tried
            return opened
        except BuildError as exc:
            tried.append(f"{_label(entry)}: build failed: {_short(exc.log)}")
        except cl.Error as exc:
            tried.append(f"{_label(entry)}: {_short(str(exc))}")
    what = "; ".join(tried + problems) or "no OpenCL device found"
    where = f" matching {spec!r} (from {origin})" if spec is not None else ""
    raise BackendUnavailable(f"no usable OpenCL device{where}: {what}; {INSTALL_FIX}")


_by_context: dict[tuple[int, int], OpenCLDevice] = {}
_by_context_lock = threading.Lock()


def device_for(context: cl.Context, device: cl.Device) -> OpenCLDevice:
    """The :class:`OpenCLDevice` for ``device`` in a context the caller made (its arrays live there).

    Programs and kernels are built in that context on first use and cached like
    those of :func:`open_device`'s devices (the context is kept alive with them).
    """
    key = (context.int_ptr, device.int_ptr)
    with _by_context_lock:
        opened = _by_context.get(key)
        if opened is None:
            entry = next((e for e in _enumerate()[0] if e[3].int_ptr == device.int_ptr), None)
            p_index, d_index = (entry[0], entry[1]) if entry else (-1, -1)
            opened = _by_context[key] = OpenCLDevice(p_index, d_index, device.platform, device, context=context)
        return opened


def describe(device: OpenCLDevice) -> str:
    version = device.platform.version.split(",")[0].split()
    version = " ".join(version)
    kind = _type_name(device.device) + (", GPU layout" if device.is_cpu and device.gpu_layout else "")
    return (
        f"{device.platform.name.strip()} ({version}), {device.device.name.strip()} "
        f"({kind}), fp64 {'yes' if device.fp64 else 'no'}"
    )


def supports_dtype(device: OpenCLDevice, dtype) -> bool:
    dtype = np.dtype(dtype)
    if dtype == np.float32:
        return True
    if dtype == np.float64:
        return device.fp64
    return False


# --------------------------------------------------------------------------------------
# launching


@dataclass
class _In:
    array: np.ndarray


@dataclass
class _Out:
    array: np.ndarray


def _launch(device: OpenCLDevice, name: str, dtype: np.dtype, args: list, *, work: int, check: bool | None = None,
            grid: tuple[tuple[int, ...], tuple[int, ...]] | None = None, blocks: int = 1) -> None:
    """Run kernel ``name`` over ``work`` elements (``blocks`` vector blocks per work-item).

    ``args`` are the kernel arguments in order, ``_In(array)`` / ``_Out(array)`` for
    buffers (outputs are written into their arrays) and NumPy scalars otherwise;
    ``check`` is None for kernels without the (bad, check) pair, else appends them and
    raises :class:`BadInput` with the smallest bad index.  With ``pyopencl.array.Array``
    arguments it runs on their queue, on their buffers, and does not wait for the kernel.
    """
    native = [a.array for a in args if isinstance(a, (_In, _Out)) and isinstance(a.array, cla.Array)]
    queue = (native[0].queue or device.queue) if native else device.queue
    with device.lock:
        kernel = device.kernel(dtype, name)
        cl_args, outputs, buffers = [], [], []
        for arg in args:
            if native and isinstance(arg, (_In, _Out)):
                cl_args.append(arg.array.data)
            elif isinstance(arg, _In):
                buf = device.input_buffer(arg.array)
                buffers.append(buf)
                cl_args.append(buf)
            elif isinstance(arg, _Out):
                buf = device.output_buffer(arg.array)
                buffers.append(buf)
                outputs.append((arg.array, buf))
                cl_args.append(buf)
            else:
                cl_args.append(arg)
        flag = flag_buf = None
        if check is not None:
            flag = np.array([_INT_MAX], dtype=np.int32)
            flag_buf = cl.Buffer(device.context, _mf.READ_WRITE | _mf.COPY_HOST_PTR, hostbuf=flag)
            buffers.append(flag_buf)
            cl_args += [flag_buf, np.int32(1 if check else 0)]
        if grid is None:
            items = -(-work // (device.vector_width(dtype) * blocks))
            local = device.local_size(items, kernel)
            grid = ((-(-items // local) * local,), (local,))
        kernel(queue, grid[0], grid[1], *cl_args)
        # the results (maps / copies) and the flag are enqueued without blocking and waited
        # for with one finish: one synchronization per call
        pending = [device.fetch_start(array, buf) for array, buf in outputs]
        if check:
            cl.enqueue_copy(queue, flag, flag_buf, is_blocking=False)
        if check or not native:  # (native arrays without check: the kernel is not waited for)
            queue.finish()
        for done in pending:
            done()
        for buf in buffers:
            buf.release()
    if check and flag[0] != _INT_MAX:
        raise BadInput(int(flag[0]))


def _n(x: np.ndarray) -> np.int64:
    return np.int64(len(x))


def _empty(like, shape: tuple[int, ...]):
    """A new array of ``like``'s kind: NumPy (large ones recycled, :mod:`._pool`), or a
    ``pyopencl.array.Array`` on ``like``'s queue."""
    if isinstance(like, np.ndarray):
        return _pool.empty(shape, like.dtype)
    return cla.empty(like.queue, shape, like.dtype)


def _run(device, op: Op, args: tuple, check: bool | None):
    """The generic launch of the function table: kernel ``qp_<op>(n, *scalars, *inputs, *outputs[, bad, check])``,
    for a grid op ``qp_<op>(n, m, *inputs, *outputs, bad, check)`` over the n·m outputs (m: the shared times)."""
    arrays = [a for a, arg in zip(args, op.args) if arg.is_array]
    options = {arg.name: a for a, arg in zip(args, op.args) if not arg.is_array}
    x = arrays[0]
    rows = (len(x), len(arrays[-1])) if op.grid else (len(x),)
    outs = [_empty(x, (*rows, *shape)) for shape in op.outputs]
    if math.prod(rows):
        scalars = [np.int32(v) for v in kernel_scalars(op, options)]
        # pairwise slerp is the one kernel that runs several vector blocks per work-item (host-set -D option)
        blocks = _blocks(device.vector_width(x.dtype)).slerp if op.name == "slerp" else 1
        head = [np.int64(r) for r in rows]
        _launch(device, "qp_" + op.name, x.dtype, [*head, *scalars, *(_In(a) for a in arrays), *(_Out(o) for o in outs)],
                work=math.prod(rows), check=check, blocks=blocks)
    return outs[0] if len(outs) == 1 else tuple(outs)


# from_matrix (its tolerance follows the matrix) and the slerp grid (its own launch shape) are written out.
globals().update(function_table(_run, [name for name in OPS if name not in ("from_matrix", "slerp_grid")]))


def from_matrix(device, m, tol, check=False):
    out = _empty(m, (len(m), 4))
    if len(m):
        args = [_n(m), _In(m), m.dtype.type(tol), _Out(out)]
        _launch(device, "qp_from_matrix", m.dtype, args, work=len(m), check=bool(check))
    return out


def slerp_grid(device, q0, q1, t, check=False):
    n, m = len(q0), len(t)
    out = _empty(q0, (n, m, 4))
    if n and m:
        vw = device.vector_width(q0.dtype)
        grid = None  # VW == 1: one output per work-item, _launch's range over the n * m outputs
        if vw > 1:
            per_item = _blocks(vw)
            blocks = -(-m // (vw * per_item.grid_times))  # time super-blocks
            groups = -(-n // (vw * per_item.grid_groups))  # runs of groups of vw pairs (one pair per lane)
            if blocks >= 8:
                grid = ((-(-blocks // 8) * 8, groups), (8, 1))
            else:
                grid = ((blocks, groups), (1, 1))  # (1, 4) and (1, 8) measured no faster
        args = [np.int64(n), np.int64(m), _In(q0), _In(q1), _In(t), _Out(out)]
        _launch(device, "qp_slerp_grid", q0.dtype, args, work=n * m, check=bool(check), grid=grid)
    return out
