"""The simulator as a DDS service (``payloadstl sim``): plant states out, UAV commands in.

One flight: publish ``SimInfo`` (latched), wait for a node, reset the backend to the
scenario's initial hover, publish plant state 0, then per control period take the command
that answers the state just sent, step the physics one period with it and publish the next
state (with ``/clock`` and the odometry streams).

- **Lockstep** (default): the physics waits for each command (up to ``command_timeout`` s of
  wall time): the flight equals the in-process one exactly.
- **Real time**: a wall-clock period of ``1 / rate``; a command that has not come by the end
  of its period is a deadline miss. The first ``warmup`` periods (10: 0.2 s) are flown in
  lockstep, as the node's first steps load its compiled kernels (about 0.2 s each); the
  clock and the statistics start after them.

A command missing for a period (late, malformed, or dropped by ``drop``: an injected loss is
known at once, so lockstep does not wait ``command_timeout`` for it) is replaced by the last
one for that period; from the second missing period in a row on, the **failsafe** flies:
hold the position where it engaged (a PD on the payload's position with gravity
compensation, the force shared equally, yaw held). No command for ``node_timeout`` s of wall
time: the node is lost; the failsafe flies ``failsafe_hold`` s more of simulated time, then
the simulator ends (status ``node-lost``). Counts and latencies are in :class:`SimReport`.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.control.command import UAVCommand
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.params import SystemParams
from payloadstl.scenario import Scenario
from payloadstl.sil import dds
from payloadstl.sil import messages as msg
from payloadstl.sil.wire import (
    command_of,
    imu,
    odometry,
    payload_odometry,
    pose_stamped,
    state_vector,
    static_transforms,
    transforms,
)
from payloadstl.sim.backend import Backend

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class SimOptions:
    """How the simulator serves (see module docstring); times in s."""

    mode: str = "lockstep"
    domain_id: int = 0
    drop: float = 0.0  #: probability a received command is discarded (injected loss)
    drop_seed: int = 0
    connect_timeout: float = 60.0  #: wall time to wait for a node, and for each warm-up step
    command_timeout: float = 2.0  #: lockstep: wall time a command may take before it is missing
    node_timeout: float = 3.0  #: wall time without any command: the node is lost
    failsafe_hold: float = 2.0  #: simulated time the failsafe flies once the node is lost
    failsafe_kp: float = 2.0  #: 1/s^2
    failsafe_kd: float = 3.0  #: 1/s
    #: the first periods: flown in lockstep also in real time, each awaited up to ``connect_timeout``
    #: (the node compiles and warms caches); the node-lost limit applies after them
    warmup: int = 10

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 0.0 <= self.drop < 1.0:
            raise ValueError(f"drop must be in [0, 1), got {self.drop}")


@dataclass(frozen=True)
class SimReport:
    """What the simulator saw; latencies in ms (real time: state sent -> its command received)."""

    status: str  #: completed, node-lost, no-node, stopped
    reason: str
    mode: str
    backend: str
    steps: int = 0
    simulated_s: float = 0.0
    commands: int = 0
    dropped: int = 0  #: commands discarded by the injected loss
    malformed: int = 0  #: commands of the wrong size or with a non-finite value (flown as missing)
    held: int = 0  #: periods flown on the last command (one missing)
    failsafe_steps: int = 0  #: periods flown by the failsafe
    failsafe_at: float | None = None  #: simulated time the failsafe first engaged
    deadline_misses: int = 0
    latency_ms: dict[str, float] = field(default_factory=dict)  #: p50, p99, max
    period_jitter_ms: dict[str, float] = field(default_factory=dict)  #: p50, p99, max of |period - T|

    def to_json(self) -> dict[str, object]:
        return asdict(self)


def _stats(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {}
    a = np.asarray(xs) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class _Publisher:
    """The simulator's writers on one bus, and one period's messages from an observation."""

    def __init__(self, bus: dds.Bus, sc: Scenario, backend: Backend, options: SimOptions) -> None:
        params = backend.params
        n = params.n_uavs
        self.n = n
        self.w_info, self.w_state = bus.writer(dds.SIM_INFO), bus.writer(dds.STATE)
        self.w_clock, self.w_odom = bus.writer(dds.CLOCK), bus.writer(dds.ODOM)
        self.w_truth = bus.writer(dds.ODOM_TRUTH)
        self.w_uavs = [bus.writer(dds.uav_odom(k + 1)) for k in range(n)]
        self.w_pose = bus.writer(dds.POSE)
        self.w_tf, w_tf_static = bus.writer(dds.TF), bus.writer(dds.TF_STATIC)
        w_tf_static.write(static_transforms([u.attachment for u in params.uavs]))
        self.model = PayloadModel(params)  # the UAV positions for TF (their CoM at the rod tips)
        self.sensors = getattr(backend, "sensors", None)
        self.w_imu = bus.writer(dds.IMU) if self.sensors is not None else None
        models = sorted(getattr(backend, "disturbances", frozenset()))
        period = 1.0 / sc.controller.rate_hz
        info = msg.SimInfo(sc.name, str(backend.name), float(backend.dt), period, options.mode, models, n)
        self.w_info.write(info)

    def publish(self, obs: Any, k: int, t: float, status: str = "ok") -> float:
        """Send state ``k`` at simulated time ``t`` (s); returns the monotonic time it was sent."""
        truth, est = obs.truth, obs.estimate
        self.w_clock.write(msg.Clock(msg.Time.of(t)))
        self.w_truth.write(payload_odometry(t, truth))
        self.w_odom.write(payload_odometry(t, est))
        self.w_pose.write(pose_stamped(t, truth))
        sensors = self.sensors
        if self.w_imu is not None and sensors is not None:
            self.w_imu.write(imu(t, est.rotation, sensors.imu_rates, sensors.imu_specific_force))
        uav_p, uav_v = self.model.uav_positions(truth), self.model.uav_velocities(truth)
        for j, w in enumerate(self.w_uavs):  # each UAV's CoM (the rod tip), attitude and body rates
            w.write(odometry(t, uav_p[j], truth.uav_rotations[j], uav_v[j], truth.uav_angular_velocities[j],
                             f"uav{j + 1}"))  # fmt: skip
        self.w_tf.write(transforms(t, truth, uav_p))
        self.w_state.write(
            msg.PlantState(
                msg.Header(msg.Time.of(t), "world"),
                k,
                self.n,
                state_vector(truth),
                [] if est is truth else state_vector(est),
                np.asarray(obs.rotor_thrusts, dtype=float).ravel().tolist(),
                bool(obs.contact),
                status,
            )
        )
        return time.monotonic()


class _Service:
    """One flight served (:func:`serve`): the loop's state and one method per part of a period."""

    def __init__(
        self, sc: Scenario, backend: Backend, options: SimOptions, out: _Publisher, r_cmd: Any
    ) -> None:
        self.sc, self.backend, self.options, self.out, self.r_cmd = sc, backend, options, out, r_cmd
        params = backend.params
        self.n = params.n_uavs
        self.period = 1.0 / sc.controller.rate_hz
        state0 = PayloadState.hover(params, sc.initial.position, yaw=sc.initial.yaw)
        self.obs = backend.reset(state0, seed=sc.seed)
        self.rng = np.random.default_rng(options.drop_seed)
        share = params.total_mass * params.gravity / self.n
        self.last = UAVCommand(np.tile([0.0, 0.0, share], (self.n, 1)), np.full(self.n, sc.initial.yaw))
        self.missing_run = 0
        self.counts = dict.fromkeys(
            ("commands", "dropped", "malformed", "held", "failsafe_steps", "deadline_misses"), 0
        )
        self.failsafe_at: float | None = None
        self.hold_point: np.ndarray | None = None
        self.lost_at: float | None = None
        self.latency: list[float] = []
        self.jitter: list[float] = []
        self.last_heard = time.monotonic()
        self.t0_wall = time.monotonic()
        self.status, self.reason = "completed", "completed"
        self.k = 0
        self.t = 0.0  # simulated time of the state just sent
        self.sent = out.publish(self.obs, 0, 0.0)

    def _await(self) -> tuple[str, UAVCommand | None, float]:
        """The command answering the state just sent: (kind, command, hold) as :func:`_await_command`."""
        options, k, t = self.options, self.k, self.t
        paced = options.mode == "realtime" and k > options.warmup
        if paced:
            deadline = self.t0_wall + t + self.period
        else:  # lockstep, and real time's warm-up (the node's first steps compile and fill caches)
            # the node's first steps compile (numba, cold: tens of seconds on a busy machine)
            warming = k <= options.warmup
            deadline = time.monotonic() + (options.connect_timeout if warming else options.command_timeout)
            if not warming:  # the node-lost limit is checked when it falls due, not after a full wait
                deadline = min(deadline, self.last_heard + options.node_timeout + 1e-3)
        kind, cmd, hold = _await_command(self.r_cmd, k, self.n, deadline, self.counts, self.rng, options.drop)
        if kind == "end":
            return kind, None, hold
        if cmd is not None:
            self.last_heard = time.monotonic()
            if k > options.warmup:  # the warm-up steps time numba compiling, not the loop
                self.latency.append(self.last_heard - self.sent)
        if kind == "ok" and k == options.warmup:  # real time starts now: this state "was sent"
            self.t0_wall = self.last_heard - t - 0.5 * self.period  # half a period ago
        elif k > options.warmup and time.monotonic() - self.last_heard > options.node_timeout:
            self.lost_at = t
        if kind == "late" and paced:
            self.counts["deadline_misses"] += 1
        return kind, cmd, hold

    def _flown(self, cmd: UAVCommand | None) -> UAVCommand:
        """The command flown: the one received, else the last one once, else the failsafe's."""
        if cmd is not None:
            self.missing_run = 0
            self.last = cmd
            return cmd
        self.missing_run += 1
        if self.missing_run == 1 and self.lost_at is None:
            self.counts["held"] += 1
            return self.last
        if self.failsafe_at is None or self.hold_point is None:
            self.failsafe_at, self.hold_point = self.t, self.obs.truth.position.copy()
        self.counts["failsafe_steps"] += 1
        params, yaw = self.backend.params, self.sc.initial.yaw
        return _failsafe(self.obs.truth, self.hold_point, params, yaw, self.options)

    def _pace(self) -> None:
        """Real time: wait for the wall clock of the period just flown; its jitter recorded."""
        if self.options.mode == "realtime" and self.k > self.options.warmup:
            tick = self.t0_wall + self.t
            now = time.monotonic()
            if now < tick:
                time.sleep(tick - now)
            self.jitter.append(abs(time.monotonic() - tick))

    def _period(self) -> bool:
        """One period: await, fly, publish. False when the flight ends (status and reason set)."""
        options, t = self.options, self.t
        if self.stop is not None and self.stop.is_set():
            self.status, self.reason = "stopped", f"stopped at t = {t:.2f} s"
            return False
        cmd, hold = None, self.period
        if self.lost_at is None:
            kind, cmd, got_hold = self._await()
            if kind == "end":
                self.status, self.reason = "completed", f"the node ended the flight at t = {t:.2f} s"
                return False
            if cmd is not None:
                hold = got_hold
        flown = self._flown(cmd)
        if self.lost_at is not None and t - self.lost_at >= options.failsafe_hold:
            self.status = "node-lost"
            self.reason = (
                f"no command for {options.node_timeout:g} s (node lost at t = {self.lost_at:.2f} s): "
                f"the failsafe held position for {options.failsafe_hold:g} s, then the simulator stopped"
            )
            return False
        try:
            self.obs = self.backend.step(flown, hold)
        except FloatingPointError as exc:
            self.status, self.reason = "diverged", f"diverged at t = {t:.2f} s: {exc}"
            return False
        self.k += 1
        self.t += hold
        self._pace()
        self.sent = self.out.publish(self.obs, self.k, self.t, "failsafe" if self.missing_run > 1 else "ok")
        return True

    def _final(self, end_t: float) -> None:
        """After the last period: the node's end message awaited (its end-of-flight work)."""
        if self.status == "completed" and self.lost_at is None and self.t >= end_t:
            grace = time.monotonic() + self.options.node_timeout
            kind, _, _ = _await_command(self.r_cmd, self.k, self.n, grace, self.counts, self.rng, 0.0)
            if kind == "end":
                self.reason = f"the node ended the flight at t = {self.t:.2f} s"
            else:
                self.reason = (
                    f"flown to t = {self.t:.2f} s "
                    f"(the node sent no end within {self.options.node_timeout:g} s)"
                )

    def run(self, stop: Any) -> SimReport:
        """The flight from its first state to its end (module docstring)."""
        self.stop = stop
        # the state at t = duration is the flight's last: the node records it and ends the flight
        # (its monitor's final value, its result) without answering it, so no command is awaited for
        # it (awaiting one paced in real time counted the node's end-of-flight work as a deadline miss)
        end_t = float(self.sc.duration) - 0.5 * self.period
        try:
            while self.t < end_t and self._period():
                pass
            self._final(end_t)
        except KeyboardInterrupt:
            self.status, self.reason = "stopped", f"stopped at t = {self.t:.2f} s"
        finally:
            with contextlib.suppress(Exception):  # tell a node still waiting that the flight is over
                self.out.publish(self.obs, self.k + 1, self.t, "end")
        counts = self.counts
        return SimReport(
            self.status, self.reason, self.options.mode, str(self.backend.name), steps=self.k,
            simulated_s=self.t, commands=counts["commands"], dropped=counts["dropped"], held=counts["held"],
            failsafe_steps=counts["failsafe_steps"], failsafe_at=self.failsafe_at,
            deadline_misses=counts["deadline_misses"], latency_ms=_stats(self.latency),
            period_jitter_ms=_stats(self.jitter), malformed=counts["malformed"],
        )  # fmt: skip


def serve(sc: Scenario, backend: Backend, options: SimOptions, stop: Any = None) -> SimReport:
    """Serve one flight of scenario ``sc`` on ``backend`` (see module docstring).

    ``stop`` (optional, a ``threading.Event``-like with ``is_set``) ends the service early
    (status ``stopped``).
    """
    bus = dds.Bus(options.domain_id)
    out = _Publisher(bus, sc, backend, options)
    r_cmd = bus.reader(dds.COMMAND)
    matched = dds.wait_until(
        lambda: r_cmd.matched() > 0 and len(out.w_state.get_matched_subscriptions()) > 0,
        options.connect_timeout,
    )
    if not matched:
        why = f"no node connected within {options.connect_timeout:g} s"
        return SimReport("no-node", why, options.mode, str(backend.name))
    return _Service(sc, backend, options, out, r_cmd).run(stop)


def _await_command(
    reader: dds.Reader,
    k: int,
    n: int,
    deadline: float,
    counts: dict[str, int],
    rng: np.random.Generator,
    drop: float,
) -> tuple[str, UAVCommand | None, float]:
    """The command answering state ``k`` by ``deadline`` (monotonic): (kind, command, hold) with
    kind ``ok``, ``lost`` (dropped by the injected loss, or malformed: known at once, no wait),
    ``late`` (the deadline passed) or ``end`` (the node ended the flight)."""
    while True:
        left = deadline - time.monotonic()
        for m in reader.take(max(0.0, min(left, 0.05))):
            if not isinstance(m, msg.UavForceCommand):
                continue  # a writer's end-of-life notice (a node that went away), not a command
            if m.seq != k:
                continue  # a late answer to an earlier state
            if m.duration <= 0.0:
                return "end", None, 0.0
            counts["commands"] += 1
            if drop > 0.0 and rng.random() < drop:
                counts["dropped"] += 1
                return "lost", None, 0.0
            try:
                return "ok", command_of(m, n), float(m.duration)
            except ValueError:
                counts["malformed"] += 1
                return "lost", None, 0.0
        if time.monotonic() >= deadline:
            return "late", None, 0.0


def _failsafe(
    truth: PayloadState, hold: np.ndarray, params: SystemParams, yaw: float, o: SimOptions
) -> UAVCommand:
    """Hold position: M (g e_z + kp (p_hold - p) - kd v), shared equally; yaw held."""
    n = params.n_uavs
    m = params.total_mass
    g = params.gravity
    p, v = truth.position, truth.velocity
    a = o.failsafe_kp * (hold - p) - o.failsafe_kd * v
    a = np.clip(a, -2.0, 2.0)
    total = m * (np.array([0.0, 0.0, g]) + a)
    return UAVCommand(np.tile(total / n, (n, 1)), np.full(n, yaw))


def write_report(report: SimReport, path: Path) -> Path:
    """The report as JSON at ``path`` (folders made as needed; ``payloadstl sim --out DIR``
    writes ``DIR/sim.json``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report.to_json(), indent=2) + "\n", encoding="utf-8")
    return path


__all__ = ["MODES", "SimOptions", "SimReport", "serve", "write_report"]
