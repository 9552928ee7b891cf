"""Scenarios: a mission in TOML (system, initial state, STL spec, controller, backend).

Shipped scenarios live in ``payloadstl/scenarios/*.toml`` (``payloadstl list``). A
scenario is the frozen dataclass :class:`Scenario`; its fields, and the fields of its
section dataclasses (``[controller]`` is :class:`~payloadstl.control.settings.ControllerSection`,
...), are the schema: type, default, unit and doc live in the field metadata
(:mod:`payloadstl.schema`). Every key can be overridden with ``--set section.key=value``
(the value in TOML syntax, or a bare string). Errors name the file, line and key.
``payloadstl show`` prints the fully resolved scenario (:func:`dump_scenario`).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.barriers.settings import GammaSection
from payloadstl.columns import flown_signals
from payloadstl.control.settings import ControllerSection
from payloadstl.draws import CampaignError, Distribution
from payloadstl.errors import ParameterError, PayloadSTLError, ScenarioError, SpecError
from payloadstl.params import SystemParams
from payloadstl.plan.fragment import Fragment, FragmentError, analyse
from payloadstl.plan.planner import MissionPlan, plan_spec
from payloadstl.schema import Source, dump_section, load_section, setting
from payloadstl.sim.options import AirOptions, BackendSection, DisturbanceSection, SensorOptions
from payloadstl.stl import Formula, parse
from payloadstl.stl.parse import unknown_signal_error
from payloadstl.stl.syntax import variables

Vec3 = tuple[float, float, float]
PRESETS = ("paper", "regular")


@dataclass(frozen=True)
class SystemSection:
    """``[system]``: the payload and its UAVs (``file`` overrides the preset)."""

    preset: str = setting(
        "paper", "paper: Table I; regular: n_uavs on a circle of the given radius", choices=PRESETS
    )
    n_uavs: int = setting(4, "number of UAVs (preset = 'regular')", ge=1)
    radius: float = setting(0.35, "attachment radius (preset = 'regular')", unit="m", gt=0)
    file: str = setting("", "parameter TOML (SystemParams.from_toml), relative to the scenario; '' = preset")
    payload_mass: float = setting(
        0.0, "payload mass, inertia scaled with it", unit="kg", gt=0, le=100, zero_means="the preset's 1 kg"
    )

    def __post_init__(self) -> None:
        if self.preset == "paper" and not self.file and (self.n_uavs != 4 or self.radius != 0.35):
            raise ScenarioError(
                "system.n_uavs and system.radius apply to preset = 'regular'; the 'paper' preset "
                "is Table I's four UAVs (set preset = 'regular')"
            )

    def build(self, base: Path) -> SystemParams:
        """The system parameters; ``base`` is the folder ``file`` is relative to."""
        if self.file:
            params = SystemParams.from_toml(base / self.file)
        elif self.preset == "regular":
            params = SystemParams.regular(self.n_uavs, self.radius)
        else:
            params = SystemParams.paper()
        if self.payload_mass:
            p = params.payload
            scale = self.payload_mass / p.mass
            (a, b, c), (d, e, f), (g, h, i) = p.inertia
            s = scale
            inertia = ((a * s, b * s, c * s), (d * s, e * s, f * s), (g * s, h * s, i * s))
            params = dataclasses.replace(
                params, payload=dataclasses.replace(p, mass=self.payload_mass, inertia=inertia)
            )
        return params


@dataclass(frozen=True)
class InitialSection:
    """``[initial]``: the start, at rest and level."""

    position: Vec3 = setting(
        (0.0, 0.0, 0.0), "payload position at t = 0, world frame, z up", unit="m", ge=-1e5, le=1e5
    )
    yaw: float = setting(0.0, "payload and UAV yaw", unit="rad", ge=-100.0, le=100.0)


@dataclass(frozen=True)
class SpecSection:
    """``[spec]``: the mission in STL (README: STL syntax)."""

    text: str = setting("", "STL formula over t, x, y, z (payload position, m)")


@dataclass(frozen=True)
class RunSection:
    """``[run]``: when a flight is stopped as diverged (docs/controller.md, "An honest end")."""

    divergence_distance: float = setting(
        0.0,
        "stop when the payload is this far from the origin",
        unit="m",
        gt=0,
        zero_means="50 m beyond the farthest point of the mission (start, waypoints, explicit centres)",
    )
    below_ground: float = setting(
        1.0, "stop when the payload is this far below the ground (z = 0) or its start", unit="m", gt=0
    )
    outside_safe_set: float = setting(
        1.0, "stop when the payload is this far outside a wall of the spec's safe region", unit="m", gt=0
    )
    max_tilt_deg: float = setting(
        60.0, "stop when the payload tilts more than this", unit="deg", gt=0, le=180
    )
    max_uav_tilt_deg: float = setting(
        90.0, "stop when a UAV tilts more than this (90: no lift left)", unit="deg", gt=0, le=180
    )


def _parse_vary(items: Any) -> tuple[str, ...]:
    if not isinstance(items, list) or not all(isinstance(v, str) for v in items):
        raise ValueError(' must be a list of "KEY=uniform(a,b)" strings')

    for v in items:
        try:
            Distribution.parse(v)
        except CampaignError as exc:
            raise ValueError(f": {exc}".replace("--vary ", "")) from None
    return tuple(items)


@dataclass(frozen=True)
class CampaignSection:
    """``[campaign]``: the default draws of ``payloadstl campaign`` (its flags override them)."""

    runs: int = setting(0, "number of missions (0: --runs is required)", ge=0, le=1_000_000)
    vary: tuple[str, ...] = setting(
        (), 'drawn keys, e.g. "disturbance.wind_speed=uniform(0,5)"', parse=_parse_vary, dump=list
    )


@dataclass(frozen=True)
class Scenario:
    """A validated mission: the top-level keys and one dataclass per section.

    Derived, computed once: :attr:`params` (the system), :attr:`formula` (the parsed
    spec) and :attr:`fragment` (its literals, or None outside the barrier fragment).
    """

    name: str = setting("", "scenario name (default: the file name)")
    description: str = setting("", "one line for payloadstl list")
    duration: float = setting(90.0, "mission length", unit="s", gt=0, le=86400)
    seed: int = setting(0, "random seed (sensor noise, wind)", ge=0)
    system: SystemSection = setting(default_factory=SystemSection)
    initial: InitialSection = setting(default_factory=InitialSection)
    spec: SpecSection = setting(default_factory=SpecSection)
    controller: ControllerSection = setting(default_factory=ControllerSection)
    gamma: GammaSection = setting(default_factory=GammaSection)
    backend: BackendSection = setting(default_factory=BackendSection)
    sensors: SensorOptions = setting(default_factory=SensorOptions)
    air: AirOptions = setting(default_factory=AirOptions)
    run: RunSection = setting(default_factory=RunSection)
    disturbance: DisturbanceSection = setting(default_factory=DisturbanceSection)
    campaign: CampaignSection = setting(default_factory=CampaignSection)
    source: str = field(default="", compare=False)
    #: the ``--set`` overrides applied to the file (provenance: run folders record them)
    overrides: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        check_timing(self.controller.rate_hz, self.backend.dt, self.duration)
        lat, dt = self.disturbance.control_latency, self.backend.dt
        k = round(lat / dt)
        if abs(lat - k * dt) > 1e-9 or lat > 1.0 / self.controller.rate_hz + 1e-12:
            raise ScenarioError(
                f"disturbance.control_latency = {lat:g} s must be a multiple of backend.dt = {dt:g} s "
                f"at most the control period {1.0 / self.controller.rate_hz:g} s"
            )

    @functools.cached_property
    def plant(self) -> SystemParams:
        """The simulated system: :attr:`params` with the ``[disturbance]`` plant-model mismatch."""
        d = self.disturbance
        params = self.params
        if d.payload_mass_scale == 1.0 and d.inertia_scale == 1.0:
            return params
        p = params.payload
        (a, b, c), (e, f, g), (h, i, j) = p.inertia
        s = d.inertia_scale
        inertia = ((a * s, b * s, c * s), (e * s, f * s, g * s), (h * s, i * s, j * s))
        payload = dataclasses.replace(p, mass=p.mass * d.payload_mass_scale, inertia=inertia)
        return dataclasses.replace(params, payload=payload)

    @functools.cached_property
    def params(self) -> SystemParams:
        """System parameters of ``[system]``."""
        try:
            return self.system.build(Path(self.source).parent)
        except ParameterError as exc:
            raise ScenarioError(f"{self.source}: system: {exc}") from None

    @functools.cached_property
    def formula(self) -> Formula:
        """The parsed ``[spec]`` text."""
        if not self.spec.text.strip():
            raise ScenarioError(f"{self.source}: spec.text is missing")
        try:
            return parse(self.spec.text, origin=f"{self.source} [spec] text")
        except SpecError as exc:
            raise ScenarioError(str(exc)) from None

    @functools.cached_property
    def plan(self) -> MissionPlan | None:
        """The mission planner's candidates for the spec (:mod:`payloadstl.plan.planner`;
        one, the spec itself, when it is inside the fragment); None when the planner cannot
        bring it into the fragment (:attr:`plan_error` says why)."""
        start = np.asarray(self.initial.position, dtype=float)
        try:
            return plan_spec(self.formula, start, float(self.duration))
        except FragmentError:
            return None

    @property
    def plan_error(self) -> str | None:
        """Why the spec cannot be flown (the planner's refusal), or None."""
        try:
            plan_spec(self.formula, np.asarray(self.initial.position, dtype=float), float(self.duration))
        except FragmentError as exc:
            return str(exc)
        return None

    def with_plan(self, plan: MissionPlan) -> Scenario:
        """This scenario flying ``plan`` (another candidate chosen): the spec, and so the verdict,
        unchanged."""
        other = dataclasses.replace(self)
        other.__dict__["plan"] = plan  # a cached property: the copy's own value
        return other

    @functools.cached_property
    def fragment(self) -> Fragment | None:
        """The barrier literals of the plan flown (the spec's own when it is inside the
        fragment), analysed once; None if the spec cannot be planned."""
        if self.plan is None:
            return None
        try:
            return analyse(self.plan.formula)
        except FragmentError:
            return None


def check_timing(rate_hz: float, dt: float, duration: float) -> None:
    """Time is exact: the physics step divides the control period, with a step inside it.

    Raises :class:`ScenarioError` with the nearest valid values otherwise.
    """
    period = 1.0 / rate_hz
    ratio = period / dt
    k = round(ratio)
    if k < 1:
        raise ScenarioError(
            f"backend.dt = {dt:g} s is longer than the control period 1/rate_hz = {period:g} s "
            f"(use backend.dt <= {period:g} s)"
        )
    if abs(ratio - k) > 1e-9 * ratio:
        lo, hi = max(1, int(ratio)), int(ratio) + 1
        raise ScenarioError(
            f"backend.dt = {dt:g} s does not divide the control period 1/rate_hz = {period:g} s "
            f"({ratio:.4g} steps), which would stretch simulated time against trace time: use "
            f"backend.dt = {period / hi:.6g} or {period / lo:.6g} s, or controller.rate_hz = "
            f"{1.0 / (lo * dt):.6g} or {1.0 / (hi * dt):.6g} Hz"
        )
    if duration < period:
        raise ScenarioError(f"duration = {duration:g} s is shorter than one control period ({period:g} s)")


def scenario_dir() -> Path:
    """Folder of the shipped scenarios."""
    return Path(str(resources.files("payloadstl").joinpath("scenarios")))


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario."""
    out = []
    for path in sorted(scenario_dir().glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            continue
        out.append((path.stem, str(data.get("description", ""))))
    return out


@dataclass(frozen=True)
class ScenarioInfo:
    """One line of ``payloadstl list``: a shipped scenario's name, backend, duration (s), UAVs."""

    name: str
    description: str
    backend: str
    duration: float
    n_uavs: int


def scenario_infos() -> list[ScenarioInfo]:
    """Every shipped scenario, loaded (a file that does not load is listed with its error)."""
    out = []
    for name, description in list_scenarios():
        try:
            sc = load_scenario(name)
            out.append(ScenarioInfo(name, description, sc.backend.name, sc.duration, sc.params.n_uavs))
        except PayloadSTLError as exc:
            out.append(ScenarioInfo(name, f"(does not load: {str(exc).splitlines()[0]})", "?", math.nan, 0))
    return out


def resolve(name_or_path: str) -> Path:
    """A shipped scenario by name, or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} does not exist")
        return path
    shipped = scenario_dir() / f"{name_or_path}.toml"
    if not shipped.is_file():
        names = ", ".join(n for n, _ in list_scenarios())
        raise ScenarioError(f"unknown scenario {name_or_path!r} (shipped: {names}; or give a .toml path)")
    return shipped


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"controller.k1=3"`` -> (["controller", "k1"], 3); values in TOML syntax or bare strings."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value")
    if "\n" in text or "\r" in text:
        raise ScenarioError(f"--set {text.splitlines()[0]!r}...: a value must be on one line")
    key, value = text.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".") if p.strip()]
    if not parts:
        raise ScenarioError(f"--set {text!r}: empty key")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return parts, parsed


def load_scenario(name_or_path: str, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override and validate a scenario.

    Raises
    ------
    ScenarioError
        Naming the file, line and key: unknown key, wrong type, value out of range,
        waypoint outside the safe box, a window with a > b, a spec that does not parse
        (with its caret), ...
    """
    path = resolve(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {path}: {exc.strerror}") from None
    data = copy.deepcopy(raw)
    overridden = set()
    for override in overrides:
        parts, value = parse_override(override)
        overridden.add(".".join(parts))
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"--set {override!r}: {p!r} is not a section")
        node[parts[-1]] = value
    where = str(path)
    data.setdefault("name", path.stem)
    sc: Scenario = load_section(Scenario, data, Source(where, text, frozenset(overridden)))
    object.__setattr__(sc, "source", where)
    object.__setattr__(sc, "overrides", tuple(overrides))
    _ = sc.params, sc.formula  # validate now: errors name the file
    _check_signals(sc)
    if sc.disturbance.rotor_fault_uav > sc.params.n_uavs:
        raise ScenarioError(
            f"{where}: disturbance.rotor_fault_uav = {sc.disturbance.rotor_fault_uav}, but the system has "
            f"{sc.params.n_uavs} UAVs"
        )
    if sc.fragment is not None:
        _check_waypoints(sc.fragment, where)
    return sc


def _check_signals(sc: Scenario) -> None:
    """Every signal the spec reads is a column the flight records (a typo is named with its
    line, column and the nearest names, not refused later as outside the fragment)."""
    known = flown_signals(sc.params.n_uavs)
    missing = [v for v in variables(sc.formula) if v.name not in known]
    if missing:
        err = unknown_signal_error(sc.spec.text, f"{sc.source} [spec] text", missing[0], known)
        raise ScenarioError(str(err))


def _check_waypoints(fragment: Fragment, where: str) -> None:
    """Waypoint balls must lie inside the safe box(es) of the spec, if it has any, and reach
    above the ground (z = 0): a stop wholly under it would fly the payload into the ground."""
    for ball in fragment.waypoints():
        if ball.center[2] + ball.radius <= 0.0:
            raise ScenarioError(
                f"{where}: waypoint {ball.text} lies wholly below the ground (z = 0): its top is at "
                f"z = {ball.center[2] + ball.radius:g} m; the payload cannot get there"
            )
        for h in fragment.safe_halfspaces():
            if h.offset - sum(n * c for n, c in zip(h.normal, ball.center, strict=True)) < 0:
                raise ScenarioError(f"{where}: waypoint {ball.text} lies outside the safe region {h.text}")


def dump_scenario(sc: Scenario) -> str:
    """The fully resolved scenario as TOML: every key, defaults included, each with its doc."""
    head = f"# payloadstl scenario {sc.name!r}, resolved from {sc.source or 'defaults'}\n"
    return head + dump_section(sc) + "\n"


def key_unit(key: str) -> str:
    """The unit of a dotted scenario key as the schema states it (``"m/s"``), "" if none or unknown."""
    from payloadstl.schema import is_section, settings_of

    cls: type = Scenario
    parts = key.split(".")
    for k, part in enumerate(parts):
        for f, s, tp in settings_of(cls):
            if f.name != part:
                continue
            if is_section(tp) and k < len(parts) - 1:
                cls = tp
                break
            return s.unit if k == len(parts) - 1 else ""
        else:
            return ""
    return ""
