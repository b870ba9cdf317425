"""Concurrent calls from Python threads, and bit-for-bit determinism, on every backend.

* 8 threads × 20 calls of mixed ops, sizes, dtypes, ``check`` values and
  deliberately bad inputs give exactly the results (or the error messages) of
  the same calls made one after the other: no crash, no shared-state
  corruption (OpenCL's kernels and queue are guarded by a per-device lock,
  Warp's bad-index flags are per thread, Dr.Jit's JIT state is per thread).
* The first use of every backend from 8 threads at once (device opening,
  program builds, Warp module loading, Dr.Jit tracing) is safe: checked in a
  fresh interpreter.
* The same input gives the same bits across calls, copies at other addresses
  (alignment), and positions in a batch of another size.
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import quatpose

from support import backend_or_skip, runnable_kernel_backends, supported_dtypes

THREADS = 8
CALLS_PER_THREAD = 20


def _job(backend: str, dtypes: list[np.dtype], i: int):
    """Call number ``i``: an op, size, dtype and check value chosen from ``i``; returns its result or error."""
    rng = np.random.default_rng(1000 + i)
    dtype = dtypes[i % len(dtypes)]
    n = int(rng.choice([1, 3, 17, 64, 1000, 5000]))
    q0 = rng.normal(size=(n, 4)).astype(dtype)
    q1 = rng.normal(size=(n, 4)).astype(dtype)
    t = rng.uniform(-0.5, 1.5, n).astype(dtype)
    v3 = rng.normal(size=(n, 3)).astype(dtype)
    kind = i % 12
    bad = i % 5 == 4  # every fifth call has a bad element: errors must not leak between threads
    check = i % 7 != 3
    if bad:
        q0[n // 2] = [0, 0, 0, 0] if i % 2 else [np.nan, 0, 0, 1]
    ops = [
        lambda: quatpose.slerp(q0, q1, t, backend=backend, check=check),
        lambda: quatpose.nlerp(q0, q1, t, backend=backend, check=check),
        lambda: quatpose.slerp(q0[:, None], q1[:, None], t[:9], backend=backend, check=check),
        lambda: quatpose.rotate(q0, v3, backend=backend, check=check),
        lambda: quatpose.to_matrix(q0, backend=backend, check=check),
        lambda: quatpose.from_matrix(quatpose.to_matrix(q1, backend="numpy"), backend=backend, check=check),
        lambda: quatpose.to_euler(q0, "ZYX", backend=backend, check=check),
        lambda: quatpose.from_euler("xyz", v3, backend=backend, check=check),
        lambda: quatpose.to_axis_angle(q0, backend=backend, check=check),
        lambda: quatpose.inverse(q0, backend=backend, check=check),
        lambda: quatpose.multiply(q0, q1, backend=backend),
        lambda: quatpose.normalize(q0, backend=backend, check=check),
    ]
    try:
        return ops[kind]()
    except ValueError as exc:
        return f"ValueError: {exc}"


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def test_threads_match_sequential(any_backend):
    dtypes = supported_dtypes(any_backend)
    calls = range(THREADS * CALLS_PER_THREAD)
    sequential = [_job(any_backend, dtypes, i) for i in calls]
    with ThreadPoolExecutor(THREADS) as pool:
        concurrent = list(pool.map(lambda i: _job(any_backend, dtypes, i), calls))
    differ = [i for i in calls if not _same(sequential[i], concurrent[i])]
    assert not differ, f"{len(differ)} concurrent calls differ from sequential ones, first: call {differ[0]}"
    errors = [r for r in sequential if isinstance(r, str)]
    assert errors and all("at index" in e for e in errors)  # the bad calls did raise, naming their own index


def test_threads_on_all_backends_at_once():
    """Threads using different backends at the same time (and "auto") do not disturb each other."""
    names = ["numpy"] + runnable_kernel_backends() + ["auto"]  # under CI a missing backend fails
    dtypes = {b: (supported_dtypes(b) if b != "auto" else [np.dtype(np.float32)]) for b in names}
    calls = [(names[i % len(names)], i) for i in range(THREADS * 10)]
    sequential = [_job(b, dtypes[b], i) for b, i in calls]
    with ThreadPoolExecutor(THREADS) as pool:
        concurrent = list(pool.map(lambda c: _job(c[0], dtypes[c[0]], c[1]), calls))
    differ = [calls[k] for k in range(len(calls)) if not _same(sequential[k], concurrent[k])]
    assert not differ, f"concurrent calls differ: {differ[:5]}"


FIRST_USE = textwrap.dedent("""
    import sys
    from concurrent.futures import ThreadPoolExecutor
    import numpy as np
    import quatpose

    names = sys.argv[1].split(",")
    def job(i):
        b = names[i % len(names)]
        dtype = (np.float32, np.float64)[(i // len(names)) % 2]
        rng = np.random.default_rng(i)
        q0 = rng.normal(size=(300 + i, 4)).astype(dtype)
        q1 = rng.normal(size=(300 + i, 4)).astype(dtype)
        return [quatpose.slerp(q0, q1, 0.3, backend=b), quatpose.to_euler(q0, "XYZ", backend=b),
                quatpose.slerp(q0[:, None], q1[:, None], np.linspace(0, 1, 5, dtype=dtype), backend=b)]
    calls = range(4 * len(names))
    with ThreadPoolExecutor(8) as pool:  # nothing is opened, built or traced yet
        concurrent = list(pool.map(job, calls))
    sequential = [job(i) for i in calls]
    bad = [i for i in calls if not all(np.array_equal(a, b) for a, b in zip(concurrent[i], sequential[i]))]
    print("MISMATCH", bad)
    sys.exit(1 if bad else 0)
""")


def test_first_use_from_many_threads():
    """8 threads open, build and trace every backend for the first time at once, in a fresh interpreter."""
    # under CI a missing backend fails; one whose device has no float64 (the script uses both) is left out
    names = ["numpy"] + [b for b in runnable_kernel_backends() if np.dtype(np.float64) in supported_dtypes(b)]
    proc = subprocess.run([sys.executable, "-c", FIRST_USE, ",".join(names)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]


def _inputs(dtype, n: int, seed: int):
    rng = np.random.default_rng(seed)
    q0 = rng.normal(size=(n, 4)).astype(dtype)
    q1 = rng.normal(size=(n, 4)).astype(dtype)
    t = rng.uniform(-1, 2, n).astype(dtype)
    return q0, q1, t


DETERMINISM_OPS = {
    "slerp": lambda q0, q1, t, b: quatpose.slerp(q0, q1, t, backend=b),
    "nlerp": lambda q0, q1, t, b: quatpose.nlerp(q0, q1, t, backend=b),
    "rotate": lambda q0, q1, t, b: quatpose.rotate(q0, q1[:, :3], backend=b),
    "to_matrix": lambda q0, q1, t, b: quatpose.to_matrix(q0, backend=b),
    "from_matrix": lambda q0, q1, t, b: quatpose.from_matrix(quatpose.to_matrix(q0, backend="numpy"), backend=b),
    "to_euler": lambda q0, q1, t, b: quatpose.to_euler(q0, "zxz", backend=b),
    "from_euler": lambda q0, q1, t, b: quatpose.from_euler("YXZ", q1[:, :3], backend=b),
    "to_axis_angle": lambda q0, q1, t, b: quatpose.to_axis_angle(q0, backend=b)[0],
    "from_axis_angle": lambda q0, q1, t, b: quatpose.from_axis_angle(q1[:, :3], t * 3, backend=b),
    "inverse": lambda q0, q1, t, b: quatpose.inverse(q0, backend=b),
    "multiply": lambda q0, q1, t, b: quatpose.multiply(q0, q1, backend=b),
    "norm": lambda q0, q1, t, b: quatpose.norm(q0, backend=b),
}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bit_identical_across_calls_copies_and_batch_positions(any_backend, dtype):
    backend_or_skip(any_backend, dtype)
    n = 4099
    q0, q1, t = _inputs(dtype, n, seed=7)
    for name, op in DETERMINISM_OPS.items():
        first = op(q0, q1, t, any_backend)
        for _ in range(2):
            assert np.array_equal(op(q0, q1, t, any_backend), first), f"{name}: repeated call differs"
        # the same values at another address (different alignment), and inside batches of other sizes
        shifted = [np.empty((n + 1,) + a.shape[1:], a.dtype)[1:] for a in (q0, q1, t)]
        for dst, src in zip(shifted, (q0, q1, t)):
            dst[...] = src
        assert np.array_equal(op(*shifted, any_backend), first), f"{name}: a copy at another address differs"
        lo, hi = 1000, 1037
        part = op(q0[lo:hi], q1[lo:hi], t[lo:hi], any_backend)
        assert np.array_equal(part, first[lo:hi]), f"{name}: a sub-batch differs from the same rows of the whole"
        one = op(q0[lo + 5:lo + 6], q1[lo + 5:lo + 6], t[lo + 5:lo + 6], any_backend)
        assert np.array_equal(one[0], first[lo + 5]), f"{name}: a single element differs from its row in the batch"
