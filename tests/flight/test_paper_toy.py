"""The paper's toy example, flown: its numbers pinned (docs/controller.md, "The paper's toy example")."""

from __future__ import annotations

import pytest

from payloadstl.flight import fly
from payloadstl.report.summary import summarise
from payloadstl.scenario import load_scenario


@pytest.mark.parametrize(("name", "rho"), [("toy", 0.091), ("toy-as-written", -32.567)])
def test_the_paper_toy_flies_to_its_numbers(name, rho):
    flight = fly(load_scenario(name))
    summary = summarise(flight)
    assert flight.completed
    assert summary.robustness == pytest.approx(rho, abs=1e-3)
    assert summary.satisfied is (rho > 0)
