"""Figures of merit of a HIL run, from the plant's recorded trajectory (host side)."""
from __future__ import annotations

import numpy as np

from codegen.model.arm import ArmModel
from codegen.motion.path import ArcPath
from codegen.motion.trajectory import Reference


def move_start_tick(state_changes: list) -> int | None:
    """First tick at which the node reported MOVE."""
    for k, s in state_changes:
        if s == "MOVE":
            return int(k)
    return None


def run_metrics(model: ArmModel, params: np.ndarray, path: ArcPath,
                reference: Reference, q_end: np.ndarray, x: np.ndarray, dt: float, k0: int,
                hold_s: float) -> dict:
    """Path error of the controlled point, true-endpoint deviation and residual deflection.

    ``x[k]`` is the plant state at tick ``k``; the controller's reference time there is
    ``(k - k0) dt`` (clamped to the move: before it the start point, after it the end).
    """
    n = model.n
    k = np.arange(len(x))
    t_ref = np.clip((k - k0) * dt, 0.0, None)
    p = reference.eval(t_ref)[0]
    P = path.eval(p)[0]
    y = model.output_many(x[:, :n], params)
    tip = model.points_many(x[:, :n], params)["tip"]
    T = reference.duration
    move_end = k0 + int(round(T / dt))
    after = (k >= move_end) & (k <= move_end + int(round(hold_s / dt)))
    d = model.residual_deflection_m(x[:, :n], q_end, params)
    active = k >= k0
    err = np.linalg.norm(y - P, axis=1)
    return {
        "max_path_error_m": float(np.max(err[active])),
        "true_endpoint_max_deviation_m": float(np.max(path.distance_from_arc(tip)[active])),
        "peak_beam_deflection_m": model.peak_residual_deflection_m(x[after, :n], q_end, params),
        "ticks_after_move": int(after.sum()),
        "_series": {"t": (k - k0) * dt, "path_error": err, "deflection": d},
    }
