"""The public layer: validation messages, dtype rules, broadcasting, backend choice."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

import quatpose
from quatpose import _backends as registry


def test_wrong_trailing_dimension_names_argument_and_shapes():
    with pytest.raises(ValueError, match=r"^Expected `q` to have shape \(\.\.\., 4\), got \(10, 3\)\.$"):
        quatpose.normalize(np.ones((10, 3)))
    with pytest.raises(ValueError, match=r"Expected `vectors` to have shape \(\.\.\., 3\), got \(\)\."):
        quatpose.rotate([0, 0, 0, 1], 5.0)
    with pytest.raises(ValueError, match=r"Expected `matrix` to have shape \(\.\.\., 3, 3\) or \(\.\.\., 4, 4\), got \(2, 3, 4\)"):
        quatpose.from_matrix(np.zeros((2, 3, 4)))


def test_non_broadcasting_batches_are_named():
    with pytest.raises(ValueError, match=r"Batch shapes do not broadcast: `q0` \(3,\), `q1` \(5,\), `t` \(\)"):
        quatpose.nlerp(np.ones((3, 4)), np.ones((5, 4)), 0.5)


@pytest.mark.parametrize("bad", [np.array(["a", "b", "c", "d"]), np.array([object()] * 4), np.ones(4, np.complex128),
                                 np.ones(4, bool), np.ones(4, np.float16)])
def test_non_real_dtypes_raise_type_error(bad):
    with pytest.raises(TypeError, match="`q`"):
        quatpose.normalize(bad)


def test_ragged_input_raises_type_error():
    with pytest.raises(TypeError, match="`a`"):
        quatpose.multiply([[1, 2, 3, 4], [1, 2]], [0, 0, 0, 1])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float_dtype_is_kept_and_python_scalars_follow(dtype):
    q = quatpose.random((6,), dtype, seed=1)
    assert quatpose.slerp(q, q[::-1], 0.25).dtype == dtype
    assert quatpose.rotate(q, [1.0, 0.0, 0.0]).dtype == dtype
    assert quatpose.multiply(q, [0.0, 0.0, 0.0, 1.0]).dtype == dtype


def test_integer_input_computes_in_float64_and_mixed_floats_promote():
    assert quatpose.normalize([0, 0, 0, 2]).dtype == np.float64
    np.testing.assert_array_equal(quatpose.normalize([0, 0, 0, 2]), [0, 0, 0, 1])
    q32 = quatpose.random((2,), np.float32, seed=0)
    assert quatpose.multiply(q32, q32.astype(np.float64)).dtype == np.float64


def test_batch_shapes_broadcast_like_numpy():
    a = quatpose.random((3, 1, 2, 1), seed=2)
    b = quatpose.random((5,), seed=3)
    out = quatpose.multiply(a, b)
    assert out.shape == (3, 1, 2, 5, 4)
    np.testing.assert_allclose(out[2, 0, 1, 4], quatpose.multiply(a[2, 0, 1, 0], b[4]), atol=1e-15)
    assert quatpose.norm(np.ones(4)).shape == ()
    assert quatpose.to_matrix(np.ones((2, 1, 4))).shape == (2, 1, 3, 3)


def test_slerp_grid_shape_and_values_match_pairwise():
    q0 = quatpose.random((4, 1), seed=4)
    q1 = quatpose.random((4, 1), seed=5)
    t = np.linspace(0, 1, 7)
    grid = quatpose.slerp(q0, q1, t)
    assert grid.shape == (4, 7, 4)
    pairwise = quatpose.slerp(np.broadcast_to(q0, (4, 7, 4)), np.broadcast_to(q1, (4, 7, 4)),
                              np.broadcast_to(t, (4, 7)))
    np.testing.assert_array_equal(grid, pairwise)
    assert quatpose.slerp(q0[0, 0], q1[0, 0], t).shape == (7, 4)


def test_non_contiguous_and_readonly_inputs_are_correct(any_backend):
    """Strided, read-only and Fortran-ordered inputs give the reference's values on every backend, untouched."""
    q = quatpose.random((400, 4), seed=6)  # (400, 4, 4): take strided (..., 4) views
    view = q[::-2, 1]  # 200 quaternions, every other row of one column
    view.flags.writeable = False
    keep = view.copy()
    want = quatpose.normalize(np.ascontiguousarray(view), backend="numpy")
    np.testing.assert_allclose(quatpose.normalize(view, backend=any_backend), want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(view, keep)
    fortran = np.asfortranarray(q[:, 0])
    assert not fortran.flags.c_contiguous
    want = quatpose.to_matrix(np.ascontiguousarray(fortran), backend="numpy")
    np.testing.assert_allclose(quatpose.to_matrix(fortran, backend=any_backend), want, rtol=0, atol=1e-12)


def test_empty_batches_return_empty_results_of_the_right_shape():
    assert quatpose.to_matrix(np.zeros((0, 4))).shape == (0, 3, 3)
    assert quatpose.slerp(np.zeros((0, 4)), np.zeros((0, 4)), 0.5).shape == (0, 4)


def test_unknown_backend_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"Unknown backend 'cuda'.*'auto', 'numpy', 'warp', 'opencl', 'drjit'"):
        quatpose.normalize([0, 0, 0, 1], backend="cuda")
    with pytest.raises(TypeError, match="`backend`"):
        quatpose.normalize([0, 0, 0, 1], backend=3)


def test_backend_that_cannot_run_says_why(monkeypatch):
    def refuse(name, spec):
        raise registry.BackendUnavailable("no such device; install the driver")

    monkeypatch.setattr(registry, "_open", refuse)
    with pytest.raises(ValueError, match=r"Backend 'warp:cuda:7' cannot run here: no such device; install the driver"):
        quatpose.normalize([0, 0, 0, 1], backend="warp:cuda:7")


# README, "Backends": for NumPy data "auto" uses NumPy below 64 elements, then the first that runs
# here of OpenCL, Dr.Jit (LLVM), Warp (CPU).  The documented contract, written out here on purpose.
DOCUMENTED_AUTO_ORDER = ("opencl", "drjit", "warp")
DOCUMENTED_AUTO_MIN_BATCH = 64


def test_auto_uses_numpy_for_tiny_batches_and_the_documented_order_above(monkeypatch):
    """Which backend's kernel an "auto" call actually runs, for batches below, at and above 64 elements."""
    ran = []
    for name in quatpose.backends():  # spy on every backend that runs here
        module = importlib.import_module(registry.MODULES[name])
        original = module.normalize
        monkeypatch.setattr(module, "normalize",
                            lambda device, *a, _name=name, _f=original, **k: ran.append(_name) or _f(device, *a, **k))
    above = next((b for b in DOCUMENTED_AUTO_ORDER if b in quatpose.backends()), "numpy")
    cases = [(1, "numpy"), (DOCUMENTED_AUTO_MIN_BATCH - 1, "numpy"), (DOCUMENTED_AUTO_MIN_BATCH, above),
             (20_000, above)]
    for size, expected in cases:
        q = quatpose.random((size,), np.float32, seed=size)
        ran.clear()
        out = quatpose.normalize(q)
        assert ran == [expected], f"auto on {size} elements ran {ran}, expected {expected!r}"
        np.testing.assert_allclose(out, quatpose.normalize(q, backend="numpy"), rtol=0, atol=1e-6)


def test_backends_lists_numpy_with_a_description():
    found = quatpose.backends()
    assert "numpy" in found and "NumPy" in found["numpy"]
    assert set(found).isdisjoint(quatpose.backends_unavailable())


def test_every_public_docstring_states_the_convention():
    for name in quatpose.__all__:
        obj = getattr(quatpose, name)
        if callable(obj):
            assert "(x, y, z, w)" in (obj.__doc__ or ""), f"{name}'s docstring does not state the convention"


def test_euler_sequence_is_validated():
    with pytest.raises(ValueError, match="3 axis letters"):
        quatpose.from_euler("xYz", [0, 0, 0])
    with pytest.raises(ValueError, match="consecutive"):
        quatpose.to_euler([0, 0, 0, 1], "xxy")
    with pytest.raises(TypeError, match="`seq`"):
        quatpose.from_euler(None, [0, 0, 0])


def test_from_matrix_orthonormalize_projects_onto_the_nearest_rotation():
    r = quatpose.to_matrix(quatpose.random((50,), seed=8))
    noisy = r + np.random.default_rng(9).normal(scale=1e-3, size=r.shape)
    with pytest.raises(ValueError, match="not orthonormal at index 0"):
        quatpose.from_matrix(noisy)
    q = quatpose.from_matrix(noisy, orthonormalize=True)
    back = quatpose.to_matrix(q)
    assert np.abs(back - r).max() < 5e-3
    assert np.abs(np.einsum("nji,njk->nik", back, back) - np.eye(3)).max() < 1e-14


def test_from_matrix_accepts_homogeneous_and_checks_bottom_row():
    q = quatpose.random((3,), seed=10)
    m4 = quatpose.to_matrix4(q, translation=np.arange(9.0).reshape(3, 3))
    np.testing.assert_allclose(np.abs(quatpose.from_matrix(m4)), np.abs(q), atol=1e-15)
    m4[1, 3, 0] = 0.5
    with pytest.raises(ValueError, match="bottom row.*index 1|index 1.*bottom row"):
        quatpose.from_matrix(m4)


def test_from_frame_carries_F_axes_onto_the_frame():
    q = quatpose.random((10,), seed=11)
    r = quatpose.to_matrix(q)
    frame_q = quatpose.from_frame(r[..., 0], r[..., 1])
    np.testing.assert_allclose(quatpose.rotate(frame_q, [1.0, 0.0, 0.0]), r[..., 0], atol=1e-14)
    np.testing.assert_allclose(quatpose.rotate(frame_q, [0.0, 1.0, 0.0]), r[..., 1], atol=1e-14)
    with pytest.raises(ValueError, match="`frame` is not orthonormal at index 0"):
        quatpose.from_frame([1.0, 1.0, 1.0], [2.0, -3.0, 1.0])
