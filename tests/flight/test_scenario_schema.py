"""Configuration declared once: the section dataclasses are the schema; show round-trips."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from payloadstl.barriers.temporal import TEMPORALS, temporal_from_dict, temporal_to_dict
from payloadstl.cli import build_parser, main
from payloadstl.control.allocation import ALLOCATIONS
from payloadstl.control.hocbf_qp import CLASS_K
from payloadstl.control.nominal import NOMINALS
from payloadstl.errors import ScenarioError
from payloadstl.scenario import Scenario, dump_scenario, list_scenarios, load_scenario
from payloadstl.schema import is_section, settings_of
from payloadstl.sim.backend import BACKENDS


def _sections(cls=Scenario):
    yield cls
    for _, _, tp in settings_of(cls):
        if is_section(tp):
            yield from _sections(tp)


def test_every_key_is_documented():
    for cls in _sections():
        for f, s, tp in settings_of(cls):
            assert s.doc or is_section(tp), f"{cls.__name__}.{f.name} has no doc"


@pytest.mark.parametrize("name", [n for n, _ in list_scenarios()])
def test_show_round_trips(tmp_path, name):
    sc = load_scenario(name)
    text = dump_scenario(sc)
    tomllib.loads(text)  # valid TOML
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    again = load_scenario(str(path))
    for f in dataclasses.fields(Scenario):
        if f.name != "source":
            assert getattr(again, f.name) == getattr(sc, f.name), f.name


def test_show_lists_defaults_with_docs(capsys):
    assert main(["show", "toy", "--set", "controller.k1=3"]) == 0
    out = capsys.readouterr().out
    assert "k1 = 3.0" in out and "# gain of alpha_1" in out
    assert "gps_pos_sigma = 0.02" in out  # a default the toy file does not write
    assert "[[gamma.terms]]" in out


def test_errors_name_file_line_and_key(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('duration = 5.0\n[spec]\ntext = "always[0:5](x <= 1)"\n[controller]\nk1 = -2\n')
    with pytest.raises(ScenarioError, match=r"s\.toml:5: controller\.k1 must be positive"):
        load_scenario(str(path))


def test_registries_drive_choices():
    parser = build_parser()
    run = parser._subparsers._group_actions[0].choices["run"]  # type: ignore[union-attr]
    backend = next(a for a in run._actions if a.dest == "backend")
    assert tuple(backend.choices) == BACKENDS.names()
    from payloadstl.control.settings import ControllerSection

    meta = {f.name: s for f, s, _ in settings_of(ControllerSection)}
    assert meta["allocation"].allowed() == ALLOCATIONS.names()
    assert meta["nominal"].allowed() == NOMINALS.names()
    assert meta["alpha"].allowed() == CLASS_K.names()
    with pytest.raises(ScenarioError, match="'linear', 'square'"):
        load_scenario("toy", ['controller.alpha="cubic"'])


@pytest.mark.parametrize("kind", TEMPORALS.names())
def test_temporal_templates_round_trip(kind):
    cls = TEMPORALS.get(kind)
    values = {f.name: float(i + 1) for i, f in enumerate(dataclasses.fields(cls))}
    g = temporal_from_dict({"kind": kind, **values})
    assert temporal_to_dict(g) == {"kind": kind, **values}
    assert temporal_from_dict(temporal_to_dict(g)) == g


def test_a_new_backend_is_one_file_and_one_line(tmp_path, monkeypatch):
    """The worked example of docs/architecture.md, taken from the page itself."""
    import re
    import sys
    from pathlib import Path

    from payloadstl.flight import backend_for, fly

    doc = (Path(__file__).parents[2] / "docs" / "architecture.md").read_text()
    section = doc[doc.index("## How to add a backend") :]
    code, line = re.findall(r"```python\n(.*?)```", section, re.S)[:2]
    (tmp_path / "frozen_backend.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(BACKENDS, "_entries", dict(BACKENDS._entries))
    monkeypatch.setattr(BACKENDS, "_docs", dict(BACKENDS._docs))
    exec(line.replace("payloadstl.sim.frozen", "frozen_backend"), {"BACKENDS": BACKENDS})
    sc = load_scenario("delivery", ["duration=2", "backend.name=frozen"])
    flight = fly(sc, backend_for(sc))
    assert flight.backend == "frozen" and flight.completed
    assert float(flight.trace["t"][-1]) == pytest.approx(2.0)
    sys.modules.pop("frozen_backend", None)
