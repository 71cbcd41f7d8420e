"""Get a vcan interface: natively when the kernel has CAN, otherwise through User-Mode Linux.

``run_in_vcan`` is the one entry point the tests and the integrator use: it runs a command
with `channel` available and says which path it took (``RunResult.path``).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Mapping, Sequence

from .uml import FIX_CMD, RunResult, VcanUnavailable, WorkloadTimeout, default_env, run_in_uml

__all__ = ["ensure_vcan", "remove_vcan", "run_in_vcan", "RunResult", "VcanUnavailable", "WorkloadTimeout"]


SBIN = "/usr/local/sbin:/usr/sbin:/sbin"   # where ip and modprobe live; a user's PATH often lacks it
FIX_IPROUTE = "apt-get install -y iproute2"


def _tool(name: str) -> str | None:
    return shutil.which(name) or shutil.which(name, path=SBIN)


def _ip(*args: str) -> subprocess.CompletedProcess:
    ip = _tool("ip")
    if ip is None:
        raise FileNotFoundError("ip")
    return subprocess.run([ip, *args], capture_output=True, text=True)


def ensure_vcan(channel: str = "vcan0", fd: bool = True) -> str | None:
    """How `channel` is usable on this host: "present" (it exists), "created" (we made it: root,
    a kernel with vcan; :func:`remove_vcan` takes it down again), or None (it needs UML)."""
    if os.environ.get("INVCTL_FORCE_UML") == "1":
        return None
    try:
        if _ip("link", "show", channel).returncode == 0:
            _ip("link", "set", "up", channel)  # may fail unprivileged if already up: harmless
            return "present"
    except FileNotFoundError:
        return None  # no iproute2: the UML path names the package
    if os.geteuid() != 0:
        return None
    modprobe = _tool("modprobe")
    if modprobe is None:
        return None  # no kmod: no native vcan module either; UML loads its own
    subprocess.run([modprobe, "vcan"], capture_output=True)
    if _ip("link", "add", "dev", channel, "type", "vcan").returncode != 0:
        return None
    if fd:
        _ip("link", "set", channel, "mtu", "72")
    if _ip("link", "set", "up", channel).returncode != 0:
        remove_vcan(channel)
        return None
    return "created"


def remove_vcan(channel: str) -> None:
    """Delete a vcan interface this process created (nothing is left behind)."""
    try:
        _ip("link", "del", "dev", channel)
    except FileNotFoundError:
        pass


def run_in_vcan(argv: Sequence[str], cwd: str | Path | None = None, env: Mapping[str, str] | None = None,
                timeout: float = 300.0, channel: str = "vcan0", fd: bool = True) -> RunResult:
    """Run argv with a vcan `channel` present: natively if possible, else inside User-Mode Linux."""
    if _tool("ip") is None:   # both paths configure the interface with iproute2's ip (UML runs the host's)
        raise VcanUnavailable(f"no 'ip' on PATH or in {SBIN}: install iproute2 ({FIX_IPROUTE})")
    how = ensure_vcan(channel, fd)
    if how is not None:
        full_env = dict(os.environ)
        full_env.update(env if env is not None else default_env())
        t0 = time.monotonic()
        try:
            r = subprocess.run(list(argv), cwd=cwd, env=full_env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as e:
            raise WorkloadTimeout(f"workload {argv} timed out after {timeout:.0f} s") from e
        finally:
            if how == "created":
                remove_vcan(channel)
        return RunResult(r.returncode, r.stdout, r.stderr, "native vcan", time.monotonic() - t0)
    try:
        return run_in_uml(argv, cwd=cwd, env=env, timeout=timeout, channel=channel, fd=fd)
    except VcanUnavailable as e:
        hint = "" if os.geteuid() == 0 else " (creating a native vcan also needs root)"
        raise VcanUnavailable(f"no vcan '{channel}' on this host and User-Mode Linux failed{hint}: {e}\n"
                              f"fix: {FIX_CMD}") from e
