"""Warp-specific tests of ``quatpose._backends.warp`` (accuracy is the conformance suite's job).

What is checked here: importing quatpose does not start Warp, and opening the
backend prints no banner; op calls never compile or reload the kernel module;
float64 works (and follows the reference bit for bit where the docs say so);
device strings are parsed and unknown devices refused with a reason; the
bad-index flags are per thread and the smallest bad index survives the host
chunking of huge batches (the table-level contract every backend meets is
tests/test_contract.py);
large CPU batches split over threads give the one-launch results.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading

import numpy as np
import pytest

import warp as wp  # a dependency of quatpose: missing means a broken install, not a skip

from support import backend_or_skip
from quatpose import reference as ref
from quatpose._backends import BackendUnavailable, BadInput
from quatpose._backends import warp as W

DTYPES = (np.float32, np.float64)


@pytest.fixture(scope="module")
def cpu():
    backend_or_skip("warp:cpu")  # skipped with the reason; under CI it fails
    return W.open_device("cpu")


def _quats(n, dtype, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 4)).astype(dtype)


# ----------------------------------------------------------------------------------
# initialisation and module loading


def test_import_quatpose_does_not_import_warp_and_open_prints_no_banner():
    code = (
        "import sys, numpy as np, quatpose\n"
        "assert 'warp' not in sys.modules, 'import quatpose imported warp'\n"
        "q = quatpose.normalize(np.ones((3, 4)), backend='warp:cpu')\n"
        "print('RESULT', q[0].tolist())\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "RESULT [0.5, 0.5, 0.5, 0.5]" in run.stdout
    assert "initialized" not in run.stdout and "Module" not in run.stdout, run.stdout


def _quatpose(*args, cwd):
    return subprocess.run([sys.executable, "-m", "quatpose.cli", *args], capture_output=True, text=True, timeout=600,
                          cwd=cwd)


def test_backends_command_writes_nothing_to_stderr(tmp_path):
    """Not even Warp's native "Could not find or load the NVIDIA CUDA driver" line on a host without CUDA."""
    run = _quatpose("backends", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "  warp " in run.stdout
    assert run.stderr == ""


@pytest.mark.skipif(wp.is_cuda_available(), reason="this machine has a CUDA device")
def test_a_cuda_run_on_a_cpu_host_is_refused_in_one_line(tmp_path):
    q = np.array([[0, 0, 0, 1], [0, 0, 1, 0]], np.float32)
    np.savez(tmp_path / "pairs.npz", q0=q, q1=q[::-1])
    run = _quatpose("interpolate", "pairs.npz", "-o", "out.npz", "--backend", "warp:cuda:0", cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.splitlines()) == 1, run.stderr
    assert "warp:cuda:0" in run.stderr and "no CUDA device" in run.stderr
    assert not (tmp_path / "out.npz").exists()


@pytest.mark.skipif(wp.is_cuda_available(), reason="this machine has a CUDA device")
def test_a_missing_cuda_device_is_listed_as_unavailable():
    import quatpose

    reasons = quatpose.backends_unavailable()
    assert "warp" not in reasons  # it runs, on the CPU
    assert re.search(r"no CUDA device.*use 'warp:cpu'", reasons["warp:cuda"]), reasons


@pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
def test_a_cuda_host_lists_no_missing_warp_device():
    import quatpose

    assert "warp:cuda" not in quatpose.backends_unavailable()


def test_only_the_no_driver_notice_is_held_back(capfd):
    capfd.readouterr()
    with W._without_no_driver_notice():
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not be "
                    b"available.\n")
        os.write(2, b"Warp CUDA error: Failed to get driver entry point 'cuInit' (CUDA error 34)\n")
        os.write(2, b"no newline at the end")
    assert capfd.readouterr().err == ("Warp CUDA error: Failed to get driver entry point 'cuInit' (CUDA error 34)\n"
                                      "no newline at the end")


def test_calls_never_reload_or_recompile_the_module(cpu, capfd):
    """open_device loaded the module (both dtypes); op calls print no "Module ... load" even at INFO."""
    saved = wp.config.log_level
    wp.config.log_level = wp.LOG_INFO
    try:
        capfd.readouterr()
        for _ in range(2):
            for dtype in DTYPES:
                q = _quats(50, dtype)
                t = np.linspace(0, 1, 50).astype(dtype)
                W.slerp(cpu, q, q[::-1].copy(), t, check=True)
                W.slerp_grid(cpu, q, q[::-1].copy(), t[:7].copy(), check=True)
                W.to_euler(cpu, q, "ZYX", check=True)
                W.from_euler(cpu, "xzx", q[:, :3].copy(), check=True)
                W.multiply(cpu, q, q)
                W.from_matrix(cpu, ref.to_matrix(None, q.astype(np.float64)).astype(dtype), 1e-4, check=True)
        out = capfd.readouterr()
    finally:
        wp.config.log_level = saved
    assert "Module" not in out.out + out.err, out.out + out.err


def test_every_op_has_a_float32_and_a_float64_kernel():
    from quatpose._backends._table import OPS
    from quatpose.kernels import warp_kernels as K

    for op in OPS:
        assert (op, wp.float32) in K.INSTANCES and (op, wp.float64) in K.INSTANCES, op


# ----------------------------------------------------------------------------------
# float64


def test_float64_follows_the_reference_bit_for_bit(cpu):
    q = np.concatenate([_quats(3000, np.float64) * 1e-30, _quats(3000, np.float64, 1), _quats(3000, np.float64, 2) * 1e30])
    for op in ("normalize", "inverse"):
        assert np.array_equal(getattr(W, op)(cpu, q, check=True), getattr(ref, op)(None, q, check=True)), op
    assert np.array_equal(W.norm(cpu, q), ref.norm(None, q))
    assert np.array_equal(W.multiply(cpu, q[:3000], q[3000:6000]), ref.multiply(None, q[:3000], q[3000:6000]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_slerp_in_both_dtypes(cpu, dtype):
    q0, q1 = _quats(4000, dtype, 3), _quats(4000, dtype, 4)
    t = np.random.default_rng(5).uniform(-1, 2, 4000).astype(dtype)
    got = W.slerp(cpu, q0, q1, t, check=True)
    want = ref.slerp(None, q0.astype(np.float64), q1.astype(np.float64), t.astype(np.float64))
    assert got.dtype == dtype
    assert np.abs(got - want).max() <= (1e-6 if dtype == np.float32 else 1e-12)
    # the grid kernel runs the same math: element (n, m) equals slerp(q0[n], q1[n], t[m]) bit for bit
    times = t[:9].copy()
    grid = W.slerp_grid(cpu, q0, q1, times, check=True)
    for m, tm in enumerate(times):
        assert np.array_equal(grid[:, m], W.slerp(cpu, q0, q1, np.full(4000, tm, dtype), check=True))


# ----------------------------------------------------------------------------------
# devices


def test_device_strings(cpu):
    assert cpu.is_cpu and cpu.alias == "cpu"
    assert W.describe(cpu).startswith(f"Warp {wp.config.version}, cpu (")
    assert W.supports_dtype(cpu, np.float32) and W.supports_dtype(cpu, np.float64)
    assert not W.supports_dtype(cpu, np.float16)
    default = W.open_device(None)
    assert default.alias == str(wp.get_preferred_device())
    for spec in ("tpu", "cuda:x", "gpu0", ""):
        with pytest.raises(BackendUnavailable, match="unknown Warp device"):
            W.open_device(spec)
    with pytest.raises(BackendUnavailable, match=r"warp:cpu"):
        W.open_device("cuda:99")


@pytest.mark.skipif(wp.is_cuda_available(), reason="this machine has a CUDA device")
def test_cuda_without_a_gpu_says_why_and_what_to_use():
    with pytest.raises(BackendUnavailable, match=r"no CUDA device.*use 'warp:cpu'"):
        W.open_device("cuda")


def test_public_api_reports_an_unusable_device():
    import quatpose

    with pytest.raises(ValueError, match=r"warp:cuda:99.*cannot run here"):
        quatpose.normalize(np.ones(4), backend="warp:cuda:99")


@pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
@pytest.mark.parametrize("dtype", DTYPES)
def test_cuda_follows_the_reference(dtype):
    """The CUDA kernels against the float64 NumPy reference (as every kernel is tested), and the bad index."""
    gpu = W.open_device("cuda")
    q0, q1 = _quats(5000, dtype, 6), _quats(5000, dtype, 7)
    t = np.linspace(-0.5, 1.5, 5000).astype(dtype)
    up = lambda x: x.astype(np.float64)  # noqa: E731
    tol = 1e-6 if dtype == np.float32 else 1e-12
    assert np.abs(W.slerp(gpu, q0, q1, t, check=True) - ref.slerp(None, up(q0), up(q1), up(t))).max() <= tol
    assert np.abs(W.to_matrix(gpu, q0, check=True) - ref.to_matrix(None, up(q0))).max() <= tol
    grid = W.slerp_grid(gpu, q0[:100], q1[:100], t[:33].copy(), check=True)
    assert np.abs(grid - ref.slerp_grid(None, up(q0[:100]), up(q1[:100]), up(t[:33]))).max() <= tol
    q0[[4000, 77, 2222]] = 0.0
    with pytest.raises(BadInput) as info:
        W.slerp(gpu, q0, q1, t, check=True)
    assert info.value.index == 77


# ----------------------------------------------------------------------------------
# bad-index flag (the smallest of several bad indices: tests/test_contract.py)


def test_flags_are_per_thread(cpu):
    """Concurrent calls from several threads each report their own bad index."""
    errors = []

    def work(k):
        try:
            for _ in range(20):
                q = _quats(3000, np.float32, k)
                q[100 * k + 7] = 0.0
                try:
                    W.normalize(cpu, q, check=True)
                    errors.append(f"thread {k}: no BadInput")
                except BadInput as bad:
                    if bad.index != 100 * k + 7:
                        errors.append(f"thread {k}: index {bad.index}")
                W.normalize(cpu, _quats(3000, np.float32, k), check=True)  # the reset flag stays clean
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(repr(exc))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors, errors


# ----------------------------------------------------------------------------------
# host side: chunking, read-only inputs (empty batches: tests/test_contract.py)


def test_huge_batches_run_in_chunks(cpu, monkeypatch):
    q0, q1 = _quats(3000, np.float32, 10), _quats(3000, np.float32, 11)
    t = np.linspace(0, 1, 3000).astype(np.float32)
    whole = W.slerp(cpu, q0, q1, t, check=True)
    mats = W.to_matrix4(cpu, q0, q1[:, :3].copy(), check=True)
    grid = W.slerp_grid(cpu, q0[:50], q1[:50], t[:40].copy(), check=True)
    monkeypatch.setattr(W, "_INDEX_LIMIT", 4 * 1000)  # quaternions in chunks of 999, 4x4 matrices of 249
    assert np.array_equal(W.slerp(cpu, q0, q1, t, check=True), whole)
    assert np.array_equal(W.to_matrix4(cpu, q0, q1[:, :3].copy(), check=True), mats)
    assert np.array_equal(W.slerp_grid(cpu, q0[:50], q1[:50], t[:40].copy(), check=True), grid)  # 24 pairs a chunk
    q0[[2500, 2900, 1998]] = np.nan  # the smallest is in the second chunk
    with pytest.raises(BadInput) as info:
        W.slerp(cpu, q0, q1, t, check=True)
    assert info.value.index == 1998


def test_read_only_inputs_are_used_in_place_and_left_alone(cpu):
    q = _quats(2000, np.float32, 12)
    keep = q.copy()
    q.flags.writeable = False
    out = W.normalize(cpu, q, check=True)
    assert np.array_equal(q, keep) and not np.shares_memory(out, q)
    assert np.array_equal(out, W.normalize(cpu, keep, check=True))


# ----------------------------------------------------------------------------------
# large CPU launches split over threads


@pytest.fixture
def split(monkeypatch):
    """Split from 2 * 1024 outputs on, over 3 threads (more slices than this machine has cores)."""
    monkeypatch.setattr(W, "PARALLEL_MIN_ELEMENTS", 1024)
    monkeypatch.setenv(W.ENV_THREADS, "3")
    assert W.cpu_threads() == 3


@pytest.mark.parametrize("dtype", DTYPES)
def test_threaded_launches_equal_one_launch(cpu, split, monkeypatch, dtype):
    """The slices give bit for bit what one launch gives, and that matches the reference."""
    n = 10_001
    q0, q1 = _quats(n, dtype, 1), _quats(n, dtype, 2)
    t = np.random.default_rng(3).random(n).astype(dtype)
    v = np.random.default_rng(4).normal(size=(n, 3)).astype(dtype)
    times = np.linspace(0, 1, 7, dtype=dtype)
    calls = {"slerp": lambda: W.slerp(cpu, q0, q1, t),
             "rotate": lambda: W.rotate(cpu, q0, v),
             "grid": lambda: W.slerp_grid(cpu, q0[:400], q1[:400], times)}  # 2800 outputs: split by pairs
    launches = []
    real = W._launch_chunk
    monkeypatch.setattr(W, "_launch_chunk", lambda *a: launches.append(a[2]) or real(*a))
    split_results = {k: f() for k, f in calls.items()}
    assert sorted(launches) == sorted([4096, 4096, 1809] * 2 + [147, 147, 106])  # slices of 4 CPU blocks / 147 pairs
    monkeypatch.setenv(W.ENV_THREADS, "1")
    for name, f in calls.items():
        assert np.array_equal(split_results[name], f()), name
    want = ref.slerp(None, q0.astype(np.float64), q1.astype(np.float64), t.astype(np.float64))
    assert np.abs(split_results["slerp"] - want).max() <= (1e-6 if dtype == np.float32 else 1e-12)


def test_threaded_launches_report_the_smallest_bad_index(cpu, split):
    """Bad elements in several slices: the smallest index wins whichever slice finishes first."""
    n = 9_000  # slices of 3072: [0, 3072), [3072, 6144), [6144, 9000)
    q = _quats(n, np.float32)
    for bad in ([8000, 4000], [8999, 6144], [3071, 3072, 7000], [5]):
        qb = q.copy()
        qb[bad] = 0.0
        with pytest.raises(BadInput) as info:
            W.normalize(cpu, qb, check=True)
        assert info.value.index == min(bad)
        out = W.normalize(cpu, qb, check=False)
        assert np.isnan(out[bad]).all() and np.isfinite(np.delete(out, bad, axis=0)).all()
    with pytest.raises(BadInput) as info:
        W.slerp_grid(cpu, q[:700], np.where(np.arange(700)[:, None] >= 650, 0.0, q[:700]).astype(np.float32),
                     np.linspace(0, 1, 5, dtype=np.float32), check=True)
    assert info.value.index == 650


def test_thread_count_comes_from_the_environment(monkeypatch):
    for value, want in (("4", 4), ("1", 1)):
        monkeypatch.setenv(W.ENV_THREADS, value)
        assert W.cpu_threads() == want
    for value in ("0", "junk", ""):
        monkeypatch.setenv(W.ENV_THREADS, value)
        assert W.cpu_threads() == len(os.sched_getaffinity(0))
