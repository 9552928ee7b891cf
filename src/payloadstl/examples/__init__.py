"""Example specifications and traces shipped with the package."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

#: Waypoints of the paper's delivery mission, metres (world frame, z up), and the time
#: at which each must be reached at the latest (s).
DELIVERY_WAYPOINTS: tuple[tuple[float, float, float], ...] = ((10, 10, 5), (25, 10, 5), (40, 20, 1))


def example_path(name: str) -> Path:
    """Path of a file shipped in ``payloadstl/examples`` (e.g. ``"delivery.stl"``)."""
    return Path(str(resources.files("payloadstl.examples").joinpath(name)))


def delivery_spec_text() -> str:
    """The delivery mission phi_1 .. phi_4 as STL text (with comments)."""
    return example_path("delivery.stl").read_text(encoding="utf-8")


def _smoothstep(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def synthetic_delivery_trace(rate_hz: float = 10.0, duration: float = 90.0) -> dict[str, np.ndarray]:
    """A smooth, deterministic 90 s flight through the delivery waypoints.

    Quintic-smoothstep legs start at rest at the origin: 1 -> 14 s to the first
    mailbox, 31 -> 44 s to the second, 61 -> 74 s to the hub, with a small sinusoidal
    wobble (amplitude 0.1 m). Not a simulation: a stand-in trace for ``check`` and the
    STL benchmark.

    Returns
    -------
    dict
        Columns ``t`` (s) and ``x, y, z`` (m), ``round(rate_hz * duration) + 1`` samples.
    """
    n = round(rate_hz * duration) + 1
    t = np.arange(n) / rate_hz
    legs = ((1.0, 14.0), (31.0, 44.0), (61.0, 74.0))
    pos = np.zeros((n, 3))
    start = np.zeros(3)
    for (t0, t1), goal in zip(legs, DELIVERY_WAYPOINTS, strict=True):
        goal_arr = np.asarray(goal, dtype=float)
        pos += np.outer(_smoothstep((t - t0) / (t1 - t0)), goal_arr - start)
        start = goal_arr
    wobble = 0.1 * np.column_stack((np.sin(0.7 * t), np.sin(0.9 * t + 1.0), 0.5 * np.sin(1.3 * t + 2.0)))
    pos += wobble * np.minimum(t, 1.0)[:, None]
    return {"t": t, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]}
