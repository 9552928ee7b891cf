"""Simulation speed: the 90 s delivery on both backends against a bare MuJoCo loop, same run.

``payloadstl bench speed``: the reference is a bare loop of MuJoCo RK4 steps of the same
18-DoF model with the UAV forces written from Python every step (no autopilots, rotors,
sensors or controller). Each mission is flown with the compiled 1 kHz path and with the
pure-Python reference; the ratios are wall time over the bare loop's. JIT compile time is
measured in fresh processes: cold (empty numba cache) and warm (cache filled).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from payloadstl.control.command import UAVCommand
from payloadstl.flight import fly
from payloadstl.model import PayloadState
from payloadstl.params import SystemParams
from payloadstl.scenario import Scenario, load_scenario
from payloadstl.sim import kernels


@dataclass(frozen=True)
class SpeedResult:
    """Wall seconds and real-time factors; ratios to the bare MuJoCo loop of the same duration."""

    duration_s: float
    bare_mujoco_s: float
    mujoco_s: float
    mujoco_reference_s: float
    analytic_s: float
    analytic_reference_s: float
    mujoco_robustness: float
    analytic_robustness: float
    jit_cold_s: float | None
    jit_warm_s: float | None
    scaling: dict[int, float] = field(default_factory=dict)  # N -> analytic physics real-time factor

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        d = self.duration_s
        bare = self.bare_mujoco_s

        def row(name: str, wall: float) -> str:
            ratio = wall / bare
            return f"  {name:<38} {wall:7.2f} s  {d / wall:6.1f}x real time  {ratio:5.2f}x bare MuJoCo"

        numba = "on" if kernels.AVAILABLE else "missing"
        out = [
            f"speed: the {d:g} s delivery, N = 4, 1 ms physics (numba {numba})",
            row("bare MuJoCo loop (forces from Python)", bare),
            row("MuJoCo mission, compiled", self.mujoco_s),
            row("MuJoCo mission, pure-Python reference", self.mujoco_reference_s),
            row("analytic mission, compiled", self.analytic_s),
            row("analytic mission, pure-Python reference", self.analytic_reference_s),
            f"  speed-up of the compiled path: MuJoCo x{self.mujoco_reference_s / self.mujoco_s:.1f}, "
            f"analytic x{self.analytic_reference_s / self.analytic_s:.1f}",
            f"  missions per hour on one core: MuJoCo {3600 / self.mujoco_s:,.0f}, "
            f"analytic {3600 / self.analytic_s:,.0f}",
            f"  robustness (compiled = reference): MuJoCo {self.mujoco_robustness:+.6f} m, "
            f"analytic {self.analytic_robustness:+.6f} m",
        ]
        if self.jit_cold_s is not None:
            out.append(f"  JIT compile: cold {self.jit_cold_s:.1f} s, warm start {self.jit_warm_s:.2f} s")
        if self.scaling:
            out.append(
                "  analytic physics (hover command) real-time factor by N: "
                + ", ".join(f"N={n}: {rt:.0f}x" for n, rt in self.scaling.items())
            )
        return out


def _bare_mujoco(duration: float) -> float:
    from payloadstl.sim.mujoco import MuJoCoBackend

    params = SystemParams.paper()
    backend = MuJoCoBackend(params, compiled=False)
    backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))
    mujoco, m, d = backend.mujoco, backend.model, backend.data
    share = params.hover_thrust() / 4
    body = backend.uav_body
    t0 = time.perf_counter()
    for _ in range(round(duration / backend.dt)):
        d.xfrc_applied[body] = [(0.0, 0.0, share, 0.0, 0.0, 0.0)] * 4
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def _fly(sc: Scenario, backend_name: str, compiled: bool) -> tuple[float, float]:
    from payloadstl.flight import scene_of
    from payloadstl.sim.analytic import AnalyticBackend
    from payloadstl.stl import check

    if backend_name == "mujoco":
        from payloadstl.sim.mujoco import MuJoCoBackend
        from payloadstl.sim.sensors import SensorSuite

        dt = sc.backend.dt
        backend = MuJoCoBackend(
            sc.params,
            dt=dt,
            air=sc.air,
            sensors=SensorSuite(sc.sensors, dt),
            scene=scene_of(sc),
            compiled=compiled,
        )
    else:
        backend = AnalyticBackend(sc.params, dt=sc.backend.dt, compiled=compiled)  # type: ignore[assignment]
    t0 = time.perf_counter()
    flight = fly(sc, backend)
    wall = time.perf_counter() - t0
    return wall, check(sc.formula, flight.trace).robustness


def _jit_times() -> tuple[float | None, float | None]:
    """Seconds to import and run one compiled period in a fresh process: empty cache, then filled."""
    if not kernels.AVAILABLE:
        return None, None
    code = (
        "import time; t0 = time.perf_counter()\n"
        "from payloadstl.sim.analytic import AnalyticBackend\n"
        "from payloadstl.params import SystemParams\nfrom payloadstl.model import PayloadState\n"
        "from payloadstl.control.command import UAVCommand\nimport numpy as np\n"
        "p = SystemParams.paper(); b = AnalyticBackend(p); b.reset(PayloadState.hover(p))\n"
        "b.step(UAVCommand(np.tile([0, 0, 9.0], (4, 1)), np.zeros(4)), 0.02)\n"
        "print(time.perf_counter() - t0)\n"
    )
    times = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            times.append(float(out.stdout.strip().splitlines()[-1]))
    return times[0], times[1]


def _scaling(quick: bool) -> dict[int, float]:
    from payloadstl.sim.analytic import AnalyticBackend

    out = {}
    for n in (2, 4, 8, 16):
        params = SystemParams.regular(n, 0.35 + 0.03 * n)
        backend = AnalyticBackend(params)
        backend.reset(PayloadState.hover(params, (0.0, 0.0, 1.0)))
        share = params.total_mass * params.gravity / n
        cmd = UAVCommand(np.tile([0.0, 0.0, share], (n, 1)), np.zeros(n))
        backend.step(cmd, 0.02)  # compile
        periods = 100 if quick else 500
        t0 = time.perf_counter()
        for _ in range(periods):
            backend.step(cmd, 0.02)
        out[n] = periods * 0.02 / (time.perf_counter() - t0)
    return out


def run_speed_bench(quick: bool = False) -> SpeedResult:
    """Time the delivery on both backends, compiled and reference, beside a bare MuJoCo loop."""
    duration = 20.0 if quick else 90.0
    sc = load_scenario("delivery", [f"duration={duration:g}"])
    _fly(load_scenario("delivery", ["duration=1"]), "analytic", True)  # JIT warm-up outside the timings
    _fly(load_scenario("delivery", ["duration=1"]), "mujoco", True)
    bare = _bare_mujoco(duration)
    mj, mj_rho = _fly(sc, "mujoco", True)
    mj_ref, mj_ref_rho = _fly(sc, "mujoco", False)
    an, an_rho = _fly(sc, "analytic", True)
    an_ref, an_ref_rho = _fly(sc, "analytic", False)
    if mj_rho != mj_ref_rho or an_rho != an_ref_rho:
        raise RuntimeError(
            f"compiled and reference flights differ: {mj_rho} {mj_ref_rho} {an_rho} {an_ref_rho}"
        )
    cold, warm = _jit_times()
    return SpeedResult(duration, bare, mj, mj_ref, an, an_ref, mj_rho, an_rho, cold, warm, _scaling(quick))
