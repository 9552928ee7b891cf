"""Simulation speed: the 90 s delivery on both backends against a bare MuJoCo loop, same run.

``payloadstl bench speed``: the reference is a bare loop of MuJoCo RK4 steps of the same
18-DoF model with the UAV forces written from Python every step (no autopilots, rotors,
sensors or controller). Each mission is flown with the compiled 1 kHz path and with the
pure-Python reference; the ratios are wall time over the bare loop's. JIT compile time is
measured in fresh processes: cold (empty numba cache, the shipped kernels off: every kernel
compiled), shipped (empty numba cache, the shipped kernels of :mod:`payloadstl.prebuilt` put
in place: what a fresh install does) and warm (cache filled).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

import payloadstl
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
    #: the delivery-guarantee profile (Dryden, drag, faults, latency, GPS/IMU, estimator), MuJoCo, compiled
    guarantee_s: float | None = None
    guarantee_robustness: float | None = None
    #: the 50 Hz controller step (force QP, delivery spec, N = 4), us
    controller_p50_us: float | None = None
    controller_p99_us: float | None = None
    #: a guarantee campaign on 2 workers: runs, wall s (200 extrapolated from it)
    campaign_runs: int = 0
    campaign_s: float | None = None
    #: largest |robustness difference| compiled vs pure-Python reference (rounding of the estimator)
    reference_diff: float = 0.0
    #: a 1 s delivery flight (analytic) in a fresh process, s: empty numba cache (every kernel
    #: of a flight compiled, the fused controller step included), then filled
    flight_cold_s: float | None = None
    flight_warm_s: float | None = None
    #: the same flight in a fresh process with an empty cache and the shipped kernels (a fresh
    #: install), s; None when they do not fit this install (``shipped_reason`` says why)
    flight_shipped_s: float | None = None
    shipped_reason: str = ""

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
            *([row("MuJoCo guarantee profile, compiled", self.guarantee_s)] if self.guarantee_s else []),
            row("MuJoCo mission, pure-Python reference", self.mujoco_reference_s),
            row("analytic mission, compiled", self.analytic_s),
            row("analytic mission, pure-Python reference", self.analytic_reference_s),
            f"  speed-up of the compiled path: MuJoCo x{self.mujoco_reference_s / self.mujoco_s:.1f}, "
            f"analytic x{self.analytic_reference_s / self.analytic_s:.1f}",
            f"  missions per hour on one core: MuJoCo {3600 / self.mujoco_s:,.0f}, "
            f"analytic {3600 / self.analytic_s:,.0f}",
            f"  robustness (compiled vs reference, |diff| <= {self.reference_diff:.1e} m): MuJoCo "
            f"{self.mujoco_robustness:+.6f} m, analytic {self.analytic_robustness:+.6f} m",
        ]
        if self.controller_p50_us is not None:
            out.append(f"  controller step (force QP, N = 4): p50 {self.controller_p50_us:.1f} us, "
                       f"p99 {self.controller_p99_us:.1f} us")  # fmt: skip
        if self.guarantee_s:
            out.append(f"  guarantee missions per hour on one core: {3600 / self.guarantee_s:,.0f}")
        if self.campaign_s is not None and self.campaign_runs:
            per = self.campaign_s / self.campaign_runs
            out.append(
                f"  guarantee campaign, 2 workers: {self.campaign_runs} runs in {self.campaign_s:.1f} s "
                f"(200 runs: about {200 * per / 60:.1f} min, start-up paid once)"
            )
        if self.jit_cold_s is not None:
            out.append(
                f"  JIT compile (import + one physics period): cold {self.jit_cold_s:.1f} s, "
                f"warm start {self.jit_warm_s:.2f} s"
            )
        if self.flight_cold_s is not None:
            shipped = (
                f"shipped kernels {self.flight_shipped_s:.2f} s"
                if self.flight_shipped_s is not None
                else f"shipped kernels not used ({self.shipped_reason})"
            )
            out.append(
                f"  first flight in a fresh process (1 s delivery, every kernel): "
                f"cold (all compiled) {self.flight_cold_s:.1f} s, {shipped}, "
                f"warm {self.flight_warm_s:.2f} s"
            )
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


_FLIGHT_PROBE = (
    "import time; t0 = time.perf_counter()\n"
    "from payloadstl.scenario import load_scenario\nfrom payloadstl.flight import fly\n"
    "fly(load_scenario('delivery', ['backend.name=analytic', 'duration=1']))\n"
    "print(time.perf_counter() - t0)\n"
)


def _jit_times(code: str | None = None, shipped: bool = False) -> tuple[float | None, float | None]:
    """Seconds to import and run one compiled period (or ``code``) in a fresh process: empty
    numba cache, then filled; the shipped kernels (:mod:`payloadstl.prebuilt`) off, or on
    (``shipped``: the first run is a fresh install's)."""
    if not kernels.AVAILABLE:
        return None, None
    code = code or (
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
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "PAYLOADSTL_PREBUILT")}
        env["NUMBA_CACHE_DIR"] = cache
        if not shipped:
            env["PAYLOADSTL_PREBUILT"] = "0"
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
    # the compiled estimator sums in another order than numpy's matrix products: rounding only
    # (a quick 20 s flight ends before the delivery's windows close: -inf on both, equal)
    diff = max(0.0 if a == b else abs(a - b) for a, b in ((mj_rho, mj_ref_rho), (an_rho, an_ref_rho)))
    if not diff <= 1e-9:
        raise RuntimeError(
            f"compiled and reference flights differ: {mj_rho} {mj_ref_rho} {an_rho} {an_ref_rho}"
        )
    cold, warm = _jit_times()
    f_cold, f_warm = _jit_times(_FLIGHT_PROBE)
    f_shipped = _jit_times(_FLIGHT_PROBE, shipped=True)[0] if payloadstl.PREBUILT.used else None
    g_sc = load_scenario("delivery-guarantee", [f"duration={duration:g}"])
    g_s, g_rho = _fly_profile(g_sc)
    c50, c99 = _controller_step(quick)
    runs = 6 if quick else 20
    camp = _campaign_wall(runs)
    return SpeedResult(
        duration, bare, mj, mj_ref, an, an_ref, mj_rho, an_rho, cold, warm, _scaling(quick),
        g_s, g_rho, c50, c99, runs, camp, diff, f_cold, f_warm, f_shipped, payloadstl.PREBUILT.reason,
    )  # fmt: skip


def _fly_profile(sc: Scenario) -> tuple[float, float]:
    """A scenario as flown by payloadstl run (its own backend and disturbances), compiled."""
    from payloadstl.flight import backend_for
    from payloadstl.stl import check

    backend = backend_for(sc)
    t0 = time.perf_counter()
    flight = fly(sc, backend)
    return time.perf_counter() - t0, check(sc.formula, flight.trace).robustness


def _controller_step(quick: bool) -> tuple[float, float]:
    from payloadstl.bench import controller as bc
    from payloadstl.flight import build_barrier, flight_accel_limit

    sc = load_scenario("delivery")
    barrier = build_barrier(sc, flight_accel_limit(sc)).barrier
    states = bc.sample_states(quick)
    ctl = bc.force_controller(sc.params, barrier, sc)
    bc.time_controller(ctl, states[:50], 1)  # warm
    return bc.percentiles(bc.time_controller(ctl, states, 1 if quick else 3))


def _campaign_wall(runs: int) -> float | None:
    """Wall seconds of ``payloadstl campaign delivery-guarantee --runs RUNS`` on 2 workers."""
    try:
        import distributed  # noqa: F401

        from payloadstl.campaign import CampaignSpec, Distribution, run_campaign
    except ImportError:
        return None
    vary = tuple(Distribution.parse(v) for v in load_scenario("delivery-guarantee").campaign.vary)
    spec = CampaignSpec(scenario="delivery-guarantee", runs=runs, vary=vary)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        run_campaign(spec, Path(out) / "c", workers=2, keep_worst=0, figures=False)
        return time.perf_counter() - t0
