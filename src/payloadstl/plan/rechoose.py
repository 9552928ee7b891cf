"""Re-choosing in flight: is the chosen plan still possible, and what is left of another.

The planner chooses among candidates (DNF terms, entry times, visit orders) before the
flight, by an estimate. A gust, a fault or a recovery can make the chosen one late while
another candidate is still possible (an either/or whose other branch has a longer window).
:class:`Rechooser` watches the flight from the controller's side (the estimate, every
control step) and says so; the flight then compiles what is left of the other candidate
from the current state and flies it (``flight.fly``, docs/planner.md "Re-choosing").

Everything here is on the fragment (literals and windows), not on the barrier:

- :func:`hopeless`: a requirement of the plan flown can no longer be met. A reach window
  closed unmet, a hold window open while its literal is broken (by more than
  :data:`HOLD_TOLERANCE`, the estimate's error), or a reach whose window
  closes before the payload could get there at the most the airframe can do (the remaining
  distance at ``speed`` and ``accel`` from its current velocity, never decelerating: a lower
  bound of the time, so the verdict is conservative: a plan is called hopeless only when
  no flight could meet it).
- :func:`remaining`: what is left of a candidate at time ``t`` given the trajectory so far:
  windows already met are dropped, windows that closed unmet or holds broken so far make it
  impossible (the reason), open windows are cut to start at ``t``.

Both judge the past on the estimate's samples (what the controller knows); the flight's
verdict stays the spec's robustness on the true trace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from payloadstl.plan.fragment import Fragment, Literal, OutsideBall, OutsideBox, Requirement, Window

#: How far back the history is kept, in samples (a 50 Hz flight of 2 hours).
MAX_SAMPLES = 360_000
#: A hold counts as broken on the estimate only beyond this, m (the estimate's error: a noisy
#: estimate a few cm outside a stop it holds is not a reason to give the plan up).
HOLD_TOLERANCE = 0.05


def least_time(d: float, v0: float, speed: float, accel: float) -> float:
    """Least time (s) to cover ``d`` m starting at ``v0`` m/s along the way (negative: away),
    accelerating at ``accel`` m/s^2 up to ``speed`` m/s (or keeping ``v0`` if faster), arriving
    at any speed: a lower bound of a real flight's time."""
    if d <= 0.0:
        return 0.0
    if v0 >= speed:  # already faster than the cap: it may keep its speed
        return d / v0
    t = 0.0
    if v0 < 0.0:  # stop first: that costs time and distance
        t, d, v0 = -v0 / accel, d + v0 * v0 / (2.0 * accel), 0.0
    d_acc = (speed * speed - v0 * v0) / (2.0 * accel)
    if d <= d_acc:
        return t + (-v0 + math.sqrt(v0 * v0 + 2.0 * accel * d)) / accel
    return t + (speed - v0) / accel + (d - d_acc) / speed


def _distance(lit: Literal, p: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance (m) from ``p`` to the literal's set and the unit direction toward it."""
    gap = max(0.0, -lit.value(p))
    center = getattr(lit, "center", None)
    if center is not None and not isinstance(lit, OutsideBall | OutsideBox):
        d = np.asarray(center, dtype=float) - p
    else:
        d = -np.asarray(getattr(lit, "normal", (0.0, 0.0, 1.0)), dtype=float)
    n = float(np.linalg.norm(d))
    return gap, (d / n if n > 0 else d)


@dataclass
class History:
    """The estimate's samples so far: times (s) and positions (world m), with what has been
    found of each (literal, window) kept, so that each sample is judged once per question."""

    t: list[float] = field(default_factory=list)
    p: list[np.ndarray] = field(default_factory=list)
    _seen: dict[tuple[str, Literal, float, float], tuple[int, bool]] = field(default_factory=dict)

    def add(self, t: float, p: np.ndarray) -> None:
        if len(self.t) < MAX_SAMPLES:
            self.t.append(float(t))
            self.p.append(np.array(p, dtype=float))

    def _scan(self, kind: str, lit: Literal, a: float, b: float) -> bool:
        """``met``: some sample in ``[a, b]`` has the literal; ``held``: every one has it."""
        key = (kind, lit, a, b)
        start, found = self._seen.get(key, (0, kind == "held"))
        end = len(self.t)
        if found is (kind == "met"):  # decided for good (met once, or broken once)
            return found
        for i in range(start, end):
            if a - 1e-9 <= self.t[i] <= b + 1e-9:
                ok = lit.value(self.p[i]) >= (0.0 if kind == "met" else -HOLD_TOLERANCE)
                if ok if kind == "met" else not ok:
                    found = ok
                    end = i + 1
                    break
        self._seen[key] = (end, found)
        return found

    def met(self, lit: Literal, a: float, b: float) -> bool:
        return self._scan("met", lit, a, b)

    def held(self, lit: Literal, a: float, b: float) -> bool:
        return self._scan("held", lit, a, b)


def _met(h: History, lit: Literal, a: float, b: float) -> bool:
    return h.met(lit, a, b)


def _held(h: History, lit: Literal, a: float, b: float) -> bool:
    return h.held(lit, a, b)


def hopeless(
    fragment: Fragment, t: float, p: np.ndarray, v: np.ndarray, history: History, speed: float, accel: float
) -> str | None:
    """Why the plan ``fragment`` can no longer be met at ``t`` (s) from position ``p`` and
    velocity ``v`` (world m, m/s), or None (module docstring)."""
    for q in fragment.requirements:
        lit = q.literal
        for a, b, src in q.reach:
            if a > t or _met(history, lit, a, b):
                continue
            if b < t:
                return f"'{src}': its window closed at t = {b:g} s without {lit.text}"
            gap, toward = _distance(lit, p)
            need = least_time(gap, float(v @ toward), speed, accel)
            if t + need > b + 1e-9:
                return (f"'{src}': {lit.text} is {gap:.1f} m away, at least {need:.1f} s at {speed:g} m/s "
                        f"and {accel:.2g} m/s^2, its window closes in {b - t:.1f} s")  # fmt: skip
        for a, b, src in q.hold:
            broken = lit.value(p) < -HOLD_TOLERANCE
            if a <= t <= b and broken and not isinstance(lit, OutsideBall | OutsideBox):
                return f"'{src}': {lit.text} is broken at t = {t:.2f} s inside its window"
    return None


def remaining(fragment: Fragment, t: float, history: History) -> Fragment | str:
    """What is left of ``fragment`` from ``t`` (s) on given the estimate so far, or why it can
    no longer be met (module docstring). Requirements whose every window is met are dropped."""
    out: list[Requirement] = []
    for q in fragment.requirements:
        lit = q.literal
        reach: list[Window] = []
        for a, b, src in q.reach:
            if a <= t and _met(history, lit, a, b):
                continue
            if b < t:
                return f"'{src}': its window closed at t = {b:g} s without {lit.text}"
            reach.append((max(a, t), b, src))
        hold: list[Window] = []
        for a, b, src in q.hold:
            if a < t and not _held(history, lit, a, b):
                return f"'{src}': {lit.text} was broken before t = {t:.2f} s"
            if b >= t:
                hold.append((max(a, t), b, src))
        if reach or hold:
            out.append(Requirement(lit, tuple(reach), tuple(hold), q.until_left_of))
    return Fragment(tuple(out))


__all__ = ["History", "hopeless", "least_time", "remaining"]
