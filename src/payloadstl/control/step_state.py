"""The mission controller's state between two steps, as one typed value.

The readable step keeps it in :class:`~payloadstl.control.mission.MissionController`'s
attributes, the fused step in its arena (``control.fused.STATE``); a flight that switches
between them (a safety row's lexicographic solve, a re-plan, a set-down) hands it over as
this value (``MissionController.controller_state`` / ``set_controller_state``,
``FusedStep.export_state`` / ``import_state``), field by field by name.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ControllerState:
    """What the next step needs of the previous ones (world frame; SI units).

    Attributes
    ----------
    t_prev : float
        The previous step's time, s.
    f_prev : ndarray (N, 3) or None
        The previous step's UAV forces, N (the rate bound's centre); None before the first.
    negative_since : float or None
        Since when b is negative, s; None while it is not.
    d_hat : tuple of 3 floats
        The disturbance observer's estimate, m/s^2.
    vel_prev : tuple of 3 floats or None
        The previous velocity the observer saw, m/s; None before the first.
    sent_prev : tuple of 3 floats
        The acceleration last sent, less d_hat, m/s^2.
    v_prev : tuple of 3 floats or None
        The acceleration last sent, m/s^2; None before the first step.
    """

    t_prev: float = 0.0
    f_prev: np.ndarray | None = None
    negative_since: float | None = None
    d_hat: Vec3 = (0.0, 0.0, 0.0)
    vel_prev: Vec3 | None = None
    sent_prev: Vec3 = (0.0, 0.0, 0.0)
    v_prev: Vec3 | None = None
