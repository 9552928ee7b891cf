"""Failing well past the UAVs' limits: the authority margin and the degradation ladder.

Every control step the force QP reports which limits bind (``at_cone``, ``at_thrust``: UAVs
on their tilt cone or at a thrust bound) and whether recovery flies (the mission's barrier
negative for 0.5 s). :class:`Supervisor` turns that into the **margin**: the share of UAVs
*not* at a bound (1: every UAV has authority left, 0: every UAV is at its cone or thrust
bound), and watches it:

1. the mission flies while it can (the QP's slacks and the trust region give way first,
   the safety rows never);
2. b negative: recovery holds the payload back toward the target (the shipped behaviour);
3. recovery *and* the UAVs saturated (margin at most ``saturated_margin``) for
   ``window`` s (at least ``share`` of the steps in it): the mission cannot be held; the
   payload is **set down** (``MissionController.set_down``): the mission row dropped, the
   disturbance no longer fought horizontally (the payload drifts with the wind, braked
   beyond 2.5 m/s, so that its airspeed and the moment the UAVs could not hold fall), a
   descent to ``set_down_height`` above the ground, the safety rows kept; the flight ends
   once it is there (``FlightStatus.SET_DOWN``, with the event, the reason and the time).

Measured on the guarantee profile with the mean wind in narrow bands (docs/controller.md,
"Beyond the envelope").
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class SupervisorSettings:
    """When to give the mission up and set the payload down (s, share, m, m/s)."""

    enabled: bool = True
    window: float = 3.0  #: s of recent steps the saturation is judged over
    share: float = 0.9  #: share of those steps saturated and in recovery that starts the set-down
    saturated_margin: float = 0.5  #: a step is saturated when at most this share of UAVs has authority left
    set_down_height: float = 0.1  #: m above the ground the descent aims at
    landed_speed: float = 0.6  #: m/s of vertical speed below which the payload counts as set down
    landed_within: float = 0.3  #: m above the set-down height that counts as down


@dataclass(frozen=True)
class Event:
    """A supervisor event: when (s), what, why."""

    t: float
    what: str
    reason: str


class Supervisor:
    """Watches the margin of each step (module docstring); :meth:`update` says when to set down."""

    def __init__(self, settings: SupervisorSettings, n_uavs: int, rate_hz: float) -> None:
        self.settings = settings
        self.n = n_uavs
        self._recent: deque[bool] = deque(maxlen=max(1, round(settings.window * rate_hz)))
        self.least_margin = 1.0
        self.least_margin_t = 0.0
        self.events: list[Event] = []
        self.setting_down = False

    def margin(self, at_cone: int, at_thrust: int) -> float:
        """Share of UAVs with authority left (not on their tilt cone nor at a thrust bound)."""
        bound = min(self.n, max(at_cone, 0) + max(at_thrust, 0))
        return 1.0 - bound / self.n

    def update(self, t: float, at_cone: int, at_thrust: int, recovery: bool) -> bool:
        """Record one step; True once when the set-down starts."""
        m = self.margin(at_cone, at_thrust)
        if m < self.least_margin:
            self.least_margin, self.least_margin_t = m, t
        s = self.settings
        self._recent.append(recovery and m <= s.saturated_margin)
        if not s.enabled or self.setting_down or len(self._recent) < (self._recent.maxlen or 1):
            return False
        if sum(self._recent) >= s.share * len(self._recent):
            self.setting_down = True
            self.events.append(Event(t, "set-down", (
                f"the UAVs saturated (at most {s.saturated_margin:.0%} with authority left) and the "
                f"mission's barrier negative for {s.window:g} s: the mission cannot be held; "
                "setting the payload down")))  # fmt: skip
            return True
        return False

    def landed(self, z: float, ground: float, vz: float) -> bool:
        """The payload is down: within ``landed_within`` of the set-down height, sinking or resting
        slower than ``landed_speed`` (it may still drift with the wind: it touches down moving)."""
        s = self.settings
        low = z <= ground + s.set_down_height + s.landed_within
        return self.setting_down and low and abs(vz) <= s.landed_speed


__all__ = ["Event", "Supervisor", "SupervisorSettings"]
