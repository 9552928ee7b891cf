"""Feedback linearisation of the payload position and allocation to UAV forces.

With ``ubar_i = R0^T F_i`` (UAV forces in payload axes) the payload's world acceleration
is ``r0'' = d(x) + Delta(x) ubar`` with (docs/model.md, paper eq. r_b_delta)::

    d(x)     = R0 (P11 b0_top + P12 b0_bottom),     Delta(x) = R0 (P11 S1 + P12 S2),
    [P11 P12] = first three rows of M^-1,  S1 = [I ... I],  S2 = [hat(s_1) ... hat(s_N)].

The allocations that turn a desired payload acceleration into UAV forces are control
laws: :mod:`payloadstl.control.allocation`.
"""

from __future__ import annotations

import math

import numpy as np

from payloadstl.model.payload import PayloadModel, PayloadState


def drift_and_gain(model: PayloadModel, state: PayloadState) -> tuple[np.ndarray, np.ndarray]:
    """``(d(x) (3,), Delta(x) (3, 3N))`` with ``r0'' = d + Delta ubar`` (world frame)."""
    minv_top = model.mass_matrix_inv[:3]
    r = state.rotation
    d = r @ (minv_top @ model.b0(state))
    delta = r @ (minv_top @ model.B)
    return d, delta


def tilt_deg(state: PayloadState) -> float:
    """Angle between the payload's z axis and the world vertical, degrees."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(state.rotation[2, 2])))))
