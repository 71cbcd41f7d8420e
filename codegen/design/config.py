"""Design configuration: TOML files and presets, validated with errors that name the field.

Every parameter of the model, the path and move, the harmonics, the optimizer and
the evaluation lives here. ``load_config`` rejects unknown keys, wrong types and
out-of-range values; geometric checks that need the model (workspace, singularity,
zero-dynamics stability) run at the start of the design, before anything is written.
"""
from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from codegen.model.params import ENCODER_MAX_COUNTS_PER_REV, ArmParams, LinkParams
from codegen.motion.trajectory import BASE_DEGREES, BASE_SHAPES, BASES


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


@dataclass(frozen=True)
class LinkConfig:
    length_m: float = 0.5
    mass_kg: float = 0.58
    EI_Nm2: float = 285.54107
    damping_ratio: tuple[float, ...] = (0.01, 0.01, 0.01)


@dataclass(frozen=True)
class ModelConfig:
    link1: LinkConfig = field(default_factory=LinkConfig)
    link2: LinkConfig = field(default_factory=LinkConfig)
    elbow_mass_kg: float = 1.0
    elbow_inertia_kgm2: float = 1e-3
    base_rotor_inertia_kgm2: float = 0.05     # reflected through the gear
    elbow_rotor_inertia_kgm2: float = 0.05
    payload_mass_kg: float = 1.0
    payload_inertia_kgm2: float = 1e-4
    gravity_mps2: float = 9.81
    output_lambda: float = 0.0


@dataclass(frozen=True)
class PathConfig:
    elbow_angle_rad: float = math.pi / 4      # eq. (29)
    radius_m: float = 0.0                     # 0: from eq. (29)
    start_angle_rad: float = -math.pi / 4
    span_rad: float = math.pi / 2             # signed: + counter-clockwise
    elbow_sign: float = 1.0                   # +1 elbow-left, -1 elbow-right solution
    compensate_static_sag: bool = False


@dataclass(frozen=True)
class MoveConfig:
    periods: int = 16                         # T = periods / f_N (paper: 16)
    hold_s: float = 3.0                       # evaluation window after the move
    natural_motion_duration_s: float = 1.0    # w_A-only move of sec. 3.3.1
    natural_motion_hold_s: float = 12.0       # residual vibration recorded for the PSD
    dt_s: float = 2.5e-4                      # integration step (aligned to period boundaries)
    tracking_bandwidth_hz: float = 1.0        # output-space PD, well below the first mode
    control_rate_hz: float = 2000.0           # sampled law (ZOH) at this rate; 0 = continuous-time law


@dataclass(frozen=True)
class HarmonicsConfig:
    k: tuple[float, ...] = (1.0, 0.5, 2.5)
    phase_rad: float = -math.pi / 2
    basis: str = "paper"
    base: str = "quintic"          # w_A: "quintic" (the paper's) or a ZV/ZVD/EI-shaped quintic (BASE_SHAPES)
    base_degree: int = 5           # w_A's rest-to-rest polynomial: 5 the paper's quintic, 7 the septic (BASE_DEGREES),
                                   # 0 the design's choice: the septic unless its base changes computed torque's
                                   # torque by more than max_torque_change, then the quintic (problem.choose_base_degree)
    max_torque_change: float = 0.05  # base_degree = 0: the septic base's bound (the torque change bound)


@dataclass(frozen=True)
class OptimizerConfig:
    objective: str = "lsq"                    # "lsq" (energy norm) or "l1" (paper eq. 30)
    l1_weights: tuple[float, float, float, float] = (1.0, 1.0, 0.0, 0.0)   # a1..a4; 0 -> 1/omega_N for a3, a4
    max_iterations: int = 10
    tolerance: float = 1e-13                  # relative to the computed-torque residual
    step: float = 1e-3                        # finite-difference amplitude step [rad/s^2]
    # relative singular-value cut of the sensitivity's pseudo-inverse; 0: the structure's default
    # (design.RCOND_DEFAULT: 1e-6 exact, 1e-2 robust, where the weak directions only buy
    # mismatch sensitivity)
    rcond: float = 0.0
    # step of the finite-difference sensitivity runs (robust structure: the control tick in round(T / this)
    # RK4 steps, as robust.sensitivity_dt_s; 0: the design's); the residual and chord steps stay on the design's
    sensitivity_dt_s: float = 5.0e-4
    # robust structure: the sensitivity is measured from the last period of each harmonic backwards and
    # stops where a period's column falls below this times the largest (optimize.backward_sensitivity);
    # the earlier periods keep amplitude zero. 0: every period (the exact structure always measures all)
    memory_tol: float = 1.0e-5


@dataclass(frozen=True)
class EvaluationConfig:
    stiffness_scales: tuple[float, ...] = (0.8, 0.9, 1.1, 1.2)
    shapers: tuple[str, ...] = ("zv", "zvd")
    # robust structure only (the real loop models them): plants with other modal damping and with
    # transport delay between command and torque
    damping_scales: tuple[float, ...] = (0.5, 2.0)
    delay_ticks: tuple[int, ...] = (1, 2)


@dataclass(frozen=True)
class RobustConfig:
    """``[robust]``: amplitudes designed against a set of plant models (codegen.design.robust)."""
    enabled: bool = False                     # also: invctl design --robust
    stiffness_scales: tuple[float, ...] = (0.9, 1.0, 1.1)
    payload_scales: tuple[float, ...] = (0.8, 1.0, 1.2)
    criterion: str = "minimax"                # "minimax" (LP, worst case) or "weighted_sum" (least squares)
    extra_k: tuple[float, ...] = ()           # harmonics added to harmonics.k for the robust design
    # step of the sensitivity and screening simulations (0: the design's); with a sampled controller the
    # control tick in round(T / this) RK4 steps; the models' offsets and the chord steps stay on the design's
    sensitivity_dt_s: float = 5.0e-4
    max_torque_change: float = 0.10           # bound on the torque change (predicted linearly, 80 % used)
    l1_penalty: float = 1.0e-4                # minimax: penalty on sum |A| (picks small amplitudes)
    regularization: float = 1.0e-8            # weighted_sum: Tikhonov weight relative to sigma_max^2
    exchange_rounds: int = 12                 # plants the exchange step may add to the model set
    target_margin_db: float = 26.0            # stop when every screened plant is this far below computed torque
    screen_stiffness_step: float = 0.025      # screening grid over the model set's box
    screen_payload_step: float = 0.05
    nominal_attenuation_db: float = 46.0      # minimax: nominal end residual (energy norm) below computed torque ...
    robust_slack_db: float = 3.0              # ... enforced in a final LP if the screened worst case loses at most this
    weight_floor: float = 0.05                # weights 1/max(||r_CT||, floor * median): no chasing exact notches
    sweep_stiffness_scales: tuple[float, ...] = (0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2)
    sweep_payload_scales: tuple[float, ...] = (0.7, 0.8, 1.0, 1.2, 1.3)


@dataclass(frozen=True)
class FrontierConfig:
    """``[frontier]``: the move-time sweep of ``invctl frontier`` (codegen.design.frontier)."""
    periods: tuple[int, ...] = (2, 3, 4, 5, 6, 8, 12, 16)          # move times n / f_N
    k_candidates: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5)    # kept where k * n is integral
    band_stiffness_scales: tuple[float, ...] = (0.9, 0.95, 1.05, 1.1)
    robust_stiffness_scales: tuple[float, ...] = (0.9, 1.0, 1.1)    # robust models (payload nominal)
    robust_exchange_rounds: int = 3
    bounds: tuple[float, ...] = (0.05, 0.01)                        # residual ratio bounds
    dt_s: float = 5.0e-4                                            # integration step of the sweep (replaces move.dt_s)


STRUCTURES = ("robust", "exact")


@dataclass(frozen=True)
class ControlConfig:
    """``[control]``: the controller structure the C runs (codegen.control.joint_servo)."""
    # "robust": feedforward + collocated joint PID with payload transfer on joint encoders
    # (codegen.control.joint_servo), what invctl emits by default; "exact": eq. (28) on all 16 states, the paper's
    # law, kept for the comparison (stable only on an exact twin of its model)
    structure: str = "robust"
    # each joint's PID on its locked-mode inertia (codegen.control.joint_servo); 0: automatic, the largest of
    # problem.JOINT_BANDWIDTHS_HZ whose servo builds and whose design leaves the controlled point within
    # control.arrival.END_ERROR_BOUND_M of the path's end on verify's corner plants (pipeline.design)
    joint_bandwidth_hz: float = 0.0
    delay_margin_ticks: int = 2               # transport delay the derivative gain must tolerate
    integrator_limit_nm: float = 0.0          # anti-windup bound of each joint's integrator; 0: half the largest design torque
    # payload transfer (codegen.control.joint_servo): time constant with which the integrator's payload component
    # becomes a payload estimate whose torque follows the pose [s]; 0: plain PID
    payload_transfer_s: float = 0.25
    payload_limit_kg: float = 0.0             # bound of the payload estimate's deviation; 0: the model's payload mass
    # strain-rate damping when [sensors] strain = true: u_j += gain * d(root strain_j)/dt [N m per strain/s];
    # negative: chosen by build_servo (the largest of a grid whose sampled loop stays stable on the corner
    # plants with the delay margin)
    strain_rate_gain: float = -1.0


@dataclass(frozen=True)
class SensorsConfig:
    """``[sensors]``: what the drive measures (robust structure: joint encoders only)."""
    # joint-side counts per revolution: a 20-bit motor encoder through the 1:50 gear of the preset's
    # reflected rotor inertia (2e-5 kg m^2 x 50^2); the residual's floor scales with its LSB
    encoder_counts_per_rev: int = 52428800
    # root strain gauges, one per link (a bridge at the hub end): measured when strain = true
    strain: bool = False
    strain_gauge_offset_m: float = 0.005      # gauge distance from the link's neutral axis (half its depth)
    strain_lsb: float = 1.0e-9                # strain per count of the bridge ADC (int32 on the bus)
    strain_noise: float = 5.0e-8              # RMS noise of one sample [strain] (0.05 microstrain)


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``: the arm the controller meets, which is not its model; the design evaluates every method on
    it too (robustness row ``"configured_plant": true``)."""
    stiffness_scale: float = 1.0
    payload_scale: float = 1.0
    damping_scale: float = 1.0
    delay_ticks: int = 0                      # control ticks between the command and the applied torque
    encoder_counts_per_rev: int = 0           # the plant's encoder resolution; 0: [sensors]
    strain_noise: float = -1.0                # the plant's strain noise RMS; negative: [sensors]
    seed: int = 0                             # of the design loop's strain noise (verify/hil --plant take their own)


@dataclass(frozen=True)
class TargetConfig:
    """The MCU the generated controller runs on (invctl verify --target cortex-m4, invctl generate's budget)."""

    cpu_hz: float = 168e6                     # core clock: a tick has cpu_hz / control_rate_hz cycles
    max_tick_fraction: float = 0.5            # the share of a tick ivc_ctrl_step may take (estimated cycles)


@dataclass(frozen=True)
class DesignConfig:
    name: str = "custom"
    model: ModelConfig = field(default_factory=ModelConfig)
    path: PathConfig = field(default_factory=PathConfig)
    move: MoveConfig = field(default_factory=MoveConfig)
    harmonics: HarmonicsConfig = field(default_factory=HarmonicsConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    target: TargetConfig = field(default_factory=TargetConfig)

    def arm_params(self) -> ArmParams:
        m = self.model

        def link(c: LinkConfig) -> LinkParams:
            return LinkParams(c.length_m, c.mass_kg, c.EI_Nm2, tuple(c.damping_ratio))

        return ArmParams(
            link(m.link1), link(m.link2), m.elbow_mass_kg, m.elbow_inertia_kgm2,
            m.base_rotor_inertia_kgm2, m.elbow_rotor_inertia_kgm2, m.payload_mass_kg, m.payload_inertia_kgm2,
            m.gravity_mps2, m.output_lambda,
        )

    def to_dict(self) -> dict:
        return _plain(asdict(self))


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


# --- validation -------------------------------------------------------------------------
_POSITIVE = {
    "length_m", "mass_kg", "EI_Nm2", "elbow_mass_kg", "payload_mass_kg", "dt_s", "hold_s",
    "natural_motion_duration_s", "natural_motion_hold_s", "tracking_bandwidth_hz", "step", "tolerance",
}
_NONNEGATIVE = {"control_rate_hz", "elbow_inertia_kgm2", "base_rotor_inertia_kgm2", "elbow_rotor_inertia_kgm2", "payload_inertia_kgm2", "gravity_mps2", "radius_m"}


def _check_range(path: str, key: str, v: Any) -> None:
    def bad(msg: str):
        raise ConfigError(f"{path}: {msg} (got {v!r})")

    if key in _POSITIVE and not v > 0:
        bad("must be > 0")
    if key in _NONNEGATIVE and not v >= 0:
        bad("must be >= 0")
    if key == "output_lambda" and not 0.0 <= v <= 1.0:
        bad("must be in [0, 1]")
    if key == "cpu_hz" and not 1e6 <= v <= 2e9:
        bad("must be in [1e6, 2e9] Hz")
    if key == "max_tick_fraction" and not 0.0 < v <= 1.0:
        bad("must be in (0, 1]")
    if key == "damping_ratio":
        if not 1 <= len(v) <= 8:
            bad("needs 1 to 8 entries (one per assumed mode)")
        if any(not 0.0 <= z < 1.0 for z in v):
            bad("each ratio must be in [0, 1)")
    if key == "elbow_angle_rad" and not 0.0 < abs(v) < math.pi:
        bad("must be in (0, pi) in magnitude: 0 and pi are kinematic singularities (arm stretched or folded)")
    if key == "span_rad" and not 0.0 < abs(v) <= 2 * math.pi:
        bad("must be nonzero and at most 2 pi in magnitude")
    if key == "elbow_sign" and v not in (-1.0, 1.0):
        bad("must be +1 or -1")
    if key == "periods" and not isinstance(v, tuple) and not 1 <= v <= 1000:
        bad("must be an integer in [1, 1000]")
    if key == "control_rate_hz" and v != 0 and not 50.0 <= v <= 100e3:
        bad("must be 0 (continuous) or in [50, 100000] Hz")
    if key == "dt_s" and not v <= 2e-3:
        bad("must be <= 2e-3 s (RK4 stability of the highest assumed mode)")
    if key == "k":
        if not v:
            bad("needs at least one harmonic")
        if any(not x > 0 for x in v):
            bad("every multiplication factor must be > 0")
    if key == "phase_rad" and abs(math.cos(v)) > 1e-9:
        bad("must be +-pi/2: only then is each period's integral and double integral zero (eq. 16)")
    if key == "basis" and v not in BASES:
        bad(f"must be one of {', '.join(BASES)}")
    if key == "base" and v not in BASE_SHAPES:
        bad(f"must be one of {', '.join(BASE_SHAPES)}")
    if key == "base_degree" and v not in (0,) + BASE_DEGREES:
        bad(f"must be one of {', '.join(map(str, BASE_DEGREES))} (the quintic or the septic) or 0 (the design's choice)")
    if key == "objective" and v not in ("lsq", "l1"):
        bad("must be 'lsq' or 'l1'")
    if key == "l1_weights" and (len(v) != 4 or any(not x >= 0 for x in v)):
        bad("must be 4 non-negative weights a1..a4")
    if key in ("payload_transfer_s", "payload_limit_kg") and not 0 <= v <= 1000:
        bad("must be in [0, 1000] (0: off / the model's payload mass)")
    if key == "rcond" and not 0 <= v < 1:
        bad("must be in [0, 1) (0: the controller structure's default)")
    if key == "max_iterations" and not 1 <= v <= 100:
        bad("must be in [1, 100]")
    if key == "stiffness_scales" and any(not 0.1 <= s <= 10 for s in v):
        bad("each scale must be in [0.1, 10]")
    if key in ("payload_scales", "sweep_stiffness_scales", "sweep_payload_scales"):
        if not v or any(not 0.1 <= s <= 10 for s in v):
            bad("needs at least one scale, each in [0.1, 10]")
    if key == "stiffness_scales" and path.startswith("robust") and not v:
        bad("needs at least one scale")
    if key == "criterion" and v not in ("minimax", "weighted_sum"):
        bad("must be 'minimax' or 'weighted_sum'")
    if key == "extra_k" and any(not 0 < x <= 20 for x in v):
        bad("every multiplication factor must be in (0, 20]")
    if key == "memory_tol" and not 0 <= v < 1:
        bad("must be in [0, 1) (0: measure every period)")
    if key == "sensitivity_dt_s" and not 0 <= v <= 2e-3:
        bad("must be in [0, 2e-3] s (0: move.dt_s)")
    if key == "max_torque_change" and not 0 < v <= 1:
        bad("must be in (0, 1]")
    if key in ("l1_penalty", "regularization") and not 0 <= v <= 1:
        bad("must be in [0, 1]")
    if key == "exchange_rounds" and not 0 <= v <= 100:
        bad("must be an integer in [0, 100]")
    if key == "target_margin_db" and not 0 <= v <= 200:
        bad("must be in [0, 200] dB")
    if key in ("screen_stiffness_step", "screen_payload_step") and not 0 < v <= 1:
        bad("must be in (0, 1]")
    if key == "robust_slack_db" and not 0 <= v <= 40:
        bad("must be in [0, 40] dB")
    if key == "nominal_attenuation_db" and not 0 <= v <= 200:
        bad("must be in [0, 200] dB")
    if key == "weight_floor" and not 0 <= v < 1:
        bad("must be in [0, 1)")
    if key == "periods" and isinstance(v, tuple):
        if not v or any(x != int(x) or not 1 <= x <= 200 for x in v) or len(set(v)) != len(v):
            bad("needs distinct integers in [1, 200] (move times in first-mode periods)")
    if key == "k_candidates" and (not v or any(not 0 < x <= 20 for x in v)):
        bad("needs at least one factor, each in (0, 20]")
    if key in ("band_stiffness_scales", "robust_stiffness_scales") and (not v or any(not 0.1 <= x <= 10 for x in v)):
        bad("needs at least one scale, each in [0.1, 10]")
    if key == "robust_exchange_rounds" and not 0 <= v <= 100:
        bad("must be an integer in [0, 100]")
    if key == "bounds" and (not v or any(not 0 < x < 1 for x in v)):
        bad("needs at least one residual ratio bound, each in (0, 1)")
    if key == "damping_scales" and any(not 0.1 <= s <= 10 for s in v):
        bad("each scale must be in [0.1, 10]")
    if key == "delay_ticks" and isinstance(v, tuple) and any(x != int(x) or not 0 <= x <= 16 for x in v):
        bad("each delay must be an integer in [0, 16] ticks")
    if key == "structure" and v not in STRUCTURES:
        bad(f"must be one of {', '.join(STRUCTURES)}")
    if key == "joint_bandwidth_hz" and not (v == 0 or 0.1 <= v <= 100):
        bad("must be 0 (automatic) or in [0.1, 100] Hz")
    if key == "integrator_limit_nm" and not 0 <= v <= 1e4:
        bad("must be in [0, 10000] N m (0: half the largest design torque)")
    if key == "encoder_counts_per_rev" and not (v == 0 and path.startswith("plant")) and not 16 <= v <= ENCODER_MAX_COUNTS_PER_REV:
        bad("must be in [16, 2^32] counts per revolution" + (" (or 0: the [sensors] value)" if path.startswith("plant") else ""))
    if key == "strain_gauge_offset_m" and not 0 < v <= 0.5:
        bad("must be in (0, 0.5] m (the gauge's distance from the neutral axis)")
    if key == "strain_lsb" and not 1e-12 <= v <= 1e-4:
        bad("must be in [1e-12, 1e-4] strain per count")
    if key == "strain_noise" and not (v < 0 and path.startswith("plant")) and not 0 <= v <= 1e-3:
        bad("must be in [0, 1e-3] strain RMS" + (" (or negative: the [sensors] value)" if path.startswith("plant") else ""))
    if key == "strain_rate_gain" and not v < 0 and not v <= 1e6:
        bad("must be at most 1e6 N m per strain/s (negative: chosen automatically)")
    if key == "seed" and not 0 <= v < 2**31:
        bad("must be an integer in [0, 2^31)")
    if key in ("stiffness_scale", "payload_scale", "damping_scale") and not 0.1 <= v <= 10:
        bad("must be in [0.1, 10]")
    if key in ("delay_ticks", "delay_margin_ticks") and not isinstance(v, tuple) and not 0 <= v <= 16:
        bad("must be an integer in [0, 16]")
    if key == "shapers" and any(s not in ("zv", "zvd", "ei") for s in v):
        bad("allowed shapers: zv, zvd, ei")


# lists of counts: read as integers (a TOML 1.0 is a count, and design.json keeps it an integer)
_INTEGER_LISTS = ("frontier.periods", "evaluation.delay_ticks")


def _build(cls, data: dict, where: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'config'}: must be a table, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(
            f"{where or 'config'}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(known)}"
        )
    kwargs = {}
    defaults = cls()
    for name, f in known.items():
        if name not in data:
            continue
        v = data[name]
        path = f"{where}.{name}" if where else name
        default = getattr(defaults, name)
        if is_dataclass(default):
            kwargs[name] = _build(type(default), v, path)
            continue
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise ConfigError(f"{path}: must be true or false (got {v!r})")
        elif isinstance(default, int):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{path}: must be an integer (got {v!r})")
        elif isinstance(default, float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{path}: must be a number (got {v!r})")
            v = float(v)
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise ConfigError(f"{path}: must be a string (got {v!r})")
        elif isinstance(default, tuple):
            if not isinstance(v, list):
                raise ConfigError(f"{path}: must be a list (got {v!r})")
            if default and isinstance(default[0], str):
                if not all(isinstance(x, str) for x in v):
                    raise ConfigError(f"{path}: must be a list of strings (got {v!r})")
            else:
                if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                    raise ConfigError(f"{path}: must be a list of numbers (got {v!r})")
                v = [float(x) for x in v]
            v = tuple(v)
        if path in _INTEGER_LISTS:
            if any(x != int(x) for x in v):
                raise ConfigError(f"{path}: must be a list of integers (got {list(v)!r})")
            v = tuple(int(x) for x in v)
        _check_range(path, name, v)
        kwargs[name] = v
    return cls(**kwargs)


def config_from_dict(data: dict, name: str = "custom") -> DesignConfig:
    data = dict(data)
    name = data.pop("name", name)
    if not isinstance(name, str):
        raise ConfigError(f"name: must be a string (got {name!r})")
    cfg = _build(DesignConfig, data, "")
    return replace(cfg, name=name)


def read_toml(path: str | Path, what: str = "config file", error: type[ConfigError] = ConfigError) -> dict:
    """The table of a TOML file, or ``error`` naming the file (missing, unreadable TOML)."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{what} {p} does not exist")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise error(f"{p}: not valid TOML: {e}") from None


def load_config(path: str | Path) -> DesignConfig:
    """Read and validate a TOML design configuration."""
    return config_from_dict(read_toml(path), name=Path(path).stem)


def preset_names() -> list[str]:
    return sorted(f.name[:-5] for f in resources.files("codegen.presets").iterdir() if f.name.endswith(".toml"))


def load_preset(name: str) -> DesignConfig:
    names = preset_names()
    if name not in names:
        raise ConfigError(f"unknown preset {name!r}; available: {', '.join(names)}")
    text = resources.files("codegen.presets").joinpath(f"{name}.toml").read_text()
    return config_from_dict(tomllib.loads(text), name=name)
