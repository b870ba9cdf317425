"""Conformance cases: the inputs of every op and how a backend's error is measured.

Shared by ``tests/test_conformance.py`` (which asserts the accuracy bar) and
``bench/accuracy.py`` (which writes the measured errors to docs/accuracy.md),
so both speak of the same inputs: 10⁵ random elements followed by the whole
edge corpus of :mod:`quatpose._edge_cases`.  The reference always runs in
float64 on exactly the inputs the backend saw (float32 inputs upcast), so the
error measured is the backend's alone.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import _api
from . import _poses as pose_api
from . import _edge_cases as edges

N_RANDOM = 100_000
TOL = {np.dtype(np.float32): 4 * float(np.finfo(np.float32).eps), np.dtype(np.float64): 1e-12}
"""The accuracy bar: max abs error on unit-scale outputs (relative where noted): 4 ulp of 1.0
(4.77e-7) in float32, 1e-12 in float64."""

NOT_YET_4_ULP = frozenset({"canonical", "to_rotvec", "from_rotvec", "angle_between", "pose_multiply", "pose_inverse",
                           "relative_pose", "transform_points", "to_dual_quaternion", "from_dual_quaternion",
                           "sclerp", "sclerp_grid"})
"""Ops whose float32 kernels are held to 1e-6 for now, not 4 ulp: the pose ops came in before the
4-ulp work and reach 5e-7 to 1e-6 on OpenCL and Dr.Jit (docs/accuracy.md)."""


def tolerance(op: str, dtype) -> float:
    """The accuracy bar of ``op`` in ``dtype`` (see :data:`TOL` and :data:`NOT_YET_4_ULP`)."""
    dtype = np.dtype(dtype)
    return 1e-6 if dtype == np.float32 and op in NOT_YET_4_ULP else TOL[dtype]


def _quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random non-unit quaternions (scale 0.5 … 2) followed by the edge corpus (scales 1e-30 … 1e30)."""
    q = rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, size=(n, 1))
    return np.concatenate([q, edges.quaternions()])


def _unit_scale_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """For the pure-algebra ops, whose outputs scale with the inputs: the corpus normalized."""
    q = np.concatenate([rng.normal(size=(n, 4)), edges.quaternions()])
    q = q / np.max(np.abs(q), axis=1, keepdims=True)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _pairs_and_times(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random pairs and times in [-0.25, 1.25], then every corpus pair at every corpus time."""
    e0, e1 = edges.slerp_pairs()
    times = edges.slerp_times()
    k = len(times)
    return (np.concatenate([rng.normal(size=(n, 4)), np.repeat(e0, k, axis=0)]),
            np.concatenate([rng.normal(size=(n, 4)), np.repeat(e1, k, axis=0)]),
            np.concatenate([rng.uniform(-0.25, 1.25, size=n), np.tile(times, len(e0))]))


def _rotate_inputs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    q = _quaternions(rng, n)
    corpus_v = edges.vectors()
    v = np.concatenate([rng.normal(size=(n, 3)) * 10, np.resize(corpus_v, (len(q) - n, 3))])
    return q, v


def _matrices(rng: np.random.Generator, n: int) -> tuple[np.ndarray]:
    random = _api.to_matrix(rng.normal(size=(n, 4)), backend="numpy")
    return (np.concatenate([random, edges.matrices()]),)


def _axis_angles(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    axis, angle = edges.axis_angles()
    return (np.concatenate([rng.normal(size=(n, 3)), axis]),
            np.concatenate([rng.uniform(-2 * np.pi, 2 * np.pi, n), angle]))


def _positions(rng: np.random.Generator, k: int) -> np.ndarray:
    """k positions: unit-scale random ones, every tenth 1e3 larger, with the edge vectors (zero, huge,
    tiny, mixed scales) spread over every seventh row."""
    p = rng.normal(size=(k, 3))
    p[::10] *= 1e3
    corpus = edges.vectors()
    p[3::7] = np.resize(corpus, (len(p[3::7]), 3))
    return p


def _poses(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    q = _quaternions(rng, n)
    return q, _positions(rng, len(q))


def _pose_pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """(qa, pa, qb, pb): random poses and the corpus quaternions with shuffled partners."""
    qa, pa = _poses(rng, n)
    qb, pb = _poses(rng, n)
    return qa, pa, qb[::-1].copy(), pb


def _screws(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """(qa, pa, qb, pb, t): the slerp pairs and times with positions; by row, a fifth each with equal
    positions, both at the origin (pure rotations), equal rotations (pure translations), long translations."""
    qa, qb, t = _pairs_and_times(rng, n)
    k = len(qa)
    pa, pb = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
    kind = np.arange(k) % 5
    pb[kind == 1] = pa[kind == 1]
    pa[kind == 2] = pb[kind == 2] = 0.0
    qb[kind == 3] = qa[kind == 3]
    pb[kind == 4] = pa[kind == 4] + 1e3 * rng.normal(size=(int(np.sum(kind == 4)), 3))
    return qa, pa, qb, pb, t


def _rotvecs(rng: np.random.Generator, n: int) -> tuple[np.ndarray]:
    """Random rotation vectors of length up to 4π, the corpus's (angles toward 0 and π), and those
    lengthened by 2π (the same rotations, w < 0)."""
    random = rng.normal(size=(n, 3))
    random *= rng.uniform(0, 4 * np.pi, size=(n, 1)) / np.linalg.norm(random, axis=1, keepdims=True)
    corpus = pose_api.to_rotvec(edges.quaternions(), backend="numpy")
    length = np.linalg.norm(corpus, axis=1, keepdims=True)
    longer = corpus * np.where(length > 0, (length + 2 * np.pi) / np.where(length > 0, length, 1), 1)
    return (np.concatenate([random, corpus, longer]),)


def _dual_quaternions(rng: np.random.Generator, n: int) -> tuple[np.ndarray]:
    """Unit dual quaternions of random and corpus rotations with positions up to 1e3, scaled by 0.5 … 2
    and, the corpus, 1e-15 … 1e15 (a scaled dual quaternion is the same pose)."""
    q = _quaternions(rng, n)
    p = rng.normal(size=(len(q), 3)) * 10.0 ** rng.uniform(-3, 3, size=(len(q), 1))
    dq = pose_api.to_dual_quaternion(q, p, backend="numpy")
    scale = np.concatenate([rng.uniform(0.5, 2.0, n), 10.0 ** rng.uniform(-15, 15, len(q) - n)])
    return (dq * scale[:, None],)


def pose_error(args, got, want, extra: tuple = ()) -> np.ndarray:
    """Quaternion outputs: absolute; the others (positions, dual quaternions) relative to the row's
    largest position, input, output or ``extra``, when that is above 1 (positions have any scale)."""
    got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
    vectors = [_rows(a) for a in args if a.shape[1:] == (3,)] + [_rows(w) for w in want if w.shape[1:] != (4,)]
    vectors += [_rows(x) for x in extra]
    scale = np.maximum(1.0, np.max([np.abs(x).max(axis=1) for x in vectors], axis=0)) if vectors else 1.0
    errors = [np.abs(_rows(g) - _rows(w)).max(axis=1) / (1.0 if w.shape[1:] == (4,) else scale)
              for g, w in zip(got, want)]
    return np.max(errors, axis=0)


def sclerp_error(args, got, want) -> np.ndarray:
    """:func:`pose_error` with the extrapolated displacement t (pb − pa) in the scale: outside [0, 1]
    positions are found as pa + t (pb − pa) plus the screw's bend, whose rounding grows like |t|."""
    qa, pa, qb, pb, t = args
    return pose_error(args, got, want, (t[:, None] * (pb - pa),))


def same_up_to_sign(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Per-row max abs difference between quaternions, ±q being the same rotation."""
    got = np.asarray(got, np.float64)
    return np.minimum(np.abs(got - want).max(axis=-1), np.abs(got + want).max(axis=-1))


def _rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    return x.reshape(len(x), -1)


def abs_error(args, got, want) -> np.ndarray:
    got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
    return np.max([np.abs(_rows(g) - _rows(w)).max(axis=1) for g, w in zip(got, want)], axis=0)


def relative_error(args, got, want) -> np.ndarray:
    """For outputs that scale with the input (norm, inverse of 1e±30 quaternions)."""
    want_rows = _rows(want)
    scale = np.maximum(np.abs(want_rows).max(axis=1), np.finfo(np.float64).tiny)
    return np.abs(_rows(got) - want_rows).max(axis=1) / scale


def rotate_error(args, got, want) -> np.ndarray:
    """Relative to the vector's length (the bar is relative for rotate)."""
    scale = np.maximum(np.linalg.norm(args[1], axis=-1), np.finfo(np.float64).tiny)
    return np.abs(_rows(got) - want).max(axis=-1) / scale


def from_matrix_error(args, got, want) -> np.ndarray:
    if np.any(got[..., 3] < 0):
        return np.where(got[..., 3] < 0, np.inf, 0.0)  # w >= 0 is part of the contract
    # At 180° (w = 0) both signs of the axis satisfy w >= 0.
    return same_up_to_sign(got, want)


def axis_angle_error(args, got, want) -> np.ndarray:
    (axis, angle), (ref_axis, ref_angle) = got, want
    axis = np.asarray(axis, np.float64)
    axis_err = np.abs(axis - ref_axis).max(axis=-1)
    # At 180° (w = 0) the axis sign is a free choice: ±axis is the same rotation.
    half_turn = ref_angle > np.pi - 1e-5
    flipped = np.abs(axis + ref_axis).max(axis=-1)
    axis_err = np.where(half_turn, np.minimum(axis_err, flipped), axis_err)
    return np.maximum(axis_err, np.abs(np.asarray(angle, np.float64) - ref_angle))


def rotvec_error(args, got, want) -> np.ndarray:
    """Absolute; at 180° (w = 0) ±θu are the same rotation and either sign is right."""
    got = np.asarray(got, np.float64)
    err = np.abs(got - want).max(axis=-1)
    half_turn = np.linalg.norm(want, axis=-1) > np.pi - 1e-5
    return np.where(half_turn, np.minimum(err, np.abs(got + want).max(axis=-1)), err)


def euler_error(seq: str) -> Callable:
    proper = seq[0].lower() == seq[2].lower()

    def error(args, got, want) -> np.ndarray:
        d = np.asarray(got, np.float64) - want
        angle_err = np.abs(np.arctan2(np.sin(d), np.cos(d))).max(axis=-1)
        # Near gimbal lock the split between the first and third angle is
        # ill-conditioned; what must agree there is the rotation the angles give.
        middle = want[:, 1]
        lock_distance = np.minimum(np.abs(middle), np.abs(np.pi - middle)) if proper else np.abs(np.pi / 2 - np.abs(middle))
        rebuilt = _api.from_euler(seq, np.asarray(got, np.float64), backend="numpy")
        q = _api.normalize(args[0], backend="numpy")
        return np.where(lock_distance < 1e-3, same_up_to_sign(rebuilt, q), angle_err)

    return error


@dataclass
class Case:
    """One op's inputs (float64, before casting to the tested dtype) and its error measure."""

    op: str  # public function name
    make: Callable[[np.random.Generator, int], tuple]
    error: Callable = abs_error
    seq: str | None = None
    keep: Callable[[tuple], np.ndarray] | None = None  # rows valid once cast to the tested dtype

    def call(self, args: tuple, backend: str):
        func = getattr(_api, self.op, None) or getattr(pose_api, self.op)
        if self.op == "from_euler":
            return func(self.seq, *args, backend=backend)
        if self.op == "to_euler":
            return func(*args, self.seq, backend=backend)
        return func(*args, backend=backend)


def _normal_range(args: tuple) -> np.ndarray:
    """|q| in the normal range of its dtype: float32 subnormal quaternions have no
    accurate norm and no representable inverse, so they are not a fair test."""
    q = args[0]
    return np.max(np.abs(q), axis=1) >= np.finfo(q.dtype).tiny


def _nonzero_axis(args: tuple) -> np.ndarray:
    """Axes of 1e-300 are valid in float64 but round to zero in float32."""
    return np.any(args[0] != 0, axis=1)


def _one(make_q):
    return lambda rng, n: (make_q(rng, n),)


CASES: dict[str, Case] = {
    "multiply": Case("multiply", lambda r, n: (_unit_scale_quaternions(r, n), _unit_scale_quaternions(r, n)[::-1])),
    "conjugate": Case("conjugate", _one(_unit_scale_quaternions)),
    "inverse": Case("inverse", _one(_quaternions), relative_error, keep=_normal_range),
    "norm": Case("norm", _one(_quaternions), relative_error, keep=_normal_range),
    "normalize": Case("normalize", _one(_quaternions)),
    "left_matrix": Case("left_matrix", _one(_unit_scale_quaternions)),
    "right_matrix": Case("right_matrix", _one(_unit_scale_quaternions)),
    "rotate": Case("rotate", _rotate_inputs, rotate_error),
    "to_matrix": Case("to_matrix", _one(_quaternions)),
    "to_matrix4": Case("to_matrix4", lambda r, n: (_quaternions(r, n), r.normal(size=(n + len(edges.quaternions()), 3)))),
    "from_matrix": Case("from_matrix", _matrices, from_matrix_error),
    "from_axis_angle": Case("from_axis_angle", _axis_angles, keep=_nonzero_axis),
    "to_axis_angle": Case("to_axis_angle", _one(_quaternions), axis_angle_error),
    "nlerp": Case("nlerp", _pairs_and_times),
    "slerp": Case("slerp", _pairs_and_times),
    "canonical": Case("canonical", _one(_quaternions), relative_error),
    "to_rotvec": Case("to_rotvec", _one(_quaternions), rotvec_error),
    "from_rotvec": Case("from_rotvec", _rotvecs),
    "angle_between": Case("angle_between", lambda r, n: _pairs_and_times(r, n)[:2]),
    "pose_multiply": Case("pose_multiply", _pose_pairs, pose_error),
    "pose_inverse": Case("pose_inverse", _poses, pose_error),
    "relative_pose": Case("relative_pose", _pose_pairs, pose_error),
    "transform_points": Case("transform_points", lambda r, n: (*_poses(r, n), _positions(r, n + len(edges.quaternions()))),
                             pose_error),
    "to_dual_quaternion": Case("to_dual_quaternion", _poses, pose_error),
    "from_dual_quaternion": Case("from_dual_quaternion", _dual_quaternions, pose_error),
    "sclerp": Case("sclerp", _screws, sclerp_error),
}
for _seq in edges.euler_sequences():
    CASES[f"from_euler_{_seq}"] = Case(
        "from_euler",
        lambda r, n, s=_seq: (np.concatenate([r.uniform(-np.pi, np.pi, (n, 3)), edges.euler_angles(s)]),),
        seq=_seq)
    CASES[f"to_euler_{_seq}"] = Case(
        "to_euler",
        lambda r, n, s=_seq: (np.concatenate([_quaternions(r, n),
                                              _api.from_euler(s, edges.euler_angles(s), backend="numpy")]),),
        euler_error(_seq), seq=_seq)


@dataclass
class Measurement:
    """A backend's errors on one case: per-element error and the inputs behind the worst."""

    case: str
    backend: str
    dtype: np.dtype
    error: np.ndarray
    outputs: tuple = field(repr=False, default=())
    inputs: tuple = field(repr=False, default=())

    @property
    def worst(self) -> int:
        return int(np.argmax(self.error))


@functools.lru_cache(maxsize=2)
def _reference(name: str, dtype: np.dtype, n_random: int) -> tuple[tuple, object]:
    """Case ``name``'s inputs in ``dtype``, upcast to float64, and the reference's outputs on them (read-only).

    They are the same for every backend, and the suite and bench/accuracy.py take the backends
    of one case one after the other: the two dtypes of the case being measured are kept.
    """
    case = CASES[name]
    rng = np.random.default_rng(sum(map(ord, name)))  # fixed per case, independent of hash seeds
    inputs = tuple(np.asarray(a).astype(dtype) for a in case.make(rng, n_random))
    if case.keep is not None:
        rows = case.keep(inputs)
        inputs = tuple(a[rows] for a in inputs)
    upcast = tuple(a.astype(np.float64) for a in inputs)
    want = case.call(upcast, "numpy")
    for a in (*upcast, *(want if isinstance(want, tuple) else (want,))):
        a.flags.writeable = False
    return upcast, want


def measure(name: str, backend: str, dtype, n_random: int = N_RANDOM) -> Measurement:
    """Run case ``name`` on ``backend`` in ``dtype`` and measure it against the float64 reference."""
    case = CASES[name]
    dtype = np.dtype(dtype)
    upcast, want = _reference(name, dtype, n_random)
    inputs = tuple(a.astype(dtype) for a in upcast)  # exact: fresh, writable arrays of the case's values
    got = case.call(inputs, backend)
    outputs = got if isinstance(got, tuple) else (got,)
    return Measurement(name, backend, dtype, case.error(upcast, got, want), outputs, upcast)
