"""Zarr stores (quatpose.zarr_io) and the store jobs (quatpose.scale) on Dask's local threads."""
from __future__ import annotations

import numpy as np
import pytest

import quatpose as qp
from quatpose import scale, zarr_io
from quatpose.interpolation import interpolate
from quatpose.io import InputError

from support import optional_module

zarr = optional_module("zarr")
da = optional_module("dask.array")


def write_store(path, chunks=7, **arrays):
    group = zarr.open_group(path, mode="w")
    for key, a in arrays.items():
        a = np.asarray(a)
        group.create_array(key, shape=a.shape, chunks=(chunks,) + a.shape[1:] if a.ndim else (), dtype=a.dtype)[...] = a
    return path


N = 40
Q0, Q1 = qp.random((N,), np.float32, seed=0), qp.random((N,), np.float32, seed=1)
P0 = np.random.default_rng(0).normal(size=(N, 3)).astype(np.float32)


@pytest.mark.parametrize("arrays, message", [
    ({"q0": Q0}, "missing key 'q1'"),
    ({"q0": Q0, "q1": Q1, "frames0": np.zeros((N, 3, 3))}, "give either q0, q1 or frames0, frames1, not both"),
    ({"p0": P0}, "missing the rotations: expected q0, q1 or frames0, frames1"),
    ({"q0": Q0, "q1": Q1[:, :3]}, r"array 'q1' has shape \(40, 3\), expected \(N, 4\)"),
    ({"q0": Q0, "q1": Q1[:30]}, "array 'q1' has 30 rows but 'q0' has 40"),
    ({"q0": Q0, "q1": Q1, "p0": P0}, "missing key 'p1': positions need both p0 and p1"),
    ({"q0": Q0, "q1": Q1, "w": Q1}, "unexpected member 'w'"),
    ({"q0": Q0, "q1": Q1.astype(np.complex64)}, "array 'q1' has dtype complex64; expected real numbers"),
])
def test_a_pair_store_that_does_not_fit_the_layout_is_refused_in_one_line(tmp_path, arrays, message):
    path = write_store(tmp_path / "in.zarr", **arrays)
    with pytest.raises(InputError, match=message):
        zarr_io.open_pairs(path)


def test_not_a_store(tmp_path):
    with pytest.raises(InputError, match="no such store"):
        zarr_io.open_pairs(tmp_path / "missing.zarr")
    (tmp_path / "empty.zarr").mkdir()
    with pytest.raises(InputError, match="not a readable zarr store"):
        zarr_io.open_pairs(tmp_path / "empty.zarr")


def test_a_pair_store_reads_as_dask_arrays_scalar_last(tmp_path):
    path = write_store(tmp_path / "in.zarr", q0=Q0[:, [3, 0, 1, 2]], q1=Q1[:, [3, 0, 1, 2]], p0=P0, p1=P0)
    store = zarr_io.open_pairs(path, scalar_first=True)
    assert (store.kind, store.n, store.file_dtype, store.has_positions) == ("quaternions", N, np.float32, True)
    arrays = store.dask(rows=16, dtype=np.float64)
    assert arrays["q0"].chunks == ((16, 16, 8), (4,)) and arrays["q0"].dtype == np.float64
    np.testing.assert_array_equal(arrays["q1"].compute(), Q1.astype(np.float64))
    np.testing.assert_array_equal(arrays["p0"].compute(), P0.astype(np.float64))


def test_keyframe_stores(tmp_path):
    keys = qp.random((5, 3), np.float32, seed=2)
    path = write_store(tmp_path / "k.zarr", times=np.arange(3.0), q=keys, p=np.zeros((5, 3, 3)))
    store = zarr_io.open_keyframes(path)
    assert (store.b, store.k, store.single, store.shared_times, store.has_positions) == (5, 3, False, True, True)
    arrays = store.dask(rows=2)
    assert arrays["q"].chunks[0] == (2, 2, 1) and arrays["times"].shape == (3,)
    single = zarr_io.open_keyframes(write_store(tmp_path / "one.zarr", times=np.arange(3.0), q=keys[0]))
    assert single.single and single.dask()["q"].shape == (1, 3, 4)
    with pytest.raises(InputError, match=r"array 'times' has shape \(4,\), expected \(3,\) or \(5, 3\)"):
        zarr_io.open_keyframes(write_store(tmp_path / "bad.zarr", times=np.arange(4.0), q=keys))


def test_output_stores_are_written_aside_and_renamed(tmp_path):
    target = tmp_path / "out.zarr"
    with zarr_io.output_store(target) as store:
        store.array("q", (10, 4), (4, 4), np.float32)[...] = 1.0
        assert not target.exists()
    assert zarr.open_group(target, mode="r")["q"].chunks == (4, 4)
    with pytest.raises(InputError, match="output exists"):
        zarr_io.check_store_path(target)
    with pytest.raises(RuntimeError, match="stop"):
        with zarr_io.output_store(target, force=True) as store:
            store.array("q", (3, 4), (4, 4), np.float32)[...] = 2.0
            raise RuntimeError("stop")
    assert zarr.open_group(target, mode="r")["q"].shape == (10, 4)  # the old store, whole
    with zarr_io.output_store(target, force=True) as store:
        store.array("q", (3, 4), (4, 4), np.float32)[...] = 2.0
    assert zarr.open_group(target, mode="r")["q"].shape == (3, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.zarr"]


def test_interpolate_store_writes_the_cli_layout(tmp_path):
    path = write_store(tmp_path / "in.zarr", q0=Q0[:, [3, 0, 1, 2]], q1=Q1[:, [3, 0, 1, 2]], p0=P0, p1=-P0)
    job = scale.interpolate_store(path, tmp_path / "out.zarr", steps=5, matrices=True, scalar_first=True, chunk=16,
                                  dtype=np.float64, backend="numpy")
    assert (job.n, job.m, job.poses, job.members, job.dtype) == (N, 5, 5 * N, ("t", "q", "p", "R"), np.float64)
    want = interpolate(Q0.astype(np.float64), Q1.astype(np.float64), 5, p0=P0.astype(np.float64),
                       p1=-P0.astype(np.float64), backend="numpy")
    out = zarr.open_group(tmp_path / "out.zarr", mode="r")
    assert out["q"].chunks == (16, 5, 4)
    np.testing.assert_array_equal(out["q"][...], want.q[..., [3, 0, 1, 2]])
    np.testing.assert_array_equal(out["p"][...], want.p)
    np.testing.assert_array_equal(out["R"][...], want.to_matrix(backend="numpy"))
    np.testing.assert_array_equal(out["t"][...], want.t)
    assert out["q"].compressors  # compressed by default, raw on request
    scale.interpolate_store(path, tmp_path / "raw.zarr", steps=5, scalar_first=True, compress=False, backend="numpy")
    raw = zarr.open_group(tmp_path / "raw.zarr", mode="r")["q"]
    assert not raw.compressors
    np.testing.assert_array_equal(raw[...], out["q"][...].astype(np.float32))


def test_a_bad_pair_fails_the_job_with_its_index_and_leaves_the_output_as_it_was(tmp_path):
    q1 = Q1.copy()
    q1[33] = 0
    path = write_store(tmp_path / "in.zarr", q0=Q0, q1=q1)
    with pytest.raises(ValueError, match=r"`q1` has zero norm at index 33: \[0.0, 0.0, 0.0, 0.0\]"):
        scale.interpolate_store(path, tmp_path / "out.zarr", steps=4, chunk=8, backend="numpy")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.zarr"]
    with pytest.raises(InputError, match="is the input store"):
        scale.interpolate_store(path, path, steps=4, force=True)


@pytest.mark.parametrize("spec", ["local:0", "local:two", ""])
def test_client_specs_are_checked(spec):
    with pytest.raises(ValueError, match="local"):
        with scale.client(spec):
            pass


@pytest.mark.parametrize("shared", [True, False])
def test_trajectory_store_samples_like_the_library(tmp_path, shared):
    from quatpose.interpolation import Trajectory

    b, k = 9, 4
    keys = qp.random((b, k), np.float32, seed=4)
    key_times = np.cumsum(np.random.default_rng(1).uniform(0.5, 2, size=(b, k)), axis=1)
    key_times = key_times[0] if shared else key_times
    p = np.random.default_rng(2).normal(size=(b, k, 3)).astype(np.float32)
    path = write_store(tmp_path / "keys.zarr", chunks=4, times=key_times, q=keys, p=p)
    job = scale.trajectory_store(path, tmp_path / "out.zarr", steps=6, method="squad", positions="catmull-rom",
                                 angular_velocity=True, chunk=4, backend="numpy")
    assert (job.n, job.m, job.members) == (b, 6, ("t", "q", "p", "omega"))
    samples = np.linspace(key_times[..., 0], key_times[..., -1], 6, axis=-1)
    traj = Trajectory(key_times, keys, p, method="squad", positions="catmull-rom", backend="numpy")
    want = traj(samples)
    out = zarr.open_group(tmp_path / "out.zarr", mode="r")
    for key, expected in (("t", want.t), ("q", want.q), ("p", want.p), ("omega", traj.angular_velocity(samples))):
        np.testing.assert_array_equal(out[key][...], expected, strict=True)
    job = scale.trajectory_store({"times": key_times, "q": keys}, tmp_path / "two.zarr", times=[0.5, 1.9],
                                 outside="clamp", chunk=4, backend="numpy")
    np.testing.assert_array_equal(zarr.open_group(tmp_path / "two.zarr", mode="r")["q"][...],
                                  Trajectory(key_times, keys, outside="clamp", backend="numpy")([0.5, 1.9]).q)


def test_stores_iterate_in_chunks_like_the_npz_sources(tmp_path):
    pairs = zarr_io.open_pairs(write_store(tmp_path / "in.zarr", q0=Q0[:, [3, 0, 1, 2]], q1=Q1[:, [3, 0, 1, 2]],
                                           p0=P0, p1=-P0), scalar_first=True)
    chunks = list(pairs.chunks(16, np.float64))
    assert [c.start for c in chunks] == [0, 16, 32] and [len(c) for c in chunks] == [16, 16, 8]
    np.testing.assert_array_equal(np.concatenate([c.r1 for c in chunks]), Q1.astype(np.float64))
    np.testing.assert_array_equal(np.concatenate([c.p1 for c in chunks]), -P0.astype(np.float64))
    keys = qp.random((5, 3), np.float32, seed=2)
    per_row = np.cumsum(np.ones((5, 3)), axis=1)
    store = zarr_io.open_keyframes(write_store(tmp_path / "k.zarr", times=per_row, q=keys, p=np.zeros((5, 3, 3))))
    parts = list(store.chunks(2))
    assert [p[0] for p in parts] == [0, 2, 4]
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), per_row)
    np.testing.assert_array_equal(np.concatenate([p[2] for p in parts]), keys)
    single = zarr_io.open_keyframes(write_store(tmp_path / "one.zarr", times=per_row[0], q=keys[0]))
    ((start, times, rot, pos),) = single.chunks(10)
    assert start == 0 and rot.shape == (1, 3, 4) and pos is None and times.dtype == np.float64


def test_a_missing_extra_says_how_to_install_it():
    with pytest.raises(ImportError, match=r"pip install 'quatpose\[dask\]'"):
        zarr_io.extra("quatpose_no_such_module")
