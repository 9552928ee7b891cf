"""Dryden turbulence, MIL-F-8785C low-altitude form, exactly discretised.

The standard gives, for an altitude ``h`` (ft) between 10 and 1000 ft and the wind speed
``W20`` at 20 ft, the turbulence intensities and scale lengths

    sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4,
    L_w = h,             L_u = L_v = h / (0.177 + 0.000823 h)^1.2,

and the one-sided power spectra (temporal frequency omega, rad/s, airspeed V)

    Phi_u(omega) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2),
    Phi_v(omega) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v omega / V)^2) / (1 + (L_v omega / V)^2)^2,

with ``w`` like ``v``. ``u`` lies along the mean wind (the longitudinal gust), ``v``
across it in the horizontal plane and ``w`` vertical: with the frozen-field hypothesis a
hovering vehicle sees the field convected past it by the mean wind, so ``V`` is the mean
wind speed, floored at :data:`MIN_AIRSPEED` (the spectra are singular at V = 0).

The three shaping filters are one 5-state linear system ``x' = A x + B w`` driven by white
noise of intensity pi per channel (so that the output variances are the sigmas squared),
discretised exactly (Van Loan) for whatever step it is advanced by: ``x+ = Ad x + e``,
``e ~ N(0, Qd)``. The state starts from its stationary distribution, so a flight meets
turbulence from t = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

FT = 0.3048  # m per ft
MIN_AIRSPEED = 1.0  # m/s, floor of the convection speed V
H_MIN, H_MAX = 10.0 * FT, 1000.0 * FT  # the low-altitude model's range, m


@dataclass(frozen=True)
class DrydenScales:
    """Intensities (m/s) and scale lengths (m) of the longitudinal, lateral, vertical gusts."""

    sigma: tuple[float, float, float]
    length: tuple[float, float, float]

    @classmethod
    def low_altitude(cls, w20: float, altitude: float) -> DrydenScales:
        """MIL-F-8785C low altitude: ``w20`` (m/s) wind at 20 ft, ``altitude`` (m), clamped to 10-1000 ft."""
        h = min(max(altitude, H_MIN), H_MAX) / FT
        k = 0.177 + 0.000823 * h
        sw = 0.1 * w20
        suv = sw / k**0.4
        luv = h / k**1.2 * FT
        return cls((suv, suv, sw), (luv, luv, h * FT))


def _first_order(sigma: float, length: float, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tau = length / v
    gain = sigma * math.sqrt(2.0 * length / (math.pi * v))
    return np.array([[-1.0 / tau]]), np.array([[1.0]]), np.array([[gain / tau]])


def _second_order(sigma: float, length: float, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tau = length / v
    gain = sigma * math.sqrt(length / (math.pi * v))
    # K (1 + sqrt3 tau s) / (1 + tau s)^2 in controllable canonical form
    a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[gain / tau**2, gain * math.sqrt(3.0) / tau]])
    return a, b, c


def spectrum(scales: DrydenScales, airspeed: float, omega: np.ndarray) -> np.ndarray:
    """The one-sided Dryden spectra (m^2/s^2 per rad/s), shape (3, len(omega)): u, v, w."""
    v = max(airspeed, MIN_AIRSPEED)
    out = np.empty((3, len(omega)))
    for axis, (s, ln) in enumerate(zip(scales.sigma, scales.length, strict=True)):
        x = (ln * omega / v) ** 2
        if axis == 0:
            out[axis] = s * s * 2.0 * ln / (math.pi * v) / (1.0 + x)
        else:
            out[axis] = s * s * ln / (math.pi * v) * (1.0 + 3.0 * x) / (1.0 + x) ** 2
    return out


class DrydenTurbulence:
    """Seeded Dryden gusts in the world frame; :meth:`step` advances by any ``dt``.

    Parameters
    ----------
    scales : DrydenScales
    airspeed : float
        Convection speed V of the frozen field (m/s), floored at :data:`MIN_AIRSPEED`.
    heading : float
        Direction of the mean wind (rad, from +x toward +y): the longitudinal axis.
    """

    def __init__(self, scales: DrydenScales, airspeed: float, heading: float) -> None:
        v = max(float(airspeed), MIN_AIRSPEED)
        self.scales = scales
        self.airspeed = v
        blocks = [
            _first_order(scales.sigma[0], scales.length[0], v),
            _second_order(scales.sigma[1], scales.length[1], v),
            _second_order(scales.sigma[2], scales.length[2], v),
        ]
        self.a = scipy.linalg.block_diag(*(blk[0] for blk in blocks))
        self.b = scipy.linalg.block_diag(*(blk[1] for blk in blocks))
        self.c = scipy.linalg.block_diag(*(blk[2] for blk in blocks))  # (3, 5)
        self.q = math.pi * (self.b @ self.b.T)  # white-noise intensity pi per channel
        self.stationary = scipy.linalg.solve_continuous_lyapunov(self.a, -self.q)
        self._chol_p = _factor(self.stationary)
        self._discrete: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        ch, sh = math.cos(heading), math.sin(heading)
        self.to_world = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
        self.x = np.zeros(self.a.shape[0])
        self.rng = np.random.default_rng(0)

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Qd) of the exact discretisation over ``dt`` s (Van Loan)."""
        n = self.a.shape[0]
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = -self.a
        m[:n, n:] = self.q
        m[n:, n:] = self.a.T
        e = scipy.linalg.expm(m * dt)
        ad = e[n:, n:].T
        qd = ad @ e[:n, n:]
        return ad, 0.5 * (qd + qd.T)

    def variances(self) -> np.ndarray:
        """Stationary variances of (u, v, w), m^2/s^2 (the sigmas squared, by construction)."""
        return np.diag(self.c @ self.stationary @ self.c.T)

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw the state from its stationary distribution; return the gust (world, m/s)."""
        self.rng = rng
        self.x = self._chol_p @ rng.standard_normal(self.x.shape[0])
        return self.gust()

    def step(self, dt: float) -> np.ndarray:
        """Advance ``dt`` s; return the gust (world, m/s)."""
        pair = self._discrete.get(dt)
        if pair is None:
            ad, qd = self.discrete(dt)
            pair = self._discrete[dt] = (ad, _factor(qd))
        self.x = pair[0] @ self.x + pair[1] @ self.rng.standard_normal(self.x.shape[0])
        return self.gust()

    def gust(self) -> np.ndarray:
        """The current gust, world frame, m/s."""
        return self.to_world @ (self.c @ self.x)


def _factor(cov: np.ndarray) -> np.ndarray:
    """A square root L with L L^T = cov for a symmetric positive semi-definite cov."""
    w, v = np.linalg.eigh(cov)
    return v * np.sqrt(np.clip(w, 0.0, None))
