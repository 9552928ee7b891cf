"""Write and read run folders (atomically: a temporary folder renamed into place)."""

from __future__ import annotations

import html
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl import __version__
from payloadstl.barriers.synthesis import TermPlan
from payloadstl.barriers.temporal import Constant, Exponential, Linear, SmoothStep, TemporalFunction
from payloadstl.barriers.terms import BallTerm, HalfSpaceTerm
from payloadstl.errors import PayloadSTLError
from payloadstl.sim.run import RunResult
from payloadstl.stl import Trace, check
from payloadstl.stl.check import json_float


def _gamma_dict(g: TemporalFunction) -> dict[str, Any]:
    if isinstance(g, Constant):
        return {"kind": "constant", "value": g.value}
    if isinstance(g, Linear):
        return {"kind": "linear", "offset": g.offset, "slope": g.slope}
    if isinstance(g, Exponential):
        return {"kind": "exponential", "amplitude": g.amplitude, "rate": g.rate, "offset": g.offset}
    if isinstance(g, SmoothStep):
        return {"kind": "smoothstep", "start": g.start, "end": g.end, "t0": g.t0, "t1": g.t1}
    raise TypeError(type(g).__name__)


def _terms(result: RunResult) -> list[dict[str, Any]]:
    out = []
    for term in result.barrier.terms:
        end = term.t_off if math.isfinite(term.t_off) else result.scenario.duration
        entry: dict[str, Any] = {"label": term.label, "t_on": term.t_on, "t_end": end}
        if isinstance(term, BallTerm):
            entry.update(kind="ball", center=list(term.center), gamma=_gamma_dict(term.gamma), eps=term.eps)
        elif isinstance(term, HalfSpaceTerm):
            entry.update(kind="half", normal=list(term.normal), gamma=_gamma_dict(term.gamma))
        else:
            entry.update(kind="outside")
        out.append(entry)
    return out


def _waypoints(plans: tuple[TermPlan, ...]) -> list[dict[str, Any]]:
    return [
        {
            "center": list(p.literal.center),
            "radius": p.literal.radius,
            "t_from": p.t_star,
            "t_to": p.t_end,
            "spec": p.literal.text,
            "needed_accel": p.needed_accel,
        }
        for p in plans
        if p.literal.kind == "ball"
    ]


def _safe_box(plans: tuple[TermPlan, ...]) -> list[list[float]] | None:
    lo, hi = [-math.inf] * 3, [math.inf] * 3
    found = False
    for p in plans:
        lit = p.literal
        if lit.kind != "half":
            continue
        n = np.asarray(lit.normal)
        axis = int(np.argmax(np.abs(n)))
        if abs(abs(n[axis]) - 1.0) > 1e-12:
            continue
        found = True
        if n[axis] > 0:
            hi[axis] = min(hi[axis], lit.offset)
        else:
            lo[axis] = max(lo[axis], -lit.offset)
    return [lo, hi] if found else None


def summarise(result: RunResult) -> dict[str, Any]:
    """The summary.json content: robustness (by payloadstl.stl on the trace), QP stats, timing."""
    sc = result.scenario
    tr = result.trace
    checked = check(sc.spec, Trace(dict(tr)))
    slack = tr["slack"]
    finite_b = tr["b"][np.isfinite(tr["b"])]
    sim_time = float(tr["t"][-1] - tr["t"][0]) if tr["t"].size > 1 else 0.0
    solve = tr["solve_us"]
    return {
        "scenario": sc.name,
        "description": sc.description,
        "backend": result.backend,
        "seed": sc.seed,
        "version": __version__,
        "completed": result.completed,
        "message": result.message,
        "spec": sc.spec_text.strip(),
        "robustness": json_float(checked.robustness),
        "satisfied": checked.satisfied,
        "conjuncts": [
            {"spec": c.spec, "robustness": json_float(c.robustness), "satisfied": c.satisfied}
            for c in checked.conjuncts
        ],
        "min_b": json_float(float(finite_b.min())) if finite_b.size else None,
        "control_steps": int(tr["t"].size),
        "infeasible_steps": int(np.sum(slack > 1e-6)),
        "solver_failures": int(np.sum(tr["qp_status"] < 0)),
        "max_slack": json_float(float(np.nanmax(slack))) if slack.size else 0.0,
        "qp_solve_us_p50": float(np.percentile(solve, 50)),
        "qp_solve_us_p99": float(np.percentile(solve, 99)),
        "control_step_us_p50": float(np.percentile(tr["step_us"], 50)),
        "control_step_us_p99": float(np.percentile(tr["step_us"], 99)),
        "accel_limit": result.accel_limit,
        "max_accel_cmd": float(np.max(np.abs(np.column_stack([tr["ax_cmd"], tr["ay_cmd"], tr["az_cmd"]])))),
        "simulated_s": sim_time,
        "wall_s": result.wall_s,
        "real_time_factor": sim_time / result.wall_s if result.wall_s > 0 else None,
        "controller": {
            "rate_hz": sc.rate_hz,
            "alpha": sc.hocbf.alpha,
            "k1": sc.hocbf.k1,
            "k2": sc.hocbf.k2,
            "margin": sc.hocbf.margin,
            "nominal": sc.nominal.kind,
            "allocation": sc.allocation,
            "mixed_terms": sc.hocbf.mixed_terms,
            "gamma": sc.gamma_mode,
        },
        "barrier_terms": _terms(result),
        "waypoints": _waypoints(result.plans),
        "safe_box": _safe_box(result.plans),
    }


def write_run(
    result: RunResult, out_dir: str | Path, figures: bool = True, video: Path | None = None
) -> Path:
    """Write the run folder atomically; returns its path.

    The folder is built under a temporary name beside ``out_dir`` and renamed into place,
    so a crash never leaves half a run; an existing ``out_dir`` is replaced.
    """
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a run folder is not
    try:
        Trace(dict(result.trace)).to_csv(tmp / "trace.csv")
        summary = summarise(result)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        if figures:
            from payloadstl.report.plots import plot_run

            plot_run(tmp, result.trace, summary)
        if video is not None and Path(video).is_file():
            os.replace(video, tmp / "video.mp4")
        write_report(tmp, summary)
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def load_run(run_dir: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(trace columns, summary) of a run folder."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise PayloadSTLError(f"{run_dir} is not a run folder (no summary.json)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise PayloadSTLError(f"{summary_path}: not valid JSON ({exc})") from None
    trace = Trace.from_csv(run_dir / "trace.csv")
    return {k: np.asarray(v) for k, v in trace.items()}, summary


def rebuild_report(run_dir: str | Path, figures: bool = True) -> Path:
    """Re-make the figures and report.html of an existing run folder."""
    run_dir = Path(run_dir)
    trace, summary = load_run(run_dir)
    if figures:
        from payloadstl.report.plots import plot_run

        plot_run(run_dir, trace, summary)
    return write_report(run_dir, summary)


def _fmt(v: Any) -> str:
    if v is None:
        return "inf"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def write_report(run_dir: Path, summary: dict[str, Any]) -> Path:
    """report.html: verdict, robustness per conjunct, QP statistics and the figures."""
    verdict = "SATISFIED" if summary["satisfied"] else "VIOLATED"
    color = "#1a7f37" if summary["satisfied"] else "#cf222e"
    rows = "".join(
        f"<tr><td>{'ok' if c['satisfied'] else 'NO'}</td><td>{_fmt(c['robustness'])}</td>"
        f"<td><code>{html.escape(c['spec'])}</code></td></tr>"
        for c in summary["conjuncts"]
    )
    stats = [
        ("backend", summary["backend"]),
        ("completed", f"{summary['completed']} ({summary['message']})"),
        ("min b", summary["min_b"]),
        ("infeasible steps (slack used)", f"{summary['infeasible_steps']} of {summary['control_steps']}"),
        ("solver failures", summary["solver_failures"]),
        ("max slack [m/s^2]", summary["max_slack"]),
        ("QP solve p50 / p99 [us]", f"{summary['qp_solve_us_p50']:.1f} / {summary['qp_solve_us_p99']:.1f}"),
        (
            "control step p50 / p99 [us]",
            f"{summary['control_step_us_p50']:.1f} / {summary['control_step_us_p99']:.1f}",
        ),
        ("acceleration box [m/s^2]", summary["accel_limit"]),
        ("wall time [s]", summary["wall_s"]),
        ("real-time factor", summary["real_time_factor"]),
        ("controller", ", ".join(f"{k}={v}" for k, v in summary["controller"].items())),
    ]
    stat_rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in stats)
    figs = "".join(
        f'<figure><img src="{name}" alt="{name}"><figcaption>{name}</figcaption></figure>'
        for name in ("trajectory.png", "barrier.png", "path3d.png")
        if (run_dir / name).exists()
    )
    video = '<video src="video.mp4" controls width="640"></video>' if (run_dir / "video.mp4").exists() else ""
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>payloadstl run: {html.escape(summary["scenario"])}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1200px; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: left; }}
.verdict {{ color: {color}; font-weight: bold; }} img {{ max-width: 100%; }} figure {{ margin: 1em 0; }}
pre {{ background: #f6f8fa; padding: 1em; overflow-x: auto; }}
</style></head><body>
<h1>{html.escape(summary["scenario"])}</h1>
<p>{html.escape(summary.get("description", ""))}</p>
<p class="verdict">{verdict}: robustness {_fmt(summary["robustness"])} m
(payloadstl.stl on the flown trace)</p>
<h2>Specification</h2><pre>{html.escape(summary["spec"])}</pre>
<table><tr><th></th><th>robustness</th><th>conjunct</th></tr>{rows}</table>
<h2>Controller</h2><table>{stat_rows}</table>
<h2>Figures</h2>{figs}{video}
<p><small>payloadstl {html.escape(summary["version"])}; seed {summary["seed"]}</small></p>
</body></html>
"""
    path = run_dir / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
