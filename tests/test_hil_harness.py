"""`invctl hil` outcome rules (hil.harness.outcome_error) and the CLI's report, without a HIL run.

Audit: `invctl hil --fault drop:0.02` faulted and still exited 0 printing "path error nan m".
The real run is tests/test_hil_flexarm.py::test_unexpected_fault_fails_loudly.
"""
from __future__ import annotations

import math
import random

import pytest

from codegen import cli
from hil import harness
from hil.protocol import FAULT_REASONS

RATE = 2000.0


def _result(changes, reason=None):
    ff = None
    fault = next((k for k, s in changes if s == "FAULT"), None)
    if fault is not None:
        ff = {"tick": fault, "reason": reason}
    return {"state_changes": changes, "first_fault": ff, "node_status": {"fault_reason": 0}}


@pytest.mark.parametrize("seed", range(20))
def test_any_fault_without_a_scenario_that_expects_it_fails_naming_reason_and_tick(seed):
    rng = random.Random(seed)
    spec = rng.choice([None, "drop:0.02", "corrupt:0.05,repeat:0.01", "delay:3", "silence:1.0-1.05"])  # 100 < 200 ticks
    move, hold = 10, 10 + rng.randrange(100, 4000)
    fault = rng.randrange(move, hold + 2000)
    reason = rng.choice([r for r in FAULT_REASONS.values() if r != "NONE"])
    changes = [(0, "IDLE"), (move, "MOVE")] + ([(hold, "HOLD")] if fault > hold else []) + [(fault, "FAULT")]
    err = harness.outcome_error(_result(changes, reason), spec, RATE)
    assert err is not None
    assert f"FAULT ({reason}) at tick {fault}" in err
    assert ("before finishing the move" in err) == (fault <= hold)
    clean = [(0, "IDLE"), (move, "MOVE"), (hold, "HOLD")]
    assert harness.outcome_error(_result(clean), spec, RATE) is None


def test_silence_scenario_expects_a_watchdog_fault():
    spec = "silence:2.0-2.3"                      # 600 ticks >= 200: the watchdog must trip
    assert harness.expected_fault(spec, RATE) == {"reason": "WATCHDOG", "not_before_tick": 4000}
    ok = [(0, "IDLE"), (10, "MOVE"), (3000, "HOLD"), (4200, "FAULT")]
    assert harness.outcome_error(_result(ok, "WATCHDOG"), spec, RATE) is None
    err = harness.outcome_error(_result(ok, "SATURATION"), spec, RATE)
    assert "FAULT (SATURATION) at tick 4200" in err and "expected WATCHDOG" in err
    early = [(0, "IDLE"), (10, "MOVE"), (3000, "FAULT")]
    assert "tick 3000, before finishing the move" in harness.outcome_error(_result(early, "WATCHDOG"), spec, RATE)
    none = [(0, "IDLE"), (10, "MOVE"), (3000, "HOLD")]
    assert "never faulted" in harness.outcome_error(_result(none), spec, RATE)
    assert "never entered MOVE" in harness.outcome_error(_result([(0, "IDLE")]), None, RATE)


@pytest.mark.parametrize("gap_ms,reason,stall", [(150.0, "WATCHDOG", True), (99.0, "WATCHDOG", False),
                                                  (150.0, "SATURATION", False), (None, "WATCHDOG", False)])
def test_realtime_watchdog_after_a_host_stall_is_named(gap_ms, reason, stall):
    """A realtime watchdog fault preceded by a pause of the plant loop itself at least the watchdog
    span (0.1 s here) is a host stall, and the message says so; it still fails the run."""
    r = _result([(0, "IDLE"), (10, "MOVE"), (14, "FAULT")], reason)
    r.update(max_send_gap_to_fault_ms=gap_ms, watchdog_s=0.1)
    err = harness.outcome_error(r, None, RATE)
    assert "FAULT (" + reason + ") at tick 14" in err
    assert ("host stall" in err) == stall


@pytest.mark.parametrize("miss,named", [(0, True), (4, True), (5, False), (None, False)])
def test_lockstep_fault_after_a_missing_reply_names_it(miss, named):
    """A lock-step fault that a missing command preceded (the plant stepped on the previous torque)
    is named as such; it still fails the run."""
    r = _result([(0, "IDLE"), (4, "FAULT")], "SATURATION")
    r.update(mode="lockstep", frames={"first_missing_reply_tick": miss})
    err = harness.outcome_error(r, None, RATE)
    assert "FAULT (SATURATION) at tick 4" in err
    assert (f"command for tick {miss} did not come back" in err) == named


def test_metrics_never_nan():
    assert harness._finite_or_none({"a": math.nan, "b": 1.0, "c": math.inf, "d": 3}) == {
        "a": None, "b": 1.0, "c": None, "d": 3}


def _fake_result(closed_loop):
    return {"mode": "lockstep", "vcan": "User-Mode Linux", "closed_loop": closed_loop,
            "frames": {"sent": 1, "received": 1, "rx_class": {}},
            "closed_loop_reference": {"design_peak_beam_deflection_m": 1e-3}}


def test_cli_zero_exit_prints_no_nan(monkeypatch, capsys, tmp_path):
    for cl in (None, {"max_path_error_m": 1e-5, "peak_beam_deflection_m": None}):
        monkeypatch.setattr(harness, "run_hil", lambda *a, **k: _fake_result(cl))
        assert cli.main(["hil", str(tmp_path), "--quiet"]) == 0
        out = capsys.readouterr().out
        assert "nan" not in out.lower() and "n/a" in out


def test_cli_failed_run_exits_non_zero_with_the_reason(monkeypatch, capsys, tmp_path):
    def boom(*a, **k):
        raise harness.HilError("HIL run failed: controller FAULT (WATCHDOG) at tick 123, before finishing the move")
    monkeypatch.setattr(harness, "run_hil", boom)
    assert cli.main(["hil", str(tmp_path), "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "FAULT (WATCHDOG) at tick 123" in err
