/* quatpose.cl: the OpenCL C kernels of quatpose (one per op of quatpose/_backends/_table.py).
 *
 * Build options (set by quatpose._backends.opencl):
 *   -D REAL=float|double   element type (double also needs cl_khr_fp64)
 *   -D VW=n                batch elements per work-item: 1 (GPUs) or the device's
 *                          native vector width (CPUs: 16 floats / 8 doubles = AVX-512)
 *   -D QP_SLERP_CHUNK=n -D QP_SLERP_BLOCKS=n -D QP_GRID_GROUPS=n
 *                          work per work-item of the slerp kernels (see there), set by
 *                          the host (_blocks), which sizes the launch ranges by them
 *   -I <this folder>       for quat.h
 *
 * Every kernel takes the element count `n` first and handles elements
 * [g VW, g VW + VW) for work-item g (work-items past the end return at once), so the
 * global size is ceil(n / VW) rounded up to the work-group size; qp_slerp handles
 * QP_SLERP_CHUNK such blocks per work-item, and qp_slerp_grid has its own 2-D range
 * (see there).  Arrays are the
 * flat, C-contiguous NumPy arrays of the table: quaternions (n, 4), vectors (n, 3),
 * matrices (n, 3, 3) / (n, 4, 4), scalars (n,).
 *
 * Checked ops take `__global int *bad` (set to INT_MAX by the host) and `int check`;
 * with check != 0 an element that is bad does atomic_min(bad, index) -- a valid
 * batch never touches the flag, so checking costs no memory traffic.  With or
 * without check, a bad element's outputs are NaN in every component.
 */
#include "quat.h"

#if !defined(QP_SLERP_CHUNK) || !defined(QP_SLERP_BLOCKS) || !defined(QP_GRID_GROUPS)
#error "build quatpose.cl with the -D QP_SLERP_CHUNK, QP_SLERP_BLOCKS and QP_GRID_GROUPS of quatpose._backends.opencl"
#endif

/* ------------------------------------------------------------------------- memory
 * Loads and stores between the AoS arrays and lanes: component k of element e of an
 * array with K reals per element is p[e K + k].  With VW > 1 a work-item moves VW
 * elements; the last, partial one is clamped (loads repeat element n - 1) and stores
 * only its n - e0 valid elements.
 */
#if VW == 1

QP_INLINE realv qp_ld1(__global const real *p, long e, long n) { return p[e]; }
QP_INLINE void qp_st1(__global real *p, long e, long n, realv v) { p[e] = v; }

QP_INLINE void qp_ldk(__global const real *p, const int K, long e, long n, realv *c) {
    for (int k = 0; k < K; ++k) c[k] = p[e * K + k];
}

QP_INLINE void qp_stk(__global real *p, const int K, long e, long n, const realv *c) {
    for (int k = 0; k < K; ++k) p[e * K + k] = c[k];
}

QP_INLINE void qp_report(__global int *bad, long e, intv badm) {
    if (badm) atomic_min(bad, (int)e);
}

#else /* VW > 1 */

typedef union {
    realv v;
    real s[VW];
} qp_lanes;

typedef union {
    intv v;
    ireal s[VW];
} qp_ilanes;

#if defined(__clang__)
/* element-aligned vector access: one unaligned SIMD load / store (PoCL's vstoreN splits
 * a 64-byte store into three) */
typedef realv __attribute__((aligned(sizeof(real)))) qp_urealv;
#define QP_VLOAD(i, p) (((__global const qp_urealv *)(p))[i])
#define QP_VSTORE(v, i, p) (((__global qp_urealv *)(p))[i] = (v))
#else
#define QP_VLOAD QP_CAT(vload, VW)
#define QP_VSTORE QP_CAT(vstore, VW)
#endif

QP_INLINE realv qp_ld1(__global const real *p, long e0, long n) {
    if (e0 + VW <= n) return QP_VLOAD(0, p + e0);
    qp_lanes u;
    for (int l = 0; l < VW; ++l) u.s[l] = p[min(e0 + l, n - 1)];
    return u.v;
}

QP_INLINE void qp_st1(__global real *p, long e0, long n, realv v) {
    if (e0 + VW <= n) {
        QP_VSTORE(v, 0, p + e0);
        return;
    }
    qp_lanes u;
    u.v = v;
    for (int l = 0; l < n - e0; ++l) p[e0 + l] = u.s[l];
}

/* any K (3, 9, 16): lane by lane */
QP_INLINE void qp_ldk(__global const real *p, const int K, long e0, long n, realv *c) {
    qp_lanes u[16];
    if (e0 + VW <= n) {
        __global const real *b = p + e0 * K;
#pragma unroll
        for (int l = 0; l < VW; ++l)
#pragma unroll
            for (int k = 0; k < K; ++k) u[k].s[l] = b[l * K + k];
    } else {
        for (int l = 0; l < VW; ++l) {
            long e = min(e0 + l, n - 1);
            for (int k = 0; k < K; ++k) u[k].s[l] = p[e * K + k];
        }
    }
    for (int k = 0; k < K; ++k) c[k] = u[k].v;
}

QP_INLINE void qp_stk(__global real *p, const int K, long e0, long n, const realv *c) {
    qp_lanes u[16];
    for (int k = 0; k < K; ++k) u[k].v = c[k];
    __global real *b = p + e0 * K;
    if (e0 + VW <= n) {
#pragma unroll
        for (int l = 0; l < VW; ++l)
#pragma unroll
            for (int k = 0; k < K; ++k) b[l * K + k] = u[k].s[l];
    } else {
        for (int l = 0; l < n - e0; ++l)
            for (int k = 0; k < K; ++k) b[l * K + k] = u[k].s[l];
    }
}

/* smallest bad index of the work-item's lanes (clamped tail lanes repeat element n - 1,
 * so they never win over it) */
QP_INLINE void qp_report(__global int *bad, long e0, intv badm) {
    if (any(badm)) {
        qp_ilanes u;
        u.v = badm;
        int first = INT_MAX;
        for (int l = VW - 1; l >= 0; --l) first = u.s[l] ? (int)(e0 + l) : first;
        atomic_min(bad, first);
    }
}

#endif /* VW */

/* quaternions (K = 4): on clang (PoCL, most CPU runtimes) as VW-wide vector loads and a
 * two-level even/odd shuffle transpose, else lane by lane */
#if VW > 1 && defined(__clang__) && (VW == 4 || VW == 8 || VW == 16)
#if VW == 16
#define QP_EVEN 0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30
#define QP_ODD 1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31
#define QP_ZIPLO 0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23
#define QP_ZIPHI 8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31
#elif VW == 8
#define QP_EVEN 0, 2, 4, 6, 8, 10, 12, 14
#define QP_ODD 1, 3, 5, 7, 9, 11, 13, 15
#define QP_ZIPLO 0, 8, 1, 9, 2, 10, 3, 11
#define QP_ZIPHI 4, 12, 5, 13, 6, 14, 7, 15
#else
#define QP_EVEN 0, 2, 4, 6
#define QP_ODD 1, 3, 5, 7
#define QP_ZIPLO 0, 4, 1, 5
#define QP_ZIPHI 2, 6, 3, 7
#endif
#define QP_SHUF(a, b, idx) __builtin_shufflevector(a, b, idx)

QP_INLINE qp_quat qp_ld4(__global const real *p, long e0, long n) {
    qp_quat q;
    if (e0 + VW <= n) {
        __global const real *b = p + e0 * 4;
        realv v0 = QP_VLOAD(0, b), v1 = QP_VLOAD(1, b), v2 = QP_VLOAD(2, b), v3 = QP_VLOAD(3, b);
        realv xz0 = QP_SHUF(v0, v1, QP_EVEN), yw0 = QP_SHUF(v0, v1, QP_ODD);
        realv xz1 = QP_SHUF(v2, v3, QP_EVEN), yw1 = QP_SHUF(v2, v3, QP_ODD);
        q.x = QP_SHUF(xz0, xz1, QP_EVEN);
        q.z = QP_SHUF(xz0, xz1, QP_ODD);
        q.y = QP_SHUF(yw0, yw1, QP_EVEN);
        q.w = QP_SHUF(yw0, yw1, QP_ODD);
    } else {
        realv c[4];
        qp_ldk(p, 4, e0, n, c);
        q.x = c[0], q.y = c[1], q.z = c[2], q.w = c[3];
    }
    return q;
}

/* the four vectors of VW interleaved (x, y, z, w) rows */
QP_INLINE void qp_zip4(qp_quat q, realv *o) {
    realv xz0 = QP_SHUF(q.x, q.z, QP_ZIPLO), xz1 = QP_SHUF(q.x, q.z, QP_ZIPHI);
    realv yw0 = QP_SHUF(q.y, q.w, QP_ZIPLO), yw1 = QP_SHUF(q.y, q.w, QP_ZIPHI);
    o[0] = QP_SHUF(xz0, yw0, QP_ZIPLO);
    o[1] = QP_SHUF(xz0, yw0, QP_ZIPHI);
    o[2] = QP_SHUF(xz1, yw1, QP_ZIPLO);
    o[3] = QP_SHUF(xz1, yw1, QP_ZIPHI);
}

QP_INLINE void qp_st4(__global real *p, long e0, long n, qp_quat q) {
    if (e0 + VW <= n) {
        __global real *b = p + e0 * 4;
        realv o[4];
        qp_zip4(q, o);
        for (int k = 0; k < 4; ++k) QP_VSTORE(o[k], k, b);
    } else {
        realv c[4] = {q.x, q.y, q.z, q.w};
        qp_stk(p, 4, e0, n, c);
    }
}

#else

QP_INLINE qp_quat qp_ld4(__global const real *p, long e0, long n) {
    realv c[4];
    qp_ldk(p, 4, e0, n, c);
    qp_quat q = {c[0], c[1], c[2], c[3]};
    return q;
}

QP_INLINE void qp_st4(__global real *p, long e0, long n, qp_quat q) {
    realv c[4] = {q.x, q.y, q.z, q.w};
    qp_stk(p, 4, e0, n, c);
}

#endif

/* Streaming (non-temporal) stores, for large outputs that a kernel only writes: they skip
 * the read-for-ownership that an ordinary store pays for every output cache line, which
 * is half the memory traffic of a write-only kernel (slerp grid, 8M float32 outputs on 2
 * cores: 0.8 -> 1.9 G outputs/s).  x86 CPUs through clang (PoCL) only, and only for
 * vector-aligned rows (else an ordinary store).  They are weakly ordered: a work-item
 * that issued any ends with qp_stream_fence(), so the results are visible to whoever
 * sees the kernel finish. */
#if VW > 1 && defined(__clang__) && defined(__x86_64__) && (VW == 4 || VW == 8 || VW == 16)
QP_INLINE void qp_st4_stream(__global real *p, long e0, long n, qp_quat q) {
    __global realv *a = (__global realv *)(p + e0 * 4);
    if (e0 + VW <= n && (((ulong)a) & (sizeof(realv) - 1)) == 0) {
        realv o[4];
        qp_zip4(q, o);
        for (int k = 0; k < 4; ++k) __builtin_nontemporal_store(o[k], a + k);
    } else {
        qp_st4(p, e0, n, q);
    }
}

QP_INLINE void qp_stream_fence(void) { __builtin_ia32_sfence(); }
#else
#define qp_st4_stream qp_st4
QP_INLINE void qp_stream_fence(void) {}
#endif

/* outputs from which streaming stores pay (smaller ones may still be in cache when read) */
#define QP_STREAM_MIN_BYTES (8L << 20)

QP_INLINE qp_vec3 qp_ld3(__global const real *p, long e0, long n) {
    realv c[3];
    qp_ldk(p, 3, e0, n, c);
    qp_vec3 v = {c[0], c[1], c[2]};
    return v;
}

QP_INLINE void qp_st3(__global real *p, long e0, long n, qp_vec3 v) {
    realv c[3] = {v.x, v.y, v.z};
    qp_stk(p, 3, e0, n, c);
}

/* Software prefetch (CPU builds): a work-item touches the cache lines of the elements
 * [e, e + count) + QP_PREFETCH_AHEAD in a stream of K reals per element.  The
 * hardware prefetchers lose the thread's streams at every work-group boundary (PoCL
 * deals groups out to its threads in turn); this keeps a compute-heavy kernel from
 * stalling on memory (slerp at 8M elements: about 1.3x). */
#define QP_PREFETCH_AHEAD 2048
#if VW > 1 && defined(__clang__)
QP_INLINE void qp_prefetch(__global const real *p, const int K, long e, long count, long n) {
    long ahead = e + QP_PREFETCH_AHEAD;
    if (ahead + count > n) return;
    __global const char *c = (__global const char *)(p + ahead * K);
    for (int b = 0; b < count * K * (int)sizeof(real); b += 64) __builtin_prefetch(c + b);
}
#else
QP_INLINE void qp_prefetch(__global const real *p, const int K, long e, long count, long n) {}
#endif

#define QP_BEGIN              \
    long e0 = get_global_id(0) * (long)VW; \
    if (e0 >= n) return;

/* ------------------------------------------------------------------------- algebra */

__kernel void qp_multiply(long n, __global const real *a, __global const real *b, __global real *out) {
    QP_BEGIN
    qp_st4(out, e0, n, qp_mul(qp_ld4(a, e0, n), qp_ld4(b, e0, n)));
}

__kernel void qp_conjugate(long n, __global const real *q, __global real *out) {
    QP_BEGIN
    qp_quat c = qp_ld4(q, e0, n);
    c.x = -c.x, c.y = -c.y, c.z = -c.z;
    qp_st4(out, e0, n, c);
}

/* conj(q) / |q|^2 = conj(u) s / (u.u) with u = q s (s a power of two, exact) */
__kernel void qp_inverse(long n, __global const real *q, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    qp_quat a = qp_ld4(q, e0, n);
    realv s = qp_pow2_scale(qp_maxabs4(a));
    qp_quat u = qp_scale(a, s);
    realv uu = qp_dot4(u, u);
    intv badm = qp_bad_uu(uu);
    qp_quat r = {(-u.x / uu) * s, (-u.y / uu) * s, (-u.z / uu) * s, (u.w / uu) * s};
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm, r));
}

/* m sqrt(u.u): here sqrt(u.u) / s with u = q s (exact); 0 for zero, NaN for NaN, inf for inf */
__kernel void qp_norm(long n, __global const real *q, __global real *out) {
    QP_BEGIN
    qp_quat a = qp_ld4(q, e0, n);
    realv s = qp_pow2_scale(qp_maxabs4(a));
    qp_quat u = qp_scale(a, s);
    qp_st1(out, e0, n, sqrt(qp_dot4(u, u)) / s);
}

__kernel void qp_normalize(long n, __global const real *q, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u = qp_unit(qp_ld4(q, e0, n), &badm);
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm, u));
}

/* left_matrix(a) @ b == a (x) b: rows [w,-z,y,x] [z,w,-x,y] [-y,x,w,z] [-x,-y,-z,w] */
__kernel void qp_left_matrix(long n, __global const real *q, __global real *out) {
    QP_BEGIN
    qp_quat a = qp_ld4(q, e0, n);
    realv m[16] = {a.w, -a.z, a.y, a.x, a.z, a.w, -a.x, a.y, -a.y, a.x, a.w, a.z, -a.x, -a.y, -a.z, a.w};
    qp_stk(out, 16, e0, n, m);
}

/* right_matrix(b) @ a == a (x) b: rows [w,z,-y,x] [-z,w,x,y] [y,-x,w,z] [-x,-y,-z,w] */
__kernel void qp_right_matrix(long n, __global const real *q, __global real *out) {
    QP_BEGIN
    qp_quat b = qp_ld4(q, e0, n);
    realv m[16] = {b.w, b.z, -b.y, b.x, -b.z, b.w, b.x, b.y, b.y, -b.x, b.w, b.z, -b.x, -b.y, -b.z, b.w};
    qp_stk(out, 16, e0, n, m);
}

/* ------------------------------------------------------------------------- rotation */

__kernel void qp_rotate(long n, __global const real *q, __global const real *v, __global real *out,
                        __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u;
    realv sc;
    qp_rotation_of(qp_ld4(q, e0, n), &badm, &u, &sc);
    qp_vec3 r = qp_rotated(u, sc, qp_ld3(v, e0, n));
    if (check) qp_report(bad, e0, badm);
    qp_st3(out, e0, n, qp_nan_where3(badm, r));
}

__kernel void qp_to_matrix(long n, __global const real *q, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u;
    realv sc;
    qp_rotation_of(qp_ld4(q, e0, n), &badm, &u, &sc);
    realv m[9];
    qp_matrix(u, sc, m);
    for (int k = 0; k < 9; ++k) m[k] = badm ? QP_NAN : m[k];
    if (check) qp_report(bad, e0, badm);
    qp_stk(out, 9, e0, n, m);
}

__kernel void qp_to_matrix4(long n, __global const real *q, __global const real *translation, __global real *out,
                            __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u;
    realv sc;
    qp_rotation_of(qp_ld4(q, e0, n), &badm, &u, &sc);
    qp_vec3 t = qp_ld3(translation, e0, n);
    realv r[9];
    qp_matrix(u, sc, r);
    realv z = QP_R(0);
    realv m[16] = {r[0], r[1], r[2], t.x, r[3], r[4], r[5], t.y, r[6], r[7], r[8], t.z, z, z, z, QP_R(1)};
    for (int k = 0; k < 16; ++k) m[k] = badm ? QP_NAN : m[k];
    if (check) qp_report(bad, e0, badm);
    qp_stk(out, 16, e0, n, m);
}

/* Shepperd (1978) / Markley (2008): the largest of (trace, m00, m11, m22), scanned in
 * that order, switching only on strictly greater; then normalized, w >= 0.
 * check: bad if non-finite, max|m^T m - I| > tol or det(m) <= 0; unchecked, only
 * non-finite matrices give NaN. */
__kernel void qp_from_matrix(long n, __global const real *mat, real tol, __global real *out, __global int *bad,
                             int check) {
    QP_BEGIN
    realv m[9];
    qp_ldk(mat, 9, e0, n, m);
    realv m00 = m[0], m01 = m[1], m02 = m[2], m10 = m[3], m11 = m[4], m12 = m[5], m20 = m[6], m21 = m[7],
          m22 = m[8];
    intv nonfin = qp_nonfinite(m00);
    for (int k = 1; k < 9; ++k) nonfin |= qp_nonfinite(m[k]);

    realv trace = m00 + m11 + m22;
    realv best = trace;
    intv ch = (intv)0;
    intv c = m00 > best;
    ch = c ? (intv)1 : ch;
    best = c ? m00 : best;
    c = m11 > best;
    ch = c ? (intv)2 : ch;
    best = c ? m11 : best;
    c = m22 > best;
    ch = c ? (intv)3 : ch;

    intv c0 = ch == 0, c1 = ch == 1, c2 = ch == 2;
    realv one = QP_R(1);
    realv arg = c0 ? one + trace
                   : (c1 ? ((one + m00) - m11) - m22 : (c2 ? ((one - m00) + m11) - m22 : ((one - m00) - m11) + m22));
    realv s = QP_R(2) * sqrt(arg);
    realv quarter = s * QP_R(0.25);
    realv A = m21 - m12, B = m02 - m20, C = m10 - m01, D = m01 + m10, E = m02 + m20, F = m12 + m21;
    intv c3 = ch == 3;
    qp_quat q;
    q.x = c1 ? quarter : (c0 ? A : (c2 ? D : E)) / s;
    q.y = c2 ? quarter : (c0 ? B : (c1 ? D : F)) / s;
    q.z = c3 ? quarter : (c0 ? C : (c1 ? E : F)) / s;
    q.w = c0 ? quarter : (c1 ? A : (c2 ? B : C)) / s;
    intv qbad;
    q = qp_unit(q, &qbad);
    q = qp_select(q.w < QP_R(0), qp_neg(q), q);
    intv badm = nonfin | qbad;

    if (check) {
        /* G = m^T m (symmetric), max |G - I| over its 6 distinct entries; det by cofactors */
        realv g00 = m00 * m00 + m10 * m10 + m20 * m20, g11 = m01 * m01 + m11 * m11 + m21 * m21,
              g22 = m02 * m02 + m12 * m12 + m22 * m22;
        realv g01 = m00 * m01 + m10 * m11 + m20 * m21, g02 = m00 * m02 + m10 * m12 + m20 * m22,
              g12 = m01 * m02 + m11 * m12 + m21 * m22;
        realv dev = fmax(fmax(fabs(g00 - one), fabs(g11 - one)), fabs(g22 - one));
        dev = fmax(dev, fmax(fmax(fabs(g01), fabs(g02)), fabs(g12)));
        realv det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20);
        intv notrot = nonfin | (dev > QP_R(tol)) | (dev != dev) | (det <= QP_R(0)) | (det != det);
        qp_report(bad, e0, notrot);
    }
    qp_st4(out, e0, n, qp_nan_where(badm, q));
}

/* (sin(theta/2) u, cos(theta/2)), u = axis / |axis|; bad: zero / non-finite axis, non-finite angle */
__kernel void qp_from_axis_angle(long n, __global const real *axis, __global const real *angle, __global real *out,
                                 __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_vec3 u = qp_unit3(qp_ld3(axis, e0, n), &badm);
    realv theta = qp_ld1(angle, e0, n);
    badm |= qp_nonfinite(theta);
    realv s, c;
    qp_sincos(QP_R(0.5) * theta, &s, &c);
    qp_quat q = {s * u.x, s * u.y, s * u.z, c};
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm, q));
}

/* angle = 2 atan2(|r|, w) in [0, pi] after w >= 0; axis = r / |r|, (1, 0, 0) for the identity */
__kernel void qp_to_axis_angle(long n, __global const real *q, __global real *axis, __global real *angle,
                               __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u = qp_unit(qp_ld4(q, e0, n), &badm);
    u = qp_select(u.w < QP_R(0), qp_neg(u), u);
    qp_vec3 r = {u.x, u.y, u.z};
    realv mr = qp_maxabs3(r);
    realv sc = qp_pow2_scale(mr);
    qp_vec3 ur = qp_scale3(r, sc);
    realv nr = sqrt(qp_dot3(ur, ur));
    realv len = nr / sc;
    qp_vec3 ax = qp_scale3(ur, QP_R(1) / nr);
    intv zero = mr == QP_R(0);
    ax.x = zero ? QP_R(1) : ax.x;
    ax.y = zero ? QP_R(0) : ax.y;
    ax.z = zero ? QP_R(0) : ax.z;
    realv k, h;
    qp_atan2_parts(len, fabs(u.w), &k, &h);
    realv th = qp_angle(QP_R(2) * k, QP_R(2) * h);
    if (check) qp_report(bad, e0, badm);
    qp_st3(axis, e0, n, qp_nan_where3(badm, ax));
    qp_st1(angle, e0, n, badm ? QP_NAN : th);
}

/* SciPy's convention; (i, j, k) are the axes of seq as written (0, 1, 2 = x, y, z),
 * extrinsic != 0 for lowercase.  Extrinsic: q = e_k(c) e_j(b) e_i(a); intrinsic:
 * q = e_i(a) e_j(b) e_k(c).  Not canonicalized. */
__kernel void qp_from_euler(long n, int i, int j, int k, int extrinsic, __global const real *angles,
                            __global real *out, __global int *bad, int check) {
    QP_BEGIN
    qp_vec3 a = qp_ld3(angles, e0, n);
    intv badm = qp_nonfinite(a.x) | qp_nonfinite(a.y) | qp_nonfinite(a.z);
    qp_quat q = qp_elementary(i, a.x);
    qp_quat e1 = qp_elementary(j, a.y);
    qp_quat e2 = qp_elementary(k, a.z);
    if (extrinsic) {
        q = qp_mul(e2, qp_mul(e1, q));
    } else {
        q = qp_mul(qp_mul(q, e1), e2);
    }
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm, q));
}

/* Bernardes & Viollet (2022), exactly as quatpose.reference.to_euler: no normalization
 * (q only scaled by a power of two), exact gimbal-lock rule, SciPy's ranges.  (i, j, k,
 * parity, symmetric) are the index form of quatpose._backends._table.euler_axes. */
__kernel void qp_to_euler(long n, int i, int j, int k, int parity, int symmetric, int extrinsic,
                          __global const real *q, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    qp_quat a4 = qp_ld4(q, e0, n);
    realv mq = qp_maxabs4(a4);
    intv badm = qp_bad4(a4, mq);
    qp_quat u = qp_scale(a4, qp_pow2_scale(mq));

    realv w = u.w, qi = qp_comp(u, i), qj = qp_comp(u, j), qk = QP_R(parity) * qp_comp(u, k);
    realv a, b, c, d;
    if (symmetric) {
        a = w, b = qi, c = qj, d = qk;
    } else {
        a = w - qj, b = qi + qk, c = qj + w, d = qk - qi;
    }
    /* every angle as k pi/4 + r (qp_atan2_parts), rounded once at the end */
    realv km, rm, ks, rs, kd, rd;
    qp_atan2_parts(sqrt(c * c + d * d), sqrt(a * a + b * b), &km, &rm);
    km = QP_R(2) * km - QP_R(symmetric ? 0 : 2); /* 2 atan2(...), - pi/2 for Tait-Bryan */
    rm = QP_R(2) * rm;
    qp_atan2_parts(b, a, &ks, &rs); /* half sum */
    qp_atan2_parts(d, c, &kd, &rd); /* half difference */
    realv sign3 = QP_R(symmetric ? 1 : parity);
    realv k_first = ks - kd, r_first = rs - rd;
    realv k_third = sign3 * (ks + kd), r_third = sign3 * (rs + rd);

    intv lock0 = (c == QP_R(0)) & (d == QP_R(0));
    intv lock_pi = (a == QP_R(0)) & (b == QP_R(0));
    intv locked = lock0 | lock_pi;
    realv lock_sign = lock0 ? QP_R(2) : QP_R(extrinsic ? -2 : 2);
    if (!extrinsic) lock_sign = sign3 * lock_sign;
    realv k_lock = lock_sign * (lock0 ? ks : kd), r_lock = lock_sign * (lock0 ? rs : rd);

    realv k0 = locked ? k_lock : (extrinsic ? k_first : k_third);
    realv r0 = locked ? r_lock : (extrinsic ? r_first : r_third);
    realv k2 = locked ? QP_R(0) : (extrinsic ? k_third : k_first);
    realv r2 = locked ? QP_R(0) : (extrinsic ? r_third : r_first);
    qp_vec3 r;
    r.x = qp_angle(qp_wrap_parts(k0, r0), r0);
    r.y = qp_angle(km, rm);
    r.z = qp_angle(qp_wrap_parts(k2, r2), r2);
    if (check) qp_report(bad, e0, badm);
    qp_st3(out, e0, n, qp_nan_where3(badm, r));
}

/* ------------------------------------------------------------------------- interpolation */

__kernel void qp_nlerp(long n, __global const real *q0, __global const real *q1, __global const real *t,
                       __global real *out, __global int *bad, int check) {
    QP_BEGIN
    qp_prefetch(q0, 4, e0, VW, n);
    qp_prefetch(q1, 4, e0, VW, n);
    qp_prefetch(t, 1, e0, VW, n);
    intv bad0, bad1, badc;
    qp_quat u0, u1;
    qp_quat p = qp_unit_scaled(qp_ld4(q0, e0, n), &bad0, &u0);
    qp_quat r = qp_unit_scaled(qp_ld4(q1, e0, n), &bad1, &u1);
    r = qp_select(qp_flip(p, r, u0, u1), qp_neg(r), r);
    realv tt = qp_ld1(t, e0, n);
    realv st = QP_R(1) - tt;
    qp_quat c = {st * p.x + tt * r.x, st * p.y + tt * r.y, st * p.z + tt * r.z, st * p.w + tt * r.w};
    c = qp_unit(c, &badc);
    intv badm = bad0 | bad1;
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm | badc, c));
}

/* slerp: p = q0^, r = +-q1^ (flipped where q0 . q1 < 0, see qp_flip_fast), phi and the
 * sinc-form weights of qp_slerp_weights, out = w0 p + w1 r (not
 * renormalized: t = 0 gives p and t = 1 gives r bit for bit).
 *
 * qp_slerp_run runs the phases of nb blocks side by side, with the rare fix-ups (unsure
 * flips, extrapolated weights) after each phase behind one uniform test.  Two
 * independent chains of long-latency steps helped while a work-item did a single block
 * (about 1.3x on AVX-512); since qp_slerp loops over QP_SLERP_CHUNK blocks, one block per
 * iteration is faster (the out-of-order core overlaps the iterations).  The grid kernel
 * uses QP_SLERP_BLOCKS blocks of times per work-item. */
typedef struct {
    qp_quat u0, u1; /* the inputs, float: times powers of two (exact); double: over max|q_i| */
    qp_quat p, r;   /* the units; r flipped onto p's hemisphere by qp_slerp_middle */
    realv t, uu0, uu1, d, phi, inv_d, w0, w1;
    intv bad, rescale, flip, unsure, far;
} qp_slerp_state;

/* phase 1: squared norms (float: of the raw inputs, with the mask of lanes outside
 * [2^-100, 2^100], bad ones included, that need the max-abs scaling; double: docs/math.md's
 * division by max|q_i|, in the reference's order) */
QP_INLINE void qp_slerp_begin(qp_slerp_state *s, qp_quat q0, qp_quat q1, realv t) {
    s->t = t;
#if QP_DOUBLE
    intv b;
    qp_quat u;
    s->p = qp_unit_scaled(q0, &b, &u);
    s->u0 = u;
    s->bad = b;
    s->r = qp_unit_scaled(q1, &b, &u);
    s->u1 = u;
    s->bad |= b;
    s->rescale = (intv)0;
#else
    s->u0 = q0;
    s->u1 = q1;
    s->uu0 = qp_dot4(q0, q0);
    s->uu1 = qp_dot4(q1, q1);
    realv lo = QP_R(0x1p-100f), hi = QP_R(0x1p100f);
    intv in0 = (s->uu0 >= lo) & (s->uu0 <= hi), in1 = (s->uu1 >= lo) & (s->uu1 <= hi);
    s->rescale = (in0 & in1) == (intv)0;
#endif
}

/* rare (some lane out of range): scale both inputs of every lane by powers of two.  In
 * range this changes no bit of the result (scaling by 2^k commutes with rounding), so
 * which lanes share a block does not matter. */
QP_INLINE void qp_slerp_rescale(qp_slerp_state *s) {
#if !QP_DOUBLE
    s->u0 = qp_scale(s->u0, qp_pow2_scale(qp_maxabs4(s->u0)));
    s->u1 = qp_scale(s->u1, qp_pow2_scale(qp_maxabs4(s->u1)));
    s->uu0 = qp_dot4(s->u0, s->u0);
    s->uu1 = qp_dot4(s->u1, s->u1);
#endif
}

/* phase 2: units, bad mask, flip (see qp_flip_fast) */
QP_INLINE void qp_slerp_units(qp_slerp_state *s) {
#if QP_DOUBLE
    s->flip = qp_flip_fast(s->p, s->r, s->u0, s->u1, &s->unsure);
#else
    s->bad = qp_bad_uu(s->uu0) | qp_bad_uu(s->uu1);
    s->p = qp_scale(s->u0, QP_R(1) / sqrt(s->uu0));
    s->r = qp_scale(s->u1, QP_R(1) / sqrt(s->uu1));
    realv d = qp_dot4(s->u0, s->u1);
    s->unsure = d * d < QP_R(1e-10f) * (s->uu0 * s->uu1);
    s->flip = d < QP_R(0);
#endif
}

/* phase 3: angle and weights (common path; *far lanes need qp_slerp_weights_far) */
QP_INLINE void qp_slerp_middle(qp_slerp_state *s) {
    s->r = qp_scale(s->r, s->flip ? QP_R(-1) : QP_R(1));
    qp_quat dm = {s->p.x - s->r.x, s->p.y - s->r.y, s->p.z - s->r.z, s->p.w - s->r.w};
    qp_quat dp = {s->p.x + s->r.x, s->p.y + s->r.y, s->p.z + s->r.z, s->p.w + s->r.w};
    /* |p - r| <= |p + r| up to rounding after the flip, so no octant swap is needed */
    s->phi = QP_R(2) * qp_atan_le1(sqrt(qp_dot4(dm, dm)), sqrt(qp_dot4(dp, dp)));
    s->inv_d = QP_R(1) / qp_sinc_w(s->phi * s->phi);
    qp_slerp_weights(s->t, s->phi, s->inv_d, &s->w0, &s->w1, &s->far);
}

QP_INLINE qp_quat qp_slerp_end(qp_slerp_state *s) {
    return qp_nan_where(s->bad, qp_slerp_mix(s->p, s->r, s->w0, s->w1));
}

QP_INLINE void qp_slerp_run(qp_slerp_state *s, const int nb) {
    intv any = (intv)0;
    for (int k = 0; k < nb; ++k) any |= s[k].rescale;
    if (QP_ANY(any))
        for (int k = 0; k < nb; ++k) qp_slerp_rescale(&s[k]);
    for (int k = 0; k < nb; ++k) qp_slerp_units(&s[k]);
    any = (intv)0;
    for (int k = 0; k < nb; ++k) any |= s[k].unsure;
    if (QP_ANY(any))
        for (int k = 0; k < nb; ++k) s[k].flip = qp_flip_fix(s[k].u0, s[k].u1, s[k].unsure, s[k].flip);
    for (int k = 0; k < nb; ++k) qp_slerp_middle(&s[k]);
    any = (intv)0;
    for (int k = 0; k < nb; ++k) any |= s[k].far;
    if (QP_ANY(any))
        for (int k = 0; k < nb; ++k) qp_slerp_weights_far(s[k].t, s[k].phi, s[k].inv_d, s[k].far, &s[k].w0, &s[k].w1);
}

/* The pairwise kernel: QP_SLERP_CHUNK super-blocks of QP_PAIR_BLOCKS * VW elements per
 * work-item, one after the other: a work-item then streams 512 contiguous elements
 * (8 KiB of q0 / q1 / out) on CPUs, which keeps the hardware prefetchers on its streams
 * and PoCL's per-group overhead small.  With this loop one block per super-block is the
 * fastest (8M elements, AVX-512, 2 cores: 1 block x 32 about 1.15x over 2 blocks x 16,
 * and 1.25x over the former 2 blocks per work-item without the loop): the out-of-order
 * core overlaps consecutive iterations by itself.  QP_PAIR_BLOCKS stays 1 (the host's
 * _blocks sizes the range by QP_SLERP_CHUNK alone), but the code keeps its shape: a
 * straight one-block rewrite, with the full and the tail block as two calls of one
 * helper, measured 1.12x slower on PoCL (8M float32, 2 cores, 4 alternating runs). */
#define QP_PAIR_BLOCKS 1

QP_INLINE void qp_slerp_super(long n, long e0, __global const real *q0, __global const real *q1,
                              __global const real *t, __global real *out, __global int *bad, int check) {
    qp_slerp_state s[QP_PAIR_BLOCKS];
    if (e0 + QP_PAIR_BLOCKS * VW <= n) { /* all blocks full */
        qp_prefetch(q0, 4, e0, QP_PAIR_BLOCKS * VW, n);
        qp_prefetch(q1, 4, e0, QP_PAIR_BLOCKS * VW, n);
        qp_prefetch(t, 1, e0, QP_PAIR_BLOCKS * VW, n);
        for (int k = 0; k < QP_PAIR_BLOCKS; ++k) {
            long e = e0 + k * VW;
            qp_slerp_begin(&s[k], qp_ld4(q0, e, n), qp_ld4(q1, e, n), qp_ld1(t, e, n));
        }
        qp_slerp_run(s, QP_PAIR_BLOCKS);
        for (int k = 0; k < QP_PAIR_BLOCKS; ++k) {
            long e = e0 + k * VW;
            qp_quat o = qp_slerp_end(&s[k]);
            if (check) qp_report(bad, e, s[k].bad);
            qp_st4(out, e, n, o);
        }
        return;
    }
    /* the end of the range: the (possibly partial) blocks one at a time */
    for (long e = e0; e < n && e < e0 + QP_PAIR_BLOCKS * VW; e += VW) {
        qp_slerp_begin(&s[0], qp_ld4(q0, e, n), qp_ld4(q1, e, n), qp_ld1(t, e, n));
        qp_slerp_run(s, 1);
        qp_quat o = qp_slerp_end(&s[0]);
        if (check) qp_report(bad, e, s[0].bad);
        qp_st4(out, e, n, o);
    }
}

__kernel void qp_slerp(long n, __global const real *q0, __global const real *q1, __global const real *t,
                       __global real *out, __global int *bad, int check) {
    const long super = QP_PAIR_BLOCKS * VW;
    long start = get_global_id(0) * (long)(QP_SLERP_CHUNK * super);
    long end = min(n, start + QP_SLERP_CHUNK * super);
    for (long e0 = start; e0 < end; e0 += super) qp_slerp_super(n, e0, q0, q1, t, out, bad, check);
}

/* out[a, b] = slerp(q0[a], q1[a], t[b]), (n, m, 4); the reported bad index is the pair a.
 * VW == 1: one output per work-item over the flat index a m + b, the pair's units and
 * angle computed by each.  VW > 1: a 2-D range, dimension 0 over super-blocks of
 * QP_SLERP_BLOCKS * VW times, dimension 1 over runs of QP_GRID_GROUPS groups of VW pairs
 * (qp_slerp_grid_group per group): long runs of streaming stores per work-item, one fence. */
#if VW > 1
/* The VW pairs from a0 at the times of super-block j0: the per-pair setup (normalization,
 * hemisphere, angle, 1 / sinc) runs once for VW pairs side by side in the lanes (pair
 * a0 + l in lane l; clamped past n), then each pair's lane is broadcast and only the
 * weights and the mix run per output, VW times per vector. */
QP_INLINE void qp_slerp_grid_group(long n, long m, long a0, long j0, __global const real *q0,
                                   __global const real *q1, __global const real *t, __global real *out,
                                   __global int *bad, int check, int stream) {
    qp_slerp_state s;
    qp_slerp_begin(&s, qp_ld4(q0, a0, n), qp_ld4(q1, a0, n), QP_R(0));
    qp_slerp_run(&s, 1); /* units, flip, phi (and weights for t = 0, unused) of VW pairs */
    if (check && j0 == 0) qp_report(bad, a0, s.bad);
    /* the pairs' lanes, to broadcast from */
    qp_lanes px, py, pz, pw, rx, ry, rz, rw, ph, id;
    qp_ilanes bd;
    px.v = s.p.x, py.v = s.p.y, pz.v = s.p.z, pw.v = s.p.w;
    rx.v = s.r.x, ry.v = s.r.y, rz.v = s.r.z, rw.v = s.r.w;
    ph.v = s.phi, id.v = s.inv_d, bd.v = s.bad;
    realv tt[QP_SLERP_BLOCKS];
    for (int blk = 0; blk < QP_SLERP_BLOCKS; ++blk) tt[blk] = qp_ld1(t, min(j0 + blk * VW, m - 1), m);
    int lanes = (int)min((long)VW, n - a0);
    for (int l = 0; l < lanes; ++l) {
        qp_quat p = {QP_R(px.s[l]), QP_R(py.s[l]), QP_R(pz.s[l]), QP_R(pw.s[l])};
        qp_quat r = {QP_R(rx.s[l]), QP_R(ry.s[l]), QP_R(rz.s[l]), QP_R(rw.s[l])};
        realv phi = QP_R(ph.s[l]), inv_d = QP_R(id.s[l]);
        intv badl = (intv)(bd.s[l]);
        __global real *row = out + 4 * (a0 + l) * m;
        for (int blk = 0; blk < QP_SLERP_BLOCKS; ++blk) {
            long j = j0 + blk * VW;
            if (j >= m) break;
            realv w0, w1;
            intv far;
            qp_slerp_weights(tt[blk], phi, inv_d, &w0, &w1, &far);
            if (QP_ANY(far)) qp_slerp_weights_far(tt[blk], phi, inv_d, far, &w0, &w1);
            qp_quat o = qp_nan_where(badl, qp_slerp_mix(p, r, w0, w1));
            if (stream)
                qp_st4_stream(row, j, m, o);
            else
                qp_st4(row, j, m, o);
        }
    }
}
#endif

__kernel void qp_slerp_grid(long n, long m, __global const real *q0, __global const real *q1, __global const real *t,
                            __global real *out, __global int *bad, int check) {
#if VW == 1
    long o = get_global_id(0);
    if (o >= n * m) return;
    long pair = o / m;
    long j0 = o - pair * m;
    qp_slerp_state s;
    qp_slerp_begin(&s, qp_ld4(q0, pair, n), qp_ld4(q1, pair, n), QP_R(0));
    qp_slerp_run(&s, 1); /* units, flip, phi (and weights for t = 0, unused) */
    if (check) qp_report(bad, pair, s.bad);
    __global real *row = out + 4 * pair * m;
    realv tt = qp_ld1(t, j0, m), w0, w1;
    intv far;
    qp_slerp_weights(tt, s.phi, s.inv_d, &w0, &w1, &far);
    if (QP_ANY(far)) qp_slerp_weights_far(tt, s.phi, s.inv_d, far, &w0, &w1);
    qp_st4(row, j0, m, qp_nan_where(s.bad, qp_slerp_mix(s.p, s.r, w0, w1)));
#else
    long j0 = get_global_id(0) * (long)(QP_SLERP_BLOCKS * VW);
    long a0 = get_global_id(1) * (long)(QP_GRID_GROUPS * VW);
    if (j0 >= m) return;
    const int stream = n * m * 4 * (long)sizeof(real) >= QP_STREAM_MIN_BYTES;
    for (int g = 0; g < QP_GRID_GROUPS && a0 < n; ++g, a0 += VW)
        qp_slerp_grid_group(n, m, a0, j0, q0, q1, t, out, bad, check, stream);
    if (stream) qp_stream_fence();
#endif
}

/* ------------------------------------------------------------------------- rotation vectors, angles, signs */

/* w < 0, or w == 0 and the first nonzero of (x, y, z) negative: negated (SciPy's canonical form) */
__kernel void qp_canonical(long n, __global const real *q, __global real *out) {
    QP_BEGIN
    qp_quat a = qp_ld4(q, e0, n);
    realv z = QP_R(0);
    intv neg = (a.w < z) | ((a.w == z) & ((a.x < z) | ((a.x == z) & ((a.y < z) | ((a.y == z) & (a.z < z))))));
    qp_st4(out, e0, n, qp_select(neg, qp_neg(a), a));
}

/* the log map: theta / |r| * r with theta = 2 atan2(|r|, w) after w >= 0; 2 / w * r at r = 0 */
__kernel void qp_to_rotvec(long n, __global const real *q, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u = qp_unit(qp_ld4(q, e0, n), &badm);
    u = qp_select(u.w < QP_R(0), qp_neg(u), u);
    qp_vec3 r = {u.x, u.y, u.z};
    realv len = qp_length3(r);
    intv zero = len == QP_R(0);
    realv factor = zero ? QP_R(2) / u.w : QP_R(2) * qp_atan2_pos(len, u.w) / (zero ? QP_R(1) : len);
    if (check) qp_report(bad, e0, badm);
    qp_st3(out, e0, n, qp_nan_where3(badm, qp_scale3(r, factor)));
}

/* the exp map: (1/2 sinc(theta/2) v, cos(theta/2)), theta = |v|; bad: a non-finite component */
__kernel void qp_from_rotvec(long n, __global const real *rotvec, __global real *out, __global int *bad, int check) {
    QP_BEGIN
    qp_vec3 v = qp_ld3(rotvec, e0, n);
    intv badm = qp_nonfinite(v.x) | qp_nonfinite(v.y) | qp_nonfinite(v.z);
    realv ha = QP_R(0.5) * qp_length3(v);
    realv s, c;
    qp_sincos(ha, &s, &c);
    realv sinc = ha > QP_R(QP_POLY_XMAX) ? s / ha : qp_sinc_w(ha * ha);
    qp_quat r = {QP_R(0.5) * sinc * v.x, QP_R(0.5) * sinc * v.y, QP_R(0.5) * sinc * v.z, c};
    if (check) qp_report(bad, e0, badm);
    qp_st4(out, e0, n, qp_nan_where(badm, r));
}

/* twice the angle between the units on one hemisphere: 4 atan2(|p - r|, |p + r|), in [0, pi] */
__kernel void qp_angle_between(long n, __global const real *a, __global const real *b, __global real *out,
                               __global int *bad, int check) {
    QP_BEGIN
    intv bad0, bad1;
    qp_quat u0, u1;
    qp_quat p = qp_unit_scaled(qp_ld4(a, e0, n), &bad0, &u0);
    qp_quat r = qp_unit_scaled(qp_ld4(b, e0, n), &bad1, &u1);
    r = qp_select(qp_flip(p, r, u0, u1), qp_neg(r), r);
    qp_quat dm = {p.x - r.x, p.y - r.y, p.z - r.z, p.w - r.w};
    qp_quat dp = {p.x + r.x, p.y + r.y, p.z + r.z, p.w + r.w};
    realv angle = QP_R(4) * qp_atan_le1(sqrt(qp_dot4(dm, dm)), sqrt(qp_dot4(dp, dp)));
    intv badm = bad0 | bad1;
    if (check) qp_report(bad, e0, badm);
    qp_st1(out, e0, n, badm ? QP_NAN : angle);
}

/* ------------------------------------------------------------------------- poses (q, p), T = [R(q) p; 0 1] */

/* T_a T_b = (a b, R(a) pb + pa) */
__kernel void qp_pose_multiply(long n, __global const real *qa, __global const real *pa, __global const real *qb,
                               __global const real *pb, __global real *out_q, __global real *out_p,
                               __global int *bad, int check) {
    QP_BEGIN
    intv bad0, bad1;
    qp_quat u;
    realv s;
    qp_quat a = qp_pose_rotation(qp_ld4(qa, e0, n), &bad0, &u, &s);
    qp_quat b = qp_unit(qp_ld4(qb, e0, n), &bad1);
    qp_vec3 p = qp_add3(qp_rotated(u, s, qp_ld3(pb, e0, n)), qp_ld3(pa, e0, n));
    intv badm = bad0 | bad1;
    if (check) qp_report(bad, e0, badm);
    qp_st4(out_q, e0, n, qp_nan_where(badm, qp_mul(a, b)));
    qp_st3(out_p, e0, n, qp_nan_where3(badm, p));
}

/* T^-1 = (conj q, -R(q)^T p) */
__kernel void qp_pose_inverse(long n, __global const real *q, __global const real *p, __global real *out_q,
                              __global real *out_p, __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u;
    realv s;
    qp_quat a = qp_pose_rotation(qp_ld4(q, e0, n), &badm, &u, &s);
    qp_vec3 r = qp_rotated(qp_conj(u), s, qp_ld3(p, e0, n));
    qp_vec3 minus = {-r.x, -r.y, -r.z};
    if (check) qp_report(bad, e0, badm);
    qp_st4(out_q, e0, n, qp_nan_where(badm, qp_conj(a)));
    qp_st3(out_p, e0, n, qp_nan_where3(badm, minus));
}

/* T_a^-1 T_b = (conj(a) b, R(a)^T (pb - pa)) */
__kernel void qp_relative_pose(long n, __global const real *qa, __global const real *pa, __global const real *qb,
                               __global const real *pb, __global real *out_q, __global real *out_p,
                               __global int *bad, int check) {
    QP_BEGIN
    intv bad0, bad1;
    qp_quat u;
    realv s;
    qp_quat a = qp_pose_rotation(qp_ld4(qa, e0, n), &bad0, &u, &s);
    qp_quat b = qp_unit(qp_ld4(qb, e0, n), &bad1);
    qp_vec3 p = qp_rotated(qp_conj(u), s, qp_sub3(qp_ld3(pb, e0, n), qp_ld3(pa, e0, n)));
    intv badm = bad0 | bad1;
    if (check) qp_report(bad, e0, badm);
    qp_st4(out_q, e0, n, qp_nan_where(badm, qp_mul(qp_conj(a), b)));
    qp_st3(out_p, e0, n, qp_nan_where3(badm, p));
}

/* R(q) x + p */
__kernel void qp_transform_points(long n, __global const real *q, __global const real *p, __global const real *x,
                                  __global real *out, __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat u;
    realv s;
    qp_rotation_of(qp_ld4(q, e0, n), &badm, &u, &s);
    qp_vec3 r = qp_add3(qp_rotated(u, s, qp_ld3(x, e0, n)), qp_ld3(p, e0, n));
    if (check) qp_report(bad, e0, badm);
    qp_st3(out, e0, n, qp_nan_where3(badm, r));
}

/* (r, d) = (q, 1/2 (p, 0) q), 8 reals per element */
__kernel void qp_to_dual_quaternion(long n, __global const real *q, __global const real *p, __global real *out,
                                    __global int *bad, int check) {
    QP_BEGIN
    intv badm;
    qp_quat r = qp_unit(qp_ld4(q, e0, n), &badm);
    qp_vec3 t = qp_scale3(qp_ld3(p, e0, n), QP_R(0.5));
    qp_quat pure = {t.x, t.y, t.z, QP_R(0)};
    qp_quat d = qp_mul(pure, r);
    realv m[8] = {r.x, r.y, r.z, r.w, d.x, d.y, d.z, d.w};
    for (int k = 0; k < 8; ++k) m[k] = badm ? QP_NAN : m[k];
    if (check) qp_report(bad, e0, badm);
    qp_stk(out, 8, e0, n, m);
}

/* (r / |r|, 2 vec(d conj(r)) / |r|^2), with u = r s (s a power of two): 2 s vec(d conj(u)) / u.u */
__kernel void qp_from_dual_quaternion(long n, __global const real *dq, __global real *out_q, __global real *out_p,
                                      __global int *bad, int check) {
    QP_BEGIN
    realv c[8];
    qp_ldk(dq, 8, e0, n, c);
    qp_quat r = {c[0], c[1], c[2], c[3]}, d = {c[4], c[5], c[6], c[7]};
    realv sc = qp_pow2_scale(qp_maxabs4(r));
    qp_quat u = qp_scale(r, sc);
    realv uu = qp_dot4(u, u);
    intv badm = qp_bad_uu(uu);
    qp_quat e = qp_mul(d, qp_conj(u));
    realv k = QP_R(2) / uu;
    qp_vec3 p = {(e.x * sc) * k, (e.y * sc) * k, (e.z * sc) * k};
    if (check) qp_report(bad, e0, badm);
    qp_st4(out_q, e0, n, qp_nan_where(badm, qp_scale(u, QP_R(1) / sqrt(uu))));
    qp_st3(out_p, e0, n, qp_nan_where3(badm, p));
}

/* ------------------------------------------------------------------------- screw interpolation */

__kernel void qp_sclerp(long n, __global const real *qa, __global const real *pa, __global const real *qb,
                        __global const real *pb, __global const real *t, __global real *out_q, __global real *out_p,
                        __global int *bad, int check) {
    QP_BEGIN
    qp_screw s;
    qp_screw_setup(&s, qp_ld4(qa, e0, n), qp_ld3(pa, e0, n), qp_ld4(qb, e0, n), qp_ld3(pb, e0, n));
    qp_quat q;
    qp_vec3 p;
    qp_screw_at(&s, qp_ld1(t, e0, n), &q, &p);
    if (check) qp_report(bad, e0, s.bad);
    qp_st4(out_q, e0, n, qp_nan_where(s.bad, q));
    qp_st3(out_p, e0, n, qp_nan_where3(s.bad, p));
}

/* Components k < K of the rows rows[l] of p, lane l (a gather: lanes of a grid read different pairs) */
QP_INLINE void qp_gather(__global const real *p, const int K, const long *rows, realv *c) {
#if VW == 1
    for (int k = 0; k < K; ++k) c[k] = p[rows[0] * K + k];
#else
    qp_lanes u[4];
    for (int l = 0; l < VW; ++l)
        for (int k = 0; k < K; ++k) u[k].s[l] = p[rows[l] * K + k];
    for (int k = 0; k < K; ++k) c[k] = u[k].v;
#endif
}

/* the smallest rows[l] of the bad lanes (the pair index of a grid) */
QP_INLINE void qp_report_rows(__global int *bad, intv badm, const long *rows) {
#if VW == 1
    if (badm) atomic_min(bad, (int)rows[0]);
#else
    if (any(badm)) {
        qp_ilanes u;
        u.v = badm;
        int first = INT_MAX;
        for (int l = 0; l < VW; ++l) first = u.s[l] ? min(first, (int)rows[l]) : first;
        atomic_min(bad, first);
    }
#endif
}

/* out[a, b] = sclerp(pair a, t[b]), (n, m, 4) and (n, m, 3): the VW consecutive flat outputs
 * [e0, e0 + VW) per work-item, each lane gathering its pair (the screw set up per output); the
 * reported bad index is the pair a. */
__kernel void qp_sclerp_grid(long n, long m, __global const real *qa, __global const real *pa,
                             __global const real *qb, __global const real *pb, __global const real *t,
                             __global real *out_q, __global real *out_p, __global int *bad, int check) {
    long total = n * m;
    long e0 = get_global_id(0) * (long)VW;
    if (e0 >= total) return;
    long pair[VW], time[VW];
    for (int l = 0; l < VW; ++l) {
        long o = min(e0 + l, total - 1);
        pair[l] = o / m;
        time[l] = o - pair[l] * m;
    }
    realv c[4], d[4], e[3], f[3], tt[1];
    qp_gather(qa, 4, pair, c);
    qp_gather(qb, 4, pair, d);
    qp_gather(pa, 3, pair, e);
    qp_gather(pb, 3, pair, f);
    qp_gather(t, 1, time, tt);
    qp_quat a = {c[0], c[1], c[2], c[3]}, b = {d[0], d[1], d[2], d[3]};
    qp_vec3 p0 = {e[0], e[1], e[2]}, p1 = {f[0], f[1], f[2]};
    qp_screw s;
    qp_screw_setup(&s, a, p0, b, p1);
    qp_quat q;
    qp_vec3 p;
    qp_screw_at(&s, tt[0], &q, &p);
    if (check) qp_report_rows(bad, s.bad, pair);
    qp_st4(out_q, e0, total, qp_nan_where(s.bad, q));
    qp_st3(out_p, e0, total, qp_nan_where3(s.bad, p));
}
