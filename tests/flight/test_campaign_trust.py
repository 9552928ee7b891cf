"""Campaigns and run folders a user can trust: checked before flying, one writer, provenance."""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")

from payloadstl.campaign import (
    CampaignError,
    CampaignSpec,
    Distribution,
    FalsifyInterrupted,
    falsify,
    run_campaign,
    validate,
)
from payloadstl.campaign.results import ResultsFile, summarise
from payloadstl.cli import main
from payloadstl.flight import fly
from payloadstl.scenario import load_scenario

FAST = ("duration=3", "backend.name=ideal")


def _spec(**kw) -> CampaignSpec:
    base = {
        "scenario": "toy-full",
        "runs": 3,
        "seed_start": 5,
        "vary": (Distribution.parse("controller.kd=uniform(1.2, 1.8)"),),
        "sets": FAST,
    }
    return CampaignSpec(**{**base, **kw})


def _campaign(tmp_path: Path, *extra: str, out: str = "c") -> list[str]:
    return ["campaign", "toy-full", "--runs", "2", "--set", FAST[0], "--set", FAST[1], *extra,
            "--out", str(tmp_path / out)]  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--vary", "disturbance.payload_mass_scale=choice(1, abc, 2.5)"], "'abc'"),
        (["--vary", "disturbance.payload_mass_scale=normal(1, 2)"], "payload_mass_scale = -11"),
        (["--vary", "disturbance.rotor_fault_uav=choice(1, 9)"], "rotor_fault_uav = 9"),
        (["--vary", "disturbance.wind_speed=uniform(0, 5)"], "does not model wind"),
        (["--vary", "air.density=uniform(1, 1.2)"], "does not model air"),
        (["--vary", "seed=uniform(0, 9)"], "seed cannot vary"),
        (["--vary", "controller.kd=uniform(1, 2)", "--vary", "controller.kd=uniform(2, 3)"], "drawn twice"),
        (["--workers", "0"], "--workers"),
        (["--workers", "-1"], "--workers"),
        (["--seed-start", "-3"], "--seed-start"),
        (["--set", "controller.kp=-1"], "controller.kp"),
    ],
)
def test_bad_requests_are_refused_before_anything_flies(tmp_path, capsys, extra, message):
    t0 = time.perf_counter()
    assert main(_campaign(tmp_path, *extra)) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "c").exists()  # nothing written
    assert time.perf_counter() - t0 < 30


def test_out_rules_nothing_a_user_wrote_is_replaced(tmp_path, capsys):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    assert main(_campaign(tmp_path, out="notes.txt")) == 2
    assert "a file of that name exists" in capsys.readouterr().err and a_file.read_text() == "mine"
    user = tmp_path / "mine"
    user.mkdir()
    (user / "report.html").write_text("my report")
    (user / "summary.json").write_text("{}")
    assert main(_campaign(tmp_path, out="mine")) == 2
    assert "did not write" in capsys.readouterr().err
    assert (user / "report.html").read_text() == "my report" and (user / "summary.json").read_text() == "{}"
    # a run folder is not a campaign folder either
    assert main(["run", "toy", "--set", "duration=1", "--out", str(tmp_path / "run")]) in (0, 3)
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert main(_campaign(tmp_path, out="run")) == 2
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before
    # falsify keeps to its own folders too
    assert main(["falsify", "toy-full", "--vary", "controller.kd=uniform(1, 2)", "--budget", "4",
                 "--set", FAST[0], "--set", FAST[1], "--out", str(user)]) == 2  # fmt: skip
    assert "falsify does not write" in capsys.readouterr().err


def test_a_scheduler_nobody_listens_on_is_named(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    assert main(_campaign(tmp_path, "--scheduler", f"tcp://127.0.0.1:{port}")) == 2
    assert "no Dask scheduler answered" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 40


def test_validation_covers_the_whole_support():
    # every value a distribution can draw is checked, not only the first draw
    validate(_spec(vary=(Distribution.parse("controller.kd=uniform(1.2, 1.8)"),)))
    with pytest.raises(CampaignError, match="can draw"):
        validate(_spec(vary=(Distribution.parse("controller.kd=choice(1.5, -2)"),)))
    d = Distribution.parse("disturbance.payload_mass_scale=normal(1, 0.05)")
    lo, _, hi = d.support()
    assert (lo, hi) == (pytest.approx(0.7), pytest.approx(1.3))
    import numpy as np

    rng = np.random.default_rng(0)
    assert all(0.7 <= d.draw(rng) <= 1.3 for _ in range(2000))  # truncated at 6 sigma


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_resume_doubling_tearing_and_other_settings(tmp_path):
    out = tmp_path / "c"
    spec = _spec()
    first = run_campaign(spec, out, workers=1, keep_worst=0, figures=False)
    assert first.runs == 3 and first.manifest is not None
    clean = {r["seed"]: r for r in _rows(out / "results.csv")}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["vary"] == ["controller.kd=uniform(1.2, 1.8)"] and manifest["seed_start"] == 5
    assert json.loads((out / "summary.json").read_text())["manifest"]["backend"] == "ideal"
    # the same campaign again: nothing flown, one row per seed
    again = run_campaign(spec, out, workers=1, keep_worst=0, figures=False)
    assert again.new_runs == 0 and len(_rows(out / "results.csv")) == 3
    # a torn last row (a killed process): cut off and that run flown again, equal to the clean one
    data = (out / "results.csv").read_bytes()
    (out / "results.csv").write_bytes(data[: len(data) - 25])
    torn = run_campaign(spec, out, workers=1, keep_worst=0, figures=False)
    assert torn.new_runs == 1
    rows = _rows(out / "results.csv")
    assert sorted(r["seed"] for r in rows) == ["5", "6", "7"]
    for r in rows:
        assert r["robustness"] == clean[r["seed"]]["robustness"]
        assert r["controller.kd"] == clean[r["seed"]]["controller.kd"]
    # other settings on the same folder: refused, naming what differs, nothing written
    before = (out / "results.csv").read_bytes()
    for other, what in [
        (_spec(vary=(Distribution.parse("controller.kd=uniform(1.0, 1.8)"),)), "vary was"),
        (_spec(seed_start=1), "seed_start was 5, now 1"),
        (_spec(sets=("duration=4", "backend.name=ideal")), "sets was"),
    ]:
        with pytest.raises(CampaignError, match=what):
            run_campaign(other, out, workers=1, keep_worst=0, figures=False)
    assert (out / "results.csv").read_bytes() == before
    # more runs of the same campaign continue it
    more = run_campaign(_spec(runs=4), out, workers=1, keep_worst=0, figures=False)
    assert more.new_runs == 1 and more.runs == 4


def test_one_writer_per_folder(tmp_path):
    out = tmp_path / "c"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        out.mkdir()
        (out / ".lock").write_text(f"{holder.pid} {socket.gethostname()} 2026-12-15T00:00:00\n")
        with pytest.raises(CampaignError, match=f"pid {holder.pid}"), ResultsFile(out, ["seed", "x"]):
            pass
    finally:
        holder.kill()
        holder.wait()
    # its holder gone: the lock is stale and taken over, and released after
    with ResultsFile(out, ["seed", "x"]) as results:
        results.append({"seed": 1, "x": 2})
        assert (out / ".lock").read_text().split()[0] == str(os.getpid())
    assert not (out / ".lock").exists()
    assert (out / "results.csv").read_text() == "seed,x\n1,2\n"


def test_errors_are_not_missions(tmp_path):
    row = {"robustness": "0.5", "satisfied": "True", "completed": "True", "status": "completed",
           "min_b": "0.1", "infeasible_steps": "0", "recovery_steps": "0", "wall_s": "1.0",
           "error": ""}  # fmt: skip
    err = {**row, "robustness": "nan", "satisfied": "False", "completed": "False", "status": "error",
           "error": "the backend refused"}  # fmt: skip
    rows = [{"seed": "1", **row}, {"seed": "2", **err}, {"seed": "3", **row, "robustness": "-0.2",
            "satisfied": "False"}]  # fmt: skip
    res = summarise(tmp_path, rows, 1.0, 3, None)
    assert (res.runs, res.satisfied, res.rate) == (2, 1, 0.5)  # the error is not in the rate
    assert res.errors == [{"seed": 2, "message": "the backend refused"}]
    assert any("ERRORS: 1 run(s) could not fly" in line for line in res.lines())
    assert json.loads((tmp_path / "summary.json").read_text())["errors"][0]["seed"] == 2
    assert [w["seed"] for w in res.worst] == [3, 1]  # errors are not the worst runs either


@pytest.mark.slow
def test_falsify_interrupted_keeps_the_best_so_far(tmp_path):
    spec = CampaignSpec("toy-full", 1, vary=(Distribution.parse("controller.kp=uniform(0.1, 1.0)"),),
                        sets=("duration=3",), backend="ideal")  # fmt: skip

    def stop_after_two(done: int, budget: int, best: float) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(FalsifyInterrupted) as info:
        falsify(spec, 8, tmp_path / "f", progress=stop_after_two)
    res = info.value.result
    assert res.interrupted and res.evaluations == 2 and math.isfinite(res.robustness)
    saved = json.loads((tmp_path / "f" / "falsify.json").read_text())
    assert saved["interrupted"] is True and saved["evaluations"] == 2
    assert saved["replay"].startswith("payloadstl run toy-full ")
    assert saved["replay"].endswith("--backend ideal")
    # the printed replay line runs as printed and gives the robustness found
    draw = res.draw["controller.kp"]
    sc = load_scenario("toy-full", [*spec.sets, f"controller.kp={draw!r}", "seed=1", "backend.name=ideal"])
    from payloadstl.stl import check

    assert check(sc.formula, fly(sc).trace).robustness == pytest.approx(res.robustness, abs=1e-12)


def test_run_folders_record_what_was_flown(tmp_path):
    out = tmp_path / "r"
    sets = ["duration=4", "disturbance.payload_mass_scale=1.05", "controller.kd=1.6"]
    assert main(["run", "toy-full", *(a for s in sets for a in ("--set", s)), "--out", str(out)]) in (0, 3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overrides"] == sets and summary["source"].endswith("toy-full.toml")
    assert summary["disturbances"] == {"payload_mass": "payload_mass_scale = 1.05"}
    assert summary["backend"] and summary["version"] and "seed" in summary
    # the resolved scenario replays the run exactly
    again = load_scenario(str(out / "scenario.toml"))
    assert again == load_scenario("toy-full", sets)
    assert main(["run", str(out / "scenario.toml"), "--out", str(tmp_path / "r2")]) in (0, 3)
    assert json.loads((tmp_path / "r2" / "summary.json").read_text())["robustness"] == summary["robustness"]


def test_air_on_a_backend_without_air_is_refused(tmp_path, capsys):
    code = main(["run", "delivery", "--backend", "analytic", "--set", "air.wind=[15, 0, 0]",
                 "--out", str(tmp_path / "w")])  # fmt: skip
    assert code == 2
    assert "does not model air (air.wind" in capsys.readouterr().err and not (tmp_path / "w").exists()


@pytest.mark.slow
def test_report_rebuilds_a_campaign_folder(tmp_path, capsys):
    out = tmp_path / "c"
    run_campaign(_spec(runs=2), out, workers=1, keep_worst=0, figures=False)
    assert not (out / "report.html").exists()
    assert main(["report", str(out)]) == 0
    html = (out / "report.html").read_text()
    assert "What was flown (manifest.json)" in html and "controller.kd=uniform(1.2, 1.8)" in html
    assert json.loads((out / "summary.json").read_text())["runs"] == 2


@pytest.mark.slow
@pytest.mark.parametrize(("goal", "verdict"), [(2.0, "True"), (30.0, "False")])
def test_stop_decided_gives_the_same_verdicts_in_less_flight(tmp_path, goal, verdict):
    # a reach whose deadline comes early (3 s): 2 m away it is met and the hold decides it at
    # 9 s; 30 m away (deadline checks off) it is missed, decided at 3 s; the flights last 12 s
    scenario = tmp_path / "m.toml"
    scenario.write_text(
        'name = "m"\nduration = 12.0\n[initial]\nposition = [0.0, 0.0, 2.0]\n'
        "[gamma]\ncheck_deadlines = false\n"
        f'[spec]\ntext = """\neventually[0:3](dist(x, y, z, {goal}, 0, 2) <= 0.3)\n'
        'and always[6:9](z <= 2.5)\n"""\n[backend]\nname = "ideal"\n'
    )
    base = {"scenario": str(scenario), "runs": 3, "seed_start": 1,
            "vary": (Distribution.parse("controller.kd=uniform(1.5, 2.5)"),)}  # fmt: skip
    full = run_campaign(CampaignSpec(**base), tmp_path / "full", workers=1, keep_worst=0, figures=False)
    fast = run_campaign(CampaignSpec(**base, stop_decided=True), tmp_path / "fast", workers=1, keep_worst=0,
                        figures=False)  # fmt: skip
    a = {r["seed"]: r for r in _rows(tmp_path / "full" / "results.csv")}
    b = {r["seed"]: r for r in _rows(tmp_path / "fast" / "results.csv")}
    assert {r["satisfied"] for r in a.values()} == {verdict}
    assert {k: r["satisfied"] for k, r in a.items()} == {k: r["satisfied"] for k, r in b.items()}
    for seed, r in b.items():
        assert r["status"] == "decided" and float(r["simulated_s"]) < float(a[seed]["simulated_s"])
        lo, hi = float(r["rho_lo"]), float(r["rho_hi"])
        assert lo <= float(a[seed]["robustness"]) <= hi  # the interval holds the full flight's value
    assert fast.decided_runs == 3 and fast.saved_s > 0 and full.decided_runs == 0
    assert any("stopped once decided" in line for line in fast.lines())


@pytest.mark.slow
def test_falsify_stops_hopeless_candidates(tmp_path):
    scenario = tmp_path / "m.toml"
    scenario.write_text(
        'name = "m"\nduration = 12.0\n[initial]\nposition = [0.0, 0.0, 2.0]\n'
        '[spec]\ntext = """\neventually[0:3](dist(x, y, z, 2, 0, 2) <= 0.3)\n'
        'and always[6:9](z <= 2.5)\n"""\n[backend]\nname = "ideal"\n'
    )
    spec = CampaignSpec(str(scenario), 1, vary=(Distribution.parse("controller.kd=uniform(1.0, 3.0)"),))
    res = falsify(spec, 8, tmp_path / "f")
    assert res.evaluations == 8 and res.stopped_early >= 1 and res.saved_s > 0
    # the worst draw was flown whole: its robustness is a value, the one a full flight gives
    sc = load_scenario(str(scenario), list(res.overrides))
    from payloadstl.stl import check

    assert check(sc.formula, fly(sc).trace).robustness == pytest.approx(res.robustness, abs=1e-12)
    saved = json.loads((tmp_path / "f" / "falsify.json").read_text())
    assert saved["stopped_early"] == res.stopped_early
