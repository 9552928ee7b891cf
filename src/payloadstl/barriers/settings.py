"""The ``[gamma]`` section of a scenario: how the temporal functions Gamma_j(t) are made."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from payloadstl.barriers.explicit import ExplicitTerm, ExplicitTermError
from payloadstl.barriers.synthesis import SynthesisOptions
from payloadstl.schema import setting

_S = SynthesisOptions
MODES = ("synthesised", "explicit")


def _parse_terms(items: Any) -> tuple[ExplicitTerm, ...]:
    if not isinstance(items, list):
        raise ValueError(" must be an array of tables ([[gamma.terms]])")
    out = []
    for k, item in enumerate(items):
        try:
            out.append(ExplicitTerm.from_table(item))
        except ExplicitTermError as exc:
            text = str(exc)
            raise ValueError(f"[{k}]{text if text.startswith('.') else ': ' + text}") from None
    return tuple(out)


def _dump_terms(terms: tuple[ExplicitTerm, ...]) -> list[dict[str, Any]]:
    return [t.to_table() for t in terms]


@dataclass(frozen=True)
class GammaSection:
    """``[gamma]``: synthesised from the spec, or written out as ``[[gamma.terms]]``."""

    mode: str = setting("synthesised", "where the temporal functions come from", choices=MODES)
    radius_fraction: float = setting(_S.radius_fraction, "r* = radius_fraction * R", gt=0)
    lead_time: float = setting(_S.lead_time, "reach r* this long before it is needed", unit="s", ge=0)
    fade: float = setting(_S.fade, "fade-in/out time of each term", unit="s", ge=0)
    gamma_margin: float = setting(
        _S.gamma_margin, "Gamma_0 this far above the predicted distance", unit="m", ge=0
    )
    deactivate: bool = setting(_S.deactivate, "switch each term off after its last window")
    check_deadlines: bool = setting(True, "refuse deadlines the acceleration box cannot meet")
    tubes: bool = setting(
        _S.tubes,
        "a reach leg whose straight funnel meets an obstacle, or misses its deadline, becomes a tube "
        "along a planned, timed path (false: the straight funnels of version 2)",
    )
    rechoose: bool = setting(
        True,
        "re-choose the plan in flight: when the planner's chosen candidate can no longer be met "
        "and another still can, fly what is left of the other from the current state",
    )
    terms: tuple[ExplicitTerm, ...] = setting(
        (), "explicit ball barriers (mode = 'explicit')", parse=_parse_terms, dump=_dump_terms
    )

    def __post_init__(self) -> None:
        if self.mode == "explicit" and not self.terms:
            raise ValueError("gamma.mode = 'explicit' needs [[gamma.terms]]")

    def synthesis(
        self,
        accel_limit: float | None,
        tube_accel_limit: float | None = None,
        ground: float | None = None,
        class_k: tuple[float, float] = (2.0, 2.0),
    ) -> SynthesisOptions:
        """Synthesis options; ``accel_limit`` (m/s^2) is used to check deadlines if enabled,
        ``tube_accel_limit`` (m/s^2) to time the tubes, ``ground`` (z, m) to plan above,
        ``class_k`` the controller's HOCBF gains (k1, k2, 1/s) the tubes' radii are shaped for."""
        return SynthesisOptions(
            tube_accel_limit=tube_accel_limit,
            ground=ground,
            class_k=class_k,
            tubes=self.tubes,
            radius_fraction=self.radius_fraction,
            lead_time=self.lead_time,
            fade=self.fade,
            gamma_margin=self.gamma_margin,
            deactivate=self.deactivate,
            accel_limit=accel_limit if self.check_deadlines else None,
        )
