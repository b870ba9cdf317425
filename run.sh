#!/usr/bin/env bash
# One entry point that sets everything up on a fresh Debian/Ubuntu machine, then runs:
#   bash run.sh demo [ARGS]   the main job on embedded data (quatpose demo)
#   bash run.sh test [ARGS]   the whole test suite (pytest)
#   bash run.sh bench [ARGS]  the benchmark harness
#   bash run.sh versions      what the tests run with (CI prints it before the tests)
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

cmd="${1:-}"
case "$cmd" in
  demo | test | bench | versions) shift ;;
  *) echo "usage: bash run.sh demo|test|bench|versions [ARGS...]" >&2; exit 2 ;;
esac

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
      dpkg-query -W -f='${db:Status-Abbrev}${Package} ${Version}\n' '*pocl*' 'ocl-icd*' 'libllvm*' 2>/dev/null |
        awk '$1 == "ii" { print $2, $3 }'
    fi
    ;;
esac
