"""The flexible arm as the HIL plant: the design's own model (no second copy of the physics).

Torques from the bus are held over each tick (zero-order hold) and integrated with the
simulation kernel's RK4 (``codegen.ctrlgen.plant.ZohPlant``). Optional sensor effects:
quantization of every coordinate to a step and Gaussian noise, both seeded.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from codegen.ctrlgen.plant import ZohPlant
from codegen.model import ArmModel


@dataclass(frozen=True)
class SensorModel:
    """Per-signal quantization step and noise standard deviation (0: off)."""

    q_step: float = 0.0      # [rad or modal unit]
    qd_step: float = 0.0
    q_noise: float = 0.0
    qd_noise: float = 0.0
    seed: int = 0


class FlexArmPlant:
    """``reset() / sensors() / step(u, dt)`` plant for :mod:`hil.bus_plant`, recording its trajectory."""

    def __init__(self, n_modes: tuple[int, int], params: np.ndarray, x0: np.ndarray, rate_hz: float,
                 substeps: int = 4, sensor: SensorModel | None = None) -> None:
        self.model = ArmModel.get(*n_modes)
        self.n = self.model.n
        self.rate_hz = rate_hz
        self._zoh = ZohPlant(self.model, params, rate_hz, substeps)
        self._x0 = np.array(x0, float)
        self.sensor = sensor or SensorModel()
        self.reset()

    def reset(self) -> None:
        self.x = self._x0.copy()
        self.history: list[np.ndarray] = [self.x.copy()]
        self.torques: list[tuple[float, float]] = []
        self._rng = np.random.default_rng(self.sensor.seed)

    def _measure(self, v: np.ndarray, step: float, noise: float) -> np.ndarray:
        if noise > 0:
            v = v + self._rng.normal(0.0, noise, v.shape)
        if step > 0:
            v = np.round(v / step) * step
        return v

    def sensors(self) -> tuple[list[float], list[float]]:
        s = self.sensor
        q = self._measure(self.x[: self.n], s.q_step, s.q_noise)
        qd = self._measure(self.x[self.n :], s.qd_step, s.qd_noise)
        return list(q), list(qd)

    def step(self, u: Sequence[float], dt: float) -> None:
        if abs(dt * self.rate_hz - 1.0) > 1e-9:
            raise ValueError(f"plant built for {self.rate_hz:g} Hz ticks, asked to step {dt:g} s")
        self.x = self._zoh.step(self.x, np.asarray(u, float))
        self.history.append(self.x.copy())
        self.torques.append((float(u[0]), float(u[1])))

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """States ``(n_ticks + 1, 2n)`` and held torques ``(n_ticks, 2)``."""
        return np.array(self.history), np.array(self.torques).reshape(-1, 2)
