"""Dask arrays through the public API (quatpose._dask): lazy graphs, one backend call per block, the NumPy
path's results bit for bit and its errors with the index in the whole array.  (The cluster: test_dask_cluster.py.)"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import quatpose as qp
from quatpose import reference
from quatpose.interpolation import Trajectory, interpolate, orthonormality_error

from support import backend_or_skip, optional_module

da = optional_module("dask.array")


def chunked(a, chunks):
    return da.from_array(np.asarray(a), chunks=chunks)


def unit(shape, dtype=np.float32, seed=0):
    return qp.random(shape, dtype, seed=seed)


def frames_of(q):
    return np.swapaxes(qp.to_matrix(q, backend="numpy"), -1, -2)


class Refuses:
    """A NumPy-like block source whose reading raises: any compute while building a graph shows."""

    def __init__(self, array):
        self.shape, self.dtype, self.ndim, self._array = array.shape, array.dtype, array.ndim, array

    def __getitem__(self, key):
        raise AssertionError("read while building the graph")


def unreadable(array, chunks):
    """A Dask array of ``array``'s shape and dtype whose blocks raise when computed."""
    return da.from_array(Refuses(np.asarray(array)), chunks=chunks, asarray=False, fancy=False)


@pytest.fixture(params=["numpy", "opencl"])
def backend(request):
    return backend_or_skip(request.param)


def test_import_quatpose_does_not_import_dask():
    code = ("import sys, numpy as np, quatpose\n"
            "from quatpose.interpolation import interpolate\n"
            "q = quatpose.random((100,), seed=1)\n"
            "quatpose.slerp(q, q[::-1], 0.5); interpolate(q, q[::-1], 4)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', 'zarr')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# (op, NumPy arguments, Dask chunks per argument (None: stays NumPy), keyword arguments)
Q = unit((60,))
Q2 = unit((60,), seed=1)
V = np.random.default_rng(2).normal(size=(60, 3)).astype(np.float32)
CASES = {
    "multiply": (qp.multiply, (Q, Q2), ((16, 4), (25, 2)), {}),
    "multiply-broadcast": (qp.multiply, (Q[:1], Q2), (None, (16, 4)), {}),
    "conjugate": (qp.conjugate, (Q,), ((16, 4),), {}),
    "inverse": (qp.inverse, (Q,), ((16, 4),), {}),
    "norm": (qp.norm, (Q,), ((16, 4),), {}),
    "normalize-2d": (qp.normalize, (Q.reshape(6, 10, 4),), ((4, 3, 4),), {}),
    "left_matrix": (qp.left_matrix, (Q,), ((16, 4),), {}),
    "right_matrix": (qp.right_matrix, (Q,), ((16, 4),), {}),
    "rotate": (qp.rotate, (Q, V), ((16, 4), (20, 3)), {}),
    "rotate-list": (qp.rotate, (Q, [1.0, 2.0, 3.0]), ((16, 4), None), {}),
    "to_matrix": (qp.to_matrix, (Q,), ((16, 4),), {}),
    "to_matrix4": (qp.to_matrix4, (Q, V), ((16, 4), (16, 3)), {}),
    "from_matrix": (qp.from_matrix, (qp.to_matrix(Q, backend="numpy"),), ((16, 3, 3),), {}),
    "from_matrix-4x4": (qp.from_matrix, (qp.to_matrix4(Q, V, backend="numpy"),), ((16, 2, 4),), {}),
    "from_matrix-orthonormalize": (qp.from_matrix, (1.01 * qp.to_matrix(Q, backend="numpy"),), ((16, 3, 3),),
                                   {"orthonormalize": True}),
    "from_frame": (qp.from_frame, tuple(frames_of(Q)[:, k] for k in range(2)), ((16, 3), (20, 3)), {}),
    "from_frames": (qp.interpolation.from_frames, (frames_of(Q),), ((16, 3, 3),), {}),
    "from_axis_angle": (qp.from_axis_angle, (V, np.linspace(-3, 3, 60, dtype=np.float32)), ((16, 3), (30,)), {}),
    "from_axis_angle-scalar": (qp.from_axis_angle, (V, 0.5), ((16, 3), None), {}),
    "to_axis_angle": (qp.to_axis_angle, (Q,), ((16, 4),), {}),
    "from_euler": (lambda a, **k: qp.from_euler("ZYX", a, **k), (V,), ((16, 3),), {}),
    "to_euler": (lambda q, **k: qp.to_euler(q, "xzx", **k), (Q,), ((16, 4),), {}),
    "nlerp": (qp.nlerp, (Q, Q2, np.linspace(0, 1, 60, dtype=np.float32)), ((16, 4), (16, 4), (16,)), {}),
    "slerp": (qp.slerp, (Q, Q2, 0.25), ((16, 4), (16, 4), None), {}),
    "slerp-float64": (qp.slerp, (Q.astype(np.float64), Q2, [0.25]), ((16, 4), None, None), {}),
    "slerp-grid": (qp.slerp, (Q[:, None], Q2[:, None], np.linspace(0, 1, 9, dtype=np.float32)),
                   ((16, 1, 4), (25, 1, 4), (4,)), {}),
    "slerp-grid-one-pair": (qp.slerp, (Q[0], Q2[0], np.linspace(0, 1, 9, dtype=np.float32)), ((4,), None, (4,)), {}),
    # ops added to the spec later take the same path with no code of their own
    "pose_multiply": (qp.pose_multiply, (Q, V, Q2, V[::-1]), ((16, 4), (20, 3), None, (16, 3)), {}),
    "to_rotvec-degrees": (qp.to_rotvec, (Q,), ((16, 4),), {"degrees": True}),
    "sclerp-grid": (qp.sclerp, (Q[:, None], V[:, None], Q2[:, None], V[::-1, None], np.linspace(0, 1, 9)),
                    ((16, 1, 4), (16, 1, 3), None, None, (4,)), {}),
    "pose_to_matrix": (qp.pose_to_matrix, (Q, V), ((16, 4), (16, 3)), {}),
    "pose_from_matrix-3x4": (qp.pose_from_matrix, (qp.pose_to_matrix(Q, V, backend="numpy")[:, :3],), ((16, 3, 4),),
                             {}),
}


@pytest.mark.parametrize("case", CASES)
def test_every_op_gives_the_numpy_paths_result_bit_for_bit(case, backend):
    op, args, chunks, kwargs = CASES[case]
    lazy = op(*(a if c is None else chunked(a, c) for a, c in zip(args, chunks)), backend=backend, **kwargs)
    expected = op(*args, backend=backend, **kwargs)
    as_tuple = (lambda out: out if isinstance(out, tuple) else (out,))
    for got, want in zip(as_tuple(lazy), as_tuple(expected)):
        assert isinstance(got, da.Array)
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got.compute(), want, strict=True)


def test_blocks_follow_the_batch_chunks_with_the_components_in_one_chunk():
    q = chunked(Q.reshape(6, 10, 4), (4, 3, 2))
    out = qp.to_matrix(q, backend="numpy")
    assert out.chunks == ((4, 2), (3, 3, 3, 1), (3,), (3,))


def test_the_grid_is_chunked_along_both_axes_with_one_kernel_call_per_block(monkeypatch):
    calls = []
    grid = reference.slerp_grid

    def recording(device, q0, q1, t, **kwargs):
        calls.append((q0.shape, q1.shape, t.shape))
        return grid(device, q0, q1, t, **kwargs)

    t = np.linspace(0, 1, 9, dtype=np.float32)
    expected = qp.slerp(Q[:, None], Q2[:, None], t, backend="numpy")
    monkeypatch.setattr(reference, "slerp_grid", recording)
    out = qp.slerp(chunked(Q[:, None], (25, 1, 4)), Q2[:, None], chunked(t, 4), backend="numpy")
    assert out.chunks == ((25, 25, 10), (4, 5), (4,))  # a last block of one time is merged: it stays a grid
    np.testing.assert_array_equal(out.compute(), expected)
    assert sorted(calls) == sorted(((n, 4), (n, 4), (m,)) for n in (25, 25, 10) for m in (4, 5))


def test_one_backend_call_per_block(monkeypatch):
    calls = []
    normalize = reference.normalize
    monkeypatch.setattr(reference, "normalize",
                        lambda device, q, **kw: calls.append(len(q)) or normalize(device, q, **kw))
    qp.normalize(chunked(Q, (16, 4)), backend="numpy").compute()
    assert sorted(calls) == [12, 16, 16, 16]


def test_nothing_is_computed_while_the_graph_is_built():
    q0, q1 = unreadable(Q, (16, 4)), unreadable(Q2, (20, 4))
    lazy = [qp.slerp(q0, q1, 0.5), qp.slerp(q0[:, None], q1[:, None], np.linspace(0, 1, 5)), qp.to_axis_angle(q0)[1],
            qp.from_matrix(qp.to_matrix4(q0, unreadable(V, 16))), interpolate(q0, q1, 4, p0=V, p1=V).p,
            interpolate(q0, q1, t=unreadable(np.linspace(0, 1, 5), 2), method="nlerp").q]
    for array in lazy:
        with pytest.raises(AssertionError, match="read while building"):
            array.compute()


def error_of(compute):
    with pytest.raises(ValueError) as info:
        compute()
    return str(info.value)


def bad_rows(array, rows, value=0.0):
    out = np.array(array, copy=True)
    out[rows] = value
    return out


# (op on NumPy-or-Dask arguments, NumPy arguments with one bad element, Dask chunks per argument)
T9 = np.linspace(0, 1, 9, dtype=np.float32)
ERRORS = {
    "normalize": (qp.normalize, (bad_rows(Q, 37),), ((16, 4),)),
    "normalize-2d": (qp.normalize, (bad_rows(Q.reshape(6, 10, 4), (4, 7)),), ((4, 3, 4),)),
    "rotate-broadcast-q": (qp.rotate, (bad_rows(Q[:1], 0), V), (None, (16, 3))),
    "slerp-t": (qp.slerp, (Q, Q2, bad_rows(np.linspace(0, 1, 60, dtype=np.float32), 41, 2e4)), ((16, 4), None, (16,))),
    "slerp-t-broadcast": (qp.slerp, (Q.reshape(6, 10, 4), Q2.reshape(6, 10, 4), bad_rows(T9[:1].repeat(10), 6, np.inf)),
                          ((4, 3, 4), (4, 3, 4), None)),
    "slerp-grid-q": (qp.slerp, (bad_rows(Q[:, None], 37), Q2[:, None], T9), ((16, 1, 4), None, (4,))),
    "slerp-grid-t": (qp.slerp, (Q[:, None], Q2[:, None], bad_rows(T9, 6, np.nan)), ((16, 1, 4), None, (4,))),
    "nlerp": (qp.nlerp, (Q, bad_rows(Q2, 50, np.nan), 0.5), ((16, 4), (25, 4), None)),
    "from_axis_angle": (qp.from_axis_angle, (V, bad_rows(np.ones(60, np.float32), 33, np.inf)), ((16, 3), (16,))),
    "from_matrix": (qp.from_matrix, (bad_rows(qp.to_matrix(Q, backend="numpy"), 21, 0.5),), ((16, 3, 3),)),
    "from_matrix-4x4": (qp.from_matrix, (bad_rows(qp.to_matrix4(Q, backend="numpy"), (45, 3, 0), 0.5),), ((16, 4, 4),)),
    "from_matrix-orthonormalize": (lambda m: qp.from_matrix(m, orthonormalize=True),
                                   (bad_rows(qp.to_matrix(Q, backend="numpy"), 21),), ((16, 3, 3),)),
    "interpolate": (lambda a, b: interpolate(a, b, 5).q, (Q, bad_rows(Q2, 44)), ((16, 4), (16, 4))),
    "interpolate-nlerp-t": (lambda a, b: interpolate(a, b, t=bad_rows(T9, 7, 1e5), method="nlerp").q, (Q, Q2),
                            ((16, 4), (16, 4))),
    "interpolate-frames": (lambda a, b: interpolate(a, b, 3, frames=True).q,
                           (frames_of(Q), bad_rows(frames_of(Q2), (50, 1, 1), 2.0)), ((16, 3, 3), (16, 3, 3))),
    "interpolate-times": (lambda a, b, t: interpolate(a, b, t=t).q, (Q, Q2, bad_rows(T9, 5, np.nan)),
                          ((16, 4), (16, 4), (4,))),
    "interpolate-times-t": (lambda a, b, t: interpolate(a, b, t=t).t, (Q, Q2, bad_rows(T9, 5, np.nan)),
                            ((16, 4), (16, 4), (4,))),
    "interpolate-frame-lerp": (lambda a, b: interpolate(a, b, 3, frames=True, method="frame-lerp").q,
                               (frames_of(Q), bad_rows(frames_of(Q2), 50, np.nan)), ((16, 3, 3), (16, 3, 3))),
}


@pytest.mark.parametrize("case", ERRORS)
def test_a_bad_element_raises_the_numpy_paths_error_with_its_index_in_the_whole_array(case):
    op, args, chunks = ERRORS[case]
    expected = error_of(lambda: op(*args))
    lazy = op(*(a if c is None else chunked(a, c) for a, c in zip(args, chunks)))  # building raises nothing
    assert error_of(lazy.compute) == expected


def test_shape_and_dtype_errors_are_raised_while_building_with_the_numpy_paths_messages():
    q = chunked(Q, 16)
    for call in (lambda a: qp.multiply(a, a[:7]), lambda a: qp.rotate(a, a), lambda a: qp.slerp(a, a, [0.5, 0.2]),
                 lambda a: interpolate(a, a[:, :3], 4), lambda a: interpolate(a, a, 4, p0=a[:, :3]),
                 lambda a: qp.to_euler(a, "xxy")):
        with pytest.raises(ValueError) as numpy_path:
            call(Q)
        with pytest.raises(ValueError) as dask_path:
            call(q)
        assert str(dask_path.value) == str(numpy_path.value)
    with pytest.raises(TypeError, match="float16"):
        qp.normalize(q.astype(np.float16))
    with pytest.raises(ValueError, match="Unknown backend"):
        qp.normalize(q, backend="cuda")


def test_interpolate_returns_lazy_poses_that_match_the_numpy_path(backend):
    p0, p1 = V, V[::-1]
    for method in ("slerp", "nlerp", "frame-lerp", "euler-lerp"):
        lazy = interpolate(chunked(Q, (16, 4)), Q2, 6, p0=chunked(p0, 20), p1=p1, method=method, backend=backend)
        want = interpolate(Q, Q2, 6, p0=p0, p1=p1, method=method, backend=backend)
        assert lazy.method == method and lazy.shape == want.shape
        for name in ("t", "q", "p", "frames"):
            got, expected = getattr(lazy, name), getattr(want, name)
            assert (got is None) == (expected is None), name
            if got is not None:
                assert isinstance(got, da.Array)
                np.testing.assert_array_equal(got.compute(), expected, strict=True)
        np.testing.assert_array_equal(lazy.to_matrix4(backend=backend).compute(), want.to_matrix4(backend=backend))


def test_interpolate_chunks_the_times_when_they_are_a_dask_array():
    t = np.linspace(-0.5, 1.5, 11)
    lazy = interpolate(chunked(Q, 25), Q2[0], t=chunked(t, 4), backend="numpy")
    assert lazy.q.chunks == ((25, 25, 10), (4, 4, 3), (4,))
    np.testing.assert_array_equal(lazy.q.compute(), interpolate(Q, Q2[0], t=t, backend="numpy").q)


def test_functions_without_a_lazy_form_refuse_dask_arrays():
    with pytest.raises(TypeError, match="`frames` is a Dask array.*frames.compute()"):
        orthonormality_error(chunked(frames_of(Q), 16))


B, K = 30, 5
KEYS = qp.random((B, K), np.float32, seed=3)
KEY_TIMES = np.cumsum(np.random.default_rng(0).uniform(0.5, 1.5, size=(B, K)), axis=1)
KEY_P = np.random.default_rng(1).normal(size=(B, K, 3)).astype(np.float32)
SAMPLES = np.linspace(-0.5, 7.5, 23)
PER_ROW = np.sort(np.random.default_rng(5).uniform(0, 7, size=(B, 17)), axis=1)


def assert_same_sampling(lazy_traj, traj, times, lazy_times):
    got, want = lazy_traj(lazy_times), traj(times)
    assert isinstance(got.q, da.Array) and got.method == want.method
    for name in ("t", "q", "p"):
        np.testing.assert_array_equal(getattr(got, name).compute(), getattr(want, name), strict=True)
    for rate in ("velocity", "angular_velocity"):
        np.testing.assert_array_equal(getattr(lazy_traj, rate)(lazy_times).compute(), getattr(traj, rate)(times),
                                      strict=True)


@pytest.mark.parametrize("method, positions", [("slerp", "linear"), ("squad", "catmull-rom")])
def test_trajectories_sample_dask_times_in_blocks(backend, method, positions):
    traj = Trajectory(KEY_TIMES, KEYS, KEY_P, method=method, positions=positions, outside="clamp", backend=backend)
    assert_same_sampling(traj, traj, SAMPLES, chunked(SAMPLES, 7))
    assert_same_sampling(traj, traj, PER_ROW, chunked(PER_ROW, (7, 5)))
    assert traj(chunked(SAMPLES, 7)).q.chunks == ((B,), (7, 7, 7, 2), (4,))


@pytest.mark.parametrize("method, positions, outside", [("slerp", "linear", "clamp"),
                                                        ("squad", "catmull-rom", "extrapolate")])
def test_trajectories_of_dask_keyframes_are_set_up_and_sampled_in_blocks_of_trajectories(backend, method, positions,
                                                                                           outside):
    options = dict(method=method, positions=positions, outside=outside, backend=backend)
    traj = Trajectory(KEY_TIMES, KEYS, KEY_P, **options)
    lazy = Trajectory(chunked(KEY_TIMES, (8, K)), chunked(KEYS, (8, 2, 4)), KEY_P, **options)
    assert isinstance(lazy, Trajectory) and lazy.batch == B and lazy.dtype == traj.dtype
    np.testing.assert_array_equal(lazy.p.compute(), traj.p)
    assert_same_sampling(lazy, traj, SAMPLES, SAMPLES)
    assert_same_sampling(lazy, traj, PER_ROW, chunked(PER_ROW, (10, 5)))
    assert lazy(SAMPLES).q.chunks == ((8, 8, 8, 6), (23,), (4,))
    shared = Trajectory(KEY_TIMES[0], chunked(KEYS, (8, K, 4)), **options)
    np.testing.assert_array_equal(shared(SAMPLES).q.compute(), Trajectory(KEY_TIMES[0], KEYS, **options)(SAMPLES).q)


def test_trajectories_compute_nothing_while_the_graph_is_built():
    lazy = Trajectory(unreadable(KEY_TIMES, (8, K)), unreadable(KEYS, (8, K, 4)), method="squad", outside="clamp")
    for result in (lazy(SAMPLES).q, lazy.angular_velocity(unreadable(SAMPLES, 5)),
                   Trajectory(KEY_TIMES, KEYS, outside="clamp")(unreadable(PER_ROW, 10)).q):
        with pytest.raises(AssertionError, match="read while building"):
            result.compute()


def with_bad(array, index, value):
    out = np.array(array, copy=True)
    out[index] = value
    return out


TRAJECTORY_ERRORS = {
    "zero keyframe": (with_bad(KEYS, (21, 3), 0), KEY_TIMES, SAMPLES),
    "keyframe times not increasing": (KEYS, with_bad(KEY_TIMES, (17, 3), KEY_TIMES[17, 2]), SAMPLES),
    "keyframe times not finite": (KEYS, with_bad(KEY_TIMES, (26, 1), np.inf), SAMPLES),
    "shared keyframe times not increasing": (KEYS, with_bad(KEY_TIMES[0], 2, KEY_TIMES[0, 1]), SAMPLES),
    "sample times not finite": (KEYS, KEY_TIMES, with_bad(SAMPLES, 19, np.nan)),
    "per-row sample times not finite": (KEYS, KEY_TIMES, with_bad(PER_ROW, (22, 12), np.nan)),
}


@pytest.mark.parametrize("case", TRAJECTORY_ERRORS)
def test_a_bad_keyframe_or_sample_time_raises_the_numpy_paths_error_with_its_index(case):
    keys, key_times, samples = TRAJECTORY_ERRORS[case]
    expected = error_of(lambda: Trajectory(key_times, keys, method="squad", outside="clamp")(samples))
    key_chunks = (8,) + key_times.shape[1:]
    lazy = Trajectory(chunked(key_times, key_chunks), chunked(keys, (8, K, 4)), method="squad", outside="clamp")
    assert error_of(lambda: lazy(samples).q.compute()) == expected
    if "sample" in case:
        eager = Trajectory(key_times, keys, method="squad", outside="clamp")
        assert error_of(lambda: eager(chunked(samples, (8,) + samples.shape[1:])).q.compute()) == expected


def test_a_sample_outside_the_keyframes_is_named_at_its_index_in_the_whole_array():
    # outside="raise" (the default) counts the samples outside: the count is the failing block's, the first
    # sample and its trajectory are named as the NumPy path names them
    samples = with_bad(np.clip(SAMPLES, 1.5, 3.5), 19, 99.0)
    expected = error_of(lambda: Trajectory(KEY_TIMES, KEYS)(samples))
    assert "the first is times[19] = 99.0" in expected
    for lazy in (Trajectory(KEY_TIMES, KEYS)(chunked(samples, 7)),
                 Trajectory(chunked(KEY_TIMES, (8, K)), KEYS)(samples)):
        got = error_of(lambda: lazy.q.compute())
        assert got.split("; the first is ")[1] == expected.split("; the first is ")[1]
    per_row = with_bad(np.clip(PER_ROW, 1.5, 3.5), (22, 12), -5.0)
    expected = error_of(lambda: Trajectory(KEY_TIMES, KEYS)(per_row))
    got = error_of(lambda: Trajectory(chunked(KEY_TIMES, (8, K)), KEYS)(per_row).q.compute())
    assert "of trajectory 22 [" in got and "the first is times[22, 12] = -5.0" in got
    assert got.split(" samples outside")[1] == expected.split(" samples outside")[1]


def test_trajectory_shape_errors_come_while_building():
    with pytest.raises(ValueError, match="no positions"):
        Trajectory(chunked(KEY_TIMES, 8), chunked(KEYS, 8)).velocity(SAMPLES)
    with pytest.raises(ValueError, match="no positions"):
        Trajectory(KEY_TIMES, KEYS).velocity(chunked(SAMPLES, 8))
    for times in (chunked(PER_ROW[:5], 5), PER_ROW[:5]):
        with pytest.raises(ValueError, match=r"Expected `times` to have shape \(M,\) or \(30, M\), got \(5, 17\)"):
            Trajectory(chunked(KEY_TIMES, 8), KEYS)(times)
    with pytest.raises(ValueError, match=r"Expected `times` to have shape \(5,\) or \(30, 5\)"):
        Trajectory(chunked(KEY_TIMES[:, :4], 8), KEYS)
    with pytest.raises(ValueError, match="Unknown `method`"):
        Trajectory(chunked(KEY_TIMES, 8), KEYS, method="cubic")
