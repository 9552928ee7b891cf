"""Body drag of the payload frame, rods and UAV frames (kernels.air_drag): power and symmetry."""

from __future__ import annotations

import numpy as np
import pytest

from payloadstl.model.rigid_body import quat_to_matrix
from payloadstl.params import SystemParams
from payloadstl.sim import kernels

DENSITY = 1.2
FRAME = np.array([0.08, 0.11, 0.45])
ROD, UAV = 0.04, 0.012


def _drag(params, q, v, w, wind, com):
    n = params.n_uavs
    qpos = np.zeros(7 + 4 * n)
    qpos[3:7] = q
    qvel = np.concatenate([v, w, np.zeros(3 * n)])
    xfrc = np.zeros((n + 2, 6))
    rho = np.array([u.attachment for u in params.uavs])
    s = np.array([u.lever_arm for u in params.uavs])
    body = np.arange(2, n + 2)
    kernels.air_drag(
        qpos, qvel, xfrc, 1, body, rho, s, np.asarray(com, float), *wind, DENSITY, FRAME, ROD, UAV
    )
    return xfrc, rho, s


@pytest.mark.parametrize("seed", range(5))
def test_the_drag_power_is_the_sum_of_each_part_dissipation(seed):
    """F . v_CoM + tau . w + sum F_uav . u_uav equals -1/2 rho sum CdA |u|^3 (per part): <= 0."""
    rng = np.random.default_rng(seed)
    params = SystemParams.paper()
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    r = quat_to_matrix(q)
    v, w, wind, com = (
        rng.normal(size=3) * 3,
        rng.normal(size=3),
        rng.normal(size=3) * 4,
        rng.normal(size=3) * 0.05,
    )
    xfrc, rho, s = _drag(params, q, v, w, wind, com)

    def air_velocity(p):  # world velocity of body point p relative to the air
        return v + r @ np.cross(w, p) - wind

    power = xfrc[1, :3] @ air_velocity(com) + xfrc[1, 3:] @ (r @ w)
    power += sum(xfrc[2 + k, :3] @ air_velocity(s[k]) for k in range(params.n_uavs))
    h = 0.5 * DENSITY
    ub = r.T @ air_velocity(np.zeros(3))
    expected = -h * np.linalg.norm(ub) * (FRAME @ ub**2)
    for k in range(params.n_uavs):
        m, e = 0.5 * (rho[k] + s[k]), r @ (s[k] - rho[k]) / np.linalg.norm(s[k] - rho[k])
        u = air_velocity(m)
        u_perp = u - (u @ e) * e
        expected -= h * ROD * np.linalg.norm(u_perp) ** 3
        expected -= h * UAV * np.linalg.norm(air_velocity(s[k])) ** 3
    assert power == pytest.approx(expected, rel=1e-10)
    assert power < 0


def test_vertical_flow_meets_no_rod_and_the_frame_top():
    params = SystemParams.paper()
    xfrc, _, _ = _drag(
        params, (1.0, 0.0, 0.0, 0.0), np.array([0.0, 0.0, -2.0]), np.zeros(3), (0.0, 0.0, 0.0), (0, 0, 0)
    )
    force = xfrc[1, :3] + xfrc[2:, :3].sum(axis=0)
    assert force == pytest.approx([0.0, 0.0, 0.5 * DENSITY * (FRAME[2] + 4 * UAV) * 4.0])
    assert np.abs(xfrc[1, 3:]).max() < 1e-12  # symmetric: no torque


def test_wind_on_a_still_payload_is_the_payload_moving_in_still_air():
    params = SystemParams.paper()
    q = (np.cos(0.2), 0.0, np.sin(0.2), 0.0)
    a, _, _ = _drag(params, q, np.zeros(3), np.zeros(3), (3.0, -1.0, 0.5), (0.02, 0, 0))
    b, _, _ = _drag(params, q, np.array([-3.0, 1.0, -0.5]), np.zeros(3), (0.0, 0.0, 0.0), (0.02, 0, 0))
    assert np.allclose(a, b)
    # a horizontal wind pushes downwind, and the rods' drag above the CoM pitches the payload
    assert a[1, 0] > 0
