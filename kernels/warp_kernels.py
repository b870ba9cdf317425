"""NVIDIA Warp kernels of quatpose (device code only; the host side is ``quatpose._backends.warp``).

Layout.  Every array is a flat 1-D array of one float dtype over the caller's
C-contiguous memory: quaternion ``i`` is ``q[4i : 4i+4]`` (x, y, z, w),
vectors ``v[3i : 3i+3]``, 3x3 matrices ``m[9i : 9i+9]`` (row-major), 4x4
``m[16i : 16i+16]``.  Flat indices are ``int32``: one launch covers fewer
than 2**31 scalars per array (the host splits bigger batches).

Generics.  Each kernel is written once against :data:`warp.Float` and
instantiated for ``float32`` and ``float64`` at import (:data:`INSTANCES`), so
both live in this one Warp module, which is compiled (or read from Warp's
kernel cache) once per process and device; launching either dtype never
reloads it.  Helpers that need dtype-specific code (polynomial coefficients,
the normalization) are overloaded on ``wp.float32`` / ``wp.float64``.

Precision.  Except for normalize and the interpolation core of
slerp, the kernels compute in float64 for float32 input too and round once
when storing, following the NumPy reference's formulas operation by operation
(same order, no FMA: the module is built with ``fuse_fp=False``), so float32
results are the reference's float64 results rounded (libm aside).  The
normalization (``_unit_in``) is, for float64, bitwise the reference's ``u = q /
max|q_i|, q̂ = u / sqrt(u·u)`` -- which also makes hemisphere decisions (the
sign of ``q̂0·q̂1``, down to ~1e-17) agree with it -- and, for float32 input,
``q / sqrt(q·q)`` in float64 (no float32 square over- or underflows there),
equal to the reference's after rounding but for rare ties.  normalize and
slerp use ``_unit_in_fast`` instead, the same in float64 but for float32 input
``q s / sqrt(q s · q s)`` in float32 with an exact power-of-two s that keeps
the squares in range (~1 ulp per component; float64 arithmetic there cost
slerp 1.3x), so ``t = 0`` still returns exactly ``normalize(q0)``.
Hemisphere decisions for float32 input take the sign of the inputs' own dot in
float64 (exact products: the exact sign).  slerp interpolates in the input
dtype.

slerp math (docs/math.md).  The angle ``phi = 2 atan2(|p - r|, |p + r|)`` is
evaluated as ``4 atan(|p - r| / (sqrt(|p - r|² + |p + r|²) + |p + r|))``
(half-angle identity; the argument lies in [0, tan(pi/8)]) and
``sinc(x) = sin(x)/x`` with a Cody-Waite reduction by pi, both by polynomials
fitted per dtype (relative error before rounding: atan 3e-9 / 7e-18, sinc
2e-8 / 4e-17).  The weights are the sinc form of docs/math.md with true divisions, so
``t = 0`` gives the weights (1, 0) and ``t = 1`` (0, 1) exactly; no library
call, so the loop vectorizes.  The hemisphere test runs in float64 for
float32 input (exact products): it is the sign of the exact dot product of
the normalized float32 quaternions.

Launch shape.  Thread ``tid`` handles the ``blk`` consecutive elements
``[tid*blk, min(tid*blk + blk, n))`` in a ``while`` loop.  The host passes
``blk = 1`` on CUDA (one element per thread, coalesced) and a long block on
the CPU, where Warp runs the threads one after the other and LLVM
auto-vectorizes the element loop (AVX2/AVX-512) when it can: 1-D arrays, an
index it can prove non-negative (``wp.max(..., 0)``), branch-free bodies
(``wp.where``), no library calls, no float32 vector types crossing function
boundaries (their ABI coercion blocks the vectorizer; the float32 slerp core
is written in scalars), and the bad-index min-reduction written inline.
(In the axis-angle and Euler kernels the sin/cos/atan2 calls stay scalar libm
calls; the kernels with 4x4 outputs need too many runtime alias checks and
stay scalar loops, which costs little: they only move memory.)

Checks.  A kernel with a ``flag`` argument finds its bad elements: the loop
keeps the smallest bad index of its block and, only if there is one and
``check != 0``, the thread does one ``wp.atomic_min(flag, 0, index)``; the
host initialises ``flag[0]`` to ``INT32_MAX``.  Bad elements come out NaN in
every component whether or not ``check`` is set.
"""
from __future__ import annotations

import warp as wp

CPU_COMPILER_FLAGS = f"{wp.config.cpu_compiler_flags or '-march=native'} -mprefer-vector-width=512"
"""Warp's CPU flags (as configured at import) plus 512-bit vectors where the CPU has them
(bench/native.py builds its roofline kernels with them too)."""

wp.set_module_options({"enable_backward": False, "fuse_fp": False, "cpu_compiler_flags": CPU_COMPILER_FLAGS})

BIG = wp.constant(2147483647)
"""Sentinel of the bad-index flag (INT32_MAX): no bad element."""

FlatArray = wp.array(dtype=wp.Float)
FlagArray = wp.array(dtype=wp.int32)

# ----------------------------------------------------------------------------------
# loads and stores: storage dtype <-> float64


@wp.func
def _get3(a: FlatArray, i: int):
    b = 3 * i
    return wp.vec3d(wp.float64(a[b]), wp.float64(a[b + 1]), wp.float64(a[b + 2]))


@wp.func
def _get4(a: FlatArray, i: int):
    b = 4 * i
    return wp.vec4d(wp.float64(a[b]), wp.float64(a[b + 1]), wp.float64(a[b + 2]), wp.float64(a[b + 3]))


@wp.func
def _put3(a: FlatArray, i: int, v: wp.vec3d):
    b = 3 * i
    a[b] = a.dtype(v[0])
    a[b + 1] = a.dtype(v[1])
    a[b + 2] = a.dtype(v[2])


@wp.func
def _put4(a: FlatArray, i: int, v: wp.vec4d):
    b = 4 * i
    a[b] = a.dtype(v[0])
    a[b + 1] = a.dtype(v[1])
    a[b + 2] = a.dtype(v[2])
    a[b + 3] = a.dtype(v[3])


@wp.func
def _nan3(bad: bool, v: wp.vec3d):
    nan = wp.float64(wp.nan)
    return wp.where(bad, wp.vec3d(nan, nan, nan), v)


@wp.func
def _nan4(bad: bool, v: wp.vec4d):
    nan = wp.float64(wp.nan)
    return wp.where(bad, wp.vec4d(nan, nan, nan, nan), v)


# ----------------------------------------------------------------------------------
# float64 math shared by the kernels (the reference's formulas)


@wp.func
def _bad_norm2(d: wp.float64):
    """A squared norm of a max-scaled vector that is not in (0, inf): zero, inf or NaN in the input."""
    return not wp.where(d > wp.float64(0.0), d < wp.float64(wp.inf), False)


@wp.func
def _max_abs4(q: wp.vec4d):
    return wp.max(wp.max(wp.max(wp.abs(q[0]), wp.abs(q[1])), wp.abs(q[2])), wp.abs(q[3]))


@wp.func
def _scaled4(q: wp.vec4d):
    """(m, u, u·u): m = max|q_i|, u = q / m (so 1 <= u·u <= 4), the sum left to right."""
    m = _max_abs4(q)
    u = wp.vec4d(q[0] / m, q[1] / m, q[2] / m, q[3] / m)
    return m, u, u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3]


@wp.func
def _unit4(q: wp.vec4d):
    """(q̂, bad): q̂ = u / sqrt(u·u) with u = q / max|q_i| (robust: 1e30 and subnormals are fine)."""
    m, u, d = _scaled4(q)
    n = wp.sqrt(d)
    return wp.vec4d(u[0] / n, u[1] / n, u[2] / n, u[3] / n), _bad_norm2(d)


@wp.func
def _unit_in(a: wp.array(dtype=wp.float64), i: int):
    """float64 input: bitwise the reference's u = q / max|q_i|, q̂ = u / sqrt(u·u)."""
    return _unit4(_get4(a, i))


@wp.func
def _unit_in(a: wp.array(dtype=wp.float32), i: int):
    """float32 input: q̂ = q / sqrt(q·q) in float64, where no float32 square overflows or underflows.

    One square root and one division (the reference's max-scaling costs eight divisions);
    the float64 result differs from the reference's by ~1e-16, so rounded to float32 it is
    the same but for rare ties.
    """
    b = 4 * i
    x = wp.float64(a[b])
    y = wp.float64(a[b + 1])
    z = wp.float64(a[b + 2])
    w = wp.float64(a[b + 3])
    d = x * x + y * y + z * z + w * w
    k = wp.float64(1.0) / wp.sqrt(d)
    return wp.vec4d(x * k, y * k, z * k, w * k), _bad_norm2(d)


@wp.func
def _unit_in_fast(a: wp.array(dtype=wp.float32), i: int):
    """float32 input of normalize and slerp: q̂ = q' / sqrt(q'·q') in float32 (~1 ulp per
    component, where :func:`_unit_in` is ~0.5 ulp after rounding).

    q' = q s with s = 2^100 where q·q < 2^-100 (tiny and subnormal quaternions) and
    s = 2^-100 where q·q > 2^100 (huge ones), else 1: exact power-of-two scalings after
    which no square overflows or underflows, selected without a branch (a branch, or
    float64 arithmetic for every element, is ~1.3x slower for slerp in this scalar code).
    """
    b = 4 * i
    x = a[b]
    y = a[b + 1]
    z = a[b + 2]
    w = a[b + 3]
    d = x * x + y * y + z * z + w * w
    s = wp.where(d < wp.float32(7.888609052210118e-31), wp.float32(1.2676506002282294e30),
                 wp.where(d > wp.float32(1.2676506002282294e30), wp.float32(7.888609052210118e-31), wp.float32(1.0)))
    x = x * s
    y = y * s
    z = z * s
    w = w * s
    d = x * x + y * y + z * z + w * w
    k = wp.float32(1.0) / wp.sqrt(d)
    return wp.vec4d(wp.float64(x * k), wp.float64(y * k), wp.float64(z * k), wp.float64(w * k)), _bad_norm2(wp.float64(d))


@wp.func
def _unit_in_fast(a: wp.array(dtype=wp.float64), i: int):
    """float64 input: :func:`_unit_in` (the reference's rounding)."""
    return _unit_in(a, i)


@wp.func
def _unit3(v: wp.vec3d):
    """(v̂, bad) for 3-vectors, as _unit4."""
    m = wp.max(wp.max(wp.abs(v[0]), wp.abs(v[1])), wp.abs(v[2]))
    u = wp.vec3d(v[0] / m, v[1] / m, v[2] / m)
    d = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    n = wp.sqrt(d)
    return wp.vec3d(u[0] / n, u[1] / n, u[2] / n), _bad_norm2(d)


@wp.func
def _is_negative_dot(p: wp.vec4d, r: wp.vec4d):
    """p·r < 0, the products summed left to right (NumPy's ``np.sum(p * r) < 0``)."""
    return p[0] * r[0] + p[1] * r[1] + p[2] * r[2] + p[3] * r[3] < wp.float64(0.0)


@wp.func
def _hamilton(a: wp.vec4d, b: wp.vec4d):
    """a ⊗ b (xyzw), term by term the formula of docs/math.md."""
    return wp.vec4d(
        a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
        a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
        a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
        a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
    )


@wp.func
def _cross(a: wp.vec3d, b: wp.vec3d):
    return wp.vec3d(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@wp.func
def _conj4(q: wp.vec4d):
    return wp.vec4d(-q[0], -q[1], -q[2], q[3])


@wp.func
def _turn(p: wp.vec4d, x: wp.vec3d):
    """R(p) x for the unit p = (r, w): x + w t + r × t with t = 2 (r × x)."""
    r = wp.vec3d(p[0], p[1], p[2])
    t = _cross(r, x) * wp.float64(2.0)
    return x + t * p[3] + _cross(r, t)


@wp.func
def _length3(v: wp.vec3d):
    """|v| max-scaled (no underflow for tiny v, no overflow for huge v); 0 for v = 0."""
    m = wp.max(wp.max(wp.abs(v[0]), wp.abs(v[1])), wp.abs(v[2]))
    m1 = wp.where(m == wp.float64(0.0), wp.float64(1.0), m)
    u = wp.vec3d(v[0] / m1, v[1] / m1, v[2] / m1)
    return m * wp.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@wp.func
def _sinc(x: wp.float64):
    """sin(x)/x; the series 1 - x²/6 + x⁴/120 below |x| = 1e-3 (as the reference)."""
    x2 = x * x
    series = wp.float64(1.0) - x2 / wp.float64(6.0) + x2 * x2 / wp.float64(120.0)
    small = wp.abs(x) < wp.float64(1e-3)
    return wp.where(small, series, wp.sin(x) / wp.where(small, wp.float64(1.0), x))


@wp.func
def _rotation_rows(q: wp.vec4d):
    """The rows of the rotation matrix of the unit q (columns are the images of the basis vectors)."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    one = wp.float64(1.0)
    two = wp.float64(2.0)
    xx = x * x
    yy = y * y
    zz = z * z
    xy = x * y
    xz = x * z
    yz = y * z
    xw = x * w
    yw = y * w
    zw = z * w
    r0 = wp.vec3d(one - two * (yy + zz), two * (xy - zw), two * (xz + yw))
    r1 = wp.vec3d(two * (xy + zw), one - two * (xx + zz), two * (yz - xw))
    r2 = wp.vec3d(two * (xz - yw), two * (yz + xw), one - two * (xx + yy))
    return r0, r1, r2


@wp.func
def _pick3(v: wp.vec4d, k: int):
    """v[k] for a runtime k in {0, 1, 2} (a select, not a dynamic index)."""
    return wp.where(k == 0, v[0], wp.where(k == 1, v[1], v[2]))


@wp.func
def _elementary(axis: int, angle: wp.float64):
    """(sin(angle/2) e_axis, cos(angle/2)) for a runtime axis in {0, 1, 2}."""
    h = wp.float64(0.5) * angle
    s = wp.sin(h)
    zero = wp.float64(0.0)
    return wp.vec4d(wp.where(axis == 0, s, zero), wp.where(axis == 1, s, zero), wp.where(axis == 2, s, zero), wp.cos(h))


@wp.func
def _wrap_pi(a: wp.float64):
    """An angle in [-2pi, 2pi] mapped to [-pi, pi] by one exact subtraction of 2pi (as the reference)."""
    pi = wp.float64(3.141592653589793)
    two_pi = wp.float64(6.283185307179586)
    return wp.where(a > pi, a - two_pi, wp.where(a < -pi, a + two_pi, a))


@wp.func
def _pow2_scale(m: wp.float64):
    """An exact power of two s with m*s in [2^-500, 2^500] for every float64 m > 0 (squares stay normal)."""
    s = wp.where(m < wp.float64(7.888609052210118e-31), wp.float64(4.149515568880993e180), wp.float64(1.0))
    return wp.where(m > wp.float64(1.2676506002282294e30), wp.float64(2.409919865102884e-181), s)


# ----------------------------------------------------------------------------------
# slerp core, in the input dtype, scalars only (see "Launch shape" above)


@wp.func
def _atan_small(g: wp.float32):
    """atan(g) for g in [0, 0.4143] (relative error 3e-9 before rounding)."""
    z = g * g
    p = wp.float32(-0.06451054662466049)
    p = p * z + wp.float32(0.10743467509746552)
    p = p * z + wp.float32(-0.14263930916786194)
    p = p * z + wp.float32(0.19999539852142334)
    p = p * z + wp.float32(-0.3333333134651184)
    return g + (g * z) * p


@wp.func
def _atan_small(g: wp.float64):
    """atan(g) for g in [0, 0.4143] (relative error 7e-18 before rounding)."""
    z = g * g
    p = wp.float64(-0.019170700393742992)
    p = p * z + wp.float64(0.03922660551087136)
    p = p * z + wp.float64(-0.050852748016420944)
    p = p * z + wp.float64(0.05858115476299884)
    p = p * z + wp.float64(-0.06664507597561675)
    p = p * z + wp.float64(0.07692182917461161)
    p = p * z + wp.float64(-0.09090904566354399)
    p = p * z + wp.float64(0.1111111101496664)
    p = p * z + wp.float64(-0.1428571428466294)
    p = p * z + wp.float64(0.19999999999995505)
    p = p * z + wp.float64(-0.3333333333333333)
    return g + (g * z) * p


@wp.func
def _sinc_reduced(r: wp.float32):
    """sin(r)/r for |r| <= 1.625 (relative error 2e-8 before rounding)."""
    z = r * r
    p = wp.float32(-2.40133424256328e-08)
    p = p * z + wp.float32(2.753347416728502e-06)
    p = p * z + wp.float32(-0.00019841046014335006)
    p = p * z + wp.float32(0.00833333283662796)
    p = p * z + wp.float32(-0.1666666716337204)
    return wp.float32(1.0) + z * p


@wp.func
def _sinc_reduced(r: wp.float64):
    """sin(r)/r for |r| <= 1.625 (relative error 4e-17 before rounding)."""
    z = r * r
    p = wp.float64(2.7259109782458333e-15)
    p = p * z + wp.float64(-7.643510913544777e-13)
    p = p * z + wp.float64(1.6058962413366481e-10)
    p = p * z + wp.float64(-2.5052107378949944e-08)
    p = p * z + wp.float64(2.7557319217226197e-06)
    p = p * z + wp.float64(-0.0001984126984124754)
    p = p * z + wp.float64(0.008333333333333305)
    p = p * z + wp.float64(-0.16666666666666666)
    return wp.float64(1.0) + z * p


@wp.func
def _reduce_pi(x: wp.float32):
    """(k, x - k pi), k = floor(x/pi + 1/2 - 1/64): |r| <= 1.62, k = 0 on [0, pi/2 + 0.049]; Cody-Waite.

    k*PI_A and k*PI_B are exact for |k| < 2^12.
    """
    k = wp.floor(x * wp.float32(0.31830987334251404) + wp.float32(0.484375))
    r = x - k * wp.float32(3.140625)
    r = r - k * wp.float32(0.0009675025939941406)
    r = r - k * wp.float32(1.5099580252808664e-07)
    return k, r


@wp.func
def _reduce_pi(x: wp.float64):
    """(k, x - k pi), k = floor(x/pi + 1/2 - 1/64): |r| <= 1.62, k = 0 on [0, pi/2 + 0.049]; Cody-Waite.

    k*PI_A and k*PI_B are exact for |k| < 2^26.
    """
    k = wp.floor(x * wp.float64(0.3183098861837907) + wp.float64(0.484375))
    r = x - k * wp.float64(3.141592651605606)
    r = r - k * wp.float64(1.9841871479187034e-09)
    r = r - k * wp.float64(1.1442377452219664e-17)
    return k, r


@wp.func
def _opposite(a: wp.array(dtype=wp.float32), b: wp.array(dtype=wp.float32), i: int, p: wp.vec4d, r: wp.vec4d):
    """q̂0·q̂1 < 0 (the hemisphere rule) for float32 input: the sign of the inputs' own dot in
    float64, whose products are exact, so it is the sign of the exact q̂0·q̂1 (positive scaling
    keeps it), which the float32-rounded units p, r would get wrong for |q̂0·q̂1| ~< 1e-7."""
    k = 4 * i
    d = wp.float64(a[k]) * wp.float64(b[k])
    d = d + wp.float64(a[k + 1]) * wp.float64(b[k + 1])
    d = d + wp.float64(a[k + 2]) * wp.float64(b[k + 2])
    d = d + wp.float64(a[k + 3]) * wp.float64(b[k + 3])
    return d < wp.float64(0.0)


@wp.func
def _opposite(a: wp.array(dtype=wp.float64), b: wp.array(dtype=wp.float64), i: int, p: wp.vec4d, r: wp.vec4d):
    """float64 input: p·r < 0 on the units, summed as the reference does (its decision bit for bit)."""
    return _is_negative_dot(p, r)


@wp.func
def _slerp_angle(p0: wp.Float, p1: wp.Float, p2: wp.Float, p3: wp.Float,
                 r0: wp.Float, r1: wp.Float, r2: wp.Float, r3: wp.Float):
    """phi = 2 atan2(|p - r|, |p + r|) for unit p, r with p·r >= 0, via 4 atan(tan(phi/4))."""
    e0 = p0 - r0
    e1 = p1 - r1
    e2 = p2 - r2
    e3 = p3 - r3
    f0 = p0 + r0
    f1 = p1 + r1
    f2 = p2 + r2
    f3 = p3 + r3
    a2 = e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3
    b2 = f0 * f0 + f1 * f1 + f2 * f2 + f3 * f3
    # h = atan2(a, b) in [0, pi/4]; tan(h/2) = sin h / (1 + cos h) = a / (sqrt(a² + b²) + b)
    g = wp.sqrt(a2) / (wp.sqrt(a2 + b2) + wp.sqrt(b2))
    return type(g)(4.0) * _atan_small(g)


@wp.func
def _slerp_weight(t: wp.Float, phi: wp.Float, sinc_phi: wp.Float, inv_phi_sinc_phi: wp.Float):
    """t sinc(t phi) / sinc(phi) (w1 of docs/math.md; w0 is this at 1 - t), any real t.

    With t phi = k pi + r: for k = 0 it is (t P(r²)) / sinc(phi), P the sinc polynomial
    and r = t phi exactly, so t = 1 gives sinc(phi) / sinc(phi) = 1 exactly and t = 0
    gives 0; for k != 0 (|t phi| > pi/2, extrapolation) t sinc(t phi) = (-1)^k r P(r²) / phi.
    """
    k, r = _reduce_pi(t * phi)
    p = _sinc_reduced(r)
    half = k * type(t)(0.5)
    sign = wp.where(wp.floor(half) == half, type(t)(1.0), type(t)(-1.0))
    return wp.where(k == type(t)(0.0), (t * p) / sinc_phi, sign * r * p * inv_phi_sinc_phi)


# ----------------------------------------------------------------------------------
# kernels: algebra
#
# Signature convention: inputs first (arrays, then n, blk, the op's parameters,
# check), outputs last (result arrays, then the bad-index flag).  The bad-index
# min-reduction stays written out in each loop (LLVM recognizes it there).


@wp.kernel
def multiply_kernel(a: FlatArray, b: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        _put4(out, i, _hamilton(_get4(a, i), _get4(b, i)))
        i += 1


@wp.kernel
def conjugate_kernel(q: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        v = _get4(q, i)
        _put4(out, i, wp.vec4d(-v[0], -v[1], -v[2], v[3]))
        i += 1


@wp.kernel
def inverse_kernel(q: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        m, u, d = _scaled4(_get4(q, i))
        bad = _bad_norm2(d)
        # q^-1 = conj(q) / |q|^2 = conj(u) / (m (u·u))
        den = m * d
        _put4(out, i, _nan4(bad, wp.vec4d(-u[0] / den, -u[1] / den, -u[2] / den, u[3] / den)))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def norm_kernel(q: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        v = _get4(q, i)
        m, u, d = _scaled4(v)
        r = m * wp.sqrt(d)
        # zero -> 0; an infinite component -> inf; a NaN component -> NaN (it wins over inf)
        r = wp.where(m == wp.float64(0.0), wp.float64(0.0), r)
        r = wp.where(m == wp.float64(wp.inf), wp.float64(wp.inf), r)
        has_nan = wp.where(v[0] == v[0], wp.where(v[1] == v[1], wp.where(v[2] == v[2], not (v[3] == v[3]), True), True), True)
        r = wp.where(has_nan, wp.float64(wp.nan), r)
        out[i] = out.dtype(r)
        i += 1


@wp.kernel
def normalize_kernel(q: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in_fast(q, i)
        _put4(out, i, _nan4(bad, p))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def left_matrix_kernel(q: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        b = 4 * i
        x = q[b]
        y = q[b + 1]
        z = q[b + 2]
        w = q[b + 3]
        o = 16 * i
        # L(a) @ b == a ⊗ b: the rows are the coefficients of (bx, by, bz, bw) in the product
        out[o + 0] = w
        out[o + 1] = -z
        out[o + 2] = y
        out[o + 3] = x
        out[o + 4] = z
        out[o + 5] = w
        out[o + 6] = -x
        out[o + 7] = y
        out[o + 8] = -y
        out[o + 9] = x
        out[o + 10] = w
        out[o + 11] = z
        out[o + 12] = -x
        out[o + 13] = -y
        out[o + 14] = -z
        out[o + 15] = w
        i += 1


@wp.kernel
def right_matrix_kernel(q: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        b = 4 * i
        x = q[b]
        y = q[b + 1]
        z = q[b + 2]
        w = q[b + 3]
        o = 16 * i
        # R(b) @ a == a ⊗ b: the rows are the coefficients of (ax, ay, az, aw) in the product
        out[o + 0] = w
        out[o + 1] = z
        out[o + 2] = -y
        out[o + 3] = x
        out[o + 4] = -z
        out[o + 5] = w
        out[o + 6] = x
        out[o + 7] = y
        out[o + 8] = y
        out[o + 9] = -x
        out[o + 10] = w
        out[o + 11] = z
        out[o + 12] = -x
        out[o + 13] = -y
        out[o + 14] = -z
        out[o + 15] = w
        i += 1


# ----------------------------------------------------------------------------------
# kernels: rotation


@wp.kernel
def rotate_kernel(q: FlatArray, v: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in(q, i)
        _put3(out, i, _nan3(bad, _turn(p, _get3(v, i))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def to_matrix_kernel(q: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in(q, i)
        r0, r1, r2 = _rotation_rows(p)
        b = 3 * i
        _put3(out, b + 0, _nan3(bad, r0))
        _put3(out, b + 1, _nan3(bad, r1))
        _put3(out, b + 2, _nan3(bad, r2))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def to_matrix4_kernel(q: FlatArray, trans: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                      flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in(q, i)
        r0, r1, r2 = _rotation_rows(p)
        t = _get3(trans, i)
        zero = wp.float64(0.0)
        b = 4 * i
        _put4(out, b + 0, _nan4(bad, wp.vec4d(r0[0], r0[1], r0[2], t[0])))
        _put4(out, b + 1, _nan4(bad, wp.vec4d(r1[0], r1[1], r1[2], t[1])))
        _put4(out, b + 2, _nan4(bad, wp.vec4d(r2[0], r2[1], r2[2], t[2])))
        _put4(out, b + 3, _nan4(bad, wp.vec4d(zero, zero, zero, wp.float64(1.0))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def from_matrix_kernel(mat: FlatArray, n: int, blk: int, tol: wp.float64, check: int, out: FlatArray,
                       flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        b = 3 * i
        c0 = _get3(mat, b)
        c1 = _get3(mat, b + 1)
        c2 = _get3(mat, b + 2)
        m00 = c0[0]
        m01 = c0[1]
        m02 = c0[2]
        m10 = c1[0]
        m11 = c1[1]
        m12 = c1[2]
        m20 = c2[0]
        m21 = c2[1]
        m22 = c2[2]
        zero = wp.float64(0.0)
        one = wp.float64(1.0)
        # non-finite: x - x is 0 for a finite x and NaN for inf or NaN (and a sum of zeros stays 0)
        nf = (m00 - m00) + (m01 - m01) + (m02 - m02) + (m10 - m10) + (m11 - m11)
        nf = nf + (m12 - m12) + (m20 - m20) + (m21 - m21) + (m22 - m22)
        nonfinite = not (nf == zero)
        # Shepperd / Markley: the largest of (trace, m00, m11, m22), replaced only on strictly greater
        trace = m00 + m11 + m22
        best = trace
        choice = int(0)
        choice = wp.where(m00 > best, 1, choice)
        best = wp.where(m00 > best, m00, best)
        choice = wp.where(m11 > best, 2, choice)
        best = wp.where(m11 > best, m11, best)
        choice = wp.where(m22 > best, 3, choice)
        arg = wp.where(
            choice == 0,
            one + trace,
            wp.where(choice == 1, one + m00 - m11 - m22, wp.where(choice == 2, one - m00 + m11 - m22, one - m00 - m11 + m22)),
        )
        s = wp.float64(2.0) * wp.sqrt(arg)
        quarter = s / wp.float64(4.0)
        a = (m21 - m12) / s
        c = (m02 - m20) / s
        e = (m10 - m01) / s
        f = (m01 + m10) / s
        g = (m02 + m20) / s
        h = (m12 + m21) / s
        x = wp.where(choice == 0, a, wp.where(choice == 1, quarter, wp.where(choice == 2, f, g)))
        y = wp.where(choice == 0, c, wp.where(choice == 1, f, wp.where(choice == 2, quarter, h)))
        z = wp.where(choice == 0, e, wp.where(choice == 1, g, wp.where(choice == 2, h, quarter)))
        w = wp.where(choice == 0, quarter, wp.where(choice == 1, a, wp.where(choice == 2, c, e)))
        p, unused = _unit4(wp.vec4d(x, y, z, w))
        p = wp.where(p[3] < zero, -p, p)
        _put4(out, i, _nan4(nonfinite, p))
        # check: non-finite, max |m^T m - I| > tol, det(m) <= 0
        g00 = m00 * m00 + m10 * m10 + m20 * m20 - one
        g11 = m01 * m01 + m11 * m11 + m21 * m21 - one
        g22 = m02 * m02 + m12 * m12 + m22 * m22 - one
        g01 = m00 * m01 + m10 * m11 + m20 * m21
        g02 = m00 * m02 + m10 * m12 + m20 * m22
        g12 = m01 * m02 + m11 * m12 + m21 * m22
        dev = wp.max(wp.max(wp.max(wp.abs(g00), wp.abs(g11)), wp.max(wp.abs(g22), wp.abs(g01))),
                     wp.max(wp.abs(g02), wp.abs(g12)))
        det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
        good = wp.where(dev <= tol, det > zero, False)
        bad = wp.where(nonfinite, True, not good)
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def from_axis_angle_kernel(axis: FlatArray, angle: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                           flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        u, bad_axis = _unit3(_get3(axis, i))
        theta = wp.float64(angle[i])
        bad = wp.where(bad_axis, True, not (theta - theta == wp.float64(0.0)))
        h = wp.float64(0.5) * theta
        sh = wp.sin(h)
        _put4(out, i, _nan4(bad, wp.vec4d(sh * u[0], sh * u[1], sh * u[2], wp.cos(h))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def to_axis_angle_kernel(q: FlatArray, n: int, blk: int, check: int, axis: FlatArray, angle: FlatArray,
                         flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in(q, i)
        zero = wp.float64(0.0)
        p = wp.where(p[3] < zero, -p, p)
        # |r| max-scaled (tiny angles keep their axis); the identity gets the fixed axis (1, 0, 0)
        mr = wp.max(wp.max(wp.abs(p[0]), wp.abs(p[1])), wp.abs(p[2]))
        is_zero = mr == zero
        mr1 = wp.where(is_zero, wp.float64(1.0), mr)
        ur = wp.vec3d(p[0] / mr1, p[1] / mr1, p[2] / mr1)
        nr = wp.sqrt(ur[0] * ur[0] + ur[1] * ur[1] + ur[2] * ur[2])
        ax = wp.vec3d(ur[0] / nr, ur[1] / nr, ur[2] / nr)
        ax = wp.where(is_zero, wp.vec3d(wp.float64(1.0), zero, zero), ax)
        _put3(axis, i, _nan3(bad, ax))
        ang = wp.float64(2.0) * wp.atan2(mr * nr, p[3])
        angle[i] = angle.dtype(wp.where(bad, wp.float64(wp.nan), ang))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def from_euler_kernel(angles: FlatArray, n: int, blk: int, ax0: int, ax1: int, ax2: int, extrinsic: int,
                      check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a = _get3(angles, i)
        bad = not ((a[0] - a[0]) + (a[1] - a[1]) + (a[2] - a[2]) == wp.float64(0.0))
        e0 = _elementary(ax0, a[0])
        e1 = _elementary(ax1, a[1])
        e2 = _elementary(ax2, a[2])
        ext = extrinsic != 0
        # extrinsic: q = e2 ⊗ (e1 ⊗ e0); intrinsic: q = (e0 ⊗ e1) ⊗ e2
        q1 = _hamilton(wp.where(ext, e1, e0), wp.where(ext, e0, e1))
        q = _hamilton(wp.where(ext, e2, q1), wp.where(ext, q1, e2))
        _put4(out, i, _nan4(bad, q))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def to_euler_kernel(q: FlatArray, n: int, blk: int, ai: int, aj: int, ak: int, eps: int, symmetric: int,
                    extrinsic: int, check: int, out: FlatArray, flag: FlagArray):
    """Bernardes & Viollet (2022), branch for branch ``quatpose.reference.to_euler``.

    ``ai, aj, ak``: the axes as the host prepared them (reversed for intrinsic
    sequences; ``ak`` = the remaining axis for proper Euler ones); ``eps`` = the
    parity of (ai, aj, ak), +1 or -1.  No normalization: the quaternion is only
    scaled by an exact power of two.
    """
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        v = _get4(q, i)
        m = _max_abs4(v)
        u = v * _pow2_scale(m)
        d = u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3]
        bad = _bad_norm2(d)
        zero = wp.float64(0.0)
        one = wp.float64(1.0)
        two = wp.float64(2.0)
        sgn = wp.where(eps < 0, -one, one)
        w = u[3]
        qi = _pick3(u, ai)
        qj = _pick3(u, aj)
        qk = sgn * _pick3(u, ak)
        sym = symmetric != 0
        a = wp.where(sym, w, w - qj)
        b = wp.where(sym, qi, qi + qk)
        c = wp.where(sym, qj, qj + w)
        dd = wp.where(sym, qk, qk - qi)
        middle = two * wp.atan2(wp.sqrt(c * c + dd * dd), wp.sqrt(a * a + b * b))
        middle = wp.where(sym, middle, middle - wp.float64(1.5707963267948966))
        half_sum = wp.atan2(b, a)
        half_diff = wp.atan2(dd, c)
        sign3 = wp.where(sym, one, sgn)
        first_angle = half_sum - half_diff
        third_angle = sign3 * (half_sum + half_diff)
        # exact gimbal lock only: c == d == 0 or a == b == 0
        lock0 = wp.where(c == zero, dd == zero, False)
        lock_pi = wp.where(a == zero, b == zero, False)
        locked = wp.where(lock0, True, lock_pi)
        ext = extrinsic != 0
        lock_angle = wp.where(lock0, two * half_sum, two * half_diff * wp.where(ext, -one, one))
        lock_angle = wp.where(ext, lock_angle, sign3 * lock_angle)
        out0 = wp.where(locked, lock_angle, wp.where(ext, first_angle, third_angle))
        out2 = wp.where(locked, zero, wp.where(ext, third_angle, first_angle))
        _put3(out, i, _nan3(bad, wp.vec3d(_wrap_pi(out0), middle, _wrap_pi(out2))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


# ----------------------------------------------------------------------------------
# kernels: rotation vectors, angles, canonical signs


@wp.kernel
def canonical_kernel(q: FlatArray, n: int, blk: int, out: FlatArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    while i < end:
        v = _get4(q, i)
        zero = wp.float64(0.0)
        # w < 0, or w == 0 and the first nonzero of (x, y, z) negative (SciPy's canonical form)
        neg = wp.where(v[3] < zero, True, wp.where(v[3] == zero, wp.where(v[0] < zero, True, wp.where(
            v[0] == zero, wp.where(v[1] < zero, True, wp.where(v[1] == zero, v[2] < zero, False)), False)), False))
        _put4(out, i, wp.where(neg, -v, v))
        i += 1


@wp.kernel
def to_rotvec_kernel(q: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad = _unit_in(q, i)
        zero = wp.float64(0.0)
        p = wp.where(p[3] < zero, -p, p)
        r = wp.vec3d(p[0], p[1], p[2])
        s = _length3(r)
        # θ/|r| with θ = 2 atan2(|r|, w); at |r| = 0 its limit 2/w (the identity: the zero vector)
        factor = wp.where(s == zero, wp.float64(2.0) / p[3], wp.float64(2.0) * wp.atan2(s, p[3]) / s)
        _put3(out, i, _nan3(bad, r * factor))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def from_rotvec_kernel(rotvec: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        v = _get3(rotvec, i)
        bad = not ((v[0] - v[0]) + (v[1] - v[1]) + (v[2] - v[2]) == wp.float64(0.0))
        half = wp.float64(0.5) * _length3(v)
        s = wp.float64(0.5) * _sinc(half)
        _put4(out, i, _nan4(bad, wp.vec4d(s * v[0], s * v[1], s * v[2], wp.cos(half))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def angle_between_kernel(a: FlatArray, b: FlatArray, n: int, blk: int, check: int, out: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad0 = _unit_in(a, i)
        r, bad1 = _unit_in(b, i)
        bad = wp.where(bad0, True, bad1)
        r = wp.where(_opposite(a, b, i, p, r), -r, r)
        # twice the angle between the 4-vectors, 2 atan2(|p - r|, |p + r|)
        ang = wp.float64(4.0) * wp.atan2(wp.length(p - r), wp.length(p + r))
        out[i] = out.dtype(wp.where(bad, wp.float64(wp.nan), ang))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


# ----------------------------------------------------------------------------------
# kernels: poses (q, p), T = [R(q) p; 0 1]


@wp.kernel
def pose_multiply_kernel(qa: FlatArray, pa: FlatArray, qb: FlatArray, pb: FlatArray, n: int, blk: int, check: int,
                         out_q: FlatArray, out_p: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, bad0 = _unit_in(qa, i)
        b, bad1 = _unit_in(qb, i)
        bad = wp.where(bad0, True, bad1)
        _put4(out_q, i, _nan4(bad, _hamilton(a, b)))
        _put3(out_p, i, _nan3(bad, _turn(a, _get3(pb, i)) + _get3(pa, i)))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def pose_inverse_kernel(q: FlatArray, p: FlatArray, n: int, blk: int, check: int, out_q: FlatArray,
                        out_p: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, bad = _unit_in(q, i)
        c = _conj4(a)
        _put4(out_q, i, _nan4(bad, c))
        _put3(out_p, i, _nan3(bad, -_turn(c, _get3(p, i))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def relative_pose_kernel(qa: FlatArray, pa: FlatArray, qb: FlatArray, pb: FlatArray, n: int, blk: int, check: int,
                         out_q: FlatArray, out_p: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, bad0 = _unit_in(qa, i)
        b, bad1 = _unit_in(qb, i)
        bad = wp.where(bad0, True, bad1)
        c = _conj4(a)
        _put4(out_q, i, _nan4(bad, _hamilton(c, b)))
        _put3(out_p, i, _nan3(bad, _turn(c, _get3(pb, i) - _get3(pa, i))))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def transform_points_kernel(q: FlatArray, p: FlatArray, x: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                            flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, bad = _unit_in(q, i)
        _put3(out, i, _nan3(bad, _turn(a, _get3(x, i)) + _get3(p, i)))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def to_dual_quaternion_kernel(q: FlatArray, p: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                              flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, bad = _unit_in(q, i)
        t = _get3(p, i)
        half = wp.float64(0.5)
        # r = q̂, d = ½ (p, 0) ⊗ q̂
        d = _hamilton(wp.vec4d(half * t[0], half * t[1], half * t[2], wp.float64(0.0)), a)
        _put4(out, 2 * i, _nan4(bad, a))
        _put4(out, 2 * i + 1, _nan4(bad, d))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def from_dual_quaternion_kernel(dq: FlatArray, n: int, blk: int, check: int, out_q: FlatArray, out_p: FlatArray,
                                flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        m, u, uu = _scaled4(_get4(dq, 2 * i))
        bad = _bad_norm2(uu)
        nu = wp.sqrt(uu)
        # p = 2 vec(d ⊗ conj(r)) / |r|² = 2 vec(d ⊗ conj(u)) / (m u·u) with u = r / max|r_i|
        e = _hamilton(_get4(dq, 2 * i + 1), _conj4(u))
        k = wp.float64(2.0) / (m * uu)
        _put4(out_q, i, _nan4(bad, wp.vec4d(u[0] / nu, u[1] / nu, u[2] / nu, u[3] / nu)))
        _put3(out_p, i, _nan3(bad, wp.vec3d(e[0] * k, e[1] * k, e[2] * k)))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


# ----------------------------------------------------------------------------------
# kernels: interpolation


@wp.kernel
def nlerp_kernel(q0: FlatArray, q1: FlatArray, t: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                 flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p, bad0 = _unit_in(q0, i)
        r, bad1 = _unit_in(q1, i)
        bad = wp.where(bad0, True, bad1)
        r = wp.where(_opposite(q0, q1, i, p, r), -r, r)
        ti = wp.float64(t[i])
        s = wp.float64(1.0) - ti
        c, unused = _unit4(wp.vec4d(s * p[0] + ti * r[0], s * p[1] + ti * r[1], s * p[2] + ti * r[2], s * p[3] + ti * r[3]))
        _put4(out, i, _nan4(bad, c))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def slerp_kernel(q0: FlatArray, q1: FlatArray, t: FlatArray, n: int, blk: int, check: int, out: FlatArray,
                 flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        p64, bad0 = _unit_in_fast(q0, i)
        r64, bad1 = _unit_in_fast(q1, i)
        bad = wp.where(bad0, True, bad1)
        # from here on in the input dtype (float32 SIMD on the CPU), scalars only
        p0 = out.dtype(p64[0])
        p1 = out.dtype(p64[1])
        p2 = out.dtype(p64[2])
        p3 = out.dtype(p64[3])
        r0 = out.dtype(r64[0])
        r1 = out.dtype(r64[1])
        r2 = out.dtype(r64[2])
        r3 = out.dtype(r64[3])
        sign = wp.where(_opposite(q0, q1, i, p64, r64), out.dtype(-1.0), out.dtype(1.0))
        r0 = sign * r0
        r1 = sign * r1
        r2 = sign * r2
        r3 = sign * r3
        phi = _slerp_angle(p0, p1, p2, p3, r0, r1, r2, r3)
        sinc_phi = _sinc_reduced(phi)  # phi <= pi/2: no reduction needed (and k = 0 for t phi = phi)
        inv = type(phi)(1.0) / (phi * sinc_phi)
        ti = t[i]
        w0 = _slerp_weight(type(ti)(1.0) - ti, phi, sinc_phi, inv)
        w1 = _slerp_weight(ti, phi, sinc_phi, inv)
        nan = out.dtype(wp.nan)
        b = 4 * i
        out[b] = wp.where(bad, nan, w0 * p0 + w1 * r0)
        out[b + 1] = wp.where(bad, nan, w0 * p1 + w1 * r1)
        out[b + 2] = wp.where(bad, nan, w0 * p2 + w1 * r2)
        out[b + 3] = wp.where(bad, nan, w0 * p3 + w1 * r3)
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def slerp_grid_kernel(q0: FlatArray, q1: FlatArray, t: FlatArray, n: int, m: int, mblocks: int, blk: int,
                      check: int, out: FlatArray, flag: FlagArray):
    """out[pair, j] = slerp(q0[pair], q1[pair], t[j]); thread tid: pair tid / mblocks, one block of times."""
    tid = wp.max(wp.tid(), 0)
    pair = tid / mblocks
    j = wp.max((tid - pair * mblocks) * blk, 0)
    end = wp.min(j + blk, m)
    p64, bad0 = _unit_in_fast(q0, pair)
    r64, bad1 = _unit_in_fast(q1, pair)
    bad = wp.where(bad0, True, bad1)
    p0 = out.dtype(p64[0])
    p1 = out.dtype(p64[1])
    p2 = out.dtype(p64[2])
    p3 = out.dtype(p64[3])
    r0 = out.dtype(r64[0])
    r1 = out.dtype(r64[1])
    r2 = out.dtype(r64[2])
    r3 = out.dtype(r64[3])
    sign = wp.where(_opposite(q0, q1, pair, p64, r64), out.dtype(-1.0), out.dtype(1.0))
    r0 = sign * r0
    r1 = sign * r1
    r2 = sign * r2
    r3 = sign * r3
    phi = _slerp_angle(p0, p1, p2, p3, r0, r1, r2, r3)
    sinc_phi = _sinc_reduced(phi)
    inv = type(phi)(1.0) / (phi * sinc_phi)
    nan = out.dtype(wp.nan)
    base = wp.max(pair * m, 0)
    while j < end:
        tj = t[j]
        w0 = _slerp_weight(type(tj)(1.0) - tj, phi, sinc_phi, inv)
        w1 = _slerp_weight(tj, phi, sinc_phi, inv)
        b = 4 * (base + j)
        out[b] = wp.where(bad, nan, w0 * p0 + w1 * r0)
        out[b + 1] = wp.where(bad, nan, w0 * p1 + w1 * r1)
        out[b + 2] = wp.where(bad, nan, w0 * p2 + w1 * r2)
        out[b + 3] = wp.where(bad, nan, w0 * p3 + w1 * r3)
        j += 1
    if check != 0:
        if bad:
            wp.atomic_min(flag, 0, pair)


@wp.func
def _screw_setup(qa: FlatArray, pa: FlatArray, qb: FlatArray, pb: FlatArray, i: int):
    """The screw parameters of T_a⁻¹ T_b (``quatpose.reference._screw_setup``): the units a, b (b on a's
    hemisphere), the axis u (0 at the identity), the half angle h in [0, pi/2], pd = R(a)ᵀ (pb - pa), bad."""
    a, bad0 = _unit_in(qa, i)
    b, bad1 = _unit_in(qb, i)
    b = wp.where(_opposite(qa, qb, i, a, b), -b, b)
    d = _hamilton(_conj4(a), b)
    v = wp.vec3d(d[0], d[1], d[2])
    s = _length3(v)
    u = v / wp.where(s == wp.float64(0.0), wp.float64(1.0), s)
    pd = _turn(_conj4(a), _get3(pb, i) - _get3(pa, i))
    return a, b, u, wp.atan2(s, d[3]), pd, wp.where(bad0, True, bad1)


@wp.func
def _screw_at(a: wp.vec4d, pa: wp.vec3d, b: wp.vec4d, pb: wp.vec3d, u: wp.vec3d, h: wp.float64, pd: wp.vec3d,
              t: wp.float64):
    """ScLERP at t (``quatpose.reference._screw_at``): q = a ⊗ (sin(th) u, cos(th)) and
    p = pa + t (pb - pa) + R(a) ((k cos β - t) p⊥ + k sin β u × p⊥), k = t sinc(th) / sinc(h),
    β = (t - 1) h; t = 1: (b, pb)."""
    k = t * _sinc(t * h) / _sinc(h)
    beta = (t - wp.float64(1.0)) * h
    perp = pd - u * wp.dot(u, pd)
    bend = perp * (k * wp.cos(beta) - t) + _cross(u, perp) * (k * wp.sin(beta))
    sh = wp.sin(t * h)
    q = _hamilton(a, wp.vec4d(sh * u[0], sh * u[1], sh * u[2], wp.cos(t * h)))
    p = pa + (pb - pa) * t + _turn(a, bend)
    end = t == wp.float64(1.0)
    return wp.where(end, b, q), wp.where(end, pb, p)


@wp.kernel
def sclerp_kernel(qa: FlatArray, pa: FlatArray, qb: FlatArray, pb: FlatArray, t: FlatArray, n: int, blk: int,
                  check: int, out_q: FlatArray, out_p: FlatArray, flag: FlagArray):
    i = wp.max(wp.tid() * blk, 0)
    end = wp.min(i + blk, n)
    first = int(BIG)
    while i < end:
        a, b, u, h, pd, bad = _screw_setup(qa, pa, qb, pb, i)
        q, p = _screw_at(a, _get3(pa, i), b, _get3(pb, i), u, h, pd, wp.float64(t[i]))
        _put4(out_q, i, _nan4(bad, q))
        _put3(out_p, i, _nan3(bad, p))
        first = wp.min(first, wp.where(bad, i, BIG))
        i += 1
    if check != 0:
        if first < BIG:
            wp.atomic_min(flag, 0, first)


@wp.kernel
def sclerp_grid_kernel(qa: FlatArray, pa: FlatArray, qb: FlatArray, pb: FlatArray, t: FlatArray, n: int, m: int,
                       mblocks: int, blk: int, check: int, out_q: FlatArray, out_p: FlatArray, flag: FlagArray):
    """out[pair, j] = sclerp(pair's poses, t[j]); thread tid: pair tid / mblocks, one block of times (the
    pair's screw parameters once per thread)."""
    tid = wp.max(wp.tid(), 0)
    pair = tid / mblocks
    j = wp.max((tid - pair * mblocks) * blk, 0)
    end = wp.min(j + blk, m)
    a, b, u, h, pd, bad = _screw_setup(qa, pa, qb, pb, pair)
    p0 = _get3(pa, pair)
    p1 = _get3(pb, pair)
    base = wp.max(pair * m, 0)
    while j < end:
        q, p = _screw_at(a, p0, b, p1, u, h, pd, wp.float64(t[j]))
        _put4(out_q, base + j, _nan4(bad, q))
        _put3(out_p, base + j, _nan3(bad, p))
        j += 1
    if check != 0:
        if bad:
            wp.atomic_min(flag, 0, pair)


# ----------------------------------------------------------------------------------
# float32 and float64 instances, registered at import (one module load serves both)

KERNELS = {
    "multiply": multiply_kernel,
    "conjugate": conjugate_kernel,
    "inverse": inverse_kernel,
    "norm": norm_kernel,
    "normalize": normalize_kernel,
    "left_matrix": left_matrix_kernel,
    "right_matrix": right_matrix_kernel,
    "rotate": rotate_kernel,
    "to_matrix": to_matrix_kernel,
    "to_matrix4": to_matrix4_kernel,
    "from_matrix": from_matrix_kernel,
    "from_axis_angle": from_axis_angle_kernel,
    "to_axis_angle": to_axis_angle_kernel,
    "from_euler": from_euler_kernel,
    "to_euler": to_euler_kernel,
    "nlerp": nlerp_kernel,
    "slerp": slerp_kernel,
    "slerp_grid": slerp_grid_kernel,
    "canonical": canonical_kernel,
    "to_rotvec": to_rotvec_kernel,
    "from_rotvec": from_rotvec_kernel,
    "angle_between": angle_between_kernel,
    "pose_multiply": pose_multiply_kernel,
    "pose_inverse": pose_inverse_kernel,
    "relative_pose": relative_pose_kernel,
    "transform_points": transform_points_kernel,
    "to_dual_quaternion": to_dual_quaternion_kernel,
    "from_dual_quaternion": from_dual_quaternion_kernel,
    "sclerp": sclerp_kernel,
    "sclerp_grid": sclerp_grid_kernel,
}
"""Op name (as in ``quatpose._backends._table.OPS``) -> generic kernel."""


def _instantiate(kernel, scalar):
    """Register the overload of ``kernel`` with every ``wp.array(dtype=wp.Float)`` made ``scalar``."""
    types = []
    for arg in kernel.adj.args:
        t = arg.type
        if isinstance(t, wp.array) and t.dtype is wp.Float:
            t = wp.array(dtype=scalar)
        types.append(t)
    return wp.overload(kernel, types)


INSTANCES = {
    (name, scalar): _instantiate(kernel, scalar)
    for name, kernel in KERNELS.items()
    for scalar in (wp.float32, wp.float64)
}
"""(op name, ``wp.float32`` | ``wp.float64``) -> the concrete kernel to launch."""
