"""numba's ``njit`` when numba is installed, else a decorator that leaves the function as it is.

numba is optional (``pip install 'payloadstl[fast]'``). Compiled modules (``sim/kernels.py``,
``control/kernels.py``, ``barriers/kernels.py``) write their hot loops once, on plain
arrays; without numba :data:`AVAILABLE` is False and their callers run the readable
reference instead.
"""

from __future__ import annotations

from typing import Any

try:  # optional: the pure-Python reference runs without it
    from numba import njit

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised on machines without numba
    AVAILABLE = False

    def njit(*args: Any, **kwargs: Any) -> Any:  # type: ignore[no-redef]
        def deco(fn: Any) -> Any:
            return fn

        return deco if not args or not callable(args[0]) else args[0]


__all__ = ["AVAILABLE", "njit"]
