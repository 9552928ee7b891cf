"""Barrier terms written out in a scenario (``[[gamma.terms]]``), as the paper's toy gives them.

Each entry is a ball barrier ``b = Gamma(t) - ||r - center||`` with a registered temporal
template (:data:`payloadstl.barriers.temporal.TEMPORALS`), an optional activity window
``active = [t_on, t_off]`` (s) and a fade-out time (s). Entries are parsed once into
:class:`ExplicitTerm`, whose ``gamma`` is already the temporal function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.temporal import TemporalFunction, temporal_from_dict, temporal_to_dict
from payloadstl.barriers.terms import BallTerm

KEYS = ("center", "gamma", "active", "fade_out")


class ExplicitTermError(ValueError):
    """A malformed ``[[gamma.terms]]`` entry; the message names the key."""


@dataclass(frozen=True)
class ExplicitTerm:
    """A ball barrier written out in the scenario: ``b = Gamma(t) - ||r - center||``.

    Attributes
    ----------
    center : (3,) floats
        Ball centre, world frame, m.
    gamma : TemporalFunction
        Gamma(t), m.
    active : (t_on, t_off) or None
        Activity window, s (None: always active).
    fade_out : float
        Fade-out time after ``t_off``, s (0: switches off at once).
    """

    center: tuple[float, float, float]
    gamma: TemporalFunction
    active: tuple[float, float] | None = None
    fade_out: float = 0.0

    @classmethod
    def from_table(cls, item: Any) -> ExplicitTerm:
        """Parse one TOML table; raises :class:`ExplicitTermError` naming the key."""
        if not isinstance(item, dict):
            raise ExplicitTermError("must be a table")
        unknown = sorted(set(item) - set(KEYS))
        if unknown:
            raise ExplicitTermError(f"unknown key {unknown[0]!r} (allowed: {', '.join(KEYS)})")
        center = item.get("center")
        if not (isinstance(center, list) and len(center) == 3 and all(_is_finite(v) for v in center)):
            raise ExplicitTermError(f".center must be 3 finite numbers, got {center!r}")
        gamma = item.get("gamma")
        if not isinstance(gamma, dict):
            raise ExplicitTermError('.gamma must be a table like {kind = "linear", offset = 1, slope = -1}')
        try:
            g = temporal_from_dict(gamma)
        except ValueError as exc:
            raise ExplicitTermError(f".gamma: {exc}") from None
        active = item.get("active")
        if active is not None:
            if not (
                isinstance(active, list)
                and len(active) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in active)
            ):
                raise ExplicitTermError(f".active must be [t_on, t_off] (s), got {active!r}")
            if float(active[0]) > float(active[1]):
                raise ExplicitTermError(f".active window [{active[0]}, {active[1]}] has t_on > t_off")
        fade_out = item.get("fade_out", 0.0)
        if not _is_finite(fade_out) or fade_out < 0:
            raise ExplicitTermError(f".fade_out must be a number >= 0 (s), got {fade_out!r}")
        return cls(
            (float(center[0]), float(center[1]), float(center[2])),
            g,
            None if active is None else (float(active[0]), float(active[1])),
            float(fade_out),
        )

    def to_table(self) -> dict[str, Any]:
        """The TOML table :meth:`from_table` reads back."""
        out: dict[str, Any] = {"center": list(self.center), "gamma": temporal_to_dict(self.gamma)}
        if self.active is not None:
            out["active"] = list(self.active)
        out["fade_out"] = self.fade_out
        return out


def _is_finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def explicit_barrier(terms: Sequence[ExplicitTerm]) -> CompositeBarrier:
    """The composite barrier of the written-out terms, labelled ``b_1, b_2, ...``."""
    out = []
    for k, term in enumerate(terms):
        t_on, t_off = term.active if term.active is not None else (0.0, math.inf)
        out.append(
            BallTerm(
                center=term.center,
                gamma=term.gamma,
                label=f"b_{k + 1}",
                t_on=t_on,
                t_off=t_off,
                fade_out=term.fade_out,
            )
        )
    return CompositeBarrier(out)
