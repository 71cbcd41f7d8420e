"""HIL against the stub-controller node on a real vcan0 (native, or inside User-Mode Linux).

All scenarios run in ONE vcan session (one UML boot, ~2 s) via `python -m hil.scenarios`.
These tests must run: if no vcan can be obtained they FAIL with the fix in the message.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from hil import build_node, dbc, protocol
from hil.vcan import run_in_vcan

ROOT = Path(__file__).resolve().parent.parent
STUB = ROOT / "tests" / "fixtures" / "stub_ctrl"
WATCHDOG_TICKS = 40  # hil.scenarios.NODE_ARGS


@pytest.fixture(scope="module")
def hil(tmp_path_factory):
    d = tmp_path_factory.mktemp("hil")
    exes, dbcs = {}, {}
    for fd in (True, False):
        k = "fd" if fd else "classic"
        proto = protocol.build_protocol(fd=fd)
        exes[k] = build_node.build_node(proto, [STUB / "ivc_ctrl.c"], [STUB], d / k).executable
        dbcs[k] = dbc.write_dbc(proto, d / f"bus_{k}.dbc")
    out = d / "results.json"
    r = run_in_vcan([sys.executable, "-m", "hil.scenarios", "--node", str(exes["fd"]), "--node-classic",
                     str(exes["classic"]), "--dbc", str(dbcs["fd"]), "--dbc-classic", str(dbcs["classic"]),
                     "--out", str(out), "--workdir", str(d)], cwd=str(ROOT), timeout=240)
    assert r.returncode == 0, f"scenario run failed ({r.path}):\n{r.stdout}\n{r.stderr}"
    res = json.loads(out.read_text())
    res["_run"] = {"path": r.path, "boot_s": r.boot_s, "wall_s": r.wall_s, "cpu": r.cpu}
    print(f"\nHIL via {r.path}: boot {r.boot_s} s, total {r.wall_s:.1f} s")
    return res


def test_uml_guest_pinned_to_one_allowed_cpu(hil):
    run = hil["_run"]
    if run["path"] == "User-Mode Linux":   # a native vcan runs the workload as it is
        assert run["cpu"] in os.sched_getaffinity(0)
    else:
        assert run["cpu"] is None


def _status(res):
    return res["last_status"]


def _no_fault(res):
    assert all(s != "FAULT" for _, s in res["state_changes"]), res["state_changes"]


@pytest.mark.parametrize("name", ["nominal", "classic_nominal"])
def test_nominal_lockstep(hil, name):
    r = hil[name]
    assert r["missing_replies"] == 0 and r["stale_replies"] == 0
    # each of the harness's receivers starts with one INITIAL frame (E2E: counter adopted)
    assert r["rx_class"]["OK"] + r["rx_class"]["INITIAL"] == r["frames_received"]
    assert r["rx_class"]["INITIAL"] <= len(protocol.build_protocol(fd=name == "nominal").parts)
    st = _status(r)
    for k in ("rx_some_lost", "rej_crc", "rej_sequence", "rej_repeated", "rej_dlc", "rej_unknown_id", "wd_trips"):
        assert st[k] == 0, k
    _no_fault(r)
    assert r["log_check"]["failures"] == [] and r["log_check"]["decoded"] == r["log_check"]["frames"] > 0
    assert r["log_check_asc_frames"] == r["log_check"]["frames"]
    assert r["final_q"][0] == pytest.approx(0.5, abs=0.02) and r["final_q"][1] == pytest.approx(-0.3, abs=0.02)
    assert r["node"]["rc"] == 0


def test_corrupted_frames_rejected_and_counted(hil):
    r = hil["corrupt"]
    n = r["faults_injected"]["corrupt"]
    assert n > 0 and _status(r)["rej_crc"] == n
    assert r["log_check"]["failures"] == []  # structurally decodable; only the CRC is wrong
    assert r["node"]["rc"] == 0


def test_repeated_frames_rejected_and_counted(hil):
    r = hil["repeat"]
    n = r["faults_injected"]["repeat"]
    assert n > 0 and _status(r)["rej_repeated"] == n and _status(r)["rx_some_lost"] == 0
    _no_fault(r)


def test_isolated_drops_tolerated(hil):
    r = hil["drop"]
    n = r["faults_injected"]["drop"]
    assert n > 0 and _status(r)["rx_lost_frames"] == n and _status(r)["rej_sequence"] == 0
    _no_fault(r)


def test_malformed_frames_ignored_and_counted(hil):
    r = hil["malformed"]
    st = _status(r)
    assert st["rej_dlc"] == r["faults_injected"]["malformed_dlc"] > 0
    assert st["rej_unknown_id"] == r["faults_injected"]["malformed_unknown_id"] > 0
    assert r["missing_replies"] == 0
    assert r["log_check"]["failures"] == [] and r["log_check"]["expected_undecodable"] > 0
    _no_fault(r)


def test_delay_and_combined_do_not_crash(hil):
    assert hil["delay"]["node"]["rc"] == 0 and hil["delay"]["stale_replies"] > 0
    r = hil["combined"]
    st = _status(r)
    assert st["rej_crc"] == r["faults_injected"]["corrupt"]
    assert st["rej_dlc"] == r["faults_injected"]["malformed_dlc"]
    assert r["node"]["rc"] == 0 and not r["node"]["killed"]


def test_silence_watchdog_fault_safe_torque_and_enable_recovery(hil):
    r = hil["silence"]
    trace = r["trace"]
    first_silent = next(row["tick"] for row in trace if row.get("silent"))
    fault_tick = next(k for k, s in r["state_changes"] if s == "FAULT")
    # The node's watchdog runs on its own clock, so the bound is checked in wall time: FAULT must
    # arrive no earlier than WATCHDOG_TICKS node periods after the last sensor frame and within
    # the bound plus scheduling slack (UML's timers overshoot by up to a few ms).
    period = 0.005
    after = r["first_fault"]["after_last_sensor_s"] / period
    print(f"\nwatchdog: FAULT {after:.2f} node ticks after the last sensor frame (bound {WATCHDOG_TICKS})")
    assert WATCHDOG_TICKS - 0.5 <= after <= WATCHDOG_TICKS + 2.0, after
    assert first_silent <= fault_tick <= first_silent + WATCHDOG_TICKS + 2, (first_silent, fault_tick)
    assert trace[fault_tick]["u0"] == 0.0 and trace[fault_tick]["u1"] == 0.0  # safe torque
    assert _status(r)["wd_trips"] == 1
    # 'start' at tick 280 must not leave FAULT; only 'enable' at 300 does; start at 310 moves again
    states_after = [(k, s) for k, s in r["state_changes"] if k > fault_tick]
    assert states_after[0][1] == "IDLE" and states_after[0][0] >= 300
    assert ("MOVE" in [s for k, s in states_after if k >= 310])
    assert all(row["state"] == "FAULT" for row in trace[fault_tick:300])


def test_sigterm_clean_exit(hil):
    r = hil["sigterm"]
    assert r["rc"] == 0 and not r["killed"] and r["stop_s"] < 1.0 and "stopped (signal)" in r["stderr"]


def test_missing_interface_clear_error(hil):
    r = hil["missing_iface"]
    assert r["rc"] == 3
    assert "nosuchcan0" in r["stderr"] and "does not exist" in r["stderr"] and "ip link add" in r["stderr"]
    assert "nosuchcan0" in r["python_error"] and "ip link add" in r["python_error"]


@pytest.mark.parametrize("name", ["realtime", "realtime_250"])
def test_realtime_measured(hil, name):
    # Measured, not assumed: inside UML (one vCPU, coarse timers) 1 kHz misses many deadlines;
    # the test checks the measurement works and the loop stays closed, and prints the figures.
    r = hil[name]
    print(f"\n{name} via {hil['_run']['path']} at {r['rate_hz']:g} Hz: latency us {r['latency_us']}, "
          f"missed {r['missed_deadlines']}/{r['n_ticks']}, send jitter us {r['send_jitter_us']}, lateness us {r['send_lateness_us']}")
    assert r["replies"] > 0
    lat = r["latency_us"]
    assert 0 < lat["min"] and lat["max"] < 1e6 * (r["n_ticks"] / r["rate_hz"] + 5.0)   # causal, within the run
    assert r["node"]["rc"] == 0
