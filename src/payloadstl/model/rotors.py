"""Rotor physics: first-order lag of rotor speed, thrust and moments ("+" layout).

The RotorS model: rotor speed follows its command with the time constants of
:class:`~payloadstl.params.RotorParams` (faster up than down), thrust is ``k_f w^2`` and
the yaw moment ``k_m k_f w^2``. The autopilot that commands the rotors is
:mod:`payloadstl.control.uav_attitude`. Hot paths use scalar Python on plain lists.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from payloadstl.params import RotorParams, UAVParams


def speed_wrench(
    ws: Sequence[float], kf: float, arm: float, km: float, eff: Sequence[float] = (1.0, 1.0, 1.0, 1.0)
) -> tuple[float, float, float, float]:
    """(thrust N, tau_x, tau_y, tau_z N m, UAV body) of rotor speeds ``ws`` (rad/s, 4), "+" layout.

    Thrust ``eff_j k_f w^2`` per rotor (``eff`` < 1: a rotor that lost thrust); the physics
    step of both simulators uses this.
    """
    f0 = eff[0] * (kf * ws[0] * ws[0])
    f1 = eff[1] * (kf * ws[1] * ws[1])
    f2 = eff[2] * (kf * ws[2] * ws[2])
    f3 = eff[3] * (kf * ws[3] * ws[3])
    return f0 + f1 + f2 + f3, arm * (f1 - f3), arm * (f2 - f0), km * (f0 - f1 + f2 - f3)


def unmix(rotor: RotorParams, f: Sequence[float]) -> tuple[float, float, float, float]:
    """(thrust N, tau_x, tau_y, tau_z N m) of rotor thrusts ``f`` (4,), "+" layout."""
    f0, f1, f2, f3 = f
    arm, km = rotor.arm_length, rotor.moment_constant
    return (f0 + f1 + f2 + f3, arm * (f1 - f3), arm * (f2 - f0), km * (f0 - f1 + f2 - f3))


class RotorBank:
    """Rotor speeds of N UAVs x 4 rotors with the asymmetric first-order lag of RotorS.

    Parameters
    ----------
    uavs : sequence of UAVParams
    lag : bool
        False makes rotors reach the commanded speed at once (for cross-checks).
    """

    def __init__(self, uavs: Sequence[UAVParams], lag: bool = True) -> None:
        self.uavs = tuple(uavs)
        self.lag = lag
        self.speeds = [[0.0] * 4 for _ in self.uavs]
        #: thrust fraction of each rotor (N, 4): 1 healthy, < 1 after a rotor fault
        self.efficiency = [[1.0] * 4 for _ in self.uavs]
        self._decay_table: list[tuple[float, float, float, float]] = []
        self._dt = -1.0

    def set_thrusts(self, thrusts: Sequence[Sequence[float]]) -> None:
        """Set rotor speeds so that rotor thrusts equal ``thrusts`` (N, 4) now."""
        for k, (uav, fs) in enumerate(zip(self.uavs, thrusts, strict=True)):
            kf = uav.rotor.thrust_constant
            self.speeds[k] = [math.sqrt(max(0.0, f) / kf) for f in fs]

    def thrusts(self) -> list[list[float]]:
        """Current rotor thrusts, N, (N, 4)."""
        return [
            [e * (u.rotor.thrust_constant * w * w) for w, e in zip(ws, es, strict=True)]
            for u, ws, es in zip(self.uavs, self.speeds, self.efficiency, strict=True)
        ]

    def apply_fault(self, t: float, fault: tuple[float, float, int, int] | None) -> None:
        """Set the faulty rotor's thrust fraction once ``t`` (s) reaches the fault time.

        ``fault`` is (fraction left, time s, UAV index, rotor index), 0-based indices.
        """
        if fault is not None and t >= fault[1] - 1e-12:
            self.efficiency[fault[2]][fault[3]] = fault[0]

    def factors(self, dt: float) -> list[tuple[float, float, float, float]]:
        """Per UAV ``(k_f, w_max, up, down)``: lag gains ``1 - exp(-dt / tau)`` for a step dt."""
        out = []
        for uav in self.uavs:
            rotor = uav.rotor
            up = 1.0 - math.exp(-dt / rotor.time_constant_up) if self.lag else 1.0
            down = 1.0 - math.exp(-dt / rotor.time_constant_down) if self.lag else 1.0
            out.append((rotor.thrust_constant, rotor.max_rotor_speed, up, down))
        return out

    def lag_table(self, dt: float) -> list[tuple[float, float, float, float]]:
        """:meth:`factors` for ``dt``, cached."""
        if self._dt != dt:
            self._decay_table = self.factors(dt)
            self._dt = dt
        return self._decay_table

    def step(self, commands: Sequence[Sequence[float]], dt: float) -> None:
        """Advance rotor speeds by ``dt`` (s) toward the speeds giving thrust ``commands`` (N)."""
        for ws, fs, (kf, wmax, up, down) in zip(self.speeds, commands, self.lag_table(dt), strict=True):
            advance_rotors(ws, fs, kf, wmax, up, down)


def advance_rotors(
    ws: list[float], fs: Sequence[float], kf: float, wmax: float, up: float, down: float
) -> None:
    """In place: rotor speeds ``ws`` (rad/s, 4) one lag step toward thrust commands ``fs`` (N)."""
    for j in range(4):
        f = fs[j]
        target = math.sqrt(f / kf) if f > 0.0 else 0.0
        if target > wmax:
            target = wmax
        w = ws[j]
        ws[j] = w + (target - w) * (up if target > w else down)
