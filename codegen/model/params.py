"""Physical parameters of the two-link flexible arm."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from codegen.model.beam_modes import modal_integrals
from codegen.model.names import SCALAR_PARAMS, param_names

#: finest joint encoder accepted (counts per joint revolution). The counts are int32 on the bus and in
#: the C, so 2^32 per revolution still holds any joint angle in (-pi, pi): a 26-bit motor encoder (the
#: finest servo motors now carry) through the preset's 1:50 gear is 3,355,443,200
ENCODER_MAX_COUNTS_PER_REV = 2**32


@dataclass(frozen=True)
class LinkParams:
    """One uniform Euler-Bernoulli link."""

    length_m: float
    mass_kg: float
    EI_Nm2: float                 # bending stiffness E*I
    damping_ratio: tuple[float, ...] = (0.01, 0.01, 0.01)   # per assumed mode (bare clamped-free modes)

    @property
    def n_modes(self) -> int:
        return len(self.damping_ratio)

    def cantilever_frequencies_hz(self) -> np.ndarray:
        """Bare clamped-free frequencies ``beta_i^2 sqrt(EI / (m L^3)) / 2 pi``."""
        beta = np.array(modal_integrals(self.n_modes).beta)
        return beta**2 * math.sqrt(self.EI_Nm2 / (self.mass_kg * self.length_m**3)) / (2 * math.pi)

    def damping_coefficients(self) -> np.ndarray:
        """Modal damping ``c_i = 2 zeta_i sqrt(k_i m_i)`` of the dimensionless coordinates.

        ``k_i = EI beta_i^4 / L`` and ``m_i = m L^2`` are the bare link's modal stiffness
        and mass; the ratio therefore refers to the clamped-free modes of the link alone.
        """
        beta = np.array(modal_integrals(self.n_modes).beta)
        k = self.EI_Nm2 * beta**4 / self.length_m
        m = self.mass_kg * self.length_m**2
        return 2.0 * np.array(self.damping_ratio) * np.sqrt(k * m)


@dataclass(frozen=True)
class ArmParams:
    """The whole arm; gravity acts along -y."""

    link1: LinkParams
    link2: LinkParams
    elbow_mass_kg: float = 1.0
    elbow_inertia_kgm2: float = 1e-3
    base_rotor_inertia_kgm2: float = 1e-3
    elbow_rotor_inertia_kgm2: float = 0.0
    payload_mass_kg: float = 1.0
    payload_inertia_kgm2: float = 1e-4
    gravity_mps2: float = 9.81
    output_lambda: float = 0.0   # controlled point: rigid endpoint + lambda * elastic displacement

    @property
    def n_modes(self) -> tuple[int, int]:
        return (self.link1.n_modes, self.link2.n_modes)

    @property
    def n_coords(self) -> int:
        return 2 + self.link1.n_modes + self.link2.n_modes

    def vector(self) -> np.ndarray:
        """Parameter vector in the order of :func:`derive.param_names`."""
        l1, l2 = self.link1, self.link2
        scal = dict(
            L1=l1.length_m, L2=l2.length_m, m1=l1.mass_kg, m2=l2.mass_kg,
            EI1=l1.EI_Nm2, EI2=l2.EI_Nm2, m_a=self.elbow_mass_kg, J_a=self.elbow_inertia_kgm2,
            J_b=self.base_rotor_inertia_kgm2, J_r=self.elbow_rotor_inertia_kgm2, m_p=self.payload_mass_kg, J_p=self.payload_inertia_kgm2,
            g=self.gravity_mps2, lam=self.output_lambda,
        )
        v = [scal[k] for k in SCALAR_PARAMS]
        v += list(l1.damping_coefficients()) + list(l2.damping_coefficients())
        assert len(v) == len(param_names(*self.n_modes))
        return np.array(v, dtype=float)

    def scaled(self, stiffness: float = 1.0, payload: float = 1.0, damping: float = 1.0) -> "ArmParams":
        """A perturbed plant: both links' EI times ``stiffness``, payload mass and inertia times
        ``payload``, every modal damping ratio times ``damping``."""
        def link(c: LinkParams) -> LinkParams:
            return replace(c, EI_Nm2=c.EI_Nm2 * stiffness, damping_ratio=tuple(z * damping for z in c.damping_ratio))

        return replace(
            self,
            link1=link(self.link1),
            link2=link(self.link2),
            payload_mass_kg=self.payload_mass_kg * payload,
            payload_inertia_kgm2=self.payload_inertia_kgm2 * payload,
        )

    def with_lambda(self, lam: float) -> "ArmParams":
        return replace(self, output_lambda=lam)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["link1"]["damping_ratio"] = list(self.link1.damping_ratio)
        d["link2"]["damping_ratio"] = list(self.link2.damping_ratio)
        return d
