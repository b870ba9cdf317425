"""The pose ops, rotation vectors, angles, means and signs: against SciPy and pytransform3d, on every backend.

Peers: SciPy's ``RigidTransform`` and ``Rotation`` (scipy >= 1.16), pytransform3d's dual quaternions and
ScLERP (``dual_quaternion_sclerp``; it stores quaternions (w, x, y, z)).  Accuracy against the reference
on the 10⁵-element corpus is the conformance suite's (tests/test_conformance.py); here: the meaning of each
op, several batch shapes, the edge cases of screw motion, bad inputs by index, the grid kernel, and the
OpenCL GPU layout (VW = 1).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import RigidTransform, Rotation

import quatpose as qp
from quatpose import _edge_cases as edges
from quatpose import reference as ref
from quatpose._conformance import TOL, tolerance
from quatpose.interpolation import interpolate

pt = pytest.importorskip("pytransform3d.transformations")  # a test dependency (pyproject's test extra)

SHAPES = [(), (7,), (3, 5)]


def _q(shape, seed, dtype=np.float64):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=shape + (4,)) * rng.uniform(0.5, 2, size=shape + (1,))).astype(dtype)


def _p(shape, seed, dtype=np.float64):
    return np.random.default_rng(seed).normal(size=shape + (3,)).astype(dtype)


def _rigid(q, p) -> RigidTransform:
    return RigidTransform.from_components(np.reshape(p, (-1, 3)), Rotation.from_quat(np.reshape(q, (-1, 4))))


def _same_rotation(a, b, atol):
    a, b = np.reshape(a, (-1, 4)), np.reshape(b, (-1, 4))
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1)).max() <= atol


# --------------------------------------------------------------------------- meaning, against SciPy


@pytest.mark.parametrize("shape", SHAPES)
def test_rigid_transform_algebra_matches_scipy(any_backend, shape):
    qa, pa, qb, pb, x = _q(shape, 1), _p(shape, 2), _q(shape, 3), _p(shape, 4), _p(shape, 5)
    ta, tb = _rigid(qa, pa), _rigid(qb, pb)
    cases = {
        "pose_multiply": (qp.pose_multiply(qa, pa, qb, pb, backend=any_backend), ta * tb),
        "pose_inverse": (qp.pose_inverse(qa, pa, backend=any_backend), ta.inv()),
        "relative_pose": (qp.relative_pose(qa, pa, qb, pb, backend=any_backend), ta.inv() * tb),
    }
    for name, ((q, p), want) in cases.items():
        assert q.shape == shape + (4,) and p.shape == shape + (3,), name
        np.testing.assert_allclose(p.reshape(-1, 3), want.translation, atol=1e-12, err_msg=name)
        _same_rotation(q, want.rotation.as_quat(), 1e-12)
    moved = qp.transform_points(qa, pa, x, backend=any_backend)
    np.testing.assert_allclose(moved.reshape(-1, 3), ta.apply(x.reshape(-1, 3)), atol=1e-12)
    matrices = qp.pose_to_matrix(qa, pa, backend=any_backend)
    np.testing.assert_allclose(matrices.reshape(-1, 4, 4), ta.as_matrix(), atol=1e-12)
    q, p = qp.pose_from_matrix(matrices, backend=any_backend)
    _same_rotation(q, qa, 1e-12)
    np.testing.assert_allclose(p, pa, atol=1e-15)


def test_transform_points_broadcasts_like_rotate(any_backend):
    q, p, x = _q((4, 1), 1), _p((1, 6), 2), _p((6,), 3)
    got = qp.transform_points(q, p, x, backend=any_backend)
    assert got.shape == (4, 6, 3)
    np.testing.assert_allclose(got, qp.rotate(q, x, backend="numpy") + p, atol=1e-12)


def test_pose_from_matrix_reads_kitti_rows_and_checks_like_from_matrix():
    q, p = _q((5,), 1), _p((5,), 2)
    rows = qp.pose_to_matrix(q, p, backend="numpy")[:, :3, :]  # (5, 3, 4): [R | t]
    got_q, got_p = qp.pose_from_matrix(rows)
    _same_rotation(got_q, q, 1e-12)
    assert np.all(got_q[:, 3] >= 0) and np.array_equal(got_p, p)
    bad = qp.pose_to_matrix(q, p, backend="numpy")
    bad[3, 3, 0] = 0.5
    with pytest.raises(ValueError, match=r"^`T` is not a rigid transform at index 3: its bottom row"):
        qp.pose_from_matrix(bad)
    rows[2, :, :3] *= 1.1
    with pytest.raises(ValueError, match=r"^`T` is not orthonormal at index 2: .*orthonormalize=True"):
        qp.pose_from_matrix(rows)
    fixed, _ = qp.pose_from_matrix(rows, orthonormalize=True)
    _same_rotation(fixed, q, 1e-12)
    with pytest.raises(ValueError, match=r"Expected `T` to have shape \(\.\.\., 4, 4\) or \(\.\.\., 3, 4\), got \(5, 3, 3\)"):
        qp.pose_from_matrix(rows[:, :, :3])


@pytest.mark.parametrize("shape", SHAPES)
def test_rotation_vectors_and_angles_match_scipy(any_backend, shape):
    q, b = _q(shape, 6), _q(shape, 7)
    r = Rotation.from_quat(q.reshape(-1, 4))
    rotvec = qp.to_rotvec(q, backend=any_backend)
    assert rotvec.shape == shape + (3,)
    np.testing.assert_allclose(rotvec.reshape(-1, 3), r.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(qp.to_rotvec(q, degrees=True, backend=any_backend).reshape(-1, 3),
                               r.as_rotvec(degrees=True), atol=1e-10)
    back = qp.from_rotvec(rotvec, backend=any_backend)
    np.testing.assert_allclose(back.reshape(-1, 4), Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat(), atol=1e-12)
    np.testing.assert_allclose(qp.from_rotvec(np.rad2deg(rotvec), degrees=True, backend=any_backend), back, atol=1e-12)
    angle = qp.angle_between(q, b, backend=any_backend)
    assert angle.shape == shape
    want = (r.inv() * Rotation.from_quat(b.reshape(-1, 4))).magnitude()
    np.testing.assert_allclose(angle.reshape(-1), want, atol=1e-12)
    canon = qp.canonical(q, backend=any_backend)
    np.testing.assert_allclose(canon.reshape(-1, 4), r.as_quat(canonical=True) * np.linalg.norm(q, axis=-1).reshape(-1, 1),
                               atol=1e-12)


def test_rotation_vectors_at_zero_and_pi(any_backend):
    """Accurate at the identity (tiny angles keep their axis) and at 180° (either sign of the axis)."""
    for angle in (0.0, 1e-300, 1e-20, 1e-9, np.pi - 1e-9, np.pi):
        axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
        v = angle * axis
        q = qp.from_rotvec(v, backend=any_backend)
        got = qp.to_rotvec(q, backend=any_backend)
        if angle == np.pi:
            assert min(np.abs(got - v).max(), np.abs(got + v).max()) <= 1e-15 * 8
        else:
            np.testing.assert_allclose(got, v, rtol=1e-14, atol=1e-300)
    assert qp.to_rotvec([0, 0, 0, -3.0], backend=any_backend).tolist() == [0.0, 0.0, 0.0]


def test_angle_between_is_accurate_for_tiny_angles_and_sign_blind(any_backend):
    a = qp.normalize(_q((50,), 8), backend="numpy")
    for angle in (1e-12, 1e-8, 1e-4, np.pi / 2, np.pi - 1e-7):
        b = qp.multiply(a, qp.from_axis_angle([0.3, -1.0, 2.0], angle, backend="numpy"), backend="numpy")
        got = qp.angle_between(a, -b, backend=any_backend)
        np.testing.assert_allclose(got, angle, rtol=1e-6, atol=4e-16)
    assert np.all(qp.angle_between(a, a, backend=any_backend) == 0)


def test_canonical_follows_scipy_at_w_zero(any_backend):
    q = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [-0.0, 0, 0, 0], [1, 0, 0, -0.0], [0, -1, 2, -0.0], [3, 4, 0, -1]])
    want = [[0, 1, 0, 0], [0, 0, 1, 0], [-0.0, 0, 0, 0], [1, 0, 0, 0], [0, 1, -2, 0], [-3, -4, 0, 1]]
    np.testing.assert_array_equal(qp.canonical(q, backend=any_backend), want)


def test_degrees_and_scalar_first_match_scipy():
    q = _q((20,), 9)
    r = Rotation.from_quat(q)
    wxyz = r.as_quat(scalar_first=True)
    np.testing.assert_allclose(qp.to_matrix(wxyz, scalar_first=True), r.as_matrix(), atol=1e-15)
    np.testing.assert_allclose(qp.from_matrix(r.as_matrix(), scalar_first=True),
                               Rotation.from_matrix(r.as_matrix()).as_quat(canonical=True, scalar_first=True), atol=1e-15)
    angles = r.as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(qp.to_euler(wxyz, "ZYX", degrees=True, scalar_first=True), angles, atol=1e-11)
    _same_rotation(qp.from_euler("ZYX", angles, degrees=True), q, 1e-14)
    np.testing.assert_allclose(qp.from_euler("ZYX", angles, degrees=True, scalar_first=True)[:, [1, 2, 3, 0]],
                               qp.from_euler("ZYX", np.deg2rad(angles)), atol=1e-15)
    axis, angle = qp.to_axis_angle(q, degrees=True)
    np.testing.assert_allclose(angle, r.magnitude() * 180 / np.pi, atol=1e-11)
    _same_rotation(qp.from_axis_angle(axis, angle, degrees=True), q, 1e-14)
    np.testing.assert_allclose(qp.to_rotvec(wxyz, scalar_first=True), r.as_rotvec(), atol=1e-15)
    np.testing.assert_allclose(qp.from_rotvec(r.as_rotvec(), scalar_first=True), Rotation.from_rotvec(r.as_rotvec())
                               .as_quat(scalar_first=True), atol=1e-15)
    f32 = qp.from_euler("xyz", np.float32([10, 20, 30]), degrees=True)
    assert f32.dtype == np.float32  # degrees= keeps the dtype
    assert qp.from_axis_angle(np.float32([0, 0, 1]), 90, degrees=True).dtype == np.float32  # a Python angle stays weak


def test_degrees_and_scalar_first_refuse_native_arrays():
    wp = pytest.importorskip("warp")
    q = wp.array(_q((4,), 1), dtype=wp.float64, device="cpu")
    with pytest.raises(ValueError, match=r"^scalar_first=True runs on the host \(NumPy\): pass `q` as NumPy arrays"):
        qp.to_matrix(q, scalar_first=True)
    with pytest.raises(ValueError, match=r"^degrees=True runs on the host"):
        qp.to_rotvec(q, degrees=True)


# --------------------------------------------------------------------------- dual quaternions, against pytransform3d


def _pq(q, p):
    """pytransform3d's (x, y, z, qw, qx, qy, qz) rows."""
    q = np.reshape(q, (-1, 4))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([np.reshape(p, (-1, 3)), q[:, [3, 0, 1, 2]]], axis=1)


@pytest.mark.parametrize("shape", SHAPES)
def test_dual_quaternions_match_pytransform3d(any_backend, shape):
    q, p = _q(shape, 10), _p(shape, 11)
    dq = qp.to_dual_quaternion(q, p, backend=any_backend)
    assert dq.shape == shape + (8,)
    theirs = np.array([pt.dual_quaternion_from_pq(row) for row in _pq(q, p)])
    wxyz = qp.to_dual_quaternion(q[..., [3, 0, 1, 2]], p, scalar_first=True, backend=any_backend)
    np.testing.assert_allclose(wxyz.reshape(-1, 8), theirs, atol=1e-12)
    back_q, back_p = qp.from_dual_quaternion(dq * 3.5, backend=any_backend)  # any scale: the same pose
    _same_rotation(back_q, q, 1e-12)
    np.testing.assert_allclose(back_p, p, atol=1e-12)
    their_q, their_p = qp.from_dual_quaternion(theirs, scalar_first=True, backend=any_backend)
    np.testing.assert_allclose(their_p.reshape(-1, 3), p.reshape(-1, 3), atol=1e-12)
    _same_rotation(their_q[..., [1, 2, 3, 0]], q, 1e-12)
    np.testing.assert_allclose(np.array([pt.transform_from_pq(row) for row in _pq(q, p)]),
                               qp.pose_to_matrix(q, p, backend=any_backend).reshape(-1, 4, 4), atol=1e-12)


# --------------------------------------------------------------------------- screw interpolation


def _pytransform3d_sclerp(qa, pa, qb, pb, t):
    out_q, out_p = [], []
    for row_a, row_b, s in zip(_pq(qa, pa), _pq(qb, pb), t):
        a, b = pt.dual_quaternion_from_pq(row_a), pt.dual_quaternion_from_pq(row_b)
        if np.dot(row_a[3:], row_b[3:]) < 0:  # the shorter path, as sclerp takes it
            b = -b
        pq = pt.pq_from_dual_quaternion(pt.dual_quaternion_sclerp(a, b, s))
        out_q.append(pq[[4, 5, 6, 3]])
        out_p.append(pq[:3])
    return np.array(out_q), np.array(out_p)


@pytest.mark.parametrize("shape", SHAPES)
def test_sclerp_matches_pytransform3d(any_backend, shape):
    qa, pa, qb, pb = _q(shape, 12), _p(shape, 13), _q(shape, 14), _p(shape, 15)
    t = np.random.default_rng(16).uniform(-0.5, 1.5, size=shape)
    q, p = qp.sclerp(qa, pa, qb, pb, t, backend=any_backend)
    assert q.shape == shape + (4,) and p.shape == shape + (3,)
    flat = [np.broadcast_to(a, shape + a.shape[len(shape):]).reshape(-1, a.shape[-1]) for a in (qa, pa, qb, pb)]
    want_q, want_p = _pytransform3d_sclerp(*flat, np.reshape(t, -1))
    np.testing.assert_allclose(q.reshape(-1, 4), want_q, atol=1e-12)
    np.testing.assert_allclose(p.reshape(-1, 3), want_p, atol=1e-12)


def test_sclerp_edge_cases(any_backend):
    """Pure translation (a straight line), pure rotation (the point stays), half turns, antipodal signs,
    near-identity relative motion, and exact ends."""
    qa = qp.normalize(_q((6,), 17), backend="numpy")
    pa, pb = _p((6,), 18), _p((6,), 19)
    t = np.linspace(-0.5, 1.5, 9)
    # pure translation: the rotation stays and the position moves on the line
    q, p = qp.sclerp(qa[:, None], pa[:, None], -qa[:, None], pb[:, None], t, backend=any_backend)
    np.testing.assert_allclose(q, np.broadcast_to(qa[:, None], q.shape), atol=1e-15)
    np.testing.assert_allclose(p, pa[:, None] + t[:, None] * (pb - pa)[:, None], atol=1e-14)
    # pure rotation in place: the position stays
    qb = qp.normalize(_q((6,), 20), backend="numpy")
    q, p = qp.sclerp(qa[:, None], pa[:, None], qb[:, None], pa[:, None], t, backend=any_backend)
    np.testing.assert_allclose(p, np.broadcast_to(pa[:, None], p.shape), atol=1e-14)
    np.testing.assert_allclose(q, qp.slerp(qa[:, None], qb[:, None], t, backend="numpy"), atol=1e-14)
    # half turns (the screw axis is still defined) and near-identity relative motion, against pytransform3d
    half = qp.multiply(qa, qp.from_axis_angle([0.0, 0.0, 1.0], np.pi - 1e-9, backend="numpy"), backend="numpy")
    tiny = qp.multiply(qa, qp.from_axis_angle([1.0, 2.0, 3.0], 1e-7, backend="numpy"), backend="numpy")
    for qb in (half, tiny):
        tt = np.full(6, 0.3)
        q, p = qp.sclerp(qa, pa, qb, pb, tt, backend=any_backend)
        want_q, want_p = _pytransform3d_sclerp(qa, pa, qb, pb, tt)
        np.testing.assert_allclose(q, want_q, atol=1e-9)
        np.testing.assert_allclose(p, want_p, atol=1e-9)
    # identical poses: constant
    q, p = qp.sclerp(qa, pa, qa, pa, np.full(6, 0.7), backend=any_backend)
    np.testing.assert_allclose(q, qa, atol=1e-15)
    np.testing.assert_allclose(p, pa, atol=1e-15)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_sclerp_ends_are_exact(kernel_backend, dtype):
    """t = 0: (normalize(qa), pa) bit for bit; t = 1: (±normalize(qb), pb), qb on qa's hemisphere."""
    e0, e1 = edges.slerp_pairs()
    qa, qb = e0.astype(dtype), e1.astype(dtype)
    pa, pb = _p((len(qa),), 21, dtype), _p((len(qa),), 22, dtype)
    n = len(qa)
    q0, p0 = qp.sclerp(qa, pa, qb, pb, np.zeros(n, dtype), backend=kernel_backend)
    q1, p1 = qp.sclerp(qa, pa, qb, pb, np.ones(n, dtype), backend=kernel_backend)
    assert np.array_equal(p0, pa) and np.array_equal(p1, pb)
    np.testing.assert_allclose(q0, qp.normalize(qa, backend="numpy"), atol=TOL[np.dtype(dtype)])
    sign = np.where(np.sum(qa.astype(np.float64) * qb, axis=-1) < 0, -1, 1)[:, None]
    np.testing.assert_allclose(q1, sign * qp.normalize(qb, backend="numpy"), atol=TOL[np.dtype(dtype)])


def test_sclerp_moves_at_constant_velocity():
    """Consecutive samples differ by the same relative pose (a screw motion at constant speed)."""
    qa, pa, qb, pb = _q((4, 1), 23), _p((4, 1), 24), _q((4, 1), 25), _p((4, 1), 26)
    q, p = qp.sclerp(qa, pa, qb, pb, np.linspace(0, 1, 11), backend="numpy")
    dq, dp = qp.relative_pose(q[:, :-1], p[:, :-1], q[:, 1:], p[:, 1:], backend="numpy")
    np.testing.assert_allclose(dp, np.broadcast_to(dp[:, :1], dp.shape), atol=1e-13)
    _same_rotation(dq, np.broadcast_to(dq[:, :1], dq.shape), 1e-13)


def test_sclerp_grid(target):
    """(N, 1, ·) poses × (M,) times run as the grid kernel and equal the reference."""
    backend, dtype = target
    e0, e1 = edges.slerp_pairs()
    rng = np.random.default_rng(27)
    qa = np.concatenate([e0, rng.normal(size=(500, 4))]).astype(dtype)[:, None, :]
    qb = np.concatenate([e1, rng.normal(size=(500, 4))]).astype(dtype)[:, None, :]
    pa, pb = (rng.normal(size=(len(qa), 1, 3)).astype(dtype) for _ in range(2))
    t = np.concatenate([edges.slerp_times(), np.linspace(0, 1, 9)]).astype(dtype)
    q, p = qp.sclerp(qa, pa, qb, pb, t, backend=backend)
    up = [a.astype(np.float64) for a in (qa, pa, qb, pb, t)]
    want_q, want_p = qp.sclerp(*up, backend="numpy")
    assert q.shape == (len(qa), len(t), 4) and p.shape == (len(qa), len(t), 3) and q.dtype == p.dtype == dtype
    assert np.abs(q - want_q).max() <= tolerance("sclerp_grid", dtype)
    scale = np.maximum(1.0, np.abs(up[4])[None, :, None] * np.abs(up[3] - up[1]).max(axis=-1, keepdims=True))
    assert (np.abs(p - want_p) / scale).max() <= 2 * tolerance("sclerp_grid", dtype)
    with pytest.raises(ValueError, match=r"^`qb` has zero norm at index 3: "):
        bad = qb.copy()
        bad[3] = 0
        qp.sclerp(qa, pa, bad, pb, t, backend=backend)


def test_interpolate_screw():
    qa, qb = qp.random(5, seed=28), qp.random(5, seed=29)
    pa, pb = _p((5,), 30), _p((5,), 31)
    poses = interpolate(qa, qb, steps=9, p0=pa, p1=pb, method="screw", backend="numpy")
    q, p = qp.sclerp(qa[:, None], pa[:, None], qb[:, None], pb[:, None], poses.t, backend="numpy")
    assert np.array_equal(poses.q, q) and np.array_equal(poses.p, p)
    without = interpolate(qa, qb, steps=9, method="screw", backend="numpy")
    assert without.p is None and np.array_equal(without.q, interpolate(qa, qb, steps=9, backend="numpy").q)
    with pytest.raises(ValueError, match=r"^`q1` has zero norm at index 2"):
        interpolate(qa, np.where(np.arange(5)[:, None] == 2, 0.0, qb), steps=3, p0=pa, p1=pb, method="screw")


# --------------------------------------------------------------------------- mean and unflip


def test_mean_matches_scipy_and_is_sign_blind(any_backend):
    rng = np.random.default_rng(32)
    base = Rotation.from_rotvec([0.3, -0.2, 1.0])
    r = base * Rotation.from_rotvec(rng.normal(scale=0.3, size=(40, 3)))
    q = r.as_quat() * np.where(rng.random(40) < 0.5, -1.0, 1.0)[:, None] * rng.uniform(0.5, 2, size=(40, 1))
    w = rng.uniform(0, 2, size=40)
    got = qp.mean(q, w, backend=any_backend)
    np.testing.assert_allclose(got, r.mean(weights=w).as_quat(canonical=True), atol=1e-12)
    stacked = np.stack([q, q[::-1], -q])  # (3, 40, 4): three groups of the same rotations
    per_group = qp.mean(stacked, axis=1, backend=any_backend)
    assert per_group.shape == (3, 4)
    np.testing.assert_allclose(per_group, np.broadcast_to(qp.mean(q), (3, 4)), atol=1e-12)
    np.testing.assert_allclose(qp.mean(stacked, axis=(0, 1)), qp.mean(q), atol=1e-12)
    np.testing.assert_allclose(qp.mean(stacked), qp.mean(q), atol=1e-12)


def test_mean_errors():
    q = qp.random(6, seed=33)
    q[4] = 0
    with pytest.raises(ValueError, match=r"^`q` has zero norm at index 4"):
        qp.mean(q)
    q = qp.random(6, seed=33)
    with pytest.raises(ValueError, match=r"^`weights` must be finite and >= 0, got -1.0 at index 2"):
        qp.mean(q, [1, 1, -1, 1, 1, 1])
    with pytest.raises(ValueError, match=r"sum to zero"):
        qp.mean(q, np.zeros(6))
    with pytest.raises(ValueError, match=r"Expected `axis` to be an axis of the batch shape \(1 dimensions\), got 1"):
        qp.mean(q, axis=1)
    with pytest.raises(ValueError, match=r"Expected `weights` to broadcast to the batch shape \(6,\)"):
        qp.mean(q, np.ones((2, 6)))


def test_unflip_makes_neighbours_continuous():
    q = qp.random((3, 50), seed=34)
    q = q[:, np.argsort(q[0, :, 3])]  # some order
    flipped = q * np.where(np.random.default_rng(35).random((3, 50, 1)) < 0.5, -1.0, 1.0)
    out = qp.unflip(flipped)
    assert np.all(np.sum(out[:, 1:] * out[:, :-1], axis=-1) >= 0)
    np.testing.assert_array_equal(np.abs(out), np.abs(flipped))  # the same rotations
    np.testing.assert_array_equal(out[:, 0], flipped[:, 0])  # the first keeps its sign
    along_first = qp.unflip(np.swapaxes(flipped, 0, 1), axis=0)
    np.testing.assert_array_equal(np.swapaxes(along_first, 0, 1), out)
    assert qp.unflip([0.0, 0.0, 0.0, -1.0]).tolist() == [0.0, 0.0, 0.0, -1.0]


# --------------------------------------------------------------------------- bad inputs


BAD = {"zero": [0.0, 0.0, 0.0, 0.0], "nan": [0.0, np.nan, 0.0, 1.0], "inf": [np.inf, 0.0, 0.0, 1.0]}
POSE_CALLS = {  # op -> (call, the poisoned argument's position and name)
    "pose_multiply": (lambda a, **k: qp.pose_multiply(*a, **k), 2, "qb"),
    "pose_inverse": (lambda a, **k: qp.pose_inverse(a[0], a[1], **k), 0, "q"),
    "relative_pose": (lambda a, **k: qp.relative_pose(*a, **k), 0, "qa"),
    "transform_points": (lambda a, **k: qp.transform_points(a[0], a[1], a[3], **k), 0, "q"),
    "pose_to_matrix": (lambda a, **k: qp.pose_to_matrix(a[0], a[1], **k), 0, "q"),
    "to_dual_quaternion": (lambda a, **k: qp.to_dual_quaternion(a[0], a[1], **k), 0, "q"),
    "sclerp": (lambda a, **k: qp.sclerp(*a, np.full(len(a[0]), 0.25), **k), 2, "qb"),
    "to_rotvec": (lambda a, **k: qp.to_rotvec(a[0], **k), 0, "q"),
    "angle_between": (lambda a, **k: qp.angle_between(a[0], a[2], **k), 2, "b"),
}


@pytest.mark.parametrize("kind", list(BAD))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bad_quaternions_are_named_by_index(any_backend, kind, dtype):
    problem = "zero norm" if kind == "zero" else "non-finite"
    for op, (call, which, name) in POSE_CALLS.items():
        args = [_q((300,), 36, dtype), _p((300,), 37, dtype), _q((300,), 38, dtype), _p((300,), 39, dtype)]
        clean = call(args, backend=any_backend)
        args[which] = args[which].copy()
        args[which][[117, 250]] = BAD[kind]
        with pytest.raises(ValueError, match=rf"^`{name}` [^\n]*{problem}[^\n]* at index 117: .*check=False"):
            call(args, backend=any_backend)
        outs = call(args, backend=any_backend, check=False)
        good = np.ones(300, bool)
        good[[117, 250]] = False
        for got, want in zip(*((o if isinstance(o, tuple) else (o,)) for o in (outs, clean))):
            assert np.isnan(got[~good]).all(), op
            assert np.abs(got[good] - want[good]).max() <= 4 * TOL[np.dtype(dtype)], op


def test_bad_dual_quaternions_and_rotation_vectors(any_backend):
    dq = qp.to_dual_quaternion(_q((20,), 40), _p((20,), 41), backend="numpy")
    dq[7, :4] = 0
    with pytest.raises(ValueError, match=r"^`dq` has a real part that has zero norm at index 7: \[0\.0, 0\.0, 0\.0, 0\.0, "):
        qp.from_dual_quaternion(dq, backend=any_backend)
    dq[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"^`dq` has a real part that is non-finite \(NaN or inf\) at index 7"):
        qp.from_dual_quaternion(dq, backend=any_backend)
    q, p = qp.from_dual_quaternion(dq, backend=any_backend, check=False)
    assert np.isnan(q[7]).all() and np.isnan(p[7]).all() and np.isfinite(q[8:]).all()
    v = _p((20,), 42)
    v[5, 2] = np.inf
    with pytest.raises(ValueError, match=r"^`rotvec` is non-finite \(NaN or inf\) at index 5"):
        qp.from_rotvec(v, backend=any_backend)
    v[5, 2] = 2e8
    with pytest.raises(ValueError, match=r"^`rotvec` is out of range at index 5: .*<= 1e\+08"):
        qp.from_rotvec(v, backend=any_backend)
    assert np.isnan(qp.from_rotvec(v, backend=any_backend, check=False)[5]).all()
    with pytest.raises(ValueError, match=r"^Expected `dq` to have shape \(\.\.\., 8\), got \(20, 4\)"):
        qp.from_dual_quaternion(dq[:, :4], backend=any_backend)
    with pytest.raises(ValueError, match=r"^`t` is non-finite \(NaN or inf\) at index 0"):
        qp.sclerp(_q((2,), 1), _p((2,), 2), _q((2,), 3), _p((2,), 4), [np.nan, 0.5], backend=any_backend)


def test_empty_batches(any_backend):
    q, p = np.zeros((0, 4)), np.zeros((0, 3))
    assert qp.pose_multiply(q, p, q, p, backend=any_backend)[1].shape == (0, 3)
    assert qp.to_dual_quaternion(q, p, backend=any_backend).shape == (0, 8)
    assert qp.sclerp(q[:, None], p[:, None], q[:, None], p[:, None], np.linspace(0, 1, 4),
                     backend=any_backend)[1].shape == (0, 4, 3)
    assert qp.sclerp(_q((3, 1), 1), _p((3, 1), 2), _q((3, 1), 3), _p((3, 1), 4), np.zeros(0),
                     backend=any_backend)[0].shape == (3, 0, 4)


# --------------------------------------------------------------------------- OpenCL's GPU layout


def test_opencl_gpu_layout_runs_every_pose_op():
    """One element per work-item (VW = 1) and copy-in/copy-out buffers, as on a GPU."""
    from conftest import backend_or_skip

    backend_or_skip("opencl")
    from quatpose._backends import opencl as ob
    from quatpose._backends import resolve

    _, dev = resolve("opencl", np.dtype(np.float32), 1)
    gpu_like = ob.open_device(f"{dev.platform_index}:{dev.device_index},{ob.GPU_LAYOUT}")
    assert gpu_like.vector_width(np.float32) == 1 and not gpu_like.zero_copy
    n = 37
    for dtype in [d for d in (np.float32, np.float64) if ob.supports_dtype(gpu_like, d)]:
        tol = 2 * TOL[np.dtype(dtype)]
        qa, pa, qb, pb = _q((n,), 43, dtype), _p((n,), 44, dtype), _q((n,), 45, dtype), _p((n,), 46, dtype)
        t = np.random.default_rng(47).uniform(-0.2, 1.2, n).astype(dtype)
        dq = ref.to_dual_quaternion(None, qa, pa)
        calls = {"pose_multiply": (qa, pa, qb, pb), "pose_inverse": (qa, pa), "relative_pose": (qa, pa, qb, pb),
                 "transform_points": (qa, pa, pb), "to_dual_quaternion": (qa, pa), "from_dual_quaternion": (dq,),
                 "sclerp": (qa, pa, qb, pb, t), "to_rotvec": (qa,), "from_rotvec": (pa,), "angle_between": (qa, qb),
                 "sclerp_grid": (qa[:5], pa[:5], qb[:5], pb[:5], t[:7])}
        for op, args in calls.items():
            got = getattr(ob, op)(gpu_like, *args, check=True)
            want = getattr(ref, op)(None, *(a.astype(np.float64) for a in args))
            for g, w in zip(*((o if isinstance(o, tuple) else (o,)) for o in (got, want))):
                np.testing.assert_allclose(g, w, atol=tol, rtol=0, err_msg=op)
        np.testing.assert_array_equal(ob.canonical(gpu_like, qa), ref.canonical(None, qa))
        bad = qb.copy()
        bad[3] = np.nan
        with pytest.raises(ob.BadInput) as info:
            ob.sclerp_grid(gpu_like, qa[:5], pa[:5], bad[:5], pb[:5], t[:7], check=True)
        assert info.value.index == 3
