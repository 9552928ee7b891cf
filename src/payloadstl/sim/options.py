"""The simulator sections of a scenario: ``[backend]``, ``[sensors]``, ``[air]``, and scene decor."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from payloadstl.schema import setting
from payloadstl.sim.backend import BACKENDS
from payloadstl.sim.turbulence import DrydenScales, DrydenTurbulence

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class BackendSection:
    """``[backend]``: which simulator, its physics step and rotor model."""

    name: str = setting("analytic", "simulator", choices=BACKENDS.names)
    dt: float = setting(1e-3, "physics step (RK4), divides the control period", unit="s", ge=1e-5, le=0.02)
    rotor_lag: bool = setting(True, "rotor-speed lag (RotorS time constants)")
    contacts: bool = setting(False, "MuJoCo: the ground, hubs and the payload frame collide (landings)")


@dataclass(frozen=True)
class SensorOptions:
    """``[sensors]``: GPS, IMU (ADIS16448 as in RotorS) and the Kalman estimator (MuJoCo backend).

    Noise densities are per sqrt(Hz); biases follow RotorS
    (rotors_gazebo_plugins/gazebo_imu_plugin.h).
    """

    ideal: bool = setting(False, "feed the controller the ground truth")
    gps_rate: float = setting(10.0, "GPS rate", unit="Hz", gt=0, le=1000)
    gps_pos_sigma: float = setting(
        0.02,
        "GPS position noise (an RTK receiver; RotorS's metres cannot meet R = 1 m)",
        unit="m",
        gt=0,
        le=100,
    )
    gps_vel_sigma: float = setting(0.05, "GPS velocity noise", unit="m/s", gt=0, le=100)
    estimator_rate: float = setting(100.0, "Kalman filter rate", unit="Hz", gt=0, le=1000)
    gyro_noise_density: float = setting(
        2.0 * 35.0 / 3600.0 / 180.0 * math.pi, "gyro white noise", unit="rad/s/sqrt(Hz)", gt=0
    )
    gyro_random_walk: float = setting(
        2.0 * 4.0 / 3600.0 / 180.0 * math.pi, "gyro bias random walk", unit="rad/s^2/sqrt(Hz)", gt=0
    )
    gyro_bias_correlation_time: float = setting(1.0e3, "gyro bias correlation time", unit="s", gt=0)
    gyro_turn_on_bias_sigma: float = setting(0.5 / 180.0 * math.pi, "gyro turn-on bias", unit="rad/s", ge=0)
    accel_noise_density: float = setting(
        2.0 * 2.0e-3, "accelerometer white noise", unit="m/s^2/sqrt(Hz)", gt=0
    )
    accel_random_walk: float = setting(
        2.0 * 3.0e-3, "accelerometer bias random walk", unit="m/s^3/sqrt(Hz)", gt=0
    )
    accel_bias_correlation_time: float = setting(300.0, "accelerometer bias correlation time", unit="s", gt=0)
    accel_turn_on_bias_sigma: float = setting(20.0e-3 * 9.8, "accelerometer turn-on bias", unit="m/s^2", ge=0)
    attitude_error_sigma_deg: tuple[float, float, float] = setting(
        (0.2, 0.2, 0.5), "AHRS attitude error (roll, pitch, yaw)", unit="deg", ge=0
    )
    attitude_error_time: float = setting(5.0, "AHRS attitude error correlation time", unit="s", gt=0)
    gyro_bias_residual: float = setting(0.05, "share of the gyro bias left after AHRS estimation", ge=0, le=1)


@dataclass(frozen=True)
class AirOptions:
    """``[air]``: drag and wind (MuJoCo backend).

    Drag: RotorS rotor drag on each UAV, and quadratic drag ``-1/2 rho CdA |u| u`` of the
    air-relative velocity ``u`` on the payload frame (per body axis), on each rod (the
    velocity across the rod, at its midpoint) and on each UAV frame. The defaults are the
    drawn geometry with textbook drag coefficients (flat plate 1.1-1.2, cylinder in cross
    flow 1.2). Wind: a constant vector plus, optionally, first-order gusts per axis (the
    simple model; ``disturbance.turbulence = "dryden"`` is the standard one).
    """

    rotor_drag: bool = setting(True, "RotorS rotor drag and rolling moment")
    wind: Vec3 = setting((0.0, 0.0, 0.0), "mean wind, world frame", unit="m/s", ge=-100, le=100)
    gust_sigma: float = setting(
        0.0, "first-order gusts per axis, standard deviation", unit="m/s", ge=0, le=50
    )
    gust_time_constant: float = setting(2.0, "gust correlation time", unit="s", gt=0)
    density: float = setting(1.225, "air density (ISA sea level)", unit="kg/m^3", ge=0, le=2)
    payload_drag_area: Vec3 = setting(
        (0.08, 0.08, 0.45),
        "drag area Cd*A of the payload frame along its body x, y, z (0.64 x 0.64 x 0.1 m box)",
        unit="m^2",
        ge=0,
        le=100,
    )
    rod_drag_area: float = setting(
        0.038,
        "drag area Cd*A of one rod in cross flow (1.2 x a 10 mm tube x 3.2 m)",
        unit="m^2",
        ge=0,
        le=100,
    )
    uav_drag_area: float = setting(
        0.01, "drag area Cd*A of one UAV frame (rotors excluded)", unit="m^2", ge=0, le=10
    )

    def changed(self) -> dict[str, object]:
        """The keys set off their defaults, with their values (what a backend without air cannot fly)."""
        default = AirOptions()
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        }


@dataclass(frozen=True)
class DisturbanceSection:
    """``[disturbance]``: what a real flight meets that the controller does not model (seeded).

    Wind, gusts and turbulence act through the drag of ``[air]`` (MuJoCo). The plant-model
    mismatch changes the simulated payload only; the controller keeps the nominal model.
    The GPS outage applies to the MuJoCo estimator; the control latency to every backend.
    """

    wind_speed: float = setting(0.0, "mean horizontal wind, added to air.wind", unit="m/s", ge=0, le=30)
    wind_heading: float = setting(0.0, "direction the wind blows toward, from +x toward +y", unit="deg")
    wind_vertical: float = setting(0.0, "mean vertical wind", unit="m/s", ge=-10, le=10)
    turbulence: str = setting(
        "none",
        "turbulence model: none, or dryden (MIL-F-8785C low altitude, MuJoCo)",
        choices=("none", "dryden"),
    )
    turbulence_w20: float = setting(
        0.0,
        "wind speed at 20 ft that sets the Dryden intensity sigma_w = 0.1 W20",
        unit="m/s",
        ge=0,
        le=60,
        zero_means="the mean horizontal wind (air.wind plus wind_speed)",
    )
    turbulence_altitude: float = setting(
        6.0, "altitude of the Dryden scale lengths (clamped to 10-1000 ft)", unit="m", ge=0, le=1000
    )
    gust_speed: float = setting(
        0.0, "a discrete gust (1-cosine rise and fall, MIL-F-8785C shape): its peak horizontal speed",
        unit="m/s", ge=0, le=30,
    )
    gust_heading: float = setting(0.0, "direction the gust blows toward, from +x toward +y", unit="deg")
    gust_start: float = setting(0.0, "when the gust starts to rise", unit="s", ge=0)
    gust_duration: float = setting(0.0, "the gust's length, rise and fall included (0: none)", unit="s", ge=0)
    gust_ramp: float = setting(1.0, "the gust's rise (and fall) time", unit="s", gt=0)
    payload_mass_scale: float = setting(1.0, "simulated payload mass / nominal", gt=0.1, le=5)
    inertia_scale: float = setting(1.0, "simulated payload inertia / nominal", gt=0.1, le=5)
    payload_com_offset: Vec3 = setting(
        (0.0, 0.0, 0.0),
        "simulated payload CoM minus the nominal one (the tracked point), payload body frame",
        unit="m",
        ge=-1,
        le=1,
    )
    gps_outage_start: float = setting(0.0, "GPS lost from this time (MuJoCo estimator)", unit="s", ge=0)
    gps_outage_duration: float = setting(0.0, "GPS outage length (0: none)", unit="s", ge=0)
    rotor_fault: float = setting(1.0, "thrust fraction left on the faulty rotor (1: no fault)", ge=0, le=1)
    rotor_fault_time: float = setting(
        0.0, "when the rotor fault starts (first control period after)", unit="s", ge=0
    )
    rotor_fault_uav: int = setting(1, "which UAV loses thrust (1-based)", ge=1)
    rotor_fault_rotor: int = setting(
        1, "which of its rotors (1-4, '+' layout: front, left, back, right)", ge=1, le=4
    )
    control_latency: float = setting(
        0.0, "command delay, a multiple of backend.dt within the control period", unit="s", ge=0, le=0.1
    )

    def wind(self) -> Vec3:
        """The mean wind this section adds, world frame, m/s."""
        h = math.radians(self.wind_heading)
        return (self.wind_speed * math.cos(h), self.wind_speed * math.sin(h), self.wind_vertical)

    def gust(self, t: float) -> Vec3:
        """The discrete gust's wind at time ``t`` (s), world m/s: ``V (1 - cos(pi s / ramp)) / 2``
        rising over ``gust_ramp`` from ``gust_start``, ``V`` held, the mirror image at the end."""
        if self.gust_speed <= 0 or self.gust_duration <= 0:
            return (0.0, 0.0, 0.0)
        s = t - self.gust_start
        if s <= 0.0 or s >= self.gust_duration:
            return (0.0, 0.0, 0.0)
        ramp = min(self.gust_ramp, 0.5 * self.gust_duration)
        edge = min(s, self.gust_duration - s)
        share = 1.0 if edge >= ramp else 0.5 * (1.0 - math.cos(math.pi * edge / ramp))
        h = math.radians(self.gust_heading)
        return (self.gust_speed * share * math.cos(h), self.gust_speed * share * math.sin(h), 0.0)

    def turbulence_model(self, mean_wind: Vec3) -> DrydenTurbulence | None:
        """The Dryden gust generator for this mean wind (world, m/s), or None."""
        if self.turbulence != "dryden":
            return None
        speed = math.hypot(mean_wind[0], mean_wind[1])
        w20 = self.turbulence_w20 if self.turbulence_w20 > 0 else speed
        if w20 <= 0:
            return None
        heading = math.atan2(mean_wind[1], mean_wind[0]) if speed > 0 else math.radians(self.wind_heading)
        return DrydenTurbulence(DrydenScales.low_altitude(w20, self.turbulence_altitude), speed, heading)

    def active(self) -> dict[str, str]:
        """The disturbances this section switches on that a backend must model, by kind.

        Kinds: ``wind``, ``turbulence``, ``gps_outage``, ``rotor_fault``, ``com_offset``
        (mass and inertia reach every backend through the system parameters; the latency
        is applied by the flight loop).
        """
        out = {}
        if self.wind_speed > 0 or self.wind_vertical != 0:
            out["wind"] = f"wind_speed = {self.wind_speed:g}, wind_vertical = {self.wind_vertical:g}"
        if self.turbulence != "none":
            out["turbulence"] = f"turbulence = {self.turbulence!r}"
        if self.gust_speed > 0 and self.gust_duration > 0:
            out["wind"] = f"gust_speed = {self.gust_speed:g}, gust_duration = {self.gust_duration:g}"
        if self.gps_outage_duration > 0:
            out["gps_outage"] = f"gps_outage_duration = {self.gps_outage_duration:g}"
        if self.rotor_fault < 1:
            out["rotor_fault"] = f"rotor_fault = {self.rotor_fault:g}"
        if any(self.payload_com_offset):
            out["com_offset"] = f"payload_com_offset = {list(self.payload_com_offset)}"
        return out

    def fault(self) -> tuple[float, float, int, int] | None:
        """(thrust fraction left, time s, UAV index, rotor index) 0-based, or None without a fault."""
        if self.rotor_fault >= 1.0:
            return None
        return (self.rotor_fault, self.rotor_fault_time, self.rotor_fault_uav - 1, self.rotor_fault_rotor - 1)

    def gps_lost(self, t: float) -> bool:
        """True while the GPS is out at time t (s)."""
        return (
            self.gps_outage_duration > 0
            and self.gps_outage_start <= t < self.gps_outage_start + self.gps_outage_duration
        )


@dataclass(frozen=True)
class SceneObject:
    """Decor of the scene: a waypoint with its tolerance radius (m), drawn like the paper's Fig. 2."""

    center: Vec3
    radius: float
    kind: str = "mailbox"  # "mailbox" | "hub"
