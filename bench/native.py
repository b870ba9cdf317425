"""Kernel-only adapters for the benchmark harness (``quatpose.bench``): one per framework.

"Kernel-only" means: the inputs already live in the framework's own memory
(``wp.array``, ``pyopencl.Buffer``, Dr.Jit arrays), the timed call runs the very
kernel(s) the quatpose backend runs for that op, with the same launch geometry
and ``check`` flag, into an output that also lives there, and synchronizes the
device before returning (``wp.synchronize_device``, ``queue.finish()``,
``dr.eval`` + ``dr.sync_thread()``).  What it leaves out is what the public API
adds on top: validation, wrapping NumPy memory, allocating (and first-touching)
the NumPy result, host <-> device copies on GPUs.

How the same kernels are found, per framework:

* **Warp, OpenCL: capture and replay.**  The backend op is called once on the
  NumPy inputs while ``wp.launch`` (Warp) or the device's kernel lookup
  (OpenCL) is wrapped; every launch it makes is recorded with its arguments,
  and every array / buffer argument is copied into memory the framework owns.
  The timed call replays exactly those launches on the copies.  So the adapters
  do not restate launch geometry, argument order or block sizes, and follow the
  backends when those change.
* **Dr.Jit: the same traced math.**  The Dr.Jit backend traces
  ``quatpose.kernels.drjit_kernels`` per call; the adapter traces the same
  functions (load, op, bad-index flag, store) on flat Dr.Jit arrays and
  evaluates them as one kernel, as the backend does.  Tracing is part of every
  Dr.Jit call, so it is part of the kernel-only time too (it matters only at
  small sizes).
* **NumPy**: the function-table call of the reference module on NumPy arrays.

Rooflines (a copy of the same byte count, and a pure write) and the peers that
are framework builtins (Warp's ``wp.quat_*`` in small kernels, Dr.Jit's
``dr.slerp``, ``dr.quat_to_matrix``, ...) are here too.  The copies move 32-bit
words; only the byte count matters.

``python bench/native.py --probe-drjit KIND DTYPE:PEER[,...]`` runs the Dr.Jit
peers on a few elements and prints ``ok DTYPE:PEER`` for each that survives:
the harness runs it in a subprocess first, because some Dr.Jit builtins abort
the whole process on LLVM 15 ("LLVM ERROR: Cannot select: fmaximum").
"""
from __future__ import annotations

import importlib
import inspect
import sys
from typing import Any, Callable

import numpy as np

Fn = Callable[[], Any]

try:
    import warp as wp
except Exception:  # noqa: BLE001 - the Warp adapter then reports itself unavailable
    wp = None


class Skip(Exception):
    """This measurement does not apply or cannot run here; the message says why."""


# ------------------------------------------------------------------------------------ NumPy


class NumpyAdapter:
    """The NumPy reference: function-table calls on NumPy arrays; np.copyto / fill rooflines."""

    framework = "numpy"

    def __init__(self, module, device, gpu: bool = False):
        self.module, self.device, self.gpu = module, device, gpu
        self._bufs: dict = {}

    def kernel(self, op: str, args: tuple, kwargs: dict) -> Fn:
        """The reference op on the NumPy arrays, in the chunks the public layer runs it in (if it does)."""
        func = getattr(self.module, op)
        device = self.device
        api = importlib.import_module("quatpose._api")
        spec = importlib.import_module("quatpose.ops").OPS[op]
        limit = self.module.BATCH_LIMIT
        work = len(args[0]) * (len(args[-1]) if spec.grid else 1)
        if work > limit:
            return lambda: api._in_chunks(func, device, spec, args, kwargs, limit)
        return lambda: func(device, *args, **kwargs)

    def copy(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        if self.gpu:
            return []  # host memory is not the GPU's roofline
        words = max(1, nbytes // 8)  # read nbytes/2, write nbytes/2
        src, dst = self._buf("src", words), self._buf("dst", words)
        np.copyto(dst, src)
        return [("np.copyto", lambda: np.copyto(dst, src), 2 * dst.nbytes)]

    def write(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        if self.gpu:
            return []
        dst = self._buf("dst", max(1, nbytes // 4))
        return [("ndarray.fill", lambda: dst.fill(0.0), dst.nbytes)]

    def _buf(self, key: str, words: int) -> np.ndarray:
        """A pre-touched buffer of ``words`` float32, reused (so a roofline pays no page faults)."""
        b = self._bufs.get(key)
        if b is None or b.size < words:
            self._bufs.pop(key, None)
            b = self._bufs[key] = np.ones(words, np.float32)
        return b[:words]

    def peers(self, op: str, inputs: dict, dtype, n: int, m: int) -> list[tuple[str, Fn]]:
        return []

    def release(self) -> None:
        """Drop the cached roofline buffers (the harness calls this when the size changes)."""
        self._bufs.clear()

    def close(self) -> None:
        self.release()


# ------------------------------------------------------------------------------------ Warp

if wp is not None:
    wp.set_module_options({
        "enable_backward": False,
        # as quatpose.kernels.warp_kernels: native ISA, 512-bit vectors where there are any
        "cpu_compiler_flags": f"{wp.config.cpu_compiler_flags or '-march=native'} -mprefer-vector-width=512",
    })

    @wp.kernel
    def _wp_copy_words(src: wp.array(dtype=wp.float32), dst: wp.array(dtype=wp.float32), n: int, blk: int):
        i = wp.max(wp.tid() * blk, 0)
        end = wp.min(i + blk, n)
        while i < end:
            dst[i] = src[i]
            i += 1

    @wp.kernel
    def _wp_fill_words(dst: wp.array(dtype=wp.float32), n: int, blk: int, value: wp.float32):
        i = wp.max(wp.tid() * blk, 0)
        end = wp.min(i + blk, n)
        while i < end:
            dst[i] = value
            i += 1

    @wp.kernel
    def _wp_peer_multiply(a: wp.array(dtype=Any), b: wp.array(dtype=Any), out: wp.array(dtype=Any)):
        i = wp.tid()
        out[i] = wp.mul(a[i], b[i])

    @wp.kernel
    def _wp_peer_rotate(q: wp.array(dtype=Any), v: wp.array(dtype=Any), out: wp.array(dtype=Any)):
        i = wp.tid()
        out[i] = wp.quat_rotate(q[i], v[i])

    @wp.kernel
    def _wp_peer_to_matrix(q: wp.array(dtype=Any), out: wp.array(dtype=Any)):
        i = wp.tid()
        out[i] = wp.quat_to_matrix(q[i])

    @wp.kernel
    def _wp_peer_from_matrix(m: wp.array(dtype=Any), out: wp.array(dtype=Any)):
        i = wp.tid()
        out[i] = wp.quat_from_matrix(m[i])

    @wp.kernel
    def _wp_peer_slerp(q0: wp.array(dtype=Any), q1: wp.array(dtype=Any), t: wp.array(dtype=Any),
                       out: wp.array(dtype=Any)):
        i = wp.tid()
        out[i] = wp.quat_slerp(q0[i], q1[i], t[i])

    @wp.kernel
    def _wp_peer_slerp_grid(q0: wp.array(dtype=Any), q1: wp.array(dtype=Any), t: wp.array(dtype=Any), m: int,
                            out: wp.array(dtype=Any)):
        i, j = wp.tid()
        out[i * m + j] = wp.quat_slerp(q0[i], q1[i], t[j])

    def _wp_overloads():
        for Q, V, M, S in ((wp.quatf, wp.vec3f, wp.mat33f, wp.float32), (wp.quatd, wp.vec3d, wp.mat33d, wp.float64)):
            A = wp.array
            wp.overload(_wp_peer_multiply, {"a": A(dtype=Q), "b": A(dtype=Q), "out": A(dtype=Q)})
            wp.overload(_wp_peer_rotate, {"q": A(dtype=Q), "v": A(dtype=V), "out": A(dtype=V)})
            wp.overload(_wp_peer_to_matrix, {"q": A(dtype=Q), "out": A(dtype=M)})
            wp.overload(_wp_peer_from_matrix, {"m": A(dtype=M), "out": A(dtype=Q)})
            wp.overload(_wp_peer_slerp, {"q0": A(dtype=Q), "q1": A(dtype=Q), "t": A(dtype=S), "out": A(dtype=Q)})
            wp.overload(_wp_peer_slerp_grid, {"q0": A(dtype=Q), "q1": A(dtype=Q), "t": A(dtype=S), "m": int,
                                              "out": A(dtype=Q)})

    _wp_overloads()


class WarpAdapter:
    """Warp: replays the backend's recorded ``wp.launch`` calls on Warp-owned arrays."""

    framework = "warp"

    def __init__(self, module, device, gpu: bool = False):
        if wp is None:
            raise Skip("warp cannot be imported")
        self.module, self.device, self.gpu = module, device, gpu
        self.dev = device.device
        self.block = int(getattr(device, "block", 1024 if self.dev.is_cpu else 1))
        self._bufs: dict = {}

    def _buf(self, key: str, words: int):
        b = self._bufs.get(key)
        if b is None or b.shape[0] < words:
            self._bufs.pop(key, None)
            b = self._bufs[key] = wp.full(words, 1.0, dtype=wp.float32, device=self.dev)
        return b[:words]

    def release(self) -> None:
        self._bufs.clear()

    def _sync(self) -> None:
        wp.synchronize_device(self.dev)

    def _replayer(self, launches: list) -> Fn:
        """One callable that runs the recorded launches in order, then synchronizes."""
        cmds = []
        for kernel, dim, ins, outs, extra in launches:
            try:
                cmd = _ORIGINAL_LAUNCH(kernel, dim=dim, inputs=ins, outputs=outs, device=self.dev, record_cmd=True,
                                       **extra)
            except TypeError:  # a Warp without record_cmd: launch by the front door each time
                cmd = None
            if cmd is None:
                cmds.append(lambda k=kernel, d=dim, i=ins, o=outs, e=extra:
                            _ORIGINAL_LAUNCH(k, dim=d, inputs=i, outputs=o, device=self.dev, **e))
            else:
                cmds.append(cmd.launch)
        sync = self._sync
        if len(cmds) == 1:
            one = cmds[0]

            def run():
                one()
                sync()
        elif self.dev.is_cpu:  # slices the backend ran on its CPU threads: replayed the same way
            pool = self.module._executor(self.module.cpu_threads())

            def run():
                for done in [pool.submit(c) for c in cmds]:
                    done.result()
        else:
            def run():
                for c in cmds:
                    c()
                sync()
        run.keep_alive = launches  # the cloned arrays live as long as the callable
        run()  # the first replay, untimed (and proof that it works)
        return run

    def kernel(self, op: str, args: tuple, kwargs: dict) -> Fn:
        launches = []

        def recording_launch(*a, **kw):
            bound = _LAUNCH_SIGNATURE.bind(*a, **kw)
            bound.apply_defaults()
            p = bound.arguments
            clone = [wp.clone(x) if isinstance(x, wp.array) else x for x in p["inputs"]]
            clone_out = [wp.clone(x) if isinstance(x, wp.array) else x for x in p["outputs"]]
            extra = {k: p[k] for k in ("max_blocks", "block_dim") if p.get(k)}
            launches.append((p["kernel"], p["dim"], clone, clone_out, extra))
            return _ORIGINAL_LAUNCH(*a, **kw)

        wp.launch = recording_launch
        try:
            getattr(self.module, op)(self.device, *args, **kwargs)
        finally:
            wp.launch = _ORIGINAL_LAUNCH
        if not launches:
            raise Skip(f"the Warp backend's {op} launched no kernel")
        wp.synchronize_device(self.dev)
        return self._replayer(launches)

    def _words(self, nbytes: int) -> int:
        return max(1, nbytes // 4)

    def copy(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        n = self._words(nbytes // 2)
        src, dst = self._buf("src", n), self._buf("dst", n)
        blk = self.block
        dim = (n + blk - 1) // blk
        sync = self._sync
        kernel = self._replayer([(_wp_copy_words, dim, [src, dst, n, blk], [], {})])

        def memcpy():
            wp.copy(dst, src)
            sync()

        memcpy()
        label = "warp copy kernel" + (" (1 thread)" if self.dev.is_cpu else "")
        moved = 8 * n
        return [("wp.copy" + (" (memcpy)" if self.dev.is_cpu else " (device to device)"), memcpy, moved),
                (label, kernel, moved)]

    def write(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        n = self._words(nbytes)
        dst = self._buf("dst", n)
        blk = self.block
        dim = (n + blk - 1) // blk
        kernel = self._replayer([(_wp_fill_words, dim, [dst, n, blk, 0.5], [], {})])
        sync = self._sync

        def fill():
            dst.zero_()
            sync()

        fill()
        return [("wp.array.zero_", fill, 4 * n),
                ("warp fill kernel" + (" (1 thread)" if self.dev.is_cpu else ""), kernel, 4 * n)]

    def peers(self, op: str, inputs: dict, dtype, n: int, m: int) -> list[tuple[str, Fn]]:
        f64 = np.dtype(dtype) == np.float64
        Q, V, M, S = (wp.quatd, wp.vec3d, wp.mat33d, wp.float64) if f64 else (wp.quatf, wp.vec3f, wp.mat33f, wp.float32)
        dev = self.dev

        def arr(a, dt):
            return wp.array(np.ascontiguousarray(a), dtype=dt, device=dev)

        if op == "multiply":
            k, ins, out, name = _wp_peer_multiply, [arr(inputs["a"], Q), arr(inputs["b"], Q)], wp.empty(n, Q, device=dev), "wp.mul(quat, quat)"
        elif op == "rotate":
            k, ins, out, name = _wp_peer_rotate, [arr(inputs["q"], Q), arr(inputs["v"], V)], wp.empty(n, V, device=dev), "wp.quat_rotate"
        elif op == "to_matrix":
            k, ins, out, name = _wp_peer_to_matrix, [arr(inputs["q"], Q)], wp.empty(n, M, device=dev), "wp.quat_to_matrix"
        elif op == "from_matrix":
            k, ins, out, name = _wp_peer_from_matrix, [arr(inputs["m"], M)], wp.empty(n, Q, device=dev), "wp.quat_from_matrix"
        elif op == "slerp":
            ins = [arr(inputs["q0"], Q), arr(inputs["q1"], Q), arr(inputs["t"], S)]
            k, out, name = _wp_peer_slerp, wp.empty(n, Q, device=dev), "wp.quat_slerp"
        elif op == "slerp_grid":
            pairs = len(inputs["q0"])
            ins = [arr(inputs["q0"], Q), arr(inputs["q1"], Q), arr(inputs["t"], S), m]
            out = wp.empty(pairs * m, Q, device=dev)
            return [("wp.quat_slerp (grid kernel)",
                     self._replayer([(_wp_peer_slerp_grid, (pairs, m), ins, [out], {})]))]
        else:
            return []
        return [(name, self._replayer([(k, n, ins, [out], {})]))]

    def close(self) -> None:
        self.release()


if wp is not None:
    _ORIGINAL_LAUNCH = wp.launch
    _LAUNCH_SIGNATURE = inspect.signature(_ORIGINAL_LAUNCH)


# ------------------------------------------------------------------------------------ OpenCL

_CL_SOURCE = r"""
__kernel void bench_copy(__global const float16 *src, __global float16 *dst, long n) {
    long i = get_global_id(0);
    if (i < n) dst[i] = src[i];
}
__kernel void bench_fill(__global float16 *dst, long n, float value) {
    long i = get_global_id(0);
    if (i < n) dst[i] = (float16)(value);
}
"""


class _RecordingKernel:
    """Stands in for a ``pyopencl.Kernel`` during one backend call: records each launch."""

    def __init__(self, real, sink: list):
        self.real, self.sink = real, sink

    def __call__(self, queue, global_size, local_size, *args, **kwargs):
        import pyopencl as cl

        ctx = queue.context
        copies = []
        for a in args:
            if isinstance(a, cl.MemoryObjectHolder):
                own = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, size=a.size)
                cl.enqueue_copy(queue, own, a)
                copies.append(own)
            else:
                copies.append(a)
        queue.finish()
        self.sink.append((self.real, tuple(global_size), None if local_size is None else tuple(local_size), copies))
        return self.real(queue, global_size, local_size, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.real, name)


class OpenCLAdapter:
    """OpenCL: replays the backend's recorded kernel launches on device-owned buffers."""

    framework = "opencl"

    def __init__(self, module, device, gpu: bool = False):
        import pyopencl as cl

        self.cl = cl
        self.module, self.device, self.gpu = module, device, gpu
        self.queue = device.queue
        self.context = device.context
        self._program = None
        self._bufs: dict = {}

    def _buf(self, key: str, size: int):
        cl = self.cl
        b = self._bufs.get(key)
        if b is None or b.size < size:
            old = self._bufs.pop(key, None)
            if old is not None:
                old.release()
            b = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size)
            cl.enqueue_fill_buffer(self.queue, b, np.float32(1), 0, size)
            self.queue.finish()
            self._bufs[key] = b
        return b

    def release(self) -> None:
        for b in self._bufs.values():
            b.release()
        self._bufs.clear()

    def _replayer(self, launches: list) -> Fn:
        cl, queue = self.cl, self.queue
        steps = []
        for real, gsize, lsize, args in launches:
            own = cl.Kernel(real.get_info(cl.kernel_info.PROGRAM), real.get_info(cl.kernel_info.FUNCTION_NAME))
            own.set_args(*args)
            steps.append((own, gsize, lsize))
        enqueue = cl.enqueue_nd_range_kernel

        def run():
            for k, g, lo in steps:
                enqueue(queue, k, g, lo)
            queue.finish()

        run.keep_alive = (launches, steps)  # the buffer copies live as long as the callable
        run()
        return run

    def kernel(self, op: str, args: tuple, kwargs: dict) -> Fn:
        launches: list = []
        device = self.device
        real_lookup = device.kernel

        def lookup(*a, **kw):
            return _RecordingKernel(real_lookup(*a, **kw), launches)

        device.kernel = lookup  # an instance attribute shadowing the method, for this call only
        try:
            getattr(self.module, op)(device, *args, **kwargs)
        finally:
            del device.kernel
        if not launches:
            raise Skip(f"the OpenCL backend's {op} launched no kernel")
        return self._replayer(launches)

    def _prog(self):
        if self._program is None:
            self._program = self.cl.Program(self.context, _CL_SOURCE).build()
        return self._program

    def _local(self) -> int:
        return 64 if self.device.is_cpu else int(min(256, self.device.device.max_work_group_size))

    def copy(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        cl, queue = self.cl, self.queue
        vec = max(1, nbytes // 2 // 64)  # float16 elements in each buffer
        size = vec * 64
        src, dst = self._buf("src", size), self._buf("dst", size)
        local = self._local()
        kernel = self._replayer([(cl.Kernel(self._prog(), "bench_copy"), (-(-vec // local) * local,), (local,),
                                  [src, dst, np.int64(vec)])])

        def enqueue_copy():
            cl.enqueue_copy(queue, dst, src, byte_count=size)
            queue.finish()

        enqueue_copy()
        return [("cl enqueue_copy", enqueue_copy, 2 * size), ("cl copy kernel (float16)", kernel, 2 * size)]

    def write(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        cl, queue = self.cl, self.queue
        vec = max(1, nbytes // 64)
        size = vec * 64
        dst = self._buf("dst", size)
        zero = np.float32(0)

        def fill_buffer():
            cl.enqueue_fill_buffer(queue, dst, zero, 0, size)
            queue.finish()

        fill_buffer()
        local = self._local()
        kernel = self._replayer([(cl.Kernel(self._prog(), "bench_fill"), (-(-vec // local) * local,), (local,),
                                  [dst, np.int64(vec), np.float32(0.5)])])
        return [("cl enqueue_fill_buffer", fill_buffer, size), ("cl fill kernel (float16)", kernel, size)]

    def peers(self, op: str, inputs: dict, dtype, n: int, m: int) -> list[tuple[str, Fn]]:
        return []

    def close(self) -> None:
        self.release()


# ------------------------------------------------------------------------------------ Dr.Jit

DRJIT_PEERS = {
    "multiply": "Quaternion4f * Quaternion4f",
    "rotate": "q * (v, 0) * dr.conj(q)",
    "to_matrix": "dr.quat_to_matrix",
    "from_matrix": "dr.matrix_to_quat",
    "slerp": "dr.slerp",
    "slerp_grid": "dr.slerp (gathered grid)",
}
"""Dr.Jit builtin peers per op (structure of arrays: one Dr.Jit array per component)."""


class DrJitAdapter:
    """Dr.Jit: traces the backend's kernel functions on flat Dr.Jit arrays; evaluates as one kernel."""

    framework = "drjit"

    def __init__(self, module, device, gpu: bool = False):
        import drjit as dr

        self.dr = dr
        self.module, self.device, self.gpu = module, device, gpu
        self.m = device.module  # drjit.llvm or drjit.cuda
        self.K = importlib.import_module("quatpose.kernels.drjit_kernels")

    def own(self, a: np.ndarray, F=None):
        """An evaluated Dr.Jit array holding a copy of ``a`` (flattened) in Dr.Jit's own memory."""
        dr = self.dr
        F = F or self.device.float_type(a.dtype)
        x = F(np.ascontiguousarray(a).reshape(-1)) + dr.opaque(F, 0.0, 1)
        dr.eval(x)
        dr.sync_thread()
        return x

    def _finish(self, *arrays) -> None:
        self.dr.eval(*arrays)
        self.dr.sync_thread()

    def kernel(self, op: str, args: tuple, kwargs: dict) -> Fn:
        dr, K = self.dr, self.K
        a0 = args[0]
        F = self.device.float_type(a0.dtype)
        U = self.device.uint32
        n = len(a0)
        nat = [self.own(a) if isinstance(a, np.ndarray) else a for a in args]
        check = bool(kwargs.get("check", False))
        widths = {"multiply": 4, "rotate": 3, "to_matrix": 9, "from_matrix": 4, "slerp": 4, "slerp_grid": 4}
        if op not in widths:
            raise Skip(f"no Dr.Jit kernel-only adapter for {op}")
        width = widths[op]
        lanes = n * len(args[2]) if op == "slerp_grid" else n
        if lanes * max(width, 9 if op == "from_matrix" else 4) >= 1 << 31:
            raise Skip("more than 2^31 entries: the backend splits this into several launches")
        if op == "slerp_grid":  # as the backend: one lane per (pair, block of times), padded output
            mt = len(args[2])
            size, blocks = K.grid_shape(n, mt)
            extrapolate = K.extrapolates(args[2])
            lanes, width = n * blocks, 4 * size

        def body():
            with dr.scoped_set_flag(dr.JitFlag.FastMath, False):
                idx = dr.arange(U, lanes)
                index = idx
                bad = None
                if op == "multiply":
                    out = K.multiply_rounded(K.load(F, nat[0], idx, 4), K.load(F, nat[1], idx, 4))
                elif op == "rotate":
                    out, bad = K.rotate(K.load(F, nat[0], idx, 4), K.load(F, nat[1], idx, 3))
                elif op == "to_matrix":
                    out, bad = K.to_matrix(K.load(F, nat[0], idx, 4))
                elif op == "from_matrix":
                    out, bad, _ = K.from_matrix(K.load(F, nat[0], idx, 9), dr.opaque(F, float(nat[1]), 1))
                elif op == "slerp":
                    out, bad = K.slerp(K.load(F, nat[0], idx, 4), K.load(F, nat[1], idx, 4), nat[2])
                else:  # slerp_grid
                    index, block = K.grid_indices(idx, blocks)
                    out, bad = K.slerp_grid_block(K.load(F, nat[0], index, 4), K.load(F, nat[1], index, 4), nat[2],
                                                  mt, block, extrapolate, size)
                buf = dr.empty(F, lanes * width)
                K.store(F, buf, idx, out)
                if check and bad is not None:
                    flag = K.bad_flag(U)
                    K.report_bad(flag, index, bad)
                    self._finish(buf, flag)
                else:
                    self._finish(buf)
                return buf

        body()
        return body

    def copy(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        dr, F = self.dr, self.m.Float
        n = max(1, nbytes // 8)
        src = dr.full(F, 1.0, n) + dr.opaque(F, 0.0, 1)
        dr.eval(src)
        zero = dr.opaque(F, 0.0, 1)

        def run():
            y = src + zero
            self._finish(y)
            return y

        run()
        return [("drjit copy kernel (x + 0)", run, 8 * n)]

    def write(self, nbytes: int) -> list[tuple[str, Fn, int]]:
        dr, F = self.dr, self.m.Float
        n = max(1, nbytes // 4)
        one = dr.opaque(F, 1.0, 1)

        def run():
            y = dr.zeros(F, n) + one
            self._finish(y)
            return y

        run()
        return [("drjit fill kernel", run, 4 * n)]

    # ---- builtin peers (SoA)

    def peer_fn(self, op: str, inputs: dict, dtype, n: int, m: int) -> Fn:
        dr, mod = self.dr, self.m
        f64 = np.dtype(dtype) == np.float64
        F = mod.Float64 if f64 else mod.Float
        Q = mod.Quaternion4f64 if f64 else mod.Quaternion4f
        M3 = mod.Matrix3f64 if f64 else mod.Matrix3f
        A3 = mod.Array3f64 if f64 else mod.Array3f

        def cols(a, k):
            a = np.asarray(a)
            return [self.own(a[..., j], F) for j in range(k)]

        fin = self._finish
        if op == "multiply":
            a, b = Q(*cols(inputs["a"], 4)), Q(*cols(inputs["b"], 4))

            def run():
                r = a * b
                fin(r)
                return r
        elif op == "rotate":
            q, v = Q(*cols(inputs["q"], 4)), A3(*cols(inputs["v"], 3))

            def run():
                r = q * Q(v.x, v.y, v.z, 0.0) * dr.conj(q)
                out = A3(r.x, r.y, r.z)
                fin(out)
                return out
        elif op == "to_matrix":
            q = Q(*cols(inputs["q"], 4))

            def run():
                r = dr.quat_to_matrix(M3, q)
                fin(r)
                return r
        elif op == "from_matrix":
            mm = np.asarray(inputs["m"])
            mat = M3(*[self.own(mm[:, i, j], F) for i in range(3) for j in range(3)])

            def run():
                r = dr.matrix_to_quat(mat)
                fin(r)
                return r
        elif op == "slerp":
            a, b = Q(*cols(inputs["q0"], 4)), Q(*cols(inputs["q1"], 4))
            t = self.own(inputs["t"], F)

            def run():
                r = dr.slerp(a, b, t)
                fin(r)
                return r
        elif op == "slerp_grid":
            a, b = Q(*cols(inputs["q0"], 4)), Q(*cols(inputs["q1"], 4))
            t = self.own(inputs["t"], F)
            lanes = len(inputs["q0"]) * m
            U = mod.UInt32
            mm_ = dr.opaque(U, m, 1)

            def run():
                idx = dr.arange(U, lanes)
                pair = idx // mm_
                col = idx - pair * mm_
                r = dr.slerp(dr.gather(Q, a, pair), dr.gather(Q, b, pair), dr.gather(F, t, col))
                fin(r)
                return r
        else:
            raise Skip(f"no Dr.Jit builtin for {op}")
        run()
        return run

    def peers(self, op: str, inputs: dict, dtype, n: int, m: int) -> list[tuple[str, Fn]]:
        # the harness calls peer_fn itself, after the subprocess probe (see probe_main)
        return []

    def release(self) -> None:
        try:
            self.dr.flush_malloc_cache()  # memory of the previous size back to the system / the GPU
        except Exception:  # noqa: BLE001 - best effort
            pass

    def close(self) -> None:
        try:
            self.dr.flush_malloc_cache()
        except Exception:  # noqa: BLE001 - best effort
            pass


# ------------------------------------------------------------------------------------ probe


def _probe_inputs(op: str, dtype, n: int = 64, m: int = 4) -> dict:
    rng = np.random.default_rng(1)

    def quats(k):
        q = rng.standard_normal((k, 4))
        return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(dtype)

    if op == "multiply":
        return {"a": quats(n), "b": quats(n)}
    if op == "rotate":
        return {"q": quats(n), "v": rng.standard_normal((n, 3)).astype(dtype)}
    if op == "to_matrix":
        return {"q": quats(n)}
    if op == "from_matrix":
        return {"m": np.tile(np.eye(3), (n, 1, 1)).astype(dtype)}
    if op == "slerp":
        return {"q0": quats(n), "q1": quats(n), "t": rng.random(n).astype(dtype)}
    return {"q0": quats(n), "q1": quats(n), "t": np.linspace(0, 1, m).astype(dtype)}


def probe_main(argv: list[str]) -> int:
    """``--probe-drjit KIND DTYPE:OP[,DTYPE:OP...]``: run each Dr.Jit peer on a few elements."""
    kind, items = argv[0], argv[1].split(",")
    from quatpose.bench import registry

    module, device = registry.resolve(f"drjit:{kind}", np.dtype(np.float32), 1)
    adapter = DrJitAdapter(module, device)
    for item in items:
        dtype, op = item.split(":")
        adapter.peer_fn(op, _probe_inputs(op, np.dtype(dtype)), np.dtype(dtype), 64, 4)
        print(f"ok {item}", flush=True)
    return 0


ADAPTERS = {"numpy": NumpyAdapter, "warp": WarpAdapter, "opencl": OpenCLAdapter, "drjit": DrJitAdapter}
"""Backend name -> adapter class; constructed with the (module, device) from the registry."""


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--probe-drjit":
        sys.exit(probe_main(sys.argv[2:]))
    print(__doc__)
