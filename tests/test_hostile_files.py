"""Hostile and corrupted input files, case by case (issue 15): the library's readers raise InputError
naming the file and what is wrong (never OSError or another type), the command exits 2 with one line.

``tests/test_mutations.py`` throws thousands of random mutations at the same readers; the cases here are
the ones worth naming, each built exactly.  The helpers that build archives are shared with it.
"""
from __future__ import annotations

import io
import os
import re
import resource
import struct
import subprocess
import sys
import types
import warnings
import zipfile

import numpy as np
import pytest

import quatpose
from quatpose import io as qio
from quatpose.cli import main
from quatpose.io import InputError


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, array, allow_pickle=False)
    return buf.getvalue()


def _npy_parts(payload: bytes) -> tuple[dict, bytes]:
    """The header fields and the data bytes of a .npy written by NumPy."""
    fp = io.BytesIO(payload)
    version = np.lib.format.read_magic(fp)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read(fp)
    return {"shape": shape, "fortran_order": fortran, "descr": np.lib.format.dtype_to_descr(dtype)}, payload[fp.tell():]


def _raw_npy(text: str, data: bytes, version=(1, 0), length: int | None = None) -> bytes:
    """A .npy with header ``text`` as given (padded like NumPy's), its length field ``length`` if given."""
    size_format = "<H" if version[0] == 1 else "<I"
    body = text.encode("utf-8" if version[0] >= 3 else "latin1")
    prefix = 8 + struct.calcsize(size_format)
    body += b" " * (-(prefix + len(body) + 1) % 64) + b"\n"
    return (b"\x93NUMPY" + bytes(version) + struct.pack(size_format, len(body) if length is None else length)
            + body + data)


def _zip(entries, zip64=False) -> bytes:
    """An archive of ``entries`` [(name, bytes, method)], CRCs and sizes correct, duplicates allowed."""
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about duplicate names, which are the point
        with zipfile.ZipFile(buf, "w") as zf:
            for name, payload, method in entries:
                info = zipfile.ZipInfo(name, date_time=(2026, 12, 17, 0, 0, 0))
                info.compress_type = method
                with zf.open(info, "w", force_zip64=zip64) as f:
                    f.write(payload)
    return buf.getvalue()


def _arrays(n=20, seed=0):
    q0, q1 = quatpose.random(n, seed=seed), quatpose.random(n, seed=seed + 1)
    rng = np.random.default_rng(seed)
    return {"q0": q0, "q1": q1, "p0": rng.normal(size=(n, 3)), "p1": rng.normal(size=(n, 3))}


def _entries(arrays, method=zipfile.ZIP_STORED, **replace):
    """Zip entries of ``arrays``, with the raw .npy bytes of ``replace`` (key -> bytes) instead."""
    return [(f"{k}.npy", replace.get(k, _npy(a)), method) for k, a in arrays.items()]


def _read(path):
    """Everything the library's pair reader yields, concatenated (InputError is what may come out)."""
    src = qio.open_pairs(path)
    chunks = list(src.chunks(7))
    return {"q0": np.concatenate([c.r0 for c in chunks]), "q1": np.concatenate([c.r1 for c in chunks]),
            "p0": np.concatenate([c.p0 for c in chunks]), "p1": np.concatenate([c.p1 for c in chunks])}


def _refused(path) -> str:
    with pytest.raises(InputError) as info:
        _read(path)
    message = str(info.value)
    assert os.path.basename(path) in message and "\n" not in message
    return message


METHODS = pytest.mark.parametrize("method", [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED], ids=["stored", "deflated"])


# --------------------------------------------------------------------------- .npy headers


@METHODS
def test_a_header_holding_code_is_a_bad_header_and_nothing_runs(tmp_path, method, capsys):
    """Used to exit 1 with `TokenError: ('EOF in multi-line statement', (2, 0))` (NumPy's header filter)."""
    arrays = _arrays()
    marker = tmp_path / "PWNED"
    code = (f"{{'descr': __import__('os').system('touch {marker}'), 'fortran_order': False, 'shape': (20, 4), }}")
    path = tmp_path / "in.npz"
    path.write_bytes(_zip(_entries(arrays, method, q0=_raw_npy(code, _npy_parts(_npy(arrays["q0"]))[1]))))
    assert "in.npz: bad .npy header in member 'q0.npy': unexpected \"__import__" in _refused(path)
    assert main(["interpolate", str(path), "-o", str(tmp_path / "out.npz"), "--backend", "numpy"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quatpose: error: in.npz: bad .npy header in member 'q0.npy'") and err.count("\n") == 1
    assert sorted(os.listdir(tmp_path)) == ["in.npz"]


BAD_HEADERS = {
    "negative shape": ("{'descr': '<f8', 'fortran_order': False, 'shape': (-20, 4), }",
                       "'shape' (-20, 4) has a negative dimension"),
    "10^12 rows": ("{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000, 4), }",
                   "member 'q0.npy': its .npy header says (1000000000000, 4) float64 (29.1 TiB of data), "
                   "the zip directory 640 bytes"),
    "shape overflowing int64": ("{'descr': '<f8', 'fortran_order': False, 'shape': (2**64, 4), }", "unexpected '**64"),
    "2^64 + 20 rows": (f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({2 ** 64 + 20}, 4), }}",
                       f"its .npy header says ({2 ** 64 + 20}, 4)"),
    "a list for the shape": ("{'descr': '<f8', 'fortran_order': False, 'shape': [20, 4], }",
                             "'shape' must be a tuple of integers, got [20, 4]"),
    "a missing key": ("{'descr': '<f8', 'shape': (20, 4), }",
                      "expected a dict of 'descr', 'fortran_order' and 'shape', got ['descr', 'shape']"),
    "an extra key": ("{'descr': '<f8', 'fortran_order': False, 'shape': (20, 4), 'x': 1}", "got ['descr', 'fortran"),
    "a key twice": ("{'descr': '<f8', 'fortran_order': False, 'shape': (20, 4), 'descr': '|O'}",
                    "the dict's keys must be distinct strings"),
    "not a dtype": ("{'descr': 'garbage', 'fortran_order': False, 'shape': (20, 4), }",
                    "'descr' 'garbage' is not a NumPy type string such as '<f8'"),
    "a structured dtype": ("{'descr': [('a', '<f8'), ('b', '<f8')], 'fortran_order': False, 'shape': (20, 2), }",
                           "member 'q0.npy' has a structured dtype (named fields)"),
    "complex numbers": ("{'descr': '<c16', 'fortran_order': False, 'shape': (20, 2), }",
                        "member 'q0.npy' has dtype complex128; expected real numbers"),
    "Python objects": ("{'descr': '|O', 'fortran_order': False, 'shape': (20, 4), }", "pickled array"),
    "nested too deep": ("{'descr': '<f8', 'fortran_order': False, 'shape': " + "(" * 30 + "1" + ",)" * 30 + "}",
                        "nested more than 8 deep"),
    "unterminated": ("{'descr': '<f8', 'fortran_order': False, 'shape': (20, 4", "the header ends where"),
    "not a dict": ("[1, 2, 3]", "expected a dict of 'descr', 'fortran_order' and 'shape', got list"),
}


@pytest.mark.parametrize("case", list(BAD_HEADERS))
@METHODS
def test_bad_npy_headers_name_the_member_and_the_problem(tmp_path, case, method):
    text, words = BAD_HEADERS[case]
    arrays = _arrays()
    path = tmp_path / "in.npz"
    path.write_bytes(_zip(_entries(arrays, method, q0=_raw_npy(text, _npy_parts(_npy(arrays["q0"]))[1]))))
    message = _refused(path)
    assert words in message, message


@pytest.mark.parametrize("version, length, words", [
    ((9, 9), None, "unsupported .npy format version 9.9"),
    ((3, 0), None, "a Python 2 integer 20L at character 51 (only format versions 1.0 and 2.0)"),
    ((1, 0), 0xFFFF, "it claims 65,535 bytes, more than the 10,000 a .npy header may have"),
    ((2, 0), 5000, "the member ends inside the header"),
])
def test_bad_npy_preambles(tmp_path, version, length, words):
    arrays = _arrays()
    text = "{'descr': '<f8', 'fortran_order': False, 'shape': (20L, 4), }"
    path = tmp_path / "in.npz"
    path.write_bytes(_zip(_entries(arrays, q1=_raw_npy(text, b"", version, length))))
    assert f"bad .npy header in member 'q1.npy': {words}" in _refused(path)


@METHODS
def test_headers_numpy_accepts_are_read(tmp_path, method):
    """Python 2's `20L`, format versions 2.0 and 3.0 (UTF-8), double quotes, no trailing comma."""
    arrays = _arrays()
    data = {k: _npy_parts(_npy(a))[1] for k, a in arrays.items()}
    replace = {"q0": _raw_npy("{'descr': '<f8', 'fortran_order': False, 'shape': (20L, 4L), }", data["q0"]),
               "q1": _raw_npy('{"descr": "<f8", "fortran_order": False, "shape": (20, 4)}', data["q1"], (2, 0)),
               "p0": _raw_npy("{'shape': (20, 3), 'fortran_order': False, 'descr': '<f8'}", data["p0"], (3, 0))}
    path = tmp_path / "in.npz"
    path.write_bytes(_zip(_entries(arrays, method, **replace)))
    for key, got in _read(path).items():
        np.testing.assert_array_equal(got, arrays[key])


# --------------------------------------------------------------------------- zip structure


def _end_record(data: bytes) -> int:
    return data.rfind(b"PK\x05\x06")


def test_a_directory_offset_past_its_place_is_an_input_error(tmp_path, capsys):
    """The issue's 27 of 60: zipfile shifts the entry offsets negative, the reader's seek raised
    `OSError: [Errno 22] Invalid argument` (exit 1)."""
    np.savez(tmp_path / "in.npz", **_arrays())
    data = bytearray((tmp_path / "in.npz").read_bytes())
    end = _end_record(data)
    offset = struct.unpack_from("<I", data, end + 16)[0]
    struct.pack_into("<I", data, end + 16, offset + 100)
    (tmp_path / "in.npz").write_bytes(bytes(data))
    assert "in.npz: member 'q0.npy': its entry offset -100 is outside the archive" in _refused(tmp_path / "in.npz")
    assert main(["interpolate", str(tmp_path / "in.npz"), "-o", str(tmp_path / "o.npz"), "--backend", "numpy"]) == 2
    assert "outside the archive" in capsys.readouterr().err


@pytest.mark.parametrize("field, offset, value, words", [
    ("compressed size", 20, 0xFFFFFF, "is truncated: its 16,777,215 bytes run past the archive's entries"),
    ("size", 24, 0xFFFFFF, "is corrupted: stored, yet the zip directory gives it"),
    ("method", 10, 12, "uses zip compression method 12; quatpose reads stored and deflated members"),
    ("flags", 8, 1, "is encrypted"),
    ("flags", 8, 0x20, "holds patch data for another file (zip flag bit 5), not an array"),
])
def test_lying_directory_fields(tmp_path, field, offset, value, words):
    np.savez(tmp_path / "in.npz", **_arrays())
    data = bytearray((tmp_path / "in.npz").read_bytes())
    first = data.find(b"PK\x01\x02")
    struct.pack_into("<I" if offset in (20, 24) else "<H", data, first + offset, value)
    (tmp_path / "in.npz").write_bytes(bytes(data))
    assert words in _refused(tmp_path / "in.npz")


def test_an_entry_header_naming_another_member(tmp_path):
    np.savez(tmp_path / "in.npz", **_arrays())
    data = bytearray((tmp_path / "in.npz").read_bytes())
    data[data.find(b"PK\x01\x02") + 46 + 1] = ord("9")  # the directory says q9.npy
    (tmp_path / "in.npz").write_bytes(bytes(data))
    assert "in.npz: member 'q9.npy': its entry header names 'q0.npy'" in _refused(tmp_path / "in.npz")


def test_deflated_size_beyond_what_deflate_can_expand(tmp_path):
    np.savez_compressed(tmp_path / "in.npz", **_arrays())
    data = bytearray((tmp_path / "in.npz").read_bytes())
    struct.pack_into("<I", data, data.find(b"PK\x01\x02") + 24, 0xFFFFFFF0)
    (tmp_path / "in.npz").write_bytes(bytes(data))
    assert "claims 4 GiB of data from" in _refused(tmp_path / "in.npz")


def test_duplicated_entries_are_refused(tmp_path):
    arrays = _arrays()
    entries = _entries(arrays)
    entries.append(("q1.npy", _npy(-arrays["q1"]), zipfile.ZIP_DEFLATED))
    (tmp_path / "in.npz").write_bytes(_zip(entries))
    assert "in.npz holds the member 'q1.npy' twice" in _refused(tmp_path / "in.npz")


def test_overlapping_entries_are_refused(tmp_path):
    """A directory entry whose local header lies inside another entry's data (a zip bomb's trick)."""
    arrays = _arrays()
    archive = _zip([("q1.npy", _npy(arrays["q1"]), zipfile.ZIP_STORED)])
    with zipfile.ZipFile(io.BytesIO(archive)) as zf:
        twin = zf.getinfo("q1.npy")
    inner = archive[:archive.find(b"PK\x01\x02")]  # q1's local header and data
    carrier = _npy(np.frombuffer(inner, dtype=np.uint8))
    path = tmp_path / "in.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("q0.npy", carrier)
        outer = zf.getinfo("q0.npy")
        twin.header_offset = outer.header_offset + 30 + len("q0.npy") + len(carrier) - len(inner)
        zf.filelist.append(twin)  # written into the directory when the archive closes
    assert "in.npz: members 'q0.npy' and 'q1.npy' overlap in the file" in _refused(path)


def test_archive_variants_zip_readers_accept_are_read(tmp_path):
    """Data before the archive, zip64 entries, stored and deflated members mixed, a folder entry."""
    arrays = _arrays()
    entries = _entries(arrays)
    entries[1] = (entries[1][0], entries[1][1], zipfile.ZIP_DEFLATED)
    entries.insert(2, ("folder/", b"", zipfile.ZIP_STORED))
    path = tmp_path / "in.npz"
    path.write_bytes(b"#!/bin/sh\nexit 0\n" + _zip(entries, zip64=True))
    for key, got in _read(path).items():
        np.testing.assert_array_equal(got, arrays[key])


# --------------------------------------------------------------------------- data


@METHODS
def test_fortran_order_members_are_checked_by_crc(tmp_path, method):
    """Stored Fortran-order members are read strided from the map; their CRC-32 still covers every byte."""
    arrays = {k: np.asfortranarray(a) for k, a in _arrays().items()}
    path = tmp_path / "in.npz"
    path.write_bytes(_zip(_entries(arrays, method)))
    for key, got in _read(path).items():
        np.testing.assert_array_equal(got, arrays[key])
    data = bytearray(path.read_bytes())
    if method == zipfile.ZIP_STORED:  # a number of q1 changed, the directory's CRC kept
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("q1.npy")
        data[info.header_offset + 30 + len("q1.npy") + info.file_size - 8] ^= 0x01
        path.write_bytes(bytes(data))
        assert "member 'q1.npy' is corrupted: its CRC-32 does not match the zip directory" in _refused(path)


def test_a_deflate_stream_that_ends_early(tmp_path):
    """The directory's sizes agree with the header, but the deflated data holds less."""
    arrays = _arrays()
    whole = _npy(arrays["q0"])
    data = bytearray(_zip(_entries(arrays, zipfile.ZIP_DEFLATED, q0=whole[:-64])))
    struct.pack_into("<I", data, data.find(b"PK\x01\x02") + 24, len(whole))
    (tmp_path / "in.npz").write_bytes(bytes(data))
    assert "in.npz: member 'q0.npy' is corrupted: its deflate stream ends inside its data" in _refused(
        tmp_path / "in.npz")


def test_file_changed_under_the_reader_is_an_input_error(tmp_path):
    """Shortened after it was opened: the stored member's map cannot be made (was: numpy's ValueError text)."""
    np.savez(tmp_path / "in.npz", **_arrays())
    src = qio.open_pairs(tmp_path / "in.npz")
    with open(tmp_path / "in.npz", "r+b") as f:
        f.truncate(200)
    with pytest.raises(InputError, match="in.npz: member 'q0.npy' cannot be read"):
        list(src.chunks(7))


@pytest.mark.parametrize("case", ["signaling NaN", "beyond float32"])
def test_casting_the_numbers_warns_nothing(tmp_path, capsys, case):
    """A signaling NaN read as float64, or 1e300 computed in float32, used to add NumPy's
    `RuntimeWarning: invalid value encountered in cast` to stderr before the error line."""
    arrays = _arrays()
    extra = []
    if case == "signaling NaN":
        p0 = arrays["p0"].astype(">f4")
        p0[2, 1] = np.array([0x7FA00000], dtype=">u4").view(">f4")[0]
        arrays["p0"], words = p0, "in.npz: p0 at pair 2 is non-finite (NaN or inf): ["
    else:
        arrays["q1"][3, 0], extra, words = 1e300, ["--dtype", "float32"], "in.npz: q1 at pair 3 is non-finite"
    np.savez(tmp_path / "in.npz", **arrays)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in qio.open_pairs(tmp_path / "in.npz").chunks(7, np.float32 if extra else None):
            pass
        rc = main(["interpolate", str(tmp_path / "in.npz"), "-o", str(tmp_path / "o.npz"), "--backend", "numpy", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"quatpose: error: {words}") and err.count("\n") == 1, err


# --------------------------------------------------------------------------- requests too large for the machine


def _request(tmp_path, command, out_name, *extra):
    if command == "interpolate":
        np.savez(tmp_path / "in.npz", **_arrays())
    else:
        np.savez(tmp_path / "in.npz", times=np.arange(6.0), q=quatpose.random((3, 6), seed=1))
    return main([command, str(tmp_path / "in.npz"), "-o", str(tmp_path / out_name), "--backend", "numpy", *extra])


@pytest.mark.parametrize("command, steps, out_name, free, size", [
    # 20 pairs x 1e5 steps x (q + p) + t, float64; while written, q (the largest member) twice
    ("interpolate", "100000", "out.npz", 20, "108 MiB and needs 169 MiB while it is written"),
    ("interpolate", "100000", "out.npz", 150, "108 MiB and needs 169 MiB while it is written"),
    ("interpolate", "100000", "out.csv", 20, "38.1 MiB"),  # 2 characters for each of 7 values + pair, step, t
    ("trajectory", "1000000", "out.npz", 20, "99.2 MiB and needs 191 MiB while it is written"),  # q + t, q twice
])
def test_an_output_larger_than_the_free_disk_is_refused_up_front(tmp_path, capsys, monkeypatch, command, steps,
                                                                  out_name, free, size):
    """`--steps 1000000000000` used to exit 1 with `MemoryError: Unable to allocate 7.28 TiB`; an .npz
    that fits only without its temporary members used to run into a full disk."""
    monkeypatch.setattr(qio.shutil, "disk_usage", lambda folder: types.SimpleNamespace(free=free << 20))
    assert _request(tmp_path, command, out_name, "--steps", steps) == 2
    err = capsys.readouterr().err.strip()
    what = "20 pairs x 100,000 steps" if command == "interpolate" else "3 trajectories x 1,000,000 samples"
    assert err == (f"quatpose: error: {what} would make {out_name} at least {size}, more than the {free} MiB free "
                   f"in {tmp_path}")
    assert sorted(os.listdir(tmp_path)) == ["in.npz"]


@pytest.mark.parametrize("command, what, size", [
    ("interpolate", "20 pairs x 1,000,000 steps", "61 MiB"),  # a chunk of 10^6 poses: q + p, and their float64 t
    ("trajectory", "3 trajectories x 1,000,000 samples", "38.1 MiB"),  # a chunk of 10^6 samples: q, float64 t
])
def test_a_chunk_larger_than_the_memory_is_refused_up_front(tmp_path, capsys, monkeypatch, command, what, size):
    monkeypatch.setattr(qio, "_available_memory", lambda: 10 << 20)
    assert _request(tmp_path, command, "out.npz", "--steps", "1000000", "--chunk", "1000000") == 2
    err = capsys.readouterr().err.strip()
    assert err == f"quatpose: error: {what} needs {size} in memory at once, more than the 10 MiB available"
    assert sorted(os.listdir(tmp_path)) == ["in.npz"]


def test_requests_that_fit_are_not_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(qio, "_available_memory", lambda: 64 << 20)
    monkeypatch.setattr(qio.shutil, "disk_usage", lambda folder: types.SimpleNamespace(free=64 << 20))
    assert _request(tmp_path, "interpolate", "out.npz", "--steps", "1000") == 0, capsys.readouterr().err


def test_available_memory_is_known_here():
    """Linux says how much memory is available, so the check above has something to compare with."""
    available = qio._available_memory()
    assert available is not None and 0 < available < 1 << 50


def test_available_memory_follows_an_address_space_limit(monkeypatch):
    """Under `ulimit -v` the kernel's MemAvailable overstates what this process can get."""
    import resource

    with open("/proc/self/status") as f:
        used = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmSize:"))
    monkeypatch.setattr(resource, "getrlimit", lambda which: (used + (100 << 20), resource.RLIM_INFINITY))
    assert 90 << 20 < qio._available_memory() <= 100 << 20


# --------------------------------------------------------------------------- the real command


def _command(args, folder) -> subprocess.CompletedProcess:
    """The command in a process of its own, under a 2 GiB address-space limit: real exit codes."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    return subprocess.run([sys.executable, "-m", "quatpose.cli", *map(str, args)], cwd=folder, capture_output=True,
                          text=True, timeout=60, preexec_fn=limit)


REAL_CASES = {
    "code in a header": ("q0", "{'descr': __import__('os').system('touch PWNED'), 'fortran_order': False, "
                               "'shape': (20, 4), }", "bad .npy header in member 'q0.npy'"),
    "10^12 rows claimed": ("q1", "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000, 4), }",
                           "member 'q1.npy': its .npy header says (1000000000000, 4)"),
    "negative shape": ("p0", "{'descr': '<f8', 'fortran_order': False, 'shape': (-20, 3), }",
                       "bad .npy header in member 'p0.npy': 'shape' (-20, 3) has a negative dimension"),
}


@pytest.mark.parametrize("case", list(REAL_CASES))
def test_hostile_headers_through_the_real_command(tmp_path, case):
    key, text, words = REAL_CASES[case]
    arrays = _arrays()
    (tmp_path / "in.npz").write_bytes(_zip(_entries(arrays, **{key: _raw_npy(text, _npy_parts(_npy(arrays[key]))[1])})))
    done = _command(["interpolate", "in.npz", "-o", "out.npz", "--backend", "numpy"], tmp_path)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and words in done.stderr, done.stderr
    assert sorted(os.listdir(tmp_path)) == ["in.npz"]


@pytest.mark.parametrize("command", ["interpolate", "trajectory"])
def test_the_issues_trillion_steps_through_the_real_command(tmp_path, command):
    """`--steps 1000000000000`: exit 2 saying how large, instead of a MemoryError (exit 1)."""
    if command == "interpolate":
        np.savez(tmp_path / "in.npz", **_arrays())
    else:
        np.savez(tmp_path / "in.npz", times=np.arange(6.0), q=quatpose.random((3, 6), seed=1))
    done = _command([command, "in.npz", "-o", "out.npz", "--steps", "1000000000000", "--backend", "numpy"], tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    size = r"[\d.]+ [TP]iB"
    assert len(lines) == 1 and re.search(f"would make out.npz at least {size} and needs {size} while it is written, "
                                         "more than", lines[0]), lines
    assert sorted(os.listdir(tmp_path)) == ["in.npz"]
