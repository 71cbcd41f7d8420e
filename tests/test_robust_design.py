"""Robust invariant design: beats the nominal design off-nominal, keeps invariance, config and JSON."""
from dataclasses import replace

import numpy as np
import pytest

from codegen.design.config import ConfigError, config_from_dict


@pytest.fixture(scope="module")
def short(preset):
    """An 8-period move (half the default) keeps the sensitivities cheap."""
    from codegen.design.problem import prepare
    cfg = replace(preset, move=replace(preset.move, periods=8, dt_s=5e-4, hold_s=2.0))
    return prepare(cfg)[0]


@pytest.fixture(scope="module")
def robust_short(short):
    from codegen.design.robust import robust_design
    rc = replace(short.config.robust, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(1.0,), exchange_rounds=1,
                 extra_k=(1.5,))
    cfg = replace(short.config, robust=replace(rc, enabled=True))
    from codegen.design.problem import prepare
    problem = prepare(cfg)[0]
    return problem, robust_design(problem, cfg.robust)


def test_robust_beats_nominal_on_perturbed_plants(robust_short):
    from codegen.design.problem import metrics, optimize_harmonics, run_methods
    problem, rob = robust_short
    nominal_ref, _ = optimize_harmonics(problem)
    plants = [problem.plant(0.95), problem.plant(1.08)]
    runs = run_methods(problem, {"invariant": nominal_ref, "robust": rob.reference}, plants, 2.0)
    peak = {(r.name, r.plant.label): metrics(problem, r, 2.0)["peak_beam_deflection_m"] for r in runs}
    for pl in plants:
        assert peak[("robust", pl.label)] < 0.2 * peak[("invariant", pl.label)], peak


def test_robust_keeps_invariance_and_move_time(robust_short):
    from codegen.design.problem import Reference
    problem, rob = robust_short
    ref = rob.reference
    assert 1.5 in [h.k for h in ref.harmonics]                    # extra harmonic offered ...
    assert np.any(ref.amplitude_vector() != 0)
    t = np.array([problem.duration, problem.duration + 0.3, problem.duration + 2.0])
    p, pd, pdd = ref.eval(t)
    pa, pda, pdda = Reference(problem.quintic()).eval(t)
    assert np.max(np.abs(p - pa)) < 1e-12 and np.max(np.abs(pd - pda)) < 1e-12 and np.max(np.abs(pdd - pdda)) < 1e-12
    # a sampled controller runs whole control ticks, the last of which holds the move's end; a continuous
    # law's step puts every harmonic's period boundaries (the extra one's too) on the grid
    if problem.ctrl_substeps:
        tick = problem.ctrl_substeps * problem.dt
        assert problem.n_move % problem.ctrl_substeps == 0
        assert problem.n_move * problem.dt - tick < problem.duration <= problem.n_move * problem.dt + 1e-12
    else:
        for h in ref.harmonics:
            steps = h.period / problem.dt
            assert abs(steps - round(steps)) < 1e-6, (h.k, steps)


def test_robust_design_json_and_report(short, tmp_path):
    from codegen.design.pipeline import design
    from codegen.report.design_report import write_design
    cfg = replace(short.config,
                  evaluation=replace(short.config.evaluation, stiffness_scales=(), shapers=()),
                  robust=replace(short.config.robust, enabled=True, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(1.0,),
                                 exchange_rounds=0, screen_stiffness_step=0.1,
                                 sweep_stiffness_scales=(0.8, 1.2), sweep_payload_scales=(0.7, 1.0)))
    res = design(cfg)
    s = res.summary
    rb = s["robust"]
    for key in ("models", "worst_case_peak_beam_deflection_m", "worst_case_below_computed_torque_db",
                "nominal_attenuation_db", "torque_change_ratio", "invariance_error", "harmonics", "verification"):
        assert key in rb
    assert [(m["stiffness_scale"], m["payload_scale"]) for m in rb["models"]] == [(0.9, 1.0), (1.0, 1.0), (1.1, 1.0)]
    assert rb["invariance_error"]["p_end"] < 1e-12 and rb["invariance_error"]["pdot_end"] < 1e-12
    rows = {(r["method"], r["stiffness_scale"], r["payload_scale"]) for r in s["robustness"]}
    for m in ("computed_torque", "invariant", "robust", "zvd", "ei"):
        assert {(m, 0.8, 0.7), (m, 1.2, 1.0), (m, 1.0, 1.0)} <= rows
    assert "robust" in s["residual"]
    assert s["robust"]["nominal_attenuation_db"] >= 40
    write_design(res, tmp_path)
    assert "## Robust invariant design" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "robust.png").stat().st_size > 10_000


def test_robust_config_validation():
    with pytest.raises(ConfigError, match="robust: unknown key"):
        config_from_dict({"robust": {"enable": True}})
    with pytest.raises(ConfigError, match="robust.criterion"):
        config_from_dict({"robust": {"criterion": "best"}})
    with pytest.raises(ConfigError, match="robust.payload_scales"):
        config_from_dict({"robust": {"payload_scales": [0.0]}})
    with pytest.raises(ConfigError, match="robust.max_torque_change"):
        config_from_dict({"robust": {"max_torque_change": 2.0}})
    with pytest.raises(ConfigError, match="robust.sensitivity_dt_s"):
        config_from_dict({"robust": {"sensitivity_dt_s": 0.01}})
    assert config_from_dict({"robust": {"enabled": True}}).robust.enabled


def test_robust_extra_k_must_fit(preset):
    from codegen.design.problem import DesignError, prepare
    cfg = replace(preset, move=replace(preset.move, periods=3), harmonics=replace(preset.harmonics, k=(1.0,)),
                  robust=replace(preset.robust, enabled=True, extra_k=(0.5,)))
    with pytest.raises(DesignError, match="robust.extra_k"):
        prepare(cfg)


def test_the_nominal_optimizers_sensitivity_stands_in_for_the_nominal_model():
    """robust_design(nominal=opt) takes the nominal model's offset and sensitivity from the nominal
    optimizer instead of simulating the same runs again (robust structure, 1 kHz, 6 periods): the
    design is the same to the bit, with those runs fewer; where the structure, the harmonics or the
    grid differ nothing is taken."""
    from codegen.design.config import load_preset
    from codegen.design.problem import optimize_harmonics, prepare
    from codegen.design.robust import nominal_sensitivity, robust_design
    base = load_preset("neusser2022")
    rc = replace(base.robust, enabled=True, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(1.0,), exchange_rounds=1,
                 screen_stiffness_step=0.1, screen_payload_step=0.2)
    cfg = replace(base, move=replace(base.move, periods=6, control_rate_hz=1000.0, hold_s=2.0), robust=rc,
                  control=replace(base.control, joint_bandwidth_hz=1.5))
    problem = prepare(cfg)[0]
    assert problem.structure == "robust"
    _, opt = optimize_harmonics(problem)
    known = nominal_sensitivity(problem, rc, opt)
    assert list(known) == [(1.0, 1.0)]
    plain = robust_design(problem, rc)
    reused = robust_design(problem, rc, nominal=opt)
    np.testing.assert_array_equal(reused.reference.amplitude_vector(), plain.reference.amplitude_vector())
    assert reused.models == plain.models and reused.history == plain.history
    # its sensitivity rounds (the nominal optimizer's runs but for the residual and chord steps on the
    # design grid) and its offset; both measured the same periods
    assert opt.active is not None
    assert plain.simulations - reused.simulations == (opt.simulations - 1 - opt.iterations) + 1
    # another grid, harmonics the optimizer did not have, or the exact law: nothing taken
    assert nominal_sensitivity(problem, replace(rc, sensitivity_dt_s=problem.dt), opt) == {}
    assert nominal_sensitivity(problem, replace(rc, extra_k=(1.5,)), opt) == {}
    exact = prepare(replace(cfg, control=replace(cfg.control, structure="exact")))[0]
    assert nominal_sensitivity(exact, rc, optimize_harmonics(exact)[1]) == {}


def test_the_nominal_polishs_feasibility_lp_has_a_time_limit():
    """HiGHS can sit on nominal_best's LP (a 1.5 s hold at 0.5 kg / 1.2 rad / 20 periods / 1 kHz with
    robust.extra_k = [1.5] had not returned after 14 min): past its limit it says so, and robust_design
    then rejects the polish with that reason instead of hanging."""
    from codegen.design.robust import nominal_best
    rng = np.random.default_rng(0)
    G = rng.normal(size=(400, 12))
    r0 = rng.normal(size=400)
    D = rng.normal(size=(50, 12))
    assert nominal_best(r0, G, 1.0, D, 1.0, 0.1) > 0            # without a limit: solved
    with pytest.raises(RuntimeError, match="not solved within 1e-09 s"):
        nominal_best(r0, G, 1.0, D, 1.0, 0.1, time_limit=1e-9)
