"""Helpers shared by the test files: the backends and dtypes under test, and how a missing backend is skipped.

A backend that cannot run here is skipped with the reason; under CI (``CI`` set
in the environment) it fails instead, because CI installs everything the
kernel backends need and a silent skip would hide a broken install.  GPU
devices (``gpu=True``) are skipped when missing, CI included (it has none),
except under ``QUATPOSE_TEST_GPU=1`` (``bash run.sh gpu``), where the
conformance suite runs on the CUDA devices instead (:data:`GPU_TARGETS`) and a
missing one fails.

Every test file skips through these helpers (:func:`backend_or_skip` for a
backend, a device or a backend's dtype; :func:`runnable_kernel_backends` where a
test uses all the backends at once) instead of probing the registry itself.

The hypothesis profiles are defined here (:data:`HYPOTHESIS_PROFILES`,
:func:`hypothesis_profile`) and loaded by conftest.py.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

import quatpose
from quatpose import _backends as registry

KERNEL_BACKENDS = ("warp", "opencl", "drjit")
ALL_BACKENDS = ("numpy",) + KERNEL_BACKENDS
DTYPES = (np.float32, np.float64)
REQUIRE_ALL = bool(os.environ.get("CI"))
REQUIRE_GPU = bool(os.environ.get("QUATPOSE_TEST_GPU"))

DEFAULT_TARGETS = (*KERNEL_BACKENDS, "opencl:layout=gpu")
"""Each kernel backend on its default device, and OpenCL in the GPU layout (one element per
work-item, copied buffers; on PoCL where there is no GPU)."""
GPU_TARGETS = ("warp:cuda", "drjit:cuda", "opencl:nvidia")
"""The CUDA devices of each backend."""
TARGETS = GPU_TARGETS if REQUIRE_GPU else DEFAULT_TARGETS
"""What the conformance and contract suites run on (the GPU targets under QUATPOSE_TEST_GPU=1)."""


def target_id(backend: str, dtype) -> str:
    """The test id of a target: ``opencl-float32``, ``opencl-gpu-layout-float64``, ``warp-cuda-float32``."""
    return f"{backend.replace(':', '-').replace('layout=gpu', 'gpu-layout')}-{np.dtype(dtype).name}"

_HYPOTHESIS_DEFAULTS = settings.get_profile("default")  # not whatever profile hypothesis loaded on import
HYPOTHESIS_PROFILES = {
    "ci": settings(_HYPOTHESIS_DEFAULTS, max_examples=50, derandomize=True, database=None, print_blob=True),
    "dev": settings(_HYPOTHESIS_DEFAULTS, max_examples=50),
    "soak": settings(_HYPOTHESIS_DEFAULTS, max_examples=300),
}
"""Hypothesis profile name -> settings (conftest.py's docstring says what each is for)."""


def hypothesis_profile(environ) -> str:
    """The profile a run uses: QUATPOSE_HYPOTHESIS_PROFILE, else HYPOTHESIS_PROFILE, else ``ci`` under CI, else ``dev``."""
    name = (environ.get("QUATPOSE_HYPOTHESIS_PROFILE") or environ.get("HYPOTHESIS_PROFILE")
            or ("ci" if environ.get("CI") else "dev"))
    if name not in HYPOTHESIS_PROFILES:
        raise pytest.UsageError(f"Expected QUATPOSE_HYPOTHESIS_PROFILE (or HYPOTHESIS_PROFILE) to be one of "
                                f"{', '.join(map(repr, HYPOTHESIS_PROFILES))}, got {name!r}.")
    return name


def _cannot_run(message: str, gpu: bool = False):
    """Skip with ``message``, or fail under CI (unless the missing piece is a GPU) and, for a GPU,
    under QUATPOSE_TEST_GPU."""
    if (REQUIRE_ALL and not gpu) or (REQUIRE_GPU and gpu):
        pytest.fail(message)
    pytest.skip(message)


def supported_dtypes(name: str) -> list[np.dtype]:
    """The dtypes (of float32, float64) that ``name`` (a backend that runs here) supports."""
    module, device = registry.resolve(name, np.dtype(np.float32), 1)
    return [np.dtype(d) for d in DTYPES if module.supports_dtype(device, np.dtype(d))]


def backend_or_skip(name: str, dtype=None, *, gpu: bool = False) -> str:
    """Return ``name`` if it runs here (with ``dtype``), else skip (or fail under CI) with the reason.

    ``name`` is a backend (``"warp"``: its default device) or a backend with a
    device (``"warp:cpu"``, ``"drjit:llvm"``, ``"warp:cuda:0"``); pass ``gpu=True``
    for a GPU device, which is skipped when missing even under CI.  A dtype the
    backend's device does not support is always skipped (a property of the device,
    not a broken install).
    """
    if ":" in name:
        try:
            registry.resolve(name, np.dtype(np.float32), 1)
        except ValueError as exc:
            _cannot_run(str(exc), gpu)
    else:
        reasons = quatpose.backends_unavailable()
        if name in reasons:
            _cannot_run(f"backend {name!r} cannot run here: {reasons[name]}", gpu)
    if dtype is not None and np.dtype(dtype) not in supported_dtypes(name):
        module, device = registry.resolve(name, np.dtype(np.float32), 1)
        pytest.skip(f"{module.describe(device)} does not support {np.dtype(dtype).name}")
    return name


def runnable_kernel_backends() -> list[str]:
    """The kernel backends that run here, in KERNEL_BACKENDS order.

    For tests that use every backend at once: outside CI the missing ones are
    left out; under CI a missing one fails the test (with every reason).
    """
    reasons = quatpose.backends_unavailable()
    missing = {b: reasons[b] for b in KERNEL_BACKENDS if b in reasons}
    if missing and REQUIRE_ALL:
        pytest.fail("; ".join(f"backend {b!r} cannot run here: {why}" for b, why in missing.items()))
    return [b for b in KERNEL_BACKENDS if b not in missing]
