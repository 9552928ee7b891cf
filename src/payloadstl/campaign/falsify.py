"""Falsification: search the ``--vary`` box for the lowest robustness (differential evolution).

scipy's differential evolution is maintained, derivative-free, handles box bounds and is
reproducible from a seed; robustness as a function of the disturbances is non-smooth and
multi-modal, which rules out gradient methods. Interrupted (Ctrl-C, SIGTERM: the CLI turns
both into ``KeyboardInterrupt``), the search stops between flights and what it found so far
is written (``falsify.json``, ``interrupted: true``) before the interrupt goes on.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.campaign.spec import CampaignSpec, validate
from payloadstl.draws import CampaignError, override
from payloadstl.stl.check import json_float

#: What a falsify folder holds; anything else in ``--out`` is not replaced.
FALSIFY_ENTRIES = frozenset({"falsify.json", "worst"})


@dataclass(frozen=True)
class FalsifyResult:
    """The lowest robustness found, its draw, and the run folder that replays it (None when
    the search was interrupted before it could fly it again)."""

    robustness: float
    draw: dict[str, Any]
    overrides: tuple[str, ...]
    evaluations: int
    run_dir: Path | None
    wall_s: float
    scenario: str = ""
    backend: str | None = None
    interrupted: bool = False
    #: flights stopped once certain to stay above the lowest so far, and the flight time saved (s)
    stopped_early: int = 0
    saved_s: float = 0.0

    def replay(self) -> str:
        """The command line that flies the worst draw again, as it can be pasted."""
        sets = " ".join(f"--set '{o}'" for o in self.overrides)
        backend = f" --backend {self.backend}" if self.backend else ""
        return f"payloadstl run {self.scenario} {sets}{backend}"

    def to_json(self) -> dict[str, Any]:
        return {
            "robustness": json_float(self.robustness),
            "draw": self.draw,
            "overrides": list(self.overrides),
            "evaluations": self.evaluations,
            "run_dir": str(self.run_dir) if self.run_dir is not None else None,
            "wall_s": self.wall_s,
            "scenario": self.scenario,
            "backend": self.backend,
            "interrupted": self.interrupted,
            "stopped_early": self.stopped_early,
            "saved_flight_s": self.saved_s,
            "replay": self.replay(),
        }

    def lines(self) -> list[str]:
        head = "falsify (interrupted)" if self.interrupted else "falsify"
        out = [
            f"{head}: lowest robustness {self.robustness:+.4f} m after {self.evaluations} flights "
            f"({self.wall_s:.0f} s; {self.stopped_early} stopped once hopeless, "
            f"{self.saved_s:.0f} s of flight saved)",
            "worst draw: " + (", ".join(f"{k} = {v}" for k, v in self.draw.items()) or "none flown"),
        ]
        if self.run_dir is not None:
            out.append(f"run folder: {self.run_dir}")
        out.append(f"replay: {self.replay()}")
        return out


class FalsifyInterrupted(KeyboardInterrupt):
    """The search was interrupted; ``result`` is what it found so far (already written).

    ``__cause__`` is the interrupt itself (``KeyboardInterrupt``, or the CLI's SIGTERM one).
    """

    def __init__(self, result: FalsifyResult) -> None:
        super().__init__("falsify interrupted")
        self.result = result


def check_falsify_out(out: Path) -> None:
    """Refuse an ``--out`` holding anything but an earlier falsification (nothing else is replaced)."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise CampaignError(
            f"--out {out}: a file of that name exists; choose another folder (nothing was changed)"
        )
    if out.is_dir():
        stray = sorted({p.name for p in out.iterdir()} - FALSIFY_ENTRIES)
        if stray:
            raise CampaignError(
                f"--out {out}: holds files falsify does not write ({', '.join(stray[:4])}); choose a new or "
                "empty folder (nothing was changed)"
            )


def search_bounds(spec: CampaignSpec) -> list[tuple[float, float]]:
    """The box searched, one interval per coordinate of the ``vary`` keys (a ``ball``: three;
    ``normal``: mu +- 3 sigma; ``choice``: its index)."""
    bounds: list[tuple[float, float]] = []
    for d in spec.vary:
        if d.kind == "ball":
            bounds += [(-d.args[0], d.args[0])] * 3
        elif d.kind == "uniform":
            bounds.append((float(d.args[0]), float(d.args[1])))
        elif d.kind == "normal":
            bounds.append((d.args[0] - 3 * d.args[1], d.args[0] + 3 * d.args[1]))
        else:
            bounds.append((0.0, len(d.args) - 1e-9))
    return bounds


def decode_draw(spec: CampaignSpec, z: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """A point of :func:`search_bounds`'s box as the draw it stands for (key -> value; a ball's
    point projected onto the ball, a choice's index read as its value)."""
    draw: dict[str, Any] = {}
    k = 0
    for d in spec.vary:
        if d.kind == "ball":
            u = np.asarray(z[k : k + 3], dtype=float)
            n = float(np.linalg.norm(u))
            draw[d.key] = [float(c) for c in (u * (d.args[0] / n) if n > d.args[0] else u)]
            k += 3
        else:
            draw[d.key] = d.args[int(z[k])] if d.kind == "choice" else float(z[k])
            k += 1
    return draw


def falsify(
    spec: CampaignSpec,
    budget: int,
    out: str | Path,
    seed: int = 0,
    progress: Callable[[int, int, float], None] | None = None,
    stop_hopeless: bool = True,
) -> FalsifyResult:
    """Search the ``vary`` box for the lowest robustness with differential evolution.

    Each evaluation is one flight with the run seed ``spec.seed_start``; a ``choice`` is
    searched as an index, ``normal`` keys over mu +- 3 sigma, a ``ball`` as its bounding
    cube projected onto the ball. The worst draw is flown again and its run folder written
    to ``out/worst`` so that ``payloadstl run`` replays it. ``progress(done, budget, best)``
    is called after each flight. With ``stop_hopeless`` a flight stops once the online monitor
    is certain its robustness stays above the lowest found so far (its objective is then that
    lower bound; ``FalsifyResult.stopped_early`` counts them). On ``KeyboardInterrupt`` the
    best so far is written to ``out/falsify.json`` (not flown again) and
    :class:`FalsifyInterrupted` raised with it.
    """
    from scipy.optimize import differential_evolution

    from payloadstl.campaign.runner import run_one
    from payloadstl.flight import backend_for, fly
    from payloadstl.report import write_run
    from payloadstl.scenario import load_scenario

    if not spec.vary:
        raise CampaignError("falsify needs at least one --vary range to search")
    if budget < 4:
        raise CampaignError(f"--budget must be at least 4 flights, got {budget}")
    validate(spec)
    out = Path(out)
    check_falsify_out(out)
    bounds = search_bounds(spec)

    def decode(z: Sequence[float] | np.ndarray) -> dict[str, Any]:
        return decode_draw(spec, z)

    def overrides(draw: dict[str, Any]) -> list[str]:
        return [*spec.sets, *(override(k, v) for k, v in draw.items()), f"seed={spec.seed_start}"]

    t0 = time.perf_counter()
    count = [0]
    stopped, saved = [0], [0.0]
    best: dict[str, Any] = {"rho": math.inf, "draw": {}}

    def objective(z: np.ndarray) -> float:
        count[0] += 1
        draw = decode(z)
        # a candidate certain to stay above the lowest found so far is hopeless: its flight stops
        # there and its objective is that lower bound (it cannot become the worst draw)
        above = best["rho"] if math.isfinite(best["rho"]) and stop_hopeless else None
        rec = run_one(spec.scenario, overrides(draw), spec.backend, stop_above=above)
        if rec["status"] == "stopped":  # the flight caught an interrupt (Ctrl-C, SIGTERM): the search ends
            count[0] -= 1  # a partial flight is not an evaluation: its robustness is not the draw's
            raise KeyboardInterrupt(f"interrupted in flight {count[0] + 1}")
        if rec["status"] == "decided":
            stopped[0] += 1
            saved[0] += float(rec.get("saved_s") or 0.0)
            rho = max(float(rec["rho_lo"]), -1e9)
        else:
            rho = float(rec["robustness"]) if rec["status"] != "error" else -1e9
            rho = max(rho, -1e9)  # -inf (a window never met) is the worst, but finite for the optimiser
            if rho < best["rho"]:
                best.update(rho=rho, draw=draw)
        if progress is not None:  # every flight, those stopped once hopeless too
            progress(count[0], budget, best["rho"])
        return rho

    def result(robustness: float, run_dir: Path | None, interrupted: bool) -> FalsifyResult:
        res = FalsifyResult(
            robustness, best["draw"], tuple(overrides(best["draw"])) if best["draw"] else tuple(spec.sets),
            count[0], run_dir, time.perf_counter() - t0, spec.scenario, spec.backend, interrupted, stopped[0],
            saved[0],
        )  # fmt: skip
        out.mkdir(parents=True, exist_ok=True)
        (out / "falsify.json").write_text(json.dumps(res.to_json(), indent=2, allow_nan=False) + "\n",
                                          encoding="utf-8")  # fmt: skip
        return res

    # the budget is kept: (maxiter + 1) generations of popsize * n flights (a Latin hypercube
    # start; a Sobol start would round the population up to a power of two)
    n = len(bounds)
    if budget < 10 * n:  # one generation: the whole budget as the start population
        popsize, maxiter = max(math.ceil(5 / n), budget // n), 0
    else:
        popsize, maxiter = 5, budget // (5 * n) - 1
    try:
        differential_evolution(
            objective, bounds, popsize=popsize, maxiter=maxiter, seed=seed, polish=False, tol=0.0,
            init="latinhypercube",
        )  # fmt: skip
    except KeyboardInterrupt as exc:
        raise FalsifyInterrupted(result(best["rho"], None, True)) from exc
    sc = load_scenario(spec.scenario, overrides(best["draw"]))
    flight = fly(sc, backend_for(sc, spec.backend))
    path, summary = write_run(flight, out / "worst", figures=True, force=True)
    return result(summary.robustness, path, False)


__all__ = ["FALSIFY_ENTRIES", "FalsifyInterrupted", "FalsifyResult", "check_falsify_out", "falsify"]
