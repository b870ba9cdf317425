"""Every row of docs/errors.md: a bad input and what it gets, on every backend.

Each test is named in the table's last column.  Backends come from
``tests/conftest.py`` (``any_backend``: numpy, warp, opencl, drjit; skipped
with the reason where one cannot run, failed under ``CI``); the dtype is
parametrized here and skipped where a device lacks it.
"""
from __future__ import annotations

import importlib
import json
import re
import os
import subprocess
import sys

import numpy as np
import pytest

import quatpose
from quatpose import _validation as v

from quatpose import _backends as registry

DTYPES = (np.float32, np.float64)
TOL = {np.dtype(np.float32): 1e-6, np.dtype(np.float64): 1e-12}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def dtype_or_skip(backend: str, dtype) -> np.dtype:
    module, device = registry.resolve(backend, np.dtype(np.float32), 1)
    if not module.supports_dtype(device, np.dtype(dtype)):
        pytest.skip(f"{module.describe(device)} does not support {np.dtype(dtype).name}")
    return np.dtype(dtype)


# --------------------------------------------------------------------------- the ops

CHECKED = {"inverse", "normalize", "rotate", "to_matrix", "to_matrix4", "from_matrix", "from_frame",
           "from_axis_angle", "to_axis_angle", "from_euler", "to_euler", "nlerp", "slerp", "slerp_grid"}
"""Public functions with ``check=``; the others (pure algebra) validate nothing per element."""

CALL = {
    "multiply": lambda a, **k: quatpose.multiply(a[0], a[1], **k),
    "conjugate": lambda a, **k: quatpose.conjugate(a[0], **k),
    "inverse": lambda a, **k: quatpose.inverse(a[0], **k),
    "norm": lambda a, **k: quatpose.norm(a[0], **k),
    "normalize": lambda a, **k: quatpose.normalize(a[0], **k),
    "left_matrix": lambda a, **k: quatpose.left_matrix(a[0], **k),
    "right_matrix": lambda a, **k: quatpose.right_matrix(a[0], **k),
    "rotate": lambda a, **k: quatpose.rotate(a[0], a[1], **k),
    "to_matrix": lambda a, **k: quatpose.to_matrix(a[0], **k),
    "to_matrix4": lambda a, **k: quatpose.to_matrix4(a[0], a[1], **k),
    "from_matrix": lambda a, **k: quatpose.from_matrix(a[0], **k),
    "from_frame": lambda a, **k: quatpose.from_frame(a[0], a[1], **k),
    "from_axis_angle": lambda a, **k: quatpose.from_axis_angle(a[0], a[1], **k),
    "to_axis_angle": lambda a, **k: quatpose.to_axis_angle(a[0], **k),
    "from_euler": lambda a, **k: quatpose.from_euler("zyx", a[0], **k),
    "to_euler": lambda a, **k: quatpose.to_euler(a[0], "XZX", **k),
    "nlerp": lambda a, **k: quatpose.nlerp(a[0], a[1], a[2], **k),
    "slerp": lambda a, **k: quatpose.slerp(a[0], a[1], a[2], **k),
    "slerp_grid": lambda a, **k: quatpose.slerp(a[0], a[1], a[2], **k),
}
OPS = tuple(CALL)


def make_args(op: str, batch: tuple[int, ...], dtype, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Valid arguments of ``op`` with batch shape ``batch``."""
    rng = np.random.default_rng(seed)

    def q():
        return (rng.normal(size=batch + (4,)) * rng.uniform(0.5, 2, size=batch + (1,))).astype(dtype)

    def vec():
        return rng.normal(size=batch + (3,)).astype(dtype)

    def rot():
        return quatpose.to_matrix(rng.normal(size=batch + (4,)), backend="numpy").astype(dtype)

    if op in ("multiply",):
        return q(), q()
    if op in ("rotate", "to_matrix4"):
        return q(), vec()
    if op == "from_matrix":
        return (rot(),)
    if op == "from_frame":
        m = rot()
        return m[..., 0], m[..., 1]
    if op == "from_axis_angle":
        return vec(), rng.uniform(-7, 7, size=batch).astype(dtype)
    if op == "from_euler":
        return (rng.uniform(-4, 4, size=batch + (3,)).astype(dtype),)
    if op in ("nlerp", "slerp"):
        return q(), q(), rng.uniform(-0.5, 1.5, size=batch).astype(dtype)
    if op == "slerp_grid":
        return q()[..., None, :], q()[..., None, :], rng.uniform(-0.5, 1.5, size=5).astype(dtype)
    return (q(),)


def outputs(result) -> tuple[np.ndarray, ...]:
    return result if isinstance(result, tuple) else (result,)


def out_shapes(op: str, batch: tuple[int, ...]) -> list[tuple[int, ...]]:
    trailing = {"norm": [()], "left_matrix": [(4, 4)], "right_matrix": [(4, 4)], "rotate": [(3,)],
                "to_matrix": [(3, 3)], "to_matrix4": [(4, 4)], "to_axis_angle": [(3,), ()], "to_euler": [(3,)],
                "slerp_grid": [(5, 4)]}.get(op, [(4,)])
    return [batch + t for t in trailing]


def reference(op: str, args, **kwargs):
    """The float64 NumPy reference on the very inputs (float32 upcast)."""
    return CALL[op](tuple(np.asarray(a, np.float64) for a in args), backend="numpy", **kwargs)


# --------------------------------------------------------------------------- shapes and types


@pytest.mark.parametrize("op", OPS)
def test_wrong_trailing_dimension(any_backend, op):
    args = make_args(op, (6,), np.float64)
    bad = list(args)
    bad[0] = np.ones(args[0].shape[:-1] + (args[0].shape[-1] + 1,))
    name = {"multiply": "a", "from_matrix": "matrix", "from_frame": "x_axis", "from_axis_angle": "axis",
            "from_euler": "angles", "nlerp": "q0", "slerp": "q0", "slerp_grid": "q0"}.get(op, "q")
    with pytest.raises(ValueError, match=rf"Expected `{name}` to have shape \(\.\.\., "):
        CALL[op](tuple(bad), backend=any_backend)


@pytest.mark.parametrize("op", ["multiply", "rotate", "to_matrix4", "from_frame", "from_axis_angle", "nlerp", "slerp"])
def test_non_broadcastable_shapes(any_backend, op):
    args = list(make_args(op, (6,), np.float64))
    args[1] = np.resize(args[1], (5,) + args[1].shape[1:])
    with pytest.raises(ValueError, match=r"^Batch shapes do not broadcast: `\w+` \(6,\), `\w+` \(5,\)"):
        CALL[op](tuple(args), backend=any_backend)


@pytest.mark.parametrize("op", OPS)
def test_zero_dim_where_an_array_is_needed(any_backend, op):
    args = list(make_args(op, (), np.float64))
    args[0] = np.float64(1.0)
    with pytest.raises(ValueError, match=r"Expected `\w+` to have shape \(\.\.\., [34]"):
        CALL[op](tuple(args), backend=any_backend)


def test_zero_dim_parameters_are_scalars(any_backend):
    q0, q1, _ = make_args("slerp", (3,), np.float64)
    np.testing.assert_array_equal(quatpose.slerp(q0, q1, 0.25, backend=any_backend),
                                  quatpose.slerp(q0, q1, np.full(3, 0.25), backend=any_backend))
    assert quatpose.from_axis_angle([0.0, 0.0, 1.0], np.float64(0.5), backend=any_backend).shape == (4,)


@pytest.mark.parametrize("bad", [
    pytest.param(np.array(["a", "b", "c", "d"]), id="str"),
    pytest.param(np.array([object()] * 4), id="object"),
    pytest.param(np.array([0, 0, 0, 1], dtype=object), id="object-numbers"),
    pytest.param(np.ones(4, np.complex128), id="complex"),
    pytest.param(np.ones(4, bool), id="bool"),
    pytest.param(np.array(["2020-01-01"] * 4, dtype="datetime64[D]"), id="datetime"),
    pytest.param([[1, 2, 3, 4], [1, 2]], id="ragged"),
    pytest.param({"x": 1}, id="dict"),
    pytest.param(None, id="None"),
])
@pytest.mark.parametrize("op", ["normalize", "slerp", "from_matrix"])
def test_non_numeric_inputs(any_backend, op, bad):
    args = list(make_args(op, (), np.float64))
    args[0] = bad
    name = {"slerp": "q0", "from_matrix": "matrix"}.get(op, "q")
    with pytest.raises(TypeError, match=rf"Expected `{name}` to be an array of real numbers"):
        CALL[op](tuple(args), backend=any_backend)


@pytest.mark.parametrize("dtype", [np.float16, np.longdouble])
def test_float16_and_longdouble_are_refused(any_backend, dtype):
    if np.dtype(dtype) == np.float64:  # longdouble is float64 on some platforms
        pytest.skip("longdouble is float64 here")
    with pytest.raises(TypeError, match=r"dtype float32 or float64.*astype\(np\.float32\)"):
        quatpose.normalize(np.ones(4, dtype), backend=any_backend)
    with pytest.raises(TypeError, match="`t`"):
        quatpose.slerp(np.ones(4), np.ones(4), np.float16(0.5), backend=any_backend)


def test_dtype_promotion(any_backend):
    q32 = quatpose.random((4,), np.float32, seed=1)
    q64 = q32.astype(np.float64)
    b = any_backend
    assert quatpose.multiply(q32, q64, backend=b).dtype == np.float64  # float32 + float64 arrays -> float64
    assert quatpose.multiply(q32, [0.0, 0.0, 0.0, 1.0], backend=b).dtype == np.float32  # lists are weak
    assert quatpose.multiply(q32, np.array([0, 0, 0, 1]), backend=b).dtype == np.float32  # integer arrays too
    assert quatpose.normalize(np.array([0, 0, 0, 2]), backend=b).dtype == np.float64  # integers alone -> float64
    assert quatpose.normalize([[0, 0, 0, 2]], backend=b).dtype == np.float64
    assert quatpose.slerp(q32, q32, 0.5, backend=b).dtype == np.float32  # Python scalars are weak
    assert quatpose.slerp(q32, q32, np.float64(0.5), backend=b).dtype == np.float32  # parameters follow
    assert quatpose.slerp(q32, q32, np.full(4, 0.5), backend=b).dtype == np.float32
    assert quatpose.rotate(q32, np.ones(3), backend=b).dtype == np.float64  # vectors are geometry: they decide
    assert quatpose.from_axis_angle(np.ones(3, np.float32), np.float64(1.0), backend=b).dtype == np.float32


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("batch", [(0,), (2, 0, 3)], ids=["N=0", "2x0x3"])
def test_empty_batches(any_backend, dtype, batch):
    dtype_or_skip(any_backend, dtype)
    for op in OPS:
        args = make_args(op, batch, dtype)
        got = outputs(CALL[op](args, backend=any_backend))
        assert [g.shape for g in got] == out_shapes(op, batch), op
        assert all(g.dtype == dtype for g in got), op
    q = make_args("normalize", (3,), dtype)[0]
    grid = quatpose.slerp(q[:, None], q[:, None], np.zeros(0, dtype), backend=any_backend)  # no times
    assert grid.shape == (3, 0, 4) and grid.dtype == dtype


def _layouts(a: np.ndarray) -> dict[str, np.ndarray]:
    doubled = np.repeat(a, 2, axis=0) if a.ndim else a
    strided = doubled[::2] if a.ndim else a
    readonly = a.copy()
    readonly.flags.writeable = False
    return {"strided": strided, "negative-stride": a[::-1].copy()[::-1] if a.ndim else a,
            "reversed": a[::-1] if a.ndim else a, "fortran": np.asfortranarray(a), "readonly": readonly,
            "transposed-view": np.ascontiguousarray(np.swapaxes(a, 0, -1)).swapaxes(0, -1) if a.ndim > 1 else a}


@pytest.mark.parametrize("dtype", DTYPES)
def test_memory_layouts(any_backend, dtype):
    """Non-contiguous, negative-stride, Fortran-order and read-only inputs give the same bits as C-contiguous ones."""
    dtype_or_skip(any_backend, dtype)
    for op in OPS:
        args = make_args(op, (7, 3), dtype, seed=2)
        for kind in _layouts(args[0]):
            variant = tuple(_layouts(a)[kind] for a in args)
            want = CALL[op](tuple(np.ascontiguousarray(a) for a in variant), backend=any_backend)
            assert (not variant[0].flags.writeable) if kind == "readonly" else not variant[0].flags.c_contiguous
            got = CALL[op](variant, backend=any_backend)
            for g, w in zip(outputs(got), outputs(want)):
                assert np.array_equal(g, w), f"{op} with {kind} input"


# --------------------------------------------------------------------------- bad elements

BAD_Q = {"zero": [0.0, 0.0, 0.0, 0.0], "-zero": [-0.0, -0.0, -0.0, -0.0], "nan": [0.0, np.nan, 0.0, 1.0],
         "+inf": [np.inf, 0.0, 0.0, 1.0], "-inf": [0.5, 0.5, -np.inf, 0.5]}
QUATERNION_OPS = {  # op -> index of the quaternion argument poisoned, its name
    "inverse": (0, "q"), "normalize": (0, "q"), "rotate": (0, "q"), "to_matrix": (0, "q"), "to_matrix4": (0, "q"),
    "to_axis_angle": (0, "q"), "to_euler": (0, "q"), "nlerp": (1, "q1"), "slerp": (0, "q0"), "slerp_grid": (1, "q1"),
}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", list(BAD_Q))
def test_bad_quaternions(any_backend, dtype, kind):
    """ValueError naming the first bad index; check=False: NaN there, the rest as with clean input."""
    dtype_or_skip(any_backend, dtype)
    problem = "zero norm" if "zero" in kind else "non-finite"
    for op, (which, name) in QUATERNION_OPS.items():
        args = list(make_args(op, (300,), dtype, seed=3))
        clean = tuple(a.copy() for a in args)
        args[which] = args[which].copy()
        args[which][[117, 250]] = BAD_Q[kind]
        with pytest.raises(ValueError, match=rf"^`{name}` [^\n]*{problem}[^\n]* at index 117: .*check=False"):
            CALL[op](tuple(args), backend=any_backend)
        got = outputs(CALL[op](tuple(args), backend=any_backend, check=False))
        want = outputs(CALL[op](clean, backend=any_backend))
        good = np.ones(300, bool)
        good[[117, 250]] = False
        for g, w in zip(got, want):
            assert np.isnan(g[~good]).all(), f"{op}: bad elements must be NaN with check=False"
            assert np.abs(g[good] - w[good]).max() <= 4 * TOL[np.dtype(dtype)], f"{op}: good elements changed"


def test_bad_index_in_a_multidimensional_batch(any_backend):
    q = quatpose.random((4, 5), seed=4)
    q[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"at index 13 \(batch index \(2, 3\)\)"):
        quatpose.to_matrix(q, backend=any_backend)
    with pytest.raises(ValueError, match=r"`q1` is non-finite .* at index 13 \(batch index \(2, 3\)\)"):
        quatpose.slerp(quatpose.random((4, 5), seed=5), q, 0.5, backend=any_backend)


@pytest.mark.parametrize("dtype", DTYPES)
def test_bad_axes_angles_and_matrices(any_backend, dtype):
    dtype_or_skip(any_backend, dtype)
    b = any_backend
    axis, angle = make_args("from_axis_angle", (50,), dtype)
    for value, pattern in (([0, 0, 0], "`axis` has zero norm at index 7"),
                           ([np.nan, 1, 0], "`axis` is non-finite.* index 7")):
        bad = axis.copy()
        bad[7] = value
        with pytest.raises(ValueError, match=pattern):
            quatpose.from_axis_angle(bad, angle, backend=b)
        out = quatpose.from_axis_angle(bad, angle, backend=b, check=False)
        assert np.isnan(out[7]).all() and np.isfinite(np.delete(out, 7, axis=0)).all()
    (angles,) = make_args("from_euler", (50,), dtype)
    angles[9, 1] = np.inf
    with pytest.raises(ValueError, match=r"`angles` is non-finite \(NaN or inf\) at index 9"):
        quatpose.from_euler("xyz", angles, backend=b)
    out = quatpose.from_euler("xyz", angles, backend=b, check=False)
    assert np.isnan(out[9]).all() and np.isfinite(np.delete(out, 9, axis=0)).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_non_rotation_matrices(any_backend, dtype):
    """Refused (ValueError naming the index and the problem) unless orthonormalize=True."""
    dtype_or_skip(any_backend, dtype)
    b = any_backend
    (m,) = make_args("from_matrix", (40,), np.float64, seed=6)
    cases = {
        "scaled": (1.1 * np.eye(3), "not orthonormal at index 21: max \\|mᵀm − I\\| = 0.21"),
        "sheared": (np.array([[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "not orthonormal at index 21"),
        "reflection": (np.diag([1.0, 1.0, -1.0]), "a reflection at index 21 \\(det = -1\\)"),
        "nan": (np.full((3, 3), np.nan), "non-finite \\(NaN or inf\\) at index 21"),
        "inf": (np.diag([np.inf, 1.0, 1.0]), "non-finite \\(NaN or inf\\) at index 21"),
    }
    for label, (value, pattern) in cases.items():
        bad = m.copy()
        bad[21] = value
        bad = bad.astype(dtype)
        with pytest.raises(ValueError, match=pattern):
            quatpose.from_matrix(bad, backend=b)
        out = quatpose.from_matrix(bad, backend=b, check=False)
        assert np.isfinite(np.delete(out, 21, axis=0)).all(), label
        if label in ("nan", "inf"):
            assert np.isnan(out[21]).all()
        if label in ("scaled", "sheared"):  # orthonormalize=True: the nearest rotation
            fixed = quatpose.from_matrix(bad, orthonormalize=True, backend=b)
            r = quatpose.to_matrix(fixed[21].astype(np.float64), backend="numpy")
            assert np.abs(r.T @ r - np.eye(3)).max() < 1e-6 and np.linalg.det(r) > 0
    with pytest.raises(ValueError, match="pass orthonormalize=True"):
        quatpose.from_matrix(np.eye(3, dtype=dtype) * 2, backend=b)
    m4 = np.tile(np.eye(4, dtype=dtype), (3, 1, 1))
    m4[2, 3, 1] = 1
    with pytest.raises(ValueError, match="not a rigid transform at index 2: its bottom row must be"):
        quatpose.from_matrix(m4, backend=b)
    with pytest.raises(ValueError, match="`frame` is not orthonormal at index 0"):
        quatpose.from_frame(np.array([1, 0, 0], dtype), np.array([1, 1, 0], dtype), backend=b)


@pytest.mark.parametrize("dtype", DTYPES)
def test_orthonormalize_refuses_matrices_without_a_unique_nearest_rotation(any_backend, dtype):
    dtype_or_skip(any_backend, dtype)
    b = any_backend
    eye = np.tile(np.eye(3), (6, 1, 1))
    degenerate = {1: np.zeros((3, 3)), 2: np.outer([1, 2, 3], [0, 1, 0]), 3: -np.eye(3), 4: np.diag([1.0, 1.0, -1.0])}
    for index, value in degenerate.items():
        m = eye.copy()
        m[index] = value
        with pytest.raises(ValueError, match=rf"`matrix` has no unique nearest rotation at index {index}"):
            quatpose.from_matrix(m.astype(dtype), orthonormalize=True, backend=b)
    m = eye.copy()
    m[[1, 4]] = degenerate[1], np.full((3, 3), np.nan)
    out = quatpose.from_matrix(m.astype(dtype), orthonormalize=True, backend=b, check=False)
    assert np.isnan(out[[1, 4]]).all() and np.array_equal(out[[0, 2, 3, 5]], np.tile([0, 0, 0, 1], (4, 1)))
    # rank 2 and distinct singular values are unique: accepted
    ok = quatpose.from_matrix(np.stack([np.diag([1.0, 1.0, 0.0]), np.diag([1.0, 0.9, -0.5])]).astype(dtype),
                              orthonormalize=True, backend=b)
    np.testing.assert_allclose(ok, [[0, 0, 0, 1], [0, 0, 0, 1]], atol=1e-6)
    with pytest.raises(ValueError, match="`frame` has no unique nearest rotation at index 0"):
        quatpose.from_frame(np.array([1, 0, 0], dtype), np.array([2, 0, 0], dtype), orthonormalize=True, backend=b)


def test_pure_algebra_propagates_non_finite(any_backend):
    """multiply, conjugate, norm, left/right_matrix check nothing: NaN/inf flow into that element only."""
    q = quatpose.random((5,), seed=7)
    q[2] = [np.nan, 0, 0, 1]
    for op in ("multiply", "conjugate", "norm", "left_matrix", "right_matrix"):
        args = (q, q) if op == "multiply" else (q,)
        out = CALL[op](args, backend=any_backend)
        assert np.isnan(out[2]).any() and np.isfinite(np.delete(out, 2, axis=0)).all(), op
    assert quatpose.norm(np.zeros(4), backend=any_backend) == 0.0
    assert np.array_equal(quatpose.multiply(np.zeros(4), q[0], backend=any_backend), np.zeros(4))


def test_vectors_and_translations_propagate_non_finite(any_backend):
    """They are data, not rotations: not checked, NaN/inf only in that element's output."""
    q = quatpose.random((5,), seed=8)
    vectors = np.ones((5, 3))
    vectors[3] = [np.nan, 1, np.inf]
    out = quatpose.rotate(q, vectors, backend=any_backend)
    assert not np.isfinite(out[3]).all() and np.isfinite(np.delete(out, 3, axis=0)).all()
    m = quatpose.to_matrix4(q, vectors, backend=any_backend)
    assert not np.isfinite(m[3, :3, 3]).all() and np.isfinite(m[3, :3, :3]).all()
    assert np.isfinite(np.delete(m, 3, axis=0)).all()


# --------------------------------------------------------------------------- extreme values


def _extreme_quaternions(dtype, kind: str) -> np.ndarray:
    f = np.finfo(dtype)
    base = quatpose.random((6,), np.float64, seed=9)
    tiny = float(f.smallest_subnormal)
    if kind == "subnormal":
        rows = [base * s for s in (tiny * 3, tiny * 1000, float(f.smallest_normal))]
        rows.append(np.array([[tiny, 0, 0, tiny], [tiny, -tiny, 0, 2 * tiny], [0, 0, tiny, 0],
                              [float(f.smallest_normal), tiny, -tiny, 0], [1.0, tiny, -tiny, 0],
                              [float(f.max) / 4, 0, 0, float(f.max) / 4], [1e20, -1e20, 0, 1]]))  # × subnormals
    else:
        rows = [base * s for s in (1e-30, 1e30, float(f.max) / 4)]
        if dtype == np.float64:
            rows += [base * 1e-300, base * 1e300]
        rows.append(np.array([[1e30, 1e-30, -1e30, 1e-30], [0, 0, 1e-30, 1], [float(f.max), 0, 0, float(f.max)],
                              [-0.0, -0.0, -0.0, -1.0], [1e-20, 1e-20, 1e-20, 1e-20], [1e30, 0, 0, 0]]))
    return np.concatenate(rows).astype(dtype)


def _extreme_args(op: str, dtype, kind: str) -> tuple[np.ndarray, ...]:
    q = _extreme_quaternions(dtype, kind)
    n = len(q)
    f = np.finfo(dtype)
    rng = np.random.default_rng(10)
    scales = [f.smallest_subnormal * 8, float(f.smallest_normal), 1.0] if kind == "subnormal" else [1e-30, 1.0, 1e30]
    vec = (rng.normal(size=(n, 3)) * rng.choice(scales, size=(n, 1))).astype(dtype)
    limit = v.PARAMETER_LIMIT[np.dtype(dtype)]
    if kind == "subnormal":
        angles = np.resize(np.array([f.smallest_subnormal, -f.smallest_subnormal * 5, f.smallest_normal, 3.0]), n)
    else:
        angles = np.resize(np.array([1e-30, 3.0, limit, -limit, limit / 3]), n)
    angles = angles.astype(dtype)
    unit = quatpose.normalize(q.astype(np.float64), backend="numpy")
    if op == "multiply":
        return q, q[::-1].copy()
    if op in ("rotate", "to_matrix4"):
        return q, vec
    if op == "from_matrix":  # rotations with subnormal or tiny entries
        return (quatpose.to_matrix(unit, backend="numpy").astype(dtype),)
    if op == "from_frame":
        m = quatpose.to_matrix(unit, backend="numpy")
        return m[..., 0].astype(dtype), m[..., 1].astype(dtype)
    if op == "from_axis_angle":
        return vec, angles
    if op == "from_euler":
        return (np.stack([angles, angles[::-1], np.roll(angles, 1)], axis=-1),)
    if op in ("nlerp", "slerp"):
        return q, q[::-1].copy(), np.resize(np.array([0.0, 1.0, 0.5, -3.0, 1e-30, 4.0]), n).astype(dtype)
    if op == "slerp_grid":
        return q[:, None], q[::-1, None].copy(), np.array([0.0, 1e-30, 0.5, 1.0, 2.0], dtype)
    return (q,)


def _rotation_of_euler(angles: np.ndarray) -> np.ndarray:
    return quatpose.to_matrix(quatpose.from_euler("XZX", angles.astype(np.float64), backend="numpy"), backend="numpy")


def _check_extreme(op: str, backend: str, dtype: np.dtype, kind: str) -> None:
    args = _extreme_args(op, dtype, kind)
    got = outputs(CALL[op](args, backend=backend))
    want = outputs(reference(op, args))
    big = float(np.finfo(dtype).max)
    floor = float(np.finfo(dtype).smallest_normal)  # results below it are subnormal: absolute error up to it
    for g, w in zip(got, want):
        assert g.dtype == dtype and g.shape == w.shape
        if op == "to_euler":  # angles near gimbal lock are ill-conditioned one by one: compare the rotations
            assert np.isfinite(g).all()
            err = np.abs(_rotation_of_euler(g) - _rotation_of_euler(w)).max()
            assert err <= 10 * TOL[dtype], f"to_euler rotation error {err:.3g}"
            continue
        overflow = ~(np.abs(w) <= big)  # the true result is not representable in dtype (the float64
        # reference gives ±inf, or NaN where two overflowed products cancel: inf - inf)
        assert not np.isfinite(g[overflow]).any(), f"{op}: overflowed elements must be ±inf or NaN"
        assert np.isfinite(g[~overflow]).all(), f"{op}: non-finite output where the result is representable"
        rows = np.where(overflow, 0, g).reshape(len(g), -1)
        wrows = np.where(overflow, 0, w).reshape(len(w), -1)
        scale = np.abs(wrows).max(axis=1, keepdims=True)
        bound = 10 * TOL[dtype] * (5 if op in ("slerp", "slerp_grid", "nlerp") else 1)
        excess = np.abs(rows - wrows) - (bound * scale + floor)
        worst = int(np.unravel_index(np.argmax(excess), excess.shape)[0])
        assert excess.max() <= 0, (f"{op}: error {np.abs(rows - wrows)[worst].max():.3g} (scale {scale[worst, 0]:.3g}) "
                                   f"at element {worst}: got {g[worst].tolist()}, want {w[worst].tolist()}")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("op", OPS)
def test_huge_and_tiny_components(any_backend, op, dtype):
    """1e30, max/4, 1e-30 (and 1e±300 in float64): correct, or non-finite exactly where the true result overflows.

    Overflow happens only in outputs whose magnitude is that of the inputs or its
    inverse (multiply, norm, inverse, left/right_matrix of near-max quaternions);
    unit-scale outputs are always finite and accurate.
    """
    _check_extreme(op, any_backend, dtype_or_skip(any_backend, dtype), "huge")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("op", OPS)
def test_subnormal_components(any_backend, op, dtype):
    """Subnormal components: correct (absolute error below the smallest normal number), or non-finite on overflow.

    On drjit this holds although its LLVM worker threads flush subnormals (FTZ/DAZ): its kernels
    prescale tiny operands by exact powers of two on their bit patterns (kernels/drjit_kernels.py).
    """
    _check_extreme(op, any_backend, dtype_or_skip(any_backend, dtype), "subnormal")


@pytest.mark.parametrize("dtype", DTYPES)
def test_non_unit_quaternions_are_normalized(any_backend, dtype):
    dtype_or_skip(any_backend, dtype)
    b = any_backend
    q = quatpose.random((20,), dtype, seed=11)
    v3 = np.random.default_rng(12).normal(size=(20, 3)).astype(dtype)
    for scale in (7.5, 1e-3, 1e20):
        s = (q * dtype(scale)).astype(dtype)
        tol = 10 * TOL[np.dtype(dtype)]
        np.testing.assert_allclose(quatpose.normalize(s, backend=b), quatpose.normalize(q, backend=b), atol=tol)
        np.testing.assert_allclose(quatpose.to_matrix(s, backend=b), quatpose.to_matrix(q, backend=b), atol=tol)
        np.testing.assert_allclose(quatpose.rotate(s, v3, backend=b), quatpose.rotate(q, v3, backend=b), atol=tol * 10)
        np.testing.assert_allclose(quatpose.slerp(s, q[::-1], 0.3, backend=b),
                                   quatpose.slerp(q, q[::-1], 0.3, backend=b), atol=tol)
        assert np.abs(np.linalg.norm(quatpose.normalize(s, backend=b).astype(np.float64), axis=-1) - 1).max() < tol


@pytest.mark.parametrize("dtype", DTYPES)
def test_t_outside_unit_interval_extrapolates(any_backend, dtype):
    """slerp(q0, q1, t) = q0 (q0⁻¹ q1)^t for any real t (shorter arc); nlerp = normalize((1-t) q0 + t q1)."""
    dtype_or_skip(any_backend, dtype)
    q0 = quatpose.random((30,), np.float64, seed=13)
    q1 = quatpose.random((30,), np.float64, seed=14)
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    rel = quatpose.multiply(quatpose.conjugate(q0), q1, backend="numpy")
    axis, angle = quatpose.to_axis_angle(rel, backend="numpy")
    for t in (-2.0, -1.0, -0.25, 1.25, 2.0, 3.0, 10.0):
        power = quatpose.from_axis_angle(axis, t * angle, backend="numpy")
        want = quatpose.multiply(q0, power, backend="numpy")
        got = quatpose.slerp(q0.astype(dtype), q1.astype(dtype), t, backend=any_backend)
        # the error grows like |t|: float32 inputs are rounded, and the angle is computed in float32
        tol = 4e-7 * abs(t) + 1e-6 if dtype == np.float32 else 1e-14 * abs(t) + 1e-12
        assert np.abs(got - want).max() <= tol, f"slerp t={t}"
        lin = (1 - t) * q0 + t * q1
        want_n = lin / np.linalg.norm(lin, axis=-1, keepdims=True)
        got_n = quatpose.nlerp(q0.astype(dtype), q1.astype(dtype), t, backend=any_backend)
        assert np.abs(got_n - want_n).max() <= tol, f"nlerp t={t}"


@pytest.mark.parametrize("dtype", DTYPES)
def test_parameters_out_of_range(any_backend, dtype):
    """t and angles must be finite with |value| <= PARAMETER_LIMIT[dtype] (1e4 float32, 1e8 float64)."""
    dtype_or_skip(any_backend, dtype)
    b = any_backend
    limit = v.PARAMETER_LIMIT[np.dtype(dtype)]
    q0, q1, t = make_args("slerp", (20,), dtype, seed=15)
    for value, pattern in ((np.nan, r"`t` is non-finite \(NaN or inf\) at index 6: nan"),
                           (-np.inf, r"`t` is non-finite \(NaN or inf\) at index 6: -inf"),
                           (limit * 1.5,
                            rf"`t` is out of range at index 6: {limit * 1.5}; .*\|t\| must be <= {limit:g}")):
        bad = t.copy()
        bad[[6, 11]] = value
        for op in ("slerp", "nlerp"):
            with pytest.raises(ValueError, match=pattern.replace("+", r"\+")):
                getattr(quatpose, op)(q0, q1, bad, backend=b)
            out = getattr(quatpose, op)(q0, q1, bad, backend=b, check=False)
            assert np.isnan(out[[6, 11]]).all() and np.isfinite(np.delete(out, [6, 11], axis=0)).all()
        grid = quatpose.slerp(q0[:, None], q1[:, None], bad[:8], backend=b, check=False)
        assert np.isnan(grid[:, 6]).all() and np.isfinite(np.delete(grid, 6, axis=1)).all()
        with pytest.raises(ValueError, match=r"`t` .* index 6"):
            quatpose.slerp(q0[:, None], q1[:, None], bad[:8], backend=b)
    assert np.isfinite(quatpose.slerp(q0, q1, np.full(20, -limit, dtype), backend=b)).all()  # the limit itself is fine
    axis, angle = make_args("from_axis_angle", (20,), dtype, seed=16)
    angle[4] = limit * 10
    with pytest.raises(ValueError, match=r"`angle` is out of range at index 4.*np\.remainder"):
        quatpose.from_axis_angle(axis, angle, backend=b)
    out = quatpose.from_axis_angle(axis, angle, backend=b, check=False)
    assert np.isnan(out[4]).all() and np.isfinite(np.delete(out, 4, axis=0)).all()
    angles = np.zeros((3, 20, 3), dtype)
    angles[1, 2, 2] = -limit * 2
    with pytest.raises(ValueError, match=r"`angles` is out of range at index 22 \(batch index \(1, 2\)\)"):
        quatpose.from_euler("ZXZ", angles, backend=b)
    out = quatpose.from_euler("ZXZ", angles, backend=b, check=False)
    assert np.isnan(out[1, 2]).all() and np.isfinite(out.reshape(60, 4)[np.arange(60) != 22]).all()
    # integer angles, and a float64 value that is out of range only once cast: judged in the compute dtype
    assert np.isfinite(quatpose.from_euler("xyz", np.array([[1, 2, 3]]), backend=b)).all()
    with pytest.raises(ValueError, match="`t` is out of range"):
        quatpose.slerp(q0, q1, np.float64(limit * 2), backend=b)


# --------------------------------------------------------------------------- backends and devices


@pytest.mark.parametrize("name,pattern", [
    ("cuda", r"Unknown backend 'cuda'; expected one of 'auto', 'numpy', 'warp', 'opencl', 'drjit'"),
    ("Warp", r"Unknown backend 'Warp'"),
    ("", r"Unknown backend ''"),
    ("numpy:gpu", r"Backend 'numpy:gpu' cannot run here: .*use 'numpy' or 'numpy:cpu'"),
    ("warp:tpu", r"Backend 'warp:tpu' cannot run here: unknown Warp device 'tpu'; use 'warp'"),
    ("warp:cuda:7", r"Backend 'warp:cuda:7' cannot run here: .*use 'warp:"),
    ("opencl:9:9", r"Backend 'opencl:9:9' cannot run here: no OpenCL device matches '9:9'.*devices here"),
    ("opencl:no such device", r"cannot run here: no OpenCL device matches 'no such device'"),
    ("drjit:metal", r"Backend 'drjit:metal' cannot run here: unknown Dr.Jit device 'metal'; use 'drjit', 'drjit:llvm'"),
])
def test_unknown_backend_names_and_devices(name, pattern):
    with pytest.raises(ValueError, match=pattern):
        quatpose.normalize([0.0, 0.0, 0.0, 1.0], backend=name)
    with pytest.raises(TypeError, match="`backend`"):
        quatpose.normalize([0.0, 0.0, 0.0, 1.0], backend=None)


BROKEN = "the kernel build failed (simulated): reinstall the driver or pick another backend"


@pytest.mark.parametrize("name", ["warp", "opencl", "drjit"])
def test_backend_whose_build_fails(monkeypatch, name):
    """open_device raising BackendUnavailable: a clear ValueError, listed as unavailable, skipped by "auto"."""
    module = importlib.import_module(registry.MODULES[name])

    def broken(spec, **kwargs):
        raise registry.BackendUnavailable(BROKEN)

    monkeypatch.setattr(registry, "_opened", {})  # a fresh process: nothing opened yet (restored afterwards)
    monkeypatch.setattr(module, "open_device", broken)
    q = quatpose.random((registry.AUTO_MIN_BATCH,), np.float32, seed=17)
    with pytest.raises(ValueError, match=rf"^Backend '{name}' cannot run here: {re.escape(BROKEN)}$"):
        quatpose.normalize(q, backend=name)
    assert quatpose.backends_unavailable()[name] == BROKEN
    assert name not in quatpose.backends()
    module_auto, _ = registry.resolve("auto", np.dtype(np.float32), registry.AUTO_MIN_BATCH)
    assert module_auto.NAME != name
    np.testing.assert_allclose(quatpose.normalize(q), quatpose.normalize(q, backend="numpy"), atol=1e-6)


def test_real_build_failures_say_what_to_do(monkeypatch):
    """The modules' own failure paths (build log, smoke test, kernel load) end in a fix."""
    reasons = quatpose.backends_unavailable()
    if "opencl" not in reasons:
        opencl = importlib.import_module(registry.MODULES["opencl"])

        def fail_build(context, device, source, options):
            raise opencl.BuildError("build failed", options, "error: unknown target CPU 'generic'")

        monkeypatch.setattr(opencl, "_build_program", fail_build)
        with pytest.raises(registry.BackendUnavailable,
                           match=r"build failed: error: unknown target CPU 'generic'.*apt-get install pocl-opencl-icd"):
            opencl.open_device(None)
    if "drjit" not in reasons:
        drjit_backend = importlib.import_module(registry.MODULES["drjit"])

        def fail_smoke(module):
            raise RuntimeError("LLVM failed to compile")

        monkeypatch.setattr(drjit_backend, "_smoke_test", fail_smoke)
        with pytest.raises(registry.BackendUnavailable,
                           match=r"a test kernel failed .*libllvm|a test kernel failed .*DRJIT_LIBLLVM_PATH"):
            drjit_backend.open_device("llvm")
    if "warp" not in reasons:
        warp_backend = importlib.import_module(registry.MODULES["warp"])

        def fail_load(module, device=None):
            raise RuntimeError("clang: error")

        monkeypatch.setattr(warp_backend.wp, "load_module", fail_load)
        with pytest.raises(registry.BackendUnavailable,
                           match=r"compiling quatpose's Warp kernels for cpu failed: clang: error"):
            warp_backend.open_device("cpu")


class _OnGPU:
    """Stands in for a CuPy array / CUDA tensor: exposes device memory, no host buffer."""

    shape = (4,)

    @property
    def __cuda_array_interface__(self):
        return {"shape": (4,), "typestr": "<f4", "data": (0, False), "version": 3}


class _DLPackOnGPU:
    def __dlpack_device__(self):
        return (2, 0)  # kDLCUDA, device 0


@pytest.mark.parametrize("array", [_OnGPU(), _DLPackOnGPU()], ids=["cuda_array_interface", "dlpack"])
def test_arrays_on_another_device_are_refused_with_a_fix(any_backend, array):
    with pytest.raises(TypeError, match=r"Expected `q` to be an array in host memory.*copy it to the host first"):
        quatpose.normalize(array, backend=any_backend)
    with pytest.raises(TypeError, match=r"`t` to be an array in host memory"):
        quatpose.slerp([0, 0, 0, 1.0], [0, 0, 1, 1.0], array, backend=any_backend)


def test_host_arrays_of_the_backends_own_types_are_accepted(any_backend):
    q = np.array([[0, 0, 0, 1], [1, 0, 0, 1]], np.float32)
    want = quatpose.normalize(q, backend="numpy")
    reasons = quatpose.backends_unavailable()
    if "warp" not in reasons:
        import warp as wp

        np.testing.assert_allclose(quatpose.normalize(wp.array(q, dtype=wp.float32, device="cpu"), backend=any_backend),
                                   want, atol=1e-7)
    if "drjit" not in reasons:
        import drjit.llvm as llvm

        np.testing.assert_allclose(quatpose.normalize(llvm.Float(q[1]), backend=any_backend), want[1], atol=1e-7)


# --------------------------------------------------------------------------- large batches


def test_reference_runs_in_bounded_chunks(monkeypatch):
    """The NumPy backend processes big batches in chunks; results and the first bad index are unchanged."""
    from quatpose import reference

    q0, q1, t = make_args("slerp", (1000,), np.float64, seed=18)
    whole = {op: outputs(CALL[op](make_args(op, (1000,), np.float64, seed=19), backend="numpy")) for op in OPS}
    whole_slerp = quatpose.slerp(q0, q1, t, backend="numpy")
    monkeypatch.setattr(reference, "BATCH_LIMIT", 96)
    for op in OPS:
        got = outputs(CALL[op](make_args(op, (1000,), np.float64, seed=19), backend="numpy"))
        for g, w in zip(got, whole[op]):
            assert np.array_equal(g, w), op
    q1[[700, 900]] = 0
    with pytest.raises(ValueError, match="`q1` has zero norm at index 700"):
        quatpose.slerp(q0, q1, t, backend="numpy")
    out = quatpose.slerp(q0, q1, t, backend="numpy", check=False)
    assert np.isnan(out[[700, 900]]).all()
    assert np.array_equal(np.delete(out, [700, 900], 0), np.delete(whole_slerp, [700, 900], 0))
    with pytest.raises(ValueError, match="`q1` has zero norm at index 700"):
        quatpose.slerp(q0[:, None], q1[:, None], np.linspace(0, 1, 7), backend="numpy")


def test_peak_memory_is_bounded(any_backend):
    """bench/memory.py at 2·10⁶ pairs: peak RSS <= 1.1 × (input + output bytes) + 64 MiB.

    (docs/errors.md gives the 10⁸-element numbers: 1.00-1.09 on every backend.)
    """
    n = 2_000_000
    script = os.path.join(ROOT, "bench", "memory.py")
    proc = subprocess.run([sys.executable, script, "--child", any_backend, str(n), "float32", "array"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["max_error"] <= 1e-6
    assert result["peak"] <= 1.1 * (result["in_bytes"] + result["out_bytes"]) + 64 * 2**20, result
