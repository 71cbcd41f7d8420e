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


def reference_samples(refs: list[Reference], dt: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n_unique, n_steps, 3, 3)``: p, pdot, pddot at each step's start, middle and end, of each
    distinct reference (by identity) in ``refs``, and ``(len(refs),)`` the row of each: a batch of
    plants under one reference evaluates and stores it once.

    The start is taken just after the step's left end and the end just before its right
    end: ``pddot`` of the paper's basis jumps at period boundaries, which fall on step
    boundaries, and RK4 must see the one-sided values there (p and pdot are continuous,
    so the offset of 1e-9 dt changes them by nothing measurable).
    """
    k = np.arange(n_steps)
    eps = 1e-9 * dt
    t = np.stack([k * dt + eps, (k + 0.5) * dt, (k + 1) * dt - eps], axis=1).ravel()
    rows: dict[int, int] = {}
    index = np.array([rows.setdefault(id(r), len(rows)) for r in refs], dtype=np.int32)
    unique = list({id(r): r for r in refs}.values())
    out = np.zeros((len(unique), n_steps * 3, 3))
    cache: dict = {}      # for this t: the quintic and each harmonic shape once per batch
    for i, r in enumerate(unique):
        out[i, :, 0], out[i, :, 1], out[i, :, 2] = r.eval(t, cache)
    return out.reshape(len(unique), n_steps, 3, 3), index


def simulate(model: ArmModel, runs: list[Run], dt: float, n_steps: int, decimate: int = 1,
             ctrl_substeps: int = 0, lanes: bool = True) -> SimResult:
    """Integrate all ``runs`` over ``n_steps`` steps of ``dt``; record every ``decimate`` steps.

    ``ctrl_substeps > 0`` samples the law like a digital controller: evaluated once every
    ``ctrl_substeps`` steps (at the state predicted to the middle of that tick) and held.
    ``lanes=False`` integrates every run on its own instead of in groups on the CPU's vector
    lanes; the numbers are the same to the bit (the switch is for tests and benchmarks).
    A run that fails raises :class:`SimulationError` naming it and the step.
    """
    res, status = simulate_status(model, runs, dt, n_steps, decimate, ctrl_substeps, lanes)
    bad = np.nonzero(status < 0)[0]
    if len(bad):
        k = -int(status[bad[0]]) - 1
        raise SimulationError(
            f"simulation of run {int(bad[0])} failed at step {k} (t = {k * dt:.4f} s): "
            "mass matrix not positive definite, singular output Jacobian or non-finite state"
        )
    return res


def simulate_status(model: ArmModel, runs: list[Run], dt: float, n_steps: int, decimate: int = 1,
                    ctrl_substeps: int = 0, lanes: bool = True) -> tuple[SimResult, np.ndarray]:
    """:func:`simulate` without the check: the result and the kernel's status of each run (the number
    of records, or ``-(k + 1)`` for a run that failed at step k, whose records stop there)."""
    if ctrl_substeps < 0 or ctrl_substeps % 2:
        raise ValueError(f"ctrl_substeps must be 0 or a positive even number, got {ctrl_substeps}")
    if not runs:
        raise ValueError("no runs to simulate")
    modes = {r.mode for r in runs}
    if len(modes) != 1:
        raise ValueError("all runs of a batch must use the same mode")
    b = len(runs)
    n = model.n
    ns = 2 * n
    ref, ref_index = reference_samples([r.reference for r in runs], dt, n_steps)
    x0 = np.ascontiguousarray([r.x0 for r in runs], float)
    pp = np.ascontiguousarray([r.plant_params for r in runs], float)
    pc = np.ascontiguousarray([r.ctrl_params for r in runs], float)
    path = np.ascontiguousarray([r.path.coefficients() for r in runs], float)
    gains = np.ascontiguousarray([r.gains for r in runs], float)
    n_rec = n_steps // decimate + 1
    out = np.zeros((b, n_rec, ns + 2))
    xf = np.zeros((b, ns))
    status = np.zeros(b, dtype=np.int32)
    ffi, lib = model.ffi, model.lib
    keep = [ref, ref_index, x0, pp, pc, path, gains, out, xf]
    s = ffi.new("ivm_sim_t *")
    s.batch, s.n_steps, s.dt, s.mode, s.decimate, s.n_rec = b, n_steps, dt, runs[0].mode, decimate, n_rec
    s.ctrl_substeps = ctrl_substeps
    s.no_lanes = 0 if lanes else 1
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
