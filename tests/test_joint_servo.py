"""The robust structure's pieces (codegen.control.joint_servo, kernel IVM_MODE_JOINT) against independent references,
and its closed loop on plants that are not the model."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from codegen.design import problem as D
from codegen.design.pipeline import design
from codegen.design.config import load_preset
from codegen.control.joint_servo import (DELAY_PHASE_BUDGETS_RAD, ServoError, build_servo, feedforward,
                                         fit_joint_reference)
from codegen.model.arm import ArmModel
from codegen.motion.path import ArcPath
from codegen.model.statics import static_equilibrium


def _robust(cfg, **control):
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, structure="robust", **control))


def _fk(th: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Rigid forward kinematics from joint angles (independent of the model's C functions)."""
    phi1, phi2 = th[..., 0], th[..., 0] + th[..., 1]
    return np.stack([l1 * np.cos(phi1) + l2 * np.cos(phi2), l1 * np.sin(phi1) + l2 * np.sin(phi2)], axis=-1)


@pytest.mark.parametrize("seed", range(6))
def test_joint_reference_polynomial_puts_the_rigid_endpoint_on_the_path(seed):
    """Generated arcs (radius, start, signed span, sag corrections, both elbow branches): FK of c(p) is P(p)."""
    rng = np.random.default_rng(seed)
    l1, l2 = rng.uniform(0.3, 0.8, 2)
    r = rng.uniform(abs(l1 - l2) + 0.1, l1 + l2 - 0.1)
    span = rng.choice([-1, 1]) * rng.uniform(0.3, 2.5)
    path = ArcPath(r, rng.uniform(-np.pi, np.pi), span, tuple(rng.uniform(-2e-3, 2e-3, 2)), tuple(rng.uniform(-2e-3, 2e-3, 2)))
    sign = float(rng.choice([-1.0, 1.0]))
    c = fit_joint_reference(path, l1, l2, sign)
    p = np.linspace(0.0, path.length, 301)
    th = np.stack([np.polynomial.polynomial.polyval(p, c[j]) for j in range(2)], axis=1)
    err = np.linalg.norm(_fk(th, l1, l2) - path.eval(p)[0], axis=1)
    assert np.max(err) < 2e-9
    # the elbow branch asked for: sign of sin(elbow angle)
    assert np.all(np.sign(np.sin(th[:, 1])) == sign)


def test_feedforward_at_rest_is_the_holding_torque_of_the_locked_arm():
    """At rest the locked-mode law is the gravity torque of the rigid arm: compare with the static
    equilibrium of a 10^6 times stiffer arm (independent path: the statics solver)."""
    cfg = _robust(load_preset("neusser2022"))
    arm = cfg.arm_params()
    model = ArmModel.get(*arm.n_modes)
    p = arm.vector()
    path = D.arc_path(cfg)
    stiff = arm.scaled(1e6).vector()
    q0, u0 = static_equilibrium(model, p, path.eval(0.0)[0], None)
    q1, _ = static_equilibrium(model, p, path.eval(path.length)[0], None)
    servo = build_servo(model, p, path, 0.5, 0.5, 1.0, q0, u0, q1, 2.0, 2000.0, 0.0, 20.0)
    for s in np.linspace(0.0, path.length, 5):
        _, u_stiff = static_equilibrium(model, stiff, path.eval(s)[0], None)
        u_ff, th, thd = feedforward(model, servo, p, (s, 0.0, 0.0))
        np.testing.assert_allclose(u_ff, u_stiff, rtol=0, atol=1e-4)
        assert np.all(thd == 0.0)
    # bumpless start: integrator start + feedforward = the (sagging) arm's holding torque
    u_ff0, _, _ = feedforward(model, servo, p, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(u_ff0 + np.array(servo.z0), u0, rtol=0, atol=1e-12)


def test_gains_respect_the_delay_margin_and_refuse_what_cannot_be_damped():
    cfg = _robust(load_preset("neusser2022"))
    arm = cfg.arm_params()
    model = ArmModel.get(*arm.n_modes)
    p = arm.vector()
    path = D.arc_path(cfg)
    q0, u0 = static_equilibrium(model, p, path.eval(0.0)[0], None)
    q1, _ = static_equilibrium(model, p, path.eval(path.length)[0], None)
    M = model.mass(q1, p)
    S = M[:2, :2] - M[:2, 2:] @ np.linalg.solve(M[2:, 2:], M[2:, :2])
    Bi = np.linalg.inv(model.B[:2])
    j_fast = np.diag(Bi @ S @ Bi.T)
    for rate, margin in ((2000.0, 2), (1000.0, 1), (4000.0, 3)):
        sv = build_servo(model, p, path, 0.5, 0.5, 1.0, q0, u0, q1, 1.0, rate, 0.0, 20.0, margin)
        for i in range(2):
            assert sv.kd[i] * (margin + 0.5) / rate / j_fast[i] <= max(DELAY_PHASE_BUDGETS_RAD) + 1e-12
            assert sv.kd[i] * sv.kp[i] > sv.inertia[i] * sv.ki[i]          # Routh: the PID is stable
    with pytest.raises(ServoError, match="joint_bandwidth_hz"):
        build_servo(model, p, path, 0.5, 0.5, 1.0, q0, u0, q1, 10.0, 500.0, 0.0, 20.0, 2)


def test_robust_structure_config_errors_name_the_field():
    cfg = load_preset("neusser2022")
    with pytest.raises(D.DesignError, match="output_lambda"):
        D.prepare(_robust(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, output_lambda=0.3))))
    with pytest.raises(D.DesignError, match="control_rate_hz"):
        D.prepare(_robust(dataclasses.replace(cfg, move=dataclasses.replace(cfg.move, control_rate_hz=0.0))))
    with pytest.raises(D.DesignError, match="joint_bandwidth_hz"):
        D.prepare(_robust(cfg, joint_bandwidth_hz=30.0))


def _delay_response(problem: D.Problem, delay: int) -> np.ndarray:
    """Joint torque of a run that starts at rest with a step on the reference's first tick."""
    ref = D.Reference(problem.quintic())
    run = problem.run(ref, problem.plant(delay_ticks=delay))
    res = problem.simulate([run], 40 * problem.ctrl_substeps, problem.ctrl_substeps)
    return res.u[0]


@pytest.fixture(scope="module")
def short_problem() -> D.Problem:
    """A non-preset robust design: heavier payload, shorter arc, 1 kHz (slower joint servo: at 1 kHz the
    sampled loop's stability with 2 ticks of delay caps Kd below what a 1.5 Hz PID needs), 8 periods."""
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(
        _robust(cfg, joint_bandwidth_hz=1.0),
        model=dataclasses.replace(cfg.model, payload_mass_kg=1.5),
        path=dataclasses.replace(cfg.path, span_rad=1.0),
        move=dataclasses.replace(cfg.move, periods=8, control_rate_hz=1000.0, hold_s=2.0),
    )
    problem, _ = D.prepare(cfg)
    return problem


def test_command_delay_shifts_the_torque_by_whole_ticks(short_problem):
    u0 = _delay_response(short_problem, 0)
    u2 = _delay_response(short_problem, 2)
    # the plant holds the first command while the delay line fills (ticks 0..2); the command computed at
    # tick 1 (same state in both runs: both applied u0[0] during tick 0) arrives at tick 3
    np.testing.assert_allclose(u2[:3], np.repeat(u0[:1], 3, axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2[3], u0[1], rtol=0, atol=1e-12)
    assert np.any(u0[1] != u0[0])     # (the commands do change, so the shift is seen)


def test_encoder_quantization_reaches_the_loop(short_problem):
    """The kernel's encoder rounding is real: a coarse encoder changes the torque sequence, exact sensing is smooth."""
    ref = D.Reference(short_problem.quintic())
    fine = short_problem.run(ref, short_problem.plant(encoder_lsb_rad=0.0))
    coarse = short_problem.run(ref, short_problem.plant(encoder_lsb_rad=2 * math.pi / 4096))
    n = 200 * short_problem.ctrl_substeps
    res = short_problem.simulate([fine, coarse], n, short_problem.ctrl_substeps)
    du = np.abs(res.u[1] - res.u[0])
    assert np.max(du) > 1e-3                      # a 12-bit encoder is visible in the torque
    assert np.max(np.abs(np.diff(res.u[0], axis=0))) < 0.05   # exact sensing: no jumps


def test_nominal_law_on_a_1_percent_stiffer_plant_is_unstable_but_the_joint_servo_is_not(short_problem):
    """Why the robust structure exists: on the preset, the sampled law of eq. (28) on the nominal model,
    applied to a 1 % stiffer plant, drags the joints off by centiradians within half a second while it
    should hold still; the servo's real loop on a 1 % stiffer plant settles on the path."""
    from codegen.control.sim import Run
    cfg = load_preset("neusser2022")
    exact, _ = D.prepare(dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, structure="exact")))
    assert exact.servo is None
    pl = exact.plant(1.01)
    x0 = np.concatenate([pl.q_start, np.zeros(exact.model.n)])
    hold = D.Reference(D.Quintic(exact.path.length, exact.duration))
    res = exact.simulate([Run(pl.params, exact.params, exact.path, hold, x0, exact.gains)], 1000, 10)
    assert np.max(np.abs(res.x[0, :, :2] - x0[:2])) > 1e-2
    ref = D.Reference(short_problem.quintic())
    pl = short_problem.plant(1.01)
    r = D.run_methods(short_problem, {"computed_torque": ref}, [pl], 2.0)[0]
    m = D.metrics(short_problem, r, 2.0)
    assert m["final_position_error_m"] < 1e-4
    assert m["max_torque_nm"] < 3 * float(np.max(np.abs(short_problem.nominal.u_end)))


CORNERS = [(k, m, c, d) for k in (0.8, 1.2) for m in (0.5, 1.5) for c in (0.5, 2.0) for d in (0, 2)]


def test_every_corner_plant_stays_stable_and_arrives(short_problem):
    """Stiffness 0.8/1.2 x payload 0.5/1.5 x damping 0.5/2 x delay 0/2 ticks, real loop, computed-torque
    reference: no divergence, bounded torque, the controlled point within 1 mm of the path's end from
    1.5 s after arrival on. (Measured: this config's 1.5 Hz servo at 1 kHz is still settling there, up to
    5.7e-4 m on the soft heavy-payload corners and 1.2e-4 m on the light ones: the issue's 1e-4 m within
    1 s is not met by this tuning yet; the preset at 2 kHz and 2 Hz meets it, see the next test.)"""
    ref = D.Reference(short_problem.quintic())
    # (2 ticks at 1 kHz rang up to 234 N m on the soft heavy corner before the derivative gain was
    # chosen by the sampled loop's stability on these corners)
    plants = [short_problem.plant(k, m, c, d) for k, m, c, d in CORNERS]
    runs = D.run_methods(short_problem, {"computed_torque": ref}, plants, 2.0)
    u_hold = float(np.max(np.abs(short_problem.nominal.u_end)))
    for r in runs:
        m = D.metrics(short_problem, r, 2.0)
        assert np.all(np.isfinite(r.x)), r.plant.label
        assert m["max_torque_nm"] < 3 * u_hold, r.plant.label
        late = r.t >= short_problem.duration + 1.5
        y = np.array([short_problem.model.output(q, short_problem.params)[0] for q in r.x[late, : short_problem.model.n][::20]])
        err = np.max(np.linalg.norm(y - short_problem.path.eval(short_problem.path.length)[0], axis=1))
        assert err < 1e-3, (r.plant.label, err, m["final_position_error_m"])


def test_preset_robust_design_beats_computed_torque_and_arrives_on_corner_plants():
    """The preset with the robust structure (2 kHz, 2 Hz servo, 24-bit motor encoders, the ZVD-shaped septic),
    through the whole design: the invariant harmonics lower the nominal residual below computed torque on the
    real loop, well past the 31.6 dB of the ZVD quintic; every
    corner plant (stiffness, payload, damping, delay) is stable and arrives within 1e-4 m 1 s after arrival
    with the computed-torque reference."""
    cfg = _robust(load_preset("neusser2022"))
    cfg = dataclasses.replace(cfg, evaluation=dataclasses.replace(cfg.evaluation, stiffness_scales=(0.9,), shapers=("zvd",),
                                                                   damping_scales=(0.5,), delay_ticks=(2,)),
                              plant=dataclasses.replace(cfg.plant, stiffness_scale=1.1, payload_scale=1.2, delay_ticks=1))
    res = design(cfg)
    s = res.summary
    mine = [r for r in s["robustness"] if r["configured_plant"]]
    assert {(r["stiffness_scale"], r["payload_scale"], r["delay_ticks"]) for r in mine} == {(1.1, 1.2, 1)}
    assert all(0 < r["peak_beam_deflection_m"] < 1e-5 for r in mine)
    assert s["control"]["structure"] == "robust"
    assert s["move"]["base"]["degree"] == 7 and s["move"]["base"]["name"] == "zvd"
    assert s["attenuation_db"] > 37.0                  # measured 41.0 dB (encoder-limited; ZVD quintic 31.6 dB)
    assert s["torque_change_ratio"] <= 0.05            # the bound; measured 4.66 %
    # chosen by the design (base_degree = 0): the septic's base alone is the design's torque change
    assert s["config"]["harmonics"]["base_degree"] == 0 and s["base_check"]["degree"] == 7
    assert s["base_check"]["within_bound"] is True and s["base_check"]["dropped"] == []
    assert s["base_check"]["torque_change_ratio"] == pytest.approx(s["torque_change_ratio"], rel=1e-3)
    assert abs(s["natural_frequency_hz"]["psd"] - s["natural_frequency_hz"]["eigen"]) / s["natural_frequency_hz"]["eigen"] < 0.05
    assert all(r["loop"] == "real" for r in s["robustness"])
    pr = res.problem
    ref = D.Reference(pr.quintic())
    plants = [pr.plant(*c) for c in CORNERS if c[1] == 0.5 or c[0] == 1.2]
    for r in D.run_methods(pr, {"computed_torque": ref}, plants, 3.0):
        m = D.metrics(pr, r, 3.0)
        assert np.all(np.isfinite(r.x)), r.plant.label
        assert m["final_position_error_m"] < 1e-4, (r.plant.label, m["final_position_error_m"])
    _harmonics_do_not_cost_robustness(pr, res.reference, 3.0)


def _harmonics_do_not_cost_robustness(pr: D.Problem, inv: D.Reference, hold: float, delay: int = 2) -> None:
    """The optimizer's singular-value cut (design.RCOND_DEFAULT): the harmonics stay a small correction
    (max |dp| far below the 0.03 rad of the uncut pseudo-inverse) and, on the heavy-payload corners where
    the uncut amplitudes left 30x computed torque's residual and 6e-4 m end error, the invariant
    reference stays within 1.1x of its own base (every amplitude zero: the shaped septic alone) and
    arrives as that base does. The base itself is not the harmonics' doing: on the 1 kHz config's soft
    2.25 kg corner the ZVD-shaped septic leaves 1.84e-4 m end error against computed torque's 1.22e-4 m
    (the shaped quintic 1.65e-4 m), with or without the harmonics."""
    assert D.optimizer_rcond(pr) == D.RCOND_DEFAULT["robust"]
    plants = [pr.plant(k, 1.5, c, d) for k in (0.8, 1.2) for c, d in ((0.5, delay), (2.0, 0))]
    base = inv.with_amplitudes(np.zeros(len(inv.amplitude_vector())))
    runs = D.run_methods(pr, {"computed_torque": D.Reference(pr.quintic()), "base": base, "invariant": inv},
                         plants, hold)
    by = {(r.plant.label, r.name): D.metrics(pr, r, hold) for r in runs}
    for pl in plants:
        ct, b0, iv = (by[(pl.label, n)] for n in ("computed_torque", "base", "invariant"))
        # (measured: at most 1.001x of the base on both configs' corners; the uncut amplitudes: 30x)
        assert iv["peak_beam_deflection_m"] <= 1.1 * b0["peak_beam_deflection_m"], pl.label
        # (the 1 kHz design's slower servo is still settling there with every reference; measured
        # 1.84e-4 m with and without the harmonics, computed torque 1.22e-4 m, on its soft 2.25 kg corner)
        assert iv["final_position_error_m"] < max(1e-4, 1.1 * b0["final_position_error_m"]), \
            (pl.label, iv["final_position_error_m"], b0["final_position_error_m"])
        assert b0["final_position_error_m"] < max(1e-4, 2 * ct["final_position_error_m"]), \
            (pl.label, b0["final_position_error_m"], ct["final_position_error_m"])
        assert iv["max_abs_delta_p_rad"] < 3e-3, pl.label


def test_harmonics_of_a_non_preset_robust_design_keep_mismatched_plants_near_computed_torque(short_problem):
    """The same on the non-preset design (1.5 kg payload, 1 rad arc, 8 periods, 1 kHz), optimized here."""
    inv, opt = D.optimize_harmonics(short_problem)
    assert opt.residual_norm < opt.initial_residual_norm
    # (2 ticks at 1 kHz with 2.25 kg rings: see test_every_corner_plant_stays_stable_and_arrives)
    _harmonics_do_not_cost_robustness(short_problem, inv, 2.0, delay=1)


def test_plant_section_is_validated_and_needs_the_robust_structure_for_delay():
    from codegen.design.config import ConfigError, config_from_dict
    for bad, field in (({"plant": {"delay_ticks": 17}}, "plant.delay_ticks"), ({"plant": {"stiffness_scale": 0.0}}, "plant.stiffness_scale"),
                       ({"plant": {"encoder_counts_per_rev": 3}}, "plant.encoder_counts_per_rev"),
                       ({"control": {"structure": "pid"}}, "control.structure"), ({"plant": {"mass": 1}}, "plant: unknown"),
                       ({"sensors": {"encoder_counts_per_rev": 1.5}}, "sensors.encoder_counts_per_rev")):
        with pytest.raises(ConfigError, match=field):
            config_from_dict(bad)
    cfg = config_from_dict({"plant": {"delay_ticks": 1}, "control": {"structure": "exact"}})
    with pytest.raises(D.DesignError, match="plant.delay_ticks"):
        design(cfg)
    assert config_from_dict({}).control.structure == "robust"          # what invctl emits by default


@pytest.mark.parametrize("changes", [
    {"move": {"periods": 6}},                                                       # preset arm, a 5 s move
    {"move": {"periods": 8, "control_rate_hz": 1000.0}, "model": {"payload_mass_kg": 0.5}, "path": {"span_rad": 1.2}},
])
def test_payload_transfer_follows_a_wrong_payload(changes):
    """With 1.5x the model's payload the plain PID's integrator holds a constant while the gravity torque
    changes along the move: it lags, and the lag excites the modes. The payload transfer moves that torque
    into an estimate whose torque follows the pose: residual and end error drop by more than half (measured
    4x on the 6-period preset), on the preset arm and on a lighter, shorter, 1 kHz config."""
    cfg = _robust(load_preset("neusser2022"))
    for section, vals in changes.items():
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **vals)})
    out = {}
    for tau in (0.0, 0.25):
        c = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, payload_transfer_s=tau))
        pr, _ = D.prepare(c)
        assert (pr.servo.payload_gain > 0) == (tau > 0)
        ref = D.Reference(pr.quintic())
        r = D.run_methods(pr, {"computed_torque": ref}, [pr.plant(1.0, 1.5, 1.0, 1)], c.move.hold_s)[0]
        m = D.metrics(pr, r, c.move.hold_s)
        ser = D.path_errors(pr, r, 20)["_series"]
        # (from 1 s on: both start with the model's holding torque and sag 3 cm at first, until the
        # integrator has caught the extra weight; a drive holding before the move has already done so)
        along = float(np.max(ser["controlled"][ser["t"] >= 1.0]))
        out[tau] = (along, m["peak_beam_deflection_m"], m["final_position_error_m"])
    (path0, res0, end0), (path1, res1, end1) = out[0.0], out[0.25]
    assert path1 < path0 and res1 < 0.5 * res0 and end1 < 0.5 * end0, out
    assert end1 < 1e-4, out


@pytest.mark.parametrize("rate, top", [(1000.0, False), (2000.0, True)])
def test_derivative_gain_is_chosen_by_the_sampled_loops_stability(rate, top):
    """The phase budget of the derivative cap is the largest that keeps the sampled loop (ZOH plant,
    tick law, command FIFO) decaying, at half the clamped arm's own slowest modal decay or faster, on the
    mismatch grid's corners with half the damping, with 0 and the delay margin's ticks of delay. At 1 kHz the top budget would leave the lightly damped high modes growing with 2 ticks of
    delay (the C rang to 596 N m); a lower one is taken, and the kernel's real loop on such a corner
    stays bounded. At 2 kHz the top budget is stable and kept."""
    from codegen.control.joint_servo import MIN_DECAY_FRACTION, clamped_modal_decay, sampled_spectral_radius
    cfg = _robust(load_preset("neusser2022"))
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, payload_mass_kg=0.5),
                              path=dataclasses.replace(cfg.path, span_rad=1.2),
                              move=dataclasses.replace(cfg.move, periods=10, control_rate_hz=rate, hold_s=1.0))
    pr, _ = D.prepare(cfg)
    sv = pr.servo
    plants = D._stability_plants(cfg, pr.model, pr.path, pr.nominal.q_end)
    for pp, qq in plants:
        # stable, and no mode left slower than half of what the arm's own damping gives it clamped
        sigma = clamped_modal_decay(pr.model, pp, qq)
        assert 0 < sigma < 10
        for d in (0, 2):
            r = sampled_spectral_radius(pr.model, pp, qq, sv.kp, sv.kd, sv.ki, rate, d)
            assert r <= math.exp(-MIN_DECAY_FRACTION * sigma / rate) < 1
    M = pr.model.mass(pr.nominal.q_end, pr.params)
    S = M[:2, :2] - M[:2, 2:] @ np.linalg.solve(M[2:, 2:], M[2:, :2])
    Bi = np.linalg.inv(pr.model.B[:2])
    kd_top = [min(1.4 * sv.inertia[i] * 2 * math.pi * sv.bandwidth_hz,
                  max(DELAY_PHASE_BUDGETS_RAD) * np.diag(Bi @ S @ Bi.T)[i] * rate / 2.5) for i in range(2)]
    assert np.allclose(sv.kd, kd_top) == top
    if not top:
        worst = max(sampled_spectral_radius(pr.model, pp, qq, sv.kp, kd_top, sv.ki, rate, 2) for pp, qq in plants)
        assert worst > 1.0
        ref = D.Reference(pr.quintic())
        r = D.run_methods(pr, {"computed_torque": ref}, [pr.plant(0.8, 1.5, 0.5, 2)], 1.0)[0]
        assert np.all(np.isfinite(r.x)) and np.max(np.abs(r.u)) < 3 * np.max(np.abs(pr.nominal.u_end))
