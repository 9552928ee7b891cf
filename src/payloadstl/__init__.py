"""payloadstl: multi-UAV payload transport under Signal Temporal Logic missions."""

from __future__ import annotations

from payloadstl import prebuilt as _prebuilt

__version__ = "0.1.0"

#: the shipped compiled kernels put where numba reads them, before numba is imported
#: (its CPU target is read once): see :mod:`payloadstl.prebuilt`
PREBUILT = _prebuilt.prepare()

__all__ = ["PREBUILT", "__version__"]
