"""The function-table contract, on every backend and dtype (ids like ``test_empty_batch[opencl-float32-slerp]``;
``opencl-gpu-layout``: OpenCL in the GPU layout; under QUATPOSE_TEST_GPU=1 the CUDA devices, support.TARGETS).

What every backend's table entry must do whatever its kernels look like
(python/quatpose/_backends/_table.py, driven by the op spec
python/quatpose/ops.py): outputs of the spec's shapes and the input dtype,
for empty batches too; with ``check=True`` the smallest flat index of several
bad elements spread over kernel blocks (and, for the grid, the pair index);
with ``check=False`` NaN in every component of exactly the bad rows and no
exception; tiny but valid elements never flagged; batch sizes around vector
widths and block lengths.  Accuracy is the conformance suite's job.
"""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from quatpose import ops
from quatpose import reference as ref
from quatpose._backends import MODULES, BadInput, resolve

from support import DTYPES, REQUIRE_GPU, TARGETS, backend_or_skip, target_id

N = 5000
BAD_ROWS = [4321, 1500, 2050, 1501]
"""In Warp's CPU blocks 4, 1, 2, 1 (1024 elements each), in several OpenCL work-items and Dr.Jit packets;
the smallest is 1500."""
TINY_ROW = 10
"""A valid quaternion of subnormal components (Dr.Jit's workers flush subnormals to zero)."""


_TABLES = TARGETS if REQUIRE_GPU else ("numpy", *TARGETS)


@pytest.fixture(params=[(b, d) for b in _TABLES for d in DTYPES], ids=[target_id(b, d) for b in _TABLES for d in DTYPES])
def table(request):
    """(backend module, device, dtype) of one backend's function table (OpenCL also in the GPU layout;
    the CUDA devices under QUATPOSE_TEST_GPU=1)."""
    name, dtype = request.param
    backend_or_skip(name, dtype, gpu=REQUIRE_GPU)
    module, device = resolve(name, np.dtype(dtype), 1 << 20)
    assert module is importlib.import_module(MODULES[name.partition(":")[0]])
    return module, device, np.dtype(dtype)


def _quats(n, dtype, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 4)).astype(dtype)


def _bad_quats(dtype):
    q = _quats(N, dtype, 8)
    q[BAD_ROWS[0]] = np.nan
    q[BAD_ROWS[1]] = 0.0
    q[BAD_ROWS[2]] = [np.inf, 0, 0, 1]
    q[BAD_ROWS[3]] = [0, -np.inf, np.nan, 0]
    tiny = np.finfo(dtype).smallest_subnormal
    q[TINY_ROW] = [-tiny, 2 * tiny, 0, -3 * tiny]
    return q


def _bad_cases(dtype):
    """op -> (args, rows NaN without the check): every checked op with its bad elements at BAD_ROWS."""
    q = _bad_quats(dtype)
    good = _quats(N, dtype, 9)
    v = np.ones((N, 3), dtype)
    t = np.full(N, 0.25, dtype)
    m = ref.to_matrix(None, good.astype(np.float64)).astype(dtype)
    m[BAD_ROWS[0]] *= 1.1
    m[BAD_ROWS[1]] = np.diag([1.0, 1.0, -1.0])
    m[BAD_ROWS[2], 0, 0] = np.nan
    m[BAD_ROWS[3]] = 0.0
    axis = v.copy()
    axis[BAD_ROWS[1]] = 0.0
    axis[BAD_ROWS[2], 1] = np.inf
    angle = np.full(N, 0.5, dtype)
    angle[BAD_ROWS[0]] = np.nan
    angle[BAD_ROWS[3]] = -np.inf
    euler = np.full((N, 3), 0.3, dtype)
    for k, r in enumerate(BAD_ROWS):
        euler[r, k % 3] = np.nan if k % 2 else np.inf
    every = BAD_ROWS
    return {
        "normalize": ((q,), every),
        "inverse": ((q,), every),
        "rotate": ((q, v), every),
        "to_matrix": ((q,), every),
        "to_matrix4": ((q, v), every),
        "to_axis_angle": ((q,), every),
        "to_euler": ((q, "YXY"), every),
        "nlerp": ((good, q, t), every),
        "slerp": ((q, good, t), every),
        "from_matrix": ((m, 1e-4), [BAD_ROWS[2]]),  # only the non-finite matrix is NaN; the others raise only
        "from_axis_angle": ((axis, angle), every),
        "from_euler": (("ZXY", euler), every),
        "to_rotvec": ((q,), every),
        "from_rotvec": ((euler,), every),  # the zero vector is valid (the identity): only non-finite ones
        "angle_between": ((good, q), every),
        "pose_multiply": ((good, v, q, v), every),
        "pose_inverse": ((q, v), every),
        "relative_pose": ((q, v, good, v), every),
        "transform_points": ((q, v, v), every),
        "to_dual_quaternion": ((q, v), every),
        "from_dual_quaternion": ((np.ascontiguousarray(np.concatenate([q, good], axis=1)),), every),
        "sclerp": ((good, v, q, v, t), every),
    }


def test_every_checked_op_has_a_bad_input_case():
    checked = {name for name, op in ops.OPS.items() if op.checked and not op.grid}
    assert set(_bad_cases(np.float64)) == checked


@pytest.mark.parametrize("op", list(_bad_cases(np.float64)))
def test_bad_index_is_the_smallest_of_several(table, op):
    module, device, dtype = table
    args, nan_rows = _bad_cases(dtype)[op]
    with pytest.raises(BadInput) as info:
        getattr(module, op)(device, *args, check=True)
    assert info.value.index == min(BAD_ROWS)
    out = getattr(module, op)(device, *args, check=False)  # no raise; NaN in every component of the bad rows
    for part in out if isinstance(out, tuple) else (out,):
        rows = np.isnan(np.asarray(part).reshape(N, -1))
        expected = np.zeros(N, bool)
        expected[nan_rows] = True
        assert np.array_equal(rows.all(axis=1), expected) and np.array_equal(rows.any(axis=1), expected)


def test_slerp_grid_reports_the_smallest_bad_pair(table):
    module, device, dtype = table
    q = _bad_quats(dtype)
    t = np.linspace(0, 1, 37).astype(dtype)
    with pytest.raises(BadInput) as info:
        module.slerp_grid(device, _quats(N, dtype), q, t, check=True)
    assert info.value.index == min(BAD_ROWS)
    out = module.slerp_grid(device, _quats(N, dtype), q, t, check=False)
    assert np.isnan(out[BAD_ROWS]).all() and not np.isnan(np.delete(out, BAD_ROWS, axis=0)).any()


@pytest.mark.parametrize("n", [1, 17, 50_000])
def test_smallest_bad_index_at_any_size(table, n):
    """Bad elements in the first, a middle and the last work-item, vector lane or block."""
    module, device, dtype = table
    q = _quats(n, dtype, seed=n)
    bad = sorted({i for i in (n - 1, (7 * n) // 10, n // 3, (7 * n) // 10 + 1) if i < n})
    for i in bad[1:]:
        q[i, 2] = np.nan if i % 2 else np.inf
    q[bad[0]] = 0.0
    with pytest.raises(BadInput) as info:
        module.normalize(device, q, check=True)
    assert info.value.index == bad[0]
    with pytest.raises(BadInput) as info:
        module.slerp(device, _quats(n, dtype, 1), q, np.full(n, 0.25, dtype), check=True)
    assert info.value.index == bad[0]
    out = module.normalize(device, q, check=False)
    assert np.isnan(out[bad]).all()
    assert not np.isnan(np.delete(out, bad, axis=0)).any()


def _valid_args(op: ops.Op, n: int, m: int, dtype) -> tuple:
    """Valid arguments of ``op`` for a batch of ``n`` (a grid: ``n`` pairs and ``m`` times)."""
    rng = np.random.default_rng(3)
    args = []
    for arg in op.args:
        if arg.name == "seq":
            args.append("xyz")
        elif arg.name == "tol":
            args.append(1e-4)
        elif arg.trailing == (3, 3):
            args.append(ref.to_matrix(None, rng.normal(size=(n, 4))).astype(dtype))
        elif arg.shared:
            args.append(np.linspace(0, 1, m).astype(dtype))
        else:
            args.append(rng.uniform(0.2, 1.0, size=(n, *arg.trailing)).astype(dtype))
    return tuple(args)


def _expected_shapes(op: ops.Op, n: int, m: int):
    return [(n, m, *shape) if op.grid else (n, *shape) for shape in op.outputs]


@pytest.mark.parametrize("name", list(ops.OPS))
def test_empty_batch(table, name):
    """Zero elements (and a grid of zero pairs or zero times): the spec's output shapes, no kernel error."""
    module, device, dtype = table
    op = ops.OPS[name]
    for n, m in ([(0, 5), (3, 0)] if op.grid else [(0, 0)]):
        out = getattr(module, name)(device, *_valid_args(op, n, m, dtype), **({"check": True} if op.checked else {}))
        parts = out if isinstance(out, tuple) else (out,)
        assert [p.shape for p in parts] == _expected_shapes(op, n, m)
        assert all(p.dtype == dtype for p in parts)


@pytest.mark.parametrize("n", [1, 15, 16, 17, 33, 1025])
@pytest.mark.parametrize("name", list(ops.OPS))
def test_outputs_follow_the_spec(table, name, n):
    """Sizes around vector widths and block lengths: the spec's shapes, the input dtype, finite values,
    inputs left as they were."""
    module, device, dtype = table
    op = ops.OPS[name]
    args = _valid_args(op, n, 5, dtype)
    before = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    out = getattr(module, name)(device, *args, **({"check": True} if op.checked else {}))
    parts = out if isinstance(out, tuple) else (out,)
    assert [p.shape for p in parts] == _expected_shapes(op, n, 5)
    assert all(p.dtype == dtype and np.isfinite(p).all() for p in parts)
    for a, b in zip(args, before):
        assert not isinstance(a, np.ndarray) or np.array_equal(a, b)


@pytest.mark.parametrize("name", ["nlerp", "slerp"])
def test_smallest_bad_index_over_both_quaternions(table, name):
    """q0 bad at 3000 and 301, q1 at 1200: the smallest over both arguments is reported."""
    module, device, dtype = table
    q0, q1 = _quats(N, dtype, 1), _quats(N, dtype, 2)
    q0[[3000, 301]] = np.nan
    q1[1200] = 0.0
    with pytest.raises(BadInput) as info:
        getattr(module, name)(device, q0, q1, np.full(N, 0.3, dtype), check=True)
    assert info.value.index == 301
    with pytest.raises(BadInput) as info:
        getattr(module, name)(device, q1, q0, np.full(N, 0.3, dtype), check=True)
    assert info.value.index == 301
