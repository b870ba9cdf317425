"""The GPU builds, checked without a GPU: every CUDA kernel and the OpenCL program's GPU layout compile.

* Warp: the whole kernel module (every op, both dtypes: every overload the host
  launches) is compiled ahead of time to a cubin for each architecture of
  :data:`CUDA_ARCHS` by Warp's bundled NVRTC (``wp.compile_aot_module``; no
  driver needed), one subprocess per architecture, side by side; each cubin must
  hold exactly the kernel entries of ``quatpose.kernels.warp_kernels.INSTANCES``.
* OpenCL: ``quatpose.cl`` is compiled for the GPU layout (``VW=1``) in float and
  double with the options the host builds it with
  (``quatpose._backends.opencl.program_options``) by clang's ``nvptx64-nvidia-nvcl``
  target to PTX; every ``__kernel`` of the source, one per op of the function
  table, must be an ``.entry`` of it.
* Dr.Jit cannot be checked this way: its CUDA backend only starts with a driver
  and a device, and compiles its PTX through the driver (docs/architecture.md).

Everything is built into a fresh temporary folder, nothing is reused across runs.
A missing tool (Warp without NVRTC for an architecture, no clang with the nvptx
target) skips, and fails under CI, like a missing backend (support._cannot_run);
``bash run.sh test`` installs clang.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from support import _cannot_run
from quatpose._backends import _table
from quatpose._backends import opencl as ob

CUDA_ARCHS = (75, 80, 90)
"""sm_75 (Turing), sm_80 (A100), sm_90 (H100)."""

BUILD_TIMEOUT_S = 300

# Compiles the Warp module for one architecture; prints the entry name of every instance the host launches.
_WARP_AOT = textwrap.dedent("""
    import json, sys
    import warp as wp
    wp.config.log_level = wp.LOG_WARNING
    from quatpose.kernels import warp_kernels as K
    arch, folder = int(sys.argv[1]), sys.argv[2]
    (path,) = wp.compile_aot_module(K, arch=[arch], module_dir=folder, use_ptx=False)
    # Warp names the CUDA entry of a kernel after its mangled name (key and hash)
    entries = {f"{op}/{scalar.__name__}": f"{kernel.get_mangled_name()}_cuda_kernel_forward"
               for (op, scalar), kernel in K.INSTANCES.items()}
    print(json.dumps({"path": str(path), "entries": entries}))
""")


@pytest.fixture(scope="module")
def warp_builds(tmp_path_factory):
    """arch -> (completed process, its JSON report or None): the architectures compile in parallel."""
    wp = pytest.importorskip("warp")
    supported = set(wp.get_cuda_supported_archs())
    missing = [a for a in CUDA_ARCHS if a not in supported]
    if missing:
        _cannot_run(f"Warp {wp.config.version} cannot compile CUDA for sm_{missing[0]} here (its NVRTC targets: "
                    f"{sorted(supported) or 'none, a build without CUDA'}); install the Linux x86-64 or aarch64 "
                    "wheel of warp-lang")
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    running = {}
    for arch in CUDA_ARCHS:
        folder = tmp_path_factory.mktemp(f"warp-sm{arch}")
        running[arch] = subprocess.Popen([sys.executable, "-c", _WARP_AOT, str(arch), str(folder)], env=env,
                                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = {}
    for arch, proc in running.items():
        try:
            out, err = proc.communicate(timeout=BUILD_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            err += f"\n(killed after {BUILD_TIMEOUT_S} s)"
        report = json.loads(out.strip().splitlines()[-1]) if proc.returncode == 0 and out.strip() else None
        done[arch] = (proc.returncode, err, report)
    return done


def test_warp_instances_cover_every_op_and_dtype():
    import warp as wp

    from quatpose.kernels import warp_kernels as K

    assert set(K.INSTANCES) == {(op, scalar) for op in _table.OPS for scalar in (wp.float32, wp.float64)}


def _cubin_entries(data: bytes) -> set[str]:
    """Names of the kernel entries in a cubin's string table (NUL-delimited)."""
    return {m.decode() for m in re.findall(rb"(?<=\0)([A-Za-z_]\w*_cuda_kernel_forward)(?=\0)", data)}


@pytest.mark.parametrize("arch", CUDA_ARCHS, ids=[f"sm_{a}" for a in CUDA_ARCHS])
def test_warp_kernels_compile_for_cuda(warp_builds, arch):
    rc, err, report = warp_builds[arch]
    assert rc == 0 and report is not None, f"Warp's AOT build for sm_{arch} failed (exit status {rc}):\n{err[-4000:]}"
    with open(report["path"], "rb") as f:
        data = f.read()
    assert data[:4] == b"\x7fELF" and int.from_bytes(data[18:20], "little") == 190, "not a CUDA ELF (EM_CUDA)"
    expected = set(report["entries"].values())
    assert len(expected) == len(report["entries"]), "two instances share a kernel entry"
    found = _cubin_entries(data)
    missing = sorted(k for k, name in report["entries"].items() if name not in found)
    assert not missing, f"sm_{arch} cubin lacks the kernels of {missing}"
    assert found == expected, f"sm_{arch} cubin has kernels the host never launches: {sorted(found - expected)}"


# ----------------------------------------------------------------------------------- OpenCL through clang


def _clang_version(path: str) -> tuple[int, ...]:
    m = re.search(r"clang-(\d+)$", path)
    return (int(m.group(1)),) if m else (0,)


def _nvptx_clang() -> str | None:
    """The newest clang on PATH (``clang-N`` or ``clang``) with the nvptx64 target."""
    names = set()
    for folder in os.environ.get("PATH", "").split(os.pathsep):
        if os.path.isdir(folder):
            names.update(n for n in os.listdir(folder) if re.fullmatch(r"clang(-\d+)?", n))
    for name in sorted(names, key=_clang_version, reverse=True):
        path = shutil.which(name)
        if path is None:
            continue
        try:
            targets = subprocess.run([path, "-print-targets"], capture_output=True, text=True, timeout=60).stdout
        except (OSError, subprocess.SubprocessError):
            continue
        if re.search(r"^\s*nvptx64\b", targets, re.MULTILINE):
            return path
    return None


@pytest.fixture(scope="module")
def clang():
    path = _nvptx_clang()
    if path is None:
        _cannot_run("no clang with the nvptx64 target on PATH: install clang-15 (apt-get install clang-15; "
                    "`bash run.sh test` does)")
    return path


def _source_kernels() -> list[str]:
    return re.findall(r"__kernel\s+void\s+(\w+)\s*\(", ob.kernel_source())


def test_opencl_kernels_are_the_table():
    """The program's kernels are qp_<op> for every op: the names the host launches."""
    assert sorted(_source_kernels()) == sorted(f"qp_{op}" for op in _table.OPS)


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["float", "double"])
def test_opencl_gpu_layout_compiles_to_ptx(clang, dtype, tmp_path):
    options = ob.program_options(dtype, 1, correctly_rounded_divide_sqrt=True)  # as for an NVIDIA GPU
    ptx = tmp_path / "quatpose.ptx"
    command = [clang, "-x", "cl", "-cl-std=CL1.2", "-target", "nvptx64-nvidia-nvcl", *options, "-I", ob.kernel_dir(),
               "-Xclang", "-finclude-default-header", "-S", "-o", str(ptx), os.path.join(ob.kernel_dir(), "quatpose.cl")]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert proc.returncode == 0, f"{' '.join(command)} failed:\n{proc.stderr[-4000:]}"
    text = ptx.read_text()
    entries = set(re.findall(r"^\.entry\s+(\w+)\(", text, re.MULTILINE))
    kernels = set(_source_kernels())
    assert entries == kernels, (f"the PTX lacks {sorted(kernels - entries)}, has {sorted(entries - kernels)} "
                                f"({' '.join(command)})")
    assert re.search(r"^\.address_size 64$", text, re.MULTILINE)
