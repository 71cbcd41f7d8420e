"""Invariance of the harmonic part (eq. 16-17) for both bases."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from codegen.motion.trajectory import PAPER, SMOOTH, Harmonic, Quintic, Reference, periods_in_move


@pytest.mark.parametrize("basis", [PAPER, SMOOTH])
def test_invariance_closed_form_and_numerical(basis):
    f_n, periods = 4.2915, 16
    T = periods / f_n
    rng = np.random.default_rng(0)
    hs = tuple(Harmonic(k, f_n, tuple(rng.normal(0, 0.03, periods_in_move(k, f_n, T))), -math.pi / 2, basis)
               for k in (1.0, 0.5, 2.5))
    ref = Reference(Quintic(1.2, T), hs)
    base = Reference(Quintic(1.2, T))
    p, pd, _ = ref.eval(np.array([T]))
    p0, pd0, _ = base.eval(np.array([T]))
    assert abs(p[0] - p0[0]) < 1e-12 and abs(pd[0] - pd0[0]) < 1e-12
    # the closed forms are the integrals of w_I: check them by quadrature of pddot
    w = lambda t: ref.invariant(np.array([t]))[2][0]
    brk = sorted({j / (h.k * f_n) for h in hs for j in range(len(h.amplitudes) + 1)})
    v = sum(quad(w, a, b, epsabs=1e-14)[0] for a, b in zip(brk[:-1], brk[1:]))
    assert abs(v) < 1e-11
    t_mid = 0.37 * T
    dv = sum(quad(w, a, min(b, t_mid), epsabs=1e-14)[0] for a, b in zip(brk[:-1], brk[1:]) if a < t_mid)
    assert abs(dv - ref.invariant(np.array([t_mid]))[1][0]) < 1e-11
    # double integral: int_0^T (T - t) w dt = 0
    dd = sum(quad(lambda t: (T - t) * w(t), a, b, epsabs=1e-14)[0] for a, b in zip(brk[:-1], brk[1:]))
    assert abs(dd) < 1e-11


def test_smooth_basis_is_zero_at_period_ends():
    h = Harmonic(1.0, 2.0, (0.3, -0.2), basis=SMOOTH)
    t = np.array([0.0, 0.5, 1.0 - 1e-12])
    assert np.allclose(h.eval(t)[2], 0.0, atol=1e-9)


def test_paper_basis_jumps_at_start():
    h = Harmonic(1.0, 2.0, (0.3,), basis=PAPER)
    assert abs(h.eval(np.array([0.0]))[2][0] + 0.3) < 1e-15   # w_I(0+) = -A


def test_periods_must_fit_the_move():
    with pytest.raises(ValueError, match="must fit the move"):
        periods_in_move(0.3, 4.0, 16 / 4.0)
    assert periods_in_move(2.5, 4.0, 16 / 4.0) == 40


def test_quintic_rest_to_rest():
    q = Quintic(1.5, 2.0)
    p, pd, pdd = q.eval(np.array([0.0, 2.0]))
    assert np.allclose(p, [0, 1.5]) and np.allclose(pd, 0) and np.allclose(pdd, 0, atol=1e-12)


@pytest.mark.parametrize("basis", [PAPER, SMOOTH])
def test_a_batch_sharing_one_cache_evaluates_each_reference_as_alone(basis):
    """reference_samples evaluates a whole batch with one cache (quintic, harmonic shapes): every
    reference, of any amplitudes, harmonic set, f_N or shaper, must come out to the bit as alone."""
    from codegen.motion.trajectory import Shaper
    rng = np.random.default_rng(7)
    t = np.linspace(-0.05, 9.0, 40001)
    refs = []
    for f_n in (1.1, 1.1, 1.3):
        for ks in ((1.0, 0.5, 2.5), (1.0, 2.0)):
            hs = tuple(Harmonic(k, f_n, tuple(rng.normal(size=int(8 * k)) * 1e-3), -math.pi / 2, basis) for k in ks)
            refs.append(Reference(Quintic(1.2, 8.0 / f_n), hs))
    refs.append(Reference(Quintic(1.2, 6.0), (), Shaper("zv", (0.5, 0.5), (0.0, 0.45))))
    refs.append(Reference(Quintic(1.2, 6.0)))
    cache: dict = {}
    for r in refs + refs[::-1]:
        for got, alone in zip(r.eval(t, cache), r.eval(t)):
            assert np.array_equal(got, alone)
