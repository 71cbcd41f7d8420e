"""The flexible arm as the HIL plant: the design's own model (no second copy of the physics).

Torques from the bus are held over each tick (zero-order hold) and integrated with the
simulation kernel's RK4 (``codegen.ctrlgen.plant.ZohPlant``). Optional sensor effects:
quantization of every coordinate to a step and Gaussian noise, both seeded.

A perturbed plant (``invctl hil --plant``, :mod:`hil.plant_setup`) comes in as its scaled
parameter vector and its own static equilibrium ``x0``, plus a command delay of
``delay_ticks`` (a FIFO: tick k applies the command of tick k - delay; until the first command
has come through, the plant holds that first command, as verify's closed loop does) and an
:class:`EncoderModel` (the joint encoder counts the robust controller reads).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from codegen.ctrlgen.plant import ZohPlant
from codegen.ctrlgen.plants import PlantSpec
from codegen.ctrlgen.encoders import encoder_lsb, measured_joint_angles, measured_joint_angles_scalar, plant_encoder_lsb
from codegen.model.arm import ArmModel


@dataclass(frozen=True)
class SensorModel:
    """Per-signal quantization step and noise standard deviation (0: off)."""

    q_step: float = 0.0      # [rad or modal unit]
    qd_step: float = 0.0
    q_noise: float = 0.0
    qd_noise: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class EncoderModel:
    """Joint encoders as verify's closed loop forms them (codegen.ctrlgen.verify_robust).

    ``plant`` is the --plant spec (its encoder_counts_per_rev rounds th first, shifted by
    ``offset``); ``ctrl_counts_per_rev`` is the controller's IVC_ENCODER_COUNTS_PER_REV.
    """

    ctrl_counts_per_rev: int
    plant: dict            # codegen.ctrlgen.plants.PlantSpec.to_dict()
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        # resolved once: the per-tick path must stay cheap (lock-step ticks are bounded by the
        # node's watchdog, and the first import of the ctrlgen modules takes about a second)
        object.__setattr__(self, "_spec", PlantSpec(**self.plant))
        object.__setattr__(self, "_offset", np.asarray(self.offset, float))
        object.__setattr__(self, "_lsb", encoder_lsb(self.ctrl_counts_per_rev))
        object.__setattr__(self, "_plant_lsb", plant_encoder_lsb(self._spec))

    def th(self, x: np.ndarray) -> np.ndarray:
        """Measured joint angles th = (phi1, phi2 - phi1) [rad] (float, the plant's encoder grid)."""
        return measured_joint_angles(x, self._spec, self._offset)   # the one definition verify uses

    def counts(self, x: np.ndarray) -> list[int]:
        """The controller's encoder counts of ``th(x)``, as verify forms them (floor(th / lsb + 0.5),
        clipped to int32), in Python floats: the same doubles as the numpy form (tests compare them)."""
        th = measured_joint_angles_scalar(float(x[0]), float(x[1]), self._plant_lsb, *self.offset)
        lo, hi = -2**31, 2**31 - 1
        return [min(max(math.floor(v / self._lsb + 0.5), lo), hi) for v in th]


class FlexArmPlant:
    """``reset() / sensors() / step(u, dt)`` plant for :mod:`hil.bus_plant`, recording its trajectory."""

    def __init__(self, n_modes: tuple[int, int], params: np.ndarray, x0: np.ndarray, rate_hz: float,
                 substeps: int = 4, sensor: SensorModel | None = None, delay_ticks: int = 0,
                 encoder: EncoderModel | None = None) -> None:
        if not 0 <= delay_ticks <= 10_000:
            raise ValueError(f"delay_ticks must be >= 0, got {delay_ticks}")
        self.delay_ticks = int(delay_ticks)
        self.encoder = encoder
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
        self.torques: list[tuple[float, float]] = []   # the torques applied (after the delay)
        self._fifo: deque[tuple[float, float]] | None = None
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
        if self.encoder is not None and self.encoder.plant.get("encoder_counts_per_rev"):
            # the exact law on a coarser plant encoder: its joint angles through that grid (as verify)
            th = self.encoder.th(self.x)
            q[0], q[1] = th[0], th[0] + th[1]
        return list(q), list(qd)

    def encoder_counts(self) -> list[int]:
        """Joint encoder counts for the robust structure's sensor group."""
        if self.encoder is None:
            raise ValueError("this plant has no encoder model (the robust sensor group needs one)")
        return self.encoder.counts(self.x)

    def step(self, u: Sequence[float], dt: float) -> None:
        if abs(dt * self.rate_hz - 1.0) > 1e-9:
            raise ValueError(f"plant built for {self.rate_hz:g} Hz ticks, asked to step {dt:g} s")
        u_new = (float(u[0]), float(u[1]))
        if self._fifo is None:
            self._fifo = deque([u_new] * self.delay_ticks)
        self._fifo.append(u_new)
        u_apply = self._fifo.popleft()
        self.x = self._zoh.step(self.x, u_apply)   # a new array each tick: history keeps it as is
        self.history.append(self.x)
        self.torques.append(u_apply)

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """States ``(n_ticks + 1, 2n)`` and held torques ``(n_ticks, 2)``."""
        return np.array(self.history), np.array(self.torques).reshape(-1, 2)
