"""Dask arrays in, Dask arrays out: the public functions, lazily, one backend call per block.

The public ops (through ``_api._with_conventions``) and
:func:`quatpose.interpolation.interpolate` are wrapped by :func:`accepting`,
the sampling methods of :class:`~quatpose.interpolation.Trajectory` by
:func:`sampling`, and ``Trajectory(...)`` of Dask keyframes is a
:func:`trajectory_class`.  Without a ``dask.array.Array`` among the arguments the wrapper calls the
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
            raise TypeError(f"`{name}` is a Dask array, but {func.__name__} works on whole NumPy arrays only "
                            f"(along whole sequences or axes); pass `{name}.compute()`.")
        return builder(wrapper, bound.arguments)

    return wrapper


# --------------------------------------------------------------------------- the block call


@dataclass(frozen=True)
class _Relocation:
    """How a block's error message becomes the whole array's.

    ``shape`` is the batch shape of the whole result, followed by ``components``
    more axes that messages may index but that every block holds whole (a
    trajectory's keyframes).  A message about argument ``name`` with n
    coordinates indexes the first of ``spaces[name]`` (tuples of axes of
    ``shape``) with n axes, a flat index the first of them (default: the batch
    axes); the argument is broadcast along the axes not in ``spans[name]``
    (default: none), where the NumPy path reports coordinate 0 whatever the
    block's offset.
    """

    shape: tuple[int, ...]
    spaces: dict[str, tuple[tuple[int, ...], ...]] = field(default_factory=dict)
    spans: dict[str, tuple[int, ...]] = field(default_factory=dict)
    components: int = 0
    #: words that number an axis of the result in messages ("trajectory 17": axis 0)
    words: dict[str, int] = field(default_factory=dict)

    def _dims(self, name: str, count: int | None) -> tuple[int, ...] | None:
        """The axes a message about ``name`` with ``count`` coordinates (None: a flat index) indexes."""
        for dims in self.spaces.get(name, ()):
            if count is None or len(dims) == count:
                return dims
        batch = tuple(range(len(self.shape) - self.components))
        return batch if count is None or count == len(batch) else None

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
        whole = self.shape[len(self.shape) - self.components:]
        origin, local = tuple(origin) + (0,) * self.components, tuple(local) + whole

        def flat(match: re.Match) -> str:
            index, coords = int(match.group(1)), match.group(2)
            dims = self._dims(name, None if coords is None else coords.count(",") + 1)
            if not dims or not any(origin[d] for d in dims if d in self.spans.get(name, dims)):
                return match.group(0)  # nothing to shift (on a component axis, a broadcast one or the first block)
            sizes = tuple(self.shape[d] for d in dims)
            if coords is None:  # a flat index without its coordinates (1-D, or as nearest_rotation words it)
                where = np.unravel_index(index, tuple(local[d] for d in dims))
                return f"index {int(np.ravel_multi_index(self._shift(name, dims, where, origin), sizes))}"
            where = self._shift(name, dims, coords.split(","), origin)
            return v._where(int(np.ravel_multi_index(where, sizes)), sizes)

        def multi(match: re.Match) -> str:
            coords = match.group(2).split(",")
            dims = self._dims(name, len(coords))
            if dims is None:
                return match.group(0)
            shifted = ", ".join(map(str, self._shift(name, dims, coords, origin)))
            return f"{match.group(1)}[{shifted}]" if match.group(1) else f"index {shifted}"

        def word(match: re.Match) -> str:
            axis = self.words.get(match.group(1))
            return match.group(0) if axis is None else f"{match.group(1)} {int(match.group(2)) + origin[axis]}"

        relocated = _SUBSCRIPT.sub(multi, _MULTI_INDEX.sub(multi, _FLAT_INDEX.sub(flat, message)))
        relocated = _WORD_INDEX.sub(word, relocated)
        return exc if relocated == message else type(exc)(relocated)


_LEADING_NAME = re.compile(r"`(\w+)(?:\[[\d, ]*\])?`")  # `q` or `times[3, 7]`
#: "index 7" or "index 7 (batch index (1, 3))", as _validation._where words it
_FLAT_INDEX = re.compile(r"index (\d+)(?![\d,])(?: \(batch index \((\d+(?:, \d+)+)\)\))?")
#: "index 1, 3" and "times[1, 3]": coordinates as interpolation's messages give them
_MULTI_INDEX = re.compile(r"()index (\d+(?:, \d+)+)")
_SUBSCRIPT = re.compile(r"(\w+)\[(\d+(?:, \d+)*)\]")
_WORD_INDEX = re.compile(r"\b([a-z]+) (\d+)\b")


def _call_block(place: tuple, *blocks: Any, call: Callable, names: tuple[str, ...], literals: dict,
                members: tuple[str, ...] | None, relocation: _Relocation) -> tuple:
    """One block: ``call`` on the NumPy blocks (and the literal arguments); its results as a tuple.

    Each argument comes as nested one-element lists, one level per component axis (one chunk each):
    unwrapped, not concatenated, which would copy it.
    """
    arrays = []
    for block in blocks:
        while isinstance(block, list):
            (block,) = block
        arrays.append(block)
    try:
        out = call(**literals, **dict(zip(names, arrays)))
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
    constants: dict[str, Any] = field(default_factory=dict)  # name -> a Delayed every block gets whole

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
        from dask.layers import ArrayValuesDep  # per-block values, as map_blocks passes its block_info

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
            *itertools.chain.from_iterable((c, None) for c in self.constants.values()),
            call=call, names=tuple(self.arrays) + tuple(self.constants), literals=self.literals, members=members,
            relocation=relocation, token=f"quatpose-{token}",
            new_axes={d: self.batch[d] for d in range(nb) if d not in chunkss},
            concatenate=False, align_arrays=False, meta=np.empty((0,) * nb, dtype))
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


def _public_ops() -> dict[str, _Op]:
    """The public functions that take Dask arrays: the op spec's (``quatpose.ops``; slerp's grid is slerp's
    shape case), and from_frame, from_frames, which build frames for from_matrix."""
    from . import ops

    table = {name: _Op(tuple((a.name, a.trailing) for a in op.arrays if not a.parameter),
                       tuple(a.name for a in op.arrays if a.parameter), op.outputs)
             for name, op in ops.OPS.items() if not op.grid}
    axes = (("x_axis", (3,)), ("y_axis", (3,)), ("z_axis", (3,)))
    return {**table, "from_frame": _Op(axes), "from_frames": _Op((("frames", (3, 3)),)),
            "pose_to_matrix": _Op((("q", (4,)), ("p", (3,))), outputs=((4, 4),)),
            "pose_from_matrix": _Op((("T", (4, 4)),), outputs=((4,), (3,)))}


OPS: dict[str, _Op] = _public_ops()
"""The public ops that take Dask arrays, by function name."""

#: component shapes an argument may also have, told by its shape: from_matrix's 4×4, pose_from_matrix's [R | t]
_ALSO = {"matrix": (4, 4), "T": (3, 4)}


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
    for name, shape in _ALSO.items():
        if name in trailing and tuple(np.shape(arguments[name])[-len(shape):]) == shape:
            trailing[name] = shape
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
    grid = _grid_op(call.__name__, arguments, stand_ins) if "t" in graph.arrays else None
    if grid is not None:
        # a grid kernel (slerp's, sclerp's): its messages index the pairs (the batch without its last axis of 1)
        # or the times
        pairs = (tuple(range(nb - 1)),)
        spaces = {**{a.name: pairs for a in grid.batched}, "t": ((nb - 1,),)}
        graph.arrays["t"] = _without_single_chunks(graph.arrays["t"], len(batches["t"]) - 1)
    outs = graph.run(call, call.__name__, dtype, op.outputs, _Relocation(batch, spaces, spans))
    return tuple(outs) if len(outs) > 1 else outs[0]


def _grid_op(name: str, arguments: dict[str, Any], stand_ins: dict[str, np.ndarray]):
    """The grid op (``ops.OPS[name + "_grid"]``) that the NumPy path runs for arguments of these shapes, else None
    (the rule of ``_api._grid_times``, on the stand-ins)."""
    from . import ops
    from ._api import _batch_of, _grid_times

    grid = ops.OPS.get(name + "_grid")
    if grid is None:
        return None
    batch = _batch_of(*((stand_ins[a.name], a.trailing[-1]) for a in grid.batched))
    return grid if _grid_times(None, stand_ins["t"], batch) is not None else None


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
    spaces = {**dict.fromkeys(("q0", "q1", "p0", "p1"), ((0,),)), "t": ((1,),), "matrix": ((0, 1),)}
    outs = dict(zip(members, graph.run(call, "interpolate", dtype, tuple(outputs[m] for m in members),
                                       _Relocation(graph.batch, spaces, spans), members)))
    return ip.Poses(t=_times_like(t_array, _interpolated_times, np.dtype(dtype)), method=method, **outs)


def _times_like(times: Any, of_block: Callable, dtype: np.dtype) -> Any:
    """The sample times as the NumPy path returns them: ``of_block`` (the real function on a stand-in of one pose
    pair or one trajectory, O(M) work) over the blocks of ``times``, its errors indexed in the whole array."""
    graph = _Graph(tuple(times.shape), literals={"dtype": dtype})
    graph.add("times", times, tuple(range(times.ndim)), 0)
    out = of_block(times=np.zeros((1,) * times.ndim), dtype=dtype)
    return graph.run(of_block, "times", out.dtype, ((),), _Relocation(graph.batch))[0]


def _interpolated_times(times: np.ndarray, dtype: np.dtype) -> np.ndarray:
    from .interpolation import interpolate

    identity = np.array([0, 0, 0, 1], dtype)
    return interpolate(identity, identity, t=times, backend="numpy").t


# --------------------------------------------------------------------------- trajectories


def sampling(method: Callable) -> Callable:
    """A sampling method of Trajectory (``__call__``, ``velocity``, ``angular_velocity``) also taking Dask sample
    times: blocks of the times (along M; (B, M) times whole along B), the NumPy trajectory in every block."""

    @functools.wraps(method)
    def wrapper(self, times: Any):
        if not is_dask_array(times):
            return method(self, times)
        stand_in = _sample_times(self.batch, times)
        method(self, np.zeros(stand_in.shape[:-1] + (0,)))  # what does not depend on the times: velocity's positions
        times = times if times.ndim else times[None]
        graph = _Graph((self.batch, stand_in.shape[-1]))
        graph.add("times", times.rechunk({0: -1}) if times.ndim == 2 else times, tuple(range(2 - times.ndim, 2)), 0)
        graph.constants["trajectory"] = importlib.import_module("dask").delayed(self, pure=False)
        graph.literals["what"] = method.__name__
        relocation = _Relocation(graph.batch, {"times": ((1,), (0, 1))})
        return _sampled(self, method.__name__, times, graph, relocation, _evaluate, self.p is not None)

    return wrapper


def _sample_times(batch: int, times: Any) -> np.ndarray:
    """The stand-in of sample times for a trajectory of ``batch`` rows, checked: (M,) or (batch, M)."""
    from .interpolation import _shape_error

    stand_in = _stand_in("times", times)
    stand_in = stand_in if stand_in.ndim else stand_in[None]
    if not (stand_in.ndim == 1 or (stand_in.ndim == 2 and stand_in.shape[0] == batch)):
        raise _shape_error("times", f"(M,) or ({batch}, M)", stand_in)
    return stand_in


def _sampled(trajectory: Any, what: str, times: Any, graph: _Graph, relocation: _Relocation, call: Callable,
             positions: bool):
    """The lazy result of ``trajectory.what(times)``: a Poses for ``__call__``, else (B, M, 3) velocities."""
    from .interpolation import Poses

    if what != "__call__":
        return graph.run(call, what.strip("_"), trajectory.dtype, ((3,),), relocation)[0]
    members = ("q", "p") if positions else ("q",)
    outs = dict(zip(members, graph.run(call, "trajectory", trajectory.dtype, ((4,), (3,))[:len(members)],
                                       relocation, members)))
    return Poses(t=_times_like(times, _sampled_times, trajectory.dtype), method=trajectory.method, **outs)


@functools.cache
def trajectory_class(base: type) -> type:
    """The Trajectory of Dask keyframes (``Trajectory.__new__`` picks it when times, q or p is a Dask array)."""

    class LazyTrajectory(base):
        """Keyframes as Dask arrays, in blocks of trajectories (B; the K keyframes of each in one chunk).

        Shapes, dtypes and names are checked now; each block of trajectories is
        set up (normalized, made sign continuous, squad's controls) and sampled
        by one Trajectory where it is computed, so the set-up arrays (``q``,
        ``controls``, ...) are not held here.  Sampling returns Dask arrays
        (sample times (M,) whole in each block, or (B, M) in the keyframes'
        blocks of trajectories); an element the set-up refuses raises its
        ValueError, index in the whole array, when they are computed.
        """

        def __init__(self, times, q, p=None, *, method="slerp", positions="linear", outside="raise", backend="auto",
                     check=True):
            from . import interpolation as ip

            self.method = ip._method("method", method, ip.TRAJECTORY_METHODS)
            self.positions = ip._method("positions", positions, ip.POSITION_METHODS)
            self.outside = ip._method("outside", outside, ip.OUTSIDE_MODES)
            _check_literals({"backend": backend})
            self.backend, self.check = backend, check
            keys = {"times": times, "q": q, "p": p}
            stand_ins = {name: _stand_in(name, a) for name, a in keys.items() if a is not None}
            single = stand_ins["q"].ndim == 2 and stand_ins["q"].shape[1] == 4
            if not single and (stand_ins["q"].ndim != 3 or stand_ins["q"].shape[2] != 4):
                raise ip._shape_error("q", "(B, K, 4) or (K, 4)", stand_ins["q"])
            b, k = (1,) + stand_ins["q"].shape[:1] if single else stand_ins["q"].shape[:2]
            if k < 2:
                raise ValueError(f"A trajectory needs at least 2 keyframes; `q` has shape "
                                 f"{v._shape_str(stand_ins['q'].shape)}.")
            if p is not None and stand_ins["p"].shape not in ((k, 3), (b, k, 3), (1, k, 3)):
                raise ip._shape_error("p", f"({b}, {k}, 3) or ({k}, 3) to match `q`", stand_ins["p"])
            if stand_ins["times"].shape not in ((k,), (b, k)):
                expected = f"({k},) or ({b}, {k}) to match `q` {v._shape_str(stand_ins['q'].shape)}"
                raise ip._shape_error("times", expected, stand_ins["times"])
            self.dtype = v.compute_dtype([q, p] if p is not None else [q],
                                         [stand_ins["q"]] + ([stand_ins["p"]] if p is not None else []))
            self._b, self._keys = b, {name: (a if is_dask_array(a) else _as_dask(name, a, stand_ins[name], None))
                                      for name, a in keys.items() if a is not None}
            if single:
                self._keys["q"] = self._keys["q"][None]
            da = _dask_array()
            self.times = self._keys["times"].astype(np.float64)
            self.p = None if p is None else da.broadcast_to(self._keys["p"], (b, k, 3)).astype(self.dtype)

        @property
        def batch(self) -> int:
            return self._b

        def __call__(self, times):
            return self._sample("__call__", times)

        def velocity(self, times):
            if self.p is None:
                base.velocity.__wrapped__(self, times)  # raises: no positions
            return self._sample("velocity", times)

        def angular_velocity(self, times):
            return self._sample("angular_velocity", times)

        def _sample(self, what: str, times):
            stand_in = _sample_times(self._b, times)
            times = times if is_dask_array(times) else _as_dask("times", times, stand_in, None)
            times = times if times.ndim else times[None]
            graph = _Graph((self._b, stand_in.shape[-1]))
            for name, array in self._keys.items():
                per_row = array.ndim == (2 if name == "times" else 3)
                graph.add("key_" + name, array, (0,) if per_row else (), array.ndim - per_row)
            graph.add("times", times.rechunk({times.ndim - 1: -1}), tuple(range(2 - times.ndim, 2)), 0)
            graph.literals.update(what=what, method=self.method, positions=self.positions, outside=self.outside,
                                  backend=self.backend, check=self.check)
            # messages index the keyframes (B, K) or the sample times (B, M); their M axis is one chunk
            keyframes = (0, 2)
            relocation = _Relocation(graph.batch + (self._keys["q"].shape[1],),
                                     {"q": (keyframes,), "times": ((2,), keyframes)}, components=1,
                                     words={"trajectory": 0})
            return _sampled(self, what, times, graph, relocation, _evaluate_keys, "p" in self._keys)

    return LazyTrajectory


def _evaluate_keys(key_times, key_q, times, what, key_p=None, **options):
    """One block of trajectories: set up from its keyframes and sampled."""
    from .interpolation import Trajectory

    return getattr(Trajectory(key_times, key_q, key_p, **options), what)(times)


def _evaluate(trajectory: Any, times: np.ndarray, what: str):
    return getattr(trajectory, what)(times)


def _sampled_times(times: np.ndarray, dtype: np.dtype) -> np.ndarray:
    from .interpolation import Trajectory

    stand_in = Trajectory([0.0, 1.0], np.array([[0, 0, 0, 1]] * 2, dtype), outside="clamp", backend="numpy")
    return stand_in(times.reshape(-1)).t.reshape(times.shape)


_BUILDERS: dict[str, Callable] = {**{name: _build_op for name in OPS}, "interpolate": _build_interpolate}
