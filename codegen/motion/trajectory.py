"""Parameter trajectories p(t): the rest-to-rest polynomial ``w_A`` (the paper's quintic, or the septic)
and the invariant harmonics ``w_I``.

Every harmonic is a sum of single-period pulses, one amplitude per full period.
Each pulse has zero integral and zero first moment over its period, so its
contribution to ``pdot`` and ``p`` returns exactly to zero at the period's end
(invariance conditions (16)), and the closed forms below give ``Δp``, ``Δpdot``,
``Δpddot`` exactly at any time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

PAPER = "paper"     # A sin(w tau + phi), phi = +-pi/2  (eq. 19); jumps at period boundaries
SMOOTH = "smooth"   # A (cos(w tau) - cos(2 w tau)); zero at both ends of every period
BASES = (PAPER, SMOOTH)
#: what w_A is (``[harmonics] base``): the paper's rest-to-rest quintic over the whole move, or that
#: quintic, shortened by the shaper's length, convolved with a ZV/ZVD/EI shaper at f_N so that the
#: move still ends at T; the harmonics w_I span the whole move either way
BASE_SHAPES = ("quintic", "zv", "zvd", "ei")


@dataclass(frozen=True)
class Quintic:
    """``p(t) = span * (10 s^3 - 15 s^4 + 6 s^5)``, ``s = t / T``; held at ``span`` after ``T``."""

    span: float
    duration: float
    degree: ClassVar[int] = 5
    name: ClassVar[str] = "quintic"
    #: pdot and pddot over span/T and span/T^2 in their closed forms with g = s (1 - s): here 30 g^2 and
    #: 60 g (1 - 2 s); the C reference's constants (ctrlgen/reference.py)
    rate_factors: ClassVar[tuple[int, int]] = (30, 60)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T = self.duration
        s = np.clip(np.asarray(t, float) / T, 0.0, 1.0)
        p = self.span * (10 * s**3 - 15 * s**4 + 6 * s**5)
        pd = self.span / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
        pdd = self.span / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
        return p, pd, pdd


@dataclass(frozen=True)
class Septic(Quintic):
    """``p(t) = span * (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7)``: rest to rest with the jerk zero at both ends
    too; ``pdot = 140 span/T (s (1 - s))^3``, ``pddot = 420 span/T^2 (s (1 - s))^2 (1 - 2 s)``."""

    degree: ClassVar[int] = 7
    name: ClassVar[str] = "septic"
    rate_factors: ClassVar[tuple[int, int]] = (140, 420)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T = self.duration
        s = np.clip(np.asarray(t, float) / T, 0.0, 1.0)
        g = s * (1 - s)
        fd, fdd = self.rate_factors
        p = self.span * s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)
        pd = self.span / T * fd * g**3
        pdd = self.span / T**2 * fdd * g**2 * (1 - 2 * s)
        return p, pd, pdd


#: w_A's rest-to-rest polynomial by degree ([harmonics] base_degree): 5, the paper's quintic (jerk steps
#: at both ends), or 7, the septic (jerk continuous: under the joint servo the quintic's end jerk rings
#: the arm's fast modes at arrival, README "The septic base")
BASE_POLYNOMIALS: dict[int, type[Quintic]] = {c.degree: c for c in (Quintic, Septic)}
BASE_DEGREES = tuple(BASE_POLYNOMIALS)


def rest_to_rest(degree: int, span: float, duration: float) -> Quintic:
    """w_A's polynomial of ``degree`` (BASE_DEGREES) over ``duration``."""
    try:
        return BASE_POLYNOMIALS[degree](span, duration)
    except KeyError:
        raise ValueError(f"unknown base degree {degree!r}; allowed: {', '.join(map(str, BASE_DEGREES))}") from None


@dataclass(frozen=True)
class Harmonic:
    """One harmonic ``k * f_N`` with an amplitude per full period, starting at t = 0."""

    k: float
    f_n: float
    amplitudes: tuple[float, ...]
    phase: float = -math.pi / 2
    basis: str = PAPER

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.k * self.f_n

    @property
    def period(self) -> float:
        return 1.0 / (self.k * self.f_n)

    @property
    def rate_divisor(self) -> float:
        """What the unit rate form of :meth:`_shape` is divided by after the amplitude multiplies it
        (the paper basis: omega), 0.0 for none; the simulator kernel sums harmonics the same way."""
        return self.omega if self.basis == PAPER else 0.0

    def eval(self, t: np.ndarray, cache: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Δp, Δpdot, Δpddot)`` contributed by this harmonic.

        ``cache``: a dict kept for one time grid ``t`` (see :meth:`Reference.eval`); the amplitude-free
        part of the closed forms is then computed once per harmonic shape, however many amplitude
        sets a batch evaluates (the optimizer's sensitivity batch: 65 references)."""
        key = ("harmonic", self.k, self.f_n, len(self.amplitudes), self.phase, self.basis)
        shape = cache.get(key) if cache is not None else None
        if shape is None:
            shape = self._shape(np.asarray(t, float))
            if cache is not None:
                cache[key] = shape
        inside, jj, pos_u, vel_u, acc_u = shape
        n = len(self.amplitudes)
        A = np.where(inside, np.asarray(self.amplitudes, float)[jj] if n else 0.0, 0.0)
        div = self.rate_divisor
        return A * pos_u, (A * vel_u / div if div else A * vel_u), A * acc_u

    def _shape(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Which period each time falls in and the closed forms with unit amplitude (for the paper
        basis the rate's form before its division by w, so that ``A * v / w`` rounds as always)."""
        P, w = self.period, self.omega
        n = len(self.amplitudes)
        j = np.floor(t / P).astype(int)
        inside = (t >= 0) & (j < n)
        jj = np.clip(j, 0, max(n - 1, 0))
        tau = t - jj * P
        if self.basis == PAPER:
            ph = self.phase
            sn = np.sin(w * tau + ph)
            return (inside, jj, tau * math.cos(ph) / w - (sn - math.sin(ph)) / w**2,
                    math.cos(ph) - np.cos(w * tau + ph), sn)
        if self.basis == SMOOTH:
            return (inside, jj, (1 - np.cos(w * tau)) / w**2 - (1 - np.cos(2 * w * tau)) / (4 * w**2),
                    np.sin(w * tau) / w - np.sin(2 * w * tau) / (2 * w), np.cos(w * tau) - np.cos(2 * w * tau))
        raise ValueError(f"unknown harmonic basis {self.basis!r}; allowed: {', '.join(BASES)}")


@dataclass(frozen=True)
class Shaper:
    """An input shaper: impulses ``amplitudes`` at ``times`` (sum of amplitudes = 1)."""

    name: str
    amplitudes: tuple[float, ...]
    times: tuple[float, ...]

    @property
    def duration(self) -> float:
        return max(self.times)


@dataclass(frozen=True)
class Reference:
    """``p(t) = sum_i a_i p_A(t - t_i) + sum harmonics``: the whole parameter trajectory."""

    quintic: Quintic
    harmonics: tuple[Harmonic, ...] = ()
    shaper: Shaper | None = None

    @property
    def duration(self) -> float:
        return self.quintic.duration + (self.shaper.duration if self.shaper else 0.0)

    def arbitrary(self, t: np.ndarray, cache: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = ("arbitrary", self.quintic, self.shaper)
        if cache is not None and key in cache:
            return cache[key]
        t = np.asarray(t, float)
        if self.shaper is None:
            res = self.quintic.eval(t)
        else:
            out = [np.zeros_like(t) for _ in range(3)]
            for a, ti in zip(self.shaper.amplitudes, self.shaper.times):
                for o, v in zip(out, self.quintic.eval(t - ti)):
                    o += a * v
            res = tuple(out)
        if cache is not None:
            cache[key] = res
        return res

    def invariant(self, t: np.ndarray, cache: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        out = [np.zeros_like(t) for _ in range(3)]
        for h in self.harmonics:
            for o, v in zip(out, h.eval(t, cache)):
                o += v
        return tuple(out)

    def eval(self, t: np.ndarray, cache: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, pdot, pddot)`` at ``t``.  ``cache``: a dict the caller keeps for this one ``t`` while it
        evaluates many references there (the quintic part and each harmonic's shape are then computed
        once); the result is the same to the bit (tests/test_trajectory.py)."""
        a = self.arbitrary(t, cache)
        d = self.invariant(t, cache)
        return a[0] + d[0], a[1] + d[1], a[2] + d[2]

    def with_amplitudes(self, flat: np.ndarray) -> "Reference":
        """Same harmonics with new amplitudes (flattened in harmonic order)."""
        hs, k = [], 0
        for h in self.harmonics:
            n = len(h.amplitudes)
            hs.append(Harmonic(h.k, h.f_n, tuple(float(a) for a in flat[k : k + n]), h.phase, h.basis))
            k += n
        return Reference(self.quintic, tuple(hs), self.shaper)

    def amplitude_vector(self) -> np.ndarray:
        return np.array([a for h in self.harmonics for a in h.amplitudes], float)

    @property
    def on_plain_quintic(self) -> bool:
        """w_A is the paper's quintic over the whole move (no shaper, degree 5): the family whose every
        amplitude zero is computed torque."""
        return self.shaper is None and self.quintic.degree == 5


def periods_in_move(k: float, f_n: float, duration: float) -> int:
    """Number of full periods of ``k f_N`` in the move; raises if they do not fit exactly."""
    n = duration * k * f_n
    if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
        raise ValueError(
            f"harmonic k={k}: {n:.6g} periods of {k * f_n:.6g} Hz in a {duration:.6g} s move; "
            "the periods must fit the move exactly (choose k * move periods integral)"
        )
    return int(round(n))


def shaper_zv(f_hz: float, zeta: float) -> Shaper:
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    Td = 1.0 / f_hz
    return Shaper("zv", (1 / (1 + K), K / (1 + K)), (0.0, Td / 2))


def shaper_zvd(f_hz: float, zeta: float) -> Shaper:
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    Td = 1.0 / f_hz
    s = (1 + K) ** 2
    return Shaper("zvd", (1 / s, 2 * K / s, K**2 / s), (0.0, Td / 2, Td))


def shaper_ei(f_hz: float, zeta: float, vtol: float = 0.05) -> Shaper:
    """Extra-insensitive shaper (Singhose), with the damped correction of its amplitudes."""
    Td = 1.0 / f_hz
    a1 = 0.24968 + 0.24961 * vtol + 0.80008 * zeta + 1.23328 * vtol * zeta + 0.49599 * zeta**2 + 3.60470 * vtol * zeta**2
    a3 = 0.25149 + 0.21474 * vtol - 0.83249 * zeta + 1.41498 * vtol * zeta + 0.85181 * zeta**2 - 4.90094 * vtol * zeta**2
    a2 = 1 - a1 - a3
    t2 = (0.49990 + 0.46159 * vtol * zeta + 4.26169 * vtol * zeta**2 + 1.75601 * vtol * zeta**3 + 8.57843 * vtol**2 * zeta - 108.644 * vtol**2 * zeta**2 + 336.989 * vtol**2 * zeta**3) * Td
    return Shaper("ei", (a1, a2, a3), (0.0, t2, Td))


def base_shaper(name: str, f_hz: float, zeta: float) -> Shaper | None:
    """The shaper of ``[harmonics] base`` ``name`` at ``f_hz`` (None for the plain quintic)."""
    if name == "quintic":
        return None
    try:
        return {"zv": shaper_zv, "zvd": shaper_zvd, "ei": shaper_ei}[name](f_hz, zeta)
    except KeyError:
        raise ValueError(f"unknown base {name!r}; allowed: {', '.join(BASE_SHAPES)}") from None
