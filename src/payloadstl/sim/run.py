"""One run loop for every backend: ``simulate(scenario) -> RunResult``.

At the controller rate (50 Hz, zero-order hold): take the estimate, evaluate the barrier,
solve the QP, allocate, command the UAV autopilots, step the backend. Records one row
per control step. A divergence (NaN, or the payload far outside the mission) stops the
run with a message; the partial trace is kept (``completed = False``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.synthesis import (
    CompiledBarrier,
    FragmentError,
    SynthesisOptions,
    TermPlan,
    compile_spec,
    waypoints_and_safe_set,
)
from payloadstl.barriers.temporal import make_temporal
from payloadstl.barriers.terms import BallTerm
from payloadstl.control.hocbf_qp import HOCBFQP, acceleration_limit
from payloadstl.control.mission import MissionController
from payloadstl.errors import ScenarioError
from payloadstl.model.linearization import make_allocation
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.scenario import Scenario
from payloadstl.sim.analytic import AnalyticBackend
from payloadstl.sim.backend import Backend

#: Columns of trace.csv before the per-UAV ones.
TRACE_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw",
    "b", "psi1", "qp_status", "slack", "ax_cmd", "ay_cmd", "az_cmd", "solve_us", "step_us",
)  # fmt: skip


#: Columns of the estimate (when the backend has sensors), after the per-UAV ones.
ESTIMATE_COLUMNS = (
    "x_est",
    "y_est",
    "z_est",
    "vx_est",
    "vy_est",
    "vz_est",
    "roll_est",
    "pitch_est",
    "yaw_est",
)


@dataclass(frozen=True, eq=False)
class RunResult:
    """A finished (or stopped) run.

    ``trace`` maps column name to an array (one row per control step, true state);
    ``plans`` describe the synthesised barrier terms (empty for explicit Gamma).
    """

    scenario: Scenario
    backend: str
    trace: dict[str, np.ndarray]
    completed: bool
    message: str
    wall_s: float
    accel_limit: float
    barrier: CompositeBarrier
    plans: tuple[TermPlan, ...]


def build_barrier(sc: Scenario, accel_limit: float) -> CompiledBarrier:
    """The mission barrier: synthesised from the spec, or the scenario's explicit terms."""
    if sc.gamma_mode == "explicit":
        terms = []
        for k, term in enumerate(sc.explicit_terms):
            t_on, t_off = term.active if term.active is not None else (0.0, math.inf)
            terms.append(
                BallTerm(
                    center=term.center,
                    gamma=make_temporal(term.gamma),
                    label=f"b_{k + 1}",
                    t_on=t_on,
                    t_off=t_off,
                    fade_out=term.fade_out,
                )
            )
        return CompiledBarrier(CompositeBarrier(terms), ())
    opts = SynthesisOptions(
        radius_fraction=sc.synthesis.radius_fraction,
        lead_time=sc.synthesis.lead_time,
        fade=sc.synthesis.fade,
        gamma_margin=sc.synthesis.gamma_margin,
        deactivate=sc.synthesis.deactivate,
        accel_limit=accel_limit if sc.check_deadlines else None,
    )
    return compile_spec(sc.spec, np.asarray(sc.initial_position), sc.duration, opts)


def make_backend(sc: Scenario, name: str | None = None) -> Backend:
    """The simulator named by ``name`` (default: the scenario's)."""
    name = name or sc.backend
    if name == "analytic":
        return AnalyticBackend(sc.system, dt=sc.physics_dt, rotor_lag=sc.rotor_lag)
    if name == "ideal":
        return AnalyticBackend(sc.system, dt=sc.physics_dt, ideal_actuators=True)
    if name == "mujoco":
        from payloadstl.sim.mujoco import MuJoCoBackend, SceneObject
        from payloadstl.sim.sensors import SensorSuite

        try:
            balls, _ = waypoints_and_safe_set(sc.spec)
        except FragmentError:
            balls = []  # explicit-Gamma scenarios may use any spec: no decor then
        scene = tuple(
            SceneObject(lit.center, lit.radius, "hub" if lit.center[2] <= 1.5 else "mailbox") for lit in balls
        )
        sensors = None if sc.sensors.ideal else SensorSuite(sc.sensors, sc.physics_dt)
        return MuJoCoBackend(
            sc.system, dt=sc.physics_dt, rotor_lag=sc.rotor_lag, air=sc.air, sensors=sensors, scene=scene
        )
    raise ScenarioError(f"unknown backend {name!r} (analytic, ideal, mujoco)")


def simulate(
    sc: Scenario,
    backend: Backend | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> RunResult:
    """Fly the scenario; ``progress(t, duration)`` is called about once per simulated second."""
    backend = backend or make_backend(sc)
    params = sc.system
    total_thrust = sum(u.max_thrust for u in params.uavs)
    accel = sc.accel_limit or acceleration_limit(
        total_thrust, params.total_mass, params.gravity, sc.authority
    )
    compiled = build_barrier(sc, accel)
    qp = HOCBFQP(sc.hocbf, accel)
    model = backend.model if isinstance(backend, AnalyticBackend) else PayloadModel(params)
    allocation = make_allocation(model, sc.allocation, yaw_ref=sc.initial_yaw)
    controller = MissionController(
        compiled.barrier, qp, allocation, sc.nominal, params.n_uavs, sc.initial_yaw
    )
    state0 = PayloadState.hover(params, sc.initial_position, yaw=sc.initial_yaw)
    obs = backend.reset(state0, seed=sc.seed)
    dt = 1.0 / sc.rate_hz
    n_steps = round(sc.duration * sc.rate_hz) + 1
    rows: list[list[float]] = []
    est_rows: list[list[float]] = []
    thrusts: list[np.ndarray] = []
    completed, message = True, "completed"
    t_wall = time.perf_counter()
    next_report = 0.0
    for k in range(n_steps):
        t = k * dt
        truth = obs.truth
        cmd, rec, _ = controller.step(t, obs.estimate)
        roll, pitch, yaw = truth.euler
        p, v = truth.position, truth.velocity
        rows.append([
            t, p[0], p[1], p[2], v[0], v[1], v[2], roll, pitch, yaw,
            rec.b, rec.psi1, rec.status, rec.slack, rec.v[0], rec.v[1], rec.v[2], rec.solve_us, rec.step_us,
        ])  # fmt: skip
        thrusts.append(obs.rotor_thrusts.sum(axis=1))
        if obs.estimate is not obs.truth:
            est = obs.estimate
            er, ep, ey = est.euler
            est_rows.append([*est.position.tolist(), *est.velocity.tolist(), er, ep, ey])
        if not np.all(np.isfinite(p)) or float(np.linalg.norm(p)) > sc.divergence_distance:
            completed = False
            message = (
                f"stopped at t = {t:.2f} s: the payload diverged (position {np.round(p, 2).tolist()} m, "
                f"beyond {sc.divergence_distance:g} m or not finite)"
            )
            break
        if k == n_steps - 1:
            break
        try:
            obs = backend.step(cmd, dt)
        except FloatingPointError as exc:
            completed, message = False, f"stopped at t = {t:.2f} s: {exc}"
            break
        if progress is not None and t >= next_report:
            progress(t, sc.duration)
            next_report += 1.0
    wall = time.perf_counter() - t_wall
    data = np.array(rows, dtype=float)
    trace = {name: data[:, i] for i, name in enumerate(TRACE_COLUMNS)}
    thrust_arr = np.array(thrusts)
    for i in range(params.n_uavs):
        trace[f"uav{i + 1}_thrust"] = thrust_arr[:, i]
    if est_rows and len(est_rows) == data.shape[0]:
        est = np.array(est_rows)
        for i, name in enumerate(ESTIMATE_COLUMNS):
            trace[name] = est[:, i]
    if progress is not None:
        progress(float(trace["t"][-1]), sc.duration)
    return RunResult(
        sc, backend.name, trace, completed, message, wall, accel, compiled.barrier, compiled.plans
    )
