"""Physical parameters of the multi-UAV payload system (frozen dataclasses, SI units).

Frames: world z-up; the payload body frame has its origin at the payload's centre of
mass, z up when level. ``attachment`` (the paper's rho_i) is the rod's attachment point
in the payload frame; the rod of length ``rod_length`` points up (+z body) to the UAV's
centre of mass, so the UAV sits at ``s_i = rho_i + l_i e_z`` (docs/model.md: the paper's
equations write rho_i there, which is wrong).

``SystemParams.paper()`` is Table I of the paper (converted from NED: rho_z = +0.125 m
"below" becomes -0.125 m) with RotorS Hummingbird rotors.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.errors import ParameterError

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


UAV_INERTIA: Mat3 = ((0.029, 0.0, 0.0), (0.0, 0.029, 0.0), (0.0, 0.0, 0.055))  # Table I, kg m^2
PAYLOAD_INERTIA: Mat3 = ((0.556, 0.0, 0.0), (0.0, 0.556, 0.0), (0.0, 0.0, 0.556))  # Table I


def _positive(where: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{where} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{where} must be positive and finite, got {value!r}")
    return value


def _vec3(where: str, value: Any) -> Vec3:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{where} must be 3 numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ParameterError(f"{where} must be 3 finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _inertia(where: str, value: Any) -> Mat3:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{where} must be a 3x3 matrix or 3 diagonal entries") from None
    if arr.shape == (3,):
        arr = np.diag(arr)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ParameterError(f"{where} must be a 3x3 matrix or 3 diagonal entries, got {value!r}")
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(arr).max()))):
        raise ParameterError(f"{where} must be symmetric")
    eig = np.linalg.eigvalsh(arr)
    if eig[0] <= 0:
        raise ParameterError(f"{where} must be positive definite (eigenvalues {eig.tolist()})")
    tol = 1e-9 * eig[2]
    if eig[0] + eig[1] < eig[2] - tol:
        raise ParameterError(
            f"{where}: principal moments {eig.tolist()} violate the triangle inequality "
            "(no rigid body has them)"
        )
    return tuple(tuple(float(v) for v in row) for row in arr)  # type: ignore[return-value]


@dataclass(frozen=True)
class RotorParams:
    """Rotor and airframe data of one UAV (RotorS Hummingbird defaults).

    Rotors are in a "+" layout: rotor 0 on +x, 1 on +y, 2 on -x, 3 on -y (UAV body
    frame, z up), at ``arm_length`` from the centre. Rotors 0 and 2 spin so that their
    drag torque is ``+moment_constant * f`` about body z, rotors 1 and 3 the opposite.
    """

    arm_length: float = 0.17  # m
    thrust_constant: float = 8.54858e-6  # N / (rad/s)^2
    moment_constant: float = 0.016  # m (yaw torque per unit thrust)
    time_constant_up: float = 0.0125  # s (rotor speed lag when speeding up)
    time_constant_down: float = 0.025  # s
    max_rotor_speed: float = 838.0  # rad/s
    rotor_drag_coefficient: float = 8.06428e-5  # N s / m per (rad/s)
    rolling_moment_coefficient: float = 1e-6  # N m s / m per (rad/s)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _positive(f"rotor.{f.name}", getattr(self, f.name)))

    @property
    def max_thrust(self) -> float:
        """Thrust of one rotor at full speed, N (~6.0 N)."""
        return self.thrust_constant * self.max_rotor_speed**2


@dataclass(frozen=True)
class UAVParams:
    """One UAV: mass (kg), inertia (kg m^2, its body frame), rod attachment and length."""

    mass: float = 0.68
    inertia: Mat3 = UAV_INERTIA
    attachment: Vec3 = (0.25, 0.25, -0.125)  # rho_i, payload frame, m
    rod_length: float = 3.2  # l_i, m
    rotor: RotorParams = field(default_factory=RotorParams)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", _positive("uav.mass", self.mass))
        object.__setattr__(self, "inertia", _inertia("uav.inertia", self.inertia))
        object.__setattr__(self, "attachment", _vec3("uav.attachment", self.attachment))
        object.__setattr__(self, "rod_length", _positive("uav.rod_length", self.rod_length))
        if not isinstance(self.rotor, RotorParams):
            raise ParameterError("uav.rotor must be RotorParams")

    @property
    def lever_arm(self) -> np.ndarray:
        """``s_i = rho_i + l_i e_z``: the UAV's centre of mass in the payload frame, m, (3,)."""
        return np.array(self.attachment) + np.array([0.0, 0.0, self.rod_length])

    @property
    def max_thrust(self) -> float:
        """Total thrust with all four rotors at full speed, N."""
        return 4.0 * self.rotor.max_thrust


@dataclass(frozen=True)
class PayloadParams:
    """The payload (with its support frame): mass, kg; inertia about its CoM, kg m^2."""

    mass: float = 1.0
    inertia: Mat3 = PAYLOAD_INERTIA

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", _positive("payload.mass", self.mass))
        object.__setattr__(self, "inertia", _inertia("payload.inertia", self.inertia))


@dataclass(frozen=True)
class SystemParams:
    """Payload plus N >= 1 UAVs, and gravity (m/s^2, acting along -z world)."""

    payload: PayloadParams = field(default_factory=PayloadParams)
    uavs: tuple[UAVParams, ...] = ()
    gravity: float = 9.81

    def __post_init__(self) -> None:
        object.__setattr__(self, "uavs", tuple(self.uavs))
        if len(self.uavs) < 1:
            raise ParameterError("uavs: at least one UAV is needed (N >= 1)")
        for k, uav in enumerate(self.uavs):
            if not isinstance(uav, UAVParams):
                raise ParameterError(f"uavs[{k}] must be UAVParams")
        try:
            g = float(self.gravity)
        except (TypeError, ValueError):
            raise ParameterError(f"gravity must be a number, got {self.gravity!r}") from None
        if not math.isfinite(g) or g < 0:
            raise ParameterError(f"gravity must be >= 0 and finite, got {self.gravity!r}")
        object.__setattr__(self, "gravity", g)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def paper(cls) -> SystemParams:
        """Table I of the paper: 1 kg payload, four 0.68 kg Hummingbirds on 3.2 m rods."""
        corners = ((0.25, 0.25), (0.25, -0.25), (-0.25, -0.25), (-0.25, 0.25))
        return cls(
            payload=PayloadParams(),
            uavs=tuple(UAVParams(attachment=(x, y, -0.125)) for x, y in corners),
        )

    @classmethod
    def regular(cls, n: int, radius: float = 0.35, **uav_kwargs: Any) -> SystemParams:
        """N UAVs evenly spaced on a circle of ``radius`` (m) around the payload CoM."""
        if int(n) < 1:
            raise ParameterError(f"n must be >= 1, got {n}")
        uavs = tuple(
            UAVParams(
                attachment=(
                    radius * math.cos(2 * math.pi * k / n),
                    radius * math.sin(2 * math.pi * k / n),
                    -0.125,
                ),
                **uav_kwargs,
            )
            for k in range(int(n))
        )
        return cls(uavs=uavs)

    def with_gravity(self, gravity: float) -> SystemParams:
        """Copy with another gravity (0 for momentum tests)."""
        return replace(self, gravity=gravity)

    # ------------------------------------------------------------------ derived
    @property
    def n_uavs(self) -> int:
        """Number of UAVs N."""
        return len(self.uavs)

    @property
    def total_mass(self) -> float:
        """m_T = m_0 + sum m_i, kg."""
        return self.payload.mass + sum(u.mass for u in self.uavs)

    @property
    def lever_arms(self) -> np.ndarray:
        """s_i for all UAVs, payload frame, m, shape (N, 3)."""
        return np.array([u.lever_arm for u in self.uavs])

    def hover_thrust(self) -> float:
        """Total thrust that holds the system still, m_T g, N."""
        return self.total_mass * self.gravity

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (lists, floats) in the TOML layout."""

        def rotor(r: RotorParams) -> dict[str, float]:
            return {f.name: getattr(r, f.name) for f in fields(r)}

        return {
            "gravity": self.gravity,
            "payload": {"mass": self.payload.mass, "inertia": [list(r) for r in self.payload.inertia]},
            "uavs": [
                {
                    "mass": u.mass,
                    "inertia": [list(r) for r in u.inertia],
                    "attachment": list(u.attachment),
                    "rod_length": u.rod_length,
                    "rotor": rotor(u.rotor),
                }
                for u in self.uavs
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "params") -> SystemParams:
        """Build from the TOML layout; unknown keys and bad values raise ParameterError."""
        if not isinstance(data, dict):
            raise ParameterError(f"{where} must be a table")
        _only(data, {"gravity", "payload", "uavs"}, where)
        payload_data = data.get("payload", {})
        _only(payload_data, {"mass", "inertia"}, f"{where}.payload")
        uav_list = data.get("uavs")
        if not isinstance(uav_list, list) or not uav_list:
            raise ParameterError(f"{where}.uavs must be a non-empty array of tables ([[uavs]])")
        uavs = []
        rotor_names = {f.name for f in fields(RotorParams)}
        for k, u in enumerate(uav_list):
            w = f"{where}.uavs[{k}]"
            if not isinstance(u, dict):
                raise ParameterError(f"{w} must be a table")
            _only(u, {"mass", "inertia", "attachment", "rod_length", "rotor"}, w)
            rotor_data = u.get("rotor", {})
            _only(rotor_data, rotor_names, f"{w}.rotor")
            kwargs = {key: u[key] for key in ("mass", "inertia", "attachment", "rod_length") if key in u}
            try:
                uavs.append(UAVParams(rotor=RotorParams(**rotor_data), **kwargs))
            except ParameterError as exc:
                raise ParameterError(f"{w}: {exc}") from None
        try:
            payload = PayloadParams(**payload_data)
        except ParameterError as exc:
            raise ParameterError(f"{where}: {exc}") from None
        return cls(payload=payload, uavs=tuple(uavs), gravity=data.get("gravity", 9.81))

    @classmethod
    def from_toml(cls, path: str | Path) -> SystemParams:
        """Read parameters from a TOML file (layout of :meth:`to_toml`)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ParameterError(f"cannot read {path}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"{path}: {exc}") from None
        return cls.from_dict(data, where=str(path))

    def to_toml(self, path: str | Path) -> None:
        """Write parameters as TOML."""
        d = self.to_dict()
        lines = [
            f"gravity = {d['gravity']!r}",
            "",
            "[payload]",
            f"mass = {d['payload']['mass']!r}",
            f"inertia = {d['payload']['inertia']!r}",
        ]
        for u in d["uavs"]:
            lines += [
                "",
                "[[uavs]]",
                f"mass = {u['mass']!r}",
                f"inertia = {u['inertia']!r}",
                f"attachment = {u['attachment']!r}",
                f"rod_length = {u['rod_length']!r}",
                "[uavs.rotor]",
            ]
            lines += [f"{k} = {v!r}" for k, v in u["rotor"].items()]
        Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _only(data: Any, allowed: set[str], where: str) -> None:
    if not isinstance(data, dict):
        raise ParameterError(f"{where} must be a table")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ParameterError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")
