"""Judge a trace against a specification: overall robustness, verdict, per-conjunct values."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from payloadstl.stl.robustness import _Evaluator
from payloadstl.stl.syntax import Formula, conjuncts
from payloadstl.stl.trace import Trace


@dataclass(frozen=True)
class ConjunctResult:
    """Robustness (same unit as the predicates) and verdict of one top-level conjunct."""

    spec: str
    robustness: float
    satisfied: bool


@dataclass(frozen=True)
class CheckResult:
    """Result of :func:`check`: values at the first sample of the trace."""

    spec: str
    robustness: float
    satisfied: bool
    conjuncts: tuple[ConjunctResult, ...]
    n_samples: int
    t_start: float
    t_end: float

    def to_json(self) -> dict[str, object]:
        """JSON-ready dict; an infinite robustness (empty window) is the string "inf" or "-inf"."""
        return {
            "spec": self.spec,
            "robustness": json_float(self.robustness),
            "satisfied": self.satisfied,
            "conjuncts": [
                {"spec": c.spec, "robustness": json_float(c.robustness), "satisfied": c.satisfied}
                for c in self.conjuncts
            ],
            "samples": self.n_samples,
            "t_start": self.t_start,
            "t_end": self.t_end,
        }


def json_float(value: float) -> float | str:
    """``value`` if finite, else ``"inf"`` / ``"-inf"`` (strict JSON has no infinity; the sign stays).

    NaN (never a robustness) is written as ``"nan"``. :func:`float` reads all three back.
    """
    v = float(value)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def check(formula: Formula, trace: Mapping[str, object]) -> CheckResult:
    """Robustness and verdict of ``formula`` and of each top-level conjunct on ``trace``.

    The verdict uses the Boolean semantics (strict ``<`` honoured), so it is defined
    where the robustness is exactly 0 too.
    """
    tr = Trace.coerce(trace)
    quant = _Evaluator(tr, boolean=False)
    boolean = _Evaluator(tr, boolean=True)
    parts = tuple(
        ConjunctResult(str(c), float(quant.formula(c)[0]), bool(boolean.formula(c)[0] > 0))
        for c in conjuncts(formula)
    )
    return CheckResult(
        spec=str(formula),
        robustness=float(quant.formula(formula)[0]),
        satisfied=bool(boolean.formula(formula)[0] > 0),
        conjuncts=parts,
        n_samples=tr.n_samples,
        t_start=float(tr.t[0]),
        t_end=float(tr.t[-1]),
    )
