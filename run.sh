#!/usr/bin/env bash
# One entry point that sets everything up on a fresh Debian/Ubuntu machine, then runs:
#   bash run.sh demo [ARGS]   the main job on embedded data (quatpose demo)
#   bash run.sh test [ARGS]   the whole test suite (pytest)
#   bash run.sh bench [ARGS]  the benchmark harness
#   bash run.sh versions      what the tests run with (CI prints it before the tests)
#   bash run.sh gpu [ARGS]    on a machine with an NVIDIA GPU: the conformance suites on the CUDA
#                             devices of Warp, Dr.Jit and OpenCL, then `bench --gpu` [with ARGS]
#                             into bench/results/gpu-<GPU>.{json,md,png} (see bench/README.md)
# Set-up: Debian's PoCL (the OpenCL driver for the CPU) and libLLVM (Dr.Jit's CPU backend) when
# missing and we are root, for `test` a clang with the nvptx target (tests/test_gpu_builds.py), then
# a virtual environment in .venv with the package and its test extras.
set -euo pipefail
cd "$(dirname "$0")"
VENV="${QUATPOSE_VENV:-.venv}"

say() { printf 'run.sh: %s\n' "$*" >&2; }

have_pocl() { ls /etc/OpenCL/vendors/*pocl*.icd >/dev/null 2>&1; }
have_libllvm() { compgen -G '/usr/lib/*/libLLVM*.so*' >/dev/null || compgen -G '/usr/lib/libLLVM*.so*' >/dev/null; }
have_venv_module() { python3 -c 'import ensurepip, venv' >/dev/null 2>&1; }
have_nvptx_clang() {
  local c
  for c in $(compgen -c clang | grep -E '^clang(-[0-9]+)?$' | sort -u); do
    "$c" -print-targets 2>/dev/null | grep -w nvptx64 >/dev/null && return 0
  done
  return 1
}

# install_system_packages COMMAND: what COMMAND needs and is missing (only `test` needs clang)
install_system_packages() {
  local wanted=()
  have_pocl || wanted+=(pocl-opencl-icd)
  have_venv_module || wanted+=(python3-venv)
  local need_llvm=0 need_clang=0
  have_libllvm || need_llvm=1
  [ "$1" = test ] && ! have_nvptx_clang && need_clang=1
  [ ${#wanted[@]} -eq 0 ] && [ $need_llvm -eq 0 ] && [ $need_clang -eq 0 ] && return 0
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      sudo="sudo -n"
    else
      say "not root: cannot install ${wanted[*]:-libLLVM or clang}; OpenCL on the CPU (pocl-opencl-icd), Dr.Jit's LLVM backend (libllvmNN) or the nvptx build tests (clang-15) may be unavailable, the rest works."
      return 0
    fi
  fi
  if ! command -v apt-get >/dev/null 2>&1; then
    say "no apt-get: install ${wanted[*]:-libLLVM or clang} with your package manager for OpenCL on the CPU / Dr.Jit LLVM / the nvptx build tests."
    return 0
  fi
  $sudo apt-get update -qq
  if [ $need_llvm -eq 1 ]; then
    # Dr.Jit loads any libLLVM shared library; take the newest this release ships.
    local llvm
    llvm=$(apt-cache search --names-only '^libllvm[0-9]+$' | awk '{print $1}' | sort -V | tail -n 1)
    [ -n "$llvm" ] && wanted+=("$llvm")
  fi
  if [ $need_clang -eq 1 ]; then
    # Every Debian clang has the nvptx target; clang-15 shares libllvm15 with Debian 12's PoCL.
    local clang=clang-15
    apt-cache policy clang-15 2>/dev/null | grep 'Candidate: [0-9]' >/dev/null ||
      clang=$(apt-cache search --names-only '^clang-[0-9]+$' | awk '{print $1}' | sort -V | tail -n 1)
    [ -n "$clang" ] && wanted+=("$clang")
  fi
  say "installing system packages: ${wanted[*]}"
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${wanted[@]}" >/dev/null
}

ensure_venv() {
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating virtual environment $VENV"
    python3 -m venv "$VENV"
  fi
  # Reinstall only when the package metadata or this script changed since the last install.
  local stamp="$VENV/.quatpose-installed"
  if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ run.sh -nt "$stamp" ]; then
    say "installing quatpose and its test, plot and bench extras into $VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
    "$VENV/bin/python" -m pip install -q -e ".[test,plot,bench]"
    touch "$stamp"
  fi
}

# ---- bash run.sh gpu: everything within GPU_BUDGET_S seconds of the start (set-up included)
GPU_BUDGET_S=480
GPU_TEST_LIMIT_S=200
GPU_BENCH_OPS=slerp,slerp_grid,multiply,rotate,to_matrix

as_root() {
  if [ "$(id -u)" -eq 0 ]; then "$@"
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo -n "$@"
  else return 1
  fi
}

require_nvidia_gpu() {
  if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
    say "no NVIDIA GPU here: 'nvidia-smi -L' lists none (or nvidia-smi is missing); 'run.sh gpu' needs a GPU and its driver"
    exit 1
  fi
  nvidia-smi -L >&2
}

# NVIDIA's OpenCL driver, libnvidia-opencl.so.1, comes with the GPU driver (in a container with
# NVIDIA_DRIVER_CAPABILITIES including compute), but containers often lack its ICD file, through
# which every OpenCL loader (pyopencl's included) finds it.
register_nvidia_opencl() {
  grep -qs libnvidia-opencl /etc/OpenCL/vendors/*.icd && return 0
  if ! ldconfig -p 2>/dev/null | grep 'libnvidia-opencl\.so\.1' >/dev/null; then
    say "NVIDIA's OpenCL driver (libnvidia-opencl.so.1) is missing, so the opencl:nvidia cases will fail: install the driver's OpenCL part (Debian: nvidia-opencl-icd; containers: NVIDIA_DRIVER_CAPABILITIES=compute,utility)"
    return 0
  fi
  if as_root sh -c 'mkdir -p /etc/OpenCL/vendors && echo libnvidia-opencl.so.1 > /etc/OpenCL/vendors/nvidia.icd'; then
    say "registered NVIDIA's OpenCL driver: /etc/OpenCL/vendors/nvidia.icd"
  else
    say "not root: cannot write /etc/OpenCL/vendors/nvidia.icd (one line: libnvidia-opencl.so.1), so the opencl:nvidia cases will fail"
  fi
}

# The conformance and contract suites on the CUDA devices, then the GPU benchmark (run even when a test failed:
# its numbers are wanted either way); each failure is said, and makes the exit status 1.
run_gpu() {
  local status=0 rc=0
  say "conformance and contract suites on warp:cuda, drjit:cuda and opencl:nvidia (at most $GPU_TEST_LIMIT_S s)"
  QUATPOSE_TEST_GPU=1 timeout -k 30 "$GPU_TEST_LIMIT_S" "$VENV/bin/python" -m pytest -q -p no:randomly \
    tests/test_conformance.py tests/test_contract.py || rc=$?
  if [ $rc -ne 0 ]; then
    status=1
    say "the tests FAILED on the GPU (exit status $rc$([ $rc -eq 124 ] && echo ', time limit')); running the benchmark anyway"
  fi
  say "$SECONDS s so far"
  local left=$((GPU_BUDGET_S - SECONDS - 10))
  [ $left -lt 120 ] && left=120
  say "bench --gpu --ops $GPU_BENCH_OPS (at most $left s) into bench/results/"
  rc=0
  timeout -s INT -k 60 "$left" "$VENV/bin/python" bench/run_bench.py --gpu --ops "$GPU_BENCH_OPS" --max-call-s 0.5 \
    --out bench/results "$@" || rc=$?
  case $rc in
    0) ;;
    124) status=1; say "bench --gpu reached its $left s limit: what it wrote is partial (\"interrupted\": true)" ;;
    *) status=1; say "bench --gpu FAILED (exit status $rc)" ;;
  esac
  say "done in $SECONDS s$([ $status -ne 0 ] && echo ', with the failures above')"
  exit $status
}

cmd="${1:-}"
case "$cmd" in
  demo | test | bench | versions | gpu) shift ;;
  *) echo "usage: bash run.sh demo|test|bench|versions|gpu [ARGS...]" >&2; exit 2 ;;
esac

[ "$cmd" = gpu ] && require_nvidia_gpu
install_system_packages "$cmd"
ensure_venv

case "$cmd" in
  demo) exec "$VENV/bin/quatpose" demo "$@" ;;
  test) exec "$VENV/bin/python" -m pytest "$@" ;;
  bench) exec "$VENV/bin/python" bench/run_bench.py "$@" ;;
  versions)
    uname -srm
    "$VENV/bin/python" --version
    "$VENV/bin/python" -m pip freeze --all
    if command -v dpkg-query >/dev/null 2>&1; then
      dpkg-query -W -f='${db:Status-Abbrev}${Package} ${Version}\n' '*pocl*' 'ocl-icd*' 'libllvm*' 'clang-[0-9]*' 2>/dev/null |
        awk '$1 == "ii" { print $2, $3 }'
    fi
    ;;
  gpu) register_nvidia_opencl; "$VENV/bin/quatpose" backends >&2 || true; run_gpu "$@" ;;
esac
