"""Write and read run folders (atomically: a temporary folder renamed into place)."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from payloadstl.errors import PayloadSTLError
from payloadstl.report.summary import RunSummary, summarise
from payloadstl.stl import Trace

if TYPE_CHECKING:
    from payloadstl.flight import Flight


#: Every file a run folder may hold; a folder with anything else is not replaced.
RUN_FILES = frozenset(
    {
        "trace.csv",
        "plan.json",
        "summary.json",
        "flight.mcap",
        "sil.json",
        "scenario.toml",
        "report.html",
        "trajectory.png",
        "barrier.png",
        "path3d.png",
        "view3d.html",
        "monitor.csv",
        "monitor.png",
        "video.mp4",
    }
)


#: Columns the figures and report need in a run's trace.csv.
REPORT_COLUMNS = ("t", "x", "y", "z", "b", "slack")


class OutputError(PayloadSTLError):
    """An output location that would lose a user's data, or that cannot be written."""


#: The run folder's figures, in the report's order, with what each shows.
FIGURE_CAPTIONS = {
    "trajectory.png": "Payload position against time, per axis, with each stop's tolerance while its term "
    "holds it and the barrier's envelope (the tube or funnel: centre +- Gamma).",
    "barrier.png": "The mission barrier b (>= 0: the reach and hold terms met) and the HOCBF row, with the "
    "steps the QP took slack and recovery.",
    "monitor.png": "The online monitor: the robustness interval [lo, hi] of each top-level conjunct as the "
    "flight went, and when each became certain.",
    "path3d.png": "The flown path in 3-D with the stops, obstacles, corridors, the planned tube centres and "
    "the safe region.",
}

def is_run_folder(path: Path) -> bool:
    """True for a folder written by :func:`write_run` (summary.json, trace.csv, only run files)."""
    if not path.is_dir() or path.is_symlink():
        return False
    names = {p.name for p in path.iterdir()}
    return {"summary.json", "trace.csv"} <= names and names <= RUN_FILES


def safe_run_name(name: str) -> str:
    """A scenario name made safe as a folder name: ``../../x`` -> ``x`` (letters, digits, ``._-``)."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return cleaned[:80] or "run"


def check_output(out_dir: str | Path, force: bool = False) -> Path:
    """Refuse an output location that would replace what payloadstl did not write.

    Allowed: a new path, an empty folder, or (with ``force``) an earlier run folder. The
    parent folder is created and checked writable now, before a flight is spent on it.

    Raises
    ------
    OutputError
        For an existing file, a non-empty folder that is not a run folder, an earlier run
        without ``force``, or a location that cannot be written.
    """
    out = Path(out_dir)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputError(
            f"--out {out}: a file of that name exists; choose another folder (nothing was changed)"
        )
    if out.is_dir() and any(out.iterdir()):
        if not is_run_folder(out):
            raise OutputError(
                f"--out {out}: the folder is not empty and is not a payloadstl run folder; "
                "choose a new or empty folder (nothing was changed)"
            )
        if not force:
            raise OutputError(f"--out {out}: holds an earlier run; pass --force to replace it")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = Path(tempfile.mkdtemp(prefix=f".{out.name}.probe.", dir=out.parent))
        probe.rmdir()
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot write in {out.parent} ({exc.strerror})") from None
    return out


def write_run(
    flight: Flight,
    out_dir: str | Path,
    figures: bool = True,
    video: Path | None = None,
    force: bool = False,
    mcap: bool = False,
    sil: Mapping[str, Any] | None = None,
) -> tuple[Path, RunSummary]:
    """Write the run folder atomically; returns its path and the summary written into it.

    ``mcap`` adds ``flight.mcap`` (:mod:`payloadstl.report.mcap_log`); ``sil`` (a flight over
    DDS: what the simulator and the node measured) is written as ``sil.json``.

    The folder is built under a temporary name beside ``out_dir`` and renamed into place,
    so a crash or a signal never leaves half a run or a temporary folder. ``out_dir``
    must pass :func:`check_output`: an earlier run folder is replaced only with ``force``.
    """
    out = check_output(out_dir, force)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a run folder is not
    try:
        flight.trace.to_csv(tmp / "trace.csv")
        from payloadstl.scenario import dump_scenario

        # provenance: the scenario as flown (overrides applied), loadable with `payloadstl run`
        (tmp / "scenario.toml").write_text(dump_scenario(flight.scenario), encoding="utf-8")
        summary = summarise(flight)
        online = write_monitor(tmp, flight.trace, summary.spec)
        if summary.status != "decided":  # a flight stopped once decided keeps its own moment
            summary = replace(summary, decided_at=online.decided_at, online_verdict=online.verdict)
        else:
            summary = replace(summary, online_verdict=online.verdict)
        (tmp / "summary.json").write_text(json.dumps(summary.to_json(), indent=2) + "\n", encoding="utf-8")
        plan = getattr(flight.scenario, "plan", None)
        if plan is not None:  # what the planner chose (the spec itself when inside the fragment)
            (tmp / "plan.json").write_text(json.dumps(plan.to_json(), indent=2) + "\n", encoding="utf-8")
        if sil is not None:
            (tmp / "sil.json").write_text(json.dumps(sil, indent=2) + "\n", encoding="utf-8")
        if mcap:
            from payloadstl.report.mcap_log import FILE as MCAP_FILE
            from payloadstl.report.mcap_log import write_mcap

            uavs = [(u.attachment, u.rod_length) for u in flight.scenario.plant.uavs]
            write_mcap(tmp / MCAP_FILE, flight.trace, summary, (online.lo, online.hi, online.verdict), uavs)
        if figures:
            from payloadstl.report.plots import plot_monitor, plot_run
            from payloadstl.report.view3d import write_view3d

            plot_run(tmp, flight.trace, summary)
            plot_monitor(tmp, online, summary)
            write_view3d(tmp, flight.trace, summary)
        if video is not None and Path(video).is_file():
            os.replace(video, tmp / "video.mp4")
        write_report(tmp, summary)
        if out.is_dir() and any(out.iterdir()):  # an earlier run folder (check_output: with force)
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, old / "run")
            try:
                os.replace(tmp, out)
            except BaseException:
                os.replace(old / "run", out)  # put the earlier run back
                old.rmdir()
                raise
            for f in (old / "run").iterdir():
                if f.name in RUN_FILES:  # is_run_folder: nothing else is in it
                    f.unlink()
            (old / "run").rmdir()
            old.rmdir()
        else:
            if out.is_dir():
                out.rmdir()  # empty: replaced by the new run
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out, summary


def load_run(run_dir: str | Path) -> tuple[dict[str, np.ndarray], RunSummary]:
    """(trace columns, summary) of a run folder."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise PayloadSTLError(f"{run_dir} is not a run folder (no summary.json)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise PayloadSTLError(f"{summary_path}: not valid JSON ({exc})") from None
    except UnicodeDecodeError as exc:
        raise PayloadSTLError(f"{summary_path}: not UTF-8 text (byte {exc.start})") from None
    parsed = RunSummary.from_json(summary, str(summary_path))
    trace = Trace.from_csv(run_dir / "trace.csv")
    missing = [c for c in REPORT_COLUMNS if c not in trace]
    if missing:
        raise PayloadSTLError(f"{run_dir / 'trace.csv'}: not a run trace (no column {missing[0]!r})")
    return {k: np.asarray(v) for k, v in trace.items()}, parsed


def rebuild_report(run_dir: str | Path, figures: bool = True) -> Path:
    """Re-make the figures and report.html of an existing run folder."""
    run_dir = Path(run_dir)
    trace, summary = load_run(run_dir)
    if figures:
        from payloadstl.report.plots import plot_monitor, plot_run
        from payloadstl.report.view3d import write_view3d

        plot_run(run_dir, trace, summary)
        plot_monitor(run_dir, write_monitor(run_dir, trace, summary.spec), summary)
        write_view3d(run_dir, trace, summary)
    return write_report(run_dir, summary)


def write_monitor(run_dir: Path, trace: Any, spec: str) -> Any:
    """The online monitor replayed over the flown trace (``monitor.csv``: t, rho_lo, rho_hi and
    each top-level conjunct's interval, infinities as inf/-inf); returns its MonitorTrace."""
    from payloadstl.stl.online import monitor_trace

    mt = monitor_trace(spec, trace)
    names = ["t", "rho_lo", "rho_hi"]
    cols = [mt.t, mt.lo, mt.hi]
    for k, (_, lo, hi) in enumerate(mt.conjuncts, start=1):
        names += [f"c{k}_lo", f"c{k}_hi"]
        cols += [lo, hi]
    rows = np.column_stack(cols).tolist()
    with (run_dir / "monitor.csv").open("w", encoding="utf-8", newline="") as handle:
        handle.write(",".join(names) + "\n")
        handle.writelines(",".join(map(repr, row)) + "\n" for row in rows)
    return mt


def _fmt(v: Any) -> str:
    if v is None:
        return "inf"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _term_row(term: dict[str, Any], accel_box: float | None = None) -> str:
    """One barrier term of summary.json as a table row (a tube with its planned path)."""
    kind = term.get("kind", "?")
    how = ""
    if kind == "tube":
        t0, t1 = term["moves"]
        how = (
            f"centre moves {_fmt(term['length'])} m along a planned path from t = {_fmt(t0)} to "
            f"{_fmt(t1)} s; radius {_fmt(term['radius_start'])} -> {_fmt(term['radius_cruise'])} -> "
            f"{_fmt(term['radius_end'])} m"
        )
        if term.get("radius_in_time"):
            how += " (shrinking as a law of time: the planned one shrank faster than the HOCBF row follows)"
        if "shrink_margin" in term:
            how += f"; shrink condition margin {_fmt(term['shrink_margin'])} m/s^2"
        if "peak_accel" in term:
            peak = float(term["peak_accel"])
            how += f"; centre's peak acceleration {_fmt(peak)} m/s^2"
            if accel_box is not None and peak > accel_box:  # honest: the plan asks more than the box
                box = _fmt(accel_box)
                how += f", more than the {box} m/s^2 given in any direction (the payload may lag it)"
    elif kind == "ball" and isinstance(term.get("gamma"), dict):
        how = "Gamma " + ", ".join(f"{k} = {_fmt(v)}" for k, v in term["gamma"].items())
    elif kind == "outside":
        how = f"obstacle, radius {_fmt(term.get('radius'))} m"
    label = html.escape(str(term.get("label", "")))
    return (
        f"<tr><td>{html.escape(str(kind))}</td><td><code>{label}</code></td>"
        f"<td>{_fmt(term.get('t_on'))} - {_fmt(term.get('t_end'))}</td><td>{how}</td></tr>"
    )


def _sil_section(run_dir: Path) -> str:
    """Software in the loop (``sil.json``): the mode, the faults counted, latency and jitter."""
    path = run_dir / "sil.json"
    if not path.is_file():
        return ""
    try:
        sil = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "<h2>Software in the loop</h2><p>sil.json is unreadable</p>"
    sim = sil.get("simulator") or {}
    node = sil.get("node") or {}

    def ms(d: Any) -> str:
        return (
            f"{d['p50']:.2f} / {d['p99']:.2f} / {d['max']:.2f}"
            if isinstance(d, dict) and d
            else "not measured"
        )

    rows = [
        ("mode, DDS domain", f"{sil.get('mode')}, {sil.get('domain_id')}"),
        ("simulator", f"{sim.get('backend')}: {sim.get('status')} ({sim.get('reason', '')})"),
        ("steps served", sim.get("steps")),
        (
            "commands held (one missing) / failsafe periods",
            f"{sim.get('held', 0)} / {sim.get('failsafe_steps', 0)}",
        ),
        ("commands dropped (injected) / malformed", f"{sim.get('dropped', 0)} / {sim.get('malformed', 0)}"),
        ("deadline misses (real time)", sim.get("deadline_misses", 0)),
        ("command latency p50 / p99 / max [ms]", ms(sim.get("latency_ms"))),
        ("period jitter p50 / p99 / max [ms]", ms(sim.get("period_jitter_ms"))),
        ("node compute p50 / p99 / max [ms]", ms(node.get("compute_ms"))),
        ("node states skipped", node.get("skipped_states", 0)),
    ]
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in rows)
    return f"<h2>Software in the loop</h2><table>{body}</table>\n"


def _timing_rows(summary: RunSummary) -> list[tuple[str, str]]:
    """The step's timing: the QP apart when it was timed apart; a fused step (one compiled call,
    its QP inside) gives one figure, not the same one twice."""
    step = f"{summary.control_step_us_p50:.1f} / {summary.control_step_us_p99:.1f}"
    solve = f"{summary.qp_solve_us_p50:.1f} / {summary.qp_solve_us_p99:.1f}"
    if solve == step:
        return [("control step p50 / p99 [us] (one compiled call: its QP not timed apart)", step)]
    return [("QP solve p50 / p99 [us]", solve), ("control step p50 / p99 [us]", step)]


def write_report(run_dir: Path, summary: RunSummary) -> Path:
    """report.html: verdict, robustness per conjunct, QP statistics and the figures."""
    verdict = "SATISFIED" if summary.satisfied else "VIOLATED"
    if summary.status != "completed":
        verdict = f"{summary.status.upper()} (partial trace)"
    color = "#1a7f37" if summary.satisfied else "#cf222e"
    rows = "".join(
        f"<tr><td>{'ok' if c.satisfied else 'NO'}</td><td>{_fmt(c.robustness)}</td>"
        f"<td><code>{html.escape(c.spec)}</code></td></tr>"
        for c in summary.conjuncts
    )
    stats = [
        ("backend", summary.backend),
        ("completed", f"{summary.completed} ({summary.message})"),
        ("min b [m]", "none active" if summary.min_b is None else summary.min_b),
        (
            "verdict certain at (online monitor) [s]",
            "only at the end" if summary.decided_at is None else summary.decided_at,
        ),
        ("infeasible steps (slack used)", f"{summary.infeasible_steps} of {summary.control_steps}"),
        ("recovery steps (b < 0 for 0.5 s: back into the safe set)", summary.recovery_steps),
        ("thrust-limited steps (acceleration QP: v scaled down)", summary.thrust_limited_steps),
        ("compiled slack (min b at required points) [m]", summary.compiled_slack),
        ("smooth-min sharpness eta [1/m]", summary.sharpness),
        ("solver failures", summary.solver_failures),
        ("max slack [m/s^2]", summary.max_slack),
        *_timing_rows(summary),
        ("acceleration box [m/s^2]", summary.accel_limit),
        ("wall time [s]", summary.wall_s),
        ("real-time factor", summary.real_time_factor),
    ]
    stat_rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in stats)
    stat_rows += (
        "<tr><th>controller settings</th><td>"
        + ", ".join(f"{html.escape(str(k))} = {_fmt(v)}" for k, v in summary.controller.items())
        + "</td></tr>"
    )
    provenance = [
        ("scenario file", summary.source or summary.scenario),
        ("overrides (--set)", "; ".join(summary.overrides) or "none"),
        ("backend", summary.backend),
        ("seed", summary.seed),
        ("payloadstl", summary.version),
        ("disturbances flown", "; ".join(f"{k}: {v}" for k, v in summary.disturbances.items()) or "none"),
        ("events", "; ".join(f"t = {e['t']:g} s: {e['what']}" for e in summary.events) or "none"),
        ("replay", "payloadstl run scenario.toml (in this folder)"),
    ]
    prov_rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in provenance)
    term_rows = "".join(_term_row(t, summary.accel_limit) for t in summary.barrier_terms)
    figs = "".join(
        f'<figure><img src="{name}" alt="{html.escape(text)}"><figcaption>{html.escape(text)} '
        f"<small>({name})</small></figcaption></figure>"
        for name, text in FIGURE_CAPTIONS.items()
        if (run_dir / name).exists()
    )
    video = '<video src="video.mp4" controls width="640"></video>' if (run_dir / "video.mp4").exists() else ""
    if (run_dir / "view3d.html").exists():  # plotly, self-contained (the `report` extra)
        figs = (
            '<h3>Interactive 3-D view</h3><iframe src="view3d.html" title="interactive 3-D view" '
            'style="width:100%;height:640px;border:0"></iframe>' + figs
        )
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>payloadstl run: {html.escape(summary.scenario)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1200px; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: left; }}
.verdict {{ color: {color}; font-weight: bold; }} img {{ max-width: 100%; }} figure {{ margin: 1em 0; }}
pre {{ background: #f6f8fa; padding: 1em; overflow-x: auto; }}
</style></head><body>
<h1>{html.escape(summary.scenario)}</h1>
<p>{html.escape(summary.description)}</p>
<p class="verdict">{verdict}: robustness {_fmt(summary.robustness)} m
(payloadstl.stl on the flown trace)</p>
<h2>Specification</h2><pre>{html.escape(summary.spec)}</pre>
<table><tr><th></th><th>robustness</th><th>conjunct</th></tr>{rows}</table>
<h2>What was flown</h2><table>{prov_rows}</table>
{_sil_section(run_dir)}<h2>Controller</h2><table>{stat_rows}</table>
<h2>Barrier terms</h2>
<table><tr><th>kind</th><th>literal</th><th>active [s]</th><th>how</th></tr>{term_rows}</table>
<h2>Figures</h2>{figs}{video}
<p><small>payloadstl {html.escape(summary.version)}; seed {summary.seed}</small></p>
</body></html>
"""
    path = run_dir / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
