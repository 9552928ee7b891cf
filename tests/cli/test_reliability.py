"""Reliability: never lose a user's data, never a traceback, never a wrong clock or verdict."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payloadstl.bench.fuzz import _trace, fuzz_one, random_spec
from payloadstl.cli import main
from payloadstl.stl import Trace, parse, robustness

FAST = ["--backend", "ideal", "--no-figures", "--quiet", "--set", "duration=2"]


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(code: int, err: str, fragment: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert fragment in err, err


# ----------------------------------------------------------------------- --out never loses data


def test_out_refuses_a_user_folder_and_a_user_file(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    code, _, err = _run(capsys, "run", "toy", *FAST, "--out", "mine")
    _one_line_error(code, err, "not a payloadstl run folder")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
    (tmp_path / "notes.txt").write_text("keep me too")
    code, _, err = _run(capsys, "run", "toy", *FAST, "--out", "notes.txt")
    _one_line_error(code, err, "a file of that name exists")
    assert (tmp_path / "notes.txt").read_text() == "keep me too"
    code, _, err = _run(capsys, "run", "toy", *FAST, "--out", str(tmp_path))  # --out "$PWD"
    _one_line_error(code, err, "not a payloadstl run folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "notes.txt"]


def test_out_replaces_an_earlier_run_only_with_force(tmp_path, capsys):
    out = tmp_path / "runs" / "r1"
    assert _run(capsys, "run", "toy", *FAST, "--out", str(out))[0] == 0
    first = (out / "summary.json").read_text()
    code, _, err = _run(capsys, "run", "toy", *FAST, "--out", str(out))
    _one_line_error(code, err, "pass --force")
    assert (out / "summary.json").read_text() == first
    assert _run(capsys, "run", "toy", *FAST, "--seed", "5", "--out", str(out), "--force")[0] == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 5
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["r1"]  # nothing left beside it
    # a run folder holding a user's file is not a run folder any more
    (out / "my notes.txt").write_text("mine")
    code, _, err = _run(capsys, "run", "toy", *FAST, "--out", str(out), "--force")
    _one_line_error(code, err, "not a payloadstl run folder")


def test_unwritable_out_is_refused_before_flying(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        t0 = time.perf_counter()
        code, _, err = _run(capsys, "run", "delivery", "--backend", "analytic", "--out", str(locked / "r"))
        _one_line_error(code, err, "cannot write")
        assert time.perf_counter() - t0 < 5  # refused before the 90 s flight
    finally:
        locked.chmod(0o700)


def test_default_run_names_stay_under_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = tmp_path / "s.toml"
    spec.write_text('name = "../../x"\nduration = 1.0\n[spec]\ntext = "always[0:1](z <= 5)"\n')
    assert _run(capsys, "run", str(spec), "--backend", "ideal", "--no-figures", "--quiet")[0] == 0
    made = list((tmp_path / "runs").iterdir())
    assert len(made) == 1 and made[0].name.startswith("x-")
    assert not (tmp_path.parent / "x").exists()


# ----------------------------------------------------------------------- every flight is written


def test_a_flight_past_its_last_window_is_written(tmp_path, capsys):
    out = tmp_path / "r"
    spec = "spec.text=always[0:0.5](z <= 5)"  # the term fades out by t = 1.5 s of a 2 s flight
    code, stdout, _ = _run(capsys, "run", "toy", *FAST, "--set", "gamma.mode=synthesised", "--set", spec,
                           "--out", str(out))  # fmt: skip
    assert code == 0, stdout
    trace = Trace.from_csv(out / "trace.csv")
    assert trace["b_active"][0] == 1.0 and trace["b_active"][-1] == 0.0  # no term active at the end
    assert np.all(trace["b"][trace["b_active"] == 0] == 0.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["min_b"] == pytest.approx(float(np.min(trace["b"][trace["b_active"] > 0])))


def test_infinite_robustness_keeps_its_sign(tmp_path, capsys):
    out = tmp_path / "r"
    spec = "spec.text=eventually[50:60](z >= 1)"  # the window lies past a 2 s flight: -inf
    sets = ["--set", "gamma.mode=synthesised", "--set", "gamma.check_deadlines=false", "--set", spec]
    code, stdout, _ = _run(capsys, "run", "toy", *FAST, *sets, "--out", str(out))
    assert code == 0
    assert "robustness -inf m" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["robustness"] == "-inf" and summary["satisfied"] is False
    assert main(["report", str(out)]) == 0  # and reads back


def test_divergence_is_reported_with_its_reason(tmp_path, capsys):
    out = tmp_path / "r"
    code, _, err = _run(
        capsys, "run", "toy", "--backend", "analytic", "--no-figures", "--quiet", "--out", str(out)
    )
    assert code == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["completed"] is False
    assert "below the ground" in summary["message"] and "below the ground" in err
    assert Trace.from_csv(out / "trace.csv")["z"].min() > -1.1


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_stop_cleanly_with_the_partial_trace(tmp_path, sig, code):
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "payloadstl", "run", "delivery", "--backend", "analytic", "--no-figures",
           "--set", "duration=5000", "--out", str(out)]  # fmt: skip
    # stderr on a terminal shows the progress bar: the signal goes once the flight is under way
    # (imports and JIT compile take seconds cold, longer on a loaded machine), not after a fixed sleep
    master, slave = _terminal()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, cwd=tmp_path)
    os.close(slave)
    seen = _read_until(master, re.compile(rb"\s(\d+\.\d)/5000 s"), lambda m: float(m.group(1)) >= 1.0, 300.0)
    assert seen, "the flight never reported progress"
    proc.send_signal(sig)
    stdout, _ = proc.communicate(timeout=60)
    err = _drain(master)
    assert proc.returncode == code, err + stdout
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["status"] == "stopped"
    assert 0 <= summary["simulated_s"] < 5000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # no temporary folder leaked


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_falsification_interrupted_mid_flight_stops_and_says_so(tmp_path, sig, code):
    """The signal lands inside a flight (flights are most of a falsification's time): the search
    stops there, keeps the finished evaluations, writes ``interrupted: true`` and exits 130/143."""
    out = tmp_path / "f"
    cmd = [sys.executable, "-m", "payloadstl", "falsify", "toy-full", "--budget", "60", "--vary",
           "disturbance.payload_mass_scale=uniform(0.9,1.1)", "--out", str(out)]  # fmt: skip
    master, slave = _terminal()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, cwd=tmp_path)
    os.close(slave)
    seen = _read_until(master, re.compile(rb"\b(\d+)/60\b"), lambda m: int(m.group(1)) >= 1, 300.0)
    assert seen, "the falsification never finished a flight"
    proc.send_signal(sig)
    stdout, _ = proc.communicate(timeout=120)
    err = _drain(master)
    assert proc.returncode == code, err + stdout
    assert "Traceback" not in err
    saved = json.loads((out / "falsify.json").read_text())
    assert saved["interrupted"] is True and 1 <= saved["evaluations"] < 60


def test_a_campaign_interrupted_at_the_terminal_says_where_its_records_are(tmp_path):
    """Ctrl-C reaches the whole process group (the workers too): one line says how many runs are
    recorded and that the same command continues; no worker traceback, no Dask warning."""
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "payloadstl", "campaign", "toy-full", "--runs", "400", "--workers", "2",
           "--no-figures", "--out", str(out)]  # fmt: skip
    master, slave = _terminal()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, cwd=tmp_path,
                            start_new_session=True)  # fmt: skip
    os.close(slave)
    seen = _read_until(master, re.compile(rb"\b(\d+)/400\b"), lambda m: int(m.group(1)) >= 2, 300.0)
    assert seen, "the campaign never recorded a run"
    os.killpg(proc.pid, signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    err = _drain(master)
    assert proc.returncode == 130, err + stdout
    assert "Traceback" not in err and "CancelledError" not in err, err
    line = re.search(r"interrupted: (\d+) of 400 runs recorded in .*results\.csv; the same command again "
                     r"continues", err)  # fmt: skip
    assert line, err
    rows = (out / "results.csv").read_text().splitlines()[1:]
    assert len(rows) == int(line.group(1)) and 2 <= len(rows) < 400


def _terminal() -> tuple[int, int]:
    """A pseudo-terminal (master, slave) of 24 x 120 (a size-0 terminal hides tqdm's bar)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    return master, slave


def _read_until(fd: int, pattern: re.Pattern[bytes], accept, timeout: float) -> bool:
    """Read ``fd`` until ``pattern`` matches with ``accept(match)`` true, or ``timeout`` seconds."""
    buf = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if not ready:
            continue
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            return False
        if not chunk:
            return False
        buf = buf[-256:] + chunk
        if any(accept(m) for m in pattern.finditer(buf)):
            return True
    return False


def _drain(fd: int) -> str:
    """What is left to read on ``fd`` (the child has exited), decoded."""
    out = b""
    while select.select([fd], [], [], 0.2)[0]:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(fd)
    return out.decode(errors="replace")


# ----------------------------------------------------------------------- clocks and sampling


def test_uniform_sampling_is_relative_to_the_step():
    phi = parse("eventually[0.9:1.2](x >= 1)")
    t = np.array([0.0, 0.1, 1.0, 1.1, 2.0])
    x = np.array([0.0, 5.0, 0.0, 0.0, 5.0])
    base = robustness(phi, {"t": t, "x": x})
    shifted = robustness(phi, {"t": t + 1.7e9, "x": x})
    assert base == shifted == -1.0  # t + [0.9, 1.2] holds samples 1.0 and 1.1 only


@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("backend.dt=0.003", "does not divide the control period"),
        ("controller.rate_hz=5000", "must be <= 1000"),
        ("controller.rate_hz=0.01", "must be >= 1"),
        ("backend.dt=0.05", "must be <= 0.02"),
    ],
)
def test_time_is_exact_or_refused(capsys, override, fragment):
    code, _, err = _run(capsys, "run", "delivery", "--set", override)
    _one_line_error(code, err, fragment)


def test_simulated_time_matches_trace_time():
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    sc = load_scenario("toy", ["duration=2", "backend.dt=0.004", "controller.rate_hz=50"])
    flight = fly(sc)
    assert flight.trace["t"][-1] == pytest.approx(2.0)
    assert flight.trace.n_samples == 101


# ----------------------------------------------------------------------- malformed input corpus

SCENARIOS = [
    ("[system]\nn_uavs = 3\n", "apply to preset = 'regular'"),
    ("[controller]\nkp = -1\n", "controller.kp must be >= 0"),
    ("[controller]\naccel_limit = -2\n", "controller.accel_limit must be positive"),
    ("[controller]\nauthority = 5\n", "controller.authority must be <= 1"),
    ("[initial]\nposition = [0, nan, 0]\n", "initial.position must be finite"),
    ("seed = -1\n", "seed must be >= 0"),
    (
        '[[gamma.terms]]\ncenter = [0, 0, 0]\ngamma = {kind = "linear", offset = "a", slope = -1}\n',
        "finite number",
    ),
    (
        '[[gamma.terms]]\ncenter = ["a", 0, 0]\ngamma = {kind = "linear", offset = 1, slope = -1}\n',
        "center must be",
    ),
    ('[[gamma.terms]]\ncenter = [0, 0, 0]\ngamma = {kind = "linear", offset = 1}\n', "missing slope"),
    ("[air]\ngust_sigma = 1e400\n", "air.gust_sigma must be finite"),
    ("[run]\ndivergence_distance = -5\n", "run.divergence_distance must be positive"),
    ('[spec]\ntext = "x <= 1e400"\n', "out of range"),
    ('[spec]\ntext = "x <= 1/0"\n', "division by the constant 0"),
    ("[spec\n", "s.toml"),
]


@pytest.mark.parametrize(("extra", "fragment"), SCENARIOS)
def test_malformed_scenarios(tmp_path, capsys, extra, fragment):
    path = tmp_path / "s.toml"
    base = (
        'duration = 5.0\n[spec]\ntext = "always[0:5](z <= 50)"\n'
        if "[spec]" not in extra
        else "duration = 5.0\n"
    )
    path.write_text(base + extra if extra.startswith("[") else extra + base)
    code, _, err = _run(capsys, "run", str(path), "--out", str(tmp_path / "r"))
    _one_line_error(code, err, fragment)
    assert not (tmp_path / "r").exists()


def test_non_utf8_inputs(tmp_path, capsys):
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"always[0:1](x <= \xff)")
    trace = tmp_path / "t.csv"
    trace.write_text("t,x\n0,1\n")
    code, _, err = _run(capsys, "check", "--spec", f"@{bad}", "--trace", str(trace))
    _one_line_error(code, err, "not UTF-8")
    scen = tmp_path / "s.toml"
    scen.write_bytes(b'name = "\xff"\n')
    code, _, err = _run(capsys, "run", str(scen))
    _one_line_error(code, err, "not UTF-8")
    trace.write_bytes(b"t,x\n0,\xff\n")
    code, _, err = _run(capsys, "check", "--spec", "x <= 1", "--trace", str(trace))
    _one_line_error(code, err, "not UTF-8")


CSVS = [
    ("\ufefft,x\n0,1\n1,2\n", None),  # a BOM is not part of the first column's name
    ("t,x\n0,1_000\n", "is not a number"),
    ("t,x\n0,1\n0,2\n", "does not increase"),
    ("t,x\n0,nan\n", "value is 'nan'"),
    ("x\n1\n", "no time column 't'"),
    ("", "empty file"),
    ("t,x\n0,1,2\n", "extra columns"),
]


@pytest.mark.parametrize(("text", "fragment"), CSVS)
def test_malformed_csvs(tmp_path, capsys, text, fragment):
    path = tmp_path / "t.csv"
    path.write_text(text, encoding="utf-8")
    code, out, err = _run(capsys, "check", "--spec", "always(x <= 5)", "--trace", str(path))
    if fragment is None:
        assert code == 0 and "SATISFIED" in out
    else:
        _one_line_error(code, err, fragment)


@pytest.mark.parametrize(
    ("summary", "fragment"),
    [
        ("[]", "expected a JSON object"),
        ("{}", "missing key"),
        ('{"scenario": "x"}', "missing key"),
        ("{", "not valid JSON"),
    ],
)
def test_malformed_summaries(tmp_path, capsys, summary, fragment):
    run = tmp_path / "r"
    run.mkdir()
    (run / "summary.json").write_text(summary)
    (run / "trace.csv").write_text("t,x\n0,1\n")
    code, _, err = _run(capsys, "report", str(run))
    _one_line_error(code, err, fragment)


def test_report_on_a_trace_without_b(tmp_path, capsys):
    out = tmp_path / "r"
    assert _run(capsys, "run", "toy", *FAST, "--out", str(out))[0] == 0
    (out / "trace.csv").write_text("t,x,y,z\n0,0,0,0\n1,0,0,0\n")
    code, _, err = _run(capsys, "report", str(out))
    _one_line_error(code, err, "no column 'b'")


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("x <= 1e400", "out of range"),
        ("eventually[1e400:inf](x <= 1)", "out of range"),
        ("x <= 1/0", "division by the constant 0"),
        ("not " * 500 + "x <= 1", "nested too deeply"),
        (" + ".join(["x"] * 400) + " <= 1", "nested too deeply"),
        (" until ".join(["x <= 1"] * 400), "nested too deeply"),
        ("(" * 400 + "x <= 1" + ")" * 400, "nested too deeply"),
    ],
)
def test_hostile_specs_are_refused(tmp_path, capsys, spec, fragment):
    trace = tmp_path / "t.csv"
    trace.write_text("t,x\n0,1\n1,2\n")
    code, _, err = _run(capsys, "check", "--spec", spec, "--trace", str(trace))
    _one_line_error(code, err, fragment)


@pytest.mark.parametrize("spec", ["eventually[1e307:1e308](x <= 1)", "(x <= 1) until[1e300:1e301] (x >= 0)"])
def test_huge_windows_are_empty_windows(spec):
    t = np.arange(0.0, 5.0, 0.5)
    rho = robustness(parse(spec), {"t": t, "x": np.zeros_like(t)})
    assert rho == -np.inf


def test_set_value_with_a_newline_is_refused(capsys):
    code, _, err = _run(capsys, "run", "toy", "--set", "spec.text=x <= 1\nor y")
    _one_line_error(code, err, "must be on one line")


def test_bad_fps_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", "toy", "--video", "--fps", "0"])
    assert info.value.code == 2
    assert "between 1 and 120" in capsys.readouterr().err


# ----------------------------------------------------------------------- fuzzing


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.randoms(use_true_random=False))
def test_fuzzed_specs_never_escape(r):
    outcome = fuzz_one(random_spec(r), _TRACE)  # any exception but PayloadSTLError escapes and fails
    assert outcome.startswith(("refused", "checked"))


_TRACE = _trace()


def test_fuzz_counts_outcomes():
    from payloadstl.bench.fuzz import run_fuzz

    result = run_fuzz(2000, seed=7)
    assert sum(result.counts.values()) == 2000
    assert not [k for k in result.counts if k.startswith("uncaught")], result.lines()
    assert result.counts.get("checked and compiled", 0) > 50  # the valid path is exercised too


def test_summary_file_round_trip(tmp_path, capsys):
    from payloadstl.report.output import load_run

    out = tmp_path / "r"
    assert _run(capsys, "run", "toy", *FAST, "--out", str(out))[0] == 0
    _, summary = load_run(out)
    assert summary.to_json() == json.loads((out / "summary.json").read_text())
    assert Path(out / "report.html").is_file()


def test_zero_runs_is_refused_as_zero_not_as_missing(tmp_path, capsys):
    code, _, err = _run(capsys, "campaign", "toy", "--runs", "0", "--out", str(tmp_path / "c"))
    assert code == 2 and "--runs must be at least 1, got 0" in err and "required" not in err


def test_a_negative_seed_is_named_as_the_flag_given(capsys):
    code, _, err = _run(capsys, "run", "toy", "--seed", "-1", "--no-figures")
    assert code == 2 and "--seed must be >= 0, got -1" in err and "--set" not in err
