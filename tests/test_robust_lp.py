"""The robust design's minimax LP solved by cutting planes gives the whole LP's optimum."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from codegen.design import robust


def _problem(seed: int, n: int = 12, models: int = 4, rows: int = 400, k: int = 300):
    """A minimax problem of the robust design's shape: residual offsets r_m, sensitivities G_m,
    weights, and a torque sensitivity D with its bound."""
    rng = np.random.default_rng(seed)
    r0 = [rng.normal(size=rows) for _ in range(models)]
    G = [rng.normal(size=(rows, n)) * rng.uniform(0.1, 3.0, n) for _ in range(models)]
    w = rng.uniform(0.5, 2.0, models)
    D = rng.normal(size=(k, n))
    return r0, G, w, D


@pytest.fixture
def linprog_calls(monkeypatch) -> list:
    """One entry per HiGHS solve the robust module asks for (it imports linprog when it solves)."""
    import scipy.optimize
    calls: list = []
    real = scipy.optimize.linprog
    monkeypatch.setattr(scipy.optimize, "linprog", lambda *a, **k: calls.append(1) or real(*a, **k))
    return calls


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("torque_limit", [0.05, 0.5, 50.0])
def test_cutting_planes_reach_the_whole_lps_optimum(seed, torque_limit, monkeypatch):
    r0, G, w, D = _problem(seed)
    got = robust.solve_minimax(r0, G, w, D, 1.0, torque_limit, 1e-4)
    # the whole LP: no row is lazy
    monkeypatch.setattr(robust, "LAZY_STRIDE", 1)
    whole = robust.solve_minimax(r0, G, w, D, 1.0, torque_limit, 1e-4)
    worst = lambda A: max(np.max(np.abs(wi * (r + g @ A))) for wi, r, g in zip(w, r0, G))  # noqa: E731
    assert worst(got) == pytest.approx(worst(whole), rel=1e-9, abs=1e-12)
    assert np.max(np.abs(D @ got)) <= torque_limit * (1 + 1e-9)
    assert np.allclose(got, whole, rtol=1e-7, atol=1e-9)


def test_an_lp_highs_cannot_settle_in_time_is_refused_by_name():
    r0, G, w, D = _problem(0)
    with pytest.raises(RuntimeError, match="not solved within 0 s"):
        robust.solve_minimax(r0, G, w, D, 1.0, 0.5, 1e-4, time_limit=0.0)
    # without a limit the same LP is solved
    assert np.all(np.isfinite(robust.solve_minimax(r0, G, w, D, 1.0, 0.5, 1e-4)))


def test_the_lazy_rows_left_out_are_satisfied():
    """The cut returns only when every row holds, including those it never gave to HiGHS."""
    rng = np.random.default_rng(3)
    n = 5
    A = rng.normal(size=(3000, n))
    b = rng.uniform(0.5, 1.0, 3000)
    c = rng.normal(size=n)
    bounds = [(-10, 10)] * n
    x = robust._linprog_cutting(c, A, b, bounds, n_lazy=3000)
    ref = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    assert np.max(A @ x - b) <= 1e-8
    assert c @ x == pytest.approx(ref.fun, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("torque_limit", [0.05, 5.0])
def test_the_polish_is_refused_at_once_when_the_nominal_plant_cannot_reach_its_bound(seed, torque_limit):
    """The polish holds the nominal model at a bound; below the nominal rows' own minimax optimum no
    amplitudes exist, and that is said (naming the shortfall) without the whole LP; above it the
    whole LP is solved and the nominal model keeps the bound."""
    from types import SimpleNamespace
    r0, G, w, D = _problem(seed, rows=200, k=100)
    keys = [(1.0, 1.0), (0.9, 1.0), (1.1, 1.0), (1.0, 1.2)]
    rc = SimpleNamespace(max_torque_change=torque_limit / 0.8, l1_penalty=1e-4, nominal_attenuation_db=40.0)
    best = robust.nominal_best(r0[0], G[0], w[0], D, 1.0, torque_limit)
    # nominal_best is the nominal rows' minimax optimum: the same LP over the whole set of rows
    A = robust.solve_minimax([r0[0]], [G[0]], w[:1], D, 1.0, torque_limit, 0.0)
    assert best == pytest.approx(float(np.max(np.abs(w[0] * (r0[0] + G[0] @ A)))), rel=1e-9)
    assert best < float(np.max(np.abs(w[0] * r0[0])))          # the amplitudes do help
    with pytest.raises(RuntimeError, match=r"infeasible: .* dB above its bound"):
        robust._nominal_bounded(keys, r0, G, w, D, 1.0, rc, 0.9 * best)
    A2 = robust._nominal_bounded(keys, r0, G, w, D, 1.0, rc, 1.2 * best)
    assert np.max(np.abs(w[0] * (r0[0] + G[0] @ A2))) <= 1.2 * best * (1 + 1e-7)
    assert np.max(np.abs(D @ A2)) <= torque_limit * (1 + 1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_the_pre_check_stops_at_the_first_relaxation_above_the_bound(seed, linprog_calls):
    """A cutting-plane relaxation's optimum bounds the whole LP's from below, so once one exceeds
    the polish's bound the pre-check may stop: its value is then between the bound and the optimum,
    and it took fewer LP solves."""
    calls = linprog_calls
    r0, G, w, D = _problem(seed, rows=200, k=100)
    best = robust.nominal_best(r0[0], G[0], w[0], D, 1.0, 0.05)
    whole = len(calls)
    calls.clear()
    for frac in (0.5, 0.9, 0.999):
        lb = robust.nominal_best(r0[0], G[0], w[0], D, 1.0, 0.05, stop_above=frac * best)
        assert frac * best < lb <= best * (1 + 1e-9)
    assert len(calls) < 3 * whole
    # above the optimum the loop runs to the end and gives the optimum itself
    assert robust.nominal_best(r0[0], G[0], w[0], D, 1.0, 0.05, stop_above=1.01 * best) == pytest.approx(best, rel=1e-9)
    with pytest.raises(ValueError, match="l1_penalty = 0"):
        robust._minimax_lp([r0[0]], [G[0]], w[:1], D, 1.0, 0.05, 1e-4, stop_above=1.0)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("torque_limit", [0.05, 5.0])
def test_a_chord_step_started_from_the_first_solves_cuts_reaches_the_same_optimum(seed, torque_limit, linprog_calls):
    """A round solves, then solves again with new offsets (the chord step): started from the first
    solve's rows it reaches the optimum of a cold start in fewer LP solves; an LP of another shape
    ignores the rows."""
    calls = linprog_calls
    r0, G, w, D = _problem(seed)
    rng = np.random.default_rng(50 + seed)
    r1 = [r + 0.05 * rng.normal(size=r.shape) for r in r0]           # the chord step's offsets
    worst = lambda r, A: max(np.max(np.abs(wi * (ri + g @ A))) for wi, ri, g in zip(w, r, G))  # noqa: E731
    cold = robust.solve_minimax(r1, G, w, D, 1.0, torque_limit, 1e-4)
    n_cold = len(calls)
    cuts = robust.Cuts()
    robust.solve_minimax(r0, G, w, D, 1.0, torque_limit, 1e-4, cuts=cuts)
    assert cuts.rows is not None and cuts.shape is not None
    calls.clear()
    warm = robust.solve_minimax(r1, G, w, D, 1.0, torque_limit, 1e-4, cuts=cuts)
    assert len(calls) <= n_cold and (len(calls) < n_cold or n_cold == 1)   # measured: 2-4 solves -> 1-2
    assert worst(r1, warm) == pytest.approx(worst(r1, cold), rel=1e-9, abs=1e-12)
    assert np.allclose(warm, cold, rtol=1e-7, atol=1e-9)
    assert np.max(np.abs(D @ warm)) <= torque_limit * (1 + 1e-9)
    # another shape (a model fewer): the rows are not used, and the solve is the cold one
    calls.clear()
    other = robust.solve_minimax(r1[:-1], G[:-1], w[:-1], D, 1.0, torque_limit, 1e-4, cuts=robust.Cuts(cuts.rows, cuts.shape))
    n_other = len(calls)
    calls.clear()
    assert np.array_equal(other, robust.solve_minimax(r1[:-1], G[:-1], w[:-1], D, 1.0, torque_limit, 1e-4))
    assert n_other == len(calls)
