"""Campaigns on Dask: seeded draws, records, resume, independence of the worker count, replay."""

from __future__ import annotations

import csv
import json
import math
import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("dask.distributed")

from payloadstl.campaign import CampaignError, CampaignSpec, Distribution, run_campaign, wilson
from payloadstl.cli import main
from payloadstl.flight import fly
from payloadstl.scenario import load_scenario
from payloadstl.stl import check

SPEC = CampaignSpec(
    scenario="toy-full",
    runs=4,
    seed_start=11,
    vary=(
        Distribution.parse("controller.kd=uniform(1.2, 1.8)"),
        Distribution.parse("disturbance.payload_mass_scale=choice(0.95, 1.05)"),
    ),
    sets=("duration=3", "backend.name=ideal"),
)


def _rows(path):
    with open(path, newline="") as handle:
        return sorted(csv.DictReader(handle), key=lambda r: int(r["seed"]))


def test_distributions_parse_and_draw():
    rng = np.random.default_rng(0)
    assert 1.0 <= Distribution.parse("a.b=uniform(1, 2)").draw(rng) <= 2.0
    assert Distribution.parse("a=choice(1, 2.5, x)").args == (1, 2.5, "x")
    for bad in ("a=uniform(2, 1)", "a=gauss(0, 1)", "a=normal(0)", "=uniform(0,1)"):
        with pytest.raises(CampaignError):
            Distribution.parse(bad)
    assert SPEC.draws(2) == SPEC.draws(2) and SPEC.draws(2) != SPEC.draws(3)


def test_wilson_interval():
    lo, hi = wilson(190, 200)
    assert 0.90 < lo < 0.95 < hi < 0.98
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)


@pytest.mark.slow
def test_campaign_records_resume_and_worker_independence(tmp_path):
    one = run_campaign(SPEC, tmp_path / "a", workers=1)
    assert one.runs == 4 and one.new_runs == 4
    rows = _rows(tmp_path / "a" / "results.csv")
    assert [int(r["seed"]) for r in rows] == [11, 12, 13, 14]
    assert {"controller.kd", "disturbance.payload_mass_scale", "robustness", "status"} <= set(rows[0])
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["runs"] == 4 and len(summary["wilson_95"]) == 2
    failed = [int(r["seed"]) for r in rows if r["satisfied"] != "True"]
    folders = (tmp_path / "a" / "failures").iterdir() if failed else []
    kept = sorted(int(p.name.split("-")[1]) for p in folders)
    assert kept == failed  # a run folder for every failed run, none for the others
    # the lowest satisfied runs are flown again into worst/, and the campaign has its report
    ok = sorted((r for r in rows if r["satisfied"] == "True"), key=lambda r: float(r["robustness"]))
    worst = sorted(int(p.name.split("-")[1]) for p in (tmp_path / "a" / "worst").iterdir()) if ok else []
    assert worst == sorted(int(r["seed"]) for r in ok[:3])
    for seed in worst:
        again = json.loads((tmp_path / "a" / "worst" / f"seed-{seed}" / "summary.json").read_text())
        assert again["robustness"] == float(next(r for r in rows if int(r["seed"]) == seed)["robustness"])
    for name in ("report.html", "robustness.png", "sensitivity.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0, name
    assert "payloadstl run toy-full" in (tmp_path / "a" / "report.html").read_text()
    # resume: nothing left to fly
    again = run_campaign(SPEC, tmp_path / "a", workers=1)
    assert again.new_runs == 0 and len(_rows(tmp_path / "a" / "results.csv")) == 4
    # a stopped campaign (two rows lost) continues where it stopped
    partial = tmp_path / "b"
    partial.mkdir()
    shutil.copy(tmp_path / "a" / "manifest.json", partial / "manifest.json")
    with open(partial / "results.csv", "w", newline="") as handle:
        lines = (tmp_path / "a" / "results.csv").read_text().splitlines()
        handle.write("\n".join(lines[:3]) + "\n")
    two = run_campaign(SPEC, partial, workers=2)
    assert two.new_runs == 2
    a, b = _rows(tmp_path / "a" / "results.csv"), _rows(partial / "results.csv")
    for ra, rb in zip(a, b, strict=True):
        assert ra["robustness"] == rb["robustness"] and ra["controller.kd"] == rb["controller.kd"]


@pytest.mark.slow
def test_a_record_replays_with_payloadstl_run(tmp_path):
    run_campaign(CampaignSpec(**{**SPEC.__dict__, "runs": 1}), tmp_path / "c", workers=1)
    row = _rows(tmp_path / "c" / "results.csv")[0]
    sc = load_scenario(SPEC.scenario, SPEC.overrides(0))
    rho = check(sc.formula, fly(sc).trace).robustness
    assert float(row["robustness"]) == rho
    sets = [arg for s in SPEC.overrides(0) for arg in ("--set", s)]
    code = main(["run", SPEC.scenario, *sets, "--no-figures", "--quiet", "--out", str(tmp_path / "replay")])
    assert code == 0
    assert json.loads((tmp_path / "replay" / "summary.json").read_text())["robustness"] == rho


@pytest.mark.slow
def test_campaign_on_a_separate_scheduler_and_workers(tmp_path):
    dask = shutil.which("dask", path=str(__import__("pathlib").Path(sys.executable).parent))
    if dask is None:
        pytest.skip("the dask command is not installed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    cmd = [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", addr, "--nthreads", "1", "--no-dashboard"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))  # fmt: skip
        _wait_for_workers(addr, 2)
        remote = run_campaign(SPEC, tmp_path / "remote", scheduler=addr)
        local = run_campaign(SPEC, tmp_path / "local", workers=2)
        assert remote.runs == local.runs == 4
        ra, rb = _rows(tmp_path / "remote" / "results.csv"), _rows(tmp_path / "local" / "results.csv")
        assert [r["robustness"] for r in ra] == [r["robustness"] for r in rb]
    finally:
        for p in procs[::-1]:
            p.terminate()
            p.wait(timeout=30)


def _cluster(n_workers):
    """A scheduler and ``n_workers`` worker processes on localhost: (address, processes)."""
    dask = shutil.which("dask", path=str(__import__("pathlib").Path(sys.executable).parent))
    if dask is None:
        pytest.skip("the dask command is not installed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    cmd = [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(n_workers):
        procs.append(subprocess.Popen([dask, "worker", addr, "--nthreads", "1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))  # fmt: skip
    _wait_for_workers(addr, n_workers)
    return addr, procs


def _wait_for_workers(addr, n, timeout=180.0):
    """Block until the scheduler at ``addr`` is up with ``n`` workers (an event, not a sleep)."""
    from distributed import Client

    deadline = time.monotonic() + timeout
    while True:  # the scheduler process may not listen yet: retry the connection itself
        try:
            with Client(addr, timeout=10) as client:
                client.wait_for_workers(n, timeout=max(1.0, deadline - time.monotonic()))
            return
        except OSError:
            if time.monotonic() > deadline:
                raise


@pytest.mark.slow
def test_a_worker_killed_mid_campaign_loses_no_run(tmp_path):
    spec = CampaignSpec(**{**SPEC.__dict__, "runs": 8, "sets": ("duration=6", "backend.name=ideal")})
    addr, procs = _cluster(2)
    killed = []

    def kill_one(done, total, ok):
        if not killed:  # the first record is in: kill a worker while the others run
            procs[1].kill()
            killed.append(done)

    try:
        hit = run_campaign(spec, tmp_path / "killed", scheduler=addr, progress=kill_one, figures=False)
    finally:
        for p in procs[::-1]:
            p.kill()
            p.wait(timeout=30)
    assert killed and procs[1].returncode is not None
    clean = run_campaign(spec, tmp_path / "clean", workers=2, figures=False)
    assert hit.runs == clean.runs == 8
    ra, rb = _rows(tmp_path / "killed" / "results.csv"), _rows(tmp_path / "clean" / "results.csv")
    assert [r["seed"] for r in ra] == [r["seed"] for r in rb]
    assert [r["robustness"] for r in ra] == [r["robustness"] for r in rb]
    assert all(r["status"] != "error" for r in ra)


def test_ball_distribution_draws_vectors_inside_the_ball():
    d = Distribution.parse("disturbance.payload_com_offset=ball(0.05)")
    rng = np.random.default_rng(1)
    pts = np.array([d.draw(rng) for _ in range(4000)])
    r = np.linalg.norm(pts, axis=1)
    assert pts.shape == (4000, 3) and r.max() <= 0.05 + 1e-12
    assert np.mean(r <= 0.05 * 0.5 ** (1 / 3)) == pytest.approx(0.5, abs=0.03)  # uniform in volume
    sc = load_scenario("delivery", [f"disturbance.payload_com_offset={pts[0].tolist()}"])
    assert sc.disturbance.payload_com_offset == pytest.approx(tuple(pts[0]), abs=1e-12)
    with pytest.raises(CampaignError):
        Distribution.parse("a=ball(-1)")


def test_bad_campaign_input_is_refused(tmp_path, capsys):
    assert (
        main(["campaign", "toy", "--runs", "2", "--vary", "x=gauss(1,2)", "--out", str(tmp_path / "d")]) == 2
    )
    assert "expected KEY=uniform" in capsys.readouterr().err
    assert (
        main(["campaign", "toy", "--runs", "2", "--set", "controller.kp=-1", "--out", str(tmp_path / "d")])
        == 2
    )
    assert "controller.kp" in capsys.readouterr().err


@pytest.mark.slow
def test_falsify_finds_a_worse_draw_and_keeps_its_run(tmp_path):
    from payloadstl.campaign import falsify

    spec = CampaignSpec(
        scenario="toy-full",
        runs=1,
        vary=(Distribution.parse("controller.kp=uniform(0.1, 1.0)"),),
        sets=("backend.name=ideal",),
    )
    result = falsify(spec, budget=8, out=tmp_path / "f")
    assert result.evaluations == 8  # the budget is the number of flights searched
    nominal = check(load_scenario("toy-full", ["backend.name=ideal"]).formula,
                    fly(load_scenario("toy-full", ["backend.name=ideal"])).trace).robustness  # fmt: skip
    assert result.robustness <= nominal + 1e-12
    summary = json.loads((tmp_path / "f" / "worst" / "summary.json").read_text())
    assert summary["robustness"] == result.robustness
    assert json.loads((tmp_path / "f" / "falsify.json").read_text())["draw"] == result.draw


@pytest.mark.slow
def test_the_campaign_section_gives_the_defaults(tmp_path, capsys):
    out = tmp_path / "g"
    args = [
        "campaign",
        "delivery-guarantee",
        "--runs",
        "1",
        "--set",
        "duration=1",
    ]
    # the ideal plant models neither turbulence nor rotor faults: refused before flying
    assert main([*args, "--set", "backend.name=ideal", "--workers", "1", "--out", str(out)]) == 2
    assert "ideal backend does not model" in capsys.readouterr().err and not out.exists()
    assert main([*args, "--workers", "1", "--out", str(out)]) == 0
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert "disturbance.wind_speed" in header and "disturbance.rotor_fault_uav" in header
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'duration = 5.0\n[spec]\ntext = "always[0:5](z <= 9)"\n[campaign]\nvary = ["x=gauss(1,2)"]\n'
    )
    assert main(["campaign", str(bad), "--runs", "1", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "campaign.vary" in err and "expected KEY=uniform" in err


def test_campaign_summary_is_strict_json_and_keeps_the_sign_of_infinity(tmp_path):
    from payloadstl.campaign import CampaignResult

    res = CampaignResult(tmp_path, 2, 1, 0.5, (0.1, 0.9), {"p0": -math.inf, "p100": 0.5}, {"diverged": 1},
                         1.0, 0.5, 2)  # fmt: skip
    text = json.dumps(res.to_json(), allow_nan=False)
    assert json.loads(text)["robustness_quantiles"] == {"p0": "-inf", "p100": 0.5}
