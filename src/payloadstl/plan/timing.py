"""Time laws along a path: a jerk-limited rest-to-rest profile s(t), computed by Ruckig.

Ruckig (Berscheid and Kroeger, "Jerk-limited real-time trajectory generation with
arbitrary target states", RSS 2021) computes the time-optimal jerk-limited profile of one
degree of freedom, here the path parameter s (m), from rest at 0 to rest at L, under
velocity, acceleration and jerk limits; with a minimum duration it stretches the profile
to that duration. Its seven phases of constant jerk are copied into a frozen
:class:`JerkProfile`, which evaluates ``s, s', s''`` exactly (piecewise cubic, C^2) and
pickles (campaign workers return compiled barriers).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

from payloadstl.errors import BackendUnavailable, SpecError


class TimingError(SpecError):
    """No profile meets the limits in the time given (the message says what is missing)."""


@dataclass(frozen=True)
class JerkProfile:
    """``s(t)`` from ``s = 0`` at ``t0`` to ``s = length`` (m), at rest at both ends.

    ``t`` are the absolute start times (s) of the phases and the end time last;
    ``j`` the jerk of each phase (m/s^3); ``p, v, a`` the state at each phase start.
    Before ``t0`` the profile is at 0, after the end at ``length``, both at rest.
    """

    t: tuple[float, ...]
    j: tuple[float, ...]
    p: tuple[float, ...]
    v: tuple[float, ...]
    a: tuple[float, ...]
    length: float

    @property
    def t0(self) -> float:
        return self.t[0]

    @property
    def t1(self) -> float:
        return self.t[-1]

    def eval(self, t: float) -> tuple[float, float, float]:
        """``(s, s', s'')`` at time t (s): m, m/s, m/s^2."""
        if t <= self.t[0]:
            return 0.0, 0.0, 0.0
        if t >= self.t[-1]:
            return self.length, 0.0, 0.0
        k = bisect.bisect_right(self.t, t) - 1
        k = min(max(k, 0), len(self.j) - 1)
        h = t - self.t[k]
        j, a, v, p = self.j[k], self.a[k], self.v[k], self.p[k]
        return (
            p + h * (v + h * (0.5 * a + h * j / 6.0)),
            v + h * (a + 0.5 * h * j),
            a + h * j,
        )

    def sample(self, times: Any) -> tuple[Any, Any, Any]:
        """``(s, s', s'')`` at each time of an array (s): three arrays like ``times``."""
        import numpy as np

        t = np.asarray(times, dtype=float)
        knots = np.asarray(self.t)
        k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(self.j) - 1)
        h = t - knots[k]
        j, a, v, p = (np.asarray(x)[k] for x in (self.j, self.a, self.v, self.p))
        s = p + h * (v + h * (0.5 * a + h * j / 6.0))
        sd = v + h * (a + 0.5 * h * j)
        sdd = a + h * j
        before, after = t <= knots[0], t >= knots[-1]
        s = np.where(before, 0.0, np.where(after, self.length, s))
        sd = np.where(before | after, 0.0, sd)
        sdd = np.where(before | after, 0.0, sdd)
        return s, sd, sdd

    def peak(self) -> tuple[float, float]:
        """Largest speed (m/s) and acceleration magnitude (m/s^2) of the profile."""
        vmax = max(abs(x) for x in self.v)
        amax = max(abs(x) for x in self.a)
        for k, j in enumerate(self.j):  # speed peaks where the acceleration crosses 0
            if j != 0.0:
                h = -self.a[k] / j
                if 0.0 < h < self.t[k + 1] - self.t[k]:
                    vmax = max(vmax, abs(self.v[k] + h * (self.a[k] + 0.5 * h * j)))
        return vmax, amax


def _ruckig() -> Any:
    try:
        import ruckig
    except ImportError:
        raise BackendUnavailable(
            "timing a path needs the ruckig package: pip install ruckig (or pip install 'payloadstl[plan]')"
        ) from None
    return ruckig


def rest_to_rest(
    length: float,
    t0: float,
    max_velocity: float,
    max_acceleration: float,
    max_jerk: float,
    duration: float | None = None,
) -> JerkProfile:
    """The jerk-limited profile over ``length`` (m) starting at ``t0`` (s).

    With ``duration`` (s) the profile is stretched to last exactly that long (Ruckig's
    minimum duration); without it, it is the time-optimal one.

    Raises
    ------
    TimingError
        When Ruckig finds no profile (the message names the limits).
    """
    if not (length >= 0 and math.isfinite(length)):
        raise TimingError(f"path length must be finite and >= 0, got {length!r}")
    if duration is not None and not (duration >= 0 and math.isfinite(duration)):
        raise TimingError(f"duration must be finite and >= 0, got {duration!r}")
    if length < 1e-9:
        end = t0 + (duration or 0.0)
        return JerkProfile((t0, max(end, t0 + 1e-9)), (0.0,), (0.0,), (0.0,), (0.0,), 0.0)
    rk = _ruckig()
    inp = rk.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [max_velocity], [max_acceleration], [max_jerk]
    if duration is not None:
        inp.minimum_duration = float(duration)
    traj = rk.Trajectory(1)
    try:
        result = rk.Ruckig(1).calculate(inp, traj)
    except ValueError as exc:  # an error code the binding has no name for (invalid input)
        result = str(exc)
    if result not in (rk.Result.Working, rk.Result.Finished):
        raise TimingError(
            f"no jerk-limited profile over {length:.2f} m with v <= {max_velocity:.2f} m/s, "
            f"a <= {max_acceleration:.2f} m/s^2, j <= {max_jerk:.2f} m/s^3 ({result})"
        )
    prof = traj.profiles[0][0]
    times = [t0]
    for dt in prof.t:
        times.append(times[-1] + float(dt))
    return JerkProfile(
        tuple(times),
        tuple(float(x) for x in prof.j),
        tuple(float(x) for x in prof.p[:-1]),
        tuple(float(x) for x in prof.v[:-1]),
        tuple(float(x) for x in prof.a[:-1]),
        float(length),
    )


def minimum_time(length: float, max_velocity: float, max_acceleration: float, max_jerk: float) -> float:
    """The time-optimal duration (s) over ``length`` (m) from rest to rest under the limits."""
    prof = rest_to_rest(length, 0.0, max_velocity, max_acceleration, max_jerk)
    return prof.t1 - prof.t0


#: Time over which a lateral acceleration is averaged when a curve caps the speed, s: a burst
#: shorter than the payload's response moves it by at most (excess) t^2 / 2 off the centre.
LATERAL_AVERAGE = 0.5


def curve_speed_cap(
    u: Any,
    kappa: Any,
    max_velocity: float,
    max_acceleration: float,
    max_jerk: float,
    average: float = LATERAL_AVERAGE,
    step: float = 0.02,
) -> float:
    """The largest speed cap (m/s) whose quickest profile keeps the lateral acceleration in budget.

    Along a curve of curvature ``kappa`` (1/m) sampled at parameters ``u`` (m, from 0 to
    the length), the lateral acceleration is ``kappa(s) s'^2``. A single cap
    ``sqrt(a / max kappa)`` keeps it within ``max_acceleration`` everywhere but crawls the
    whole leg for one sharp bend, often near an end where the profile is slow anyway. Here
    the cap is the largest (bisection, to 1 %) for which the quickest profile's lateral
    acceleration, averaged over ``average`` seconds, stays within ``max_acceleration``;
    never below the single cap, never above ``max_velocity``.
    """
    import numpy as np

    u, kappa = np.asarray(u, dtype=float), np.asarray(kappa, dtype=float)
    length = float(u[-1])
    k_max = float(kappa.max()) if kappa.size else 0.0
    floor = max_velocity if k_max <= 1e-9 else min(max_velocity, math.sqrt(max_acceleration / k_max))
    if floor >= max_velocity or length < 1e-9:
        return floor
    width = max(1, round(average / step))

    def ok(v: float) -> bool:
        prof = rest_to_rest(length, 0.0, v, max_acceleration, max_jerk)
        times = np.arange(0.0, prof.t1 + step, step)
        s, sd, _ = prof.sample(times)
        lateral = np.interp(s, u, kappa) * sd * sd
        if lateral.size > width:
            c = np.concatenate([[0.0], np.cumsum(lateral)])
            lateral = (c[width:] - c[:-width]) / width
        return bool(lateral.max() <= max_acceleration * (1 + 1e-9))

    if ok(max_velocity):
        return max_velocity
    lo, hi = floor, max_velocity
    while hi - lo > 0.01 * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
