"""Monte-Carlo campaigns: many seeded missions with drawn disturbances, on Dask distributed.

Each run is a pure function of (scenario, seed, draw): it loads the scenario with the
drawn values as ``--set`` overrides, builds its own backend, flies and returns a small
record (:func:`run_one`). Draws come from a generator seeded by (seed_start, run index),
so results do not depend on the number of workers or the order runs finish. Records are
appended to ``results.csv`` as they arrive; a rerun with the same ``out`` skips the seeds
already there, so a stopped campaign continues where it stopped. A task whose worker dies
is retried once; if it fails again its record says ``error`` with the message.

Dask is an extra (``pip install 'payloadstl[campaign]'``), imported only here.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.errors import BackendUnavailable, PayloadSTLError
from payloadstl.stl.check import json_float

#: Columns of results.csv after the drawn values.
RESULT_COLUMNS = (
    "robustness", "satisfied", "completed", "status", "min_b", "infeasible_steps", "recovery_steps",
    "wall_s", "error",
)  # fmt: skip

_DIST_RE = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*=\s*(uniform|normal|choice|ball)\s*\((.*)\)\s*$")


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

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        if self.kind == "ball":
            u = rng.normal(size=3)
            u *= self.args[0] * rng.uniform() ** (1.0 / 3.0) / max(float(np.linalg.norm(u)), 1e-300)
            return [round(float(c), 12) for c in u]
        return self.args[int(rng.integers(len(self.args)))]


def _literal(text: str) -> Any:
    try:
        return float(text) if any(c in text for c in ".eE") else int(text)
    except ValueError:
        return text.strip("'\"")


def _toml(value: Any) -> str:
    if isinstance(value, str):
        return "'" + value + "'"
    return repr(value)


@dataclass(frozen=True)
class CampaignSpec:
    """What to fly: the scenario, how many seeded runs, what to draw, fixed overrides."""

    scenario: str
    runs: int
    seed_start: int = 1
    vary: tuple[Distribution, ...] = ()
    sets: tuple[str, ...] = ()
    backend: str | None = None

    def draws(self, index: int) -> dict[str, Any]:
        """The values drawn for run ``index`` (independent of workers and order)."""
        rng = np.random.default_rng([self.seed_start, index, 20261214])
        return {d.key: d.draw(rng) for d in self.vary}

    def overrides(self, index: int) -> list[str]:
        """The ``--set`` values that replay run ``index`` with ``payloadstl run``."""
        seed = self.seed_start + index
        return [*self.sets, *(f"{k}={_toml(v)}" for k, v in self.draws(index).items()), f"seed={seed}"]


def run_one(
    scenario: str, overrides: Sequence[str], backend: str | None, keep_failure: str | None = None
) -> dict[str, Any]:
    """Fly one run; a small record (never raises for a flight's own failure).

    ``keep_failure``: a folder where the run folder (trace, summary, report; no figures) of a
    run that does not satisfy its spec is written.
    """
    from payloadstl.flight import backend_for, fly
    from payloadstl.report.summary import summarise
    from payloadstl.scenario import load_scenario

    t0 = time.perf_counter()
    try:
        sc = load_scenario(scenario, list(overrides))
        flight = fly(sc, backend_for(sc, backend))
        s = summarise(flight)
        if keep_failure is not None and not s.satisfied:
            from payloadstl.report import write_run

            write_run(flight, keep_failure, figures=False, force=True)
        return {
            "robustness": s.robustness,
            "satisfied": s.satisfied,
            "completed": s.completed,
            "status": s.status,
            "min_b": s.min_b,
            "infeasible_steps": s.infeasible_steps,
            "recovery_steps": s.recovery_steps,
            "wall_s": time.perf_counter() - t0,
            "error": "",
        }
    except PayloadSTLError as exc:
        return _error_record(str(exc), time.perf_counter() - t0)


def _error_record(message: str, wall: float) -> dict[str, Any]:
    return {
        "robustness": math.nan, "satisfied": False, "completed": False, "status": "error", "min_b": None,
        "infeasible_steps": 0, "recovery_steps": 0, "wall_s": wall, "error": message.splitlines()[0][:300],
    }  # fmt: skip


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class CampaignResult:
    """The campaign's summary (summary.json) and where its files are."""

    out: Path
    runs: int
    satisfied: int
    rate: float
    interval: tuple[float, float]
    robustness_quantiles: dict[str, float]
    failures: dict[str, int]
    wall_s: float
    run_wall_s: float
    new_runs: int
    worst: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "satisfied": self.satisfied,
            "rate": self.rate,
            "wilson_95": list(self.interval),
            "robustness_quantiles": {k: json_float(v) for k, v in self.robustness_quantiles.items()},
            "failures_by_status": self.failures,
            "wall_s": self.wall_s,
            "mean_run_wall_s": self.run_wall_s,
            "worst": self.worst,
        }

    def lines(self) -> list[str]:
        lo, hi = self.interval
        return [
            f"campaign: {self.satisfied} of {self.runs} satisfied ({self.rate:.1%}, Wilson 95 % "
            f"[{lo:.1%}, {hi:.1%}]); {self.new_runs} flown now, {self.wall_s:.1f} s",
            "robustness quantiles: "
            + ", ".join(f"{k} {v:+.3f}" for k, v in self.robustness_quantiles.items()),
            f"failures by status: {self.failures or 'none'}",
            f"results: {self.out / 'results.csv'}",
        ]


def _read_results(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def run_campaign(
    spec: CampaignSpec,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    keep_worst: int = 3,
    figures: bool = True,
) -> CampaignResult:
    """Fly the campaign on Dask (a LocalCluster of ``workers`` processes, or ``scheduler``).

    ``progress(done, total, satisfied)`` is called after each record. Runs that fail keep
    their folder in ``out/failures``; the ``keep_worst`` lowest satisfied runs are flown
    again into ``out/worst``; ``figures`` writes the campaign figures and report.html.
    Raises :class:`CampaignError` for bad input before anything is flown.
    """
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise BackendUnavailable("campaigns need Dask: pip install 'payloadstl[campaign]'") from None
    if spec.runs < 1:
        raise CampaignError(f"--runs must be at least 1, got {spec.runs}")
    from payloadstl.scenario import load_scenario

    load_scenario(spec.scenario, spec.overrides(0))  # bad keys and values fail now, with their message
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.csv"
    keys = [d.key for d in spec.vary]
    columns = ["seed", *keys, *RESULT_COLUMNS]
    existing = _read_results(path)
    if existing and list(existing[0]) != columns:
        raise CampaignError(f"{path}: written by a campaign with other columns; choose another --out")
    done = {int(r["seed"]) for r in existing}
    todo = [i for i in range(spec.runs) if spec.seed_start + i not in done]
    t0 = time.perf_counter()
    new_rows: list[dict[str, Any]] = []
    if todo:
        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(
                n_workers=workers or 2, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
            client = Client(cluster)
        try:
            futures = {
                client.submit(
                    run_one,
                    spec.scenario,
                    spec.overrides(i),
                    spec.backend,
                    str(out / "failures" / f"seed-{spec.seed_start + i}"),
                    retries=1,
                    pure=False,
                ): i
                for i in todo
            }
            new_file = not path.is_file()
            with path.open("a", newline="", encoding="utf-8") as handle:
                writer = csv.DictWriter(handle, fieldnames=columns)
                if new_file:
                    writer.writeheader()
                    handle.flush()
                n_done, n_ok = len(done), sum(r["satisfied"] == "True" for r in existing)
                if progress is not None:
                    progress(n_done, spec.runs, n_ok)  # the bar starts before the first run ends
                for fut in as_completed(futures):
                    i = futures[fut]
                    try:
                        rec = fut.result()
                    except Exception as exc:
                        rec = _error_record(f"{type(exc).__name__}: {exc}", 0.0)
                    row = {"seed": spec.seed_start + i, **spec.draws(i), **rec}
                    writer.writerow(row)
                    handle.flush()
                    new_rows.append(row)
                    n_done += 1
                    n_ok += bool(rec["satisfied"])
                    if progress is not None:
                        progress(n_done, spec.runs, n_ok)
        finally:
            quiet = logging.getLogger("distributed")
            level = quiet.level
            quiet.setLevel(logging.CRITICAL)  # closing races heartbeats: harmless, but noisy
            try:
                client.close()
                if cluster is not None:
                    cluster.close()
            finally:
                quiet.setLevel(level)
    result = _summarise(out, spec, time.perf_counter() - t0, len(new_rows))
    if keep_worst > 0:
        keep_lowest(spec, out, keep_worst)
    if figures:
        report_campaign(spec, out, result)
    return result


def _lowest(rows: Sequence[dict[str, str]]) -> list[dict[str, str]]:
    def key(r: dict[str, str]) -> float:
        try:
            v = float(r["robustness"])
        except ValueError:
            return -math.inf
        return -math.inf if math.isnan(v) else v

    return sorted(rows, key=key)


def keep_lowest(spec: CampaignSpec, out: str | Path, k: int) -> list[Path]:
    """Run folders (no figures) of the ``k`` lowest-robustness satisfied runs in ``out/worst``.

    The workers keep only the folders of runs that fail (``out/failures``); which satisfied
    runs are the lowest is known only at the end, so those are flown again here (a run is a
    pure function of its seed and draw: the same trace). Folders already there are kept.
    """
    from payloadstl.flight import backend_for, fly
    from payloadstl.report import write_run
    from payloadstl.scenario import load_scenario

    out = Path(out)
    rows = [r for r in _campaign_rows(spec, out) if r["satisfied"] == "True"]
    kept = []
    for r in _lowest(rows)[:k]:
        seed = int(r["seed"])
        folder = out / "worst" / f"seed-{seed}"
        if not (folder / "summary.json").is_file():
            sc = load_scenario(spec.scenario, spec.overrides(seed - spec.seed_start))
            write_run(fly(sc, backend_for(sc, spec.backend)), folder, figures=False, force=True)
        kept.append(folder)
    return kept


def report_campaign(spec: CampaignSpec, out: str | Path, result: CampaignResult) -> Path:
    """Figures and report.html of a campaign folder (see :mod:`payloadstl.report.campaign`)."""
    from payloadstl.report.campaign import plot_campaign, write_campaign_report

    out = Path(out)
    rows = _campaign_rows(spec, out)
    lowest = _lowest(rows)
    kept: list[Path] = []
    for r in lowest:
        for sub in ("failures", "worst"):
            folder = out / sub / f"seed-{r['seed']}"
            if (folder / "summary.json").is_file() and len(kept) < 4:
                kept.append(folder)
    figures = plot_campaign(out, rows, [d.key for d in spec.vary], kept)
    replays = [
        (
            int(r["seed"]), r["robustness"], r["status"],
            f"payloadstl run {spec.scenario} "
            + " ".join(f"--set '{o}'" for o in spec.overrides(int(r["seed"]) - spec.seed_start))
            + (f" --backend {spec.backend}" if spec.backend else ""),
        )
        for r in lowest[:5]
    ]  # fmt: skip
    return write_campaign_report(out, {"scenario": spec.scenario, **result.to_json()}, replays, figures)


def _campaign_rows(spec: CampaignSpec, out: Path) -> list[dict[str, str]]:
    """The rows of results.csv that belong to ``spec`` (a rerun with fewer --runs ignores the rest)."""
    return [r for r in _read_results(out / "results.csv") if int(r["seed"]) - spec.seed_start < spec.runs]


def _summarise(out: Path, spec: CampaignSpec, wall: float, new_runs: int) -> CampaignResult:
    rows = _campaign_rows(spec, out)
    n = len(rows)
    ok = sum(r["satisfied"] == "True" for r in rows)
    rho = np.array([float(r["robustness"]) for r in rows if r["status"] != "error"])
    # nearest-rank quantiles: an infinite robustness keeps its value (interpolation gives nan)
    q = (
        {f"p{p}": float(np.percentile(rho, p, method="nearest")) for p in (0, 5, 50, 95, 100)}
        if rho.size
        else {}
    )
    failures: dict[str, int] = {}
    for r in rows:
        if r["satisfied"] != "True":
            why = "violated" if r["status"] == "completed" else r["status"]
            failures[why] = failures.get(why, 0) + 1
    worst = _lowest(rows)[:5]
    result = CampaignResult(
        out, n, ok, ok / n if n else 0.0, wilson(ok, n), q, failures, wall,
        float(np.mean([float(r["wall_s"]) for r in rows])) if rows else 0.0, new_runs,
        [{"seed": int(r["seed"]), "robustness": r["robustness"], "status": r["status"]} for r in worst],
    )  # fmt: skip
    (out / "summary.json").write_text(
        json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    return result


@dataclass(frozen=True)
class FalsifyResult:
    """The lowest robustness found, its draw, and the run folder that replays it."""

    robustness: float
    draw: dict[str, Any]
    overrides: tuple[str, ...]
    evaluations: int
    run_dir: Path
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        return {
            "robustness": json_float(self.robustness),
            "draw": self.draw,
            "overrides": list(self.overrides),
            "evaluations": self.evaluations,
            "run_dir": str(self.run_dir),
            "wall_s": self.wall_s,
        }

    def lines(self) -> list[str]:
        sets = " ".join(f"--set {o!r}" for o in self.overrides)
        return [
            f"falsify: lowest robustness {self.robustness:+.4f} m after {self.evaluations} flights "
            f"({self.wall_s:.0f} s)",
            "worst draw: " + ", ".join(f"{k} = {v}" for k, v in self.draw.items()),
            f"run folder: {self.run_dir}",
            f"replay: payloadstl run SCENARIO {sets}",
        ]


def falsify(spec: CampaignSpec, budget: int, out: str | Path, seed: int = 0) -> FalsifyResult:
    """Search the ``vary`` box for the lowest robustness with differential evolution.

    scipy's differential evolution is maintained, derivative-free, handles box bounds and
    is reproducible from a seed; robustness as a function of the disturbances is
    non-smooth and multi-modal, which rules out gradient methods. Each evaluation is one
    flight with the run seed ``spec.seed_start``; a ``choice`` is searched as an index.
    ``normal`` keys are searched over mu +- 3 sigma. The worst draw is flown again and its
    run folder written to ``out/worst`` so that ``payloadstl run`` replays it.
    """
    from scipy.optimize import differential_evolution

    from payloadstl.flight import backend_for, fly
    from payloadstl.report import write_run
    from payloadstl.scenario import load_scenario

    if not spec.vary:
        raise CampaignError("falsify needs at least one --vary range to search")
    if budget < 4:
        raise CampaignError(f"--budget must be at least 4 flights, got {budget}")
    bounds = []
    for d in spec.vary:
        if d.kind == "ball":  # searched as its bounding cube, projected onto the ball
            bounds += [(-d.args[0], d.args[0])] * 3
        elif d.kind == "uniform":
            bounds.append((float(d.args[0]), float(d.args[1])))
        elif d.kind == "normal":
            bounds.append((d.args[0] - 3 * d.args[1], d.args[0] + 3 * d.args[1]))
        else:
            bounds.append((0.0, len(d.args) - 1e-9))

    def decode(z: Sequence[float] | np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        k = 0
        for d in spec.vary:
            if d.kind == "ball":
                u = np.asarray(z[k : k + 3], dtype=float)
                n = float(np.linalg.norm(u))
                out[d.key] = [float(c) for c in (u * (d.args[0] / n) if n > d.args[0] else u)]
                k += 3
            else:
                out[d.key] = d.args[int(z[k])] if d.kind == "choice" else float(z[k])
                k += 1
        return out

    def overrides(draw: dict[str, Any]) -> list[str]:
        return [*spec.sets, *(f"{k}={_toml(v)}" for k, v in draw.items()), f"seed={spec.seed_start}"]

    load_scenario(spec.scenario, overrides(decode([b[0] for b in bounds])))  # bad input fails now
    t0 = time.perf_counter()
    count = [0]
    best: dict[str, Any] = {"rho": math.inf, "draw": {}}

    def objective(z: np.ndarray) -> float:
        count[0] += 1
        draw = decode(z)
        rec = run_one(spec.scenario, overrides(draw), spec.backend)
        rho = float(rec["robustness"]) if rec["status"] != "error" else -1e9
        rho = max(rho, -1e9)  # -inf (a window never met) is the worst, but finite for the optimiser
        if rho < best["rho"]:
            best.update(rho=rho, draw=draw)
        return rho

    # the budget is kept: (maxiter + 1) generations of popsize * n flights (a Latin hypercube
    # start; a Sobol start would round the population up to a power of two)
    n = len(bounds)
    if budget < 10 * n:  # one generation: the whole budget as the start population
        popsize, maxiter = max(math.ceil(5 / n), budget // n), 0
    else:
        popsize, maxiter = 5, budget // (5 * n) - 1
    differential_evolution(
        objective, bounds, popsize=popsize, maxiter=maxiter, seed=seed, polish=False, tol=0.0,
        init="latinhypercube",
    )  # fmt: skip
    sc = load_scenario(spec.scenario, overrides(best["draw"]))
    flight = fly(sc, backend_for(sc, spec.backend))
    path, summary = write_run(flight, Path(out) / "worst", figures=True, force=True)
    result = FalsifyResult(
        summary.robustness,
        best["draw"],
        tuple(overrides(best["draw"])),
        count[0],
        path,
        time.perf_counter() - t0,
    )
    (Path(out) / "falsify.json").write_text(
        json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    return result
