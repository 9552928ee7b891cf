"""Analytic simulator benchmark: wall time per simulated second, N = 4 and N = 16."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from payloadstl.control.allocation import make_allocation
from payloadstl.control.command import UAVCommand
from payloadstl.model import PayloadState
from payloadstl.params import SystemParams
from payloadstl.sim.analytic import AnalyticBackend


@dataclass(frozen=True)
class ModelBenchResult:
    """Milliseconds of wall time per simulated second (median of repeats); RT = 1000 / ms."""

    n4_ms_per_s: float
    n4_real_time_factor: float
    n16_ms_per_s: float
    n16_real_time_factor: float
    n4_dt2ms_real_time_factor: float
    physics_steps_per_s_n4: float

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        return [
            "Analytic simulator with UAV inner loops and rotor lag, 1 ms RK4, 50 Hz commands",
            f"  N = 4 : {self.n4_ms_per_s:7.1f} ms per simulated s  "
            f"({self.n4_real_time_factor:.1f}x real time, "
            f"{self.physics_steps_per_s_n4:,.0f} physics steps/s)",
            f"  N = 16: {self.n16_ms_per_s:7.1f} ms per simulated s  "
            f"({self.n16_real_time_factor:.1f}x real time)",
            f"  N = 4 with a 2 ms physics step: {self.n4_dt2ms_real_time_factor:.1f}x real time",
        ]


def _ms_per_sim_second(params: SystemParams, seconds: float, dt: float, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        backend = AnalyticBackend(params, dt=dt)
        alloc = make_allocation(backend.model, "6dof")
        obs = backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))
        goal = np.array([1.0, 1.0, 2.0])
        backend.step(UAVCommand(alloc.forces(obs.estimate, np.zeros(3)), np.zeros(params.n_uavs)), 0.02)
        obs = backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))  # JIT compiled: not timed
        t0 = time.perf_counter()
        for _ in range(round(seconds / 0.02)):
            s = obs.estimate
            v = np.clip(goal - s.position - 2.0 * s.velocity, -2, 2)
            obs = backend.step(UAVCommand(alloc.forces(s, v), np.zeros(params.n_uavs)), 0.02)
        times.append((time.perf_counter() - t0) / seconds * 1e3)
    return float(np.median(times))


def run_model_bench(quick: bool = False) -> ModelBenchResult:
    """Fly a short PD manoeuvre and time it (allocation at 50 Hz included)."""
    seconds = 1.0 if quick else 3.0
    repeat = 1 if quick else 3
    n4 = _ms_per_sim_second(SystemParams.paper(), seconds, 1e-3, repeat)
    n16 = _ms_per_sim_second(SystemParams.regular(16, radius=0.8), seconds, 1e-3, repeat)
    n4_2 = _ms_per_sim_second(SystemParams.paper(), seconds, 2e-3, repeat)
    return ModelBenchResult(
        n4_ms_per_s=n4,
        n4_real_time_factor=1000.0 / n4,
        n16_ms_per_s=n16,
        n16_real_time_factor=1000.0 / n16,
        n4_dt2ms_real_time_factor=1000.0 / n4_2,
        physics_steps_per_s_n4=1000.0 * 1000.0 / n4,
    )
