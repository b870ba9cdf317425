"""The public pose functions and the rotation-vector, angle, mean and sign helpers.

A pose is a pair of arrays: a quaternion ``q`` (..., 4) (x, y, z, w) and a
position ``p`` (..., 3), meaning the rigid transform ``T = [[R(q), p], [0, 0,
0, 1]]`` that maps x to ``R(q) x + p`` (active, column vectors, as everywhere
in quatpose).  Every function that takes a quaternion normalizes it first and
raises ValueError naming the argument and the index of a zero or non-finite
one (``check=False``: NaN there); positions are data, not checked.  The kernel
ops are single ``_call``s of :mod:`quatpose._api` (their specs are in
:mod:`quatpose.ops`); :func:`mean` and :func:`unflip` are host NumPy.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from . import _convert
from . import _native
from . import _validation as v
from ._api import _batch_of, _call, _from_rotation_matrix, _grid, _grid_times, _with_conventions, normalize

# --------------------------------------------------------------------------- rigid-transform algebra


@_with_conventions
def pose_multiply(qa: Any, pa: Any, qb: Any, pb: Any, *, backend: str = "auto",
                  check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The composition ``T_a T_b`` (``T_b`` applied first): ``(q̂a ⊗ q̂b, R(q̂a) pb + pa)``.

    ``qa``, ``qb`` (..., 4), ``pa``, ``pb`` (..., 3), broadcasting; returns ``(q, p)``.
    """
    return _call("pose_multiply", backend, check, qa=qa, pa=pa, qb=qb, pb=pb)


@_with_conventions
def pose_inverse(q: Any, p: Any, *, backend: str = "auto", check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The inverse transform ``T⁻¹``: ``(conj(q̂), −R(q̂)ᵀ p)``."""
    return _call("pose_inverse", backend, check, q=q, p=p)


@_with_conventions
def relative_pose(qa: Any, pa: Any, qb: Any, pb: Any, *, backend: str = "auto",
                  check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``T_a⁻¹ T_b``, the pose b in a's frame: ``(conj(q̂a) ⊗ q̂b, R(q̂a)ᵀ (pb − pa))``."""
    return _call("relative_pose", backend, check, qa=qa, pa=pa, qb=qb, pb=pb)


@_with_conventions
def transform_points(q: Any, p: Any, x: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """``R(q̂) x + p`` for points ``x`` (..., 3); ``q``, ``p`` and ``x`` broadcast like ``rotate``'s."""
    return _call("transform_points", backend, check, q=q, p=p, x=x)


# --------------------------------------------------------------------------- matrices and dual quaternions


@_with_conventions
def pose_to_matrix(q: Any, p: Any, *, scalar_first: bool = False, backend: str = "auto",
                   check: bool = True) -> np.ndarray:
    """Homogeneous transforms (..., 4, 4) ``[[R(q̂), p], [0, 0, 0, 1]]`` (``to_matrix4``'s kernel).

    ``scalar_first=True`` reads ``q`` as (w, x, y, z).
    """
    return _call("to_matrix4", backend, check, names={"translation": "p"},
                 q=_convert.quaternion_in("q", q, scalar_first), translation=p)


@_with_conventions
def pose_from_matrix(T: Any, *, orthonormalize: bool = False, scalar_first: bool = False, backend: str = "auto",
                     check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(q, p)`` of rigid transforms (..., 4, 4) or their top rows (..., 3, 4) (KITTI's [R | t]).

    The rotation block follows :func:`quatpose.from_matrix`'s rules (w >= 0,
    ``quatpose.ORTHONORMAL_TOL``, ``orthonormalize=``, and a 4×4 bottom row must
    be (0, 0, 0, 1)); errors name ``T``.  ``p`` is the last column (a copy).
    ``scalar_first=True`` returns ``q`` as (w, x, y, z).  Host arrays only.
    """
    _convert.require_host("pose_from_matrix", {"T": T})
    m = v.as_numeric_array("T", T)
    if m.ndim < 2 or m.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"Expected `T` to have shape (..., 4, 4) or (..., 3, 4), got {v._shape_str(m.shape)}.")
    if m.shape[-2] == 4:
        bad = ~np.all(np.abs(m[..., 3, :] - np.array([0, 0, 0, 1], m.dtype)) <= 1e-6, axis=-1).reshape(-1)
        if bad.any():
            raise ValueError(f"`T` is not a rigid transform at index {int(np.flatnonzero(bad)[0])}: "
                             "its bottom row must be (0, 0, 0, 1).")
    dtype = m.dtype if m.dtype.kind == "f" else np.dtype(np.float64)
    q = _from_rotation_matrix(m[..., :3, :3], "T", orthonormalize, backend, check)
    return _convert.quaternion_out(q, scalar_first), np.ascontiguousarray(m[..., :3, 3], dtype=dtype)


@_with_conventions
def to_dual_quaternion(q: Any, p: Any, *, scalar_first: bool = False, backend: str = "auto",
                       check: bool = True) -> np.ndarray:
    """Unit dual quaternions (..., 8) ``r + ε d`` of poses: ``r = q̂``, ``d = ½ (p, 0) ⊗ q̂``.

    The real part first, then the dual part, each (x, y, z, w); with
    ``scalar_first=True`` each (w, x, y, z), as pytransform3d stores them
    (``q`` is then read as (w, x, y, z) too).
    """
    if scalar_first:
        _convert.require_host("scalar_first=True", {"q": q, "p": p})
    dq = _call("to_dual_quaternion", backend, check, q=_convert.quaternion_in("q", q, scalar_first), p=p)
    return _convert.quaternion_out(dq, scalar_first, size=8)


@_with_conventions
def from_dual_quaternion(dq: Any, *, scalar_first: bool = False, backend: str = "auto",
                         check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(q, p)`` of dual quaternions (..., 8) ``r + ε d``: ``q = r̂``, ``p = 2 vec(d ⊗ conj(r)) / |r|²``.

    Any scale of ``r`` is accepted (it is the same pose); a zero or non-finite
    real part raises ValueError.  ``scalar_first=True``: both parts (w, x, y, z),
    and ``q`` is returned (w, x, y, z).
    """
    q, p = _call("from_dual_quaternion", backend, check, dq=_convert.quaternion_in("dq", dq, scalar_first, size=8))
    return _convert.quaternion_out(q, scalar_first), p


# --------------------------------------------------------------------------- screw interpolation


@_with_conventions
def sclerp(qa: Any, pa: Any, qb: Any, pb: Any, t: Any, *, backend: str = "auto",
           check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Screw linear interpolation ``T_a (T_a⁻¹ T_b)^t``: ``(q, p)`` at times ``t``.

    The constant-velocity screw motion from pose a to pose b: rotation at
    constant angular speed about one axis line and translation at constant
    speed along it (Kavan et al. 2008, ScLERP), along the shorter path (``qb``
    is taken on ``qa``'s hemisphere, as in ``slerp``).  Its rotation is
    ``slerp(qa, qb, t)``; its position is not the straight line of ``(1 − t) pa
    + t pb`` unless the rotation is pure translation.  ``t = 0`` gives exactly
    ``(q̂a, pa)``, ``t = 1`` exactly ``(±q̂b, pb)``; any real ``t`` extrapolates.

    Batch shapes broadcast with ``t``; poses of shape (N, 1, 4) / (N, 1, 3) with
    ``t`` of shape (M,) give (N, M, 4) and (N, M, 3), as one grid kernel.
    """
    native = _native.detect({"qa": qa, "pa": pa, "qb": qb, "pb": pb, "t": t})
    t_array = _grid_times(native, t, _batch_of((qa, 4), (pa, 3), (qb, 4), (pb, 3)))
    if t_array is None:
        return _call("sclerp", backend, check, qa=qa, pa=pa, qb=qb, pb=pb, t=t)
    return _grid("sclerp_grid", backend, check, native, t, t_array, qa=qa, pa=pa, qb=qb, pb=pb)


# --------------------------------------------------------------------------- rotation vectors and angles


@_with_conventions
def to_rotvec(q: Any, *, degrees: bool = False, scalar_first: bool = False, backend: str = "auto",
              check: bool = True) -> np.ndarray:
    """Rotation vectors (..., 3) ``θ u`` (the log map), θ in [0, π]; accurate at 0 and at π.

    ``degrees=True``: θ in degrees; ``scalar_first=True`` reads ``q`` as (w, x, y, z).
    """
    if degrees:
        _convert.require_host("degrees=True", {"q": q})
    out = _call("to_rotvec", backend, check, q=_convert.quaternion_in("q", q, scalar_first))
    return _convert.degrees_out(out, degrees)


@_with_conventions
def from_rotvec(rotvec: Any, *, degrees: bool = False, scalar_first: bool = False, backend: str = "auto",
                check: bool = True) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors (..., 3): angle ``|v|`` about ``v`` (the exp map).

    Not canonicalized: ``|v| > π`` gives ``w < 0`` (as SciPy).  Components beyond
    ``PARAMETER_LIMIT`` raise ValueError.  ``degrees=True``: ``|v|`` in degrees;
    ``scalar_first=True`` returns (w, x, y, z).
    """
    if scalar_first:
        _convert.require_host("scalar_first=True", {"rotvec": rotvec})
    out = _call("from_rotvec", backend, check, rotvec=_convert.radians_in("rotvec", rotvec, degrees))
    return _convert.quaternion_out(out, scalar_first)


@_with_conventions
def angle_between(a: Any, b: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """The geodesic angle (...) in [0, π] between rotations: the angle of ``a⁻¹ b`` (sign-blind).

    ``4·atan2(|â − b̂'|, |â + b̂'|)`` with ``b̂'`` on ``â``'s hemisphere: accurate
    for tiny angles, where ``2·acos(|â·b̂|)`` loses half the digits.
    """
    return _call("angle_between", backend, check, a=a, b=b)


@_with_conventions
def canonical(q: Any, *, backend: str = "auto") -> np.ndarray:
    """``±q`` with ``w > 0``; where ``w == 0``, the first nonzero of (x, y, z) positive (SciPy's
    ``as_quat(canonical=True)``).  The same rotation; no normalization, no check."""
    return _call("canonical", backend, q=q)


# --------------------------------------------------------------------------- host helpers


def _batch_axes(name: str, axis: Any, ndim: int) -> tuple[int, ...]:
    """``axis`` (None, an int or a tuple of ints, counted in the batch dimensions) as sorted non-negative axes."""
    if axis is None:
        return tuple(range(ndim))
    axes = (axis,) if isinstance(axis, (int, np.integer)) else tuple(axis)
    out = []
    for a in axes:
        if not isinstance(a, (int, np.integer)) or not -ndim <= a < ndim:
            raise ValueError(f"Expected `{name}` to be an axis of the batch shape ({ndim} dimensions), got {a!r}.")
        out.append(int(a) % ndim)
    if len(set(out)) != len(out):
        raise ValueError(f"Expected `{name}` to name each batch axis once, got {axis!r}.")
    return tuple(sorted(out))


@_with_conventions
def mean(q: Any, weights: Any = None, *, axis: Any = None, backend: str = "auto", check: bool = True) -> np.ndarray:
    """The weighted mean rotation of ``q`` (..., 4) over the batch axes ``axis`` (default: all).

    Markley, Cheng, Crassidis & Oshman, "Averaging quaternions", J. Guidance,
    Control, and Dynamics 30(4), 2007: the eigenvector of the largest
    eigenvalue of ``M = Σ w_i q̂_i q̂_iᵀ``, the rotation minimizing the weighted
    sum of squared chordal distances; it is sign-blind (q and −q count the
    same), as SciPy's ``Rotation.mean``.  ``axis`` counts the batch dimensions
    ``q.shape[:-1]`` (an int or a tuple); the result has those removed, with
    ``w >= 0``.  ``weights`` broadcast to the batch shape, finite and >= 0, with
    a positive sum in every group.  The quaternions are normalized (and checked)
    on ``backend``; the 4×4 accumulation and the eigen-problems run in float64
    NumPy on the host.  Host arrays only.
    """
    _convert.require_host("mean", {"q": q, "weights": weights})
    qa = v.as_numeric_array("q", q)
    batch = v.check_trailing("q", qa, (4,))
    axes = _batch_axes("axis", axis, len(batch))
    dtype = v.compute_dtype([q], [qa])
    unit = np.asarray(normalize(qa.astype(dtype, copy=False), backend=backend, check=check), np.float64)
    if weights is None:
        w = np.ones(batch)
    else:
        wa = v.as_numeric_array("weights", weights)
        v.broadcast_batch([("q", batch), ("weights", wa.shape)])
        if wa.ndim > len(batch) or np.broadcast_shapes(batch, wa.shape) != batch:
            raise ValueError(f"Expected `weights` to broadcast to the batch shape {v._shape_str(batch)} of `q`, "
                             f"got {v._shape_str(wa.shape)}.")
        w = np.broadcast_to(wa.astype(np.float64), batch)
        bad = ~(np.isfinite(w) & (w >= 0))
        if bad.any():
            index = int(np.flatnonzero(bad.reshape(-1))[0])
            raise ValueError(f"`weights` must be finite and >= 0, got {w.reshape(-1)[index]} at index {index}.")
    kept = tuple(a for a in range(len(batch)) if a not in axes)
    order = kept + axes
    groups = tuple(batch[a] for a in kept)
    rows = unit.transpose(order + (len(batch),)).reshape(groups + (-1, 4))
    wr = w.transpose(order).reshape(groups + (-1,))
    total = wr.sum(axis=-1)
    if np.any(~(total > 0)):
        raise ValueError("`weights` sum to zero over the averaged axes (or `q` has no element there): "
                         "the mean is undefined.")
    accumulated = np.einsum("...k,...ki,...kj->...ij", wr, rows, rows)
    _, vectors = np.linalg.eigh(accumulated)
    best = vectors[..., :, -1]  # eigh sorts the eigenvalues in ascending order
    best = np.where(best[..., 3:] < 0, -best, best)
    return best.astype(dtype)


@_with_conventions
def unflip(q: Any, *, axis: int = -1) -> np.ndarray:
    """``q`` (..., 4) with signs flipped so that neighbours along the batch axis ``axis`` have
    ``q_k · q_{k−1} >= 0`` (sign continuity; the first element keeps its sign).

    The same rotations; what interpolating consecutive samples component-wise
    needs.  ``axis`` counts the batch dimensions ``q.shape[:-1]``.  Host NumPy;
    no normalization, no check (a NaN neighbour does not flip).
    """
    qa = v.as_numeric_array("q", q)
    batch = v.check_trailing("q", qa, (4,))
    (along,) = _batch_axes("axis", axis, len(batch)) if batch else (None,)
    if along is None or batch[along] < 2:
        return qa.copy()
    moved = np.moveaxis(qa, along, -2)
    flips = np.einsum("...i,...i->...", moved[..., 1:, :], moved[..., :-1, :]) < 0
    signs = np.cumprod(np.where(flips, -1, 1), axis=-1).astype(qa.dtype if qa.dtype.kind == "f" else np.float64)
    out = moved.astype(signs.dtype, copy=True)
    out[..., 1:, :] *= signs[..., None]
    return np.moveaxis(out, -2, along)
