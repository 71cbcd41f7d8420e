"""The robust design's sensitivity grid (robust.sensitivity_dt_s): with the joint servo (the robust
structure) the sensitivities and the screening run one or two RK4 steps per control tick, the models'
offsets and every round's chord step on the design's grid; the design it gives is as good.

Two configs: the preset's 2 kHz (two steps per tick: one on the coarse grid) and a non-preset one at
1 kHz (payload 0.5 kg, arc 1.2 rad; four steps per tick: two)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from codegen.design.config import load_preset

CONFIGS = {
    "preset 2 kHz": {},
    "0.5 kg, 1.2 rad, 1 kHz": {"payload": 0.5, "span": 1.2, "rate": 1000.0},
}


def _config(payload: float = 1.0, span: float | None = None, rate: float | None = None):
    cfg = load_preset("neusser2022")
    mv = replace(cfg.move, periods=6, hold_s=1.0, control_rate_hz=rate or cfg.move.control_rate_hz)
    cfg = replace(cfg, move=mv, model=replace(cfg.model, payload_mass_kg=payload),
                  path=replace(cfg.path, span_rad=span or cfg.path.span_rad))
    rc = replace(cfg.robust, enabled=True, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(0.8, 1.2),
                 exchange_rounds=1, screen_stiffness_step=0.05, screen_payload_step=0.2)
    return replace(cfg, robust=rc)


@pytest.fixture(scope="module", params=list(CONFIGS), ids=list(CONFIGS))
def problem(request):
    from codegen.design.problem import prepare
    pr = prepare(_config(**CONFIGS[request.param]))[0]
    assert pr.servo is not None and pr.ctrl_substeps >= 2
    return pr


def test_the_sensitivity_problem_is_the_tick_on_a_coarser_grid(problem):
    c = problem.coarse(problem.config.robust.sensitivity_dt_s)
    T = problem.dt * problem.ctrl_substeps
    assert c.ctrl_substeps == max(1, round(T / problem.config.robust.sensitivity_dt_s)) < problem.ctrl_substeps
    assert c.dt * c.ctrl_substeps == pytest.approx(T, rel=1e-15) and c.duration == problem.duration
    assert problem.coarse(0.0) is problem
    assert problem.coarse(problem.dt) is problem          # not coarser: the design's own grid
    exact = replace(problem, servo=None)
    assert exact.coarse(1e-3) is exact                    # the exact law: always the design's grid


def test_offsets_are_the_design_grids_and_sensitivities_the_coarse_grids(problem):
    """A model's offset is the design grid's residual to the bit; its sensitivity the coarse grid's
    finite difference to the bit; the coarse residual differs from the fine one (it is another grid)."""
    from codegen.design.robust import _Models, _model_plant, robust_base
    base = robust_base(problem, list(problem.config.harmonics.k))
    c = problem.coarse(problem.config.robust.sensitivity_dt_s)
    step = problem.config.optimizer.step
    M = _Models(problem, base, problem.dt, problem.n_move, step, None, c.ctrl_substeps)
    key = (1.1, 0.8)
    M.add([key])
    pl = _model_plant(problem, key)
    n = M.n_amp
    fine = problem.residuals([(base, pl)])[0]
    assert M.r0[0].tobytes() == fine.tobytes()
    j = n // 2
    pert = np.zeros(n)
    pert[j] = step
    cr = c.residuals([(base, pl), (base.with_amplitudes(pert), pl)])
    assert M.G[0][:, j].tobytes() == ((cr[1] - cr[0]) / step).tobytes()
    assert not np.array_equal(cr[0], fine)
    # the coarse sensitivity is the fine one to well under the chord step's correction (measured: 0.9 %
    # at one step per tick, 1e-5 at two)
    fr = problem.residuals([(base.with_amplitudes(pert), pl)])[0]
    g_fine = (fr - fine) / step
    assert np.linalg.norm(M.G[0][:, j] - g_fine) < 0.05 * np.linalg.norm(g_fine)


def test_coarse_sensitivities_design_as_well_as_the_design_grid(problem):
    """The robust design on the coarse grid against the one on the design grid throughout
    (sensitivity_dt_s = 0), both measured on the design grid on the model plants and between them:
    the worst case relative to computed torque within 1 dB (measured: 0.05 dB at 2 kHz, 0.12 dB at
    1 kHz), and well below computed torque."""
    from codegen.design.problem import Reference
    from codegen.design.robust import _model_plant, robust_design
    rc = problem.config.robust
    fine = robust_design(problem, replace(rc, sensitivity_dt_s=0.0))
    coarse = robust_design(problem, rc)
    assert fine.sensitivity_dt_s == problem.dt and coarse.sensitivity_dt_s > problem.dt
    keys = [(k, m) for k in (0.9, 0.95, 1.0, 1.05, 1.1) for m in (0.8, 1.0, 1.2)]
    plants = [_model_plant(problem, k) for k in keys]
    ct = Reference(problem.quintic())
    R = problem.residuals([(r, pl) for r in (ct, fine.reference, coarse.reference) for pl in plants])
    norm = np.linalg.norm(R, axis=1).reshape(3, len(plants))
    db = 20 * np.log10(norm[0] / norm[1:])               # (fine, coarse) x plants
    worst_fine, worst_coarse = float(db[0].min()), float(db[1].min())
    assert worst_coarse >= worst_fine - 1.0, (worst_fine, worst_coarse)
    assert worst_coarse > 6.0 and math.isfinite(worst_coarse)
