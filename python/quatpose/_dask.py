"""Dask arrays in, Dask arrays out: the public functions, lazily, one backend call per block.

The public ops (through ``_api._with_conventions``) and
:func:`quatpose.interpolation.interpolate` are wrapped by :func:`accepting`.
Without a ``dask.array.Array`` among the arguments the wrapper calls the
function at once (a type check per argument; dask is never imported for
NumPy or native input).  With one it builds a graph instead, and computes
nothing:

* shapes, dtypes and broadcasting are checked now, on the arrays' metadata,
  with the messages NumPy input gets (a zero-strided NumPy stand-in of each
  Dask argument goes through the same checks of :mod:`quatpose._validation`);
* every output block is one call of the same public function on the NumPy
  blocks of the inputs, so it takes the same dispatch and kernels: the backend
  (``"auto"`` too) is resolved in the process that runs the block, where
  ``quatpose._backends`` opens it and builds its kernels once;
* blocks run along the batch axes; the component axes of each argument (the
  4 of a quaternion) are one chunk, rechunked when they are not.  NumPy
  arrays and lists among the arguments broadcast like NumPy's (they are
  chunked like the Dask ones); Python scalars go to every block as they are,
  so they stay weak (NEP 50);
* element checks run in the blocks.  A bad element raises the ``ValueError``
  of the NumPy path with its index in the whole array: the block's index in
  the message's ``at index`` wording (``_validation._where``) is translated
  with the block's offset.  When bad elements sit in several blocks, the one
  reported is in the block that failed first.
"""
from __future__ import annotations

import functools
import importlib
import inspect
import itertools
import operator
import re
import sys
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import _backends
from . import _validation as v

_NEVER_DASK = frozenset((np.ndarray, np.float32, np.float64, int, float, bool, complex, str, bytes, list, tuple,
                         type(None)))


def is_dask_array(value: Any) -> bool:
    """Whether ``value`` is a ``dask.array.Array``, told without importing dask."""
    cls = type(value)
    if cls in _NEVER_DASK or not cls.__module__.startswith("dask."):
        return False
    array = sys.modules.get("dask.array")
    return array is not None and isinstance(value, array.Array)


def _dask_array():
    return importlib.import_module("dask.array")


def accepting(func: Callable) -> Callable:
    """``func``, a public function, also taking Dask arrays (see the module doc)."""
    signature = inspect.signature(func)
    builder = _BUILDERS.get(func.__name__)

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any):
        for value in itertools.chain(args, kwargs.values()):
            if type(value) not in _NEVER_DASK and is_dask_array(value):
                break
        else:
            return func(*args, **kwargs)
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        if builder is None:
            name = next(n for n, a in bound.arguments.items() if is_dask_array(a))
            raise TypeError(f"`{name}` is a Dask array, but {func.__name__} takes NumPy arrays only (it reduces over "
                            f"whole sequences); pass `{name}.compute()`.")
        return builder(wrapper, bound.arguments)

    return wrapper


# --------------------------------------------------------------------------- the block call


@dataclass(frozen=True)
class _Relocation:
    """How a block's error message becomes the whole array's.

    ``shape`` is the batch shape of the whole result; a message about argument
    ``name`` indexes the batch dims ``spaces[name]`` (default: all of them),
    and the argument is broadcast along the dims not in ``spans[name]``
    (default: none), where the NumPy path reports coordinate 0 whatever the
    block's offset.
    """

    shape: tuple[int, ...]
    spaces: dict[str, tuple[int, ...]] = field(default_factory=dict)
    spans: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def _dims(self, name: str, count: int | None) -> tuple[int, ...] | None:
        """The dims a message about ``name`` with ``count`` coordinates (None: a flat index) indexes."""
        dims = self.spaces.get(name)
        if dims is not None and (count is None or len(dims) == count):
            return dims
        every = tuple(range(len(self.shape)))
        return every if count is None or count == len(every) else None

    def _shift(self, name: str, dims: tuple[int, ...], coords, origin: tuple[int, ...]) -> tuple[int, ...]:
        spans = self.spans.get(name, dims)
        return tuple(int(c) + (origin[d] if d in spans else 0) for c, d in zip(coords, dims))

    def error(self, exc: ValueError, origin: tuple[int, ...], local: tuple[int, ...]) -> ValueError:
        """``exc`` raised by a block at ``origin`` of shape ``local``, with the indices in the whole result."""
        message = str(exc)
        named = _LEADING_NAME.match(message)
        if named is None:
            return exc
        name = named.group(1)

        def flat(match: re.Match) -> str:
            index, coords = int(match.group(1)), match.group(2)
            dims = self._dims(name, None if coords is None else coords.count(",") + 1)
            if not dims:
                return match.group(0)
            whole = tuple(self.shape[d] for d in dims)
            if coords is None:  # a flat index without its coordinates (1-D, or as nearest_rotation words it)
                where = np.unravel_index(index, tuple(local[d] for d in dims))
                return f"index {int(np.ravel_multi_index(self._shift(name, dims, where, origin), whole))}"
            where = self._shift(name, dims, coords.split(","), origin)
            return v._where(int(np.ravel_multi_index(where, whole)), whole)

        def multi(match: re.Match, name: str = name) -> str:
            coords = match.group(2).split(",")
            dims = self._dims(match.group(1) or name, len(coords))
            if dims is None:
                return match.group(0)
            shifted = ", ".join(map(str, self._shift(match.group(1) or name, dims, coords, origin)))
            return f"{match.group(1)}[{shifted}]" if match.group(1) else f"index {shifted}"

        relocated = _SUBSCRIPT.sub(multi, _MULTI_INDEX.sub(multi, _FLAT_INDEX.sub(flat, message)))
        return exc if relocated == message else type(exc)(relocated)


_LEADING_NAME = re.compile(r"`(\w+)`")
#: "index 7" or "index 7 (batch index (1, 3))", as _validation._where words it
_FLAT_INDEX = re.compile(r"index (\d+)(?![\d,])(?: \(batch index \((\d+(?:, \d+)+)\)\))?")
#: "index 1, 3" and "times[1, 3]": coordinates as interpolation's messages give them
_MULTI_INDEX = re.compile(r"()index (\d+(?:, \d+)+)")
_SUBSCRIPT = re.compile(r"(\w+)\[(\d+(?:, \d+)*)\]")


def _call_block(place: tuple, *blocks: Any, call: Callable, names: tuple[str, ...], literals: dict,
                members: tuple[str, ...] | None, relocation: _Relocation) -> tuple:
    """One block: ``call`` on the NumPy blocks (and the literal arguments); its results as a tuple."""
    try:
        out = call(**literals, **dict(zip(names, blocks)))
    except ValueError as exc:
        raise relocation.error(exc, *place) from None
    if members is not None:  # a Poses: its arrays
        return tuple(getattr(out, m) for m in members)
    return out if isinstance(out, tuple) else (out,)


@dataclass
class _Graph:
    """The arguments of one lazy call, indexed for ``blockwise``: batch dims 0..nb-1, then component dims."""

    batch: tuple[int, ...]
    arrays: dict[str, Any] = field(default_factory=dict)  # name -> Dask array
    indices: dict[str, tuple[int, ...]] = field(default_factory=dict)
    literals: dict[str, Any] = field(default_factory=dict)

    def add(self, name: str, array: Any, dims: tuple[int, ...], components: int) -> None:
        """``array`` whose batch axes are the result's ``dims``, followed by ``components`` axes (one chunk)."""
        first = array.ndim - components
        if any(len(array.chunks[axis]) > 1 for axis in range(first, array.ndim)):
            array = array.rechunk({axis: -1 for axis in range(first, array.ndim)})
        start = len(self.batch) + sum(a.ndim for a in self.arrays.values())
        self.arrays[name] = array
        self.indices[name] = tuple(dims) + tuple(range(start, start + components))

    def run(self, call: Callable, token: str, dtype: np.dtype, outputs: tuple[tuple[int, ...], ...],
            relocation: _Relocation, members: tuple[str, ...] | None = None) -> list:
        """The results (trailing shapes ``outputs``) of ``call`` over the blocks, as Dask arrays."""
        da = _dask_array()
        from dask.array.core import unify_chunks
        from dask.layers import ArrayValuesDep

        chunkss, arrays = unify_chunks(*itertools.chain.from_iterable(
            (self.arrays[n], self.indices[n]) for n in self.arrays))
        nb = len(self.batch)
        chunks = tuple(chunkss.get(d, (self.batch[d],)) for d in range(nb))
        starts = [np.cumsum((0,) + c[:-1]).tolist() for c in chunks]
        places = {bid: (tuple(starts[d][i] for d, i in enumerate(bid)), tuple(chunks[d][i] for d, i in enumerate(bid)))
                  for bid in itertools.product(*(range(len(c)) for c in chunks))}
        batch_ind = tuple(range(nb))
        tmp = da.blockwise(
            _call_block, batch_ind, ArrayValuesDep(chunks, places), batch_ind,
            *itertools.chain.from_iterable(zip(arrays, self.indices.values())),
            call=call, names=tuple(self.arrays), literals=self.literals, members=members, relocation=relocation,
            token=f"quatpose-{token}", new_axes={d: self.batch[d] for d in range(nb) if d not in chunkss},
            concatenate=True, align_arrays=False, meta=np.empty((0,) * nb, dtype))
        return [tmp.map_blocks(operator.getitem, i, new_axis=list(range(nb, nb + len(trailing))) or None,
                               chunks=chunks + tuple((s,) for s in trailing), token=f"quatpose-{token}-{i}",
                               meta=np.empty((0,) * (nb + len(trailing)), dtype))
                for i, trailing in enumerate(outputs)]


def _stand_in(name: str, value: Any) -> np.ndarray:
    """``value`` as the NumPy path reads it; for a Dask array a zero-strided NumPy array of its shape and dtype,
    so the shape and dtype checks see what the blocks will hold without reading them."""
    if not is_dask_array(value):
        return v.as_numeric_array(name, value)
    if any(np.isnan(s) for s in value.shape):
        raise ValueError(f"`{name}` has unknown chunk sizes; call `{name}.compute_chunk_sizes()` first.")
    return v.as_numeric_array(name, np.broadcast_to(np.zeros((), value.dtype), value.shape))


def _as_dask(name: str, value: Any, stand_in: np.ndarray, dtype: np.dtype | None) -> Any:
    """A Dask argument as it is; a NumPy one as one chunk (chunked like the Dask ones later); a list, which NumPy
    would cast to the compute dtype ``dtype`` (None: a parameter, cast in the block), cast now."""
    if is_dask_array(value):
        return value
    array = stand_in if hasattr(value, "dtype") or dtype is None else stand_in.astype(dtype)
    return _dask_array().from_array(array, chunks=-1)


# --------------------------------------------------------------------------- the ops


@dataclass(frozen=True)
class _Op:
    """A public op: its array arguments with their component shapes, its per-element parameters and results."""

    geometry: tuple[tuple[str, tuple[int, ...]], ...]
    params: tuple[str, ...] = ()
    outputs: tuple[tuple[int, ...], ...] = ((4,),)


_Q = (("q", (4,)),)
_PAIR = (("q0", (4,)), ("q1", (4,)))
OPS: dict[str, _Op] = {
    "multiply": _Op((("a", (4,)), ("b", (4,)))),
    "conjugate": _Op(_Q),
    "inverse": _Op(_Q),
    "norm": _Op(_Q, outputs=((),)),
    "normalize": _Op(_Q),
    "left_matrix": _Op(_Q, outputs=((4, 4),)),
    "right_matrix": _Op(_Q, outputs=((4, 4),)),
    "rotate": _Op((("q", (4,)), ("vectors", (3,))), outputs=((3,),)),
    "to_matrix": _Op(_Q, outputs=((3, 3),)),
    "to_matrix4": _Op((("q", (4,)), ("translation", (3,))), outputs=((4, 4),)),
    "from_matrix": _Op((("matrix", (3, 3)),)),  # or (4, 4), by the argument's shape
    "from_frame": _Op((("x_axis", (3,)), ("y_axis", (3,)), ("z_axis", (3,)))),
    "from_frames": _Op((("frames", (3, 3)),)),
    "from_axis_angle": _Op((("axis", (3,)),), params=("angle",)),
    "to_axis_angle": _Op(_Q, outputs=((3,), ())),
    "from_euler": _Op((("angles", (3,)),)),
    "to_euler": _Op(_Q, outputs=((3,),)),
    "nlerp": _Op(_PAIR, params=("t",)),
    "slerp": _Op(_PAIR, params=("t",)),
}
"""The public ops that take Dask arrays (by function name); a (..., 4) or (..., 3) batch of any shape."""


def _check_literals(arguments: dict[str, Any]) -> None:
    """The non-array arguments the blocks get, checked now: the backend's name (it is resolved in the blocks)
    and an Euler sequence."""
    _backends.split(arguments.get("backend", "auto"))
    if "seq" in arguments and arguments.get("method", "euler-lerp") == "euler-lerp":
        v.euler_sequence(arguments["seq"])


def _build_op(call: Callable, arguments: dict[str, Any]):
    op = OPS[call.__name__]
    _check_literals(arguments)
    trailing = dict(op.geometry) | {name: () for name in op.params}
    if "matrix" in trailing and tuple(np.shape(arguments["matrix"])[-2:]) == (4, 4):
        trailing["matrix"] = (4, 4)
    present = [name for name in trailing if arguments[name] is not None]  # to_matrix4's translation, from_frame's z
    stand_ins = {name: _stand_in(name, arguments[name]) for name in present}
    geometry = [name for name, _ in op.geometry if name in stand_ins]
    dtype = v.compute_dtype([arguments[n] for n in geometry], [stand_ins[n] for n in geometry])
    batches = {name: v.check_trailing(name, stand_ins[name], trailing[name]) for name in present}
    batch = v.broadcast_batch(list(batches.items()))
    nb = len(batch)
    graph = _Graph(batch, literals={k: a for k, a in arguments.items() if k not in trailing})
    spans = {}
    for name in present:
        value, own = arguments[name], batches[name]
        if name in op.params and not is_dask_array(value) and np.ndim(value) == 0:
            graph.literals[name] = value  # a Python or NumPy scalar: the same in every block
            continue
        dims = tuple(range(nb - len(own), nb))
        spans[name] = tuple(d for d, size in zip(dims, own) if size != 1)
        array = _as_dask(name, value, stand_ins[name], dtype if name in geometry else None)
        graph.add(name, array, dims, len(trailing[name]))
    spaces = {}
    t_shape = batches.get("t")
    if call.__name__ == "slerp" and "t" in graph.arrays and _grid(arguments, stand_ins["t"]):
        # slerp's grid kernel: its messages index the pairs (the q batch without its last axis of 1) or the times
        spaces = {"q0": tuple(range(nb - 1)), "q1": tuple(range(nb - 1)), "t": (nb - 1,)}
        graph.arrays["t"] = _without_single_chunks(graph.arrays["t"], len(t_shape) - 1)
    outs = graph.run(call, call.__name__, dtype, op.outputs, _Relocation(batch, spaces, spans))
    return tuple(outs) if len(outs) > 1 else outs[0]


def _grid(arguments: dict[str, Any], t: np.ndarray) -> bool:
    """Whether the NumPy path of slerp runs the grid kernel for arguments of these shapes (as ``_api.slerp``)."""
    from ._api import _quaternion_batch

    batch = _quaternion_batch(arguments["q0"], arguments["q1"])
    return batch is not None and t.ndim == 1 and t.shape[0] != 1 and (batch == () or batch[-1] == 1)


def _without_single_chunks(array: Any, axis: int) -> Any:
    """``array`` with no chunk of length 1 along ``axis`` unless the axis has length 1 (each merged with the one
    before it): a block of one time would leave slerp's grid kernel for its element-wise one."""
    chunks = list(array.chunks[axis])
    if len(chunks) < 2 or 1 not in chunks:
        return array
    merged = [chunks[0]]
    for size in chunks[1:]:
        if size == 1 or merged[-1] == 1:
            merged[-1] += size
        else:
            merged.append(size)
    return array.rechunk({axis: tuple(merged)})


# --------------------------------------------------------------------------- interpolate


def _build_interpolate(call: Callable, arguments: dict[str, Any]):
    """``interpolate`` over blocks of pairs (and of times when ``t`` is a Dask array): a Poses of Dask arrays."""
    from . import interpolation as ip

    method = ip._method("method", arguments["method"], ip.METHODS)
    _check_literals(arguments)
    t = arguments["t"]
    times = ip._steps_or_times(arguments["steps"], _stand_in("t", t) if is_dask_array(t) else t)
    if is_dask_array(t):
        times = t  # its shape and dtype checked; whether it is finite, in the blocks
    if (arguments["p0"] is None) != (arguments["p1"] is None):
        raise ValueError("Pass both `p0` and `p1` (positions of G and H, shape (N, 3)) or neither.")
    rotation = (3, 3) if arguments["frames"] else (4,)
    trailing = {"q0": rotation, "q1": rotation}
    if arguments["p0"] is not None:
        trailing.update(p0=(3,), p1=(3,))
    stand_ins = {name: ip._pairs_array(name, _stand_in(name, arguments[name]), tail) for name, tail in trailing.items()}
    dtype = v.compute_dtype([arguments[n] for n in trailing], list(stand_ins.values()))
    (n,) = v.broadcast_batch([(name, a.shape[:1]) for name, a in stand_ins.items()])
    graph = _Graph((n, len(times)), literals={k: a for k, a in arguments.items() if k not in trailing and k != "t"})
    graph.literals["steps"] = None  # the blocks get the times instead
    spans = {"t": (1,)}
    for name, tail in trailing.items():
        value = arguments[name]
        pairs = np.ndim(value) > len(tail)  # (N, ...), not one pose
        spans[name] = (0,) if pairs else ()
        array = _as_dask(name, value, stand_ins[name] if pairs else stand_ins[name][0], dtype)
        graph.add(name, array, (0,) if pairs else (), len(tail))
    t_array = times if is_dask_array(times) else _dask_array().from_array(times, chunks=-1)
    if method in ("frame-lerp", "euler-lerp"):  # their signs are made continuous along the whole time axis
        t_array = t_array.rechunk(-1)
    graph.add("t", t_array, (1,), 0)
    members = ("q",) + (("p",) if "p0" in trailing else ()) + (("frames",) if method == "frame-lerp" else ())
    outputs = {"q": (4,), "p": (3,), "frames": (3, 3)}
    spaces = {"q0": (0,), "q1": (0,), "p0": (0,), "p1": (0,), "t": (1,), "matrix": (0, 1)}
    outs = dict(zip(members, graph.run(call, "interpolate", dtype, tuple(outputs[m] for m in members),
                                       _Relocation(graph.batch, spaces, spans), members)))
    return ip.Poses(t=t_array.astype(dtype), method=method, **outs)


_BUILDERS: dict[str, Callable] = {**{name: _build_op for name in OPS}, "interpolate": _build_interpolate}
