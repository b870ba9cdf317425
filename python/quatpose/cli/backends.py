"""``quatpose backends``: what can run here (backends, devices, versions)."""
from __future__ import annotations

import contextlib

import numpy as np

from ._console import _one_line, _out
from ._library import _backend_info, _registry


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
