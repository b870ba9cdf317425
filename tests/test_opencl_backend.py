"""OpenCL-specific tests of quatpose._backends.opencl: device selection, build failures,
caches, BadInput indices, the GPU layout (one element per work-item, copy in/out) on this device.

The op-by-op accuracy is the conformance suite's job; here only what is particular to
this backend.  Everything skips when no working OpenCL device is there (fails under CI).
"""
from __future__ import annotations

import threading

import numpy as np
import pytest

import pyopencl as cl  # a dependency of quatpose: missing means a broken install, not a skip

from support import backend_or_skip
from quatpose import reference as R
from quatpose._backends import BackendUnavailable, BadInput
from quatpose._backends import opencl as ob


@pytest.fixture(scope="module")
def dev():
    backend_or_skip("opencl")  # skipped with the reason; under CI it fails
    return ob.open_device(None)  # a device of the tests' own, not the registry's cached one


@pytest.fixture(autouse=True)
def _no_env(monkeypatch):
    monkeypatch.delenv(ob.ENV_DEVICE, raising=False)


DTYPES = [np.float32, np.float64]


def _dtypes(dev):
    return [dt for dt in DTYPES if ob.supports_dtype(dev, dt)]


def _rand_q(n, dt, seed=0):
    return np.ascontiguousarray(R.random(n, dtype=np.float64, seed=seed).astype(dt))


# ------------------------------------------------------------------ device selection


def test_describe_and_dtypes(dev):
    text = ob.describe(dev)
    assert dev.device.name.strip() in text
    assert dev.platform.name.strip() in text
    assert ("fp64 yes" in text) == dev.fp64
    assert ob.supports_dtype(dev, np.float32)
    assert ob.supports_dtype(dev, np.float64) == ("cl_khr_fp64" in dev.device.extensions.split())
    assert not ob.supports_dtype(dev, np.float16)


def test_spec_platform_device_indices(dev):
    other = ob.open_device(f"{dev.platform_index}:{dev.device_index}")
    assert (other.platform_index, other.device_index) == (dev.platform_index, dev.device_index)
    assert other.device == dev.device


def test_spec_name_substring_case_insensitive(dev):
    needle = dev.device.name.strip()[:6].swapcase()
    other = ob.open_device(needle)
    assert needle.lower() in other.device.name.lower() or needle.lower() in other.platform.name.lower()


def test_env_var_selects_device(dev, monkeypatch):
    monkeypatch.setenv(ob.ENV_DEVICE, f"{dev.platform_index}:{dev.device_index}")
    other = ob.open_device(None)
    assert (other.platform_index, other.device_index) == (dev.platform_index, dev.device_index)
    monkeypatch.setenv(ob.ENV_DEVICE, dev.platform.name.strip()[:5].upper())
    assert ob.open_device(None).platform.name == dev.platform.name


def test_env_var_without_match_says_why(dev, monkeypatch):
    monkeypatch.setenv(ob.ENV_DEVICE, "no-such-device-xyz")
    with pytest.raises(BackendUnavailable) as info:
        ob.open_device(None)
    message = str(info.value)
    assert "no-such-device-xyz" in message and ob.ENV_DEVICE in message
    assert dev.device.name.strip() in message  # lists what is there
    with pytest.raises(BackendUnavailable, match="no OpenCL device matches '9:9'"):
        ob.open_device("9:9")


def test_registry_spec_reaches_open_device(dev):
    import importlib

    registry = importlib.import_module("quatpose._backends")  # (quatpose._backends is also a function)
    module, device = registry.resolve(f"opencl:{dev.platform_index}:{dev.device_index}", np.dtype(np.float32), 10_000)
    assert module is ob and device.device == dev.device


def _two_candidates(dev):
    """The one real device listed twice, as platforms 0 and 1."""
    return lambda: ([(0, 0, dev.platform, dev.device), (1, 0, dev.platform, dev.device)], [])


def test_skips_a_platform_whose_build_fails(dev, monkeypatch):
    real_build = ob._build_program
    calls = []

    def flaky_build(context, device, source, options):
        calls.append(options)
        if len(calls) == 1:  # the first candidate's test build
            raise ob.BuildError("simulated", options, "error: unknown target CPU 'generic'")
        return real_build(context, device, source, options)

    monkeypatch.setattr(ob, "_enumerate", _two_candidates(dev))
    monkeypatch.setattr(ob, "_build_program", flaky_build)
    opened = ob.open_device(None)
    assert opened.platform_index == 1
    assert len(opened.skipped) == 1
    assert opened.skipped[0].startswith("0:0 ") and "unknown target CPU 'generic'" in opened.skipped[0]
    np.testing.assert_allclose(ob.norm(opened, np.array([[0, 3.0, 4.0, 0]], np.float32)), [5.0])


def test_error_text_when_no_device_works(dev, monkeypatch):
    def failing_build(context, device, source, options):
        raise ob.BuildError("simulated", options, "error: unknown target CPU 'generic'\nmore log")

    monkeypatch.setattr(ob, "_enumerate", _two_candidates(dev))
    monkeypatch.setattr(ob, "_build_program", failing_build)
    with pytest.raises(BackendUnavailable) as info:
        ob.open_device(None)
    message = str(info.value)
    assert message.startswith("no usable OpenCL device")
    assert message.count("build failed: error: unknown target CPU 'generic'") == 2  # both were tried
    assert "0:0 " in message and "1:0 " in message
    assert "apt-get install pocl-opencl-icd" in message and "GPU vendor's OpenCL ICD" in message


def test_error_text_without_any_platform(monkeypatch):
    monkeypatch.setattr(ob, "_enumerate", lambda: ([], ["no OpenCL platform found (PLATFORM_NOT_FOUND_KHR)"]))
    with pytest.raises(BackendUnavailable) as info:
        ob.open_device(None)
    assert "no OpenCL platform found" in str(info.value)
    assert "apt-get install pocl-opencl-icd" in str(info.value)


def test_build_error_keeps_log_and_options(dev):
    options = ["-D", "REAL=float", "-D", "VW=1"]
    with pytest.raises(ob.BuildError) as info:
        ob._build_program(dev.context, dev.device, "__kernel void broken(__global float *x) { x[0] = undeclared; }",
                          options)
    err = info.value
    assert "undeclared" in err.log
    assert err.options == options
    assert "-D REAL=float -D VW=1" in str(err) and "undeclared" in str(err)


# ------------------------------------------------------------------ caches


def test_program_built_once_and_kernels_reused(dev):
    q = _rand_q(100, np.float32)
    ob.normalize(dev, q)
    builds = dev.builds
    program = dev.program(np.float32)
    kernel = dev.kernel(np.float32, "qp_normalize")
    for _ in range(3):
        ob.normalize(dev, q)
        ob.slerp(dev, q, q[::-1].copy(), np.full(100, 0.5, np.float32))
    assert dev.builds == builds
    assert dev.program(np.float32) is program
    assert dev.kernel(np.float32, "qp_normalize") is kernel


def test_build_options(dev):
    options = dev.build_options(np.float32)
    assert "REAL=float" in options and f"VW={dev.vector_width(np.float32)}" in options
    assert "-cl-fast-relaxed-math" not in options
    assert ob.kernel_dir() in " ".join(options)
    if dev.fp64:
        assert "REAL=double" in dev.build_options(np.float64)


# ------------------------------------------------------------------ bad input (smallest index: test_contract.py)


def test_valid_input_never_raises(dev):
    q = _rand_q(10_000, np.float32)
    q[::7] *= 1e-30  # tiny but valid
    ob.normalize(dev, q, check=True)
    ob.to_matrix(dev, q, check=True)


# ------------------------------------------------------------------ layouts and sizes


@pytest.mark.parametrize("n", [0, 1, 15, 16, 17, 31, 33, 100])
def test_partial_blocks(dev, n):
    """Sizes around the vector width: the clamped tail of a work-item's block."""
    for dt in _dtypes(dev):
        tol = 1e-6 if dt == np.float32 else 1e-12
        q0, q1 = _rand_q(n, dt, 1), _rand_q(n, dt, 2)
        t = np.linspace(-0.25, 1.25, n).astype(dt)
        up = lambda x: x.astype(np.float64)  # noqa: E731
        got = ob.slerp(dev, q0, q1, t)
        assert got.shape == (n, 4) and got.dtype == dt
        np.testing.assert_allclose(got, R.slerp(None, up(q0), up(q1), up(t)), rtol=0, atol=tol)
        np.testing.assert_allclose(ob.rotate(dev, q0, q1[:, :3].copy()), R.rotate(None, up(q0), up(q1[:, :3])),
                                   rtol=0, atol=10 * tol)
        np.testing.assert_allclose(ob.norm(dev, q0), R.norm(None, up(q0)), rtol=0, atol=tol)
        np.testing.assert_allclose(ob.to_matrix(dev, q0), R.to_matrix(None, up(q0)), rtol=0, atol=10 * tol)
        grid = ob.slerp_grid(dev, q0, q1, t[:5].copy())
        assert grid.shape == (n, min(n, 5), 4)


@pytest.mark.parametrize("m", [32, 33, 7])
def test_large_grids_with_streaming_stores(dev, m):
    """Grids of >= 8 MiB take the streaming (non-temporal) stores on aligned rows (m = 32) and
    ordinary ones elsewhere (odd m: rows start between vectors); both match the reference,
    including the partial last run of pair groups and NaN rows of bad pairs."""
    for dt in _dtypes(dev):
        n = (8 << 20) // (16 * m * np.dtype(dt).itemsize // 4) + 37  # just over 8 MiB of output
        q0, q1 = _rand_q(n, dt, 1), _rand_q(n, dt, 2)
        q1[[n - 1, 1000]] = 0.0
        t = np.linspace(-0.1, 1.1, m).astype(dt)
        with pytest.raises(BadInput) as info:
            ob.slerp_grid(dev, q0, q1, t, check=True)
        assert info.value.index == 1000
        got = ob.slerp_grid(dev, q0, q1, t)
        assert got.nbytes >= 8 << 20
        assert np.isnan(got[[1000, n - 1]]).all()
        good = np.setdiff1d(np.arange(n), [1000, n - 1])
        rows = np.concatenate([good[:300], good[-300:], good[:: max(1, n // 500)]])
        up = lambda x: x.astype(np.float64)  # noqa: E731
        want = R.slerp_grid(None, up(q0[rows]), up(q1[rows]), up(t))
        tol = 1e-6 if dt == np.float32 else 1e-12
        np.testing.assert_allclose(got[rows], want, rtol=0, atol=tol)
        assert np.isfinite(got[good]).all()


@pytest.fixture(scope="module")
def gpu_like(dev):
    """The tests' device in the GPU layout (one element per work-item, copy-in/copy-out buffers)."""
    return ob.open_device(f"{dev.platform_index}:{dev.device_index},{ob.GPU_LAYOUT}")


def test_gpu_layout_option(dev, gpu_like, monkeypatch):
    assert gpu_like.device == dev.device and gpu_like.gpu_layout and not gpu_like.zero_copy
    assert gpu_like.vector_width(np.float32) == gpu_like.vector_width(np.float64) == 1
    assert "VW=1" in gpu_like.build_options(np.float32)
    assert gpu_like.local_size(1) == min(256, int(dev.device.max_work_group_size))
    assert ("GPU layout" in ob.describe(gpu_like)) == dev.is_cpu
    assert dev.gpu_layout == (not dev.is_cpu)
    assert ob.open_device(ob.GPU_LAYOUT).gpu_layout  # the default device
    monkeypatch.setenv(ob.ENV_DEVICE, f"{dev.platform_index}:{dev.device_index}, {ob.GPU_LAYOUT}")
    assert ob.open_device(None).gpu_layout
    with pytest.raises(BackendUnavailable, match=r"unknown OpenCL device option 'layout=cpu'.*'layout=gpu'"):
        ob.open_device("0:0,layout=cpu")


@pytest.mark.parametrize("n", [1, 255, 256, 257, 1001])
def test_gpu_layout_partial_groups(gpu_like, n):
    """Batches around the work-group size: the range rounded up past the batch, work-items past it idle."""
    local = gpu_like.local_size(n)
    for dt in _dtypes(gpu_like):
        tol = 1e-6 if dt == np.float32 else 1e-12
        q0, q1 = _rand_q(n, dt, 1), _rand_q(n, dt, 2)
        t = np.random.default_rng(0).uniform(-0.5, 1.5, n).astype(dt)
        up = lambda x: x.astype(np.float64)  # noqa: E731
        np.testing.assert_allclose(ob.slerp(gpu_like, q0, q1, t), R.slerp(None, up(q0), up(q1), up(t)), atol=tol, rtol=0)
        np.testing.assert_allclose(ob.to_euler(gpu_like, q0, "ZXZ"), R.to_euler(None, up(q0), "ZXZ"), atol=10 * tol,
                                   rtol=0)
        m = local // 8 + 1  # grids of n * m outputs, also past a group's end
        grid = ob.slerp_grid(gpu_like, q0, q1, t[:m].copy())
        np.testing.assert_allclose(grid, R.slerp_grid(None, up(q0), up(q1), up(t[:m])), atol=tol, rtol=0)
        q0[n - 1] = np.nan
        with pytest.raises(BadInput) as info:
            ob.nlerp(gpu_like, q0, q1, t, check=True)
        assert info.value.index == n - 1
        with pytest.raises(BadInput) as info:
            ob.slerp_grid(gpu_like, q0, q1, t[:m].copy(), check=True)
        assert info.value.index == n - 1


def test_slerp_ends_are_the_units_bit_for_bit(dev):
    for dt in _dtypes(dev):
        q0 = _rand_q(5000, dt, 3) * np.asarray(10.0, dt) ** np.arange(-3, 2).repeat(1000)[:, None].astype(dt)
        q1 = _rand_q(5000, dt, 4)
        s0 = ob.slerp(dev, q0, q1, np.zeros(5000, dt))
        s1 = ob.slerp(dev, q0, q1, np.ones(5000, dt))
        flip = np.sum(q0.astype(np.float64) * q1, axis=1) < 0
        assert np.array_equal(s0, ob.normalize(dev, q0))
        u1 = ob.normalize(dev, q1)
        assert np.array_equal(s1, np.where(flip[:, None], -u1, u1))


def test_read_only_and_returned_arrays(dev):
    q = _rand_q(64, np.float32)
    q.flags.writeable = False
    out = ob.conjugate(dev, q)
    assert out.flags.c_contiguous and out.flags.writeable and out.dtype == np.float32
    assert not np.shares_memory(out, q)
    np.testing.assert_array_equal(out, q * np.array([-1, -1, -1, 1], np.float32))


def test_concurrent_calls_share_a_device(dev):
    q0, q1 = _rand_q(20_000, np.float32, 1), _rand_q(20_000, np.float32, 2)
    t = np.random.default_rng(1).random(20_000).astype(np.float32)
    expected = ob.slerp(dev, q0, q1, t)
    results, errors = [], []

    def work():
        try:
            for _ in range(5):
                results.append(ob.slerp(dev, q0, q1, t))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert len(results) == 20 and all(np.array_equal(r, expected) for r in results)


def test_euler_sequence_arguments(dev):
    q = _rand_q(200, np.float32)
    for seq in ("xyz", "ZYX", "zxz", "YXY"):
        angles = ob.to_euler(dev, q, seq)
        back = ob.from_euler(dev, seq, angles)
        dots = np.abs(np.sum(back.astype(np.float64) * q, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
