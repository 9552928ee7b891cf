"""What the mission controller sends to the UAV autopilots."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class UAVCommand:
    """A command to the UAV autopilots, held until the next one.

    Attributes
    ----------
    forces : ndarray (N, 3)
        Desired force of each UAV on the payload system, world frame, N.
    yaw : ndarray (N,)
        Yaw each UAV holds, rad.
    """

    forces: np.ndarray
    yaw: np.ndarray
