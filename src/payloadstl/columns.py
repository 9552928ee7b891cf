"""The columns a flight records (trace.csv, the monitor's signals, the MCAP log): declared once.

Each column has a name, a unit, what it is (``truth``: the payload's true state; ``estimate``:
the state the controller saw, with sensors; ``control``: the controller's record of the step;
``timing``: wall-clock measurements, not reproducible) and a meaning. A spec flown by a
scenario may read any of them (``payloadstl check`` and ``monitor`` read any column of the
trace they are given). World frame, z up; angles Euler ZYX (README, "Outputs").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

KINDS = ("truth", "estimate", "control", "timing")


@dataclass(frozen=True)
class Column:
    """One trace column: its name, unit (``""``: a count or a flag), kind (:data:`KINDS`) and meaning."""

    name: str
    unit: str
    kind: str
    doc: str


#: One row per control step, in this order, before the per-UAV ones. ``b_active`` is 1 when a
#: barrier term is active; when it is 0 there is no constraint and ``b``, ``psi1`` are written as 0.
TRACE_SCHEMA = (
    Column("t", "s", "truth", "time"),
    Column("x", "m", "truth", "payload position"),
    Column("y", "m", "truth", "payload position"),
    Column("z", "m", "truth", "payload position"),
    Column("vx", "m/s", "truth", "payload velocity"),
    Column("vy", "m/s", "truth", "payload velocity"),
    Column("vz", "m/s", "truth", "payload velocity"),
    Column("roll", "rad", "truth", "payload attitude"),
    Column("pitch", "rad", "truth", "payload attitude"),
    Column("yaw", "rad", "truth", "payload attitude"),
    Column("b", "m", "control", "the mission barrier on the estimate (0 when no term is active)"),
    Column("psi1", "m/s", "control", "psi_1 = b' + alpha_1(b) (0 when no term is active)"),
    Column("qp_status", "", "control", "the QP's exit flag (1: solved, or the exact allocation)"),
    Column("slack", "m/s^2", "control", "the mission row's slack (NaN on a failed solve)"),
    Column("ax_cmd", "m/s^2", "control", "the payload acceleration the commanded forces give"),
    Column("ay_cmd", "m/s^2", "control", "the payload acceleration the commanded forces give"),
    Column("az_cmd", "m/s^2", "control", "the payload acceleration the commanded forces give"),
    Column("solve_us", "us", "timing", "the controller step's wall time"),
    Column("step_us", "us", "timing", "the controller step's wall time"),
    Column("b_active", "", "control", "1 when a barrier term is active"),
    Column("v_scale", "", "control", "version 2's thrust-priority scale (1 otherwise)"),
    Column("recovery", "", "control", "1 on recovery steps"),
    Column("dist_x", "m/s^2", "control", "the disturbance observer's estimate"),
    Column("dist_y", "m/s^2", "control", "the disturbance observer's estimate"),
    Column("dist_z", "m/s^2", "control", "the disturbance observer's estimate"),
    Column("at_rate", "", "control", "UAVs at their force-rate or turn bound"),
    Column("at_cone", "", "control", "UAVs on their tilt cone"),
    Column("at_thrust", "", "control", "UAVs at their minimum lift or maximum force"),
    Column("safety_slack", "m/s^2", "control", "the largest safety-row slack (NaN on a failed solve)"),
    Column("lean", "rad", "control", "the tilt of the attitude reference"),
    Column("observer_frozen", "", "control", "1 while the payload touches the ground or a hub"),
)

#: Columns of the estimate (when the backend has sensors), after the per-UAV ones.
ESTIMATE_SCHEMA = tuple(
    Column(f"{c.name}_est", c.unit, "estimate", f"{c.doc}, estimated (GPS/IMU)") for c in TRACE_SCHEMA[1:10]
)

TRACE_COLUMNS = tuple(c.name for c in TRACE_SCHEMA)
ESTIMATE_COLUMNS = tuple(c.name for c in ESTIMATE_SCHEMA)


def thrust_column(k: int) -> Column:
    """UAV k's (from 1) total rotor thrust column."""
    return Column(f"uav{k}_thrust", "N", "truth", f"UAV {k}'s total rotor thrust")


def flown_signals(n_uavs: int) -> tuple[str, ...]:
    """Every column a flight of ``n_uavs`` UAVs can record: the trace's, each UAV's thrust (N),
    the estimate's."""
    return (*TRACE_COLUMNS, *(thrust_column(i + 1).name for i in range(n_uavs)), *ESTIMATE_COLUMNS)


def schema(n_uavs: int, sensors: bool = True) -> tuple[Column, ...]:
    """The columns of a flight's trace.csv, in order (the estimate's when it has sensors)."""
    est = ESTIMATE_SCHEMA if sensors else ()
    return (*TRACE_SCHEMA, *(thrust_column(i + 1) for i in range(n_uavs)), *est)


def row_of(values: Mapping[str, float]) -> list[float]:
    """A trace row (:data:`TRACE_COLUMNS`' order) from its values by name.

    Raises
    ------
    KeyError
        Naming the first column ``values`` lacks.
    """
    return [values[name] for name in TRACE_COLUMNS]


def unit_of(name: str) -> str | None:
    """The unit of a flown column (None when ``name`` is not one)."""
    for c in (*TRACE_SCHEMA, *ESTIMATE_SCHEMA):
        if c.name == name:
            return c.unit
    if name.startswith("uav") and name.endswith("_thrust") and name[3:-7].isdigit():
        return "N"
    return None


__all__ = [
    "ESTIMATE_COLUMNS",
    "ESTIMATE_SCHEMA",
    "KINDS",
    "TRACE_COLUMNS",
    "TRACE_SCHEMA",
    "Column",
    "flown_signals",
    "row_of",
    "schema",
    "thrust_column",
    "unit_of",
]
