"""The columns a flight records (trace.csv, the monitor's signals): declared once.

A spec flown by a scenario may read any of them (``payloadstl check`` and ``monitor`` read
any column of the trace they are given). Positions and velocities are the payload's true
state, world frame (m, m/s), angles in rad; the ``*_est`` columns are the estimate the
controller saw (with sensors); the controller's record in between (README, "Outputs").
"""

from __future__ import annotations

#: One row per control step, in this order, before the per-UAV ones. ``b_active`` is 1 when a
#: barrier term is active; when it is 0 there is no constraint and ``b``, ``psi1`` are written as 0.
TRACE_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw",
    "b", "psi1", "qp_status", "slack", "ax_cmd", "ay_cmd", "az_cmd", "solve_us", "step_us", "b_active",
    "v_scale", "recovery", "dist_x", "dist_y", "dist_z",
    "at_rate", "at_cone", "at_thrust", "safety_slack", "lean", "observer_frozen",
)  # fmt: skip

#: Columns of the estimate (when the backend has sensors), after the per-UAV ones.
ESTIMATE_COLUMNS = (
    "x_est", "y_est", "z_est", "vx_est", "vy_est", "vz_est", "roll_est", "pitch_est", "yaw_est",
)  # fmt: skip


def flown_signals(n_uavs: int) -> tuple[str, ...]:
    """Every column a flight of ``n_uavs`` UAVs can record: the trace's, each UAV's thrust (N),
    the estimate's."""
    return (*TRACE_COLUMNS, *(f"uav{i + 1}_thrust" for i in range(n_uavs)), *ESTIMATE_COLUMNS)


__all__ = ["ESTIMATE_COLUMNS", "TRACE_COLUMNS", "flown_signals"]
