"""The simulator kernel's batch shortcuts give the plain path's numbers to the bit: records, end states
and status, failing runs included, on the 3+3 preset and on a 2+2 arm.

* lanes: groups of IVM_LANES trajectories in lock-step on vector lanes, against the scalar integrator,
  for every mode the lanes take over;
* harmonic terms: the kernel sums each reference's harmonics from shared unit shapes, against full
  rows of reference samples (quintic, shaped and harmonic references of both bases, every mode).

Cases are generated: batch sizes that fill lanes partly, randomized servo blocks (gains, encoder
LSB, delay, payload transfer, strain gauges and noise), perturbed plants and two references.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import pytest

from codegen.control.sim import MODE_LAW, MODE_ZERO_U, Run, simulate_status
from codegen.ctrlgen.plant import ZohPlant
from codegen.design import problem as D
from codegen.design.config import config_from_dict, load_preset
from codegen.model.arm import ArmModel
from codegen.motion.trajectory import PAPER, SMOOTH, Harmonic, shaper_zvd


def _config(modes: int):
    if modes == 3:
        cfg = load_preset("neusser2022")
        return dataclasses.replace(cfg, move=dataclasses.replace(cfg.move, periods=4, hold_s=0.5))
    return config_from_dict({"model": {"link1": {"damping_ratio": [0.01, 0.01]}, "link2": {"damping_ratio": [0.01, 0.01]}},
                             "move": {"periods": 2, "hold_s": 0.5}})


@pytest.fixture(scope="module", params=[(3, 0), (2, 0), (3, 1)],
                ids=["3+3 modes", "2+2 modes", "3+3 modes, one step per tick"])
def prob(request) -> D.Problem:
    """The design grids (two RK4 steps per tick), and one step per tick as the robust design's
    sensitivity runs take (the reference at mid-tick is then a step's middle, not a step's start)."""
    modes, sub = request.param
    pr = D.prepare(_config(modes))[0]
    return pr.with_substeps(sub) if sub else pr


def _references(pr: D.Problem):
    quintic = D.Reference(pr.quintic())
    h = Harmonic(1.0, pr.f_n, tuple(0.02 * (-1) ** i for i in range(2)), 0.0, pr.config.harmonics.basis)
    return [quintic, D.Reference(pr.quintic(), (h,))]


def _plants(pr: D.Problem):
    return [pr.nominal, pr.plant(0.9, 1.2, 0.5, 1), pr.plant(1.1, 0.8, 2.0, 2)]


@lru_cache(maxsize=None)
def _patterned(n1: int, n2: int) -> ArmModel:
    """The kernel with every automatic variable pre-filled with a byte pattern (doubles near -4e304):
    a lane that reads memory it never wrote then leaves the scalar integrator's bits at once."""
    return ArmModel.build(n1, n2, ("-ftrivial-auto-var-init=pattern",))


def _same(pr, runs, n_steps, decimate):
    a, sa = simulate_status(pr.model, runs, pr.dt, n_steps, decimate, pr.ctrl_substeps, lanes=False)
    b, sb = simulate_status(_patterned(pr.model.n1, pr.model.n2), runs, pr.dt, n_steps, decimate, pr.ctrl_substeps,
                            lanes=True)
    np.testing.assert_array_equal(sa, sb)
    # bitwise: array_equal on the raw bits (NaN records of a failed run compare too)
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    ok = sa >= 0
    assert a.x_final[ok].tobytes() == b.x_final[ok].tobytes()
    return sa


def _random_block(pr: D.Problem, rng: np.random.Generator, plant) -> np.ndarray:
    blk = pr.servo_block(plant).copy()
    blk[0:6] *= rng.uniform(0.5, 1.5, 6)                  # kp, kd, ki
    blk[10] = rng.choice([0.0, blk[10], 4 * blk[10]])      # encoder LSB
    blk[11] = float(rng.integers(0, 4))                    # delay ticks
    blk[28] *= rng.choice([0.0, 1.0, 2.0])                 # payload transfer
    if rng.random() < 0.5:                                 # root strain gauges with noise
        blk[31:33] = rng.uniform(-2.0, 2.0, 2)
        blk[33] = rng.choice([0.0, 1e-7])
        blk[34] = rng.choice([0.0, 1e-6])
        blk[35] = float(rng.integers(0, 1000))
        blk[36:] = rng.normal(0.0, 1e-3, blk[36:].shape)
    return blk


@pytest.mark.parametrize("seed", range(5))
def test_joint_servo_batches_are_the_scalar_integrators_bits(prob, seed):
    rng = np.random.default_rng(seed)
    refs, plants = _references(prob), _plants(prob)
    runs = []
    for _ in range(int(rng.integers(2, 12))):            # partly filled groups and single trajectories
        pl = plants[int(rng.integers(len(plants)))]
        r = prob.run(refs[int(rng.integers(2))], pl)
        runs.append(dataclasses.replace(r, joint=_random_block(prob, rng, pl)))
    n_steps = prob.ctrl_substeps * int(rng.integers(100, 400))
    status = _same(prob, runs, n_steps, int(rng.choice([1, 3, 7])))
    assert (status > 0).all()


@pytest.mark.parametrize("seed", range(3))
def test_sampled_exact_law_and_free_motion_batches_are_the_scalar_integrators_bits(prob, seed):
    rng = np.random.default_rng(100 + seed)
    refs, plants = _references(prob), _plants(prob)
    n_steps = prob.ctrl_substeps * int(rng.integers(50, 200))
    law, free = [], []
    for _ in range(int(rng.integers(2, 10))):
        pl = plants[int(rng.integers(len(plants)))]
        x0 = np.concatenate([pl.q_start, np.zeros(prob.model.n)])
        gains = tuple(rng.uniform([50.0, 5.0], [400.0, 40.0]))
        law.append(Run(pl.params, prob.params, prob.path, refs[int(rng.integers(2))], x0, gains, MODE_LAW))
        x0 = x0 + np.concatenate([np.zeros(2), rng.normal(0.0, 1e-3, prob.model.n - 2), np.zeros(prob.model.n)])
        free.append(Run(pl.params, pl.params, prob.path, refs[0], x0, mode=MODE_ZERO_U))
    assert (_same(prob, law, n_steps, 2) > 0).all()
    assert (_same(prob, free, n_steps, 5) > 0).all()


def test_a_failing_run_fails_at_the_same_step_and_leaves_its_group_alone(prob):
    refs, plants = _references(prob), _plants(prob)
    runs = [prob.run(refs[i % 2], plants[i % 3]) for i in range(7)]
    bad = runs[2].joint.copy()
    bad[0:2] *= 1e9                # a servo gain no sampled loop survives: the state blows up
    runs[2] = dataclasses.replace(runs[2], joint=bad)
    status = _same(prob, runs, prob.ctrl_substeps * 300, 1)
    assert status[2] < 0 and (np.delete(status, 2) > 0).all()


@pytest.mark.parametrize("seed", range(3))
def test_zoh_plant_batches_step_like_single_plants(prob, seed):
    """verify's closed loop steps a batch of plants one tick at a time under fixed torques."""
    rng = np.random.default_rng(200 + seed)
    plants = _plants(prob)
    b = int(rng.integers(2, 11))
    pp = np.stack([plants[int(rng.integers(3))].params for _ in range(b)])
    rate = prob.config.move.control_rate_hz
    scalar = ZohPlant(prob.model, pp, rate, prob.ctrl_substeps, lanes=False)
    lanes = ZohPlant(_patterned(prob.model.n1, prob.model.n2), pp, rate, prob.ctrl_substeps, lanes=True)
    x = np.tile(np.concatenate([prob.nominal.q_start, np.zeros(prob.model.n)]), (b, 1))
    x[:, 2:prob.model.n] += rng.normal(0.0, 1e-3, (b, prob.model.n - 2))
    xs, xl = x.copy(), x.copy()
    for _ in range(20):
        u = prob.nominal.u_end + rng.normal(0.0, 5.0, (b, 2))
        u[0] = 1e12                # run 0 fails: the others must not notice
        xs, oks = scalar.step_many(xs, u)
        xl, okl = lanes.step_many(xl, u)
        np.testing.assert_array_equal(oks, okl)
        assert xs[oks].tobytes() == xl[okl].tobytes()
    assert not oks[0] and oks[1:].all()


def test_the_kernel_holds_no_fused_multiply_add(model):
    """The kernel is built for the host's vector instructions; its numbers stay plain IEEE double only
    while gcc fuses no multiply-add (-ffp-contract=off, and -fno-tree-vectorize against gcc 12's SLP
    pass, which formed vfmaddsub in ivm_law anyway).  The machine code is the evidence."""
    import re
    import shutil
    import subprocess
    import sys
    assert shutil.which("objdump"), "objdump (binutils, installed with gcc) is needed"
    mods = [m for name, m in sys.modules.items() if name.startswith("_ivm_kernel_") and getattr(m, "__file__", None)]
    assert mods, "the simulator kernel module is not loaded"
    for m in mods:
        asm = subprocess.run(["objdump", "-d", "--no-show-raw-insn", m.__file__], capture_output=True, text=True,
                             check=True).stdout
        assert "ivm_simulate" in asm
        fused = re.findall(r"\s(v?f(?:n)?m(?:add|sub)\w*)\s", asm)   # x86 vfmadd*/vfmaddsub*, AArch64 fmadd
        assert not fused, f"{m.__file__} fuses multiply-adds: {sorted(set(fused))[:5]}"


def _mixed_references(pr: D.Problem, rng: np.random.Generator) -> list[D.Reference]:
    """Quintic, ZVD-shaped, and harmonic references of both bases (random amplitudes, one with every
    amplitude zero), some with more harmonics than the kernel sums itself (those go as full rows)."""
    q = pr.quintic()
    out = [D.Reference(q), D.Reference(q, (), shaper_zvd(pr.f_n, 0.01))]
    for n_h in (1, 3, 9):
        hs = []
        for i in range(n_h):
            k = [0.5, 1.0, 2.0][i % 3]
            n = max(1, int(round(pr.duration * k * pr.f_n)))
            basis = PAPER if (i + n_h) % 2 else SMOOTH
            amps = tuple(rng.normal(0.0, 0.05, n)) if i != 1 else (0.0,) * n
            hs.append(Harmonic(k, pr.f_n, amps, -np.pi / 2, basis))
        out.append(D.Reference(q, tuple(hs)))
    return out


def _same_refs(pr, runs, n_steps, decimate, ctrl_substeps):
    """Harmonic terms against full rows (lanes on, as every caller runs)."""
    a, sa = simulate_status(pr.model, runs, pr.dt, n_steps, decimate, ctrl_substeps, ref_terms=False)
    b, sb = simulate_status(pr.model, runs, pr.dt, n_steps, decimate, ctrl_substeps, ref_terms=True)
    np.testing.assert_array_equal(sa, sb)
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    assert a.x_final.tobytes() == b.x_final.tobytes()
    return sa


@pytest.mark.parametrize("seed", range(3))
def test_harmonic_terms_give_the_full_rows_numbers(prob, seed):
    rng = np.random.default_rng(300 + seed)
    refs, plants = _mixed_references(prob, rng), _plants(prob)
    pick = refs + [refs[int(i)] for i in rng.integers(0, len(refs), int(rng.integers(0, 5)))]
    # the robust structure (joint servo), sampled like the C
    joint = [prob.run(r, plants[i % 3]) for i, r in enumerate(pick)]
    n_steps = prob.ctrl_substeps * int(rng.integers(200, 500))
    assert (_same_refs(prob, joint, n_steps, 3, prob.ctrl_substeps) > 0).all()
    # the exact law on its own model, sampled and continuous (the stages read the reference at start,
    # middle and end); on a perturbed plant it diverges (test_joint_servo), which says nothing here
    x0 = np.concatenate([prob.nominal.q_start, np.zeros(prob.model.n)])
    law = [Run(prob.params, prob.params, prob.path, r, x0, (200.0, 20.0), MODE_LAW) for r in pick]
    assert (_same_refs(prob, law, n_steps, 2, prob.ctrl_substeps) > 0).all()
    assert (_same_refs(prob, law, n_steps // 4, 1, 0) > 0).all()


def test_reference_terms_share_shapes_and_refuse_what_the_kernel_cannot_sum(prob):
    from codegen.control.sim import reference_terms
    rng = np.random.default_rng(7)
    refs = _mixed_references(prob, rng)
    rt = reference_terms(refs, prob.dt, 100, 8)
    # rows: the quintic part, the ZVD-shaped one, and the 9-harmonic reference's full row
    assert rt.rows.shape[0] == 3 and list(rt.index) == [0, 1, 0, 0, 2]
    assert rt.shape.shape[0] == 3 and list(rt.terms[:, 0]) == [0, 0, 1, 3, 0]
    # the kernel's sum is Reference.eval's, point by point
    t = np.concatenate([[k * prob.dt + 1e-9 * prob.dt, (k + 0.5) * prob.dt, (k + 1) * prob.dt - 1e-9 * prob.dt]
                        for k in range(100)])
    for b, r in enumerate(refs):
        want = np.stack(r.eval(t), axis=-1)
        got = rt.rows[rt.index[b]].reshape(-1, 3).copy()
        d = np.zeros_like(got)
        for i in range(rt.terms[b, 0]):
            sh, off = rt.terms[b, 1 + 2 * i], rt.terms[b, 2 + 2 * i]
            j = rt.period[sh].ravel()
            A = np.where(j >= 0, rt.amps[off + np.maximum(j, 0)], 0.0)
            u = rt.shape[sh].reshape(-1, 3)
            div = rt.divisor[sh]
            d += np.stack([A * u[:, 0], A * u[:, 1] / div if div else A * u[:, 1], A * u[:, 2]], axis=-1)
        assert (got + d).tobytes() == want.tobytes()


def _sensitivity_runs(pr: D.Problem, rng: np.random.Generator, bad_gain: bool = False) -> list[Run]:
    """Batches of the optimizer's shape (zero amplitudes, then one period perturbed at a time) on two
    plants, plus runs that differ in several periods, a duplicate, and one on its own."""
    from codegen.design.robust import robust_base
    base = robust_base(pr, list(pr.config.harmonics.k))
    n = len(base.amplitude_vector())
    amps = [np.zeros(n)] + [1e-3 * np.eye(n)[j] for j in rng.choice(n, min(n, 9), replace=False)]
    two = np.zeros(n)
    two[rng.choice(n, 2, replace=False)] = rng.normal(0.0, 1e-3, 2)
    amps += [two, amps[1].copy()]
    runs = []
    for pl in (pr.nominal, pr.plant(1.1, 0.8, 1.0, 1)):
        for a in amps:
            r = pr.run(base.with_amplitudes(a), pl)
            if bad_gain and pl is pr.nominal:
                blk = r.joint.copy()
                blk[0:2] *= 1e9               # the nominal family fails within its first ticks
                r = dataclasses.replace(r, joint=blk)
            runs.append(r)
    runs.append(pr.run(D.Reference(pr.quintic()), pr.nominal))
    return runs


@pytest.mark.parametrize("seed", range(3))
def test_forked_runs_are_the_runs_integrated_from_rest(prob, seed):
    """Runs equal to a base run until a period begins start from the base's snapshot there; records,
    end states and status are those of integrating every run from rest."""
    from codegen.control.sim import fork_plan, reference_terms
    rng = np.random.default_rng(400 + seed)
    runs = _sensitivity_runs(prob, rng)
    n_steps = prob.n_move + int(rng.integers(0, 400)) * prob.ctrl_substeps
    dec = int(rng.choice([1, 7, 20]))
    plan = fork_plan(runs, reference_terms([r.reference for r in runs], prob.dt, n_steps, 8), n_steps,
                     prob.ctrl_substeps)
    assert plan is not None and plan.n_forked >= len(runs) // 2   # (a perturbed first period starts at rest)
    assert (plan.fork_step[plan.fork_from >= 0] % prob.ctrl_substeps == 0).all()
    a, sa = simulate_status(prob.model, runs, prob.dt, n_steps, dec, prob.ctrl_substeps, forks=False)
    b, sb = simulate_status(_patterned(prob.model.n1, prob.model.n2), runs, prob.dt, n_steps, dec,
                            prob.ctrl_substeps, forks=True)
    np.testing.assert_array_equal(sa, sb)
    assert (sa > 0).all()
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    assert a.x_final.tobytes() == b.x_final.tobytes()


def test_a_failed_base_hands_its_failure_to_the_runs_forked_after_it(prob):
    runs = _sensitivity_runs(prob, np.random.default_rng(9), bad_gain=True)
    n_steps = prob.n_move
    a, sa = simulate_status(prob.model, runs, prob.dt, n_steps, 5, prob.ctrl_substeps, forks=False)
    b, sb = simulate_status(prob.model, runs, prob.dt, n_steps, 5, prob.ctrl_substeps, forks=True)
    np.testing.assert_array_equal(sa, sb)
    fam = len(runs) // 2
    assert (sa[:fam] < 0).all() and (sa[fam:] > 0).all()
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    ok = sa >= 0
    assert a.x_final[ok].tobytes() == b.x_final[ok].tobytes()


def test_fork_steps_precede_the_first_reference_sample_that_differs(prob):
    """The plan's fork step of each run is a tick boundary before any reference value the controller
    reads differs from its base's (tick k reads step k + ctrl_substeps // 2: its start for an even
    count, its middle for an odd one)."""
    from codegen.control.sim import fork_plan, reference_samples, reference_terms
    runs = _sensitivity_runs(prob, np.random.default_rng(11))
    n_steps = prob.n_move
    refs = [r.reference for r in runs]
    plan = fork_plan(runs, reference_terms(refs, prob.dt, n_steps, 8), n_steps, prob.ctrl_substeps)
    rows, index = reference_samples(refs, prob.dt, n_steps)
    cs = prob.ctrl_substeps
    for b in np.flatnonzero(plan.fork_from >= 0):
        base, k = int(plan.fork_from[b]), int(plan.fork_step[b])
        mine, theirs = rows[index[b]], rows[index[base]]
        # every tick before the fork (the last starts at k - cs) reads the same reference as the base's
        last = k - cs + cs // 2
        assert (mine[: last + 1] == theirs[: last + 1]).all()
        # and the perturbed period begins within one tick after it
        diff = np.flatnonzero((mine != theirs).any(axis=(1, 2)))
        assert len(diff) and k <= diff[0] < k + cs


def test_the_kernel_is_built_for_this_cpu_by_name():
    """-march=native would hide the instruction set from the cache key: a cache shared by machines
    (a cluster's workers on one file system) could hand an AVX-512 build to a CPU without it."""
    import subprocess
    from codegen.common.cbuild import host_arch_flags
    from codegen.model.arm import LANE_CFLAGS
    flags = host_arch_flags()
    assert flags and flags[0].startswith("-march=") and flags[0] != "-march=native"
    assert flags[0] in LANE_CFLAGS and "-fno-tree-vectorize" in LANE_CFLAGS
    # gcc takes the resolved name as it is
    subprocess.run(["gcc", flags[0], "-x", "c", "-fsyntax-only", "-"], input="int x;\n", text=True, check=True)


SANITIZED_SCRIPT = r"""
import dataclasses
import numpy as np
from codegen.control.sim import simulate_status
from codegen.ctrlgen.plant import ZohPlant
from codegen.design import problem as D
from codegen.model.arm import ArmModel
from tests.test_kernel_batch import _config, _mixed_references, _plants, _sensitivity_runs

pr = D.prepare(_config(3))[0]
san = ArmModel.build(3, 3, sanitize=True)
rng = np.random.default_rng(5)
n = pr.n_move
# lanes, forks and harmonic terms in one batch; then a failing family; then mixed references
for runs in (_sensitivity_runs(pr, rng), _sensitivity_runs(pr, rng, bad_gain=True),
             [pr.run(r, pl) for r in _mixed_references(pr, rng) for pl in _plants(pr)]):
    a, sa = simulate_status(pr.model, runs, pr.dt, n, 7, pr.ctrl_substeps, forks=False)
    b, sb = simulate_status(san, runs, pr.dt, n, 7, pr.ctrl_substeps)
    assert np.array_equal(sa, sb) and a.x.tobytes() == b.x.tobytes(), "sanitized kernel differs"
zoh = ZohPlant(san, np.stack([pl.params for pl in _plants(pr)] * 3), pr.config.move.control_rate_hz, pr.ctrl_substeps)
x = np.tile(np.concatenate([pr.nominal.q_start, np.zeros(pr.model.n)]), (9, 1))
for _ in range(5):
    x, ok = zoh.step_many(x, np.tile(pr.nominal.u_end, (9, 1)))
assert ok.all()
print("sanitized kernel: clean")
"""


def test_the_batch_paths_run_clean_under_asan_and_ubsan():
    """Lanes, forks (snapshots, record copies, a failing base), harmonic terms and ZOH plant batches in
    a kernel built with AddressSanitizer and UBSan: no report, and the numbers of the plain build."""
    from codegen.common.cbuild import run_sanitized
    from codegen.common.resources import repo_root
    res = run_sanitized(SANITIZED_SCRIPT, cwd=repo_root(), timeout=900)
    assert "sanitized kernel: clean" in res.stdout


@pytest.mark.parametrize("modes", [3, 2])
def test_one_step_per_tick_converges_to_finer_grids(modes):
    """One RK4 step per tick (the robust design's sensitivity grid) reads the reference at the step's
    middle, which is mid-tick: its torques and states differ from four steps per tick by the
    integration error only, about ten times two steps' (RK4's order). A reference read at the step's
    start instead (a quarter tick early) leaves a difference a thousand times larger."""
    pr = D.prepare(_config(modes))[0]
    refs = _references(pr)
    out = {}
    for cs in (1, 2, 4):
        p = pr.with_substeps(cs)
        assert p.dt * cs == pytest.approx(pr.dt * pr.ctrl_substeps, rel=1e-15) and p.n_move // cs == pr.n_move // pr.ctrl_substeps
        runs = [p.run(r, p.plant(1.1, 0.9, encoder_lsb_rad=0.0)) for r in refs]
        a, st = simulate_status(p.model, runs, p.dt, p.n_move + 100 * cs, cs, cs)
        assert (st > 0).all()
        out[cs] = a
    du1, du2 = (float(np.max(np.abs(out[c].u - out[4].u))) for c in (1, 2))
    dx1, dx2 = (float(np.max(np.abs(out[c].x - out[4].x))) for c in (1, 2))
    assert 0 < du2 < du1 < 30 * du2 and 0 < dx2 < dx1 < 30 * dx2


def test_with_substeps_keeps_the_tick_and_refuses_a_continuous_law(prob):
    p = prob.with_substeps(3)
    assert p.ctrl_substeps == 3 and p.with_substeps(3) is p
    assert p.dt * 3 == pytest.approx(prob.dt * prob.ctrl_substeps, rel=1e-15)
    assert p.n_move // 3 == prob.n_move // prob.ctrl_substeps and p.duration == prob.duration
    with pytest.raises(ValueError, match="substeps >= 1"):
        prob.with_substeps(0)
    with pytest.raises(ValueError, match="sampled controller"):
        dataclasses.replace(prob, ctrl_substeps=0).with_substeps(1)
