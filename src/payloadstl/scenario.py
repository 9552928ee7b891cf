"""Scenarios: a mission in TOML (system, initial state, STL spec, controller, backend).

Shipped scenarios live in ``payloadstl/scenarios/*.toml`` (``payloadstl list``). Every
key can be overridden with ``--set section.key=value`` (the value in TOML syntax, or a
bare string). Errors name the file, the key and the problem.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from payloadstl.barriers.synthesis import SynthesisOptions
from payloadstl.control.hocbf_qp import HOCBFOptions
from payloadstl.control.mission import NominalOptions
from payloadstl.errors import ParameterError, ScenarioError, SpecError
from payloadstl.params import SystemParams
from payloadstl.sim.mujoco import AirOptions
from payloadstl.sim.sensors import SensorOptions
from payloadstl.stl import Formula, parse

#: Allowed keys and their types, per section ("" is the top level).
SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
    "": {"name": str, "description": str, "duration": (int, float), "seed": int},
    "system": {"preset": str, "n_uavs": int, "radius": (int, float), "file": str},
    "initial": {"position": list, "yaw": (int, float)},
    "spec": {"text": str},
    "controller": {
        "rate_hz": (int, float),
        "alpha": str,
        "k1": (int, float),
        "k2": (int, float),
        "margin": (int, float),
        "slack_weight": (int, float),
        "mixed_terms": bool,
        "nominal": str,
        "kp": (int, float),
        "kd": (int, float),
        "max_nominal_accel": (int, float),
        "allocation": str,
        "accel_limit": (int, float),
        "authority": (int, float),
    },
    "gamma": {
        "mode": str,
        "radius_fraction": (int, float),
        "lead_time": (int, float),
        "fade": (int, float),
        "gamma_margin": (int, float),
        "deactivate": bool,
        "check_deadlines": bool,
        "terms": list,
    },
    "backend": {"name": str, "dt": (int, float), "rotor_lag": bool},
    "sensors": {
        "ideal": bool,
        "gps_rate": (int, float),
        "gps_pos_sigma": (int, float),
        "gps_vel_sigma": (int, float),
    },
    "air": {"rotor_drag": bool, "wind": list, "gust_sigma": (int, float), "gust_time_constant": (int, float)},
    "run": {"divergence_distance": (int, float)},
}


@dataclass(frozen=True)
class ExplicitTerm:
    """A ball barrier written out in the scenario: ``b = Gamma(t) - ||r - center||``."""

    center: tuple[float, float, float]
    gamma: dict[str, float]
    active: tuple[float, float] | None
    fade_out: float


@dataclass(frozen=True)
class Scenario:
    """A validated mission (see ``payloadstl/scenarios/delivery.toml`` for every key)."""

    name: str
    description: str
    duration: float
    seed: int
    system: SystemParams
    initial_position: tuple[float, float, float]
    initial_yaw: float
    spec_text: str
    spec: Formula
    rate_hz: float
    hocbf: HOCBFOptions
    nominal: NominalOptions
    allocation: str
    accel_limit: float | None
    authority: float
    gamma_mode: str
    synthesis: SynthesisOptions
    check_deadlines: bool
    explicit_terms: tuple[ExplicitTerm, ...]
    backend: str
    physics_dt: float
    rotor_lag: bool
    divergence_distance: float
    sensors: SensorOptions
    air: AirOptions
    source: str
    raw: dict[str, Any]


def scenario_dir() -> Path:
    """Folder of the shipped scenarios."""
    return Path(str(resources.files("payloadstl").joinpath("scenarios")))


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario."""
    out = []
    for path in sorted(scenario_dir().glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError:
            continue
        out.append((path.stem, str(data.get("description", ""))))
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
        Naming the file and key: unknown key, wrong type, waypoint outside the safe box,
        a window with a > b, a spec that does not parse (with its caret), ...
    """
    path = resolve(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    data = copy.deepcopy(raw)
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"--set {text!r}: {p!r} is not a section")
        node[parts[-1]] = value
    return _validate(data, str(path))


def _get(data: dict[str, Any], section: str, key: str, default: Any, where: str) -> Any:
    table = data if section == "" else data.get(section, {})
    value = table.get(key, default)
    if value is default:
        return value
    want = SCHEMA[section][key]
    types = want if isinstance(want, tuple) else (want,)
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
        names = " or ".join(
            "number" if t is float else t.__name__ for t in types if t is not int or float not in types
        )
        full = f"{section}.{key}" if section else key
        raise ScenarioError(f"{where}: {full} must be {names}, got {value!r}")
    return value


def _validate(data: dict[str, Any], where: str) -> Scenario:
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in SCHEMA or key == "":
                raise ScenarioError(
                    f"{where}: unknown section [{key}] (allowed: {', '.join(k for k in SCHEMA if k)})"
                )
            unknown = sorted(set(value) - set(SCHEMA[key]))
            if unknown:
                raise ScenarioError(
                    f"{where}: unknown key {key}.{unknown[0]} (allowed in [{key}]: {', '.join(SCHEMA[key])})"
                )
        elif key not in SCHEMA[""]:
            raise ScenarioError(
                f"{where}: unknown key {key!r} (allowed: {', '.join(SCHEMA[''])} and sections)"
            )

    def num(section: str, key: str, default: float, positive: bool = True) -> float:
        value = float(_get(data, section, key, default, where))
        if not math.isfinite(value) or (positive and value <= 0):
            raise ScenarioError(f"{where}: {section}.{key} must be positive, got {value!r}")
        return value

    name = _get(data, "", "name", Path(where).stem, where)
    duration = num("", "duration", 90.0)
    # system
    preset = _get(data, "system", "preset", "paper", where)
    try:
        if "file" in data.get("system", {}):
            system = SystemParams.from_toml(Path(where).parent / data["system"]["file"])
        elif preset == "paper":
            system = SystemParams.paper()
        elif preset == "regular":
            system = SystemParams.regular(
                _get(data, "system", "n_uavs", 4, where), float(_get(data, "system", "radius", 0.35, where))
            )
        else:
            raise ScenarioError(f"{where}: system.preset must be 'paper' or 'regular', got {preset!r}")
    except ParameterError as exc:
        raise ScenarioError(f"{where}: system: {exc}") from None
    # initial state
    pos = _get(data, "initial", "position", [0.0, 0.0, 0.0], where)
    if len(pos) != 3 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pos):
        raise ScenarioError(f"{where}: initial.position must be 3 numbers, got {pos!r}")
    initial = (float(pos[0]), float(pos[1]), float(pos[2]))
    yaw = float(_get(data, "initial", "yaw", 0.0, where))
    # spec
    text = _get(data, "spec", "text", None, where)
    if text is None:
        raise ScenarioError(f"{where}: spec.text is missing")
    try:
        spec = parse(text, origin=f"{where} [spec] text")
    except SpecError as exc:
        raise ScenarioError(str(exc)) from None
    # controller
    c = "controller"
    try:
        hocbf = HOCBFOptions(
            alpha=_get(data, c, "alpha", "linear", where),
            k1=num(c, "k1", 2.0),
            k2=num(c, "k2", 2.0),
            margin=num(c, "margin", 0.2, positive=False),
            slack_weight=num(c, "slack_weight", 1e5),
            mixed_terms=_get(data, c, "mixed_terms", True, where),
        )
        nominal = NominalOptions(
            kind=_get(data, c, "nominal", "pd", where),
            kp=num(c, "kp", 0.5, positive=False),
            kd=num(c, "kd", 1.5, positive=False),
            max_accel=num(c, "max_nominal_accel", 2.0),
        )
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    allocation = _get(data, c, "allocation", "6dof", where)
    if allocation not in ("6dof", "translational"):
        raise ScenarioError(
            f"{where}: controller.allocation must be '6dof' or 'translational', got {allocation!r}"
        )
    accel = _get(data, c, "accel_limit", 0.0, where)
    accel_limit = float(accel) if accel else None
    # gamma
    g = "gamma"
    mode = _get(data, g, "mode", "synthesised", where)
    if mode not in ("synthesised", "explicit"):
        raise ScenarioError(f"{where}: gamma.mode must be 'synthesised' or 'explicit', got {mode!r}")
    synthesis = SynthesisOptions(
        radius_fraction=num(g, "radius_fraction", 0.5),
        lead_time=num(g, "lead_time", 1.0, positive=False),
        fade=num(g, "fade", 1.0, positive=False),
        gamma_margin=num(g, "gamma_margin", 1.0, positive=False),
        deactivate=_get(data, g, "deactivate", True, where),
    )
    explicit = tuple(_explicit_terms(data.get(g, {}).get("terms", []), where))
    if mode == "explicit" and not explicit:
        raise ScenarioError(f"{where}: gamma.mode = 'explicit' needs [[gamma.terms]]")
    backend = _get(data, "backend", "name", "analytic", where)
    if backend not in ("analytic", "ideal", "mujoco"):
        raise ScenarioError(f"{where}: backend.name must be 'analytic', 'ideal' or 'mujoco', got {backend!r}")
    _check_waypoints(spec, where)
    sensors = SensorOptions(
        ideal=_get(data, "sensors", "ideal", False, where),
        gps_rate=num("sensors", "gps_rate", 10.0),
        gps_pos_sigma=num("sensors", "gps_pos_sigma", 0.02),
        gps_vel_sigma=num("sensors", "gps_vel_sigma", 0.05),
    )
    wind = _get(data, "air", "wind", [0.0, 0.0, 0.0], where)
    if len(wind) != 3 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in wind):
        raise ScenarioError(f"{where}: air.wind must be 3 numbers (m/s, world), got {wind!r}")
    air = AirOptions(
        rotor_drag=_get(data, "air", "rotor_drag", True, where),
        wind=(float(wind[0]), float(wind[1]), float(wind[2])),
        gust_sigma=num("air", "gust_sigma", 0.0, positive=False),
        gust_time_constant=num("air", "gust_time_constant", 2.0),
    )
    return Scenario(
        name=name,
        description=_get(data, "", "description", "", where),
        duration=duration,
        seed=_get(data, "", "seed", 0, where),
        system=system,
        initial_position=initial,
        initial_yaw=yaw,
        spec_text=text,
        spec=spec,
        rate_hz=num(c, "rate_hz", 50.0),
        hocbf=hocbf,
        nominal=nominal,
        allocation=allocation,
        accel_limit=accel_limit,
        authority=num(c, "authority", 0.6),
        gamma_mode=mode,
        synthesis=synthesis,
        check_deadlines=_get(data, g, "check_deadlines", True, where),
        explicit_terms=explicit,
        backend=backend,
        physics_dt=num("backend", "dt", 1e-3),
        rotor_lag=_get(data, "backend", "rotor_lag", True, where),
        divergence_distance=num("run", "divergence_distance", 1000.0),
        sensors=sensors,
        air=air,
        source=where,
        raw=data,
    )


def _explicit_terms(items: Any, where: str) -> list[ExplicitTerm]:
    if not isinstance(items, list):
        raise ScenarioError(f"{where}: gamma.terms must be an array of tables ([[gamma.terms]])")
    out = []
    for k, item in enumerate(items):
        w = f"{where}: gamma.terms[{k}]"
        if not isinstance(item, dict):
            raise ScenarioError(f"{w} must be a table")
        unknown = sorted(set(item) - {"center", "gamma", "active", "fade_out"})
        if unknown:
            raise ScenarioError(f"{w}: unknown key {unknown[0]!r} (allowed: center, gamma, active, fade_out)")
        center = item.get("center")
        if not (isinstance(center, list) and len(center) == 3):
            raise ScenarioError(f"{w}.center must be 3 numbers")
        gamma = item.get("gamma")
        if not isinstance(gamma, dict):
            raise ScenarioError(f'{w}.gamma must be a table like {{kind = "linear", offset = 1, slope = -1}}')
        active = item.get("active")
        if active is not None:
            if not (isinstance(active, list) and len(active) == 2):
                raise ScenarioError(f"{w}.active must be [t_on, t_off]")
            if float(active[0]) > float(active[1]):
                raise ScenarioError(f"{w}.active window [{active[0]}, {active[1]}] has t_on > t_off")
        from payloadstl.barriers.temporal import make_temporal

        try:
            make_temporal(gamma)
        except ValueError as exc:
            raise ScenarioError(f"{w}.gamma: {exc}") from None
        out.append(
            ExplicitTerm(
                tuple(float(v) for v in center),  # type: ignore[arg-type]
                dict(gamma),
                None if active is None else (float(active[0]), float(active[1])),
                float(item.get("fade_out", 0.0)),
            )
        )
    return out


def _check_waypoints(spec: Formula, where: str) -> None:
    """Waypoint balls must lie inside the safe box(es) of the spec, if it has any."""
    from payloadstl.barriers.synthesis import FragmentError, waypoints_and_safe_set

    try:
        balls, halves = waypoints_and_safe_set(spec)
    except FragmentError:
        return  # reported when the barrier is compiled (or monitored only)
    for lit in balls:
        for h in halves:
            if h.offset - sum(n * c for n, c in zip(h.normal, lit.center, strict=True)) < 0:
                raise ScenarioError(f"{where}: waypoint {lit.text} lies outside the safe region {h.text}")
