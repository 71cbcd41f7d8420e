"""The sensitivity measured from the end of the move backwards (optimize.backward_sensitivity): on
generated residual functions whose columns decay period by period, and on the robust structure's
real loop, where the design it gives is compared with the one that measures every period."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from codegen.design.optimize import backward_sensitivity, optimize


def _decaying(seed: int, counts: list[int], rhos: list[float], n_res: int = 40):
    """r(A) = r0 + G A with harmonic h's period i (of n) of norm rhos[h] ** (n - 1 - i): the last
    period strongest, as a damped loop remembers its reference."""
    rng = np.random.default_rng(seed)
    cols = []
    for n, rho in zip(counts, rhos):
        for i in range(n):
            v = rng.normal(size=n_res)
            cols.append(v / np.linalg.norm(v) * rho ** (n - 1 - i) * rng.uniform(0.5, 2.0))
    G = np.stack(cols, axis=1)
    r0 = rng.normal(size=n_res) * 1e-2
    calls: list[int] = []

    def evaluate(amps):
        calls.append(len(amps))
        return np.stack([r0 + G @ a for a in amps])
    return evaluate, calls, G


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("tol", [1e-3, 1e-5, 1e-8])
def test_it_measures_what_reaches_tol_and_the_same_columns_as_the_whole_batch(seed, tol):
    counts, rhos = [16, 8, 40], [0.15, 0.05, 0.6]
    evaluate, calls, G = _decaying(seed, counts, rhos)
    step = 1e-3
    bs = backward_sensitivity(evaluate, counts, step, tol, [3, 3, 5])
    full = backward_sensitivity(evaluate, counts, step, 0.0)
    assert full.active.all() and full.rounds == 1 and full.simulations == sum(counts) + 1
    assert bs.simulations == sum(calls[: bs.rounds]) and bs.rounds >= 1
    # the measured columns are the whole batch's, to the bit; the others are zero
    np.testing.assert_array_equal(bs.G[:, bs.active], full.G[:, bs.active])
    assert not bs.G[:, ~bs.active].any()
    # each harmonic is measured from its last period back without a gap, down to below tol
    norms = np.linalg.norm(G, axis=0)
    off = 0
    for n in counts:
        act = bs.active[off: off + n]
        first = int(np.argmax(act))
        assert act[first:].all() and act[-1]
        if first > 0:       # what it left out is quieter still
            assert norms[off: off + first].max() < tol * norms.max()
        off += n
    if tol >= 1e-5:
        assert bs.simulations < full.simulations
    # the optimizer on the measured columns: the unmeasured ones stay exactly zero
    res = optimize(evaluate, G.shape[1], step=step, rcond=1e-12, measured=lambda: bs)
    assert not res.amplitudes[~bs.active].any()
    assert res.simulations == bs.simulations + 1 + res.iterations


def test_a_harmonic_that_does_not_decay_is_measured_whole():
    counts = [12, 6]
    evaluate, _, _ = _decaying(1, counts, [1.0, 0.1])
    bs = backward_sensitivity(evaluate, counts, 1e-3, 1e-5, [3, 3])
    assert bs.active[:12].all()


def test_bad_arguments_are_refused():
    evaluate, _, _ = _decaying(0, [4], [0.5])
    with pytest.raises(ValueError, match="tol >= 0"):
        backward_sensitivity(evaluate, [4], 1e-3, -1.0)
    with pytest.raises(ValueError, match="a chunk >= 1 per harmonic"):
        backward_sensitivity(evaluate, [4], 1e-3, 1e-5, [0])


@pytest.fixture(scope="module")
def cfgB():
    """Not the preset: 0.5 kg, 1.2 rad, 20 periods (14 s), 1 kHz (the robust structure, the default). At 10
    periods (7 s) every period reaches 1e-5 of the last one's effect and all are measured."""
    from codegen.design.config import load_preset
    base = load_preset("neusser2022")
    return replace(base, model=replace(base.model, payload_mass_kg=0.5), path=replace(base.path, span_rad=1.2),
                   move=replace(base.move, periods=20, control_rate_hz=1000.0))


def test_on_the_real_loop_the_design_is_the_one_of_every_period(cfgB):
    """The robust structure on a config that is not the preset: the periods left at zero are those
    whose columns (measured anyway, for the test) sit below optimizer.memory_tol of the largest, and
    the optimizer's residual and amplitudes are those of the design that measures every period."""
    from codegen.design.problem import optimize_harmonics, prepare
    problem = prepare(cfgB)[0]
    assert problem.structure == "robust"
    tol = cfgB.optimizer.memory_tol
    assert tol > 0
    ref, opt = optimize_harmonics(problem)
    # (the problem's config: it names what prepare chose, the servo's bandwidth and w_A's degree)
    full_problem = replace(problem, config=replace(problem.config, optimizer=replace(cfgB.optimizer, memory_tol=0.0)))
    ref_all, all_ = optimize_harmonics(full_problem)
    assert all_.active is None and opt.active is not None
    assert 0 < opt.active.sum() < len(opt.active)
    assert opt.simulations < all_.simulations
    G = all_.sensitivity
    np.testing.assert_array_equal(opt.sensitivity[:, opt.active], G[:, opt.active])
    norms = np.linalg.norm(G, axis=0)
    assert norms[~opt.active].max() < tol * norms.max()
    np.testing.assert_array_equal(opt.initial_residual, all_.initial_residual)
    assert opt.residual_norm == pytest.approx(all_.residual_norm, rel=1e-3)
    dp = ref.eval(np.linspace(0, problem.duration, 2001))[0] - ref_all.eval(np.linspace(0, problem.duration, 2001))[0]
    pa = ref_all.eval(np.linspace(0, problem.duration, 2001))[0] - \
        ref_all.with_amplitudes(0 * ref_all.amplitude_vector()).eval(np.linspace(0, problem.duration, 2001))[0]
    assert np.max(np.abs(dp)) < 1e-3 * np.max(np.abs(pa))


def test_computed_torque_as_the_zero_amplitude_family_is_computed_torque_to_the_bit(cfgB):
    """The evaluation writes computed torque as the invariant reference with every amplitude zero, so
    the invariant runs fork from it (codegen.control.sim.fork_plan): same numbers as the plain quintic.
    On a shaped base (cfgB's, the preset's ZVD) that family is not computed torque: the plain quintic is."""
    from codegen.control.sim import fork_plan, reference_terms
    from codegen.design.problem import (Reference, computed_torque_reference, invariant_reference, prepare,
                                        run_methods, shaped_reference)
    assert cfgB.harmonics.base == "zvd"
    shaped = prepare(cfgB)[0]
    assert computed_torque_reference(shaped, invariant_reference(shaped)) == Reference(shaped.quintic())
    problem = prepare(replace(cfgB, harmonics=replace(cfgB.harmonics, base="quintic", base_degree=5)))[0]
    base = invariant_reference(problem)
    A = np.zeros(len(base.amplitude_vector()))
    A[-4:] = [1e-3, -2e-3, 5e-4, 1e-3]
    inv = base.with_amplitudes(A)
    ct0 = computed_torque_reference(problem, inv)
    assert not ct0.amplitude_vector().any() and len(ct0.harmonics) == len(inv.harmonics)
    # with unforked runs of their own in the batch (the shapers'), in more lane groups than threads, as
    # in the evaluation
    plants = [problem.nominal, problem.plant(1.1, 0.9, delay_ticks=1), problem.plant(0.9), problem.plant(damping=0.5)]
    zv, zvd = shaped_reference(problem, "zv"), shaped_reference(problem, "zvd")
    plain = run_methods(problem, {"computed_torque": Reference(problem.quintic()), "invariant": inv, "zv": zv,
                                  "zvd": zvd}, plants, 1.0)
    forked = run_methods(problem, {"computed_torque": ct0, "invariant": inv, "zv": zv, "zvd": zvd}, plants, 1.0)
    for a, b in zip(plain, forked):
        assert (a.name, a.plant.label) == (b.name, b.plant.label)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.u, b.u)
    runs = [problem.run(r, p) for p in plants[:2] for r in (ct0, inv)]
    n = problem.n_move
    plan = fork_plan(runs, reference_terms([r.reference for r in runs], problem.dt, n, 8), n, problem.ctrl_substeps)
    assert plan is not None and list(plan.fork_from) == [-1, 0, -1, 2]
    # the exact structure keeps the plain quintic
    exact = prepare(replace(cfgB, control=replace(cfgB.control, structure="exact")))[0]
    assert computed_torque_reference(exact, inv).harmonics == ()


def test_the_exact_structure_measures_every_period():
    """The paper's law keeps its optimizer (its zero dynamics are lightly damped: every period reaches
    the end state): its fixture design records every amplitude measured and memory_tol 0."""
    import json
    from pathlib import Path
    d = json.loads((Path(__file__).parent / "fixtures" / "design_exact" / "design.json").read_text())
    assert d["control"]["structure"] == "exact"
    n = sum(len(h["amplitudes"]) for h in d["harmonics"])
    assert d["optimizer"]["memory_tol"] == 0.0 and d["optimizer"]["measured_amplitudes"] == n
    r = json.loads((Path(__file__).parent / "fixtures" / "design_robust" / "design.json").read_text())
    assert r["control"]["structure"] == "robust" and r["optimizer"]["memory_tol"] > 0


def test_the_robust_design_measures_the_same_periods_on_every_model(cfgB):
    """design --robust with a harmonic the nominal optimizer did not have (robust.extra_k): the robust
    design measures its own periods backwards on the nominal model and only those on every model; the
    others stay zero, and the design screens as the one that measures every period."""
    from codegen.design.problem import prepare
    from codegen.design.robust import robust_design
    # nominal_attenuation_db = 0: no nominal polish (its LP is what the timing would be about)
    rc = replace(cfgB.robust, enabled=True, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(1.0,), exchange_rounds=0,
                 extra_k=(1.5,), screen_stiffness_step=0.2, screen_payload_step=0.2, nominal_attenuation_db=0.0)
    cfg = replace(cfgB, robust=rc, move=replace(cfgB.move, hold_s=1.5))
    problem = prepare(cfg)[0]
    rob = robust_design(problem, rc)
    assert rob.active is not None and 0 < rob.active.sum() < len(rob.active)
    A = rob.reference.amplitude_vector()
    assert not A[~rob.active].any() and A[rob.active].any()
    every = robust_design(replace(problem, config=replace(problem.config, optimizer=replace(cfg.optimizer, memory_tol=0.0))), rc)
    assert every.active is None and every.simulations > rob.simulations
    worst = min(r["relative_residual_db"] for r in rob.screening)
    worst_all = min(r["relative_residual_db"] for r in every.screening)
    # the same residual to 1e-4 of computed torque's (the robust loop's model plants, exact sensing: 59.4 and
    # 59.0 dB on the septic base, 4e-5 apart; 17.5 dB both on the quintic, where 0.05 dB was 7.7e-4)
    assert abs(10 ** (-worst / 20) - 10 ** (-worst_all / 20)) < 1e-4, (worst, worst_all)
