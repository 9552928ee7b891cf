"""HOCBF QP, scenarios and mission runs (analytic and ideal backends), outputs, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from payloadstl.barriers import BallTerm, CompositeBarrier, Constant, SmoothStep
from payloadstl.cli import main
from payloadstl.control.hocbf_qp import HOCBFQP, HOCBFOptions, acceleration_limit, hocbf_row
from payloadstl.errors import PayloadSTLError, ScenarioError
from payloadstl.flight import TRACE_COLUMNS, fly
from payloadstl.report import write_run
from payloadstl.report.output import load_run, rebuild_report
from payloadstl.scenario import list_scenarios, load_scenario
from payloadstl.stl import Trace, check


def test_qp_meets_the_row_without_slack_when_feasible():
    bar = CompositeBarrier([BallTerm((5.0, 0.0, 0.0), SmoothStep(6.0, 0.5, 0.0, 10.0))])
    qp = HOCBFQP(HOCBFOptions(), accel_limit=4.0)
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = rng.normal(size=3)
        t = float(rng.uniform(0, 3))
        bv = bar.eval(r, t)
        vel = tuple(rng.normal(size=3) * 0.3)
        res = qp.solve(bv, vel, (0.0, 0.0, 0.0))
        grad, rhs, _ = hocbf_row(bv, vel, qp.options)
        assert res.status >= 1
        if res.slack == 0.0:
            assert np.dot(grad, res.v) >= rhs - 1e-6
        assert all(abs(c) <= 4.0 + 1e-9 for c in res.v)


def test_qp_uses_slack_only_when_the_box_cannot_meet_the_row():
    bar = CompositeBarrier([BallTerm((0.0, 0.0, 0.0), Constant(1.0))])
    qp = HOCBFQP(HOCBFOptions(), accel_limit=0.5)
    # far outside and flying away: no acceleration in the box can satisfy the row
    res = qp.solve(bar.eval((3.0, 0.0, 0.0), 0.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert res.slack > 0 and res.v[0] == pytest.approx(-0.5)
    # inside and at rest: the nominal is kept, no slack
    res = qp.solve(bar.eval((0.2, 0.0, 0.0), 0.0), (0.0, 0.0, 0.0), (0.1, 0.0, 0.0))
    assert res.slack == 0.0 and res.v == pytest.approx((0.1, 0.0, 0.0))


def test_inactive_barrier_gives_nominal():
    bar = CompositeBarrier([BallTerm((0.0, 0.0, 0.0), Constant(1.0), t_on=5.0)])
    qp = HOCBFQP(HOCBFOptions(), accel_limit=2.0)
    res = qp.solve(bar.eval((9.0, 0.0, 0.0), 0.0), (0.0, 0.0, 0.0), (3.0, -1.0, 0.5))
    assert res.v == pytest.approx((2.0, -1.0, 0.5))


def test_paper_class_k_square():
    bar = CompositeBarrier([BallTerm((0.0, 0.0, 0.0), Constant(1.0))])
    bv = bar.eval((0.5, 0.0, 0.0), 0.0)
    _, rhs_sq, psi_sq = hocbf_row(bv, (0.0, 0.0, 0.0), HOCBFOptions(alpha="square", margin=0.0))
    assert psi_sq == pytest.approx(0.25)  # b^2 with b = 0.5
    assert rhs_sq == pytest.approx(-(0.25**2) - 0.0)
    with pytest.raises(ScenarioError):
        HOCBFOptions(alpha="cubic")


def test_acceleration_limit_from_rotors():
    a = acceleration_limit(96.05, 3.72, 9.81, authority=0.6)
    assert 4.0 < a < 4.6
    corner = np.array([a, a, a + 9.81])
    assert 3.72 * np.linalg.norm(corner) <= 0.6 * 96.05 + 1e-9
    with pytest.raises(ScenarioError, match="cannot lift"):
        acceleration_limit(30.0, 3.72, 9.81)


# ----------------------------------------------------------------------- scenarios


def test_shipped_scenarios_listed():
    names = [n for n, _ in list_scenarios()]
    assert {"delivery", "toy", "toy-as-written"} <= set(names)


def _write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


BASE = 'duration = 5.0\n[spec]\ntext = "always[0:5](norminf(x, y, z) <= 50)"\n'


@pytest.mark.parametrize(
    "extra,pattern",
    [
        ("[controller]\nkk = 1\n", r"s\.toml:\d+: unknown key controller\.kk"),
        ('[controller]\nk1 = "two"\n', r"controller\.k1 must be"),
        ("[controller]\nmixed_terms = 1\n", r"controller\.mixed_terms must be bool"),
        ("[wind]\nspeed = 3\n", r"unknown section \[wind\]"),
        ("[initial]\nposition = [0, 0]\n", r"initial\.position must be 3 numbers"),
        ('[controller]\nalpha = "cubic"\n', r"controller\.alpha"),
        ('[gamma]\nmode = "explicit"\n', r"needs \[\[gamma\.terms\]\]"),
        (
            '[[gamma.terms]]\ncenter = [0, 0, 0]\ngamma = {kind = "linear", offset = 1, slope = -1}\n'
            "active = [5, 2]\n",
            r"t_on > t_off",
        ),
        ('[[gamma.terms]]\ncenter = [0, 0, 0]\ngamma = {kind = "cosine"}\n', r"gamma kind must be"),
        ('[backend]\nname = "gazebo"\n', r"backend\.name"),
    ],
)
def test_scenario_errors_name_file_and_key(tmp_path, extra, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(_write(tmp_path, BASE + extra))


def test_scenario_spec_error_shows_caret(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, 'duration = 5.0\n[spec]\ntext = "eventually[4:2](x <= 1)"\n'))
    msg = str(info.value)
    assert "lower bound above" in msg and "^" in msg and "s.toml" in msg


def test_a_mistyped_signal_is_named_where_it_is_written(tmp_path):
    text = 'duration = 5.0\n[spec]\ntext = "eventually[0:4](dist(x, y, zz, 5, 0, 3) <= 1)"\n'
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    msg = str(info.value)
    assert "[spec] text:1:28: unknown signal 'zz'; did you mean 'z'" in msg and "^^" in msg
    assert "fragment" not in msg
    # every column a flight records may be read (thrusts of each UAV, the estimate)
    ok = 'duration = 5.0\n[spec]\ntext = "always[0:4](uav4_thrust >= 0 and z_est >= -1 and b >= -99)"\n'
    assert load_scenario(_write(tmp_path, ok)).formula is not None


def test_waypoint_outside_safe_box(tmp_path):
    spec = "eventually[0:5](dist(x, y, z, 60, 0, 0) <= 1) and always[0:5](norminf(x, y, z) <= 50)"
    text = f'duration = 5.0\n[spec]\ntext = "{spec}"\n'
    with pytest.raises(ScenarioError, match="outside the safe region"):
        load_scenario(_write(tmp_path, text))


def test_waypoint_under_the_ground_is_refused(tmp_path):
    spec = "eventually[0:10](dist(x, y, z, 3, 0, -2) <= 0.5)"
    text = f'duration = 10.0\n[spec]\ntext = "{spec}"\n'
    with pytest.raises(ScenarioError, match=r"wholly below the ground \(z = 0\)"):
        load_scenario(_write(tmp_path, text))
    # a stop reaching above the ground (a landing) is allowed
    load_scenario(_write(tmp_path, text.replace("-2) <= 0.5", "0.2) <= 0.5")))


def test_overrides():
    sc = load_scenario("delivery", ["controller.k1=3", "controller.nominal=damped", 'backend.name="ideal"'])
    assert sc.controller.k1 == 3.0 and sc.controller.nominal == "damped" and sc.backend.name == "ideal"
    with pytest.raises(ScenarioError, match="expected key=value"):
        load_scenario("delivery", ["controller.k1"])
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("nope")


# ----------------------------------------------------------------------- missions


def _rho(result):
    return check(result.scenario.formula, result.trace)


def test_toy_with_deactivation_satisfies_as_written_fails():
    good = fly(load_scenario("toy"))
    bad = fly(load_scenario("toy-as-written"))
    assert _rho(good).robustness > 0.0
    assert _rho(bad).robustness < -10.0
    assert _rho(bad).conjuncts[0].robustness > 0  # the eventually part holds; the always part fails


@pytest.mark.slow
def test_delivery_on_the_analytic_model_satisfies_with_margin():
    result = fly(load_scenario("delivery", ["backend.name=analytic"]))
    checked = _rho(result)
    assert result.completed
    assert checked.satisfied and checked.robustness >= 0.5
    assert int(np.sum(result.trace["slack"] > 1e-6)) == 0
    assert np.all(result.trace["qp_status"] >= 1)
    a = np.abs(np.column_stack([result.trace[c] for c in ("ax_cmd", "ay_cmd", "az_cmd")]))
    assert a.max() <= result.accel_limit + 1e-9


def test_divergence_stops_with_partial_trace(tmp_path):
    sc = load_scenario("toy-as-written", ["run.divergence_distance=10"])
    result = fly(sc)
    assert not result.completed and "diverged" in result.message
    assert result.trace["t"][-1] < sc.duration
    out, _ = write_run(result, tmp_path / "run", figures=False)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and "diverged" in summary["message"]
    assert Trace.from_csv(out / "trace.csv").n_samples == result.trace["t"].size


def test_run_folder_schema(tmp_path):
    result = fly(load_scenario("toy"))
    out, _ = write_run(result, tmp_path / "toy")
    for name in ("trace.csv", "summary.json", "trajectory.png", "barrier.png", "path3d.png", "report.html"):
        assert (out / name).is_file(), name
    trace, _ = load_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert list(trace)[: len(TRACE_COLUMNS)] == list(TRACE_COLUMNS)
    assert "uav1_thrust" in trace and "uav4_thrust" in trace
    for key in (
        "robustness",
        "satisfied",
        "conjuncts",
        "min_b",
        "infeasible_steps",
        "max_slack",
        "qp_solve_us_p50",
        "qp_solve_us_p99",
        "wall_s",
        "real_time_factor",
        "backend",
        "seed",
        "version",
    ):
        assert key in summary, key
    # summary robustness is payloadstl.stl on the written trace
    assert summary["robustness"] == pytest.approx(
        check(result.scenario.formula, Trace.from_csv(out / "trace.csv")).robustness
    )
    assert not list(tmp_path.glob(".toy.*"))  # no temporary folder left behind
    # rewrite in place, and rebuild the report
    with pytest.raises(PayloadSTLError, match="pass --force"):
        write_run(result, out, figures=False)
    write_run(result, out, figures=False, force=True)
    assert rebuild_report(out).name == "report.html"


def test_cli_run_list_report(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "toy", "--out", str(out), "--quiet", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "SATISFIED" in text and str(out / "report.html") in text
    assert main(["list"]) == 0 and "delivery" in capsys.readouterr().out
    assert main(["report", str(out)]) == 0
    assert main(["run", "toy", "--set", "controller.nope=1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unknown key controller.nope" in err and "Traceback" not in err
    assert main(["report", str(tmp_path / "missing")]) == 2


def test_check_of_a_run_trace(tmp_path, capsys):
    out = tmp_path / "r"
    main(["run", "toy", "--out", str(out), "--quiet", "--no-figures"])
    capsys.readouterr()
    assert (
        main(
            [
                "check",
                "--spec",
                "eventually[0:14](dist(x,y,z, 2,2,2) <= 0.1)",
                "--trace",
                str(out / "trace.csv"),
                "--json",
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["satisfied"] is True and math.isfinite(data["robustness"])


@pytest.mark.parametrize(
    ("backend", "sets", "kind"),
    [
        ("analytic", ["disturbance.wind_speed=3"], "wind"),
        ("analytic", ['disturbance.turbulence="dryden"'], "turbulence"),
        ("ideal", ["disturbance.rotor_fault=0.7"], "rotor_fault"),
        ("analytic", ["disturbance.gps_outage_duration=2"], "gps_outage"),
    ],
)
def test_a_disturbance_the_backend_does_not_model_is_refused(backend, sets, kind):
    sc = load_scenario("delivery", [f'backend.name="{backend}"', *sets])
    with pytest.raises(ScenarioError, match=f"does not model {kind}"):
        fly(sc)


def test_modelled_disturbances_fly_on_the_analytic_backend():
    sc = load_scenario(
        "delivery", ['backend.name="analytic"', "duration=3", "disturbance.payload_com_offset=[0.04,0,0]",
                     "disturbance.rotor_fault=0.8"]
    )  # fmt: skip
    assert fly(sc).status.name == "COMPLETED"


def test_a_summary_without_the_newer_keys_still_loads(tmp_path):
    """A run folder written before a key was added to summary.json rebuilds (every key with a
    default is optional); a key that was always there is still required."""
    from dataclasses import MISSING, fields

    from payloadstl.report.summary import RunSummary, SummaryError

    out, _ = write_run(fly(load_scenario("toy", ["duration=2"])), tmp_path / "r", figures=False)
    data = json.loads((out / "summary.json").read_text())
    newer = [
        f.name for f in fields(RunSummary) if f.default is not MISSING or f.default_factory is not MISSING
    ]
    assert {"decided_at", "rho_lo", "overrides", "events"} <= set(newer)
    for key in newer:
        data.pop(key, None)
    (out / "summary.json").write_text(json.dumps(data))
    assert rebuild_report(out).name == "report.html"
    data.pop("spec")
    with pytest.raises(SummaryError, match="missing key 'spec'"):
        RunSummary.from_json(data)


@pytest.mark.parametrize("n", [1, 2])
def test_uavs_on_one_line_are_refused_before_flying(n, tmp_path, capsys):
    """With every attachment on one line no allocation holds the payload's rotation about it
    (two UAVs with the translational allocation tipped over within 2 s): refused, nothing written."""
    sets = ["system.preset=regular", f"system.n_uavs={n}", "controller.allocation=translational"]
    sc = load_scenario("delivery", ["backend.name=analytic", *sets])
    with pytest.raises(ScenarioError, match=r"lie on one line \(rank B = \d < 6\).*n_uavs >= 3"):
        fly(sc)
    out = tmp_path / "run"
    args = ["run", "delivery", "--backend", "analytic", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    assert "lie on one line" in capsys.readouterr().err
    assert not out.exists()


def test_a_mission_is_set_up_without_a_backend_then_flown_the_same():
    """assemble() builds the plan, barrier and controller with no backend in sight (the
    delivery names MuJoCo; none is made); fly_mission() of it on a backend flies exactly what
    fly() flies."""
    from payloadstl.flight import Mission, assemble, backend_for, fly_mission

    sc = load_scenario("hub-landing", ["duration=6"])
    mission = assemble(sc)
    assert isinstance(mission, Mission) and mission.compiled.barrier.terms
    assert mission.controller.barrier is mission.compiled.barrier and mission.chooser is None
    flown = fly_mission(mission, backend_for(sc))
    again = fly(sc)
    for c in again.trace:
        if c not in ("solve_us", "step_us"):
            assert np.array_equal(flown.trace[c], again.trace[c], equal_nan=True), c
