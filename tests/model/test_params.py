"""Parameters: Table I defaults, validation naming the field, TOML round trip."""

from __future__ import annotations

import numpy as np
import pytest

from payloadstl.errors import ParameterError
from payloadstl.params import PayloadParams, RotorParams, SystemParams, UAVParams


def test_paper_table_one():
    p = SystemParams.paper()
    assert p.n_uavs == 4
    assert p.payload.mass == 1.0 and np.allclose(np.diag(p.payload.inertia), 0.556)
    assert all(u.mass == 0.68 for u in p.uavs)
    assert np.allclose(np.diag(p.uavs[0].inertia), (0.029, 0.029, 0.055))
    assert [u.attachment[:2] for u in p.uavs] == [(0.25, 0.25), (0.25, -0.25), (-0.25, -0.25), (-0.25, 0.25)]
    assert all(u.attachment[2] == -0.125 and u.rod_length == 3.2 for u in p.uavs)
    assert np.allclose(p.lever_arms[:, 2], 3.075)
    assert p.total_mass == pytest.approx(3.72)
    assert p.uavs[0].rotor.max_thrust == pytest.approx(6.003, abs=1e-3)


@pytest.mark.parametrize(
    "build,field",
    [
        (lambda: PayloadParams(mass=-1.0), "payload.mass"),
        (lambda: PayloadParams(inertia=((1, 0.5, 0), (0, 1, 0), (0, 0, 1))), "symmetric"),
        (lambda: PayloadParams(inertia=(1.0, 1.0, -1.0)), "positive definite"),
        (lambda: PayloadParams(inertia=(0.1, 0.1, 1.0)), "triangle inequality"),
        (lambda: UAVParams(rod_length=0.0), "uav.rod_length"),
        (lambda: UAVParams(attachment=(1.0, 2.0)), "uav.attachment"),
        (lambda: RotorParams(arm_length=-0.1), "rotor.arm_length"),
        (lambda: RotorParams(max_rotor_speed=float("nan")), "rotor.max_rotor_speed"),
        (lambda: SystemParams(uavs=()), "at least one UAV"),
        (lambda: SystemParams(uavs=(UAVParams(),), gravity=-9.81), "gravity"),
    ],
)
def test_validation_names_the_field(build, field):
    with pytest.raises(ParameterError, match=field):
        build()


def test_toml_round_trip(tmp_path):
    p = SystemParams.regular(3, radius=0.4)
    path = tmp_path / "p.toml"
    p.to_toml(path)
    q = SystemParams.from_toml(path)
    assert q == p


def test_toml_errors_name_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("gravity = 9.81\n[payload]\nmass = 1.0\nmas = 2\n[[uavs]]\nmass = 0.5\n")
    with pytest.raises(ParameterError, match=r"bad.toml.payload: unknown key 'mas'"):
        SystemParams.from_toml(path)
    path.write_text("[[uavs]]\nmass = -0.5\n")
    with pytest.raises(ParameterError, match=r"uavs\[0\]: uav.mass must be positive"):
        SystemParams.from_toml(path)
    path.write_text("[[uavs]\n")
    with pytest.raises(ParameterError, match=r"bad\.toml"):
        SystemParams.from_toml(path)
