"""The fused controller step (control/fused.py) against the readable one (MissionController._step_forces).

Over whole flights, each step is taken twice from the same controller state: the readable step
first (its state loaded from the kernel's), then the fused one, whose result the flight flies
on; every record field and force must agree to the QP solver's tolerance. The flights cover
the delivery, a tube around an obstacle, contact (the observer and lean frozen), the guarantee
profile in MuJoCo (observer, lean, tilt, faults, GPS/IMU) and a generated mission that recovers.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest

from payloadstl.barriers import BallTerm, CompositeBarrier
from payloadstl.barriers.temporal import Constant
from payloadstl.control import daqp_c
from payloadstl.control.allocation import make_allocation
from payloadstl.control.fused import Arena, FusedStep, _v1, _v2, _v3
from payloadstl.control.hocbf_qp import HOCBFQP, HOCBFOptions
from payloadstl.control.mission import MissionController
from payloadstl.control.nominal import NominalOptions
from payloadstl.errors import ParameterError
from payloadstl.flight import fly
from payloadstl.jit import AVAILABLE, njit
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.params import SystemParams
from payloadstl.scenario import load_scenario

pytestmark = pytest.mark.skipif(
    not AVAILABLE, reason="numba is not installed: pip install 'payloadstl[fast]'"
)

FIELDS = ("b", "psi1", "v", "v_nom", "slack", "status", "recovery", "d_hat", "at_rate", "at_cone",
          "at_thrust", "safety_slack", "lean", "frozen", "exact")  # fmt: skip


def _gap(a: object, b: object) -> float:
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if np.any(np.isnan(x) != np.isnan(y)) or np.any(np.isinf(x) != np.isinf(y)):
        return math.inf
    fin = np.isfinite(x)
    if np.any(np.isinf(x) & (x != y)):
        return math.inf
    return float(np.max(np.abs(x[fin] - y[fin]), initial=0.0))


def _twin_flight(sc, monkeypatch) -> tuple[dict[str, float], dict[str, int]]:
    """Fly ``sc`` on the fused step, taking every step with the readable one too (same state)."""
    worst: dict[str, float] = {}
    seen = {"fused": 0, "recovery": 0, "frozen": 0, "solved": 0, "failed": 0, "qp": 0}
    original = MissionController.step

    def twin(self, t, state, contact=False):
        if not self._fused_built:
            self._build_fused()
        fused = self._fused
        if fused is None:
            return original(self, t, state, contact)
        alloc = self.allocation
        lean, rref = alloc.lean_state.copy(), alloc._rref_a.copy()
        self.set_controller_state(fused.export_state())
        alloc.reference_current()  # the kernel keeps the reference up to date
        cmd_r, rec_r, _ = self._step_forces(self.force_qp, t, state, contact)
        alloc.lean_state[:], alloc._rref_a[:] = lean, rref
        cmd, rec, extra = self._step_fused(fused, t, state, contact)
        worst["forces"] = max(worst.get("forces", 0.0), _gap(cmd.forces, cmd_r.forces))
        for name in FIELDS:
            worst[name] = max(worst.get(name, 0.0), _gap(getattr(rec, name), getattr(rec_r, name)))
        seen["fused"] += 1
        seen["recovery"] += rec.recovery
        seen["frozen"] += rec.frozen
        seen["solved"] += rec.slack > 0.0 or rec.at_rate + rec.at_cone + rec.at_thrust > 0
        seen["failed"] += rec.status < 0
        seen["qp"] += not rec.exact  # the QP solved (not the exact allocation's shortcut)
        return cmd, rec, extra

    monkeypatch.setattr(MissionController, "step", twin)
    fly(sc)
    return worst, seen


def _assert_agree(worst: dict[str, float]) -> None:
    # daqp stops at its tolerance from two different warm starts: forces agree to ~1e-6 N
    assert worst["forces"] <= 1e-5, worst
    assert worst["v"] <= 1e-5 and worst["slack"] <= 1e-5 and worst["safety_slack"] <= 1e-5, worst
    for name in ("b", "psi1", "v_nom", "d_hat", "lean"):
        assert worst[name] <= 1e-9, (name, worst)
    for name in ("status", "recovery", "frozen", "at_cone", "at_thrust", "exact"):
        assert worst[name] == 0.0, (name, worst)


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("delivery", ["backend.name=analytic", "duration=40"]),
        (
            "delivery",
            ["backend.name=analytic", "duration=20", "controller.nominal=zero", "controller.alpha=square"],
        ),
        ("delivery", ["backend.name=analytic", "duration=20", "controller.nominal=damped"]),
        ("obstacle-on-path", ["backend.name=analytic"]),  # a tube around a ball: tilt preview, circulation
        ("hub-touchdown", ["backend.name=mujoco"]),  # contact freezes the observer and the lean
        ("delivery-guarantee", ["duration=25"]),  # MuJoCo: observer, lean, tilt, faults, GPS/IMU, latency
    ],
)
def test_the_fused_step_equals_the_readable_one_over_a_flight(name, overrides, monkeypatch):
    worst, seen = _twin_flight(load_scenario(name, overrides), monkeypatch)
    assert seen["fused"] > 100
    assert seen["qp"] > 0, seen  # the QP path itself was compared, not only the exact shortcut
    _assert_agree(worst)
    if name == "hub-touchdown":
        assert seen["frozen"] > 0


def test_the_fused_step_recovers_as_the_readable_one(monkeypatch, tmp_path):
    """A generated mission whose barrier goes negative for longer than recovery_after (``bench
    missions`` seed 51, #12, kept as a file: the generator's distributions may change)."""
    path = Path(__file__).with_name("recovering_mission.toml")
    worst, seen = _twin_flight(load_scenario(str(path), ["backend.name=analytic"]), monkeypatch)
    assert seen["recovery"] > 10
    _assert_agree(worst)


def _far_target_controller(fused: bool | None) -> tuple[MissionController, PayloadState]:
    """The delivery's controller (with an observer) at a hover 1 m up, where its first step asks
    more than the UAVs' rate bounds around the allocation's forces allow: daqp says infeasible
    and the step falls back (ForceQP._fallback)."""
    from payloadstl.bench.controller import force_controller
    from payloadstl.flight import build_barrier, flight_accel_limit

    sc = load_scenario("delivery", ["controller.observer_time=0.2"])
    ctl = force_controller(sc.params, build_barrier(sc, flight_accel_limit(sc)).barrier, sc, fused=fused)
    return ctl, PayloadState.hover(sc.params, (0.0, 0.0, 1.0))


def test_a_failed_solve_falls_back_as_the_readable_step():
    records = []
    for fused in (True, False):
        ctl, state = _far_target_controller(fused)
        out = [ctl.step(0.02 * k, state) for k in range(6)]
        assert (ctl._fused is not None) == fused
        records.append(out)
    assert records[0][0][1].status < 0  # the case this test is about
    for (cmd_f, rec_f, _), (cmd_r, rec_r, _) in zip(*records, strict=True):
        assert rec_f.status == rec_r.status
        assert np.allclose(cmd_f.forces, cmd_r.forces, atol=1e-6, rtol=0.0)
        assert _gap(rec_f.slack, rec_r.slack) <= 1e-6


def _moving(params: SystemParams, k: int) -> PayloadState:
    return PayloadState.hover(params, (0.01 * k, 0.0, 1.0)).replace(
        velocity=np.array([0.3 + 0.05 * k, 0.0, 0.1])
    )


def test_a_failed_daqp_setup_hands_over_to_the_readable_step(monkeypatch):
    """The kernel's daqp cannot be set up (again) after some steps: the controller goes on with
    the readable step from the state the kernel had reached (previous forces, observer, recovery
    clock), and flies as a readable controller would."""
    ref, _ = _far_target_controller(False)
    ctl, _ = _far_target_controller(None)
    params = ref.allocation.model.params
    for k in range(4):
        cmd, rec, _ = ctl.step(0.02 * k, _moving(params, k))
        cmd_r, rec_r, _ = ref.step(0.02 * k, _moving(params, k))
    fused = ctl._fused
    assert fused is not None and fused.solver.ready
    setup = daqp_c.DaqpLdp.setup
    # daqp cannot set the kernel's problem up (the readable step's own workspace it can)
    monkeypatch.setattr(daqp_c.DaqpLdp, "setup", lambda self: -6 if self is fused.solver else setup(self))
    fused.solver.addresses[3] = 0  # as if never set up: the kernel asks for a set-up
    for k in range(4, 10):
        cmd, rec, _ = ctl.step(0.02 * k, _moving(params, k))
        cmd_r, rec_r, _ = ref.step(0.02 * k, _moving(params, k))
        assert ctl._fused is None
        assert rec.status == rec_r.status and rec.d_hat == pytest.approx(rec_r.d_hat, abs=1e-9)
        assert np.allclose(cmd.forces, cmd_r.forces, atol=1e-6, rtol=0.0)


def test_fused_can_be_required_or_refused():
    params = SystemParams.paper()
    model = PayloadModel(params)
    barrier = CompositeBarrier([BallTerm((1.0, 0.0, 1.0), Constant(0.5))])
    state = PayloadState.hover(params, (0.0, 0.0, 1.0))
    ctl, _ = _far_target_controller(False)
    ctl.step(0.0, state)
    assert ctl._fused is None
    # the translational allocation is not one the kernel knows
    ctl_t = MissionController(
        barrier, HOCBFQP(HOCBFOptions(), 6.0), make_allocation(model, "translational"), NominalOptions(),
        params.n_uavs, force_qp=_far_target_controller(False)[0].force_qp, fused=True,
    )  # fmt: skip
    with pytest.raises(ParameterError, match="fused"):
        ctl_t.step(0.0, state)
    assert FusedStep.of(ctl_t, 0.5) is None


def test_a_reset_fused_controller_flies_the_same_again():
    ctl, state = _far_target_controller(None)
    first = [ctl.step(0.02 * k, state)[1] for k in range(5)]
    ctl.reset()
    again = [ctl.step(0.02 * k, state)[1] for k in range(5)]
    for a, b in zip(first, again, strict=True):
        assert a.v == b.v and a.status == b.status and a.d_hat == b.d_hat


def test_the_arena_keeps_every_array_and_its_shape():
    arrays = [
        np.arange(5.0),
        np.arange(6.0).reshape(2, 3),
        np.arange(24.0).reshape(2, 3, 4),
        np.zeros((0, 3)),
    ]
    ar = Arena()
    slots = [ar.add(f"a{k}", a) for k, a in enumerate(arrays)]
    buffer, layout, views = ar.build()
    for a, v in zip(arrays, views, strict=True):
        assert v.shape == a.shape and np.array_equal(v, a)
        assert v.base is buffer or v.size == 0 or np.shares_memory(v, buffer)
    assert all(layout[k, 0] % 8 == 0 for k in slots)

    @njit
    def read(buffer, layout):
        return _v1(buffer, layout, 0).sum(), _v2(buffer, layout, 1)[1, 2], _v3(buffer, layout, 2)[1, 2, 3]

    assert read(buffer, layout) == (10.0, 5.0, 23.0)
    with pytest.raises(ValueError, match="1- to 3-dimensional"):
        ar.add("a4", np.zeros((1, 1, 1, 1)))


def test_the_arena_is_filled_by_the_names_of_its_declaration():
    from payloadstl.layout import Slots

    ar = Arena(Slots("Two", ("first", "second")))
    with pytest.raises(ValueError, match="'second' added where the declaration has 'first'"):
        ar.add("second", [1.0])
    ar.add("first", [1.0])
    with pytest.raises(ValueError, match="declared but not added: second"):
        ar.build()
    ar.add("second", [2.0, 3.0])
    with pytest.raises(ValueError, match="where the declaration has 'none"):
        ar.add("third", [4.0])
    views = ar.build()[2]
    assert views[1].tolist() == [2.0, 3.0]


def test_the_kernel_layouts_are_declared_once_and_filled_by_name():
    """PARAMS, STATE and REC: named fields whose indices the kernel reads as constants; the
    fused step's parameters are packed by name (a missing or unknown one is refused by name)."""
    from payloadstl.control import fused
    from payloadstl.layout import Field, Record

    assert fused.PARAMS.size == 29 and fused.STATE.size == 16 and fused.REC.size == 21
    assert fused.STATE.at.d_hat == 3 and fused.STATE.at.v_prev == 13 and fused.REC.at.exact == 20
    assert fused.SLOTS.at.rec == len(fused.SLOTS.names) - 1
    r = Record("R", (Field("a"), Field("v", "m/s", "a vector", 3)))
    assert r.pack({"a": 1.0, "v": (2.0, 3.0, 4.0)}).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert r.read(np.array([1.0, 2.0, 3.0, 4.0])) == {"a": 1.0, "v": (2.0, 3.0, 4.0)}
    with pytest.raises(ValueError, match="missing v; not declared b"):
        r.pack({"a": 1.0, "b": 2.0})
    with pytest.raises(ValueError, match=r"R\.v: 2 values for a field of size 3"):
        r.pack({"a": 1.0, "v": (1.0, 2.0)})
    with pytest.raises(ValueError, match="declared twice: a"):
        Record("R", (Field("a"), Field("a")))
    # the shipped controller's parameters by name: every field packed from its part
    sc = load_scenario("delivery")
    from payloadstl.flight import assemble

    ctl = assemble(sc).controller
    ctl._build_fused()
    params = fused._params(ctl, ctl.force_qp, ctl.allocation, ctl.allocation.kernel_arrays(), 0.3)
    assert set(params) == {f.name for f in fused.PARAMS.fields}


def test_the_fused_step_hands_a_traded_safety_row_to_the_lexicographic_solve(monkeypatch, tmp_path):
    """A stop behind a ball with too short a window, tubes and the deadline check off: the
    weighted QP trades the obstacle's row for the reach; the fused step hands those steps to
    the readable one, whose second solve meets the row exactly, and takes its state back."""
    from payloadstl.bench.missions import tempting_mission
    from payloadstl.control import force_qp

    hard = [0, 0]
    solve = force_qp.ForceQP._hard_safety

    def counted(self, *args, **kwargs):
        res = solve(self, *args, **kwargs)
        hard[0] += 1
        hard[1] += res.safety_slack > 0.0
        return res

    monkeypatch.setattr(force_qp.ForceQP, "_hard_safety", counted)
    draw = tempting_mission(random.Random("tempting-7-21"), 21, 7)
    assert draw.kind == "behind-short"
    path = tmp_path / "m.toml"
    path.write_text(draw.text, encoding="utf-8")
    sc = load_scenario(str(path))
    worst, _ = _twin_flight(sc, monkeypatch)
    assert hard[0] > 4 and hard[1] == 0  # exercised, and every time the row was met
    _assert_agree(worst)
    flight = fly(sc)
    from payloadstl.report.summary import summarise

    summary = summarise(flight)
    assert summary.safety == "kept" and summary.safety_robustness > 0.05
    assert summary.safety_slack_steps == 0
