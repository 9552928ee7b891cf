"""Physics of the multi-UAV payload system (z-up world frame, SI units)."""

from __future__ import annotations

from payloadstl.model.payload import PayloadModel, PayloadState

__all__ = ["PayloadModel", "PayloadState"]
