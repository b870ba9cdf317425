"""Hypothesis fuzzing of every public function on every backend.

Inputs are arbitrary float32/float64 arrays: any float (subnormals, ±0, NaN,
±inf, huge values) mixed with a pool of special values, odd batch shapes
(empty, 0-d, non-broadcasting), now and then a wrong trailing dimension or
Euler sequence, and ``check`` True or False.  Every call must either

* raise ``ValueError`` or ``TypeError`` with a message, never the "internal
  error" one (a kernel flagging an element the host finds valid), and the same
  error the NumPy reference raises for the same input; or
* return arrays of the broadcast shape and the compute dtype that are finite
  wherever the float64 reference of the same inputs is finite and
  representable, close to it, and NaN exactly where ``check=False`` hides a
  bad element.

No other exception type, no crash (a segfault would kill the run), no hang
(``faulthandler`` aborts a test stuck for 120 s).  Subnormal inputs are held
to the same rules on every backend, Dr.Jit's flush-to-zero workers included.

Example counts: the hypothesis profile's per (function, backend), 19
functions × 4 backends (see the report at the end of a run with ``-s``): 50
under ``ci`` (fixed seed, CI's default) and ``dev`` (random, the default
elsewhere), 300 under ``soak`` (``QUATPOSE_HYPOTHESIS_PROFILE=soak``; the
profiles are in support.py, the commands in tests/README.md).
"""
from __future__ import annotations

import faulthandler

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import quatpose
from quatpose import _backends as registry
from quatpose import _validation as v

SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                          HealthCheck.function_scoped_fixture])

FUNCTIONS = ("multiply", "conjugate", "inverse", "norm", "normalize", "left_matrix", "right_matrix", "rotate",
             "to_matrix", "to_matrix4", "from_matrix", "from_frame", "from_axis_angle", "to_axis_angle",
             "from_euler", "to_euler", "nlerp", "slerp", "slerp_grid")

#: argument kinds per function: q quaternion (...,4), v 3-vector (...,3), m matrix (...,3,3) or (...,4,4),
#: s per-element scalar (...), g grid quaternion (...,1,4), T grid times (M,)
SIGNATURES = {
    "multiply": "qq", "conjugate": "q", "inverse": "q", "norm": "q", "normalize": "q", "left_matrix": "q",
    "right_matrix": "q", "rotate": "qv", "to_matrix": "q", "to_matrix4": "qv", "from_matrix": "m",
    "from_frame": "vv", "from_axis_angle": "vs", "to_axis_angle": "q", "from_euler": "v", "to_euler": "q",
    "nlerp": "qqs", "slerp": "qqs", "slerp_grid": "ggT",
}
UNCHECKED = {"multiply", "conjugate", "norm", "left_matrix", "right_matrix"}
SEQUENCES = ["xyz", "ZYX", "xyx", "XZX", "zyz", "YXY"]
BAD_SEQUENCES = ["xYz", "xxy", "ab", "", "xyzx"]


def _special(dtype) -> list[float]:
    """Edge values, each rounded to ``dtype`` first: hypothesis refuses an element the array cannot hold exactly."""
    f = np.finfo(dtype)
    values = [0.0, -0.0, 1.0, -1.0, 0.5, f.smallest_subnormal, -f.smallest_subnormal, f.smallest_normal,
              1e-30, -1e-30, 1e30, -1e30, f.max, -f.max, np.nan, np.inf, -np.inf, v.PARAMETER_LIMIT[np.dtype(dtype)],
              3.0, -2.5]
    return [float(np.dtype(dtype).type(x)) for x in values]


@st.composite
def cases(draw, function: str):
    dtype = np.dtype(draw(st.sampled_from([np.float32, np.float64])))
    width = 32 if dtype == np.float32 else 64
    elements = st.one_of(st.floats(width=width, allow_nan=True, allow_infinity=True, allow_subnormal=True),
                         st.sampled_from(_special(dtype)),
                         st.floats(-2, 2, width=width))  # ordinary values, so that valid calls happen too
    batch = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
    args = []
    for kind in SIGNATURES[function]:
        shape = batch if draw(st.integers(0, 9)) else draw(hnp.array_shapes(min_dims=0, max_dims=2, max_side=3))
        if kind == "T":
            shape = (draw(st.integers(0, 5)),)
        elif kind == "g":
            shape = shape + (1,)
        trailing = {"q": (4,), "g": (4,), "v": (3,), "s": (), "T": ()}.get(kind)
        if kind == "m":
            trailing = draw(st.sampled_from([(3, 3), (3, 3), (4, 4)]))
        if trailing and not draw(st.integers(0, 11)):
            trailing = trailing[:-1] + (draw(st.sampled_from([0, 1, 2, 5])),)  # a wrong trailing dimension
        args.append(draw(hnp.arrays(dtype, shape + trailing, elements=elements)))
    if function in ("from_euler", "to_euler"):
        seq = draw(st.sampled_from(SEQUENCES + BAD_SEQUENCES if not draw(st.integers(0, 7)) else SEQUENCES))
        args.insert(0 if function == "from_euler" else 1, seq)
    return dtype, tuple(args), draw(st.booleans())


def call(function: str, args, backend: str, check: bool):
    kwargs = {"backend": backend} if function in UNCHECKED else {"backend": backend, "check": check}
    name = "slerp" if function == "slerp_grid" else function
    return getattr(quatpose, name)(*args, **kwargs)


def _outputs(result) -> tuple[np.ndarray, ...]:
    return result if isinstance(result, tuple) else (result,)


def _euler_rotation(seq, angles):
    return quatpose.to_matrix(quatpose.from_euler(seq, angles.astype(np.float64), backend="numpy", check=False),
                              backend="numpy", check=False)


def _compare(function, args, got, want, dtype, t_scale, rows=None) -> None:
    """got (backend, dtype) against want (reference in float64 on the same inputs), on ``rows`` (a batch mask)."""
    if rows is not None:
        got, want = tuple(g[rows] for g in got), tuple(w[rows] for w in want)
        args = tuple(np.broadcast_to(a, rows.shape + np.shape(a)[-1:])[rows] if isinstance(a, np.ndarray) and
                     function == "rotate" else a for a in args)
    big = float(np.finfo(dtype).max)
    tol = (1e-4 if dtype == np.float32 else 1e-9) * t_scale
    floor = float(np.finfo(dtype).smallest_normal)
    for g, w in zip(got, want):
        with np.errstate(invalid="ignore", over="ignore"):
            representable = np.isfinite(w) & (np.abs(w) < big)
        if function == "rotate":  # documented: vectors beyond max/16 may overflow inside the formula
            vec = np.broadcast_to(args[1], g.shape)
            representable &= ~(np.abs(vec).max(axis=-1, keepdims=True) > big / 16)
        if function == "multiply":  # documented: products of components beyond the dtype's range may overflow
            a, b = (np.abs(np.broadcast_to(x, g.shape).astype(np.float64)).max(axis=-1, keepdims=True) for x in args)
            representable &= ~(a * b > big / 4)
        assert np.isfinite(g[representable]).all(), f"{function}: non-finite output where the result is finite"
        assert not np.isfinite(g[np.isnan(w)]).any(), f"{function}: a finite value where the reference has NaN"
        if function == "to_euler":  # single angles are ill-conditioned near gimbal lock: compare rotations
            rows = np.isfinite(g.reshape(-1, 3)).all(axis=-1)
            if rows.any():
                seq = args[1]
                err = np.abs(_euler_rotation(seq, g.reshape(-1, 3)[rows])
                             - _euler_rotation(seq, w.reshape(-1, 3)[rows]))
                assert err.max() <= 100 * tol, f"to_euler: rotation error {err.max():.3g}"
            continue
        gg = np.where(representable, g, 0).astype(np.float64)
        ww = np.where(representable, w, 0)
        scale = np.abs(ww).max() if ww.size else 0.0
        if function in ("from_matrix", "from_frame"):  # w >= 0 is a sign decision at w ≈ 0 (180°): q ≡ -q
            err = np.minimum(np.abs(gg - ww).max(axis=-1, keepdims=True), np.abs(gg + ww).max(axis=-1, keepdims=True))
        else:
            err = np.abs(gg - ww)
        assert (err <= tol * scale + floor).all() if err.size else True, (
            f"{function}: error {err.max():.3g} (scale {scale:.3g})")


def _compare_axis_angle(got, want, dtype) -> None:
    (axis, angle), (axis_w, angle_w) = got, want
    ok = np.isfinite(angle_w)
    assert np.isfinite(angle[ok]).all() and np.isfinite(axis[ok]).all(), "to_axis_angle: non-finite output"
    assert (angle[ok] >= 0).all() and (angle[ok] <= np.float32(np.pi)).all(), "to_axis_angle: angle outside [0, π]"
    q = quatpose.from_axis_angle(axis[ok].astype(np.float64), angle[ok].astype(np.float64), backend="numpy")
    q_w = quatpose.from_axis_angle(axis_w[ok].astype(np.float64), angle_w[ok].astype(np.float64), backend="numpy")
    err = np.minimum(np.abs(q - q_w).max(axis=-1, initial=0), np.abs(q + q_w).max(axis=-1, initial=0))
    assert (err <= (1e-5 if dtype == np.float32 else 1e-11)).all(), f"to_axis_angle: rotation error {err.max():.3g}"


@pytest.fixture(autouse=True)
def _no_hang():
    faulthandler.dump_traceback_later(120, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


COUNTS: dict[str, int] = {}


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    total = sum(COUNTS.values())
    print(f"\nfuzz examples: {total} in all; " + ", ".join(f"{k} {n}" for k, n in sorted(COUNTS.items())))


def _dtype_supported(backend: str, dtype: np.dtype) -> bool:
    module, device = registry.resolve(backend, np.dtype(np.float32), 1)
    return module.supports_dtype(device, dtype)


def _make(function: str):
    @SETTINGS
    @given(case=cases(function))
    def test(any_backend, case):
        dtype, args, check = case
        backend = any_backend
        if not _dtype_supported(backend, dtype):
            return
        COUNTS[f"{function}/{backend}"] = COUNTS.get(f"{function}/{backend}", 0) + 1
        try:
            got = call(function, args, backend, check)
        except (ValueError, TypeError) as exc:
            message = str(exc)
            assert message, f"{function}: {type(exc).__name__} without a message"
            assert "internal error" not in message, message
            if backend != "numpy" and function not in ("from_matrix", "from_frame"):
                # (matrix acceptance is a tolerance test, computed in float32 by float32 kernels)
                with pytest.raises(type(exc)) as ref:
                    call(function, args, "numpy", check)
                assert str(ref.value) == message, "the backend and the NumPy reference word the error differently"
            return
        if function == "to_axis_angle":  # at angle π the axis sign is free: compare rotations
            _compare_axis_angle(got, call(function, args, "numpy", False), dtype)
        got = _outputs(got)
        # the reference on the same inputs (it computes in float64 and rounds once to their dtype), with the
        # same check unless matrix acceptance (a float32 tolerance test in float32 kernels) may differ
        ref_check = check and function not in ("from_matrix", "from_frame")
        want = _outputs(call(function, args, "numpy", ref_check))
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g.shape == w.shape, f"{function}: shape {g.shape}, expected {w.shape}"
            assert g.dtype == dtype, f"{function}: dtype {g.dtype}, expected {dtype}"
        if function == "to_axis_angle" or (function in ("from_matrix", "from_frame") and not check):
            return  # check=False does not look at matrices: a non-rotation gives an unspecified quaternion
        if function in ("nlerp", "slerp", "slerp_grid"):
            t = np.abs(args[2].astype(np.float64))
            t_scale = max(1.0, float(np.max(np.where(t <= v.PARAMETER_LIMIT[dtype], t, 0), initial=0.0)))
        else:
            t_scale = 1.0
        with np.errstate(all="ignore"):
            if function in ("nlerp", "slerp", "slerp_grid"):
                # The hemisphere rule (negate q1 when q0·q1 < 0) is a discontinuity; where |q̂0·q̂1| is below the
                # dtype's normal range the sign of the dot is rounding noise, and either side is a valid answer.
                q0, q1 = (np.asarray(a, np.float64) for a in args[:2])
                u0 = q0 / np.abs(q0).max(axis=-1, keepdims=True)  # robust: no overflow for 1e300 components
                u1 = q1 / np.abs(q1).max(axis=-1, keepdims=True)
                n0 = u0 / np.linalg.norm(u0, axis=-1, keepdims=True)
                n1 = u1 / np.linalg.norm(u1, axis=-1, keepdims=True)
                tie = np.abs(np.sum(n0 * n1, axis=-1)) < np.finfo(dtype).smallest_normal
                if tie.any():
                    out_batch = got[0].shape[:-1]
                    tie = np.broadcast_to(tie, out_batch)
                    _compare(function, args, got, want, dtype, t_scale, rows=~tie)
                    t = np.asarray(args[2], np.float64)
                    if function == "slerp_grid":
                        n0, n1, t = n0[..., 0, None, :], n1[..., 0, None, :], t[:, None]
                    else:
                        t = t[..., None]
                    n0, n1 = np.broadcast_to(n0, out_batch + (4,)), np.broadcast_to(n1, out_batch + (4,))
                    t = np.broadcast_to(t, out_batch + (1,))
                    for side in (1.0, -1.0):  # |q̂0·q̂1| ~ 0: φ = π/2 on either side
                        if function == "nlerp":
                            c = (1 - t) * n0 + side * t * n1
                            cand = c / np.linalg.norm(c, axis=-1, keepdims=True)
                        else:
                            cand = n0 * np.cos(t * np.pi / 2) + side * n1 * np.sin(t * np.pi / 2)
                        err = np.abs(got[0].astype(np.float64) - cand).max(axis=-1)
                        if side == 1.0:
                            best = err
                        else:
                            best = np.minimum(best, err)
                    scale = max(1.0, float(np.max(np.abs(t), initial=0.0)))
                    bound = (1e-4 if dtype == np.float32 else 1e-9) * scale
                    with np.errstate(invalid="ignore"):
                        ok = (best <= bound) | ~np.isfinite(best)
                    assert ok[tie].all(), f"{function}: a hemisphere tie matches neither side"
                    return
            _compare(function, args, got, want, dtype, t_scale)

    test.__name__ = f"test_fuzz_{function}"
    test.__doc__ = f"Fuzz {function} on every backend: a documented error or a finite, correct result."
    return test


for _function in FUNCTIONS:
    globals()[f"test_fuzz_{_function}"] = _make(_function)
