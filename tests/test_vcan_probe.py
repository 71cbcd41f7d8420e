"""hil.vcan's probes without a CAN kernel: tools found in /sbin, a missing tool named, nothing left behind.

The interface commands are faked (this kernel has no CAN): what is checked is the decision logic
around them, which runs before any UML boot.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

from hil import vcan


class FakeIp:
    """``ip`` that knows no interface until ``link add`` and records every call."""

    def __init__(self, add_ok: bool = True) -> None:
        self.calls: list[tuple[str, ...]] = []
        self.links: set[str] = set()
        self.add_ok = add_ok

    def __call__(self, *args: str) -> subprocess.CompletedProcess:
        self.calls.append(args)
        rc = 0
        if args[:2] == ("link", "show"):
            rc = 0 if args[2] in self.links else 1
        elif args[:2] == ("link", "add"):
            rc = 0 if self.add_ok else 2
            if self.add_ok:
                self.links.add(args[3])
        elif args[:2] == ("link", "del"):
            self.links.discard(args[3])
        return subprocess.CompletedProcess(["ip", *args], rc, "", "")


def test_tools_are_found_in_sbin_when_path_lacks_it(tmp_path, monkeypatch):
    sbin = tmp_path / "sbin"
    sbin.mkdir()
    for t in ("ip", "modprobe"):
        (sbin / t).write_text("#!/bin/sh\n")
        (sbin / t).chmod(0o755)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.setattr(vcan, "SBIN", str(sbin))
    assert vcan._tool("ip") == str(sbin / "ip") and vcan._tool("modprobe") == str(sbin / "modprobe")


def test_missing_iproute2_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setattr(vcan, "SBIN", str(tmp_path))
    monkeypatch.delenv("INVCTL_FORCE_UML", raising=False)
    with pytest.raises(vcan.VcanUnavailable, match="iproute2"):
        vcan.run_in_vcan([sys.executable, "-c", "pass"])


def test_missing_kmod_falls_back_instead_of_crashing(monkeypatch):
    ip = FakeIp()
    monkeypatch.delenv("INVCTL_FORCE_UML", raising=False)
    monkeypatch.setattr(vcan, "_ip", ip)
    monkeypatch.setattr(vcan, "_tool", lambda name: None if name == "modprobe" else "/sbin/" + name)
    monkeypatch.setattr(vcan.os, "geteuid", lambda: 0)
    assert vcan.ensure_vcan("vcan7") is None           # the caller then takes the UML path
    assert ("link", "add", "dev", "vcan7", "type", "vcan") not in ip.calls


def test_a_created_interface_is_removed_after_the_run(monkeypatch):
    ip = FakeIp()
    ran = []
    monkeypatch.delenv("INVCTL_FORCE_UML", raising=False)
    monkeypatch.setattr(vcan, "_ip", ip)
    monkeypatch.setattr(vcan, "_tool", lambda name: "/sbin/" + name)
    monkeypatch.setattr(vcan.os, "geteuid", lambda: 0)
    real_run = subprocess.run

    def run(argv, *a, **k):
        ran.append(argv[0])
        if argv[0] == "/sbin/modprobe":
            return subprocess.CompletedProcess(argv, 0, "", "")
        return real_run(argv, *a, **k)

    monkeypatch.setattr(vcan.subprocess, "run", run)
    r = vcan.run_in_vcan([sys.executable, "-c", "print('on vcan')"], channel="vcan7", env={})
    assert r.path == "native vcan" and r.stdout.strip() == "on vcan"
    assert ("link", "del", "dev", "vcan7") in ip.calls and not ip.links
    # an interface that was there before stays there
    ip2 = FakeIp()
    ip2.links.add("vcan7")
    monkeypatch.setattr(vcan, "_ip", ip2)
    vcan.run_in_vcan([sys.executable, "-c", "pass"], channel="vcan7", env={})
    assert ip2.links == {"vcan7"} and not any(c[:2] == ("link", "del") for c in ip2.calls)


def test_a_failed_bring_up_removes_the_half_made_interface(monkeypatch):
    class UpFails(FakeIp):
        def __call__(self, *args):
            if args[:3] == ("link", "set", "up"):
                self.calls.append(args)
                return subprocess.CompletedProcess(["ip", *args], 2, "", "")
            return super().__call__(*args)

    ip = UpFails()
    monkeypatch.delenv("INVCTL_FORCE_UML", raising=False)
    monkeypatch.setattr(vcan, "_ip", ip)
    monkeypatch.setattr(vcan, "_tool", lambda name: "/sbin/" + name)
    monkeypatch.setattr(vcan.os, "geteuid", lambda: 0)
    monkeypatch.setattr(vcan.subprocess, "run", lambda argv, *a, **k: subprocess.CompletedProcess(argv, 0, "", ""))
    assert vcan.ensure_vcan("vcan7") is None and not ip.links
