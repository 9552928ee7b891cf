"""Figures of a run, like the paper's: trajectory with Gamma envelopes, b(x, t), 3-D path."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.barriers.temporal import temporal_from_dict
from payloadstl.errors import BackendUnavailable
from payloadstl.report.scene import scene_of_terms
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


#: path3d.png: a flight less tall than this share of its width is drawn with its z stretched.
FLAT_SHARE = 0.35


def box_edges(
    box: tuple[Any, Any] | None, extent: float
) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The 12 edges (segments, m) of a safe box worth drawing beside a flight ``extent`` m wide:
    none when the box is unbounded or more than twice as wide (it would shrink the flight to a dot)."""
    if box is None:
        return []
    lo, hi = np.array(box[0], dtype=float), np.array(box[1], dtype=float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or float(np.max(hi - lo)) > 2.0 * extent:
        return []
    out = []
    for i in range(3):  # along axis i at each corner of the other two
        j, k = [x for x in range(3) if x != i]
        for cj in (lo[j], hi[j]):
            for ck in (lo[k], hi[k]):
                p, q = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
                p[j] = q[j] = float(cj)
                p[k] = q[k] = float(ck)
                p[i], q[i] = float(lo[i]), float(hi[i])
                out.append(((p[0], p[1], p[2]), (q[0], q[1], q[2])))
    return out


def _fmt_m(v: float) -> str:
    """A length for a title: 3 significant digits, infinities as inf."""
    return f"{v:.3g}" if np.isfinite(v) else ("inf" if v > 0 else "-inf")


def plot_run(run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> list[str]:
    """Write trajectory.png, barrier.png, path3d.png into ``run_dir``; returns the file names."""
    plt = _pyplot()
    names = [_trajectory(plt, run_dir, trace, summary), _barrier(plt, run_dir, trace, summary),
             _path3d(plt, run_dir, trace, summary)]  # fmt: skip
    return names


def _trajectory(plt: Any, run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> str:
    """x, y, z against t: the Gamma envelopes (grey), each stop's tolerance while its term holds
    it (green band, from the synthesis' t*, a little before the spec's window), disturbance
    events (red)."""
    t = trace["t"]
    terms = list(summary.barrier_terms)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
    env = envelopes(terms, t)
    for axis, (ax, col) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        lo_v, hi_v = float(np.nanmin(trace[col])), float(np.nanmax(trace[col]))
        for w in summary.waypoints:
            lo_v, hi_v = min(lo_v, w.center[axis] - w.radius), max(hi_v, w.center[axis] + w.radius)
        pad = 0.15 * (hi_v - lo_v) + 0.3
        for a, ts, lo, hi, _ in env:
            if a == axis:
                ax.fill_between(ts, np.maximum(lo, lo_v - pad), np.minimum(hi, hi_v + pad), color="0.6",
                                alpha=0.3, lw=0)  # fmt: skip
        for w in summary.waypoints:
            c, r = w.center[axis], w.radius
            ax.fill_between([w.t_from, w.t_to], [c - r] * 2, [c + r] * 2, color="tab:green", alpha=0.25, lw=0)
            ax.plot([w.t_from, w.t_to], [c] * 2, color="tab:green", lw=0.8, ls="--")
            ax.axvline(w.t_from, color="tab:green", lw=0.6, ls=":")
        for ev in summary.events:
            ax.axvline(ev["t"], color="tab:red", lw=0.9, ls="-.")
        ax.plot(t, trace[col], color="tab:blue", lw=1.4, label=f"{col} (truth)")
        if f"{col}_est" in trace:
            ax.plot(t, trace[f"{col}_est"], color="tab:orange", lw=0.8, ls=":", label=f"{col} (estimate)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{col} [m]")
        ax.grid(alpha=0.3)
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(lo_v - pad, hi_v + pad)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [Line2D([], [], color="tab:blue", lw=1.4, label="payload")]
    if any(f"{c}_est" in trace for c in "xyz"):
        handles.append(Line2D([], [], color="tab:orange", lw=0.8, ls=":", label="estimate"))
    if env:
        handles.append(Patch(color="0.6", alpha=0.3, label="barrier envelope (centre +- Gamma)"))
    if summary.waypoints:
        handles.append(
            Patch(color="tab:green", alpha=0.25, label="stop +- tolerance while its term holds it")
        )
        handles.append(
            Line2D([], [], color="tab:green", lw=0.6, ls=":", label="held from (the synthesis' t*)")
        )
    for ev in summary.events:
        handles.append(
            Line2D([], [], color="tab:red", lw=0.9, ls="-.", label=f"t = {ev['t']:g} s: {ev['what']}")
        )
    labels = [h.get_label() for h in handles]
    if env and summary.waypoints:  # the darker band: both drawn one over the other
        both = (Patch(color="0.6", alpha=0.3), Patch(color="tab:green", alpha=0.25))
        at = labels.index("stop +- tolerance while its term holds it") + 1
        handles.insert(at, both)
        labels.insert(at, "envelope and tolerance overlapping")
    axes[0].legend(handles, labels, loc="best", fontsize=7)
    fig.suptitle(f"{summary.scenario}: payload position against the mission", fontsize=10)
    fig.tight_layout()
    fig.savefig(run_dir / "trajectory.png")
    plt.close(fig)
    return "trajectory.png"


def _barrier(plt: Any, run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> str:
    """b(x(t), t) over the flight (paper Fig. 4), infeasible steps marked."""
    t = trace["t"]
    fig, ax = plt.subplots(figsize=(7, 3.4), dpi=110)
    active = trace["b_active"] > 0 if "b_active" in trace else np.isfinite(trace["b"])
    b = np.where(active, trace["b"], np.nan)  # no line where no term is active
    ax.plot(t, b, lw=1.2, color="tab:purple", label="b(x, t)")
    ax.axhline(0.0, color="k", lw=0.6)
    infeasible = trace["slack"] > 1e-6
    if infeasible.any():
        ax.plot(t[infeasible], b[infeasible], "rx", ms=3, label="slack used (infeasible step)")
    for ev in summary.events:
        ax.axvline(ev["t"], color="tab:red", lw=0.9, ls="-.", label=f"{ev['what']}")
    finite = b[np.isfinite(b)]
    if finite.size:
        top = np.percentile(finite, 99)
        ax.set_ylim(
            min(-0.2, float(finite.min()) - 0.1), max(1.0, min(float(finite.max()), 3 * top + 0.1)) * 1.05
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("b(x, t) [m]")
    min_b = "none active" if summary.min_b is None else f"{summary.min_b:.3f} m"
    ax.set_title(f"time-varying barrier; min b = {min_b}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "barrier.png")
    plt.close(fig)
    return "barrier.png"


def _safe_box_3d(ax: Any, box: Any, ends: list[np.ndarray], handles: list[Any]) -> str:
    """The safe box's edges (those within reach of the view) into ``ax``, ``ends`` widened to
    it and its legend entry; returns the title's part that states the bounds the spec sets."""
    from matplotlib.lines import Line2D

    if not box:
        return ""
    title = ""
    lo, hi = np.array(box[0], dtype=float), np.array(box[1], dtype=float)
    edges = box_edges(box, float(np.max(ends[1] - ends[0])) + 1.0)
    for p, q in edges:
        ax.plot(*zip(p, q, strict=True), color="0.4", lw=0.6, ls=":")
    if edges:
        ends[0], ends[1] = np.minimum(ends[0], lo), np.maximum(ends[1], hi)
        handles.append(Line2D([], [], color="0.4", lw=0.6, ls=":", label="safe box"))
    bounds = []
    for name, a, b in zip("xyz", lo, hi, strict=True):  # only the bounds the spec sets
        if np.isfinite(a) and np.isfinite(b):
            bounds.append(f"{name} in [{_fmt_m(a)}, {_fmt_m(b)}]")
        elif np.isfinite(a):
            bounds.append(f"{name} >= {_fmt_m(a)}")
        elif np.isfinite(b):
            bounds.append(f"{name} <= {_fmt_m(b)}")
    if bounds:
        far = "" if edges or len(bounds) < 3 else " (beyond the view)"
        title += "; safe region " + ", ".join(bounds) + " m" + far
    return title


def _equal_metres(ax: Any, ends: list[np.ndarray]) -> str:
    """Equal metres: one cube around everything drawn; a flat flight (its height less than
    FLAT_SHARE of its width) keeps equal metres in x and y and its z stretched, said in the
    returned title part."""
    mid, span = 0.5 * (ends[0] + ends[1]), ends[1] - ends[0]
    half = 0.5 * float(np.max(span)) * 1.05 + 0.25
    half_z = 0.5 * float(span[2]) * 1.05 + 0.25
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    if half_z < FLAT_SHARE * half:
        ax.set_zlim(mid[2] - half_z, mid[2] + half_z)
        ax.set_box_aspect((1.0, 1.0, FLAT_SHARE))
        return f" (z stretched x{FLAT_SHARE * half / half_z:.1f})"
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    return ""


def _path3d(plt: Any, run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> str:
    """The 3-D path with equal metres on every axis: stops (tolerance spheres), obstacles,
    the planned tube centres and the safe box, each in the legend when present."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    fig = plt.figure(figsize=(7.2, 6.0), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.plot(trace["x"], trace["y"], trace["z"], color="tab:blue", lw=1.4)
    handles = [Line2D([], [], color="tab:blue", lw=1.4, label="payload path")]
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    ends = [np.array([np.nanmin(trace[c]) for c in "xyz"]), np.array([np.nanmax(trace[c]) for c in "xyz"])]

    def sphere(c: Any, r: float, color: str) -> None:
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                          c[2] + r * np.cos(v), color=color, lw=0.3, alpha=0.6)  # fmt: skip
        ends[0], ends[1] = np.minimum(ends[0], np.array(c) - r), np.maximum(ends[1], np.array(c) + r)

    for w in summary.waypoints:
        sphere(w.center, w.radius, "tab:green")
        ax.scatter(*w.center, color="tab:green", s=12)
    if summary.waypoints:
        handles.append(Line2D([], [], color="tab:green", marker="o", lw=0.5, label="stop (tolerance sphere)"))
    scene = scene_of_terms(summary.barrier_terms)
    for ob in scene.obstacles:  # outside-ball terms the payload must avoid
        sphere(ob.center, ob.radius, "tab:red")
    if scene.obstacles:
        handles.append(Line2D([], [], color="tab:red", lw=0.5, label=f"obstacle ({len(scene.obstacles)})"))
    for b_lo, b_hi in summary.box_obstacles:  # box obstacles: their edges
        for p, q in box_edges((b_lo, b_hi), math.inf):
            ax.plot(*zip(p, q, strict=True), color="tab:red", lw=0.8)
        ends[0], ends[1] = np.minimum(ends[0], np.array(b_lo)), np.maximum(ends[1], np.array(b_hi))
    if summary.box_obstacles:
        label = f"box obstacle ({len(summary.box_obstacles)})"
        handles.append(Line2D([], [], color="tab:red", lw=0.8, label=label))
    for b_lo, b_hi in summary.corridor_boxes:  # the boxes of a corridor: their edges
        for p, q in box_edges((b_lo, b_hi), math.inf):
            ax.plot(*zip(p, q, strict=True), color="tab:olive", lw=0.6, alpha=0.8)
        ends[0], ends[1] = np.minimum(ends[0], np.array(b_lo)), np.maximum(ends[1], np.array(b_hi))
    if summary.corridor_boxes:
        label = f"corridor ({len(summary.corridor_boxes)} boxes)"
        handles.append(Line2D([], [], color="tab:olive", lw=0.6, label=label))
    for tube in scene.tubes:  # the planned paths of the tubes
        ax.plot(tube.x, tube.y, tube.z, color="tab:orange", lw=1.0, ls="--")
    if scene.tubes:
        handles.append(Line2D([], [], color="tab:orange", lw=1.0, ls="--", label="planned tube centre"))
    title = f"{summary.scenario}: path" + _safe_box_3d(ax, summary.safe_box, ends, handles)
    ax.scatter(trace["x"][0], trace["y"][0], trace["z"][0], color="k", s=15)
    handles.append(Line2D([], [], color="k", marker="o", lw=0, label="start"))
    title += _equal_metres(ax, ends)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(run_dir / "path3d.png")
    plt.close(fig)
    return "path3d.png"


def _closes_at(t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float | None:
    """The first time (s) an interval excludes 0 for good (its verdict certain), or None."""
    certain = (lo > 0.0) | (hi < 0.0)
    if not certain.any() or not certain[-1]:
        return None
    open_at = np.flatnonzero(~certain)
    k = int(open_at[-1]) + 1 if open_at.size else 0
    return float(t[min(k, t.size - 1)])


def _interval_panel(ax: Any, t: np.ndarray, lo: np.ndarray, hi: np.ndarray, final: float, label: str) -> None:
    """One [lo, hi] band, its y-range around the final value (an infinite or far bound is drawn
    at the panel's edge, with an arrow-like marker), the moment it closes marked."""
    ends = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    centre = final if math.isfinite(final) else (float(np.median(ends)) if ends.size else 0.0)
    half = max(1.0, 0.6 * abs(centre))
    bottom, top = min(centre - half, -0.2), max(centre + half, 0.2)
    clo, chi = np.clip(lo, bottom, top), np.clip(hi, bottom, top)
    ax.fill_between(t, clo, chi, color="tab:blue", alpha=0.25, lw=0)
    ax.plot(t, clo, color="tab:blue", lw=0.8)
    ax.plot(t, chi, color="tab:blue", lw=0.8)
    clipped = (lo < bottom) | (hi > top)
    if clipped.any():  # where a bound is beyond the view: a grey strip at that edge
        strip = 0.04 * (top - bottom)
        ax.fill_between(t, top - strip, top, where=hi > top, color="0.6", lw=0, alpha=0.6)
        ax.fill_between(t, bottom, bottom + strip, where=lo < bottom, color="0.6", lw=0, alpha=0.6)
    ax.axhline(0.0, color="k", lw=0.6)
    if math.isfinite(final):
        ax.axhline(final, color="tab:green" if final > 0 else "tab:red", lw=0.8, ls="--")
    closes = _closes_at(t, lo, hi)
    if closes is not None:
        ax.axvline(closes, color="tab:purple", lw=0.9, ls=":")
    shown = f"{final:+.3f} m" if math.isfinite(final) else ("+inf" if final > 0 else "-inf")
    when = f", certain at t = {closes:g} s" if closes is not None else ""
    ax.set_title(f"{label}  (final {shown}{when})", fontsize=7, loc="left")
    ax.set_ylim(bottom, top)
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


#: conjunct panels drawn in monitor.png (beyond, the note says how many are left out)
MAX_PANELS = 6


def plot_monitor(run_dir: Path, online: Any, summary: RunSummary) -> str:
    """monitor.png: the online monitor's robustness interval [lo, hi] after each sample, for
    the spec and for each top-level conjunct (a panel each, its own y-range around its final
    value; a bound beyond the view drawn as a grey strip at the edge), and when each became
    certain."""
    plt = _pyplot()
    t = np.asarray(online.t, dtype=float)
    conj = list(getattr(online, "conjuncts", ()))[:MAX_PANELS]
    finals = {c.spec: c.robustness for c in summary.conjuncts}
    n = 1 + len(conj)
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.6 + 1.35 * n), dpi=110, sharex=True, squeeze=False)
    _interval_panel(axes[0][0], t, np.asarray(online.lo, dtype=float), np.asarray(online.hi, dtype=float),
                    float(summary.robustness), "the spec")  # fmt: skip
    for k, (text, lo, hi) in enumerate(conj, start=1):
        label = text if len(text) <= 70 else text[:67] + "..."
        final = float(finals.get(text, float(np.asarray(lo)[-1])))
        _interval_panel(axes[k][0], t, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), final, label)
    axes[-1][0].set_xlabel("t [s]")
    fig.supylabel("robustness [m]", fontsize=8)
    more = len(getattr(online, "conjuncts", ())) - len(conj)
    note = f"; {more} more conjunct(s) in monitor.csv" if more > 0 else ""
    fig.suptitle("online monitor: the interval the robustness can still take (band), final value (dashed), "
                 f"when certain (dotted){note}", fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(run_dir / "monitor.png")
    plt.close(fig)
    return "monitor.png"
