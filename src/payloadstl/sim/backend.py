"""The protocol every simulator implements, so that one flight loop drives them all.

A backend is built from a :class:`BackendSetup` by the builder registered for its name in
:data:`BACKENDS` (``"module:function"``, imported only when chosen, so MuJoCo stays an
optional dependency). Adding a simulator is one file with a builder and one
``BACKENDS.register`` line below (docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from payloadstl.control.command import UAVCommand
from payloadstl.model.payload import PayloadState
from payloadstl.params import SystemParams
from payloadstl.registry import Registry

if TYPE_CHECKING:
    from payloadstl.sim.options import (
        AirOptions,
        BackendSection,
        DisturbanceSection,
        SceneObject,
        SensorOptions,
    )

__all__ = ["BACKENDS", "Backend", "BackendSetup", "FrameHook", "Observation", "UAVCommand", "make_backend"]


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
    contact : bool
        The payload touches the ground or a hub (a touchdown switch; backends without
        contacts report False).
    """

    t: float
    truth: PayloadState
    estimate: PayloadState
    rotor_thrusts: np.ndarray
    contact: bool = False


#: Called as ``hook(t, data)`` after each physics step (video frames); ``data`` is the
#: backend's own state object (MuJoCo's MjData).
FrameHook = Callable[[float, Any], None]


class Backend(Protocol):
    """A simulator of the payload system with UAV autopilots inside."""

    params: SystemParams
    name: str
    #: physics step, s
    dt: float
    #: True when the backend can render (``frame_hook`` is then called per physics step)
    renders: bool
    frame_hook: FrameHook | None
    #: the kinds of :meth:`DisturbanceSection.active` this backend models; a flight
    #: refuses a scenario that switches on any other (nothing is silently ignored)
    disturbances: frozenset[str]

    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        """Start at ``state`` (rotors at the hover thrust share) at t = 0."""
        ...

    def step(self, command: UAVCommand, duration: float) -> Observation:
        """Hold ``command`` for ``duration`` seconds of simulated time.

        Raises ``FloatingPointError`` when the simulated state stops being finite.
        """
        ...


@dataclass(frozen=True, eq=False)
class BackendSetup:
    """Everything a backend builder may use (no scenario, flight or report types).

    Attributes
    ----------
    system : SystemParams
    backend : BackendSection
        Name, physics step (s), rotor lag.
    sensors : SensorOptions
    air : AirOptions
    scene : tuple of SceneObject
        Decor (waypoints) for rendering.
    disturbance : DisturbanceSection
        (none by default) GPS outage for the estimator, turbulence, rotor fault and CoM offset (the mean wind
        and the mass and inertia mismatch are already in ``air`` and ``system``).
    """

    system: SystemParams
    backend: BackendSection
    sensors: SensorOptions
    air: AirOptions
    scene: tuple[SceneObject, ...] = ()
    disturbance: DisturbanceSection = field(default_factory=lambda: _no_disturbance())


def _no_disturbance() -> DisturbanceSection:
    from payloadstl.sim.options import DisturbanceSection  # options imports this module

    return DisturbanceSection()


BackendBuilder = Callable[[BackendSetup], Backend]

#: Backend builders by name, in the order the CLI lists them.
BACKENDS: Registry[BackendBuilder] = Registry("backend")
BACKENDS.register(
    "analytic",
    "payloadstl.sim.analytic:build_analytic",
    "the paper's equations (corrected), UAV autopilots, rotor limits and lag",
)
BACKENDS.register(
    "ideal",
    "payloadstl.sim.analytic:build_ideal",
    "the feedback-linearised plant r0'' = v with perfect actuators",
)
BACKENDS.register(
    "mujoco",
    "payloadstl.sim.mujoco:build_mujoco",
    "MuJoCo multibody physics, rotor drag, wind, GPS/IMU and an estimator",
)


def make_backend(setup: BackendSetup) -> Backend:
    """Build the backend named in ``setup.backend.name``."""
    return BACKENDS.get(setup.backend.name)(setup)
