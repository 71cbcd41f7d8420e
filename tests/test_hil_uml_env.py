"""The guest workload's environment (hil.uml.default_env): the host's build cache goes in with it, so
a guest loads the kernel and the tick clock the host built instead of compiling them itself (gcc inside
User-Mode Linux: a cold guest cache added about 20 s to a 1 s HIL run)."""
from __future__ import annotations

import os

from hil.uml import default_env


def test_the_host_cache_dir_reaches_the_guest(monkeypatch, tmp_path):
    monkeypatch.setenv("INVCTL_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("SOME_UNRELATED_VAR", "x")
    env = default_env()
    assert env["INVCTL_CACHE_DIR"] == str(tmp_path)
    assert "SOME_UNRELATED_VAR" not in env                  # only what the workload needs
    assert env["PATH"].split(os.pathsep)[0]                 # this Python first
    monkeypatch.delenv("INVCTL_CACHE_DIR")
    assert "INVCTL_CACHE_DIR" not in default_env()          # the guest then uses ~/.cache/invctl, as the host
