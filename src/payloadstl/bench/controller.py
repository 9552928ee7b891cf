"""Controller benchmark: one 50 Hz step (barrier + QP + allocation) against a cvxpy version.

States come from the delivery mission flown on the ideal backend, so the barrier is
timed where it is really active. The cvxpy reference solves the same QP (same row, box,
slack and cost, built once with Parameters, the usual way to use cvxpy in a loop) with
its default solver; barrier and allocation are shared, so the ratio isolates the QP path.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from payloadstl.barriers import BallTerm, CompositeBarrier, SmoothStep
from payloadstl.control.acceleration import AccelerationController
from payloadstl.control.allocation import make_allocation
from payloadstl.control.hocbf_qp import HOCBFQP, acceleration_limit, hocbf_row
from payloadstl.control.mission import MissionController
from payloadstl.errors import BackendUnavailable
from payloadstl.flight import build_barrier, flight_accel_limit, fly, force_qp_of
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.params import SystemParams
from payloadstl.scenario import load_scenario


@dataclass(frozen=True)
class ControllerBenchResult:
    """Microseconds per controller step; ``speedup = cvxpy_p50_us / p50_us``."""

    p50_us: float
    p99_us: float
    cvxpy_p50_us: float | None
    cvxpy_p99_us: float | None
    speedup: float | None
    max_v_diff: float | None
    by_n_uavs: dict[str, float]
    by_terms: dict[str, float]
    #: the default controller since version 3: one QP over the UAV forces (control/force_qp.py)
    force_p50_us: float | None = None
    force_p99_us: float | None = None
    #: the same force QP in world coordinates through daqp.Model (the form before issue 20's)
    force_world_p50_us: float | None = None
    #: the same step taken by the readable path (its parts compiled, Python between them)
    force_readable_p50_us: float | None = None
    #: share of the timed force-QP steps that solved the QP (the others kept the allocation's
    #: exact forces: the shortcut, no solve), and the p50 of those steps alone and of the others
    force_qp_share: float | None = None
    force_qp_p50_us: float | None = None
    force_exact_p50_us: float | None = None

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        out = ["Controller step at 50 Hz, delivery spec, N = 4"]
        if self.force_p50_us is not None:
            out.append(
                f"  force QP (default: barrier + nominal + observer + QP over the UAV forces, one compiled "
                f"call): p50 {self.force_p50_us:7.1f} us   p99 {self.force_p99_us:7.1f} us"
            )
            if self.force_qp_share is not None:
                q50, e50 = self.force_qp_p50_us, self.force_exact_p50_us
                qp = f"p50 {q50:.1f} us" if q50 is not None else "none"
                ex = f"p50 {e50:.1f} us" if e50 is not None else "none"
                out.append(
                    f"    of its steps {self.force_qp_share:.0%} solved the QP ({qp}); the others kept the "
                    f"allocation's exact forces, no solve ({ex})"
                )
            if self.force_readable_p50_us is not None:
                r50 = self.force_readable_p50_us
                out.append(
                    f"  the same step, readable (compiled parts, Python between): p50 {r50:7.1f} us"
                    f"   (the fused step x{r50 / self.force_p50_us:.2f})"
                )
            if self.force_world_p50_us is not None:
                w50 = self.force_world_p50_us
                out.append(
                    f"  readable, the QP in world form (daqp.Model, H refactorised): p50 {w50:7.1f} us"
                    f"   (the fused step x{w50 / self.force_p50_us:.2f})"
                )
        out.append(
            f"  acceleration QP + 6-DOF allocation (version 2, daqp): p50 {self.p50_us:7.1f} us   "
            f"p99 {self.p99_us:7.1f} us"
        )
        if self.cvxpy_p50_us is not None:
            out.append(
                f"  cvxpy (same QP):   p50 {self.cvxpy_p50_us:7.1f} us   p99 {self.cvxpy_p99_us:7.1f} us   "
                f"speedup x{self.speedup:.0f}   max |v diff| {self.max_v_diff:.1e} m/s^2"
            )
        else:
            out.append("  cvxpy: not installed (pip install cvxpy)")
        out.append(
            "  force QP p50 by N: " + ", ".join(f"N={k}: {v:.1f} us" for k, v in self.by_n_uavs.items())
        )
        by_terms = ", ".join(f"{k}: {v:.1f} us" for k, v in self.by_terms.items())
        out.append(f"  force QP p50 by barrier terms: {by_terms}")
        terms = sorted((int(k), v) for k, v in self.by_terms.items())
        if len(terms) >= 2:
            (m0, t0), (m1, t1) = terms[0], terms[-1]
            out.append(f"  per extra barrier term: {(t1 - t0) / (m1 - m0):.2f} us")
        return out


def sample_states(quick: bool) -> list[tuple[float, PayloadState]]:
    sc = load_scenario("delivery", ["backend.name=ideal"] + (["duration=30"] if quick else []))
    result = fly(sc)
    tr = result.trace
    params = sc.params
    out = []
    for k in range(0, tr["t"].size, 5):
        state = PayloadState.hover(params, (tr["x"][k], tr["y"][k], tr["z"][k])).replace(
            velocity=np.array([tr["vx"][k], tr["vy"][k], tr["vz"][k]])
        )
        out.append((float(tr["t"][k]), state))
    return out


def percentiles(times: list[float]) -> tuple[float, float]:
    arr = np.array(times) * 1e6
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def time_controller(
    ctl: MissionController, states: list[tuple[float, PayloadState]], repeat: int
) -> list[float]:
    times = []
    for _ in range(repeat):
        for t, s in states:
            t0 = time.perf_counter()
            ctl.step(t, s)
            times.append(time.perf_counter() - t0)
    return times


class _CvxpyQP:
    """The same CQP in cvxpy, built once with Parameters."""

    def __init__(self, qp: HOCBFQP) -> None:
        try:
            import cvxpy as cp
        except ImportError:
            raise BackendUnavailable("cvxpy is not installed: pip install cvxpy") from None
        self.cp = cp
        self.qp = qp
        o = qp.options
        self.v = cp.Variable(3)
        self.s = cp.Variable(nonneg=True)
        self.v_nom = cp.Parameter(3)
        self.g = cp.Parameter(3)
        self.rhs = cp.Parameter()
        cost = cp.sum_squares(cp.multiply(np.sqrt(qp.q), self.v - self.v_nom))
        cost = cost + o.slack_weight * cp.square(self.s) + o.slack_weight_linear * self.s
        a = qp.accel_limit
        cons = [self.g @ self.v + self.s >= self.rhs, self.v <= a, self.v >= -a]
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def solve(self, bv, rdot, v_nom):
        if bv.active:
            grad, rhs, _ = hocbf_row(bv, rdot, self.qp.options)
        else:
            grad, rhs = (0.0, 0.0, 0.0), -1e9
        self.g.value = np.array(grad)
        self.rhs.value = rhs
        self.v_nom.value = np.array(v_nom)
        self.problem.solve(warm_start=True)
        return tuple(float(c) for c in self.v.value)


def _controller(params: SystemParams, barrier: CompositeBarrier, sc, allocation: str) -> MissionController:
    accel = acceleration_limit(sum(u.max_thrust for u in params.uavs), params.total_mass, params.gravity)
    alloc = make_allocation(PayloadModel(params), allocation)
    return AccelerationController(
        barrier, HOCBFQP(sc.controller.hocbf(), accel), alloc, sc.controller.nominal_options(), params.n_uavs
    )


def run_controller_bench(quick: bool = False) -> ControllerBenchResult:
    """Time the controller step; cvxpy (if installed) on the same states and QPs."""
    sc = load_scenario("delivery")
    params = sc.params
    accel = acceleration_limit(sum(u.max_thrust for u in params.uavs), params.total_mass, params.gravity)
    barrier = build_barrier(sc, accel).barrier
    states = sample_states(quick)
    repeat = 1 if quick else 3
    ctl = _controller(params, barrier, sc, "6dof")
    p50, p99 = percentiles(time_controller(ctl, states, repeat))
    cv50 = cv99 = speedup = vdiff = None
    try:
        ref = _CvxpyQP(ctl.qp)
    except BackendUnavailable:
        ref = None
    if ref is not None:
        times, diffs = [], []
        for t, s in states[: 60 if quick else 200]:
            t0 = time.perf_counter()
            r = s.position
            bv = barrier.eval((r[0], r[1], r[2]), t)
            v_nom = ctl.nominal_accel(s, bv.dominant)
            vel = tuple(s.velocity.tolist())
            v = ref.solve(bv, vel, v_nom)
            ctl.allocation.forces(s, v)
            times.append(time.perf_counter() - t0)
            ours = ctl.qp.solve(bv, vel, v_nom).v
            diffs.append(max(abs(a - b) for a, b in zip(ours, v, strict=True)))
        cv50, cv99 = percentiles(times)
        speedup = cv50 / p50
        vdiff = float(np.max(diffs))
    # by N and by barrier terms: the force QP's step (the default controller), on the same states
    by_n = {}
    for n in (3, 4, 6, 8, 16):
        sc_n = sc if n == 4 else load_scenario("delivery", ["system.preset=regular", f"system.n_uavs={n}",
                                                          f"system.radius={0.35 + 0.02 * n}"])  # fmt: skip
        c = force_controller(sc_n.params, barrier, sc_n)
        time_controller(c, states[:20], 1)  # warm: the first solve sets daqp up
        by_n[str(n)] = percentiles(time_controller(c, states, 1))[0]
    by_terms = {}
    rng = np.random.default_rng(0)
    for m in (1, 10, 50, 100, 200):
        terms = [
            BallTerm(tuple(rng.uniform(0, 40, 3)), SmoothStep(60.0, 0.5, 0.0, 80.0), t_on=0.0, eps=0.25)
            for _ in range(m)
        ]
        c = force_controller(params, CompositeBarrier(terms), sc)
        time_controller(c, states[:20], 1)
        by_terms[str(m)] = percentiles(time_controller(c, states, 1))[0]
    force = force_controller(params, barrier, sc)
    readable = force_controller(params, barrier, sc, fused=False)
    world = force_controller(params, barrier, sc, least_distance=False)  # the world QP, daqp.Model
    for c in (force, readable, world):
        time_controller(c, states[:20], 1)
    f_times: list[float] = []
    f_exact: list[bool] = []
    r_times: list[float] = []
    w_times: list[float] = []
    for _ in range(repeat):  # interleaved: the same minute for all three
        times, exact = time_steps(force, states)
        f_times += times
        f_exact += exact
        r_times += time_controller(readable, states, 1)
        w_times += time_controller(world, states, 1)
    f50, f99 = percentiles(f_times)
    r50, _ = percentiles(r_times)
    w50, _ = percentiles(w_times)
    solved = [x for x, e in zip(f_times, f_exact, strict=True) if not e]
    kept = [x for x, e in zip(f_times, f_exact, strict=True) if e]
    return ControllerBenchResult(
        p50, p99, cv50, cv99, speedup, vdiff, by_n, by_terms, f50, f99, w50, r50,
        len(solved) / max(len(f_times), 1), percentiles(solved)[0] if solved else None,
        percentiles(kept)[0] if kept else None,
    )  # fmt: skip


def time_steps(
    ctl: MissionController, states: list[tuple[float, PayloadState]]
) -> tuple[list[float], list[bool]]:
    """Each step's wall time (s) and whether it kept the allocation's exact forces (no QP solved)."""
    times, exact = [], []
    for t, s in states:
        t0 = time.perf_counter()
        rec = ctl.step(t, s)[1]
        times.append(time.perf_counter() - t0)
        exact.append(bool(rec.exact))
    return times, exact


def force_controller(
    params: SystemParams,
    barrier: CompositeBarrier,
    sc,
    least_distance: bool = True,
    fused: bool | None = None,
) -> MissionController:
    model = PayloadModel(params)
    share = params.total_mass * params.gravity / params.n_uavs
    hocbf = sc.controller.hocbf()
    return MissionController(
        barrier,
        HOCBFQP(hocbf, flight_accel_limit(sc)),
        make_allocation(model, "6dof"),
        sc.controller.nominal_options(),
        params.n_uavs,
        limits=sc.controller.command_limits(),
        force_qp=force_qp_of(sc, model, hocbf, share, least_distance=least_distance),
        fused=fused,
    )


__all__ = ["ControllerBenchResult", "run_controller_bench"]
