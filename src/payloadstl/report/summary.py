"""The typed summary of a flight (summary.json): :class:`RunSummary`.

``summarise(flight)`` computes it (robustness by payloadstl.stl on the flown trace, QP
statistics, timing); ``to_json``/``from_json`` write and read summary.json. The report,
the figures and the CLI render a RunSummary; nothing re-reads the disk to print.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from payloadstl import __version__
from payloadstl.barriers.shrink import RowGains
from payloadstl.barriers.synthesis import TermPlan, tube_peak_accel, tube_shrink_margin
from payloadstl.barriers.terms import TubeTerm
from payloadstl.errors import PayloadSTLError
from payloadstl.plan.fragment import Ball, HalfSpace, InsideUnion, OutsideBox, safety_conjuncts
from payloadstl.stl import check
from payloadstl.stl.check import json_float

if TYPE_CHECKING:
    from payloadstl.flight import Flight


class SummaryError(PayloadSTLError):
    """A summary.json that is not a payloadstl run summary (names the file and key)."""


@dataclass(frozen=True)
class Conjunct:
    """Robustness (m) and verdict of one top-level conjunct of the spec."""

    spec: str
    robustness: float
    satisfied: bool


@dataclass(frozen=True)
class Waypoint:
    """A ball the spec requires, with the window its synthesised term holds it (s)."""

    center: tuple[float, float, float]
    radius: float
    t_from: float
    t_to: float
    spec: str
    needed_accel: float


@dataclass(frozen=True)
class RunSummary:
    """Everything summary.json holds (units: m, s, m/s^2, us)."""

    scenario: str
    description: str
    backend: str
    seed: int
    version: str
    completed: bool
    status: str
    message: str
    spec: str
    robustness: float
    satisfied: bool
    conjuncts: tuple[Conjunct, ...]
    min_b: float | None
    control_steps: int
    infeasible_steps: int
    solver_failures: int
    max_slack: float
    qp_solve_us_p50: float
    qp_solve_us_p99: float
    control_step_us_p50: float
    control_step_us_p99: float
    accel_limit: float
    max_accel_cmd: float
    simulated_s: float
    wall_s: float
    real_time_factor: float | None
    controller: dict[str, Any]
    barrier_terms: tuple[dict[str, Any], ...]
    waypoints: tuple[Waypoint, ...]
    safe_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    compiled_slack: float | None = None
    sharpness: float = 1.0
    trace_satisfied: bool | None = None
    recovery_steps: int = 0
    thrust_limited_steps: int = 0
    #: provenance: the scenario file (or shipped name) and the --set overrides flown
    source: str = ""
    overrides: tuple[str, ...] = ()
    #: what was flown besides the mission: the disturbances and air the scenario switched on
    disturbances: dict[str, str] = field(default_factory=dict)
    #: timed disturbance events (a rotor fault, a GPS outage): [{"t": s, "what": text}]
    events: tuple[dict[str, Any], ...] = ()
    #: the online monitor on the flown trace: when the verdict became certain (s; None: only
    #: the trace's end decided it) and its verdict at the end (satisfied / violated / open)
    decided_at: float | None = None
    online_verdict: str = ""
    #: the robustness interval of the mission: lo = hi = robustness for a completed flight; a
    #: flight stopped once decided (``stop_decided``) records the interval it had, and
    #: ``robustness`` is then the bound that decided it (lo > 0 satisfied, hi < 0 violated)
    rho_lo: float = math.nan
    rho_hi: float = math.nan
    #: the spec's safety conjuncts on the flown trace (docs/controller.md, "Safety rows"):
    #: "kept" (every one's robustness >= 0), "broken", or "none" (the spec has none)
    safety: str = "none"
    #: the worst safety conjunct and its robustness (m), when the spec has one
    safety_worst: str = ""
    safety_robustness: float | None = None
    #: control steps on which a safety row (spec, ground, envelope) used slack: the lexicographic
    #: solve found no force within the UAVs' limits that met it
    safety_slack_steps: int = 0
    #: the least authority margin of the flight (share of UAVs not at their tilt cone or a
    #: thrust bound; 1: all have authority left) and when it was reached (s)
    least_margin: float = 1.0
    least_margin_t: float = 0.0
    #: the least margin of a tube's shrink condition over the flight's tubes (m/s^2; < 0: the
    #: reach row cannot be met at the tube's centre there; None without tubes)
    least_tube_margin: float | None = None
    #: box obstacles of the plan flown: ((lo, hi), ...) corners, m (they have no barrier term)
    box_obstacles: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    #: the boxes of the corridors held (unions of boxes the payload stays in), m
    corridor_boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The JSON object of summary.json (an infinite robustness is null)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "robustness":
                value = json_float(value)
            elif f.name == "conjuncts":
                value = [
                    {"spec": c.spec, "robustness": json_float(c.robustness), "satisfied": c.satisfied}
                    for c in value
                ]
            elif f.name == "waypoints":
                value = [{**w.__dict__, "center": list(w.center)} for w in value]
            elif f.name in ("barrier_terms", "overrides", "events"):
                value = list(value)
            elif f.name in ("box_obstacles", "corridor_boxes"):
                value = [[list(lo), list(hi)] for lo, hi in value]
            elif f.name == "safe_box" and value is not None:
                value = [list(value[0]), list(value[1])]
            elif f.name in _FLOATS and value is not None:
                value = json_float(value)
            out[f.name] = value
        return out

    @classmethod
    def from_json(cls, data: Any, source: str = "summary.json") -> RunSummary:
        """Read a summary.json object back; raises :class:`SummaryError` naming what is wrong."""
        if not isinstance(data, dict):
            raise SummaryError(
                f"{source}: not a run summary (expected a JSON object, got {type(data).__name__})"
            )
        # keys newer than 0.1.0: status, and every field with a default (older summaries lack them)
        optional = {"status"} | {
            f.name for f in fields(cls) if f.default is not MISSING or f.default_factory is not MISSING
        }
        missing = [f.name for f in fields(cls) if f.name not in data and f.name not in optional]
        if missing:
            raise SummaryError(f"{source}: not a run summary (missing key {missing[0]!r})")
        try:
            kw = {f.name: data[f.name] for f in fields(cls) if f.name in data}
            kw.setdefault("status", None)
            if kw["status"] is None:
                kw["status"] = "completed" if kw["completed"] else "stopped"
            kw["robustness"] = _float_or_inf(kw["robustness"])
            kw["conjuncts"] = tuple(
                Conjunct(str(c["spec"]), _float_or_inf(c["robustness"]), bool(c["satisfied"]))
                for c in kw["conjuncts"]
            )
            kw["waypoints"] = tuple(
                Waypoint(
                    tuple(float(v) for v in w["center"]),  # type: ignore[arg-type]
                    float(w["radius"]),
                    float(w["t_from"]),
                    float(w["t_to"]),
                    str(w["spec"]),
                    float(w["needed_accel"]),
                )
                for w in kw["waypoints"]
            )
            kw["barrier_terms"] = tuple(dict(t) for t in kw["barrier_terms"])
            box = kw["safe_box"]
            kw["safe_box"] = None if box is None else (tuple(map(float, box[0])), tuple(map(float, box[1])))
            kw["controller"] = dict(kw["controller"])
            kw["overrides"] = tuple(str(o) for o in kw.get("overrides", ()))
            for key in ("rho_lo", "rho_hi"):
                if key in kw:
                    kw[key] = _float_or_inf(kw[key])
            kw["events"] = tuple({"t": float(e["t"]), "what": str(e["what"])} for e in kw.get("events", ()))
            for key in ("box_obstacles", "corridor_boxes"):
                kw[key] = tuple((tuple(map(float, b[0])), tuple(map(float, b[1]))) for b in kw.get(key, ()))
            kw["disturbances"] = {str(k): str(v) for k, v in dict(kw.get("disturbances", {})).items()}
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise SummaryError(f"{source}: malformed run summary ({type(exc).__name__}: {exc})") from None
        return cls(**kw)


def _float_or_inf(v: Any) -> float:
    """JSON robustness back to a float: a number, or "inf"/"-inf" (null, from versions <= 0.1, was +inf)."""
    if v is None:
        return math.inf
    if isinstance(v, bool) or not isinstance(v, int | float | str):
        raise ValueError(f"robustness must be a number or 'inf'/'-inf', got {v!r}")
    return float(v)


def _waypoints(plans: tuple[TermPlan, ...]) -> tuple[Waypoint, ...]:
    return tuple(
        Waypoint(p.literal.center, p.literal.radius, p.t_star, p.t_end, p.literal.text, p.needed_accel)
        for p in plans
        if isinstance(p.literal, Ball)
    )


def _safe_box(plans: tuple[TermPlan, ...]) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    lo, hi = [-math.inf] * 3, [math.inf] * 3
    found = False
    for p in plans:
        lit = p.literal
        if not isinstance(lit, HalfSpace):
            continue
        n = np.asarray(lit.normal)
        axis = int(np.argmax(np.abs(n)))
        if abs(abs(n[axis]) - 1.0) > 1e-12:
            continue
        found = True
        if n[axis] > 0:
            hi[axis] = min(hi[axis], lit.offset)
        else:
            lo[axis] = max(lo[axis], -lit.offset)
    return (tuple(lo), tuple(hi)) if found else None


def _term_entry(term: Any, duration: float, gains: RowGains | None = None) -> dict[str, Any]:
    d = term.to_dict()
    d.pop("t_off")  # t_end below, finite (strict JSON has no infinity)
    end = term.t_off if math.isfinite(term.t_off) else duration
    out = {"label": d.pop("label"), "t_on": d.pop("t_on"), "t_end": end, **d}
    if isinstance(term, TubeTerm):  # the shrink condition's least margin, m/s^2 (< 0: broken)
        out["shrink_margin"] = tube_shrink_margin(term, gains or RowGains())
        out["peak_accel"] = tube_peak_accel(term)  # the centre's, m/s^2: its peak, not an average
    return out


def flown_disturbances(sc: Any) -> dict[str, str]:
    """What the scenario switched on besides the mission: ``[disturbance]`` kinds (with their
    values and, for a rotor fault, when and where) and every ``[air]`` key off its default."""
    out = dict(sc.disturbance.active())
    d = sc.disturbance
    if "rotor_fault" in out:
        out["rotor_fault"] += (
            f" from t = {d.rotor_fault_time:g} s on UAV {d.rotor_fault_uav}, rotor {d.rotor_fault_rotor}"
        )
    if d.control_latency > 0:
        out["latency"] = f"control_latency = {d.control_latency:g}"
    if d.payload_mass_scale != 1.0:
        out["payload_mass"] = f"payload_mass_scale = {d.payload_mass_scale:g}"
    if d.inertia_scale != 1.0:
        out["inertia"] = f"inertia_scale = {d.inertia_scale:g}"
    out.update({f"air.{k}": f"{k} = {v}" for k, v in sc.air.changed().items()})
    return out


def flown_events(sc: Any) -> tuple[dict[str, Any], ...]:
    """The timed disturbances of a scenario: when a rotor fails, when GPS is lost and back."""
    d = sc.disturbance
    out = []
    if d.rotor_fault < 1.0:
        what = f"UAV {d.rotor_fault_uav} rotor {d.rotor_fault_rotor} at {100 * d.rotor_fault:.0f} % thrust"
        out.append({"t": float(d.rotor_fault_time), "what": what})
    if d.gps_outage_duration > 0:
        out.append({"t": float(d.gps_outage_start), "what": "GPS lost"})
        out.append({"t": float(d.gps_outage_start + d.gps_outage_duration), "what": "GPS back"})
    return tuple(out)


#: optional floats of summary.json written with their sign kept (an infinity as a string)
_FLOATS = (
    "min_b", "max_slack", "compiled_slack", "rho_lo", "rho_hi", "safety_robustness", "least_tube_margin",
)  # fmt: skip


def summarise(flight: Flight) -> RunSummary:
    """The summary of a flight: robustness (payloadstl.stl on the trace), QP stats, timing."""
    sc = flight.scenario
    tr = flight.trace
    checked = check(sc.formula, tr)
    robustness, satisfied = checked.robustness, checked.satisfied and flight.completed  # a partial flight
    online = getattr(flight, "online", None)  # does not satisfy a mission, unless its verdict was certain
    rho_lo = rho_hi = robustness
    decided_at = None
    if flight.status.value == "decided" and online is not None:
        satisfied = online.verdict == "satisfied"
        robustness = online.lo if satisfied else online.hi  # the bound that decided it
        rho_lo, rho_hi, decided_at = online.lo, online.hi, online.t
    slack = tr["slack"]
    h = flight.hocbf  # the row flown: its gains, class-K function, margin and the barrier's sharpness
    gains = RowGains(h.k1, h.k2, h.alpha, h.margin, flight.compiled.barrier.eta)
    terms = tuple(_term_entry(t, sc.duration, gains) for t in flight.compiled.barrier.terms)
    safety, worst, worst_rho = _safety(sc, tr)
    s_slack = tr["safety_slack"] if "safety_slack" in tr else np.zeros(0)
    active = tr["b_active"] > 0 if "b_active" in tr else np.isfinite(tr["b"])
    finite_b = tr["b"][active]
    sim_time = float(tr["t"][-1] - tr["t"][0]) if tr["t"].size > 1 else 0.0
    solve = tr["solve_us"]
    c = sc.controller
    return RunSummary(
        source=sc.source,
        overrides=tuple(sc.overrides),
        disturbances=flown_disturbances(sc),
        events=flown_events(sc) + tuple(
            {"t": e.t, "what": f"{e.what}: {e.reason}"} for e in getattr(flight, "events", ())
        ),
        box_obstacles=tuple(
            (p.literal.lo, p.literal.hi) for p in flight.compiled.avoid if isinstance(p.literal, OutsideBox)
        ),
        corridor_boxes=tuple(
            b for p in flight.compiled.avoid if isinstance(p.literal, InsideUnion) for b in p.literal.boxes
        ),
        least_margin=float(getattr(flight, "least_margin", 1.0)),
        least_margin_t=float(getattr(flight, "least_margin_t", 0.0)),
        rho_lo=rho_lo,
        rho_hi=rho_hi,
        decided_at=decided_at,
        scenario=sc.name,
        description=sc.description,
        backend=flight.backend,
        seed=sc.seed,
        version=__version__,
        completed=flight.completed,
        status=flight.status.value,
        message=flight.reason,
        spec=sc.spec.text.strip(),
        robustness=robustness,
        satisfied=satisfied,
        conjuncts=tuple(Conjunct(x.spec, x.robustness, x.satisfied) for x in checked.conjuncts),
        min_b=float(finite_b.min()) if finite_b.size else None,
        control_steps=int(tr["t"].size),
        infeasible_steps=int(np.sum(slack > 1e-6)),
        solver_failures=int(np.sum(tr["qp_status"] < 0)),
        max_slack=float(np.nanmax(slack)) if slack.size else 0.0,
        qp_solve_us_p50=float(np.percentile(solve, 50)),
        qp_solve_us_p99=float(np.percentile(solve, 99)),
        control_step_us_p50=float(np.percentile(tr["step_us"], 50)),
        control_step_us_p99=float(np.percentile(tr["step_us"], 99)),
        accel_limit=flight.accel_limit,
        max_accel_cmd=float(np.max(np.abs(np.column_stack([tr["ax_cmd"], tr["ay_cmd"], tr["az_cmd"]])))),
        simulated_s=sim_time,
        wall_s=flight.wall_s,
        real_time_factor=sim_time / flight.wall_s if flight.wall_s > 0 else None,
        controller={
            "rate_hz": c.rate_hz,
            "alpha": c.alpha,
            "k1": c.k1,
            "k2": c.k2,
            "margin": flight.hocbf.margin,
            "nominal": c.nominal,
            "allocation": c.allocation,
            "mixed_terms": c.mixed_terms,
            "gamma": sc.gamma.mode,
        },
        barrier_terms=terms,
        least_tube_margin=_least_margin(terms),
        waypoints=_waypoints(flight.plans),
        safe_box=_safe_box(flight.plans),  # type: ignore[arg-type]
        compiled_slack=flight.compiled.slack,
        sharpness=flight.compiled.barrier.eta,
        trace_satisfied=checked.satisfied,
        recovery_steps=int(np.sum(tr["recovery"] > 0)) if "recovery" in tr else 0,
        thrust_limited_steps=int(np.sum(tr["v_scale"] < 1.0)) if "v_scale" in tr else 0,
        safety=safety,
        safety_worst=worst,
        safety_robustness=worst_rho,
        safety_slack_steps=int(np.sum(s_slack > 1e-6)),
    )


def _least_margin(terms: tuple[dict[str, Any], ...]) -> float | None:
    return min((float(t["shrink_margin"]) for t in terms if "shrink_margin" in t), default=None)


def _safety(sc: Any, tr: Any) -> tuple[str, str, float | None]:
    """``(kept | broken | none, the worst safety conjunct, its robustness)`` on the trace."""
    conj = safety_conjuncts(sc.formula, np.asarray(sc.initial.position, dtype=float))
    if not conj or tr["t"].size == 0:
        return "none", "", None
    rhos = [(check(f, tr).robustness, str(f)) for f in conj]
    rho, text = min(rhos, key=lambda r: r[0])
    return ("kept" if rho >= 0.0 else "broken"), text, float(rho)
