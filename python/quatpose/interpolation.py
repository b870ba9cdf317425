"""Pose interpolation: two-pose interpolation, keyframe trajectories and quality metrics.

This is the layer users come for (issue 4): given start and end poses G and H
(rotations as quaternions or orthonormal frames, plus optional positions),
produce the intermediate poses, for many pairs at once.

* :func:`interpolate` — N pose pairs × M times, four methods: ``"slerp"``
  (constant angular speed along the geodesic; the answer), ``"nlerp"`` (on the
  geodesic but not at constant speed), and the lecture's two "ideas that do not
  work", kept on purpose so their failure can be measured: ``"frame-lerp"``
  (convex combination of the frame vectors, not orthonormal in between) and
  ``"euler-lerp"`` (convex combination of Euler angles, each the shorter way
  round, which depends on the reference frame F and on the axis sequence).
* :class:`Trajectory` — piecewise interpolation through K keyframes at given
  times, batched over B independent trajectories: ``"slerp"`` (C⁰) or
  ``"squad"`` (Shoemake's spherical quadrangle, C¹ in time also for non-uniform
  knots), with angular velocity; positions linear or Catmull–Rom.
* Quality metrics that put numbers on the lecture's argument:
  :func:`orthonormality_error`, :func:`angular_speed_uniformity`,
  :func:`geodesic_deviation`, :func:`frame_dependence`.

All per-sample quaternion work goes through the public operations
(:func:`quatpose.slerp`, :func:`quatpose.multiply`, ...) with the ``backend``
given, so it runs on every backend; only O(N) or O(B·K) set-up work and the
small 3-vector algebra of the angular velocity run in NumPy on the host.

Conventions: quaternions (x, y, z, w), scalar last; Hamilton product; active
rotations of column vectors; a *frame* is a (3, 3) array whose row k is the
k-th axis vector of the frame in F's coordinates (so ``frame.T`` is the
rotation matrix, ``rotate(q, e_k) == frame[k]``); radians; float32 stays
float32 (times excepted: they are float64 throughout).
"""
from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _api
from . import _dask
from . import _poses
from . import _validation as v
from ._backends import _pool

__all__ = [
    "METHODS",
    "TRAJECTORY_METHODS",
    "POSITION_METHODS",
    "OUTSIDE_MODES",
    "Poses",
    "Trajectory",
    "interpolate",
    "from_frames",
    "orthonormality_error",
    "angular_speed_uniformity",
    "geodesic_deviation",
    "frame_dependence",
]

METHODS: tuple[str, ...] = ("slerp", "nlerp", "frame-lerp", "euler-lerp")
"""Methods of :func:`interpolate`; the last two are the lecture's "ideas that do not work"."""

TRAJECTORY_METHODS: tuple[str, ...] = ("slerp", "squad")
"""Rotation methods of :class:`Trajectory`."""

POSITION_METHODS: tuple[str, ...] = ("linear", "catmull-rom")
"""Position methods of :class:`Trajectory`."""

OUTSIDE_MODES: tuple[str, ...] = ("raise", "clamp", "extrapolate")
"""What :class:`Trajectory` does with sample times outside its keyframe times."""


# --------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class Poses:
    """Sampled poses: N sequences (pairs or trajectories) × M samples.

    Attributes
    ----------
    t : (M,) float64 times, or (N, M) when a :class:`Trajectory` was sampled at per-trajectory times.
    q : (N, M, 4) quaternions (x, y, z, w), unit (to rounding), sign continuous
        along each sequence (not canonicalized to w >= 0).
    p : (N, M, 3) positions, or None when no positions were given.
    frames : (N, M, 3, 3) or None.  Only for ``method="frame-lerp"``: the
        interpolated frames *as they are* (row k = k-th axis vector in F's
        coordinates), which are not orthonormal in between; ``q`` is then the
        quaternion of the nearest rotation.
    method : the method that produced them.
    """

    t: np.ndarray
    q: np.ndarray
    p: np.ndarray | None = None
    frames: np.ndarray | None = None
    method: str = "slerp"

    @property
    def shape(self) -> tuple[int, int]:
        """(N, M)."""
        return tuple(self.q.shape[:2])  # type: ignore[return-value]

    def to_matrix(self, *, backend: str = "auto", check: bool = True) -> np.ndarray:
        """Rotation matrices (N, M, 3, 3) of ``q`` (for frame-lerp: of the nearest rotations)."""
        return _api.to_matrix(self.q, backend=backend, check=check)

    def to_matrix4(self, *, backend: str = "auto", check: bool = True) -> np.ndarray:
        """Homogeneous transforms (N, M, 4, 4) ``[[R(q), p], [0, 0, 0, 1]]`` (p = 0 when None)."""
        return _api.to_matrix4(self.q, self.p, backend=backend, check=check)

    def axes(self, *, backend: str = "auto") -> np.ndarray:
        """Frames (N, M, 3, 3), row k = k-th axis: ``frames`` for frame-lerp, else from ``q``."""
        if self.frames is not None:
            return self.frames
        return np.swapaxes(self.to_matrix(backend=backend), -1, -2)


# --------------------------------------------------------------------------- helpers


def _shape_error(name: str, expected: str, array: np.ndarray) -> ValueError:
    return ValueError(f"Expected `{name}` to have shape {expected}, got {v._shape_str(array.shape)}.")


def _pairs_array(name: str, value: Any, trailing: tuple[int, ...]) -> np.ndarray:
    """(N, *trailing) from (N, *trailing) or (*trailing) (meaning N = 1)."""
    a = v.as_numeric_array(name, value)
    if a.shape == trailing:
        return a[None]
    if a.ndim != len(trailing) + 1 or a.shape[1:] != trailing:
        raise _shape_error(name, f"{v._shape_str((-1,) + trailing).replace('-1', 'N')} or {v._shape_str(trailing)}", a)
    return a


def _bad_quaternions(q: np.ndarray) -> np.ndarray:
    """Mask over the quaternions of (..., 4) that the rotation ops refuse: zero or non-finite."""
    return ~(np.isfinite(q).all(axis=-1) & q.any(axis=-1))


def _check_quaternions(named: list[tuple[str, np.ndarray]], batch: tuple[int, ...]) -> None:
    """Host check (one O(N) pass) for zero or non-finite quaternions, with the package's message.

    Like the kernels it reports the smallest bad flat index over all the arguments
    (the first argument bad there is named).
    """
    flat = [(name, q.reshape(-1, 4)) for name, q in named]
    first = [int(np.argmax(bad)) for bad in (_bad_quaternions(q) for _, q in flat) if bad.any()]
    if first:
        raise v.explain_quaternions(min(first), batch, flat)


def _unit64(q: np.ndarray) -> np.ndarray:
    """Host float64 robust normalization of (..., 4) (max-abs scaling, as in the spec)."""
    q = np.asarray(q, dtype=np.float64)
    m = np.max(np.abs(q), axis=-1, keepdims=True)
    u = q / np.where(m == 0, 1.0, m)
    return u / np.sqrt(np.sum(u * u, axis=-1, keepdims=True))


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, π]) of the rotation between unit quaternions a and b (sign-blind), float64.

    4·atan2(|a − s b|, |a + s b|) with s = sign(a·b), twice the angle between the
    4-vectors: accurate at every angle, unlike 2·acos(|a·b|) (which loses half
    the digits near 0).
    """
    a = _unit64(a)
    b = _unit64(b)
    s = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    b = s * b
    return 4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def _sinc(x: np.ndarray) -> np.ndarray:
    x2 = x * x
    small = np.abs(x) < 1e-3
    return np.where(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, np.sin(x) / np.where(small, 1.0, x))


def _rotvec(q: Any, backend: str) -> np.ndarray:
    """Rotation vectors (..., 3) (angle in [0, π] times unit axis) through the public to_axis_angle, float64."""
    axis, angle = _api.to_axis_angle(q, backend=backend, check=False)
    return np.asarray(axis, np.float64) * np.asarray(angle, np.float64)[..., None]


def _exp_half(h: np.ndarray) -> np.ndarray:
    """exp of the pure quaternion (h, 0): (sin|h| ĥ, cos|h|), on the host in float64 (O(B·K) work)."""
    n = np.linalg.norm(h, axis=-1)
    return np.concatenate([_sinc(n)[..., None] * h, np.cos(n)[..., None]], axis=-1)


def _steps_or_times(steps: Any, t: Any) -> np.ndarray:
    if (steps is None) == (t is None):
        got = "both" if steps is not None else "neither"
        raise ValueError(
            "Pass exactly one of `steps` (M evenly spaced times on [0, 1], both ends included) "
            f"or `t` (any 1-D array of times); got {got}."
        )
    if steps is not None:
        if isinstance(steps, (bool, np.bool_)):
            raise TypeError(f"Expected `steps` to be an integer >= 2, got {v.plain_repr(steps)}.")
        try:
            m = operator.index(steps)
        except TypeError:
            raise TypeError(f"Expected `steps` to be an integer >= 2, got {type(steps).__name__} "
                            f"{v.plain_repr(steps)}.") from None
        if m < 2:
            raise ValueError(f"Expected `steps` to be an integer >= 2 (both ends are included), got {m}.")
        return np.linspace(0.0, 1.0, m)
    times = v.as_numeric_array("t", t)
    if times.ndim != 1 or times.shape[0] == 0:
        raise _shape_error("t", "(M,) with M >= 1", times)
    v.check_finite("t", times)
    return times.astype(np.float64)


def _method(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in allowed:
        listing = ", ".join(repr(m) for m in allowed)
        raise ValueError(f"Unknown `{name}` {v.plain_repr(value)}; expected one of {listing}.")
    return value


# --------------------------------------------------------------------------- two-pose interpolation


@_api._with_conventions
def from_frames(frames: Any, *, orthonormalize: bool = False, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Quaternions (..., 4) of frames (..., 3, 3) whose row k is the k-th axis vector in F's coordinates.

    One call of :func:`quatpose.from_frame` with the three rows as the axes:
    ``rotate(q, e_k) == frames[..., k, :]``.  Frames that are not orthonormal and
    right-handed raise ValueError naming the index, unless ``orthonormalize=True``
    (then the nearest rotation is used).
    """
    f = v.as_numeric_array("frames", frames)
    v.check_trailing("frames", f, (3, 3))
    return _api.from_frame(f[..., 0, :], f[..., 1, :], f[..., 2, :], orthonormalize=orthonormalize,
                           backend=backend, check=check)


@_dask.accepting
def interpolate(q0: Any, q1: Any, steps: int | None = None, *, t: Any = None, p0: Any = None, p1: Any = None,
                frames: bool = False, method: str = "slerp", seq: str = "xyz", backend: str = "auto",
                check: bool = True) -> Poses:
    """Interpolate N pose pairs (G, H) at M times: ``Poses`` with ``q`` (N, M, 4).

    Parameters
    ----------
    q0, q1 : (N, 4) or (4,) quaternions (x, y, z, w) of G and H (any norm; they
        are normalized).  With ``frames=True``: (N, 3, 3) or (3, 3) frames, row k
        = the k-th axis vector of the frame in F's coordinates, converted with
        :func:`from_frames` (they must be orthonormal and right-handed).
    steps : M >= 2 evenly spaced times on [0, 1], both ends included.
    t : instead of ``steps``, any 1-D array of times (0 is G, 1 is H; other
        values extrapolate).  Exactly one of ``steps`` and ``t`` is required.
    p0, p1 : optional positions (N, 3) or (3,), both or neither; they
        interpolate linearly, ``(1 − t) p0 + t p1`` (exact at both ends),
        except with ``method="screw"``.
    method :
        ``"slerp"`` (default) — constant angular speed along the shortest
        geodesic; runs as one grid kernel (:func:`quatpose.slerp` on the
        (N, 1, 4) × (M,) grid).
        ``"screw"`` — the pose moves along the constant-velocity screw motion
        from (q0, p0) to (q1, p1) (:func:`quatpose.sclerp` on the grid): the
        rotations are slerp's, the positions follow the screw instead of the
        straight line (without positions: slerp).
        ``"nlerp"`` — ``normalize((1 − t) q0 + t q1)``: the same path, not at
        constant speed (fastest in the middle).
        ``"frame-lerp"`` — the lecture's first failed idea: each axis vector is
        the convex combination ``(1 − t) v_g[k] + t v_h[k]``.  The frames are
        returned as they are in ``Poses.frames`` (not orthonormal, not even unit
        length in between); ``Poses.q`` is the quaternion of the nearest
        rotation (``from_matrix(..., orthonormalize=True)``).
        ``"euler-lerp"`` — the lecture's second failed idea: the convex
        combination ``(1 − t) Θ_g + t Θ_h`` of the Euler angles in sequence
        ``seq`` (SciPy's strings; angles as :func:`quatpose.to_euler` returns
        them), each angle going the shorter way round: an angle of Θ_h is
        shifted by a whole turn where that brings it within π of Θ_g's, so a
        heading that crosses ±180° moves by its small step, not by almost a
        full turn the other way (a bookkeeping artefact, not the method's
        flaw).  What remains is the method's own: off the geodesic, uneven
        speed, dependent on F and on ``seq``, erratic near gimbal lock.
    seq : Euler sequence for ``"euler-lerp"`` (ignored otherwise).
    backend, check : as everywhere in quatpose.

    The dtype of ``q``, ``p`` and ``frames`` follows the input (float32 stays float32); ``Poses.t`` is
    float64 (times are never rounded to the rotations' dtype; the kernels get them cast to it).
    """
    method = _method("method", method, METHODS + ("screw",))
    times = _steps_or_times(steps, t)
    if (p0 is None) != (p1 is None):
        raise ValueError("Pass both `p0` and `p1` (positions of G and H, shape (N, 3)) or neither.")
    trailing = (3, 3) if frames else (4,)
    a0 = _pairs_array("q0", q0, trailing)
    a1 = _pairs_array("q1", q1, trailing)
    named = [("q0", a0), ("q1", a1)]
    values = [q0, q1]
    if p0 is not None:
        named += [("p0", _pairs_array("p0", p0, (3,))), ("p1", _pairs_array("p1", p1, (3,)))]
        values += [p0, p1]
    dtype = v.compute_dtype(values, [a for _, a in named])
    (n,) = v.broadcast_batch([(name, a.shape[:1]) for name, a in named])
    arrays = {name: np.ascontiguousarray(np.broadcast_to(a, (n,) + a.shape[1:]), dtype=dtype) for name, a in named}
    tt = times.astype(dtype)  # the interpolation parameter, in the compute dtype

    frames0 = frames1 = None
    if frames:
        frames0, frames1 = arrays["q0"], arrays["q1"]
        qs = []
        for name in ("q0", "q1"):
            try:
                qs.append(from_frames(arrays[name], backend=backend, check=check))
            except ValueError as exc:
                raise ValueError(f"`{name}` (frames=True): {exc}") from None
        qa, qb = qs
    else:
        qa, qb = arrays["q0"], arrays["q1"]
        # Not left to the ops, to name the pair: nlerp's would index the (N, M) grid, to_matrix/to_euler name `q`
        # (slerp's grid indexes pairs).  nlerp still gets `check`, for its range check of `t`.
        if check and method != "slerp":
            _check_quaternions([("q0", qa), ("q1", qb)], (n,))

    out_frames = None
    screw_p = None
    if method == "slerp" or (method == "screw" and p0 is None):
        q = _api.slerp(qa[:, None, :], qb[:, None, :], tt, backend=backend, check=check)
    elif method == "screw":
        q, screw_p = _poses.sclerp(qa[:, None, :], arrays["p0"][:, None, :], qb[:, None, :], arrays["p1"][:, None, :],
                                   tt, backend=backend, check=check)
    elif method == "nlerp":
        q = _api.nlerp(qa[:, None, :], qb[:, None, :], tt, backend=backend, check=check)
    elif method == "frame-lerp":
        if frames0 is None:
            frames0 = np.swapaxes(_api.to_matrix(qa, backend=backend, check=False), -1, -2)
            frames1 = np.swapaxes(_api.to_matrix(qb, backend=backend, check=False), -1, -2)
        w = tt[None, :, None, None]
        out_frames = (1 - w) * frames0[:, None] + w * frames1[:, None]
        q = _api.from_matrix(np.swapaxes(out_frames, -1, -2), orthonormalize=True, backend=backend, check=check)
        q = _sign_continuous(q)
    else:  # euler-lerp
        e0 = _api.to_euler(qa, seq, backend=backend, check=False)
        e1 = _shorter_way_round(e0, _api.to_euler(qb, seq, backend=backend, check=False))
        w = tt[None, :, None]
        angles = (1 - w) * e0[:, None] + w * e1[:, None]
        q = _api.from_euler(seq, angles, backend=backend, check=check)
        q = _sign_continuous(q)
    p = screw_p
    if p0 is not None and screw_p is None:
        # (1 − t) p0 + t p1 for every pair and time as one batched (M, 2) @ (2, 3) product:
        # ~7× faster than broadcasting over a trailing axis of 3, and still exact at t = 0 and 1.
        # The result is written into recycled memory (as the kernels' results are): a fresh
        # (N, M, 3) array would pay the first touch of its pages, about as long as the product.
        weights = np.stack([1 - times, times], axis=1).astype(dtype)
        ends = np.stack([arrays["p0"], arrays["p1"]], axis=1)
        p = _pool.empty((len(ends), len(tt), 3), np.result_type(weights, ends))
        np.matmul(weights, ends, out=p)
    return Poses(t=times, q=np.asarray(q, dtype=dtype), p=p, frames=out_frames, method=method)


def _shorter_way_round(e0: np.ndarray, e1: np.ndarray) -> np.ndarray:
    """``e1`` with a whole turn added or taken where that brings an angle within π of ``e0``'s (the same
    rotation); an angle already within π stays exactly as it is, so the end of the lerp stays exact."""
    diff = e1 - e0
    return np.where(diff > np.pi, e1 - 2 * np.pi, np.where(diff < -np.pi, e1 + 2 * np.pi, e1))


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip samples along axis -2 so consecutive quaternions have a non-negative dot product."""
    if q.shape[-2] < 2:
        return q
    dots = np.sum(q[..., 1:, :] * q[..., :-1, :], axis=-1)
    signs = np.cumprod(np.where(dots < 0, -1, 1), axis=-1)
    out = q.copy()
    out[..., 1:, :] *= signs[..., None].astype(q.dtype)
    return out


# --------------------------------------------------------------------------- keyframe trajectories


def _left_jacobian(theta: np.ndarray, x: np.ndarray) -> np.ndarray:
    """J_l(θ) x for rotation vectors θ (..., 3): the world angular velocity of exp(θ(u)) is J_l(θ) θ'.

    J_l(θ) = I + (1 − cos ϑ)/ϑ² [θ]× + (ϑ − sin ϑ)/ϑ³ [θ]×²  (ϑ = |θ|; the left
    Jacobian of SO(3), e.g. Barfoot, *State Estimation for Robotics*, 2017, §7.1).  (1 − cos ϑ)/ϑ² = sinc²(ϑ/2)/2
    has no cancellation; (ϑ − sin ϑ)/ϑ³ uses its Taylor series below ϑ = 0.25.
    """
    n = np.linalg.norm(theta, axis=-1)
    c1 = 0.5 * _sinc(0.5 * n) ** 2
    n2 = n * n
    small = n < 0.25
    safe = np.where(small, 1.0, n)
    series = 1 / 6 - n2 / 120 + n2 * n2 / 5040 - n2 ** 3 / 362880 + n2 ** 4 / 39916800
    c2 = np.where(small, series, (safe - np.sin(safe)) / safe ** 3)
    tx = np.cross(theta, x)
    return x + c1[..., None] * tx + c2[..., None] * np.cross(theta, tx)


def _left_jacobian_inverse(theta: np.ndarray, x: np.ndarray) -> np.ndarray:
    """J_l(θ)⁻¹ x = x − ½ θ × x + c(ϑ) θ × (θ × x), c = (1 − (ϑ/2) cot(ϑ/2))/ϑ², valid for ϑ < 2π.

    Series c = 1/12 + ϑ²/720 + ϑ⁴/30240 + ϑ⁶/1209600 below ϑ = 0.25.
    """
    n = np.linalg.norm(theta, axis=-1)
    n2 = n * n
    small = n < 0.25
    safe = np.where(small, 1.0, n)
    half = 0.5 * safe
    series = 1 / 12 + n2 / 720 + n2 * n2 / 30240 + n2 ** 3 / 1209600
    c = np.where(small, series, (1.0 - half * np.cos(half) / np.sin(half)) / (safe * safe))
    tx = np.cross(theta, x)
    return x - 0.5 * tx + c[..., None] * np.cross(theta, tx)


def _take(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """a (B, K, ...) gathered at index (B, M) along axis 1 -> (B, M, ...)."""
    extra = a.ndim - 2
    idx = index.reshape(index.shape + (1,) * extra)
    return np.take_along_axis(a, idx, axis=1)


class Trajectory:
    """Piecewise interpolation through K keyframes, batched over B independent trajectories.

    Parameters
    ----------
    times : (K,) shared by all trajectories, or (B, K); strictly increasing per
        trajectory (else ValueError naming the index), K >= 2, finite.
    q : (B, K, 4) or (K, 4) (meaning B = 1) keyframe quaternions (x, y, z, w),
        any norm and any signs: they are normalized and each keyframe is flipped
        to the hemisphere of the previous one (q_k·q_{k−1} >= 0), so q and −q
        in the input give the same motion.
    p : optional keyframe positions (B, K, 3) or (K, 3).
    method :
        ``"slerp"`` — slerp between consecutive keyframes, the local parameter
        ``u = (t − t_i)/(t_{i+1} − t_i)``; C⁰, constant angular velocity on
        each segment (SciPy's ``Slerp``, batched).
        ``"squad"`` — Shoemake's spherical quadrangle (SIGGRAPH 1987 course
        notes "Quaternion calculus and fast animation"),
        ``squad(u) = slerp(slerp(q_i, q_{i+1}, u), slerp(s_i, s_{i+1}, u), 2u(1 − u))``
        with inner control points corrected for non-uniform knot spacing so the
        curve is C¹ *in time*::

            s_i = q_i exp(−(h_{i−1} log(q_i⁻¹ q_{i+1}) + h_i log(q_i⁻¹ q_{i−1})) / (2 (h_{i−1} + h_i)))

        with h_i = t_{i+1} − t_i.  For uniform spacing this is Shoemake's
        ``s_i = q_i exp(−(log(q_i⁻¹ q_{i+1}) + log(q_i⁻¹ q_{i−1}))/4)``.
        Derivation: at u = 0 the squad's body-frame derivative is
        ``q_i⁻¹ dq/du = A + 2S`` and at u = 1 of the previous segment ``−C − 2S``
        (A = log(q_i⁻¹ q_{i+1}), C = log(q_i⁻¹ q_{i−1}), S = log(q_i⁻¹ s_i));
        equating ``(A + 2S)/h_i = (−C − 2S)/h_{i−1}`` gives S above, and the
        common tangent ``q_i⁻¹ dq/dt = (A − C)/(h_{i−1} + h_i)``, i.e. the
        angular velocity at the knot is
        ``ω(t_i) = R(q_i) (rotvec(q_i⁻¹ q_{i+1}) − rotvec(q_i⁻¹ q_{i−1})) / (t_{i+1} − t_{i−1})``
        on both sides — the central difference in the tangent space at q_i,
        the same tangent-length adjustment for uneven key spacing as Kochanek &
        Bartels's (SIGGRAPH 1984) for zero tension, continuity and bias.  End condition: s_0 = q_0 and
        s_{K−1} = q_{K−1}, so the end velocities are those of the end chords
        (with K = 2 squad is slerp).
    positions :
        ``"linear"`` — ``(1 − u) p_i + u p_{i+1}``.
        ``"catmull-rom"`` — the Catmull–Rom spline whose knots are the keyframe
        times (Barry & Goldman 1988; for uniform times the classic uniform
        Catmull–Rom): cubic Hermite segments with the tangents
        ``m_i = (p_i − p_{i−1})/h_{i−1} − (p_{i+1} − p_{i−1})/(h_{i−1} + h_i) + (p_{i+1} − p_i)/h_i``
        (velocity per unit time, C¹ in time), ``m_0`` and ``m_{K−1}`` the end
        chords' velocities.  Not the centripetal variant: its knots come from
        point distances and would not pass the keyframes at their times.
    outside : what a sample time outside [t_0, t_{K−1}] of its trajectory gets.
        ``"raise"`` (default, as SciPy's ``Slerp``) — ValueError naming the
        first such time and the range.
        ``"clamp"`` — the pose is held at the end keyframe; velocities there are zero.
        ``"extrapolate"`` — the end segment's chord continues: slerp of its two
        keyframes at u < 0 or u > 1 (constant angular velocity) and positions
        on the line through them (constant velocity), for every method.  Since
        squad and Catmull–Rom end with the end chord's velocities, this is C¹
        for them too.  A sample more than ``quatpose._validation.PARAMETER_LIMIT``
        end-segment lengths away (1e4 in float32, 1e8 in float64) raises
        ValueError, as slerp's ``t`` does.
    backend, check : as everywhere in quatpose.

    Calling the trajectory with sample times (M,) (shared) or (B, M) gives
    :class:`Poses` with ``q`` (B, M, 4); samples outside the keyframe times are
    handled as ``outside`` says.  The dtype of the rotations, positions and velocities follows ``q``
    (and ``p``); times stay float64 whatever it is (keyframe and sample times, ``Poses.t``, and the local
    parameter u, cast to the compute dtype only for the kernels), so absolute timestamps such as
    1305031040.10 s keep their resolution with float32 keyframes.
    """

    def __new__(cls, times: Any = None, q: Any = None, p: Any = None, **options: Any):
        if cls is Trajectory and any(_dask.is_dask_array(a) for a in (times, q, p)):
            return super().__new__(_dask.trajectory_class(cls))  # keyframes in blocks, see its doc
        return super().__new__(cls)

    def __init__(self, times: Any, q: Any, p: Any = None, *, method: str = "slerp", positions: str = "linear",
                 outside: str = "raise", backend: str = "auto", check: bool = True):
        self.method = _method("method", method, TRAJECTORY_METHODS)
        self.positions = _method("positions", positions, POSITION_METHODS)
        self.outside = _method("outside", outside, OUTSIDE_MODES)
        self.backend = backend
        qa = v.as_numeric_array("q", q)
        if qa.ndim == 2 and qa.shape[1] == 4:
            qa = qa[None]
        elif qa.ndim != 3 or qa.shape[2] != 4:
            raise _shape_error("q", "(B, K, 4) or (K, 4)", qa)
        b, k = qa.shape[:2]
        if k < 2:
            raise ValueError(f"A trajectory needs at least 2 keyframes; `q` has shape {v._shape_str(qa.shape)}.")
        values, arrays = [q], [qa]
        pa = None
        if p is not None:
            pa = v.as_numeric_array("p", p)
            if pa.ndim == 2 and pa.shape == (k, 3):
                pa = pa[None]
            elif pa.ndim != 3 or pa.shape[1:] != (k, 3) or pa.shape[0] not in (1, b):
                raise _shape_error("p", f"({b}, {k}, 3) or ({k}, 3) to match `q`", pa)
            values.append(p)
            arrays.append(pa)
        self.dtype = v.compute_dtype(values, arrays)

        ta = v.as_numeric_array("times", times).astype(np.float64)
        if ta.shape != (k,) and ta.shape != (b, k):
            raise _shape_error("times", f"({k},) or ({b}, {k}) to match `q` {v._shape_str(qa.shape)}", ta)
        v.check_increasing_times("times", ta)
        self.times = ta
        self._h = np.broadcast_to(np.diff(ta, axis=-1), (b, k - 1))  # (B, K-1) segment durations, float64

        qn = _api.normalize(np.ascontiguousarray(qa, dtype=self.dtype), backend=backend, check=check)
        self.q = _sign_continuous(qn)  # (B, K, 4), hemisphere-continuous keyframes
        self.p = None if pa is None else np.ascontiguousarray(np.broadcast_to(pa, (b, k, 3)), dtype=self.dtype)

        # Per-segment world angular velocity per unit u of the chord slerp: rotvec(q_{i+1} q_i*).
        qc = _api.conjugate(self.q[:, :-1], backend=backend)
        self._chord = _rotvec(_api.multiply(self.q[:, 1:], qc, backend=backend), backend)  # (B, K-1, 3)
        self.controls = None
        if self.method == "squad":
            self.controls = self._squad_controls()
            sc = _api.conjugate(self.controls[:, :-1], backend=backend)
            self._inner = _rotvec(_api.multiply(self.controls[:, 1:], sc, backend=backend), backend)
        self._tangents = None
        if self.p is not None and self.positions == "catmull-rom":
            self._tangents = self._catmull_rom_tangents()

    # ----------------------------------------------------------------- set-up

    @property
    def batch(self) -> int:
        """B, the number of trajectories."""
        return self.q.shape[0]

    def _squad_controls(self) -> np.ndarray:
        """Inner control points s (B, K, 4), with the non-uniform spacing correction (see the class doc)."""
        q = self.q
        s = q.copy()
        if q.shape[1] > 2:
            qi = q[:, 1:-1]
            conj = _api.conjugate(qi, backend=self.backend)
            # half rotation vectors = log of the body-frame relative rotations
            a = 0.5 * _rotvec(_api.multiply(conj, q[:, 2:], backend=self.backend), self.backend)
            c = 0.5 * _rotvec(_api.multiply(conj, q[:, :-2], backend=self.backend), self.backend)
            h_prev = self._h[:, :-1, None]
            h_next = self._h[:, 1:, None]
            log_s = -(h_prev * a + h_next * c) / (2.0 * (h_prev + h_next))
            s[:, 1:-1] = _api.multiply(qi, _exp_half(log_s).astype(q.dtype), backend=self.backend)
        return s

    def _catmull_rom_tangents(self) -> np.ndarray:
        p = self.p.astype(np.float64)
        h = self._h[..., None]
        chord = (p[:, 1:] - p[:, :-1]) / h  # (B, K-1, 3)
        m = np.empty_like(p)
        m[:, 0] = chord[:, 0]
        m[:, -1] = chord[:, -1]
        if p.shape[1] > 2:
            span = (p[:, 2:] - p[:, :-2]) / (h[:, :-1] + h[:, 1:])
            m[:, 1:-1] = chord[:, :-1] - span + chord[:, 1:]
        return m

    # ----------------------------------------------------------------- sampling

    def _locate(self, times: Any):
        """(sample times (M,) or (B, M) as given, segment (B, M), u (B, M) float64, moving (B, M), h (B, M)).

        ``moving`` is False where a sample is held at an end keyframe (``outside="clamp"``)."""
        s = v.as_numeric_array("times", times).astype(np.float64)
        b, k = self.q.shape[:2]
        if s.ndim == 0:
            s = s[None]
        if not (s.ndim == 1 or (s.ndim == 2 and s.shape[0] == b)):
            raise _shape_error("times", f"(M,) or ({b}, M)", s)
        v.check_finite("times", s)
        knots = self.times
        full = np.broadcast_to(s, (b, s.shape[-1]))
        lo, hi = np.broadcast_to(knots[..., :1], (b, 1)), np.broadcast_to(knots[..., -1:], (b, 1))
        inside = (full >= lo) & (full <= hi)
        if self.outside == "raise" and not inside.all():
            raise _outside_error(s, full, inside, lo, hi, per_trajectory=knots.ndim == 2 and b > 1)
        clamped = np.clip(full, lo, hi)
        if knots.ndim == 1:
            seg = np.searchsorted(knots, clamped, side="right") - 1
        else:
            seg = _searchsorted_rows(knots, clamped) - 1
        seg = np.clip(seg, 0, k - 2)
        t0 = np.take_along_axis(np.broadcast_to(knots, (b, k)), seg, axis=1)
        h = np.take_along_axis(self._h, seg, axis=1)
        u = np.clip((clamped - t0) / h, 0.0, 1.0)
        if self.outside == "extrapolate":  # u < 0 or u > 1 on the end segments
            u = np.where(inside, u, (full - t0) / h)
            _check_extrapolation(s, full, u, self.dtype)
            return s, seg, u, np.ones_like(inside), h
        return s, seg, u, inside, h

    def _evaluate(self, seg: np.ndarray, u: np.ndarray):
        """(q (B, M, 4), and for squad the intermediates a, b, w)."""
        be = self.backend
        uu = u.astype(self.dtype)
        qa, qb = _take(self.q, seg), _take(self.q, seg + 1)
        if self.method == "slerp":
            return _api.slerp(qa, qb, uu, backend=be, check=False), None
        beyond = (u < 0) | (u > 1)  # extrapolated samples: squad's formula is for 0 <= u <= 1 only
        inner = np.clip(u, 0.0, 1.0)
        uu = inner.astype(self.dtype)
        a = _api.slerp(qa, qb, uu, backend=be, check=False)
        sa, sb = _take(self.controls, seg), _take(self.controls, seg + 1)
        bb = _api.slerp(sa, sb, uu, backend=be, check=False)
        w = 2.0 * inner * (1.0 - inner)
        q = _api.slerp(a, bb, w.astype(self.dtype), backend=be, check=False)
        if beyond.any():  # the end chord's slerp continues (squad ends with the chord's velocity)
            q = np.array(q, copy=True)
            q[beyond] = _api.slerp(qa[beyond], qb[beyond], u[beyond].astype(self.dtype), backend=be, check=False)
        return q, (a, bb, w)

    @_dask.sampling
    def __call__(self, times: Any) -> Poses:
        """Poses at the sample times (M,) or (B, M): ``q`` (B, M, 4), ``p`` (B, M, 3) or None."""
        s, seg, u, _, h = self._locate(times)
        q, _ = self._evaluate(seg, u)
        p = None
        if self.p is not None:
            p = self._positions(seg, u, h, derivative=False)
        return Poses(t=s, q=np.asarray(q, self.dtype), p=p, method=self.method)

    def _positions(self, seg, u, h, derivative: bool) -> np.ndarray:
        p = self.p.astype(np.float64)
        pa, pb = _take(p, seg), _take(p, seg + 1)
        uu = u[..., None]
        hh = h[..., None]
        line = (pb - pa) / hh if derivative else (1.0 - uu) * pa + uu * pb
        if self.positions == "linear":
            out = line
        else:
            ma, mb = _take(self._tangents, seg) * hh, _take(self._tangents, seg + 1) * hh  # per unit u
            u2, u3 = uu * uu, uu * uu * uu
            if derivative:
                out = ((6 * u2 - 6 * uu) * pa + (3 * u2 - 4 * uu + 1) * ma + (-6 * u2 + 6 * uu) * pb
                       + (3 * u2 - 2 * uu) * mb) / hh
            else:
                out = ((2 * u3 - 3 * u2 + 1) * pa + (u3 - 2 * u2 + uu) * ma + (-2 * u3 + 3 * u2) * pb
                       + (u3 - u2) * mb)
            # extrapolated samples continue on the end chord's line (the spline ends with its velocity)
            out = np.where((uu < 0) | (uu > 1), line, out)
        return out.astype(self.dtype)

    @_dask.sampling
    def velocity(self, times: Any) -> np.ndarray:
        """Linear velocity (B, M, 3) of the positions per unit time (zero where ``outside="clamp"`` holds a sample)."""
        if self.p is None:
            raise ValueError("This trajectory has no positions (`p` was not given).")
        s, seg, u, moving, h = self._locate(times)
        out = self._positions(seg, u, h, derivative=True)
        return np.where(moving[..., None], out, 0).astype(self.dtype)

    @_dask.sampling
    def angular_velocity(self, times: Any) -> np.ndarray:
        """Angular velocity (B, M, 3) in the world frame (F), rad per unit time; analytic for both methods.

        ``ω`` with ``dq/dt = ½ (0, ω) ⊗ q``.  slerp: constant per segment,
        ``rotvec(q_{i+1} q_i⁻¹) / h_i``.  squad: writing ``q = exp(ρ) a`` with
        ``a = slerp(q_i, q_{i+1}, u)``, ``b = slerp(s_i, s_{i+1}, u)``,
        ``m = rotvec(b a⁻¹)``, ``ρ = w m``, ``w = 2u(1 − u)``:
        ``ω_u = J_l(ρ) (w' m + w J_l(m)⁻¹ (ω_b − R(b a⁻¹) ω_a)) + R(q a⁻¹) ω_a``
        with ω_a, ω_b the (constant) world angular velocities of the two
        slerps per unit u and J_l the left Jacobian of SO(3); ``ω = ω_u / h_i``.
        At a knot both sides give
        ``R(q_i) (rotvec(q_i⁻¹ q_{i+1}) − rotvec(q_i⁻¹ q_{i−1})) / (t_{i+1} − t_{i−1})`` (C¹).  Zero where ``outside="clamp"`` holds a sample; the end chord's when extrapolated.
        """
        s, seg, u, moving, h = self._locate(times)
        be = self.backend
        omega_a = _take(self._chord, seg)  # per unit u, world
        if self.method == "slerp":
            omega = omega_a
        else:
            q, (a, b, w) = self._evaluate(seg, u)
            omega_b = _take(self._inner, seg)
            a_conj = _api.conjugate(a, backend=be)
            e = _api.multiply(b, a_conj, backend=be)  # b a⁻¹, w >= 0 iff a·b >= 0 (slerp's shorter arc)
            m = _rotvec(e, be)
            omega_e = omega_b - np.asarray(_api.rotate(e, omega_a.astype(self.dtype), backend=be, check=False),
                                           np.float64)
            m_dot = _left_jacobian_inverse(m, omega_e)
            w_dot = (2.0 - 4.0 * u)[..., None]
            ww = w[..., None]
            rho = ww * m
            rho_dot = w_dot * m + ww * m_dot
            carry = _api.multiply(q, a_conj, backend=be)  # exp(ρ)
            omega = _left_jacobian(rho, rho_dot) + np.asarray(
                _api.rotate(carry, omega_a.astype(self.dtype), backend=be, check=False), np.float64)
            omega = np.where(((u < 0) | (u > 1))[..., None], omega_a, omega)  # extrapolated: the end chord's
        omega = omega / h[..., None]
        return np.where(moving[..., None], omega, 0.0).astype(self.dtype)


def _outside_error(s: np.ndarray, full: np.ndarray, inside: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   per_trajectory: bool) -> ValueError:
    """The error of ``outside="raise"``: how many samples are outside, the first one, and its range."""
    b, m = np.unravel_index(int(np.argmax(~inside)), inside.shape)
    index = f"[{m}]" if s.ndim == 1 else f"[{b}, {m}]"
    of = f" of trajectory {b}" if per_trajectory else ""
    count = int(np.count_nonzero(~inside)) if s.ndim == 2 else int(np.count_nonzero(~inside.all(axis=0)))
    return ValueError(
        f"`times` has {count} of {s.size} samples outside the keyframe times{of} [{float(lo[b, 0])!r}, "
        f"{float(hi[b, 0])!r}]; the first is times{index} = {float(full[b, m])!r}.  Pass outside=\"clamp\" to "
        "hold the end poses there or outside=\"extrapolate\" to continue the end segments."
    )


def _check_extrapolation(s: np.ndarray, full: np.ndarray, u: np.ndarray, dtype: np.dtype) -> None:
    """ValueError for a sample farther from the keyframes than slerp extrapolates accurately."""
    limit = v.PARAMETER_LIMIT[np.dtype(dtype)]
    far = np.abs(u) > limit
    if far.any():
        b, m = np.unravel_index(int(np.argmax(far)), far.shape)
        index = f"[{m}]" if s.ndim == 1 else f"[{b}, {m}]"
        raise ValueError(
            f"`times{index}` = {float(full[b, m])!r} is {float(abs(u[b, m])):.3g} end-segment lengths outside the "
            f"keyframe times; in {np.dtype(dtype).name} extrapolation goes at most {limit:g} of them."
        )


def _searchsorted_rows(knots: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Row-wise ``np.searchsorted(knots[b], samples[b], side="right")``, vectorized over b.

    One stable ``argsort`` per row of the merged (knots, samples) array: knots
    come first, so a knot equal to a sample sorts before it (side="right");
    the number of knots before each sample is a cumulative sum.  Exact (no
    offsets added to the times).
    """
    k = knots.shape[1]
    merged = np.concatenate([knots, samples], axis=1)
    order = np.argsort(merged, axis=1, kind="stable")
    count = np.cumsum(order < k, axis=1)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(merged.shape[1]), order.shape), axis=1)
    return np.take_along_axis(count, rank[:, k:], axis=1)


# --------------------------------------------------------------------------- quality metrics


def _sequence_q(q: Any, name: str = "q") -> np.ndarray:
    if isinstance(q, Poses):
        q = q.q
    a = v.as_numeric_array(name, q)
    if a.ndim < 2 or a.shape[-1] != 4:
        raise _shape_error(name, "(..., M, 4)", a)
    return a.astype(np.float64)


@_api._with_conventions
def orthonormality_error(frames: Any) -> np.ndarray:
    """``max |F Fᵀ − I|`` per sample, float64 (...): 0 for an orthonormal frame.

    ``frames`` (..., 3, 3) with row k = the k-th axis vector (equivalently
    ``max |RᵀR − I|`` of R = Fᵀ with the axes as columns); the entries of
    ``F Fᵀ`` are the axis dot products, so this is the worst of the axis
    lengths' ``||v_k|² − 1|`` and the pairwise ``|v_j·v_k|``.  A :class:`Poses`
    gives its ``frames`` for frame-lerp, else the frames of its quaternions.
    """
    if isinstance(frames, Poses):
        frames = frames.axes()
    f = v.as_numeric_array("frames", frames)
    v.check_trailing("frames", f, (3, 3))
    f = f.astype(np.float64)
    gram = f @ np.swapaxes(f, -1, -2)
    return np.max(np.abs(gram - np.eye(3)), axis=(-2, -1))


@_api._with_conventions
def angular_speed_uniformity(q: Any) -> np.ndarray:
    """Per sequence (...), max/min of the rotation angle between consecutive samples; 1.0 is perfect.

    ``q`` (..., M, 4), M >= 2, sampled at *evenly spaced* times (or a
    :class:`Poses` from ``steps=``).  The angle is that of the relative
    rotation (sign-blind).  A sequence that does not move at all gives 1.0; one
    that stops somewhere (a zero step) while moving elsewhere gives inf.
    """
    a = _sequence_q(q)
    if a.shape[-2] < 2:
        raise _shape_error("q", "(..., M, 4) with M >= 2", a)
    steps = _rotation_angle(a[..., 1:, :], a[..., :-1, :])
    hi, lo = steps.max(axis=-1), steps.min(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = hi / lo
    return np.where(hi == 0, 1.0, np.where(lo == 0, np.inf, ratio))


@_api._with_conventions
def geodesic_deviation(q: Any, q0: Any, q1: Any) -> np.ndarray:
    """Per sequence (...), the largest angle (rad) from a sample to the shortest great arc from q0 to q1.

    ``q`` (..., M, 4); ``q0``, ``q1`` (..., 4) (broadcast against q's batch).
    The distance from a rotation to a point of the arc is the angle of their
    relative rotation (sign-blind, so the arc is that of the shorter path
    between the rotations, q1 flipped to q0's hemisphere).  Computed in the
    plane of q0 and q1 in R⁴: a sample whose (sign-chosen) projection falls
    inside the arc is ``2·atan2(|q⊥|, |q∥|)`` away, otherwise the nearer end is
    the closest point.  0 for slerp and nlerp (and frame-lerp, whose nearest
    rotations stay on the arc); > 0 for euler-lerp.
    """
    a = _unit64(_sequence_q(q))
    e0 = _unit64(v.as_numeric_array("q0", q0))[..., None, :]
    r1 = _unit64(v.as_numeric_array("q1", q1))[..., None, :]
    r1 = np.where(np.sum(e0 * r1, axis=-1, keepdims=True) < 0, -r1, r1)
    c = np.sum(e0 * r1, axis=-1, keepdims=True)
    d = r1 - c * e0
    # Twice (Gram–Schmidt): on a short arc |d| is about the arc's length, and after one pass the rounding
    # of c leaves e1 = d/|d| a component ~1e-16/|d| along q0, which would read as a deviation that large.
    d = d - np.sum(d * e0, axis=-1, keepdims=True) * e0
    dn = np.linalg.norm(d, axis=-1, keepdims=True)
    degenerate = dn[..., 0] < 1e-15
    e1 = d / np.where(dn == 0, 1.0, dn)
    arc = np.arctan2(dn[..., 0], c[..., 0])  # the arc's length on S³, in [0, π/2]
    x = np.sum(a * e0, axis=-1)
    y = np.sum(a * e1, axis=-1)
    flip = np.where(x < 0, -1.0, 1.0)  # ±q: take the sign whose projection lies towards q0
    x, y = x * flip, y * flip
    psi = np.arctan2(y, x)
    perp = np.linalg.norm(a - (x * flip)[..., None] * e0 - (y * flip)[..., None] * e1, axis=-1)
    in_arc = (psi >= 0) & (psi <= arc) & ~degenerate
    to_arc = 2.0 * np.arctan2(perp, np.hypot(x, y))
    to_ends = np.minimum(_rotation_angle(a, e0), _rotation_angle(a, r1))
    return np.max(np.where(in_arc, to_arc, to_ends), axis=-1)


@_api._with_conventions
def frame_dependence(method: str, q0: Any, q1: Any, steps: int, rotation: Any, *, seq: str = "xyz",
                     backend: str = "auto") -> np.ndarray:
    """How much a method depends on the reference frame F: (N,) largest angle (rad), float64.

    The poses G, H (quaternions q0, q1 relative to F, (N, 4) or (4,)) are
    re-expressed relative to the rotated frame F' = rotation·F (``r⁻¹ q``),
    interpolated there with ``method`` (``steps`` samples on [0, 1]), rotated
    back (``r q'``) and compared sample by sample with the interpolation done in
    F.  A frame-independent (coordinate-free) method gives 0 to rounding:
    slerp, nlerp and frame-lerp (its frames and their nearest rotations commute
    with a change of frame); euler-lerp does not.  ``rotation`` (4,) or (N, 4).
    The result is in rad of rotation angle (the metrics all are).
    """
    method = _method("method", method, METHODS)
    a0 = _pairs_array("q0", q0, (4,))
    a1 = _pairs_array("q1", q1, (4,))
    r = _pairs_array("rotation", rotation, (4,))
    dtype = v.compute_dtype([q0, q1, rotation], [a0, a1, r])
    a0, a1, r = a0.astype(dtype), a1.astype(dtype), _unit64(r).astype(dtype)
    direct = interpolate(a0, a1, steps, method=method, seq=seq, backend=backend)
    rinv = _api.conjugate(r, backend=backend)
    moved = interpolate(_api.multiply(rinv, a0, backend=backend), _api.multiply(rinv, a1, backend=backend), steps,
                        method=method, seq=seq, backend=backend)
    back = _api.multiply(r[:, None, :], moved.q, backend=backend)
    return np.max(_rotation_angle(back, direct.q), axis=-1)
