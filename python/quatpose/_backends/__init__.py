"""Backend registry: names, lazy import, device opening and ``backend="auto"``.

A backend string is ``"name"`` or ``"name:device"`` (``"warp:cuda:0"``,
``"drjit:llvm"``, ``"opencl:0:1"``).  Each name maps to one module that
implements the function table of :mod:`quatpose._backends._table`.  Modules are
imported and devices opened on first use only, and the outcome (the device, or
the reason it cannot run) is cached per process.
"""
from __future__ import annotations

import importlib
import threading
from types import ModuleType

import numpy as np

from ._table import BackendUnavailable, BadInput

__all__ = ["BackendUnavailable", "BadInput", "MODULES", "GPU_DEVICES", "AUTO_MIN_BATCH", "AUTO_ORDER", "auto_order", "resolve", "available", "unavailable", "split"]

MODULES: dict[str, str] = {
    "numpy": "quatpose.reference",
    "warp": "quatpose._backends.warp",
    "opencl": "quatpose._backends.opencl",
    "drjit": "quatpose._backends.drjit",
}
"""Backend name -> module implementing the function table."""

GPU_DEVICES: tuple[str, ...] = ("warp:cuda", "drjit:cuda")
"""GPU devices of backends that also run on the CPU: where such a backend runs but its GPU device does not,
:func:`unavailable` lists the device with the reason (Warp's own notice of a missing CUDA driver is not printed)."""

INSTALL_HINT: dict[str, str] = {
    "warp": "pip install warp-lang",
    "opencl": "pip install pyopencl, plus an OpenCL driver (apt-get install pocl-opencl-icd on Debian/Ubuntu)",
    "drjit": "pip install drjit (its LLVM backend also needs libLLVM: apt-get install libllvm15)",
}

AUTO_MIN_BATCH = 64
"""Below this many elements ``"auto"`` uses NumPy: a kernel launch costs more than the work."""

AUTO_ORDER: tuple[str, ...] = ("opencl", "drjit:llvm", "warp:cpu")
"""Backends ``"auto"`` tries for NumPy (host) data, fastest first as measured by bench/ on a
CPU host (bench/results/: OpenCL leads slerp, the slerp grid and multiply at every size from
10⁵ on; Dr.Jit leads the matrix conversions at 8·10⁶ by up to 1.6×, but pays a ~0.4 ms
trace per call; Warp's CPU kernels are scalar code, split over the cores by the backend, and
lead only rotate).  The CPU devices are named
explicitly: host data copied to a GPU and back for one memory-bound op is slower than running
on the CPU.  (OpenCL's default device is the first that builds, a GPU when one has an ICD;
QUATPOSE_OPENCL_DEVICE overrides it.)"""


def auto_order(batch_size: int) -> tuple[str, ...]:
    """The backends ``"auto"`` tries for ``batch_size`` elements, in order; empty means NumPy."""
    return () if batch_size < AUTO_MIN_BATCH else AUTO_ORDER


_lock = threading.Lock()
_opened: dict[tuple[str, str | None], tuple[ModuleType, object] | BackendUnavailable] = {}


def split(backend: str) -> tuple[str, str | None]:
    """``"warp:cuda:0"`` -> ``("warp", "cuda:0")``; checks the name."""
    if not isinstance(backend, str):
        raise TypeError(f"Expected `backend` to be a string such as 'auto' or 'warp:cpu', got {type(backend).__name__}.")
    name, _, spec = backend.partition(":")
    if name != "auto" and name not in MODULES:
        known = ", ".join(repr(n) for n in ("auto", *MODULES))
        raise ValueError(f"Unknown backend {backend!r}; expected one of {known}, optionally with ':device' (e.g. 'warp:cpu').")
    return name, (spec or None)


def _open(name: str, spec: str | None) -> tuple[ModuleType, object]:
    key = (name, spec)
    with _lock:
        if key not in _opened:
            try:
                module = importlib.import_module(MODULES[name])
            except ImportError as exc:
                if (exc.name or "").startswith("quatpose"):
                    raise  # our own module is broken: a bug, not a missing dependency
                outcome: tuple[ModuleType, object] | BackendUnavailable = BackendUnavailable(
                    f"cannot import it ({exc}); install it with: {INSTALL_HINT.get(name, 'pip install quatpose')}"
                )
            else:
                try:
                    outcome = (module, module.open_device(spec))
                except BackendUnavailable as exc:
                    outcome = exc
            _opened[key] = outcome
        outcome = _opened[key]
    if isinstance(outcome, BackendUnavailable):
        raise outcome
    return outcome


def resolve(backend: str, dtype: np.dtype, batch_size: int) -> tuple[ModuleType, object]:
    """The (module, device) that runs an op of ``batch_size`` elements in ``dtype``.

    ``"auto"``: the first of :func:`auto_order` that runs here and supports the
    dtype, else NumPy.
    An explicit backend that cannot run raises ``ValueError`` saying why.
    """
    name, spec = split(backend)
    if name == "auto":
        for candidate in auto_order(batch_size):
            try:
                module, device = _open(*split(candidate))
            except BackendUnavailable:
                continue
            if module.supports_dtype(device, dtype):
                return module, device
        return _open("numpy", None)
    try:
        module, device = _open(name, spec)
    except BackendUnavailable as exc:
        raise ValueError(f"Backend {backend!r} cannot run here: {exc}") from None
    if not module.supports_dtype(device, dtype):
        raise ValueError(
            f"Backend {backend!r} ({module.describe(device)}) does not support {np.dtype(dtype).name}; "
            "use float32 or another backend."
        )
    return module, device


def available() -> dict[str, str]:
    """Usable backends on their default device -> one line describing that device."""
    found = {}
    for name in MODULES:
        try:
            module, device = _open(name, None)
        except BackendUnavailable:
            continue
        found[name] = module.describe(device)
    return found


def unavailable() -> dict[str, str]:
    """Backends that cannot run on their default device, then the :data:`GPU_DEVICES` missing from backends
    that run -> the reason and the fix."""
    reasons = {}
    for backend in (*MODULES, *GPU_DEVICES):
        name, spec = split(backend)
        if name in reasons:
            continue  # the backend's own reason covers its devices
        try:
            _open(name, spec)
        except BackendUnavailable as exc:
            reasons[backend] = str(exc)
    return reasons
