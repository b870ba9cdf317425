"""End-to-end tests of the ``quatpose`` command line (in-process ``main([...])``; a subprocess for SIGINT)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import quatpose
from support import backend_or_skip
from quatpose import _backends as registry
from quatpose import interpolation as ip
from quatpose import io as qio
from quatpose.cli import _output, main

KERNEL_BACKENDS = ("warp", "opencl", "drjit")
TOL = {np.dtype(np.float64): 1e-12, np.dtype(np.float32): 2e-6}


# --------------------------------------------------------------------------- helpers


def run(capsys, *args):
    """``main(args)`` -> (exit status, stdout, stderr)."""
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(rc, err, folder, keep):
    """Exit 2, one line on stderr, no traceback, and nothing but ``keep`` left in ``folder``."""
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("quatpose: error: ")
    assert "Traceback" not in err
    assert sorted(os.listdir(folder)) == sorted(keep)
    return lines[0]


def dtype_or_skip(backend, dtype):
    backend_or_skip(backend, dtype)


def make_pairs(n=13, seed=0):
    q0 = quatpose.random(n, seed=seed)
    q1 = quatpose.random(n, seed=seed + 100)
    q1[1] = -q0[1]  # an antipodal pair (same rotation) and an identical pair: edge cases
    q1[2] = q0[2]
    rng = np.random.default_rng(seed)
    return q0, q1, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def frames_of(q):
    return np.swapaxes(quatpose.to_matrix(q, backend="numpy"), -1, -2)  # row k = k-th axis


def write_csv(path, header, columns):
    data = np.concatenate([np.asarray(c, np.float64).reshape(len(columns[0]), -1) for c in columns], axis=1)
    with open(path, "w") as f:
        f.write(",".join(header) + "\n")
        for row in data:
            f.write(",".join(repr(float(x)) for x in row) + "\n")


def reference(r0, r1, t, p0=None, p1=None, *, frames=False, method="slerp"):
    f64 = lambda a: None if a is None else np.asarray(a, np.float64)
    return ip.interpolate(f64(r0), f64(r1), t=f64(t), p0=f64(p0), p1=f64(p1), frames=frames, method=method,
                          backend="numpy")


def read_csv_output(path):
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data


# --------------------------------------------------------------------------- interpolate: results vs the reference


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_npz_quaternions_positions_matrices(tmp_path, capsys, any_backend, dtype):
    dtype_or_skip(any_backend, dtype)
    q0, q1, p0, p1 = make_pairs()
    np.savez(tmp_path / "in.npz", q0=q0.astype(dtype), q1=q1.astype(dtype), p0=p0.astype(dtype), p1=p1.astype(dtype))
    rc, out, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--steps", 7,
                       "--matrices", "--backend", any_backend)
    assert rc == 0, err
    assert err == ""  # no progress bar when stderr is not a terminal
    assert "13 pairs x 7 steps = 91 poses" in out and f"backend {any_backend}" in out and "poses/s" in out
    ref = reference(q0.astype(dtype), q1.astype(dtype), np.linspace(0, 1, 7), p0.astype(dtype), p1.astype(dtype))
    tol = TOL[np.dtype(dtype)]
    with np.load(tmp_path / "out.npz", allow_pickle=False) as z:
        assert sorted(z.files) == ["R", "p", "q", "t"]
        assert all(z[k].dtype == dtype for k in ("q", "p", "R")) and z["t"].dtype == np.float64
        assert z["q"].shape == (13, 7, 4) and z["R"].shape == (13, 7, 3, 3) and z["p"].shape == (13, 7, 3)
        np.testing.assert_array_equal(z["t"], np.linspace(0, 1, 7))
        np.testing.assert_allclose(z["q"], ref.q, atol=tol)
        np.testing.assert_allclose(z["p"], ref.p, atol=tol * 4)
        np.testing.assert_allclose(z["R"], quatpose.to_matrix(ref.q, backend="numpy"), atol=tol * 4)
    assert sorted(os.listdir(tmp_path)) == ["in.npz", "out.npz"]


def test_csv_frames_to_csv(tmp_path, capsys, any_backend):
    q0, q1, p0, p1 = make_pairs(9, seed=3)
    f0, f1 = frames_of(q0), frames_of(q1)
    write_csv(tmp_path / "in.csv", qio.CSV_FRAME_COLUMNS + qio.CSV_POSITION_COLUMNS, [f0, f1, p0, p1])
    rc, out, err = run(capsys, "interpolate", tmp_path / "in.csv", "-o", tmp_path / "out.csv", "--steps", 5,
                       "--matrices", "--backend", any_backend, "--quiet")
    assert rc == 0, err
    assert out == "" and err == ""
    header, data = read_csv_output(tmp_path / "out.csv")
    assert header == qio.csv_output_columns(positions=True, matrices=True, scalar_first=False)
    assert data.shape == (9 * 5, len(header))
    ref = reference(f0, f1, np.linspace(0, 1, 5), p0, p1, frames=True)
    np.testing.assert_array_equal(data[:, 0], np.repeat(np.arange(9), 5))
    np.testing.assert_array_equal(data[:, 1], np.tile(np.arange(5), 9))
    np.testing.assert_allclose(data[:, 3:7], ref.q.reshape(-1, 4), atol=1e-12)
    np.testing.assert_allclose(data[:, 7:10], ref.p.reshape(-1, 3), atol=1e-12)
    np.testing.assert_allclose(data[:, 10:], quatpose.to_matrix(ref.q, backend="numpy").reshape(-1, 9), atol=1e-12)


def test_npz_frames_without_positions(tmp_path, capsys, any_backend):
    q0, q1, _, _ = make_pairs(6, seed=4)
    np.savez_compressed(tmp_path / "in.npz", frames0=frames_of(q0), frames1=frames_of(q1))
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--backend", any_backend)
    assert rc == 0, err
    ref = reference(frames_of(q0), frames_of(q1), np.linspace(0, 1, 16), frames=True)
    with np.load(tmp_path / "out.npz") as z:
        assert sorted(z.files) == ["q", "t"]  # default 16 steps, no p without positions
        np.testing.assert_allclose(z["q"], ref.q, atol=1e-12)


def test_scalar_first_csv_in_npz_and_csv_out(tmp_path, capsys, any_backend):
    q0, q1, p0, p1 = make_pairs(8, seed=5)
    wxyz = lambda q: q[..., [3, 0, 1, 2]]
    np.savez(tmp_path / "in.npz", q0=wxyz(q0), q1=wxyz(q1), p0=p0, p1=p1)
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--scalar-first",
                     "--steps", 4, "--backend", any_backend)
    assert rc == 0, err
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.csv", "--scalar-first",
                     "--steps", 4, "--backend", any_backend)
    assert rc == 0, err
    ref = reference(q0, q1, np.linspace(0, 1, 4), p0, p1)
    with np.load(tmp_path / "out.npz") as z:
        np.testing.assert_allclose(z["q"], wxyz(ref.q), atol=1e-12)
    header, data = read_csv_output(tmp_path / "out.csv")
    assert header[3:7] == ["q_w", "q_x", "q_y", "q_z"]
    np.testing.assert_allclose(data[:, 3:7], wxyz(ref.q).reshape(-1, 4), atol=1e-12)


def test_csv_quaternions_scalar_first_ignored_on_read(tmp_path, capsys):
    """CSV columns are named: --scalar-first changes only the output order."""
    q0, q1, _, _ = make_pairs(5, seed=6)
    write_csv(tmp_path / "in.csv", qio.CSV_QUATERNION_COLUMNS, [q0, q1])
    assert run(capsys, "interpolate", tmp_path / "in.csv", "-o", tmp_path / "a.npz", "--backend", "numpy")[0] == 0
    assert run(capsys, "interpolate", tmp_path / "in.csv", "-o", tmp_path / "b.npz", "--backend", "numpy",
               "--scalar-first")[0] == 0
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "b.npz") as b:
        np.testing.assert_array_equal(a["q"][..., [3, 0, 1, 2]], b["q"])


@pytest.mark.parametrize("method", ip.METHODS)
def test_methods_and_times(tmp_path, capsys, any_backend, method):
    q0, q1, _, _ = make_pairs(7, seed=7)
    np.savez(tmp_path / "in.npz", q0=q0, q1=q1)
    rc, out, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--method", method,
                       "--times", "-0.25", "0,0.3", "1", "1.5", "--backend", any_backend)
    assert rc == 0, err
    t = np.array([-0.25, 0, 0.3, 1, 1.5])
    ref = reference(q0, q1, t, method=method)
    with np.load(tmp_path / "out.npz") as z:
        np.testing.assert_array_equal(z["t"], t)
        np.testing.assert_allclose(z["q"], ref.q, atol=1e-10)


# --------------------------------------------------------------------------- streaming


@pytest.mark.parametrize("inp", ["npz", "csv"])
def test_chunked_equals_one_chunk(tmp_path, capsys, inp):
    """--chunk counts poses: whole pairs per chunk give the same bytes; slices of a pair's steps the same
    t, q and R, and positions to the last bit or one ulp (BLAS picks its matmul kernel by the shape)."""
    q0, q1, p0, p1 = make_pairs(23, seed=8)
    if inp == "npz":
        np.savez(tmp_path / "in.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    else:
        write_csv(tmp_path / "in.csv", qio.CSV_QUATERNION_COLUMNS + qio.CSV_POSITION_COLUMNS, [q0, q1, p0, p1])
    src = tmp_path / f"in.{inp}"
    chunks = {"one": [], "many": ["--chunk", 24], "single": ["--chunk", 6], "sliced": ["--chunk", 4]}
    for out in ("npz", "csv"):
        common = ["interpolate", src, "--steps", 6, "--matrices", "--backend", "numpy"]
        for name, chunk in chunks.items():
            assert run(capsys, *common, "-o", tmp_path / f"{name}.{out}", *chunk)[0] == 0
    one = np.load(tmp_path / "one.npz")
    for name in ("many", "single", "sliced"):
        with np.load(tmp_path / f"{name}.npz") as other:
            for key in ("t", "q", "R"):
                np.testing.assert_array_equal(one[key], other[key])
            if name == "sliced":
                np.testing.assert_array_max_ulp(one["p"], other["p"], maxulp=1)
            else:
                np.testing.assert_array_equal(one["p"], other["p"])
    one_csv = (tmp_path / "one.csv").read_bytes()
    assert one_csv == (tmp_path / "many.csv").read_bytes() == (tmp_path / "single.csv").read_bytes()
    header, sliced = read_csv_output(tmp_path / "sliced.csv")
    _, whole = read_csv_output(tmp_path / "one.csv")
    np.testing.assert_array_equal(sliced[:, :7], whole[:, :7])  # pair, step, t, q
    np.testing.assert_allclose(sliced[:, 7:], whole[:, 7:], rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("out", ["npz", "csv"])
def test_each_chunk_is_computed_once(tmp_path, capsys, monkeypatch, out):
    """--matrices and positions in an .npz: one interpolate call per chunk (not one per member), a bar that
    counts the poses once, and a summary that names the members written."""
    q0, q1, p0, p1 = make_pairs(10)
    np.savez(tmp_path / "in.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    calls = []
    real = ip.interpolate

    def counted(*args, **kwargs):
        calls.append(len(kwargs["t"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(ip, "interpolate", counted)
    monkeypatch.setattr(_output, "TARGET_CHUNK_POSES", 12)  # 2 pairs of 6 steps a chunk
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc, stdout, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / f"o.{out}", "--steps", 6,
                          "--matrices", "--backend", "numpy")
    assert rc == 0, err
    assert calls == [6] * 5
    assert " 60/60 poses" in err and " 61/" not in err
    assert f"wrote {tmp_path / f'o.{out}'} (t, q, p, R): 10 pairs x 6 steps = 60 poses" in stdout


def test_stored_and_compressed_inputs_agree(tmp_path, capsys):
    q0, q1, p0, p1 = make_pairs(10, seed=9)
    np.savez(tmp_path / "a.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    np.savez_compressed(tmp_path / "b.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    for name in "ab":
        assert run(capsys, "interpolate", tmp_path / f"{name}.npz", "-o", tmp_path / f"{name}_out.npz", "--chunk", 3,
                   "--backend", "numpy")[0] == 0
    with np.load(tmp_path / "a_out.npz") as a, np.load(tmp_path / "b_out.npz") as b:
        np.testing.assert_array_equal(a["q"], b["q"])
        np.testing.assert_array_equal(a["p"], b["p"])


def test_progress_bar_only_on_a_terminal(tmp_path, capsys, monkeypatch):
    q0, q1, _, _ = make_pairs(10)
    np.savez(tmp_path / "in.npz", q0=q0, q1=q1)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc, out, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "a.npz", "--chunk", 2,
                       "--backend", "numpy")
    assert rc == 0
    assert "\r[" in err and "100.0%" in err and err.endswith("\r\033[K")
    assert out.count("\n") == 1
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc, out, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "b.npz", "--quiet",
                       "--backend", "numpy")
    assert rc == 0 and out == "" and err == ""


def test_empty_input_gives_empty_output(tmp_path, capsys):
    np.savez(tmp_path / "in.npz", q0=np.zeros((0, 4)), q1=np.zeros((0, 4)))
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--steps", 3)
    assert rc == 0, err
    with np.load(tmp_path / "out.npz") as z:
        assert z["q"].shape == (0, 3, 4) and z["t"].shape == (3,)


# --------------------------------------------------------------------------- bad input: exit 2, one line, nothing left


class _Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('executed')",))


def _good(tmp_path, n=6):
    q0, q1, p0, p1 = make_pairs(n)
    return dict(q0=q0, q1=q1, p0=p0, p1=p1)


def _truncated(tmp_path):
    np.savez(tmp_path / "in.npz", **_good(tmp_path, 50))
    data = (tmp_path / "in.npz").read_bytes()
    (tmp_path / "in.npz").write_bytes(data[: len(data) // 2])


def _corrupted(tmp_path):
    np.savez(tmp_path / "in.npz", **_good(tmp_path, 50))
    data = bytearray((tmp_path / "in.npz").read_bytes())
    data[len(data) // 3] ^= 0xFF
    (tmp_path / "in.npz").write_bytes(bytes(data))


def _object_array(tmp_path):
    payload = np.empty((3, 4), dtype=object)
    payload[...] = _Payload(tmp_path / "executed.txt")
    np.savez(tmp_path / "in.npz", q0=payload, q1=np.ones((3, 4)))


def _zero_quaternion(tmp_path):
    arrays = _good(tmp_path)
    arrays["q1"][3] = 0
    np.savez(tmp_path / "in.npz", **arrays)


def _nan_position(tmp_path):
    arrays = _good(tmp_path)
    arrays["p1"][4, 1] = np.nan
    np.savez(tmp_path / "in.npz", **arrays)


def _bad_frame(tmp_path):
    f = frames_of(quatpose.random(4, seed=1))
    g = f.copy()
    g[2] *= 1.5  # pair 2 scaled: not orthonormal
    np.savez(tmp_path / "in.npz", frames0=f, frames1=g)


def _left_handed_frame(tmp_path):
    f = frames_of(quatpose.random(4, seed=1))
    g = f.copy()
    g[2] = -g[2]  # orthonormal, det = -1
    np.savez(tmp_path / "in.npz", frames0=f, frames1=g)


def _nan_frame(tmp_path):
    f = frames_of(quatpose.random(4, seed=1))
    g = f.copy()
    g[1, 2, 0] = np.nan
    np.savez(tmp_path / "in.npz", frames0=g, frames1=f)


def _two_bad_quaternions(tmp_path):
    arrays = _good(tmp_path)
    arrays["q0"][3] = 0
    arrays["q1"][2] = np.inf  # one chunk (2 pairs of 16 steps): the first bad pair is named, not the first member
    np.savez(tmp_path / "in.npz", **arrays)


def _csv(text):
    def build(tmp_path):
        (tmp_path / "in.csv").write_text(text)
    return build


_CSV_HEADER = ",".join(qio.CSV_QUATERNION_COLUMNS) + "\n"
_CSV_ROW = "0,0,0,1,0,0.6,0,0.8\n"

BAD_INPUTS = {
    "truncated": ("in.npz", _truncated, "truncated or corrupted"),
    "corrupted": ("in.npz", _corrupted, "corrupt"),
    "empty-npz": ("in.npz", lambda p: (p / "in.npz").write_bytes(b""), "empty"),
    "empty-csv": ("in.csv", lambda p: (p / "in.csv").write_bytes(b""), "empty"),
    "not-a-zip": ("in.npz", lambda p: (p / "in.npz").write_text("q0,q1\n"), "not a valid .npz"),
    "missing-key": ("in.npz", lambda p: np.savez(p / "in.npz", q0=np.ones((2, 4))), "missing key 'q1'"),
    "wrong-shape": ("in.npz", lambda p: np.savez(p / "in.npz", q0=np.ones((2, 4)), q1=np.ones((2, 3))),
                    "array 'q1' has shape (2, 3), expected (N, 4)"),
    "object-array": ("in.npz", _object_array, "pickled"),
    "zero-quaternion": ("in.npz", _zero_quaternion, "q1 at pair 3 is zero"),
    "nan-position": ("in.npz", _nan_position, "p1 at pair 4 is non-finite"),
    "bad-frame": ("in.npz", _bad_frame, "frames1 at pair 2 is not orthonormal"),
    "left-handed-frame": ("in.npz", _left_handed_frame, "frames1 at pair 2 is left-handed (det = -1)"),
    "nan-frame": ("in.npz", _nan_frame, "frames0 at pair 1 is non-finite"),
    "first-bad-pair": ("in.npz", _two_bad_quaternions, "q1 at pair 2 is non-finite (NaN or inf): [inf, inf, inf, inf]"),
    "csv-bad-number": ("in.csv", _csv(_CSV_HEADER + _CSV_ROW * 3 + "0,0,0,1,0,0.6,x,0.8\n"),
                       "in.csv, line 5, column q1_z: cannot parse 'x'"),
    "csv-short-row": ("in.csv", _csv(_CSV_HEADER + _CSV_ROW + "0,0,0,1\n"), "line 3: expected 8 fields, got 4"),
    "csv-nan": ("in.csv", _csv(_CSV_HEADER + _CSV_ROW * 2 + "\n" + "nan,0,0,1,0,0.6,0,0.8\n"),
                "q0 at pair 2 (line 5) is non-finite"),
    "csv-no-header": ("in.csv", _csv(_CSV_ROW), "line 1: expected a header"),
    "csv-tabs": ("in.csv", _csv(_CSV_HEADER.replace(",", "\t") + _CSV_ROW.replace(",", "\t")),
                 "in.csv, line 1: columns must be separated by commas, not tabs"),
    "csv-missing-column": ("in.csv", _csv("q0_x,q0_y\n1,2\n"), "missing column"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
@pytest.mark.parametrize("out", ["npz", "csv"])
def test_bad_input_refused(tmp_path, capsys, case, out):
    name, build, words = BAD_INPUTS[case]
    build(tmp_path)
    rc, _, err = run(capsys, "interpolate", tmp_path / name, "-o", tmp_path / f"out.{out}", "--chunk", 32,
                     "--backend", "numpy")
    line = assert_refused(rc, err, tmp_path, [name])
    assert words in line
    assert not (tmp_path / "executed.txt").exists()


def test_pickle_payload_is_live_but_never_executed(tmp_path, capsys):
    _object_array(tmp_path)
    marker = tmp_path / "executed.txt"
    for command in (["interpolate", tmp_path / "in.npz", "-o", tmp_path / "o.npz"],
                    ["compare", tmp_path / "in.npz", "--png", tmp_path / "c.png"]):
        rc, _, err = run(capsys, *command)
        assert rc == 2 and "pickled" in err
        assert not marker.exists()
    with np.load(tmp_path / "in.npz", allow_pickle=True) as z:  # proof that the payload would run
        z["q0"]
    assert marker.exists()


def test_bad_input_on_kernel_backends(tmp_path, capsys, any_backend):
    _zero_quaternion(tmp_path)
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "o.npz", "--backend", any_backend)
    assert "q1 at pair 3 is zero" in assert_refused(rc, err, tmp_path, ["in.npz"])


@pytest.mark.parametrize("command", ["interpolate", "trajectory"])
def test_backend_that_cannot_run_is_refused_up_front(tmp_path, capsys, monkeypatch, command):
    """The library's message as it is: the backend is resolved before any chunk, so no pair or file is blamed."""
    monkeypatch.setattr(registry, "_opened", {("opencl", None): registry.BackendUnavailable("simulated: no driver")})
    if command == "interpolate":
        src = "in.npz"
        np.savez(tmp_path / src, **_good(tmp_path))
    else:
        src = "keys.npz"
        _keys(tmp_path)
    rc, _, err = run(capsys, command, tmp_path / src, "-o", tmp_path / "o.npz", "--steps", 4, "--backend", "opencl")
    assert assert_refused(rc, err, tmp_path, [src]) == "quatpose: error: Backend 'opencl' cannot run here: simulated: no driver"


def test_output_folder_missing_or_not_writable(tmp_path, capsys, monkeypatch):
    np.savez(tmp_path / "in.npz", **_good(tmp_path))
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "nope" / "out.npz")
    assert "output folder does not exist" in assert_refused(rc, err, tmp_path, ["in.npz"])
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(locked) else real_access(p, mode))
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", locked / "out.npz")
    assert "not writable" in assert_refused(rc, err, tmp_path, ["in.npz", "locked"])
    assert os.listdir(locked) == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can write into a read-only folder")
def test_output_folder_read_only_for_real(tmp_path, capsys):
    np.savez(tmp_path / "in.npz", **_good(tmp_path))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", locked / "out.npz")
        assert "not writable" in assert_refused(rc, err, tmp_path, ["in.npz", "locked"])
    finally:
        locked.chmod(0o700)


def test_existing_output_needs_force(tmp_path, capsys):
    np.savez(tmp_path / "in.npz", **_good(tmp_path))
    (tmp_path / "out.npz").write_bytes(b"precious")
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz")
    assert "--force" in assert_refused(rc, err, tmp_path, ["in.npz", "out.npz"])
    assert (tmp_path / "out.npz").read_bytes() == b"precious"
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "out.npz", "--force")
    assert rc == 0, err
    with np.load(tmp_path / "out.npz") as z:
        assert z["q"].shape == (6, 16, 4)
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "in.npz", "--force")
    assert "is the input file" in assert_refused(rc, err, tmp_path, ["in.npz", "out.npz"])


@pytest.mark.parametrize(
    "args, words",
    [
        ([], "missing command"),
        (["frobnicate"], "invalid choice"),
        (["interpolate", "IN.npz"], "required: -o/--output"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--steps", "1"], "at least 2 steps"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--steps", "4", "--times", "0", "1"], "not allowed with"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--method", "lerp"], "invalid choice: 'lerp'"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--chunk", "0"], "positive integer"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--times", "0", "nan"], "finite number"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--backend", "cuda"], "Unknown backend 'cuda'"),
        (["interpolate", "IN.npz", "-o", "o.txt"], "unsupported output format '.txt'"),
        (["interpolate", "IN.txt", "-o", "o.npz"], "unsupported input format '.txt'"),
        (["interpolate", "missing.npz", "-o", "o.npz"], "input file not found"),
        (["interpolate", "IN.npz", "-o", "o.npz", "--method", "euler-lerp", "--seq", "xxy"], "seq"),
        (["trajectory", "K.npz", "-o", "o.npz"], "one of the arguments --times --steps is required"),
        (["demo", "--frames"], "unrecognized arguments"),
    ],
)
def test_bad_usage(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    np.savez(tmp_path / "IN.npz", **_good(tmp_path))
    (tmp_path / "IN.txt").write_text("x")
    rc, _, err = run(capsys, *args)
    line = assert_refused(rc, err, tmp_path, ["IN.npz", "IN.txt"])
    assert words in line


def test_debug_shows_traceback(tmp_path, capsys):
    rc, _, err = run(capsys, "interpolate", tmp_path / "missing.npz", "-o", tmp_path / "o.npz", "--debug")
    assert rc == 2
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("quatpose: error: input file not found")


@pytest.mark.parametrize("command", ["", "interpolate", "trajectory", "demo", "compare", "backends"])
def test_help(capsys, command):
    rc, out, err = run(capsys, *([command] if command else []), "--help")
    assert rc == 0 and err == ""
    assert "example" in out
    if command == "interpolate":
        for words in ("q0_x,q0_y,q0_z,q0_w", "f0_xx", "frames0", "--scalar-first", "R (N, M, 3, 3)"):
            assert words in out


# --------------------------------------------------------------------------- SIGINT


@pytest.mark.parametrize("out", ["csv", "npz"])
def test_sigint_leaves_no_partial_output(tmp_path, out):
    """Interrupted while writing: the temporary output and, for .npz, its temporary members are removed."""
    n = 20000
    np.savez(tmp_path / "big.npz", q0=quatpose.random(n, seed=1), q1=quatpose.random(n, seed=2))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "quatpose.cli", "interpolate", str(tmp_path / "big.npz"), "-o",
         str(tmp_path / f"out.{out}"), "--steps", "64", "--chunk", "12800", "--backend", "numpy"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            temps = [f for f in os.listdir(tmp_path) if f.startswith(f".out.{out}.")]
            if any(os.path.getsize(tmp_path / f) > 1_000_000 for f in temps if os.path.exists(tmp_path / f)):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert err.decode().strip().splitlines()[-1] == "quatpose: interrupted"
    assert sorted(os.listdir(tmp_path)) == ["big.npz"]


# --------------------------------------------------------------------------- trajectory


def _keys(tmp_path, per_trajectory=False, b=4, k=6):
    q = quatpose.random((b, k), seed=11)
    q[:, 1::2] *= -1  # sign flips: handled by Trajectory
    p = np.random.default_rng(2).normal(size=(b, k, 3))
    if per_trajectory:
        times = np.cumsum(np.random.default_rng(3).uniform(0.2, 1.0, (b, k)), axis=1)
    else:
        times = np.array([0.0, 0.5, 1.5, 2.0, 3.5, 4.0])[:k]
    np.savez(tmp_path / "keys.npz", times=times, q=q, p=p)
    return times, q, p


def test_trajectory_npz(tmp_path, capsys, any_backend):
    times, q, p = _keys(tmp_path)
    rc, out, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "path.npz", "--steps", 9,
                       "--method", "squad", "--positions", "catmull-rom", "--angular-velocity", "--matrices",
                       "--chunk", 3, "--backend", any_backend)
    assert rc == 0, err
    assert "4 trajectories x 9 samples" in out
    ref_traj = ip.Trajectory(times, q, p, method="squad", positions="catmull-rom", backend="numpy")
    s = np.linspace(0.0, 4.0, 9)
    ref = ref_traj(s)
    with np.load(tmp_path / "path.npz") as z:
        assert sorted(z.files) == ["R", "omega", "p", "q", "t"]
        np.testing.assert_allclose(z["t"], s)
        np.testing.assert_allclose(z["q"], ref.q, atol=1e-10)
        np.testing.assert_allclose(z["p"], ref.p, atol=1e-10)
        np.testing.assert_allclose(z["omega"], ref_traj.angular_velocity(s), atol=1e-8)
        np.testing.assert_allclose(z["R"], quatpose.to_matrix(ref.q, backend="numpy"), atol=1e-10)


def test_trajectory_per_trajectory_times_and_csv(tmp_path, capsys):
    times, q, p = _keys(tmp_path, per_trajectory=True)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "path.npz", "--steps", 5,
                     "--backend", "numpy", "--chunk", 3)
    assert rc == 0, err
    s = np.linspace(times[:, 0], times[:, -1], 5, axis=-1)
    ref = ip.Trajectory(times, q, p, backend="numpy")(s)
    with np.load(tmp_path / "path.npz") as z:
        assert z["t"].shape == (4, 5)
        np.testing.assert_allclose(z["t"], s)
        np.testing.assert_allclose(z["q"], ref.q, atol=1e-12)
    np.savez(tmp_path / "keys_wxyz.npz", times=times, q=q[..., [3, 0, 1, 2]], p=p)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys_wxyz.npz", "-o", tmp_path / "path.csv", "--times", "1",
                     "2", "2.5", "--scalar-first", "--backend", "numpy")
    assert rc == 0, err
    header, data = read_csv_output(tmp_path / "path.csv")
    assert header[:7] == ["trajectory", "step", "t", "q_w", "q_x", "q_y", "q_z"]
    ref = ip.Trajectory(times, q, p, backend="numpy")(np.array([1.0, 2.0, 2.5]))
    np.testing.assert_allclose(data[:, 3:7], ref.q[..., [3, 0, 1, 2]].reshape(-1, 4), atol=1e-12)


def _tum_keys(tmp_path, dtype=np.float64, k=50):
    """Keyframes at TUM-style absolute times (seconds since 1970, 30 Hz with jitter)."""
    times = 1305031040.10 + 0.03 * np.arange(k) + np.random.default_rng(1).uniform(0, 0.005, k)
    q = quatpose.random(k, seed=2)
    p = np.random.default_rng(3).normal(size=(k, 3))
    np.savez(tmp_path / "keys.npz", times=times, q=q.astype(dtype), p=p.astype(dtype))
    return times, q, p


@pytest.mark.parametrize("file_dtype, flag", [(np.float64, ["--dtype", "float32"]), (np.float32, [])])
def test_trajectory_keeps_absolute_timestamps(tmp_path, capsys, file_dtype, flag):
    """float32 rotations, float64 times: t is written in float64 (17 digits in CSV), u computed in float64."""
    times, q, p = _tum_keys(tmp_path, file_dtype)
    clock = np.linspace(times[0], times[-1], 5)
    for out in ("npz", "csv"):
        rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / f"r.{out}", "--steps", 5,
                         "--method", "squad", *flag, "--backend", "numpy")
        assert rc == 0, err
    ref = ip.Trajectory(times - times[0], q, p, method="squad", backend="numpy")(clock - times[0])
    with np.load(tmp_path / "r.npz") as z:
        assert z["t"].dtype == np.float64 and z["q"].dtype == np.float32
        np.testing.assert_array_equal(z["t"], clock)
        np.testing.assert_allclose(z["q"], ref.q, atol=4e-6)
        np.testing.assert_allclose(z["p"], ref.p, atol=4e-6)
    _, data = read_csv_output(tmp_path / "r.csv")
    np.testing.assert_array_equal(data[:, 2], clock)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "listed.npz", "--times",
                     repr(float(clock[1])), repr(float(clock[3])), *flag, "--backend", "numpy")
    assert rc == 0, err
    with np.load(tmp_path / "listed.npz") as z:
        np.testing.assert_array_equal(z["t"], clock[[1, 3]])


@pytest.mark.parametrize("per_trajectory", [False, True])
def test_trajectory_sliced_along_time_equals_one_chunk(tmp_path, capsys, per_trajectory):
    """--chunk smaller than a trajectory's samples: slices of one trajectory, the same bytes as one chunk."""
    times, q, p = _keys(tmp_path, per_trajectory=per_trajectory)
    common = ["trajectory", tmp_path / "keys.npz", "--steps", 9, "--method", "squad", "--positions", "catmull-rom",
              "--angular-velocity", "--matrices", "--backend", "numpy"]
    chunks = {"one": [], "rows": ["--chunk", 18], "slices": ["--chunk", 4], "single": ["--chunk", 1]}
    for out in ("npz", "csv"):
        for name, chunk in chunks.items():
            rc, _, err = run(capsys, *common, "-o", tmp_path / f"{name}.{out}", *chunk)
            assert rc == 0, err
    s = np.linspace(times[..., 0], times[..., -1], 9, axis=-1)
    traj = ip.Trajectory(times, q, p, method="squad", positions="catmull-rom", backend="numpy")
    with np.load(tmp_path / "one.npz") as one:
        np.testing.assert_array_equal(one["t"], s)
        np.testing.assert_allclose(one["q"], traj(s).q, atol=1e-12)
        np.testing.assert_allclose(one["omega"], traj.angular_velocity(s), atol=1e-9)
        for name in ("rows", "slices", "single"):
            with np.load(tmp_path / f"{name}.npz") as other:
                assert other.files == one.files
                for key in one.files:
                    np.testing.assert_array_equal(other[key], one[key])
            assert (tmp_path / f"{name}.csv").read_bytes() == (tmp_path / "one.csv").read_bytes()


def test_trajectory_memory_is_bounded_by_the_chunk(tmp_path):
    """One long trajectory, 1M samples (64 MB of q, p and t): the peak RSS grows by about a chunk (~5 MB at 16,384
    samples), not with the output (as one chunk of the whole length it grew by ~190 MB).  A subprocess, for its
    own peak RSS."""
    k = 50
    np.savez(tmp_path / "keys.npz", times=np.cumsum(np.random.default_rng(0).uniform(0.5, 1.5, k)),
             q=quatpose.random(k, seed=1), p=np.random.default_rng(2).normal(size=(k, 3)))
    script = (
        "import resource, sys\n"
        "from quatpose.cli import main\n"
        "common = ['trajectory', 'keys.npz', '--backend', 'numpy', '--quiet', '--chunk', '16384']\n"
        "assert main(common + ['-o', 'warm.npz', '--steps', '100']) == 0\n"  # every import, every code path
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "assert main(common + ['-o', 'long.npz', '--steps', '1000000']) == 0\n"
        "print(before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    before, after = (int(x) for x in done.stdout.split())  # KiB
    output = os.path.getsize(tmp_path / "long.npz")
    assert output > 60e6
    assert (after - before) * 1024 < output / 4, (before, after, output)
    with np.load(tmp_path / "long.npz") as z:
        t = z["t"]
    assert t.shape == (1_000_000,) and np.all(np.diff(t) > 0)


def test_trajectory_bad_keys(tmp_path, capsys):
    q = quatpose.random((2, 4), seed=1)
    np.savez(tmp_path / "keys.npz", times=np.array([0.0, 1.0, 0.5, 2.0]), q=q)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    assert "strictly increasing" in assert_refused(rc, err, tmp_path, ["keys.npz"])
    q[1, 2] = np.nan
    np.savez(tmp_path / "keys.npz", times=np.arange(4.0), q=q)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    assert "q[1, 2] is non-finite" in assert_refused(rc, err, tmp_path, ["keys.npz"])
    q[1, 2] = 0
    np.savez(tmp_path / "keys.npz", times=np.arange(4.0), q=q, p=np.zeros((2, 4, 3)))
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--steps", 4,
                     "--scalar-first", "--chunk", 1)
    assert "keys.npz: q[1, 2] is zero: [0, 0, 0, 0]" in assert_refused(rc, err, tmp_path, ["keys.npz"])
    p = np.zeros((2, 4, 3))
    p[1, 3, 2] = np.inf
    np.savez(tmp_path / "keys.npz", times=np.arange(4.0), q=quatpose.random((2, 4), seed=1), p=p)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    assert "keys.npz: p[1, 3] is non-finite (NaN or inf): [0, 0, inf]" in assert_refused(rc, err, tmp_path, ["keys.npz"])
    frames = frames_of(quatpose.random((2, 4), seed=1))
    frames[1, 2] *= 1.5
    np.savez(tmp_path / "keys.npz", times=np.arange(4.0), frames=frames)
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    line = assert_refused(rc, err, tmp_path, ["keys.npz"])
    assert "keys.npz: frames[1, 2] is not orthonormal" in line and "--orthonormalize" in line


def test_trajectory_progress_counts_the_samples_once(tmp_path, capsys, monkeypatch):
    """Every chunk is computed once, whatever the members: the bar ends at the summary's count."""
    _keys(tmp_path, per_trajectory=True)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc, out, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "path.npz", "--steps", 5,
                       "--chunk", 3, "--matrices", "--angular-velocity", "--backend", "numpy")
    assert rc == 0, err
    assert " 20/20 samples" in err and " 21/" not in err  # 4 trajectories x 5 samples
    assert "wrote " + str(tmp_path / "path.npz") + " (t, q, p, R, omega): 4 trajectories x 5 samples = 20 poses" in out


def test_trajectory_refusal_names_the_index_and_the_values(tmp_path, capsys):
    """The CLI says what the library knows: which keyframe, which values (no NumPy reprs), which trajectory."""
    times = 1305031040.10 + 0.03 * np.arange(100)
    dup = np.stack([times, times, times])
    dup[2, 78] = dup[2, 77]
    np.savez(tmp_path / "keys_dup.npz", times=dup, q=quatpose.random((3, 100), seed=1))
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys_dup.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    line = assert_refused(rc, err, tmp_path, ["keys_dup.npz"])
    assert line == (f"quatpose: error: keys_dup.npz: `times` must be strictly increasing per trajectory, but "
                    f"times[2, 78] = {float(dup[2, 77])!r} <= times[2, 77] = {float(dup[2, 77])!r} (trajectory 2).")
    np.savez(tmp_path / "keys_nan.npz", times=np.r_[times[:77], np.inf, times[78:]], q=quatpose.random(100, seed=1))
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys_nan.npz", "-o", tmp_path / "o.npz", "--steps", 4)
    line = assert_refused(rc, err, tmp_path, ["keys_dup.npz", "keys_nan.npz"])
    assert line == "quatpose: error: keys_nan.npz: `times` is non-finite (NaN or inf) at index 77: inf."


# --------------------------------------------------------------------------- demo, compare, backends


def _is_png(path):
    data = path.read_bytes()
    return len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"


DEMO_PNGS = ["quatpose_demo_frames.png", "quatpose_demo_metrics.png"]


def test_demo_small(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(capsys, "demo", "--small")
    assert rc == 0, err
    assert "10,000 random pose pairs x 32 steps" in out
    assert "poses/s" in out and "max |dq|" in out and "(+0.0000, -0.7071, +0.0000, +0.7071)" in out
    assert _is_png(tmp_path / "quatpose_demo_frames.png")
    assert _is_png(tmp_path / "quatpose_demo_metrics.png")
    assert sorted(os.listdir(tmp_path)) == DEMO_PNGS


def test_demo_keeps_existing_pictures_unless_force(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out_dir = tmp_path / "pictures"
    out_dir.mkdir()
    (out_dir / "quatpose_demo_metrics.png").write_bytes(b"precious")
    rc, out, err = run(capsys, "demo", "--small", "--backend", "numpy", "--out", out_dir)
    line = assert_refused(rc, err, out_dir, ["quatpose_demo_metrics.png"])
    assert line == f"quatpose: error: output exists: {out_dir / 'quatpose_demo_metrics.png'} (use --force to overwrite)"
    assert out == ""  # refused before the demo ran
    assert (out_dir / "quatpose_demo_metrics.png").read_bytes() == b"precious"
    rc, out, err = run(capsys, "demo", "--small", "--backend", "numpy", "--out", out_dir, "--force")
    assert rc == 0, err
    assert f"Wrote {out_dir / 'quatpose_demo_frames.png'}" in out
    assert sorted(os.listdir(out_dir)) == DEMO_PNGS and all(_is_png(out_dir / name) for name in DEMO_PNGS)


def test_demo_small_from_environment(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("QUATPOSE_DEMO_SMALL", "1")
    rc, out, err = run(capsys, "demo", "--backend", "numpy")
    assert rc == 0, err
    assert "10,000 random pose pairs" in out


def _compare_figures(monkeypatch):
    """The figures ``compare`` saves, drawn (so that their tick labels are formatted), as they are saved."""
    from quatpose.cli import _plots

    figures = []
    save = _plots._save_png

    def keep(fig, canvas_cls, path, force):
        save(fig, canvas_cls, path, force)
        fig.canvas.draw()
        figures.append(fig)

    monkeypatch.setattr(_plots, "_save_png", keep)
    return figures


def _metric_rows(out):
    """The printed table as {method: {column: text}} (columns are at least 3 spaces apart)."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("method "))
    header = lines[start].split("   ")
    columns = [c.strip() for c in header if c.strip()][1:]
    rows = {}
    for line in lines[start + 1:start + 1 + len(ip.METHODS)]:
        method, *cells = [c.strip() for c in line.split("   ") if c.strip()]
        rows[method] = dict(zip(columns, cells))
    return rows


def _axes_titled(fig, words):
    return next(ax for ax in fig.axes if words in ax.get_title())


def test_compare(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    figures = _compare_figures(monkeypatch)
    rc, out, err = run(capsys, "compare", "--backend", "numpy")
    assert rc == 0, err
    for method in ip.METHODS:
        assert method in out
    assert "orthonormality error" in out and _is_png(tmp_path / "quatpose_compare.png")
    # pairs are numbered from 0, as in every message: the lecture's example is pair 0, the one drawn pair 1
    (fig,) = figures
    assert "the lecture's example (pair 0), a general pair (pair 1)" in fig.texts[0].get_text()
    assert _axes_titled(fig, "angular step").get_title().startswith("pair 1 (the general pair): ")
    q0, q1, _, _ = make_pairs(12)
    write_csv(tmp_path / "in.csv", qio.CSV_QUATERNION_COLUMNS, [q0, q1])
    rc, out, err = run(capsys, "compare", "in.csv", "--png", "mine.png", "--limit", 5, "--backend", "numpy")
    assert rc == 0, err
    assert "first 5 of 12" in out and _is_png(tmp_path / "mine.png")


def _camera_pairs(path, n=40):
    """Consecutive frames of a 30 Hz camera panning at 1.733°/s (0.0578° a frame, 0.00385° between 16
    samples) whose heading crosses ±180° after 0.29 s, with a slight wobble of pitch and roll."""
    t = np.arange(n + 1) / 30.0
    angles = np.stack([0.01 * np.sin(2 * np.pi * 0.3 * t), -10 + 0.02 * np.sin(np.pi * t), 179.5 + 1.733 * t], -1)
    q = quatpose.from_euler("xyz", np.deg2rad(angles), backend="numpy")
    write_csv(path, qio.CSV_QUATERNION_COLUMNS, [q[:-1], q[1:]])


def test_compare_on_small_camera_steps(tmp_path, capsys, monkeypatch):
    """The issue's picture: offset-notation axis, every speed label "1", euler-lerp 168° off the geodesic."""
    pytest.importorskip("matplotlib")
    _camera_pairs(tmp_path / "pairs.csv")
    figures = _compare_figures(monkeypatch)
    rc, out, err = run(capsys, "compare", tmp_path / "pairs.csv", "--png", tmp_path / "out.png", "--backend", "numpy")
    assert rc == 0, err
    rows = _metric_rows(out)
    for method in ("slerp", "nlerp", "frame-lerp"):  # on the geodesic to rounding (read 1.1e-10° before)
        assert float(rows[method]["geodesic deviation (deg)"]) < 1e-12, rows[method]
    # the heading's wrap is not the method's: its small steps stay near the geodesic (168° before)
    assert float(rows["euler-lerp"]["geodesic deviation (deg)"]) < 1e-3, rows["euler-lerp"]
    assert float(rows["euler-lerp"]["frame dependence (deg)"]) < 1e-3, rows["euler-lerp"]
    assert rows["nlerp"]["speed max/min"].startswith("1 + "), rows["nlerp"]  # not uniform, though nearly
    (fig,) = figures
    speed = _axes_titled(fig, "speed max/min")
    labels = [t.get_text() for t in speed.texts]
    assert labels == [rows[m]["speed max/min"] for m in ip.METHODS] and "1" not in labels
    steps = _axes_titled(fig, "angular step")
    assert steps.get_title().startswith("pair 0 (line 2) of pairs.csv: ")
    assert steps.yaxis.get_offset_text().get_text() == ""
    shown = [(float(label.get_text()), loc) for label, loc in zip(steps.get_yticklabels(), steps.get_yticks())
             if label.get_text()]
    assert len(shown) >= 3 and all(np.isclose(value, 0.00385, rtol=0.01) for value, _ in shown), shown
    assert all(abs(value - loc) <= 1e-9 * loc for value, loc in shown), shown  # each label is its tick's value


def test_speed_ratio_text_tells_nearly_uniform_from_uniform():
    from quatpose.cli._metrics import SPEED_RATIO, _metric_text

    assert [_metric_text(SPEED_RATIO, v) for v in (1.0, 1 + 5.6e-8, 1.026, 2.4286, 2531.2, np.inf)] == \
        ["1", "1 + 5.6e-08", "1.026", "2.429", "2531", "inf"]
    assert _metric_text("orthonormality error", 2.54e-07) == "2.54e-07"


def test_backends(capsys):
    rc, out, err = run(capsys, "backends")
    assert rc == 0, err
    assert "numpy" in out and "versions:" in out and "warp-lang" in out and "pyopencl" in out
    for name in quatpose.backends():
        assert f"  {name} " in out
    for name in quatpose.backends_unavailable():
        assert f"  {name} " in out


def test_orthonormalize_and_dtype(tmp_path, capsys):
    q0, q1, _, _ = make_pairs(5, seed=12)
    noisy = frames_of(q1) + np.random.default_rng(0).normal(scale=1e-3, size=(5, 3, 3))
    np.savez(tmp_path / "in.npz", frames0=frames_of(q0), frames1=noisy)
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "a.npz", "--backend", "numpy")
    assert "--orthonormalize" in assert_refused(rc, err, tmp_path, ["in.npz"])
    rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "a.npz", "--backend", "numpy",
                     "--orthonormalize", "--dtype", "float32")
    assert rc == 0, err
    with np.load(tmp_path / "a.npz") as z:
        assert z["q"].dtype == np.float32 and z["t"].dtype == np.float64
        # the end pose is the nearest rotation of the noisy frame: within ~1e-3 of q1
        end = z["q"][:, -1].astype(np.float64)
        assert np.max(np.abs(np.abs(np.sum(end * q1, axis=-1)) - 1)) < 1e-4


def test_orthonormalize_names_the_frame_it_cannot_repair(tmp_path, capsys):
    """A frame without a unique nearest rotation: its pair in the whole file, not its index in the chunk."""
    q0, q1, _, _ = make_pairs(7, seed=14)
    f0, f1 = frames_of(q0), frames_of(q1)
    f1[5] = 0.0  # rank 0
    f0[6] = np.diag([1.0, 1.0, -1.0])  # a reflection whose two smallest singular values are equal

    def refusal(chunk):
        np.savez(tmp_path / "in.npz", frames0=f0, frames1=f1)
        rc, _, err = run(capsys, "interpolate", tmp_path / "in.npz", "-o", tmp_path / "a.npz", "--backend", "numpy",
                         "--orthonormalize", "--chunk", chunk)
        return assert_refused(rc, err, tmp_path, ["in.npz"])

    # --chunk counts poses: 16 steps a pair, so 32 is 2 pairs a chunk
    assert "in.npz: frames1 at pair 5 has no unique nearest rotation" in refusal("32")  # chunk 3, row 1
    assert "in.npz: frames1 at pair 5 has no unique nearest rotation" in refusal("112")
    f1[3, 0, 0] = np.nan
    assert "in.npz: frames1 at pair 3 is non-finite (NaN or inf); --orthonormalize cannot repair it" in refusal("32")
    f1[3, 0, 0], f1[5] = 1.0, np.eye(3)
    assert "in.npz: frames0 at pair 6 has no unique nearest rotation" in refusal("64")


def test_trajectory_frames_single(tmp_path, capsys):
    q = quatpose.random(5, seed=13)
    np.savez(tmp_path / "keys.npz", times=np.arange(5.0), frames=frames_of(q))
    rc, _, err = run(capsys, "trajectory", tmp_path / "keys.npz", "-o", tmp_path / "o.npz", "--times", "0.5", "3.25",
                     "--backend", "numpy")
    assert rc == 0, err
    ref = ip.Trajectory(np.arange(5.0), q, backend="numpy")(np.array([0.5, 3.25]))
    with np.load(tmp_path / "o.npz") as z:
        assert z["q"].shape == (1, 2, 4)
        # from_frames gives w >= 0 keyframes; compare rotations sign-blind
        dots = np.abs(np.sum(z["q"] * ref.q, axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-12)
