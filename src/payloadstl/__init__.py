"""payloadstl: multi-UAV payload transport under Signal Temporal Logic missions."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
