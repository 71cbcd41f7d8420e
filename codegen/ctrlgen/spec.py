"""design.json -> DesignSpec: the numbers the controller needs, validated (no re-design).

Everything is reconstructed from stored numbers (f_N, duration, amplitudes, path
coefficients, parameter vector, gains, rest states), so generation does not rerun
the natural-motion simulation or the optimizer.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.control.joint_servo import DEGREE, JointServo
from codegen.design.schema import DESIGN_SCHEMA_VERSION
from codegen.motion.path import ArcPath
from codegen.motion.trajectory import BASES, Harmonic, Quintic, Reference


class GenerateError(ValueError):
    """Missing or invalid design directory / design.json, or a design the generator refuses."""


@dataclass(frozen=True)
class DesignSpec:
    design: dict
    design_hash: str            # sha256 of the canonical design.json text
    params: np.ndarray
    path: ArcPath
    gains: tuple[float, float]
    f_n: float
    duration: float
    harmonics: tuple[Harmonic, ...]
    q_start: np.ndarray
    q_end: np.ndarray
    u_end: np.ndarray
    hold_s: float
    design_peak_beam_deflection_m: float
    n_modes: tuple[int, int]
    rate_hz: float = 0.0        # control.rate_hz: the sampled loop the harmonics were optimized for (0 = continuous)
    substeps: int = 0           # control.substeps: the design kernel's RK4 steps per control tick
    structure: str = "exact"    # control.structure: "exact" (eq. 28, all states) or "robust" (joint servo)
    servo: "JointServo | None" = None   # control.servo of a robust design
    encoder_counts_per_rev: int = 0     # control.encoder_counts_per_rev of a robust design
    harmonic_set: str = "nominal"       # which amplitudes: "nominal" (harmonics) or "robust" (robust.harmonics)
    # torque_envelope_nm.max_abs: per joint, the largest |u| of every method on every evaluated plant
    # (None in designs written before it: --torque-limit must then be given)
    torque_envelope_nm: "tuple[float, float] | None" = None

    @property
    def reference(self) -> Reference:
        return Reference(Quintic(self.path.length, self.duration), self.harmonics)


def _get(d: dict, *keys: str):
    cur = d
    for i, k in enumerate(keys):
        if not isinstance(cur, dict) or k not in cur:
            raise GenerateError(f"design.json: missing field {'.'.join(keys[: i + 1])}")
        cur = cur[k]
    return cur


def _floats(v, name: str, n: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise GenerateError(f"design.json: {name} must be a list of numbers") from None
    if a.ndim != 1 or (n is not None and len(a) != n) or not np.all(np.isfinite(a)):
        raise GenerateError(f"design.json: {name} must be {n if n else 'a list of'} finite numbers")
    return a


def _num(v, name: str, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise GenerateError(f"design.json: {name} must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise GenerateError(f"design.json: {name} must be positive, got {v!r}")
    return float(v)


HARMONIC_SETS = ("auto", "nominal", "robust")


def has_robust_harmonics(d: dict) -> bool:
    return isinstance(d.get("robust"), dict) and "harmonics" in d["robust"]


def load_spec(design_dir: str | Path, harmonics: str = "nominal") -> DesignSpec:
    """Read DESIGN_DIR/design.json; every problem is a GenerateError naming the field.

    ``harmonics``: "nominal" (the design's ``harmonics``), "robust" (``robust.harmonics`` of
    ``invctl design --robust``) or "auto" (robust where present)."""
    if harmonics not in HARMONIC_SETS:
        raise GenerateError(f"--harmonics must be one of {', '.join(HARMONIC_SETS)}, got {harmonics!r}")
    path = Path(design_dir) / "design.json"
    if not Path(design_dir).is_dir():
        raise GenerateError(f"design directory {design_dir} does not exist (run 'invctl design --out DIR' first)")
    if not path.is_file():
        raise GenerateError(f"{path} not found (run 'invctl design --out {design_dir}' first)")
    text = path.read_text()
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise GenerateError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise GenerateError(f"{path}: top level must be an object")
    ver = d.get("schema_version")
    if ver != DESIGN_SCHEMA_VERSION:
        raise GenerateError(f"{path}: schema_version {ver!r}, this invctl reads {DESIGN_SCHEMA_VERSION} "
                            f"(redesign with 'invctl design --out {design_dir}')")
    canonical = json.dumps(d, sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(canonical.encode()).hexdigest()

    model = _get(d, "model")
    cfg_model = _get(d, "config", "model")
    n1 = len(_get(cfg_model, "link1", "damping_ratio"))
    n2 = len(_get(cfg_model, "link2", "damping_ratio"))
    from codegen.model.derive import param_names
    params = _floats(_get(model, "param_vector"), "model.param_vector", len(param_names(n1, n2)))
    n = 2 + n1 + n2
    q_start = _floats(_get(model, "q_start"), "model.q_start", n)
    q_end = _floats(_get(model, "q_end"), "model.q_end", n)
    u_end = _floats(_get(model, "u_end_nm"), "model.u_end_nm", 2)
    mv = _get(d, "move")
    r0, r1, th0, th1 = _floats(_get(mv, "path_coefficients"), "move.path_coefficients", 4)
    span = _num(_get(mv, "arc_rad"), "move.arc_rad")
    if span == 0:
        raise GenerateError("design.json: move.arc_rad must be nonzero")
    L = abs(span)
    # ArcPath stores the corrections; invert coefficients() exactly as written there
    radius = _num(_get(mv, "radius_m"), "move.radius_m", positive=True)
    start = _num(_get(mv, "start_angle_rad"), "move.start_angle_rad")
    direction = 1.0 if span >= 0 else -1.0
    rho0 = r0 - radius
    alpha0 = th0 - start
    arc = ArcPath(radius, start, span, (rho0, rho0 + r1 * L), (alpha0, alpha0 + (th1 - direction) * L))
    if not np.allclose(arc.coefficients(), [r0, r1, th0, th1], rtol=0, atol=1e-12):
        raise GenerateError("design.json: move.path_coefficients inconsistent with radius/start/span")
    ctl = _get(d, "control")
    gains = (_num(_get(ctl, "tracking_kp"), "control.tracking_kp"), _num(_get(ctl, "tracking_kd"), "control.tracking_kd"))
    f_n = _num(_get(d, "natural_frequency_hz", "psd"), "natural_frequency_hz.psd", positive=True)
    duration = _num(_get(mv, "duration_s"), "move.duration_s", positive=True)
    if harmonics == "auto":
        harmonics = "robust" if has_robust_harmonics(d) else "nominal"
    if harmonics == "robust" and not has_robust_harmonics(d):
        raise GenerateError(f"--harmonics robust: {path} has no robust.harmonics (design with "
                            "'invctl design --robust' or [robust] enabled = true)")
    where = "robust.harmonics" if harmonics == "robust" else "harmonics"
    hs = []
    harm = _get(d, *where.split("."))
    if not isinstance(harm, list):
        raise GenerateError(f"design.json: {where} must be a list")
    for i, h in enumerate(harm):
        k = _num(_get(h, "k"), f"{where}[{i}].k", positive=True)
        basis = _get(h, "basis")
        if basis not in BASES:
            raise GenerateError(f"design.json: {where}[{i}].basis must be one of {', '.join(BASES)}")
        amps = _floats(_get(h, "amplitudes"), f"{where}[{i}].amplitudes")
        phase = _num(_get(h, "phase_rad"), f"{where}[{i}].phase_rad")
        hs.append(Harmonic(k, f_n, tuple(float(a) for a in amps), phase, basis))
    hold = _num(_get(d, "config", "move", "hold_s"), "config.move.hold_s", positive=True)
    if harmonics == "robust":
        peak = _num(_get(d, "robust", "nominal_peak_beam_deflection_m"), "robust.nominal_peak_beam_deflection_m")
    else:
        peak = _num(_get(d, "residual", "invariant", "peak_beam_deflection_m"),
                    "residual.invariant.peak_beam_deflection_m")
    # the digital controller the design was made for (absent in designs older than the sampled loop)
    rate = _num(ctl.get("rate_hz", 0.0), "control.rate_hz")
    sub = ctl.get("substeps", 0)
    if isinstance(sub, bool) or not isinstance(sub, int) or sub < 0 or sub % 2:
        raise GenerateError(f"design.json: control.substeps must be 0 or a positive even integer, got {sub!r}")
    if rate < 0 or (rate > 0) != (sub > 0):
        raise GenerateError(f"design.json: control.rate_hz {rate!r} and control.substeps {sub!r} are inconsistent")
    structure = ctl.get("structure", "exact")
    servo, cpr = None, 0
    if structure == "robust":
        servo, cpr = _servo(ctl)
    elif structure != "exact":
        raise GenerateError(f"design.json: control.structure must be \"exact\" or \"robust\", got {structure!r}")
    env = None
    if "torque_envelope_nm" in d:
        e = _floats(_get(d, "torque_envelope_nm", "max_abs"), "torque_envelope_nm.max_abs", 2)
        if not np.all(e > 0):
            raise GenerateError(f"design.json: torque_envelope_nm.max_abs must be positive, got {e.tolist()}")
        env = (float(e[0]), float(e[1]))
    return DesignSpec(d, digest, params, arc, gains, f_n, duration, tuple(hs), q_start, q_end, u_end, hold, peak,
                      (n1, n2), rate, int(sub), structure, servo, cpr, harmonics, env)


def _servo(ctl: dict) -> tuple[JointServo, int]:
    """control.servo and control.encoder_counts_per_rev of a robust design, validated."""
    sv = _get(ctl, "servo")
    if not isinstance(sv, dict):
        raise GenerateError("design.json: control.servo must be an object for control.structure = \"robust\"")
    if ctl.get("strain") is not None:
        # the design loop models the gauges (codegen.control.joint_servo); the C and the bus carry encoders only
        raise GenerateError("design.json: control.strain is set ([sensors] strain = true): root strain gauges are "
                            "modelled in the design loop only; the generated controller and its sensor frame carry "
                            "joint encoders, so design with [sensors] strain = false to generate C "
                            "(benchmarks/bench_strain_damping.py measures what the gauges would bring)")
    two = {k: _floats(_get(sv, k), f"control.servo.{k}", 2)
           for k in ("kp", "kd", "ki", "integrator_limit_nm", "integrator_start_nm", "inertia_kgm2")}
    for k in ("kp", "kd", "ki", "integrator_limit_nm"):
        if np.any(two[k] <= 0):
            raise GenerateError(f"design.json: control.servo.{k} must be positive")
    try:
        ik = np.asarray(_get(sv, "ik_polynomial"), dtype=float)
    except (TypeError, ValueError):
        ik = np.zeros(0)
    if ik.shape != (2, DEGREE + 1) or not np.all(np.isfinite(ik)):
        raise GenerateError(f"design.json: control.servo.ik_polynomial must be 2 lists of {DEGREE + 1} finite numbers")
    bw = _num(_get(sv, "bandwidth_hz"), "control.servo.bandwidth_hz", positive=True)
    cpr = _get(ctl, "encoder_counts_per_rev")
    if isinstance(cpr, bool) or not isinstance(cpr, int) or not 16 <= cpr <= 2**28:
        raise GenerateError(f"design.json: control.encoder_counts_per_rev must be an integer in [16, 2^28], got {cpr!r}")
    # payload transfer (absent in designs before it: off)
    gain = _num(sv.get("payload_transfer_gain", 0.0), "control.servo.payload_transfer_gain")
    m_lim = _num(sv.get("payload_limit_kg", 0.0), "control.servo.payload_limit_kg")
    if gain < 0 or m_lim < 0 or (gain > 0) != (m_lim > 0):
        raise GenerateError("design.json: control.servo.payload_transfer_gain and payload_limit_kg must both be "
                            f"positive (transfer on) or both 0 (off), got {gain!r}, {m_lim!r}")
    t = lambda k: (float(two[k][0]), float(two[k][1]))  # noqa: E731
    servo = JointServo(t("kp"), t("kd"), t("ki"), t("integrator_limit_nm"), t("integrator_start_nm"), ik, bw,
                       t("inertia_kgm2"), gain, m_lim, _num(sv.get("phase_budget_rad", 0.0), "control.servo.phase_budget_rad"))
    return servo, int(cpr)
