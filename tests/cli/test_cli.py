"""The command line: check, demo, bench; exit codes and messages."""

from __future__ import annotations

import json

import pytest

from payloadstl.cli import main
from payloadstl.examples import example_path

TRACE = str(example_path("delivery_trace.csv"))
SPEC = str(example_path("delivery.stl"))


def test_check_text_output(capsys):
    assert main(["check", "--spec", f"@{SPEC}", "--trace", TRACE]) == 0
    out = capsys.readouterr().out
    assert "SATISFIED" in out and out.count("ok ") == 4


def test_check_json(capsys):
    assert main(["check", "--spec", f"@{SPEC}", "--trace", TRACE, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["satisfied"] is True
    assert 0.8 < data["robustness"] < 0.9
    assert len(data["conjuncts"]) == 4
    assert data["robustness"] == min(c["robustness"] for c in data["conjuncts"])
    assert all(set(c) >= {"spec", "robustness"} for c in data["conjuncts"])


def test_violated_spec_still_exits_zero(capsys):
    assert main(["check", "--spec", "always[0:90](z <= 2)", "--trace", TRACE, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["satisfied"] is False and data["robustness"] < 0


def test_infinite_robustness_keeps_its_sign_in_json(capsys):
    assert main(["check", "--spec", "always[100:200](z <= 2)", "--trace", TRACE, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["robustness"] == "inf" and data["satisfied"] is True
    assert main(["check", "--spec", "eventually[100:200](z <= 2)", "--trace", TRACE, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["robustness"] == "-inf" and data["satisfied"] is False
    assert main(["check", "--spec", "eventually[100:200](z <= 2)", "--trace", TRACE]) == 0
    assert "-inf  VIOLATED" in capsys.readouterr().out


@pytest.mark.parametrize(
    "spec,trace_text,fragment",
    [
        ("always[0:1](x <= ", "t,x\n0,1\n", "expected"),
        ("q <= 1", "t,x\n0,1\n", "unknown signal 'q'"),
        ("x <= 1", "t,x\n0,one\n", "is not a number"),
        ("@missing.stl", "t,x\n0,1\n", "cannot read spec file"),
    ],
)
def test_bad_input_exit_2_no_traceback(tmp_path, capsys, spec, trace_text, fragment):
    path = tmp_path / "t.csv"
    path.write_text(trace_text)
    assert main(["check", "--spec", spec, "--trace", str(path)]) == 2
    err = capsys.readouterr().err
    assert fragment in err
    assert "Traceback" not in err
    assert len(err.strip().split("\n")) <= 3  # message, and for a spec the line with its caret


def test_demo_flies_the_delivery(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "SATISFIED" in text and f"report: {out / 'report.html'}" in text
    assert (out / "trajectory.png").is_file()


def test_bench_quick_json(capsys):
    assert main(["bench", "stl", "--quick", "--no-reference", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)["stl"]
    assert data["payloadstl_1khz_ms"] > 0 and data["rtamt_ms"] is None


def test_bench_model_and_controller_quick(capsys):
    assert main(["bench", "model", "controller", "--quick", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["model"]["n4_real_time_factor"] > 1.0
    ctl = data["controller"]
    assert ctl["p50_us"] > 0 and set(ctl["by_n_uavs"]) == {"3", "4", "6", "8", "16"}
    if ctl["cvxpy_p50_us"] is not None:  # same QP, same answer
        assert ctl["max_v_diff"] < 1e-6
