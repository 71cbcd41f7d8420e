"""``invctl hil``: the generated controller as its own process on vcan against the Python plant.

Host side: build the node from DESIGN_DIR/c (``invctl generate``), write the DBC next to the C,
run :mod:`hil.session` where a vcan exists (natively, or inside User-Mode Linux on a CAN-less
kernel), then evaluate the plant's trajectory against the design and write DESIGN_DIR/hil/.

Both controller structures run: the sensor group is derived from the generated header's
``ivc_sensors_t`` (exact: all 16 states; robust: joint encoder counts + tick).  ``plant`` (the
``--plant KEY=VALUE,...`` of ``invctl verify``, :mod:`hil.plant_setup`) makes the simulator
run a perturbed plant; the run then also reports verify's plant figures and, when
DESIGN_DIR/verify_plant.json is for the same plant, the residual against verify's row in dB.
The one intended difference from verify's loop: the HIL holds START_TICK idle ticks (the
controller in IDLE on the plant's static equilibrium) before the start command, where verify
starts moving at tick 0.  On a perturbed plant those ticks shift the residual slightly (stiffness
1.1, payload 1.5, delay 1 on the 1 kHz, 4-period test design: -1.39 dB with the robust law before
the payload-transfer change, 0.00 dB then with START_TICK = 0; -0.18 dB with it; -0.15 dB on the
preset's 16-period 2 kHz robust design).
"""
from __future__ import annotations

import json
import math
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from codegen.common.atomic import atomic_directory
from codegen.common.resources import repo_root
from codegen.ctrlgen.manifest import load_manifest
from codegen.ctrlgen.spec import load_spec
from codegen.model.arm import ArmModel

from .analysis import move_start_tick, run_metrics
from .build_node import build_node
from .busload import check_bus_load
from .dbc import write_dbc
from .faults import parse_spec
from .logs import check_log
from .protocol import FAULT_REASONS, build_protocol
from .tick_clock import build as build_tick_clock
from .vcan import run_in_vcan

START_TICK = 10          # IDLE ticks (holding the start) before the start command
WATCHDOG_TICKS = 200     # sensor-silent node periods before the watchdog faults (the node's maximum)
# Lock-step is not paced by the wall clock, so the node's wall-clock period there is the harness's
# own: 5 ms makes the 200-tick watchdog span 1 s.  With the control period (0.1 s at 2 kHz) host
# stalls inside UML tripped it in CI (lock-step WATCHDOG at tick 5603 on an idle machine) although
# no sensor group was ever missing.  Realtime mode runs the control period.
LOCKSTEP_NODE_PERIOD_US = 5000
NOMINAL_BITRATE, DATA_BITRATE = 1e6, 5e6


class HilError(RuntimeError):
    pass


def expected_fault(fault: str | None, rate_hz: float, watchdog_ticks: int = WATCHDOG_TICKS) -> dict | None:
    """The fault a scenario is meant to cause: a sensor silence of at least the watchdog span trips
    the watchdog (reason WATCHDOG), no earlier than the silence starts.  Anything else: none."""
    if not fault:
        return None
    for t0, t1 in parse_spec(fault).silences:
        if (t1 - t0) * rate_hz >= watchdog_ticks:
            return {"reason": "WATCHDOG", "not_before_tick": int(math.floor(t0 * rate_hz))}
    return None


def outcome_error(result: dict, fault: str | None, rate_hz: float, watchdog_ticks: int = WATCHDOG_TICKS) -> str | None:
    """Why a finished HIL run failed (None: it did what the scenario asks).

    Fails when the controller faulted and the scenario did not expect that fault (reason and
    not before the silence that causes it), when an expected fault did not happen, when the move
    never started, or when the controller faulted before finishing the move (HOLD) unexpectedly.
    """
    changes = [(int(k), s) for k, s in (result.get("state_changes") or [])]
    ff = result.get("first_fault") or {}
    fault_at = next((k for k, s in changes if s == "FAULT"), None)
    reason = ff.get("reason") or FAULT_REASONS.get(int((result.get("node_status") or {}).get("fault_reason", -1)), "?")
    if fault_at is not None and ff.get("tick") is not None:
        fault_at = int(ff["tick"])
    hold_at = next((k for k, s in changes if s == "HOLD"), None)
    move_at = next((k for k, s in changes if s == "MOVE"), None)
    want = expected_fault(fault, rate_hz, watchdog_ticks)
    spec = f" (fault spec {fault!r})" if fault else ""
    if fault_at is not None:
        where = ("before finishing the move" if hold_at is None or fault_at < hold_at
                 else f"after the move finished (HOLD at tick {hold_at})")
        if want is None or reason != want["reason"] or fault_at < want["not_before_tick"]:
            exp = (f"; the scenario expected {want['reason']} not before tick {want['not_before_tick']}"
                   if want else "; the scenario expected no fault")
            gap_ms, span_s = result.get("max_send_gap_to_fault_ms"), result.get("watchdog_s")
            if reason == "WATCHDOG" and gap_ms is not None and span_s and gap_ms >= 1e3 * span_s:
                exp += (f"; the plant loop itself sent nothing for {gap_ms:.0f} ms before it (watchdog span "
                        f"{1e3 * span_s:.0f} ms): a host stall, this host did not keep real time")
            miss = (result.get("frames") or {}).get("first_missing_reply_tick")
            if result.get("mode") == "lockstep" and miss is not None and miss <= fault_at:
                exp += (f"; the node's command for tick {miss} did not come back within the lock-step reply "
                        f"timeout, so the plant stepped on the previous torque (one tick of delay) first: "
                        f"a host stall or a lost frame, not the controller's own behaviour")
            return f"controller FAULT ({reason}) at tick {fault_at}, {where}{spec}{exp}"
        return None
    if want is not None:
        return (f"the scenario expected a {want['reason']} fault not before tick {want['not_before_tick']}{spec}, "
                f"but the controller never faulted")
    if move_at is None:
        return f"the controller never entered MOVE{spec} (states {changes})"
    return None


#: --sequence: the run goes on this long after the move back (its end is judged over the last 0.5 s)
SEQUENCE_SETTLE_S = 2.5
SEQUENCE_STATES = ["IDLE", "MOVE", "HOLD", "FAULT", "HOLD", "MOVE", "HOLD"]


def sequence_controls(move_ticks: int, rate_hz: float) -> tuple[dict[int, list[str]], dict[str, int]]:
    """The --sequence schedule (verify_robust.sequence_ticks after START_TICK): START, STOP in the hold
    (a COMMAND fault), ENABLE, START (the move back)."""
    from codegen.ctrlgen.verify_robust import sequence_ticks
    ev = sequence_ticks(move_ticks, rate_hz, START_TICK)
    at = {"start": ev["start"], "stop": ev["fault"], "enable": ev["enable"], "start_back": ev["start_back"]}
    return {at["start"]: ["start"], at["stop"]: ["stop"], at["enable"]: ["enable"], at["start_back"]: ["start"]}, at


def _rate_limit_per_tick(c_dir: Path, rate_hz: float) -> list[float]:
    try:
        lim = json.loads((c_dir / "generate.json").read_text())["options"]["torque_rate_limit_nm_s"]
        return [float(v) / rate_hz for v in lim]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise HilError(f"{c_dir / 'generate.json'}: no options.torque_rate_limit_nm_s ({e}); regenerate") from e


def sequence_result(traj, at: dict[str, int], du_limit: list[float], model: ArmModel, params, path,
                    state_changes: list, rate_hz: float) -> dict:
    """What --sequence checks: the state sequence, the largest torque step anywhere against the rate
    limit, and the rigid tip's distance from the path's start over the last 0.5 s."""
    u = np.asarray(traj["u"], float)
    du = np.max(np.abs(np.diff(u, axis=0)), axis=0) if len(u) > 1 else np.zeros(2)
    from codegen.ctrlgen.verify_robust import max_tip_distance
    x = np.asarray(traj["x"])
    err = max_tip_distance(model, params, x[-int(0.5 * rate_hz)::10, :model.n], path.eval(0.0)[0])
    states = [s for _, s in state_changes]
    return {"ticks": {k: int(v) for k, v in at.items()}, "states": states,
            "max_torque_step_nm": [float(v) for v in du], "torque_step_limit_nm": du_limit,
            "start_error_m": err}


def sequence_error(r: dict) -> str | None:
    """Why a --sequence run failed (None: move, fault, enable, move back, every step within the limit)."""
    if r["states"] != SEQUENCE_STATES:
        return f"state sequence {r['states']}, expected {SEQUENCE_STATES}"
    over = [j for j in range(2) if r["max_torque_step_nm"][j] > r["torque_step_limit_nm"][j] * (1 + 1e-9)]
    if over:
        return (f"torque step {r['max_torque_step_nm']} N m beyond the rate limit {r['torque_step_limit_nm']} "
                f"N m per tick (joint {over[0] + 1})")
    from codegen.ctrlgen.plants import END_ERROR_BOUND_M
    if not r["start_error_m"] <= END_ERROR_BOUND_M:
        return f"after the move back the tip is {r['start_error_m']:.3g} m from the path's start (> {END_ERROR_BOUND_M:g} m)"
    return None


def _node_clock(stderr: str) -> str | None:
    """The clock the node's start-up line names (ivc_node_main_linux.c: "clock tsc", "clock system")."""
    m = re.search(r"\bclock (\w+) \(clock_gettime", stderr)
    return m.group(1) if m else None


def _finite_or_none(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _design_float_run(spec, n_ticks: int, k0: int) -> dict:
    """The offline design's sampled closed loop on the same tick grid (for the plots)."""
    from codegen.control.sim import Run, simulate
    model = ArmModel.get(*spec.n_modes)
    rate, cs = spec.rate_hz, spec.substeps
    x0 = np.concatenate([spec.q_start, np.zeros(model.n)])
    run = Run(spec.params, spec.params, spec.path, spec.reference, x0, spec.gains)
    res = simulate(model, [run], 1.0 / (rate * cs), (n_ticks - k0) * cs, decimate=cs, ctrl_substeps=cs)
    return {"t": res.t, "x": res.x[0]}


def run_hil(design_dir: str | Path, mode: str = "lockstep", channel: str = "vcan0", fault: str | None = None,
            duration: float | None = None, fd: bool = True, sensor: dict | None = None,
            say: Callable[[str], None] = lambda s: None, plant: str | None = None, sequence: bool = False) -> dict:
    d = Path(design_dir)
    if mode not in ("lockstep", "realtime"):
        raise HilError(f"--mode must be lockstep or realtime, got {mode!r}")
    if fault:
        parse_spec(fault)   # a bad spec fails here, before anything is built or written
    if sequence and (fault or duration is not None):
        raise HilError("--sequence runs its own schedule (move, STOP, ENABLE, move back): it takes no "
                       "--fault or --duration")
    # lazily: verify's plant helpers pull in the ctrlgen modules (sympy), which the CLI's
    # import of HilError must not pay for
    from .plant_setup import VerifyView, hold_ticks, parse_plant, plant_metrics, plant_setup
    ps = parse_plant(plant or "")   # likewise (GenerateError naming the key)
    spec = load_spec(d, _generated_harmonics(d / "c"))
    ci = load_manifest(d / "c")
    if ci.structure != spec.structure:
        raise HilError(f"{d / 'c'} holds a controller of the {ci.structure} structure but the design's "
                       f"control.structure is {spec.structure!r}: regenerate ('invctl generate {d}')")
    if sequence and ci.structure != "robust":
        raise HilError("--sequence needs the robust structure: the exact law's ENABLE returns to the start "
                       "pose and has no move back (control.structure = \"robust\")")
    robust = ci.structure == "robust"
    rate = ci.rate_hz
    view = VerifyView(spec, ci.move_ticks, rate)
    setup = plant_setup(view, ps)
    # a perturbed plant runs as long as verify's loop for it (at least its settling window)
    hold = hold_ticks(view, ps) if plant else int(round(spec.hold_s * rate))
    n_ticks = START_TICK + ci.move_ticks + hold if duration is None else int(round(duration * rate))
    controls: dict[int, list[str]] = {START_TICK: ["start"]}
    seq_at: dict[str, int] = {}
    if sequence:
        controls, seq_at = sequence_controls(ci.move_ticks, rate)
        # the move back settles from a hold that FAULT disturbed: its end is judged over the last 0.5 s
        # of SEQUENCE_SETTLE_S after arrival (over 1.0-1.5 s the tip was 1.2e-4 m off on stiffness 0.9,
        # payload 1.2, 1 tick of delay at 1 kHz; 1e-5 m at 1.5 s)
        n_ticks = seq_at["start_back"] + ci.move_ticks + max(hold, int(round(SEQUENCE_SETTLE_S * rate)))
    if n_ticks <= START_TICK:
        raise HilError(f"--duration {duration} s is shorter than the {START_TICK} idle ticks before the start")
    # CAN FD carries the sensors at the controller's full int32 resolution (bus quantization would
    # otherwise feed the law's modal feedback); classic CAN falls back to the protocol default.
    # The robust sensor group (encoder counts) is int32 on both buses.
    encoders = next(f.count for f in ci.sensor_fields if f.name == "enc") if robust else None
    proto = build_protocol(fd=fd, sensor_bits=32 if fd else None, q_shifts=list(ci.q_shifts) or None,
                           qd_shifts=list(ci.qd_shifts) or None, torque_shift=ci.torque_shift, encoders=encoders,
                           n_modes=ci.n_modes)
    node_period_us = LOCKSTEP_NODE_PERIOD_US if mode == "lockstep" else int(round(1e6 / rate))
    load = check_bus_load(proto, rate, NOMINAL_BITRATE, DATA_BITRATE, 10)
    say(f"bus: {load.describe()}")
    with tempfile.TemporaryDirectory(prefix="invctl-hil-") as tmp:
        work = Path(tmp)
        say("building the controller node (generated q31 controller + SocketCAN HAL)")
        nb = build_node(proto, ci.source_paths, [ci.include_dir], work / "node")
        build_tick_clock()   # here, not in the guest, where every compiler start traps
        dbc_path = write_dbc(proto, work / "bus.dbc")
        x0 = setup.x0
        encoder = None
        if robust or ps.encoder_counts_per_rev:
            encoder = {"ctrl_counts_per_rev": ci.encoder_counts_per_rev or spec.encoder_counts_per_rev,
                       "plant": ps.to_dict(), "offset": list(setup.offset)}
        job = {
            "node": str(nb.executable), "channel": channel, "fd": fd, "rate_hz": rate, "watchdog_ticks": WATCHDOG_TICKS,
            "node_period_us": node_period_us,
            "status_every": 10, "max_delta": 2, "q_shifts": list(ci.q_shifts), "qd_shifts": list(ci.qd_shifts),
            "torque_shift": ci.torque_shift, "sensor_bits": proto.sensor_bits, "encoders": encoders,
            "n_modes": list(spec.n_modes), "params": [float(v) for v in setup.params],
            "delay_ticks": ps.delay_ticks, "encoder": encoder,
            "x0": [float(v) for v in x0], "n_ticks": n_ticks, "controls": {str(k): v for k, v in controls.items()},
            "nominal_bitrate": NOMINAL_BITRATE, "data_bitrate": DATA_BITRATE, "mode": mode, "fault": fault,
            "sensor": sensor or {}, "out_dir": str(work / "run"), "seed": 1,
            # the plant integrates with the design's own step (the sampled loop it was designed on)
            "substeps": spec.substeps or 4,
        }
        (work / "job.json").write_text(json.dumps(job))
        say(f"running {mode} HIL for {n_ticks} ticks at {rate:g} Hz")
        r = run_in_vcan([sys.executable, "-m", "hil.session", "--job", str(work / "job.json")],
                        cwd=str(repo_root()), timeout=900, channel=channel, fd=fd)
        pin = f", pinned to host CPU {r.cpu}" if r.cpu is not None else ""
        say(f"vcan: {r.path} (boot {r.boot_s} s, wall {r.wall_s:.1f} s{pin})")
        sess_file = work / "run" / "session.json"
        if not sess_file.is_file():
            raise HilError(f"HIL session produced no result ({r.path}, exit {r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")
        sess = json.loads(sess_file.read_text())
        if "error" in sess:
            raise HilError(f"HIL session failed: {sess['error']}\n{r.stderr[-4000:]}")
        traj = np.load(work / "run" / "plant.npz")
        model = ArmModel.get(*spec.n_modes)
        k0 = move_start_tick(sess.get("state_changes") or [])
        result = {
            "mode": mode, "vcan": r.path, "uml_boot_s": r.boot_s, "uml_cpu": r.cpu, "wall_s": r.wall_s, "rate_hz": rate,
            "n_ticks": n_ticks, "fault_spec": fault, "node_period_us": node_period_us,
            "watchdog_s": WATCHDOG_TICKS * node_period_us * 1e-6, "bus": "CAN FD" if fd else "classic CAN",
            "structure": ci.structure, "plant": {**ps.to_dict(), "spec": plant or "", "nominal": ps.nominal},
            "sensor_frame": [{"part": p.name, "can_id": p.can_id, "length": p.length, "profile": p.profile,
                              "signals": [s.signal.name for s in p.signals]} for p in proto.group("sensor").parts],
            "bus_load": load.load, "bus_load_text": load.describe(),
            "frames": {"sent": sess["frames_sent"], "received": sess["frames_received"], "rx_class": sess["rx_class"],
                       "missing_replies": sess.get("missing_replies"), "stale_replies": sess.get("stale_replies"),
                       "first_missing_reply_tick": sess.get("first_missing_reply_tick")},
            "node_status": sess.get("last_status"), "faults_injected": sess.get("faults_injected", {}),
            "state_changes": sess.get("state_changes"), "states_seen": sess.get("states_seen"),
            "first_fault": sess.get("first_fault"),
            "node_exit": sess["node"],
            # what each side's clock reads (hil.tick_clock, ivc_clock.h): "tsc" inside User-Mode Linux
            "clocks": {"plant": sess.get("plant_clock"), "node": _node_clock(sess["node"].get("stderr", ""))},
        }
        if mode == "lockstep" and sess.get("wall_s"):
            # the loop alone (no boot, imports or node start): simulated seconds per wall second
            result["loop_wall_s"] = sess["wall_s"]
            result["real_time_factor"] = n_ticks / rate / sess["wall_s"]
        if mode == "realtime":
            for k in ("latency_us", "send_jitter_us", "send_lateness_us", "missed_deadlines", "replies", "achieved_rate_hz",
                      "send_interval_us", "stale_steps", "max_stale_run", "max_send_gap_ms",
                      "max_send_gap_to_fault_ms"):
                result[k] = sess.get(k)
        if sequence:
            result["sequence"] = sequence_result(traj, seq_at, _rate_limit_per_tick(d / "c", rate), model,
                                                 setup.params, spec.path, sess.get("state_changes") or [], rate)
        # the first move's figures (a sequence: up to its STOP)
        x_first = traj["x"][: seq_at["stop"] + 1] if sequence else traj["x"]
        if k0 is not None:
            # against the plant's own parameters and static end deflection (the design's when nominal)
            m = run_metrics(model, setup.params, spec.path, spec.reference, setup.q_end_static, x_first,
                            float(traj["dt"]), k0, (seq_at["stop"] - k0) / rate - spec.duration if sequence else hold / rate)
            series = m.pop("_series")
            result["closed_loop"] = _finite_or_none(m)   # a metric the run cannot give is None, never NaN
            if robust or plant:
                # verify's own figures of the same plant, from the move start on (verify's tick 0)
                result["closed_loop"]["verify_metrics"] = _finite_or_none(plant_metrics(view, setup, x_first[k0:]))
        else:
            series = None
            result["closed_loop"] = None
        result["closed_loop_reference"] = {
            "design_peak_beam_deflection_m": spec.design_peak_beam_deflection_m,
            "cffi_peak_beam_deflection_m": _verify_peak(d),
            "verify_plant": _verify_plant_row(d, ps),
        }
        vp = result["closed_loop_reference"]["verify_plant"]
        vm = (result["closed_loop"] or {}).get("verify_metrics") or {}
        if vp and vm.get("peak_beam_deflection_m") and vp.get("peak_beam_deflection_m"):
            result["closed_loop"]["db_vs_verify_plant"] = 20 * math.log10(
                vm["peak_beam_deflection_m"] / max(vp["peak_beam_deflection_m"], 1e-300))
        if result["closed_loop"] and result["closed_loop"]["peak_beam_deflection_m"] is not None:
            result["closed_loop"]["db_vs_design"] = 20 * math.log10(
                result["closed_loop"]["peak_beam_deflection_m"] / max(spec.design_peak_beam_deflection_m, 1e-300))
        logs = sess["log_files"]
        result["log_check"] = check_log(logs[0], dbc_path)
        result["expected_fault"] = expected_fault(fault, rate)
        result["error"] = sequence_error(result["sequence"]) if sequence else outcome_error(result, fault, rate)
        say("writing results")
        with atomic_directory(d / "hil") as out:
            for p in logs:
                shutil.copy(p, out / Path(p).name)
            shutil.copy(dbc_path, out / "bus.dbc")
            (out / "hil.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
            if series is not None:
                # the offline overlay is the exact law's float loop; the robust plot shows the HIL alone
                offline = None if robust else _design_float_run(spec, n_ticks, k0)
                _plot(out / "hil.png", series, offline, model, spec, k0, rate)
        # the DBC also sits next to the generated C
        shutil.copy(dbc_path, d / "c" / "bus.dbc")
    if result["error"]:
        raise HilError(f"HIL run failed: {result['error']}; results in {d / 'hil'}")
    return result


def _verify_peak(d: Path) -> float | None:
    f = d / "verify.json"
    if not f.is_file():
        return None
    try:
        return json.loads(f.read_text())["closed_loop"]["peak_beam_deflection_m"]
    except (KeyError, ValueError, TypeError):
        return None


def _generated_harmonics(c_dir: Path) -> str:
    """The harmonic set the C tables carry (generate.json options.harmonics, resolved by generate):
    the reference the run is measured against must be the controller's.  Absent: "nominal"."""
    try:
        h = json.loads((c_dir / "generate.json").read_text())["options"].get("harmonics")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return "nominal"
    return h if h in ("nominal", "robust") else "nominal"


def _verify_plant_row(d: Path, ps) -> dict | None:
    """verify's row for the same plant (DESIGN_DIR/verify_plant.json), None if absent or another plant."""
    f = d / "verify_plant.json"
    if not f.is_file():
        return None
    try:
        row = json.loads(f.read_text())["plant"]
    except (KeyError, ValueError, TypeError):
        return None
    if any(row.get(k) != v for k, v in ps.to_dict().items()):
        return None
    return row


def _plot(path: Path, series: dict, offline: dict, model, spec, k0: int, rate: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = model.n
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    t = series["t"]
    ax[0].semilogy(t, np.maximum(series["path_error"], 1e-12), label="HIL (q31 node on vcan)")
    ax[0].set(ylabel="|y - P(p(t))| [m]", title="Controlled point: HIL against the offline design")
    ax[1].semilogy(t, np.maximum(series["deflection"], 1e-14), label="HIL (q31 node on vcan)", lw=0.8)
    if offline is not None:
        d_off = model.residual_deflection_m(offline["x"][:, :n], spec.q_end, spec.params)
        ax[1].semilogy(offline["t"], np.maximum(d_off, 1e-14), "--", label="offline design (float, sampled)", lw=0.8)
    ax[1].axvline(spec.duration, color="k", ls=":", lw=1)
    ax[1].set(xlabel="time from start command [s]", ylabel="max |tip deflection - static| [m]")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
