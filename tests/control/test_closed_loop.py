"""Closed loops on the analytic simulator: inner loops, rotors, allocation, PD flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.control.allocation import make_allocation
from payloadstl.control.command import UAVCommand
from payloadstl.control.uav_attitude import InnerLoop, mix
from payloadstl.model import PayloadState
from payloadstl.model.linearization import tilt_deg
from payloadstl.model.rigid_body import euler_zyx_to_matrix, quat_to_matrix
from payloadstl.model.rotors import RotorBank, unmix
from payloadstl.params import SystemParams
from payloadstl.sim.analytic import AnalyticBackend

PAPER = SystemParams.paper()


def fly(params, start_state, goal, seconds, allocation="6dof", kp=1.0, kd=2.0, vmax=2.0):
    """50 Hz PD in v toward ``goal``; returns (times, positions, roll angles deg, backend)."""
    backend = AnalyticBackend(params)
    alloc = make_allocation(backend.model, allocation)
    obs = backend.reset(start_state)
    goal = np.asarray(goal, dtype=float)
    times, positions, rolls, thrusts = [], [], [], []
    for _ in range(round(seconds / 0.02)):
        s = obs.estimate
        v = np.clip(kp * (goal - s.position) - kd * s.velocity, -vmax, vmax)
        obs = backend.step(UAVCommand(alloc.forces(s, v), np.zeros(params.n_uavs)), 0.02)
        times.append(obs.t)
        positions.append(obs.truth.position)
        rolls.append(math.degrees(obs.truth.euler[0]))
        thrusts.append(obs.rotor_thrusts)
    return np.array(times), np.array(positions), np.array(rolls), np.array(thrusts)


def test_mixer_inverts():
    rotor = PAPER.uavs[0].rotor
    f = mix(rotor, 9.0, 0.1, -0.2, 0.03)
    assert np.allclose(unmix(rotor, f), (9.0, 0.1, -0.2, 0.03))


def test_inner_loop_reaches_commanded_thrust_direction():
    """One free UAV (attitude only): body z turns onto a 20 deg tilted force within 0.5 s."""
    uav = PAPER.uavs[0]
    loop = InnerLoop(uav)
    rotors = RotorBank([uav])
    rotors.set_thrusts([[2.0] * 4])
    from payloadstl.model import PayloadModel

    model = PayloadModel(SystemParams(uavs=(uav,)))
    x = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    tilt = math.radians(20)
    force = [8.0 * math.sin(tilt), 0.0, 8.0 * math.cos(tilt)]
    for _ in range(500):
        cmd = loop.rotor_thrusts(x, force, 0.0)
        _, tx, ty, tz = unmix(uav.rotor, rotors.thrusts()[0])
        x = model.step_uav_flat(0, x, (tx, ty, tz), 1e-3)
        rotors.step([cmd], 1e-3)
    z_axis = quat_to_matrix(np.array(x[:4]))[:, 2]
    angle = math.degrees(math.acos(np.dot(z_axis, np.array(force) / np.linalg.norm(force))))
    assert angle < 1.0
    thrust = unmix(uav.rotor, rotors.thrusts()[0])[0]
    assert thrust == pytest.approx(8.0, rel=0.02)


def test_rotor_limits_respected():
    uav = PAPER.uavs[0]
    loop = InnerLoop(uav)
    x = [math.cos(0.3), math.sin(0.3), 0.0, 0.0, 3.0, -2.0, 1.0]
    for force in ([0, 0, 500.0], [100.0, -50.0, 10.0], [0, 0, -50.0], [0.0, 0.0, 0.0]):
        cmd = loop.rotor_thrusts(x, force, 0.7)
        assert all(0.0 <= f <= uav.rotor.max_thrust for f in cmd)
    rotors = RotorBank([uav])
    for _ in range(200):
        rotors.step([[1e3] * 4], 1e-3)
    assert max(rotors.speeds[0]) <= uav.rotor.max_rotor_speed + 1e-9


def test_rotor_lag_is_asymmetric():
    uav = PAPER.uavs[0]
    up, down = RotorBank([uav]), RotorBank([uav])
    up.set_thrusts([[1.0] * 4])
    down.set_thrusts([[5.0] * 4])
    w_lo, w_hi = up.speeds[0][0], down.speeds[0][0]
    for _ in range(13):  # 12.5 ms ~ one time constant up
        up.step([[5.0] * 4], 1e-3)
        down.step([[1.0] * 4], 1e-3)
    frac_up = (up.speeds[0][0] - w_lo) / (w_hi - w_lo)
    frac_down = (w_hi - down.speeds[0][0]) / (w_hi - w_lo)
    assert frac_up == pytest.approx(1 - math.exp(-13 / 12.5), abs=0.01)
    assert frac_down == pytest.approx(1 - math.exp(-13 / 25), abs=0.01)


def test_pd_flight_reaches_and_holds_goal():
    t, pos, _, thrusts = fly(PAPER, PayloadState.hover(PAPER, (0, 0, 1)), (5, 5, 5), 20.0)
    hold = t >= 12.0
    err = np.linalg.norm(pos[hold] - np.array([5, 5, 5]), axis=1)
    assert err.max() < 0.05
    assert thrusts.max() <= PAPER.uavs[0].rotor.max_thrust + 1e-9


def _rolled(params, deg):
    r = euler_zyx_to_matrix(math.radians(deg), 0.0, 0.0)
    s = PayloadState.hover(params, (0, 0, 1))
    return s.replace(rotation=r, uav_rotations=np.repeat(r[None], params.n_uavs, axis=0))


def test_six_dof_levels_a_rolled_payload_paper_allocation_oscillates():
    start = _rolled(PAPER, 10.0)
    t, _, roll6, _ = fly(PAPER, start, (0, 0, 1), 20.0, "6dof")
    assert abs(roll6[t >= 4.0]).max() < 0.1  # levelled in ~3 s
    t, _, rollp, _ = fly(PAPER, start, (0, 0, 1), 20.0, "translational")
    late = rollp[t >= 8.0]
    assert abs(late).max() > 8.0  # still swinging +-10 deg after 8 s: undamped zero dynamics
    crossings = t[1:][np.diff(np.sign(rollp)) != 0]
    period = 2 * np.mean(np.diff(crossings))
    assert 7.0 < period < 9.5


@pytest.mark.parametrize("n", [3, 6])
def test_other_fleet_sizes_fly(n):
    params = SystemParams.regular(n)
    t, pos, _, _ = fly(params, PayloadState.hover(params, (0, 0, 1)), (2, -1, 3), 15.0)
    err = np.linalg.norm(pos[t >= 10.0] - np.array([2, -1, 3]), axis=1)
    assert err.max() < 0.05


def test_tilt_helper():
    assert tilt_deg(_rolled(PAPER, 10.0)) == pytest.approx(10.0)
