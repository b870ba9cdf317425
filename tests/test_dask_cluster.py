"""A real ``distributed.LocalCluster`` (2 worker processes, 1 thread each, started by ``quatpose.scale.client``):
results bit for bit those of the NumPy path on the same backend, the work on the workers with kernels built once
per worker process, bounded memory, and a worker killed mid-job costing a retry, not the result."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

import quatpose as qp
from quatpose import scale, zarr_io
from quatpose.interpolation import interpolate

from support import backend_or_skip, optional_module

da = optional_module("dask.array")
distributed = optional_module("distributed")
zarr = optional_module("zarr")

RECORDER = "quatpose-test-recorder"


class Recorder(distributed.WorkerPlugin):
    """On each worker: the blocks of quatpose ops it computed and the most task data it held at once."""

    def setup(self, worker):
        self.worker, self.blocks, self.peak_bytes = worker, [], 0

    def transition(self, key, start, finish, **kwargs):
        if start == "executing" and finish == "memory" and isinstance(key, tuple) and "quatpose-" in str(key[0]):
            self.blocks.append(key)
        self.peak_bytes = max(self.peak_bytes, self.worker.state.nbytes)


def _report(dask_worker):
    recorder = dask_worker.plugins[RECORDER]
    report = os.getpid(), list(recorder.blocks), recorder.peak_bytes
    recorder.blocks, recorder.peak_bytes = [], 0
    return report


def _opencl_builds():
    from quatpose import _backends

    opened = _backends._opened.get(("opencl", None))
    return None if opened is None or isinstance(opened, Exception) else opened[1].builds


@pytest.fixture(scope="module")
def cluster():
    with scale.client("local:2", memory_limit="3GiB") as client:
        client.register_plugin(Recorder(), name=RECORDER)
        yield client


@pytest.fixture
def reports(cluster):
    """Resets the recorders; call it after a job for {worker pid: (op blocks computed, peak bytes held)}."""
    cluster.run(_report)
    return lambda: {pid: (blocks, peak) for pid, blocks, peak in cluster.run(_report).values()}


def pairs(n, seed=0):
    q0, q1 = qp.random((n,), np.float32, seed=seed), qp.random((n,), np.float32, seed=seed + 1)
    p0 = np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)
    return {"q0": q0, "q1": q1, "p0": p0, "p1": -p0}


def test_results_are_the_numpy_paths_bit_for_bit_computed_on_the_workers(cluster, reports):
    backend = backend_or_skip("opencl")
    src = pairs(20_000)
    q0, q1 = da.from_array(src["q0"], chunks=1250), src["q1"]
    t = np.linspace(0, 1, 32, dtype=np.float32)
    lazy = [qp.slerp(q0, q1, 0.3, backend=backend), qp.slerp(q0[:, None], q1[:, None], t, backend=backend),
            qp.to_axis_angle(q0, backend=backend)[0], interpolate(q0, q1, 16, p0=src["p0"], p1=src["p1"]).p]
    expected = [qp.slerp(src["q0"], q1, 0.3, backend=backend),
                qp.slerp(src["q0"][:, None], q1[:, None], t, backend=backend),
                qp.to_axis_angle(src["q0"], backend=backend)[0],
                interpolate(src["q0"], q1, 16, p0=src["p0"], p1=src["p1"]).p]
    for got, want in zip(cluster.compute(lazy, sync=True), expected):
        np.testing.assert_array_equal(got, want, strict=True)
    ran = reports()
    assert os.getpid() not in ran and len(ran) == 2
    assert all(blocks for blocks, _ in ran.values())  # both workers computed blocks
    assert sum(len(blocks) for blocks, _ in ran.values()) >= 4 * 16
    # "auto" (interpolate above) was resolved on the workers, where OpenCL built its float32 program once
    assert set(cluster.run(_opencl_builds).values()) == {1}


def test_a_bad_element_raises_the_numpy_paths_error_from_the_cluster(cluster):
    q = qp.random((6000,), np.float32, seed=3)
    q[4321] = np.nan
    with pytest.raises(ValueError) as numpy_path:
        qp.normalize(q)
    with pytest.raises(ValueError) as on_cluster:
        cluster.compute(qp.normalize(da.from_array(q, chunks=1000)), sync=True)
    assert str(on_cluster.value) == str(numpy_path.value)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A pair store of 60,000 pairs with positions, in zarr chunks of 5,000."""
    path = tmp_path_factory.mktemp("stores") / "pairs.zarr"
    group = zarr.open_group(path, mode="w")
    for key, a in pairs(60_000, seed=7).items():
        group.create_array(key, shape=a.shape, chunks=(5000,) + a.shape[1:], dtype=a.dtype)[...] = a
    return path


def expected_poses(path, steps, backend):
    src = {k: a[...] for k, a in zarr.open_group(path, mode="r").arrays()}
    return interpolate(src["q0"], src["q1"], steps, p0=src["p0"], p1=src["p1"], backend=backend)


def check_output(path, want):
    out = zarr.open_group(path, mode="r")
    assert sorted(k for k, _ in out.arrays()) == ["p", "q", "t"]
    for key in ("t", "q", "p"):
        np.testing.assert_array_equal(out[key][...], getattr(want, key), strict=True)


def test_a_store_job_holds_a_few_blocks_per_worker(cluster, reports, store, tmp_path):
    backend = backend_or_skip("opencl")
    job = scale.interpolate_store(store, tmp_path / "out.zarr", steps=16, chunk=2500, backend=backend, client=cluster)
    assert (job.n, job.m, job.members) == (60_000, 16, ("t", "q", "p"))
    check_output(tmp_path / "out.zarr", expected_poses(store, 16, backend))
    block_bytes = 2500 * 16 * (4 + 3) * 4  # one block's q and p
    ran = reports()
    assert sum(len(blocks) for blocks, _ in ran.values()) >= 60_000 // 2500
    assert max(peak for _, peak in ran.values()) <= 4 * block_bytes


def test_a_bad_pair_fails_a_cluster_job_with_its_index_and_no_store(cluster, tmp_path):
    src = pairs(30_000, seed=9)
    src["q1"][7777] = np.inf
    with pytest.raises(ValueError, match=r"`q1` is non-finite \(NaN or inf\) at index 7777: "):
        scale.interpolate_store(src, tmp_path / "out.zarr", steps=8, chunk=1000, backend="numpy", client=cluster)
    assert list(tmp_path.iterdir()) == []  # the blocks in flight were written before the temporary store went


def _finish_late(marker):
    time.sleep(1.0)
    with open(marker, "w"):
        pass


def test_a_cancelled_job_is_drained_before_its_store_goes(cluster, tmp_path):
    marker = tmp_path / "written"
    future = cluster.submit(_finish_late, os.fspath(marker), pure=False)
    while not any(cluster.processing().values()):
        time.sleep(0.01)
    time.sleep(0.2)  # it is running on a worker
    cluster.cancel([future])
    scale._drain(cluster, {future.key})
    assert marker.exists()  # the cancelled task ran to its end before _drain returned


def _kill_worker_once(block, marker, block_id=None):
    """The first time any worker computes block 5, it dies (SIGKILL) there: its nanny starts another."""
    if block_id[0] == 5:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return block
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)
    return block


def test_a_worker_killed_mid_job_costs_a_retry_not_the_result(cluster, store, tmp_path):
    backend = backend_or_skip("opencl")
    before = set(cluster.run(os.getpid).values())
    marker = tmp_path / "killed"
    source = zarr_io.open_pairs(store).dask(rows=2500)
    source["q0"] = source["q0"].map_blocks(_kill_worker_once, os.fspath(marker), dtype=source["q0"].dtype)
    scale.interpolate_store(source, tmp_path / "out.zarr", steps=16, chunk=2500, backend=backend, client=cluster)
    assert marker.exists()
    cluster.wait_for_workers(2, timeout=60)
    assert set(cluster.run(os.getpid).values()) != before  # the nanny replaced the killed worker
    check_output(tmp_path / "out.zarr", expected_poses(store, 16, backend))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed", "out.zarr"]  # no temporary store left
