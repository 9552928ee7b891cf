"""Temporal functions Gamma(t) with exact first and second derivatives.

Each template is a frozen dataclass with ``eval(t) -> (Gamma, Gamma', Gamma'')`` (m,
m/s, m/s^2 for distance barriers), registered in :data:`TEMPORALS` under the ``kind`` a
scenario writes (``gamma = {kind = "linear", offset = 50.1, slope = -3.57}``); the
dataclass fields are the table's keys, so :func:`temporal_from_dict` and
:func:`temporal_to_dict` work for every registered template. ``smoothstep`` is the
quintic ``sigma(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (C^2, flat at both ends).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

from payloadstl.registry import Registry

#: max |sigma''| of the quintic smoothstep on [0, 1] (at tau = 1/2 +- sqrt(3)/6)
SMOOTHSTEP_MAX_ACCEL = 10.0 / math.sqrt(3.0)
#: max sigma' of the quintic smoothstep (at tau = 1/2)
SMOOTHSTEP_MAX_SPEED = 1.875


def smoothstep(tau: float) -> tuple[float, float, float]:
    """Quintic smoothstep and its derivatives in tau, clamped to [0, 1] outside."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (
        t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - tau) ** 2,
        60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau),
    )


class TemporalFunction(Protocol):
    """Gamma(t) with derivatives."""

    def eval(self, t: float) -> tuple[float, float, float]:
        """``(Gamma(t), dGamma/dt, d2Gamma/dt2)``."""
        ...


@dataclass(frozen=True)
class Constant:
    """Gamma(t) = value."""

    value: float

    def eval(self, t: float) -> tuple[float, float, float]:
        return self.value, 0.0, 0.0


@dataclass(frozen=True)
class Linear:
    """Gamma(t) = offset + slope t (the paper's Gamma_1 = 50.1 - (50/14) t)."""

    offset: float
    slope: float

    def eval(self, t: float) -> tuple[float, float, float]:
        return self.offset + self.slope * t, self.slope, 0.0


@dataclass(frozen=True)
class Exponential:
    """Gamma(t) = amplitude exp(-rate t) + offset (the paper's Gamma_2)."""

    amplitude: float
    rate: float
    offset: float

    def eval(self, t: float) -> tuple[float, float, float]:
        e = self.amplitude * math.exp(-self.rate * t)
        return e + self.offset, -self.rate * e, self.rate * self.rate * e


@dataclass(frozen=True)
class SmoothStep:
    """From ``start`` (for t <= t0) to ``end`` (for t >= t1) along the quintic smoothstep."""

    start: float
    end: float
    t0: float
    t1: float

    def __post_init__(self) -> None:
        if not self.t1 > self.t0:
            raise ValueError(f"SmoothStep needs t1 > t0, got [{self.t0}, {self.t1}]")

    def eval(self, t: float) -> tuple[float, float, float]:
        span = self.t1 - self.t0
        s, ds, dds = smoothstep((t - self.t0) / span)
        delta = self.end - self.start
        return self.start + delta * s, delta * ds / span, delta * dds / (span * span)


#: Temporal templates by kind; each is a frozen dataclass of float fields.
TEMPORALS: Registry[type] = Registry("gamma kind")
TEMPORALS.register("constant", Constant, "Gamma = value")
TEMPORALS.register("linear", Linear, "Gamma = offset + slope t")
TEMPORALS.register("exponential", Exponential, "Gamma = amplitude exp(-rate t) + offset")
TEMPORALS.register("smoothstep", SmoothStep, "from start to end along the quintic smoothstep over [t0, t1]")


def temporal_kind(g: TemporalFunction) -> str:
    """The registered kind of a template instance."""
    for name in TEMPORALS:
        if type(g) is TEMPORALS.get(name):
            return name
    raise ValueError(f"{type(g).__name__} is not a registered temporal template")


def temporal_to_dict(g: TemporalFunction) -> dict[str, Any]:
    """``{"kind": ..., field: value, ...}``; :func:`temporal_from_dict` reads it back."""
    return {"kind": temporal_kind(g), **dataclasses.asdict(g)}  # type: ignore[call-overload]


def temporal_from_dict(spec: dict[str, Any]) -> TemporalFunction:
    """Build a template from a table such as ``{kind = "linear", offset = 50.1, slope = -3.57}``.

    Raises
    ------
    ValueError
        Naming the unknown kind, a missing or unknown key, or a value that is not a
        finite number.
    """
    data = dict(spec)
    kind = data.pop("kind", None)
    if not isinstance(kind, str) or kind not in TEMPORALS:
        raise ValueError(f"gamma kind must be one of {', '.join(TEMPORALS)}, got {kind!r}")
    cls = TEMPORALS.get(kind)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"gamma of kind {kind!r}: unknown key {unknown[0]!r} (keys: {', '.join(names)})")
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"gamma of kind {kind!r}: missing {', '.join(missing)} (keys: {', '.join(names)})")
    values = {}
    for k, v in data.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"gamma of kind {kind!r}: {k} must be a finite number, got {v!r}")
        values[k] = float(v)
    out: TemporalFunction = cls(**values)
    return out
