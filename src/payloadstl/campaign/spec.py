"""What a campaign flies (:class:`CampaignSpec`), checked whole before the first flight.

:func:`validate` loads the scenario at every value each distribution can draw (the ends of
its support, every choice: :meth:`payloadstl.draws.Distribution.support`) and builds the
backend for it, so that a value the schema refuses (a type, a range, a choice, a UAV or
rotor index past the built system) or a setting the backend does not model is a clear
error, exit 2, before anything flies, instead of ``error`` rows counted as failed missions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from payloadstl.draws import CampaignError, Distribution, override
from payloadstl.errors import PayloadSTLError

#: Largest campaign, runs.
MAX_RUNS = 10_000_000


@dataclass(frozen=True)
class CampaignSpec:
    """What to fly: the scenario, how many seeded runs, what to draw, fixed overrides."""

    scenario: str
    runs: int
    seed_start: int = 1
    vary: tuple[Distribution, ...] = ()
    sets: tuple[str, ...] = ()
    backend: str | None = None
    #: stop each run once its verdict is certain (the online monitor; docs/campaigns.md)
    stop_decided: bool = False

    def draws(self, index: int) -> dict[str, Any]:
        """The values drawn for run ``index`` (independent of workers and order)."""
        rng = np.random.default_rng([self.seed_start, index, 20261214])
        return {d.key: d.draw(rng) for d in self.vary}

    def overrides(self, index: int) -> list[str]:
        """The ``--set`` values that replay run ``index`` with ``payloadstl run``."""
        seed = self.seed_start + index
        return [*self.sets, *(override(k, v) for k, v in self.draws(index).items()), f"seed={seed}"]

    def replay(self, index: int) -> str:
        """The command line that flies run ``index`` again, as it can be pasted."""
        sets = " ".join(f"--set '{o}'" for o in self.overrides(index))
        backend = f" --backend {self.backend}" if self.backend else ""
        return f"payloadstl run {self.scenario} {sets}{backend}"


def validate(spec: CampaignSpec) -> None:
    """Refuse, before any flight, a campaign request that cannot fly as asked.

    Checks the run count and seed range, duplicate ``--vary`` keys, and every value each
    distribution can draw against the scenario's schema and the backend (see module
    docstring). Raises :class:`CampaignError` (or the scenario's own error, which names the
    file, key and value) on the first problem.
    """
    from payloadstl.flight import backend_for, check_disturbances
    from payloadstl.scenario import load_scenario

    if not 1 <= spec.runs <= MAX_RUNS:
        raise CampaignError(f"--runs must be between 1 and {MAX_RUNS}, got {spec.runs}")
    if spec.seed_start < 0:
        raise CampaignError(f"--seed-start must be >= 0 (a run's seed), got {spec.seed_start}")
    keys = [d.key for d in spec.vary]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise CampaignError(f"--vary: {', '.join(dup)} drawn twice; give each key one distribution")
    fixed = {s.split("=", 1)[0].strip() for s in spec.sets}
    both = sorted(fixed & set(keys))
    if both:
        raise CampaignError(f"{', '.join(both)}: both fixed by --set and drawn by --vary; keep one")
    base = [*spec.sets, f"seed={spec.seed_start}"]

    def check(values: dict[str, Any], what: str) -> None:
        sets = [*base, *(override(k, v) for k, v in values.items())]
        try:
            sc = load_scenario(spec.scenario, sets)
            check_disturbances(sc, backend_for(sc, spec.backend))
        except PayloadSTLError as exc:
            if not what:
                raise
            raise CampaignError(f"{what}: {str(exc).splitlines()[0]}") from None

    check({}, "")  # the fixed settings alone: the scenario's own error, as `run` gives it
    for d in spec.vary:  # each key over its support, the others as the scenario has them
        for value in d.support():
            check({d.key: value}, f"--vary {d.text} can draw {d.key} = {value!r}")


__all__ = ["MAX_RUNS", "CampaignSpec", "validate"]
