"""Past the UAVs' limits: the margin is watched and the payload is set down, not lost."""

from __future__ import annotations

import json

import numpy as np
import pytest

from payloadstl.control.degrade import Supervisor, SupervisorSettings


def test_the_margin_is_the_share_of_uavs_with_authority_left():
    sup = Supervisor(SupervisorSettings(), 4, 50.0)
    assert sup.margin(0, 0) == 1.0 and sup.margin(1, 1) == 0.5 and sup.margin(4, 3) == 0.0


def test_the_set_down_starts_only_when_saturated_and_in_recovery_for_the_window():
    sup = Supervisor(SupervisorSettings(window=1.0, share=0.9), 4, 50.0)
    for k in range(200):  # saturated but the mission holds (no recovery): it flies on
        assert not sup.update(0.02 * k, 4, 0, False)
    for k in range(40):  # recovery with authority left: it flies on
        assert not sup.update(4.0 + 0.02 * k, 1, 0, True)
    started = [sup.update(5.0 + 0.02 * k, 3, 1, True) for k in range(60)]
    assert started.count(True) == 1 and started.index(True) >= 44  # 90 % of 50 steps, once
    assert sup.setting_down and sup.events[0].what == "set-down" and sup.least_margin == 0.0
    assert sup.landed(0.3, 0.0, -0.2) and not sup.landed(1.0, 0.0, -0.2) and not sup.landed(0.2, 0.0, -1.5)


CASES = {
    "10 m/s": ["disturbance.wind_speed=9.99", "disturbance.wind_heading=257.6",
               "disturbance.payload_mass_scale=1.23", "disturbance.control_latency=0.015",
               "disturbance.payload_com_offset=[0.023, 0.0008, 0.014]", "sensors.gps_pos_sigma=0.034",
               "disturbance.rotor_fault_time=35.7", "disturbance.rotor_fault_uav=1",
               "disturbance.rotor_fault_rotor=2", "seed=9405"],
    # blown out of the safe box while coming down: the box's row is released, the payload
    # lands outside it (the conjunct reported broken), not "diverged"
    "11.6 m/s": ["disturbance.wind_speed=11.57", "disturbance.wind_heading=124.3",
                 "disturbance.payload_mass_scale=1.254", "disturbance.control_latency=0.01",
                 "disturbance.payload_com_offset=[-0.0073, -0.0296, 0.0295]", "sensors.gps_pos_sigma=0.0288",
                 "disturbance.rotor_fault_time=47.9", "disturbance.rotor_fault_uav=1",
                 "disturbance.rotor_fault_rotor=4", "seed=9601"],
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_past_the_wind_envelope_the_payload_is_set_down_not_lost(tmp_path, case):
    """A 10-12 m/s mean wind on the guarantee profile (Dryden, heavier payload, latency): no
    controller holds the mission; the ladder sets the payload down before it is lost."""
    pytest.importorskip("mujoco")
    from payloadstl.cli import main

    sets = CASES[case]
    out = tmp_path / "r"
    args = [a for s in sets for a in ("--set", s)]
    code = main(["run", "delivery-guarantee", *args, "--no-figures", "--quiet", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "set-down" and summary["satisfied"] is False
    assert "set down at t" in summary["message"] and any("set-down" in e["what"] for e in summary["events"])
    assert summary["least_margin"] == 0.0
    from payloadstl.stl import Trace

    z = Trace.from_csv(out / "trace.csv")["z"]
    assert float(z[-1]) <= 0.5 and float(np.min(z)) > -0.05  # down, never below the ground


def test_a_set_down_carried_out_of_the_safe_region_lands_at_the_fastest_descent(tmp_path):
    """A rotor at 60 % from take-off in 12 m/s wind: the wind carries the setting-down payload
    out of the safe box; with nothing left to hold it descends at the fastest rate and lands
    (it was carried past the runaway limit, 95.7 m, at 1 m/s: diverged)."""
    pytest.importorskip("mujoco")
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    sets = ["seed=107", "disturbance.wind_speed=12", "disturbance.rotor_fault=0.6"]
    sets.append("disturbance.rotor_fault_time=0")
    sc = load_scenario("delivery-guarantee", sets)
    f = fly(sc)
    assert f.status.value == "set-down", f.reason
    x = np.asarray(f.trace["x"])
    z = np.asarray(f.trace["z"])
    assert float(np.max(np.abs(x))) > 50.0  # out of the safe box (its conjunct broken, reported)
    assert float(z[-1]) <= 0.5 and float(np.min(z)) > -0.05
