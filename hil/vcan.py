"""Get a vcan interface: natively when the kernel has CAN, otherwise through User-Mode Linux.

``run_in_vcan`` is the one entry point the tests and the integrator use: it runs a command
with `channel` available and says which path it took (``RunResult.path``).
"""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Mapping, Sequence

from .uml import FIX_CMD, RunResult, VcanUnavailable, WorkloadTimeout, default_env, run_in_uml

__all__ = ["ensure_vcan", "run_in_vcan", "RunResult", "VcanUnavailable", "WorkloadTimeout"]


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def ensure_vcan(channel: str = "vcan0", fd: bool = True) -> bool:
    """True if `channel` is usable on this host (creating it if we may); False if it needs UML."""
    if os.environ.get("INVCTL_FORCE_UML") == "1":
        return False
    try:
        if _ip("link", "show", channel).returncode == 0:
            _ip("link", "set", "up", channel)  # may fail unprivileged if already up: harmless
            return True
    except FileNotFoundError:
        return False  # no iproute2: only UML (which uses the host's ip binary... also missing) remains
    if os.geteuid() != 0:
        return False
    subprocess.run(["modprobe", "vcan"], capture_output=True)
    if _ip("link", "add", "dev", channel, "type", "vcan").returncode != 0:
        return False
    if fd:
        _ip("link", "set", channel, "mtu", "72")
    return _ip("link", "set", "up", channel).returncode == 0


def run_in_vcan(argv: Sequence[str], cwd: str | Path | None = None, env: Mapping[str, str] | None = None,
                timeout: float = 300.0, channel: str = "vcan0", fd: bool = True) -> RunResult:
    """Run argv with a vcan `channel` present: natively if possible, else inside User-Mode Linux."""
    if ensure_vcan(channel, fd):
        full_env = dict(os.environ)
        full_env.update(env if env is not None else default_env())
        t0 = time.monotonic()
        try:
            r = subprocess.run(list(argv), cwd=cwd, env=full_env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as e:
            raise WorkloadTimeout(f"workload {argv} timed out after {timeout:.0f} s") from e
        return RunResult(r.returncode, r.stdout, r.stderr, "native vcan", time.monotonic() - t0)
    try:
        return run_in_uml(argv, cwd=cwd, env=env, timeout=timeout, channel=channel, fd=fd)
    except VcanUnavailable as e:
        hint = "" if os.geteuid() == 0 else " (creating a native vcan also needs root)"
        raise VcanUnavailable(f"no vcan '{channel}' on this host and User-Mode Linux failed{hint}: {e}\n"
                              f"fix: {FIX_CMD}") from e
