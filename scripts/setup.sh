#!/usr/bin/env bash
# Set up a fresh machine for invctl: system tools (C cross compiler, valgrind,
# User-Mode Linux for SocketCAN on CAN-less kernels) and the Python package.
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
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "setup: missing system packages: ${need_apt[*]}; run as root or: sudo apt-get install -y ${need_apt[*]}" >&2
    exit 1
  fi
  echo "setup: installing ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi
python3 -m pip install -q -e '.[test]'
