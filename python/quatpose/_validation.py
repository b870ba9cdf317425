"""Validation at the public boundary, shared by every backend.

Everything a user can get wrong is caught here, once, before a backend runs:
array-ness, dtype, trailing shapes and broadcasting.  Element-wise problems
(zero-norm or non-finite quaternions, non-rotation matrices) are detected
inside the kernels, which only report the smallest bad flat index; the
functions ``explain_*`` below turn that index into the error message by
looking at that one element on the host.
"""
from __future__ import annotations

from typing import Any, Iterable, Sequence

import numpy as np

#: Tolerance on ``max |mᵀm − I|`` for a matrix to count as orthonormal, per dtype.
#: Loose enough for matrices read back from 6-digit text files, tight enough to
#: refuse scaled or sheared matrices.  ``orthonormalize=True`` accepts anything.
ORTHONORMAL_TOL: dict[np.dtype, float] = {
    np.dtype(np.float32): 1e-4,
    np.dtype(np.float64): 1e-5,
}

#: Largest magnitude accepted for per-element scalar parameters: interpolation
#: times ``t`` (nlerp, slerp) and angles in radians (from_axis_angle, from_euler).
#: Beyond it the kernels' sine/cosine (Dr.Jit's and PoCL's argument reduction)
#: lose accuracy and slerp's extrapolation error (about |t|·ε) is no longer
#: small, so such values are refused (``check=True``) or give NaN
#: (``check=False``) instead of a silently wrong result.  See docs/errors.md.
PARAMETER_LIMIT: dict[np.dtype, float] = {
    np.dtype(np.float32): 1e4,
    np.dtype(np.float64): 1e8,
}

EULER_AXES = "xyz"


def _shape_str(shape: Sequence[int]) -> str:
    if len(shape) == 1:
        return f"({shape[0]},)"
    return "(" + ", ".join(str(s) for s in shape) + ")"


def plain_repr(value: Any) -> str:
    """``repr(value)``, but a NumPy scalar as the plain value a user writes (``1305031105.498583``,
    ``nan``, ``77``, ``True``, ``'x'``; a float32 with the shortest digits that identify it), never
    NumPy 2's ``np.float64(1305031105.498583)``."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (np.number, np.bool_)):
        return str(value)
    if isinstance(value, np.generic):
        return repr(value.item())
    return repr(value)


def _index_str(index: Sequence[int]) -> str:
    return ", ".join(str(int(i)) for i in index)


def _first(bad: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))


def check_finite(name: str, array: np.ndarray) -> None:
    """ValueError naming the first NaN or inf of ``array`` (its index and value)."""
    bad = ~np.isfinite(array)
    if bad.any():
        idx = _first(bad)
        raise ValueError(f"`{name}` is non-finite (NaN or inf) at index {_index_str(idx)}: {plain_repr(array[idx])}.")


def check_increasing_times(name: str, times: np.ndarray) -> None:
    """Keyframe times (K,) or (B, K): finite and strictly increasing per trajectory (the last axis), else
    ValueError naming the first bad index and its values (for (B, K): index (trajectory, keyframe))."""
    check_finite(name, times)
    bad = ~(np.diff(times, axis=-1) > 0)
    if bad.any():
        idx = _first(bad)
        later = idx[:-1] + (idx[-1] + 1,)
        where = f" (trajectory {idx[0]})" if times.ndim == 2 else ""
        raise ValueError(
            f"`{name}` must be strictly increasing per trajectory, but {name}[{_index_str(later)}] = "
            f"{plain_repr(times[later])} <= {name}[{_index_str(idx)}] = {plain_repr(times[idx])}{where}."
        )


def _trailing_str(trailing: Sequence[int]) -> str:
    return "(..., " + ", ".join(str(s) for s in trailing) + ")" if trailing else "(...)"


def _device_of(value: Any) -> str | None:
    """A name for the device of an array that does not live in host memory, else None."""
    if isinstance(value, np.ndarray):
        return None
    if hasattr(value, "__cuda_array_interface__"):
        return "a CUDA device"
    dlpack_device = getattr(value, "__dlpack_device__", None)
    if callable(dlpack_device):
        try:
            kind, index = dlpack_device()
        except Exception:  # noqa: BLE001 - an odd object: let np.asarray decide
            return None
        if int(kind) not in (1, 3):  # kDLCPU, kDLCUDAHost
            return f"DLPack device type {int(kind)} (index {int(index)})"
    return None


def as_numeric_array(name: str, value: Any) -> np.ndarray:
    """``np.asarray(value)``, refusing anything that is not real numbers in host memory."""
    device = _device_of(value)
    if device is not None:
        raise TypeError(
            f"Expected `{name}` to be an array in host memory, got a {type(value).__name__} on {device}; quatpose takes "
            f"NumPy (host) arrays and moves data to its backend's device itself: copy it to the host first "
            f"(e.g. `x.numpy()` for Warp, `x.cpu().numpy()` for PyTorch, `cupy.asnumpy(x)` for CuPy)."
        )
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, RuntimeError) as exc:  # ragged nested lists, odd objects, device tensors
        raise TypeError(f"Expected `{name}` to be an array of real numbers, got {type(value).__name__}: {exc}") from None
    check_real_dtype(name, array.dtype, f", e.g. `{name}.astype(np.float32)`")
    return array


def check_real_dtype(name: str, dtype: np.dtype, cast_example: str = "") -> np.dtype:
    """``dtype`` if an op takes it (float32, float64 or an integer dtype), else TypeError.

    The one dtype rule of every input path (NumPy here, native arrays in
    :mod:`quatpose._native`); ``cast_example`` follows "cast it first" in the message.
    """
    kind = dtype.kind
    if kind in "iu" or (kind == "f" and dtype in (np.float32, np.float64)):
        return dtype
    if kind == "f":
        raise TypeError(
            f"Expected `{name}` to have dtype float32 or float64 (or an integer dtype), got {dtype}; "
            f"cast it first{cast_example}."
        )
    raise TypeError(f"Expected `{name}` to be an array of real numbers, got dtype {dtype}.")


def compute_dtype(values: Iterable[Any], arrays: Iterable[np.ndarray]) -> np.dtype:
    """The dtype an op computes in.

    Only arguments that already are arrays with a floating dtype decide it
    (NumPy's promotion among them: float32 with float64 gives float64); Python
    scalars and lists are "weak" and follow, as in NumPy 2 (NEP 50).  When no
    argument decides, the result is float64 (so integer input computes in
    float64).
    """
    decided = [a.dtype for v, a in zip(values, arrays) if hasattr(v, "dtype") and a.dtype.kind == "f"]
    if not decided:
        return np.dtype(np.float64)
    return np.result_type(*decided)


def check_trailing(name: str, array: np.ndarray, trailing: tuple[int, ...]) -> tuple[int, ...]:
    """Return the batch shape of ``array`` after checking its trailing dimensions."""
    n = len(trailing)
    if array.ndim < n or tuple(array.shape[array.ndim - n :]) != trailing:
        raise ValueError(f"Expected `{name}` to have shape {_trailing_str(trailing)}, got {_shape_str(array.shape)}.")
    return tuple(array.shape[: array.ndim - n])


def broadcast_batch(named_batches: Sequence[tuple[str, tuple[int, ...]]]) -> tuple[int, ...]:
    try:
        return tuple(np.broadcast_shapes(*(b for _, b in named_batches)))
    except ValueError:
        listing = ", ".join(f"`{n}` {_shape_str(b)}" for n, b in named_batches)
        raise ValueError(f"Batch shapes do not broadcast: {listing}.") from None


def euler_sequence(seq: Any) -> str:
    """Validate a SciPy-style Euler sequence ("xyz" extrinsic, "XYZ" intrinsic)."""
    if not isinstance(seq, str):
        raise TypeError(f"Expected `seq` to be a string such as 'xyz' or 'ZYX', got {type(seq).__name__}.")
    lower = seq.lower()
    valid = (
        len(seq) == 3
        and (seq.islower() or seq.isupper())
        and all(c in EULER_AXES for c in lower)
        and lower[0] != lower[1]
        and lower[1] != lower[2]
    )
    if not valid:
        raise ValueError(
            f"Expected `seq` to be 3 axis letters from 'xyz', all lowercase (extrinsic) or all uppercase "
            f"(intrinsic), with no two consecutive axes equal, got {seq!r}."
        )
    return seq


def _where(index: int, batch_shape: tuple[int, ...]) -> str:
    if len(batch_shape) <= 1:
        return f"index {index}"
    return f"index {index} (batch index {tuple(int(i) for i in np.unravel_index(index, batch_shape))})"


def quaternion_problem(element: np.ndarray) -> str | None:
    if not np.all(np.isfinite(element)):
        return "is non-finite (NaN or inf)"
    if not np.any(element):
        return "has zero norm"
    return None


def explain_quaternions(
    index: int, batch_shape: tuple[int, ...], named_flat: Sequence[tuple[str, np.ndarray]]
) -> ValueError:
    """The error for a bad quaternion reported by a kernel at flat ``index``."""
    for name, flat in named_flat:
        problem = quaternion_problem(flat[index])
        if problem:
            return ValueError(
                f"`{name}` {problem} at {_where(index, batch_shape)}: {flat[index].tolist()}; "
                "rotations need finite, nonzero quaternions (pass check=False to get NaN there instead)."
            )
    return _inconsistent(index)


def explain_dual_quaternion(index: int, batch_shape: tuple[int, ...], name: str, flat: np.ndarray) -> ValueError:
    """The error for a dual quaternion whose real part (its rotation) is zero or non-finite."""
    element = np.asarray(flat[index])
    problem = quaternion_problem(element[:4])
    if problem:
        return ValueError(
            f"`{name}` has a real part that {problem} at {_where(index, batch_shape)}: {element.tolist()}; a pose's "
            "dual quaternion needs a finite, nonzero real part (pass check=False to get NaN there instead)."
        )
    return _inconsistent(index)


def explain_finite(index: int, batch_shape: tuple[int, ...], named_flat: Sequence[tuple[str, np.ndarray]]) -> ValueError:
    """The error for non-finite parameters (angles) or zero-norm axes."""
    for name, flat in named_flat:
        element = np.atleast_1d(flat[index])
        if not np.all(np.isfinite(element)):
            return ValueError(f"`{name}` is non-finite (NaN or inf) at {_where(index, batch_shape)}: {element.tolist()}.")
        if name == "axis" and not np.any(element):
            return ValueError(f"`axis` has zero norm at {_where(index, batch_shape)}; an axis must be a nonzero vector.")
    return _inconsistent(index)


def parameter_mask(array: np.ndarray, limit: float, trailing: int = 0) -> np.ndarray | None:
    """Bad elements of a per-element parameter: non-finite or ``|value| > limit``.

    ``array`` is the parameter as the caller gave it (before broadcasting);
    ``trailing`` dimensions belong to one element (3 Euler angles).  Valid input
    costs one min and one max reduction and returns None; otherwise the mask has
    shape ``array.shape[:ndim - trailing]``.
    """
    if array.size == 0:
        return None
    if array.dtype.kind in "iu":
        lo, hi = float(array.min()), float(array.max())
        if -limit <= lo and hi <= limit:
            return None
        bad = np.abs(array.astype(np.float64)) > limit
    else:
        if array.flags.c_contiguous:
            # One BLAS pass instead of two reductions: Σ t² <= limit² implies |t| <= limit
            # everywhere, and NaN or inf fail it (then the exact test below decides).
            flat = array.reshape(-1)
            with np.errstate(over="ignore", invalid="ignore"):
                sum_of_squares = float(np.dot(flat, flat))
            if sum_of_squares <= limit * limit:
                return None
        lo, hi = array.min(), array.max()  # NaN propagates through both
        if -limit <= lo and hi <= limit:
            return None
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(array) <= limit)
    if trailing:
        bad = bad.reshape(bad.shape[: bad.ndim - trailing] + (-1,)).any(axis=-1)
    return bad


def explain_parameter(index: int, batch_shape: tuple[int, ...], name: str, element: Any, limit: float,
                      dtype: np.dtype, hint: str) -> ValueError:
    """The error for a parameter (t, angle) that is non-finite or beyond ``PARAMETER_LIMIT``."""
    values = np.atleast_1d(np.asarray(element, dtype=np.float64)).tolist()
    shown = values[0] if len(values) == 1 else values
    where = _where(index, batch_shape)
    if not np.all(np.isfinite(values)):
        return ValueError(f"`{name}` is non-finite (NaN or inf) at {where}: {shown}.")
    return ValueError(
        f"`{name}` is out of range at {where}: {shown}; in {np.dtype(dtype).name} |{name}| must be <= {limit:g} "
        f"(beyond it results lose accuracy); {hint} (pass check=False to get NaN there instead)."
    )


def matrix_deviation(m: np.ndarray) -> float:
    """``max |mᵀm − I|`` of one 3×3 matrix, in float64."""
    m = np.asarray(m, dtype=np.float64)
    with np.errstate(all="ignore"):  # huge entries: inf, which is "not orthonormal" too
        return float(np.max(np.abs(m.T @ m - np.eye(3))))


def explain_matrix(index: int, batch_shape: tuple[int, ...], name: str, flat: np.ndarray, tol: float) -> ValueError:
    """The error for a matrix that is not a rotation, reported at flat ``index``."""
    m = flat[index]
    where = _where(index, batch_shape)
    if not np.all(np.isfinite(m)):
        return ValueError(f"`{name}` is non-finite (NaN or inf) at {where}.")
    deviation = matrix_deviation(m)
    if deviation > tol:
        return ValueError(
            f"`{name}` is not orthonormal at {where}: max |mᵀm − I| = {deviation:.3g} > {tol:g}; "
            "pass orthonormalize=True to use the nearest rotation."
        )
    det = float(np.linalg.det(m.astype(np.float64)))
    if det <= 0:
        return ValueError(
            f"`{name}` is a reflection at {where} (det = {det:.6g}), not a rotation; "
            "a rotation matrix has det = +1 (check the handedness of the frame)."
        )
    return _inconsistent(index)


def _inconsistent(index: int) -> ValueError:
    # A kernel flagged an element that the host finds valid: that is a bug in the
    # kernel's check, so say so instead of inventing a reason.
    return ValueError(f"internal error: the backend flagged element {index}, which looks valid on the host; please report this.")


def nearest_rotation(m: np.ndarray, name: str = "matrix", check: bool = True) -> np.ndarray:
    """Project (..., 3, 3) matrices onto SO(3): the orthogonal polar factor, det forced to +1.

    With m = U Σ Vᵀ, the nearest rotation in the Frobenius norm is
    U diag(1, 1, det(U Vᵀ)) Vᵀ (Higham, "Functions of Matrices", 2008, §8.1).
    It is unique only when σ₂ > 0 (rank >= 2) and, if a reflection has to be
    undone (det(U Vᵀ) < 0), σ₂ > σ₃; matrices where it is not (zero, rank 1,
    -I, diag(1, 1, -1), ...) and non-finite ones raise ValueError naming the first such index,
    or with ``check=False`` come out as NaN matrices (hence NaN quaternions).
    """
    shape = m.shape
    m = m.reshape(-1, 3, 3)
    finite = np.isfinite(m.reshape(len(m), 9)).all(axis=1)
    m64 = np.where(finite[:, None, None], m, 0.0).astype(np.float64)
    u, s, vt = np.linalg.svd(m64)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    tol = 8 * np.finfo(m.dtype if m.dtype.kind == "f" else np.float64).eps * s[:, 0]
    degenerate = (s[:, 1] <= tol) | ((d < 0) & (s[:, 1] - s[:, 2] <= tol))
    bad = ~finite | degenerate
    if check and bad.any():
        index = int(np.argmax(bad))
        if not finite[index]:
            raise ValueError(f"`{name}` is non-finite (NaN or inf) at index {index}; orthonormalize cannot repair it.")
        raise ValueError(
            f"`{name}` has no unique nearest rotation at index {index} (singular values {s[index].tolist()}"
            + (", and it is a reflection" if d[index] < 0 else "")
            + "): orthonormalize needs rank >= 2 and, for a reflection, distinct smallest singular values "
            "(not -I or diag(1, 1, -1)); fix the matrix or pass check=False to get NaN there."
        )
    u[..., :, 2] *= d[..., None]
    out = (u @ vt).astype(m.dtype)
    if bad.any():
        out[bad] = np.nan
    return out.reshape(shape)
