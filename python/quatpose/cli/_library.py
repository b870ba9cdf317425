"""The parts of the library the commands call, imported on first use so that ``quatpose --help`` stays fast."""
from __future__ import annotations

from typing import Any

import numpy as np


def _registry():
    """The backend registry module, imported on first use to keep ``quatpose --help`` fast."""
    from .. import _backends

    return _backends


def _interpolation():
    from .. import interpolation

    return interpolation


def _backend_info(backend: str, dtype: Any, work: int) -> tuple[str, str]:
    """(name, device description) of the backend that runs ``work`` elements (ValueError if it cannot run)."""
    registry = _registry()

    module, device = registry.resolve(backend, np.dtype(dtype), max(1, int(work)))
    return getattr(module, "NAME", module.__name__.rsplit(".", 1)[-1]), module.describe(device)


def _check_backend_name(backend: str) -> None:
    registry = _registry()

    registry.split(backend)
