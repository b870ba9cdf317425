"""Pose jobs past one machine: zarr stores in and out, computed by Dask on a cluster or on local threads.

:func:`interpolate_store` is ``quatpose interpolate`` as a Dask job: the pairs
are read from a zarr store (or given as arrays) in blocks of pairs, each
block is interpolated where it is computed (the backend is resolved there)
and its poses are written to the output store as soon as they are made, so
no process holds more than a few blocks.  :func:`trajectory_store` is
``quatpose trajectory`` the same way, in blocks of trajectories.  :func:`client` gives the
``distributed.Client`` of a local cluster (``"local"``, ``"local:N"``) or of
a running scheduler (its address).  A worker that dies mid-job costs the
recomputation of its blocks: the scheduler gives them to another worker (or
to the one its nanny restarts) and the store ends complete.

Needs the ``dask`` extra: ``pip install 'quatpose[dask]'``.  See docs/scale.md
for multi-node clusters.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import itertools
import os
import time
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import numpy as np

from . import io as qio
from . import zarr_io

__all__ = ["BLOCK_POSES", "Job", "client", "interpolate_store", "trajectory_store"]

BLOCK_POSES = 1 << 20
"""Poses per block by default (the CLI's chunk): 16 MiB of float32 quaternions."""


@contextlib.contextmanager
def client(spec: str = "local", **cluster_options: Any) -> Iterator[Any]:
    """A ``distributed.Client`` for ``spec``, closed (with the cluster it started) when the block ends.

    ``"local"`` starts a ``LocalCluster`` of one single-threaded worker process
    per CPU, ``"local:N"`` of N; ``cluster_options`` go to ``LocalCluster``
    (``memory_limit=``, ...).  Anything else is the address of a running
    scheduler (``"tcp://10.0.0.5:8786"``, ``"10.0.0.5:8786"``).
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"Expected a Dask scheduler address or 'local[:N]', got {spec!r}.")
    distributed = zarr_io.extra("distributed")

    name, _, count = spec.partition(":")
    if name == "local":
        if count and not (count.isdigit() and int(count) > 0):
            raise ValueError(f"Expected 'local' or 'local:N' with N >= 1 workers, got {spec!r}.")
        options = {"n_workers": int(count) if count else os.cpu_count() or 1, "threads_per_worker": 1,
                   "processes": True, "dashboard_address": None, **cluster_options}
        with distributed.LocalCluster(**options) as cluster, distributed.Client(cluster) as c:
            yield c
        return
    try:
        connected = distributed.Client(spec, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"Cannot reach the Dask scheduler at {spec!r}: {exc}") from None
    with connected:
        yield connected


@dataclass(frozen=True)
class Job:
    """What :func:`interpolate_store` wrote."""

    output: str
    n: int  # pairs
    m: int  # times
    dtype: np.dtype
    members: tuple[str, ...]
    seconds: float

    @property
    def poses(self) -> int:
        return self.n * self.m


def _sources(source: Any, scalar_first: bool) -> tuple[str, dict[str, Any], np.dtype, list[str]]:
    """(kind, arrays, file dtype, input paths) of a pair store path or a mapping of arrays."""
    if isinstance(source, Mapping):
        kind = "frames" if "frames0" in source else "quaternions"
        rotations = ("frames0", "frames1") if kind == "frames" else ("q0", "q1")
        dtype = qio._default_dtype(np.dtype(getattr(source[k], "dtype", np.float64)) for k in rotations if k in source)
        return kind, dict(source), dtype, []
    store = zarr_io.open_pairs(source, scalar_first=scalar_first)
    return store.kind, store.dask(), store.file_dtype, [store.path]


def interpolate_store(source: Any, output: Any, *, steps: int | None = None, t: Any = None, method: str = "slerp",
                      seq: str = "xyz", dtype: Any = None, matrices: bool = False, scalar_first: bool = False,
                      backend: str = "auto", chunk: int | None = None, force: bool = False, compress: bool = True,
                      client: Any = None) -> Job:
    """Interpolate the pose pairs of ``source`` into the zarr store ``output``; what ``quatpose interpolate`` does.

    ``source`` is a pair store (:func:`quatpose.zarr_io.open_pairs`, read
    (w, x, y, z) with ``scalar_first``) or a mapping ``{"q0", "q1"[, "p0",
    "p1"]}`` (or ``frames0``, ``frames1``) of NumPy or Dask arrays, scalar
    last.  ``output`` gets ``t`` (M,), ``q`` (N, M, 4) ((w, x, y, z) with
    ``scalar_first``), ``p`` (N, M, 3) with positions and ``R`` (N, M, 3, 3)
    with ``matrices``, in ``dtype`` (default: the input's), in blocks of
    ``chunk`` pairs (default: about :data:`BLOCK_POSES` poses), compressed
    unless ``compress=False`` (:data:`quatpose.zarr_io.COMPRESSOR`);
    ``steps``, ``t``, ``method``, ``seq`` and ``backend`` as for
    :func:`quatpose.interpolation.interpolate`.  Computed on ``client`` (a
    ``distributed.Client``, see :func:`client`), else on threads of this
    process.  A bad pose raises its ValueError with the pair's index in the
    whole input; ``output`` is then left as it was.
    """
    da = zarr_io.extra("dask.array")

    from .interpolation import _steps_or_times, interpolate

    started = time.perf_counter()
    kind, arrays, file_dtype, inputs = _sources(source, scalar_first)
    zarr_io.check_store_path(output, force=force, inputs=inputs)
    dtype = np.dtype(dtype or file_dtype)
    m = int(t.shape[0]) if isinstance(t, da.Array) else len(_steps_or_times(steps, t))
    rows = max(1, int(chunk) if chunk else BLOCK_POSES // m)
    arrays = {key: (a if isinstance(a, da.Array) else da.asarray(a)).astype(dtype).rechunk({0: rows})
              for key, a in arrays.items()}
    r0, r1 = (arrays.pop(k) for k in (("frames0", "frames1") if kind == "frames" else ("q0", "q1")))
    poses = interpolate(r0, r1, steps, t=t, frames=kind == "frames", method=method, seq=seq, backend=backend,
                        **arrays)
    members = {"t": poses.t, "q": poses.q, "p": poses.p, "R": poses.to_matrix(backend=backend) if matrices else None}
    written = _write(members, output, scalar_first, force, compress, inputs, client)
    return Job(os.fspath(output), int(r0.shape[0]), int(poses.t.shape[-1]), dtype, written,
               time.perf_counter() - started)


def _write(members: dict[str, Any], output: Any, scalar_first: bool, force: bool, compress: bool,
           inputs: list[str], client: Any) -> tuple[str, ...]:
    """Compute the Dask arrays ``members`` (None: not written) into the new store ``output``, block by block.

    When a block fails, the blocks being written elsewhere finish before the
    temporary store is removed (they would otherwise make its folders again).
    """
    dask, da = zarr_io.extra("dask"), zarr_io.extra("dask.array")

    members = {key: a for key, a in members.items() if a is not None}
    if scalar_first:
        members["q"] = members["q"][..., [3, 0, 1, 2]]
    with zarr_io.output_store(output, force=force, inputs=inputs, compress=compress) as store:
        targets = [store.array(key, a.shape, tuple(c[0] for c in a.chunks), a.dtype) for key, a in members.items()]
        writes = da.store(list(members.values()), targets, lock=False, compute=False)  # each block: None
        if client is None:
            pool = concurrent.futures.ThreadPoolExecutor(os.cpu_count() or 1)
            try:
                dask.compute(writes, scheduler="threads", pool=pool)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
        else:
            futures = client.compute(writes)
            try:
                client.gather(futures)
            except BaseException:
                client.cancel(futures)
                _drain(client, {key for w in writes for key in dask.core.flatten(w.__dask_keys__())})
                raise
    return tuple(members)


def _drain(client: Any, keys: set, timeout: float = 120.0) -> None:
    """Wait until no worker is still running one of ``keys`` (cancelled tasks run to their end)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        running = client.run(lambda dask_worker: [ts.key for ts in dask_worker.state.executing])
        if not keys.intersection(itertools.chain.from_iterable(running.values())):
            return
        time.sleep(0.1)


def _keyframe_sources(source: Any, scalar_first: bool) -> tuple[dict[str, Any], np.dtype, list[str]]:
    """(arrays with a batch axis, file dtype, input paths) of a keyframe store path or a mapping of arrays."""
    if isinstance(source, Mapping):
        rotations = "frames" if "frames" in source else "q"
        arrays = dict(source)
        if np.ndim(arrays[rotations]) == (3 if rotations == "frames" else 2):  # one trajectory
            arrays = {k: (a if k == "times" else a[None]) for k, a in arrays.items()}
        return arrays, qio._default_dtype([np.dtype(getattr(source[rotations], "dtype", np.float64))]), []
    store = zarr_io.open_keyframes(source, scalar_first=scalar_first)
    return store.dask(), store.file_dtype, [store.path]


def trajectory_store(source: Any, output: Any, *, times: Any = None, steps: int | None = None, method: str = "slerp",
                     positions: str = "linear", outside: str = "raise", dtype: Any = None, matrices: bool = False,
                     angular_velocity: bool = False, scalar_first: bool = False, backend: str = "auto",
                     chunk: int | None = None, force: bool = False, compress: bool = True, client: Any = None) -> Job:
    """Sample the keyframe trajectories of ``source`` into the zarr store ``output``; what ``quatpose trajectory``
    does.

    ``source`` is a keyframe store (:func:`quatpose.zarr_io.open_keyframes`) or a
    mapping ``{"times", "q"[, "p"]}`` (or ``frames``) of NumPy or Dask arrays.
    The samples are ``times`` (M,) shared by all trajectories, or ``steps`` M
    evenly spaced from each trajectory's first to its last keyframe time.
    ``output`` gets ``t`` ((M,), or (B, M) for per-trajectory samples), ``q``
    (B, M, 4), ``p`` (B, M, 3) with positions, ``R`` with ``matrices``,
    ``omega`` (B, M, 3) with ``angular_velocity``; blocks of ``chunk``
    trajectories (default: about :data:`BLOCK_POSES` samples).  Otherwise as
    :func:`interpolate_store`; ``method``, ``positions``, ``outside`` as for
    :class:`quatpose.interpolation.Trajectory`.
    """
    da = zarr_io.extra("dask.array")

    from .interpolation import Trajectory, from_frames

    started = time.perf_counter()
    arrays, file_dtype, inputs = _keyframe_sources(source, scalar_first)
    zarr_io.check_store_path(output, force=force, inputs=inputs)
    if (times is None) == (steps is None):
        raise ValueError("Pass exactly one of `times` (the sample times, shared) or `steps` (M per trajectory).")
    dtype = np.dtype(dtype or file_dtype)
    m = len(times) if times is not None else int(steps)
    rows = max(1, int(chunk) if chunk else BLOCK_POSES // max(1, m))
    arrays = {k: da.asarray(a).astype(np.float64 if k == "times" else dtype) for k, a in arrays.items()}
    arrays = {k: a.rechunk({0: rows}) if a.ndim > 1 or k != "times" else a for k, a in arrays.items()}
    key_times = arrays["times"]
    rotations = from_frames(arrays["frames"], backend=backend) if "frames" in arrays else arrays["q"]
    traj = Trajectory(key_times, rotations, arrays.get("p"), method=method, positions=positions, outside=outside,
                      backend=backend)
    if times is not None:
        samples = np.asarray(times, np.float64)
    else:  # each trajectory's span, as the CLI samples it
        span = (lambda kt: np.linspace(kt[0], kt[-1], m)) if key_times.ndim == 1 else \
            (lambda kt: np.linspace(kt[:, 0], kt[:, -1], m, axis=-1))
        samples = key_times.map_blocks(span, chunks=key_times.chunks[:-1] + ((m,),), dtype=np.float64)
    poses = traj(samples)
    members = {"t": poses.t, "q": poses.q, "p": poses.p, "R": poses.to_matrix(backend=backend) if matrices else None,
               "omega": traj.angular_velocity(samples) if angular_velocity else None}
    written = _write(members, output, scalar_first, force, compress, inputs, client)
    return Job(os.fspath(output), traj.batch, m, dtype, written, time.perf_counter() - started)
