"""The parts of the library the commands call, imported on first use so that ``quatpose --help`` stays fast."""
from __future__ import annotations

from typing import Any

import numpy as np


def _registry():
    """The backend registry module."""
    from .. import _backends

    return _backends


def _interpolation():
    """The interpolation module."""
    from .. import interpolation

    return interpolation


def _backend_info(backend: str, dtype: Any, work: int) -> tuple[str, str]:
    """(name, device description) of the backend that runs ``work`` elements (ValueError if it cannot run)."""
    module, device = _registry().resolve(backend, np.dtype(dtype), max(1, int(work)))
    return getattr(module, "NAME", module.__name__.rsplit(".", 1)[-1]), module.describe(device)


def _check_backend_name(backend: str) -> None:
    """ValueError unless the name in ``backend`` is a known backend (its device is checked when it is resolved)."""
    _registry().split(backend)
