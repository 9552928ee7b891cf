"""The flight's side of re-choosing a plan (docs/planner.md, "Re-choosing in flight").

:class:`InFlightChooser` holds the planner's candidates for one flight. Every control step
it records the estimate; every :data:`CHECK_PERIOD` it asks whether the plan flown is still
possible (:func:`payloadstl.plan.rechoose.hopeless`). When it is not, it plans the spec
again from the current state and time (``plan_spec(..., t_start=t)``: the spec's own
windows, so a later entry time or another branch), takes the first candidate, best first,
whose remainder (:func:`payloadstl.plan.rechoose.remaining`) is still possible and
compiles from the current state, and hands its barrier to the flight.
At most :data:`MAX_SWITCHES` switches a flight; a plan with no possible alternative is
flown on (the flight ends violated, honestly), with one event saying so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.synthesis import CompiledBarrier
from payloadstl.control.degrade import Event
from payloadstl.errors import PayloadSTLError
from payloadstl.plan.fragment import Fragment, analyse
from payloadstl.plan.planner import Candidate, MissionPlan, plan_spec
from payloadstl.plan.rechoose import History, hopeless, remaining
from payloadstl.stl.syntax import Formula

#: How often the plan flown is judged, s.
CHECK_PERIOD = 0.1
#: Switches at most per flight.
MAX_SWITCHES = 3

#: ``compile(fragment, start, t)``: the barrier of ``fragment`` flown from ``start`` (world m) at ``t`` (s).
Compile = Callable[[Fragment, np.ndarray, float], CompiledBarrier]


@dataclass(frozen=True)
class Switch:
    """A re-choice: at ``t`` (s) from the ``old``-th plan flown to the ``new``-th (0: the
    planner's choice before the flight), why, the barrier compiled for what was left of the
    new candidate, and the candidate."""

    t: float
    old: int
    new: int
    reason: str
    compiled: CompiledBarrier
    candidate: Candidate


class InFlightChooser:
    """Watches the plan flown and finds another when it can no longer be met (module docstring).

    Parameters
    ----------
    plan : MissionPlan
        The planner's candidates; ``plan.chosen`` the one flown from the start.
    spec : Formula
        The mission's spec (what is planned again).
    horizon : float
        The mission's duration, s.
    compile : Compile
    speed, accel : float
        The most the airframe can do (m/s, m/s^2): the time bound of ``hopeless``.
    """

    def __init__(
        self, plan: MissionPlan, spec: Formula, horizon: float, compile: Compile, speed: float, accel: float
    ) -> None:
        self.plan = plan
        self.spec = spec
        self.horizon = float(horizon)
        self._compile = compile
        self.speed, self.accel = float(speed), float(accel)
        self.history = History()
        self.flown: list[Candidate] = [plan.candidates[plan.chosen]]
        self.fragment: Fragment | None
        try:
            self.fragment = analyse(self.flown[0].formula)
        except PayloadSTLError:
            self.fragment = None
        self.switches: list[Switch] = []
        self.events: list[Event] = []
        self._next = 0.0
        self._stuck = False

    def step(self, t: float, p: np.ndarray, v: np.ndarray) -> Switch | None:
        """Record the estimate at ``t`` (s): position ``p``, velocity ``v`` (world m, m/s); a
        :class:`Switch` when the plan flown is hopeless and another is not."""
        self.history.add(t, p)
        if t + 1e-9 < self._next or self._stuck or self.fragment is None:
            return None
        self._next = t + CHECK_PERIOD
        why = hopeless(self.fragment, t, p, v, self.history, self.speed, self.accel)
        if why is None:
            return None
        if len(self.switches) >= MAX_SWITCHES:
            self._give_up(t, why, f"{MAX_SWITCHES} switches already")
            return None
        try:  # the spec planned again from here and now (its windows, not the narrowed ones)
            again = plan_spec(self.spec, p, self.horizon, t_start=t)
        except Exception as exc:  # in flight: any failure keeps the plan flown, and is said
            self._give_up(t, why, f"planning again: {str(exc).splitlines()[0][:160]}")
            return None
        flown = {str(c.formula) for c in self.flown}
        refusals = []
        for k, cand in enumerate(again.candidates):
            if str(cand.formula) in flown:
                continue
            try:
                frag = analyse(cand.formula)
            except PayloadSTLError as exc:
                refusals.append(f"#{k + 1}: {exc}")
                continue
            left = remaining(frag, t, self.history)
            if isinstance(left, str):
                refusals.append(f"#{k + 1}: {left}")
                continue
            other = hopeless(left, t, p, v, self.history, self.speed, self.accel)
            if other is not None:
                refusals.append(f"#{k + 1}: {other}")
                continue
            try:
                compiled = self._compile(left, p, t)
            except Exception as exc:  # in flight: a failed compile is a refusal, never a crash
                refusals.append(f"#{k + 1}: {str(exc).splitlines()[0][:160]}")
                continue
            what = next((c for c in cand.choices if c.startswith("branch ")), str(cand.formula)[:160])
            sw = Switch(t, len(self.flown) - 1, len(self.flown), why, compiled, cand)
            self.switches.append(sw)
            self.flown.append(cand)
            self.events.append(Event(t, f"re-planned from t = {t:.2f} s: {what}", why))
            self.fragment = left
            return sw
        self._give_up(t, why, "; ".join(refusals[:3]) or "no other candidate")
        return None

    def _give_up(self, t: float, why: str, others: str) -> None:
        self._stuck = True
        self.events.append(Event(t, "the plan flown can no longer be met", f"{why}; no other: {others}"))

    def record(self) -> MissionPlan:
        """The plan as flown: the planner's candidates, then each one flown after a switch (the
        last is the chosen one), the candidates left in flight with why (``rejected``)."""
        if not self.switches:
            return self.plan
        gone = tuple(f"left at t = {w.t:.2f} s: {w.reason}" for w in self.switches)
        cands = self.plan.candidates + tuple(self.flown[1:])
        return MissionPlan(self.plan.spec, cands, self.plan.planned, self.plan.seconds, len(cands) - 1,
                           self.plan.rejected + gone)  # fmt: skip


__all__ = ["CHECK_PERIOD", "MAX_SWITCHES", "InFlightChooser", "Switch"]
