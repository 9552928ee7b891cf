"""Every numba-cached kernel module names the modules it bakes in; their digest is written in it."""

from __future__ import annotations

import importlib

import pytest

from payloadstl.jit import sources_digest

CACHED = ("payloadstl.control.kernels", "payloadstl.barriers.kernels", "payloadstl.sim.kernels",
          "payloadstl.control.fused")  # fmt: skip


@pytest.mark.parametrize("name", CACHED)
def test_a_cached_kernel_module_carries_its_callees_digest(name):
    module = importlib.import_module(name)
    now = sources_digest(module.CALLEE_MODULES)
    assert now == module.CALLEES_DIGEST, (
        f"{', '.join(module.CALLEE_MODULES)} changed: set CALLEES_DIGEST = {now!r} in {module.__file__} "
        "(numba's cache of that module would keep the old code)"
    )
