"""The public functions: validate once, pick the backend, call its function table.

Every function here follows the same three steps (see docs/architecture.md):

1. :func:`_prepare` turns the arguments into arrays, decides the compute
   dtype, checks trailing shapes, broadcasts the batch and flattens it to
   C-contiguous ``(N, ...)`` arrays (a no-copy view when the input already is);
2. :func:`quatpose._backends.resolve` picks the backend module and device;
3. the backend op runs; a :class:`BadInput` it raises becomes a ``ValueError``
   naming the argument, the problem and the index, and the flat result is
   reshaped to the batch shape.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import _validation as v
from . import _backends
from . import _native
from ._backends import BadInput

CONVENTIONS = """
    Conventions: quaternions are arrays of shape (..., 4) ordered (x, y, z, w),
    scalar last; Hamilton product; active rotations of column vectors, so
    ``to_matrix(q) @ v == rotate(q, v)``; ``multiply(a, b)`` as a rotation
    applies ``b`` first, then ``a``; angles in radians.  float32 stays float32,
    float64 stays float64, integers compute in float64; leading dimensions
    broadcast with NumPy's rules.  ``backend`` is "auto", "numpy", "warp",
    "opencl" or "drjit", optionally with ":device" (see ``quatpose.backends()``).
"""


def _with_conventions(func: Callable) -> Callable:
    func.__doc__ = (func.__doc__ or "").rstrip() + "\n" + CONVENTIONS
    return func


#: The NumPy reference computes in float64 with many temporaries per element, so
#: ``_run`` feeds it batches of at most this many output elements (bounded memory:
#: see docs/errors.md).  Kernel backends take the whole batch in one launch.
REFERENCE_CHUNK = 1 << 16

_PARAMETER_HINT = {
    "t": "extrapolating that far is not meaningful (the error grows like |t| times the rounding error)",
    "angle": "reduce it modulo 2π first, e.g. np.remainder(angle, 2 * np.pi): the same rotation",
    "angles": "reduce them modulo 2π first, e.g. np.remainder(angles, 2 * np.pi): the same rotation",
}


@dataclass
class _Prepared:
    dtype: np.dtype
    batch: tuple[int, ...]
    flat: dict[str, np.ndarray]
    #: parameters with out-of-range elements: (name, flat bad mask over the batch, broadcast view of the input)
    bad_parameters: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)
    #: the inputs' framework and device when they are native arrays (see quatpose._native), else None
    native: Any = None

    @property
    def on_device(self) -> bool:
        """Whether ``flat`` holds native device arrays (host DLPack inputs take the NumPy path: False)."""
        return self.native is not None and self.native.framework is not None

    def shaped(self, out: Any, trailing: tuple[int, ...] = ()) -> Any:
        """A flat result reshaped to ``batch + trailing``, as the kind of array the caller passed."""
        if self.native is None:
            return out.reshape(self.batch + trailing)
        return self.native.reshape(out, self.batch + trailing)

    def host(self, name: str) -> Any:
        """``flat[name]`` indexable on the host by element (the error messages look at one element)."""
        return _native.Elements(self.native, self.flat[name]) if self.on_device else self.flat[name]

    @property
    def size(self) -> int:
        return int(np.prod(self.batch, dtype=np.int64))

    def parameter_error(self) -> ValueError:
        """The error for the smallest flat index at which a bounded parameter is bad."""
        name, mask, view = min(self.bad_parameters, key=lambda entry: int(np.argmax(entry[1])))
        index = int(np.argmax(mask))
        element = view[np.unravel_index(index, self.batch)] if self.batch else view
        return v.explain_parameter(index, self.batch, name, element, v.PARAMETER_LIMIT[self.dtype], self.dtype,
                                   _PARAMETER_HINT.get(name, "pass smaller values"))


def _prepare(geometry: dict[str, tuple[Any, tuple[int, ...]]], params: dict[str, Any] | None = None,
             bounded: tuple[str, ...] = ()) -> _Prepared:
    """Validate, broadcast and flatten the arguments of one op.

    ``geometry`` maps argument name -> (value, trailing shape); these decide the
    compute dtype.  ``params`` (times, angles) are per-element scalars that
    broadcast with the batch and are cast to the compute dtype.  The arguments
    named in ``bounded`` must be finite with magnitude at most
    ``PARAMETER_LIMIT[dtype]``; that costs one min and one max over each as the
    caller gave it (before broadcasting), and ``_run`` acts on what it finds.
    """
    params = params or {}
    values = {**{k: val for k, (val, _) in geometry.items()}, **params}
    native = _native.detect(values)  # None for NumPy / Python input
    if native is not None and native.framework is not None:  # device arrays: validated and flattened there
        return _Prepared(*_native.prepare(native, geometry, params, bounded), native=native)
    if native is not None:  # host DLPack (torch on the CPU...): zero-copy NumPy views; shaped() hands results back
        values = {k: native.adopt(k, val) if k in native.claimed else val for k, val in values.items()}
    arrays = {name: v.as_numeric_array(name, val) for name, val in values.items()}
    dtype = v.compute_dtype([geometry[k][0] for k in geometry], [arrays[k] for k in geometry])
    trailing = {name: shape for name, (_, shape) in geometry.items()}
    trailing.update({name: () for name in params})
    batches = [(name, v.check_trailing(name, arrays[name], trailing[name])) for name in arrays]
    batch = v.broadcast_batch(batches)
    flat = {}
    for name, array in arrays.items():
        shape = batch + trailing[name]
        full = array if array.shape == shape else np.broadcast_to(array, shape)
        flat[name] = np.ascontiguousarray(full.reshape((-1,) + trailing[name]), dtype=dtype)
    bad = []
    for name in bounded:
        mask = v.parameter_mask(arrays[name], v.PARAMETER_LIMIT[dtype], len(trailing[name]))
        if mask is not None:
            bad.append((name, np.broadcast_to(mask, batch).reshape(-1), np.broadcast_to(arrays[name], batch + trailing[name])))
    return _Prepared(dtype, batch, flat, bad, native)


def _run(backend: str, op: str, prepared: _Prepared, *args: Any, explain: Callable[[int], ValueError],
         work: int | None = None, **kwargs: Any):
    """Call ``op`` on the resolved backend; ``work`` is the output element count if not the batch size.

    Bounded parameters found bad by ``_prepare`` raise here (``check=True``, before
    any kernel runs) or make those output rows NaN (``check=False``).  The NumPy
    reference runs in chunks of :data:`REFERENCE_CHUNK` elements.
    """
    if prepared.bad_parameters and kwargs.get("check", True):
        raise prepared.parameter_error()
    n = prepared.size if work is None else work
    if prepared.on_device:  # the arrays' own backend and device; host memory can also go to another backend
        module, device, on_host = prepared.native.resolve(backend, prepared.dtype, n)
        if on_host:
            args = tuple(prepared.native.to_host(a) if prepared.native.owns(a) else a for a in args)
    else:
        module, device = _backends.resolve(backend, prepared.dtype, n)
    function = getattr(module, op)
    try:
        if getattr(module, "NAME", None) == "numpy" and n > REFERENCE_CHUNK:
            out = _in_chunks(function, device, op, args, kwargs, n)
        else:
            out = function(device, *args, **kwargs)
    except BadInput as bad:
        raise explain(bad.index) from None
    if not prepared.on_device:  # (device arrays: those parameters were made NaN before the kernel)
        for _, mask, _ in prepared.bad_parameters:  # check=False: those elements are NaN, as bad quaternions are
            for part in out if isinstance(out, tuple) else (out,):
                part[mask] = np.nan
    return out


def _in_chunks(function: Callable, device: Any, op: str, args: tuple, kwargs: dict, work: int):
    """``function(device, *args)`` over slices of the batch axis, written into one preallocated result.

    Elementwise ops slice every array argument with the batch's length;
    ``slerp_grid`` slices the pairs (q0, q1) and keeps all the times.  A
    ``BadInput`` from a chunk is re-raised with its index in the whole batch, and
    chunks run in order, so it is the smallest.
    """
    if op == "slerp_grid":
        rows_total, sliced = len(args[0]), {0, 1}
        rows = max(1, REFERENCE_CHUNK // max(1, len(args[2])))
    else:
        rows_total, rows = work, REFERENCE_CHUNK
        sliced = {i for i, a in enumerate(args) if isinstance(a, np.ndarray) and a.ndim >= 1 and len(a) == work}
    outs: tuple[np.ndarray, ...] | None = None
    single = True
    for lo in range(0, rows_total, rows):
        hi = min(rows_total, lo + rows)
        try:
            part = function(device, *(a[lo:hi] if i in sliced else a for i, a in enumerate(args)), **kwargs)
        except BadInput as bad:
            raise BadInput(lo + bad.index) from None
        single = not isinstance(part, tuple)
        parts = (part,) if single else part
        if outs is None:
            outs = tuple(np.empty((rows_total,) + p.shape[1:], p.dtype) for p in parts)
        for whole, p in zip(outs, parts):
            whole[lo:hi] = p
    assert outs is not None  # rows_total > REFERENCE_CHUNK >= 1
    return outs[0] if single else outs


def _quaternion_explainer(prepared: _Prepared, *names: str) -> Callable[[int], ValueError]:
    return lambda index: v.explain_quaternions(index, prepared.batch, [(n, prepared.host(n)) for n in names])


_no_explainer = v._inconsistent  # ops without element checks never raise BadInput


# --------------------------------------------------------------------------- algebra


@_with_conventions
def multiply(a: Any, b: Any, *, backend: str = "auto") -> np.ndarray:
    """Hamilton product ``a ⊗ b``, shape (..., 4).  No normalization: pure algebra."""
    p = _prepare({"a": (a, (4,)), "b": (b, (4,))})
    out = _run(backend, "multiply", p, p.flat["a"], p.flat["b"], explain=_no_explainer)
    return p.shaped(out, (4,))


@_with_conventions
def conjugate(q: Any, *, backend: str = "auto") -> np.ndarray:
    """Conjugate ``(-x, -y, -z, w)``; for a unit quaternion, the inverse rotation."""
    p = _prepare({"q": (q, (4,))})
    return p.shaped(_run(backend, "conjugate", p, p.flat["q"], explain=_no_explainer), (4,))


@_with_conventions
def inverse(q: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """True inverse ``conj(q) / |q|²``, also for non-unit q.  Zero or non-finite q: ValueError."""
    p = _prepare({"q": (q, (4,))})
    out = _run(backend, "inverse", p, p.flat["q"], check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (4,))


@_with_conventions
def norm(q: Any, *, backend: str = "auto") -> np.ndarray:
    """Euclidean norm ``|q|``, shape (...), computed without overflow for huge components."""
    p = _prepare({"q": (q, (4,))})
    return p.shaped(_run(backend, "norm", p, p.flat["q"], explain=_no_explainer))


@_with_conventions
def normalize(q: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Unit quaternion ``q / |q|`` (sign kept).  Zero or non-finite q: ValueError."""
    p = _prepare({"q": (q, (4,))})
    out = _run(backend, "normalize", p, p.flat["q"], check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (4,))


@_with_conventions
def left_matrix(q: Any, *, backend: str = "auto") -> np.ndarray:
    """The 4×4 matrix L(q), shape (..., 4, 4), with ``left_matrix(a) @ b == multiply(a, b)``."""
    p = _prepare({"q": (q, (4,))})
    return p.shaped(_run(backend, "left_matrix", p, p.flat["q"], explain=_no_explainer), (4, 4))


@_with_conventions
def right_matrix(q: Any, *, backend: str = "auto") -> np.ndarray:
    """The 4×4 matrix R(q), shape (..., 4, 4), with ``right_matrix(b) @ a == multiply(a, b)``."""
    p = _prepare({"q": (q, (4,))})
    return p.shaped(_run(backend, "right_matrix", p, p.flat["q"], explain=_no_explainer), (4, 4))


def identity(shape: int | tuple[int, ...] = (), dtype: Any = np.float64) -> np.ndarray:
    """Identity quaternions ``(0, 0, 0, 1)`` of shape ``shape + (4,)``, built on the host.

    Conventions: quaternions are (x, y, z, w), scalar last.
    """
    from . import reference

    return reference.identity(shape, dtype)


def random(shape: int | tuple[int, ...] = (), dtype: Any = np.float64, seed: Any = None) -> np.ndarray:
    """Unit quaternions uniform on SO(3) (normalized 4-D Gaussians), built on the host.

    ``seed`` is anything ``numpy.random.default_rng`` takes.
    Conventions: quaternions are (x, y, z, w), scalar last.
    """
    from . import reference

    return reference.random(shape, dtype, seed)


# --------------------------------------------------------------------------- rotation


@_with_conventions
def rotate(q: Any, vectors: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Rotate 3-vectors ``(..., 3)`` by the (normalized) quaternions ``q``: ``q v q⁻¹``."""
    p = _prepare({"q": (q, (4,)), "vectors": (vectors, (3,))})
    out = _run(backend, "rotate", p, p.flat["q"], p.flat["vectors"], check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (3,))


@_with_conventions
def to_matrix(q: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of the (normalized) quaternions; columns are the rotated axes."""
    p = _prepare({"q": (q, (4,))})
    out = _run(backend, "to_matrix", p, p.flat["q"], check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (3, 3))


@_with_conventions
def to_matrix4(q: Any, translation: Any = None, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Homogeneous transforms (..., 4, 4) ``[[R(q), t], [0, 0, 0, 1]]``; ``translation`` (..., 3) or None."""
    geometry = {"q": (q, (4,))}
    if translation is not None:
        geometry["translation"] = (translation, (3,))
    p = _prepare(geometry)
    t = p.flat["translation"] if translation is not None else (
        p.native.full(0.0, (p.size, 3), p.dtype) if p.on_device else np.zeros((p.size, 3), p.dtype))
    out = _run(backend, "to_matrix4", p, p.flat["q"], t, check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (4, 4))


@_with_conventions
def from_matrix(matrix: Any, *, orthonormalize: bool = False, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Unit quaternions (..., 4) with ``w >= 0`` from rotation matrices (..., 3, 3) or (..., 4, 4).

    Robust at and near 180°: Shepperd's method picks the best-conditioned of the
    four candidate components.  A matrix that is not a rotation (non-finite,
    ``max |mᵀm − I|`` above ``quatpose.ORTHONORMAL_TOL`` for its dtype, or
    ``det <= 0``) raises ValueError naming the index, unless
    ``orthonormalize=True``, which first projects every matrix onto the nearest
    rotation (SVD polar factor).  Of a 4×4 matrix the upper-left 3×3 block is
    used and the bottom row must be (0, 0, 0, 1).
    """
    native = _native.detect({"matrix": matrix})
    if native is not None:  # device arrays: 3×3 there; host memory takes the NumPy path for what runs on the host
        array = native.adopt("matrix", matrix)
        shape = native.shape(array)
        if native.host and (native.framework is None or orthonormalize or shape[-2:] == (4, 4)):
            out = from_matrix(native.to_host(array), orthonormalize=orthonormalize, backend=backend, check=check)
            return native.reshape(out, out.shape)
        if len(shape) < 2 or shape[-2:] != (3, 3):
            fix = "; pass the 3×3 blocks (checking the bottom rows runs on the host)" if shape[-2:] == (4, 4) else ""
            raise ValueError(f"Expected `matrix` to have shape (..., 3, 3), got {v._shape_str(shape)}{fix}.")
        if orthonormalize:
            raise ValueError(f"orthonormalize=True projects on the host (NumPy's SVD), not on {native.where} arrays; "
                             "pass a NumPy array or project the matrices on their device first.")
        return _from_rotation_matrix(array, "matrix", False, backend, check)
    m = v.as_numeric_array("matrix", matrix)
    if m.ndim >= 2 and m.shape[-2:] == (4, 4):
        bottom = m[..., 3, :]
        expected = np.array([0, 0, 0, 1], dtype=bottom.dtype)
        tol = 1e-6
        bad = ~np.all(np.abs(bottom - expected) <= tol, axis=-1).reshape(-1)
        if bad.any():
            raise ValueError(
                f"`matrix` is not a rigid transform at index {int(np.flatnonzero(bad)[0])}: "
                f"its bottom row must be (0, 0, 0, 1)."
            )
        matrix = m[..., :3, :3]
    elif m.ndim >= 2 and m.shape[-2:] != (3, 3):
        raise ValueError(f"Expected `matrix` to have shape (..., 3, 3) or (..., 4, 4), got {v._shape_str(m.shape)}.")
    return _from_rotation_matrix(matrix, "matrix", orthonormalize, backend, check)


def _from_rotation_matrix(matrix: Any, name: str, orthonormalize: bool, backend: str, check: bool) -> np.ndarray:
    p = _prepare({name: (matrix, (3, 3))})
    flat = p.flat[name]
    if orthonormalize:
        flat = v.nearest_rotation(flat, name, check)
    tol = v.ORTHONORMAL_TOL[p.dtype]
    source = p.host(name) if p.on_device else flat

    def explain(index: int) -> ValueError:
        return v.explain_matrix(index, p.batch, name, source, tol)

    out = _run(backend, "from_matrix", p, flat, tol, check=check, explain=explain)
    return p.shaped(out, (4,))


@_with_conventions
def from_frame(x_axis: Any, y_axis: Any, z_axis: Any = None, *, orthonormalize: bool = False,
               backend: str = "auto", check: bool = True) -> np.ndarray:
    """The rotation carrying the reference frame F's axes onto the given axes.

    ``x_axis``, ``y_axis`` (and ``z_axis``, default ``x_axis × y_axis``) are the
    frame's unit axis vectors (..., 3) in F's coordinates, as in the lecture
    notes' G and H.  The result is ``from_matrix([x y z])`` with the axes as
    columns, so ``rotate(q, (1, 0, 0)) == x_axis``.  Frames that are not
    orthonormal and right-handed raise ValueError unless ``orthonormalize=True``.
    """
    axes = {"x_axis": x_axis, "y_axis": y_axis, "z_axis": z_axis}
    native = _native.detect(axes)
    if native is not None:  # the frame is built on the host: host memory only, as zero-copy NumPy views
        if not native.host:
            raise ValueError(f"from_frame builds the frames on the host, not on {native.where} arrays; stack the axes "
                             "as the columns of (..., 3, 3) matrices on their device and call from_matrix.")
        x_axis, y_axis, z_axis = (native.to_host(native.adopt(k, a)) if k in native.claimed else a
                                  for k, a in axes.items())
        out = from_frame(x_axis, y_axis, z_axis, orthonormalize=orthonormalize, backend=backend, check=check)
        return native.reshape(out, out.shape)
    x = v.as_numeric_array("x_axis", x_axis)
    y = v.as_numeric_array("y_axis", y_axis)
    v.check_trailing("x_axis", x, (3,))
    v.check_trailing("y_axis", y, (3,))
    v.broadcast_batch([("x_axis", x.shape[:-1]), ("y_axis", y.shape[:-1])])  # before np.cross words it
    with np.errstate(all="ignore"):  # NaN/inf/huge axes: reported below by the kernel, not as warnings
        z = np.cross(x, y) if z_axis is None else v.as_numeric_array("z_axis", z_axis)
    v.check_trailing("z_axis", z, (3,))
    batch = v.broadcast_batch([("x_axis", x.shape[:-1]), ("y_axis", y.shape[:-1]), ("z_axis", z.shape[:-1])])
    dtype = v.compute_dtype([x_axis, y_axis] + ([] if z_axis is None else [z_axis]),
                            [x, y] + ([] if z_axis is None else [z]))
    frame = np.stack([np.broadcast_to(a, batch + (3,)) for a in (x, y, z)], axis=-1).astype(dtype, copy=False)
    return _from_rotation_matrix(frame, "frame", orthonormalize, backend, check)


@_with_conventions
def from_axis_angle(axis: Any, angle: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Quaternions (..., 4) rotating by ``angle`` (radians, right-hand rule) about ``axis`` (..., 3).

    The axis is normalized; a zero or non-finite axis or a non-finite angle raises ValueError.
    """
    p = _prepare({"axis": (axis, (3,))}, {"angle": angle}, bounded=("angle",))

    def explain(index: int) -> ValueError:
        return v.explain_finite(index, p.batch, [("axis", p.host("axis")), ("angle", p.host("angle"))])

    out = _run(backend, "from_axis_angle", p, p.flat["axis"], p.flat["angle"], check=check, explain=explain)
    return p.shaped(out, (4,))


@_with_conventions
def to_axis_angle(q: Any, *, backend: str = "auto", check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(axis (..., 3), angle (...))`` with the angle in [0, π] and a unit axis.

    The identity (angle 0) has the fixed axis (1, 0, 0).
    """
    p = _prepare({"q": (q, (4,))})
    axis, angle = _run(backend, "to_axis_angle", p, p.flat["q"], check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(axis, (3,)), p.shaped(angle)


@_with_conventions
def from_euler(seq: str, angles: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Quaternions from Euler angles (..., 3), SciPy's sequence strings.

    Lowercase ``seq`` ("xyz") is extrinsic (rotations about the fixed axes of F,
    applied in that order), uppercase ("XYZ") intrinsic (about the moving
    axes); all 12 sequences of each kind.  Not sign-canonicalized.
    """
    seq = v.euler_sequence(seq)
    p = _prepare({"angles": (angles, (3,))}, bounded=("angles",))

    def explain(index: int) -> ValueError:
        return v.explain_finite(index, p.batch, [("angles", p.host("angles"))])

    out = _run(backend, "from_euler", p, seq, p.flat["angles"], check=check, explain=explain)
    return p.shaped(out, (4,))


@_with_conventions
def to_euler(q: Any, seq: str, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Euler angles (..., 3) of the (normalized) quaternions, SciPy's sequences and angle ranges.

    Uses Bernardes & Viollet's direct method (2022).  Unlike SciPy, gimbal lock
    is declared only when it is exact, so ``from_euler(seq, to_euler(q, seq))``
    reproduces ``q`` to rounding even within 1e-7 of the lock; at exact lock the
    third angle is 0, as in SciPy.  No warnings.
    """
    seq = v.euler_sequence(seq)
    p = _prepare({"q": (q, (4,))})
    out = _run(backend, "to_euler", p, p.flat["q"], seq, check=check, explain=_quaternion_explainer(p, "q"))
    return p.shaped(out, (3,))


# --------------------------------------------------------------------------- interpolation


@_with_conventions
def nlerp(q0: Any, q1: Any, t: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Normalized linear interpolation along the shorter arc: ``normalize((1-t) q0 + t q1)``."""
    p = _prepare({"q0": (q0, (4,)), "q1": (q1, (4,))}, {"t": t}, bounded=("t",))
    out = _run(backend, "nlerp", p, p.flat["q0"], p.flat["q1"], p.flat["t"], check=check,
               explain=_quaternion_explainer(p, "q0", "q1"))
    return p.shaped(out, (4,))


def _quaternion_batch(*values: Any) -> tuple[int, ...] | None:
    """The broadcast batch shape of quaternion arguments from their shapes alone (no conversion);
    None when they are not valid (..., 4) shapes, which the full validation then reports."""
    try:
        shapes = [tuple(x.shape) if hasattr(x, "shape") else np.shape(x) for x in values]
        if any(len(shape) == 0 or shape[-1] != 4 for shape in shapes):
            return None
        return tuple(np.broadcast_shapes(*(shape[:-1] for shape in shapes)))
    except (TypeError, ValueError):
        return None


@_with_conventions
def slerp(q0: Any, q1: Any, t: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc, constant angular speed.

    ``slerp(q0, q1, 0)`` is exactly ``normalize(q0)`` (sign kept) and ``t = 1``
    exactly ±``normalize(q1)``; any real ``t`` extrapolates along the great
    circle.  The angle is ``2·atan2(|q0 − q1|, |q0 + q1|)`` with sinc-form
    weights, so equal, nearly equal and antipodal inputs give no NaN.

    Batch shapes broadcast with ``t``: ``q0``, ``q1`` of shape (N, 1, 4) with
    ``t`` of shape (M,) give (N, M, 4), computed as one grid kernel without
    materializing N·M inputs.
    """
    native = _native.detect({"q0": q0, "q1": q1, "t": t})  # None for NumPy / Python input
    t_array = native.adopt("t", t) if native is not None and "t" in native.claimed else v.as_numeric_array("t", t)
    batch = _quaternion_batch(q0, q1)
    grid = batch is not None and t_array.ndim == 1 and t_array.shape[0] != 1 and (batch == () or batch[-1] == 1)
    if not grid:
        p = _prepare({"q0": (q0, (4,)), "q1": (q1, (4,))}, {"t": t}, bounded=("t",))
        out = _run(backend, "slerp", p, p.flat["q0"], p.flat["q1"], p.flat["t"], check=check,
                   explain=_quaternion_explainer(p, "q0", "q1"))
        return p.shaped(out, (4,))
    # Grid: the q batch ends in 1 (or is empty) and t is 1-D; drop that axis and run N pairs × M times.
    pq = _prepare({"q0": (q0, (4,)), "q1": (q1, (4,))})
    grid_p = _Prepared(pq.dtype, pq.batch[:-1], {n: pq.flat[n] for n in ("q0", "q1")}, native=pq.native)  # (N, 4)
    if pq.on_device:  # the times on the device too (bad ones NaN there); host copies of bad ones for the message
        _, _, flat_t, bad = _native.prepare(native, {"t": (t, ())}, {}, ("t",), dtype=pq.dtype)
        times, bad_t, t_values = flat_t["t"], bad[0][1] if bad else None, bad[0][2] if bad else None
    else:
        times, t_values = np.ascontiguousarray(t_array, dtype=pq.dtype), t_array
        bad_t = v.parameter_mask(t_array, v.PARAMETER_LIMIT[pq.dtype])
    if bad_t is not None and check:
        index = int(np.argmax(bad_t))
        raise v.explain_parameter(index, t_array.shape, "t", t_values[index], v.PARAMETER_LIMIT[pq.dtype], pq.dtype,
                                  _PARAMETER_HINT["t"])
    if times.shape[0] == 0 or grid_p.size == 0:  # no output element: nothing to compute or check, on any backend
        return grid_p.shaped(np.empty((grid_p.size, times.shape[0], 4), pq.dtype), (times.shape[0], 4))
    out = _run(backend, "slerp_grid", grid_p, grid_p.flat["q0"], grid_p.flat["q1"], times, check=check,
               explain=_quaternion_explainer(grid_p, "q0", "q1"), work=grid_p.size * times.shape[0])
    if bad_t is not None and not pq.on_device:  # check=False: those times give NaN for every pair
        out[:, bad_t] = np.nan
    return grid_p.shaped(out, (times.shape[0], 4))


def backends() -> dict[str, str]:
    """Backends usable here -> one line naming the device each runs on by default.

    Backend strings: "numpy", "warp" ("warp:cpu", "warp:cuda:0"), "opencl"
    ("opencl:P:D" or a device-name substring), "drjit" ("drjit:llvm",
    "drjit:cuda"); "auto" picks among them per call.  Every op keeps the
    package's convention: quaternions (x, y, z, w), scalar last.

    Backends that cannot run are left out; ``quatpose.backends_unavailable()`` says why.
    """
    return _backends.available()


def backends_unavailable() -> dict[str, str]:
    """Backends that cannot run here -> the reason and how to fix it.

    Names as in :func:`backends`, then the GPU devices (``"warp:cuda"``,
    ``"drjit:cuda"``) of backends that run here on the CPU only, e.g. on a
    host without an NVIDIA driver; quaternions everywhere are (x, y, z, w).
    """
    return _backends.unavailable()
