"""Calibrate the links' bending stiffness to a target natural-motion frequency.

The preset's EI values come from here: both links' EI are scaled by one factor
until the first zero-dynamics mode at the end of the move has the target frequency
(the natural-motion frequency of the paper, 4.2915 Hz).
"""
from __future__ import annotations

from dataclasses import replace

from scipy.optimize import brentq

from codegen.design.config import DesignConfig
from codegen.design.problem import arc_path
from codegen.model.arm import ArmModel
from codegen.model.statics import static_equilibrium
from codegen.model.zero_dynamics import linearize


def first_mode_hz(cfg: DesignConfig) -> float:
    arm = cfg.arm_params()
    model = ArmModel.get(*arm.n_modes)
    p = arm.vector()
    arc = arc_path(cfg)
    q, _ = static_equilibrium(model, p, arc.eval(arc.length)[0], None, cfg.path.elbow_sign)
    return float(linearize(model, p, q).frequencies_hz()[0])


def scale_stiffness(cfg: DesignConfig, s: float) -> DesignConfig:
    m = cfg.model
    return replace(cfg, model=replace(
        m, link1=replace(m.link1, EI_Nm2=m.link1.EI_Nm2 * s), link2=replace(m.link2, EI_Nm2=m.link2.EI_Nm2 * s)))


def calibrate_stiffness(cfg: DesignConfig, target_hz: float) -> DesignConfig:
    """``cfg`` with both links' EI scaled so the first zero-dynamics mode is ``target_hz``."""
    f0 = first_mode_hz(cfg)
    guess = (target_hz / f0) ** 2
    s = brentq(lambda s: first_mode_hz(scale_stiffness(cfg, s)) - target_hz, 0.5 * guess, 2.0 * guess, xtol=1e-12)
    return scale_stiffness(cfg, s)
