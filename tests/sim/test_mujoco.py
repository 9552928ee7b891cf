"""MuJoCo backend: MJCF, cross-validation against the analytic model, runs, reliability, video."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from payloadstl.errors import BackendUnavailable
from payloadstl.flight import fly
from payloadstl.model import PayloadModel, PayloadState
from payloadstl.model.rigid_body import quat_to_matrix
from payloadstl.params import SystemParams, UAVParams
from payloadstl.scenario import load_scenario
from payloadstl.stl import check

mujoco = pytest.importorskip("mujoco")

from payloadstl.sim.mujoco import MuJoCoBackend, build_mjcf, import_mujoco  # noqa: E402


def _rot(rng):
    q = rng.normal(size=4)
    return quat_to_matrix(q / np.linalg.norm(q))


def _random_state(params, rng):
    n = params.n_uavs
    return PayloadState(
        position=rng.normal(size=3),
        rotation=_rot(rng),
        velocity=rng.normal(size=3),
        angular_velocity=0.5 * rng.normal(size=3),
        uav_rotations=np.array([_rot(rng) for _ in range(n)]),
        uav_angular_velocities=rng.normal(size=(n, 3)),
    )


def _random_geometry(n, seed):
    rng = np.random.default_rng(seed)
    return SystemParams(
        uavs=tuple(
            UAVParams(
                mass=float(rng.uniform(0.4, 0.9)),
                attachment=tuple(float(v) for v in rng.uniform(-0.4, 0.4, 3)),
                rod_length=float(rng.uniform(1.0, 3.5)),
            )
            for _ in range(n)
        )
    )


def test_mjcf_takes_inertias_from_parameters():
    params = _random_geometry(3, 1)
    model = mujoco.MjModel.from_xml_string(build_mjcf(params))
    assert model.nv == 6 + 3 * 3
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and model.opt.timestep == 1e-3
    payload = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "payload")
    assert model.body_mass[payload] == pytest.approx(params.payload.mass)
    for i, u in enumerate(params.uavs):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"uav{i + 1}")
        assert model.body_mass[body] == pytest.approx(u.mass)
        assert np.allclose(model.body_pos[body], u.lever_arm)
        assert np.allclose(sorted(model.body_inertia[body]), sorted(np.diag(u.inertia)))


def test_state_round_trip():
    params = SystemParams.paper()
    backend = MuJoCoBackend(params)
    state = _random_state(params, np.random.default_rng(2))
    backend.set_state(state)
    back = backend.truth()
    for name in (
        "position",
        "rotation",
        "velocity",
        "angular_velocity",
        "uav_rotations",
        "uav_angular_velocities",
    ):
        assert np.allclose(getattr(back, name), getattr(state, name), atol=1e-12), name


@pytest.mark.parametrize(
    "params", [SystemParams.paper(), _random_geometry(3, 7)], ids=["N4-table1", "N3-random"]
)
def test_mujoco_agrees_with_the_analytic_model(params):
    """Same state, same UAV forces and torques over 2 s: <= 1e-6 m and <= 1e-4 deg."""
    n = params.n_uavs
    model = PayloadModel(params)
    backend = MuJoCoBackend(params)
    state = _random_state(params, np.random.default_rng(5))
    backend.set_state(state)
    for k in range(2000):
        forces = np.tile([0.0, 0.0, params.hover_thrust() / n], (n, 1)) + 2.0 * np.sin(
            0.01 * k + np.arange(n)[:, None]
        )
        torques = 0.05 * np.cos(0.01 * k + np.arange(3 * n).reshape(n, 3))
        state = model.step(state, forces, torques, 1e-3)
        _, uavs = backend.flat_state()
        world_torques = [tuple(quat_to_matrix(np.array(u[:4])) @ torques[i]) for i, u in enumerate(uavs)]
        backend.apply_wrench([tuple(f) for f in forces], world_torques)
        backend.physics_step()
    mj = backend.truth()

    def angle_deg(a, b):
        return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(a.T @ b) - 1.0) / 2.0))))

    assert np.abs(mj.position - state.position).max() <= 1e-6
    assert angle_deg(mj.rotation, state.rotation) <= 1e-4
    assert max(angle_deg(a, b) for a, b in zip(mj.uav_rotations, state.uav_rotations, strict=True)) <= 1e-4
    assert np.linalg.norm(state.position) > 1.0  # it moved


@pytest.mark.slow
def test_delivery_in_mujoco_with_sensors():
    sc = load_scenario("delivery", ["seed=3"])
    assert sc.backend.name == "mujoco"
    result = fly(sc)
    checked = check(sc.formula, result.trace)
    assert result.completed and checked.satisfied and checked.robustness >= 0.3
    assert int(np.sum(result.trace["slack"] > 1e-6)) == 0
    err = np.abs(result.trace["x_est"] - result.trace["x"])
    assert 0.0 < err.max() < 0.2  # the controller saw an estimate, not the truth


def test_same_seed_same_trace():
    runs = [fly(load_scenario("delivery", ["duration=6", "seed=4"])) for _ in range(2)]
    for name in ("x", "y", "z", "x_est", "b"):
        assert np.array_equal(runs[0].trace[name], runs[1].trace[name]), name
    other = fly(load_scenario("delivery", ["duration=6", "seed=5"]))
    assert not np.array_equal(other.trace["x_est"], runs[0].trace["x_est"])


def test_ideal_sensors_feed_the_truth():
    result = fly(load_scenario("delivery", ["duration=3", "sensors.ideal=true"]))
    assert "x_est" not in result.trace


def test_divergence_in_mujoco_stops_cleanly():
    sc = load_scenario("toy-as-written", ["backend.name=mujoco", "run.divergence_distance=8"])
    result = fly(sc)
    assert not result.completed and "diverged" in result.message


def test_missing_mujoco_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(BackendUnavailable, match="pip install mujoco"):
        import_mujoco()


def test_video_is_written_or_a_clear_error(tmp_path):
    out = tmp_path / "v"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [
        sys.executable,
        "-m",
        "payloadstl",
        "run",
        "toy",
        "--backend",
        "mujoco",
        "--video",
        "--set",
        "duration=2",
        "--out",
        str(out),
        "--quiet",
        "--no-figures",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)
    if proc.returncode == 0:
        video = out / "video.mp4"
        assert video.is_file() and video.stat().st_size > 1000
        assert b"ftyp" in video.read_bytes()[:64]  # an MP4 container
    else:
        assert proc.returncode == 2 and "MUJOCO_GL" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("com", [(0.0, 0.0, 0.0), (0.05, -0.03, 0.02)], ids=["centred", "offset"])
def test_com_offset_agrees_between_the_simulators(com):
    """The same commands for 2 s: MuJoCo (inertial pos) and analytic (moved attachments) agree."""
    from payloadstl.sim.analytic import AnalyticBackend
    from payloadstl.sim.backend import UAVCommand
    from payloadstl.sim.options import AirOptions

    params = SystemParams.paper()
    still = AirOptions(rotor_drag=False, density=0.0)
    mj = MuJoCoBackend(params, air=still, com_offset=com)
    an = AnalyticBackend(params, com_offset=com)
    start = PayloadState.hover(params, (0.0, 0.0, 2.0))
    a, b = an.reset(start, seed=0), mj.reset(start, seed=0)
    assert np.allclose(a.truth.position, start.position) and np.allclose(b.truth.position, start.position)
    n = params.n_uavs
    for k in range(100):
        f = np.tile([0.0, 0.0, params.hover_thrust() / n], (n, 1)) + 0.8 * np.sin(
            0.05 * k + np.arange(3 * n)
        ).reshape(n, 3)
        a, b = an.step(UAVCommand(f, 0.0), 0.02), mj.step(UAVCommand(f, 0.0), 0.02)
    assert np.abs(a.truth.position - b.truth.position).max() <= 1e-6
    assert np.abs(a.truth.velocity - b.truth.velocity).max() <= 1e-5
    moved = np.abs(a.truth.position - start.position).max()
    assert moved > 0.05
    if any(com):  # the offset changes the flight (the same commands tip the payload differently)
        plain = AnalyticBackend(params)
        plain.reset(start, seed=0)
        for k in range(100):
            f = np.tile([0.0, 0.0, params.hover_thrust() / n], (n, 1)) + 0.8 * np.sin(
                0.05 * k + np.arange(3 * n)
            ).reshape(n, 3)
            c = plain.step(UAVCommand(f, 0.0), 0.02)
        assert np.abs(c.truth.position - a.truth.position).max() > 1e-3


def _hover_in_wind(lean_time):
    sc = load_scenario(
        "delivery",
        ["duration=20", 'spec.text="always[0:20](dist(x, y, z, 0, 0, 0) <= 1.0)"', "sensors.ideal=true",
         "disturbance.wind_speed=4", "disturbance.wind_heading=30", f"controller.lean_time={lean_time}"],
    )  # fmt: skip
    flight = fly(sc)
    tr = flight.trace
    last = tr["t"] >= 15.0
    thrusts = np.array([tr[f"uav{i}_thrust"][last] for i in range(1, 5)])
    spread = float(np.mean(thrusts.max(axis=0) - thrusts.min(axis=0)))
    return spread, float(np.hypot(tr["roll"][last], tr["pitch"][last]).mean()), flight


def test_leaning_into_the_wind_evens_out_the_uav_thrusts():
    """Drag on the rods and frame pitches the system; held level, the UAVs pull unevenly
    (the torque comes from a thrust differential across 0.5 m); leaning lets the lift
    balance it (docs/controller.md)."""
    level, tilt0, _ = _hover_in_wind(0.0)
    lean, tilt1, flight = _hover_in_wind(3.0)
    assert level > 2.0  # N
    assert lean < 0.4 * level
    assert tilt1 > tilt0 + 0.02
    assert flight.status.name == "COMPLETED"


def test_the_constraint_stage_off_changes_nothing(monkeypatch):
    """Without contacts the MJCF disables MuJoCo's constraint stage (nothing to solve): the
    guarantee profile's flight is the same to the bit as with the stage on."""
    import payloadstl.sim.mujoco as mj

    sc = load_scenario("delivery-guarantee", ["duration=12"])
    assert 'constraint="disable"' in build_mjcf(sc.params, contacts=False)
    assert 'constraint="disable"' not in build_mjcf(sc.params, contacts=True)
    off = fly(sc)
    real = mj.build_mjcf
    monkeypatch.setattr(mj, "build_mjcf", lambda *a, **k: real(*a, **k).replace(' constraint="disable"', ""))
    on = fly(sc)
    columns = [k for k in off.trace if not k.endswith("_us")]  # wall-clock timings differ
    assert len(columns) > 20
    for k in columns:
        assert np.array_equal(off.trace[k], on.trace[k], equal_nan=True), k
