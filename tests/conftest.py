"""pytest fixtures: the kernel backends × dtypes every conformance test runs on (helpers in support.py)."""
from __future__ import annotations

import numpy as np
import pytest

from support import ALL_BACKENDS, DTYPES, KERNEL_BACKENDS, backend_or_skip


@pytest.fixture(params=[(b, d) for b in KERNEL_BACKENDS for d in DTYPES],
                ids=[f"{b}-{np.dtype(d).name}" for b in KERNEL_BACKENDS for d in DTYPES])
def target(request) -> tuple[str, np.dtype]:
    """(backend, dtype) for the conformance suite, ids like ``opencl-float32``."""
    name, dtype = request.param
    return backend_or_skip(name, dtype), np.dtype(dtype)


@pytest.fixture(params=KERNEL_BACKENDS)
def kernel_backend(request) -> str:
    return backend_or_skip(request.param)


@pytest.fixture(params=ALL_BACKENDS)
def any_backend(request) -> str:
    return backend_or_skip(request.param)
