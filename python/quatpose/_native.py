"""Native arrays: a framework's arrays in, the same kind out, on the same device.

Besides NumPy arrays the public functions take

* ``wp.array`` (scalar float dtypes, or vector / quaternion / matrix dtypes,
  read as their scalars): run on Warp on the array's device; results are
  ``wp.array`` there (Warp has no 0-d arrays: a shape-``()`` result comes back
  with shape ``(1,)``);
* ``pyopencl.array.Array``: run on OpenCL on the array's context, on its queue
  (the program is built once per context); results are allocated on that queue;
* Dr.Jit tensors (``drjit.llvm.TensorXf``, ``drjit.cuda.TensorXf64``, their
  ``.ad`` variants): run on Dr.Jit's LLVM or CUDA backend; results are tensors
  of the input's type;
* other DLPack producers (torch, CuPy, JAX): in host memory they are viewed as
  NumPy without a copy (``np.from_dlpack``), computed on the NumPy path, and the
  result is handed back zero-copy as the producer's kind (``torch.from_dlpack``);
  on a CUDA GPU they run through Warp (``wp.from_dlpack`` / back the same way).

No module here imports a framework: an array is recognized by its type's module
and ``sys.modules``.  All array arguments of one call must be of one framework
on one device, and only Python scalars and size-1 parameters (``t``, ``angle``)
are broadcast (made on the device); anything else raises ``ValueError``.  The
data stays on its device: the only transfers are the kernels' one-int bad-index
flag, one element when an error message quotes it, a size-1 parameter's value,
and parameter arrays (``t``, angles) that the device-side range check cannot
clear (Warp, which has sums but no min/max, clears ``sum(x²) <= limit²``;
OpenCL reads them whole when Mako, which PyOpenCL's reductions need, is
missing).
"""
from __future__ import annotations

import importlib
import math
import numbers
import sys
from typing import Any

import numpy as np

from . import _backends
from . import _validation as v


class Native:
    """The arrays of one framework on one device: how the public layer reads, makes and reshapes them.

    ``framework`` is the backend name they run on (``"warp"``, ``"opencl"``,
    ``"drjit"``; ``None`` for host DLPack producers, which take the NumPy path);
    ``where`` names framework and device in messages; ``host`` says the memory
    is host RAM, so another backend can run on a zero-copy NumPy view of it.
    Methods taking ``a`` get arrays after :meth:`adopt`, and the flat ones.
    """

    framework: str | None = None
    host = False

    def __init__(self, key: tuple, where: str):
        self.key, self.where = key, where
        self.claimed: set[str] = set()  # argument names holding this adapter's arrays

    # ---- recognition and the array's properties
    def adopt(self, name: str, value: Any) -> Any:
        """The argument as this adapter's working array (a view; DLPack producers are converted here)."""
        return value

    def owns(self, a: Any) -> bool:
        raise NotImplementedError

    def shape(self, a) -> tuple[int, ...]:
        return tuple(int(s) for s in a.shape)

    def dtype(self, a) -> np.dtype:
        raise NotImplementedError

    # ---- making arrays on the device
    def flatten(self, a, n: int, trailing: tuple[int, ...], dtype: np.dtype):
        """``a`` as a C-contiguous ``(n, *trailing)`` array of ``dtype`` on its device (a view when it is one)."""
        raise NotImplementedError

    def full(self, value: float, shape: tuple[int, ...], dtype: np.dtype):
        raise NotImplementedError

    def from_host(self, a: np.ndarray):
        """A NumPy array as this kind (zero-copy for host memory, one upload otherwise)."""
        raise NotImplementedError

    def reshape(self, out, shape: tuple[int, ...]):
        """A backend's flat result (or a NumPy one: empty batches, host fallback) as the caller's kind."""
        if isinstance(out, np.ndarray):
            out = self.from_host(np.ascontiguousarray(out).reshape(-1))
        return self.give_back(self._reshape(out, shape))

    def _reshape(self, out, shape):
        return out.reshape(shape)

    def give_back(self, out):
        return out

    # ---- reading back (error messages, parameter checks, host fallback)
    def read(self, a) -> np.ndarray:
        """The whole array in host memory (a view where it is host memory)."""
        raise NotImplementedError

    def element(self, flat, index: int) -> np.ndarray:
        """Row ``index`` of a flat array, fetched alone."""
        return self.read(flat[index:index + 1])[0]

    def within(self, flat, limit: float) -> bool:
        """Whether every entry is finite with ``|x| <= limit``, decided on the device where the framework can."""
        host = self.read(flat)
        return bool(np.all(np.abs(host) <= limit))

    # ---- backend choice
    def open(self, dtype: np.dtype):
        """(module, device) of the backend on the arrays' own device."""
        raise NotImplementedError

    def same_device(self, backend: str, spec: str, dtype: np.dtype) -> bool:
        return False

    def resolve(self, backend: str, dtype: np.dtype, n: int):
        """(module, device, on_host) for ``backend=``: ``"auto"`` and the arrays' own backend run where they are.

        Another framework's backend runs on zero-copy NumPy views when the memory
        is host RAM (``on_host``), as it would for NumPy input; otherwise, and for
        the arrays' framework on another device, ValueError: that would copy the
        data through the host.
        """
        name, spec = _backends.split(backend)
        own = name == self.framework and (spec is None or self.same_device(backend, spec, dtype))
        if name == "auto" or own:
            module, device = self.open(dtype)
            if not module.supports_dtype(device, dtype):
                raise ValueError(f"{module.describe(device)} (the device of these {self.where} arrays) does not support "
                                 f"{np.dtype(dtype).name}; use float32 arrays.")
            return module, device, False
        if self.host and name != self.framework:
            module, device = _backends.resolve(backend, dtype, n)
            return module, device, True
        raise ValueError(
            f"backend={backend!r} cannot run on {self.where} arrays without copying them through host memory; "
            f"use backend='auto' (it follows the arrays) or move the data to that device first."
        )

    def to_host(self, a) -> np.ndarray:
        return self.read(a)


class Elements:
    """``flat[index]`` of a native flat array as NumPy, fetching only that element (for the error messages)."""

    def __init__(self, native: Native, flat):
        self.native, self.flat = native, flat

    def __getitem__(self, index):
        return np.asarray(self.native.element(self.flat, int(index)))


class _Shape:
    """What ``_validation.check_trailing`` reads of an array: ``ndim`` and ``shape``."""

    def __init__(self, shape):
        self.shape, self.ndim = tuple(shape), len(shape)


# ------------------------------------------------------------------------------------ Warp


class _Warp(Native):
    framework = "warp"

    def __init__(self, device):
        super().__init__(("warp", str(device)), f"warp:{device}")
        self.wp = sys.modules["warp"]
        self.device = device
        self.host = bool(device.is_cpu)

    def adopt(self, name, value):
        scalar = getattr(value.dtype, "_wp_scalar_type_", None)
        return value.view(scalar) if scalar is not None and getattr(value.dtype, "_shape_", ()) else value

    def owns(self, a):
        return isinstance(a, self.wp.array)

    def dtype(self, a):
        return np.dtype(self.wp.dtype_to_numpy(a.dtype))

    def flatten(self, a, n, trailing, dtype):
        wp = self.wp
        a = a if a.is_contiguous else a.contiguous()
        flat = a.reshape((n, *trailing))
        if self.dtype(flat) != dtype:
            cast = wp.empty(flat.shape, dtype=wp.dtype_from_numpy(dtype), device=self.device)
            wp.utils.array_cast(flat, cast)
            flat = cast
        return flat

    def full(self, value, shape, dtype):
        return self.wp.full(shape, value, dtype=self.wp.dtype_from_numpy(dtype), device=self.device)

    def from_host(self, a):
        a = a.reshape(1) if a.ndim == 0 else a
        return self.wp.array(a, dtype=self.wp.dtype_from_numpy(a.dtype), device=self.device, copy=not self.host)

    def _reshape(self, out, shape):
        if len(shape) > 4:
            raise ValueError(f"the result would have shape {shape}, but Warp arrays have at most 4 dimensions; "
                             "pass fewer batch dimensions.")
        return out.reshape(shape or (1,))

    def read(self, a):
        return a.numpy()

    def within(self, flat, limit):
        # Warp has sums but no min/max: sum(x²) <= limit² (NaN fails it) clears typical
        # parameters with one scalar back; only what it cannot clear is read to the host.
        flat = flat.flatten()
        if self.wp.utils.array_inner(flat, flat) <= limit * limit:
            return True
        return super().within(flat, limit)

    def open(self, dtype):
        return _backends.resolve(f"warp:{self.device}", dtype, 1)

    def same_device(self, backend, spec, dtype):
        return ("cuda:0" if spec == "cuda" else spec) == str(self.device)


class _DLPackCuda(_Warp):
    """A DLPack producer's CUDA arrays (torch, CuPy, JAX), computed through Warp and handed back as that kind."""

    def __init__(self, device, kind: str, from_dlpack):
        super().__init__(device)
        self.key = (kind, str(device))
        self.where = f"{kind}:{device}"
        self.from_dlpack = from_dlpack

    def adopt(self, name, value):
        return super().adopt(name, self.wp.from_dlpack(value))

    def give_back(self, out):
        return self.from_dlpack(out)

    def reshape(self, out, shape):
        back = super().reshape(out, shape)
        return back if shape else back.reshape(shape)  # the producer has 0-d arrays, Warp has not


# ------------------------------------------------------------------------------------ OpenCL


class _OpenCL(Native):
    framework = "opencl"

    def __init__(self, array):
        context = array.context
        self.cl_device = array.queue.device if array.queue is not None else context.devices[0]
        super().__init__(("opencl", context.int_ptr, self.cl_device.int_ptr),
                         f"opencl:{self.cl_device.name.strip()} (context {context.int_ptr:#x})")
        self.cla = sys.modules["pyopencl.array"]
        self.context = context
        self.queue = array.queue
        self._device = None

    def owns(self, a):
        return isinstance(a, self.cla.Array)

    def dtype(self, a):
        return np.dtype(a.dtype)

    def _queue(self):
        return self.queue if self.queue is not None else self.open(np.dtype(np.float32))[1].queue

    def flatten(self, a, n, trailing, dtype):
        if not a.flags.c_contiguous:
            raise ValueError(f"a non-contiguous pyopencl array (shape {a.shape}, strides {a.strides}) cannot be read "
                             "in place; pass a C-contiguous one.")
        if a.queue is None:
            a = a.with_queue(self._queue())
        if a.offset:  # kernels take whole buffers
            a = a.copy()
        flat = a.reshape((n, *trailing))
        return flat if flat.dtype == dtype else flat.astype(dtype)

    def full(self, value, shape, dtype):
        out = self.cla.empty(self._queue(), shape, dtype)
        out.fill(dtype.type(value))
        return out

    def from_host(self, a):
        return self.cla.to_device(self._queue(), np.ascontiguousarray(a))

    def read(self, a):
        return a.get()

    def within(self, flat, limit):
        ok = abs(flat) <= limit  # 1 where fine (NaN compares false), computed on the device
        try:
            return bool(self.cla.min(ok).get())
        except ImportError:  # PyOpenCL's reductions need Mako: read the parameter to the host instead
            return super().within(flat, limit)

    def open(self, dtype):
        if self._device is None:
            module = importlib.import_module(_backends.MODULES["opencl"])
            try:
                self._device = module.device_for(self.context, self.cl_device)
                self._device.program(np.float32)
            except module.BuildError as exc:
                raise ValueError(f"quatpose's OpenCL program does not build for {self.where}: {exc}") from None
        return importlib.import_module(_backends.MODULES["opencl"]), self._device

    def same_device(self, backend, spec, dtype):
        _, device = _backends.resolve(backend, dtype, 1)
        return device.device.int_ptr == self.cl_device.int_ptr


# ------------------------------------------------------------------------------------ Dr.Jit


class _DrJit(Native):
    framework = "drjit"

    def __init__(self, tensor, kind: str):
        super().__init__(("drjit", kind), f"drjit:{kind}")
        self.dr = sys.modules["drjit"]
        self.kind = kind
        self.host = kind == "llvm"
        self.module = importlib.import_module(f"drjit.{kind}")  # the plain (non-AD) variant the backend uses
        self.out_module = sys.modules[type(tensor).__module__]  # results: the input's variant (AD or not)
        from ._backends.drjit import Rows

        self.Rows = Rows

    def owns(self, a):
        return self.dr.is_tensor_v(a) or isinstance(a, self.Rows)

    def dtype(self, a):
        name = str(self.dr.type_v(a)).rpartition(".")[2].lower()  # VarType.Float32 -> float32
        try:
            return np.dtype({"bool": "bool"}.get(name, name))
        except TypeError:
            return np.dtype(object)

    def _float(self, dtype):
        return self.module.Float64 if dtype == np.float64 else self.module.Float

    def flatten(self, a, n, trailing, dtype):
        return self.Rows(self._float(dtype)(a.array), (n, *trailing), dtype)

    def full(self, value, shape, dtype):
        return self.Rows(self.dr.full(self._float(dtype), value, math.prod(shape)), shape, dtype)

    def from_host(self, a):
        return self.Rows(self._float(a.dtype)(np.ascontiguousarray(a).reshape(-1)), a.shape, a.dtype)

    def _reshape(self, out, shape):
        if isinstance(out, self.Rows):
            flat = out.values(self._float(out.dtype), self.module.UInt32)
            out_dtype = out.dtype
        else:
            flat, out_dtype = out.array, self.dtype(out)
        tensor = getattr(self.out_module, "TensorXf64" if out_dtype == np.float64 else "TensorXf")
        return tensor(flat, shape)

    def read(self, a):
        if isinstance(a, self.Rows):
            return a.values(self._float(a.dtype), self.module.UInt32).numpy().reshape(a.shape)
        return a.numpy()

    def element(self, flat, index):
        width = math.prod(flat.shape[1:])
        at = self.dr.arange(self.module.UInt32, width) + (flat.start + index) * width
        return self.dr.gather(self._float(flat.dtype), flat.flat, at).numpy().reshape(flat.shape[1:])

    def within(self, flat, limit):
        return bool(self.dr.all(self.dr.abs(flat.values(self._float(flat.dtype), self.module.UInt32)) <= limit))

    def open(self, dtype):
        return _backends.resolve(f"drjit:{self.kind}", dtype, 1)

    def same_device(self, backend, spec, dtype):
        return spec.strip().lower() == self.kind


# ------------------------------------------------------------------------------------ DLPack, host memory


class _DLPackHost(Native):
    """A DLPack producer's arrays in host memory: NumPy views in, the producer's kind out, both zero-copy."""

    host = True

    def __init__(self, kind: str, from_dlpack):
        super().__init__((kind, "cpu"), f"{kind}:cpu")
        self.from_dlpack = from_dlpack

    def adopt(self, name, value):
        try:
            return np.from_dlpack(value)
        except (BufferError, RuntimeError, TypeError, ValueError) as exc:
            raise TypeError(f"Expected `{name}` to be an array of real numbers NumPy can view, got a {self.where} "
                            f"array: {exc}") from None

    def owns(self, a):
        return isinstance(a, np.ndarray)

    def read(self, a):
        return a

    def from_host(self, a):
        return self.from_dlpack(a if a.flags.c_contiguous else a.copy())  # (np.ascontiguousarray makes 0-d 1-d)

    def reshape(self, out, shape):
        return self.from_host(out.reshape(shape))


# ------------------------------------------------------------------------------------ recognition

_PLAIN = (int, float, bool, complex, str, list, tuple, type(None))
_HOST_TYPES = frozenset((np.ndarray, np.float64, np.float32, *_PLAIN))


def _producer_from_dlpack(root: str):
    """The DLPack producer's ``from_dlpack`` (torch.from_dlpack, cupy.from_dlpack, jax.dlpack.from_dlpack)."""
    for path in ((root,), (root, "dlpack"), ("jax", "dlpack") if root == "jaxlib" else (root, "numpy")):
        obj = sys.modules.get(path[0])
        for attr in path[1:]:
            obj = getattr(obj, attr, None)
        fn = getattr(obj, "from_dlpack", None)
        if callable(fn):
            return fn
    return None


def _dlpack_adapter(value, root: str) -> Native | None:
    from_dlpack = _producer_from_dlpack(root)
    if from_dlpack is None:
        return None  # nothing to hand a result back through: the NumPy path decides
    try:
        kind, index = (int(x) for x in value.__dlpack_device__())
    except Exception:  # noqa: BLE001 - an odd object: let np.asarray decide
        return None
    if kind == 1:  # kDLCPU
        return _DLPackHost(root, from_dlpack)
    if kind == 2:  # kDLCUDA
        try:
            _, device = _backends.resolve(f"warp:cuda:{index}", np.dtype(np.float32), 1)
        except ValueError as exc:
            raise ValueError(
                f"a {root} array on cuda:{index} runs through Warp's CUDA backend, which cannot run here ({exc}); "
                f"copy it to the host first (e.g. `x.cpu()`), or install warp-lang with CUDA support."
            ) from None
        return _DLPackCuda(device.device, root, from_dlpack)
    raise ValueError(f"a {root} array on DLPack device type {kind} (index {index}) cannot be read: quatpose runs "
                     "host memory and CUDA GPUs; copy it to the host first.")


def adapter_of(value: Any) -> Native | None:
    """The adapter for a native array, or None for NumPy, Python values and anything else."""
    cls = type(value)
    if cls in _PLAIN or isinstance(value, (np.ndarray, np.generic)):
        return None
    root = cls.__module__.partition(".")[0]
    if root == "warp":
        wp = sys.modules.get("warp")
        return _Warp(value.device) if wp is not None and isinstance(value, wp.array) else None
    if root == "pyopencl":
        cla = sys.modules.get("pyopencl.array")
        return _OpenCL(value) if cla is not None and isinstance(value, cla.Array) else None
    if root == "drjit":
        dr = sys.modules["drjit"]
        if not dr.is_tensor_v(value):
            return None  # flat Dr.Jit arrays: read as NumPy, as before
        backend = dr.backend_v(value)
        kind = {dr.JitBackend.LLVM: "llvm", dr.JitBackend.CUDA: "cuda"}.get(backend)
        return _DrJit(value, kind) if kind is not None else None
    if hasattr(cls, "__dlpack__") and hasattr(cls, "__dlpack_device__"):
        return _dlpack_adapter(value, root)
    return None


def _is_scalar(value: Any) -> bool:
    return isinstance(value, (numbers.Number, np.generic)) or (isinstance(value, np.ndarray) and value.ndim == 0)


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return "a NumPy array (host memory)"
    return f"a {type(value).__name__} (host memory)"


def detect(values: dict[str, Any]) -> Native | None:
    """The adapter of the native arrays among ``values``, or None when there are none (the NumPy path).

    All arrays must belong to one framework and device; besides them only
    Python scalars (and None) are allowed.  Otherwise ValueError naming where
    each argument lives.
    """
    for value in values.values():  # the common case first: NumPy arrays and Python values only
        if type(value) not in _HOST_TYPES:
            break
    else:
        return None
    native = first = None
    plain = []
    for name, value in values.items():
        adapter = adapter_of(value)
        if adapter is None:
            plain.append(name)
        elif native is None:
            native, first = adapter, name
            native.claimed.add(name)
        elif adapter.key == native.key:
            native.claimed.add(name)
        else:
            raise ValueError(f"`{name}` is a {adapter.where} array but `{first}` is a {native.where} array; all arrays "
                             "of one call must be of one framework on one device: move them there first.")
    if native is None:
        return None
    for name in plain:
        value = values[name]
        if value is not None and not _is_scalar(value):
            raise ValueError(f"`{name}` is {_describe(value)} but `{first}` is a {native.where} array; all arrays of "
                             f"one call must be of one framework on one device: pass `{name}` as a {native.where} "
                             "array too.")
    return native


def prepare(native: Native, geometry: dict[str, tuple[Any, tuple[int, ...]]], params: dict[str, Any],
            bounded: tuple[str, ...], dtype: np.dtype | None = None):
    """``_api._prepare`` for device arrays: ``(dtype, batch, flat, bad parameters)``, all on the device.

    Same shape and dtype messages as the NumPy path; the batch is not broadcast
    except for parameters (``params``) of size 1.  Bounded parameters found bad
    are listed as on the NumPy path (host copies, for the message) and their
    device values set to NaN, so with ``check=False`` the kernels give NaN there.
    ``dtype`` overrides the compute dtype (slerp's grid times follow the quaternions).
    """
    trailing = {name: shape for name, (_, shape) in geometry.items()}
    trailing.update({name: () for name in params})
    values = {name: val for name, (val, _) in geometry.items()}
    values.update(params)
    arrays, shapes, decided = {}, {}, []
    for name, value in values.items():
        if name in native.claimed:
            arrays[name] = native.adopt(name, value)
            shapes[name] = native.shape(arrays[name])
            kind = v.check_real_dtype(name, native.dtype(arrays[name]))
            if kind.kind == "f" and name in geometry:
                decided.append(kind)
        else:  # a Python scalar
            arrays[name] = v.as_numeric_array(name, value)
            shapes[name] = arrays[name].shape
    if dtype is None:
        dtype = np.result_type(*decided) if decided else np.dtype(np.float64)
    batches = {name: v.check_trailing(name, _Shape(shapes[name]), trailing[name]) for name in values}
    batch = v.broadcast_batch(list(batches.items()))
    n = math.prod(batch)
    for name, b in batches.items():
        if b != batch and not (name in params and math.prod(b) == 1):
            raise ValueError(f"`{name}` has batch shape {v._shape_str(b)} but the batch is {v._shape_str(batch)}; "
                             f"{native.where} arrays are not broadcast (only Python scalars and size-1 parameters "
                             f"are): broadcast `{name}` on its device first.")
    flat = {}
    for name, array in arrays.items():
        shape = (n, *trailing[name])
        if isinstance(array, np.ndarray):  # a Python scalar, made on the device
            flat[name] = native.full(float(array), shape, dtype)
        elif math.prod(batches[name]) != n:  # a size-1 parameter: its one value, then as a Python scalar
            arrays[name] = np.asarray(native.element(native.flatten(array, 1, trailing[name], dtype), 0))
            flat[name] = native.full(float(arrays[name]), shape, dtype)
        else:
            flat[name] = native.flatten(array, n, trailing[name], dtype)
    bad = []
    for name in bounded:
        limit = v.PARAMETER_LIMIT[dtype]
        if isinstance(arrays[name], np.ndarray):  # a scalar: checked here, before it is filled in
            host = arrays[name]
        elif n == 0 or native.within(flat[name], limit):
            continue
        else:
            host = native.read(flat[name])
        mask = v.parameter_mask(host, limit, len(trailing[name]))
        if mask is None:
            continue
        mask = np.broadcast_to(mask, (n,)) if mask.ndim == 0 else mask.reshape(-1)
        view = np.broadcast_to(host if host.ndim == 0 else host.reshape(batch + trailing[name]), batch + trailing[name])
        bad.append((name, mask, view))
        rows = np.where(mask.reshape((n,) + (1,) * len(trailing[name])), np.nan, view.reshape((n, *trailing[name])))
        flat[name] = native.from_host(rows.astype(dtype))
    return dtype, batch, flat, bad
