"""Regenerate docs/figures/attitude_zero_dynamics.png: payload roll after a 10 deg roll.

    python docs/figures/attitude_zero_dynamics.py

Analytic simulator (inner loops, rotor lag), Table I parameters, a 50 Hz PD in v that
holds the position; the paper's translational allocation against the 6-DOF default.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from payloadstl.control.allocation import make_allocation
from payloadstl.control.command import UAVCommand
from payloadstl.model import PayloadState
from payloadstl.model.rigid_body import euler_zyx_to_matrix
from payloadstl.params import SystemParams
from payloadstl.sim.analytic import AnalyticBackend


def roll_history(name: str, seconds: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    params = SystemParams.paper()
    backend = AnalyticBackend(params)
    alloc = make_allocation(backend.model, name)
    r = euler_zyx_to_matrix(math.radians(10.0), 0.0, 0.0)
    start = PayloadState.hover(params, (0, 0, 1)).replace(rotation=r, uav_rotations=np.repeat(r[None], 4, 0))
    obs = backend.reset(start)
    t, roll = [0.0], [10.0]
    for _ in range(round(seconds / 0.02)):
        s = obs.estimate
        v = (np.array([0.0, 0.0, 1.0]) - s.position) - 2.0 * s.velocity
        obs = backend.step(UAVCommand(alloc.forces(s, v), np.zeros(4)), 0.02)
        t.append(obs.t)
        roll.append(math.degrees(obs.truth.euler[0]))
    return np.array(t), np.array(roll)


def main() -> None:
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=120)
    for name, label, style in (
        ("translational", "paper: ubar = pinv(Delta)(v - d)", "-"),
        ("6dof", "default: 6-DOF allocation, attitude PD kp = kd = 4", "-"),
    ):
        t, roll = roll_history(name)
        ax.plot(t, roll, style, label=label)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("payload roll [deg]")
    ax.set_title("Payload attitude after a 10 deg roll (position held)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out)
    print(out)


if __name__ == "__main__":
    main()
