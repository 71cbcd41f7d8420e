"""Batched closed-loop simulation on the C kernel (fixed-step RK4, parallel over runs)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codegen.model.arm import ArmModel
from codegen.motion.path import ArcPath
from codegen.motion.trajectory import Reference

MODE_LAW, MODE_ZERO_U, MODE_FIXED_U, MODE_JOINT = 0, 1, 2, 3


@dataclass
class Run:
    """One trajectory: plant, model inside the law, path, reference and initial state."""

    plant_params: np.ndarray
    ctrl_params: np.ndarray
    path: ArcPath
    reference: Reference
    x0: np.ndarray
    gains: tuple[float, float] = (0.0, 0.0)   # kp [1/s^2], kd [1/s] of the output PD
    mode: int = MODE_LAW
    joint: np.ndarray | None = None          # MODE_JOINT: the joint servo's parameter block (IVM_JC doubles)


@dataclass
class SimResult:
    t: np.ndarray          # (n_rec,)
    x: np.ndarray          # (batch, n_rec, 2n)
    u: np.ndarray          # (batch, n_rec, 2)
    x_final: np.ndarray    # (batch, 2n)
    dt: float

    def q(self, n: int) -> np.ndarray:
        return self.x[..., :n]

    def qd(self, n: int) -> np.ndarray:
        return self.x[..., n:]


class SimulationError(RuntimeError):
    pass


def _step_times(dt: float, n_steps: int) -> np.ndarray:
    """Each step's start (just after its left end), middle and end (just before its right end)."""
    k = np.arange(n_steps)
    eps = 1e-9 * dt
    return np.stack([k * dt + eps, (k + 0.5) * dt, (k + 1) * dt - eps], axis=1).ravel()


def reference_samples(refs: list[Reference], dt: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n_unique, n_steps, 3, 3)``: p, pdot, pddot at each step's start, middle and end, of each
    distinct reference (by identity) in ``refs``, and ``(len(refs),)`` the row of each: a batch of
    plants under one reference evaluates and stores it once.

    The start is taken just after the step's left end and the end just before its right
    end: ``pddot`` of the paper's basis jumps at period boundaries, which fall on step
    boundaries, and RK4 must see the one-sided values there (p and pdot are continuous,
    so the offset of 1e-9 dt changes them by nothing measurable).
    """
    t = _step_times(dt, n_steps)
    rows: dict[int, int] = {}
    index = np.array([rows.setdefault(id(r), len(rows)) for r in refs], dtype=np.int32)
    unique = list({id(r): r for r in refs}.values())
    out = np.zeros((len(unique), n_steps * 3, 3))
    cache: dict = {}      # for this t: the quintic and each harmonic shape once per batch
    for i, r in enumerate(unique):
        out[i, :, 0], out[i, :, 1], out[i, :, 2] = r.eval(t, cache)
    return out.reshape(len(unique), n_steps, 3, 3), index


@dataclass
class ReferenceTerms:
    """A batch's references as the kernel sums them (``ivm_sim_t.harm_*``): a sample row per distinct
    quintic/shaped part (``rows``, ``index``) plus, per run, its harmonics as (shape, amplitude offset)
    pairs over unit-amplitude shapes that the batch shares: megabytes where full rows of samples
    (:func:`reference_samples`) take hundreds for a sensitivity batch."""

    rows: np.ndarray        # (n_parts, n_steps, 3, 3)
    index: np.ndarray       # (batch,) int32: each run's row
    terms: np.ndarray       # (batch, IVM_HT) int32
    amps: np.ndarray        # every run's amplitudes
    shape: np.ndarray       # (n_shapes, n_steps, 3, 3)
    period: np.ndarray      # (n_shapes, n_steps, 3) int32, -1 outside the harmonic
    divisor: np.ndarray     # (n_shapes,)


def reference_terms(refs: list[Reference], dt: float, n_steps: int, max_harmonics: int) -> ReferenceTerms:
    """:class:`ReferenceTerms` of ``refs``.  The kernel adds each harmonic with the operations of
    :meth:`Harmonic.eval` and :meth:`Reference.eval`, so a run sees the numbers of its full row; a
    reference with more than ``max_harmonics`` harmonics gets a full row of its own (no terms)."""
    t = _step_times(dt, n_steps)
    cache: dict = {}
    parts: dict = {}       # (quintic, shaper): a summed reference's part; id: a full row

    def part(r: Reference):
        return (r.quintic, r.shaper) if len(r.harmonics) <= max_harmonics else id(r)
    index = np.array([parts.setdefault(part(r), len(parts)) for r in refs], dtype=np.int32)
    firsts = {parts[part(r)]: r for r in reversed(refs)}
    rows = np.zeros((len(parts), n_steps * 3, 3))
    for key, i in parts.items():
        r = firsts[i]
        rows[i, :, 0], rows[i, :, 1], rows[i, :, 2] = r.arbitrary(t, cache) if isinstance(key, tuple) else r.eval(t, cache)
    shapes: dict = {}
    shape_list, period_list, divisor = [], [], []
    terms = np.zeros((len(refs), 1 + 2 * max_harmonics), dtype=np.int32)
    amps: list[float] = []
    for b, r in enumerate(refs):
        if len(r.harmonics) > max_harmonics:
            continue
        terms[b, 0] = len(r.harmonics)
        for i, h in enumerate(r.harmonics):
            key = (h.k, h.f_n, len(h.amplitudes), h.phase, h.basis)
            if key not in shapes:
                inside, jj, pos_u, vel_u, acc_u = h._shape(t)
                shapes[key] = len(shapes)
                shape_list.append(np.stack([pos_u, vel_u, acc_u], axis=-1))
                period_list.append(np.where(inside, jj, -1).astype(np.int32))
                divisor.append(h.rate_divisor)
            terms[b, 1 + 2 * i], terms[b, 2 + 2 * i] = shapes[key], len(amps)
            amps.extend(float(a) for a in h.amplitudes)
    shape = np.ascontiguousarray(shape_list or np.zeros((1, n_steps * 3, 3))).reshape(-1, n_steps, 3, 3)
    period = np.ascontiguousarray(period_list or np.full((1, n_steps * 3), -1, np.int32)).reshape(-1, n_steps, 3)
    return ReferenceTerms(rows.reshape(len(parts), n_steps, 3, 3), index, terms, np.array(amps or [0.0]),
                          shape, period, np.array(divisor or [0.0]))


@dataclass
class ForkPlan:
    """Runs that equal another run of the batch until a step: the kernel integrates each base once and
    starts the runs forked from it at their fork steps (``ivm_sim_t.fork_*``)."""

    fork_from: np.ndarray    # (batch,) int32, -1: a base or a run on its own
    fork_step: np.ndarray    # (batch,) int32
    first: np.ndarray        # (batch,) int32: a base's forked runs in ``deps``
    count: np.ndarray        # (batch,) int32
    deps: np.ndarray         # (n_forked,) int32: by base, then by fork step
    order: np.ndarray        # (n_forked,) int32: by fork step

    @property
    def n_forked(self) -> int:
        return len(self.deps)


def fork_plan(runs: list[Run], rt: ReferenceTerms, n_steps: int, ctrl_substeps: int) -> ForkPlan | None:
    """Which runs can start from another's state instead of from rest: the same plant, model, path,
    gains, servo block, start and reference but for harmonic amplitudes, so the two are the same to
    the bit until the first period whose amplitude differs begins.  A sampled controller at tick k
    reads the reference at mid-tick, step k + ctrl_substeps // 2 (ticks every ctrl_substeps steps), so the fork
    step is the last tick boundary at or before that period's first step.  The first run of each
    such family is its base.  None if no run forks (the optimizer's sensitivity batches fork all but
    one run per plant: each perturbs one period)."""
    if ctrl_substeps <= 0 or len(runs) < 2:
        return None
    first_step: dict[tuple[int, int], int] = {}

    def period_start(shape: int, period: int) -> int:
        key = (shape, period)
        if key not in first_step:
            hit = np.flatnonzero((rt.period[shape] == period).any(axis=1))
            first_step[key] = int(hit[0]) if len(hit) else n_steps
        return first_step[key]

    families: dict[tuple, int] = {}
    fork_from = np.full(len(runs), -1, np.int32)
    fork_step = np.zeros(len(runs), np.int32)
    for b, r in enumerate(runs):
        hs = r.reference.harmonics
        if rt.terms[b, 0] != len(hs):        # a full row of its own
            continue
        shapes = tuple(int(rt.terms[b, 1 + 2 * i]) for i in range(len(hs)))
        key = (r.plant_params.tobytes(), r.ctrl_params.tobytes(), r.path.coefficients().tobytes(),
               tuple(r.gains), r.x0.tobytes(), r.mode, b"" if r.joint is None else r.joint.tobytes(),
               int(rt.index[b]), shapes, tuple(len(h.amplitudes) for h in hs))
        base = families.setdefault(key, b)
        if base == b:
            continue
        k_diff = n_steps
        for i, (h, hb) in enumerate(zip(hs, runs[base].reference.harmonics)):
            for j in np.flatnonzero(np.asarray(h.amplitudes) != np.asarray(hb.amplitudes)):
                k_diff = min(k_diff, period_start(shapes[i], int(j)))
        step = (k_diff // ctrl_substeps) * ctrl_substeps
        if step > 0:
            fork_from[b], fork_step[b] = base, step
    forked = np.flatnonzero(fork_from >= 0).astype(np.int32)
    if not len(forked):
        return None
    deps = forked[np.lexsort((fork_step[forked], fork_from[forked]))]
    first = np.zeros(len(runs), np.int32)
    count = np.zeros(len(runs), np.int32)
    for pos, d in enumerate(deps):
        base = fork_from[d]
        if count[base] == 0:
            first[base] = pos
        count[base] += 1
    order = forked[np.argsort(fork_step[forked], kind="stable")]
    return ForkPlan(fork_from, fork_step, first, count, deps, order)


def simulate(model: ArmModel, runs: list[Run], dt: float, n_steps: int, decimate: int = 1,
             ctrl_substeps: int = 0, lanes: bool = True, ref_terms: bool = True, forks: bool = True) -> SimResult:
    """Integrate all ``runs`` over ``n_steps`` steps of ``dt``; record every ``decimate`` steps.

    ``ctrl_substeps > 0`` samples the law like a digital controller: evaluated once every
    ``ctrl_substeps`` steps (at the state predicted to the middle of that tick) and held.
    ``lanes=False`` integrates every run on its own instead of in groups on the CPU's vector
    lanes; ``ref_terms=False`` passes every distinct reference as full rows of samples instead of
    letting the kernel sum the harmonics; ``forks=False`` integrates every run from its start even
    where it equals another run up to a step (:func:`fork_plan`); the numbers are the same to the
    bit either way (the switches are for tests and benchmarks).  A run that fails raises :class:`SimulationError` naming it and the step.
    """
    res, status = simulate_status(model, runs, dt, n_steps, decimate, ctrl_substeps, lanes, ref_terms, forks)
    bad = np.nonzero(status < 0)[0]
    if len(bad):
        k = -int(status[bad[0]]) - 1
        raise SimulationError(
            f"simulation of run {int(bad[0])} failed at step {k} (t = {k * dt:.4f} s): "
            "mass matrix not positive definite, singular output Jacobian or non-finite state"
        )
    return res


def simulate_status(model: ArmModel, runs: list[Run], dt: float, n_steps: int, decimate: int = 1,
                    ctrl_substeps: int = 0, lanes: bool = True, ref_terms: bool = True,
                    forks: bool = True) -> tuple[SimResult, np.ndarray]:
    """:func:`simulate` without the check: the result and the kernel's status of each run (the number
    of records, or ``-(k + 1)`` for a run that failed at step k, whose records stop there)."""
    if ctrl_substeps < 0:
        raise ValueError(f"ctrl_substeps must be 0 or a positive integer, got {ctrl_substeps}")
    if not runs:
        raise ValueError("no runs to simulate")
    modes = {r.mode for r in runs}
    if len(modes) != 1:
        raise ValueError("all runs of a batch must use the same mode")
    b = len(runs)
    n = model.n
    ns = 2 * n
    ffi, lib = model.ffi, model.lib
    refs = [r.reference for r in runs]
    rt = reference_terms(refs, dt, n_steps, lib.IVM_MAX_HARM) if ref_terms else None
    ref, ref_index = (rt.rows, rt.index) if rt is not None else reference_samples(refs, dt, n_steps)
    x0 = np.ascontiguousarray([r.x0 for r in runs], float)
    pp = np.ascontiguousarray([r.plant_params for r in runs], float)
    pc = np.ascontiguousarray([r.ctrl_params for r in runs], float)
    path = np.ascontiguousarray([r.path.coefficients() for r in runs], float)
    gains = np.ascontiguousarray([r.gains for r in runs], float)
    n_rec = n_steps // decimate + 1
    out = np.zeros((b, n_rec, ns + 2))
    xf = np.zeros((b, ns))
    status = np.zeros(b, dtype=np.int32)
    keep = [ref, ref_index, x0, pp, pc, path, gains, out, xf]
    s = ffi.new("ivm_sim_t *")
    s.batch, s.n_steps, s.dt, s.mode, s.decimate, s.n_rec = b, n_steps, dt, runs[0].mode, decimate, n_rec
    s.ctrl_substeps = ctrl_substeps
    s.no_lanes = 0 if lanes else 1
    if rt is not None:
        assert rt.terms.shape[1] == lib.IVM_HT
        keep += [rt.terms, rt.amps, rt.shape, rt.period, rt.divisor]
        s.harm_terms, s.harm_period = (ffi.cast("int *", ffi.from_buffer(a)) for a in (rt.terms, rt.period))
        s.harm_amp, s.harm_shape, s.harm_divisor = (ffi.cast("double *", ffi.from_buffer(a))
                                                    for a in (rt.amps, rt.shape, rt.divisor))
        plan = fork_plan(runs, rt, n_steps, ctrl_substeps) if forks and lanes else None
        if plan is not None:
            snap = np.zeros(b * lib.ivm_snap_bytes(), np.uint8)
            keep += [plan.fork_from, plan.fork_step, plan.first, plan.count, plan.deps, plan.order, snap]
            s.fork_from, s.fork_step, s.fork_first, s.fork_count, s.fork_deps, s.fork_order = (
                ffi.cast("int *", ffi.from_buffer(a))
                for a in (plan.fork_from, plan.fork_step, plan.first, plan.count, plan.deps, plan.order))
            s.n_forked = plan.n_forked
            s.snap = ffi.cast("void *", ffi.from_buffer(snap))
    s.x0, s.plant_params, s.ctrl_params = (ffi.cast("double *", ffi.from_buffer(a)) for a in (x0, pp, pc))
    s.path, s.gains, s.ref = (ffi.cast("double *", ffi.from_buffer(a)) for a in (path, gains, ref))
    s.ref_index = ffi.cast("int *", ffi.from_buffer(ref_index))
    s.u_fixed = ffi.NULL
    if runs[0].mode == MODE_JOINT:
        if ctrl_substeps <= 0:
            raise ValueError("the joint-servo structure is a digital controller: ctrl_substeps must be > 0")
        joint = np.ascontiguousarray([r.joint for r in runs], float)
        if joint.shape != (b, lib.IVM_JC):
            raise ValueError(f"joint parameter blocks must have {lib.IVM_JC} entries each")
        keep.append(joint)
        s.joint = ffi.cast("double *", ffi.from_buffer(joint))
    else:
        s.joint = ffi.NULL
    s.out = ffi.cast("double *", ffi.from_buffer(out))
    s.x_final = ffi.cast("double *", ffi.from_buffer(xf))
    lib.ivm_simulate(s, ffi.cast("int *", ffi.from_buffer(status)))
    del keep
    return SimResult(np.arange(n_rec) * dt * decimate, out[..., :ns], out[..., ns:], xf, dt), status
