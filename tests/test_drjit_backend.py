"""Dr.Jit-specific behaviour of quatpose._backends.drjit (accuracy is the conformance suite's job).

Runs on the LLVM backend (the CPU); skipped where Dr.Jit or libLLVM is missing,
failing instead under CI (``CI`` set), like the conformance suite.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from quatpose import reference as ref
from quatpose._backends import BackendUnavailable, BadInput

TOL = {np.dtype(np.float32): 1e-6, np.dtype(np.float64): 1e-12}


@pytest.fixture(scope="module")
def llvm():
    """(backend module, LLVM device)."""
    try:
        from quatpose._backends import drjit as module

        return module, module.open_device("llvm")
    except (ImportError, BackendUnavailable) as exc:
        if os.environ.get("CI"):
            pytest.fail(f"Dr.Jit's LLVM backend cannot run here: {exc}")
        pytest.skip(f"Dr.Jit's LLVM backend cannot run here: {exc}")


def _placed(src: np.ndarray, offset: int = 0) -> np.ndarray:
    """A copy of ``src`` whose data starts ``offset`` bytes after a 64-byte boundary."""
    raw = np.empty(src.nbytes + 128, np.uint8)
    start = (-raw.ctypes.data) % 64 + offset
    out = raw[start:start + src.nbytes].view(src.dtype).reshape(src.shape)
    out[...] = src
    return out


def _jit_launches(run):
    """The JIT kernel launches of ``run()``: list of dicts from dr.kernel_history()."""
    import drjit as dr

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        run()
        dr.sync_thread()
        history = dr.kernel_history()
    return [k for k in history if k["type"] == dr.KernelType.JIT]


def _pairs(rng, n, dtype):
    q0 = _placed(rng.normal(size=(n, 4)).astype(dtype))
    q1 = _placed(rng.normal(size=(n, 4)).astype(dtype))
    t = _placed(rng.uniform(-0.25, 1.25, n).astype(dtype))
    return q0, q1, t


# --------------------------------------------------------------------------------------


def test_llvm_device_description(llvm):
    module, device = llvm
    text = module.describe(device)
    assert device.kind == "llvm"
    assert "Dr.Jit" in text and "LLVM" in text and "cpu" in text and "fp64" in text
    assert module.supports_dtype(device, np.float32) and module.supports_dtype(device, np.float64)
    assert not module.supports_dtype(device, np.float16)
    assert module.open_device(None).kind in ("cuda", "llvm")  # CUDA when present, else LLVM
    with pytest.raises(BackendUnavailable, match="llvm"):
        module.open_device("tpu")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_no_recompilation_for_new_data_or_size(llvm, dtype):
    """Per-call values are arrays, never literals: new data, a new N, a new tol or M reuse the kernel."""
    module, device = llvm
    rng = np.random.default_rng(1)
    q0, q1, t = _pairs(rng, 1000, dtype)
    eye = _placed(np.tile(np.eye(3, dtype=dtype), (700, 1, 1)))
    angles = _placed(rng.uniform(-3, 3, (900, 3)).astype(dtype))
    calls = [
        lambda q0, q1, t, m, a, n: module.slerp(device, q0, q1, t, check=True),
        lambda q0, q1, t, m, a, n: module.nlerp(device, q0, q1, t, check=False),
        lambda q0, q1, t, m, a, n: module.to_euler(device, q0, "ZYX", check=True),
        lambda q0, q1, t, m, a, n: module.from_euler(device, "xzx", a, check=True),
        lambda q0, q1, t, m, a, n: module.from_matrix(device, m, 1e-4 if n == 0 else 3e-5, check=True),
        lambda q0, q1, t, m, a, n: module.slerp_grid(device, q0[:50], q1[:50], t[:7 + n], check=True),
    ]
    for call in calls:  # warm up: compiles (or loads from Dr.Jit's disk cache) once
        call(q0, q1, t, eye, angles, 0)
    variants = [(_pairs(rng, 1000, dtype), eye, angles, 1),  # new data, same size
                (_pairs(rng, 4321, dtype), _placed(np.tile(np.eye(3, dtype=dtype), (33, 1, 1))),
                 _placed(rng.uniform(-3, 3, (77, 3)).astype(dtype)), 2)]  # new sizes
    for (p0, p1, pt), m, a, n in variants:
        for i, call in enumerate(calls):
            launches = _jit_launches(lambda: call(p0, p1, pt, m, a, n))
            assert len(launches) == 1, f"call {i}: {len(launches)} kernels"
            assert launches[0]["cache_hit"], f"call {i} recompiled for new data / size (variant {n})"


def test_one_fused_kernel_per_op(llvm):
    """Loads, math, stores and the bad-index flag are one kernel (one dr.eval)."""
    module, device = llvm
    rng = np.random.default_rng(2)
    q = rng.normal(size=(5000, 4))
    v = rng.normal(size=(5000, 3))
    for run in (lambda: module.rotate(device, q, v, check=True),
                lambda: module.to_axis_angle(device, q, check=True),  # two outputs
                lambda: module.to_matrix4(device, q, v, check=False)):
        assert len(_jit_launches(run)) == 1


@pytest.mark.parametrize("op", ["normalize", "slerp", "to_euler", "from_matrix", "to_axis_angle"])
def test_float64_matches_reference(llvm, op):
    module, device = llvm
    rng = np.random.default_rng(3)
    q0, q1, t = (a.astype(np.float64) for a in _pairs(rng, 3000, np.float64))
    args = {
        "normalize": (q0,),
        "slerp": (q0, q1, t),
        "to_euler": (q0, "YXZ"),
        "from_matrix": (ref.to_matrix(None, q0), 1e-5),
        "to_axis_angle": (q0,),
    }[op]
    got = getattr(module, op)(device, *args, check=True)
    want = getattr(ref, op)(None, *args, check=True)
    for g, w in zip(got if isinstance(got, tuple) else (got,), want if isinstance(want, tuple) else (want,)):
        assert g.dtype == np.float64
        if op == "from_matrix":
            assert (g[:, 3] >= 0).all()
        err = np.abs(g - w)
        if op == "to_euler":
            err = np.abs(np.arctan2(np.sin(g - w), np.cos(g - w)))
        assert err.max() <= TOL[np.dtype(np.float64)]


def test_subnormal_inputs_survive_flush_to_zero(llvm):
    """Dr.Jit's worker threads flush subnormals (FTZ/DAZ); the exact integer prescale keeps them."""
    module, device = llvm
    q = np.tile(np.array([[-1e-40, 2e-40, 0.0, -3e-40]], np.float32), (1000, 1))  # > 1 SIMD packet
    want = ref.normalize(None, q.astype(np.float64))
    at_one = module.slerp(device, q, q[::-1].copy(), np.ones(1000, np.float32))
    for got in (module.normalize(device, q, check=True), at_one):
        assert np.abs(got - want).max() <= 1e-6
    axis, angle = module.to_axis_angle(device, q, check=True)
    ref_axis, ref_angle = ref.to_axis_angle(None, q.astype(np.float64))
    assert np.abs(axis - ref_axis).max() <= 1e-6 and np.abs(angle - ref_angle).max() <= 1e-6
    # multiply and rotate are not normalized: tiny operands are prescaled and the result scaled back
    big = np.tile(np.array([[2e30, -1e30, 3e30, 1e30]], np.float32), (1000, 1))
    for a, b in ((q, big), (big, q)):
        want = ref.multiply(None, a.astype(np.float64), b.astype(np.float64))
        assert np.abs(module.multiply(device, a, b) - want).max() <= 1e-6 * np.abs(want).max()
    v = np.tile(np.array([[1.1e-38, 1.1e-38, 0.0]], np.float32), (1000, 1))  # subnormal parts ...
    quarter_turn = np.tile(np.array([[0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)]], np.float32), (1000, 1))
    got = module.rotate(device, quarter_turn, v)  # ... of a normal result: (0, 1.556e-38, 0)
    assert np.abs(got[:, 1] - np.hypot(1.1e-38, 1.1e-38)).max() <= 1e-6 * 1.556e-38
    assert np.abs(got[:, [0, 2]]).max() <= np.finfo(np.float32).smallest_normal


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("offset", [0, 8, 16, 32, 48])
def test_any_input_alignment(llvm, dtype, offset):
    """Packet loads need 64-byte aligned sources; other alignments are shifted or fall back."""
    module, device = llvm
    rng = np.random.default_rng(6)
    q0 = rng.normal(size=(3001, 4)).astype(dtype)
    q1 = rng.normal(size=(3001, 4)).astype(dtype)
    t = rng.random(3001).astype(dtype)
    want = module.slerp(device, _placed(q0), _placed(q1), _placed(t))
    got = module.slerp(device, _placed(q0, offset), _placed(q1, offset), _placed(t, offset))
    assert np.array_equal(got, want)
    assert np.abs(got - ref.slerp(None, q0.astype(np.float64), q1.astype(np.float64),
                                  t.astype(np.float64))).max() <= TOL[np.dtype(dtype)]


def test_chunked_launches(llvm, monkeypatch):
    """Batches beyond Dr.Jit's 32-bit sizes run in chunks: same results, global bad index."""
    module, device = llvm
    rng = np.random.default_rng(7)
    q = rng.normal(size=(1000, 4))
    v = rng.normal(size=(1000, 3))
    t = rng.random(13)
    whole = (module.rotate(device, q, v), module.slerp_grid(device, q[:40], q[40:80], t))
    monkeypatch.setattr(module, "_MAX_ENTRIES", 256)
    assert np.array_equal(module.rotate(device, q, v), whole[0])
    assert np.array_equal(module.slerp_grid(device, q[:40], q[40:80], t), whole[1])
    q[777] = np.nan
    with pytest.raises(BadInput) as info:
        module.rotate(device, q, v, check=True)
    assert info.value.index == 777
    with pytest.raises(BadInput) as info:
        module.slerp_grid(device, q[760:800], q[:40], t, check=True)
    assert info.value.index == 17
