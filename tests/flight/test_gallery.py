"""Mission generality: the gallery flies, infeasible specs are refused, infeasibility is graceful."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.barriers.synthesis import InfeasibleSpecError, SynthesisOptions, compile_spec
from payloadstl.control.hocbf_qp import HOCBFQP, INFEASIBLE, HOCBFOptions
from payloadstl.control.nominal import circulate
from payloadstl.flight import controller_options, fly
from payloadstl.scenario import load_scenario
from payloadstl.stl import check, parse

GALLERY = [
    "tight",
    "obstacle-on-path",
    "obstacle-near-path",
    "until-floor",
    "box-walls",
    "n3-heavy",
    "n6-heavy",
    "long-tour",
    "hub-landing",
    "hub-touchdown",
    "toy-full",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", GALLERY)
def test_gallery_mission_flies_on_the_analytic_model(name):
    sc = load_scenario(name, ["backend.name=analytic"])
    flight = fly(sc)
    tr = flight.trace
    assert flight.completed, flight.reason
    result = check(sc.formula, tr)
    assert result.satisfied and result.robustness > 0.0, (name, result.robustness)
    assert tr["z"].min() > min(0.0, sc.initial.position[2]) - 1.0  # never falls
    assert np.max(np.hypot(tr["roll"], tr["pitch"])) < math.radians(30)
    if sc.gamma.mode == "synthesised":
        assert flight.compiled.slack is not None and flight.compiled.slack > 0


def test_a_stop_inside_an_obstacle_is_refused_with_its_reason():
    spec = parse(
        "always[0:20](dist(x, y, z, 5, 0, 2) >= 2) and eventually[0:10](dist(x, y, z, 5.5, 0, 2) <= 1)"
        " and always[10:20](dist(x, y, z, 5.5, 0, 2) <= 1)"
    )
    compiled = compile_spec(spec, np.array([0.0, 0.0, 2.0]), 20.0, SynthesisOptions(accel_limit=4.0))
    with pytest.raises(InfeasibleSpecError) as info:
        compiled.check_floor(0.05)
    msg = str(info.value)
    assert "dist(x, y, z, 5.5, 0, 2) <= 1" in msg and "dist(x, y, z, 5, 0, 2) >= 2" in msg
    assert "t = 9" in msg or "t = 1" in msg  # names the time


def test_a_refused_mission_says_so_before_flying(tmp_path, capsys):
    from payloadstl.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(
        'duration = 20.0\n[initial]\nposition = [0.0, 0.0, 2.0]\n[spec]\ntext = """\n'
        "always[0:20](dist(x, y, z, 5, 0, 2) >= 2) and eventually[0:10](dist(x, y, z, 5.5, 0, 2) <= 1)\n"
        'and always[10:20](dist(x, y, z, 5.5, 0, 2) <= 1)\n"""\n'
    )
    assert main(["run", str(path), "--out", str(tmp_path / "r")]) == 2
    assert "the safe set is empty there" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_sharpness_is_raised_only_where_needed():
    box = fly_compiled("box-walls")
    assert box.barrier.eta > 1.0 and box.slack > 0.02
    assert fly_compiled("delivery").barrier.eta == 1.0  # walls far away: the paper's smooth min


def fly_compiled(name):
    from payloadstl.flight import build_barrier, flight_accel_limit

    sc = load_scenario(name)
    return build_barrier(sc, flight_accel_limit(sc))


def test_margin_is_relative_to_the_tightest_tolerance():
    from payloadstl.flight import build_barrier, flight_accel_limit

    for name, expected in (("delivery", 0.2), ("tight", 0.2 * 4 * 0.075)):
        sc = load_scenario(name)
        opts = controller_options(sc, build_barrier(sc, flight_accel_limit(sc)))
        assert opts.margin == pytest.approx(expected)
    sc = load_scenario("tight", ["controller.relative_margin=false"])
    assert controller_options(sc, build_barrier(sc, flight_accel_limit(sc))).margin == 0.2


def test_infeasible_rows_give_a_continuous_command():
    from payloadstl.barriers.compose import BarrierValue

    qp = HOCBFQP(HOCBFOptions(), 2.0)
    outs = []
    for ang in np.linspace(-0.3, 0.3, 61):  # the row's gradient turns through g_y = 0
        g = (math.cos(ang), math.sin(ang), 0.0)
        bv = BarrierValue(-5.0, g, (0.0,) * 6, 0.0, 0.0, (0.0, 0.0, 0.0), True, -1)
        res = qp.solve(bv, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        assert res.status == INFEASIBLE and res.slack > 0
        outs.append(res.v)
    jumps = np.abs(np.diff(np.array(outs), axis=0)).max()
    assert jumps < 0.2  # the box corner would jump by 4 m/s^2 in y
    assert max(abs(c) for v in outs for c in v) <= 2.0 + 1e-12


def test_thrust_priority_keeps_every_uav_force_within_its_limit():
    sc = load_scenario("n3-heavy", ["backend.name=analytic", "duration=40"])
    flight = fly(sc)
    assert flight.completed
    limit = sc.controller.uav_authority * sc.params.uavs[0].max_thrust
    for i in range(3):
        assert flight.trace[f"uav{i + 1}_thrust"].max() <= sc.params.uavs[0].max_thrust + 1e-9
    assert limit > 0


def test_circulation_turns_a_pull_into_an_obstacle():
    pull = (2.0, 0.0, 0.0)  # straight at an obstacle ahead, goal exactly behind it
    v = circulate(pull, (7.9, 0.0, 3.0), [((10.0, 0.0, 3.0), 2.0)], reach=2.0, gain=2.0)
    assert abs(v[1]) > 0.5  # a side is chosen
    same = circulate(pull, (7.9, 1e-9, 3.0), [((10.0, 0.0, 3.0), 2.0)], reach=2.0, gain=2.0)
    assert np.sign(same[1]) == np.sign(v[1])  # and it does not flip with a tiny offset
    assert circulate((-2.0, 0.0, 0.0), (7.9, 0.0, 3.0), [((10.0, 0.0, 3.0), 2.0)], 2.0, 2.0) == (
        -2.0,
        0.0,
        0.0,
    )
    assert circulate(pull, (0.0, 0.0, 3.0), [((10.0, 0.0, 3.0), 2.0)], 2.0, 2.0) == pull  # far away


def test_the_paper_reproductions_keep_the_plain_qp():
    for name in ("toy", "toy-as-written"):
        assert load_scenario(name).controller.graceful is False


@pytest.mark.slow
def test_the_payload_lands_and_rests_on_the_hub_with_contacts():
    pytest.importorskip("mujoco")
    sc = load_scenario("hub-touchdown")
    assert sc.backend.contacts
    flight = fly(sc)
    tr = flight.trace
    assert flight.completed and check(sc.formula, tr).satisfied
    end = tr["t"] > 40.0
    assert np.all(np.abs(tr["z"][end] - 0.15) < 0.02)  # the 5 cm half-height frame on the 0.1 m hub top
    weight = sc.params.total_mass * sc.params.gravity
    lift = sum(tr[f"uav{i + 1}_thrust"][end] for i in range(sc.params.n_uavs))
    assert np.all(lift < weight - 0.1)  # the hub carries part of the weight: resting, not hovering
    # the observer is frozen on contact: it does not integrate the hub's reaction, so the UAVs do
    # not press the payload down (before, the estimate grew and the hub carried several newtons more)
    assert np.all(lift > weight - 3.0)
    assert np.all(tr["observer_frozen"][end] == 1.0)
    assert np.ptp(tr["dist_z"][end]) == 0.0
