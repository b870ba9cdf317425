"""Zarr stores of poses: the ``.npz`` layouts of :mod:`quatpose.io` as chunked, compressed folders.

A store (``poses.zarr``, a folder) holds arrays with the member names of the
``.npz`` layouts:

* pose pairs: ``q0``, ``q1`` (N, 4) quaternions (x, y, z, w), or (w, x, y, z)
  with ``scalar_first=True``; *or* ``frames0``, ``frames1`` (N, 3, 3), row k
  the k-th axis vector; optional ``p0``, ``p1`` (N, 3);
* keyframes: ``times`` (K,) or (B, K), ``q`` (B, K, 4) or (K, 4) (or
  ``frames``), optional ``p`` (B, K, 3) or (K, 3);
* poses (results): ``t`` (M,) or (B, M), ``q`` (N, M, 4), ``p`` (N, M, 3),
  ``R`` (N, M, 3, 3).

Stores are read as Dask arrays (nothing is read until they are computed) and
written chunk by chunk, each chunk by whichever process computes it, so a
job's memory is bounded by its chunks on any number of machines that share
the folder.  Output goes to a temporary folder beside the target, renamed
over it when complete (an existing target only with ``force=True``); on any
error or interrupt the temporary folder is removed.  Every problem with a
store raises :class:`quatpose.io.InputError` with a one-line message.
"""
from __future__ import annotations

import contextlib
import importlib
import os
import secrets
import shutil
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np

from . import _validation as v
from . import io as qio

__all__ = ["is_store", "open_pairs", "open_keyframes", "check_store_path", "output_store", "StoreWriter",
           "COMPRESSOR", "extra"]


def is_store(path: Any) -> bool:
    """Whether ``path`` names a zarr store (a ``.zarr`` folder, existing or not)."""
    return os.fspath(path).rstrip("/\\").lower().endswith(".zarr")


def extra(module: str):
    """``import module`` of the ``dask`` extra (dask, distributed, zarr), or an ImportError saying how to get it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{module} is missing ({exc}): zarr stores and Dask jobs need quatpose's dask extra, "
                          "pip install 'quatpose[dask]'") from exc


def _zarr():
    return extra("zarr")


def _open_group(path: str):
    name = os.path.basename(path.rstrip("/\\"))
    if not os.path.isdir(path):
        raise qio.InputError(f"{name}: no such store (a .zarr folder): {path}")
    try:
        return _zarr().open_group(path, mode="r")
    except Exception as exc:  # noqa: BLE001 - zarr's own errors: missing metadata, bad JSON, unknown format
        raise qio.InputError(f"{name}: not a readable zarr store: {qio._exc_text(exc)}") from None


def _arrays(path: str, allowed: Sequence[str], expected: str) -> dict[str, Any]:
    """The store's arrays by name, each of a real dtype; InputError for anything else in it."""
    name = os.path.basename(path.rstrip("/\\"))
    group = _open_group(path)
    arrays = dict(group.arrays())
    unknown = sorted(set(group.keys()) - set(arrays)) + [k for k in arrays if k not in allowed]
    if unknown:
        raise qio.InputError(f"{name}: unexpected member {unknown[0]!r} (expected {expected})")
    for key, array in arrays.items():
        qio._check_real_dtype(f"{name}: array {key!r}", np.dtype(array.dtype))
    return arrays


def _rows(name: str, arrays: dict[str, Any], wanted: dict[str, tuple[int, ...]]) -> int:
    """The common row count N of ``wanted`` (name -> trailing shape), after checking each has shape (N, ...)."""
    rows = None
    for key, tail in wanted.items():
        shape = tuple(arrays[key].shape)
        if shape[1:] != tail or len(shape) != 1 + len(tail):
            raise qio.InputError(f"{name}: array {key!r} has shape {v._shape_str(shape)}, expected "
                                 f"(N, {', '.join(map(str, tail))})")
        if rows is None:
            rows = shape[0]
        elif shape[0] != rows:
            first = next(iter(wanted))
            raise qio.InputError(f"{name}: array {key!r} has {shape[0]} rows but {first!r} has {rows}; all arrays need "
                                 "the same N")
    return int(rows)


def _pick(name: str, arrays: dict[str, Any], kinds: dict[str, tuple[str, ...]], what: str) -> str:
    """Which of ``kinds`` (kind -> its member names) the store holds: exactly one, complete."""
    held = [kind for kind, keys in kinds.items() if any(k in arrays for k in keys)]
    if len(held) > 1:
        a, b = (", ".join(kinds[k]) for k in held[:2])
        raise qio.InputError(f"{name}: give either {a} or {b}, not both")
    if not held:
        options = " or ".join(", ".join(keys) for keys in kinds.values())
        found = ", ".join(arrays) or "no arrays"
        raise qio.InputError(f"{name}: missing the {what}: expected {options} (found {found})")
    for key in kinds[held[0]]:
        if key not in arrays:
            raise qio.InputError(f"{name}: missing key {key!r} (found {', '.join(arrays)})")
    return held[0]


def _lazy(array: Any, rows: int | None, dtype: np.dtype, scalar_first: bool = False) -> Any:
    """A zarr array as a Dask array of ``dtype``, ``rows`` rows per block (None: the store's chunks);
    quaternions stored (w, x, y, z) are reordered to (x, y, z, w)."""
    da = extra("dask.array")
    out = da.from_zarr(array, chunks=(rows,) + tuple(array.shape[1:]) if rows else None)
    if scalar_first:
        out = out[..., [1, 2, 3, 0]]
    return out.astype(dtype)


@dataclass
class PairStore:
    """An opened store of pose pairs: what it holds, and its members as Dask arrays."""

    path: str
    kind: str  # "quaternions" or "frames"
    n: int
    file_dtype: np.dtype
    has_positions: bool
    scalar_first: bool
    _arrays: dict[str, Any]

    def dask(self, rows: int | None = None, dtype: Any = None) -> dict[str, Any]:
        """``q0``, ``q1`` (scalar last) or ``frames0``, ``frames1``, and ``p0``, ``p1`` when held: Dask arrays of
        ``dtype`` (default: the store's), ``rows`` pairs per block (default: the store's chunks)."""
        dtype = np.dtype(dtype or self.file_dtype)
        rotations = self.kind == "quaternions" and self.scalar_first
        return {key: _lazy(a, rows, dtype, rotations and key in ("q0", "q1")) for key, a in self._arrays.items()}

    def chunks(self, size: int, dtype: Any = None) -> Iterator[qio.PairChunk]:
        """The pairs in chunks of ``size`` rows as :class:`quatpose.io.PairChunk` (scalar last, ``dtype``, default
        the store's), read one chunk at a time: the same iteration as a ``.npz`` or ``.csv`` source."""
        dtype = np.dtype(dtype or self.file_dtype)
        first, second = _PAIR_KINDS[self.kind]
        for start in range(0, self.n, max(1, int(size))):
            rows = {key: np.array(a[start:start + size], dtype=dtype, order="C") for key, a in self._arrays.items()}
            if self.kind == "quaternions" and self.scalar_first:
                rows.update({key: qio.to_scalar_last(rows[key]) for key in (first, second)})
            yield qio.PairChunk(start, rows[first], rows[second], rows.get("p0"), rows.get("p1"))


_PAIR_KINDS = {"quaternions": ("q0", "q1"), "frames": ("frames0", "frames1")}


def open_pairs(path: Any, *, scalar_first: bool = False) -> PairStore:
    """Open a store of pose pairs (see the module docstring); its shapes and dtypes are checked now."""
    path = os.fspath(path)
    name = os.path.basename(path.rstrip("/\\"))
    arrays = _arrays(path, ("q0", "q1", "frames0", "frames1", "p0", "p1"), qio._PAIR_EXPECTED)
    kind = _pick(name, arrays, _PAIR_KINDS, "rotations")
    if ("p0" in arrays) != ("p1" in arrays):
        missing = "p1" if "p0" in arrays else "p0"
        raise qio.InputError(f"{name}: missing key {missing!r}: positions need both p0 and p1")
    wanted = dict.fromkeys(_PAIR_KINDS[kind], (4,) if kind == "quaternions" else (3, 3))
    if "p0" in arrays:
        wanted.update(p0=(3,), p1=(3,))
    n = _rows(name, arrays, wanted)
    dtype = qio._default_dtype(np.dtype(arrays[k].dtype) for k in _PAIR_KINDS[kind])
    return PairStore(path, kind, n, dtype, "p0" in arrays, scalar_first, {k: arrays[k] for k in wanted})


@dataclass
class KeyframeStore:
    """An opened store of keyframes: B trajectories of K keyframes."""

    path: str
    kind: str  # "quaternions" or "frames"
    b: int
    k: int
    single: bool  # one trajectory without a batch axis
    shared_times: bool  # times (K,)
    file_dtype: np.dtype
    has_positions: bool
    scalar_first: bool
    _arrays: dict[str, Any]

    def dask(self, rows: int | None = None, dtype: Any = None) -> dict[str, Any]:
        """``times`` (float64), ``q`` (scalar last) or ``frames``, and ``p`` when held, as Dask arrays with
        ``rows`` trajectories per block (default: the store's chunks; a single trajectory gets its batch axis)."""
        dtype = np.dtype(dtype or self.file_dtype)
        out = {}
        for key, array in self._arrays.items():
            per_row = not (key == "times" and self.shared_times)
            lazy = _lazy(array, rows if per_row and not self.single else None, np.dtype(np.float64) if key == "times"
                         else dtype, key == "q" and self.scalar_first)
            out[key] = lazy[None] if self.single and per_row else lazy
        return out

    @property
    def times(self) -> np.ndarray:
        """The keyframe times, (K,) or (B, K), float64, read whole (B·K values)."""
        return np.asarray(self._arrays["times"][...], dtype=np.float64)

    def chunks(self, size: int, dtype: Any = None) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]]:
        """(start, times (K,) or (b, K) float64, rotations (b, K, 4|3, 3), positions (b, K, 3) or None) for chunks
        of ``size`` trajectories, rotations and positions in ``dtype`` (default: the store's), q scalar last."""
        dtype = np.dtype(dtype or self.file_dtype)
        key = "q" if self.kind == "quaternions" else "frames"
        times = self.times if self.shared_times else None
        for start in range(0, self.b, max(1, int(size))):
            rows = slice(None) if self.single else slice(start, start + size)
            rot = np.array(self._arrays[key][rows], dtype=dtype, order="C")
            pos = np.array(self._arrays["p"][rows], dtype=dtype, order="C") if self.has_positions else None
            if self.single:
                rot, pos = rot[None], None if pos is None else pos[None]
            if key == "q" and self.scalar_first:
                rot = qio.to_scalar_last(rot)
            yield start, (times if times is not None else np.asarray(self._arrays["times"][rows], np.float64)), rot, pos


def open_keyframes(path: Any, *, scalar_first: bool = False) -> KeyframeStore:
    """Open a store of keyframes (see the module docstring); its shapes and dtypes are checked now (the times'
    values, which must be finite and strictly increasing, are checked where the blocks run)."""
    path = os.fspath(path)
    name = os.path.basename(path.rstrip("/\\"))
    arrays = _arrays(path, ("times", "q", "frames", "p"), qio._KEY_EXPECTED)
    if "times" not in arrays:
        raise qio.InputError(f"{name}: missing key 'times' (found {', '.join(arrays) or 'no arrays'})")
    kind = _pick(name, arrays, {"quaternions": ("q",), "frames": ("frames",)}, "rotations")
    key = "q" if kind == "quaternions" else "frames"
    tail = (4,) if kind == "quaternions" else (3, 3)
    shape = tuple(arrays[key].shape)
    if shape[-len(tail):] != tail or len(shape) not in (len(tail) + 1, len(tail) + 2):
        want = ", ".join(map(str, tail))
        raise qio.InputError(f"{name}: array {key!r} has shape {v._shape_str(shape)}, expected (B, K, {want}) or "
                             f"(K, {want})")
    single = len(shape) == len(tail) + 1
    b, k = (1, shape[0]) if single else shape[:2]
    times = tuple(arrays["times"].shape)
    if times != (k,) and (single or times != (b, k)):
        want = f"({k},)" if single else f"({k},) or ({b}, {k})"
        raise qio.InputError(f"{name}: array 'times' has shape {v._shape_str(times)}, expected {want} to match "
                             f"{key!r} {v._shape_str(shape)}")
    if k < 2:
        raise qio.InputError(f"{name}: a trajectory needs at least 2 keyframes, got {k}")
    if "p" in arrays:
        want_p = (k, 3) if single else (b, k, 3)
        if tuple(arrays["p"].shape) != want_p:
            raise qio.InputError(f"{name}: array 'p' has shape {v._shape_str(arrays['p'].shape)}, expected "
                                 f"{v._shape_str(want_p)}")
    dtype = qio._default_dtype([np.dtype(arrays[key].dtype)])
    return KeyframeStore(path, kind, int(b), int(k), single, times == (k,), dtype, "p" in arrays, scalar_first,
                         arrays)


# --------------------------------------------------------------------------- output


def _compressor():
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="lz4", clevel=1, shuffle="bitshuffle")


COMPRESSOR = "Blosc lz4 (level 1) with bit shuffle"
"""How output stores are compressed: about 0.83 of the raw size for float32 poses.  It costs CPU: a
51M-pose store job on one thread here took 16-18 s compressed, 9-13 s with ``compress=False``."""


def check_store_path(path: Any, *, force: bool = False, inputs: Sequence[Any] = ()) -> str:
    """Check that the store ``path`` can be written (as :func:`quatpose.io.check_output_path` does for files)."""
    path = os.fspath(path).rstrip("/\\")
    if not os.path.isdir(path):
        return qio.check_output_path(path, force=force, inputs=[os.fspath(i) for i in inputs])
    for other in inputs:
        with contextlib.suppress(OSError):
            if os.path.samefile(path, other):
                raise qio.InputError(f"output {path} is the input store; choose another output name")
    if not force:
        raise qio.InputError(f"output exists: {path} (use --force to overwrite)")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.access(folder, os.W_OK | os.X_OK):
        raise qio.InputError(f"output folder is not writable: {folder}")
    return path


class StoreWriter:
    """The arrays of an output store being written (in its temporary folder)."""

    def __init__(self, group, compress: bool = True):
        self.group, self.compress = group, compress

    def array(self, key: str, shape: tuple[int, ...], chunks: tuple[int, ...], dtype: Any):
        """A new array ``key`` (compressed unless the store is not); chunks are clipped to the shape (at least 1)."""
        chunks = tuple(max(1, min(c, s)) for c, s in zip(chunks, shape))
        return self.group.create_array(key, shape=shape, chunks=chunks, dtype=np.dtype(dtype),
                                       compressors=[_compressor()] if self.compress else None)


@contextlib.contextmanager
def output_store(path: Any, *, force: bool = False, inputs: Sequence[Any] = (),
                 compress: bool = True) -> Iterator[StoreWriter]:
    """A :class:`StoreWriter` on a temporary store beside ``path``, renamed over ``path`` when the block ends.

    On any exception (KeyboardInterrupt too) the temporary store is removed and
    the exception propagates.  An existing store at ``path`` (``force=True``) is
    moved aside, replaced and then deleted, so ``path`` is never a mixture.
    """
    path = check_store_path(path, force=force, inputs=inputs)
    folder, base = os.path.split(os.path.abspath(path))
    tmp = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.tmp")
    try:
        os.mkdir(tmp)
    except OSError as exc:
        raise qio.InputError(f"cannot create a store in {folder}: {exc.strerror or exc}") from None
    try:
        yield StoreWriter(_zarr().open_group(tmp, mode="w"), compress)
        old = None
        if os.path.lexists(path):
            if not force:
                raise qio.InputError(f"output exists: {path} (it appeared while writing; use --force to overwrite)")
            old = f"{tmp[:-4]}.old"
            os.replace(path, old)
        os.replace(tmp, path)
        tmp = old  # the replaced store, removed below
    finally:
        if tmp is not None:
            _remove(tmp)


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
