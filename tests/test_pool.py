"""The output pool of the CPU backends: recycled result memory, never a block still in use."""
from __future__ import annotations

import gc
import os
import subprocess
import sys

import numpy as np
import pytest

import quatpose
from quatpose._backends import _pool

from support import backend_or_skip

LARGE = (1 << 20, 4)  # 16 MiB of float32: above MIN_BYTES


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def test_results_are_fresh_writable_c_arrays_on_page_boundaries():
    pool = _pool.OutputPool(64 << 20)
    a = pool.empty(LARGE, np.float32)
    assert a.shape == LARGE and a.dtype == np.float32 and a.flags.c_contiguous and a.flags.writeable
    assert _address(a) % _pool.ALIGN == 0
    a[:] = 1.0
    assert a.sum() == a.size


def test_a_block_is_reused_only_after_every_view_of_its_result_is_gone():
    pool = _pool.OutputPool(64 << 20)
    a = pool.empty(LARGE, np.float32)
    b = pool.empty(LARGE, np.float32)
    assert not np.shares_memory(a, b)
    address = _address(a)
    view = a[10:, 1:3]  # keeps a's block alive
    del a
    gc.collect()
    view[:] = 7.0
    c = pool.empty(LARGE, np.float32)
    assert not np.shares_memory(c, view) and not np.shares_memory(c, b)
    c[:] = -1.0
    assert (view == 7.0).all()
    del view, c
    gc.collect()
    x, y = pool.empty(LARGE, np.float32), pool.empty(LARGE, np.float32)  # the blocks of a and c again
    assert address in (_address(x), _address(y))


def test_freed_blocks_are_reused_newest_first_and_only_for_similar_sizes():
    pool = _pool.OutputPool(64 << 20)
    a = pool.empty(LARGE, np.float32)
    address = _address(a)
    del a
    gc.collect()
    small = pool.empty((LARGE[0] // 4, 4), np.float32)  # a quarter: must not pin the 16 MiB block
    assert _address(small) != address
    same = pool.empty((LARGE[0] * 3 // 4, 4), np.float64)  # 24 MiB: larger than the block
    assert _address(same) != address
    again = pool.empty((LARGE[0] // 2 + 1, 4), np.float32)  # just over half: fits the block
    assert _address(again) == address


def test_small_results_and_a_zero_limit_bypass_the_pool():
    pool = _pool.OutputPool(64 << 20)
    small = pool.empty((10, 4), np.float64)
    assert small.base is None
    off = _pool.OutputPool(0)
    a = off.empty(LARGE, np.float32)
    assert a.base is None
    del a
    gc.collect()
    assert off.free == [] and len(off.returned) == 0


def test_freed_memory_kept_is_bounded_by_the_limit():
    pool = _pool.OutputPool(40 << 20)  # room for two 16 MiB blocks
    blocks = [pool.empty(LARGE, np.float32) for _ in range(4)]
    del blocks
    gc.collect()
    pool.empty((10, 4), np.float32)  # small: no collection
    with pool.lock:
        pool._collect()
    assert sum(b.nbytes for b in pool.free) <= 40 << 20 and len(pool.free) == 2


def test_environment_variable_sets_the_limit():
    code = "from quatpose._backends import _pool; print(_pool._POOL.limit)"
    default = _pool.default_limit()
    assert 256 << 20 <= default <= 1 << 30
    for value, want in (("0", 0), ("1.5", 3 << 19), ("junk", default), ("", default)):
        env = dict(os.environ, **{_pool.ENV_POOL: value})
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert int(out.stdout.strip()) == want


@pytest.mark.parametrize("backend", ["warp", "opencl"])
def test_large_results_of_cpu_backends_recycle_dropped_memory(backend):
    """Dropping a result lets the next call write into its memory; keeping it never does."""
    backend_or_skip(backend)
    n = LARGE[0]
    q0 = quatpose.random((n,), np.float32, seed=1)
    q1 = quatpose.random((n,), np.float32, seed=2)
    t = np.linspace(0, 1, n, dtype=np.float32)
    want = quatpose.slerp(q0, q1, t, backend="numpy")
    first = quatpose.slerp(q0, q1, t, backend=backend)
    kept = quatpose.slerp(q0, q1, t, backend=backend)
    assert not np.shares_memory(first, kept)
    address = _address(first)
    del first
    gc.collect()
    third = quatpose.slerp(q0, q1, t[::-1].copy(), backend=backend)
    assert _address(third) == address
    assert np.abs(kept - want).max() <= 1e-6  # untouched by the call that reused the other block
    assert np.abs(third - quatpose.slerp(q0, q1, t[::-1].copy(), backend="numpy")).max() <= 1e-6
