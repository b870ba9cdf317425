"""The function table every backend module implements (one entry per op of :mod:`quatpose.ops`).

The public layer (``quatpose._api``) validates, broadcasts, flattens and casts the
arguments, then calls one of these functions on a backend module.  A backend
therefore only ever sees:

* C-contiguous NumPy arrays of one floating dtype (``float32`` or ``float64``),
  with a flat batch axis first: quaternions ``(N, 4)``, vectors ``(N, 3)``,
  matrices ``(N, 3, 3)``, scalars per element ``(N,)``;
* ``device``: the object its own ``open_device`` returned;
* ``check``: when true the backend detects bad elements (zero-norm or non-finite
  quaternions, and the op-specific cases listed per function) *inside* its
  kernel and raises :class:`BadInput` with the smallest bad flat index.  When
  false it must not look: bad elements simply come out as NaN.

and must return freshly allocated NumPy arrays of the same dtype.  Conventions
are those of the whole package: quaternions ``(x, y, z, w)`` (scalar last),
Hamilton product, active rotations of column vectors
(``to_matrix(q) @ v == rotate(q, v)``), radians.

Besides the ops, a backend module defines:

* ``NAME``: the backend's name as used in ``backend=`` (``"warp"``).
* ``open_device(spec: str | None) -> device``: ``spec`` is the part after the
  colon of ``backend="name:spec"`` (``None`` for the backend's default).  It
  raises :class:`BackendUnavailable` with the reason and the fix when the
  backend cannot run here.  Results are cached by the registry, not here.
* ``describe(device) -> str``: one line naming the device (``"PoCL 3.1, Intel
  Xeon (cpu), fp64"``).
* ``supports_dtype(device, dtype) -> bool`` (:func:`float32_and_float64` for a
  backend that always has both).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import ops as _spec

OPS: tuple[str, ...] = tuple(_spec.OPS)
"""Names of the ops, in the order the docs list them; each op's arguments, outputs and checks are
described once in :mod:`quatpose.ops`."""

BACKEND_ATTRIBUTES: tuple[str, ...] = ("NAME", "open_device", "describe", "supports_dtype")


def float32_and_float64(device, dtype) -> bool:
    """``supports_dtype`` of a backend that computes in both dtypes on every device."""
    return np.dtype(dtype) in (np.dtype(np.float32), np.dtype(np.float64))


class BackendUnavailable(RuntimeError):
    """A backend cannot run here; the message says why and how to fix it."""


class BadInput(Exception):
    """Raised by a backend op with ``check=True`` when an element is invalid.

    ``index`` is the smallest flat batch index of a bad element (for
    ``slerp_grid``, the pair index ``n``).  The public layer turns this into a
    ``ValueError`` that names the argument and the problem.
    """

    def __init__(self, index: int):
        super().__init__(index)
        self.index = int(index)


class EulerAxes(NamedTuple):
    """An Euler sequence as the index form every backend's kernels take.

    ``axes``: the axis indices as written (x=0, y=1, z=2); ``extrinsic``: the
    sequence was lowercase.  ``i, j, k, parity, symmetric`` are the form of
    Bernardes & Viollet (2022) that ``to_euler`` uses: the axes in extrinsic
    order (an intrinsic sequence reversed), ``k`` replaced by the remaining axis
    for a proper Euler sequence (``i == k``), and ``parity`` = (i−j)(j−k)(k−i)/2
    = ±1 the sign of the permutation (i, j, k).
    """

    axes: tuple[int, int, int]
    extrinsic: bool
    i: int
    j: int
    k: int
    parity: int
    symmetric: bool


def euler_axes(seq: str) -> EulerAxes:
    """The index form of a sequence already validated by the public layer ("xyz", "ZXZ", ...)."""
    axes = tuple("xyz".index(c) for c in seq.lower())
    extrinsic = seq.islower()
    i, j, k = axes if extrinsic else axes[::-1]
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    parity = (i - j) * (j - k) * (k - i) // 2
    return EulerAxes(axes, extrinsic, i, j, k, parity, symmetric)
