"""design.json as a typed, versioned artifact: the one writer (``to_json``) and the one reader (``from_json``).

The pipeline builds a :class:`DesignArtifact` from its typed results and writes ``to_json()``;
everything downstream (``invctl generate``, verify, the HIL) reads it back with
:meth:`DesignArtifact.load`. Every problem with a file is an :class:`ArtifactError` whose message
names the field (``design.json: control.servo.kp must be positive``).

Typed here are the sections downstream code computes with: the configuration, the model, the move,
the control structure and servo, the natural frequency, both harmonic sets and the torque envelope.
The evaluation record (residuals, robustness sweep, optimizer history, zero dynamics, robust
verification) is what the report and a reader of the file look at; it is kept as plain JSON in
``evaluation``, and only the two figures the generator reads from it (the invariant and the robust
nominal peak deflection) are checked and exposed as properties.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from codegen.control.joint_servo import DEGREE, JointServo
from codegen.design.config import ConfigError, DesignConfig, config_from_dict
from codegen.design.schema import DESIGN_SCHEMA_VERSION
from codegen.model.names import param_names
from codegen.model.params import ENCODER_MAX_COUNTS_PER_REV, ArmParams, LinkParams
from codegen.motion.path import ArcPath
from codegen.motion.trajectory import BASE_DEGREES, BASE_SHAPES, BASES, Harmonic, Quintic, Shaper, rest_to_rest

STRUCTURES = ("exact", "robust")
# the keys of design.json the typed fields own; every other top-level key is evaluation record
_TYPED_KEYS = ("schema_version", "generator", "preset", "config", "natural_frequency_hz", "move", "control",
               "model", "harmonics", "torque_envelope_nm")


class ArtifactError(ValueError):
    """A design.json that is missing, unreadable, of another schema version or has an invalid field."""


@dataclass(frozen=True)
class MoveRecord:
    """design.json ``move``: the path and the move's timing."""

    path: ArcPath
    duration_s: float
    dt_s: float                     # the design's integration step
    steps: int                      # integration steps over the move
    static_sag_compensated: bool
    base: Shaper | None = None      # w_A's shaper ([harmonics] base); None: the polynomial over the whole move
    base_degree: int = 5            # w_A's rest-to-rest polynomial ([harmonics] base_degree): 5 quintic, 7 septic

    @property
    def quintic_s(self) -> float:
        """The polynomial's own duration: the move less the base shaper's length."""
        return self.duration_s - (self.base.duration if self.base is not None else 0.0)

    @property
    def polynomial(self) -> Quintic:
        """w_A's rest-to-rest polynomial over :attr:`quintic_s` (before the shaper)."""
        return rest_to_rest(self.base_degree, self.path.length, self.quintic_s)


@dataclass(frozen=True)
class ControlRecord:
    """design.json ``control``: the structure the design was made for and its loop."""

    structure: str                      # "exact" (eq. 28, all states) or "robust" (joint servo)
    servo: JointServo | None            # the joint servo of a robust design
    encoder_counts_per_rev: int | None  # the servo's encoder (robust designs)
    strain: dict | None                 # root strain gauges ([sensors] strain), None without them
    tracking_kp: float
    tracking_kd: float
    rate_hz: float                      # the sampled loop the harmonics were optimized for (0: continuous)
    substeps: int                       # the design kernel's RK4 steps per control tick (0: continuous)

    @property
    def sampling(self) -> str:
        if not self.substeps:
            return "continuous"
        return ("zero-order hold; law at the state predicted to mid-tick (q + T/2 qd, "
                "qd + (qd - qd_prev)/2) and the reference at mid-tick")


@dataclass(frozen=True)
class TorqueEnvelope:
    """design.json ``torque_envelope_nm``: per joint the largest |u| of every method on every plant."""

    max_abs: tuple[float, float]
    runs: int
    plants: int


@dataclass(frozen=True)
class DesignArtifact:
    """What ``invctl design`` hands downstream; ``to_json()`` is design.json."""

    generator_version: str
    preset: str
    config: DesignConfig
    arm: ArmParams
    param_vector: tuple[float, ...]
    q_start: tuple[float, ...]
    q_end: tuple[float, ...]
    u_end_nm: tuple[float, float]
    move: MoveRecord
    control: ControlRecord
    f_psd_hz: float                 # the natural motion's frequency (PSD peak): the harmonics' f_N
    f_eigen_hz: float               # the linearization's first eigenfrequency (cross-check)
    harmonics: tuple[Harmonic, ...]
    torque_envelope: TorqueEnvelope | None
    robust_harmonics: tuple[Harmonic, ...] | None    # robust.harmonics of invctl design --robust
    evaluation: dict                # every other top-level section, as written

    schema_version = DESIGN_SCHEMA_VERSION

    @property
    def n_modes(self) -> tuple[int, int]:
        return self.arm.n_modes

    @property
    def invariant_peak_beam_deflection_m(self) -> float:
        return float(self.evaluation["residual"]["invariant"]["peak_beam_deflection_m"])

    @property
    def robust_nominal_peak_beam_deflection_m(self) -> float | None:
        rob = self.evaluation.get("robust")
        return None if rob is None else float(rob["nominal_peak_beam_deflection_m"])

    # ---- writing -------------------------------------------------------------------------------
    def to_json(self) -> dict:
        mv, ctl, p = self.move, self.control, self.move.path
        out: dict[str, Any] = {
            "schema_version": DESIGN_SCHEMA_VERSION,
            "generator": {"name": "invctl", "version": self.generator_version},
            "preset": self.preset,
            "config": self.config.to_dict(),
            "natural_frequency_hz": {"psd": self.f_psd_hz, "eigen": self.f_eigen_hz,
                                     "relative_difference": abs(self.f_psd_hz - self.f_eigen_hz) / self.f_eigen_hz},
            "move": {"duration_s": mv.duration_s, "arc_rad": p.span_rad, "radius_m": p.radius,
                     "start_angle_rad": p.start_rad, "dt_s": mv.dt_s, "steps": mv.steps,
                     "path_coefficients": [float(v) for v in p.coefficients()],
                     "static_sag_compensated": mv.static_sag_compensated, "base": _base_json(mv.base, mv.base_degree)},
            "control": {"structure": ctl.structure,
                        "servo": ctl.servo.to_dict() if ctl.servo is not None else None,
                        "encoder_counts_per_rev": ctl.encoder_counts_per_rev, "strain": ctl.strain,
                        "tracking_kp": ctl.tracking_kp, "tracking_kd": ctl.tracking_kd,
                        "rate_hz": ctl.rate_hz, "substeps": ctl.substeps, "sampling": ctl.sampling},
            "model": {"params": self.arm.to_dict(), "param_vector": list(self.param_vector),
                      "q_start": list(self.q_start), "q_end": list(self.q_end), "u_end_nm": list(self.u_end_nm)},
            "harmonics": [_harmonic_json(h) for h in self.harmonics],
        }
        if self.torque_envelope is not None:
            e = self.torque_envelope
            out["torque_envelope_nm"] = {"max_abs": list(e.max_abs), "runs": e.runs, "plants": e.plants}
        out.update(self.evaluation)
        if self.robust_harmonics is not None:
            out["robust"] = {**self.evaluation["robust"],
                             "harmonics": [_harmonic_json(h, stats=True) for h in self.robust_harmonics]}
        return out

    # ---- reading -------------------------------------------------------------------------------
    @classmethod
    def from_json(cls, d: Any) -> "DesignArtifact":
        """Validate a parsed design.json; every problem is an ArtifactError naming the field."""
        if not isinstance(d, dict):
            raise ArtifactError("design.json: top level must be an object")
        ver = d.get("schema_version")
        if ver != DESIGN_SCHEMA_VERSION:
            raise ArtifactError(f"design.json: schema_version {ver!r}, this invctl reads {DESIGN_SCHEMA_VERSION}")
        preset = _get(d, "preset")
        if not isinstance(preset, str):
            raise ArtifactError(f"design.json: preset must be a string, got {preset!r}")
        cfg_d = _get(d, "config")
        if not isinstance(cfg_d, dict):
            raise ArtifactError("design.json: config must be an object")
        n1 = len(_get(cfg_d, "model", "link1", "damping_ratio"))
        n2 = len(_get(cfg_d, "model", "link2", "damping_ratio"))
        try:
            config = config_from_dict(cfg_d, name=preset)
        except ConfigError as e:
            raise ArtifactError(f"design.json: config.{e}") from None
        gen = _get(d, "generator", "version")
        n = 2 + n1 + n2
        pv = _floats(_get(d, "model", "param_vector"), "model.param_vector", len(param_names(n1, n2)))
        arm = _arm(_get(d, "model", "params"), pv)
        q_start = _floats(_get(d, "model", "q_start"), "model.q_start", n)
        q_end = _floats(_get(d, "model", "q_end"), "model.q_end", n)
        u_end = _floats(_get(d, "model", "u_end_nm"), "model.u_end_nm", 2)
        f_psd = _num(_get(d, "natural_frequency_hz", "psd"), "natural_frequency_hz.psd", positive=True)
        f_eig = _num(_get(d, "natural_frequency_hz", "eigen"), "natural_frequency_hz.eigen", positive=True)
        env = None
        if "torque_envelope_nm" in d:
            e = _floats(_get(d, "torque_envelope_nm", "max_abs"), "torque_envelope_nm.max_abs", 2)
            if not np.all(e > 0):
                raise ArtifactError(f"design.json: torque_envelope_nm.max_abs must be positive, got {e.tolist()}")
            env = TorqueEnvelope((float(e[0]), float(e[1])),
                                 _int(_get(d, "torque_envelope_nm", "runs"), "torque_envelope_nm.runs"),
                                 _int(_get(d, "torque_envelope_nm", "plants"), "torque_envelope_nm.plants"))
        evaluation = {k: v for k, v in d.items() if k not in _TYPED_KEYS}
        _num(_get(d, "residual", "invariant", "peak_beam_deflection_m"), "residual.invariant.peak_beam_deflection_m")
        robust = None
        if isinstance(d.get("robust"), dict) and "harmonics" in d["robust"]:
            robust = _harmonics(d["robust"]["harmonics"], f_psd, "robust.harmonics")
            _num(_get(d, "robust", "nominal_peak_beam_deflection_m"), "robust.nominal_peak_beam_deflection_m")
            evaluation["robust"] = {k: v for k, v in d["robust"].items() if k != "harmonics"}
        return cls(str(gen), preset, config, arm, tuple(map(float, pv)), tuple(map(float, q_start)),
                   tuple(map(float, q_end)), (float(u_end[0]), float(u_end[1])), _move(_get(d, "move")),
                   _control(_get(d, "control")), f_psd, f_eig,
                   _harmonics(_get(d, "harmonics"), f_psd, "harmonics"), env, robust, evaluation)

    @classmethod
    def load(cls, design_dir: str | Path) -> tuple["DesignArtifact", str]:
        """Read DESIGN_DIR/design.json: the artifact and the sha256 of its canonical JSON text."""
        path = Path(design_dir) / "design.json"
        if not Path(design_dir).is_dir():
            raise ArtifactError(f"design directory {design_dir} does not exist (run 'invctl design --out DIR' first)")
        if not path.is_file():
            raise ArtifactError(f"{path} not found (run 'invctl design --out {design_dir}' first)")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ArtifactError(f"{path} is not valid JSON: {e}") from None
        try:
            art = cls.from_json(d)
        except ArtifactError as e:
            hint = (f" (redesign with 'invctl design --out {design_dir}')"
                    if isinstance(d, dict) and d.get("schema_version") != DESIGN_SCHEMA_VERSION else "")
            raise ArtifactError(f"{path}: {str(e).removeprefix('design.json: ')}{hint}") from None
        return art, hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


# ---- field readers (each names the field it refuses) ---------------------------------------------
def _get(d: Any, *keys: str, at: str = "") -> Any:
    """d[keys[0]][keys[1]]...; ``at`` is where ``d`` sits in the file, so the error names the whole path."""
    cur = d
    for i, k in enumerate(keys):
        if not isinstance(cur, dict) or k not in cur:
            raise ArtifactError(f"design.json: missing field {'.'.join(([at] if at else []) + list(keys[: i + 1]))}")
        cur = cur[k]
    return cur


def _floats(v: Any, name: str, n: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ArtifactError(f"design.json: {name} must be a list of numbers") from None
    if a.ndim != 1 or (n is not None and len(a) != n) or not np.all(np.isfinite(a)):
        raise ArtifactError(f"design.json: {name} must be {n if n else 'a list of'} finite numbers")
    return a


def _num(v: Any, name: str, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ArtifactError(f"design.json: {name} must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise ArtifactError(f"design.json: {name} must be positive, got {v!r}")
    return float(v)


def _int(v: Any, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ArtifactError(f"design.json: {name} must be a non-negative integer, got {v!r}")
    return v


def _harmonic_json(h: Harmonic, stats: bool = False) -> dict:
    a = np.asarray(h.amplitudes, dtype=float)
    d = {"k": h.k, "frequency_hz": h.k * h.f_n, "periods": len(a), "basis": h.basis, "phase_rad": h.phase}
    if stats:   # the robust set's summary figures (robust_summary)
        d.update(max_abs_amplitude=float(np.max(np.abs(a))), rms_amplitude=float(np.sqrt(np.mean(a * a))))
    d["amplitudes"] = [float(x) for x in a]
    return d


def _harmonics(v: Any, f_n: float, where: str) -> tuple[Harmonic, ...]:
    if not isinstance(v, list):
        raise ArtifactError(f"design.json: {where} must be a list")
    out = []
    for i, h in enumerate(v):
        _num(_get(h, "k", at=f"{where}[{i}]"), f"{where}[{i}].k", positive=True)
        basis = _get(h, "basis", at=f"{where}[{i}]")
        if basis not in BASES:
            raise ArtifactError(f"design.json: {where}[{i}].basis must be one of {', '.join(BASES)}")
        amps = _floats(_get(h, "amplitudes", at=f"{where}[{i}]"), f"{where}[{i}].amplitudes")
        phase = _num(_get(h, "phase_rad", at=f"{where}[{i}]"), f"{where}[{i}].phase_rad")
        # k as written (an int stays an int: design.json round-trips exactly)
        out.append(Harmonic(h["k"], f_n, tuple(float(a) for a in amps), phase, basis))
    return tuple(out)


def _arm(d: Any, param_vector: np.ndarray) -> ArmParams:
    """model.params: every field present (no silent defaults), numbers where numbers stand."""
    def build(cls, src: Any, where: str):
        kw = {}
        for f in fields(cls):
            v = _get(src, f.name, at=where)
            if f.name == "damping_ratio":
                kw[f.name] = tuple(float(x) for x in _floats(v, f"{where}.damping_ratio"))
            elif f.name in ("link1", "link2"):
                kw[f.name] = build(LinkParams, v, f"{where}.{f.name}")
            else:
                kw[f.name] = _num(v, f"{where}.{f.name}")
        return cls(**kw)

    arm = build(ArmParams, d, "model.params")
    if not np.allclose(arm.vector(), param_vector, rtol=1e-12, atol=0):
        raise ArtifactError("design.json: model.params does not reproduce model.param_vector")
    return arm


def _move(mv: Any) -> MoveRecord:
    r0, r1, th0, th1 = _floats(_get(mv, "path_coefficients", at="move"), "move.path_coefficients", 4)
    span = _num(_get(mv, "arc_rad", at="move"), "move.arc_rad")
    if span == 0:
        raise ArtifactError("design.json: move.arc_rad must be nonzero")
    L = abs(span)
    # ArcPath stores the corrections; invert coefficients() exactly as written there
    radius = _num(_get(mv, "radius_m", at="move"), "move.radius_m", positive=True)
    start = _num(_get(mv, "start_angle_rad", at="move"), "move.start_angle_rad")
    direction = 1.0 if span >= 0 else -1.0
    rho0 = r0 - radius
    alpha0 = th0 - start
    arc = ArcPath(radius, start, span, (rho0, rho0 + r1 * L), (alpha0, alpha0 + (th1 - direction) * L))
    if not np.allclose(arc.coefficients(), [r0, r1, th0, th1], rtol=0, atol=1e-12):
        raise ArtifactError("design.json: move.path_coefficients inconsistent with radius/start/span")
    sag = _get(mv, "static_sag_compensated", at="move")
    if not isinstance(sag, bool):
        raise ArtifactError(f"design.json: move.static_sag_compensated must be true or false, got {sag!r}")
    duration = _num(_get(mv, "duration_s", at="move"), "move.duration_s", positive=True)
    return MoveRecord(arc, duration, _num(_get(mv, "dt_s", at="move"), "move.dt_s", positive=True),
                      _int(_get(mv, "steps", at="move"), "move.steps"), sag, _base(mv.get("base"), duration),
                      _base_degree(mv.get("base")))


def _base_json(sh: Shaper | None, degree: int = 5) -> dict:
    out = ({"name": "quintic", "amplitudes": [1.0], "times_s": [0.0]} if sh is None else
           {"name": sh.name, "amplitudes": [float(a) for a in sh.amplitudes], "times_s": [float(t) for t in sh.times]})
    if degree != 5:     # absent: the paper's quintic (designs written before the septic)
        out["degree"] = degree
    return out


def _base_degree(v: Any) -> int:
    """move.base.degree (absent: 5, the quintic)."""
    if v is None or "degree" not in v:
        return 5
    d = v["degree"]
    if isinstance(d, bool) or d not in BASE_DEGREES:
        raise ArtifactError(f"design.json: move.base.degree must be one of {', '.join(map(str, BASE_DEGREES))}, got {d!r}")
    return int(d)


def _base(v: Any, duration: float) -> Shaper | None:
    """move.base (absent in designs written before it: the quintic)."""
    if v is None:
        return None
    name = _get(v, "name", at="move.base")
    if name not in BASE_SHAPES:
        raise ArtifactError(f"design.json: move.base.name must be one of {', '.join(BASE_SHAPES)}, got {name!r}")
    a = _floats(_get(v, "amplitudes", at="move.base"), "move.base.amplitudes")
    t = _floats(_get(v, "times_s", at="move.base"), "move.base.times_s", len(a))
    if name == "quintic":
        if a.tolist() != [1.0] or t.tolist() != [0.0]:
            raise ArtifactError("design.json: move.base of the quintic must be amplitudes [1.0] at times_s [0.0]")
        return None
    if len(a) < 2 or not np.all(a > 0) or abs(float(np.sum(a)) - 1.0) > 1e-12:
        raise ArtifactError(f"design.json: move.base.amplitudes must be two or more positive numbers summing to 1, got {a.tolist()}")
    if t[0] != 0.0 or not np.all(np.diff(t) > 0) or not t[-1] <= duration / 2:
        raise ArtifactError("design.json: move.base.times_s must start at 0, increase, and end within half of "
                            f"move.duration_s ({duration:g} s), got {t.tolist()}")
    return Shaper(name, tuple(float(x) for x in a), tuple(float(x) for x in t))


def _control(ctl: Any) -> ControlRecord:
    kp = _num(_get(ctl, "tracking_kp", at="control"), "control.tracking_kp")
    kd = _num(_get(ctl, "tracking_kd", at="control"), "control.tracking_kd")
    rate = _num(_get(ctl, "rate_hz", at="control"), "control.rate_hz")
    sub = _get(ctl, "substeps", at="control")
    if isinstance(sub, bool) or not isinstance(sub, int) or sub < 0 or sub % 2:
        raise ArtifactError(f"design.json: control.substeps must be 0 or a positive even integer, got {sub!r}")
    if rate < 0 or (rate > 0) != (sub > 0):
        raise ArtifactError(f"design.json: control.rate_hz {rate!r} and control.substeps {sub!r} are inconsistent")
    structure = _get(ctl, "structure", at="control")
    if structure not in STRUCTURES:
        raise ArtifactError(f"design.json: control.structure must be \"exact\" or \"robust\", got {structure!r}")
    strain = ctl.get("strain")
    if strain is not None and not isinstance(strain, dict):
        raise ArtifactError(f"design.json: control.strain must be an object or null, got {strain!r}")
    servo, cpr = None, None
    if structure == "robust":
        servo, cpr = _servo(ctl)
    return ControlRecord(structure, servo, cpr, strain, kp, kd, rate, int(sub))


def _servo(ctl: dict) -> tuple[JointServo, int]:
    """control.servo and control.encoder_counts_per_rev of a robust design, validated."""
    sv = _get(ctl, "servo", at="control")
    if not isinstance(sv, dict):
        raise ArtifactError("design.json: control.servo must be an object for control.structure = \"robust\"")
    two = {k: _floats(_get(sv, k, at="control.servo"), f"control.servo.{k}", 2)
           for k in ("kp", "kd", "ki", "integrator_limit_nm", "integrator_start_nm", "inertia_kgm2")}
    for k in ("kp", "kd", "ki", "integrator_limit_nm"):
        if np.any(two[k] <= 0):
            raise ArtifactError(f"design.json: control.servo.{k} must be positive")
    try:
        ik = np.asarray(_get(sv, "ik_polynomial", at="control.servo"), dtype=float)
    except (TypeError, ValueError):
        ik = np.zeros(0)
    if ik.shape != (2, DEGREE + 1) or not np.all(np.isfinite(ik)):
        raise ArtifactError(f"design.json: control.servo.ik_polynomial must be 2 lists of {DEGREE + 1} finite numbers")
    bw = _num(_get(sv, "bandwidth_hz", at="control.servo"), "control.servo.bandwidth_hz", positive=True)
    cpr = _get(ctl, "encoder_counts_per_rev", at="control")
    if isinstance(cpr, bool) or not isinstance(cpr, int) or not 16 <= cpr <= ENCODER_MAX_COUNTS_PER_REV:
        raise ArtifactError(f"design.json: control.encoder_counts_per_rev must be an integer in [16, 2^32], got {cpr!r}")
    gain = _num(_get(sv, "payload_transfer_gain", at="control.servo"), "control.servo.payload_transfer_gain")
    m_lim = _num(_get(sv, "payload_limit_kg", at="control.servo"), "control.servo.payload_limit_kg")
    if gain < 0 or m_lim < 0 or (gain > 0) != (m_lim > 0):
        raise ArtifactError("design.json: control.servo.payload_transfer_gain and payload_limit_kg must both be "
                            f"positive (transfer on) or both 0 (off), got {gain!r}, {m_lim!r}")
    sg = _floats(sv.get("strain_rate_gain", [0.0, 0.0]), "control.servo.strain_rate_gain", 2)
    rows = sv.get("strain_rows")
    if rows is not None:
        try:
            rows = np.asarray(rows, dtype=float)
        except (TypeError, ValueError):
            rows = np.zeros(0)
        if rows.ndim != 2 or rows.shape[0] != 2 or not np.all(np.isfinite(rows)):
            raise ArtifactError("design.json: control.servo.strain_rows must be 2 lists of finite numbers or null")
    t = lambda k: (float(two[k][0]), float(two[k][1]))  # noqa: E731
    servo = JointServo(t("kp"), t("kd"), t("ki"), t("integrator_limit_nm"), t("integrator_start_nm"), ik, bw,
                       t("inertia_kgm2"), gain, m_lim,
                       _num(_get(sv, "phase_budget_rad", at="control.servo"), "control.servo.phase_budget_rad"),
                       (float(sg[0]), float(sg[1])), rows)
    return servo, int(cpr)
