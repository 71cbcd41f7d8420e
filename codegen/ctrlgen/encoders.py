"""Joint encoders as the robust controller and its plants see them: the count's size in radians and
the angles a plant's encoders report. Kept free of sympy and the fixed-point IR so the HIL's plant
process (hil/flexarm.py) imports only this; the generator and verify use the same definitions."""
from __future__ import annotations

import math

import numpy as np

from codegen.ctrlgen.plants import PlantSpec


def encoder_lsb(counts_per_rev: int) -> float:
    """Radians per count, the float the kernel's joint_law rounds to (and the IR's constant)."""
    return 2 * math.pi / counts_per_rev


def measured_joint_angles(x: np.ndarray, ps: PlantSpec, offset: np.ndarray) -> np.ndarray:
    """Joint angles th = (phi1, phi2 - phi1) as the plant's encoder reports them (float rad)."""
    th = np.array([x[0], x[1] - x[0]])
    if ps.encoder_counts_per_rev:
        lsb = encoder_lsb(ps.encoder_counts_per_rev)
        th = lsb * np.floor((th - offset) / lsb + 0.5) + offset
    return th
