"""Realtime HIL on a shared, non-real-time CI host.

Inside User-Mode Linux on two shared cores the Python plant loop now and then stops for longer
than the node's watchdog span (0.1 s at 2 kHz), and the node then faults correctly: it saw no
sensor group.  ``invctl hil`` names that case (the plant loop's own pause before the fault is at
least the watchdog span: "a host stall").  These tests are about latency and a clean run of the
controller, so they repeat a run that failed for exactly that reason, at most ATTEMPTS times;
any other failure, or a fault without a measured stall, fails at once.
"""
from __future__ import annotations

import json
from pathlib import Path

from codegen.cli import main

ATTEMPTS = 3
HOST_STALL = "a host stall, this host did not keep real time"


def run_realtime(design_dir: Path, *args: str) -> dict:
    """`invctl hil DESIGN --mode realtime ARGS --quiet`; hil.json of the first clean run."""
    stalls: list[str] = []
    for _ in range(ATTEMPTS):
        rc = main(["hil", str(design_dir), "--mode", "realtime", *args, "--quiet"])
        r = json.loads((design_dir / "hil" / "hil.json").read_text())
        if rc == 0:
            if stalls:
                print(f"\nrealtime HIL repeated after host stalls: {stalls}")
            return r
        assert r.get("error") and HOST_STALL in r["error"], f"realtime HIL failed (exit {rc}): {r.get('error')}"
        stalls.append(f"{r['max_send_gap_to_fault_ms']:.0f} ms at tick {r['first_fault']['tick']}")
    raise AssertionError(f"realtime HIL failed on a host stall {ATTEMPTS} times: {stalls}")
