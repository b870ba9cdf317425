"""Native arrays: a framework's arrays in, the same kind out, on the same device (quatpose._native).

Per framework (skipped with the reason where it cannot run; under CI a CPU one fails): results are of the
input's kind and device and equal the NumPy path's; batch shapes; the error
messages (shape, mixed frameworks, conflicting ``backend=``, bad elements);
no host round trip.  Torch (CPU) tensors are viewed and handed back zero-copy.
"""
from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest

import quatpose
from quatpose import _backends as registry
from quatpose import _native

from support import backend_or_skip, runnable_kernel_backends


@dataclass
class Framework:
    name: str  # test id
    make: Callable[[np.ndarray], Any]  # NumPy -> native, on the framework's device
    numpy: Callable[[Any], np.ndarray]  # native -> NumPy (for comparing)
    is_native: Callable[[Any], bool]  # of that kind, on that device
    host: bool  # memory the host can view (another backend may run on it)
    numpy_path: bool = False  # host DLPack producers: computed on the NumPy path (which broadcasts)
    zero_dim: bool = True  # can hold shape () results (Warp cannot: they come back as (1,))
    max_ndim: int = 32  # Warp arrays have at most 4 dimensions


def _warp(device: str) -> Framework:
    backend_or_skip(f"warp:{device}", gpu=device != "cpu")  # warp:cpu missing under CI fails
    import warp as wp

    return Framework(f"warp:{device}", lambda a: wp.array(a, dtype=wp.dtype_from_numpy(a.dtype), device=device),
                     lambda x: x.numpy(), lambda x: isinstance(x, wp.array) and str(x.device) == device,
                     host=device == "cpu", zero_dim=False, max_ndim=4)


_CL_QUEUE = []


def _opencl() -> Framework:
    backend_or_skip("opencl")
    import pyopencl as cl
    import pyopencl.array as cla

    if not _CL_QUEUE:  # a context of the test's own, as a user would make it (not the backend's)
        _, device = registry.resolve("opencl", np.dtype(np.float32), 1)
        _CL_QUEUE.append(cl.CommandQueue(cl.Context([device.device])))
    queue = _CL_QUEUE[0]
    return Framework("opencl", lambda a: cla.to_device(queue, np.ascontiguousarray(a)), lambda x: x.get(),
                     lambda x: isinstance(x, cla.Array) and x.queue is queue, host=False)


def _drjit(kind: str) -> Framework:
    backend_or_skip(f"drjit:{kind}", gpu=kind != "llvm")  # drjit:llvm missing under CI fails
    import drjit as dr

    module = __import__(f"drjit.{kind}", fromlist=["TensorXf"])

    def make(a):
        tensor = {np.dtype(np.float64): module.TensorXf64, np.dtype(np.float16): module.TensorXf16}.get(a.dtype)
        return (tensor or module.TensorXf)(np.ascontiguousarray(a))

    return Framework(f"drjit:{kind}", make, lambda x: x.numpy(),
                     lambda x: dr.is_tensor_v(x) and type(x).__module__ == f"drjit.{kind}", host=kind == "llvm")


def _torch(device: str) -> Framework:
    torch = pytest.importorskip("torch")
    if device == "cuda":
        if not torch.cuda.is_available():
            pytest.skip("torch has no CUDA device here")
        backend_or_skip("warp:cuda:0", gpu=True)  # torch CUDA tensors run through Warp CUDA
    return Framework(f"torch:{device}", lambda a: torch.from_numpy(np.array(a)).to(device),
                     lambda x: x.cpu().numpy(), lambda x: isinstance(x, torch.Tensor) and x.device.type == device,
                     host=device == "cpu", numpy_path=device == "cpu")


FRAMEWORKS = {
    "warp-cpu": lambda: _warp("cpu"),
    "warp-cuda": lambda: _warp("cuda:0"),
    "opencl": _opencl,
    "drjit-llvm": lambda: _drjit("llvm"),
    "drjit-cuda": lambda: _drjit("cuda"),
    "torch-cpu": lambda: _torch("cpu"),
    "torch-cuda": lambda: _torch("cuda"),
}


@pytest.fixture(params=list(FRAMEWORKS))
def fw(request) -> Framework:
    return FRAMEWORKS[request.param]()


def _data(dtype, batch=(2, 3)) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    q = quatpose.random(batch, dtype, seed=1)
    return {
        "q": q,
        "q1": quatpose.random(batch, dtype, seed=2),
        "v": rng.standard_normal(batch + (3,)).astype(dtype),
        "t": rng.uniform(-0.5, 1.5, batch).astype(dtype),
        "angles": rng.uniform(-3, 3, batch + (3,)).astype(dtype),
        "m": quatpose.to_matrix(q, backend="numpy"),
        "g0": quatpose.random((4, 1), dtype, seed=3),
        "g1": quatpose.random((4, 1), dtype, seed=4),
        "tg": np.linspace(-0.25, 1.25, 5).astype(dtype),
    }


OPS: dict[str, Callable[..., Any]] = {
    "multiply": lambda x, **kw: quatpose.multiply(x["q"], x["q1"], **kw),
    "conjugate": lambda x, **kw: quatpose.conjugate(x["q"], **kw),
    "inverse": lambda x, **kw: quatpose.inverse(x["q"], **kw),
    "norm": lambda x, **kw: quatpose.norm(x["q"], **kw),
    "normalize": lambda x, **kw: quatpose.normalize(x["q"], **kw),
    "left_matrix": lambda x, **kw: quatpose.left_matrix(x["q"], **kw),
    "right_matrix": lambda x, **kw: quatpose.right_matrix(x["q"], **kw),
    "rotate": lambda x, **kw: quatpose.rotate(x["q"], x["v"], **kw),
    "to_matrix": lambda x, **kw: quatpose.to_matrix(x["q"], **kw),
    "to_matrix4": lambda x, **kw: quatpose.to_matrix4(x["q"], x["v"], **kw),
    "to_matrix4-no-translation": lambda x, **kw: quatpose.to_matrix4(x["q"], **kw),
    "from_matrix": lambda x, **kw: quatpose.from_matrix(x["m"], **kw),
    "from_axis_angle": lambda x, **kw: quatpose.from_axis_angle(x["v"], x["t"], **kw),
    "from_axis_angle-scalar": lambda x, **kw: quatpose.from_axis_angle(x["v"], 0.75, **kw),
    "to_axis_angle": lambda x, **kw: quatpose.to_axis_angle(x["q"], **kw),
    "from_euler": lambda x, **kw: quatpose.from_euler("xyZ".lower(), x["angles"], **kw),
    "to_euler": lambda x, **kw: quatpose.to_euler(x["q"], "ZYX", **kw),
    "nlerp": lambda x, **kw: quatpose.nlerp(x["q"], x["q1"], x["t"], **kw),
    "slerp": lambda x, **kw: quatpose.slerp(x["q"], x["q1"], x["t"], **kw),
    "slerp-scalar-t": lambda x, **kw: quatpose.slerp(x["q"], x["q1"], 0.25, **kw),
    "slerp-grid": lambda x, **kw: quatpose.slerp(x["g0"], x["g1"], x["tg"], **kw),
}

TOL = {np.dtype(np.float32): 1e-5, np.dtype(np.float64): 1e-11}


def _native_inputs(fw: Framework, data: dict[str, np.ndarray]) -> dict[str, Any]:
    return {k: fw.make(a) for k, a in data.items()}


def _parts(out) -> tuple:
    return out if isinstance(out, tuple) else (out,)


def _shape(x) -> tuple[int, ...]:
    return tuple(int(s) for s in x.shape)


def _expect_shape(fw: Framework, shape: tuple[int, ...]) -> tuple[int, ...]:
    return shape if shape or fw.zero_dim else (1,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("op", list(OPS))
def test_native_in_same_kind_out_with_the_numpy_values(fw, op, dtype):
    data = _data(dtype)
    want = _parts(OPS[op](data, backend="numpy"))
    got = _parts(OPS[op](_native_inputs(fw, data)))
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert fw.is_native(g), f"{op} returned {type(g).__module__}.{type(g).__name__}"
        assert _shape(g) == _expect_shape(fw, w.shape)
        values = fw.numpy(g)
        assert values.dtype == w.dtype
        np.testing.assert_allclose(values.reshape(w.shape), w, rtol=0, atol=TOL[np.dtype(dtype)])


@pytest.mark.parametrize("batch", [(), (5,), (2, 3), (2, 1, 3)], ids=str)
def test_batch_dimensions_are_kept(fw, batch):
    q = quatpose.random(batch, np.float32, seed=5)
    nq = fw.make(q)
    assert _shape(quatpose.normalize(nq)) == batch + (4,)
    if len(batch) + 2 <= fw.max_ndim:
        assert _shape(quatpose.to_matrix(nq)) == batch + (3, 3)
    else:
        with pytest.raises(ValueError, match=r"the result would have shape \(2, 1, 3, 3, 3\), but Warp arrays have at "
                                             r"most 4 dimensions"):
            quatpose.to_matrix(nq)
    assert _shape(quatpose.norm(nq)) == _expect_shape(fw, batch)
    axis, angle = quatpose.to_axis_angle(nq)
    assert _shape(axis) == batch + (3,) and _shape(angle) == _expect_shape(fw, batch)
    np.testing.assert_allclose(fw.numpy(quatpose.rotate(nq, fw.make(np.ones(batch + (3,), np.float32)))),
                               quatpose.rotate(q, np.ones(batch + (3,), np.float32), backend="numpy"), atol=1e-5)


def test_empty_batches(fw):
    nq = fw.make(np.zeros((0, 4), np.float32))
    out = quatpose.normalize(nq)
    assert fw.is_native(out) and _shape(out) == (0, 4)
    assert _shape(quatpose.slerp(fw.make(np.zeros((0, 1, 4), np.float32)), fw.make(np.zeros((0, 1, 4), np.float32)),
                                 fw.make(np.linspace(0, 1, 3).astype(np.float32)))) == (0, 3, 4)


# ------------------------------------------------------------------------------------------- errors


def test_wrong_shape_has_the_numpy_message(fw):
    with pytest.raises(ValueError, match=r"^Expected `q` to have shape \(\.\.\., 4\), got \(10, 3\)\.$"):
        quatpose.normalize(fw.make(np.ones((10, 3), np.float32)))
    with pytest.raises(ValueError, match=r"^Expected `vectors` to have shape \(\.\.\., 3\), got \(4, 4\)\.$"):
        quatpose.rotate(fw.make(np.ones((4, 4), np.float32)), fw.make(np.ones((4, 4), np.float32)))


def test_non_real_dtypes_are_refused(fw):
    if fw.name.startswith("opencl"):
        pytest.skip("pyopencl has no float16 kernels to make the array with")
    with pytest.raises(TypeError, match=r"`q` to have dtype float32 or float64.*got float16"):
        quatpose.normalize(fw.make(np.ones((3, 4), np.float16)))


def test_mixing_with_numpy_names_where_each_argument_lives(fw):
    q = quatpose.random((3,), np.float32, seed=1)
    with pytest.raises(ValueError, match=r"`b` is a NumPy array \(host memory\) but `a` is a .* array; all arrays of "
                                         r"one call must be of one framework on one device"):
        quatpose.multiply(fw.make(q), q)
    with pytest.raises(ValueError, match=r"`t` is a list \(host memory\) but `q0` is a"):
        quatpose.slerp(fw.make(q[:, None]), fw.make(q[:, None]), [0.0, 0.5, 1.0])


def test_mixing_two_frameworks_is_refused():
    first, second = [], []
    for name in FRAMEWORKS:
        try:
            made = FRAMEWORKS[name]()
        except pytest.skip.Exception:
            continue
        (first if not first else second).append(made)
        if second:
            break
    if not second:
        pytest.skip("fewer than two frameworks run here")
    a, b = first[0], second[0]
    q = quatpose.random((3,), np.float32, seed=1)
    with pytest.raises(ValueError, match=rf"`q1` is a {b.name}.* array but `q0` is a {a.name}.* array"):
        quatpose.nlerp(a.make(q), b.make(q), 0.5)


def test_broadcasting_native_arrays_is_refused_except_size_one_parameters(fw):
    q = quatpose.random((3,), np.float32, seed=1)
    if fw.numpy_path:  # NumPy views: NumPy's broadcasting
        np.testing.assert_array_equal(fw.numpy(quatpose.multiply(fw.make(q[:1]), fw.make(q))),
                                      quatpose.multiply(q[:1], q, backend="numpy"))
    else:
        with pytest.raises(ValueError, match=r"`a` has batch shape \(1,\) but the batch is \(3,\); .* are not "
                                             r"broadcast .*broadcast `a` on its device first"):
            quatpose.multiply(fw.make(q[:1]), fw.make(q))
    want = quatpose.slerp(q, q[::-1], 0.3, backend="numpy")
    np.testing.assert_allclose(fw.numpy(quatpose.slerp(fw.make(q), fw.make(q[::-1]), fw.make(np.float32([0.3])))),
                               want, atol=1e-6)
    np.testing.assert_allclose(fw.numpy(quatpose.slerp(fw.make(q), fw.make(q[::-1]), np.float32(0.3))), want, atol=1e-6)


def test_explicit_backend(fw, monkeypatch):
    q = quatpose.random((3,), np.float32, seed=1)
    nq = fw.make(q)
    own = _own_backend(nq)
    if own is not None:  # "auto" and the arrays' own framework run on them where they are
        for backend in ("auto", own):
            assert fw.is_native(quatpose.normalize(nq, backend=backend))
    if fw.host:  # host memory: another backend runs on a zero-copy view, result handed back as the same kind
        for backend in ("numpy", *(b for b in runnable_kernel_backends() if b != own)):  # CI: all must run
            out = quatpose.normalize(nq, backend=backend)
            assert fw.is_native(out)
            np.testing.assert_allclose(fw.numpy(out), quatpose.normalize(q, backend="numpy"), atol=1e-6)
    else:
        with pytest.raises(ValueError, match=r"backend='numpy' cannot run on .* arrays without copying them through "
                                             r"host memory; use backend='auto'"):
            quatpose.normalize(nq, backend="numpy")
    if own == "warp" and fw.name == "warp:cpu":
        with pytest.raises(ValueError, match=r"backend='warp:cuda:0' cannot run on warp:cpu arrays"):
            quatpose.normalize(nq, backend="warp:cuda:0")
    if own == "drjit":
        other = "cuda" if fw.name.endswith("llvm") else "llvm"
        with pytest.raises(ValueError, match=rf"backend='drjit:{other}' cannot run on {fw.name} arrays"):
            quatpose.normalize(nq, backend=f"drjit:{other}")


def _own_backend(x) -> str | None:
    adapter = _native.adapter_of(x)
    return adapter.framework if adapter is not None else None


def test_auto_follows_the_arrays(fw, monkeypatch):
    q = quatpose.random((3,), np.float32, seed=1)
    nq = fw.make(q)
    own = _own_backend(nq)
    if own is None:
        pytest.skip(f"{fw.name} arrays take the NumPy path")
    import importlib

    module = importlib.import_module(registry.MODULES[own])
    calls = []
    original = module.normalize
    monkeypatch.setattr(module, "normalize", lambda device, *a, **k: calls.append(device) or original(device, *a, **k))
    quatpose.normalize(nq)  # 3 elements: NumPy input would use NumPy
    assert len(calls) == 1


def test_bad_quaternion_message_names_the_element(fw):
    q = quatpose.random((2, 3), np.float64, seed=1)
    q[1, 2] = 0.0
    q1 = quatpose.random((2, 3), np.float64, seed=2)
    q1[0, 1, 3] = np.nan
    with pytest.raises(ValueError) as want:
        quatpose.normalize(q, backend="numpy")
    with pytest.raises(ValueError) as got:
        quatpose.normalize(fw.make(q))
    assert str(got.value) == str(want.value)
    assert "`q` has zero norm at index 5 (batch index (1, 2)): [0.0, 0.0, 0.0, 0.0]" in str(got.value)
    with pytest.raises(ValueError, match=r"`q1` is non-finite \(NaN or inf\) at index 1 \(batch index \(0, 1\)\)"):
        quatpose.slerp(fw.make(quatpose.random((2, 3), np.float64, seed=3)), fw.make(q1), 0.5)
    out = fw.numpy(quatpose.normalize(fw.make(q), check=False))
    assert np.isnan(out[1, 2]).all() and not np.isnan(np.delete(out.reshape(-1, 4), 5, axis=0)).any()


def test_bad_matrix_and_parameter_messages_match_numpy(fw):
    m = quatpose.to_matrix(quatpose.random((4,), np.float64, seed=1))
    m[2] *= 2.0
    with pytest.raises(ValueError) as want:
        quatpose.from_matrix(m, backend="numpy")
    with pytest.raises(ValueError) as got:
        quatpose.from_matrix(fw.make(m))
    assert str(got.value) == str(want.value)
    q = quatpose.random((4,), np.float32, seed=2)
    t = np.array([0.5, np.inf, 0.25, 2e4], np.float32)
    with pytest.raises(ValueError) as want:
        quatpose.nlerp(q, q, t, backend="numpy")
    with pytest.raises(ValueError) as got:
        quatpose.nlerp(fw.make(q), fw.make(q), fw.make(t))
    assert str(got.value) == str(want.value)
    out = fw.numpy(quatpose.nlerp(fw.make(q), fw.make(q), fw.make(t), check=False))
    np.testing.assert_array_equal(np.isnan(out).all(axis=1), [False, True, False, True])
    with pytest.raises(ValueError, match=r"`t` is out of range at index 0: 1000000.0"):
        quatpose.slerp(fw.make(q[:, None]), fw.make(q[:, None]), fw.make(np.array([1e6, 0.5], np.float32)))
    grid = fw.numpy(quatpose.slerp(fw.make(q[:, None]), fw.make(q[:, None]), fw.make(np.array([1e6, 0.5], np.float32)),
                                   check=False))
    assert np.isnan(grid[:, 0]).all() and not np.isnan(grid[:, 1]).any()
    with pytest.raises(ValueError, match=r"`angle` is non-finite \(NaN or inf\) at index 3: nan"):
        quatpose.from_axis_angle(fw.make(np.ones((4, 3), np.float32)), fw.make(np.array([0, 1, 2, np.nan], np.float32)))


def test_host_only_steps(fw):
    m4 = quatpose.to_matrix4(quatpose.random((3,), np.float64, seed=1))
    frame = quatpose.to_matrix(quatpose.random((3,), np.float64, seed=2))
    want4 = quatpose.from_matrix(m4, backend="numpy")
    if fw.host:  # 4×4 input, orthonormalize and from_frame run on the host, on zero-copy views
        np.testing.assert_allclose(fw.numpy(quatpose.from_matrix(fw.make(m4))), want4, atol=1e-12)
        assert fw.is_native(quatpose.from_matrix(fw.make(frame * 1.01), orthonormalize=True))
        out = quatpose.from_frame(fw.make(frame[..., 0]), fw.make(frame[..., 1]))
        assert fw.is_native(out)
        np.testing.assert_allclose(fw.numpy(out), quatpose.from_matrix(frame, backend="numpy"), atol=1e-12)
    else:
        with pytest.raises(ValueError, match=r"Expected `matrix` to have shape \(\.\.\., 3, 3\), got \(3, 4, 4\); "
                                             r"pass the 3×3 blocks"):
            quatpose.from_matrix(fw.make(m4))
        with pytest.raises(ValueError, match=r"orthonormalize=True projects on the host"):
            quatpose.from_matrix(fw.make(frame), orthonormalize=True)
        with pytest.raises(ValueError, match=r"from_frame builds the frames on the host"):
            quatpose.from_frame(fw.make(frame[..., 0]), fw.make(frame[..., 1]))


# ------------------------------------------------------------------------------------------- no host round trip


def _calls_without_host_copies(fw: Framework, monkeypatch, guard: Callable[[], None], parameter_arrays=True):
    """The ops on native inputs made beforehand, with ``guard()`` patching the host copies away meanwhile.

    ``parameter_arrays``: include calls with ``t`` / angle arrays (their range check
    stays on the device only where the framework can reduce there).
    """
    data = _data(np.float32)
    x = _native_inputs(fw, data)
    calls = [lambda d: quatpose.normalize(d["q"]), lambda d: quatpose.rotate(d["q"], d["v"]),
             lambda d: quatpose.slerp(d["q"], d["q1"], 0.25), lambda d: quatpose.to_axis_angle(d["q"]),
             lambda d: quatpose.from_matrix(d["m"]), lambda d: quatpose.to_matrix4(d["q"]),
             lambda d: quatpose.from_axis_angle(d["v"], 0.5)]
    if parameter_arrays:
        calls += [lambda d: quatpose.slerp(d["q"], d["q1"], d["t"]), lambda d: quatpose.slerp(d["g0"], d["g1"], d["tg"]),
                  lambda d: quatpose.from_euler("xyz", d["angles"])]
    guard()
    outs = [out for call in calls for out in _parts(call(x))]
    monkeypatch.undo()
    wants = [out for call in calls for out in _parts(call(data))]
    return outs, wants


def test_warp_no_host_round_trip(monkeypatch):
    fw = _warp("cpu") if not _cuda_warp() else _warp("cuda:0")
    import warp as wp

    numpy = wp.array.numpy

    def guarded(self):  # the bad-index flag (one int) may come back, nothing else
        if self.size > 1:
            raise AssertionError(f"host copy of a wp.array of shape {self.shape}")
        return numpy(self)

    def guard():
        monkeypatch.setattr(wp.array, "numpy", guarded)
        monkeypatch.setattr(wp, "copy", lambda *a, **k: (_ for _ in ()).throw(AssertionError("wp.copy")))

    outs, wants = _calls_without_host_copies(fw, monkeypatch, guard)
    for out, want in zip(outs, wants):
        assert fw.is_native(out)
        np.testing.assert_allclose(out.numpy(), want, atol=1e-5)


def _cuda_warp() -> bool:
    try:
        registry.resolve("warp:cuda:0", np.dtype(np.float32), 1)
    except ValueError:
        return False
    return True


def test_opencl_no_host_round_trip_and_runs_on_the_arrays_queue(monkeypatch):
    fw = _opencl()
    import pyopencl as cl
    import pyopencl.array as cla

    from quatpose._backends import opencl as backend

    enqueue_copy = cl.enqueue_copy

    def guarded_copy(queue, dest, src, **kw):  # only the bad-index flag: one int32 into host memory
        assert isinstance(dest, np.ndarray) and dest.size == 1 and dest.dtype == np.int32, "host copy"
        return enqueue_copy(queue, dest, src, **kw)

    queues = []
    launch = backend._launch
    def guard():
        monkeypatch.setattr(cl, "enqueue_copy", guarded_copy)
        monkeypatch.setattr(cl, "enqueue_map_buffer", lambda *a, **k: (_ for _ in ()).throw(AssertionError("map")))
        monkeypatch.setattr(cla.Array, "get", lambda self, *a, **k: (_ for _ in ()).throw(AssertionError("get")))
        monkeypatch.setattr(backend, "_launch", lambda device, *a, **k: queues.append(device) or launch(device, *a, **k))

    import importlib.util

    reductions = importlib.util.find_spec("mako") is not None  # else t / angle arrays are range-checked on the host
    outs, wants = _calls_without_host_copies(fw, monkeypatch, guard, parameter_arrays=reductions)
    queue = _CL_QUEUE[0]
    assert queues and all(d.context == queue.context for d in queues)  # the program built in the arrays' context
    assert backend.device_for(queue.context, queue.device).builds <= 2  # once per dtype, cached
    for out, want in zip(outs, wants):
        assert fw.is_native(out)
        np.testing.assert_allclose(out.get(), want, atol=1e-5)


def test_drjit_tensors_stay_tensors(monkeypatch):
    fw = _drjit("cuda") if _cuda_drjit() else _drjit("llvm")
    from quatpose._backends import drjit as backend

    def guard():
        monkeypatch.setattr(backend._Launch, "_packet_view", lambda *a: (_ for _ in ()).throw(AssertionError("NumPy")))

    outs, wants = _calls_without_host_copies(fw, monkeypatch, guard)
    for out, want in zip(outs, wants):
        assert fw.is_native(out), type(out)
        np.testing.assert_allclose(out.numpy(), want, atol=1e-5)
    import drjit.llvm.ad as ad

    assert type(quatpose.conjugate(ad.TensorXf(np.ones((2, 4), np.float32)))) is ad.TensorXf  # the input's variant


def _cuda_drjit() -> bool:
    try:
        registry.resolve("drjit:cuda", np.dtype(np.float32), 1)
    except ValueError:
        return False
    return True


def test_warp_vector_dtypes_are_read_as_their_scalars():
    _warp("cpu")
    import warp as wp

    q = quatpose.random((5,), np.float32, seed=1)
    out = quatpose.to_matrix(wp.array(q, dtype=wp.quat, device="cpu"))
    assert isinstance(out, wp.array) and out.shape == (5, 3, 3)
    want = quatpose.to_matrix(q, backend="numpy")
    np.testing.assert_allclose(out.numpy(), want, rtol=0, atol=1e-6)
    m = wp.array(want, dtype=wp.mat33, device="cpu")
    np.testing.assert_allclose(quatpose.from_matrix(m).numpy(), quatpose.from_matrix(want, backend="numpy"), atol=1e-6)


# ------------------------------------------------------------------------------------------- torch (DLPack)


def test_torch_cpu_tensors_are_viewed_and_handed_back_without_copies(monkeypatch):
    torch = pytest.importorskip("torch")
    views, results = [], []
    adopt, from_host = _native._DLPackHost.adopt, _native._DLPackHost.from_host
    monkeypatch.setattr(_native._DLPackHost, "adopt", lambda self, n, x: views.append((x, adopt(self, n, x))) or views[-1][1])
    monkeypatch.setattr(_native._DLPackHost, "from_host", lambda self, a: results.append((a, from_host(self, a))) or results[-1][1])
    q = torch.from_numpy(quatpose.random((2, 3), np.float64, seed=1))
    out = quatpose.slerp(q, q.flip(0).contiguous(), torch.full((2, 3), 0.25, dtype=torch.float64))
    assert isinstance(out, torch.Tensor) and out.shape == (2, 3, 4) and out.dtype == torch.float64
    for tensor, view in views:  # inputs: NumPy views of the tensors' memory
        assert view.ctypes.data == tensor.data_ptr() and np.shares_memory(view, tensor.numpy())
    (array, tensor), = results  # the result: a tensor over the NumPy result's memory
    assert tensor is out and out.data_ptr() == array.ctypes.data
    np.testing.assert_array_equal(out.numpy(), quatpose.slerp(q.numpy(), q.flip(0).numpy(), 0.25, backend="numpy"))


def test_torch_dtypes_and_errors():
    torch = pytest.importorskip("torch")
    assert quatpose.normalize(torch.tensor([0, 0, 0, 2])).dtype == torch.float64  # integers compute in float64
    assert quatpose.norm(torch.ones(4)).shape == ()
    with pytest.raises(TypeError, match=r"Expected `q` to have dtype float32 or float64"):
        quatpose.normalize(torch.ones(4, dtype=torch.float16))
    with pytest.raises(TypeError, match=r"`q` to be an array of real numbers NumPy can view.*detach"):
        quatpose.normalize(torch.ones(4, requires_grad=True))


# ------------------------------------------------------------------------------------------- no imports


def test_recognizing_arrays_imports_no_framework():
    code = ("import sys, numpy as np, quatpose\n"
            "q = quatpose.random((3,), seed=1)\n"
            "quatpose.slerp(q, q[::-1], 0.5); quatpose.from_frame(np.eye(3)[0], np.eye(3)[1]); quatpose.norm([0, 0, 0, 1])\n"
            "print(sorted(m for m in ('torch', 'warp', 'pyopencl', 'drjit', 'cupy', 'jax') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
