"""STL -> time-varying barrier functions: temporal templates, terms, composition, compiler."""

from __future__ import annotations

from payloadstl.barriers.compose import BarrierValue, CompositeBarrier
from payloadstl.barriers.synthesis import SynthesisOptions, compile_spec
from payloadstl.barriers.temporal import Constant, Exponential, Linear, SmoothStep, smoothstep
from payloadstl.barriers.terms import BallTerm, HalfSpaceTerm, OutsideBallTerm, Term

__all__ = [
    "BallTerm",
    "BarrierValue",
    "CompositeBarrier",
    "Constant",
    "Exponential",
    "HalfSpaceTerm",
    "Linear",
    "OutsideBallTerm",
    "SmoothStep",
    "SynthesisOptions",
    "Term",
    "compile_spec",
    "smoothstep",
]
