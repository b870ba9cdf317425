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
from typing import Any, Callable, NamedTuple

import numpy as np

from . import _convert
from . import _validation as v
from . import _backends
from . import _dask
from . import _native
from . import ops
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
    """A public function: the conventions in its docstring, and Dask arrays accepted (quatpose._dask)."""
    func.__doc__ = (func.__doc__ or "").rstrip() + "\n" + CONVENTIONS
    return _dask.accepting(func)


_PARAMETER_HINT = {
    "t": "extrapolating that far is not meaningful (the error grows like |t| times the rounding error)",
    "angle": "reduce it modulo 2π first, e.g. np.remainder(angle, 2 * np.pi): the same rotation",
    "angles": "reduce them modulo 2π first, e.g. np.remainder(angles, 2 * np.pi): the same rotation",
}


class _BadParameter(NamedTuple):
    """Out-of-range elements of one bounded parameter, found on the host before any kernel runs."""

    name: str
    mask: np.ndarray  # flat over ``shape``
    view: np.ndarray  # the input broadcast to ``shape`` (+ its trailing shape), for the message
    shape: tuple[int, ...]  # the batch, or a grid's times (M,)
    axis: int  # the output axis the mask runs along: 0 the batch, 1 a grid's times


@dataclass
class _Prepared:
    dtype: np.dtype
    batch: tuple[int, ...]
    flat: dict[str, np.ndarray]
    bad_parameters: list[_BadParameter] = field(default_factory=list)
    #: the inputs' framework and device when they are native arrays (see quatpose._native), else None
    native: Any = None
    #: spec argument name -> the name ``flat`` and the messages use (``from_frame``'s matrix is ``frame``)
    names: dict[str, str] = field(default_factory=dict)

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
        bad = min(self.bad_parameters, key=lambda entry: int(np.argmax(entry.mask)))
        index = int(np.argmax(bad.mask))
        element = bad.view[np.unravel_index(index, bad.shape)] if bad.shape else bad.view
        return v.explain_parameter(index, bad.shape, bad.name, element, v.PARAMETER_LIMIT[self.dtype], self.dtype,
                                   _PARAMETER_HINT.get(bad.name, "pass smaller values"))


def _prepare(geometry: dict[str, tuple[Any, tuple[int, ...]]], params: dict[str, Any] | None = None,
             bounded: tuple[str, ...] = ()) -> _Prepared:
    """Validate, broadcast and flatten the arguments of one op.

    ``geometry`` maps argument name -> (value, trailing shape); these decide the
    compute dtype.  ``params`` (times, angles) are per-element scalars that
    broadcast with the batch and are cast to the compute dtype.  The arguments
    named in ``bounded`` must be finite with magnitude at most
    ``PARAMETER_LIMIT[dtype]``; that costs one min and one max over each as the
    caller gave it (before broadcasting), and ``_execute`` acts on what it finds.
    """
    params = params or {}
    values = {**{k: val for k, (val, _) in geometry.items()}, **params}
    native = _native.detect(values)  # None for NumPy / Python input
    if native is not None and native.framework is not None:  # device arrays: validated and flattened there
        dtype, batch, flat, bad = _native.prepare(native, geometry, params, bounded)
        return _Prepared(dtype, batch, flat, [_BadParameter(*entry, batch, 0) for entry in bad], native)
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
            bad.append(_BadParameter(name, np.broadcast_to(mask, batch).reshape(-1),
                                     np.broadcast_to(arrays[name], batch + trailing[name]), batch, 0))
    return _Prepared(dtype, batch, flat, bad, native)


def _prepare_op(op: ops.Op, values: dict[str, Any], names: dict[str, str] | None = None) -> _Prepared:
    """:func:`_prepare` for ``op``'s batched array arguments, taken from ``values`` by the spec's names.

    ``names`` renames arguments for the messages (``from_frame`` passes its
    stacked axes as ``frame``); ``_Prepared.flat`` is keyed by the shown names.
    A grid op's shared arguments (the times) are prepared by :func:`_prepare_shared`.
    """
    shown = {a.name: (names or {}).get(a.name, a.name) for a in op.arrays}
    geometry = {shown[a.name]: (values[a.name], a.trailing) for a in op.batched if not a.parameter}
    params = {shown[a.name]: values[a.name] for a in op.batched if a.parameter}
    p = _prepare(geometry, params, tuple(shown[a.name] for a in op.batched if a.name in op.bounded))
    p.names = shown
    return p


def _prepare_shared(p: _Prepared, op: ops.Op, values: dict[str, Any], native: Any) -> None:
    """Add a grid op's shared 1-D arguments (the times) to ``p``: flat in the compute dtype, range-checked.

    ``native`` is what :func:`quatpose._native.detect` found over all the op's arguments, these included."""
    for arg in op.arrays:
        if not arg.shared:
            continue
        value = values[arg.name]
        if p.on_device:  # on the device too (bad ones NaN there); host copies of the bad ones for the message
            _, _, flat, bad = _native.prepare(native, {arg.name: (value, ())}, {}, (arg.name,), dtype=p.dtype)
            p.flat[arg.name] = flat[arg.name]
            if bad:
                _, mask, view = bad[0]
                p.bad_parameters.append(_BadParameter(arg.name, mask, view, (len(mask),), 1))
            continue
        array = v.as_numeric_array(arg.name, value)
        p.flat[arg.name] = np.ascontiguousarray(array, dtype=p.dtype)
        mask = v.parameter_mask(array, v.PARAMETER_LIMIT[p.dtype]) if arg.name in op.bounded else None
        if mask is not None:
            p.bad_parameters.append(_BadParameter(arg.name, mask, array, array.shape, 1))


def _explainer(op: ops.Op, p: _Prepared, options: dict[str, Any]) -> Callable[[int], ValueError]:
    """How a :class:`BadInput` index of ``op`` becomes the ValueError naming the argument and the problem."""
    batched = [p.names[a.name] for a in op.batched]
    if op.explain == "quaternions":
        named = [p.names[a.name] for a in op.batched if a.trailing == (4,)]
        return lambda index: v.explain_quaternions(index, p.batch, [(n, p.host(n)) for n in named])
    if op.explain == "finite":
        return lambda index: v.explain_finite(index, p.batch, [(n, p.host(n)) for n in batched])
    if op.explain == "dual":
        return lambda index: v.explain_dual_quaternion(index, p.batch, batched[0], p.host(batched[0]))
    if op.explain == "matrix":
        return lambda index: v.explain_matrix(index, p.batch, batched[0], p.host(batched[0]), options["tol"])
    return v._inconsistent  # ops without element checks never raise BadInput


def _execute(backend: str, op: ops.Op, p: _Prepared, options: dict[str, Any], check: bool) -> tuple[Any, ...]:
    """Run ``op`` on the resolved backend over the prepared arrays; the flat outputs, as a tuple.

    Bounded parameters found bad by ``_prepare`` raise here (``check=True``, before
    any kernel runs) or make those outputs NaN (``check=False``).  A backend with a
    ``BATCH_LIMIT`` (the NumPy reference) runs in chunks of that many elements.
    """
    if p.bad_parameters and check:
        raise p.parameter_error()
    args = tuple(p.flat[p.names[a.name]] if a.is_array else options[a.name] for a in op.args)
    work = p.size * (args[-1].shape[0] if op.grid else 1)
    if p.on_device:  # the arrays' own backend and device; host memory can also go to another backend
        module, device, on_host = p.native.resolve(backend, p.dtype, work)
        if on_host:
            args = tuple(p.native.to_host(a) if p.native.owns(a) else a for a in args)
    else:
        module, device = _backends.resolve(backend, p.dtype, work)
    function = getattr(module, op.name)
    kwargs = {"check": check} if op.checked else {}
    limit = getattr(module, "BATCH_LIMIT", None)
    try:
        if limit is not None and work > limit:
            out = _in_chunks(function, device, op, args, kwargs, limit)
        else:
            out = function(device, *args, **kwargs)
    except BadInput as bad:
        raise _explainer(op, p, options)(bad.index) from None
    outs = out if isinstance(out, tuple) else (out,)
    if not p.on_device:  # (device arrays: those parameters were made NaN before the kernel)
        for bad in p.bad_parameters:  # check=False: those elements are NaN, as bad quaternions are
            for part in outs:
                part[(slice(None),) * bad.axis + (bad.mask,)] = np.nan
    return outs


def _in_chunks(function: Callable, device: Any, op: ops.Op, args: tuple, kwargs: dict, limit: int):
    """``function(device, *args)`` over slices of the batch axis, written into one preallocated result.

    The batched arrays are sliced along the batch; a grid's shared times are
    passed whole to every chunk of pairs.  A ``BadInput`` from a chunk is
    re-raised with its index in the whole batch, and chunks run in order, so it
    is the smallest.
    """
    sliced = {i for i, a in enumerate(op.args) if a.is_array and not a.shared}
    rows_total = len(args[min(sliced)])
    per_row = len(args[-1]) if op.grid else 1
    rows = max(1, limit // max(1, per_row))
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
    if outs is None:
        raise ValueError("internal error: chunked run over an empty batch")
    return outs[0] if single else outs


def _call(name: str, backend: str, check: bool = True, names: dict[str, str] | None = None, **values: Any):
    """One op through the whole public path: prepare, resolve, run, shape (a tuple for several outputs)."""
    op = ops.OPS[name]
    p = _prepare_op(op, values, names)
    options = {a.name: values[a.name] for a in op.args if not a.is_array}
    return _finish(op, p, _execute(backend, op, p, options, check))


def _finish(op: ops.Op, p: _Prepared, outs: tuple[Any, ...]):
    shaped = tuple(p.shaped(out, shape) for out, shape in zip(outs, op.outputs))
    return shaped[0] if len(shaped) == 1 else shaped


# --------------------------------------------------------------------------- algebra


@_with_conventions
def multiply(a: Any, b: Any, *, backend: str = "auto") -> np.ndarray:
    """Hamilton product ``a ⊗ b``, shape (..., 4).  No normalization: pure algebra."""
    return _call("multiply", backend, a=a, b=b)


@_with_conventions
def conjugate(q: Any, *, backend: str = "auto") -> np.ndarray:
    """Conjugate ``(-x, -y, -z, w)``; for a unit quaternion, the inverse rotation."""
    return _call("conjugate", backend, q=q)


@_with_conventions
def inverse(q: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """True inverse ``conj(q) / |q|²``, also for non-unit q.  Zero or non-finite q: ValueError."""
    return _call("inverse", backend, check, q=q)


@_with_conventions
def norm(q: Any, *, backend: str = "auto") -> np.ndarray:
    """Euclidean norm ``|q|``, shape (...), computed without overflow for huge components."""
    return _call("norm", backend, q=q)


@_with_conventions
def normalize(q: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Unit quaternion ``q / |q|`` (sign kept).  Zero or non-finite q: ValueError."""
    return _call("normalize", backend, check, q=q)


@_with_conventions
def left_matrix(q: Any, *, backend: str = "auto") -> np.ndarray:
    """The 4×4 matrix L(q), shape (..., 4, 4), with ``left_matrix(a) @ b == multiply(a, b)``."""
    return _call("left_matrix", backend, q=q)


@_with_conventions
def right_matrix(q: Any, *, backend: str = "auto") -> np.ndarray:
    """The 4×4 matrix R(q), shape (..., 4, 4), with ``right_matrix(b) @ a == multiply(a, b)``."""
    return _call("right_matrix", backend, q=q)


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
    return _call("rotate", backend, check, q=q, vectors=vectors)


@_with_conventions
def to_matrix(q: Any, *, scalar_first: bool = False, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of the (normalized) quaternions; columns are the rotated axes.

    ``scalar_first=True`` reads ``q`` as (w, x, y, z) (SciPy's ``from_quat(..., scalar_first=True)``).
    """
    return _call("to_matrix", backend, check, q=_convert.quaternion_in("q", q, scalar_first))


@_with_conventions
def to_matrix4(q: Any, translation: Any = None, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Homogeneous transforms (..., 4, 4) ``[[R(q), t], [0, 0, 0, 1]]``; ``translation`` (..., 3) or None."""
    op = ops.OPS["to_matrix4"]
    if translation is not None:
        return _call("to_matrix4", backend, check, q=q, translation=translation)
    p = _prepare({"q": (q, (4,))})
    p.names = {"q": "q", "translation": "translation"}
    p.flat["translation"] = p.native.full(0.0, (p.size, 3), p.dtype) if p.on_device else np.zeros((p.size, 3), p.dtype)
    return _finish(op, p, _execute(backend, op, p, {}, check))


@_with_conventions
def from_matrix(matrix: Any, *, orthonormalize: bool = False, scalar_first: bool = False, backend: str = "auto",
                check: bool = True) -> np.ndarray:
    """Unit quaternions (..., 4) with ``w >= 0`` from rotation matrices (..., 3, 3) or (..., 4, 4).

    Robust at and near 180°: Shepperd's method picks the best-conditioned of the
    four candidate components.  A matrix that is not a rotation (non-finite,
    ``max |mᵀm − I|`` above ``quatpose.ORTHONORMAL_TOL`` for its dtype, or
    ``det <= 0``) raises ValueError naming the index, unless
    ``orthonormalize=True``, which first projects every matrix onto the nearest
    rotation (SVD polar factor).  Of a 4×4 matrix the upper-left 3×3 block is
    used and the bottom row must be (0, 0, 0, 1).  ``scalar_first=True``
    returns (w, x, y, z) (SciPy's ``as_quat(scalar_first=True)``).
    """
    if scalar_first:
        _convert.require_host("scalar_first=True", {"matrix": matrix})
        out = from_matrix(matrix, orthonormalize=orthonormalize, backend=backend, check=check)
        return _convert.quaternion_out(out, True)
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
    op = ops.OPS["from_matrix"]
    p = _prepare_op(op, {"matrix": matrix}, {"matrix": name})
    if orthonormalize:
        p.flat[name] = v.nearest_rotation(p.flat[name], name, check)
    return _finish(op, p, _execute(backend, op, p, {"tol": v.ORTHONORMAL_TOL[p.dtype]}, check))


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
def from_axis_angle(axis: Any, angle: Any, *, degrees: bool = False, scalar_first: bool = False,
                    backend: str = "auto", check: bool = True) -> np.ndarray:
    """Quaternions (..., 4) rotating by ``angle`` (radians, right-hand rule) about ``axis`` (..., 3).

    The axis is normalized; a zero or non-finite axis or a non-finite angle raises ValueError.
    ``degrees=True``: the angle is in degrees; ``scalar_first=True``: returns (w, x, y, z).
    """
    if scalar_first:
        _convert.require_host("scalar_first=True", {"axis": axis, "angle": angle})
    angle = _convert.radians_in("angle", angle, degrees)
    return _convert.quaternion_out(_call("from_axis_angle", backend, check, axis=axis, angle=angle), scalar_first)


@_with_conventions
def to_axis_angle(q: Any, *, degrees: bool = False, scalar_first: bool = False, backend: str = "auto",
                  check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(axis (..., 3), angle (...))`` with the angle in [0, π] and a unit axis.

    The identity (angle 0) has the fixed axis (1, 0, 0).  ``degrees=True``: the
    angle in degrees, [0, 180]; ``scalar_first=True`` reads ``q`` as (w, x, y, z).
    """
    if degrees:
        _convert.require_host("degrees=True", {"q": q})
    axis, angle = _call("to_axis_angle", backend, check, q=_convert.quaternion_in("q", q, scalar_first))
    return axis, _convert.degrees_out(angle, degrees)


@_with_conventions
def from_euler(seq: str, angles: Any, *, degrees: bool = False, scalar_first: bool = False, backend: str = "auto",
               check: bool = True) -> np.ndarray:
    """Quaternions from Euler angles (..., 3), SciPy's sequence strings.

    Lowercase ``seq`` ("xyz") is extrinsic (rotations about the fixed axes of F,
    applied in that order), uppercase ("XYZ") intrinsic (about the moving
    axes); all 12 sequences of each kind.  Not sign-canonicalized.
    ``degrees=True``: the angles are in degrees; ``scalar_first=True``: returns (w, x, y, z).
    """
    seq = v.euler_sequence(seq)
    if scalar_first:
        _convert.require_host("scalar_first=True", {"angles": angles})
    angles = _convert.radians_in("angles", angles, degrees)
    return _convert.quaternion_out(_call("from_euler", backend, check, seq=seq, angles=angles), scalar_first)


@_with_conventions
def to_euler(q: Any, seq: str, *, degrees: bool = False, scalar_first: bool = False, backend: str = "auto",
             check: bool = True) -> np.ndarray:
    """Euler angles (..., 3) of the (normalized) quaternions, SciPy's sequences and angle ranges.

    Uses Bernardes & Viollet's direct method (2022).  Unlike SciPy, gimbal lock
    is declared only when it is exact, so ``from_euler(seq, to_euler(q, seq))``
    reproduces ``q`` to rounding even within 1e-7 of the lock; at exact lock the
    third angle is 0, as in SciPy.  No warnings.  ``degrees=True`` returns
    degrees; ``scalar_first=True`` reads ``q`` as (w, x, y, z).
    """
    seq = v.euler_sequence(seq)
    if degrees:
        _convert.require_host("degrees=True", {"q": q})
    angles = _call("to_euler", backend, check, q=_convert.quaternion_in("q", q, scalar_first), seq=seq)
    return _convert.degrees_out(angles, degrees)


# --------------------------------------------------------------------------- interpolation


@_with_conventions
def nlerp(q0: Any, q1: Any, t: Any, *, backend: str = "auto", check: bool = True) -> np.ndarray:
    """Normalized linear interpolation along the shorter arc: ``normalize((1-t) q0 + t q1)``."""
    return _call("nlerp", backend, check, q0=q0, q1=q1, t=t)


def _batch_of(*arguments: tuple[Any, int]) -> tuple[int, ...] | None:
    """The broadcast batch shape of (value, last dimension) arguments from their shapes alone (no
    conversion); None when they are not valid (..., k) shapes, which the full validation then reports."""
    try:
        shapes = [(tuple(x.shape) if hasattr(x, "shape") else np.shape(x), k) for x, k in arguments]
        if any(len(shape) == 0 or shape[-1] != k for shape, k in shapes):
            return None
        return tuple(np.broadcast_shapes(*(shape[:-1] for shape, _ in shapes)))
    except (TypeError, ValueError):
        return None


def _grid_times(native: Any, t: Any, batch: tuple[int, ...] | None) -> Any:
    """``t`` as an array when the call is a grid (the batch ends in 1 or is empty, ``t`` is 1-D), else None."""
    t_array = native.adopt("t", t) if native is not None and "t" in native.claimed else v.as_numeric_array("t", t)
    grid = batch is not None and t_array.ndim == 1 and t_array.shape[0] != 1 and (batch == () or batch[-1] == 1)
    return t_array if grid else None


def _grid(name: str, backend: str, check: bool, native: Any, t: Any, t_array: Any, **values: Any):
    """A grid op (``slerp_grid``, ``sclerp_grid``): the batch's last axis (of length 1) dropped, N rows × M times."""
    op = ops.OPS[name]
    p = _prepare_op(op, values)
    p.batch = p.batch[:-1]  # (N, k) rows: the pairs
    _prepare_shared(p, op, {"t": t if p.on_device else t_array}, native)
    m = p.flat["t"].shape[0]
    if p.bad_parameters and check:
        raise p.parameter_error()
    if m == 0 or p.size == 0:  # no output element: nothing to compute or check, on any backend
        outs = tuple(np.empty((p.size, m, *shape), p.dtype) for shape in op.outputs)
    else:
        outs = _execute(backend, op, p, {}, check)
    shaped = tuple(p.shaped(out, (m, *shape)) for out, shape in zip(outs, op.outputs))
    return shaped[0] if len(shaped) == 1 else shaped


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
    t_array = _grid_times(native, t, _batch_of((q0, 4), (q1, 4)))
    if t_array is None:
        return _call("slerp", backend, check, q0=q0, q1=q1, t=t)
    return _grid("slerp_grid", backend, check, native, t, t_array, q0=q0, q1=q1)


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
