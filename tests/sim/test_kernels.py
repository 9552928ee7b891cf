"""The compiled 1 kHz path equals the pure-Python reference (analytic and MuJoCo backends)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from payloadstl.control.command import UAVCommand
from payloadstl.model import PayloadState
from payloadstl.model.rigid_body import euler_zyx_to_matrix
from payloadstl.params import SystemParams
from payloadstl.sim import kernels
from payloadstl.sim.analytic import AnalyticBackend

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed")


def _random_state(params: SystemParams, rng: np.random.Generator) -> PayloadState:
    s = PayloadState.hover(params, tuple(rng.normal(size=3)))
    uav_r = np.array([euler_zyx_to_matrix(*rng.normal(scale=0.3, size=3)) for _ in params.uavs])
    return s.replace(
        rotation=euler_zyx_to_matrix(*rng.normal(scale=0.2, size=3)),
        velocity=rng.normal(size=3),
        angular_velocity=rng.normal(scale=0.5, size=3),
        uav_rotations=uav_r,
        uav_angular_velocities=rng.normal(scale=0.5, size=(params.n_uavs, 3)),
    )


def _command(params: SystemParams, rng: np.random.Generator) -> UAVCommand:
    share = params.total_mass * params.gravity / params.n_uavs
    forces = np.tile([0.0, 0.0, share], (params.n_uavs, 1)) + rng.normal(scale=4.0, size=(params.n_uavs, 3))
    return UAVCommand(forces, rng.normal(scale=0.3, size=params.n_uavs))


def _flat(obs) -> np.ndarray:
    t = obs.truth
    return np.concatenate(
        [t.position, t.rotation.ravel(), t.velocity, t.angular_velocity, t.uav_rotations.ravel(),
         t.uav_angular_velocities.ravel(), obs.rotor_thrusts.ravel()]
    )  # fmt: skip


@pytest.mark.parametrize("n", [3, 4, 6])
def test_compiled_analytic_step_equals_the_reference(n):
    params = SystemParams.regular(n, 0.4) if n != 4 else SystemParams.paper()
    rng = np.random.default_rng(n)
    for _ in range(5):
        state = _random_state(params, rng)
        fault = (0.7, 0.02, 1, 2)  # rotor 3 of UAV 2 at 70 % from the second period
        ref = AnalyticBackend(params, compiled=False, fault=fault)
        fast = AnalyticBackend(params, compiled=True, fault=fault)
        assert fast.compiled and not ref.compiled
        ref.reset(state)
        fast.reset(state)
        for _ in range(3):  # three control periods with saturating commands
            cmd = _command(params, rng)
            a, b = ref.step(cmd, 0.02), fast.step(cmd, 0.02)
            assert a.t == b.t
            np.testing.assert_allclose(_flat(b), _flat(a), rtol=0, atol=1e-12)


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco not installed")
@pytest.mark.parametrize("n", [3, 4, 6])
def test_compiled_mujoco_step_equals_the_reference(n):
    from payloadstl.sim.mujoco import MuJoCoBackend
    from payloadstl.sim.options import AirOptions

    params = SystemParams.regular(n, 0.4) if n != 4 else SystemParams.paper()
    rng = np.random.default_rng(10 + n)
    air = AirOptions(wind=(2.0, -1.0, 0.5), gust_sigma=0.5)
    state = _random_state(params, rng)
    ref = MuJoCoBackend(params, air=air, compiled=False, fault=(0.7, 0.02, 0, 1))
    fast = MuJoCoBackend(params, air=air, compiled=True, fault=(0.7, 0.02, 0, 1))
    ref.reset(state, seed=3)
    fast.reset(state, seed=3)
    for _ in range(3):
        cmd = _command(params, rng)
        a, b = ref.step(cmd, 0.02), fast.step(cmd, 0.02)
        np.testing.assert_allclose(_flat(b), _flat(a), rtol=0, atol=1e-12)


def _estimate(obs) -> np.ndarray:
    e = obs.estimate
    return np.concatenate([e.position, e.velocity, e.rotation.ravel(), e.angular_velocity])


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco not installed")
@pytest.mark.parametrize("outage", [False, True])
def test_compiled_mujoco_with_sensors_equals_the_reference(outage):
    """The fused 1 kHz kernel (IMU sample, gust, wrenches, drag) and the compiled estimator give
    the numpy reference's truth and estimate, in normal flight (moderate commands, no
    saturation) over 60 control periods with GPS fixes (or an outage) and gusts."""
    from payloadstl.sim.mujoco import MuJoCoBackend
    from payloadstl.sim.options import AirOptions, DisturbanceSection, SensorOptions
    from payloadstl.sim.sensors import SensorSuite

    params = SystemParams.paper()
    air = AirOptions(wind=(2.0, -1.0, 0.5), gust_sigma=0.5)
    dist = DisturbanceSection(gps_outage_start=0.3, gps_outage_duration=0.4) if outage else None
    rng = np.random.default_rng(7)
    backends = [
        MuJoCoBackend(params, air=air, compiled=c, sensors=SensorSuite(SensorOptions(), 1e-3, dist))
        for c in (False, True)
    ]
    state = PayloadState.hover(params, (0.5, -0.2, 3.0), yaw=0.2)
    for b in backends:
        b.reset(state, seed=5)
    share = params.total_mass * params.gravity / params.n_uavs
    for _ in range(60):
        forces = np.tile([0.0, 0.0, share], (params.n_uavs, 1)) + rng.normal(
            scale=0.5, size=(params.n_uavs, 3)
        )
        cmd = UAVCommand(forces, np.full(params.n_uavs, 0.2))
        a, b = (be.step(cmd, 0.02) for be in backends)
        np.testing.assert_allclose(_flat(b), _flat(a), rtol=0, atol=1e-10)
        np.testing.assert_allclose(_estimate(b), _estimate(a), rtol=0, atol=1e-10)
    ref, fast = backends[0].sensors, backends[1].sensors
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(fast.imu_specific_force, ref.imu_specific_force, rtol=0, atol=1e-9)
    assert np.abs(_estimate(b) - np.concatenate([b.truth.position, b.truth.velocity, b.truth.rotation.ravel(),
                                                 b.truth.angular_velocity])).max() > 1e-4  # fmt: skip


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco not installed")
def test_the_whole_compiled_loop_equals_the_per_step_loop():
    """kernels.mujoco_run (MuJoCo's C mj_step called from numba) and the per-step loop (taken
    with a frame hook, for video) fly the same states, bit for bit, sensors and gusts on."""
    from payloadstl.sim.mujoco import MuJoCoBackend, _mj_step_c
    from payloadstl.sim.options import AirOptions, SensorOptions
    from payloadstl.sim.sensors import SensorSuite

    pytest.importorskip("mujoco")
    import mujoco

    assert _mj_step_c(mujoco) is not None  # the wheel's libmujoco is found
    params = SystemParams.paper()
    air = AirOptions(wind=(1.0, 0.5, 0.0), gust_sigma=0.4)
    backends = [MuJoCoBackend(params, air=air, sensors=SensorSuite(SensorOptions(), 1e-3)) for _ in range(2)]
    frames = []
    backends[1].frame_hook = lambda t, d: frames.append(t)
    state = PayloadState.hover(params, (0.0, 0.0, 2.0))
    rng = np.random.default_rng(4)
    for b in backends:
        b.reset(state, seed=9)
    for _ in range(30):
        cmd = _command(params, rng)
        a, b = (be.step(cmd, 0.02) for be in backends)
        assert np.array_equal(_flat(a), _flat(b)) and np.array_equal(_estimate(a), _estimate(b))
    assert len(frames) == 600


def test_a_rotor_fault_loses_thrust():
    params = SystemParams.paper()
    b = AnalyticBackend(params, fault=(0.5, 0.0, 0, 0))
    b.reset(PayloadState.hover(params))
    obs = b.step(UAVCommand(np.tile([0.0, 0.0, 9.0], (4, 1)), np.zeros(4)), 0.02)
    healthy = obs.rotor_thrusts[1, 0]
    assert obs.rotor_thrusts[0, 0] == pytest.approx(0.5 * healthy, rel=0.2)
