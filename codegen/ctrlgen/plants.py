"""Perturbed plants for ``invctl verify --plant`` and the mismatch grid of verify.json.

A plant is the design's arm with ``ArmParams.scaled(stiffness, payload, damping)``, a transport
delay of ``delay_ticks`` control ticks (a FIFO of commands), optionally a coarser encoder
(``encoder_counts_per_rev``: th is rounded to that LSB before the controller's counts are formed;
``seed`` then shifts that grid by a random fraction of its LSB), started at its own static
equilibrium with the rigid endpoint on the path start (codegen.model.statics.static_equilibrium).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np

from codegen.model.params import ENCODER_MAX_COUNTS_PER_REV, ArmParams

from codegen.ctrlgen.spec import DesignSpec, GenerateError
# the --plant pass criterion, shared with the design's automatic servo bandwidth
from codegen.control.arrival import END_ERROR_BOUND_M, SETTLE_S  # noqa: F401

KEYS = ("stiffness_scale", "payload_scale", "damping_scale", "delay_ticks", "encoder_counts_per_rev", "seed")
MAX_DELAY = 16
GRID = {"stiffness_scale": (0.8, 0.9, 1.0, 1.1, 1.2), "payload_scale": (0.5, 1.0, 1.5),
        "damping_scale": (0.5, 1.0, 2.0), "delay_ticks": (0, 1, 2)}
CORNERS = {"stiffness_scale": (0.8, 1.2), "payload_scale": (0.5, 1.5), "damping_scale": (0.5, 2.0),
           "delay_ticks": (0, 2)}


@dataclass(frozen=True)
class PlantSpec:
    stiffness_scale: float = 1.0
    payload_scale: float = 1.0
    damping_scale: float = 1.0
    delay_ticks: int = 0
    encoder_counts_per_rev: int = 0    # 0: the plant's encoder is the controller's
    seed: int = 0

    @property
    def nominal(self) -> bool:
        return self == PlantSpec()

    def to_dict(self) -> dict:
        return asdict(self)


def parse_plant(text: str) -> PlantSpec:
    """``KEY=VALUE,...`` -> PlantSpec; an unknown key or a bad value is a GenerateError naming the key."""
    vals: dict = {}
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        if "=" not in item:
            raise GenerateError(f"--plant: {item!r} is not KEY=VALUE (keys: {', '.join(KEYS)})")
        k, v = (s.strip() for s in item.split("=", 1))
        if k not in KEYS:
            raise GenerateError(f"--plant: unknown key {k!r} (keys: {', '.join(KEYS)})")
        if k in vals:
            raise GenerateError(f"--plant: key {k!r} given twice")
        if k in ("delay_ticks", "encoder_counts_per_rev", "seed"):
            try:
                iv = int(v)
            except ValueError:
                raise GenerateError(f"--plant: {k} must be an integer, got {v!r}") from None
            if k == "delay_ticks" and not 0 <= iv <= MAX_DELAY:
                raise GenerateError(f"--plant: delay_ticks must be in [0, {MAX_DELAY}], got {iv}")
            if k == "encoder_counts_per_rev" and not 16 <= iv <= ENCODER_MAX_COUNTS_PER_REV:
                raise GenerateError(f"--plant: encoder_counts_per_rev must be in [16, 2^32], got {iv}")
            if k == "seed" and iv < 0:
                raise GenerateError(f"--plant: seed must be >= 0, got {iv}")
            vals[k] = iv
        else:
            try:
                fv = float(v)
            except ValueError:
                raise GenerateError(f"--plant: {k} must be a number, got {v!r}") from None
            if not (math.isfinite(fv) and 0.1 <= fv <= 10.0):
                raise GenerateError(f"--plant: {k} must be in [0.1, 10], got {v!r}")
            vals[k] = fv
    return PlantSpec(**vals)


def arm_params(spec: DesignSpec) -> ArmParams:
    """The design's ArmParams (design.json model.params, checked against model.param_vector on reading)."""
    return spec.arm


def grid(full: bool = False, n_sample: int = 24, seed: int = 0) -> list[PlantSpec]:
    """The mismatch grid: every corner of CORNERS, the nominal and (unless ``full``) ``n_sample``
    further points drawn from the full product GRID without replacement."""
    keys = list(GRID)
    every = [dict(zip(keys, v)) for v in itertools.product(*GRID.values())]
    corners = [dict(zip(keys, v)) for v in itertools.product(*CORNERS.values())]
    nominal = {"stiffness_scale": 1.0, "payload_scale": 1.0, "damping_scale": 1.0, "delay_ticks": 0}
    if full:
        chosen = every
    else:
        chosen = corners + [nominal]
        rest = [p for p in every if p not in chosen]
        rng = np.random.default_rng(seed)
        idx = rng.choice(len(rest), size=min(n_sample, len(rest)), replace=False)
        chosen += [rest[i] for i in sorted(idx)]
    return [PlantSpec(**p) for p in chosen]
