"""The amplitude optimizer's chord loop (codegen.design.optimize.optimize) on generated near-affine
residual functions: where it stops, what it keeps, and how many simulations it spends."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.design.optimize import MIN_GAIN, optimize


def _problem(seed: int, n_amp: int = 6, n_res: int = 30, curvature: float = 0.05):
    """r(A) = r0 + G A + curvature * (G A)^2 elementwise: affine plus a mild quadratic term, so the
    chord steps converge linearly to a floor the pseudo-inverse cannot remove."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n_res, n_amp))
    r0 = rng.normal(size=n_res)
    calls: list[int] = []

    def evaluate(amps):
        calls.append(len(amps))
        return np.stack([r0 + G @ a + curvature * (G @ a) ** 2 for a in amps])
    return evaluate, calls, n_amp


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("min_gain", [MIN_GAIN, 1e-6, 0.0])
def test_the_loop_stops_once_a_step_gains_less_than_min_gain_and_keeps_the_best(seed, min_gain):
    evaluate, calls, n = _problem(seed)
    res = optimize(evaluate, n, step=1e-6, max_iterations=40, rcond=1e-12, min_gain=min_gain)
    h = res.history
    assert res.simulations == sum(calls) == (n + 1) + res.iterations
    assert res.residual_norm == min(h) and res.initial_residual_norm == h[0]
    # every accepted step but the last gained at least min_gain; the loop ended on a step that either
    # did not lower the residual or gained less than min_gain (or on the iteration limit)
    steps = h[1:]
    best = h[0]
    for k, v in enumerate(steps):
        last = k == len(steps) - 1
        if v < best:
            gain = (best - v) / best
            assert last or gain >= min_gain
            best = v
        else:
            assert last
    assert res.iterations == 40 or (steps[-1] >= min(h[:-1]) or (min(h[:-1]) - steps[-1]) / min(h[:-1]) < min_gain)
    np.testing.assert_array_equal(evaluate([res.amplitudes])[0], evaluate([res.amplitudes])[0])
    assert np.linalg.norm(evaluate([res.amplitudes])[0]) == pytest.approx(res.residual_norm, rel=1e-12)


def test_min_gain_saves_the_steps_that_gain_nothing():
    spent = {}
    for g in (MIN_GAIN, 0.0):
        evaluate, calls, n = _problem(2)       # (min_gain = 0: 12 chord steps, all but one gaining < 1e-3)
        spent[g] = optimize(evaluate, n, step=1e-6, max_iterations=40, rcond=1e-12, min_gain=g)
    a, b = spent[MIN_GAIN], spent[0.0]
    assert a.simulations < b.simulations
    assert a.residual_norm <= b.residual_norm * (1 + 10 * MIN_GAIN)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("g_error", [0.0, 0.01, 0.05])
def test_a_cheaper_sensitivity_only_sets_the_directions(seed, g_error):
    """``sensitivity`` (a coarser grid's residuals) gives G alone: the residual at zero amplitudes and
    every chord step come from ``evaluate``, so the result is evaluate's own residual, and a G a few
    per cent off (the coarse grid's is 0.9 %) converges to what the exact G reaches."""
    evaluate, calls, n = _problem(seed)
    rng = np.random.default_rng(100 + seed)
    E = g_error * rng.normal(size=(30, n))
    offset = rng.normal(size=30)               # the coarse grid's residuals differ by more than G's error
    coarse_calls: list[int] = []

    def coarse(amps):
        coarse_calls.append(len(amps))
        return np.stack([r + offset + E @ a for r, a in zip(evaluate(amps), amps)])

    exact = optimize(evaluate, n, step=1e-6, max_iterations=40, rcond=1e-12, min_gain=1e-9)
    calls.clear()
    res = optimize(evaluate, n, step=1e-6, max_iterations=40, rcond=1e-12, min_gain=1e-9, sensitivity=coarse)
    assert coarse_calls == [n + 1]                                  # one batch: the differences
    assert res.simulations == (n + 1) + 1 + res.iterations
    assert sum(calls) == res.simulations                           # (coarse's batch runs evaluate inside)
    assert res.initial_residual_norm == exact.initial_residual_norm  # the true residual, not the coarse one
    assert np.linalg.norm(evaluate([res.amplitudes])[0]) == pytest.approx(res.residual_norm, rel=1e-12)
    assert res.residual_norm <= exact.residual_norm * (1 + 1e-3)
