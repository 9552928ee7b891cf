"""MuJoCo benchmark: the 90 s delivery with rotors and sensors (no video), and raw physics."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from payloadstl.control.command import UAVCommand
from payloadstl.flight import fly
from payloadstl.model import PayloadState
from payloadstl.params import SystemParams
from payloadstl.scenario import load_scenario
from payloadstl.sim.mujoco import MuJoCoBackend


@dataclass(frozen=True)
class MuJoCoBenchResult:
    """Wall seconds of the mission, its real-time factor, and mj_step rates (steps/s)."""

    mission_wall_s: float
    mission_real_time_factor: float
    mission_robustness: float | None
    physics_steps_per_s: float
    physics_with_autopilots_steps_per_s: float

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        return [
            "MuJoCo: delivery mission, 90 s, rotors + drag + GPS/IMU + estimator, no video",
            f"  wall {self.mission_wall_s:.2f} s  ({self.mission_real_time_factor:.1f}x real time), "
            f"robustness {self.mission_robustness:+.3f} m"
            + (
                ""
                if self.mission_robustness is not None and self.mission_robustness > -1e300
                else " (quick: spec longer than the run)"
            ),
            f"  physics only (mj_step, RK4 1 ms, 18 DoF): {self.physics_steps_per_s:,.0f} steps/s "
            f"({self.physics_steps_per_s / 1000:.1f}x real time)",
            "  physics + autopilots + rotor model:      "
            f"{self.physics_with_autopilots_steps_per_s:,.0f} steps/s",
        ]


def run_mujoco_bench(quick: bool = False) -> MuJoCoBenchResult:
    """Fly the delivery once (``quick``: 20 s) and time raw physics."""
    from payloadstl.stl import check

    sc = load_scenario("delivery", ["duration=20"] if quick else [])
    fly(load_scenario("delivery", ["duration=0.1"]))  # JIT compile, not timed
    result = fly(sc)
    rho = check(sc.formula, result.trace).robustness
    params = SystemParams.paper()
    backend = MuJoCoBackend(params)
    backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))
    mujoco, m, d = backend.mujoco, backend.model, backend.data
    n = 2000 if quick else 10000
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    raw = n / (time.perf_counter() - t0)
    backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))
    cmd = UAVCommand(np.tile([0.0, 0.0, params.hover_thrust() / 4], (4, 1)), np.zeros(4))
    t0 = time.perf_counter()
    steps = 0
    while steps < n:
        backend.step(cmd, 0.02)
        steps += 20
    full = steps / (time.perf_counter() - t0)
    return MuJoCoBenchResult(result.wall_s, sc.duration / result.wall_s, rho, raw, full)
