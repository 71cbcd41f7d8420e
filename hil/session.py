"""One HIL run inside a vcan environment (native or User-Mode Linux): node + flexible-arm plant.

Started by :mod:`hil.harness` through :func:`hil.vcan.run_in_vcan`; the inputs come in a
JSON file and everything measured goes back as files (the guest's exit status does not
come back from UML).

    python -m hil.session --job JOB.json
"""
from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from .bus_plant import LoopConfig, open_bus, run_lockstep, run_realtime
from .faults import FaultInjector
from .flexarm import EncoderModel, FlexArmPlant, SensorModel
from .logs import FrameLog
from .node_process import start_node, stop_node
from .protocol import build_protocol
from .tick_clock import monotonic_clock


def _start_node(job: dict) -> subprocess.Popen:
    return start_node([job["node"], "--iface", job["channel"], "--fd" if job["fd"] else "--classic",
                       "--period-us", str(job["node_period_us"]),
                       "--watchdog-ticks", str(job["watchdog_ticks"]), "--status-every", str(job["status_every"]),
                       "--max-delta", str(job["max_delta"])])


def run(job: dict) -> dict:
    out = Path(job["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    proto = build_protocol(fd=job["fd"], sensor_bits=job.get("sensor_bits"), q_shifts=job["q_shifts"],
                           qd_shifts=job["qd_shifts"], torque_shift=job["torque_shift"], encoders=job.get("encoders"),
                           n_modes=tuple(job["n_modes"]))
    sensor = SensorModel(**job.get("sensor", {}))
    enc = job.get("encoder")
    encoder = EncoderModel(int(enc["ctrl_counts_per_rev"]), dict(enc["plant"]), tuple(enc["offset"])) if enc else None
    plant = FlexArmPlant(tuple(job["n_modes"]), np.array(job["params"]), np.array(job["x0"]), job["rate_hz"],
                         job.get("substeps", 4), sensor, delay_ticks=int(job.get("delay_ticks", 0)), encoder=encoder)
    dt = 1.0 / job["rate_hz"]
    clock, clock_source = monotonic_clock(job.get("clock", "auto"))
    cfg = LoopConfig(dt=dt, clock=clock, n_ticks=job["n_ticks"], node_period_s=job["node_period_us"] * 1e-6, controls={int(k): v for k, v in job["controls"].items()},
                     nominal_bitrate=job["nominal_bitrate"], data_bitrate=job["data_bitrate"],
                     status_every=job["status_every"], max_delta=job["max_delta"])
    faults = FaultInjector(job["fault"], seed=job.get("seed", 1)) if job.get("fault") else None
    if encoder is not None:
        plant.encoder_counts()   # first call outside the loop (numpy paths warmed up)
    # a full collection in the middle of the loop can stall the host longer than the node's watchdog
    # tolerates (seen with the robust structure's larger import graph): collect now, freeze the rest
    gc.collect()
    gc.freeze()
    log = FrameLog(out / "bus")
    node = _start_node(job)
    bus = open_bus(job["channel"], job["fd"])
    try:
        if job["mode"] == "lockstep":
            res = run_lockstep(bus, proto, plant, cfg, faults, log=log)
        else:
            res = run_realtime(bus, proto, plant, cfg, log=log)
    finally:
        bus.shutdown()
        log.close()
        res_node = stop_node(node)
    x, u = plant.trajectory()
    np.savez_compressed(out / "plant.npz", x=x, u=u, dt=dt)
    res["node"] = res_node
    res["plant_clock"] = clock_source
    res["log_files"] = [str(p) for p in log.paths]
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--job", required=True)
    a = ap.parse_args(argv)
    job = json.loads(Path(a.job).read_text())
    try:
        res = run(job)
        status = 0
    except Exception as e:  # reported through the result file: UML does not return exit codes
        res = {"error": f"{type(e).__name__}: {e}"}
        status = 1
    Path(job["out_dir"], "session.json").write_text(json.dumps(res, indent=1, default=str))
    return status


if __name__ == "__main__":
    sys.exit(main())
