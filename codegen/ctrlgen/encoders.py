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


def plant_encoder_lsb(ps: PlantSpec) -> float:
    """The plant's encoder count in rad (0: exact angles, no --plant encoder_counts_per_rev)."""
    return encoder_lsb(ps.encoder_counts_per_rev) if ps.encoder_counts_per_rev else 0.0


def plant_encoder(ps: PlantSpec) -> tuple[float, np.ndarray]:
    """The plant's encoder: its count (:func:`plant_encoder_lsb`) and the shift of its count grid
    (a seeded draw in [0, count) per joint; none without a seed)."""
    lsb = plant_encoder_lsb(ps)
    rng = np.random.default_rng(ps.seed)
    offset = rng.uniform(0.0, lsb, 2) if ps.seed and lsb else np.zeros(2)
    return lsb, offset


def measured_joint_angles(x: np.ndarray, ps: PlantSpec, offset: np.ndarray) -> np.ndarray:
    """Joint angles th = (phi1, phi2 - phi1) as the plant's encoder reports them (float rad)."""
    lsb = plant_encoder_lsb(ps)
    return measured_joint_angles_many(np.asarray(x)[None, :], np.array([lsb]), np.asarray(offset)[None, :])[0]


def measured_joint_angles_many(x: np.ndarray, lsb: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """:func:`measured_joint_angles` of many plants at once: states ``x`` ``(P, 2n)``, each plant's
    encoder count ``lsb`` ``(P,)`` in rad (0: exact angles) and count offsets ``(P, 2)``."""
    th = np.stack([x[:, 0], x[:, 1] - x[:, 0]], axis=1)
    quantized = (lsb > 0)[:, None]
    step = np.where(lsb > 0, lsb, 1.0)[:, None]
    return np.where(quantized, step * np.floor((th - offsets) / step + 0.5) + offsets, th)


def measured_joint_angles_scalar(phi1: float, phi2: float, lsb: float, off1: float, off2: float) -> tuple[float, float]:
    """:func:`measured_joint_angles_many` of one plant in Python floats, the same operations in the same
    order (so the same doubles; tests/test_hil_plant_tick.py compares them): the HIL plant's tick, where
    building numpy arrays for two numbers costs more than the arithmetic."""
    th1, th2 = phi1, phi2 - phi1
    if lsb > 0:
        th1 = lsb * math.floor((th1 - off1) / lsb + 0.5) + off1
        th2 = lsb * math.floor((th2 - off2) / lsb + 0.5) + off2
    return th1, th2
