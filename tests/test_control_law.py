"""Eq. (28) and the reduced eq. (12) give the same torques; closed loop stays on the path."""
import numpy as np
import pytest

from codegen.control.law import kernel_law, law_eq12, law_eq28
from codegen.control.sim import simulate

# the session fixture design_result (conftest.py) is designed once: this module and its other user share a worker
pytestmark = pytest.mark.xdist_group("preset_exact_design")


def _states(problem, n=40, seed=3):
    pr = problem[0]
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = pr.nominal.q_start + np.concatenate([rng.normal(0, 0.3, 2), rng.normal(0, 3e-3, 6)])
        qd = np.concatenate([rng.normal(0, 1.0, 2), rng.normal(0, 0.05, 6)])
        ref = np.array([rng.uniform(0, pr.path.length), rng.normal(0, 0.5), rng.normal(0, 1.0)])
        yield pr, q, qd, ref


def test_eq28_equals_eq12_and_kernel(problem):
    for pr, q, qd, ref in _states(problem):
        for gains in ((0.0, 0.0), pr.gains):
            u28 = law_eq28(pr.model, q, qd, pr.params, pr.path, ref, gains)
            u12 = law_eq12(pr.model, q, qd, pr.params, pr.path, ref, gains)
            uk = kernel_law(pr.model, q, qd, pr.params, pr.path, ref, gains)
            scale = np.max(np.abs(u28))
            assert np.max(np.abs(u28 - u12)) <= 1e-9 * scale
            assert np.max(np.abs(u28 - uk)) <= 1e-9 * scale


def test_eq12_on_nonzero_lambda(problem):
    pr = problem[0]
    p = pr.arm.with_lambda(0.6).vector()
    for _, q, qd, ref in _states(problem, 10, seed=5):
        u28 = law_eq28(pr.model, q, qd, p, pr.path, ref)
        u12 = law_eq12(pr.model, q, qd, p, pr.path, ref)
        assert np.max(np.abs(u28 - u12)) <= 1e-9 * np.max(np.abs(u28))


def test_closed_loop_stays_on_path(design_result, preset):
    # the preset's digital (sampled, ZOH) controller: within 0.1 mm
    err = design_result.summary["path_error"]["invariant"]["controlled_point_max_error_m"]
    assert err < 1e-4
    # the continuous-time law (eq. 28), without the PD, keeps the controlled point on the path
    # exactly, harmonics included (grid aligned with their period boundaries)
    from dataclasses import replace
    from codegen.design.problem import invariant_reference, prepare
    pr, _ = prepare(replace(preset, move=replace(preset.move, control_rate_hz=0.0)))
    assert pr.ctrl_substeps == 0
    base = invariant_reference(pr)
    amps = np.random.default_rng(0).normal(0, 0.02, len(base.amplitude_vector()))
    run = pr.run(base.with_amplitudes(amps))
    run.gains = (0.0, 0.0)
    res = simulate(pr.model, [run], pr.dt, pr.n_move, decimate=40)
    p_t = run.reference.eval(res.t)[0]
    P = pr.path.eval(p_t)[0]
    y = np.array([pr.model.output(x[:8], pr.params)[0] for x in res.x[0]])
    assert np.max(np.linalg.norm(y - P, axis=1)) < 1e-9
