"""The robust law's integrators carry their rounding remainder (z[3..4]): the C's integral action follows
the float one however small each tick's increment is.

With a fine joint encoder Ki T times one count is a fraction of the integrator's LSB (Q26 on the
preset: a fifth of it for joint 1, a twentieth for joint 2). Rounded afresh every tick, such increments
vanish and the integrator stands still for errors of several counts; the arm then drifted and
dithered in HOLD and the septic design's C landed 3 dB above its design. What must hold: held at a
constant sub-count error for many ticks, the integer law's torque (Python model and the C, bit for bit)
stays within a few torque LSB of the float law iterated the same way, where the same loop with the
remainders cut drifts far off; and the remainders stay within one LSB of the integrator's format.
"""
from __future__ import annotations

import numpy as np
import pytest

from codegen.ctrlgen import robust
from codegen.ctrlgen.encoders import encoder_lsb
from codegen.ctrlgen.generate import Options, build_controller
from codegen.ctrlgen.verify import build
from codegen.ctrlgen.verify_robust import RobustCController, python_law
from codegen.fixedpoint import evaluate

from .fixture_designs import fixture_design

TICKS = 1500


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    d = fixture_design(tmp_path_factory.mktemp("design_robust"), "design_robust")
    c = build_controller(d, Options())
    files = {p.name: p.read_text() for p in (d / "c").iterdir() if p.suffix in (".c", ".h")}
    return c, RobustCController(*build(files))


def _held_inputs(c, seed: int, n: int) -> dict[str, np.ndarray]:
    """n rest states on the path (p anywhere, pd = pdd = 0), encoders a random fraction of a count to
    a few counts off the joint reference: the integrators see a constant error below their LSB per tick."""
    rng = np.random.default_rng(seed)
    tab, sv = c.tables, c.spec.servo
    lsb = encoder_lsb(c.spec.encoder_counts_per_rev)
    p = rng.integers(0, tab.span, n)
    out = {nm: np.zeros(n, np.int64) for nm in robust.INPUTS}
    out["p"] = p
    for j in range(2):
        th = np.polynomial.polynomial.polyval(p * 2.0 ** -tab.q_p, sv.ik[j])
        off = rng.uniform(-3.0, 3.0, n)                       # counts of error
        enc = np.floor(th / lsb + off + 0.5).astype(np.int64)
        out[f"enc{j}"] = enc
        out[f"enc_prev{j}"] = enc
    return out


def _iterate(c, law, qi: dict[str, np.ndarray], ticks: int, keep_remainder: bool = True) -> np.ndarray:
    """Feed the integer law's states back ``ticks`` times at fixed sensors; the last torques (n, 2)."""
    qi = dict(qi)
    for _ in range(ticks):
        out = law(qi)
        for i in range(robust.N_Z):
            qi[f"z{i}"] = out[:, 2 + i]
        if not keep_remainder:
            qi["z3"] = np.zeros_like(qi["z3"])
            qi["z4"] = np.zeros_like(qi["z4"])
    return out[:, :2]


def _float_iterate(c, qi: dict[str, np.ndarray], ticks: int) -> np.ndarray:
    smp = {nm: np.asarray(v, float) * 2.0 ** -c.formats.q(c.program.inputs[nm]) for nm, v in qi.items()}
    for _ in range(ticks):
        out = robust.float_law(c.spec, c.opts.rate_hz, smp)
        smp["z0"], smp["z1"], smp["z2"] = out[:, 2], out[:, 3], out[:, 4]
    return out[:, :2]


@pytest.mark.parametrize("seed", range(2))
def test_integrators_follow_the_float_law_at_sub_lsb_increments(controller, seed):
    c, cc = controller
    qi = _held_inputs(c, seed, 24)
    lsb_u = 2.0 ** -c.q_torque
    u_float = _float_iterate(c, qi, TICKS)
    py = lambda q: python_law(c, q)[0]                                             # noqa: E731
    u_int = _iterate(c, py, qi, TICKS) * lsb_u
    cut = _iterate(c, py, qi, TICKS, keep_remainder=False) * lsb_u
    err, err_cut = np.max(np.abs(u_int - u_float)), np.max(np.abs(cut - u_float))
    # the integrators' sum reaches Ki T e TICKS (several hundred integrator LSB) in both
    grown = np.max(np.abs(u_float - _float_iterate(c, qi, 1)))
    assert grown > 300 * 2.0 ** -c.q_integrator
    assert err <= 8 * lsb_u, (err / lsb_u, err_cut / lsb_u)
    assert err_cut > 10 * err
    # the C does the same, bit for bit
    X = lambda q: np.stack([q[nm] for nm in robust.INPUTS], axis=1)               # noqa: E731
    u_c = _iterate(c, lambda q: cc.law_batch(X(q))[0], qi, 200)
    assert np.array_equal(u_c, _iterate(c, py, qi, 200))


def test_remainders_stay_within_one_integrator_lsb(controller):
    c, _ = controller
    qi = _held_inputs(c, 7, 64)
    q_r = c.q_remainder
    assert q_r == c.q_integrator + robust.REMAINDER_EXTRA_BITS
    assert c.formats.q(c.program.inputs["z3"]) == q_r and c.formats.q(c.program.outputs["z4_next"]) == q_r
    for _ in range(50):
        out = python_law(c, qi)[0]
        for i in range(robust.N_Z):
            qi[f"z{i}"] = out[:, 2 + i]
        assert np.max(np.abs(out[:, 5:7])) <= 2 ** robust.REMAINDER_EXTRA_BITS
    smp = robust.samples(c.spec, c.tables, c.nominal_x, 200, seed=3)
    qs = evaluate.quantize_inputs(c.program, c.formats, smp)
    assert np.max(np.abs(qs["z3"])) <= 2 ** robust.REMAINDER_EXTRA_BITS
