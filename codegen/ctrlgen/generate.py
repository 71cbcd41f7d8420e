"""``invctl generate``: design.json -> controller (IR, formats, tables) -> C sources."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from codegen.fixedpoint import evaluate, ranges
from codegen.fixedpoint.ir import Program
from codegen.fixedpoint.formats import Formats, qformat_for
from codegen.model.statics import static_equilibrium

from codegen.ctrlgen import envelope
from codegen.ctrlgen.law import build_law
from codegen.ctrlgen.reference import RefTables, build_tables
from codegen.ctrlgen.spec import HARMONIC_SETS, DesignSpec, GenerateError, load_spec

NUMERICS = ("q31", "float32")
TARGETS = ("host", "cortex-m4")
SAFE_TORQUES = ("zero", "hold")
SENSOR_HEADROOM = 4.0     # sensors: two spare integer bits beyond the envelope
TORQUE_HEADROOM = 4.0
VALUE_HEADROOM = 2.0      # every intermediate: one spare bit beyond envelope + error bound
N_RANGE_SAMPLES = 20_000
#: default torque limit: this times the design's per-joint torque envelope (every method on every
#: evaluated plant), at least TORQUE_LIMIT_FLOOR of the larger joint's envelope: the mismatch grid's
#: 1.5x payload stays inside it, a corrupted input that commands more does not
TORQUE_LIMIT_FACTOR = 1.5
TORQUE_LIMIT_FLOOR = 0.25
#: default torque-rate limit: the torque limit is swept in this time [s] (a step of limit / 4 per tick at
#: 2 kHz).  20 ms was tried first: the servo's own reaction to a payload 1.5x or 0.5x off from the first
#: ticks of the move stepped the torque by more than that default's 0.72 N m per tick on the preset by
#: tick 2 (its derivative loop acts on the modes-free joint inertia, time constant J_fast / Kd ~ 2 ms),
#: and every such grid plant faulted TORQUE_RATE; with 2 ms (7.2 N m per tick) the whole grid passes
TORQUE_RAMP_S = 0.002


@dataclass
class Options:
    numeric: str = "q31"
    rate_hz: float | None = None      # None: the design's control.rate_hz (the only rate accepted)
    target: str = "host"
    safe_torque: str = "hold"
    # q31: print add/sub/mul/neg/rescale with their constant shifts as straight-line int64 code
    # (~2.3x fewer instructions per step) instead of the generic ivc_*_q calls; slow to compile
    # at -O3 -g (minutes for the cffi verification build), hence opt-in
    specialize: bool = False
    # which amplitudes the tables carry: "auto" = robust.harmonics where the design has them
    # (invctl design --robust), else the nominal ones; resolved (and recorded) by build_controller
    harmonics: str = "auto"
    # largest sensor-tick advance the controller bridges (lost sensor ticks + 1); 2 matches the node's
    # E2E receiver default (max_delta 2: one lost group accepted)
    max_gap_ticks: int = 2
    # per-joint torque limit [N m] and torque-rate limit [N m/s]; leaving either is a FAULT
    # (TORQUE_LIMIT / TORQUE_RATE) and FAULT ramps to its safe torque at the rate limit.
    # None: TORQUE_LIMIT_FACTOR x the design's torque envelope (at least TORQUE_LIMIT_FLOOR of the
    # larger joint's), and the rate that sweeps that limit in TORQUE_RAMP_S; resolved by build_controller
    torque_limit_nm: tuple[float, float] | None = None
    torque_rate_limit_nm_s: tuple[float, float] | None = None

    def check(self) -> None:
        if self.numeric not in NUMERICS:
            raise GenerateError(f"--numeric must be one of {', '.join(NUMERICS)}")
        if self.target not in TARGETS:
            raise GenerateError(f"--target must be one of {', '.join(TARGETS)}")
        if self.safe_torque not in SAFE_TORQUES:
            raise GenerateError(f"--safe-torque must be one of {', '.join(SAFE_TORQUES)}")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and 50 <= self.rate_hz <= 100_000):
            raise GenerateError("--rate-hz must be in [50, 100000]")
        if isinstance(self.max_gap_ticks, bool) or not isinstance(self.max_gap_ticks, int) \
                or not 1 <= self.max_gap_ticks <= 16:
            raise GenerateError(f"--max-gap-ticks must be an integer in [1, 16], got {self.max_gap_ticks!r}")
        if self.harmonics not in HARMONIC_SETS:
            raise GenerateError(f"--harmonics must be one of {', '.join(HARMONIC_SETS)}")
        for name, v in (("--torque-limit", self.torque_limit_nm), ("--torque-rate-limit", self.torque_rate_limit_nm_s)):
            if v is not None and (len(v) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          and math.isfinite(x) and x > 0 for x in v)):
                raise GenerateError(f"{name} must be two positive finite numbers (joint 1, joint 2), got {v!r}")

    def resolve_limits(self, spec: DesignSpec) -> "Options":
        """The torque and torque-rate limits, defaults from the design's torque envelope."""
        lim = self.torque_limit_nm
        if lim is None:
            if spec.torque_envelope_nm is None:
                raise GenerateError("design.json has no torque_envelope_nm (a design older than the torque limits): "
                                    "give --torque-limit J1,J2 [N m] or design again")
            env = np.asarray(spec.torque_envelope_nm)
            lim = tuple(float(v) for v in TORQUE_LIMIT_FACTOR * np.maximum(env, TORQUE_LIMIT_FLOOR * env.max()))
        rate = self.torque_rate_limit_nm_s
        if rate is None:
            rate = tuple(float(v) / TORQUE_RAMP_S for v in lim)
        return replace(self, torque_limit_nm=tuple(lim), torque_rate_limit_nm_s=tuple(rate))

    def resolve_rate(self, spec: DesignSpec) -> "Options":
        """The design's control rate; a different --rate-hz or a continuous-time design is refused."""
        if spec.rate_hz <= 0:
            raise GenerateError("the design is continuous-time (control.rate_hz = 0): its harmonics were not "
                                "optimized for a digital controller; design with a control rate "
                                "(config [move] control_rate_hz, e.g. 2000) and generate from that design")
        if self.rate_hz is not None and self.rate_hz != spec.rate_hz:
            raise GenerateError(f"--rate-hz {self.rate_hz:g} Hz differs from the design's control rate "
                                f"{spec.rate_hz:g} Hz (control.rate_hz): the harmonics were optimized for the loop "
                                f"sampled at {spec.rate_hz:g} Hz; redesign with move.control_rate_hz = "
                                f"{self.rate_hz:g} instead")
        return replace(self, rate_hz=spec.rate_hz)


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
    q_integrator: int = 0      # robust structure: fractional bits of the integrator state z
    q_payload: int = 0         # robust structure: fractional bits of the payload estimate (z[2])
    q_remainder: int = 0       # robust structure: fractional bits of the integrators' remainders (z[3..4])
    poses: object = None       # robust structure: robust.PoseTable (FAULT's hold torque, ENABLE's hold point)
    plausibility: object = None  # robust structure: robust.Plausibility (input bounds, IMPLAUSIBLE)
    fixed_values: frozenset = frozenset()  # robust float32 build: values printed in fixed point

    @property
    def structure(self) -> str:
        return self.spec.structure

    @property
    def sensor_q(self) -> list[int]:
        return [self.formats.q(v) for v in list(self.program.inputs.values())[: 2 * self.spec.q_start.size]]

    def quantize_torque(self, u: np.ndarray) -> np.ndarray:
        return evaluate.quantize(u, self.q_torque)


def _pair(v) -> str:
    return f"({v[0]:.4g}, {v[1]:.4g})"


def check_hold_reference(tab: RefTables) -> None:
    """HOLD commands (span, 0, 0) directly: the integer reference must already be there."""
    from codegen.ctrlgen.reference import eval_ref
    p, pd, pdd, fl = eval_ref(tab, np.array([tab.move_ticks]))
    if (int(p[0]), int(pd[0]), int(pdd[0]), int(fl[0])) != (tab.span, 0, 0, 0):
        raise GenerateError(f"integer reference at the first HOLD tick is ({p[0]}, {pd[0]}, {pdd[0]}), "
                            f"not the end ({tab.span}, 0, 0)")


def reference_tables(spec: DesignSpec, opts: Options, say) -> RefTables:
    """The integer reference of ``spec`` at the controller's rate, checked to end where HOLD starts."""
    tab = build_tables(spec.reference, opts.rate_hz)
    check_hold_reference(tab)
    say(f"reference: {tab.move_ticks} ticks at {opts.rate_hz:g} Hz (mid-tick), {len(tab.terms)} harmonic table terms, "
        f"base w_A of {len(tab.base)} {tab.polynomial}(s)")
    return tab


def build_controller(design_dir: str | Path, opts: Options, say=lambda s: None) -> Controller:
    opts.check()
    spec = load_spec(design_dir, opts.harmonics)
    opts = replace(opts.resolve_rate(spec), harmonics=spec.harmonic_set).resolve_limits(spec)
    say(f"harmonics: {spec.harmonic_set}; torque limit {_pair(opts.torque_limit_nm)} N m, "
        f"rate limit {_pair(opts.torque_rate_limit_nm_s)} N m/s")
    if spec.structure == "robust":
        return build_robust_controller(spec, opts, say)
    gains = spec.gains
    tab = reference_tables(spec, opts, say)
    say("law: lowering the sampled eq. (28) into the IR (cached after the first run)")
    lp = build_law(*spec.n_modes, spec.params, spec.path, gains, opts.rate_hz)
    prog = lp.program
    t, x = envelope.nominal_trajectory(spec, gains, opts.rate_hz, spec.hold_s)
    smp = envelope.samples(spec, tab, x, N_RANGE_SAMPLES, seed=1)
    # sensor and reference formats are part of the interface: fix them first
    names = list(prog.inputs)
    n = spec.q_start.size
    for i, name in enumerate(names):
        vid = prog.inputs[name]
        if name == "p":
            q = tab.q_p
        elif name == "pd":
            q = tab.q_pd
        elif name == "pdd":
            q = tab.q_pdd
        elif n <= i < 3 * n:
            # qd and qd_prev are the same sensor channel (qd_prev is the stored raw qd)
            j = n + (i - n) % n
            m = max(float(np.max(np.abs(smp[names[j]]))), float(np.max(np.abs(smp[names[j + n]]))))
            q = qformat_for(m, SENSOR_HEADROOM)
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
    from codegen.model.arm import ArmModel
    model = ArmModel.get(*spec.n_modes)
    u_start = static_equilibrium(model, spec.params, spec.path.eval(0.0)[0], spec.q_start)[1]
    return Controller(spec, opts, gains, tab, prog, fmt, q_t, np.asarray(u_start), spec.u_end, t, x,
                      {"envelope_samples": N_RANGE_SAMPLES})


def build_robust_controller(spec: DesignSpec, opts: Options, say=lambda s: None) -> Controller:
    """control.structure = "robust": feedforward + joint PID on encoder counts (robust.py)."""
    from codegen.ctrlgen import robust
    tab = reference_tables(spec, opts, say)
    say("law: lowering the robust structure (feedforward + joint PID) into the IR (cached after the first run)")
    prog, ids = robust.build_robust_law(*spec.n_modes, spec.params, spec.servo, spec.encoder_counts_per_rev,
                                        opts.rate_hz)
    t, x = robust.nominal_trajectory(spec, opts.rate_hz, spec.hold_s)
    smp = robust.samples(spec, tab, x, N_RANGE_SAMPLES, seed=1)
    robust.check_counts_fit(spec, smp)
    q_t, q_z, q_m, q_r = robust.attach(prog, ids, tab, spec, smp, TORQUE_HEADROOM)
    say(f"ranges: analysing {len(prog.ops)} values over {len(smp['p'])} envelope samples")
    fmt = ranges.analyze(prog, smp, headroom=VALUE_HEADROOM)
    from codegen.model.arm import ArmModel
    model = ArmModel.get(*spec.n_modes)
    u_start = static_equilibrium(model, spec.params, spec.path.eval(0.0)[0], spec.q_start)[1]
    poses = robust.pose_table(spec, tab)
    say(f"pose table: {poses.describe()}")
    plaus = robust.plausibility(spec, x, opts.rate_hz)
    return Controller(spec, opts, spec.gains, tab, prog, fmt, q_t, np.asarray(u_start), spec.u_end, t, x,
                      {"envelope_samples": len(smp["p"])}, q_integrator=q_z, q_payload=q_m, q_remainder=q_r, poses=poses,
                      plausibility=plaus, fixed_values=robust.float32_fixed_values(prog, ids))
