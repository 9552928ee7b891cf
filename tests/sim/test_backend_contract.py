"""One contract for every registered backend (the Backend protocol, as the flight uses it)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from payloadstl.control.command import UAVCommand
from payloadstl.model import PayloadState
from payloadstl.params import SystemParams
from payloadstl.sim.backend import BACKENDS, BackendSetup, make_backend
from payloadstl.sim.options import AirOptions, BackendSection, SensorOptions

PAPER = SystemParams.paper()


def _backend(name: str, ideal_sensors: bool = True):
    if name == "mujoco" and importlib.util.find_spec("mujoco") is None:
        pytest.skip("mujoco not installed")
    setup = BackendSetup(PAPER, BackendSection(name=name), SensorOptions(ideal=ideal_sensors), AirOptions())
    return make_backend(setup)


def _hover_command(params: SystemParams) -> UAVCommand:
    share = params.total_mass * params.gravity / params.n_uavs
    return UAVCommand(np.tile([0.0, 0.0, share], (params.n_uavs, 1)), np.zeros(params.n_uavs))


@pytest.mark.parametrize("name", BACKENDS.names())
def test_protocol_attributes(name):
    b = _backend(name)
    assert b.name == name and b.params is PAPER and b.dt > 0
    assert isinstance(b.renders, bool) and b.frame_hook is None


@pytest.mark.parametrize("name", BACKENDS.names())
def test_hover_holds_and_time_advances_exactly(name):
    b = _backend(name)
    start = PayloadState.hover(PAPER, (1.0, -2.0, 3.0))
    obs = b.reset(start, seed=0)
    assert obs.t == 0.0
    cmd = _hover_command(PAPER)
    for k in range(1, 51):  # 1 s at 50 Hz
        obs = b.step(cmd, 0.02)
        assert obs.t == pytest.approx(0.02 * k, abs=1e-12)
    assert np.max(np.abs(obs.truth.position - start.position)) < 1e-3
    assert np.max(np.abs(obs.truth.velocity)) < 1e-3
    assert obs.rotor_thrusts.shape == (PAPER.n_uavs, 4)


@pytest.mark.parametrize("name", BACKENDS.names())
def test_same_seed_same_trace(name):
    def fly_once(seed: int) -> np.ndarray:
        b = _backend(name, ideal_sensors=False)
        obs = b.reset(PayloadState.hover(PAPER, (0.0, 0.0, 1.0)), seed=seed)
        cmd = _hover_command(PAPER)
        cmd = UAVCommand(cmd.forces + np.array([0.3, -0.2, 0.1]), cmd.yaw)
        rows = []
        for _ in range(25):
            obs = b.step(cmd, 0.02)
            rows.append(np.concatenate([obs.truth.position, obs.estimate.position]))
        return np.array(rows)

    assert np.array_equal(fly_once(3), fly_once(3))


@pytest.mark.parametrize("name", BACKENDS.names())
def test_divergence_is_reported(name):
    b = _backend(name)
    b.reset(PayloadState.hover(PAPER, (0.0, 0.0, 1.0)), seed=0)
    bad = UAVCommand(np.full((PAPER.n_uavs, 3), np.nan), np.zeros(PAPER.n_uavs))
    with pytest.raises(FloatingPointError):
        for _ in range(5):
            b.step(bad, 0.02)
