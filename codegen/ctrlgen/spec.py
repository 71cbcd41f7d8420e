"""design.json -> DesignSpec: the numbers the controller needs, from the typed design artifact (no re-design).

:class:`codegen.design.artifact.DesignArtifact` reads and validates the file (its errors name the
field); this module picks the harmonic set and adds the generator's own refusals. Everything is
reconstructed from stored numbers (f_N, duration, amplitudes, path coefficients, parameter vector,
gains, rest states), so generation does not rerun the natural-motion simulation or the optimizer.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.control.joint_servo import JointServo
from codegen.design.artifact import ArtifactError, DesignArtifact
from codegen.model.params import ArmParams
from codegen.motion.path import ArcPath
from codegen.motion.trajectory import Harmonic, Reference


class GenerateError(ValueError):
    """Missing or invalid design directory / design.json, or a design the generator refuses."""


@dataclass(frozen=True)
class DesignSpec:
    artifact: DesignArtifact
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
        mv = self.artifact.move
        return Reference(mv.polynomial, self.harmonics, mv.base)

    @property
    def arm(self) -> ArmParams:
        return self.artifact.arm


HARMONIC_SETS = ("auto", "nominal", "robust")


def load_spec(design_dir: str | Path, harmonics: str = "nominal") -> DesignSpec:
    """Read DESIGN_DIR/design.json; every problem is a GenerateError naming the field.

    ``harmonics``: "nominal" (the design's ``harmonics``), "robust" (``robust.harmonics`` of
    ``invctl design --robust``) or "auto" (robust where present)."""
    if harmonics not in HARMONIC_SETS:
        raise GenerateError(f"--harmonics must be one of {', '.join(HARMONIC_SETS)}, got {harmonics!r}")
    try:
        art, digest = DesignArtifact.load(design_dir)
    except ArtifactError as e:
        raise GenerateError(str(e)) from None
    path = Path(design_dir) / "design.json"
    if harmonics == "auto":
        harmonics = "robust" if art.robust_harmonics is not None else "nominal"
    if harmonics == "robust" and art.robust_harmonics is None:
        raise GenerateError(f"--harmonics robust: {path} has no robust.harmonics (design with "
                            "'invctl design --robust' or [robust] enabled = true)")
    ctl = art.control
    if ctl.strain is not None:
        # the design loop models the gauges (codegen.control.joint_servo); the C and the bus carry encoders only
        raise GenerateError("design.json: control.strain is set ([sensors] strain = true): root strain gauges are "
                            "modelled in the design loop only; the generated controller and its sensor frame carry "
                            "joint encoders, so design with [sensors] strain = false to generate C "
                            "(benchmarks/bench_strain_damping.py measures what the gauges would bring)")
    if harmonics == "robust":
        hs, peak = art.robust_harmonics, art.robust_nominal_peak_beam_deflection_m
    else:
        hs, peak = art.harmonics, art.invariant_peak_beam_deflection_m
    env = art.torque_envelope.max_abs if art.torque_envelope is not None else None
    return DesignSpec(art, digest, np.array(art.param_vector), art.move.path, (ctl.tracking_kp, ctl.tracking_kd),
                      art.f_psd_hz, art.move.duration_s, hs, np.array(art.q_start), np.array(art.q_end),
                      np.array(art.u_end_nm), art.config.move.hold_s, peak, art.n_modes, ctl.rate_hz, ctl.substeps,
                      ctl.structure, ctl.servo, ctl.encoder_counts_per_rev or 0, harmonics, env)
