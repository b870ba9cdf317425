"""Tests of the NumPy reference backend (the oracle every kernel is checked against).

The reference functions are called directly, ``reference.op(None, ...)``, on flat
arrays.  Ground truth comes from three independent places: algebraic identities
(hypothesis property tests), SciPy's ``Rotation`` (differential tests on 1e5
random inputs and on the edge corpus, max abs error <= 1e-14), and an 80-bit
``np.longdouble`` recomputation where SciPy itself is the less accurate one
(Euler angles near gimbal lock; see the tests named ``*_scipy_*``).
"""
from __future__ import annotations

import inspect
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation  # a test dependency: missing means a broken install, not a skip

from quatpose import _edge_cases as E
from quatpose import ops
from quatpose import reference as ref
from quatpose._backends import _table
from quatpose._backends._table import BackendUnavailable, BadInput, euler_axes

N_RANDOM = 100_000
TOL = 1e-14  # the differential bar against SciPy / longdouble
SEQS = E.euler_sequences()
LD = np.longdouble
LD_PI = 4 * np.arctan2(LD(1), LD(1))
ORTHO_TOL = 1e-5

# every RuntimeWarning (overflow, invalid value, divide by zero) is a failure: the reference
# must compute bad elements to NaN silently
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

PROPS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])  # examples: the profile's (support.py)


# ----------------------------------------------------------------------------- helpers


def upto_sign(a, b):
    """Per-row max abs difference of a and b, allowing b -> -b (q and -q are one rotation)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    axes = tuple(range(1, a.ndim))
    return np.minimum(np.abs(a - b).max(axis=axes), np.abs(a + b).max(axis=axes))


def ld_unit(q):
    """Normalize in longdouble (an independent, more precise normalization)."""
    q = np.asarray(q, dtype=LD)
    m = np.max(np.abs(q), axis=1, keepdims=True)
    u = q / m
    return u / np.sqrt(np.sum(u * u, axis=1, keepdims=True))


def hamilton_ld(a, b):
    """The Hamilton product a b of (x, y, z, w) quaternions, written out in longdouble (not the reference's code)."""
    ax, ay, az, aw = np.asarray(a, LD).T
    bx, by, bz, bw = np.asarray(b, LD).T
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=1)


def angdiff(x, y):
    """|x - y| modulo 2π, in longdouble (so ±π and ∓π count as equal)."""
    d = np.asarray(x, LD) - np.asarray(y, LD)
    return np.abs((d + LD_PI) % (2 * LD_PI) - LD_PI).astype(np.float64)


def scipy_euler(q, seq):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SciPy warns about gimbal lock
        return Rotation.from_quat(q).as_euler(seq)


def euler_ld(q, seq):
    """Bernardes–Viollet angles recomputed in 80-bit longdouble from the exact input, without
    any lock rule (valid wherever the lock is not exact)."""
    q = np.asarray(q, dtype=LD)
    _, extrinsic, i, j, k, eps, symmetric = euler_axes(seq)
    w, qi, qj, qk = q[:, 3], q[:, i], q[:, j], eps * q[:, k]
    a, b, c, d = (w, qi, qj, qk) if symmetric else (w - qj, qi + qk, qj + w, qk - qi)
    middle = 2 * np.arctan2(np.sqrt(c * c + d * d), np.sqrt(a * a + b * b)) - (0 if symmetric else LD_PI / 2)
    hs, hd = np.arctan2(b, a), np.arctan2(d, c)
    s3 = 1 if symmetric else eps
    out = np.empty((len(q), 3), dtype=LD)
    first, third = hs - hd, s3 * (hs + hd)
    out[:, 0], out[:, 2] = (first, third) if extrinsic else (third, first)
    out[:, 1] = middle
    return out


def exact_lock_mask(q, seq):
    """Rows where the lock is exact (the same test as the reference, here for the test's own use)."""
    _, _, i, j, k, eps, sym = euler_axes(seq)
    w, qi, qj, qk = q[:, 3], q[:, i], q[:, j], eps * q[:, k]
    a, b, c, d = (w, qi, qj, qk) if sym else (w - qj, qi + qk, qj + w, qk - qi)
    return ((c == 0) & (d == 0)) | ((a == 0) & (b == 0))


def scipy_lock_mask(angles, seq):
    """Rows where SciPy declares gimbal lock (middle angle within 1e-7 of 0/π or ±π/2), with margin."""
    mid = angles[:, 1]
    if seq[0].lower() == seq[2].lower():
        dist = np.minimum(np.abs(mid), np.abs(np.abs(mid) - np.pi))
    else:
        dist = np.abs(np.abs(mid) - np.pi / 2)
    return dist <= 1.1e-7


@pytest.fixture(scope="module")
def rand():
    """1e5 random unit quaternions, vectors, second quaternions, parameters (fixed seed)."""
    rng = np.random.default_rng(12345)
    return {
        "q": ref.random(N_RANDOM, seed=1),
        "p": ref.random(N_RANDOM, seed=2),
        "v": rng.standard_normal((N_RANDOM, 3)) * rng.choice([1e-3, 1.0, 1e3], (N_RANDOM, 1)),
        "t": rng.uniform(-0.5, 1.5, N_RANDOM),
        "scale": 10.0 ** rng.uniform(-3, 3, (N_RANDOM, 1)),
    }


@pytest.fixture(scope="module")
def corpus():
    return E.quaternions()


# hypothesis strategies: batches of quaternions whose components hypothesis picks
# (zeros, ±1, tiny, large...); a row that is (nearly) zero is replaced by the identity.
_elem = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, allow_subnormal=False, width=64)


def _fix_zero(a):
    small = np.max(np.abs(a), axis=1, keepdims=True) < 1e-6
    return np.where(small, np.array([0.0, 0.0, 0.0, 1.0]), a)


def quats(n=st.integers(1, 12)):
    return hnp.arrays(np.float64, st.tuples(n, st.just(4)), elements=_elem).map(_fix_zero)


def quat_batches(count, n_max=12):
    """``count`` quaternion arrays of one common length."""
    return st.integers(1, n_max).flatmap(lambda n: st.tuples(*[quats(st.just(n)) for _ in range(count)]))


vecs = hnp.arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=_elem)


# ----------------------------------------------------------------------------- backend protocol


def test_module_protocol():
    assert ref.NAME == "numpy"
    assert ref.open_device(None) is None and ref.open_device("cpu") is None
    with pytest.raises(BackendUnavailable):
        ref.open_device("cuda:0")
    assert ref.describe(None) == f"NumPy {np.__version__} on the host (float64 reference)"
    assert ref.supports_dtype(None, np.float32) and ref.supports_dtype(None, np.dtype("float64"))
    assert not ref.supports_dtype(None, np.float16)
    for attr in _table.BACKEND_ATTRIBUTES:
        assert hasattr(ref, attr)


def _table_signatures():
    """op -> list of argument names of its function-table entry, from the op spec."""
    return {name: [a.name for a in op.args] + (["check"] if op.checked else []) for name, op in ops.OPS.items()}


def test_every_op_has_the_table_signature():
    table = _table_signatures()
    assert set(table) == set(_table.OPS)
    for op in _table.OPS:
        params = list(inspect.signature(getattr(ref, op)).parameters)
        assert params[0] == "device", op
        assert len(params) == len(table[op]) + 1, (op, params, table[op])
        assert ("check" in params) == ("check" in table[op]), op
        if "check" in params:
            assert params[-1] == "check"


# ----------------------------------------------------------------------------- algebra


def test_hamilton_basis_rules():
    """i j = k, j k = i, k i = j, i² = j² = k² = i j k = −1 (ground truth, independent of the formula)."""
    one, i, j, k = (np.eye(4)[[3]], np.eye(4)[[0]], np.eye(4)[[1]], np.eye(4)[[2]])
    mul = lambda a, b: ref.multiply(None, a, b)  # noqa: E731
    np.testing.assert_array_equal(mul(i, j), k)
    np.testing.assert_array_equal(mul(j, k), i)
    np.testing.assert_array_equal(mul(k, i), j)
    np.testing.assert_array_equal(mul(j, i), -k)
    for e in (i, j, k):
        np.testing.assert_array_equal(mul(e, e), -one)
    np.testing.assert_array_equal(mul(mul(i, j), k), -one)


@PROPS
@given(quat_batches(3))
def test_multiply_associative(abc):
    a, b, c = abc
    lhs = ref.multiply(None, ref.multiply(None, a, b), c)
    rhs = ref.multiply(None, a, ref.multiply(None, b, c))
    scale = (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(c, axis=1))[:, None]
    assert np.all(np.abs(lhs - rhs) <= 1e-14 * scale)


@PROPS
@given(quats())
def test_identity_and_inverse(q):
    e = ref.identity(len(q))
    np.testing.assert_array_equal(ref.multiply(None, e, q), q)
    np.testing.assert_array_equal(ref.multiply(None, q, e), q)
    inv = ref.inverse(None, q, True)
    for prod in (ref.multiply(None, q, inv), ref.multiply(None, inv, q)):
        assert np.abs(prod - e).max() <= 1e-15
    back = ref.inverse(None, inv, True)
    assert np.all(np.abs(back - q) <= 1e-15 * np.linalg.norm(q, axis=1, keepdims=True))


@PROPS
@given(quat_batches(2))
def test_norm_multiplicative(ab):
    a, b = ab
    n = ref.norm(None, ref.multiply(None, a, b))
    assert np.all(np.abs(n - ref.norm(None, a) * ref.norm(None, b)) <= 1e-15 * n)


@PROPS
@given(quat_batches(2))
def test_left_right_matrices(ab):
    a, b = ab
    prod = ref.multiply(None, a, b)
    scale = (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))[:, None]
    la, rb = ref.left_matrix(None, a), ref.right_matrix(None, b)
    assert la.shape == rb.shape == (len(a), 4, 4)
    assert np.all(np.abs(np.einsum("nij,nj->ni", la, b) - prod) <= 1e-15 * scale)
    assert np.all(np.abs(np.einsum("nij,nj->ni", rb, a) - prod) <= 1e-15 * scale)
    # left and right multiplication commute: (a x) b = a (x b)
    assert np.all(np.abs(la @ rb - rb @ la) <= 1e-15 * scale[..., None])


def test_left_right_matrix_layout():
    """The exact layout for q = (1, 2, 3, 4) (the lecture notes' L and R are not these)."""
    q = np.array([[1.0, 2.0, 3.0, 4.0]])
    L = [[4, -3, 2, 1], [3, 4, -1, 2], [-2, 1, 4, 3], [-1, -2, -3, 4]]
    R = [[4, 3, -2, 1], [-3, 4, 1, 2], [2, -1, 4, 3], [-1, -2, -3, 4]]
    np.testing.assert_array_equal(ref.left_matrix(None, q)[0], L)
    np.testing.assert_array_equal(ref.right_matrix(None, q)[0], R)


def test_conjugate_inverse_norm_normalize_vs_longdouble(rand, corpus):
    q = np.concatenate([rand["q"][:20000] * rand["scale"][:20000], corpus])
    qld = q.astype(LD)
    np.testing.assert_array_equal(ref.conjugate(None, q), q * [-1, -1, -1, 1])
    nld = np.sqrt(np.sum(qld * qld, axis=1))
    assert np.max(np.abs(ref.norm(None, q) - nld) / nld) <= 4.5e-16
    inv_ld = qld * np.array([-1, -1, -1, 1], dtype=LD) / (nld * nld)[:, None]
    rel = np.abs(ref.inverse(None, q) - inv_ld) / (1 / nld)[:, None]
    assert np.max(rel) <= 6e-16
    assert np.max(np.abs(ref.normalize(None, q) - ld_unit(q))) <= 3e-16
    # normalize keeps the sign
    assert np.all(np.sign(ref.normalize(None, q)) == np.sign(q))


def test_no_overflow_or_underflow_in_norms():
    q = np.array([[3e200, -4e200, 0, 0], [3e-200, 4e-200, 0, 0], [5e-324, 0, 0, 0], [1e308, 1e308, 1e308, 1e308]])
    np.testing.assert_allclose(ref.norm(None, q), [5e200, 5e-200, 5e-324, 2e308], rtol=1e-15)
    np.testing.assert_allclose(ref.normalize(None, q)[:3, :2], [[0.6, -0.8], [0.6, 0.8], [1, 0]], rtol=1e-15)
    np.testing.assert_allclose(ref.normalize(None, q)[3], [0.5] * 4, rtol=1e-15)
    np.testing.assert_allclose(ref.inverse(None, q[:2])[:, :2], [[-0.6 / 5e200, 0.8 / 5e200], [-0.6 / 5e-200, -0.8 / 5e-200]], rtol=1e-15)
    q32 = np.array([[1e30, 1e30, 0, 0], [1e-40, 0, 0, 1e-40]], dtype=np.float32)  # |q|² overflows / is subnormal in float32
    np.testing.assert_allclose(ref.normalize(None, q32), [[2**-0.5, 2**-0.5, 0, 0], [2**-0.5, 0, 0, 2**-0.5]], rtol=1e-7)


def test_norm_of_special_values():
    q = np.array([[0.0, 0, 0, 0], [np.inf, 1, 0, 0], [np.nan, 1, 0, 0], [np.inf, np.nan, 0, 0], [-0.0, 0, 0, 2]])
    n = ref.norm(None, q)
    np.testing.assert_array_equal(n[[0, 1, 4]], [0.0, np.inf, 2.0])
    assert np.isnan(n[2]) and np.isnan(n[3])


def test_multiply_vs_scipy(rand, corpus):
    a, b = rand["q"], rand["p"]
    expect = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat(canonical=False)
    assert np.abs(ref.multiply(None, a, b) - expect).max() <= TOL
    ca = ref.normalize(None, corpus)
    cb = ca[np.random.default_rng(0).permutation(len(ca))]
    expect = (Rotation.from_quat(ca) * Rotation.from_quat(cb)).as_quat(canonical=False)
    assert np.abs(ref.multiply(None, ca, cb) - expect).max() <= TOL
    # non-unit: the Hamilton product written out independently, in 80-bit longdouble, relative to |a||b|
    a, b = a * rand["scale"], b / rand["scale"][::-1]
    prod = hamilton_ld(a, b)
    scale = (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))[:, None]
    assert np.max(np.abs(ref.multiply(None, a, b) - prod) / scale) <= 1e-15


def test_inverse_vs_scipy(rand):
    q = rand["q"]
    assert np.abs(ref.inverse(None, q) - Rotation.from_quat(q).inv().as_quat(canonical=False)).max() <= TOL


# ----------------------------------------------------------------------------- rotation


def test_seed_example_minus_90_about_y():
    """Lecture example: θ = −90° about u = (0, 1, 0) gives q ≈ (w, x, y, z) = (0.707, 0, −0.707, 0)
    and carries (1, 0, 0) to (0, 0, 1)."""
    q = ref.from_axis_angle(None, np.array([[0.0, 1.0, 0.0]]), np.array([-np.pi / 2]))
    np.testing.assert_allclose(q, [[0, -np.sqrt(0.5), 0, np.sqrt(0.5)]], rtol=0, atol=2e-16)
    v = np.array([[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(ref.rotate(None, q, v), [[0, 0, 1]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(ref.to_matrix(None, q)[0] @ v[0], [0, 0, 1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Rotation.from_quat(q).apply(v), [[0, 0, 1]], atol=1e-15)


@PROPS
@given(quat_batches(2), st.data())
def test_rotation_properties(ab, data):
    a, b = ab
    v = data.draw(hnp.arrays(np.float64, (len(a), 3), elements=_elem))
    vn = np.sqrt(np.sum(v.astype(LD) ** 2, axis=1)).astype(np.float64)  # no underflow for tiny v
    ra = ref.rotate(None, a, v)
    # preserves norms
    assert np.all(np.abs(np.sqrt(np.sum(ra.astype(LD) ** 2, axis=1)) - vn) <= 1e-15 * vn)
    # matrix form
    m = ref.to_matrix(None, a)
    assert np.all(np.abs(np.einsum("nij,nj->ni", m, v) - ra) <= 2e-15 * vn[:, None])
    assert np.abs(np.einsum("nki,nkj->nij", m, m) - np.eye(3)).max() <= 2.5e-15
    assert np.abs(np.linalg.det(m) - 1).max() <= 3e-15  # (LU's own rounding included)
    # composition: multiply(a, b) rotates by b first, then by a
    lhs = ref.rotate(None, ref.multiply(None, a, b), v)
    rhs = ref.rotate(None, a, ref.rotate(None, b, v))
    assert np.all(np.abs(lhs - rhs) <= 4e-15 * vn[:, None])
    # q and −q are one rotation; scaling does not matter
    assert np.all(np.abs(ref.rotate(None, -7.0 * a, v) - ra) <= 2e-15 * vn[:, None])


def test_rotate_vs_scipy(rand, corpus):
    q, v = rand["q"] * rand["scale"], rand["v"]
    expect = Rotation.from_quat(q).apply(v)
    err = np.abs(ref.rotate(None, q, v) - expect) / np.linalg.norm(v, axis=1, keepdims=True)
    assert err.max() <= TOL
    vv = E.vectors()
    qq = np.repeat(corpus, len(vv), axis=0)
    vv = np.tile(vv, (len(corpus), 1))
    expect = Rotation.from_quat(qq).apply(vv)
    scale = np.maximum(np.linalg.norm(vv, axis=1, keepdims=True), 1e-300)
    assert (np.abs(ref.rotate(None, qq, vv) - expect) / scale).max() <= TOL
    np.testing.assert_array_equal(ref.rotate(None, qq[:5], np.zeros((5, 3))), np.zeros((5, 3)))


def test_to_matrix_and_to_matrix4_vs_scipy(rand, corpus):
    from scipy.spatial.transform import RigidTransform

    for q in (rand["q"] * rand["scale"], corpus):
        r = Rotation.from_quat(q)
        assert np.abs(ref.to_matrix(None, q) - r.as_matrix()).max() <= TOL
        t = np.random.default_rng(4).standard_normal((len(q), 3))
        m4 = ref.to_matrix4(None, q, t)
        assert np.abs(m4 - RigidTransform.from_components(t, r).as_matrix()).max() <= TOL
        np.testing.assert_array_equal(m4[:, 3], np.broadcast_to([0.0, 0, 0, 1], (len(q), 4)))
        np.testing.assert_array_equal(m4[:, :3, 3], t)


def test_from_matrix_vs_scipy(rand):
    q = rand["q"]
    m = ref.to_matrix(None, q)
    ours = ref.from_matrix(None, m, ORTHO_TOL, True)
    assert np.all(ours[:, 3] >= 0)
    assert upto_sign(ours, Rotation.from_matrix(m).as_quat(canonical=False)).max() <= TOL
    assert upto_sign(ours, q).max() <= TOL


def test_from_matrix_edge_corpus_vs_scipy_and_exact():
    m = E.matrices()
    ours = ref.from_matrix(None, m, ORTHO_TOL, True)
    assert np.all(ours[:, 3] >= 0)
    assert np.abs(np.linalg.norm(ours, axis=1) - 1).max() <= 3e-16
    assert upto_sign(ours, Rotation.from_matrix(m).as_quat(canonical=False)).max() <= TOL
    h = np.sqrt(0.5)
    exact = {1: [1, 0, 0, 0], 2: [0, 1, 0, 0], 3: [0, 0, 1, 0], 4: [h, h, 0, 0], 7: [h, 0, 0, h], 11: [0.5, 0.5, 0.5, 0.5]}
    for i, expect in exact.items():
        np.testing.assert_allclose(ours[i], expect, rtol=0, atol=2e-16)
    np.testing.assert_array_equal(ours[0], [0, 0, 0, 1])


@PROPS
@given(quats())
def test_matrix_round_trip(q):
    back = ref.from_matrix(None, ref.to_matrix(None, q), ORTHO_TOL, True)
    assert upto_sign(back, ref.normalize(None, q)).max() <= 1e-15
    assert np.all(back[:, 3] >= 0)


def test_from_matrix_choice_ties_and_tol():
    # 120° about (1,1,1): trace = m00 = m11 = m22 = 0; the trace branch is taken (w = 1/2 exactly)
    m = np.array([[[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]])
    np.testing.assert_array_equal(ref.from_matrix(None, m, ORTHO_TOL, True), [[0.5, 0.5, 0.5, 0.5]])
    # tolerance: max|mᵀm − I| = 2e-5 + 1e-10 passes at 1e-4, fails at 1e-5
    s = np.array([[[1 + 1e-5, 0, 0], [0, 1, 0], [0, 0, 1]]])
    ref.from_matrix(None, s, 1e-4, True)
    with pytest.raises(BadInput):
        ref.from_matrix(None, s, 1e-5, True)


def test_axis_angle_vs_scipy(rand, corpus):
    for q in (rand["q"], corpus):
        axis, angle = ref.to_axis_angle(None, q, True)
        assert np.all((angle >= 0) & (angle <= np.pi))
        assert np.abs(np.linalg.norm(axis, axis=1) - 1).max() <= 4.5e-16
        rotvec = axis * angle[:, None]
        expect = Rotation.from_quat(q).as_rotvec()
        w0 = ref.normalize(None, q)[:, 3] == 0  # 180°: axis and −axis are the same rotation
        assert np.abs(rotvec - expect)[~w0].max() <= TOL
        assert upto_sign(rotvec[w0], expect[w0]).max(initial=0) <= TOL
    axis, angle = E.axis_angles()
    ours = ref.from_axis_angle(None, axis, angle, True)
    u = ref.normalize(None, np.concatenate([axis, np.zeros((len(axis), 1))], axis=1))[:, :3]
    assert np.abs(ours - Rotation.from_rotvec(u * angle[:, None]).as_quat(canonical=False)).max() <= TOL
    t = rand["t"] * 6
    ours = ref.from_axis_angle(None, rand["v"], t)
    u = rand["v"] / np.linalg.norm(rand["v"], axis=1, keepdims=True)
    assert np.abs(ours - Rotation.from_rotvec(u * t[:, None]).as_quat(canonical=False)).max() <= TOL


def test_to_axis_angle_identity_and_tiny():
    axis, angle = ref.to_axis_angle(None, np.array([[0, 0, 0, 1.0], [0, 0, 0, -3.0], [0, 1e-200, 0, 1.0]]))
    np.testing.assert_array_equal(axis, [[1, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(angle[:2], [0, 0])
    np.testing.assert_allclose(angle[2], 2e-200, rtol=1e-15)


@PROPS
@given(quats())
def test_axis_angle_round_trip(q):
    axis, angle = ref.to_axis_angle(None, q)
    back = ref.from_axis_angle(None, axis, angle)
    assert upto_sign(back, ref.normalize(None, q)).max() <= 1e-15
    assert np.all(back[:, 3] >= 0)


# ----------------------------------------------------------------------------- Euler angles


@pytest.mark.parametrize("seq", SEQS)
def test_from_euler_vs_scipy(seq, rand):
    rng = np.random.default_rng(len(seq) + ord(seq[0]))
    angles = np.concatenate([rng.uniform(-4, 4, (N_RANDOM // 10, 3)), E.euler_angles(seq)])
    ours = ref.from_euler(None, seq, angles, True)
    assert np.abs(ours - Rotation.from_euler(seq, angles).as_quat(canonical=False)).max() <= TOL


def _check_ranges(e, seq):
    assert np.all(np.abs(e[:, [0, 2]]) <= np.pi)
    if seq[0].lower() == seq[2].lower():
        assert np.all((e[:, 1] >= 0) & (e[:, 1] <= np.pi))
    else:
        assert np.all(np.abs(e[:, 1]) <= np.pi / 2)


@pytest.mark.parametrize("seq", SEQS)
def test_to_euler_vs_scipy_random(seq, rand):
    """Away from SciPy's lock band the angles agree with SciPy to 1e-14 (mod 2π)."""
    q = rand["q"]
    ours = ref.to_euler(None, q, seq, True)
    theirs = scipy_euler(q, seq)
    _check_ranges(ours, seq)
    assert not scipy_lock_mask(theirs, seq).any()
    assert angdiff(ours, theirs).max() <= TOL


@pytest.mark.parametrize("seq", SEQS)
def test_to_euler_edge_corpus(seq, corpus):
    """Edge corpus: from_euler of near-lock angles, and the quaternion corpus.

    Outside SciPy's lock band: equal to SciPy to 1e-14.  Inside it, SciPy sets
    the third angle to 0 although the lock is not exact, so its angles describe
    another rotation (off by up to ~1e-7); there ours is checked via the rotation
    and must be better than SciPy's.  Everywhere except at an exact lock, ours must
    also equal an independent 80-bit recomputation to 1e-14.
    """
    q = np.concatenate([ref.from_euler(None, seq, E.euler_angles(seq)), corpus, E.exact_lock_quaternions()])
    ours = ref.to_euler(None, q, seq, True)
    _check_ranges(ours, seq)
    theirs = scipy_euler(q, seq)
    band = scipy_lock_mask(theirs, seq)
    assert angdiff(ours[~band], theirs[~band]).max() <= TOL
    qhat = ref.normalize(None, q)
    ours_err = upto_sign(ref.from_euler(None, seq, ours), qhat)
    scipy_err = upto_sign(ref.from_euler(None, seq, theirs), qhat)
    assert ours_err.max() <= 1e-15
    assert band.any() and scipy_err[band].max() > 1e-9 > ours_err[band].max()
    exact = exact_lock_mask(q, seq)
    assert angdiff(ours[~exact], euler_ld(q[~exact], seq)).max() <= TOL


@pytest.mark.parametrize("seq", SEQS)
def test_to_euler_exact_lock_follows_scipy(seq):
    """At an exact lock angles[2] is 0 and the angles equal SciPy's (which takes the same choice)."""
    q = E.exact_lock_quaternions()
    locked = exact_lock_mask(q, seq)
    assert locked.sum() >= 8
    ours = ref.to_euler(None, q[locked], seq)
    np.testing.assert_array_equal(ours[:, 2], 0.0)
    assert angdiff(ours, scipy_euler(q[locked], seq)).max() <= TOL
    assert upto_sign(ref.from_euler(None, seq, ours), q[locked]).max() <= 1e-15


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "yxz", "XZY", "zxz", "YXY"])
def test_to_euler_scipy_inaccurate_near_lock_nonunit(seq):
    """Why some differences to SciPy exceed 1e-14 (and are SciPy's):

    SciPy divides q by |q| before forming a = w − q_j, c = q_j + w, ...; the
    rounding of that division is amplified by 1/|(c, d)| near a Tait–Bryan lock,
    so for non-unit q near (but outside 1e-7 of) the lock its angles are off by
    ~1e-13.  The reference does not normalize (all formulas are atan2 ratios;
    only an exact power-of-two scaling) and stays within ~1e-15 of an 80-bit
    recomputation from the exact input.
    """
    base = ref.from_euler(None, seq, E.euler_angles(seq))
    q = np.concatenate([3.0 * base, 0.3 * base, (1 + 2.0**-30) * base])
    ours = ref.to_euler(None, q, seq)
    theirs = scipy_euler(q, seq)
    ok = ~scipy_lock_mask(theirs, seq) & ~exact_lock_mask(q, seq)
    oracle = euler_ld(q[ok], seq)
    ours_err = angdiff(ours[ok], oracle).max()
    scipy_err = angdiff(theirs[ok], oracle).max()
    assert ours_err <= 2e-15
    if seq[0].lower() != seq[2].lower():
        # the documented SciPy inaccuracy (Tait–Bryan only: for proper Euler sequences
        # a..d are plain components, so the division by |q| costs SciPy only ~1 ulp)
        assert scipy_err > 1e-14 and ours_err < scipy_err / 10


@PROPS
@given(quats(), st.sampled_from(SEQS))
def test_euler_round_trip(q, seq):
    e = ref.to_euler(None, q, seq)
    _check_ranges(e, seq)
    assert upto_sign(ref.from_euler(None, seq, e), ref.normalize(None, q)).max() <= 1e-15


def test_to_euler_emits_no_warning():
    q = np.concatenate([E.exact_lock_quaternions(), ref.from_euler(None, "xyz", E.euler_angles("xyz"))])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for seq in SEQS:
            ref.to_euler(None, q, seq)


# ----------------------------------------------------------------------------- interpolation


def _scipy_slerp(q0, q1, t):
    """r0 exp(t log(r0⁻¹ r1)) with SciPy primitives (works for any t, unlike Slerp)."""
    r0 = Rotation.from_quat(q0)
    delta = (r0.inv() * Rotation.from_quat(q1)).as_rotvec()
    return (r0 * Rotation.from_rotvec(t[:, None] * delta)).as_quat(canonical=False)


def test_slerp_vs_scipy(rand):
    q0, q1, t = rand["q"], rand["p"], rand["t"]
    ours = ref.slerp(None, q0 * rand["scale"], q1, t, True)
    assert upto_sign(ours, _scipy_slerp(q0, q1, t)).max() <= TOL


def test_slerp_edge_corpus_vs_scipy():
    q0, q1 = E.slerp_pairs()
    times = E.slerp_times()
    grid = ref.slerp_grid(None, q0, q1, times, True)
    assert grid.shape == (len(q0), len(times), 4) and np.isfinite(grid).all()
    p, r = ref.normalize(None, q0), ref.normalize(None, q1)
    unambiguous = np.abs(np.sum(p * r, axis=1)) > 1e-12  # at q0·q1 = 0 both arcs are shortest
    assert (~unambiguous).sum() >= 4
    for m, t in enumerate(times):
        theirs = _scipy_slerp(p[unambiguous], r[unambiguous], np.full(unambiguous.sum(), t))
        assert upto_sign(grid[unambiguous, m], theirs).max() <= TOL, t


def test_sinc_and_slerp_vs_longdouble():
    """The sinc series (|x| < 1e-3) and sin(x)/x are both within ~1 ulp, and slerp on the edge
    corpus equals sin((1−t)φ)/sin φ · q̂0 + sin(tφ)/sin φ · q̂1 evaluated in 80 bits."""
    x = np.concatenate([[0.0], np.logspace(-12, -2, 400), 1e-3 * (1 + np.array([-1e-9, -1e-15, 0, 1e-15]))])
    xl = x.astype(LD)
    exact = np.where(xl == 0, LD(1), np.sin(xl) / np.where(xl == 0, LD(1), xl))
    assert np.max(np.abs(ref._sinc(x) - exact)) <= 1.2e-16
    q0, q1 = E.slerp_pairs()
    p, r = ref.normalize(None, q0), ref.normalize(None, q1)
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)
    pl, rl = p.astype(LD), r.astype(LD)
    phi = 2 * np.arctan2(np.sqrt(np.sum((pl - rl) ** 2, axis=1)), np.sqrt(np.sum((pl + rl) ** 2, axis=1)))
    for t in E.slerp_times():
        tl = LD(t)
        w0 = np.where(phi == 0, 1 - tl, np.sin((1 - tl) * phi) / np.where(phi == 0, 1, np.sin(phi)))
        w1 = np.where(phi == 0, tl, np.sin(tl * phi) / np.where(phi == 0, 1, np.sin(phi)))
        expect = w0[:, None] * pl + w1[:, None] * rl
        assert np.abs(ref.slerp(None, q0, q1, np.full(len(q0), t)) - expect).max() <= 1e-15, t


def test_slerp_grid_is_slerp():
    q0, q1 = E.slerp_pairs()
    times = E.slerp_times()
    grid = ref.slerp_grid(None, q0, q1, times)
    n, m = len(q0), len(times)
    flat = ref.slerp(None, np.repeat(q0, m, axis=0), np.repeat(q1, m, axis=0), np.tile(times, n))
    np.testing.assert_array_equal(grid.reshape(-1, 4), flat)


def test_slerp_ends_and_no_nan_on_edge_pairs():
    q0, q1 = E.slerp_pairs()
    p, r = ref.normalize(None, q0), ref.normalize(None, q1)
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)
    n = len(q0)
    np.testing.assert_array_equal(ref.slerp(None, q0, q1, np.zeros(n)), p)
    np.testing.assert_array_equal(ref.slerp(None, q0, q1, np.ones(n)), r)
    for t in E.slerp_times():
        out = ref.slerp(None, q0, q1, np.full(n, t))
        assert np.isfinite(out).all()
        assert np.abs(np.linalg.norm(out, axis=1) - 1).max() <= 1e-15
    # equal and antipodal inputs: every t gives q̂0
    q = E.quaternions()
    for other in (q, -q):
        for t in (0.3, -2.0, 1e-7):
            assert np.abs(ref.slerp(None, q, other, np.full(len(q), t)) - ref.normalize(None, q)).max() <= 1e-15


def test_slerp_exactly_orthogonal_pairs():
    """q0·q1 = 0 exactly (180° apart): no flip, the path goes from q0 to q1 through (q0 + q1)/√2."""
    q0 = np.array([[0, 0, 0, 1.0], [0.5, 0.5, 0.5, 0.5]])
    q1 = np.array([[1.0, 0, 0, 0], [0.5, -0.5, 0.5, -0.5]])
    mid = ref.slerp(None, q0, q1, np.full(2, 0.5))
    np.testing.assert_allclose(mid, (q0 + q1) / np.sqrt(2), rtol=0, atol=2e-16)
    np.testing.assert_array_equal(ref.slerp(None, q0, q1, np.ones(2)), q1)


@PROPS
@given(quat_batches(2, n_max=4), st.integers(3, 40), st.sampled_from([(0.0, 1.0), (-1.0, 2.0), (0.25, 0.75)]))
def test_slerp_ends_speed_great_circle(pair, m, span):
    q0, q1 = pair
    p, r = ref.normalize(None, q0), ref.normalize(None, q1)
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)
    n = len(p)
    # ends exact, bit for bit (values)
    np.testing.assert_array_equal(ref.slerp(None, q0, q1, np.zeros(n)), p)
    np.testing.assert_array_equal(ref.slerp(None, q0, q1, np.ones(n)), r)
    t = np.linspace(*span, m)
    g = ref.slerp_grid(None, q0, q1, t)
    # constant angular speed: equal 4-space angles between consecutive samples
    a, b = g[:, 1:], g[:, :-1]
    steps = 2 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    phi = 2 * np.arctan2(np.linalg.norm(p - r, axis=1), np.linalg.norm(p + r, axis=1))
    expect = phi[:, None] * (t[1] - t[0])
    assert np.abs(steps - expect).max() <= 1e-12
    # on the great circle through p and r: unit, and in span(p, r)
    assert np.abs(np.linalg.norm(g, axis=-1) - 1).max() <= 1e-15
    # (orthonormal basis in longdouble, from r − p so that nearly equal p, r lose nothing)
    pl, rl, gl = ld_unit(p), r.astype(LD), g.astype(LD)
    e2 = rl - pl
    e2 = e2 - np.sum(e2 * pl, axis=1, keepdims=True) * pl
    e2n = np.sqrt(np.sum(e2 * e2, axis=1, keepdims=True))
    e2 = np.where(e2n > 1e-12, e2 / np.where(e2n > 0, e2n, 1), 0.0)
    proj = np.einsum("nmk,nk->nm", gl, pl)[..., None] * pl[:, None] + np.einsum("nmk,nk->nm", gl, e2)[..., None] * e2[:, None]
    assert np.abs(gl - proj).max() <= 1e-15


def test_nlerp(rand):
    q0, q1, t = rand["q"][:20000], rand["p"][:20000], rand["t"][:20000]
    ours = ref.nlerp(None, q0 * rand["scale"][:20000], q1, t, True)
    p, r = q0.astype(LD), q1.astype(LD)
    r = np.where((np.sum(p * r, axis=1) < 0)[:, None], -r, r)
    expect = ld_unit((1 - t.astype(LD))[:, None] * p + t.astype(LD)[:, None] * r)
    assert np.abs(ours - expect).max() <= TOL
    a, b = E.slerp_pairs()
    for tt in E.slerp_times():
        out = ref.nlerp(None, a, b, np.full(len(a), tt))
        assert np.isfinite(out).all() and np.abs(np.linalg.norm(out, axis=1) - 1).max() <= 1e-15
    # nlerp and slerp agree at the ends and the midpoint
    for tt in (0.0, 0.5, 1.0):
        tv = np.full(len(a), tt)
        assert np.abs(ref.nlerp(None, a, b, tv) - ref.slerp(None, a, b, tv)).max() <= 1e-15


# ----------------------------------------------------------------------------- bad input

Q4 = lambda n: np.tile([0.1, -0.2, 0.3, 0.9], (n, 1))  # noqa: E731  (the other, valid, argument)
_QUAT_OPS = {
    "inverse": lambda q, c: ref.inverse(None, q, c),
    "normalize": lambda q, c: ref.normalize(None, q, c),
    "rotate": lambda q, c: ref.rotate(None, q, np.ones((len(q), 3)), c),
    "to_matrix": lambda q, c: ref.to_matrix(None, q, c),
    "to_matrix4": lambda q, c: ref.to_matrix4(None, q, np.ones((len(q), 3)), c),
    "to_axis_angle": lambda q, c: ref.to_axis_angle(None, q, c)[0],
    "to_euler": lambda q, c: ref.to_euler(None, q, "ZYX", c),
    "nlerp_q0": lambda q, c: ref.nlerp(None, q, Q4(len(q)), np.full(len(q), 0.3), c),
    "slerp_q0": lambda q, c: ref.slerp(None, q, Q4(len(q)), np.full(len(q), 0.3), c),
    "slerp_q1": lambda q, c: ref.slerp(None, Q4(len(q)), q, np.full(len(q), 0.3), c),
    "grid_q1": lambda q, c: ref.slerp_grid(None, Q4(len(q)), q, np.linspace(0, 1, 3), c),
}


@pytest.mark.parametrize("op", list(_QUAT_OPS))
@pytest.mark.parametrize("bad", [0.0, np.nan, np.inf, -np.inf])
def test_bad_quaternion_smallest_index(op, bad):
    f = _QUAT_OPS[op]
    q = ref.random(50, seed=3)
    q[[17, 31]] = 0.0  # zero rows at 17 (or NaN/inf in one component) and a zero row later
    q[17, 2] = bad
    with pytest.raises(BadInput) as info:
        f(q, True)
    assert info.value.index == 17
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = f(q, False)
    out = out.reshape(len(q), -1)
    assert np.isnan(out[[17, 31]]).all()
    good = np.ones(len(q), bool)
    good[[17, 31]] = False
    assert np.isfinite(out[good]).all()
    np.testing.assert_array_equal(out[good], f(q[good], True).reshape(good.sum(), -1))


def test_bad_quaternion_corpus():
    q, first = E.bad_quaternions()
    for f in _QUAT_OPS.values():
        with pytest.raises(BadInput) as info:
            f(q, True)
        assert info.value.index == first


def test_bad_pairs_report_smallest_index_across_arguments():
    q0, q1 = ref.random(20, seed=5), ref.random(20, seed=6)
    q0[9] = np.nan
    q1[4] = 0.0
    for f in (ref.nlerp, ref.slerp):
        with pytest.raises(BadInput) as info:
            f(None, q0, q1, np.full(20, 0.5), True)
        assert info.value.index == 4
    with pytest.raises(BadInput) as info:
        ref.slerp_grid(None, q0, q1, np.linspace(0, 1, 7), True)
    assert info.value.index == 4
    g = ref.slerp_grid(None, q0, q1, np.linspace(0, 1, 7), False)
    assert np.isnan(g[[4, 9]]).all() and np.isfinite(np.delete(g, [4, 9], axis=0)).all()


def test_bad_matrices():
    m, first = E.bad_matrices()
    with pytest.raises(BadInput) as info:
        ref.from_matrix(None, m, ORTHO_TOL, True)
    assert info.value.index == first
    for k in range(first, len(m)):  # each bad kind alone, behind valid ones
        mm = np.concatenate([E.matrices()[:5], m[k : k + 1], np.eye(3)[None]])
        with pytest.raises(BadInput) as info:
            ref.from_matrix(None, mm, ORTHO_TOL, True)
        assert info.value.index == 5, k
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = ref.from_matrix(None, m, ORTHO_TOL, False)
    assert np.isnan(out[-2:]).all() and np.isfinite(out[:-2]).all()  # only non-finite gives NaN
    np.testing.assert_array_equal(out[:2], ref.from_matrix(None, m[:2], ORTHO_TOL, True))


def test_bad_axis_angle_and_euler():
    axis = np.ones((6, 3))
    angle = np.zeros(6)
    axis[4] = 0.0
    angle[2] = np.nan
    with pytest.raises(BadInput) as info:
        ref.from_axis_angle(None, axis, angle, True)
    assert info.value.index == 2
    angle[2] = 0.0
    axis[1, 1] = np.inf
    with pytest.raises(BadInput) as info:
        ref.from_axis_angle(None, axis, angle, True)
    assert info.value.index == 1
    out = ref.from_axis_angle(None, axis, angle, False)
    assert np.isnan(out[[1, 4]]).all() and np.isfinite(out[[0, 2, 3, 5]]).all()
    angles = np.zeros((5, 3))
    angles[3, 1] = -np.inf
    angles[4, 0] = np.nan
    with pytest.raises(BadInput) as info:
        ref.from_euler(None, "XYZ", angles, True)
    assert info.value.index == 3
    out = ref.from_euler(None, "XYZ", angles, False)
    assert np.isnan(out[3:]).all() and np.isfinite(out[:3]).all()


# ----------------------------------------------------------------------------- dtypes


def _calls(dtype):
    """Every op on small float inputs of ``dtype``: name -> (function of the inputs, inputs)."""
    q = ref.random(64, np.float64, seed=8) * 3
    p = ref.random(64, np.float64, seed=9)
    v = np.random.default_rng(1).standard_normal((64, 3))
    t = np.linspace(-0.5, 1.5, 64)
    mats = ref.to_matrix(None, q)
    c = lambda x: np.ascontiguousarray(x, dtype=dtype)  # noqa: E731
    return {
        "multiply": (lambda a, b: ref.multiply(None, a, b), (c(q), c(p))),
        "conjugate": (lambda a: ref.conjugate(None, a), (c(q),)),
        "inverse": (lambda a: ref.inverse(None, a, True), (c(q),)),
        "norm": (lambda a: ref.norm(None, a), (c(q),)),
        "normalize": (lambda a: ref.normalize(None, a, True), (c(q),)),
        "left_matrix": (lambda a: ref.left_matrix(None, a), (c(q),)),
        "right_matrix": (lambda a: ref.right_matrix(None, a), (c(q),)),
        "rotate": (lambda a, b: ref.rotate(None, a, b, True), (c(q), c(v))),
        "to_matrix": (lambda a: ref.to_matrix(None, a, True), (c(q),)),
        "to_matrix4": (lambda a, b: ref.to_matrix4(None, a, b, True), (c(q), c(v))),
        "from_matrix": (lambda a: ref.from_matrix(None, a, 1e-4, True), (c(mats),)),
        "from_axis_angle": (lambda a, b: ref.from_axis_angle(None, a, b, True), (c(v), c(t))),
        "to_axis_angle": (lambda a: ref.to_axis_angle(None, a, True), (c(q),)),
        "from_euler": (lambda a: ref.from_euler(None, "zyz", a, True), (c(v),)),
        "to_euler": (lambda a: ref.to_euler(None, a, "YXZ", True), (c(q),)),
        "nlerp": (lambda a, b, s: ref.nlerp(None, a, b, s, True), (c(q), c(p), c(t))),
        "slerp": (lambda a, b, s: ref.slerp(None, a, b, s, True), (c(q), c(p), c(t))),
        "slerp_grid": (lambda a, b, s: ref.slerp_grid(None, a, b, s, True), (c(q[:8]), c(p[:8]), c(t[:5]))),
        "canonical": (lambda a: ref.canonical(None, a), (c(q),)),
        "to_rotvec": (lambda a: ref.to_rotvec(None, a, True), (c(q),)),
        "from_rotvec": (lambda a: ref.from_rotvec(None, a, True), (c(v),)),
        "angle_between": (lambda a, b: ref.angle_between(None, a, b, True), (c(q), c(p))),
        "pose_multiply": (lambda *x: ref.pose_multiply(None, *x, True), (c(q), c(v), c(p), c(v[::-1]))),
        "pose_inverse": (lambda *x: ref.pose_inverse(None, *x, True), (c(q), c(v))),
        "relative_pose": (lambda *x: ref.relative_pose(None, *x, True), (c(q), c(v), c(p), c(v[::-1]))),
        "transform_points": (lambda *x: ref.transform_points(None, *x, True), (c(q), c(v), c(v[::-1]))),
        "to_dual_quaternion": (lambda *x: ref.to_dual_quaternion(None, *x, True), (c(q), c(v))),
        "from_dual_quaternion": (lambda x: ref.from_dual_quaternion(None, x, True),
                                 (c(np.concatenate([q, p], axis=1)),)),
        "sclerp": (lambda *x: ref.sclerp(None, *x, True), (c(q), c(v), c(p), c(v[::-1]), c(t))),
        "sclerp_grid": (lambda *x: ref.sclerp_grid(None, *x, True),
                        (c(q[:8]), c(v[:8]), c(p[:8]), c(v[8:16]), c(t[:5]))),
    }


def test_calls_cover_every_op():
    assert set(_calls(np.float64)) == set(_table.OPS)


@pytest.mark.parametrize("op", _table.OPS)
def test_float32_in_float32_out_computed_in_float64(op):
    f, args32 = _calls(np.float32)[op]
    out32 = f(*args32)
    out64 = f(*(a.astype(np.float64) for a in args32))  # the same float32 values, upcast
    outs32 = out32 if isinstance(out32, tuple) else (out32,)
    outs64 = out64 if isinstance(out64, tuple) else (out64,)
    for o32, o64 in zip(outs32, outs64):
        assert o32.dtype == np.float32 and o64.dtype == np.float64
        assert o32.flags.c_contiguous
        np.testing.assert_array_equal(o32, o64.astype(np.float32))  # rounded once, from float64


@pytest.mark.parametrize("op", _table.OPS)
def test_empty_batch(op):
    f, args = _calls(np.float64)[op]
    grid = ops.OPS[op].grid  # a grid's last argument, the times, is not batched
    full = f(*args)
    empty = f(*(a if grid and i == len(args) - 1 else a[:0] for i, a in enumerate(args)))
    for o, e in zip(full if isinstance(full, tuple) else (full,), empty if isinstance(empty, tuple) else (empty,)):
        assert e.shape == (0,) + o.shape[1:] and e.dtype == o.dtype
    if grid:
        no_times = f(*args[:-1], args[-1][:0])
        for o, e in zip(full if isinstance(full, tuple) else (full,), no_times if isinstance(no_times, tuple) else (no_times,)):
            assert e.shape == (len(args[0]), 0) + o.shape[2:]


@pytest.mark.parametrize("op", _table.OPS)
def test_outputs_are_fresh_arrays(op):
    f, args = _calls(np.float64)[op]
    out = f(*args)
    for o in out if isinstance(out, tuple) else (out,):
        assert o.dtype == np.float64 and o.flags.c_contiguous and o.flags.owndata | (o.base is not None)
        assert not any(np.shares_memory(o, a) for a in args)


# ----------------------------------------------------------------------------- helpers and corpus


def test_random_and_identity():
    q = ref.random((3, 4), np.float32, seed=1)
    assert q.shape == (3, 4, 4) and q.dtype == np.float32
    np.testing.assert_array_equal(ref.random(10, seed=5), ref.random(10, seed=5))
    assert not np.array_equal(ref.random(10, seed=5), ref.random(10, seed=6))
    big = ref.random(N_RANDOM, seed=2)
    assert np.abs(np.linalg.norm(big, axis=1) - 1).max() <= 4.5e-16
    # uniform on SO(3): E[R] = 0 and E[w²] = 1/4 (Haar measure)
    assert np.abs(ref.to_matrix(None, big).mean(axis=0)).max() < 0.01
    assert abs(np.mean(big[:, 3] ** 2) - 0.25) < 0.005
    e = ref.identity((2, 3), np.float32)
    assert e.shape == (2, 3, 4) and e.dtype == np.float32
    np.testing.assert_array_equal(e[..., 3], 1)
    np.testing.assert_array_equal(e[..., :3], 0)
    assert ref.identity(()).shape == (4,)


def test_edge_corpus_is_deterministic_and_complete():
    q = E.quaternions()
    assert q.dtype == np.float64 and np.array_equal(q, E.quaternions()) and np.isfinite(q).all()
    qhat = ref.normalize(None, q)
    assert (qhat[:, 3] == 1).any() and (qhat[:, 3] == -1).any()  # identity, -identity
    assert (qhat[:, 3] == 0).sum() >= 20  # 180° rotations
    assert (qhat[:, 3] < 0).sum() >= 100
    _, angle = ref.to_axis_angle(None, q)
    assert np.isclose(angle.min(where=angle > 0, initial=1), 1e-9, rtol=1e-6)
    assert np.any(np.abs(angle - (np.pi - 1e-7)) < 1e-12)
    norms = ref.norm(None, q)
    assert norms.max() >= 1e30 and norms.min() <= 1e-30
    q0, q1 = E.slerp_pairs()
    assert q0.shape == q1.shape and np.array_equal(q0, E.slerp_pairs()[0])
    dots = np.sum(ref.normalize(None, q0) * ref.normalize(None, q1), axis=1)
    assert np.any(dots == 1) and np.any(dots == -1) and np.any(dots == 0)
    t = E.slerp_times()
    assert {0.0, 1.0, 1e-7, 1 - 1e-7}.issubset(set(t.tolist()))
    assert E.matrices().shape[1:] == (3, 3) and np.isfinite(E.matrices()).all()
    assert len(SEQS) == 24 and len(set(SEQS)) == 24
    for seq in ("xyz", "zxz", "ZYX"):
        a = E.euler_angles(seq)
        assert np.array_equal(a, E.euler_angles(seq))
        _check_ranges(a, seq)
    assert E.vectors().shape[1] == 3


# ----------------------------------------------------------------------------- public API


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2, 1)])
def test_public_api_shapes(shape):
    """The public layer on backend="numpy" reshapes the reference's flat results, nothing more."""
    import quatpose

    n = int(np.prod(shape))
    a = ref.random(shape, seed=1)
    b = ref.random(shape, seed=2) * 3
    v = np.random.default_rng(0).standard_normal((*shape, 3))
    t = np.linspace(-0.5, 1.5, n).reshape(shape)
    flat = lambda x, k: x.reshape((n,) + k)  # noqa: E731
    cases = [
        (quatpose.multiply(a, b, backend="numpy"), ref.multiply(None, flat(a, (4,)), flat(b, (4,))), (4,)),
        (quatpose.rotate(a, v, backend="numpy"), ref.rotate(None, flat(a, (4,)), flat(v, (3,))), (3,)),
        (quatpose.to_matrix(b, backend="numpy"), ref.to_matrix(None, flat(b, (4,))), (3, 3)),
        (quatpose.to_euler(b, "ZXZ", backend="numpy"), ref.to_euler(None, flat(b, (4,)), "ZXZ"), (3,)),
        (quatpose.slerp(a, b, t, backend="numpy"), ref.slerp(None, flat(a, (4,)), flat(b, (4,)), flat(t, ())), (4,)),
    ]
    for out, expect, trailing in cases:
        assert out.shape == shape + trailing
        np.testing.assert_array_equal(out.reshape(expect.shape), expect)
    m = quatpose.to_matrix(b, backend="numpy")
    np.testing.assert_array_equal(quatpose.from_matrix(m, backend="numpy").reshape(n, 4), ref.from_matrix(None, flat(m, (3, 3)), 1e-5, True))


def test_public_api_bad_input_and_grid():
    import quatpose

    q = ref.random((3, 1, 2, 1), seed=4)
    q[2, 0, 1, 0] = 0.0  # flat index 5
    with pytest.raises(ValueError, match="index 5"):
        quatpose.normalize(q, backend="numpy")
    out = quatpose.normalize(q, backend="numpy", check=False)
    assert np.isnan(out[2, 0, 1, 0]).all() and np.isfinite(out.reshape(-1, 4)[:5]).all()
    q0, q1 = ref.random((5, 1), seed=1), ref.random((5, 1), seed=2)
    t = np.linspace(0, 1, 7)
    grid = quatpose.slerp(q0, q1, t, backend="numpy")
    assert grid.shape == (5, 7, 4)
    np.testing.assert_array_equal(grid, ref.slerp_grid(None, q0.reshape(5, 4), q1.reshape(5, 4), t))
