"""GPS and IMU models and the estimator that the mission controller sees.

- **IMU** on the payload, sampled at the physics rate, with the RotorS ADIS16448 noise
  model: white noise (density), bias random walk, bias correlation time and turn-on bias.
- **GPS**: position and velocity at ``gps_rate`` with white noise. The default is an
  RTK-grade receiver (2 cm, 5 cm/s): RotorS's default GPS noise (metres) cannot meet a
  1 m tolerance, whatever the controller does.
- **Estimator**: a Kalman filter per world axis with state (position, velocity,
  accelerometer bias), driven by the IMU specific force rotated to the world and
  corrected by GPS position and velocity. Attitude and rates come from an AHRS model:
  the true attitude with a slowly varying error (first-order Gauss-Markov, 0.2 deg roll
  and pitch, 0.5 deg yaw, 5 s) and the gyro rates less a bias estimate that lags the
  true bias. The UAV autopilots use their own attitude (modelled as exact).

Ground truth is always logged; the controller gets the estimate unless ``ideal``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from payloadstl.model.payload import PayloadState
from payloadstl.model.rigid_body import euler_zyx_to_matrix, quat_to_matrix
from payloadstl.sim.options import DisturbanceSection, SensorOptions


class _Bias:
    """Gauss-Markov bias with turn-on offset and random walk (per-axis, 3-vector)."""

    def __init__(self, rng: np.random.Generator, turn_on: float, walk: float, tau: float) -> None:
        self.value = rng.normal(0.0, turn_on, 3)
        self.walk = walk
        self.tau = tau

    def step(self, rng: np.random.Generator, dt: float) -> np.ndarray:
        decay = math.exp(-dt / self.tau)
        sigma = self.walk * math.sqrt(self.tau / 2.0 * (1.0 - decay * decay))
        self.value = self.value * decay + rng.normal(0.0, sigma, 3)
        return self.value


class SensorSuite:
    """IMU + GPS + estimator, stepped by a backend at its physics rate.

    Parameters
    ----------
    options : SensorOptions
    dt : float
        Physics step (the IMU sample period), s.
    """

    def __init__(
        self, options: SensorOptions, dt: float, disturbance: DisturbanceSection | None = None
    ) -> None:
        self.o = options
        self.disturbance = disturbance
        self.dt = dt
        self.rng = np.random.default_rng(0)

    def reset(self, truth: PayloadState, rng: np.random.Generator, gravity: float = 9.81) -> None:
        """Start at ``truth`` with the generator ``rng``; ``gravity`` (m/s^2) the plant's."""
        o = self.o
        self.rng = rng
        self.gyro_bias = _Bias(
            rng, o.gyro_turn_on_bias_sigma, o.gyro_random_walk, o.gyro_bias_correlation_time
        )
        self.accel_bias = _Bias(
            rng, o.accel_turn_on_bias_sigma, o.accel_random_walk, o.accel_bias_correlation_time
        )
        self.att_err = np.zeros(3)
        self.acc_sum = np.zeros(3)
        self.gyro_sum = np.zeros(3)
        self.n_sum = 0
        self.t_last_est = 0.0
        self.t_next_gps = 0.0
        self.gyro_last = truth.angular_velocity.copy()
        # Kalman filter: x = [p, v, b] per axis (world); start at the true state, uncertain bias
        self.x = np.zeros((3, 3))
        self.x[:, 0] = truth.position
        self.x[:, 1] = truth.velocity
        self.P = np.tile(
            np.diag([o.gps_pos_sigma**2, o.gps_vel_sigma**2, o.accel_turn_on_bias_sigma**2]), (3, 1, 1)
        )
        self.est_rot = truth.rotation
        # the compiled path (MuJoCoBackend with numba): IMU sums [acc (3), gyro (3), count,
        # pending] and the estimator's constants (sim/kernels.py: imu_flush, estimator_step)
        self.imu = np.zeros(8)
        rad = np.radians(o.attitude_error_sigma_deg)
        self._consts = np.array([
            0.0, gravity, o.accel_noise_density, o.gyro_noise_density, o.accel_bias_correlation_time,
            o.accel_random_walk, o.gyro_bias_correlation_time, o.gyro_random_walk, o.attitude_error_time,
            rad[0], rad[1], rad[2], o.gyro_bias_residual, o.gps_pos_sigma, o.gps_vel_sigma,
        ])  # fmt: skip
        self._rot = np.array(truth.rotation, dtype=float)
        self._imu_out = np.zeros(6)
        # the last IMU reading, body frame: specific force (m/s^2) and rates (rad/s), as measured
        self.imu_specific_force = truth.rotation.T @ np.array([0.0, 0.0, gravity])
        self.imu_rates = truth.angular_velocity.copy()

    def sense(self, t: float, backend: Any) -> None:
        """Sample the IMU (every physics step); GPS and the filter at their rates.

        The filter consumes the mean of the IMU samples over its period, so the noise of
        that mean is drawn directly (white noise of density n averaged at rate f has
        sigma n sqrt(f)) and the biases are stepped at the filter rate.
        """
        d = backend.data
        self.acc_sum += d.qacc[0:3]
        self.gyro_sum += d.qvel[3:6]
        self.n_sum += 1
        if t - self.t_last_est >= 1.0 / self.o.estimator_rate - 1e-9:
            self._estimate_step(t, backend)

    @property
    def period(self) -> float:
        """The filter period, s."""
        return 1.0 / self.o.estimator_rate

    def estimate_compiled(self, t: float, backend: Any) -> None:
        """:meth:`_estimate_step` compiled (``kernels.estimator_step``) on the sums in ``imu``.

        The same random draws in the same order (one ``standard_normal`` call: the biases,
        the IMU noise, the attitude error, then the GPS fix when one is due), the same
        equations; equal to the numpy reference to rounding (``tests/sim/test_kernels.py``).
        """
        from payloadstl.sim import kernels

        o = self.o
        d = backend.data
        kernels.imu_flush(d.qvel, d.qacc, self.imu)
        dt = t - self.t_last_est
        self.t_last_est = t
        gps = False
        if t >= self.t_next_gps - 1e-9:
            self.t_next_gps = t + 1.0 / o.gps_rate
            gps = not (self.disturbance is not None and self.disturbance.gps_lost(t))
        z = self.rng.standard_normal(21 if gps else 15)
        c = self._consts
        c[0] = dt
        kernels.estimator_step(
            d.qpos, d.qvel, self.imu, c, z, gps, self.accel_bias.value, self.gyro_bias.value, self.att_err,
            self.x, self.P, self._rot, self.gyro_last, self._imu_out,
        )  # fmt: skip
        self.est_rot = self._rot.copy()  # an estimate handed out keeps its own matrix
        self.imu_specific_force, self.imu_rates = self._imu_out[:3].copy(), self._imu_out[3:].copy()

    def _estimate_step(self, t: float, backend: Any) -> None:
        o = self.o
        d = backend.data
        dt = t - self.t_last_est
        self.t_last_est = t
        n = max(1, self.n_sum)
        r_true = quat_to_matrix(np.asarray(d.qpos[3:7]))
        g = np.array([0.0, 0.0, -backend.params.gravity])
        ba = self.accel_bias.step(self.rng, dt)
        bg = self.gyro_bias.step(self.rng, dt)
        rate = 1.0 / dt
        acc_m = (
            r_true.T @ (self.acc_sum / n - g)
            + ba
            + self.rng.normal(0.0, o.accel_noise_density * math.sqrt(rate), 3)
        )
        gyro_m = self.gyro_sum / n + bg + self.rng.normal(0.0, o.gyro_noise_density * math.sqrt(rate), 3)
        self.imu_specific_force, self.imu_rates = acc_m, gyro_m  # the last IMU reading (body frame)
        self.acc_sum[:] = 0.0
        self.gyro_sum[:] = 0.0
        self.n_sum = 0
        # AHRS model: true attitude with a slowly varying error; rates less the estimated bias
        decay = math.exp(-dt / o.attitude_error_time)
        sig = np.radians(o.attitude_error_sigma_deg) * math.sqrt(1.0 - decay * decay)
        self.att_err = self.att_err * decay + self.rng.normal(0.0, 1.0, 3) * sig
        self.est_rot = r_true @ euler_zyx_to_matrix(*self.att_err)
        self.gyro_last = gyro_m - (1.0 - o.gyro_bias_residual) * self.gyro_bias.value
        # Kalman predict with the world specific force
        a_world = self.est_rot @ acc_m + g
        f = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
        bu = np.array([0.5 * dt * dt, dt, 0.0])
        q_acc = (o.accel_noise_density**2) * dt + (0.02**2) * dt  # plus attitude-error leakage
        qm = q_acc * np.array([[dt**2 / 4, dt / 2, 0.0], [dt / 2, 1.0, 0.0], [0.0, 0.0, 0.0]])
        qm[2, 2] = o.accel_random_walk**2 * dt
        self.x = self.x @ f.T + np.outer(a_world, bu)
        self.P = f @ self.P @ f.T + qm
        lost = self.disturbance is not None and self.disturbance.gps_lost(t)
        if t >= self.t_next_gps - 1e-9 and lost:
            self.t_next_gps = t + 1.0 / o.gps_rate  # outage: no fix, the filter dead-reckons on the IMU
        elif t >= self.t_next_gps - 1e-9:
            self.t_next_gps = t + 1.0 / o.gps_rate
            pos = d.qpos[0:3] + self.rng.normal(0.0, o.gps_pos_sigma, 3)
            vel = d.qvel[0:3] + self.rng.normal(0.0, o.gps_vel_sigma, 3)
            h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
            rm = np.diag([o.gps_pos_sigma**2, o.gps_vel_sigma**2])
            s = h @ self.P @ h.T + rm  # (3, 2, 2)
            k = self.P @ h.T @ np.linalg.inv(s)  # (3, 3, 2)
            innov = np.column_stack([pos, vel]) - self.x @ h.T  # (3, 2)
            self.x = self.x + np.einsum("aij,aj->ai", k, innov)
            self.P = (np.eye(3) - k @ h) @ self.P

    def estimate(self, t: float, truth: PayloadState) -> PayloadState:
        """The controller's view: estimated payload pose and rates; UAV attitudes exact."""
        return truth.replace_trusted(
            position=self.x[:, 0].copy(),
            velocity=self.x[:, 1].copy(),
            rotation=self.est_rot,
            angular_velocity=self.gyro_last.copy(),
        )
