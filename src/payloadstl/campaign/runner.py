"""Monte-Carlo campaigns: many seeded missions with drawn disturbances, on Dask distributed.

Each run is a pure function of (scenario, seed, draw): it loads the scenario with the
drawn values as ``--set`` overrides, builds its own backend, flies and returns a small
record (:func:`run_one`). Draws come from a generator seeded by (seed_start, run index),
so results do not depend on the number of workers or the order runs finish. The request
is checked whole before the first flight (:func:`payloadstl.campaign.spec.validate`), the
manifest written, the folder locked; records are appended to ``results.csv`` as they
arrive (:class:`payloadstl.campaign.results.ResultsFile`); a rerun with the same settings
and ``out`` skips the seeds already there, so a stopped campaign continues where it
stopped. A task whose worker dies is retried once; if it fails again its record says
``error`` with the message (not counted in the rate).

Dask is an extra (``pip install 'payloadstl[campaign]'``), imported only here.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from payloadstl.campaign.results import (
    RESULT_COLUMNS,
    CampaignResult,
    Manifest,
    ResultsFile,
    check_campaign_out,
    lowest,
    read_rows,
    summarise,
    version,
    write_manifest,
)
from payloadstl.campaign.spec import CampaignSpec, validate
from payloadstl.draws import CampaignError
from payloadstl.errors import BackendUnavailable, PayloadSTLError

#: Seconds a ``--scheduler`` has to answer.
SCHEDULER_TIMEOUT = 5.0
#: Dask settings of the local cluster's workers (see :func:`_client`).
QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.tick.limit": "30s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}


def run_one(
    scenario: str,
    overrides: Sequence[str],
    backend: str | None,
    keep_failure: str | None = None,
    stop_decided: bool = False,
    stop_above: float | None = None,
) -> dict[str, Any]:
    """Fly one run; a small record (never raises for a flight's own failure).

    ``keep_failure``: a folder where the run folder (trace, summary, report; no figures) of a
    run that does not satisfy its spec is written. ``stop_decided``: stop the flight once its
    verdict is certain (the record then holds its interval, ``rho_lo``/``rho_hi``);
    ``stop_above``: also once the robustness is certain to exceed that value (m).
    """
    from payloadstl.flight import backend_for, fly
    from payloadstl.report.summary import summarise as summarise_run
    from payloadstl.scenario import load_scenario

    t0 = time.perf_counter()
    try:
        sc = load_scenario(scenario, list(overrides))
        flight = fly(sc, backend_for(sc, backend), stop_decided=stop_decided, stop_above=stop_above)
        s = summarise_run(flight)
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
            "rho_lo": s.rho_lo,
            "rho_hi": s.rho_hi,
            "decided_at": s.decided_at if s.decided_at is not None else "",
            "simulated_s": s.simulated_s,
            "saved_s": max(0.0, sc.duration - s.simulated_s) if s.status == "decided" else 0.0,
        }
    except PayloadSTLError as exc:
        return error_record(str(exc), time.perf_counter() - t0)


def error_record(message: str, wall: float) -> dict[str, Any]:
    """The record of a run that could not fly."""
    return {
        "robustness": math.nan, "satisfied": False, "completed": False, "status": "error", "min_b": None,
        "infeasible_steps": 0, "recovery_steps": 0, "wall_s": wall, "error": message.splitlines()[0][:300],
    }  # fmt: skip


def manifest_of(spec: CampaignSpec) -> Manifest:
    """The manifest of ``spec``: its resolved scenario (the fixed ``--set`` applied) and settings."""
    from payloadstl.scenario import dump_scenario, load_scenario

    sc = load_scenario(spec.scenario, list(spec.sets))
    return Manifest(
        spec.scenario, dump_scenario(sc), tuple(d.text for d in spec.vary), tuple(spec.sets), spec.seed_start,
        spec.backend or sc.backend.name, version(), spec.stop_decided,
    )  # fmt: skip


def _client(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(
                f"--scheduler {scheduler}: no Dask scheduler answered in {SCHEDULER_TIMEOUT:g} s "
                f"({type(exc).__name__}); start one (dask scheduler) or use --workers"
            ) from None
    import dask

    # A flight is one long task: every wake-up of a worker's event loop (the profiler every
    # 10 ms, the blocked-loop tick every 20 ms, the memory monitor every 100 ms) takes the GIL
    # from it, and here a run took 30 % longer with a loop waking every 10 ms beside it, 20 %
    # at 100 ms, nothing at 1 s (docs/campaigns.md). Nobody reads the profiles.
    # The workers start with SIGINT ignored (inherited): a Ctrl-C at the terminal reaches the
    # whole process group, and only this process should act on it (cancel, close, say where the
    # records are), not every worker with its own traceback.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
    try:
        with dask.config.set(QUIET_WORKERS):
            cluster = LocalCluster(
                n_workers=workers or 2, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    client = Client(cluster)
    client.run(_quiet_cancels)
    return client, cluster


class _SchedulerGone(logging.Filter):
    """Drops a worker's "failed to communicate with scheduler during heartbeat" (with its
    traceback): when a campaign closes its cluster, under load a worker's heartbeat can still
    be due after the scheduler has gone (seen with a second test suite beside an interrupted
    campaign); the worker is ended anyway, and nothing of the campaign is lost."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Failed to communicate with scheduler")


def _quiet_cancels() -> None:
    """On a worker: a task cancelled by an interrupted campaign is expected, not a warning; a
    heartbeat that finds the scheduler closed is the campaign's own shutdown."""
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)
    worker = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _SchedulerGone) for f in worker.filters):
        worker.addFilter(_SchedulerGone())


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by Ctrl-C or SIGTERM: ``done`` of ``runs`` recorded in ``out``."""

    def __init__(self, done: int, runs: int, out: Path) -> None:
        super().__init__(f"{done} of {runs} runs recorded in {out / 'results.csv'}; the same command "
                         "again continues with the others")  # fmt: skip
        self.done, self.runs, self.out = done, runs, out


def _cancel(client: Any, futures: list[Any]) -> None:
    """Cancel what is still queued or flying, without Dask's CancelledError warnings."""
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        client.cancel(futures, force=True)
    except Exception:  # the cluster may be going down with the interrupt: nothing to cancel then
        pass
    finally:
        quiet.setLevel(level)


#: After an interrupt, how long closing the client and the cluster may take (s): a worker
#: in the middle of a flight does not answer, and its process is ended instead.
CLOSE_TIMEOUT = 10.0


def _close(client: Any, cluster: Any, interrupted: bool = False) -> None:
    """Close the client and the local cluster. After an interrupt nothing is waited for past
    :data:`CLOSE_TIMEOUT`: the records are in results.csv already, the busy workers' flights
    are dropped (a close that times out is not an error to report: the interrupt is)."""
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # closing races heartbeats: harmless, but noisy
    try:
        for part in (client, cluster):
            if part is None:
                continue
            try:
                part.close(timeout=CLOSE_TIMEOUT) if interrupted else part.close()
            except Exception:  # a busy worker: the cluster's close ends its process
                if not interrupted:
                    raise
    finally:
        quiet.setLevel(level)


def _check_request(spec: CampaignSpec, workers: int | None, keep_worst: int) -> Any:
    """Dask's ``as_completed`` once the request is known good (raises otherwise: Dask missing,
    a worker count or ``keep_worst`` out of range, or the spec's own check)."""
    try:
        from dask.distributed import as_completed
    except ImportError:
        raise BackendUnavailable("campaigns need Dask: pip install 'payloadstl[campaign]'") from None
    if workers is not None and not 1 <= workers <= 1024:
        raise CampaignError(f"--workers must be between 1 and 1024, got {workers}")
    if keep_worst < 0:
        raise CampaignError(f"--keep-worst must be >= 0, got {keep_worst}")
    validate(spec)
    return as_completed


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
    Raises :class:`CampaignError` (or the scenario's error) for bad input before anything
    is flown or written.
    """
    as_completed = _check_request(spec, workers, keep_worst)
    out = Path(out)
    manifest = manifest_of(spec)
    check_campaign_out(out, manifest)  # before anything is written

    def locked() -> None:  # again with the folder held: a campaign that started meanwhile
        check_campaign_out(out, manifest)
        write_manifest(out, manifest)

    columns = ["seed", *(d.key for d in spec.vary), *RESULT_COLUMNS]
    t0 = time.perf_counter()
    new_runs = 0
    with ResultsFile(out, columns, on_lock=locked) as results:
        existing = results.rows()
        done = {int(r["seed"]) for r in existing}
        todo = [i for i in range(spec.runs) if spec.seed_start + i not in done]
        if todo:
            client, cluster = _client(workers, scheduler)
            stopped = False
            try:
                futures = {
                    client.submit(
                        run_one, spec.scenario, spec.overrides(i), spec.backend,
                        str(out / "failures" / f"seed-{spec.seed_start + i}"), spec.stop_decided,
                        retries=1, pure=False,
                    ): i
                    for i in todo
                }  # fmt: skip
                mine = [r for r in existing if int(r["seed"]) - spec.seed_start < spec.runs]
                n_done, n_ok = len(mine), sum(r["satisfied"] == "True" for r in mine)
                if progress is not None:
                    progress(n_done, spec.runs, n_ok)  # the bar starts before the first run ends
                try:
                    for fut in as_completed(futures):
                        i = futures[fut]
                        try:
                            rec = fut.result()
                        except Exception as exc:
                            rec = error_record(f"{type(exc).__name__}: {exc}", 0.0)
                        results.append({"seed": spec.seed_start + i, **spec.draws(i), **rec})
                        new_runs += 1
                        n_done += 1
                        n_ok += bool(rec["satisfied"])
                        if progress is not None:
                            progress(n_done, spec.runs, n_ok)
                except KeyboardInterrupt as exc:  # every record so far is in results.csv already
                    stopped = True
                    _cancel(client, list(futures))
                    raise CampaignInterrupted(n_done, spec.runs, out) from exc
                flown_s = time.perf_counter() - t0  # the campaign's own flights
                if keep_worst > 0:  # on the workers, side by side, while they are up
                    keep_lowest(spec, out, keep_worst, client=client)
            finally:
                _close(client, cluster, interrupted=stopped)
        else:
            flown_s = time.perf_counter() - t0
            if keep_worst > 0:
                keep_lowest(spec, out, keep_worst)
        result = summarise(out, campaign_rows(spec, out), flown_s, new_runs, manifest)
        if figures:
            report_campaign(spec, out, result)
    return result


def rebuild_campaign_report(out: str | Path) -> Path:
    """Re-make the summary, figures and report.html of a campaign folder from its manifest and
    results.csv (nothing is flown)."""
    from payloadstl.draws import Distribution

    out = Path(out)
    try:
        manifest = Manifest.from_json(json.loads((out / "manifest.json").read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CampaignError(
            f"{out}: not a campaign folder of this payloadstl (manifest.json: {exc})"
        ) from None
    rows = read_rows(out / "results.csv")
    last = max((int(r["seed"]) for r in rows), default=manifest.seed_start)
    spec = CampaignSpec(
        manifest.scenario, max(1, last - manifest.seed_start + 1), manifest.seed_start,
        tuple(Distribution.parse(v) for v in manifest.vary), manifest.sets, manifest.backend,
        manifest.stop_decided,
    )  # fmt: skip
    result = summarise(out, campaign_rows(spec, out), 0.0, 0, manifest)
    return report_campaign(spec, out, result)


def campaign_rows(spec: CampaignSpec, out: Path) -> list[dict[str, str]]:
    """The rows of results.csv that belong to ``spec`` (a rerun with fewer --runs ignores the rest)."""
    return [r for r in read_rows(out / "results.csv") if 0 <= int(r["seed"]) - spec.seed_start < spec.runs]


def keep_lowest(spec: CampaignSpec, out: str | Path, k: int, client: Any = None) -> list[Path]:
    """Run folders (no figures) of the ``k`` lowest-robustness satisfied runs in ``out/worst``.

    The workers keep only the folders of runs that fail (``out/failures``); which satisfied
    runs are the lowest is known only at the end, so those are flown again (a run is a pure
    function of its seed and draw: the same trace), on ``client``'s workers side by side when
    given (a Dask client), else here one after the other. Folders already there are kept.
    """
    out = Path(out)
    rows = [r for r in campaign_rows(spec, out) if r["satisfied"] == "True"]
    kept, todo = [], []
    for r in lowest(rows)[:k]:
        seed = int(r["seed"])
        folder = out / "worst" / f"seed-{seed}"
        if not (folder / "summary.json").is_file():
            todo.append((spec.scenario, spec.overrides(seed - spec.seed_start), spec.backend, str(folder)))
        kept.append(folder)
    if client is not None:
        client.gather([client.submit(fly_into, *job, pure=False) for job in todo])
    else:
        for job in todo:
            fly_into(*job)
    return kept


def fly_into(scenario: str, overrides: Sequence[str], backend: str | None, folder: str) -> str:
    """Fly one run again and write its run folder (no figures) to ``folder``; the folder."""
    from payloadstl.flight import backend_for, fly
    from payloadstl.report import write_run
    from payloadstl.scenario import load_scenario

    sc = load_scenario(scenario, list(overrides))
    write_run(fly(sc, backend_for(sc, backend)), folder, figures=False, force=True)
    return folder


def report_campaign(spec: CampaignSpec, out: str | Path, result: CampaignResult) -> Path:
    """Figures and report.html of a campaign folder (see :mod:`payloadstl.report.campaign`)."""
    from payloadstl.report.campaign import plot_campaign, write_campaign_report

    out = Path(out)
    rows = campaign_rows(spec, out)
    order = lowest(rows)
    kept: list[Path] = []
    for r in order:
        for sub in ("failures", "worst"):
            folder = out / sub / f"seed-{r['seed']}"
            if (folder / "summary.json").is_file() and len(kept) < 4:
                kept.append(folder)
    flown = [r for r in rows if r["status"] != "error"]  # an error is not a robustness of 0
    figures = plot_campaign(out, flown, [d.key for d in spec.vary], kept)
    replays = [
        (int(r["seed"]), r["robustness"], r["status"], spec.replay(int(r["seed"]) - spec.seed_start))
        for r in order[:5]
    ]
    return write_campaign_report(out, {"scenario": spec.scenario, **result.to_json()}, replays, figures)


__all__ = [
    "campaign_rows",
    "error_record",
    "keep_lowest",
    "manifest_of",
    "rebuild_campaign_report",
    "report_campaign",
    "run_campaign",
    "run_one",
]
