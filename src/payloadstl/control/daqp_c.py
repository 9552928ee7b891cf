"""daqp's C API, called from compiled code: a least-distance problem (LDP) solved in place.

The Python wrapper ``daqp.Model`` copies its arguments into memoryviews and its results
into new arrays on every call (about 4 us per step here), and an ``update`` with a new
``H`` refactorises it. The force QP (:mod:`payloadstl.control.force_qp`) instead writes its
problem as an LDP, ``min 1/2 |z|^2  s.t.  bl <= [z_s; M z] <= bu`` (no ``H``, no ``f``: daqp
forms nothing), into arrays this workspace points to, and a numba kernel calls
``daqp_update_ldp`` and ``daqp_solve`` directly (:func:`payloadstl.control.kernels.force_ldp`).

The structs are daqp's public API (``api.h``, ``types.h`` of daqp 0.11): ``DAQPProblem`` and
``DAQPResult`` are written here; the workspace is opaque, allocated as daqp's own wrapper
does (zeroed, then ``setup_daqp_main``), and checked after set-up
(its first fields are the problem pointer and its sizes). Anything that does not match --
another daqp build, a missing symbol -- makes :func:`load` return None and the caller
keeps ``daqp.Model``. The workspace's C memory is freed when the object is collected.
"""

from __future__ import annotations

import ctypes
import weakref
from importlib import metadata
from typing import Any

import numpy as np

from payloadstl.jit import c_address

#: daqp's update flags (constants.h)
UPDATE_M = 2
UPDATE_D = 8
#: byte size reserved for the opaque DAQPWorkspace (daqp 0.11's is under 600 bytes)
_WORKSPACE_BYTES = 4096


class _Problem(ctypes.Structure):
    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),
        ("ms", ctypes.c_int),
        ("H", ctypes.c_void_p),
        ("f", ctypes.c_void_p),
        ("A", ctypes.c_void_p),
        ("bupper", ctypes.c_void_p),
        ("blower", ctypes.c_void_p),
        ("sense", ctypes.c_void_p),
        ("break_points", ctypes.c_void_p),
        ("nh", ctypes.c_int),
        ("problem_type", ctypes.c_int),
    ]


class _Result(ctypes.Structure):
    _fields_ = [
        ("x", ctypes.c_void_p),
        ("lam", ctypes.c_void_p),
        ("fval", ctypes.c_double),
        ("soft_slack", ctypes.c_double),
        ("exitflag", ctypes.c_int),
        ("iter", ctypes.c_int),
        ("nodes", ctypes.c_int),
        ("solve_time", ctypes.c_double),
        ("setup_time", ctypes.c_double),
    ]


#: byte offset of DAQPResult.exitflag, read by the kernel from an int32 view of the result
EXITFLAG_INT32 = _Result.exitflag.offset // 4

_LIB: list[Any] = []


def _library() -> Any:
    """The daqp extension module as a C library with typed entry points, or None."""
    if not _LIB:
        lib = None
        try:
            import daqp

            cand = ctypes.CDLL(daqp.__file__)
            cand.setup_daqp_main.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
            cand.setup_daqp_main.restype = ctypes.c_int
            cand.daqp_update_ldp.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
            cand.daqp_update_ldp.restype = ctypes.c_int
            cand.daqp_solve.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
            cand.daqp_solve.restype = None
            cand.free_daqp_workspace.argtypes = [ctypes.c_void_p]
            cand.free_daqp_workspace.restype = None
            cand.free_daqp_ldp.argtypes = [ctypes.c_void_p]
            cand.free_daqp_ldp.restype = None
            version = tuple(int(p) for p in metadata.version("daqp").split(".")[:2])
            # the layouts above are 0.11's: another minor version (0.12 is published) keeps its
            # own structs, and goes through daqp.Model (the world QP) instead of the C path
            lib = cand if version == (0, 11) else None
        except (ImportError, OSError, AttributeError, ValueError, metadata.PackageNotFoundError):
            lib = None
        _LIB.append(lib)
    return _LIB[0]


def _free(lib: Any, work: np.ndarray) -> None:
    address = work.ctypes.data
    lib.free_daqp_workspace(address)
    lib.free_daqp_ldp(address)


class DaqpLdp:
    """One LDP's daqp workspace over caller-owned arrays (the kernel writes them in place).

    Parameters
    ----------
    m_mat : ndarray, (m - ms, n), C order
        The general rows ``M``.
    bu, bl : ndarray, (m,)
        Upper and lower bounds: the first ``ms`` on ``z[:ms]``, then on ``M z``.
    ms : int
        Number of simple bounds.
    """

    def __init__(self, lib: Any, m_mat: np.ndarray, bu: np.ndarray, bl: np.ndarray, ms: int) -> None:
        self.lib = lib
        n = m_mat.shape[1]
        m = bu.size
        self.m_mat, self.bu, self.bl = m_mat, bu, bl
        self.sense = np.zeros(m, dtype=np.intc)
        self.z = np.zeros(n)
        self.lam = np.zeros(m)
        self.problem = _Problem(n, m, ms, None, None, m_mat.ctypes.data, bu.ctypes.data, bl.ctypes.data,
                                self.sense.ctypes.data, None, 0, 0)  # fmt: skip
        self.result_buf = np.zeros(ctypes.sizeof(_Result) // 8 + 1)
        self.result = _Result.from_buffer(self.result_buf)  # type: ignore[arg-type]  # an ndarray is a buffer
        self.result.x = self.z.ctypes.data
        self.result.lam = self.lam.ctypes.data
        self.result_i32 = self.result_buf.view(np.int32)
        self.work = np.zeros(_WORKSPACE_BYTES // 8)
        self.work_address = self.work.ctypes.data
        self.problem_address = ctypes.addressof(self.problem)
        self.result_address = self.result_buf.ctypes.data
        #: what the kernel reads (int64): workspace, problem, result, set up (1/0), and the
        #: addresses of ``daqp_update_ldp`` and ``daqp_solve`` (``jit.call_int_ptr2``/``call_ptr2``)
        calls = (c_address(lib.daqp_update_ldp), c_address(lib.daqp_solve))
        self.addresses = np.array([self.work_address, self.problem_address, self.result_address, 0, *calls],
                                  dtype=np.int64)  # fmt: skip
        # daqp's frees check their pointers (NULL after a free): safe on a zeroed workspace,
        # on one whose set-up failed (daqp cleans it up), and on a live one
        weakref.finalize(self, _free, lib, self.work)

    def setup(self) -> int:
        """daqp's set-up on the arrays as they are now, then its first solve; daqp's exit flag.

        Negative: the set-up failed (daqp has cleaned the workspace up: it may be set up
        again), or -100: the workspace is not laid out as this module expects (unusable).
        daqp allocates its default settings itself (and frees them if the set-up fails).
        """
        lib, address = self.lib, self.work_address
        setup_time = ctypes.c_double(0.0)
        flag = int(lib.setup_daqp_main(self.problem_address, address, ctypes.addressof(setup_time), 0))
        if flag < 0:
            return flag
        head = self.work[:3].view(np.int32)  # DAQPProblem* qp; int n, m, ms
        p = self.problem
        qp_pointer = int(self.work[:1].view(np.uint64)[0])
        if qp_pointer != self.problem_address or tuple(head[2:5]) != (p.n, p.m, p.ms):
            return -100
        lib.daqp_solve(self.result_address, address)
        self.addresses[3] = 1
        return int(self.result.exitflag)

    @property
    def ready(self) -> bool:
        """Whether daqp is set up (the kernel then updates and solves it itself)."""
        return bool(self.addresses[3])


def load(m_mat: np.ndarray, bu: np.ndarray, bl: np.ndarray, ms: int) -> DaqpLdp | None:
    """A :class:`DaqpLdp` over these arrays, or None when daqp's C API cannot be used."""
    lib = _library()
    return None if lib is None else DaqpLdp(lib, m_mat, bu, bl, ms)


__all__ = ["EXITFLAG_INT32", "UPDATE_D", "UPDATE_M", "DaqpLdp", "load"]
