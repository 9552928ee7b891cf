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


def sources_digest(modules: tuple[str, ...]) -> str:
    """SHA-256 (16 hex digits) of the sources of ``modules`` (LF line endings).

    numba's on-disk cache of a module is keyed by that module's file only: a constant or a
    kernel it takes from another module is baked into the cached code, and an edit there
    leaves the cache stale (it happened: a changed array layout gave garbage forces). Each
    cached kernel module therefore names its ``CALLEE_MODULES`` and writes their digest as
    ``CALLEES_DIGEST`` in its own source; an edit to a callee changes the digest, the test
    (``tests/test_kernel_caches.py``) says the new value, and writing it recompiles the cache.
    """
    import hashlib
    import importlib

    h = hashlib.sha256()
    for name in modules:
        module = importlib.import_module(name)
        with open(str(module.__file__), "rb") as f:
            h.update(f.read().replace(b"\r\n", b"\n"))
    return h.hexdigest()[:16]


def _c_calls() -> tuple[Any, Any]:
    """Two numba intrinsics that call a C function by its address (an int64), so that a
    kernel calls MuJoCo's or daqp's C API without a ctypes object among its arguments: numba
    types a ctypes function anew on every call (about 36 us here, 0.68), an int64 in
    nanoseconds.

    ``call_ptr2(fn, p0, p1)`` calls ``void fn(void*, void*)``; ``call_int_ptr2(fn, i, p0, p1)``
    calls ``int fn(int, void*, void*)`` and returns its value. Addresses come from ctypes
    (``ctypes.cast(f, c_void_p).value``); the caller guarantees the C signature.
    """
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    i8p = ir.IntType(8).as_pointer()
    i32 = ir.IntType(32)

    @intrinsic
    def call_ptr2(typingctx: Any, fn: Any, p0: Any, p1: Any) -> Any:
        sig = types.void(types.int64, types.int64, types.int64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p])
            target = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(target, [builder.inttoptr(args[1], i8p), builder.inttoptr(args[2], i8p)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def call_int_ptr2(typingctx: Any, fn: Any, i: Any, p0: Any, p1: Any) -> Any:
        sig = types.int64(types.int64, types.int64, types.int64, types.int64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fnty = ir.FunctionType(i32, [i32, i8p, i8p])
            target = builder.inttoptr(args[0], fnty.as_pointer())
            ret = builder.call(target, [builder.trunc(args[1], i32), builder.inttoptr(args[2], i8p),
                                        builder.inttoptr(args[3], i8p)])  # fmt: skip
            return builder.sext(ret, ir.IntType(64))

        return sig, codegen

    return call_ptr2, call_int_ptr2


if AVAILABLE:
    call_ptr2, call_int_ptr2 = _c_calls()
else:  # pragma: no cover - without numba the callers run their references

    def call_ptr2(fn: int, p0: int, p1: int) -> None:
        raise RuntimeError("call_ptr2 needs numba")

    def call_int_ptr2(fn: int, i: int, p0: int, p1: int) -> int:
        raise RuntimeError("call_int_ptr2 needs numba")


def c_address(fn: Any) -> int:
    """The address (int) of a ctypes function, for :func:`call_ptr2` / :func:`call_int_ptr2`."""
    import ctypes

    return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)


__all__ = ["AVAILABLE", "c_address", "call_int_ptr2", "call_ptr2", "njit"]
