"""The HOCBF quadratic program for the double integrator ``r'' = v`` (relative degree 2).

With ``b(r, t)`` the mission barrier, ``b' = grad b . r' + b_t`` and
``b'' = r'^T H r' + grad b . v + 2 r' . grad b_t + b_tt`` (every term exact; the paper
drops the mixed ``2 r' . grad b_t``, kept here unless ``mixed_terms = False``),
the HOCBF with class-K functions alpha_1, alpha_2 is::

    psi_1 = b' + alpha_1(b),      psi_1' + alpha_2(psi_1) >= delta

which is linear in v. The CQP is::

    min_{v, s}  (v - v_nom)^T Q (v - v_nom) + rho s^2 + rho_1 s
    s.t.        grad b . v + s >= delta - r'^T H r' - 2 r' . grad b_t - b_tt
                                  - alpha_1'(b) b' - alpha_2(psi_1)
                -a_max <= v_i <= a_max,    s >= 0

solved with daqp (model set up once, data updated each step, exit flag checked); when
the box-clipped nominal already meets the row the solver is skipped (that point is then
the exact optimum: the cost is diagonal, so clipping minimises it over the box). The
linear slack weight ``rho_1`` makes the penalty exact: the slack is 0 whenever the row
can be met inside the acceleration box, so a positive slack marks a truly infeasible
step (counted in the run summary), not a soft trade-off.
``alpha = "linear"`` (default) uses ``alpha_i(s) = k_i s``; ``"square"`` is the paper's
``alpha_i(s) = s^2``, which gives no push back once b < 0 (docs/controller.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.compose import BarrierValue
from payloadstl.errors import BackendUnavailable, ScenarioError
from payloadstl.registry import Registry

BIG = 1e30
#: QPResult.status of a step whose row no v in the box can meet (least-violation direction).
INFEASIBLE = 3
#: Components of the row's gradient above this share of |g| saturate in the least-violation command.
SAT = 0.2


@dataclass(frozen=True)
class HOCBFOptions:
    """Constraint and cost settings (k in 1/s, delta in m/s^2, rho dimensionless weight)."""

    alpha: str = "linear"
    k1: float = 2.0
    k2: float = 2.0
    margin: float = 0.2
    slack_weight: float = 1e5
    slack_weight_linear: float = 1e4
    mixed_terms: bool = True
    #: an infeasible row gives the continuous least-violation command (False: the QP's corner)
    continuous_infeasible: bool = True
    #: bound on the acceleration error |r'' - v| (m/s^2) the row must survive: the row is
    #: tightened by ``robust |grad b|`` (a robust CBF, Jankovic 2018; with an observer's
    #: error bound, Das and Murray 2022)
    robust: float = 0.0

    def __post_init__(self) -> None:
        if self.alpha not in CLASS_K:
            raise ScenarioError(f"controller.alpha must be {CLASS_K.describe()}, got {self.alpha!r}")


@dataclass(frozen=True)
class QPResult:
    """Solution of one control step.

    ``status``: daqp's exit flag (1 optimal; 2 soft-optimal; < 0 failure, then ``v`` is
    the clipped nominal), or :data:`INFEASIBLE` (3) when no v in the box meets the row and
    ``v`` is the least-violation direction; ``slack`` >= 0 m/s^2 is how much the HOCBF row
    was relaxed.
    """

    v: tuple[float, float, float]
    slack: float
    status: int
    solve_us: float
    psi1: float
    row: tuple[float, float, float, float]  # (grad b, rhs)


ClassK = Callable[[float, float], tuple[float, float]]

#: Class-K functions ``(k, s) -> (alpha(s), alpha'(s))`` by the name ``controller.alpha`` takes.
CLASS_K: Registry[ClassK] = Registry("class-K function")


def _linear(k: float, s: float) -> tuple[float, float]:
    return k * s, k


def _square(k: float, s: float) -> tuple[float, float]:
    return s * s, 2.0 * s


CLASS_K.register("linear", _linear, "alpha(s) = k s (k = controller.k1, k2)")
CLASS_K.register("square", _square, "alpha(s) = s^2, the paper's (no push back once b < 0)")


def hocbf_row(
    bv: BarrierValue, rdot: tuple[float, float, float], opts: HOCBFOptions
) -> tuple[tuple[float, float, float], float, float]:
    """(grad b (3,), rhs, psi_1): the constraint ``grad b . v >= rhs`` before slack."""
    vx, vy, vz = rdot
    gx, gy, gz = bv.grad
    hxx, hyy, hzz, hxy, hxz, hyz = bv.hess
    quad = (
        hxx * vx * vx + hyy * vy * vy + hzz * vz * vz + 2.0 * (hxy * vx * vy + hxz * vx * vz + hyz * vy * vz)
    )
    mixed = 2.0 * (vx * bv.grad_t[0] + vy * bv.grad_t[1] + vz * bv.grad_t[2]) if opts.mixed_terms else 0.0
    bdot = gx * vx + gy * vy + gz * vz + bv.b_t
    alpha = CLASS_K.get(opts.alpha)
    a1, da1 = alpha(opts.k1, bv.b)
    psi1 = bdot + a1
    a2, _ = alpha(opts.k2, psi1)
    rhs = opts.margin - quad - mixed - bv.b_tt - da1 * bdot - a2
    if opts.robust > 0.0:
        rhs += opts.robust * math.sqrt(gx * gx + gy * gy + gz * gz)
    return (gx, gy, gz), rhs, psi1


class HOCBFQP:
    """The per-step CQP with a persistent daqp workspace.

    Parameters
    ----------
    options : HOCBFOptions
    accel_limit : float
        Box on each component of v, m/s^2.
    weights : (3,) floats, optional
        Diagonal of Q.
    """

    def __init__(
        self, options: HOCBFOptions, accel_limit: float, weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ) -> None:
        try:
            import daqp
        except ImportError:
            raise BackendUnavailable("the QP solver daqp is not installed: pip install daqp") from None
        if not (accel_limit > 0 and math.isfinite(accel_limit)):
            raise ScenarioError(f"acceleration limit must be positive, got {accel_limit!r}")
        self.options = options
        self.accel_limit = float(accel_limit)
        self.q = np.asarray(weights, dtype=float)
        self._h = np.diag(np.concatenate([2.0 * self.q, [2.0 * options.slack_weight]]))
        self._f = np.array([0.0, 0.0, 0.0, options.slack_weight_linear])
        self._a = np.zeros((1, 4))
        a = self.accel_limit
        self._bu = np.array([a, a, a, BIG, BIG])
        self._bl = np.array([-a, -a, -a, 0.0, -BIG])
        self._model = daqp.Model()
        flag, _ = self._model.setup(self._h, self._f, self._a, self._bu, self._bl)
        if flag < 0:
            raise ScenarioError(f"daqp setup failed with exit flag {flag}")

    def solve(
        self, bv: BarrierValue, rdot: tuple[float, float, float], v_nom: tuple[float, float, float]
    ) -> QPResult:
        """Minimum-deviation v (world, m/s^2) that keeps the HOCBF row, with slack if needed."""
        t0 = time.perf_counter()
        a = self.accel_limit
        # the box-clipped nominal minimises the (diagonal) cost over the box; with no active
        # barrier, or when it also meets the row with zero slack, it is the exact solution
        cx = min(a, max(-a, v_nom[0]))
        cy = min(a, max(-a, v_nom[1]))
        cz = min(a, max(-a, v_nom[2]))
        if not bv.active:
            return QPResult(
                (cx, cy, cz), 0.0, 1, (time.perf_counter() - t0) * 1e6, math.inf, (0.0, 0.0, 0.0, -BIG)
            )
        grad, rhs, psi1 = hocbf_row(bv, rdot, self.options)
        if grad[0] * cx + grad[1] * cy + grad[2] * cz >= rhs:
            return QPResult((cx, cy, cz), 0.0, 1, (time.perf_counter() - t0) * 1e6, psi1, (*grad, rhs))
        gx, gy, gz = grad
        gnorm = math.sqrt(gx * gx + gy * gy + gz * gz)
        if self.options.continuous_infeasible and gnorm > 0.0 and a * (abs(gx) + abs(gy) + abs(gz)) < rhs:
            # no v in the box meets the row. The least violation over the box is the corner
            # a sign(g), which flips whenever a component of g crosses 0; this is its
            # continuous version: components with |g_i| >= SAT |g| go to the box face,
            # smaller ones in proportion (continuous in g, close to the corner's g . v)
            k = a / (SAT * gnorm)
            v = (min(a, max(-a, gx * k)), min(a, max(-a, gy * k)), min(a, max(-a, gz * k)))
            slack = rhs - (gx * v[0] + gy * v[1] + gz * v[2])
            return QPResult(v, slack, INFEASIBLE, (time.perf_counter() - t0) * 1e6, psi1, (*grad, rhs))
        f, q = self._f, self.q
        f[0], f[1], f[2] = -2.0 * q[0] * v_nom[0], -2.0 * q[1] * v_nom[1], -2.0 * q[2] * v_nom[2]
        self._a[0, 0], self._a[0, 1], self._a[0, 2], self._a[0, 3] = grad[0], grad[1], grad[2], 1.0
        self._bl[4] = rhs
        self._model.update(f=f, A=self._a, blower=self._bl)
        x, _, flag, _ = self._model.solve()
        solve_us = (time.perf_counter() - t0) * 1e6
        if flag < 0 or not np.all(np.isfinite(x)):
            return QPResult((cx, cy, cz), math.nan, int(flag), solve_us, psi1, (*grad, rhs))
        return QPResult(
            (float(x[0]), float(x[1]), float(x[2])),
            max(0.0, float(x[3])),
            int(flag),
            solve_us,
            psi1,
            (*grad, rhs),
        )


def acceleration_limit(
    total_max_thrust: float, total_mass: float, gravity: float, authority: float = 0.6
) -> float:
    """Per-axis box on the payload acceleration that the rotors can always deliver, m/s^2.

    Keeps ``m_T |g + a| <= authority * T_max`` at every corner of the box
    (``|a_i| <= a``), leaving ``1 - authority`` of the thrust for the attitude loops,
    and at least 30 % of g of thrust when accelerating down.
    """
    k = authority * total_max_thrust / total_mass
    disc = 3.0 * k * k - 2.0 * gravity * gravity
    if disc <= 0 or k <= gravity:
        raise ScenarioError(
            f"the rotors cannot lift the system with margin: {authority:.0%} of {total_max_thrust:.1f} N "
            f"is below the weight {total_mass * gravity:.1f} N"
        )
    up = (-gravity + math.sqrt(disc)) / 3.0
    return min(up, 0.7 * gravity)
