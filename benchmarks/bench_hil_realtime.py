"""Realtime HIL against lock-step: the figures of issue 12's realtime row, measured on this host.

    python benchmarks/bench_hil_realtime.py DESIGN_DIR [--duration S] [--runs N] [--classic]

DESIGN_DIR holds a design with its controller generated (``invctl generate DESIGN_DIR``).  Runs
``invctl hil --mode lockstep`` once and ``invctl hil --mode realtime`` N times (each a fresh vcan:
User-Mode Linux on a kernel without CAN) and prints, per realtime run, the achieved tick rate
against the design rate, the missed deadlines, the command latency (p50, p99, max), the send
lateness, and the residual against lock-step in dB, then the goals of issue 12 with PASS/MISS.

The tests only check that realtime mode closes the loop and that its metrics are causal
(tests/test_hil_*.py); how well a shared, non-real-time host keeps time is a measurement, so it
lives here.  Inside User-Mode Linux the guest is pinned to one host CPU (hil.uml.guest_cpu);
``INVCTL_UML_CPU=off`` runs it unpinned, for the comparison.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

GOALS = {"rate_within": 0.01, "missed_fraction": 0.005, "p99_latency_us": 400.0, "residual_db": 3.0}


def run(design: Path, mode: str, extra: list[str]) -> tuple[dict, float]:
    from codegen.cli import main as cli
    t = time.perf_counter()
    rc = cli(["hil", str(design), "--mode", mode, "--quiet", *extra])
    wall = time.perf_counter() - t
    r = json.loads((design / "hil" / "hil.json").read_text())
    if rc != 0 and mode == "lockstep":
        sys.exit(f"lock-step HIL failed (exit {rc}): {r.get('error')}")
    r["_rc"] = rc
    return r, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("design_dir")
    ap.add_argument("--duration", type=float, help="seconds of simulated time (default: move + hold)")
    ap.add_argument("--runs", type=int, default=1, help="realtime runs (default 1)")
    ap.add_argument("--classic", action="store_true", help="classic CAN instead of CAN FD")
    a = ap.parse_args()
    src = Path(a.design_dir)
    if not (src / "design.json").is_file() or not (src / "c" / "controller.json").is_file():
        sys.exit(f"{src}: needs design.json and c/ (run 'invctl design --out {src}' and 'invctl generate {src}')")
    extra = (["--duration", str(a.duration)] if a.duration else []) + (["--classic"] if a.classic else [])
    with tempfile.TemporaryDirectory() as tmp:
        design = Path(tmp) / "design"          # hil writes DESIGN_DIR/hil: work on a copy
        shutil.copytree(src, design, ignore=shutil.ignore_patterns("hil"))
        lock, lock_wall = run(design, "lockstep", extra)
        # the peak residual needs the run to last 1 s past arrival (default duration: move + hold)
        ref = (lock.get("closed_loop") or {}).get("peak_beam_deflection_m") or math.nan
        print(f"lock-step: {lock['n_ticks']} ticks at {lock['rate_hz']:g} Hz in {lock_wall:.1f} s wall "
              f"({lock['n_ticks'] / lock['rate_hz'] / lock_wall:.2f}x real time with the boot, "
              f"{lock.get('real_time_factor', math.nan):.2f}x the loop alone), peak residual {ref:.4g} m; "
              f"vcan: {lock['vcan']}" + (f", guest pinned to host CPU {lock['uml_cpu']} "
                                         f"(INVCTL_UML_CPU=off: not pinned)" if lock.get("uml_cpu") is not None else ""))
        worst = {"rate_err": 0.0, "missed": 0.0, "p99": 0.0, "db": 0.0}
        for i in range(a.runs):
            r, wall = run(design, "realtime", extra)
            lat, jit = r.get("latency_us") or {}, r.get("send_jitter_us") or {}
            late = r.get("send_lateness_us") or {}
            rate = r.get("achieved_rate_hz", math.nan)
            rate_err = abs(rate - r["rate_hz"]) / r["rate_hz"]
            missed = r["missed_deadlines"] / max(r["n_ticks"], 1)
            peak = (r.get("closed_loop") or {}).get("peak_beam_deflection_m") or math.nan
            db = 20 * math.log10(peak / ref) if peak > 0 and ref > 0 else math.nan
            print(f"realtime run {i + 1}: exit {r['_rc']}, {wall:.1f} s wall, achieved {rate:.1f} Hz of "
                  f"{r['rate_hz']:g} ({100 * rate_err:.1f} % off), missed {r['missed_deadlines']}/{r['n_ticks']} "
                  f"({100 * missed:.2f} %), latency us p50 {lat.get('p50', math.nan):.0f} p99 {lat.get('p99', math.nan):.0f} "
                  f"max {lat.get('max', math.nan):.0f}, send jitter us p50 {jit.get('p50', math.nan):.0f} "
                  f"p99 {jit.get('p99', math.nan):.0f}, send lateness us p99 {late.get('p99', math.nan):.0f}, residual {peak:.4g} m ({db:+.1f} dB vs lock-step)"
                  + (f", error: {r['error']}" if r.get("error") else ""))
            worst = {"rate_err": max(worst["rate_err"], rate_err), "missed": max(worst["missed"], missed),
                     "p99": max(worst["p99"], lat.get("p99", math.inf)), "db": max(worst["db"], abs(db) if db == db else math.inf)}
    checks = [("achieved rate within 1 % of the design rate", worst["rate_err"] <= GOALS["rate_within"]),
              ("missed deadlines <= 0.5 %", worst["missed"] <= GOALS["missed_fraction"]),
              ("p99 latency <= 400 us", worst["p99"] <= GOALS["p99_latency_us"]),
              ("residual within 3 dB of lock-step", worst["db"] <= GOALS["residual_db"])]
    for name, ok in checks:
        print(f"  {'PASS' if ok else 'MISS'}  {name}")


if __name__ == "__main__":
    main()
