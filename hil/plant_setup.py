"""The plant ``invctl hil --plant`` runs, defined by the same code as ``invctl verify --plant``.

The spec string is parsed by ``codegen.ctrlgen.plants.parse_plant`` (same keys, limits and error
messages), and the perturbed plant (scaled ArmParams, its own static equilibrium at the path
start and end, the encoder grid offset drawn from its seed) comes from the helpers
``codegen.ctrlgen.verify_robust`` uses for its closed loop, so that the HIL residual can be
compared with verify's row for the same plant.  Those helpers take a generated ``Controller``
but read only ``spec``, ``tables.move_ticks`` and ``opts.rate_hz``: :class:`VerifyView` is that
much of one, built from the design and the generated header (no controller rebuild).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from codegen.ctrlgen import verify_robust as vr
from codegen.ctrlgen.plants import PlantSpec, parse_plant
from codegen.ctrlgen.encoders import plant_encoder
from codegen.ctrlgen.spec import DesignSpec

__all__ = ["PlantSetup", "VerifyView", "parse_plant", "plant_setup", "plant_metrics", "hold_ticks"]


class VerifyView(SimpleNamespace):
    """The attributes of a ``codegen.ctrlgen.generate.Controller`` that verify's plant helpers read."""

    def __init__(self, spec: DesignSpec, move_ticks: int, rate_hz: float) -> None:
        super().__init__(spec=spec, tables=SimpleNamespace(move_ticks=move_ticks), opts=SimpleNamespace(rate_hz=rate_hz))


@dataclass(frozen=True)
class PlantSetup:
    plant: PlantSpec
    params: np.ndarray          # the plant's parameter vector (scaled)
    x0: np.ndarray              # its static equilibrium at the path start, at rest
    q_end_static: np.ndarray    # its static equilibrium at the path end (residual reference)
    offset: tuple[float, float]  # shift of the plant's encoder grid [rad] (verify: from the seed)


def plant_setup(view: VerifyView, ps: PlantSpec) -> PlantSetup:
    model, pp, q0, q1 = vr.plant_arrangement(view, ps)
    offset = plant_encoder(ps)[1]      # the seeded shift of the plant's encoder grid verify draws
    x0 = np.concatenate([np.asarray(q0, float), np.zeros(model.n)])
    return PlantSetup(ps, np.asarray(pp, float), x0, np.asarray(q1, float), (float(offset[0]), float(offset[1])))


def hold_ticks(view: VerifyView, ps: PlantSpec) -> int:
    """Ticks after the move: verify's (a perturbed plant gets at least its settling window)."""
    return vr.loop_ticks(view, ps) - view.tables.move_ticks


def plant_metrics(view: VerifyView, setup: PlantSetup, x: np.ndarray, diverged: bool = False) -> dict:
    """verify's plant figures (peak residual deflection, path error, final position error,
    stable) of the plant trajectory ``x`` sampled at ticks from the move start."""
    from codegen.model.arm import ArmModel
    model = ArmModel.get(*view.spec.n_modes)
    t = np.arange(len(x)) / view.opts.rate_hz
    run = {"t": t, "x": x, "diverged": diverged, "q_end_static": setup.q_end_static, "model": model,
           "plant_params": setup.params}
    return vr.plant_metrics(view, run)
