"""Figures and report.html of a campaign folder (results.csv, summary.json, failures/, worst/).

Figures: ``robustness.png`` (histogram, the spec's 0 marked), ``sensitivity.png``
(robustness against each varied key; a vector key against its norm), ``worst.png`` (the
kept runs' payload trajectories against the envelopes ``center +- Gamma(t)`` of the
longest one's barrier).
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.report.plots import _pyplot, envelopes
from payloadstl.scenario import key_unit

#: The campaign's figures with what each shows.
CAMPAIGN_CAPTIONS = {
    "robustness.png": "Robustness of every run: the satisfied ones (left), all that flew (right, 0 marked)",
    "sensitivity.png": "Robustness against each varied setting",
    "worst.png": "The lowest satisfied runs, flown again: their paths",
}

def _number(text: str) -> float:
    """A drawn value as a number: itself, a vector's norm, or NaN."""
    try:
        return float(text)
    except ValueError:
        pass
    try:
        value = json.loads(text)
    except ValueError:
        return math.nan
    if isinstance(value, list) and all(isinstance(v, int | float) for v in value):
        return float(np.linalg.norm(value))
    return math.nan


def _rho(rows: Sequence[dict[str, str]]) -> np.ndarray:
    out = []
    for r in rows:
        try:
            out.append(float(r["robustness"]))
        except ValueError:
            out.append(math.nan)
    return np.array(out)


def _histogram(plt: Any, out: Path, rows: Sequence[dict[str, str]], shown: np.ndarray, ok: np.ndarray) -> str:
    """robustness.png: the satisfied runs' histogram, then all runs stacked by outcome."""
    # histogram: the satisfied runs alone (their spread is what a user tunes against), then all
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.5, 3.6), dpi=110)
    from matplotlib.ticker import MaxNLocator

    seen = shown[np.isfinite(shown)]
    spread = float(np.ptp(seen)) if seen.size else 0.0
    # one value for every run (a deterministic backend, or draws that change nothing): bins
    # around it, said in the title, rather than 40 empty bins of an arbitrary unit width
    one = None if spread > 1e-9 or not seen.size else (float(seen[0]) - 0.05, float(seen[0]) + 0.05)
    if ok.any():
        left.hist(shown[ok], bins=30, range=one, color="tab:green")
    left.set_xlabel("robustness [m], satisfied runs")
    left.set_ylabel("runs")
    left.yaxis.set_major_locator(MaxNLocator(integer=True))
    same = f"; every run {float(seen[0]):+.4g} m" if one is not None else ""
    left.set_title(f"{int(ok.sum())} of {len(rows)} satisfied{same}", fontsize=9)
    if shown.size:
        counts, _, _ = right.hist(
            [shown[ok], shown[~ok]], bins=40, range=one, stacked=True, color=["tab:green", "tab:red"],
            label=["satisfied", "not satisfied"],
        )
        top = np.asarray(counts[-1], dtype=float)  # stacked: the last row is the total per bin
        nonzero = top[top > 0]
        if nonzero.size and nonzero.max() / nonzero.min() >= 20:  # log only when counts span decades
            right.set_yscale("log")
        right.yaxis.set_major_locator(MaxNLocator(integer=True))
    right.axvline(0.0, color="k", lw=0.8)
    right.set_xlabel("robustness [m], all runs (-inf at the lowest finite)")
    right.set_ylabel("runs")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "robustness.png")
    plt.close(fig)
    return "robustness.png"


def _sensitivity(
    plt: Any, out: Path, rows: Sequence[dict[str, str]], keys: Sequence[str], shown: np.ndarray,
    ok: np.ndarray,
) -> str:  # fmt: skip
    """sensitivity.png: robustness against each varied key (a vector key by its norm)."""
    # robustness against each varied key
    cols = min(3, len(keys))
    nrows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.0 * nrows), dpi=100, squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        x = np.array([_number(r.get(key, "")) for r in rows])
        ax.scatter(x[ok], shown[ok], s=10, color="tab:green")
        ax.scatter(x[~ok], shown[~ok], s=14, color="tab:red", marker="x")
        ax.axhline(0.0, color="k", lw=0.6)
        vector = any(r.get(key, "").startswith("[") for r in rows)
        unit = key_unit(key)
        label = f"|{key}|" if vector else key
        ax.set_xlabel(f"{label} [{unit}]" if unit else label, fontsize=8)
        ax.set_ylabel("robustness [m]", fontsize=8)
    for ax in list(axes.flat)[len(keys) :]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(out / "sensitivity.png")
    plt.close(fig)
    return "sensitivity.png"


def _worst(plt: Any, out: Path, kept: Sequence[Path]) -> str:
    """worst.png: the kept lowest runs' x, y, z against the envelopes of their barrier terms."""
    from payloadstl.report.output import load_run

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), dpi=110)
    runs = [(folder, *load_run(folder)) for folder in kept]
    # the envelopes over the longest trace (a run that stopped early would cut them)
    _, longest, ref = max(runs, key=lambda r: float(r[1]["t"][-1]) if len(r[1]["t"]) else 0.0)
    # scaled to the flown paths: a far-off envelope (a funnel's start) is cut at their extent
    span = []
    for col in ("x", "y", "z"):
        lo_v = min(float(np.nanmin(tr[col])) for _, tr, _ in runs)
        hi_v = max(float(np.nanmax(tr[col])) for _, tr, _ in runs)
        pad = 0.15 * (hi_v - lo_v) + 0.5
        span.append((lo_v - pad, hi_v + pad))
    for a, ts, lo, hi, _ in envelopes(list(ref.barrier_terms), longest["t"]):
        lo_c, hi_c = np.maximum(lo, span[a][0]), np.minimum(hi, span[a][1])
        axes[a].fill_between(ts, lo_c, hi_c, color="tab:green", alpha=0.15, lw=0)
    for folder, trace, summary in runs:
        for axis, col in enumerate(("x", "y", "z")):
            axes[axis].plot(
                trace["t"], trace[col], lw=0.9, label=f"{folder.name} ({summary.robustness:+.3f} m)"
            )
    for axis, col in enumerate(("x", "y", "z")):
        axes[axis].set_xlabel("t [s]")
        axes[axis].set_ylabel(f"{col} [m]")
        axes[axis].set_ylim(*span[axis])
    axes[0].legend(fontsize=7)
    fig.suptitle("lowest-robustness runs against the envelopes center +- Gamma(t)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "worst.png")
    plt.close(fig)
    return "worst.png"


def plot_campaign(
    out: Path, rows: Sequence[dict[str, str]], keys: Sequence[str], kept: Sequence[Path]
) -> list[str]:
    """Write the campaign figures into ``out``; returns their file names."""
    plt = _pyplot()
    names = []
    rho = _rho(rows)
    ok = np.array([r["satisfied"] == "True" for r in rows])
    finite = np.isfinite(rho)
    floor = float(np.nanmin(rho[finite])) if finite.any() else 0.0
    shown = np.where(np.isfinite(rho), rho, floor)  # -inf drawn at the lowest finite value
    names.append(_histogram(plt, out, rows, shown, ok))
    if keys:
        names.append(_sensitivity(plt, out, rows, keys, shown, ok))
    if kept:
        names.append(_worst(plt, out, kept))
    return names


def write_campaign_report(out: Path, summary: dict[str, Any], replays: Sequence[tuple[int, str, str, str]],
                          figures: Sequence[str]) -> Path:  # fmt: skip
    """report.html: the summary, the lowest runs with their replay commands, the figures.

    ``replays``: (seed, robustness, status, command) of the lowest runs.
    """
    e = html.escape
    rate = summary.get("rate", 0.0)
    lo, hi = summary.get("wilson_95", (0.0, 1.0))

    def num(v: Any) -> str:
        try:
            x = float(v)
        except (TypeError, ValueError):
            return e(str(v))
        return f"{x:+.3f}" if math.isfinite(x) else e(str(v))

    rows = "".join(
        f"<tr><td>{seed}</td><td>{num(rho)}</td><td>{e(status)}</td><td><code>{e(cmd)}</code></td></tr>"
        for seed, rho, status, cmd in replays
    )
    quant = ", ".join(f"{k} {num(v)}" for k, v in summary.get("robustness_quantiles", {}).items()) or "none"
    name = e(str(summary.get("scenario", "")))
    head = "<tr><th>seed</th><th>robustness [m]</th><th>status</th><th>replay</th></tr>"
    images = "".join(
        f'<h2>{e(CAMPAIGN_CAPTIONS.get(f, f))}</h2><img src="{e(f)}" alt="{e(CAMPAIGN_CAPTIONS.get(f, f))}" '
        f'style="max-width:100%"><p><small>{e(f)}</small></p>'
        for f in figures
    )
    failures = ", ".join(f"{e(k)}: {v}" for k, v in summary.get("failures_by_status", {}).items()) or "none"
    errors = summary.get("errors", [])
    error_rows = "".join(f"<tr><td>{x['seed']}</td><td>{e(str(x['message']))}</td></tr>" for x in errors)
    error_html = (
        f"<h2>Runs that could not fly ({len(errors)}, not counted)</h2>"
        f"<table><tr><th>seed</th><th>message</th></tr>{error_rows}</table>"
        if errors
        else ""
    )
    m = summary.get("manifest") or {}
    prov = [
        ("scenario", m.get("scenario", summary.get("scenario", ""))),
        ("drawn (--vary)", "; ".join(m.get("vary", [])) or "none"),
        ("fixed (--set)", "; ".join(m.get("sets", [])) or "none"),
        ("first seed", m.get("seed_start", "")),
        ("backend", m.get("backend", "")),
        ("payloadstl", m.get("version", "")),
    ]
    prov_rows = "".join(f"<tr><th>{e(k)}</th><td>{e(str(v))}</td></tr>" for k, v in prov)
    body = f"""<!doctype html><html><head><meta charset="utf-8"><title>campaign {name}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}td,th{{padding:2px 8px;text-align:left}}
code{{font-size:85%}}</style></head><body>
<h1>Campaign: {name}</h1>
<p><b>{summary.get("satisfied", 0)} of {summary.get("runs", 0)} satisfied</b> ({100 * rate:.1f} %, Wilson 95 %
[{100 * lo:.1f} %, {100 * hi:.1f} %]); failures by status: {failures}.</p>
<p>Robustness quantiles [m]: {quant}. Wall time {summary.get("wall_s", 0):.0f} s this call,
{summary.get("mean_run_wall_s", 0):.1f} s per run.</p>
<h2>What was flown (manifest.json)</h2><table>{prov_rows}</table>
{error_html}
<h2>Lowest runs</h2><table>{head}{rows}</table>
{images}
</body></html>
"""
    path = out / "report.html"
    path.write_text(body, encoding="utf-8")
    return path
