"""Dr.Jit traced kernels of quatpose: the formulas of docs/math.md written once over a Float type.

Every function here takes and returns Dr.Jit arrays (structure of arrays: a
quaternion is a tuple ``(x, y, z, w)`` of arrays, a vector ``(x, y, z)``, a
3x3 matrix a row-major tuple of 9) of one type ``Float``: ``drjit.llvm.Float``,
``drjit.llvm.Float64``, ``drjit.cuda.Float`` or ``drjit.cuda.Float64``.  Nothing
is evaluated here; the host wrapper (``quatpose._backends.drjit``) traces these
functions, then evaluates outputs and the bad-index flag together, so that
each op is one fused kernel (loads, math, stores and the check).

Rules that keep the kernels cached, portable and exact:

* Per-call values (tolerances, sizes) enter as arrays (``dr.opaque``; the grid's
  sizes are made so here), never as Python numbers, which would become literals
  and change the trace.  The Python floats below are true constants of the math
  (pi, polynomial coefficients, range limits).  Structural choices (dtype, Euler
  sequence) are Python values and give one kernel each.
* Branches are ``dr.select`` (both sides computed, one kept: a NaN in the
  discarded side is harmless), except the rare paths (extreme norms, tiny
  operands of multiply and rotate, nearly orthogonal slerp pairs, extrapolated
  t), each a ``dr.if_stmt``: on LLVM a real branch that SIMD packets of ordinary
  inputs skip.
* ``dr.maximum``/``dr.minimum`` (and so ``dr.atan``, ``dr.atan2``,
  ``dr.clip``, ``dr.safe_sqrt``) are not used: on the LLVM backend they lower
  to ``llvm.maximum``/``llvm.minimum``, which the x86 code generator of
  LLVM 15 (Debian 12's libLLVM) cannot select ("LLVM ERROR: Cannot select:
  fmaximum"), aborting the process.  :func:`atan2` and :func:`atan_ratio`
  replace Dr.Jit's (about 1 ulp; Dr.Jit's own float32 atan2 is 12 ulp).
* Dr.Jit's LLVM kernels run with FTZ/DAZ (its thread pool sets MXCSR), so a
  subnormal operand reads as zero in every float instruction; see
  :func:`prescale` for how normalization, multiply and rotate still handle them.
* Data movement uses packet gathers/scatters (``dr.gather(ArrayXf, buf, i,
  shape=(K, n))``): on LLVM they become aligned vector loads/stores plus an
  in-register transpose, several times faster than K hardware gathers.
"""
from __future__ import annotations

import importlib
import math

import drjit as dr
import numpy as np

from quatpose._backends._table import euler_axes

QUARTER_PI = math.pi / 4
TAN_PI_8 = math.sqrt(2.0) - 1.0

# atan(r) = r + r * z * P(z), z = r*r, |r| <= tan(pi/8).  Least-squares fits (weighted for
# relative error) of (atan(r) - r) / r**3 as a polynomial in z, against its series summed in
# long double; max error on |r| <= tan(pi/8): 0.81 ulp (float64, degree 9), 0.61 ulp (float32,
# degree 4), measured in long double.
_ATAN_P64 = (
    -0.33333333333330045, 0.19999999999070694, -0.14285714194102675, 0.11111106616229743,
    -0.09090781718309725, 0.07690060435328089, -0.06641066064917116, 0.05692306210996221,
    -0.04358554406335347, 0.021254558765633896,
)
_ATAN_P32 = (-0.3333331346511841, 0.19998441636562347, -0.1424306482076645, 0.10590773075819016,
             -0.060713041573762894)


# --------------------------------------------------------------------------- types


def is_double(Float) -> bool:
    return dr.type_v(Float) == dr.VarType.Float64


def module_of(Type):
    """``drjit.llvm`` or ``drjit.cuda``: the module of ``Type``'s backend (for its other types)."""
    return importlib.import_module(Type.__module__)


def packet_type(Float):
    """ArrayXf or ArrayXf64 of ``Float``'s backend: the type of packet gathers and scatters."""
    mod = module_of(Float)
    return mod.ArrayXf64 if is_double(Float) else mod.ArrayXf


# --------------------------------------------------------------------------- memory


def load(Float, buf, idx, width: int) -> tuple:
    """Components ``buf[idx*width + k]``, k < width, of a flat array (one packet gather)."""
    packet = dr.gather(packet_type(Float), buf, idx, shape=(width, dr.width(idx)))
    return tuple(packet[k] for k in range(width))


def store(Float, buf, idx, comps) -> None:
    """``buf[idx*len(comps) + k] = comps[k]`` (one packet scatter)."""
    dr.scatter(buf, packet_type(Float)([Float(c) for c in comps]), idx)


NO_FLAG = 0xFFFFFFFF  # the flag's value while no lane is bad


def bad_flag(UInt32):
    """The one-element flag of :func:`report_bad`, :data:`NO_FLAG` until a bad lane lowers it."""
    return dr.opaque(UInt32, NO_FLAG, 1)


def report_bad(flag, idx, bad) -> None:
    """``flag[0] = min(flag[0], idx)`` where ``bad``: atomics run only for bad lanes."""
    dr.scatter_reduce(dr.ReduceOp.Min, flag, idx, 0, active=bad)


# --------------------------------------------------------------------------- scalar helpers


def finite(*comps):
    mask = dr.isfinite(comps[0])
    for c in comps[1:]:
        mask = mask & dr.isfinite(c)
    return mask


def dot(a, b):
    acc = a[0] * b[0]
    for x, y in zip(a[1:], b[1:]):
        acc = acc + x * y
    return acc


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _poly(z, coefs):
    acc = coefs[-1]
    for c in coefs[-2::-1]:
        acc = dr.fma(acc, z, c)
    return acc


def _atan_first_octant(num, den):
    """(big, a) with atan(num/den) = (π/4 if big else 0) + a, |a| <= π/8, for 0 <= num <~ den.

    Above tan(π/8) it uses atan(r) = π/4 + atan((num-den)/(num+den)), so the odd polynomial
    only sees |r| <= tan(π/8); one division either way; 0 when num == den == 0.
    """
    big = num > TAN_PI_8 * den
    r = dr.select(big, num - den, num) / dr.select(big, num + den, den)
    r = dr.select(den == 0, 0.0, r)
    z = r * r
    coefs = _ATAN_P64 if is_double(type(r)) else _ATAN_P32
    return big, dr.fma(r * z, _poly(z, coefs), r)


def atan2_parts(y, x):
    """atan2(y, x) as (k, r) with value k π/4 + r: k a whole number in [-4, 4], |r| <= π/8.

    C's signed-zero results (atan2(±0, +0) = ±0, atan2(±0, -0) = ±π); NaN in gives NaN out.
    r carries all of the rounding, so angles that are added, doubled or wrapped stay in
    this form and are rounded once by :func:`angle_of_parts`: rounding two atan2 results near π and
    then their sum (to_euler's first and third angles) costs up to 2 ulp(π) = 4.8e-7 in
    float32; the parts lose only the last rounding (measured float32 errors against the
    float64 reference: to_euler 5.7e-7 -> 3.0e-7, to_axis_angle 3.2e-7 -> 2.8e-7).
    """
    ax = dr.abs(x)
    ay = dr.abs(y)
    swap = ay > ax
    big, a = _atan_first_octant(dr.select(swap, ax, ay), dr.select(swap, ay, ax))
    k = dr.select(big, 1.0, 0.0)
    k, a = dr.select(swap, 2.0 - k, k), dr.select(swap, -a, a)  # π/2 - atan(|x|/|y|)
    neg_x = dr.copysign(1.0, x) < 0  # sign bit: -0.0 counts as negative
    k, a = dr.select(neg_x, 4.0 - k, k), dr.select(neg_x, -a, a)  # π - atan2(y, |x|)
    neg_y = dr.copysign(1.0, y) < 0
    return dr.select(neg_y, -k, k), dr.select(neg_y, -a, a)


# π/4 as hi + lo per precision (hi the nearest float32 / float64; lo the rest, rounded)
_QUARTER_PI_PARTS = {False: (float(np.float32(QUARTER_PI)), float(np.float32(QUARTER_PI - float(np.float32(QUARTER_PI))))),
                     True: (QUARTER_PI, 3.061616997868383e-17)}


def angle_of_parts(k, r):
    """k π/4 + r rounded once (k whole, |k| <= 8: k π/4 is exact to twice the precision)."""
    hi, lo = _QUARTER_PI_PARTS[is_double(type(r))]
    return dr.fma(k, hi, dr.fma(k, lo, r))


def atan2(y, x):
    """atan2(y, x) in [-π, π] within ~1 ulp (see :func:`atan2_parts`)."""
    return angle_of_parts(*atan2_parts(y, x))


def atan_ratio(num, den):
    """atan(num/den) for 0 <= num <~ den (a first-octant angle, as the half angle of slerp).

    The first octant of ``atan2`` without its sign and octant handling: one division,
    with the same reduction and polynomial.  num slightly above den (rounding) is fine.
    """
    big, a = _atan_first_octant(num, den)
    return dr.select(big, a + QUARTER_PI, a)


# --------------------------------------------------------------------------- normalization
#
# Dr.Jit's LLVM kernels run on nanothread workers with FTZ and DAZ set in MXCSR: every
# subnormal operand of a float instruction reads as zero (1e-40 * 3.0 == 0, 1e-40 > 0 is
# false).  Only integer and bitwise instructions see subnormals.  So the scaling step of the
# robust normalization is done on the bit patterns: ``prescale`` multiplies a whole vector
# by an exact power of two that brings its largest component into [1, 2) (subnormal
# components are converted through their integer mantissa), after which all float
# arithmetic sees normal numbers.  The scaling is exact, so u = c/m, and everything after
# it, rounds exactly as the unscaled NumPy reference does.

# Per precision: (abs mask, mantissa bits, 2*bias, smallest normal bits, inf bits,
# largest biased exponent for which 2^-(mantissa+bias-1) * s is normal).
_BITS32 = (0x7FFFFFFF, 23, 254, 0x00800000, 0x7F800000, 104)
_BITS64 = (0x7FFFFFFFFFFFFFFF, 52, 2046, 0x0010000000000000, 0x7FF0000000000000, 971)


def prescale(comps):
    """(c * s, zero, nonfinite, s, 1/s) for a vector c, exact for subnormals too.

    s is a power of two with max|c| s in [1, 2) (clamped so that s and 1/s are normal:
    then max|c| s in [2^-mant, 4)); zero: every component is ±0; nonfinite: some
    component is inf or NaN.  Both masks come from integer compares (DAZ-proof).
    """
    Float = type(comps[0])
    mod = module_of(Float)
    UInt = mod.UInt64 if is_double(Float) else mod.UInt32
    absmask, mant, top, min_normal, inf_bits, cmax = _BITS64 if is_double(Float) else _BITS32
    mags = [dr.reinterpret_array(UInt, c) & absmask for c in comps]
    mb = mags[0]
    for a in mags[1:]:
        mb = dr.select(a > mb, a, mb)
    e = mb >> mant  # biased exponent of max|c| (0: zero or subnormal)
    e = dr.select(e < 1, UInt(1), dr.select(e > top - 1, UInt(top - 1), e))
    scale = dr.reinterpret_array(Float, (top - e) << mant)  # 2^(bias - e)
    inv_scale = dr.reinterpret_array(Float, e << mant)  # 2^(e - bias)
    # A subnormal component has value a * 2^-(mant + bias - 1): times s that is a * sub.
    sub_bits = dr.select(e <= cmax, (cmax + 1 - e) << mant, UInt(0))
    sub = dr.reinterpret_array(Float, sub_bits)
    out = tuple(dr.select(a < min_normal, dr.copysign(Float(a) * sub, c), c * scale)
                for c, a in zip(comps, mags))
    return out, mb == 0, mb >= inf_bits, scale, inv_scale


def inv_sqrt(x):
    """1/sqrt(x) for x in [2^-46, 16] (the squared norms of prescaled vectors).

    LLVM: dr.rsqrt (rsqrt14 + Newton steps, ~1 ulp, no division); elsewhere an IEEE
    sqrt and division (CUDA's rsqrt is an approximation).
    """
    if dr.backend_v(x) == dr.JitBackend.LLVM:
        return dr.rsqrt(x)
    return 1.0 / dr.sqrt(x)


# |c|² range in which c * rsqrt(c·c) needs no scaling: squares neither overflow nor lose
# anything that matters (a component below 2^-126 is < 2^-76 of |c| there).
_FAST_RANGE = {False: (2.0 ** -100, 2.0 ** 100), True: (2.0 ** -1000, 2.0 ** 1000)}


def _below_fast_range(c):
    """|c|² below the fast range: zero, subnormal-only or tiny vectors (NaN compares false)."""
    return dot(c, c) < _FAST_RANGE[is_double(type(c[0]))][0]


def normalize_robust(comps):
    """(unit vector, bad): c/|c| for a vector of any length; bad: zero or non-finite.

    Fast path (all but extreme inputs): c * rsqrt(c·c), when c·c is in a range where
    nothing overflows or underflows.  Otherwise (|c| beyond ~1e15 or below ~1e-15 in
    float32, 1e150 / 1e-150 in float64, or a zero / non-finite c) the rare path
    normalizes the exactly prescaled c' = c s instead (``prescale``: it plays the role
    of docs/math.md's u = c / max|c| and handles subnormals and the checks).  The rare path
    is a ``dr.if_stmt``: on LLVM a real branch that a SIMD packet of valid, moderate
    inputs skips.  The values of bad elements are unspecified (use ``nan_where``).
    """
    Float = type(comps[0])
    lo, hi = _FAST_RANGE[is_double(Float)]
    d = dot(comps, comps)
    extreme = ~((d >= lo) & (d <= hi))  # NaN, inf and 0 land here too
    r = inv_sqrt(d)
    fast = tuple(c * r for c in comps)
    n = len(comps)

    def rare(*args):
        c, zero, nonfinite, _, _ = prescale(args[:n])
        rr = inv_sqrt(dot(c, c))
        return tuple(x * rr for x in c) + (zero | nonfinite,)

    def regular(*args):
        return tuple(args[n:]) + (extreme & ~extreme,)

    out = dr.if_stmt(tuple(comps) + fast, extreme, rare, regular)
    return tuple(out[:n]), out[n]


def norm(q):
    """|q| = sqrt(c'·c') / s: 0 for zero, NaN if a component is NaN, else inf if one is infinite."""
    c, zero, _, _, inv_scale = prescale(q)
    n = dr.select(zero, 0.0, dr.sqrt(dot(c, c)) * inv_scale)
    any_inf = dr.isinf(q[0]) | dr.isinf(q[1]) | dr.isinf(q[2]) | dr.isinf(q[3])
    any_nan = dr.isnan(q[0]) | dr.isnan(q[1]) | dr.isnan(q[2]) | dr.isnan(q[3])
    n = dr.select(any_inf, math.inf, n)
    return dr.select(any_nan, math.nan, n)


def nan_where(bad, comps):
    """Every component NaN where ``bad`` (the check=False contract), the rest untouched."""
    return tuple(dr.select(bad, math.nan, c) for c in comps)


# --------------------------------------------------------------------------- algebra


def multiply(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def multiply_rounded(a, b):
    """a b with each output rounded once from float64 for float32 input (error <= 0.5 ulp of
    each output, like the reference), instead of float32 arithmetic whose cancellation errors
    are ulps of the largest product.

    Tiny factors (|a|² or |b|² below the fast range: subnormal-only, or small enough for
    flushed subnormal components to matter) take a ``dr.if_stmt`` rare path that multiplies
    the exactly prescaled a' = a s_a and b' = b s_b and scales the product back by
    1/(s_a s_b) (``_unscale_product``), because under DAZ the plain product reads their
    subnormal components as 0.
    """
    Float = type(a[0])
    F64 = Float if is_double(Float) else module_of(Float).Float64

    def rounded(x, y, inv_scales=None):
        out = multiply(tuple(F64(c) for c in x), tuple(F64(c) for c in y))
        if inv_scales is not None:
            out = _unscale_product(out, *(F64(s) for s in inv_scales))
        return tuple(Float(c) for c in out)

    def exact(*args):
        (ca, _, _, _, inv_a), (cb, _, _, _, inv_b) = prescale(args[:4]), prescale(args[4:8])
        return rounded(ca, cb, (inv_a, inv_b))

    def regular(*args):
        return tuple(args[8:])

    return dr.if_stmt(tuple(a) + tuple(b) + rounded(a, b), _below_fast_range(a) | _below_fast_range(b),
                      exact, regular)


def _unscale_product(p, inv_a, inv_b):
    """p inv_a inv_b for powers of two, with no intermediate overflow or underflow that the
    result does not have: a mixed pair (one >= 1, one < 1) multiplies to a normal number first;
    otherwise both steps move p the same way, so an intermediate over/underflow is the result's."""
    mixed = (inv_a >= 1.0) ^ (inv_b >= 1.0)
    return tuple(dr.select(mixed, c * (inv_a * inv_b), (c * inv_a) * inv_b) for c in p)


def conjugate(q):
    return (-q[0], -q[1], -q[2], q[3])


def inverse(q):
    """(conj(q)/|q|², bad) computed as (conj(c') / (c'·c')) s on the prescaled c' = q s.

    Scaling last keeps a zero component zero when the result overflows (tiny q)."""
    c, zero, nonfinite, scale, _ = prescale(q)
    k = 1.0 / dot(c, c)
    return (-(c[0] * k) * scale, -(c[1] * k) * scale, -(c[2] * k) * scale, (c[3] * k) * scale), zero | nonfinite


def left_matrix(q):
    """Row-major 4x4 L(a) with L(a) @ b == multiply(a, b)."""
    x, y, z, w = q
    return (
        w, -z, y, x,
        z, w, -x, y,
        -y, x, w, z,
        -x, -y, -z, w,
    )


def right_matrix(q):
    """Row-major 4x4 R(b) with R(b) @ a == multiply(a, b)."""
    x, y, z, w = q
    return (
        w, z, -y, x,
        -z, w, x, y,
        y, -x, w, z,
        -x, -y, -z, w,
    )


# --------------------------------------------------------------------------- rotation


def rotation_form(q):
    """(c, h, bad): c = λ q for some λ > 0 and h = 1/(c·c); bad: zero or non-finite.

    docs/math.md's matrix of q̂ is h times the homogeneous form in c (:func:`matrix_of`), so
    q̂ itself is never rounded.  c is q where |q|² is in the fast range (see
    :func:`normalize_robust`), else the exactly prescaled q, in a ``dr.if_stmt`` rare path.
    """
    lo, hi = _FAST_RANGE[is_double(type(q[0]))]
    d = dot(q, q)
    extreme = ~((d >= lo) & (d <= hi))  # NaN, inf and 0 land here too

    def rare(*args):
        c, zero, nonfinite, _, _ = prescale(args[:4])
        return tuple(c) + (1.0 / dot(c, c), zero | nonfinite)

    def regular(*args):
        return tuple(args[:5]) + (extreme & ~extreme,)

    out = dr.if_stmt(tuple(q) + (1.0 / d,), extreme, rare, regular)
    return out[:4], out[4], out[5]


def matrix_of(c, h):
    """Row-major 3x3 rotation matrix of c/|c| from c and h = 1/(c·c) (:func:`rotation_form`).

    docs/math.md's form: the diagonal h((w²+x²) − (y²+z²)), the rest 2h(xy − zw), ...  float32
    error against the float64 reference 2.5e-7, where 1 − 2(y²+z²) of the rounded q̂ gave 6.5e-7.
    """
    x, y, z, w = c
    s = 2.0 * h
    xx, yy, zz = x * x, y * y, z * z
    return (
        h * (dr.fma(w, w, xx) - dr.fma(y, y, zz)), s * dr.fma(x, y, -(z * w)), s * dr.fma(x, z, y * w),
        s * dr.fma(x, y, z * w), h * (dr.fma(w, w, yy) - dr.fma(x, x, zz)), s * dr.fma(y, z, -(x * w)),
        s * dr.fma(x, z, -(y * w)), s * dr.fma(y, z, x * w), h * (dr.fma(w, w, zz) - dr.fma(x, x, yy)),
    )


def rotate(q, v):
    """(v', bad): R(q̂) v with the matrix of :func:`matrix_of` (docs/math.md).

    float32 error relative to |v| 2.7e-7, where v + w t + r × t with t = 2 (r × v) of the
    rounded q̂ gave 6.1e-7.  Rotation is linear, so a tiny v (|v|² below the fast range, where
    DAZ would read its subnormal components as 0) is rotated as the exactly prescaled v s and
    scaled back by 1/s.
    """
    c, h, bad = rotation_form(q)
    m = matrix_of(c, h)

    def applied(rows, vec):
        return tuple(dr.fma(rows[3 * i + 2], vec[2], dr.fma(rows[3 * i + 1], vec[1], rows[3 * i] * vec[0]))
                     for i in range(3))

    def exact(*args):
        c, _, _, _, inv_scale = prescale(args[9:12])
        return tuple(x * inv_scale for x in applied(args[:9], c))

    def regular(*args):
        return tuple(args[12:])

    out = dr.if_stmt(m + tuple(v) + applied(m, v), _below_fast_range(v), exact, regular)
    return out, bad


def to_matrix(q):
    c, h, bad = rotation_form(q)
    return matrix_of(c, h), bad


def to_matrix4(q, t):
    """Row-major 4x4 [[R, t], [0, 0, 0, 1]]."""
    r, bad = to_matrix(q)
    zero = dr.zeros(type(q[0]), dr.width(q[0]))
    one = zero + 1.0
    return (
        r[0], r[1], r[2], t[0],
        r[3], r[4], r[5], t[1],
        r[6], r[7], r[8], t[2],
        zero, zero, zero, one,
    ), bad


def from_matrix(m, tol):
    """(unit q with w >= 0, bad, nonfinite), Shepperd's method; ``tol`` is a (size-1) array.

    bad (the check): non-finite entry, max |mᵀm − I| > tol, or det(m) <= 0.  Only the
    non-finite ones come out NaN without the check.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tr = m00 + m11 + m22
    # Largest of (trace, m00, m11, m22), scanned in that order, replaced only when strictly greater.
    c1 = m00 > tr
    best = dr.select(c1, m00, tr)
    c2 = m11 > best
    best = dr.select(c2, m11, best)
    c3 = m22 > best
    case3 = c3
    case2 = c2 & ~c3
    case1 = c1 & ~c2 & ~c3
    arg = dr.select(case3, 1.0 - m00 - m11 + m22,
                    dr.select(case2, 1.0 - m00 + m11 - m22,
                              dr.select(case1, 1.0 + m00 - m11 - m22, 1.0 + tr)))
    s = 2.0 * dr.sqrt(arg)
    quarter = 0.25 * s
    d21, d02, d10 = m21 - m12, m02 - m20, m10 - m01
    p01, p02, p12 = m01 + m10, m02 + m20, m12 + m21
    # Numerators of the three components that are not s/4, per case.
    xn = dr.select(case3, p02, dr.select(case2, p01, d21))  # case1 has x = s/4
    yn = dr.select(case3, p12, dr.select(case1, p01, d02))  # case2 has y = s/4
    zn = dr.select(case2, p12, dr.select(case1, p02, d10))  # case3 has z = s/4
    wn = dr.select(case3, d10, dr.select(case2, d02, d21))  # case0 has w = s/4
    case0 = ~(case1 | case2 | case3)
    q = (
        dr.select(case1, quarter, xn / s),
        dr.select(case2, quarter, yn / s),
        dr.select(case3, quarter, zn / s),
        dr.select(case0, quarter, wn / s),
    )
    (x, y, z, w), _ = normalize_robust(q)
    neg = w < 0
    q = tuple(dr.select(neg, -c, c) for c in (x, y, z, w))

    # Checks: orthonormality on the 6 distinct entries of mᵀm (columns' dot products).
    cols = ((m00, m10, m20), (m01, m11, m21), (m02, m12, m22))
    nonfinite = ~finite(*m)
    bad = nonfinite
    for i in range(3):
        for j in range(i, 3):
            e = dot(cols[i], cols[j])
            if i == j:
                e = e - 1.0
            bad = bad | (dr.abs(e) > tol)
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    bad = bad | ~(det > 0)
    return q, bad, nonfinite


def from_axis_angle(axis, angle):
    """((sin(θ/2) u, cos(θ/2)), bad) with u = axis/|axis|; bad: zero/non-finite axis, non-finite θ."""
    u, bad = normalize_robust(axis)
    s, c = dr.sincos(0.5 * angle)
    return (s * u[0], s * u[1], s * u[2], c), bad | ~dr.isfinite(angle)


def to_axis_angle(q):
    """(((axis), angle), bad): angle = 2 atan2(|r|, w) in [0, pi] after w >= 0; axis (1, 0, 0) at 0.

    |r| and r/|r| use the exact prescale, so that tiny angles (r ~ 1e-20 in float32) keep
    their axis instead of squaring into subnormals.
    """
    (x, y, z, w), bad = normalize_robust(q)
    neg = w < 0
    x, y, z, w = (dr.select(neg, -c, c) for c in (x, y, z, w))
    c, ident, _, _, inv_scale = prescale((x, y, z))
    cc = dot(c, c)
    s = dr.select(ident, 0.0, dr.sqrt(cc) * inv_scale)
    k, h = atan2_parts(s, w)
    angle = angle_of_parts(2.0 * k, 2.0 * h)
    r = inv_sqrt(cc)
    axis = (dr.select(ident, 1.0, c[0] * r), dr.select(ident, 0.0, c[1] * r), dr.select(ident, 0.0, c[2] * r))
    return (axis, angle), bad


# --------------------------------------------------------------------------- Euler angles



def _elementary(axis: int, angle):
    """Sparse quaternion (None = exact zero) of a rotation about a basis axis."""
    s, c = dr.sincos(0.5 * angle)
    q = [None, None, None, c]
    q[axis] = s
    return q


def _sparse_multiply(a, b):
    """Hamilton product skipping the terms with a structural zero (same term order as multiply)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    rows = (
        ((+1, aw, bx), (+1, ax, bw), (+1, ay, bz), (-1, az, by)),
        ((+1, aw, by), (-1, ax, bz), (+1, ay, bw), (+1, az, bx)),
        ((+1, aw, bz), (+1, ax, by), (-1, ay, bx), (+1, az, bw)),
        ((+1, aw, bw), (-1, ax, bx), (-1, ay, by), (-1, az, bz)),
    )
    out = []
    for row in rows:
        acc = None
        for sign, p, r in row:
            if p is None or r is None:
                continue
            term = p * r
            if acc is None:
                acc = term if sign > 0 else -term
            else:
                acc = acc + term if sign > 0 else acc - term
        out.append(acc)
    return out


def from_euler(angles, seq: str):
    """(q, bad) from Euler angles ``(a, b, c)``; ``seq`` is part of the trace (24 kernels).

    Extrinsic "abc": q = q_c(c) q_b(b) q_a(a); intrinsic "ABC": q = q_A(a) q_B(b) q_C(c).
    bad: non-finite angle.
    """
    axes, extrinsic = euler_axes(seq)[:2]
    intrinsic = not extrinsic
    elems = [_elementary(ax, ang) for ax, ang in zip(axes, angles)]
    q = elems[0]
    for e in elems[1:]:  # the reference's association: (q_A q_B) q_C, or q_c (q_b q_a)
        q = _sparse_multiply(q, e) if intrinsic else _sparse_multiply(e, q)
    ref = angles[0]
    q = tuple(dr.zeros(type(ref), dr.width(ref)) if c is None else c for c in q)
    return q, ~finite(*angles)


def _hypot(a, b):
    return dr.sqrt(a * a + b * b)


def _wrap_parts(k, r):
    """k of an angle k π/4 + r in [-2π, 2π] (|r| <= π/4) moved to [-π, π] by a whole turn, as the
    reference wraps a rounded angle; only an angle within rounding of ±π may land on the other end
    (the same angle)."""
    above = (k > 4.0) | ((k == 4.0) & (r > 0.0))
    below = (k < -4.0) | ((k == -4.0) & (r < 0.0))
    return dr.select(above, k - 8.0, dr.select(below, k + 8.0, k))


def to_euler(q, seq: str):
    """(angles, bad): Bernardes & Viollet (2022), branch for branch as quatpose.reference.to_euler.

    q is scaled by an exact power of two only (``prescale``; no normalization: every formula
    is a ratio), so that near gimbal lock q_j + w and ε q_k − q_i stay exact (Sterbenz).
    Gimbal lock only when exact: c == d == 0 or a == b == 0; then angles[2] = 0 and
    angles[0] carries the rotation about the locked axis.  ``seq`` is structural.
    """
    _, extrinsic, i, j, k, eps, symmetric = euler_axes(seq)
    u, zero, nonfinite, _, _ = prescale(q)
    bad = zero | nonfinite
    w, qi, qj = u[3], u[i], u[j]
    qk = u[k] if eps > 0 else -u[k]
    if symmetric:
        a, b, c, d = w, qi, qj, qk
    else:
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi
    # every angle as k π/4 + r (atan2_parts), rounded once at the end
    k_mid, r_mid = atan2_parts(_hypot(c, d), _hypot(a, b))
    k_mid, r_mid = 2.0 * k_mid - (0.0 if symmetric else 2.0), 2.0 * r_mid  # 2 atan2(...), - π/2 for Tait-Bryan
    k_sum, r_sum = atan2_parts(b, a)  # half sum
    k_diff, r_diff = atan2_parts(d, c)  # half difference
    sign3 = 1 if symmetric else eps
    first = (k_sum - k_diff, r_sum - r_diff)
    third = (k_sum + k_diff, r_sum + r_diff)
    if sign3 < 0:
        third = (-third[0], -third[1])
    lock0 = (c == 0) & (d == 0)
    lock_pi = (a == 0) & (b == 0)
    locked = lock0 | lock_pi
    diff_sign = -2.0 if extrinsic else 2.0
    lock_k = dr.select(lock0, 2.0 * k_sum, diff_sign * k_diff)
    lock_r = dr.select(lock0, 2.0 * r_sum, diff_sign * r_diff)
    if not extrinsic and sign3 < 0:
        lock_k, lock_r = -lock_k, -lock_r
    outer0, outer2 = (first, third) if extrinsic else (third, first)
    k0, r0 = dr.select(locked, lock_k, outer0[0]), dr.select(locked, lock_r, outer0[1])
    k2, r2 = dr.select(locked, 0.0, outer2[0]), dr.select(locked, 0.0, outer2[1])
    return (angle_of_parts(_wrap_parts(k0, r0), r0), angle_of_parts(k_mid, r_mid),
            angle_of_parts(_wrap_parts(k2, r2), r2)), bad


# --------------------------------------------------------------------------- interpolation


_SIGN_SURE = 1e-5


def _hemisphere(q0, q1):
    """Unit a, b with b negated when a·b < 0 (strictly), plus the bad mask of either.

    float32: the sign is that of a float64 dot of the inputs themselves (exact products),
    which is the sign the float64 reference finds; a float32 dot of the unit vectors
    errs by ~1e-7, enough to flip it for nearly orthogonal pairs (and the flip changes
    the result by up to 2), so it decides only where |a·b| > 1e-5, and the float64 dot
    runs in a ``dr.if_stmt`` for the rest (rare; SIMD packets without such a pair skip
    it).  Inputs outside the fast range of ``normalize_robust``
    (where float64 conversion would flush subnormal components) use the float64 dot of
    the unit vectors instead.  float64: the dot of the inputs, or of the unit vectors
    where that could overflow or underflow (|q|² outside the fast range: 1e300-scale
    components would give inf - inf = NaN, and 1e-300-scale ones 0, losing the sign).
    """
    a, bad_a = normalize_robust(q0)
    b, bad_b = normalize_robust(q1)
    Float = type(a[0])
    if is_double(Float):
        lo, hi = _FAST_RANGE[True]
        d0, d1 = dot(q0, q0), dot(q1, q1)
        extreme = ~((d0 >= lo) & (d0 <= hi) & (d1 >= lo) & (d1 <= hi))
        d = dr.select(extreme, dot(a, b), dot(q0, q1))
    else:
        F64 = module_of(Float).Float64
        lo, hi = _FAST_RANGE[False]

        def up(v):
            return tuple(F64(c) for c in v)

        # The float32 dot of the unit vectors errs by < 1e-6 (each component within ~1 ulp):
        # beyond _SIGN_SURE its sign is the exact one.  Only nearly orthogonal pairs (rare:
        # a SIMD packet of ordinary pairs skips the branch) need the float64 dot.
        d = dot(a, b)
        unsure = ~(dr.abs(d) > _SIGN_SURE)  # NaN (bad input) lands here too

        def exact(*v):
            d0, d1 = dot(v[0:4], v[0:4]), dot(v[4:8], v[4:8])
            extreme = ~((d0 >= lo) & (d0 <= hi) & (d1 >= lo) & (d1 <= hi))
            d64 = dr.select(extreme, dot(up(v[8:12]), up(v[12:16])), dot(up(v[0:4]), up(v[4:8])))
            return Float(dr.select(d64 < 0, -1.0, dr.select(d64 > 0, 1.0, 0.0)))

        d = dr.if_stmt(q0 + q1 + a + b + (d,), unsure, exact, lambda *v: v[16])
    neg = d < 0
    b = tuple(dr.select(neg, -c, c) for c in b)
    return a, b, bad_a | bad_b


def nlerp(q0, q1, t):
    a, b, bad = _hemisphere(q0, q1)
    s = 1.0 - t
    out, _ = normalize_robust(tuple(s * a[i] + t * b[i] for i in range(4)))
    return out, bad


# float32 fast weights (t in [0, 1]): sinc(√z) = 1 + z R(z) on z in [0, 2.5] (φ² <= π²/4), and
# asin(√y)² = y + y² G(y) on y in [0, 0.51] (y = sin²(φ/2) <= 1/2).  Least-squares fits in
# float64 on Chebyshev nodes, rounded to float32: max error 1.2e-8 (sinc) and 1.8e-8 (asin²).
_SINC_R32 = (-0.1666666716337204, 0.00833333283662796, -0.00019841079483740032, 2.753593662419007e-06,
             -2.4067976056585394e-08)
_ASIN2_G32 = (0.333333283662796, 0.17778809368610382, 0.11387883126735687, 0.08730220049619675,
              0.01851337030529976, 0.21005333960056305, -0.273701548576355, 0.3003711402416229)


def _slerp_angle(a, b):
    """(φ², 1/sinc φ) for unit a, b in one hemisphere, float32, without a square root.

    y = |a - b|²/4 = sin²(φ/2) and φ² = 4 asin²(√y), a polynomial in y; sinc φ (in
    [2/π, 1]) is an even polynomial of φ, so φ² is all it needs.
    """
    diff = tuple(a[i] - b[i] for i in range(4))
    y = 0.25 * dot(diff, diff)
    phi2 = 4.0 * dr.fma(y * y, _poly(y, _ASIN2_G32), y)
    return phi2, 1.0 / dr.fma(phi2, _poly(phi2, _SINC_R32), 1.0)


def _slerp_weights_poly(a, b, t, phi2, inv_sinc, extrapolate=True):
    """float32 weights: w1 = t sinc(tφ) / sinc φ, w0 = (1-t) sinc((1-t)φ) / sinc φ.

    Polynomials valid for t in [0, 1] (interpolation, the common case), one shared
    reciprocal, no transcendental call.  With ``extrapolate``, lanes with t outside
    [0, 1] (or NaN) take the sincos form (:func:`_slerp_weights_trig`) in a
    ``dr.if_stmt``, a real branch on LLVM that SIMD packets of in-range t skip.  Equal
    inputs (φ = 0) give (1-t, t); t = 0 and t = 1 give exactly (1, 0) and (0, 1).
    """
    s = 1.0 - t
    z1 = (t * t) * phi2
    z0 = (s * s) * phi2
    w1 = (t * dr.fma(z1, _poly(z1, _SINC_R32), 1.0)) * inv_sinc
    w0 = (s * dr.fma(z0, _poly(z0, _SINC_R32), 1.0)) * inv_sinc
    if extrapolate:
        outside = ~((t >= 0.0) & (t <= 1.0))
        w0, w1 = dr.if_stmt(tuple(a) + tuple(b) + (t, w0, w1), outside,
                            lambda *v: _slerp_weights_trig(v[0:4], v[4:8], v[8]),
                            lambda *v: (v[9], v[10]))
    w0 = dr.select(t == 0, 1.0, dr.select(t == 1, 0.0, w0))
    w1 = dr.select(t == 0, 0.0, dr.select(t == 1, 1.0, w1))
    return w0, w1


def slerp_weights(a, b, t):
    """(w0, w1) of slerp for unit a, b in one hemisphere: :func:`_slerp_weights_poly`
    for float32 (max weight error 2.2e-7 against float64, vs 4.7e-7 for the sincos form),
    :func:`_slerp_weights_trig` for float64."""
    if is_double(type(a[0])):
        return _slerp_weights_trig(a, b, t)
    return _slerp_weights_poly(a, b, t, *_slerp_angle(a, b))


def _slerp_weights_trig(a, b, t):
    """(w0, w1) = (sin((1-t)φ)/sin φ, sin(tφ)/sin φ) for unit a, b in one hemisphere.

    These are the sinc-form weights of docs/math.md, (1-t) sinc((1-t)φ)/sinc φ and t sinc(tφ)/sinc φ,
    evaluated with one sincos instead of three sines and five divisions:
    with D = |a-b|² = 4 sin²(φ/2) and S = |a+b|² = 4 cos²(φ/2),
      φ = 2 atan2(√D, √S),  sin φ = √D √S / 2 (accurate for tiny φ: no cancellation;
      √ and 1/√ from rsqrt, so the only division is the one inside atan2),
      cos φ = (S - D)/4,  w1 = sin(tφ)/sin φ,  w0 = cos(tφ) - cos φ w1
    (sin((1-t)φ) = sin φ cos tφ - cos φ sin tφ).  D == 0 (equal inputs, φ = 0) gives the
    limits (1-t, t), and t = 0 / t = 1 give exactly (1, 0) / (0, 1), so the ends are q̂0
    and ±q̂1 bit for bit.  Any real t (extrapolation).
    """
    diff = tuple(a[i] - b[i] for i in range(4))
    summ = tuple(a[i] + b[i] for i in range(4))
    d2 = dot(diff, diff)
    s2 = dot(summ, summ)
    rd = inv_sqrt(d2)  # d2 == 0 gives inf and NaNs below, replaced by the limits
    rs = inv_sqrt(s2)
    dm = d2 * rd  # |a - b| = 2 sin(φ/2)
    dp = s2 * rs  # |a + b| = 2 cos(φ/2)
    phi = 2.0 * atan_ratio(dm, dp)  # dm <= dp: a·b >= 0 after the hemisphere flip
    inv_sin_phi = 2.0 * (rd * rs)  # 1 / sin φ = 2 / (|a - b| |a + b|)
    cos_phi = 0.25 * (s2 - d2)
    st, ct = dr.sincos(t * phi)
    w1 = st * inv_sin_phi
    w0 = ct - cos_phi * w1
    same = d2 == 0
    w0 = dr.select(same, 1.0 - t, w0)
    w1 = dr.select(same, t, w1)
    w0 = dr.select(t == 0, 1.0, dr.select(t == 1, 0.0, w0))
    w1 = dr.select(t == 0, 0.0, dr.select(t == 1, 1.0, w1))
    return w0, w1


def slerp(q0, q1, t):
    """(w0 q̂0 + w1 q̂1, bad), not renormalized: t = 0 gives q̂0 and t = 1 gives ±q̂1 exactly."""
    a, b, bad = _hemisphere(q0, q1)
    w0, w1 = slerp_weights(a, b, t)
    return tuple(w0 * a[i] + w1 * b[i] for i in range(4)), bad


def slerp_pair_setup(q0, q1):
    """Per-pair part of a slerp grid: (record, bad).

    Record: (q̂0, ±q̂1) (8 components, NaN where bad: the outputs then come out NaN), then
    for float32 (φ², 1/sinc φ) of :func:`_slerp_angle`.  float64: the 8 only.
    """
    a, b, bad = _hemisphere(q0, q1)
    a, b = nan_where(bad, a), nan_where(bad, b)
    if is_double(type(a[0])):
        return tuple(a) + tuple(b), bad
    return tuple(a) + tuple(b) + _slerp_angle(a, b), bad


def slerp_from_record(rec, t, extrapolate=True):
    """slerp(q0, q1, t) of one grid output from its pair's record (see slerp_pair_setup).

    ``extrapolate`` (structural): False when every t is known to lie in [0, 1], which
    leaves the sincos fallback for other t out of the trace (and its tracing time).
    """
    a, b = rec[0:4], rec[4:8]
    if is_double(type(t)):
        w0, w1 = _slerp_weights_trig(a, b, t)
    else:
        w0, w1 = _slerp_weights_poly(a, b, t, rec[8], rec[9], extrapolate)
    return tuple(w0 * a[i] + w1 * b[i] for i in range(4))


GRID_BLOCK = 8  # times per lane of large grids (best measured: 4 and 16 are slower)
GRID_SMALL = 1 << 15  # outputs below which a grid uses 1 time per lane (a 5x shorter trace)


def grid_shape(n_pairs: int, m_times: int) -> tuple[int, int]:
    """(size, B) of a grid of ``n_pairs`` x ``m_times`` outputs: ``size`` times per lane
    (structural: one kernel per value) and B = ceil(M / size) lanes per pair, so that the
    kernel's output is (N, B*size, 4), M rounded up to whole blocks."""
    size = GRID_BLOCK if n_pairs * m_times >= GRID_SMALL else 1
    return size, -(-m_times // size)


def extrapolates(t) -> bool:
    """The ``extrapolate`` of a grid (structural, see :func:`slerp_from_record`): False only
    for NumPy times all in [0, 1] (checked on the host: M values)."""
    return not (isinstance(t, np.ndarray) and bool(t.min() >= 0) and bool(t.max() <= 1))


def grid_indices(lane, blocks: int):
    """(pair, block) = (i // B, i % B) for the UInt32 lanes of a slerp grid, with B = ``blocks``
    lanes (blocks of times) per pair; B and 1/B enter as arrays (one trace for any B).

    floor((i + 0.5) / B) in float64: (i + 0.5)/B is at least 0.5/B away from an integer and
    the product's rounding error is below i 2^-52 / B, so the result is exact for N B < 2^51.
    """
    UInt32 = type(lane)
    Float64 = module_of(UInt32).Float64
    b = dr.opaque(UInt32, blocks, 1)
    pair = UInt32(dr.floor((Float64(lane) + 0.5) * dr.opaque(Float64, 1.0 / blocks, 1)))
    return pair, lane - pair * b


def slerp_grid_block(q0, q1, t, m_times: int, block, extrapolate=True, size=GRID_BLOCK):
    """(outputs, bad) of a slerp grid lane: outputs (pair, j), j in block*size + [0, size),
    as 4*size components, and the pair's bad mask.

    One lane per (pair, block of ``size`` times, see :func:`grid_shape`; pair and block
    from :func:`grid_indices`): the pair's normalization, hemisphere and angle
    (:func:`slerp_pair_setup`) are computed once per lane and shared by its ``size``
    outputs, each of which only evaluates the weights.  Stored with :func:`store` at the
    lane, they fill the padded (N, B*size, 4) buffer with one unmasked packet scatter per
    lane (several scatters into one buffer would each be a kernel of their own); times
    past M (``m_times``, entering as an array) in the last block are computed for t[M-1].
    ``extrapolate``: see :func:`slerp_from_record`.
    """
    rec, bad = slerp_pair_setup(q0, q1)
    Float = type(rec[0])
    m = dr.opaque(type(block), m_times, 1)
    first = block * size
    last = m - 1
    comps = []
    for k in range(size):
        j = first + k
        comps.extend(slerp_from_record(rec, dr.gather(Float, t, dr.select(j < m, j, last)), extrapolate))
    return tuple(comps), bad


# --------------------------------------------------------------------------- rotation vectors, angles, signs


def canonical(q):
    """±q with w > 0; w == 0: the first nonzero of (x, y, z) positive (SciPy's canonical form).

    Decided on the exactly prescaled q (DAZ would read subnormal components as 0); the negation of
    q itself is a sign flip, which flush-to-zero does not touch."""
    x, y, z, w = prescale(q)[0]
    neg = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    return tuple(dr.select(neg, -c, c) for c in q)


def _length(v):
    """|v| on the exactly prescaled v (no overflow, and subnormal components survive DAZ); 0 for v = 0."""
    c, zero, _, _, inv_scale = prescale(v)
    return dr.select(zero, 0.0, dr.sqrt(dot(c, c)) * inv_scale)


def _sinc(x):
    """sin(x)/x; the series 1 - x²/6 + x⁴/120 below |x| = 1e-3."""
    x2 = x * x
    small = dr.abs(x) < 1e-3
    return dr.select(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, dr.sin(x) / dr.select(small, 1.0, x))


def to_rotvec(q):
    """(θ/|r| · r, bad) with θ = 2 atan2(|r|, w) after w >= 0; 2/w · r at r = 0 (the zero vector)."""
    u, bad = normalize_robust(q)
    neg = u[3] < 0
    x, y, z, w = (dr.select(neg, -c, c) for c in u)
    s = _length((x, y, z))
    factor = dr.select(s == 0, 2.0 / w, 2.0 * atan2(s, w) / dr.select(s == 0, 1.0, s))
    return (factor * x, factor * y, factor * z), bad


def from_rotvec(v):
    """((½ sinc(θ/2) v, cos(θ/2)), bad) with θ = |v| (the exp map); bad: a non-finite component."""
    half = 0.5 * _length(v)
    k = 0.5 * _sinc(half)
    return (k * v[0], k * v[1], k * v[2], dr.cos(half)), ~finite(*v)


def angle_between(a, b):
    """(4 atan2(|â − b̂'|, |â + b̂'|), bad): twice the angle between the units on one hemisphere."""
    p, r, bad = _hemisphere(a, b)
    diff = tuple(p[i] - r[i] for i in range(4))
    summ = tuple(p[i] + r[i] for i in range(4))
    return 4.0 * atan_ratio(dr.sqrt(dot(diff, diff)), dr.sqrt(dot(summ, summ))), bad


# --------------------------------------------------------------------------- poses (q, p), T = [R(q) p; 0 1]


def _conj(q):
    return (-q[0], -q[1], -q[2], q[3])


def _turned(r, w, vec):
    """R(u) vec for the unit u = (r, w): vec + w t + r × t with t = 2 (r × vec)."""
    t = tuple(2.0 * c for c in cross(r, vec))
    d = cross(r, t)
    return tuple(vec[i] + w * t[i] + d[i] for i in range(3))


def _turn(u, vec):
    return _turned(u[:3], u[3], vec)


def _plus(a, b):
    return tuple(x + y for x, y in zip(a, b))


def pose_multiply(qa, pa, qb, pb):
    a, bad_a = normalize_robust(qa)
    b, bad_b = normalize_robust(qb)
    return (multiply(a, b), _plus(_turn(a, pb), pa)), bad_a | bad_b


def pose_inverse(q, p):
    a, bad = normalize_robust(q)
    c = _conj(a)
    return (c, tuple(-x for x in _turn(c, p))), bad


def relative_pose(qa, pa, qb, pb):
    a, bad_a = normalize_robust(qa)
    b, bad_b = normalize_robust(qb)
    c = _conj(a)
    return (multiply(c, b), _turn(c, tuple(y - x for x, y in zip(pa, pb)))), bad_a | bad_b


def transform_points(q, p, x):
    a, bad = normalize_robust(q)
    return _plus(_turn(a, x), p), bad


def to_dual_quaternion(q, p):
    """((r, d), bad) as 8 components: r = q̂, d = ½ (p, 0) ⊗ q̂."""
    a, bad = normalize_robust(q)
    zero = dr.zeros(type(q[0]), dr.width(q[0]))
    d = multiply((0.5 * p[0], 0.5 * p[1], 0.5 * p[2], zero), a)
    return tuple(a) + tuple(d), bad


def from_dual_quaternion(dq):
    """((r̂, 2 vec(d ⊗ conj(r)) / |r|²), bad) on the prescaled u = r s: 2 s vec(d ⊗ conj(u)) / u·u."""
    u, zero, nonfinite, scale, _ = prescale(dq[:4])
    uu = dot(u, u)
    e = multiply(dq[4:], _conj(u))
    k = 2.0 / uu
    r = inv_sqrt(uu)
    return (tuple(c * r for c in u), tuple((e[i] * scale) * k for i in range(3))), zero | nonfinite


# --------------------------------------------------------------------------- screw interpolation


def sclerp(qa, pa, qb, pb, t):
    """((q, p), bad): ScLERP as ``quatpose.reference._screw_setup`` / ``_screw_at``.

    The screw parameters of T_a⁻¹ T_b: d = conj(â) ⊗ b̂' = (sin h u, cos h), pd = R(â)ᵀ (pb − pa);
    then q = â ⊗ (sin(th) u, cos(th)) and p = pa + t (pb − pa) + R(â) ((k cos β − t) p⊥ + k sin β u × p⊥)
    with k = t sinc(th) / sinc(h), β = (t − 1) h; exactly (b̂', pb) at t = 1.
    """
    a, b, bad = _hemisphere(qa, qb)
    c = _conj(a)
    d = multiply(c, b)
    s = _length(d[:3])
    inv = 1.0 / dr.select(s == 0, 1.0, s)
    u = tuple(dr.select(s == 0, 0.0, x * inv) for x in d[:3])
    h = atan2(s, d[3])
    pd = _turn(c, tuple(y - x for x, y in zip(pa, pb)))
    th = t * h
    k = t * _sinc(th) / _sinc(h)
    sb, cb = dr.sincos((t - 1.0) * h)
    st, ct = dr.sincos(th)
    along = dot(u, pd)
    perp = tuple(pd[i] - along * u[i] for i in range(3))
    side = cross(u, perp)
    kc, ks = k * cb - t, k * sb
    bend = tuple(kc * perp[i] + ks * side[i] for i in range(3))
    q = multiply(a, (st * u[0], st * u[1], st * u[2], ct))
    p = _plus(tuple(pa[i] + t * (pb[i] - pa[i]) for i in range(3)), _turn(a, bend))
    end = t == 1.0
    return (tuple(dr.select(end, y, x) for x, y in zip(q, b)), tuple(dr.select(end, y, x) for x, y in zip(p, pb))), bad
