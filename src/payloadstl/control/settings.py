"""The ``[controller]`` section of a scenario: HOCBF, QP, nominal and allocation settings."""

from __future__ import annotations

from dataclasses import dataclass

from payloadstl.control.allocation import ALLOCATIONS, AttitudeGains
from payloadstl.control.hocbf_qp import CLASS_K, HOCBFOptions
from payloadstl.control.mission import CommandLimits
from payloadstl.control.nominal import NOMINALS, NominalOptions
from payloadstl.schema import setting

# ---------------------------------------------------------------- the controller's policy
# Constants the flight set-up applies to every scenario (not settings a scenario writes):
# each is a measured choice, documented where it was measured.

#: Share of ``g tan(max_lean)`` a tube may be timed with when the reference tilts (measured:
#: tubes at 1.8 m/s^2, half of it for the paper's system, ended outside their stop in a
#: tenth of the generated missions; the tilt lags the plan on tall rods).
TILT_SHARE = 0.6
#: With a relative margin, the floor delta / (k1 k2) is at most this share of the smallest
#: peak of b (docs/controller.md, the relative margin).
MARGIN_SHARE = 0.2
#: The envelope (implicit safety rows) lies this far beyond everything the mission names, m.
ENVELOPE_MARGIN = 10.0
#: The ground row keeps the payload's centre at least this high when the mission allows, m.
GROUND_CLEARANCE = 0.3
#: The spec's safety rows keep this much inside their sets (m): the rows act on the estimate,
#: the verdict on the truth (GPS noise is 2-5 cm); a row whose start lies within it pushes out.
SAFETY_MARGIN = 0.05
#: Least half-width of the force QP's trust region around the nominal, m/s^2 (a heavy system's
#: level capability, 0.6 m/s^2 for n3-heavy, left the rows no room: 9 s of recovery).
TRUST_FLOOR = 1.0

_H = HOCBFOptions
_N = NominalOptions
_A = AttitudeGains


@dataclass(frozen=True)
class ControllerSection:
    """``[controller]``: the 50 Hz mission controller (docs/controller.md)."""

    rate_hz: float = setting(50.0, "control rate (zero-order hold between steps)", unit="Hz", ge=1, le=1000)
    alpha: str = setting(_H.alpha, "class-K functions alpha_1, alpha_2", choices=CLASS_K.names)
    k1: float = setting(_H.k1, "gain of alpha_1 (linear alpha)", unit="1/s", gt=0)
    k2: float = setting(_H.k2, "gain of alpha_2 (linear alpha)", unit="1/s", gt=0)
    margin: float = setting(_H.margin, "delta, the HOCBF constraint margin", unit="m/s^2", ge=0)
    relative_margin: bool = setting(
        True, "synthesised Gamma, linear alpha: delta = min(margin, 0.2 k1 k2 b_peak) (docs/controller.md)"
    )
    slack_weight: float = setting(_H.slack_weight, "rho, weight of the squared slack", gt=0)
    mixed_terms: bool = setting(_H.mixed_terms, "keep 2 r' . grad b_t (false drops it, as the paper's H)")
    nominal: str = setting(_N.kind, "nominal acceleration the QP stays closest to", choices=NOMINALS.names)
    kp: float = setting(_N.kp, "PD nominal: position gain", unit="1/s^2", ge=0)
    kd: float = setting(_N.kd, "damped and PD nominal: velocity gain", unit="1/s", ge=0)
    max_nominal_accel: float = setting(_N.max_accel, "cap on the PD nominal's pull", unit="m/s^2", gt=0)
    allocation: str = setting("6dof", "payload acceleration -> UAV forces", choices=ALLOCATIONS.names)
    attitude_kp: float = setting(
        _A.kp,
        "6dof: payload attitude PD stiffness (angular acceleration per rad)",
        unit="1/s^2",
        gt=0,
        le=1000,
    )
    attitude_kd: float = setting(_A.kd, "6dof: payload attitude PD damping", unit="1/s", ge=0, le=1000)
    lean_time: float = setting(
        3.0,
        "6dof: time constant of the attitude reference leaning against the thrust-differential torque "
        "(0: always level; docs/controller.md)",
        unit="s",
        ge=0,
        le=600,
    )
    max_lean: float = setting(20.0, "6dof: largest lean of the attitude reference", unit="deg", ge=0, le=45)
    tilt_time: float = setting(
        0.2,
        "force QP, 6dof: time constant of the attitude reference's tilt toward a moving tube's planned "
        "acceleration, 0.5 s ahead (accelerating without a thrust differential, as a quadrotor; 0: off, "
        "and tubes are timed with the level capability; docs/controller.md)",
        unit="s",
        ge=0,
        le=60,
    )
    accel_limit: float = setting(
        0.0, "box on each component of v", unit="m/s^2", gt=0, zero_means="derived from the rotor limits"
    )
    authority: float = setting(0.6, "share of the total thrust the acceleration box may use", gt=0, le=1)
    uav_authority: float = setting(
        0.9,
        "share of each UAV's thrust its force may use (force QP bound; acceleration QP: v scaled down)",
        gt=0,
        le=1,
    )
    min_lift: float = setting(
        0.25,
        "each UAV's upward force is kept at least this share of its hover share (force QP bound)",
        ge=0,
        le=0.9,
    )
    max_jerk: float = setting(
        30.0, "slew limit of v on infeasible and recovery steps", unit="m/s^3", gt=0, le=10000
    )
    recovery_after: float = setting(
        0.5, "b negative this long starts recovery (back into the safe set)", unit="s", gt=0
    )
    observer_time: float = setting(
        1.0,
        "disturbance observer time constant (0: off): estimates r'' - v and cancels it (docs/controller.md)",
        unit="s",
        ge=0,
        le=60,
    )
    disturbance_rate: float = setting(
        0.0,
        "assumed bound L on the rate of the lumped disturbance: the HOCBF row is tightened by "
        "|grad b| observer_time L, the observer's steady error bound (0: not robustified)",
        unit="m/s^3",
        ge=0,
        le=100,
    )
    qp: str = setting(
        "force",
        "force: one QP over the UAV forces within their limits (thrust interval, tilt cone, rate); "
        "acceleration: the QP over the payload acceleration, then the allocation (docs/controller.md)",
        choices=("force", "acceleration"),
    )
    max_tilt: float = setting(
        35.0, "force QP: largest tilt of each UAV's force from the vertical", unit="deg", gt=5, le=80
    )
    max_force_rate: float = setting(
        60.0, "force QP: largest change of each UAV force component per second", unit="N/s", gt=0, le=1e5
    )
    max_force_turn: float = setting(
        2.0, "force QP: largest turn rate of each UAV force's direction", unit="rad/s", gt=0, le=100
    )
    turn_full_lift: float = setting(
        1.0,
        "force QP: below this share of its hover force a UAV's force direction turns proportionally "
        "slower than max_force_turn (its torque room is a share of its thrust); 0 turns at max_force_turn "
        "at any force (the constant rate of earlier versions)",
        ge=0,
        le=10,
    )
    safety_rows: bool = setting(
        True, "force QP: implicit HOCBF rows for the ground and an envelope around the mission, always kept"
    )
    graceful: bool = setting(
        True,
        "graceful infeasibility: continuous least-violation, slew limit, recovery, thrust priority "
        "(false: the paper's plain QP output)",
    )

    @property
    def force_qp(self) -> bool:
        """Whether the flight uses the force QP (``qp = "force"`` and ``graceful``)."""
        return self.graceful and self.qp == "force"

    def hocbf(self) -> HOCBFOptions:
        """The QP's constraint and cost settings."""
        return HOCBFOptions(
            alpha=self.alpha,
            k1=self.k1,
            k2=self.k2,
            margin=self.margin,
            slack_weight=self.slack_weight,
            mixed_terms=self.mixed_terms,
            continuous_infeasible=self.graceful,
            robust=self.observer_error_bound(),
        )

    def observer_error_bound(self) -> float:
        """Bound on |r'' - v| with the observer on (m/s^2): ``observer_time * disturbance_rate``.

        For the first-order observer ``d_hat' = (d - d_hat) / tau`` the error obeys
        ``e' = -e / tau + d'``, so ``|d'| <= L`` keeps ``|e| <= max(|e(0)|, tau L)``.
        """
        if not self.graceful or self.observer_time <= 0.0:
            return 0.0
        return self.observer_time * self.disturbance_rate

    def command_limits(self) -> CommandLimits:
        """Slew limit and recovery timing of the command."""
        return CommandLimits(
            max_jerk=self.max_jerk,
            recovery_after=self.recovery_after,
            enabled=self.graceful,
            observer_time=self.observer_time,
        )

    def nominal_options(self) -> NominalOptions:
        """The nominal controller's settings."""
        return NominalOptions(kind=self.nominal, kp=self.kp, kd=self.kd, max_accel=self.max_nominal_accel)
