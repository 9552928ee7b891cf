"""An interactive 3-D view of a flight (plotly), self-contained and offline: ``view3d.html``.

The payload path (time in its hover text), each stop's tolerance sphere, the obstacles, the
planned tube centres, the safe box and the start, in equal metres (``aspectmode="data"``).
plotly.js is written into the file itself (no network needed to open it); report.html
shows it in a frame. plotly is an extra (``pip install 'payloadstl[report]'``); without it
the run folder has the static path3d.png only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.report.plots import FLAT_SHARE, box_edges
from payloadstl.report.scene import scene_of_terms
from payloadstl.report.summary import RunSummary

FILE = "view3d.html"


def available() -> bool:
    """Whether plotly is installed."""
    try:
        import plotly  # noqa: F401
    except ImportError:
        return False
    return True


def _sphere(go: Any, c: Any, r: float, color: str, name: str, legend: bool) -> Any:
    u, v = np.mgrid[0 : 2 * np.pi : 20j, 0 : np.pi : 10j]
    return go.Surface(
        x=c[0] + r * np.cos(u) * np.sin(v), y=c[1] + r * np.sin(u) * np.sin(v), z=c[2] + r * np.cos(v),
        colorscale=[[0, color], [1, color]], showscale=False, opacity=0.25, name=name, showlegend=legend,
        hoverinfo="name",
    )  # fmt: skip


def write_view3d(run_dir: Path, trace: Mapping[str, np.ndarray], summary: RunSummary) -> str | None:
    """Write ``view3d.html`` into ``run_dir``; its name, or None when plotly is not installed."""
    try:
        import plotly.graph_objects as go
    except ImportError:
        return None
    t = np.asarray(trace["t"])
    step = max(1, t.size // 3000)  # at most a few thousand points: the file stays small
    data = [
        go.Scatter3d(
            x=trace["x"][::step], y=trace["y"][::step], z=trace["z"][::step], mode="lines",
            name="payload path",
            line={"color": "#1f77b4", "width": 5},  # one colour: a colour array breaks the legend
            hovertext=[f"t = {v:.2f} s" for v in t[::step]], hoverinfo="text+x+y+z",
        ),
        go.Scatter3d(x=[trace["x"][0]], y=[trace["y"][0]], z=[trace["z"][0]], mode="markers", name="start",
                     marker={"color": "black", "size": 4}),
    ]  # fmt: skip
    for k, w in enumerate(summary.waypoints):
        data.append(_sphere(go, w.center, w.radius, "green", "stop (tolerance)", k == 0))
    scene = scene_of_terms(summary.barrier_terms)
    for k, ob in enumerate(scene.obstacles):
        data.append(_sphere(go, ob.center, ob.radius, "red", "obstacle", k == 0))
    for k, tube in enumerate(scene.tubes):
        line = {"color": "orange", "dash": "dash", "width": 3}
        data.append(go.Scatter3d(x=list(tube.x), y=list(tube.y), z=list(tube.z), mode="lines",
                                 name="planned tube centre", line=line, showlegend=k == 0))  # fmt: skip
    pts = np.column_stack([trace["x"], trace["y"], trace["z"]])
    extent = float(np.max(np.nanmax(pts, axis=0) - np.nanmin(pts, axis=0))) + 1.0
    groups = [
        ("box obstacle", [e for b in summary.box_obstacles for e in box_edges(b, math.inf)],
         {"color": "red", "width": 3}),
        ("corridor", [e for b in summary.corridor_boxes for e in box_edges(b, math.inf)],
         {"color": "olive", "width": 2}),
        ("safe box", box_edges(summary.safe_box, extent), {"color": "gray", "dash": "dot", "width": 2}),
    ]  # fmt: skip
    for name, edges, line in groups:
        if not edges:
            continue
        xs: list[float | None] = []
        ys: list[float | None] = []
        zs: list[float | None] = []
        for p, q in edges:  # one trace, the segments separated by gaps
            xs += [p[0], q[0], None]
            ys += [p[1], q[1], None]
            zs += [p[2], q[2], None]
        data.append(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name=name, line=line))
    fig = go.Figure(data=data)
    # metres equal in x and y; a flat flight's z stretched to FLAT_SHARE of the width (as path3d.png),
    # said in the title; the ranges hold everything drawn, and the camera sees all of it at once
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    balls = [(w.center, w.radius) for w in summary.waypoints]
    balls += [(o.center, o.radius) for o in scene.obstacles]
    for c, r in balls:
        lo, hi = np.minimum(lo, np.asarray(c) - r), np.maximum(hi, np.asarray(c) + r)
    for b_lo, b_hi in (*summary.box_obstacles, *summary.corridor_boxes):
        lo, hi = np.minimum(lo, np.asarray(b_lo)), np.maximum(hi, np.asarray(b_hi))
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * 1.05 + 0.25
    half_xy = float(max(half[0], half[1]))
    half_z = max(float(half[2]), FLAT_SHARE * half_xy) if half[2] < half_xy else float(half[2])
    stretched = f" (z stretched x{half_z / float(half[2]):.1f})" if half_z > half[2] * 1.001 else ""
    ranges = [(mid[0] - half_xy, mid[0] + half_xy), (mid[1] - half_xy, mid[1] + half_xy)]
    ranges.append((mid[2] - float(half[2]), mid[2] + float(half[2])))
    fig.update_layout(
        title=f"{summary.scenario}: {'satisfied' if summary.satisfied else 'violated'}, robustness "
        f"{summary.robustness:+.3f} m{stretched}",
        scene={
            "aspectmode": "manual",
            "aspectratio": {"x": 1.0, "y": 1.0, "z": half_z / half_xy if stretched else half[2] / half_xy},
            "xaxis": {"title": "x [m]", "range": list(ranges[0])},
            "yaxis": {"title": "y [m]", "range": list(ranges[1])},
            "zaxis": {"title": "z [m]", "range": list(ranges[2]), "nticks": 5},
            "camera": {"eye": {"x": 1.4, "y": -1.5, "z": 0.8}},
        },
        margin={"l": 0, "r": 0, "t": 40, "b": 0}, legend={"x": 0, "y": 1},
    )  # fmt: skip
    fig.write_html(run_dir / FILE, include_plotlyjs=True, full_html=True)
    return FILE


__all__ = ["FILE", "available", "write_view3d"]
