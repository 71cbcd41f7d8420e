"""Operating envelope of the move: the design's closed-loop states at every tick plus margins.

The nominal states come from the kernel's sampled closed loop (the design's digital
controller: reference, gains, control rate and substeps) over the move and the hold.
Margins cover tracking error and sensor noise: random perturbations of every coordinate
(absolute for the joints, relative plus absolute for the modal coordinates), drawn
independently for the previous tick's velocity (so the mid-tick prediction's range is
covered with margin too), and of the reference.
"""
from __future__ import annotations

import math

import numpy as np

from codegen.model.arm import ArmModel
from codegen.control.sim import Run, simulate

from codegen.ctrlgen.law import prev_name
from codegen.ctrlgen.reference import RefTables, eval_ref
from codegen.ctrlgen.spec import DesignSpec

JOINT_Q_MARGIN = 5e-3        # rad
JOINT_QD_MARGIN = 0.05       # rad/s
MODAL_REL_MARGIN = 0.25      # of each modal coordinate's range over the move
MODAL_Q_ABS = 2e-5
MODAL_QD_ABS = 2e-3
REF_REL_MARGIN = 0.02


def nominal_trajectory(spec: DesignSpec, gains, rate_hz: float, hold_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) at every tick of move + hold: the design's sampled loop (law at mid-tick, ZOH)."""
    model = ArmModel.get(*spec.n_modes)
    sub = spec.substeps
    n_ticks = int(math.ceil(spec.duration * rate_hz - 1e-9)) + int(math.ceil(hold_s * rate_hz - 1e-9))
    x0 = np.concatenate([spec.q_start, np.zeros(model.n)])
    run = Run(spec.params, spec.params, spec.path, spec.reference, x0, gains)
    res = simulate(model, [run], 1.0 / rate_hz / sub, n_ticks * sub, decimate=sub, ctrl_substeps=sub)
    return res.t, res.x[0]


def samples(spec: DesignSpec, tab: RefTables, x: np.ndarray, n: int, seed: int) -> dict[str, np.ndarray]:
    """n envelope samples: nominal tick states (random ticks) with random margins."""
    from codegen.model.arm import symbolic_arm
    arm = symbolic_arm(*spec.n_modes)
    nq = len(arm.q)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), n)
    k = np.minimum(idx, tab.move_ticks)
    p, pd, pdd, _ = eval_ref(tab, k)
    ref = [p * 2.0**-tab.q_p, pd * 2.0**-tab.q_pd, pdd * 2.0**-tab.q_pdd]
    span_q = np.ptp(x[:, :nq], axis=0)
    span_qd = np.max(np.abs(x[:, nq:]), axis=0)
    out = {}
    for i, s in enumerate(arm.q):
        m = JOINT_Q_MARGIN if i < 2 else MODAL_REL_MARGIN * span_q[i] + MODAL_Q_ABS
        out[str(s)] = x[idx, i] + rng.uniform(-m, m, n)
    prev = np.maximum(idx - 1, 0)
    for i, s in enumerate(arm.qd):
        m = JOINT_QD_MARGIN if i < 2 else MODAL_REL_MARGIN * span_qd[i] + MODAL_QD_ABS
        out[str(s)] = x[idx, nq + i] + rng.uniform(-m, m, n)
    for i, s in enumerate(arm.qd):
        m = JOINT_QD_MARGIN if i < 2 else MODAL_REL_MARGIN * span_qd[i] + MODAL_QD_ABS
        out[prev_name(str(s))] = x[prev, nq + i] + rng.uniform(-m, m, n)
    for name, v in zip(("p", "pd", "pdd"), ref):
        scale = REF_REL_MARGIN * np.max(np.abs(v))
        out[name] = v + rng.uniform(-scale, scale, n)
    return out
