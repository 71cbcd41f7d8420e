"""The controlled point's path: a circle arc centred at the base joint (paper eq. 29)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def radius_from_elbow(l1: float, l2: float, elbow_rad: float) -> float:
    """Eq. (29) for a general elbow angle: ``r = sqrt(L1^2 + L2^2 + 2 L1 L2 cos(elbow))``."""
    return math.sqrt(l1**2 + l2**2 + 2 * l1 * l2 * math.cos(elbow_rad))


@dataclass(frozen=True)
class ArcPath:
    """``P(p) = r(p) e(theta(p))`` with ``p`` the arc angle travelled, in ``[0, |span|]``.

    ``r(p) = radius + rho0 + (rho1 - rho0) p/|span|`` and
    ``theta(p) = start + alpha0 + (dir + (alpha1 - alpha0)/|span|) p``: the
    corrections ``rho``, ``alpha`` are zero for the plain arc and carry the static-sag
    pre-compensation otherwise (the true endpoint then rests on the arc at both ends).
    """

    radius: float
    start_rad: float
    span_rad: float            # signed: positive = counter-clockwise
    rho: tuple[float, float] = (0.0, 0.0)
    alpha: tuple[float, float] = (0.0, 0.0)

    @property
    def length(self) -> float:
        """Range of the parameter ``p`` (the arc angle travelled)."""
        return abs(self.span_rad)

    @property
    def direction(self) -> float:
        return 1.0 if self.span_rad >= 0 else -1.0

    def coefficients(self) -> np.ndarray:
        """``(r0, r1, th0, th1)`` of ``r = r0 + r1 p``, ``theta = th0 + th1 p`` (kernel layout)."""
        L = self.length
        return np.array([
            self.radius + self.rho[0], (self.rho[1] - self.rho[0]) / L,
            self.start_rad + self.alpha[0], self.direction + (self.alpha[1] - self.alpha[0]) / L,
        ])

    def eval(self, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``P``, ``dP/dp``, ``d2P/dp2`` (arrays with a trailing axis of 2)."""
        r0, r1, t0, t1 = self.coefficients()
        p = np.asarray(p, float)
        r = r0 + r1 * p
        th = t0 + t1 * p
        e = np.stack([np.cos(th), np.sin(th)], -1)
        n = np.stack([-np.sin(th), np.cos(th)], -1)
        r = r[..., None]
        P = r * e
        dP = r1 * e + r * t1 * n
        ddP = 2 * r1 * t1 * n - r * t1**2 * e
        return P, dP, ddP

    def nominal_point(self, p) -> np.ndarray:
        """The uncompensated arc point at parameter ``p`` (what the true endpoint should follow)."""
        th = self.start_rad + self.direction * np.asarray(p, float)
        return self.radius * np.stack([np.cos(th), np.sin(th)], -1)

    def distance_from_arc(self, points: np.ndarray) -> np.ndarray:
        """Radial distance of points from the nominal circle (the arc's path error)."""
        return np.abs(np.linalg.norm(points, axis=-1) - self.radius)

    def compensated(self, rho: tuple[float, float], alpha: tuple[float, float]) -> "ArcPath":
        return ArcPath(self.radius, self.start_rad, self.span_rad, rho, alpha)


def rigid_ik(target: np.ndarray, l1: float, l2: float, elbow_sign: float = 1.0) -> np.ndarray:
    """Absolute joint angles ``(phi1, phi2)`` that put the rigid endpoint on ``target``."""
    x, y = float(target[0]), float(target[1])
    c = (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if not -1.0 < c < 1.0:
        raise ValueError(f"point ({x:.4g}, {y:.4g}) m is outside the arm's workspace or singular")
    g = elbow_sign * math.acos(c)
    phi1 = math.atan2(y, x) - math.atan2(l2 * math.sin(g), l1 + l2 * math.cos(g))
    return np.array([phi1, phi1 + g])
