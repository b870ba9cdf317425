"""The conformance suite: every op on every kernel backend and dtype against the NumPy reference.

Test ids read ``test_slerp[opencl-float32]``; ``opencl-gpu-layout`` is OpenCL in the
GPU layout (``"opencl:layout=gpu"``: one element per work-item, copied buffers) on
the default device, PoCL in CI; under ``QUATPOSE_TEST_GPU=1`` (``bash run.sh gpu``)
the suite runs on the CUDA devices instead (``warp-cuda``, ``drjit-cuda``,
``opencl-nvidia``; support.GPU_TARGETS).  Inputs are 10⁵ random elements
plus the whole edge corpus of ``quatpose._edge_cases``.  The reference runs in
float64 on the very inputs the backend saw (float32 inputs upcast), so the
measured error is the backend's alone.  The bar: float64 max abs error
<= 1e-12, float32 <= 4 ulp = 4.77e-7 (relative for rotate), no NaN, exact slerp ends,
``w >= 0`` from ``from_matrix``.
"""
from __future__ import annotations

import numpy as np
import pytest

import quatpose
from quatpose import _edge_cases as edges
from quatpose._conformance import CASES, TOL, measure, tolerance
from quatpose._backends import _table


def _make_test(name: str):
    def test(target):
        backend, dtype = target
        m = measure(name, backend, dtype)
        for out in m.outputs:
            assert out.dtype == dtype, f"{name} on {backend} returned {out.dtype} for {dtype} input"
            nan_at = np.argwhere(np.isnan(out))
            assert not len(nan_at), f"{name} on {backend} returned NaN at {nan_at[:5].tolist()}"
        worst = m.worst
        bar = tolerance(CASES[name].op, dtype)
        assert m.error[worst] <= bar, (
            f"{name} on {backend}/{dtype.name}: max error {m.error[worst]:.3g} > {bar:g} at element "
            f"{worst}, input {[a[worst].tolist() for a in m.inputs]}"
        )

    test.__name__ = f"test_{name}"
    test.__doc__ = f"{name} on every kernel backend and dtype matches the float64 reference."
    return test


for _name in CASES:
    globals()[f"test_{_name}"] = _make_test(_name)


def test_slerp_ends_exact(target):
    """t = 0 gives the backend's normalize(q0) bit for bit; t = 1 gives ±normalize(q1)."""
    backend, dtype = target
    e0, e1 = edges.slerp_pairs()
    rng = np.random.default_rng(7)
    q0 = np.concatenate([e0, rng.normal(size=(1000, 4)) * 3]).astype(dtype)
    q1 = np.concatenate([e1, rng.normal(size=(1000, 4)) * 0.3]).astype(dtype)
    n0 = quatpose.normalize(q0, backend=backend)
    n1 = quatpose.normalize(q1, backend=backend)
    at0 = quatpose.slerp(q0, q1, np.zeros(len(q0), dtype), backend=backend)
    at1 = quatpose.slerp(q0, q1, np.ones(len(q0), dtype), backend=backend)
    assert np.array_equal(at0, n0)
    # The hemisphere is decided by the sign of the exact dot product of the inputs (as the reference does).
    sign = np.where(np.sum(q0.astype(np.float64) * q1.astype(np.float64), axis=-1) < 0, -1, 1).astype(dtype)[:, None]
    assert np.array_equal(at1, sign * n1)


def test_slerp_grid(target):
    """(N, 1, 4) × (M,) runs as the grid kernel and equals the reference."""
    backend, dtype = target
    e0, e1 = edges.slerp_pairs()
    rng = np.random.default_rng(11)
    q0 = np.concatenate([e0, rng.normal(size=(2000, 4))]).astype(dtype)[:, None, :]
    q1 = np.concatenate([e1, rng.normal(size=(2000, 4))]).astype(dtype)[:, None, :]
    t = np.concatenate([edges.slerp_times(), np.linspace(0, 1, 33)]).astype(dtype)
    got = quatpose.slerp(q0, q1, t, backend=backend)
    want = quatpose.slerp(q0.astype(np.float64), q1.astype(np.float64), t.astype(np.float64), backend="numpy")
    assert got.shape == (len(q0), len(t), 4) and got.dtype == dtype
    # Extrapolating (t = -1, 2) scales the rounding of the normalized ends by the weights,
    # |w0| + |w1| <= 2 max(|t|, |1 - t|): the bar is relative to that beyond [0, 1].
    scale = np.maximum(1.0, np.maximum(np.abs(t), np.abs(1 - t)).astype(np.float64))
    assert (np.abs(got - want).max(axis=(0, 2)) / scale).max() <= TOL[dtype]


BAD = {"zero": np.zeros(4), "nan": np.array([0.0, np.nan, 0.0, 1.0]), "inf": np.array([np.inf, 0.0, 0.0, 1.0])}


@pytest.mark.parametrize("kind", list(BAD))
@pytest.mark.parametrize("op", ["normalize", "inverse", "to_matrix", "rotate", "to_axis_angle", "slerp", "nlerp"])
def test_bad_quaternion_is_reported_by_index(target, op, kind):
    """The kernel's flag gives the smallest bad index; check=False gives NaN there and the rest intact."""
    backend, dtype = target
    q = quatpose.random((5000,), dtype, seed=3)
    q[1234] = BAD[kind]
    q[4000] = 0.0
    if op in ("slerp", "nlerp"):
        args = (quatpose.random((5000,), dtype, seed=4), q, np.full(5000, 0.5, dtype))
        name = "q1"
    elif op == "rotate":
        args, name = (q, np.ones((5000, 3), dtype)), "q"
    else:
        args, name = (q,), "q"
    problem = "zero norm" if kind == "zero" else "non-finite"
    with pytest.raises(ValueError, match=rf"`{name}` .*{problem}.* index 1234"):
        getattr(quatpose, op)(*args, backend=backend)
    out = getattr(quatpose, op)(*args, backend=backend, check=False)
    out = out[0] if isinstance(out, tuple) else out
    assert np.isnan(out[1234]).all() and np.isnan(out[4000]).all()
    good = np.ones(5000, bool)
    good[[1234, 4000]] = False
    reference = getattr(quatpose, op)(*(a.astype(np.float64) for a in args), backend="numpy", check=False)
    reference = reference[0] if isinstance(reference, tuple) else reference
    assert np.abs(out[good] - reference[good]).max() <= TOL[dtype]


@pytest.mark.parametrize("bad", ["scaled", "reflection", "nan"])
def test_bad_matrix_is_reported_by_index(target, bad):
    backend, dtype = target
    m = quatpose.to_matrix(quatpose.random((3000,), np.float64, seed=5), backend="numpy")
    m[2100] = {"scaled": 1.1 * np.eye(3), "reflection": np.diag([1.0, 1.0, -1.0]),
               "nan": np.full((3, 3), np.nan)}[bad]
    pattern = {"scaled": "not orthonormal", "reflection": "reflection", "nan": "non-finite"}[bad]
    with pytest.raises(ValueError, match=rf"{pattern}.*index 2100|index 2100.*{pattern}"):
        quatpose.from_matrix(m.astype(dtype), backend=backend)


def test_every_backend_implements_the_whole_table(any_backend):
    import importlib

    from quatpose._backends import MODULES

    module = importlib.import_module(MODULES[any_backend])
    missing = [name for name in _table.OPS + _table.BACKEND_ATTRIBUTES if not hasattr(module, name)]
    assert not missing, f"{any_backend} lacks {missing}"


def test_every_op_has_a_conformance_case():
    """The spec's ops are exactly those the suite measures (the grids by test_slerp_grid and
    tests/test_poses.py::test_sclerp_grid)."""
    from quatpose import ops

    measured = {case.op for case in CASES.values()} | {"slerp_grid", "sclerp_grid"}
    assert measured == set(ops.OPS), f"no conformance case for {sorted(set(ops.OPS) - measured)}"
