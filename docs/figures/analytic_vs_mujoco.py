"""Regenerate docs/figures/analytic_vs_mujoco.png: the delivery flown in both simulators.

    python docs/figures/analytic_vs_mujoco.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from payloadstl.flight import fly
from payloadstl.scenario import load_scenario
from payloadstl.stl import check


def main() -> None:
    runs = {
        "analytic (paper's equations, autopilots, rotor lag)": ["backend.name=analytic"],
        "MuJoCo, ideal sensors": ["sensors.ideal=true"],
        "MuJoCo, GPS/IMU + estimator (seed 1)": ["seed=1"],
    }
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), dpi=110)
    for label, overrides in runs.items():
        sc = load_scenario("delivery", overrides)
        result = fly(sc)
        tr = result.trace
        rho = check(sc.formula, tr).robustness
        for ax, col in zip(axes[:3], "xyz", strict=True):
            ax.plot(tr["t"], tr[col], lw=1.1, label=f"{label}: rho = {rho:+.3f} m")
        centres = np.array([[10, 10, 5], [25, 10, 5], [40, 20, 1]])
        pos = np.column_stack([tr["x"], tr["y"], tr["z"]])
        d = np.min(np.linalg.norm(pos[:, None, :] - centres, axis=2), axis=1)
        axes[3].plot(tr["t"], d, lw=1.0)
    for ax, col in zip(axes[:3], "xyz", strict=True):
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{col} [m]")
        ax.grid(alpha=0.3)
    axes[3].set_yscale("log")
    axes[3].set_ylim(1e-3, 30)
    axes[3].axhline(1.0, color="k", lw=0.6)
    axes[3].set_xlabel("t [s]")
    axes[3].set_ylabel("distance to nearest waypoint [m]")
    axes[3].grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle("Delivery mission: analytic simulator against MuJoCo", fontsize=10)
    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out)
    print(out)


if __name__ == "__main__":
    main()
