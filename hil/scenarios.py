"""HIL scenario runner: many scenarios against a node executable in one vcan environment.

Meant to run where vcan0 exists (natively or inside UML through hil.vcan.run_in_vcan), so one
UML boot serves all scenarios:

    python -m hil.scenarios --node build/ivc_node --dbc build/bus.dbc --out results.json [--only a,b]

Each scenario starts a fresh node process, runs the plant loop, stops the node with SIGTERM
and records the node's exit status.  Results (one dict per scenario) go to --out as JSON.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from .bus_plant import BusOpenError, DoubleIntegratorPlant, LoopConfig, open_bus, run_lockstep, run_realtime
from .node_process import start_node, stop_node
from .faults import UNKNOWN_ID, FaultInjector, wrong_length
from .logs import FrameLog, check_log
from .protocol import build_protocol

CHANNEL = "vcan0"

# name -> (fault spec, ticks, controls, seed)
LOCKSTEP_SCENARIOS: dict[str, tuple[str, int, dict, int]] = {
    "nominal": ("", 400, {5: ["start"]}, 0),
    "corrupt": ("corrupt:0.03", 400, {5: ["start"]}, 1),
    "repeat": ("repeat:0.03", 400, {5: ["start"]}, 2),
    "drop": ("drop:0.03", 400, {5: ["start"]}, 3),
    "malformed": ("malformed:dlc|unknown_id:0.05", 400, {5: ["start"]}, 4),
    "delay": ("delay:3", 200, {5: ["start"]}, 5),
    "combined": ("drop:0.02,corrupt:0.02,repeat:0.02,malformed:dlc|unknown_id:0.02", 400, {5: ["start"]}, 6),
    # silence ticks 200..259 (60 ticks) > watchdog 40 ticks (200 ms: tolerant of host stalls in lock-step); start at 280 must not recover, enable at 300 does
    "silence": ("silence:1.0-1.3", 500, {5: ["start"], 280: ["start"], 300: ["enable"], 310: ["start"]}, 7),
}
NODE_ARGS = ["--period-us", "5000", "--watchdog-ticks", "40", "--status-every", "10", "--max-delta", "2"]


def _start_node(exe: str, fd: bool, extra: list[str]) -> subprocess.Popen:
    return start_node([exe, "--iface", CHANNEL, "--fd" if fd else "--classic", *extra], settle_s=0.15)


_stop_node = stop_node


def run_lockstep_scenario(name: str, node: str, dbc: str, workdir: Path, fd: bool = True) -> dict:
    spec, n, controls, seed = LOCKSTEP_SCENARIOS[name]
    proto = build_protocol(fd=fd)
    cfg = LoopConfig(dt=0.005, n_ticks=n, node_period_s=0.005, controls=controls)
    faults = FaultInjector(spec, seed=seed) if spec else None
    log = FrameLog(workdir / f"{name}{'' if fd else '_classic'}")
    p = _start_node(node, fd, NODE_ARGS)
    bus = open_bus(CHANNEL, fd)
    try:
        res = run_lockstep(bus, proto, DoubleIntegratorPlant(), cfg, faults, log=log)
    finally:
        bus.shutdown()
        log.close()
        res_node = _stop_node(p)
    sensor = proto.group("sensor").parts[0]
    allow = {(UNKNOWN_ID, min(8, sensor.length)), (sensor.can_id, wrong_length(sensor.length))}
    res["log_check"] = check_log(log.paths[0], dbc, allow=allow)
    res["log_check_asc_frames"] = sum(1 for _ in __import__("can").LogReader(str(log.paths[1])))
    res["node"] = res_node
    res["spec"] = spec
    return res


def run_realtime_scenario(node: str, n: int = 2000, rate_hz: float = 1000.0) -> dict:
    proto = build_protocol(fd=True)
    period_us = int(1e6 / rate_hz)
    p = _start_node(node, True, ["--period-us", str(period_us), "--watchdog-ticks", "50"])
    bus = open_bus(CHANNEL, True)
    try:
        res = run_realtime(bus, proto, DoubleIntegratorPlant(),
                           LoopConfig(dt=1.0 / rate_hz, n_ticks=n, node_period_s=1.0 / rate_hz,
                                      controls={5: ["start"]}))
    finally:
        bus.shutdown()
        res_node = _stop_node(p)
    res["node"] = res_node
    return res


def run_sigterm_scenario(node: str) -> dict:
    p = _start_node(node, True, NODE_ARGS)
    time.sleep(0.3)
    return _stop_node(p)


def run_missing_iface_scenario(node: str) -> dict:
    r = subprocess.run([node, "--iface", "nosuchcan0", "--fd"], capture_output=True, text=True, timeout=10)
    try:
        open_bus("nosuchcan0", True)
        py_err = None
    except BusOpenError as e:
        py_err = str(e)
    return {"rc": r.returncode, "stderr": r.stderr, "python_error": py_err}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--node", required=True, help="CAN FD node executable")
    ap.add_argument("--node-classic", help="classic CAN node executable (optional)")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--dbc-classic")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--only", default="", help="comma separated scenario names")
    a = ap.parse_args(argv)
    workdir = Path(a.workdir or Path(a.out).parent)
    workdir.mkdir(parents=True, exist_ok=True)
    only = set(filter(None, a.only.split(",")))
    results: dict[str, dict] = {}

    def want(n: str) -> bool:
        return not only or n in only

    for name in LOCKSTEP_SCENARIOS:
        if want(name):
            results[name] = run_lockstep_scenario(name, a.node, a.dbc, workdir)
    if a.node_classic and want("classic_nominal"):
        results["classic_nominal"] = run_lockstep_scenario("nominal", a.node_classic, a.dbc_classic or a.dbc,
                                                           workdir, fd=False)
    if want("realtime"):
        results["realtime"] = run_realtime_scenario(a.node)
    if want("realtime_250"):
        results["realtime_250"] = run_realtime_scenario(a.node, n=500, rate_hz=250.0)
    if want("sigterm"):
        results["sigterm"] = run_sigterm_scenario(a.node)
    if want("missing_iface"):
        results["missing_iface"] = run_missing_iface_scenario(a.node)
    Path(a.out).write_text(json.dumps(results, indent=1, default=str))
    print(json.dumps({k: {kk: v.get(kk) for kk in ("ticks_per_s", "latency_us", "missed_deadlines", "rc")
                          if kk in v} for k, v in results.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
