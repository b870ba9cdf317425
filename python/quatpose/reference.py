"""The NumPy reference backend (backend name ``"numpy"``): the oracle every kernel is checked against.

Every function of :data:`quatpose._backends._table.OPS` is implemented here with
the table's signature, as plain vectorized NumPy over the flat batch axis.  The
code is written for clarity and float64 accuracy, not for speed, and shares
nothing with the kernels:

* Inputs are ``float32`` or ``float64`` arrays (already validated for shape and
  dtype by :mod:`quatpose._api`).  Everything is computed in float64; the result
  is rounded once to the input's dtype (float32 in -> float32 out).
* ``check=True``: the bad elements are found with one vectorized mask and
  :class:`BadInput` is raised with the smallest bad flat index.
  ``check=False``: every component of a bad element's output is NaN (no
  exception, no ``RuntimeWarning``: all arithmetic runs under ``np.errstate``).
* What is "bad" follows the table: a quaternion that is zero or has a non-finite
  component (for every op that normalizes), a zero or non-finite axis and a
  non-finite angle (``from_axis_angle``), non-finite angles (``from_euler``),
  and for ``from_matrix`` a non-finite matrix, ``max |mᵀm − I| > tol`` or
  ``det(m) <= 0``.  Interpolation parameters ``t`` and translations are not
  checked: a non-finite one just propagates into the output.

Conventions (those of the whole package): quaternions are ``(x, y, z, w)``,
scalar last; Hamilton product; active rotations of column vectors,
``to_matrix(q) @ v == rotate(q, v)``; ``multiply(a, b)`` as a rotation applies
``b`` first, then ``a``; radians.

Besides the ops the module has two host-only helpers that are not table ops:
:func:`random` (uniform on SO(3)) and :func:`identity`.
"""
from __future__ import annotations

import functools

import numpy as np

from ._backends._table import OPS, BackendUnavailable, BadInput, euler_axes, float32_and_float64

__all__ = [
    "NAME",
    "open_device",
    "describe",
    "supports_dtype",
    *OPS,
    "random",
    "identity",
]

NAME = "numpy"

BATCH_LIMIT = 1 << 16
"""The reference computes in float64 with many temporaries per element, so the public layer feeds it
at most this many output elements per call (bounded memory: docs/errors.md)."""

_PI = np.pi
_TWO_PI = 2.0 * np.pi  # exact double 2 * fl(pi)
_HALF_PI = 0.5 * np.pi

#: Below this |x| sinc(x) = sin(x)/x uses the series 1 - x²/6 + x⁴/120 (truncation
#: error x⁶/5040 < 2e-22 relative; the reference always computes in float64).
_SINC_SERIES_BELOW = 1e-3


# --------------------------------------------------------------------------------------
# backend protocol


def open_device(spec: str | None):
    """The reference runs on the host only: ``spec`` must be ``None`` or ``"cpu"``."""
    if spec is None or spec == "cpu":
        return None
    raise BackendUnavailable(
        f"the NumPy reference backend runs on the host only; got device {spec!r}, use 'numpy' or 'numpy:cpu'"
    )


def describe(device) -> str:
    return f"NumPy {np.__version__} on the host (float64 reference)"


supports_dtype = float32_and_float64


# --------------------------------------------------------------------------------------
# helpers


def _quiet(fn):
    """Run ``fn`` with all floating-point warnings silenced (bad input gives NaN, not spam)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


def _f64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _out(x: np.ndarray, dtype) -> np.ndarray:
    """Round the float64 result once to the input dtype, as a fresh C-contiguous array."""
    return np.ascontiguousarray(x, dtype=dtype)  # every op computes x afresh: never a view of an input


def _finite_rows(x: np.ndarray) -> np.ndarray:
    """(N,) True where every component of row n is finite."""
    return np.isfinite(x).reshape(len(x), int(np.prod(x.shape[1:]))).all(axis=1)  # (also for N = 0)


def _report(bad: np.ndarray, check: bool) -> None:
    """With ``check``, raise :class:`BadInput` with the smallest bad flat index."""
    if check and bad.any():
        raise BadInput(int(np.argmax(bad)))  # argmax of a bool mask = first True


def _nan_rows(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Set every component of the rows flagged in ``bad`` to NaN (in place) and return x."""
    if bad.any():
        x[bad] = np.nan
    return x


def _scaled(v: np.ndarray):
    """Max-abs scaling of the rows of ``v`` (N, k).

    Returns ``(m, u, bad)`` with m = max_i |v_i|, u = v / m (so max |u_i| = 1 and
    1 <= u·u <= k: neither overflow nor underflow in u·u, which is why the
    normalization survives 1e30 in float32 and subnormals), and bad = (m == 0) or
    any component non-finite.
    """
    m = np.max(np.abs(v), axis=1)
    bad = (m == 0) | ~_finite_rows(v)
    u = v / np.where(bad, 1.0, m)[:, None]
    return m, u, bad


def _unit(q: np.ndarray):
    """Robust normalization q̂ = u / sqrt(u·u) with u = q / max|q_i|; also returns the bad mask."""
    _, u, bad = _scaled(q)
    qhat = u / np.sqrt(np.sum(u * u, axis=1))[:, None]
    return _nan_rows(qhat, bad), bad


def _hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) xyzw arrays (docs/math.md)."""
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _rotation_matrix(qhat: np.ndarray) -> np.ndarray:
    """(N, 3, 3) matrix of unit quaternions (columns are the images of e_x, e_y, e_z).

    The diagonal uses the homogeneous form (w² + x²) − (y² + z²) (= 1 − 2(y² + z²)
    for a unit q): measured on 2e5 random inputs against an exact 80-bit matrix it
    errs by <= 6.4e-16, against 1.3e-15 for the 1 − 2(y² + z²) form.
    """
    x, y, z, w = (qhat[:, i] for i in range(4))
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, xz, yz = x * y, x * z, y * z
    xw, yw, zw = x * w, y * w, z * w
    m = np.empty((len(qhat), 3, 3))
    m[:, 0, 0] = (ww + xx) - (yy + zz)
    m[:, 0, 1] = 2.0 * (xy - zw)
    m[:, 0, 2] = 2.0 * (xz + yw)
    m[:, 1, 0] = 2.0 * (xy + zw)
    m[:, 1, 1] = (ww + yy) - (xx + zz)
    m[:, 1, 2] = 2.0 * (yz - xw)
    m[:, 2, 0] = 2.0 * (xz - yw)
    m[:, 2, 1] = 2.0 * (yz + xw)
    m[:, 2, 2] = (ww + zz) - (xx + yy)
    return m


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x)/x; the Taylor series 1 - x²/6 + x⁴/120 for |x| < 1e-3 (no 0/0 at x = 0)."""
    x2 = x * x
    series = 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    small = np.abs(x) < _SINC_SERIES_BELOW
    return np.where(small, series, np.sin(x) / np.where(small, 1.0, x))


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Map an angle in [-2π, 2π] to [-π, π].

    One subtraction of 2π, which is exact (Sterbenz: x and 2π are within a factor
    of 2 of each other for π < |x| <= 2π), so unlike SciPy's ``(x + π) % 2π − π``
    this adds no rounding and leaves angles already in range untouched.
    """
    return np.where(angle > _PI, angle - _TWO_PI, np.where(angle < -_PI, angle + _TWO_PI, angle))


# --------------------------------------------------------------------------------------
# algebra


@_quiet
def multiply(device, a, b):
    """Hamilton product a ⊗ b (xyzw); as rotations, b is applied first, then a."""
    return _out(_hamilton(_f64(a), _f64(b)), a.dtype)


@_quiet
def conjugate(device, q):
    """(-x, -y, -z, w)."""
    c = _f64(q).copy()
    c[:, :3] = -c[:, :3]
    return _out(c, q.dtype)


@_quiet
def inverse(device, q, check=False):
    """q⁻¹ = conj(q) / |q|², computed as conj(u) / (m (u·u)) with u = q / max|q_i| (no overflow in |q|²).

    Bad: zero or non-finite quaternion.
    """
    m, u, bad = _scaled(_f64(q))
    _report(bad, check)
    c = u.copy()
    c[:, :3] = -c[:, :3]
    inv = c / (m * np.sum(u * u, axis=1))[:, None]
    return _out(_nan_rows(inv, bad), q.dtype)


@_quiet
def norm(device, q):
    """|q| = m sqrt(u·u) with u = q / m, m = max|q_i| (no overflow or underflow).

    Zero -> 0; a NaN component -> NaN; otherwise an infinite component -> inf.
    """
    q64 = _f64(q)
    m, u, _ = _scaled(q64)
    n = m * np.sqrt(np.sum(u * u, axis=1))
    n = np.where(m == 0, 0.0, n)
    n = np.where(np.isinf(m), np.inf, n)
    n = np.where(np.isnan(q64).any(axis=1), np.nan, n)
    return _out(n, q.dtype)


@_quiet
def normalize(device, q, check=False):
    """q̂ = u / sqrt(u·u) with u = q / max|q_i| (robust normalization); sign unchanged.

    Bad: zero or non-finite quaternion.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    return _out(qhat, q.dtype)


@_quiet
def left_matrix(device, q):
    """L(a) (N, 4, 4) with L(a) @ b == multiply(a, b), xyzw order.

    Read off the Hamilton product (coefficients of bx, by, bz, bw):
        x = [ aw, -az,  ay,  ax] · b
        y = [ az,  aw, -ax,  ay] · b
        z = [-ay,  ax,  aw,  az] · b
        w = [-ax, -ay, -az,  aw] · b
    """
    a = _f64(q)
    x, y, z, w = (a[:, i] for i in range(4))
    rows = [
        [w, -z, y, x],
        [z, w, -x, y],
        [-y, x, w, z],
        [-x, -y, -z, w],
    ]
    return _out(np.stack([np.stack(r, axis=-1) for r in rows], axis=-2), q.dtype)


@_quiet
def right_matrix(device, q):
    """R(b) (N, 4, 4) with R(b) @ a == multiply(a, b), xyzw order.

    Read off the Hamilton product (coefficients of ax, ay, az, aw):
        x = [ bw,  bz, -by,  bx] · a
        y = [-bz,  bw,  bx,  by] · a
        z = [ by, -bx,  bw,  bz] · a
        w = [-bx, -by, -bz,  bw] · a
    """
    b = _f64(q)
    x, y, z, w = (b[:, i] for i in range(4))
    rows = [
        [w, z, -y, x],
        [-z, w, x, y],
        [y, -x, w, z],
        [-x, -y, -z, w],
    ]
    return _out(np.stack([np.stack(r, axis=-1) for r in rows], axis=-2), q.dtype)


# --------------------------------------------------------------------------------------
# rotation


@_quiet
def rotate(device, q, v, check=False):
    """v' = q̂ v q̂* for the unit q̂ = (r, w) of q.

    Mathematically v' = v + 2w (r × v) + 2 r × (r × v) (docs/math.md) =
    (w² − r·r) v + 2 (r·v) r + 2w (r × v) = R(q̂) v.  The reference evaluates
    R(q̂) v with the matrix of :func:`to_matrix`: measured against an exact 80-bit
    evaluation (2e5 random + edge inputs) its relative error is <= 6.2e-16, against
    1.2e-15 for that cross-product form, which cancels (v − 2v) near 180°.
    Bad: zero or non-finite quaternion.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    v64 = _f64(v)
    m = _rotation_matrix(qhat)
    out = m[:, :, 0] * v64[:, 0:1] + m[:, :, 1] * v64[:, 1:2] + m[:, :, 2] * v64[:, 2:3]
    return _out(_nan_rows(out, bad), q.dtype)


@_quiet
def to_matrix(device, q, check=False):
    """The 3x3 rotation matrix of the unit q̂ (columns are the images of the basis vectors):

        [[1 - 2(y²+z²), 2(xy - zw),   2(xz + yw)  ],
         [2(xy + zw),   1 - 2(x²+z²), 2(yz - xw)  ],
         [2(xz - yw),   2(yz + xw),   1 - 2(x²+y²)]]

    with the diagonal evaluated as (w²+x²) − (y²+z²) etc. (more accurate, see below).

    Bad: zero or non-finite quaternion.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    return _out(_nan_rows(_rotation_matrix(qhat), bad), q.dtype)


@_quiet
def to_matrix4(device, q, translation, check=False):
    """The 4x4 homogeneous transform [[R, t], [0, 0, 0, 1]] (R = to_matrix(q)).

    Bad: zero or non-finite quaternion (the whole 4x4 is NaN then); the
    translation is not checked.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    out = np.zeros((len(qhat), 4, 4))
    out[:, :3, :3] = _rotation_matrix(qhat)
    out[:, :3, 3] = _f64(translation)
    out[:, 3, 3] = 1.0
    return _out(_nan_rows(out, bad), q.dtype)


def _det3(m: np.ndarray) -> np.ndarray:
    """Determinant of (N, 3, 3) by cofactor expansion along the first row."""
    return (
        m[:, 0, 0] * (m[:, 1, 1] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 1])
        - m[:, 0, 1] * (m[:, 1, 0] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 0])
        + m[:, 0, 2] * (m[:, 1, 0] * m[:, 2, 1] - m[:, 1, 1] * m[:, 2, 0])
    )


def matrix_is_bad(m: np.ndarray, tol: float) -> np.ndarray:
    """(N,) mask of matrices that are not rotations: non-finite, max|mᵀm − I| > tol, or det(m) <= 0.

    Evaluated in float64 (as :func:`quatpose._validation.explain_matrix` does).
    """
    m = _f64(m)
    finite = _finite_rows(m)
    with np.errstate(all="ignore"):
        gram = np.einsum("nki,nkj->nij", m, m)  # mᵀm
        deviation = np.max(np.abs(gram - np.eye(3)), axis=(1, 2))
        det = _det3(m)
    return ~finite | ~(deviation <= tol) | ~(det > 0)


@_quiet
def from_matrix(device, m, tol, check=False):
    """Unit quaternion (w >= 0) of a rotation matrix: Shepperd (1978), as written up by Markley (2008).

    S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and Control 1(3),
    1978; F. L. Markley, "Unit quaternion from rotation matrix", J. Guidance,
    Control, and Dynamics 31(2), 2008.  Of the four equivalent formulas, use the one
    whose square root has the largest argument, i.e. the largest of
    (trace, m00, m11, m22), scanning in that order and switching only on strictly
    greater (``np.argmax`` of the stack breaks ties the same way).  That argument is
    >= 1 (the four sum to 4), so nothing cancels and the divisions are safe.  The
    result is normalized and negated if w < 0.

    With ``check``: bad if non-finite, max|mᵀm − I| > tol, or det(m) <= 0.
    Without ``check`` only non-finite matrices give NaN; any other finite matrix
    gets the formula's (normalized) output, as a kernel that does not look would.
    """
    m64 = _f64(m)
    if check:
        _report(matrix_is_bad(m64, tol), True)
    m00, m01, m02 = m64[:, 0, 0], m64[:, 0, 1], m64[:, 0, 2]
    m10, m11, m12 = m64[:, 1, 0], m64[:, 1, 1], m64[:, 1, 2]
    m20, m21, m22 = m64[:, 2, 0], m64[:, 2, 1], m64[:, 2, 2]
    trace = m00 + m11 + m22
    choice = np.argmax(np.stack([trace, m00, m11, m22], axis=1), axis=1)

    candidates = np.empty((4, len(m64), 4))
    # trace largest: s = 2 sqrt(1 + tr) = 4w
    s = 2.0 * np.sqrt(1.0 + trace)
    candidates[0] = np.stack([(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4.0], axis=1)
    # m00 largest: s = 2 sqrt(1 + m00 - m11 - m22) = 4x
    s = 2.0 * np.sqrt(1.0 + m00 - m11 - m22)
    candidates[1] = np.stack([s / 4.0, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s], axis=1)
    # m11 largest: s = 2 sqrt(1 - m00 + m11 - m22) = 4y
    s = 2.0 * np.sqrt(1.0 - m00 + m11 - m22)
    candidates[2] = np.stack([(m01 + m10) / s, s / 4.0, (m12 + m21) / s, (m02 - m20) / s], axis=1)
    # m22 largest: s = 2 sqrt(1 - m00 - m11 + m22) = 4z
    s = 2.0 * np.sqrt(1.0 - m00 - m11 + m22)
    candidates[3] = np.stack([(m02 + m20) / s, (m12 + m21) / s, s / 4.0, (m10 - m01) / s], axis=1)

    q = candidates[choice, np.arange(len(m64))]
    bad = ~_finite_rows(m64)
    q = np.where(bad[:, None], 1.0, q)  # keep the normalization away from NaN; set below
    qhat, _ = _unit(q)
    qhat = np.where((qhat[:, 3] < 0)[:, None], -qhat, qhat)
    return _out(_nan_rows(qhat, bad), m.dtype)


@_quiet
def from_axis_angle(device, axis, angle, check=False):
    """q = (sin(θ/2) u, cos(θ/2)) with u = axis / |axis| (robust normalization).

    Any real angle (no canonicalization, so θ and θ + 2π give -q and q).
    Bad: zero or non-finite axis, non-finite angle.
    """
    _, u, bad_axis = _scaled(_f64(axis))
    theta = _f64(angle)
    bad = bad_axis | ~np.isfinite(theta)
    _report(bad, check)
    u = u / np.sqrt(np.sum(u * u, axis=1))[:, None]
    half = 0.5 * theta
    q = np.concatenate([np.sin(half)[:, None] * u, np.cos(half)[:, None]], axis=1)
    return _out(_nan_rows(q, bad), axis.dtype)


@_quiet
def to_axis_angle(device, q, check=False):
    """(axis, angle) with angle in [0, π].

    q̂ is normalized and negated if w < 0; s = |r| (max-abs scaled, so tiny angles
    keep their axis); angle = 2 atan2(s, w); axis = r / s, or the documented fixed
    axis (1, 0, 0) when s == 0 (the identity).  Bad: zero or non-finite quaternion.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    qhat = np.where((qhat[:, 3] < 0)[:, None], -qhat, qhat)
    r, w = qhat[:, :3], qhat[:, 3]
    mr = np.max(np.abs(r), axis=1)
    zero = mr == 0
    ur = r / np.where(zero, 1.0, mr)[:, None]
    s = mr * np.sqrt(np.sum(ur * ur, axis=1))
    axis = ur / np.sqrt(np.sum(ur * ur, axis=1))[:, None]
    axis = np.where(zero[:, None], np.array([1.0, 0.0, 0.0]), axis)
    angle = 2.0 * np.arctan2(s, w)
    axis = _nan_rows(axis, bad)
    angle = np.where(bad, np.nan, angle)
    return _out(axis, q.dtype), _out(angle, q.dtype)


def _elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    """q_axis(θ) = (sin(θ/2) e_axis, cos(θ/2))."""
    q = np.zeros((len(angle), 4))
    q[:, axis] = np.sin(0.5 * angle)
    q[:, 3] = np.cos(0.5 * angle)
    return q


@_quiet
def from_euler(device, seq, angles, check=False):
    """Quaternion of Euler angles in SciPy's convention (``Rotation.from_euler``).

    Lowercase ``seq`` = extrinsic (axes fixed): "xyz" with (a, b, c) is
    q = q_z(c) ⊗ q_y(b) ⊗ q_x(a).  Uppercase = intrinsic (axes moving): "XYZ" is
    q = q_X(a) ⊗ q_Y(b) ⊗ q_Z(c).  Elementary q_x(a) = (sin(a/2), 0, 0, cos(a/2)).
    Not canonicalized (like ``as_quat(canonical=False)``).  Bad: a non-finite angle.
    """
    axes, extrinsic = euler_axes(seq)[:2]
    ang = _f64(angles)
    bad = ~_finite_rows(ang)
    _report(bad, check)
    q = _elementary(axes[0], ang[:, 0])
    for n in (1, 2):
        e = _elementary(axes[n], ang[:, n])
        q = _hamilton(e, q) if extrinsic else _hamilton(q, e)
    return _out(_nan_rows(q, bad), angles.dtype)


@_quiet
def to_euler(device, q, seq, check=False):
    """Euler angles in SciPy's convention, by the direct quaternion method of
    E. Bernardes and S. Viollet, "Quaternion to Euler angles conversion: A direct,
    general and computationally efficient method", PLoS ONE 17(11), 2022 (the method
    behind SciPy's ``Rotation.as_euler``), with an exact gimbal-lock rule.

    Ranges (SciPy's): angles[0] and angles[2] in [-π, π]; angles[1] in [0, π] for
    proper Euler sequences (first axis == last axis, "zxz") and in [-π/2, π/2] for
    Tait–Bryan ones ("xyz").

    Method.  For an intrinsic sequence the axes are reversed and the roles of the
    first and third angle swap.  With axes (i, j, k) (k := the remaining axis for
    proper Euler) and ε = (i−j)(j−k)(k−i)/2 = ±1 the parity of (i, j, k):

    * proper Euler:  a = w,       b = q_i,       c = q_j,      d = ε q_k;
    * Tait–Bryan:    a = w − q_j, b = q_i + ε q_k, c = q_j + w, d = ε q_k − q_i
      (the quaternion turned by 90° about axis j, up to a factor √2).

    Then θ2 = 2 atan2(hypot(c, d), hypot(a, b)) (− π/2 for Tait–Bryan),
    θ+ = atan2(b, a) (half sum), θ− = atan2(d, c) (half difference), and
    first = θ+ − θ−, third = θ+ + θ− (third ·ε for Tait–Bryan); "first" is
    angles[0] for extrinsic and angles[2] for intrinsic, "third" the other one.

    No normalization: every formula is a ratio (atan2, hypot/hypot), so q is only
    scaled by an exact power of two (against overflow in a..d).  Then a..d are
    computed from the exact input and, near a lock where c, d (or a, b) are small,
    Sterbenz's lemma makes q_j + w and ε q_k − q_i exact: the half angles stay
    accurate to a few ulp however close to the lock, whereas dividing by |q| first
    (as SciPy does) errs by up to ~ulp/|(c, d)| there.

    Gimbal lock is declared only when it is exact, i.e. when the atan2 arguments of
    a half angle are exactly zero: c == d == 0 (θ2 = 0, or −π/2 for Tait–Bryan; θ−
    undefined) or a == b == 0 (θ2 = π, or +π/2; θ+ undefined).  Then, as in SciPy,
    angles[2] (the third angle of ``seq`` as written, for extrinsic and intrinsic
    alike) is set to 0 and angles[0] carries the whole rotation about the locked
    axis: 2 θ+ (c = d = 0) or 2 θ− · (−1 if extrinsic else 1) (a = b = 0), times ε
    for an intrinsic Tait–Bryan sequence.  Anywhere else the regular formulas
    above are used, which stay well defined arbitrarily close to the lock.  SciPy
    instead declares lock within 1e-7 of it and zeroes the third angle there, so its
    ``from_euler(as_euler(q))`` is off by up to ~1e-7; here it is accurate to ~1e-15
    everywhere.  No warning is emitted.

    Bad: zero or non-finite quaternion.
    """
    seq_axes = euler_axes(seq)
    extrinsic, i, j, k, eps, symmetric = seq_axes[1:]
    q64 = _f64(q)
    m, _, bad = _scaled(q64)
    _report(bad, check)
    # exact scaling by 2^-e with m = f 2^e, f in [0.5, 1)
    _, e = np.frexp(np.where(bad, 1.0, m))
    u = np.ldexp(q64, -e[:, None])

    w, qi, qj, qk = u[:, 3], u[:, i], u[:, j], eps * u[:, k]
    if symmetric:
        a, b, c, d = w, qi, qj, qk
    else:
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi

    # middle angle: 2 atan2(|(c, d)|, |(a, b)|), accurate everywhere (no acos)
    middle = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    if not symmetric:
        middle = middle - _HALF_PI
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)

    # regular case: first = θ+ − θ−, third = (θ+ + θ−) ε'   (ε' = ε for Tait–Bryan, 1 for proper)
    sign3 = 1 if symmetric else eps
    first = half_sum - half_diff
    third = sign3 * (half_sum + half_diff)

    # exact gimbal lock (SciPy's choice: angles[2] = 0, angles[0] carries the rotation)
    lock0 = (c == 0) & (d == 0)
    lock_pi = (a == 0) & (b == 0)
    locked = lock0 | lock_pi
    lock_angle = np.where(lock0, 2.0 * half_sum, 2.0 * half_diff * (-1.0 if extrinsic else 1.0))
    if not extrinsic:
        lock_angle = sign3 * lock_angle

    out = np.empty((len(u), 3))
    if extrinsic:
        out[:, 0] = np.where(locked, lock_angle, first)
        out[:, 2] = np.where(locked, 0.0, third)
    else:
        out[:, 0] = np.where(locked, lock_angle, third)
        out[:, 2] = np.where(locked, 0.0, first)
    out[:, 0] = _wrap(out[:, 0])
    out[:, 2] = _wrap(out[:, 2])
    out[:, 1] = middle
    return _out(_nan_rows(out, bad), q.dtype)


# --------------------------------------------------------------------------------------
# interpolation


@_quiet
def nlerp(device, q0, q1, t, check=False):
    """normalize((1 − t) q̂0 + t q̂1'), q̂1' = −q̂1 if q̂0·q̂1 < 0 (shortest path).

    The combination is never zero for real t (after the flip q̂0·q̂1' >= 0).
    Bad: zero or non-finite q0 or q1 (t is not checked).
    """
    p, bad0 = _unit(_f64(q0))
    r, bad1 = _unit(_f64(q1))
    bad = bad0 | bad1
    _report(bad, check)
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)
    tt = _f64(t)[:, None]
    out, _ = _unit((1.0 - tt) * p + tt * r)
    return _out(_nan_rows(out, bad), q0.dtype)


def _slerp_setup(q0, q1):
    """Unit p = q̂0, r = ±q̂1 on p's hemisphere, and φ = angle between the 4-vectors in [0, π/2]."""
    p, bad0 = _unit(_f64(q0))
    r, bad1 = _unit(_f64(q1))
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)  # strictly negative dot only
    # φ = 2 atan2(|p − r|, |p + r|): accurate for all angles, unlike acos(p·r)
    phi = 2.0 * np.arctan2(np.linalg.norm(p - r, axis=1), np.linalg.norm(p + r, axis=1))
    return p, r, phi, bad0 | bad1


def _slerp_weights(phi, t):
    """Sinc-form weights w0 = (1−t) sinc((1−t)φ)/sinc(φ) = sin((1−t)φ)/sin φ, w1 = t sinc(tφ)/sinc(φ).

    No 0/0 for φ -> 0 (equal inputs give the weights 1 − t, t); sinc(φ) >= 2/π on
    [0, π/2]; t = 0 gives exactly (1, 0) and t = 1 exactly (0, 1).
    """
    s = 1.0 - t
    sphi = _sinc(phi)
    w0 = s * _sinc(s * phi) / sphi
    w1 = t * _sinc(t * phi) / sphi
    return w0, w1


@_quiet
def slerp(device, q0, q1, t, check=False):
    """Spherical linear interpolation along the shortest arc, any real t (extrapolation).

    out = w0 q̂0 + w1 q̂1' with the sinc-form weights (see ``_slerp_weights``), NOT
    renormalized, so t = 0 gives exactly q̂0 and t = 1 exactly ±q̂1, bit for bit.
    Bad: zero or non-finite q0 or q1 (t is not checked).
    """
    p, r, phi, bad = _slerp_setup(q0, q1)
    _report(bad, check)
    w0, w1 = _slerp_weights(phi, _f64(t))
    out = w0[:, None] * p + w1[:, None] * r
    return _out(_nan_rows(out, bad), q0.dtype)


@_quiet
def slerp_grid(device, q0, q1, t, check=False):
    """out[n, m] = slerp(q0[n], q1[n], t[m]), shape (N, M, 4).

    Bad: zero or non-finite q0[n] or q1[n]; the reported index is the pair index n.
    """
    p, r, phi, bad = _slerp_setup(q0, q1)
    _report(bad, check)
    w0, w1 = _slerp_weights(phi[:, None], _f64(t)[None, :])
    out = w0[..., None] * p[:, None, :] + w1[..., None] * r[:, None, :]
    return _out(_nan_rows(out, bad), q0.dtype)


# --------------------------------------------------------------------------------------
# rotation vectors, angles, canonical signs


@_quiet
def canonical(device, q):
    """±q with w > 0; where w == 0, the first nonzero of (x, y, z) made positive (SciPy's
    ``as_quat(canonical=True)``).  No normalization, no check: zero and NaN rows keep their sign."""
    q64 = _f64(q)
    x, y, z, w = (q64[:, i] for i in range(4))
    negative = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    return _out(np.where(negative[:, None], -q64, q64), q.dtype)


@_quiet
def to_rotvec(device, q, check=False):
    """The log map: θ u with θ = 2 atan2(|r|, w) in [0, π] and u = r / |r|, after q̂ is made w >= 0.

    Written θ/|r| · r, which stays accurate as |r| -> 0 (θ/|r| -> 2/w: the identity gives the
    zero vector) and at π (w -> 0, |r| -> 1).  Bad: zero or non-finite quaternion.
    """
    qhat, bad = _unit(_f64(q))
    _report(bad, check)
    qhat = np.where((qhat[:, 3] < 0)[:, None], -qhat, qhat)
    r, w = qhat[:, :3], qhat[:, 3]
    mr = np.max(np.abs(r), axis=1)
    s = mr * np.sqrt(np.sum((r / np.where(mr == 0, 1.0, mr)[:, None]) ** 2, axis=1))
    factor = np.where(s == 0, 2.0 / w, 2.0 * np.arctan2(s, w) / np.where(s == 0, 1.0, s))
    return _out(_nan_rows(factor[:, None] * r, bad), q.dtype)


@_quiet
def from_rotvec(device, rotvec, check=False):
    """The exp map: q = (sin(θ/2)/θ · v, cos(θ/2)) with θ = |v|, as (½ sinc(θ/2) v, cos(θ/2)) (no 0/0
    at v = 0).  Not canonicalized (θ > π gives w < 0, as SciPy).  Bad: a non-finite component."""
    v = _f64(rotvec)
    bad = ~_finite_rows(v)
    _report(bad, check)
    m, u, _ = _scaled(v)  # (the zero vector, which _scaled calls bad, is the identity here)
    half = 0.5 * m * np.sqrt(np.sum(u * u, axis=1))
    q = np.concatenate([(0.5 * _sinc(half))[:, None] * v, np.cos(half)[:, None]], axis=1)
    return _out(_nan_rows(q, bad), rotvec.dtype)


@_quiet
def angle_between(device, a, b, check=False):
    """The geodesic angle between the rotations a and b, that of a⁻¹ b, in [0, π]: twice the angle
    φ = 2 atan2(|â − b̂'|, |â + b̂'|) between the unit 4-vectors (b̂' = ±b̂ on â's hemisphere), which
    is accurate for tiny angles where 2 acos(|â·b̂|) is not.  Bad: zero or non-finite a or b."""
    _, _, phi, bad = _slerp_setup(a, b)
    _report(bad, check)
    return _out(np.where(bad, np.nan, 2.0 * phi), a.dtype)


# --------------------------------------------------------------------------------------
# poses: pairs (q, p) meaning T = [[R(q̂), p], [0, 0, 0, 1]]; q̂ the normalized q.
# Bad: zero or non-finite quaternion; positions are data (not checked: NaN propagates).


def _conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _turn(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """m v for stacks of 3x3 matrices and vectors (any equal leading shape)."""
    return np.einsum("...ij,...j->...i", m, v)


def _turn_back(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """mᵀ v (the inverse rotation)."""
    return np.einsum("...ji,...j->...i", m, v)


def _two_units(qa, qb):
    a, bad_a = _unit(_f64(qa))
    b, bad_b = _unit(_f64(qb))
    return a, b, bad_a | bad_b


def _pose_out(q, p, bad, dtype):
    return _out(_nan_rows(q, bad), dtype), _out(_nan_rows(p, bad), dtype)


@_quiet
def pose_multiply(device, qa, pa, qb, pb, check=False):
    """T_a T_b (b applied first): (q̂a ⊗ q̂b, R(q̂a) pb + pa)."""
    a, b, bad = _two_units(qa, qb)
    _report(bad, check)
    return _pose_out(_hamilton(a, b), _turn(_rotation_matrix(a), _f64(pb)) + _f64(pa), bad, qa.dtype)


@_quiet
def pose_inverse(device, q, p, check=False):
    """T⁻¹ = (conj(q̂), −R(q̂)ᵀ p)."""
    a, bad = _unit(_f64(q))
    _report(bad, check)
    return _pose_out(_conj(a), -_turn_back(_rotation_matrix(a), _f64(p)), bad, q.dtype)


@_quiet
def relative_pose(device, qa, pa, qb, pb, check=False):
    """T_a⁻¹ T_b = (conj(q̂a) ⊗ q̂b, R(q̂a)ᵀ (pb − pa)): b seen from a."""
    a, b, bad = _two_units(qa, qb)
    _report(bad, check)
    return _pose_out(_hamilton(_conj(a), b), _turn_back(_rotation_matrix(a), _f64(pb) - _f64(pa)), bad, qa.dtype)


@_quiet
def transform_points(device, q, p, x, check=False):
    """R(q̂) x + p."""
    a, bad = _unit(_f64(q))
    _report(bad, check)
    return _out(_nan_rows(_turn(_rotation_matrix(a), _f64(x)) + _f64(p), bad), q.dtype)


@_quiet
def to_dual_quaternion(device, q, p, check=False):
    """The unit dual quaternion r + ε d of the pose: r = q̂, d = ½ (p, 0) ⊗ q̂, as (..., 8) = (r, d)
    (Kavan et al., "Geometric skinning with approximate dual quaternion blending", ACM TOG 27(4), 2008)."""
    a, bad = _unit(_f64(q))
    _report(bad, check)
    pure = np.concatenate([_f64(p), np.zeros((len(a), 1))], axis=1)
    return _out(_nan_rows(np.concatenate([a, 0.5 * _hamilton(pure, a)], axis=1), bad), q.dtype)


@_quiet
def from_dual_quaternion(device, dq, check=False):
    """(r̂, 2 vec(d ⊗ conj(r)) / |r|²) of r + ε d; any scale of r (a non-unit dual quaternion is the
    same pose: the part of d along r only adds to the scalar part of d ⊗ conj(r)).

    With u = r / max|r_i| the translation is 2 vec(d ⊗ conj(u)) / (max|r_i| (u·u)): no overflow in |r|².
    Bad: zero or non-finite real part r (the dual part is data).
    """
    x = _f64(dq)
    m, u, bad = _scaled(x[:, :4])
    _report(bad, check)
    rhat = u / np.sqrt(np.sum(u * u, axis=1))[:, None]
    p = 2.0 * _hamilton(x[:, 4:], _conj(u))[:, :3] / (m * np.sum(u * u, axis=1))[:, None]
    return _pose_out(rhat, p, bad, dq.dtype)


def _screw_setup(qa, pa, qb, pb):
    """The per-pair part of ScLERP: the screw parameters of the relative motion T_a⁻¹ T_b.

    Returns (a, b, R(a), u, h, pd, bad): the units â and b̂' = ±b̂ on â's hemisphere (the shorter
    path), â's matrix, and the relative motion as a rotation d = conj(â) ⊗ b̂' = (sin h u, cos h)
    by θ = 2h (h in [0, π/2]) about the unit axis u (u = 0 where d is the identity) and the
    translation pd = R(â)ᵀ (pb − pa).  Kavan et al. (2008) write the same screw motion as the
    dual quaternion power (T_a⁻¹ T_b)^t with the screw parameters (θ, d, l, m): angle θ, pitch
    distance d = u·pd along the axis l = u and moment m = c × u of a point c of the axis line.
    """
    a, b, bad = _two_units(qa, qb)
    b = np.where((np.sum(a * b, axis=1) < 0)[:, None], -b, b)
    d = _hamilton(_conj(a), b)
    v = d[:, :3]
    mv = np.max(np.abs(v), axis=1)
    s = mv * np.sqrt(np.sum((v / np.where(mv == 0, 1.0, mv)[:, None]) ** 2, axis=1))  # |v| = sin h
    h = np.arctan2(s, d[:, 3])
    u = v / np.where(s == 0, 1.0, s)[:, None]
    ra = _rotation_matrix(a)
    pd = _turn_back(ra, _f64(pb) - _f64(pa))
    return a, b, ra, u, h, pd, bad


def _screw_at(a, pa, b, pb, ra, u, h, pd, t):
    """ScLERP at t of the pairs set up by :func:`_screw_setup` (every argument broadcast to t's shape).

    The screw motion at constant speed: rotation by tθ about the axis line and translation t·d
    along it.  With pd = (I − R_θ) c + d u for a point c of the axis (c ⊥ u) and p⊥ = pd − d u,
    the motion at t moves the origin to (I − R_tθ) c + t d u.  Kavan et al.'s c (and m = c × u)
    involve cot(θ/2), which blows up as θ -> 0 (pure translation); in the plane ⊥ u the rotations
    are complex factors, and (1 − e^{itθ}) / (1 − e^{iθ}) = e^{i(t−1)θ/2} sin(tθ/2) / sin(θ/2), so

        p_t = t d u + k (cos β p⊥ + sin β (u × p⊥)),   β = (t − 1) h,   k = sin(th) / sin(h),
        q_t = (k sin(h) u, cos(th))  (= slerp(identity, d, t)),

    with k in its sinc form t sinc(th) / sinc(h): no division by zero, and θ -> 0 gives
    p_t -> t pd whatever u is (u = 0 at the identity).  Then T_a T_t = (â ⊗ q_t, R(â) p_t + pa),
    evaluated as pa + t (pb − pa) + R(â) ((k cos β − t) p⊥ + k sin β (u × p⊥)) (since t pd =
    t (d u + p⊥) and R(â) pd = pb − pa): the straight line, exact for pure translations, plus the
    bend of the screw.  Exactly (â, pa) at t = 0, and (b̂', pb) is returned exactly at t = 1.
    """
    k = t * _sinc(t * h) / _sinc(h)
    beta = (t - 1.0) * h
    perp = pd - np.sum(u * pd, axis=-1)[..., None] * u
    # R(â) p_t + pa = pa + t (pb − pa) + R(â) (p_t − t pd): the straight line plus the screw's bend,
    # which is small (and so its rounding) for small rotations and vanishes for pure translations
    bend = (k * np.cos(beta) - t)[..., None] * perp + (k * np.sin(beta))[..., None] * np.cross(u, perp)
    qt = np.concatenate([(k * np.sin(h))[..., None] * u, np.cos(t * h)[..., None]], axis=-1)
    q = _hamilton(a, qt)
    p = pa + t[..., None] * (pb - pa) + _turn(ra, bend)
    end = (t == 1.0)[..., None]
    return np.where(end, b, q), np.where(end, pb, p)


@_quiet
def sclerp(device, qa, pa, qb, pb, t, check=False):
    """Screw linear interpolation T_a (T_a⁻¹ T_b)^t along the shorter path (see :func:`_screw_at`).

    Any real t (extrapolation continues the screw).  Bad: zero or non-finite qa or qb.
    """
    a, b, ra, u, h, pd, bad = _screw_setup(qa, pa, qb, pb)
    _report(bad, check)
    q, p = _screw_at(a, _f64(pa), b, _f64(pb), ra, u, h, pd, _f64(t))
    return _pose_out(q, p, bad, qa.dtype)


@_quiet
def sclerp_grid(device, qa, pa, qb, pb, t, check=False):
    """out[n, m] = sclerp(qa[n], pa[n], qb[n], pb[n], t[m]): (N, M, 4) and (N, M, 3).

    Bad: zero or non-finite qa[n] or qb[n]; the reported index is the pair index n.
    """
    a, b, ra, u, h, pd, bad = _screw_setup(qa, pa, qb, pb)
    _report(bad, check)
    pair = (slice(None), None)
    q, p = _screw_at(a[pair], _f64(pa)[pair], b[pair], _f64(pb)[pair], ra[pair], u[pair], h[pair], pd[pair],
                     _f64(t)[None, :])
    return _pose_out(q, p, bad, qa.dtype)


# --------------------------------------------------------------------------------------
# host-only helpers (not table ops)


def _shape_tuple(shape) -> tuple[int, ...]:
    return (int(shape),) if np.isscalar(shape) else tuple(int(s) for s in shape)


def random(shape=(), dtype=np.float64, seed=None) -> np.ndarray:
    """Quaternions of shape (*shape, 4) uniform on SO(3): normalized 4-D Gaussians.

    Uses ``np.random.default_rng(seed)``; computed in float64, then cast to dtype.
    """
    g = np.random.default_rng(seed).standard_normal((*_shape_tuple(shape), 4))
    return (g / np.linalg.norm(g, axis=-1, keepdims=True)).astype(dtype)


def identity(shape=(), dtype=np.float64) -> np.ndarray:
    """Identity quaternions (0, 0, 0, 1) of shape (*shape, 4)."""
    q = np.zeros((*_shape_tuple(shape), 4), dtype=dtype)
    q[..., 3] = 1
    return q
