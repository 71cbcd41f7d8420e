"""``invctl generate``: design.json -> controller (IR, formats, tables) -> C sources."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen.fixedpoint import evaluate, ranges
from codegen.fixedpoint.ir import Program
from codegen.fixedpoint.ranges import Formats, qformat_for
from codegen.statics import static_equilibrium

from . import envelope
from .law import build_law
from .reference import RefTables, build_tables
from .spec import DesignSpec, GenerateError, load_spec

NUMERICS = ("q31", "float32")
TARGETS = ("host", "cortex-m4")
SAFE_TORQUES = ("zero", "hold")
SENSOR_HEADROOM = 4.0     # sensors: two spare integer bits beyond the envelope
TORQUE_HEADROOM = 4.0
VALUE_HEADROOM = 2.0      # every intermediate: one spare bit beyond envelope + error bound
N_RANGE_SAMPLES = 20_000


@dataclass
class Options:
    numeric: str = "q31"
    rate_hz: float = 1000.0
    target: str = "host"
    safe_torque: str = "hold"
    kd_scale: float = 4.0

    def check(self) -> None:
        if self.numeric not in NUMERICS:
            raise GenerateError(f"--numeric must be one of {', '.join(NUMERICS)}")
        if self.target not in TARGETS:
            raise GenerateError(f"--target must be one of {', '.join(TARGETS)}")
        if self.safe_torque not in SAFE_TORQUES:
            raise GenerateError(f"--safe-torque must be one of {', '.join(SAFE_TORQUES)}")
        if not (math.isfinite(self.rate_hz) and 50 <= self.rate_hz <= 100_000):
            raise GenerateError("--rate-hz must be in [50, 100000]")
        if not (math.isfinite(self.kd_scale) and self.kd_scale > 0):
            raise GenerateError("--kd-scale must be positive")


@dataclass
class Controller:
    spec: DesignSpec
    opts: Options
    gains: tuple[float, float]
    tables: RefTables
    program: Program
    formats: Formats
    q_torque: int
    u_start: np.ndarray
    u_end: np.ndarray
    nominal_t: np.ndarray
    nominal_x: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def sensor_q(self) -> list[int]:
        return [self.formats.q(v) for v in list(self.program.inputs.values())[: 2 * self.spec.q_start.size]]

    def quantize_torque(self, u: np.ndarray) -> np.ndarray:
        return evaluate.quantize(u, self.q_torque)


def build_controller(design_dir: str | Path, opts: Options, say=lambda s: None) -> Controller:
    opts.check()
    spec = load_spec(design_dir)
    gains = (spec.gains[0], spec.gains[1] * opts.kd_scale)
    tab = build_tables(spec.reference, opts.rate_hz)
    say(f"reference: {tab.move_ticks} ticks at {opts.rate_hz:g} Hz, {len(tab.terms)} harmonic table terms")
    say("law: lowering eq. (28) into the IR (cached after the first run)")
    lp = build_law(*spec.n_modes, spec.params, spec.path, gains)
    prog = lp.program
    t, x = envelope.nominal_trajectory(spec, gains, opts.rate_hz, spec.hold_s)
    smp = envelope.samples(spec, tab, x, N_RANGE_SAMPLES, seed=1)
    # sensor and reference formats are part of the interface: fix them first
    names = list(prog.inputs)
    for name in names:
        vid = prog.inputs[name]
        if name == "p":
            q = tab.q_p
        elif name == "pd":
            q = tab.q_pd
        elif name == "pdd":
            q = tab.q_pdd
        else:
            q = qformat_for(float(np.max(np.abs(smp[name]))), SENSOR_HEADROOM)
        prog.forced_q[vid] = q
    prog.outputs.clear()
    prog.outputs["u0"], prog.outputs["u1"] = lp.u_nodes
    u = evaluate.eval_float(prog, smp)
    q_t = qformat_for(max(float(np.max(np.abs(u["u0"]))), float(np.max(np.abs(u["u1"])))), TORQUE_HEADROOM)
    prog.outputs.clear()
    prog.output("u0", prog.node(lp.u_nodes[0]), q=q_t)
    prog.output("u1", prog.node(lp.u_nodes[1]), q=q_t)
    say(f"ranges: analysing {len(prog.ops)} values over {N_RANGE_SAMPLES} envelope samples")
    fmt = ranges.analyze(prog, smp, headroom=VALUE_HEADROOM)
    from codegen.model import ArmModel
    model = ArmModel.get(*spec.n_modes)
    u_start = static_equilibrium(model, spec.params, spec.path.eval(0.0)[0], spec.q_start)[1]
    return Controller(spec, opts, gains, tab, prog, fmt, q_t, np.asarray(u_start), spec.u_end, t, x,
                      {"envelope_samples": N_RANGE_SAMPLES})
