"""The mission controller as a DDS node (``payloadstl node``): the flight loop over the wire.

:class:`RemoteBackend` implements the simulator protocol (``sim.backend.Backend``) with a
simulator in another process: ``reset`` waits for its description (``SimInfo``) and the
first plant state, ``step`` publishes the command answering the last state and waits for
the next. :func:`fly_node` flies a scenario with it through the same :func:`payloadstl.flight.fly`
as ``payloadstl run`` (so the run folder, the monitor and the report are the same), and
publishes the online monitor's interval and the barrier value every step
(``/payloadstl/robustness``). A simulator that stops answering ends the flight, status
``stopped``, with the reason; the run folder keeps what was flown.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from payloadstl.barriers.synthesis import CompiledBarrier
from payloadstl.control.command import UAVCommand
from payloadstl.errors import BackendUnavailable
from payloadstl.flight import Flight, fly
from payloadstl.model.payload import PayloadState
from payloadstl.plan.fragment import Ball, InsideUnion, OutsideBox
from payloadstl.report.scene import scene_of_terms
from payloadstl.scenario import Scenario
from payloadstl.sil import dds
from payloadstl.sil import messages as msg
from payloadstl.sil.wire import Box, command_msg, scene_markers, state_of
from payloadstl.sim.backend import FrameHook, Observation
from payloadstl.stl.online import OnlineValue


class SimulatorLost(KeyboardInterrupt):
    """The simulator stopped answering (the flight loop treats it as a stop, with this reason)."""

    def __init__(self, what: str) -> None:
        super().__init__(what)
        self.what = what


@dataclass
class NodeStats:
    """What the node measured: wall times (s) of each step's wait for the state and of its
    compute (state received -> command sent)."""

    waits: list[float] = field(default_factory=list)
    computes: list[float] = field(default_factory=list)
    periods: list[float] = field(default_factory=list)
    skipped: int = 0  #: states never answered (real time, after a miss: the newest is answered)

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {"skipped_states": self.skipped}
        for name, xs in (("wait_ms", self.waits), ("compute_ms", self.computes), ("period_ms", self.periods)):
            if xs:
                a = np.asarray(xs) * 1e3
                out[name] = {
                    "p50": float(np.percentile(a, 50)),
                    "p99": float(np.percentile(a, 99)),
                    "max": float(a.max()),
                }
        return out


class RemoteBackend:
    """A simulator over DDS (see module docstring).

    Parameters
    ----------
    sc : Scenario
        The scenario (the simulator must serve the same one: checked at reset).
    domain_id : int
    timeout : float
        Wall time (s) to wait for a state before the simulator counts as lost.
    connect_timeout : float
        Wall time (s) to wait for the simulator to appear, and for each of its first
        ``WARMUP`` states (its physics kernels compile on the first steps, cold: seconds).
    """

    WARMUP = 10

    renders = False
    frame_hook: FrameHook | None = None  # nothing to render here: the simulator renders

    def __init__(
        self,
        sc: Scenario,
        domain_id: int = 0,
        timeout: float = 5.0,
        connect_timeout: float = 30.0,
        alive: Callable[[], bool] | None = None,
    ) -> None:
        self.params = sc.plant
        self._sc = sc
        self.timeout = timeout
        self.connect_timeout = connect_timeout
        self.lost = False  #: the simulator went away mid-flight (stopped answering or ended the flight)
        self.bus = dds.Bus(domain_id)
        self._r_info = self.bus.reader(dds.SIM_INFO)
        self._r_state = self.bus.reader(dds.STATE)
        self._w_cmd = self.bus.writer(dds.COMMAND)
        self._w_rob = self.bus.writer(dds.ROBUSTNESS)
        self._w_scene = self.bus.writer(dds.SCENE)
        self.stats = NodeStats()
        infos: list[msg.SimInfo] = []

        def arrived() -> bool:
            infos.extend(m for m in self._r_info.take(0.0) if isinstance(m, msg.SimInfo))
            return bool(infos) or (alive is not None and not alive())

        dds.wait_until(arrived, connect_timeout)
        if not infos and alive is not None and not alive():
            raise BackendUnavailable("the simulator process exited before it served")
        if not infos:
            raise BackendUnavailable(
                f"no simulator on DDS domain {domain_id} within {connect_timeout:g} s "
                "(start one with: payloadstl sim SCENARIO)"
            )
        self.info = infos[-1]
        self.name = self.info.backend
        # in real time a late node skips states: fly then takes the time from each state
        self.clock_from_observation = self.info.mode == "realtime"
        self.dt = float(self.info.physics_dt)
        self.disturbances = frozenset(self.info.disturbances)
        if self.info.n_uavs != self.params.n_uavs or self.info.scenario != sc.name:
            raise BackendUnavailable(
                f"the simulator serves {self.info.scenario!r} with {self.info.n_uavs} UAVs, "
                f"this node flies {sc.name!r} with {self.params.n_uavs}"
            )
        self._seq = 0
        self._t = 0.0
        self._received = 0.0
        self._last_arrival: float | None = None

    def _await(self, seq: int) -> Observation:
        limit = max(self.timeout, self.connect_timeout) if seq <= self.WARMUP else self.timeout
        end = time.monotonic() + limit
        t_wait = time.monotonic()
        while True:
            left = end - time.monotonic()
            if left <= 0.0:
                self.lost = True
                raise SimulatorLost(f"the simulator stopped answering (no state for {limit:g} s)")
            got = [
                m
                for m in self._r_state.take(min(left, 0.1))
                if isinstance(m, msg.PlantState) and m.seq >= seq
            ]
            for m in got:
                if m.status == "end":
                    self.lost = True
                    raise SimulatorLost(
                        f"the simulator ended the flight at t = {m.header.stamp.seconds():.2f} s"
                    )
            if got:  # the newest: in real time a late node skips the states it missed
                m = max(got, key=lambda x: x.seq)
                self.stats.skipped += m.seq - seq
                self._seq = m.seq
                now = time.monotonic()
                self.stats.waits.append(now - t_wait)
                if self._last_arrival is not None:
                    self.stats.periods.append(now - self._last_arrival)
                self._last_arrival = self._received = now
                n = int(m.n_uavs)
                truth = state_of(m.truth, n)
                est = state_of(m.estimate, n) if len(m.estimate) else truth
                thrusts = np.asarray(m.rotor_thrusts, dtype=float).reshape(n, 4)
                self._t = m.header.stamp.seconds()
                return Observation(self._t, truth, est, thrusts, bool(m.contact))

    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        try:
            obs = self._await(0)
        except SimulatorLost as exc:  # before the flight: not a stop, an unavailable simulator
            raise BackendUnavailable(exc.what) from None
        if not (
            np.array_equal(obs.truth.position, state.position)
            and np.array_equal(obs.truth.rotation, state.rotation)
        ):
            raise BackendUnavailable(
                f"the simulator starts at {obs.truth.position.tolist()}, the scenario at "
                f"{state.position.tolist()}: is it serving the same scenario?"
            )
        return obs

    def step(self, command: UAVCommand, duration: float) -> Observation:
        self._w_cmd.write(command_msg(command, self._seq, self._t, duration))
        self.stats.computes.append(time.monotonic() - self._received)
        self._seq += 1
        return self._await(self._seq)

    def end(self) -> None:
        """Tell the simulator the flight is over (a command with duration 0)."""
        n = self.params.n_uavs
        self._w_cmd.write(command_msg(UAVCommand(np.zeros((n, 3)), np.zeros(n)), self._seq, self._t, 0.0))

    def publish_scene(self, compiled: CompiledBarrier) -> None:
        """The planned scene (latched; again after a re-plan in flight): the plan's stops, the
        obstacles (balls and boxes), the corridors' boxes, each tube's centre."""
        fragment = self._sc.fragment
        stops = list(dict.fromkeys((p.literal.center, p.literal.radius) for p in compiled.plans
                                   if isinstance(p.literal, Ball)))  # fmt: skip
        if not compiled.plans and fragment is not None:  # terms written out: the spec's stops
            stops = [(b.center, b.radius) for b in fragment.waypoints()]
        boxes: list[tuple[Box, bool]] = []
        for p in compiled.avoid:
            if isinstance(p.literal, OutsideBox):
                boxes.append(((p.literal.lo, p.literal.hi), False))
            elif isinstance(p.literal, InsideUnion):
                boxes += [(b, True) for b in p.literal.boxes]
        scene = scene_of_terms(term.to_dict() for term in compiled.barrier.terms)
        obstacles = [(ob.center, ob.radius) for ob in scene.obstacles]
        tubes = [tube.points() for tube in scene.tubes]
        self._w_scene.write(scene_markers(stops, obstacles, tubes, boxes))

    def publish_robustness(self, t: float, v: OnlineValue, b: float) -> None:
        self._w_rob.write(msg.Robustness(msg.Header(msg.Time.of(t), "world"), v.lo, v.hi, v.verdict, b))


def fly_node(
    sc: Scenario,
    domain_id: int = 0,
    timeout: float = 5.0,
    connect_timeout: float = 30.0,
    alive: Callable[[], bool] | None = None,
) -> tuple[Flight, RemoteBackend]:
    """Fly ``sc`` against the simulator serving on ``domain_id``; the flight and the backend
    (its ``info`` and ``stats``)."""
    remote = RemoteBackend(sc, domain_id, timeout, connect_timeout, alive)
    try:
        flight = fly(sc, remote, on_step=remote.publish_robustness, on_plan=remote.publish_scene)
    finally:
        with contextlib.suppress(Exception):
            remote.end()
    return flight, remote


__all__ = ["NodeStats", "RemoteBackend", "SimulatorLost", "fly_node"]
