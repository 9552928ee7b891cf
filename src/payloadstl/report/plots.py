"""Figures of a run, like the paper's: trajectory with Gamma envelopes, b(x, t), 3-D path."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.barriers.temporal import temporal_from_dict
from payloadstl.errors import BackendUnavailable
from payloadstl.report.summary import RunSummary


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise BackendUnavailable(
            "figures need matplotlib: pip install matplotlib (or run with --no-figures)"
        ) from None
    return plt


def envelopes(
    terms: list[dict[str, Any]], t: np.ndarray
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, str]]:
    """Per ball or tube term and axis: (axis, times, lower, upper, label) of ``center +- Gamma(t)``
    (a tube's moving centre and radius from its samples, then the stop it holds)."""
    out = []
    for term in terms:
        if term.get("kind") == "tube":
            out += _tube_envelopes(term, t)
            continue
        if term.get("kind") != "ball":
            continue
        gamma = temporal_from_dict(term["gamma"])
        t_on, t_off = term["t_on"], min(term["t_end"], float(t[-1]))
        sel = (t >= t_on) & (t <= t_off)
        if not sel.any():
            continue
        ts = t[sel]
        g = np.array([gamma.eval(float(x))[0] for x in ts])
        for axis in range(3):
            c = term["center"][axis]
            out.append((axis, ts, c - g, c + g, term["label"]))
    return out


def _tube_envelopes(
    term: dict[str, Any], t: np.ndarray
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, str]]:
    smp = term["samples"]
    t_on, t_end = term["t_on"], min(term["t_end"], float(t[-1]))
    ts = t[(t >= t_on) & (t <= t_end)]
    if ts.size == 0:
        return []
    st = np.asarray(smp["t"], dtype=float)
    g = np.interp(ts, st, np.asarray(smp["gamma"], dtype=float))
    out = []
    for axis, name in enumerate("xyz"):
        c = np.interp(ts, st, np.asarray(smp[name], dtype=float))  # before and after: the ends
        out.append((axis, ts, c - g, c + g, term["label"]))
    return out


def plot_run(run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> list[str]:
    """Write trajectory.png, barrier.png, path3d.png into ``run_dir``; returns the file names."""
    plt = _pyplot()
    t = trace["t"]
    terms = list(summary.barrier_terms)
    names = []
    # trajectory with envelopes (paper Fig. 3)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), dpi=110)
    env = envelopes(terms, t)
    for axis, (ax, col) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        for a, ts, lo, hi, _ in env:
            if a == axis:
                span = hi - lo
                ax.fill_between(
                    ts,
                    np.maximum(lo, trace[col].min() - 0.3 * (span.min() + 5)),
                    np.minimum(hi, trace[col].max() + 0.3 * (span.min() + 5)),
                    color="0.6",
                    alpha=0.35,
                    lw=0,
                )
        for w in summary.waypoints:
            ax.plot([w.t_from, w.t_to], [w.center[axis]] * 2, color="tab:green", lw=1, ls="--")
        ax.plot(t, trace[col], color="tab:blue", lw=1.4, label=f"{col} (truth)")
        if f"{col}_est" in trace:
            ax.plot(t, trace[f"{col}_est"], color="tab:orange", lw=0.8, ls=":", label=f"{col} (estimate)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{col} [m]")
        ax.grid(alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(
        f"{summary.scenario}: payload position; grey = Gamma envelopes (centre +- Gamma(t))", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(run_dir / "trajectory.png")
    plt.close(fig)
    names.append("trajectory.png")
    # barrier (paper Fig. 4)
    fig, ax = plt.subplots(figsize=(7, 3.4), dpi=110)
    active = trace["b_active"] > 0 if "b_active" in trace else np.isfinite(trace["b"])
    b = np.where(active, trace["b"], np.nan)  # no line where no term is active
    ax.plot(t, b, lw=1.2, color="tab:purple", label="b(x, t)")
    ax.axhline(0.0, color="k", lw=0.6)
    infeasible = trace["slack"] > 1e-6
    if infeasible.any():
        ax.plot(t[infeasible], b[infeasible], "rx", ms=3, label="slack used (infeasible step)")
    finite = b[np.isfinite(b)]
    if finite.size:
        top = np.percentile(finite, 99)
        ax.set_ylim(
            min(-0.2, float(finite.min()) - 0.1), max(1.0, min(float(finite.max()), 3 * top + 0.1)) * 1.05
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("b(x, t)")
    min_b = "none active" if summary.min_b is None else f"{summary.min_b:.3f}"
    ax.set_title(f"time-varying barrier; min b = {min_b}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "barrier.png")
    plt.close(fig)
    names.append("barrier.png")
    # 3-D path
    fig = plt.figure(figsize=(6.5, 5.2), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.plot(trace["x"], trace["y"], trace["z"], color="tab:blue", lw=1.4, label="payload path")
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    ends = [np.array([trace[c].min() for c in "xyz"]), np.array([trace[c].max() for c in "xyz"])]

    def sphere(c: Any, r: float, color: str) -> None:
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                          c[2] + r * np.cos(v), color=color, lw=0.3, alpha=0.6)  # fmt: skip
        ends[0], ends[1] = np.minimum(ends[0], np.array(c) - r), np.maximum(ends[1], np.array(c) + r)

    for w in summary.waypoints:
        sphere(w.center, w.radius, "tab:green")
        ax.scatter(*w.center, color="tab:green", s=12)
    for term in summary.barrier_terms:  # obstacles (outside-ball terms) the payload must avoid
        if term.get("kind") == "outside":
            sphere(term["center"], term["radius"], "tab:red")
    tubes = [term for term in summary.barrier_terms if term.get("kind") == "tube"]
    for k, term in enumerate(tubes):  # the planned paths of the tubes
        smp = term["samples"]
        ax.plot(smp["x"], smp["y"], smp["z"], color="tab:orange", lw=1.0, ls="--",
                label="planned tube centre" if k == 0 else None)  # fmt: skip
    ax.set_box_aspect(tuple(np.maximum(ends[1] - ends[0], 0.5)))  # metres look like metres
    box = summary.safe_box
    if box:
        lo, hi = np.array(box[0]), np.array(box[1])
        ax.set_title(
            f"path, waypoints (green), obstacles (red); safe box {lo.tolist()} .. {hi.tolist()} m", fontsize=9
        )
    ax.scatter(trace["x"][0], trace["y"][0], trace["z"][0], color="k", s=15, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(run_dir / "path3d.png")
    plt.close(fig)
    names.append("path3d.png")
    return names
