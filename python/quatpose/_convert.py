"""Conversions at the boundary to the outside world: degrees and scalar-first quaternions.

The kernels speak radians and (x, y, z, w) only.  ``degrees=True`` (where SciPy
has it: Euler angles, axis-angle, rotation vectors) and ``scalar_first=True``
(where SciPy's ``from_quat``/``as_quat`` have it: the functions that convert
between quaternions and the other representations) are applied here on the
host, before the op reads its inputs and after it returns its outputs, so they
cost one elementwise pass and never reach a backend.  Native arrays (Warp,
PyOpenCL, Dr.Jit, DLPack tensors) are refused with these options: they would
have to be converted on their device.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from . import _native
from . import _validation as v

_FIRST_TO_LAST = {4: [1, 2, 3, 0], 8: [1, 2, 3, 0, 5, 6, 7, 4]}
"""(w, x, y, z) -> (x, y, z, w): the index order that reads a scalar-first quaternion (each half of a
dual quaternion) scalar last."""

_LAST_TO_FIRST = {4: [3, 0, 1, 2], 8: [3, 0, 1, 2, 7, 4, 5, 6]}


def require_host(what: str, values: dict[str, Any]) -> None:
    """ValueError unless every one of ``values`` is host data (NumPy or Python): ``what`` runs there."""
    if _native.detect(values) is not None:
        names = ", ".join(f"`{name}`" for name in values)
        raise ValueError(f"{what} runs on the host (NumPy): pass {names} as NumPy arrays, or convert native arrays "
                         "on their device first.")


def _reordered(name: str, value: Any, order: list[int]) -> Any:
    array = v.as_numeric_array(name, value)
    v.check_trailing(name, array, (len(order),))
    out = array[..., order]
    return out if hasattr(value, "dtype") else out.tolist()  # lists stay "weak" for the dtype rule


def quaternion_in(name: str, value: Any, scalar_first: bool, size: int = 4) -> Any:
    """The (x, y, z, w) form of an input given as (w, x, y, z) when ``scalar_first`` (else as it is)."""
    if not scalar_first:
        return value
    require_host("scalar_first=True", {name: value})
    return _reordered(name, value, _FIRST_TO_LAST[size])


def quaternion_out(out: np.ndarray, scalar_first: bool, size: int = 4) -> np.ndarray:
    """A result in (x, y, z, w) order returned as (w, x, y, z) when ``scalar_first``."""
    return np.ascontiguousarray(out[..., _LAST_TO_FIRST[size]]) if scalar_first else out


def radians_in(name: str, value: Any, degrees: bool) -> Any:
    """An angle input in radians (converted from degrees when ``degrees``; the dtype is kept)."""
    if not degrees:
        return value
    require_host("degrees=True", {name: value})
    array = v.as_numeric_array(name, value)
    out = np.deg2rad(array) if array.dtype.kind == "f" else np.deg2rad(array.astype(np.float64))
    return out if hasattr(value, "dtype") else out.tolist()


def degrees_out(out: np.ndarray, degrees: bool) -> np.ndarray:
    """An angle result in degrees when ``degrees`` (the dtype is kept)."""
    return np.rad2deg(out) if degrees else out
