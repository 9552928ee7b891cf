"""Robustness against RTAMT, against the definitions, and the Boolean verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payloadstl.errors import SpecError
from payloadstl.stl import (
    parse,
    robustness,
    robustness_signal,
    robustness_signals,
    satisfaction_signal,
    window_reduce,
)
from payloadstl.stl.robustness import _until_unbounded, sliding_reduce
from payloadstl.stl.rtamt_bridge import rtamt_robustness_signal

from stl_reference import formulas, nonuniform_traces, ref_rho, ref_sat, uniform_traces

rtamt = pytest.importorskip("rtamt")

RTAMT_EXAMPLES = {"count": 0}


def _same(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    with np.errstate(invalid="ignore"):
        err = np.abs(np.where(both_inf, 0.0, a - b))
        scale = np.maximum(1.0, np.abs(np.where(both_inf, 0.0, b)))
    return bool(np.all(both_inf | (err <= tol * scale)))


@settings(max_examples=260, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(rtamt_safe=True), uniform_traces(min_len=2))  # RTAMT fails on 1 sample
def test_equals_rtamt_discrete_offline(formula, trace):
    """The robustness signal equals RTAMT's at every sample, to 1e-9."""
    ours = robustness_signal(formula, trace)
    ref = rtamt_robustness_signal(formula, trace)
    RTAMT_EXAMPLES["count"] += 1
    assert _same(ours, ref), f"{formula}\nours {ours}\nrtamt {ref}"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(rtamt_safe=True, step=0.5), uniform_traces(step=0.5, min_len=2))
def test_equals_rtamt_half_second_sampling(formula, trace):
    """Same with a 0.5 s sampling period (bounds are multiples of it)."""
    assert _same(robustness_signal(formula, trace), rtamt_robustness_signal(formula, trace))


@settings(max_examples=200, deadline=None)
@given(formulas(rtamt_safe=False), nonuniform_traces())
def test_equals_definitions_on_nonuniform_time(formula, trace):
    """Non-uniform time stamps: equal to a direct O(n^2) transcription of the definition."""
    ours = robustness_signal(formula, trace)
    ref = np.array([ref_rho(formula, trace, k) for k in range(len(trace["t"]))])
    assert _same(ours, ref), f"{formula}\nt {trace['t']}\nours {ours}\nref {ref}"


@settings(max_examples=200, deadline=None)
@given(formulas(rtamt_safe=False), st.one_of(nonuniform_traces(), uniform_traces()))
def test_boolean_verdict_is_sign_of_robustness(formula, trace):
    """Boolean semantics match the definitions, and the sign of robustness where it is not 0."""
    sat = satisfaction_signal(formula, trace)
    ref = [ref_sat(formula, trace, k) for k in range(len(trace["t"]))]
    assert list(sat) == ref
    rho = robustness_signal(formula, trace)
    nonzero = rho != 0
    assert np.array_equal(sat[nonzero], rho[nonzero] > 0)


def test_rtamt_cross_check_ran_enough_examples():
    """The RTAMT comparison above is the 200+ formula x trace check the issue asks for."""
    if RTAMT_EXAMPLES["count"] == 0:
        pytest.skip("run together with test_equals_rtamt_discrete_offline")
    assert RTAMT_EXAMPLES["count"] >= 200


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-100, 100, allow_nan=False), min_size=1, max_size=60),
    st.integers(0, 70),
    st.integers(0, 70),
)
def test_sliding_reduce_equals_loop(values, a, b):
    ka, kb = min(a, b), max(a, b)
    x = np.array(values)
    n = len(x)
    for op, ident, red in ((np.minimum, np.inf, min), (np.maximum, -np.inf, max)):
        got = sliding_reduce(x, ka, kb, op, ident)
        want = [red(x[i + ka : i + kb + 1], default=ident) for i in range(n)]
        assert np.array_equal(got, want)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-100, 100, allow_nan=False), min_size=1, max_size=60), st.data())
def test_window_reduce_equals_loop(values, data):
    x = np.array(values)
    n = len(x)
    lo = np.sort(data.draw(st.lists(st.integers(0, n), min_size=n, max_size=n)))
    hi = np.sort(data.draw(st.lists(st.integers(0, n), min_size=n, max_size=n)))
    for op, ident, red in ((np.minimum, np.inf, min), (np.maximum, -np.inf, max)):
        got = window_reduce(x, lo, hi, op, ident)
        want = [red(x[lo[i] : hi[i]], default=ident) for i in range(n)]
        assert np.array_equal(got, want)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-9, 9), st.floats(-9, 9)), min_size=1, max_size=70))
def test_unbounded_until_scan_equals_recursion(pairs):
    phi = np.array([p for p, _ in pairs])
    psi = np.array([q for _, q in pairs])
    want = [-math.inf] * (len(pairs) + 1)
    for s in range(len(pairs) - 1, -1, -1):
        want[s] = max(psi[s], min(phi[s], want[s + 1]))
    assert np.array_equal(_until_unbounded(phi, psi), want)


def test_window_between_samples_is_empty():
    """[1, 1] on a 1.5 s grid holds no sample: always is +inf, eventually -inf."""
    trace = {"t": [0.0, 1.5, 3.0], "x": [0.0, 0.0, 0.0]}
    assert list(robustness_signal("always[1:1](x <= 0)", trace)) == [math.inf] * 3
    assert list(robustness_signal("eventually[1:1](x <= 0)", trace)) == [-math.inf] * 3
    assert list(robustness_signal("x <= 0 until[1:1] x <= 0", trace)) == [-math.inf] * 3


def test_known_values_by_hand():
    trace = {"t": [0, 1, 2, 3, 4], "x": [1.0, -2, 3, 0.5, 1]}
    assert robustness("always[1:2](x >= 2)", trace) == -4.0
    assert list(robustness_signal("always[1:2](x >= 2)", trace)) == [-4, -1.5, -1.5, -1, math.inf]
    assert list(robustness_signal("eventually[1:2](x >= 2)", trace)) == [1, 1, -1, -1, -math.inf]
    # RTAMT's until: the left side need not hold at t' itself
    assert list(robustness_signal("x >= 0 until[0:2] x >= 2", trace)) == [-1, -2, 1, -1, -1]
    assert robustness("x - -1.5 <= 3", trace) == 0.5


def test_signals_of_every_subformula_are_returned():
    phi = parse("eventually[0:1](x >= 1) and not x <= 0")
    sigs = robustness_signals(phi, {"t": [0, 1], "x": [0.0, 2.0]})
    assert set(map(str, sigs)) == {str(phi), "eventually[0:1] x >= 1", "x >= 1", "not x <= 0", "x <= 0"}
    assert list(sigs[phi]) == [0.0, 1.0]


def test_shared_subformula_evaluated_once_and_read_only():
    phi = parse("eventually[0:1](x >= 1) and always[0:1](x >= 1)")
    sigs = robustness_signals(phi, {"t": [0, 1], "x": [0.0, 2.0]})
    assert len(sigs) == 4
    with pytest.raises(ValueError, match="read-only"):
        sigs[phi][0] = 1.0


def test_unknown_signal_lists_columns():
    with pytest.raises(SpecError, match=r"unknown signal 'q' \(line 1, column 1\).*t, x"):
        robustness("q <= 1", {"t": [0, 1], "x": [0, 0]})


def test_undefined_expression_names_time():
    with pytest.raises(SpecError, match=r"sqrt\(x\).*t = 1"):
        robustness("sqrt(x) <= 1", {"t": [0, 1], "x": [1.0, -1.0]})
    with pytest.raises(SpecError, match=r"x / y"):
        robustness("x / y <= 1", {"t": [0, 1], "x": [0.0, 1.0], "y": [0.0, 1.0]})


def test_long_trace_matches_rtamt_on_delivery_spec():
    from payloadstl.bench.stl import max_abs_diff
    from payloadstl.examples import delivery_spec_text, synthetic_delivery_trace

    phi = parse(delivery_spec_text())
    trace = synthetic_delivery_trace(10.0)
    assert max_abs_diff(robustness_signal(phi, trace), rtamt_robustness_signal(phi, trace)) <= 1e-9
