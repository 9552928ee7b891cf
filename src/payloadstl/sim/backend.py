"""The protocol every simulator implements, so that one run loop drives them all."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from payloadstl.model.payload import PayloadState
from payloadstl.params import SystemParams


@dataclass(frozen=True, eq=False)
class UAVCommand:
    """What the mission controller sends to the UAV autopilots (held until the next one).

    Attributes
    ----------
    forces : ndarray (N, 3)
        Desired force of each UAV on the payload system, world frame, N.
    yaw : ndarray (N,)
        Yaw each UAV holds, rad.
    """

    forces: np.ndarray
    yaw: np.ndarray


@dataclass(frozen=True, eq=False)
class Observation:
    """What a backend reports after a step.

    Attributes
    ----------
    t : float
        Simulated time, s.
    truth : PayloadState
        Ground truth.
    estimate : PayloadState
        What the controller may use (equals ``truth`` with ideal sensors).
    rotor_thrusts : ndarray (N, 4)
        Current rotor thrusts, N.
    """

    t: float
    truth: PayloadState
    estimate: PayloadState
    rotor_thrusts: np.ndarray


class Backend(Protocol):
    """A simulator of the payload system with UAV autopilots inside."""

    params: SystemParams
    name: str

    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        """Start at ``state`` (rotors at the hover thrust share) at t = 0."""
        ...

    def step(self, command: UAVCommand, duration: float) -> Observation:
        """Hold ``command`` for ``duration`` seconds of simulated time."""
        ...
