"""``control.joint_bandwidth_hz = 0`` (the default): the joint servo's bandwidth chosen by the design.

The largest of ``JOINT_BANDWIDTHS_HZ`` whose servo builds (the sampled loop's delay margin) and whose
nominal harmonics leave the controlled point within verify's end-error bound on verify's corner plants
(stiffness 0.8/1.2 x payload 0.5/1.5, half damping, the delay margin). A heavy payload on a short move is
where a 2 Hz servo leaves its coupled first mode swinging 1 s after arrival.
"""
from __future__ import annotations

import dataclasses

import pytest

from codegen.control.arrival import END_ERROR_BOUND_M
from codegen.design import problem as D
from codegen.design.config import ConfigError, config_from_dict, load_preset
from codegen.design.pipeline import corner_end_errors, design

EVAL = {"stiffness_scales": [1.1], "shapers": ["zvd"], "damping_scales": [0.5], "delay_ticks": [2]}


def _heavy(**control) -> dict:
    """2.5 kg on a 0.8 rad, 6-period move at 2 kHz: 2 Hz leaves 2.6e-3 m at the corners (measured)."""
    return {"model": {"payload_mass_kg": 2.5}, "path": {"span_rad": 0.8},
            "move": {"periods": 6, "hold_s": 2.0}, "evaluation": EVAL, "control": control}


@pytest.mark.parametrize("value", [-1.0, 0.05, 200.0])
def test_bandwidth_out_of_range_names_the_field(value):
    with pytest.raises(ConfigError, match="control.joint_bandwidth_hz"):
        config_from_dict({"control": {"joint_bandwidth_hz": value}})


def test_automatic_is_the_default_and_explicit_values_pass():
    assert load_preset("neusser2022").control.joint_bandwidth_hz == 0.0
    assert config_from_dict({"control": {"joint_bandwidth_hz": 1.5}}).control.joint_bandwidth_hz == 1.5


@pytest.mark.parametrize("rate", [1000.0, 1500.0])
def test_automatic_skips_the_bandwidths_the_servo_refuses(rate):
    """The preset at 1 kHz refuses a 2 Hz servo (derivative gain capped by the delay margin): the
    automatic choice takes the next one that builds, names the refused ones, and the problem's config
    carries the chosen value, so an explicit config of that value builds the same servo."""
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(cfg, move=dataclasses.replace(cfg.move, control_rate_hz=rate))
    problem, diag = D.prepare(cfg)
    bw = problem.servo.bandwidth_hz
    assert bw in D.JOINT_BANDWIDTHS_HZ
    assert problem.config.control.joint_bandwidth_hz == bw
    refused = diag["bandwidth_trials"]
    assert [t["bandwidth_hz"] for t in refused] == [b for b in D.JOINT_BANDWIDTHS_HZ if b > bw]
    for t in refused:
        assert "control.joint_bandwidth_hz" in t["refused"]
        with pytest.raises(D.DesignError, match="control.joint_bandwidth_hz"):
            D.prepare(dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, joint_bandwidth_hz=t["bandwidth_hz"])))
    if rate == 1000.0:
        assert refused, "the preset's 2 Hz servo at 1 kHz was refused when this test was written"
    explicit, _ = D.prepare(problem.config)
    assert explicit.servo.kd == problem.servo.kd and explicit.servo.kp == problem.servo.kp


def test_no_usable_bandwidth_is_a_clear_error():
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(cfg, move=dataclasses.replace(cfg.move, control_rate_hz=400.0))
    with pytest.raises(D.DesignError, match=r"control.joint_bandwidth_hz = 0 \(automatic\)"):
        D.prepare(cfg)


@pytest.fixture(scope="module")
def heavy_auto():
    said = []
    return design(config_from_dict(_heavy(), name="heavy"), said.append), said


def test_automatic_drops_bandwidths_that_leave_the_corners_swinging(heavy_auto):
    res, said = heavy_auto
    sc = res.to_json()["servo_check"]
    bw = sc["bandwidth_hz"]
    assert sc["automatic"] and sc["within_bound"]
    assert sc["worst_final_position_error_m"] <= END_ERROR_BOUND_M
    assert res.problem.servo.bandwidth_hz == bw == res.to_json()["control"]["servo"]["bandwidth_hz"]
    # the design's config record keeps what was asked for: automatic
    assert res.to_json()["config"]["control"]["joint_bandwidth_hz"] == 0.0
    dropped = [d for d in sc["dropped"] if "corner_end_error_m" in d]
    assert dropped, "2 Hz left this config's corners swinging when this test was written"
    assert all(d["corner_end_error_m"] > END_ERROR_BOUND_M and d["bandwidth_hz"] > bw for d in dropped)
    assert [d["bandwidth_hz"] for d in sc["dropped"]] == [b for b in D.JOINT_BANDWIDTHS_HZ if b > bw]
    assert sum("trying a lower bandwidth" in s for s in said) == len(dropped)
    assert max(c["final_position_error_m"] for c in sc["corners"]) == sc["worst_final_position_error_m"]
    assert {(c["stiffness_scale"], c["payload_scale"], c["damping_scale"], c["delay_ticks"]) for c in sc["corners"]} == \
        {(k, m, c, 2) for k, m, c in D.STABILITY_CORNERS}


def test_an_explicit_bandwidth_is_kept_and_its_excess_reported(heavy_auto):
    """The same config with the first dropped bandwidth asked for explicitly: kept, the same corner figure
    (the check is deterministic), not within the bound, and a warning that verify will fail."""
    res, _ = heavy_auto
    first = res.to_json()["servo_check"]["dropped"][0]
    said = []
    ex = design(config_from_dict(_heavy(joint_bandwidth_hz=first["bandwidth_hz"]), name="heavy"), said.append)
    sc = ex.to_json()["servo_check"]
    assert not sc["automatic"] and not sc["within_bound"] and sc["dropped"] == []
    assert sc["bandwidth_hz"] == first["bandwidth_hz"]
    assert sc["worst_final_position_error_m"] == first["corner_end_error_m"]
    assert any(s.startswith("warning: control.joint_bandwidth_hz") and "invctl verify" in s for s in said)


def test_corner_check_is_the_design_loop_on_those_plants(heavy_auto):
    """corner_end_errors is metrics' end error of the invariant reference on each corner plant, on the
    sensitivity grid; near the bound that is the design grid's figure to 1 %."""
    res, _ = heavy_auto
    pr = res.problem
    rows = corner_end_errors(pr, res.reference)
    assert rows == res.to_json()["servo_check"]["corners"]
    row = next(r for r in rows if (r["stiffness_scale"], r["payload_scale"]) == (0.8, 1.5))
    hold = pr.config.move.hold_s
    coarse = pr.coarse(pr.config.optimizer.sensitivity_dt_s)
    assert coarse.dt > pr.dt
    for p in (coarse, pr):
        runs = D.run_methods(p, {"invariant": res.reference}, [pr.plant(0.8, 1.5, 0.5, 2)], hold)
        fine = D.metrics(p, runs[0], hold)["final_position_error_m"]
        if p is coarse:
            assert row["final_position_error_m"] == fine
        else:
            assert row["final_position_error_m"] == pytest.approx(fine, rel=0.01)


def test_no_bandwidth_within_the_bound_ends_on_the_closest_with_a_warning():
    """A 2-period move: no automatic bandwidth brings the corners within the bound (measured 7e-4 m at
    best). The design still completes, on the bandwidth whose corners came closest, and says so."""
    said = []
    cfg = config_from_dict({"move": {"periods": 2, "hold_s": 1.0}, "evaluation": EVAL}, name="short")
    sc = design(cfg, said.append).to_json()["servo_check"]
    assert sc["automatic"] and not sc["within_bound"]
    checked = [d["corner_end_error_m"] for d in sc["dropped"] if "corner_end_error_m" in d]
    assert checked and sc["worst_final_position_error_m"] <= min(checked)
    assert all(e > END_ERROR_BOUND_M for e in checked)
    assert any("this one came closest" in s for s in said)


def test_report_says_how_the_bandwidth_was_chosen(heavy_auto):
    from codegen.report.design_report import report_markdown
    res, _ = heavy_auto
    sc = res.to_json()["servo_check"]
    md = report_markdown(res)
    assert f"Bandwidth {sc['bandwidth_hz']:g} Hz (chosen by the design" in md
    assert f"{sc['worst_final_position_error_m']:.2g} m from the path's end" in md
    for d in sc["dropped"]:
        assert f"{d['bandwidth_hz']:g} Hz (" in md
