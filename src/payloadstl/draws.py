"""Distributions a campaign draws scenario keys from: ``KEY=uniform(a,b)`` and the like.

A distribution is parsed from its text (``--vary`` or ``[campaign] vary``), draws from a
numpy generator, and names the values that bound its support (:meth:`Distribution.support`)
so that a campaign can check every value it may draw against the scenario's schema before
it flies anything. ``normal(mu, sigma)`` is truncated at ``mu +- 6 sigma`` (drawn again
beyond: a probability of 2e-9 per draw), so that its support is bounded and checked whole.

This module sits below the scenario (which parses ``[campaign] vary`` with it) and imports
only the error types.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from payloadstl.errors import PayloadSTLError

_DIST_RE = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*=\s*(uniform|normal|choice|ball)\s*\((.*)\)\s*$")

#: ``normal`` draws beyond this many standard deviations are drawn again.
NORMAL_TRUNCATION = 6.0

#: Keys a campaign cannot vary: the run seed is the campaign's own, names are not physics.
FIXED_KEYS = ("seed", "name", "description", "source")


class CampaignError(PayloadSTLError):
    """A malformed campaign request (names the argument)."""


@dataclass(frozen=True)
class Distribution:
    """``KEY=uniform(a,b)``, ``KEY=normal(mu,sigma)``, ``KEY=choice(a,b,...)`` or ``KEY=ball(r)``.

    ``ball(r)`` draws a 3-vector uniformly in the ball of radius ``r`` (for vector keys such
    as ``disturbance.payload_com_offset``).
    """

    key: str
    kind: str
    args: tuple[Any, ...]

    @classmethod
    def parse(cls, text: str) -> Distribution:
        m = _DIST_RE.match(text)
        if m is None:
            raise CampaignError(
                f"--vary {text!r}: expected KEY=uniform(a,b), KEY=normal(mu,sigma), KEY=choice(a,b,...) "
                "or KEY=ball(r)"
            )
        key, kind, body = m.group(1), m.group(2), m.group(3)
        if key in FIXED_KEYS or key.startswith("campaign."):
            raise CampaignError(
                f"--vary {text!r}: {key} cannot vary (the run seed is the campaign's: --seed-start; "
                "names and the [campaign] section are not drawn)"
            )
        parts = [p.strip() for p in body.split(",") if p.strip()]
        if kind == "choice":
            if not parts:
                raise CampaignError(f"--vary {text!r}: choice needs at least one value")
            return cls(key, kind, tuple(_literal(p) for p in parts))
        if kind == "ball":
            try:
                (radius,) = (float(p) for p in parts)
            except ValueError:
                raise CampaignError(f"--vary {text!r}: ball needs one radius") from None
            if not (math.isfinite(radius) and radius >= 0):
                raise CampaignError(f"--vary {text!r}: invalid radius")
            return cls(key, kind, (radius,))
        try:
            a, b = (float(p) for p in parts)
        except ValueError:
            raise CampaignError(f"--vary {text!r}: {kind} needs two numbers") from None
        if (
            not (math.isfinite(a) and math.isfinite(b))
            or (kind == "uniform" and b < a)
            or (kind == "normal" and b < 0)
        ):
            raise CampaignError(f"--vary {text!r}: invalid bounds")
        return cls(key, kind, (a, b))

    @property
    def text(self) -> str:
        """The distribution as ``--vary`` takes it (canonical spacing)."""
        return f"{self.key}={self.kind}({', '.join(_toml(a) for a in self.args)})"

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            mu, sigma = self.args
            while True:
                v = float(rng.normal(mu, sigma))
                if abs(v - mu) <= NORMAL_TRUNCATION * sigma:
                    return v
        if self.kind == "ball":
            u = rng.normal(size=3)
            u *= self.args[0] * rng.uniform() ** (1.0 / 3.0) / max(float(np.linalg.norm(u)), 1e-300)
            return [round(float(c), 12) for c in u]
        return self.args[int(rng.integers(len(self.args)))]

    def support(self) -> list[Any]:
        """Values that bound what :meth:`draw` returns: both ends (and the middle) of a range,
        every choice, the ball's points on each axis. A key valid at all of them is valid at
        every draw (the schema's checks are ranges and types)."""
        if self.kind == "uniform":
            a, b = self.args
            return [a, 0.5 * (a + b), b]
        if self.kind == "normal":
            mu, sigma = self.args
            return [mu - NORMAL_TRUNCATION * sigma, mu, mu + NORMAL_TRUNCATION * sigma]
        if self.kind == "ball":
            r = self.args[0]
            return [[s * r if i == k else 0.0 for i in range(3)] for k in range(3) for s in (-1.0, 1.0)]
        return list(self.args)


def _literal(text: str) -> Any:
    try:
        return float(text) if any(c in text for c in ".eE") else int(text)
    except ValueError:
        return text.strip("'\"")


def _toml(value: Any) -> str:
    """A drawn value as a TOML literal (for ``--set KEY=VALUE``)."""
    if isinstance(value, str):
        return "'" + value + "'"
    return repr(value)


def override(key: str, value: Any) -> str:
    """``KEY=VALUE`` with the value as a TOML literal."""
    return f"{key}={_toml(value)}"


__all__ = ["FIXED_KEYS", "NORMAL_TRUNCATION", "CampaignError", "Distribution", "override"]
