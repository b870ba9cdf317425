"""Pose interpolation (issue 4): interpolate, Trajectory and the quality metrics.

Oracles: SciPy (``Slerp``, ``RotationSpline``, ``Rotation.from_euler``), the
NumPy reference backend, and small independent formulas written here (nlerp,
the SVD polar factor, the Barry–Goldman pyramid, central differences).
"""
from __future__ import annotations

import importlib
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

import quatpose
from quatpose.interpolation import (
    METHODS,
    Poses,
    Trajectory,
    _searchsorted_rows,
    angular_speed_uniformity,
    frame_dependence,
    from_frames,
    geodesic_deviation,
    interpolate,
    orthonormality_error,
)

from quatpose import _backends as registry

BACKENDS = ("numpy", "warp", "opencl", "drjit")
REQUIRE_ALL = bool(os.environ.get("CI"))
TOL = {np.dtype(np.float64): 1e-12, np.dtype(np.float32): 2e-6}


def runs_or_skip(name: str, dtype=np.float64) -> str:
    """``name`` if that backend runs here with ``dtype``; else skip with the reason (fail under CI)."""
    try:
        registry.resolve(name, np.dtype(dtype), 1)
    except ValueError as exc:  # BackendUnavailable or an unsupported dtype, with the reason
        message = str(exc)
    except ModuleNotFoundError as exc:
        if exc.name != f"quatpose._backends.{name}":
            raise
        message = f"backend module {exc.name} is not in this checkout"
    else:
        return name
    if REQUIRE_ALL and "does not support" not in message:
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    return runs_or_skip(request.param)


@pytest.fixture(params=[(b, d) for b in BACKENDS for d in (np.float32, np.float64)],
                ids=[f"{b}-{np.dtype(d).name}" for b in BACKENDS for d in (np.float32, np.float64)])
def target(request):
    name, dtype = request.param
    return runs_or_skip(name, dtype), np.dtype(dtype)


def matrices(q):
    return Rotation.from_quat(np.asarray(q, np.float64).reshape(-1, 4)).as_matrix()


def angle(a, b):
    """Rotation angle between quaternions (sign-blind), float64, elementwise over (..., 4)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    return 4 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def polar(m):
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt


def lecture_frames():
    """The lecture's G and H: v_g = ([1, 1, 1], [2, −3, 1]), v_h = ([8, 12, 8], [1, −2/3, 1]).

    G's two vectors are orthogonal; H's are not (v_h[0]·v_h[1] = 8, cos 0.31), so
    H is made a frame by Gram–Schmidt (keep v_h[0], project v_h[1]); the third
    axis is the cross product.  Rows are the unit axis vectors.
    """
    def frame(x, y):
        x = np.asarray(x, float) / np.linalg.norm(x)
        y = np.asarray(y, float) - (np.dot(y, x)) * x
        y /= np.linalg.norm(y)
        return np.stack([x, y, np.cross(x, y)])

    return frame([1, 1, 1], [2, -3, 1]), frame([8, 12, 8], [1, -2 / 3, 1])


# --------------------------------------------------------------------------- interpolate


def test_slerp_matches_scipy_and_has_exact_ends():
    q0 = quatpose.random((5,), seed=1)
    q1 = quatpose.random((5,), seed=2)
    q1[1] = -q1[1]  # other hemisphere: the shorter arc must still be taken
    poses = interpolate(q0, q1, 9, backend="numpy")
    assert isinstance(poses, Poses) and poses.q.shape == (5, 9, 4) and poses.t.shape == (9,)
    np.testing.assert_array_equal(poses.t, np.linspace(0, 1, 9))
    for n in range(5):
        ref = Slerp([0, 1], Rotation.from_quat([q0[n], q1[n]]))(poses.t).as_matrix()
        np.testing.assert_allclose(matrices(poses.q[n]), ref, atol=1e-12)
    np.testing.assert_array_equal(poses.q[:, 0], quatpose.normalize(q0, backend="numpy"))
    np.testing.assert_array_equal(np.abs(poses.q[:, -1]), np.abs(quatpose.normalize(q1, backend="numpy")))
    assert poses.p is None and poses.frames is None


def test_slerp_runs_as_one_grid_launch(monkeypatch):
    reference = importlib.import_module("quatpose.reference")
    calls = []
    for op in ("slerp", "slerp_grid"):
        original = getattr(reference, op)
        monkeypatch.setattr(reference, op, lambda *a, _o=original, _n=op, **k: calls.append(_n) or _o(*a, **k))
    q = quatpose.random((50,), seed=0)
    interpolate(q, q[::-1], 32, backend="numpy")
    assert calls == ["slerp_grid"]


def test_lecture_quaternion_example_halfway():
    # G = F, H = −90° about y: q_h ≈ (0, −0.707, 0, 0.707) (x, y, z, w); rotates x onto z.
    h = quatpose.from_axis_angle([0, 1, 0], -np.pi / 2)
    np.testing.assert_allclose(quatpose.rotate(h, [1, 0, 0]), [0, 0, 1], atol=1e-15)
    poses = interpolate([0, 0, 0, 1], h, 3, backend="numpy")
    np.testing.assert_allclose(poses.q[0, 1], quatpose.from_axis_angle([0, 1, 0], -np.pi / 4), atol=1e-15)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_on_every_backend_matches_numpy(method, target):
    name, dtype = target
    q0 = quatpose.random((6,), dtype, seed=3)
    q1 = quatpose.random((6,), dtype, seed=4)
    p0 = np.random.default_rng(5).normal(size=(6, 3)).astype(dtype)
    p1 = np.random.default_rng(6).normal(size=(6, 3)).astype(dtype)
    got = interpolate(q0, q1, 11, p0=p0, p1=p1, method=method, backend=name)
    ref = interpolate(q0, q1, 11, p0=p0, p1=p1, method=method, backend="numpy")
    assert got.q.shape == (6, 11, 4) and got.p.shape == (6, 11, 3)
    assert got.q.dtype == dtype and got.p.dtype == dtype and got.t.dtype == np.float64
    tol = TOL[dtype] * (10 if method == "frame-lerp" else 1)  # an SVD in between
    assert np.max(angle(got.q, ref.q)) <= 4 * tol
    np.testing.assert_allclose(np.linalg.norm(got.q.astype(np.float64), axis=-1), 1, atol=4 * tol)
    # every method starts at G and ends at H (as rotations)
    assert np.max(angle(got.q[:, 0], q0)) <= 8 * tol and np.max(angle(got.q[:, -1], q1)) <= 8 * tol
    if method == "frame-lerp":
        assert got.frames.shape == (6, 11, 3, 3) and got.frames.dtype == dtype


def test_nlerp_matches_its_formula():
    q0 = quatpose.random((4,), seed=7)
    q1 = quatpose.random((4,), seed=8)
    t = np.array([0.0, 0.2, 0.5, 0.9, 1.0])
    got = interpolate(q0, q1, t=t, method="nlerp", backend="numpy").q
    q1s = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    lin = (1 - t[None, :, None]) * q0[:, None] + t[None, :, None] * q1s[:, None]
    np.testing.assert_allclose(got, lin / np.linalg.norm(lin, axis=-1, keepdims=True), atol=1e-15)


@pytest.mark.parametrize("method", ["slerp", "nlerp"])
def test_times_beyond_the_parameter_limit_are_refused(method):
    """Both geodesic methods apply the ops' range check to `t` (nlerp once returned NaN silently)."""
    q0, q1 = quatpose.random(3, np.float32, seed=1), quatpose.random(3, np.float32, seed=2)
    with pytest.raises(ValueError, match="`t` is out of range at index 1"):
        interpolate(q0, q1, t=np.array([0.0, 1e5], np.float32), method=method, backend="numpy")
    poses = interpolate(q0, q1, t=np.array([0.0, 1e5], np.float32), method=method, backend="numpy", check=False)
    assert np.isnan(poses.q[:, 1]).all() and np.isfinite(poses.q[:, 0]).all()


def test_frame_lerp_returns_raw_frames_and_nearest_rotation():
    q0 = quatpose.random((3,), seed=9)
    q1 = quatpose.random((3,), seed=10)
    poses = interpolate(q0, q1, 5, method="frame-lerp", backend="numpy")
    f0, f1 = (np.swapaxes(matrices(q).reshape(3, 3, 3), -1, -2) for q in (q0, q1))
    t = poses.t[None, :, None, None]
    expected = (1 - t) * f0[:, None] + t * f1[:, None]
    np.testing.assert_allclose(poses.frames, expected, atol=1e-15)
    np.testing.assert_allclose(matrices(poses.q).reshape(3, 5, 3, 3), polar(np.swapaxes(expected, -1, -2)),
                               atol=1e-12)
    assert orthonormality_error(poses)[:, 2].min() > 1e-3  # not orthonormal halfway
    np.testing.assert_array_less(orthonormality_error(poses)[:, [0, -1]], 1e-14)  # but at the ends


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz"])
def test_euler_lerp_matches_scipy(seq):
    """Each of SciPy's angles moves by its difference wrapped into [-π, π]: the shorter way round."""
    q0 = quatpose.random((40,), seed=11)
    q1 = quatpose.random((40,), seed=12)
    poses = interpolate(q0, q1, 7, method="euler-lerp", seq=seq, backend="numpy")
    e0 = Rotation.from_quat(q0).as_euler(seq)
    step = np.angle(np.exp(1j * (Rotation.from_quat(q1).as_euler(seq) - e0)))
    assert (np.abs(step) > np.pi / 2).any()  # pairs whose angles wrap are among them
    t = poses.t[None, :, None]
    ref = Rotation.from_euler(seq, (e0[:, None] + t * step[:, None]).reshape(-1, 3)).as_matrix()
    np.testing.assert_allclose(matrices(poses.q), ref, atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_euler_lerp_across_the_180_degree_wrap_takes_the_small_step(dtype):
    """A heading from 179° to -179° turns by 2°, not by 358° the other way (which read as 168° off the
    geodesic on 30 Hz camera data); what is left off the geodesic is the method's own, small here."""
    g = quatpose.from_euler("xyz", np.deg2rad([10.0, 20.0, 179.0])).astype(dtype)
    h = quatpose.from_euler("xyz", np.deg2rad([12.0, 21.0, -179.0])).astype(dtype)
    poses = interpolate(g, h, 9, method="euler-lerp", backend="numpy")
    assert poses.q.dtype == dtype
    angles = np.rad2deg(quatpose.to_euler(poses.q[0].astype(np.float64), "xyz"))
    np.testing.assert_allclose(angles[:, :2], np.linspace([10.0, 20.0], [12.0, 21.0], 9), atol=1e-4)
    np.testing.assert_allclose(np.remainder(angles[:, 2], 360.0), np.linspace(179.0, 181.0, 9), atol=1e-4)
    assert 1e-3 < np.rad2deg(geodesic_deviation(poses, g, h)[0]) < 0.05
    slerp = interpolate(g, h, 9, backend="numpy")
    assert geodesic_deviation(slerp, g, h)[0] < TOL[np.dtype(dtype)]


def test_positions_interpolate_linearly_with_exact_ends():
    q0 = quatpose.random((2,), seed=13)
    q1 = quatpose.random((2,), seed=14)
    p0 = np.array([[1.0, 2.0, 3.0], [0.1, 0.2, 0.3]])
    p1 = np.array([[-1.0, 0.5, 7.0], [0.7, -0.3, 0.3]])
    t = np.array([0.0, 0.25, 0.5, 1.0, 1.5])
    p = interpolate(q0, q1, t=t, p0=p0, p1=p1, backend="numpy").p
    np.testing.assert_array_equal(p[:, 0], p0)
    np.testing.assert_array_equal(p[:, 3], p1)
    np.testing.assert_allclose(p, p0[:, None] + t[None, :, None] * (p1 - p0)[:, None], atol=1e-15)
    m4 = interpolate(q0, q1, t=t, p0=p0, p1=p1, backend="numpy").to_matrix4()
    assert m4.shape == (2, 5, 4, 4)
    np.testing.assert_allclose(m4[:, :, :3, 3], p, atol=0)
    np.testing.assert_allclose(m4[:, :, :3, :3], interpolate(q0, q1, t=t, backend="numpy").to_matrix(), atol=0)


@pytest.mark.parametrize("method", METHODS)
def test_frames_input_equals_quaternion_input(method):
    q0 = quatpose.random((4,), seed=15)
    q1 = quatpose.random((4,), seed=16)
    f0 = np.swapaxes(quatpose.to_matrix(q0), -1, -2)  # row k = image of e_k
    f1 = np.swapaxes(quatpose.to_matrix(q1), -1, -2)
    np.testing.assert_allclose(angle(from_frames(f0), q0), 0, atol=1e-15)
    a = interpolate(q0, q1, 6, method=method, backend="numpy")
    b = interpolate(f0, f1, 6, frames=True, method=method, backend="numpy")
    assert np.max(angle(a.q, b.q)) < 1e-12
    if method == "frame-lerp":
        np.testing.assert_allclose(a.frames, b.frames, atol=1e-15)


def test_single_pair_and_broadcast():
    q0 = quatpose.random((), seed=17)
    q1 = quatpose.random((3,), seed=18)
    assert interpolate(q0, q1[0], 4, backend="numpy").q.shape == (1, 4, 4)
    both = interpolate(q0, q1, 4, backend="numpy").q
    assert both.shape == (3, 4, 4)
    np.testing.assert_array_equal(both[2], interpolate(q0, q1[2], 4, backend="numpy").q[0])


def test_integer_input_computes_in_float64_and_float32_stays():
    assert interpolate([0, 0, 0, 1], [0, 1, 0, 1], 3, backend="numpy").q.dtype == np.float64
    q = quatpose.random((2,), np.float32, seed=0)
    for method in METHODS:
        assert interpolate(q, q[::-1], 3, method=method, backend="numpy").q.dtype == np.float32


def test_interpolate_validation_messages():
    q = quatpose.random((3,), seed=19)
    with pytest.raises(ValueError, match="exactly one of `steps`.*got neither"):
        interpolate(q, q)
    with pytest.raises(ValueError, match="exactly one of `steps`.*got both"):
        interpolate(q, q, 4, t=[0, 1])
    with pytest.raises(ValueError, match=r"`steps` to be an integer >= 2.*got 1"):
        interpolate(q, q, 1)
    with pytest.raises(TypeError, match="`steps`"):
        interpolate(q, q, 2.5)
    with pytest.raises(ValueError, match=r"^Expected `q1` to have shape \(N, 4\) or \(4,\), got \(3, 3\)\.$"):
        interpolate(q, np.ones((3, 3)), 4)
    with pytest.raises(ValueError, match=r"Expected `q0` to have shape \(N, 3, 3\) or \(3, 3\), got \(3, 4\)"):
        interpolate(q, q, 4, frames=True)
    with pytest.raises(ValueError, match=r"Expected `t` to have shape \(M,\)"):
        interpolate(q, q, t=[[0, 1]])
    with pytest.raises(ValueError, match="`t` is non-finite.*index 1"):
        interpolate(q, q, t=[0, np.nan])
    with pytest.raises(ValueError, match="both `p0` and `p1`"):
        interpolate(q, q, 4, p0=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"`p1` to have shape \(N, 3\) or \(3,\), got \(3, 2\)"):
        interpolate(q, q, 4, p0=np.zeros((3, 3)), p1=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"Batch shapes do not broadcast: `q0` \(3,\), `q1` \(2,\)"):
        interpolate(q, q[:2], 4)
    with pytest.raises(ValueError, match="Unknown `method` 'lerp'; expected one of 'slerp'"):
        interpolate(q, q, 4, method="lerp")
    bad = q.copy()
    bad[2] = 0
    for method in METHODS:
        with pytest.raises(ValueError, match="`q1` has zero norm at index 2"):
            interpolate(q, bad, 4, method=method, backend="numpy")
    bad0 = q.copy()
    bad0[2] = np.nan
    bad[1] = np.inf
    for method in METHODS:  # the smallest bad index over both arguments, as the kernels report it
        with pytest.raises(ValueError, match=r"`q1` is non-finite \(NaN or inf\) at index 1:"):
            interpolate(bad0, bad, 4, method=method, backend="numpy")
    sheared = np.eye(3)[None].repeat(2, 0)
    sheared[1, 0, 1] = 0.3
    with pytest.raises(ValueError, match=r"`q1` \(frames=True\):.*not orthonormal at index 1"):
        interpolate(np.eye(3), sheared, 4, frames=True, backend="numpy")


# --------------------------------------------------------------------------- metrics and the lecture


def test_lecture_example_metrics_put_numbers_on_the_argument():
    g, h = lecture_frames()
    q0, q1 = from_frames(g), from_frames(h)
    r = quatpose.from_axis_angle([0.3, -0.5, 0.8], 1.1)
    m = {}
    for method in METHODS:
        poses = interpolate(g, h, 17, frames=True, method=method, backend="numpy")
        m[method] = (orthonormality_error(poses).max(), angular_speed_uniformity(poses)[0],
                     geodesic_deviation(poses, q0, q1)[0], frame_dependence(method, q0, q1, 17, r, backend="numpy")[0])
    # slerp is perfect on all four
    assert m["slerp"][0] < 1e-14 and abs(m["slerp"][1] - 1) < 1e-9 and m["slerp"][2] < 1e-13 and m["slerp"][3] < 1e-12
    # nlerp: right path, wrong speed
    assert m["nlerp"][1] > 1.001 and m["nlerp"][2] < 1e-13
    # frame-lerp: frames are not orthonormal (the lecture's point) and the speed is not uniform
    assert m["frame-lerp"][0] > 0.01 and m["frame-lerp"][1] > 1.01
    # euler-lerp: leaves the geodesic, uneven speed, depends on F
    assert m["euler-lerp"][2] > 1e-3 and m["euler-lerp"][1] > 1.01 and m["euler-lerp"][3] > 1e-3


def test_frame_lerp_halfway_on_the_lecture_rotation_is_far_from_orthonormal():
    h = quatpose.from_axis_angle([0, 1, 0], -np.pi / 2)
    poses = interpolate([0, 0, 0, 1], h, 3, method="frame-lerp", backend="numpy")
    # x axis (1,0,0) -> (0,0,1): halfway (0.5, 0, 0.5), |v|² = 0.5
    np.testing.assert_allclose(poses.frames[0, 1, 0], [0.5, 0, 0.5], atol=1e-16)
    np.testing.assert_allclose(orthonormality_error(poses)[0], [0, 0.5, 0], atol=1e-15)
    # ... yet its nearest rotation is slerp's: frame-lerp stays on the geodesic
    assert geodesic_deviation(poses, [0, 0, 0, 1], h)[0] < 1e-15


def test_euler_lerp_depends_on_the_frame_and_slerp_does_not():
    q0 = quatpose.random((8,), seed=20)
    q1 = quatpose.random((8,), seed=21)
    r = quatpose.random((), seed=22)
    euler = frame_dependence("euler-lerp", q0, q1, 9, r, backend="numpy")
    assert euler.shape == (8,) and euler.dtype == np.float64
    assert euler.min() > 1e-5 and np.median(euler) > 0.5  # how much depends on the pair
    for method in ("slerp", "nlerp", "frame-lerp"):
        assert frame_dependence(method, q0, q1, 9, r, backend="numpy").max() < 1e-12, method
    # the identity rotation of F changes nothing, even for euler-lerp
    assert frame_dependence("euler-lerp", q0, q1, 9, [0, 0, 0, 1], backend="numpy").max() < 1e-12


def test_metrics_on_known_sequences():
    axis = np.array([0.0, 0.0, 1.0])
    uneven = quatpose.from_axis_angle(axis, np.array([0.0, 0.1, 0.3, 0.6])[:, None] * np.ones(1))
    np.testing.assert_allclose(angular_speed_uniformity(uneven[None, :, 0]), [3.0], rtol=1e-12)
    still = np.tile([0.0, 0, 0, 1], (4, 1))
    assert angular_speed_uniformity(still) == 1.0
    # a sample 0.2 rad off the arc (rotated about x, the arc is about z)
    arc = quatpose.from_axis_angle(axis, np.linspace(0, 1, 5)[:, None] * np.ones(1))[:, 0]
    off = arc.copy()
    off[2] = quatpose.multiply(quatpose.from_axis_angle([1, 0, 0], 0.2), arc[2])
    np.testing.assert_allclose(geodesic_deviation(off, arc[0], arc[-1]), 0.2, rtol=1e-12)
    assert geodesic_deviation(-arc, arc[0], arc[-1]) < 1e-15  # sign-blind
    # beyond the end of the arc the distance is to the end point
    past = quatpose.from_axis_angle(axis, 1.5)
    np.testing.assert_allclose(geodesic_deviation(past[None], arc[0], arc[-1]), 0.5, rtol=1e-12)
    sheared = np.eye(3).copy()
    sheared[0, 1] = 0.1
    np.testing.assert_allclose(orthonormality_error(np.stack([np.eye(3), sheared])), [0, 0.1], atol=1e-16)


@pytest.mark.parametrize("arc", [1e-2, 1e-4, 1e-6])
def test_geodesic_deviation_is_exact_on_short_arcs(arc):
    """Camera frames at 30 Hz are ~1e-3 rad apart: slerp's samples are on the arc to rounding (they read
    ~1e-9 rad off at 1e-6), and a sample 1e-9 rad off it (about x, the arc is about z) reads 1e-9."""
    r = quatpose.random((20,), seed=5)  # the arcs start anywhere: the metric must not rely on zeros
    q0 = r
    q1 = quatpose.multiply(r, quatpose.from_axis_angle([0, 0, 1], arc))
    on = interpolate(q0, q1, 9, backend="numpy")
    assert geodesic_deviation(on, q0, q1).max() < 1e-14
    halfway = quatpose.multiply(r, quatpose.from_axis_angle([0, 0, 1], arc / 2))
    off = quatpose.multiply(halfway, quatpose.from_axis_angle([1, 0, 0], 1e-9))
    np.testing.assert_allclose(geodesic_deviation(off[:, None], q0, q1), 1e-9, rtol=1e-6)


# --------------------------------------------------------------------------- trajectories


def keyframes(k=7, seed=0, b=None):
    rng = np.random.default_rng(seed)
    shape = (k,) if b is None else (b, k)
    times = np.cumsum(rng.uniform(0.1, 2.0, shape), axis=-1) - 1.0
    q = quatpose.random(shape, seed=seed + 1)
    p = rng.normal(size=shape + (3,))
    return times, q, p


def test_trajectory_slerp_matches_scipy_slerp():
    times, q, _ = keyframes()
    traj = Trajectory(times, q, backend="numpy")
    s = np.concatenate([np.linspace(times[0], times[-1], 200), times])
    got = traj(s)
    assert got.q.shape == (1, len(s), 4)
    np.testing.assert_allclose(matrices(got.q), Slerp(times, Rotation.from_quat(q))(s).as_matrix(), atol=1e-12)


def test_trajectory_clamps_outside_the_keyframes():
    times, q, p = keyframes()
    for method in ("slerp", "squad"):
        traj = Trajectory(times, q, p, method=method, positions="catmull-rom", outside="clamp", backend="numpy")
        out = traj([times[0] - 5, times[0], times[-1], times[-1] + 1])
        np.testing.assert_allclose(matrices(out.q[0, [0, 1]]), matrices(q[[0, 0]]), atol=1e-15)
        np.testing.assert_allclose(matrices(out.q[0, [2, 3]]), matrices(q[[-1, -1]]), atol=1e-15)
        np.testing.assert_allclose(out.p[0], p[[0, 0, -1, -1]], atol=1e-15)
        w = traj.angular_velocity([times[0] - 5, times[-1] + 1])
        np.testing.assert_array_equal(w, 0)
        assert np.all(np.abs(traj.angular_velocity([times[0], times[-1]])) > 0)


def test_trajectory_raises_outside_the_keyframes_by_default():
    times = np.array([0.0, 1.0, 2.5])
    q = quatpose.random((3,), seed=2)
    traj = Trajectory(times, q, np.zeros((3, 3)), backend="numpy")
    assert traj.outside == "raise"
    inside = traj(times)  # the ends themselves are inside
    np.testing.assert_allclose(matrices(inside.q[0]), matrices(q), atol=1e-14)
    for call in (traj, traj.angular_velocity, traj.velocity):
        with pytest.raises(ValueError) as err:
            call([0.5, 2.5, 2.75, -1.0, 1.0])
        assert str(err.value) == (
            "`times` has 2 of 5 samples outside the keyframe times [0.0, 2.5]; the first is times[2] = 2.75.  "
            'Pass outside="clamp" to hold the end poses there or outside="extrapolate" to continue the end segments.')
        assert "np.float64" not in str(err.value)


def test_trajectory_outside_error_names_the_trajectory_of_per_trajectory_times():
    times = np.array([[0.0, 1.0], [0.0, 3.0]])
    traj = Trajectory(times, quatpose.random((2, 2), seed=3), backend="numpy")
    with pytest.raises(ValueError, match=r"1 of 2 samples outside the keyframe times of trajectory 0 \[0.0, 1.0\]; "
                                         r"the first is times\[1\] = 3.0\."):
        traj([0.5, 3.0])
    with pytest.raises(ValueError, match=r"1 of 4 samples .* of trajectory 1 \[0.0, 3.0\]; the first is "
                                         r"times\[1, 1\] = 3.5\."):
        traj([[0.5, 1.0], [0.5, 3.5]])
    with pytest.raises(ValueError, match="Unknown `outside` 'hold'; expected one of 'raise', 'clamp', 'extrapolate'."):
        Trajectory(times, quatpose.random((2, 2), seed=3), outside="hold")


@pytest.mark.parametrize("method", ["slerp", "squad"])
@pytest.mark.parametrize("positions", ["linear", "catmull-rom"])
def test_trajectory_extrapolates_along_the_end_chords(method, positions):
    """Beyond the ends: slerp of the end segment's keyframes at u < 0 or u > 1 (SciPy's Slerp of those two
    keyframes, extrapolated with the constant rotation vector of the chord), positions on the chord's line."""
    times, q, p = keyframes(k=6, seed=7)
    traj = Trajectory(times, q, p, method=method, positions=positions, outside="extrapolate", backend="numpy")
    h0, h1 = times[1] - times[0], times[-1] - times[-2]
    before = times[0] - np.array([0.25, 1.0, 3.0]) * h0
    after = times[-1] + np.array([0.25, 1.0, 3.0]) * h1
    got = traj(np.concatenate([before, after]))
    first = Rotation.from_quat(q[[0, 1]])
    last = Rotation.from_quat(q[[-2, -1]])

    def chord(r: Rotation, u: np.ndarray) -> np.ndarray:
        step = (r[1] * r[0].inv()).as_rotvec()
        return (Rotation.from_rotvec(u[:, None] * step) * r[0]).as_matrix()

    np.testing.assert_allclose(matrices(got.q[0, :3]), chord(first, (before - times[0]) / h0), atol=1e-12)
    np.testing.assert_allclose(matrices(got.q[0, 3:]), chord(last, (after - times[-2]) / h1), atol=1e-12)
    u0 = ((before - times[0]) / h0)[:, None]
    u1 = ((after - times[-2]) / h1)[:, None]
    np.testing.assert_allclose(got.p[0, :3], (1 - u0) * p[0] + u0 * p[1], atol=1e-12)
    np.testing.assert_allclose(got.p[0, 3:], (1 - u1) * p[-2] + u1 * p[-1], atol=1e-12)
    # velocities: the end chords', constant outside, and equal to the curve's own at the end keyframes (C¹)
    w = traj.angular_velocity(np.concatenate([before, [times[0]], [times[-1]], after]))[0]
    w0 = (first[1] * first[0].inv()).as_rotvec() / h0
    w1 = (last[1] * last[0].inv()).as_rotvec() / h1
    np.testing.assert_allclose(w[:4], np.broadcast_to(w0, (4, 3)), atol=1e-12)
    np.testing.assert_allclose(w[4:], np.broadcast_to(w1, (4, 3)), atol=1e-12)
    vel = traj.velocity(np.concatenate([before, [times[0]], [times[-1]], after]))[0]
    np.testing.assert_allclose(vel[:4], np.broadcast_to((p[1] - p[0]) / h0, (4, 3)), atol=1e-12)
    np.testing.assert_allclose(vel[4:], np.broadcast_to((p[-1] - p[-2]) / h1, (4, 3)), atol=1e-12)
    # inside, extrapolate changes nothing
    s = np.linspace(times[0], times[-1], 50)
    plain = Trajectory(times, q, p, method=method, positions=positions, backend="numpy")
    np.testing.assert_array_equal(traj(s).q, plain(s).q)
    np.testing.assert_array_equal(traj(s).p, plain(s).p)


def test_trajectory_extrapolation_refuses_samples_too_far_out():
    times = np.array([0.0, 1.0])
    q = quatpose.random((2,), np.float32, seed=4)
    traj = Trajectory(times, q, outside="extrapolate", backend="numpy")
    assert np.isfinite(traj([-9999.0, 10000.0]).q).all()
    with pytest.raises(ValueError, match=r"`times\[1\]` = 20002.0 is 2e\+04 end-segment lengths outside the "
                                         r"keyframe times; in float32 extrapolation goes at most 10000 of them."):
        traj([0.5, 20002.0])


def test_squad_interpolates_the_keyframes_like_rotation_spline():
    times, q, _ = keyframes(k=6, seed=3)
    squad = Trajectory(times, q, method="squad", backend="numpy")
    spline = RotationSpline(times, Rotation.from_quat(q))
    np.testing.assert_allclose(matrices(squad(times).q), spline(times).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrices(squad(times).q), matrices(q), atol=1e-12)


def test_two_keyframe_squad_is_slerp_is_rotation_spline():
    times, q, _ = keyframes(k=2, seed=4)
    s = np.linspace(times[0], times[1], 9)
    squad = Trajectory(times, q, method="squad", backend="numpy")
    spline = RotationSpline(times, Rotation.from_quat(q))
    np.testing.assert_allclose(matrices(squad(s).q), spline(s).as_matrix(), atol=1e-12)
    # SciPy's angular rate is in the body frame: rotate ours (world) by q⁻¹
    world = squad.angular_velocity(s)[0]
    body = quatpose.rotate(quatpose.conjugate(squad(s).q[0]), world)
    np.testing.assert_allclose(body, spline(s, 1), atol=1e-12)


@pytest.mark.parametrize("method", ["slerp", "squad"])
def test_angular_velocity_matches_central_differences(method):
    times, q, _ = keyframes(k=6, seed=5)
    traj = Trajectory(times, q, method=method, backend="numpy")
    rng = np.random.default_rng(6)
    s = np.sort(rng.uniform(times[0], times[-1], 60))
    s = s[np.min(np.abs(s[:, None] - times[None]), axis=1) > 1e-4]  # not across a slerp kink
    h = 1e-6
    plus, minus = traj(s + h).q[0], traj(s - h).q[0]
    fd = (Rotation.from_quat(plus) * Rotation.from_quat(minus).inv()).as_rotvec() / (2 * h)
    got = traj.angular_velocity(s)[0]
    np.testing.assert_allclose(got, fd, atol=1e-6 * max(1, np.abs(fd).max()))


def test_squad_is_c1_across_nonuniform_knots():
    # strongly non-uniform spacing: Shoemake's uniform control points would jump here
    times = np.array([0.0, 0.1, 1.5, 1.7, 4.0, 4.05])
    q = quatpose.random((6,), seed=7)
    squad = Trajectory(times, q, method="squad", backend="numpy")
    eps = 1e-9
    for k in range(1, 5):
        before, at, after = squad.angular_velocity([times[k] - eps, times[k], times[k] + eps])[0]
        scale = np.abs(at).max()
        assert np.abs(before - at).max() < 1e-5 * scale and np.abs(after - at).max() < 1e-5 * scale, k
        # the tangent at the knot is the central difference (A − C)/(h_{k−1} + h_k), in world coordinates
        a = Rotation.from_quat(q[k]).inv() * Rotation.from_quat(q[k + 1])
        c = Rotation.from_quat(q[k]).inv() * Rotation.from_quat(q[k - 1])
        body = (a.as_rotvec() - c.as_rotvec()) / (times[k + 1] - times[k - 1])
        np.testing.assert_allclose(Rotation.from_quat(q[k]).apply(body), at, atol=1e-12 * max(1, scale))
    # slerp, for contrast, has corners at the knots
    slerp = Trajectory(times, q, backend="numpy")
    jumps = [np.abs(np.subtract(*slerp.angular_velocity([times[k] - eps, times[k] + eps])[0])).max() for k in range(1, 5)]
    assert min(jumps) > 1e-2
    # and RotationSpline is continuous too (its own, different, tangents)
    spline = RotationSpline(times, Rotation.from_quat(q))
    for k in range(1, 5):
        w = spline([times[k] - eps, times[k] + eps], 1)
        assert np.abs(w[0] - w[1]).max() < 1e-5 * np.abs(w).max()


@pytest.mark.parametrize("method", ["slerp", "squad"])
def test_flipped_keyframes_give_the_same_rotations(method):
    times, q, _ = keyframes(k=8, seed=8)
    flipped = q.copy()
    flipped[[1, 3, 4, 7]] *= -1
    s = np.linspace(times[0], times[-1], 50)
    a = Trajectory(times, q, method=method, backend="numpy")
    b = Trajectory(times, flipped, method=method, backend="numpy")
    np.testing.assert_array_equal(a(s).q, b(s).q)
    np.testing.assert_array_equal(a.angular_velocity(s), b.angular_velocity(s))
    np.testing.assert_allclose(matrices(b(s).q), Slerp(times, Rotation.from_quat(flipped))(s).as_matrix()
                               if method == "slerp" else matrices(a(s).q), atol=1e-12)
    # the keyframes were aligned: consecutive dot products are >= 0
    assert np.all(np.sum(b.q[0, 1:] * b.q[0, :-1], axis=-1) >= 0)


@pytest.mark.parametrize("method", ["slerp", "squad"])
@pytest.mark.parametrize("outside", ["clamp", "extrapolate"])
def test_batched_trajectories_equal_a_loop(method, outside):
    times, q, p = keyframes(k=5, seed=9, b=4)
    traj = Trajectory(times, q, p, method=method, positions="catmull-rom", outside=outside, backend="numpy")
    shared = np.linspace(-1.0, 6.0, 23)
    own = np.sort(np.random.default_rng(10).uniform(-1.5, 8.0, (4, 17)), axis=1)
    own[:, 3] = times[:, 2]  # exactly at a knot
    for s in (shared, own):
        batch, w = traj(s), traj.angular_velocity(s)
        v = traj.velocity(s)
        for b in range(4):
            one = Trajectory(times[b], q[b], p[b], method=method, positions="catmull-rom", outside=outside,
                             backend="numpy")
            sb = s if s.ndim == 1 else s[b]
            np.testing.assert_array_equal(batch.q[b], one(sb).q[0])
            np.testing.assert_array_equal(batch.p[b], one(sb).p[0])
            np.testing.assert_array_equal(w[b], one.angular_velocity(sb)[0])
            np.testing.assert_array_equal(v[b], one.velocity(sb)[0])
    shared_times = Trajectory(times[0], q, method=method, outside=outside, backend="numpy")  # (K,) times, (B, K, 4)
    np.testing.assert_array_equal(shared_times(shared).q[2], Trajectory(times[0], q[2], method=method, outside=outside,
                                                                        backend="numpy")(shared).q[0])


def test_row_searchsorted_equals_numpy_searchsorted():
    rng = np.random.default_rng(11)
    knots = np.sort(rng.uniform(0, 10, (6, 9)), axis=1)
    samples = rng.uniform(-1, 11, (6, 40))
    samples[:, :9] = knots  # ties: side="right"
    got = _searchsorted_rows(knots, samples)
    expected = np.stack([np.searchsorted(knots[b], samples[b], side="right") for b in range(6)])
    np.testing.assert_array_equal(got, expected)


def barry_goldman(t4, p4, t):
    """Catmull–Rom with knots t4 on the middle segment, by the Barry–Goldman pyramid (independent oracle)."""
    t0, t1, t2, t3 = t4
    p0, p1, p2, p3 = p4
    lerp = lambda a, b, ta, tb: ((tb - t)[:, None] * a + (t - ta)[:, None] * b) / (tb - ta)
    a1, a2, a3 = lerp(p0, p1, t0, t1), lerp(p1, p2, t1, t2), lerp(p2, p3, t2, t3)
    b1, b2 = lerp(a1, a2, t0, t2), lerp(a2, a3, t1, t3)
    return lerp(b1, b2, t1, t2)


def test_catmull_rom_positions():
    times, q, p = keyframes(k=6, seed=12)
    traj = Trajectory(times, q, p, positions="catmull-rom", backend="numpy")
    np.testing.assert_allclose(traj(times).p[0], p, atol=1e-14)
    for i in range(1, 4):  # interior segments: the pyramid over knots i-1 .. i+2
        s = np.linspace(times[i], times[i + 1], 7)
        np.testing.assert_allclose(traj(s).p[0], barry_goldman(times[i - 1:i + 3], p[i - 1:i + 3], s), atol=1e-12)
    uniform = Trajectory(np.arange(6.0), q, p, positions="catmull-rom", backend="numpy")
    u = 0.3
    classic = 0.5 * ((2 * p[2]) + (-p[1] + p[3]) * u + (2 * p[1] - 5 * p[2] + 4 * p[3] - p[4]) * u ** 2
                     + (-p[1] + 3 * p[2] - 3 * p[3] + p[4]) * u ** 3)
    np.testing.assert_allclose(uniform([2.3]).p[0, 0], classic, atol=1e-14)
    eps = 1e-9
    for k in range(1, 5):  # C¹ in time
        v = traj.velocity([times[k] - eps, times[k] + eps])[0]
        assert np.abs(v[0] - v[1]).max() < 1e-6 * np.abs(v).max()
    s = np.linspace(times[0] + 1e-3, times[-1] - 1e-3, 30)
    fd = (traj(s + 1e-6).p[0] - traj(s - 1e-6).p[0]) / 2e-6
    np.testing.assert_allclose(traj.velocity(s)[0], fd, atol=1e-6)
    linear = Trajectory(times, q, p, backend="numpy")
    np.testing.assert_allclose(linear([0.5 * (times[1] + times[2])]).p[0, 0], 0.5 * (p[1] + p[2]), atol=1e-15)


def test_trajectory_validation():
    times, q, p = keyframes(k=4, seed=13)
    bad = times.copy()
    bad[2] = bad[1]
    with pytest.raises(ValueError, match=r"strictly increasing.*times\[2\] = .* <= times\[1\]"):
        Trajectory(bad, q)
    bad2 = np.stack([times, times[::-1]])
    with pytest.raises(ValueError, match=r"strictly increasing.*times\[1, 1\]"):
        Trajectory(bad2, np.stack([q, q]))
    with pytest.raises(ValueError, match=r"Expected `q` to have shape \(B, K, 4\) or \(K, 4\), got \(4, 3\)"):
        Trajectory(times, np.ones((4, 3)))
    with pytest.raises(ValueError, match=r"Expected `times` to have shape \(4,\) or \(1, 4\)"):
        Trajectory(times[:3], q)
    with pytest.raises(ValueError, match="at least 2 keyframes"):
        Trajectory(times[:1], q[:1])
    with pytest.raises(ValueError, match="`times` is non-finite.*index 3"):
        Trajectory(np.array([0, 1, 2, np.inf]), q)
    with pytest.raises(ValueError, match="Unknown `method` 'cubic'"):
        Trajectory(times, q, method="cubic")
    with pytest.raises(ValueError, match="Unknown `positions` 'bezier'"):
        Trajectory(times, q, p, positions="bezier")
    with pytest.raises(ValueError, match=r"`p` to have shape \(1, 4, 3\) or \(4, 3\)"):
        Trajectory(times, q, p[:3])
    zero = q.copy()
    zero[2] = 0
    with pytest.raises(ValueError, match=r"`q` has zero norm at index 2"):
        Trajectory(times, zero, backend="numpy")
    traj = Trajectory(times, q, backend="numpy")
    with pytest.raises(ValueError, match="`times` is non-finite"):
        traj([0.0, np.nan])
    with pytest.raises(ValueError, match="no positions"):
        traj.velocity([0.0])


@pytest.mark.parametrize("outside", ["clamp", "extrapolate"])
@pytest.mark.parametrize("method", ["slerp", "squad"])
def test_trajectory_on_every_backend(method, outside, target):
    name, dtype = target
    times, q, p = keyframes(k=5, seed=14, b=3)
    q = q.astype(dtype)
    p = p.astype(dtype)
    s = np.linspace(-1.0, 7.0, 41)
    got = Trajectory(times, q, p, method=method, positions="catmull-rom", outside=outside, backend=name)
    ref = Trajectory(times, q, p, method=method, positions="catmull-rom", outside=outside, backend="numpy")
    out = got(s)
    assert out.q.dtype == dtype and out.p.dtype == dtype and got.angular_velocity(s).dtype == dtype
    # slerp's error grows like |u| beyond the ends (docs/errors.md), u up to ~7 end-segment lengths here
    reach = 1.0 if outside == "clamp" else np.max(np.abs(got._locate(s)[2]))
    assert np.max(angle(out.q, ref(s).q)) <= 8 * TOL[dtype] * reach
    wscale = max(1.0, np.abs(ref.angular_velocity(s)).max())
    np.testing.assert_allclose(got.angular_velocity(s), ref.angular_velocity(s), atol=1e3 * TOL[dtype] * wscale)
    np.testing.assert_allclose(out.p, ref(s).p, atol=10 * TOL[dtype] * reach)


def test_trajectory_keeps_absolute_timestamps_in_float64():
    """TUM-style times (seconds since 1970) with float32 keyframes: float32 would keep 80 distinct sample times
    of 20,000 (its spacing there is 128 s); times and u are float64, only u is cast for the kernels."""
    k = 200
    times = 1305031040.10 + 0.03 * np.arange(k) + np.random.default_rng(1).uniform(0, 0.005, k)
    q = quatpose.random(k, np.float32, seed=2)
    p = np.random.default_rng(3).normal(size=(k, 3)).astype(np.float32)
    clock = np.linspace(times[0], times[-1], 20_000)
    got = Trajectory(times, q, p, method="squad", positions="catmull-rom", backend="numpy")(clock)
    assert got.t.dtype == np.float64 and got.q.dtype == np.float32 and got.p.dtype == np.float32
    np.testing.assert_array_equal(got.t, clock)
    ref = Trajectory(times - times[0], q.astype(np.float64), p.astype(np.float64), method="squad",
                     positions="catmull-rom", backend="numpy")(clock - times[0])
    assert np.max(angle(got.q, ref.q)) <= 8 * TOL[np.dtype(np.float32)]
    np.testing.assert_allclose(got.p, ref.p, atol=1e-5)
    two = interpolate(q[:2], q[2:4], t=np.array([0.1, 0.7], np.float32), backend="numpy")
    assert two.t.dtype == np.float64 and two.q.dtype == np.float32


def test_messages_show_plain_numbers():
    """The index and the values, as a user writes them: never NumPy 2's ``np.float64(...)``."""
    times = 1305031040.10 + 0.03 * np.arange(100)
    q = quatpose.random(100, seed=4)
    dup = times.copy()
    dup[78] = dup[77]
    with pytest.raises(ValueError) as info:
        Trajectory(dup, q)
    assert str(info.value) == (f"`times` must be strictly increasing per trajectory, but times[78] = "
                               f"{float(dup[78])!r} <= times[77] = {float(dup[77])!r}.")
    with pytest.raises(ValueError, match=r"times\[1, 78\] = 1305031042\.\d+ <= times\[1, 77\] = .* \(trajectory 1\)\.$"):
        Trajectory(np.stack([times, dup]), np.stack([q, q]))
    nan = times.copy()
    nan[77] = np.nan
    with pytest.raises(ValueError, match=r"^`times` is non-finite \(NaN or inf\) at index 77: nan\.$"):
        Trajectory(nan, q)
    with pytest.raises(ValueError, match=r"^`t` is non-finite \(NaN or inf\) at index 1: inf\.$"):
        interpolate(q[:2], q[2:4], t=np.array([0.5, np.inf], np.float32))
    with pytest.raises(TypeError, match=r"got float64 2\.5\.$"):
        interpolate(q[:2], q[2:4], np.float64(2.5))
    with pytest.raises(ValueError, match=r"^Unknown `method` 'cubic'; expected"):
        interpolate(q[:2], q[2:4], 3, method=np.str_("cubic"))
