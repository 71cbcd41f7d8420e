"""HIL with the generated q31 controller as a SocketCAN node against the flexible-arm plant.

Runs for real: on a native vcan where the kernel has one, else inside User-Mode Linux.
A HIL run that cannot run fails (it is never skipped).
"""
from __future__ import annotations

import json
import math
import os

import pytest

from codegen.cli import main

from .fixture_designs import fixture_design



@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    """The exact law's q31 controller (tests/fixtures/design_exact: 6 periods at 2 kHz, 1 s hold)."""
    return fixture_design(tmp_path_factory.mktemp("design_exact"), "design_exact")


@pytest.fixture(scope="module")
def nominal(design_dir):
    assert main(["hil", str(design_dir), "--quiet"]) == 0
    return json.loads((design_dir / "hil" / "hil.json").read_text())


def test_nominal_lockstep(nominal, design_dir):
    r = nominal
    fr = r["frames"]
    assert fr["missing_replies"] == 0 and fr["stale_replies"] == 0
    # each harness receiver starts with one INITIAL frame (E2E: counter adopted, see hil/e2e.py)
    assert fr["rx_class"]["OK"] + fr["rx_class"]["INITIAL"] == fr["received"] > 0
    assert fr["rx_class"]["INITIAL"] <= 4
    # the guest's host CPU is recorded: one this process may use inside UML, none natively
    assert (r["uml_cpu"] in os.sched_getaffinity(0)) if r["vcan"] == "User-Mode Linux" else r["uml_cpu"] is None
    st = r["node_status"]
    for k in ("rej_crc", "rej_sequence", "rej_repeated", "rej_dlc", "rej_unknown_id", "rx_some_lost", "wd_trips"):
        assert st[k] == 0, k
    lc = r["log_check"]
    assert lc["failures"] == [] and lc["decoded"] == lc["frames"] > 2 * r["n_ticks"]
    cl = r["closed_loop"]
    assert cl["max_path_error_m"] < 1e-4
    assert cl["db_vs_design"] <= 3.0, cl        # residual vibration within 3 dB of the offline design
    out = design_dir / "hil"
    for f in ("bus.log", "bus.asc", "bus.dbc", "hil.png", "hil.json"):
        assert (out / f).stat().st_size > 0
    assert (design_dir / "c" / "bus.dbc").is_file()


@pytest.mark.hil
def test_silence_gives_watchdog_fault_with_safe_torque(design_dir, tmp_path):
    # 0.3-0.6 s of the 1.4 s move (600 lock-step ticks of 5 ms: longer than the 1 s watchdog span)
    assert main(["hil", str(design_dir), "--fault", "silence:0.3-0.6", "--duration", "0.8", "--quiet"]) == 0
    r = json.loads((design_dir / "hil" / "hil.json").read_text())
    ff = r["first_fault"]
    assert ff is not None
    # WATCHDOG_TICKS node periods; lock-step runs the node on the harness's 5 ms period
    assert r["node_period_us"] == 5000 and r["watchdog_s"] == pytest.approx(1.0)
    bound_s = r["watchdog_s"]
    # never before the span (the safety property); the lateness is wall-clock scheduling of the
    # node and of this loop: CI measured +53 ms on a loaded host, so a quarter span is allowed,
    # and the fault must fall inside the silence (0.3-0.6 s of move time)
    assert bound_s - 0.005 <= ff["after_last_sensor_s"] <= bound_s + 0.25, ff
    assert 0.3 <= ff["tick"] / r["rate_hz"] <= 0.6, ff
    assert r["node_status"]["wd_trips"] == 1 and r["node_status"]["fault_reason"] == 1   # WATCHDOG
    assert r["state_changes"][-1][1] == "FAULT"   # recovery only through an explicit enable
    assert r["node_exit"]["rc"] == 0


@pytest.mark.hil
def test_unexpected_fault_fails_loudly(design_dir, capsys):
    """Audit: `invctl hil --fault drop:0.02` faulted and still exited 0 printing "path error nan m".

    The generated controller faults (reason WATCHDOG) on a sensor tick that does not advance by
    one, so a lost sensor group during the move is a fault; the run must say so and fail."""
    rc = main(["hil", str(design_dir), "--fault", "drop:0.02", "--duration", "0.5", "--quiet"])
    captured = capsys.readouterr()
    r = json.loads((design_dir / "hil" / "hil.json").read_text())
    assert r["first_fault"] is not None, "no fault with 2 % of the sensor frames dropped"
    assert rc != 0
    assert f"controller FAULT ({r['first_fault']['reason']}) at tick {r['first_fault']['tick']}" in captured.err
    assert "nan" not in captured.out.lower()
    assert r["error"] and all(v is None or math.isfinite(v) for v in (r["closed_loop"] or {}).values()
                              if isinstance(v, float))


def test_bad_inputs_give_clear_errors(design_dir, tmp_path, capsys):
    assert main(["hil", str(design_dir), "--fault", "drop:2"]) == 2
    assert "drop" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["hil", str(empty)]) == 2
    assert "design.json" in capsys.readouterr().err
