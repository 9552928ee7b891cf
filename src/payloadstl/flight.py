"""One flight: ``fly(scenario) -> Flight``, the one place that wires a mission together.

Compile the spec (or the scenario's explicit terms) to a barrier, build the QP, the
allocation and the mission controller, build the backend from the registry, then run
the loop. At the controller rate (50 Hz, zero-order hold): take the estimate, evaluate
the barrier, solve the QP, allocate, command the UAV autopilots, step the backend.
Records one row per control step. A divergence (NaN, or the payload far outside the
mission) stops the run with its reason; the partial trace is kept.
"""

from __future__ import annotations

import enum
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from payloadstl.barriers.explicit import explicit_barrier
from payloadstl.barriers.synthesis import CompiledBarrier, SynthesisOptions, TermPlan, compile_spec
from payloadstl.columns import ESTIMATE_COLUMNS, TRACE_COLUMNS, row_of
from payloadstl.control.acceleration import AccelerationController
from payloadstl.control.allocation import make_allocation
from payloadstl.control.command import UAVCommand
from payloadstl.control.degrade import Event, Supervisor, SupervisorSettings
from payloadstl.control.force_qp import ForceLimits, ForceQP, SafetyRow, capability
from payloadstl.control.hocbf_qp import HOCBFQP, HOCBFOptions, acceleration_limit
from payloadstl.control.mission import ControlRecord, MissionController
from payloadstl.control.nominal import NominalOptions
from payloadstl.control.settings import (
    ENVELOPE_MARGIN,
    GROUND_CLEARANCE,
    MARGIN_SHARE,
    SAFETY_MARGIN,
    TILT_SHARE,
    TRUST_FLOOR,
)
from payloadstl.errors import PayloadSTLError, ScenarioError
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.plan.fragment import (
    Ball,
    Fragment,
    FragmentError,
    HalfSpace,
    InsideUnion,
    Literal,
    OutsideBall,
    OutsideBox,
    analyse,
    resolve_end,
)
from payloadstl.plan.planner import Candidate
from payloadstl.replanning import InFlightChooser
from payloadstl.scenario import Scenario
from payloadstl.sim.backend import Backend, BackendSetup, make_backend
from payloadstl.sim.options import SceneObject
from payloadstl.stl import Trace
from payloadstl.stl.online import OnlineMonitor, OnlineValue

Progress = Callable[[float, float], None]


class FlightError(PayloadSTLError):
    """A flight that ended before its first control step (nothing to record)."""


class FlightStatus(enum.Enum):
    """How a flight ended."""

    COMPLETED = "completed"  #: flew the whole duration
    DIVERGED = "diverged"  #: stopped: the state left the mission region or is not finite
    STOPPED = "stopped"  #: stopped by the user (Ctrl-C, SIGTERM)
    ERROR = "error"  #: stopped by a simulator error
    DECIDED = "decided"  #: stopped once the verdict was certain (``stop_decided``)
    SET_DOWN = "set-down"  #: the mission could not be held: the payload was set down (control/degrade.py)


@dataclass(frozen=True, eq=False)
class Flight:
    """A finished (or stopped) flight.

    Attributes
    ----------
    scenario : Scenario
    backend : str
        Name of the backend that flew it.
    trace : Trace
        One row per control step (true state; columns :data:`TRACE_COLUMNS`, per-UAV
        thrusts, then the estimate with sensors).
    status : FlightStatus
    reason : str
        One line: why it ended.
    wall_s : float
        Wall time of the loop, s.
    accel_limit : float
        Box on each component of v, m/s^2.
    compiled : CompiledBarrier
        The mission barrier and, when synthesised, how each term was planned.
    hocbf : HOCBFOptions
        The constraint settings flown (margin made relative to the mission).
    """

    scenario: Scenario
    backend: str
    trace: Trace
    status: FlightStatus
    reason: str
    wall_s: float
    accel_limit: float
    compiled: CompiledBarrier
    hocbf: HOCBFOptions
    #: with ``stop_decided``: the online monitor's value when the flight stopped (or ended)
    online: OnlineValue | None = None
    #: the supervisor's events (a set-down: when and why; control/degrade.py)
    events: tuple[Event, ...] = ()
    #: the least authority margin (share of UAVs with authority left) and when (s)
    least_margin: float = 1.0
    least_margin_t: float = 0.0

    @property
    def completed(self) -> bool:
        """True when the whole duration was flown."""
        return self.status is FlightStatus.COMPLETED

    @property
    def message(self) -> str:
        return self.reason

    @property
    def plans(self) -> tuple[TermPlan, ...]:
        return self.compiled.plans


@dataclass(frozen=True)
class Limits:
    """When a flight stops as diverged (world frame, m; angles as cosines)."""

    max_distance: float
    floor_z: float
    walls: tuple[tuple[tuple[float, float, float], float, str], ...]  # (normal, offset + margin, text)
    min_cos_tilt: float
    min_cos_uav_tilt: float

    def violation(self, state: PayloadState, walls: bool = True) -> str | None:
        """Why ``state`` counts as diverged, or None; ``walls`` False: leaving the safe region
        does not end the flight (a set-down blown out of it lands there, its safety conjunct
        reported broken; a fall, a tilt, a runaway or a non-finite state still ends it)."""
        p = state.position
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(state.velocity))):
            return "the state is not finite"
        dist = math.sqrt(x * x + y * y + z * z)
        if dist > self.max_distance:
            return f"the payload is {dist:.1f} m from the origin (limit {self.max_distance:g} m)"
        if z < self.floor_z:
            return f"the payload fell below the ground (z = {z:.2f} m, limit {self.floor_z:g} m)"
        for (nx, ny, nz), bound, text in self.walls if walls else ():
            if nx * x + ny * y + nz * z > bound:
                return f"the payload left the safe region {text} by more than the margin"
        if float(state.rotation[2, 2]) < self.min_cos_tilt:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(state.rotation[2, 2])))))
            return f"the payload tilted {tilt:.0f} deg"
        uav_cos = float(np.min(state.uav_rotations[:, 2, 2]))
        if uav_cos < self.min_cos_uav_tilt:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, uav_cos))))
            return f"a UAV tilted {tilt:.0f} deg"
        return None


def limits_of(sc: Scenario) -> Limits:
    """The divergence limits of a scenario (``[run]``, defaults derived from the mission)."""
    run = sc.run
    points = [np.asarray(sc.initial.position, dtype=float)]
    reach = [0.0]
    walls = []
    if sc.fragment is not None:
        for ball in sc.fragment.waypoints():
            points.append(np.asarray(ball.center))
            reach.append(ball.radius)
        for h in sc.fragment.safe_halfspaces():
            walls.append((h.normal, h.offset + run.outside_safe_set, h.text))
    for term in sc.gamma.terms if sc.gamma.mode == "explicit" else ():
        points.append(np.asarray(term.center))
        reach.append(0.0)
    extent = max(float(np.linalg.norm(p)) + r for p, r in zip(points, reach, strict=True))
    distance = run.divergence_distance or extent + 50.0
    floor = min(0.0, float(sc.initial.position[2])) - run.below_ground
    return Limits(
        distance,
        floor,
        tuple(walls),
        math.cos(math.radians(run.max_tilt_deg)),
        math.cos(math.radians(run.max_uav_tilt_deg)),
    )


def flight_accel_limit(sc: Scenario) -> float:
    """The acceleration box of a scenario, m/s^2 (given, or derived from the rotor limits)."""
    params = sc.params
    if sc.controller.accel_limit:
        return sc.controller.accel_limit
    total_thrust = sum(u.max_thrust for u in params.uavs)
    return acceleration_limit(total_thrust, params.total_mass, params.gravity, sc.controller.authority)




def reach_accel_limits(sc: Scenario, accel_limit: float, level: float | None = None) -> tuple[float, float]:
    """``(funnel, tube)`` accelerations the synthesis plans with (m/s^2).

    The funnel's deadline check and the PD nominal use the level capability
    (:func:`reach_accel_limit`); a tube, whose planned acceleration the attitude reference
    tilts toward ahead of time (``controller.tilt_time > 0``), may use a share (``TILT_SHARE``) of what
    the tilted system gives sideways, ``g tan(max_lean)``, within the box. ``level`` is
    :func:`reach_accel_limit`, computed when not given.
    """
    level = reach_accel_limit(sc, accel_limit) if level is None else level
    c = sc.controller
    if not (c.force_qp and c.tilt_time > 0):
        return level, level
    tilted = TILT_SHARE * sc.params.gravity * math.tan(math.radians(c.max_lean))
    return level, min(accel_limit, max(level, tilted))


def reach_accel_limit(sc: Scenario, accel_limit: float) -> float:
    """The acceleration the synthesis and the nominal may plan with (m/s^2): the box, and with
    the force QP no more than the UAVs can give the level payload in any direction
    (:func:`capability`; on tall rods the sideways one is the smallest, by the torque of the
    forces' lever arm above the composite CoM)."""
    if not sc.controller.force_qp:
        return accel_limit
    params = sc.params
    share = params.total_mass * params.gravity / params.n_uavs
    cap = capability(PayloadModel(params), force_limits_of(sc, share))
    return min(accel_limit, cap.any_direction)




def nominal_of(sc: Scenario, reach: float) -> NominalOptions:
    """The nominal's settings, its pull capped at what the UAVs can give
    the level payload (``reach``, m/s^2) with the force QP: a payload pulled faster than it can
    brake overshoots its stop."""
    n = sc.controller.nominal_options()
    if sc.controller.force_qp:
        n = replace(n, max_accel=min(n.max_accel, reach))
    return n


def build_barrier(sc: Scenario, accel_limit: float, level: float | None = None) -> CompiledBarrier:
    """The mission barrier: synthesised from the spec, or the scenario's explicit terms.

    Deadlines are checked, and tubes timed, against :func:`reach_accel_limits` (``level``:
    :func:`reach_accel_limit`, computed when not given).
    """
    if sc.gamma.mode == "explicit":
        return CompiledBarrier(explicit_barrier(sc.gamma.terms), ())
    if sc.fragment is None:  # the planner's reason (the subformula it cannot plan)
        raise FragmentError(sc.plan_error or f"'{sc.formula}' is outside the barrier fragment")
    opts = synthesis_options(sc, accel_limit, level)
    return compile_spec(sc.fragment, np.asarray(sc.initial.position), sc.duration, opts)


def synthesis_options(sc: Scenario, accel_limit: float, level: float | None = None) -> SynthesisOptions:
    """The barrier compiler's settings of a scenario (:func:`build_barrier`)."""
    ground = ground_height(sc) if sc.controller.force_qp else None
    c = sc.controller
    relative = c.relative_margin and sc.gamma.mode == "synthesised" and c.alpha == "linear"
    return replace(
        sc.gamma.synthesis(*reach_accel_limits(sc, accel_limit, level), ground=ground, class_k=(c.k1, c.k2)),
        alpha=c.alpha, margin=c.margin, margin_share=MARGIN_SHARE if relative else None,
    )  # fmt: skip


def in_flight_chooser(sc: Scenario, accel_limit: float, level: float | None) -> InFlightChooser | None:
    """The re-chooser of a planned flight with candidates to choose from (``gamma.rechoose``),
    else None. It compiles what is left of a candidate with the flight's own settings."""
    plan = sc.plan
    if plan is None or len(plan.candidates) < 2 or not sc.gamma.rechoose or sc.gamma.mode != "synthesised":
        return None
    opts = synthesis_options(sc, accel_limit, level)

    def compile_left(fragment: Fragment, start: np.ndarray, t: float) -> CompiledBarrier:
        return compile_spec(fragment, np.asarray(start, dtype=float), sc.duration, opts)

    return InFlightChooser(plan, sc.formula, sc.duration, compile_left, opts.max_speed, accel_limit)


@dataclass(frozen=True)
class PlannedMission:
    """What ``payloadstl plan`` shows: the scenario flying its chosen plan, the barrier
    compiled for it, and the time planning and compiling took (s)."""

    scenario: Scenario
    compiled: CompiledBarrier
    seconds: float

    def to_json(self) -> dict[str, object]:
        plan = self.scenario.plan
        spec = {"spec": str(self.scenario.formula)}
        out: dict[str, object] = dict(plan.to_json()) if plan is not None else dict(spec)
        out["compile_seconds"] = self.seconds
        out["legs"] = [_leg_json(p) for p in self.compiled.plans]
        out["avoid"] = [p.literal.text for p in self.compiled.avoid]
        return out

    def lines(self) -> list[str]:
        plan = self.scenario.plan
        out = list(plan.lines()) if plan is not None else []
        out.append(f"compiled in {1e3 * self.seconds:.0f} ms: {len(self.compiled.plans)} term(s)")
        for p in self.compiled.plans:
            leg = _leg_json(p)
            need = f", needs {p.needed_accel:.2f} m/s^2" if p.needed_accel else ""
            out.append(f"  {leg['how']:<8} {leg['literal']}  on {p.t_on:.2f} s, reached by {p.t_star:.2f} s, "
                       f"held to {p.t_end:.2f} s{need}")  # fmt: skip
        for p in self.compiled.avoid:
            if isinstance(p.literal, InsideUnion):
                out.append(f"  inside   {p.literal.label}  (the face rows of the box the payload is in) "
                           f"until {p.t_end:.2f} s")  # fmt: skip
            else:
                out.append(f"  avoid    {p.literal.text}  (a safety row of its own) until {p.t_end:.2f} s")
        return out


def _leg_json(p: TermPlan) -> dict[str, object]:
    how = "tube" if p.tube is not None else ("funnel" if p.gamma0 != p.target else "hold")
    if isinstance(p.literal, OutsideBall | HalfSpace) and p.gamma0 == p.target:
        how = "keep"
    return {"literal": p.literal.text, "how": how, "t_on": p.t_on, "t_star": p.t_star, "t_end": p.t_end,
            "needed_accel": p.needed_accel}  # fmt: skip


def plan_mission(sc: Scenario) -> PlannedMission:
    """Plan and compile ``sc`` without flying it (``payloadstl plan``): the choices, the legs,
    the time each needs against its window."""
    t0 = time.perf_counter()
    accel = flight_accel_limit(sc)
    chosen, compiled = choose_plan(sc, accel, reach_accel_limit(sc, accel))
    return PlannedMission(chosen, compiled, time.perf_counter() - t0)


def choose_plan(
    sc: Scenario, accel_limit: float, level: float | None = None
) -> tuple[Scenario, CompiledBarrier]:
    """The planner's first candidate that compiles (its deadlines met, its legs planned):
    the scenario flying it and its barrier. The candidates come best first by the planner's
    estimate (:func:`payloadstl.plan.planner.plan_spec`); the refusal, when none compiles,
    is the best candidate's."""
    plan = sc.plan
    if sc.gamma.mode == "explicit" or plan is None or len(plan.candidates) == 1:
        return sc, build_barrier(sc, accel_limit, level)
    rejected: list[str] = []
    first: PayloadSTLError | None = None
    for k in range(len(plan.candidates)):
        trial = sc.with_plan(plan.with_choice(k, tuple(rejected)))
        try:
            compiled = build_barrier(trial, accel_limit, level)
            hocbf = controller_options(trial, compiled)
            if hocbf.alpha == "linear" and trial.gamma.mode == "synthesised":  # as fly checks it
                compiled.check_floor(hocbf.margin / (hocbf.k1 * hocbf.k2))
            return trial, compiled
        except PayloadSTLError as exc:
            first = first or exc
            rejected.append(f"#{k + 1}: {str(exc).splitlines()[0][:200]}")
    raise first if first is not None else FragmentError(f"'{sc.formula}': the planner found no candidate")




def controller_options(sc: Scenario, compiled: CompiledBarrier) -> HOCBFOptions:
    """The HOCBF settings flown: the scenario's, with the margin made relative to the mission.

    For synthesised Gamma and linear alpha, ``delta = min(margin, 0.2 k1 k2 b_peak)`` with
    ``b_peak`` the smallest value a waypoint term reaches at its centre (``r* - eps``): the
    equilibrium floor ``delta / (k1 k2)`` of the HOCBF is then at most a fifth of the
    tightest tolerance's barrier (R = 1 m: 0.2, the paper-tuned value; R = 0.3 m: 0.06).
    """
    opts = sc.controller.hocbf()
    peak = compiled.peak()
    c = sc.controller
    if c.relative_margin and sc.gamma.mode == "synthesised" and opts.alpha == "linear" and peak and peak > 0:
        opts = replace(opts, margin=min(c.margin, MARGIN_SHARE * c.k1 * c.k2 * peak))
    return opts




def ground_height(sc: Scenario) -> float:
    """The height (z, m) the payload's centre keeps above: ``min(0.3 m, start - 0.1 m, every
    stop's centre - r* - 0.1 m)``, so that a landing's touchdown is allowed (the stops of
    every candidate of the plan: a re-plan in flight may fly any)."""
    lows = [GROUND_CLEARANCE, float(sc.initial.position[2]) - 0.1]
    frac = sc.gamma.radius_fraction
    lows += [b.center[2] - frac * b.radius - 0.1 for b in mission_literals(sc) if isinstance(b, Ball)]
    return min(lows)


def mission_literals(sc: Scenario) -> list[Literal]:
    """The literals of the plan flown and of the planner's other candidates (a re-plan in
    flight may fly any of them: the implicit rows must leave room for all)."""
    own = [q.literal for q in sc.fragment.requirements] if sc.fragment is not None else []
    others = _candidate_literals(sc.plan.candidates) if sc.plan is not None else ()
    return list(dict.fromkeys([*own, *others]))


@functools.lru_cache(maxsize=16)
def _candidate_literals(candidates: tuple[Candidate, ...]) -> tuple[Literal, ...]:
    """Every candidate's literals, analysed once per plan (``choose_plan`` builds a barrier
    per candidate, each asking for them)."""
    out: dict[Literal, None] = {}
    for cand in candidates:
        try:
            out.update(dict.fromkeys(q.literal for q in analyse(cand.formula).requirements))
        except PayloadSTLError:
            continue
    return tuple(out)


def safety_rows(sc: Scenario, compiled: CompiledBarrier | None = None) -> tuple[SafetyRow, ...]:
    """The implicit half-spaces every flight keeps (docs/controller.md, "Implicit safety").

    The ground: the payload's centre above ``min(0.3 m, start - 0.1 m, every stop's
    centre - r* - 0.1 m)`` (so a landing's touchdown, a stop reaching below 0.3 m, is
    allowed); an envelope: an axis-aligned box 10 m beyond the start, every stop and
    obstacle and the spec's own walls.
    """
    start = np.asarray(sc.initial.position, dtype=float)
    points = [start]
    for lit in mission_literals(sc):
        if isinstance(lit, Ball | OutsideBall | OutsideBox | InsideUnion):  # stops, obstacles, boxes
            c = np.asarray(lit.center)
            points += [c - lit.radius, c + lit.radius]
    for term in sc.gamma.terms if sc.gamma.mode == "explicit" else ():
        points.append(np.asarray(term.center))
    pts = np.array(points)
    lo, hi = pts.min(axis=0) - ENVELOPE_MARGIN, pts.max(axis=0) + ENVELOPE_MARGIN
    for h in sc.fragment.safe_halfspaces() if sc.fragment is not None else ():
        n = np.asarray(h.normal)
        axis = int(np.argmax(np.abs(n)))
        if abs(n[axis]) > 1 - 1e-9:  # an axis-aligned wall: the envelope lies beyond it
            bound = h.offset / n[axis]
            if n[axis] > 0:
                hi[axis] = max(hi[axis], bound + ENVELOPE_MARGIN)
            else:
                lo[axis] = min(lo[axis], bound - ENVELOPE_MARGIN)
    ground = ground_height(sc)
    rows = [SafetyRow((0.0, 0.0, -1.0), -ground, f"ground: z >= {ground:.2f} m")]
    for axis, name in enumerate("xyz"):
        e = [0.0, 0.0, 0.0]
        e[axis] = 1.0
        rows.append(SafetyRow((e[0], e[1], e[2]), float(hi[axis]), f"envelope: {name} <= {hi[axis]:.1f} m"))
        if axis < 2:
            e[axis] = -1.0
            text = f"envelope: {name} >= {lo[axis]:.1f} m"
            rows.append(SafetyRow((e[0], e[1], e[2]), float(-lo[axis]), text))
    rows += spec_safety_rows(sc, compiled)
    return _tightest(rows)


def _tightest(rows: list[SafetyRow]) -> tuple[SafetyRow, ...]:
    """The rows without those another implies: of the fixed half-spaces with one normal, kept
    over the whole flight, only the tightest (a spec's wall makes the envelope's beyond it
    redundant: each row costs the QP a variable and a row)."""
    fixed: dict[tuple[float, float, float], SafetyRow] = {}
    out: list[SafetyRow] = []
    for row in rows:
        if row.dynamic:
            out.append(row)
            continue
        key = (round(row.normal[0], 9), round(row.normal[1], 9), round(row.normal[2], 9))
        if key not in fixed or row.offset < fixed[key].offset:
            fixed[key] = row
    return tuple(list(fixed.values()) + out)




def _grown(box: tuple[tuple[float, float, float], tuple[float, float, float]], m: float) -> tuple:
    lo, hi = box
    return (lo[0] - m, lo[1] - m, lo[2] - m), (hi[0] + m, hi[1] + m, hi[2] + m)


def spec_safety_rows(sc: Scenario, compiled: CompiledBarrier | None = None) -> list[SafetyRow]:
    """The spec's safety conjuncts as rows of their own (docs/controller.md, "Safety rows").

    A safety conjunct is a literal the spec requires to hold over a window that starts at
    t = 0 with the payload's start inside it: an obstacle (outside a ball), a wall, floor or
    ceiling (a half-space, a box's face), a ball to stay in. Its row is kept to the window's
    end, ranked above everything soft (the lexicographic solve of :class:`ForceQP`), in
    recovery too. Literals whose window starts later, or that the start already breaks, stay
    terms of the mission's barrier only.
    """
    if sc.fragment is None:
        return []
    start = np.asarray(sc.initial.position, dtype=float)
    rows: list[SafetyRow] = []
    for p in compiled.avoid if compiled is not None else ():  # box obstacles, until-left ones included
        lit = p.literal
        until = p.t_end if p.t_end < float(sc.duration) else math.inf
        if isinstance(lit, OutsideBox) and lit.value(start) >= 0.0:
            box = _grown((lit.lo, lit.hi), SAFETY_MARGIN)
            rows.append(SafetyRow((0.0, 0.0, 1.0), 0.0, f"spec: {lit.text}", box=box, until=until))
        elif isinstance(lit, InsideUnion) and lit.value(start) >= 0.0:
            rows += union_rows(lit, f"spec: {lit.label}", until)
    for q in sc.fragment.requirements:
        ends = [resolve_end(a, b, float(sc.duration)) for a, b, _ in q.hold if a <= 0.0]
        lit = q.literal
        if not ends or lit.value(start) < 0.0:
            continue
        end = max(ends) if max(ends) < float(sc.duration) else math.inf
        if isinstance(lit, InsideUnion):
            if compiled is None:
                rows += union_rows(lit, f"spec: {lit.label}", end)
            continue
        if isinstance(lit, OutsideBox):
            if compiled is None:
                box = _grown((lit.lo, lit.hi), SAFETY_MARGIN)
                rows.append(SafetyRow((0.0, 0.0, 1.0), 0.0, f"spec: {lit.text}", box=box, until=end))
            continue
        until = max(ends)
        if until >= float(sc.duration):
            until = math.inf
        label = f"spec: {lit.text or lit}"
        if isinstance(lit, HalfSpace):
            rows.append(SafetyRow(lit.normal, lit.offset - SAFETY_MARGIN, label, until=until))
        else:
            inside = isinstance(lit, Ball)
            radius = lit.radius - SAFETY_MARGIN if inside else lit.radius + SAFETY_MARGIN
            rows.append(SafetyRow((0.0, 0.0, 1.0), 0.0, label, center=lit.center, radius=radius,
                                  inside=inside, until=until))  # fmt: skip
    return rows


def union_rows(lit: InsideUnion, label: str, until: float) -> list[SafetyRow]:
    """The six face rows that keep the payload inside a union of boxes (a corridor), each box
    shrunk by :data:`SAFETY_MARGIN`; the force QP writes the faces of the box the payload is
    in (:meth:`ForceQP.update_rows`, docs/controller.md "Corridors")."""
    shrunk = tuple(_grown(b, -SAFETY_MARGIN) for b in lit.boxes)
    boxes = tuple(b for b in shrunk if all(b[0][i] < b[1][i] for i in range(3))) or tuple(lit.boxes)
    return [SafetyRow((0.0, 0.0, 1.0), 0.0, label, union=boxes, face=k, until=until) for k in range(6)]


def scene_of(sc: Scenario) -> tuple[SceneObject, ...]:
    """Scene decor: the spec's waypoints (a hub when low, else a mailbox); none outside the fragment."""
    if sc.fragment is None:
        return ()
    return tuple(
        SceneObject(b.center, b.radius, "hub" if b.center[2] <= 1.5 else "mailbox")
        for b in sc.fragment.waypoints()
    )


def force_limits_of(sc: Scenario, share: float) -> ForceLimits:
    """The UAVs' limits of a scenario; ``share`` is each UAV's hover force, N."""
    c = sc.controller
    return ForceLimits(
        min_lift=c.min_lift * share,
        max_force=tuple(c.uav_authority * u.max_thrust for u in sc.params.uavs),
        max_tilt=math.radians(c.max_tilt),
        max_rate=c.max_force_rate,
        max_turn=c.max_force_turn,
        turn_thrust=c.turn_full_lift * share,
    )




def force_qp_of(
    sc: Scenario,
    model: PayloadModel,
    hocbf: HOCBFOptions,
    share: float,
    level: float | None = None,
    least_distance: bool = True,
    compiled: CompiledBarrier | None = None,
) -> ForceQP:
    """The force QP of a scenario: its UAVs' limits and the implicit safety rows (``level``:
    :func:`reach_accel_limit`, computed when not given; ``least_distance``: see ForceQP)."""
    c = sc.controller
    rows = safety_rows(sc, compiled) if c.safety_rows else ()
    # the trust region: what the UAVs can give a level payload (the box allowed the vertical,
    # cheap in thrust, 4 m/s^2 of kicks when a row could not be met sideways)
    if level is None:
        level = reach_accel_limit(sc, flight_accel_limit(sc))
    box = max(TRUST_FLOOR, level)
    limits = force_limits_of(sc, share)
    return ForceQP(
        model, hocbf, limits, rows, dt=1.0 / c.rate_hz, accel_box=box, least_distance=least_distance
    )


def backend_for(sc: Scenario, name: str | None = None) -> Backend:
    """The simulator named by ``name`` (default: the scenario's), built from the registry."""
    section = sc.backend if name is None else replace(sc.backend, name=name)
    d = sc.disturbance
    extra = d.wind()
    wind = (sc.air.wind[0] + extra[0], sc.air.wind[1] + extra[1], sc.air.wind[2] + extra[2])
    air = replace(sc.air, wind=wind) if any(extra) else sc.air
    return make_backend(BackendSetup(sc.plant, section, sc.sensors, air, scene_of(sc), d))


def check_disturbances(sc: Scenario, backend: Backend) -> None:
    """Refuse a scenario whose ``[disturbance]`` switches on what ``backend`` does not model."""
    models: frozenset[str] = getattr(backend, "disturbances", frozenset())
    missing = {k: v for k, v in sc.disturbance.active().items() if k not in models}
    off = sc.air.changed() if "wind" not in models else {}  # no air at all: none of [air] is flown
    if off:
        missing["air"] = ", ".join(f"air.{k} = {v}" for k, v in off.items())
    if missing:
        what = ", ".join(v if k == "air" else f"disturbance.{v}" for k, v in missing.items())
        hint = "set sensors.ideal = false" if backend.name == "mujoco" else "fly it with --backend mujoco"
        raise ScenarioError(
            f"{sc.source or sc.name}: the {backend.name} backend does not model {' or '.join(missing)} "
            f"({what}); {hint}, or leave it out"
        )


def check_controllable(sc: Scenario, model: PayloadModel) -> None:
    """Refuse a system whose UAV forces cannot hold the payload's attitude: ``rank B < 6``.

    With every attachment on one line (N <= 2, or N in a row) the forces along the rods make
    no torque about that line, whatever the allocation: the payload's rotation about it is not
    controlled and it tips over (a 2-UAV delivery with the translational allocation tilted
    past 60 deg within 2 s). Flying it would drop the payload, so it is refused before flying.
    """
    rank = int(np.linalg.matrix_rank(model.B))
    if rank < 6:
        raise ScenarioError(
            f"{sc.source or sc.name}: the {model.n} UAV attachment(s) lie on one line (rank B = {rank} < 6): "
            "no allocation can hold the payload's rotation about that line and it would tip over; "
            "use system.n_uavs >= 3 with attachments not on one line"
        )


@dataclass(frozen=True)
class Mission:
    """A flight set up, before any backend (:func:`assemble`): the scenario flying its chosen
    plan, the barrier compiled for it, the constraint settings flown, the controller (its
    QP, allocation and limits), the supervisor of the degradation ladder, the in-flight
    re-chooser (None without candidates), the divergence limits and the ground height (m).

    The controller, supervisor and chooser are stateful: a Mission is flown once.
    """

    scenario: Scenario
    compiled: CompiledBarrier
    hocbf: HOCBFOptions
    accel_limit: float
    controller: MissionController
    supervisor: Supervisor
    chooser: InFlightChooser | None
    limits: Limits
    floor: float
    #: each UAV's hover force, N
    hover_share: float


def assemble(sc: Scenario) -> Mission:
    """Set the flight of ``sc`` up without flying it: the plan chosen and compiled, the
    margins made relative, the QP, allocation, controller, supervisor and re-chooser built.

    Raises :class:`ScenarioError` when the UAVs cannot hold the payload's attitude
    (:func:`check_controllable`), and the planner's or compiler's refusal of the spec.
    """
    params = sc.params
    model = PayloadModel(params)  # the controller's model of the plant
    check_controllable(sc, model)
    accel = flight_accel_limit(sc)
    level = reach_accel_limit(sc, accel)  # one capability LP per flight
    sc, compiled = choose_plan(sc, accel, level)
    hocbf = controller_options(sc, compiled)
    if hocbf.alpha == "linear" and sc.gamma.mode == "synthesised":
        compiled.check_floor(hocbf.margin / (hocbf.k1 * hocbf.k2))
    share = params.total_mass * params.gravity / params.n_uavs  # each UAV's hover force, N
    c = sc.controller
    allocation = make_allocation(
        model, c.allocation, yaw_ref=sc.initial.yaw, kp=c.attitude_kp, kd=c.attitude_kd,
        lean_time=c.lean_time if c.graceful else 0.0, max_lean=math.radians(c.max_lean),
        tilt_time=c.tilt_time if c.force_qp else 0.0,
    )  # fmt: skip
    kind = MissionController if c.force_qp else AccelerationController  # version 2: its own class
    controller = kind(
        compiled.barrier,
        HOCBFQP(hocbf, accel),
        allocation,
        nominal_of(sc, level),
        params.n_uavs,
        sc.initial.yaw,
        force_limits=[c.uav_authority * u.max_thrust for u in params.uavs] if c.graceful else None,
        limits=c.command_limits(),
        min_lift=c.min_lift * share,
        force_qp=force_qp_of(sc, model, hocbf, share, level, compiled=compiled) if c.force_qp else None,
    )
    ladder = c.force_qp and c.graceful and sc.gamma.mode == "synthesised"
    supervisor = Supervisor(SupervisorSettings(enabled=ladder), params.n_uavs, c.rate_hz)
    chooser = in_flight_chooser(sc, accel, level) if c.force_qp else None
    return Mission(sc, compiled, hocbf, accel, controller, supervisor, chooser, limits_of(sc),
                   max(0.0, ground_height(sc)), share)  # fmt: skip


def fly(
    sc: Scenario,
    backend: Backend | None = None,
    *,
    progress: Progress | None = None,
    stop_decided: bool = False,
    stop_above: float | None = None,
    on_step: Callable[[float, OnlineValue, float], None] | None = None,
    on_plan: Callable[[CompiledBarrier], None] | None = None,
) -> Flight:
    """Fly the scenario: :func:`assemble`, then :func:`fly_mission` on ``backend`` (the
    scenario's own when None).

    Raises :class:`ScenarioError` before flying when the scenario switches on a disturbance
    the backend does not model (see :func:`check_disturbances`), or when the UAVs cannot hold
    the payload's attitude (:func:`check_controllable`).
    """
    backend = backend or backend_for(sc)
    check_disturbances(sc, backend)
    mission = assemble(sc)
    return fly_mission(mission, backend, progress=progress, stop_decided=stop_decided,
                       stop_above=stop_above, on_step=on_step, on_plan=on_plan)  # fmt: skip


def fly_mission(
    mission: Mission,
    backend: Backend,
    *,
    progress: Progress | None = None,
    stop_decided: bool = False,
    stop_above: float | None = None,
    on_step: Callable[[float, OnlineValue, float], None] | None = None,
    on_plan: Callable[[CompiledBarrier], None] | None = None,
) -> Flight:
    """Fly an assembled mission on ``backend``: the loop and the record.

    ``progress(t, duration)`` is called about once per simulated second. ``on_step(t,
    interval, b)``, when given, is called every control step with the online monitor's
    interval after it and the barrier value (nan when no term is active): the SIL node
    publishes them. ``on_plan(compiled)``, when given, is called before the first step (the
    node publishes the scene: stops, obstacles, tubes) and again after each re-plan in flight.

    With ``stop_decided`` the online monitor (:mod:`payloadstl.stl.online`) judges every
    control step and the flight stops, status ``decided``, as soon as the verdict is certain
    (its interval, not a value, is then the record: ``Flight.online``). With ``stop_above``
    (m) it also stops once the robustness is certain to exceed that value (``lo >
    stop_above``: a falsification candidate that cannot beat the lowest found so far).
    """
    if on_plan is not None:
        on_plan(mission.compiled)
    loop = _Loop(mission, backend, progress, on_step, on_plan, stop_decided, stop_above)
    return loop.run()


class _Loop:
    """The control loop of one flight and its record (:func:`fly_mission`)."""

    def __init__(
        self,
        mission: Mission,
        backend: Backend,
        progress: Progress | None,
        on_step: Callable[[float, OnlineValue, float], None] | None,
        on_plan: Callable[[CompiledBarrier], None] | None,
        stop_decided: bool,
        stop_above: float | None,
    ) -> None:
        self.m, self.backend, self.sc = mission, backend, mission.scenario
        self.progress, self.on_step, self.on_plan = progress, on_step, on_plan
        self.stop_decided, self.stop_above = stop_decided, stop_above
        sc, params = self.sc, self.sc.params
        self.compiled = mission.compiled
        state0 = PayloadState.hover(params, sc.initial.position, yaw=sc.initial.yaw)
        self.obs = backend.reset(state0, seed=sc.seed)
        self.dt = 1.0 / sc.controller.rate_hz
        self.n_steps = round(sc.duration * sc.controller.rate_hz) + 1
        self.latency = sc.disturbance.control_latency
        n = params.n_uavs
        self.held = UAVCommand(np.tile([0.0, 0.0, mission.hover_share], (n, 1)), np.full(n, sc.initial.yaw))
        self.rows: list[list[float]] = []
        self.est_rows: list[list[float]] = []
        self.thrusts: list[np.ndarray] = []
        self.status, self.reason = FlightStatus.COMPLETED, "completed"
        self.next_report = 0.0
        self.t = 0.0
        live = stop_decided or stop_above is not None or on_step is not None
        # a backend on the wall clock (SIL in real time) may skip periods: its time is the record's
        self.sim_clock = bool(getattr(backend, "clock_from_observation", False))
        self.monitor: OnlineMonitor | None = None
        self.read: Callable[..., list[float]] | None = None
        if live:
            self.monitor, self.read = _live_monitor(sc)
        self.online: OnlineValue | None = None

    def run(self) -> Flight:
        t_wall = time.perf_counter()
        try:
            for k in range(self.n_steps):
                if self._step(k):
                    break
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM turned into an interrupt by the CLI
            what = getattr(exc, "what", "interrupted (Ctrl-C)")
            self.status, self.reason = FlightStatus.STOPPED, f"stopped at t = {self.t:.2f} s: {what}"
        return self._record(time.perf_counter() - t_wall)

    def _end(self, status: FlightStatus, reason: str) -> bool:
        self.status, self.reason = status, reason
        return True

    def _step(self, k: int) -> bool:
        """Control step ``k``: judge the state, command, record, advance; True when the flight ends."""
        obs, m, sc = self.obs, self.m, self.sc
        t = self.t = obs.t if self.sim_clock else k * self.dt
        truth = obs.truth
        why = m.limits.violation(truth, walls=not m.supervisor.setting_down)
        if why is not None and not np.all(np.isfinite(truth.position)):
            # a non-finite state is not recorded: the trace keeps every finite row
            return self._end(FlightStatus.DIVERGED, f"diverged at t = {t:.2f} s: {why}")
        est = obs.estimate
        est_row: list[float] = []
        if est is not truth:
            er, ep, ey = est.euler
            est_row = [*est.position.tolist(), *est.velocity.tolist(), er, ep, ey]
            if not all(math.isfinite(c) for c in est_row):
                why = "the estimate is not finite"
                return self._end(FlightStatus.DIVERGED, f"diverged at t = {t:.2f} s: {why}")
        cmd, rec, _ = m.controller.step(t, est, obs.contact)
        self._supervise(t, est, rec)
        self.rows.append(_trace_row(t, truth, rec))
        self.thrusts.append(obs.rotor_thrusts.sum(axis=1))
        if est_row:
            self.est_rows.append(est_row)
        if self.monitor is not None and self.read is not None and why is None:
            signals = self.read(self.rows[-1], self.thrusts[-1], est_row)
            online = self.online = self.monitor.update_values(t, signals)
            if self.on_step is not None:
                self.on_step(t, online, rec.b)
            if (self.stop_decided and online.verdict != "open") or (
                self.stop_above is not None and online.lo > self.stop_above
            ):
                return self._end(FlightStatus.DECIDED, f"decided at t = {t:.2f} s: {online.verdict}, "
                                 f"robustness in [{online.lo:.4g}, {online.hi:.4g}]")  # fmt: skip
        if why is not None:
            return self._end(FlightStatus.DIVERGED, f"diverged at t = {t:.2f} s: {why}")
        if self.status is FlightStatus.SET_DOWN:
            return True
        if k == self.n_steps - 1 or (self.sim_clock and t >= sc.duration - 0.5 * self.dt):
            return True
        try:
            self._advance(cmd)
        except FloatingPointError as exc:
            return self._end(FlightStatus.DIVERGED, f"diverged at t = {t:.2f} s: {exc}")
        if self.progress is not None and t >= self.next_report:
            self.progress(t, sc.duration)
            self.next_report += 1.0
        return False

    def _supervise(self, t: float, est: PayloadState, rec: ControlRecord) -> None:
        """The re-chooser and the degradation ladder after the step at ``t`` (the estimate ``est``,
        the controller's record ``rec``)."""
        m = self.m
        if m.chooser is not None and not m.supervisor.setting_down:
            switch = m.chooser.step(t, est.position, est.velocity)
            if switch is not None:  # flown from the next step
                m.controller.replace_barrier(switch.compiled.barrier)
                self.compiled = switch.compiled
                if self.on_plan is not None:
                    self.on_plan(self.compiled)
        if m.supervisor.update(t, rec.at_cone, rec.at_thrust, rec.recovery):
            m.controller.set_down(m.floor + m.supervisor.settings.set_down_height)
        if m.supervisor.landed(float(est.position[2]), m.floor, float(est.velocity[2])):
            ev = m.supervisor.events[-1]
            p = est.position
            self.status = FlightStatus.SET_DOWN
            self.reason = (f"set down at t = {t:.2f} s at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}): from "
                           f"t = {ev.t:.2f} s {ev.reason}")  # fmt: skip

    def _advance(self, cmd: UAVCommand) -> None:
        """One control period of the backend, the command delayed by the control latency."""
        dt, latency, backend = self.dt, self.latency, self.backend
        if latency >= dt - 0.5 * self.sc.backend.dt:  # a whole period late
            self.obs = backend.step(self.held, dt)
            self.held = cmd
        elif latency > 0.0:  # the command reaches the UAVs `latency` s late
            backend.step(self.held, latency)
            self.obs = backend.step(cmd, dt - latency)
            self.held = cmd
        else:
            self.obs = backend.step(cmd, dt)

    def _record(self, wall: float) -> Flight:
        """The flight's record from the rows so far."""
        sc, m = self.sc, self.m
        rows, thrusts, est_rows = self.rows, self.thrusts, self.est_rows
        n_rows = min(len(rows), len(thrusts), len(est_rows) if est_rows else len(rows))
        del rows[n_rows:], thrusts[n_rows:], est_rows[n_rows:]  # an interrupt may cut a row short
        if not rows:
            raise FlightError(f"{sc.name}: {self.reason}; nothing was flown") from None
        data = np.array(rows, dtype=float)
        columns = {name: data[:, i] for i, name in enumerate(TRACE_COLUMNS)}
        thrust_arr = np.array(thrusts)
        for i in range(sc.params.n_uavs):
            columns[f"uav{i + 1}_thrust"] = thrust_arr[:, i]
        if est_rows and len(est_rows) == data.shape[0]:
            est_arr = np.array(est_rows)
            for i, name in enumerate(ESTIMATE_COLUMNS):
                columns[name] = est_arr[:, i]
        if self.progress is not None:
            self.progress(float(columns["t"][-1]), sc.duration)
        online, reason = self.online, self.reason
        if self.monitor is not None and self.status is FlightStatus.COMPLETED:
            online = self.monitor.finish()  # the whole duration: the offline value
        sup = m.supervisor
        if sup.setting_down and self.status is FlightStatus.COMPLETED:
            ev = sup.events[-1]
            reason = f"completed while setting down (from t = {ev.t:.2f} s: {ev.reason})"
        events = tuple(sup.events)
        if m.chooser is not None and m.chooser.events:
            events = tuple(sorted(events + tuple(m.chooser.events), key=lambda e: e.t))
            if m.chooser.switches:  # the record names the candidate flown last
                sc = sc.with_plan(m.chooser.record())
        return Flight(
            sc, self.backend.name, Trace(columns), self.status, reason, wall, m.accel_limit, self.compiled,
            m.hocbf, online, events, sup.least_margin, sup.least_margin_t,
        )  # fmt: skip


def _trace_row(t: float, truth: PayloadState, rec: ControlRecord) -> list[float]:
    """One row of trace.csv's first columns (:data:`payloadstl.columns.TRACE_SCHEMA`, by name):
    the true state, then the controller's record (a NaN barrier recorded as NaN, never as met)."""
    roll, pitch, yaw = truth.euler
    p, v = truth.position, truth.velocity
    active = not math.isinf(rec.b)
    return row_of({
        "t": t, "x": p[0], "y": p[1], "z": p[2], "vx": v[0], "vy": v[1], "vz": v[2],
        "roll": roll, "pitch": pitch, "yaw": yaw,
        "b": rec.b if active else 0.0, "psi1": rec.psi1 if active else 0.0, "qp_status": rec.status,
        "slack": rec.slack,  # NaN on a failed solve (docs/controller.md)
        "ax_cmd": rec.v[0], "ay_cmd": rec.v[1], "az_cmd": rec.v[2], "solve_us": rec.solve_us,
        "step_us": rec.step_us, "b_active": 1.0 if active else 0.0, "v_scale": rec.v_scale,
        "recovery": 1.0 if rec.recovery else 0.0,
        "dist_x": rec.d_hat[0], "dist_y": rec.d_hat[1], "dist_z": rec.d_hat[2],
        "at_rate": rec.at_rate, "at_cone": rec.at_cone, "at_thrust": rec.at_thrust,
        "safety_slack": rec.safety_slack, "lean": rec.lean, "observer_frozen": 1.0 if rec.frozen else 0.0,
    })  # fmt: skip


def _live_monitor(sc: Scenario) -> tuple[OnlineMonitor, Callable[..., list[float]]]:
    """The online monitor of the scenario's spec and how to read its signals from one step's row."""
    index = {name: k for k, name in enumerate(TRACE_COLUMNS)}
    est_index = {name: k for k, name in enumerate(ESTIMATE_COLUMNS)}
    mon = OnlineMonitor(sc.formula)
    where = []
    for name in mon.signals:
        if name in index:
            where.append((name, "row", index[name]))
        elif name in est_index:
            where.append((name, "est", est_index[name]))
        elif name.startswith("uav") and name.endswith("_thrust") and name[3:-7].isdigit():
            where.append((name, "thrust", int(name[3:-7]) - 1))
        else:
            raise ScenarioError(f"{sc.source or sc.name}: the spec's signal {name!r} is not a trace column")

    def read(row: list[float], thrust: np.ndarray, est: list[float]) -> list[float]:
        """The signals' values in the monitor's order."""
        return [
            row[k] if kind == "row" else float(thrust[k]) if kind == "thrust" else est[k]
            for _, kind, k in where
        ]

    return mon, read
