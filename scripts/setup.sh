#!/usr/bin/env bash
# Set up a fresh machine for invctl: system tools (C cross compiler, valgrind, clang with
# libFuzzer/ASan/UBSan for the node fuzzer, User-Mode Linux for SocketCAN on CAN-less kernels)
# and the Python package.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v gcc >/dev/null || need_apt+=(gcc)
command -v arm-none-eabi-gcc >/dev/null || need_apt+=(gcc-arm-none-eabi)
command -v valgrind >/dev/null || need_apt+=(valgrind)
command -v linux.uml >/dev/null || need_apt+=(user-mode-linux)
command -v insmod >/dev/null || need_apt+=(kmod)
command -v candump >/dev/null || need_apt+=(can-utils)
command -v ip >/dev/null || need_apt+=(iproute2)
# clang and its libFuzzer/sanitizer runtime (Debian 12: clang-14 + libclang-rt-14-dev)
if ! command -v clang >/dev/null; then
  need_apt+=(clang libclang-rt-14-dev)
elif ! ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1; then
  need_apt+=(libclang-rt-14-dev)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "setup: missing system packages: ${need_apt[*]}; run as root or: sudo apt-get install -y ${need_apt[*]}" >&2
    exit 1
  fi
  echo "setup: installing ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  if ! apt-get install -y -qq "${need_apt[@]}" >/dev/null; then
    echo "setup: apt-get install failed for: ${need_apt[*]} (the fuzzer needs the Debian packages clang and libclang-rt-14-dev)" >&2
    exit 1
  fi
fi
python3 -m pip install -q -e '.[test]'
