"""Recycled memory for the large NumPy results of the CPU backends.

Warp on the CPU and OpenCL on CPU devices write straight into the NumPy result.
A large ``np.empty`` is a fresh ``mmap`` every call, and on this kind of
machine the first touch of its pages (page faults, and the kernel zeroing each
page, ~5-15 GB/s in a VM) costs as much as the slerp kernel itself.  So results
of at least :data:`MIN_BYTES` are views of pooled blocks, reused once no view of
an earlier result on the block is left.  Nothing in use is ever reused.
"""
from __future__ import annotations

import collections
import math
import os
import threading
import weakref

import numpy as np

ENV_POOL = "QUATPOSE_POOL_MB"
"""Environment variable: the most MiB of freed result memory the pool keeps (0: no pool; default
:func:`default_limit`)."""

MIN_BYTES = 4 << 20
"""Results below this size are plain ``np.empty`` (small mappings come from malloc's arenas anyway)."""

ALIGN = 4096


class _Lease:
    """The base object of a pooled result: every view of the result keeps it alive."""

    __slots__ = ("__array_interface__", "block", "__weakref__")


class OutputPool:
    """Hands out result arrays on recycled blocks.

    A result's ``base`` is a :class:`_Lease` exposing its block through
    ``__array_interface__``; every view of the result keeps that lease alive (NumPy's
    base chain stops at a non-array), and only when the lease is collected does a
    ``weakref.finalize`` give the block back.  Free blocks are kept up to ``limit``
    bytes, the newest first; a block is reused only for a request of at least half its
    size, so a small result cannot pin a large block.
    """

    def __init__(self, limit: int):
        self.limit = int(limit)
        self.lock = threading.Lock()
        self.free: list[np.ndarray] = []  # uint8 blocks, owned by the pool, newest first
        # blocks given back: the finalizers only append here (thread-safe and lock-free, so a
        # finalizer that the garbage collector runs inside `empty` cannot deadlock)
        self.returned: collections.deque[np.ndarray] = collections.deque()

    def _collect(self) -> None:
        """Move the returned blocks to ``free`` and trim it to ``limit`` (hold the lock)."""
        while True:
            try:
                self.free.insert(0, self.returned.popleft())
            except IndexError:
                break
        total = 0
        for i, b in enumerate(self.free):
            total += b.nbytes
            if total > self.limit:
                del self.free[i:]
                break

    def empty(self, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An uninitialized C-contiguous array, on a recycled block where one fits."""
        dtype = np.dtype(dtype)
        nbytes = int(math.prod(shape)) * dtype.itemsize  # (np.prod: ~3 us on every call)
        if nbytes < MIN_BYTES or nbytes > self.limit:
            return np.empty(shape, dtype=dtype)
        block = None
        with self.lock:
            self._collect()
            best = -1
            for i, b in enumerate(self.free):
                if nbytes <= b.nbytes <= 2 * nbytes and (best < 0 or b.nbytes < self.free[best].nbytes):
                    best = i
            if best >= 0:
                block = self.free.pop(best)
        if block is None:
            raw = np.empty(nbytes + ALIGN, dtype=np.uint8)
            off = (-raw.ctypes.data) % ALIGN
            block = raw[off:off + nbytes]
        lease = _Lease()
        lease.block = block
        lease.__array_interface__ = {"shape": tuple(int(d) for d in shape), "typestr": dtype.str,
                                     "data": (block.ctypes.data, False), "version": 3}
        out = np.asarray(lease)
        weakref.finalize(lease, self.returned.append, block)
        return out


def default_limit() -> int:
    """1/32 of the machine's memory, between 256 MiB and 1 GiB: room for the results of 8M-element
    calls (8M rotation matrices are 288 MB in float32) without keeping much of a small machine."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX
        total = 0
    return min(1 << 30, max(256 << 20, total // 32))


def _limit_from_environment() -> int:
    try:
        return int(max(0.0, float(os.environ[ENV_POOL])) * (1 << 20))
    except (KeyError, ValueError):
        return default_limit()


_POOL = OutputPool(_limit_from_environment())


def empty(shape: tuple[int, ...], dtype) -> np.ndarray:
    """A result array from the process-wide pool (see :class:`OutputPool`)."""
    return _POOL.empty(shape, dtype)
