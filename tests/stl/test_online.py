"""The streaming monitor: its interval holds the final robustness at every prefix, and equals
the offline monitor when the trace ends."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from payloadstl.errors import SpecError
from payloadstl.stl import parse, robustness
from payloadstl.stl.online import OnlineMonitor, verdict_of
from payloadstl.stl.syntax import Always, And, Eventually, Until

from stl_reference import flat_formulas, formulas, nonuniform_traces, uniform_traces


def _fly(phi, trace, engine="auto"):
    mon = OnlineMonitor(phi, ["x", "y"], engine=engine)
    values = [
        mon.update(float(t), {"x": x, "y": y})
        for t, x, y in zip(trace["t"], trace["x"], trace["y"], strict=True)
    ]
    return values, mon.finish()


def _same(a: float, b: float) -> bool:
    return a == b or (math.isinf(a) and a == b) or abs(a - b) <= 1e-12 * max(1.0, abs(b))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(step=1.0), st.one_of(uniform_traces(1.0), nonuniform_traces()))
def test_interval_contains_the_final_value_and_closes_on_it(phi, trace):
    try:
        offline = robustness(phi, trace)
    except SpecError:  # an expression undefined on the trace: the online monitor says so too
        with pytest.raises(SpecError):
            _fly(phi, trace)
        return
    values, final = _fly(phi, trace)
    for v in values:
        assert v.lo <= offline <= v.hi or (math.isinf(offline) and offline in (v.lo, v.hi))
        assert v.lo <= v.hi
    assert final.lo == final.hi and _same(final.lo, offline)
    # the intervals only narrow as samples come
    for prev, nxt in itertools.pairwise(values):
        assert nxt.lo >= prev.lo - 1e-12 and nxt.hi <= prev.hi + 1e-12


def _continued(trace, k: int, how: str) -> dict[str, np.ndarray]:
    """The first ``k`` samples, then the rest of the time grid as ``how``: ``stop`` (the trace
    ends now), ``hold`` (the last value kept), ``+50`` / ``-50`` (both signals far away), or
    ``drawn`` (the trace as it goes on)."""
    if how == "stop":
        return {c: np.asarray(v[:k]) for c, v in trace.items()}
    out = {c: np.array(v, dtype=float) for c, v in trace.items()}
    for c in ("x", "y"):
        if how == "hold":
            out[c][k:] = out[c][k - 1]
        elif how in ("+50", "-50"):
            out[c][k:] = float(how)
    return out


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(step=1.0), st.one_of(uniform_traces(1.0, min_len=2), nonuniform_traces()))
def test_the_interval_holds_every_continuation_not_only_the_drawn_one(phi, trace):
    """At every prefix, the interval contains the robustness of the trace ending there and of
    the continuations an adversary would pick (the last value held, both signals at +50 or
    -50 m for the rest of the grid) besides the drawn one: it bounds what the future can do,
    not only what it did."""
    try:
        values, _ = _fly(phi, trace)
    except SpecError:
        return
    n = len(trace["t"])
    for k in range(1, n + 1):
        v = values[k - 1]
        for how in ("stop", "hold", "+50", "-50", "drawn"):
            if how != "stop" and k == n:
                continue
            try:
                rho = robustness(phi, _continued(trace, k, how))
            except SpecError:  # an expression undefined on that continuation
                continue
            inside = v.lo - 1e-9 <= rho <= v.hi + 1e-9 or (math.isinf(rho) and rho in (v.lo, v.hi))
            assert inside, f"prefix {k}/{n}, continuation {how}: {rho} outside [{v.lo}, {v.hi}]"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(flat_formulas(), st.one_of(uniform_traces(1.0), uniform_traces(0.3), nonuniform_traces()))
def test_the_compiled_flat_monitor_equals_the_tree_monitor(phi, trace):
    """The flat engine (compiled, O(1) memory) gives the tree engine's intervals exactly, at every
    prefix and at the end; an undefined predicate is the same error at the same sample."""
    try:
        tree = _fly(phi, trace, "tree")
    except SpecError as exc:
        with pytest.raises(SpecError) as got:
            _fly(phi, trace, "flat")
        assert str(got.value) == str(exc)
        return
    flat = _fly(phi, trace, "flat")
    for a, b in zip([*tree[0], tree[1]], [*flat[0], flat[1]], strict=True):
        assert (a.lo, a.hi, a.verdict, a.conjuncts) == (b.lo, b.hi, b.verdict, b.conjuncts)


def test_the_engines_and_their_limits():
    from payloadstl.stl.functions import FUNCTIONS
    from payloadstl.stl.online_flat import _CALLS

    assert set(FUNCTIONS) == set(_CALLS)  # every function has a compiled form
    assert OnlineMonitor("always[0:1](x <= 1) and eventually[0:2](y >= 0)").engine == "flat"
    assert OnlineMonitor("always[0:5](eventually[0:1](x >= 0))").engine == "tree"
    assert OnlineMonitor("always[0:1](x <= 1)", keep_signal=True).engine == "tree"
    with pytest.raises(ValueError, match="inside another"):
        OnlineMonitor("always[0:5](eventually[0:1](x >= 0))", engine="flat")
    with pytest.raises(ValueError, match="final_values"):
        OnlineMonitor("always[0:1](x <= 1)").final_values()


@pytest.mark.parametrize("engine", ["flat", "tree"])
def test_a_refused_sample_leaves_the_monitor_as_it_was(engine):
    spec = "always[0:10](1 / x <= 5) and eventually[0:10](x >= 3)"
    mon, ref = OnlineMonitor(spec, engine=engine), OnlineMonitor(spec, engine=engine)
    for t, x in [(0.0, 1.0), (1.0, 2.0)]:
        mon.update(t, {"x": x})
        ref.update(t, {"x": x})
    with pytest.raises(SpecError, match="undefined"):
        mon.update(2.0, {"x": 0.0})  # 1 / 0
    with pytest.raises(SpecError, match="increasing"):
        mon.update(0.5, {"x": 1.0})
    for t, x in [(3.0, 4.0), (11.0, 1.0)]:
        assert mon.update(t, {"x": x}) == ref.update(t, {"x": x})
    assert mon.samples == ref.samples == 4
    assert mon.finish() == ref.finish()


def test_the_tree_engine_stops_taking_samples_once_decided():
    mon = OnlineMonitor("always[0:5](eventually[0:1](x >= 0))")
    for k in range(1000):
        v = mon.update(k * 0.1, {"x": 1.0})
    assert v.lo == v.hi == 1.0 and mon.samples == 1000
    assert len(mon._tree.m.t) < 80  # the horizon (6 s at 10 Hz), not the trace
    assert mon.finish().lo == 1.0


@settings(max_examples=100, deadline=None)
@given(uniform_traces(0.5, max_len=30, min_len=2))
def test_conjuncts_and_verdicts(trace):
    phi = parse("eventually[0:3](x >= 1) and always[0:4](y <= 5) and always[1:2](x > -8)")
    values, final = _fly(phi, trace)
    assert isinstance(phi, And)
    for v in values:
        assert [c[0] for c in v.conjuncts] == [str(c) for c in phi.args]
        assert v.lo == min(c[1] for c in v.conjuncts) and v.hi == min(c[2] for c in v.conjuncts)
        assert v.verdict == verdict_of(v.lo, v.hi)
    # decided as soon as the semantics allow: a bounded spec is exact once its horizon is seen
    for v in values:
        if v.t >= 4.0:
            assert v.lo == v.hi
    assert final.verdict == ("satisfied" if final.lo > 0 else "violated" if final.lo < 0 else "open")


def test_a_window_is_decided_early_when_it_can_be():
    mon = OnlineMonitor("eventually[0:10](x >= 1)")
    assert mon.update(0.0, {"x": 0.0}).verdict == "open"
    v = mon.update(0.1, {"x": 3.0})
    assert v.verdict == "satisfied" and v.lo == 2.0 and v.hi == math.inf  # more may come, and be higher
    mon = OnlineMonitor("always[0:10](x <= 1)")
    mon.update(0.0, {"x": 0.0})
    v = mon.update(0.1, {"x": 4.0})
    assert v.verdict == "violated" and v.hi == -3.0 and v.lo == -math.inf


def test_bad_samples_are_refused():
    mon = OnlineMonitor("always[0:1](x <= 1)")
    mon.update(0.0, {"x": 0.0})
    for t, s, what in [(0.0, {"x": 1.0}, "increasing"), (0.1, {}, "no signal 'x'"),
                       (0.1, {"x": math.nan}, "not finite")]:  # fmt: skip
        with pytest.raises(SpecError, match=what):
            mon.update(t, s)
    mon.finish()
    with pytest.raises(SpecError, match="ended"):
        mon.update(1.0, {"x": 0.0})


def test_flight_length_trace_is_exact_at_the_end():
    rng = np.random.default_rng(1)
    n = 2000
    t = np.arange(n) * 0.02
    trace = {"t": t, "x": np.cumsum(rng.normal(size=n)) * 0.05, "y": rng.normal(size=n)}
    phi = parse("eventually[5:15](x <= 0.5) and always[15:25](abs(x) <= 3) and always[0:40](y <= 4)")
    _, final = _fly(phi, trace)
    assert final.lo == robustness(phi, trace)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(step=0.5), st.one_of(uniform_traces(0.5, max_len=30), nonuniform_traces(max_len=30)))
def test_the_endpoint_shortcut_gives_the_loops_intervals(phi, trace):
    """A window over a window over a state formula aggregates its moving part at two samples,
    not over the lag: every prefix's interval equals the plain loop's, bit for bit."""
    import payloadstl.stl.online as online

    def fly(flag: bool):
        online.ENDPOINTS = flag
        try:
            return _fly(phi, trace, "tree")
        except SpecError as exc:
            return str(exc)
        finally:
            online.ENDPOINTS = True

    fast, slow = fly(True), fly(False)
    if isinstance(slow, str):
        assert fast == slow
        return
    for a, b in zip([*fast[0], fast[1]], [*slow[0], slow[1]], strict=True):
        assert (a.lo, a.hi, a.conjuncts) == (b.lo, b.hi, b.conjuncts)


@pytest.mark.parametrize("outer", ["always", "eventually"])
@pytest.mark.parametrize("inner", ["always", "eventually"])
def test_the_endpoint_shortcut_on_long_nested_windows(outer, inner):
    """The same comparison where the lag is long (a 3 s inner window at 10 Hz, 300 samples):
    both endpoints of the moving part matter here (each alone gives other intervals)."""
    import payloadstl.stl.online as online

    phi = parse(f"{outer}[1:12]({inner}[0:3](x >= 0.2)) and {outer}[2:9]({inner}[0.5:2](y <= 0.5))")
    rng = np.random.default_rng(8)
    t = np.arange(300) * 0.1
    trace = {"t": t, "x": np.cumsum(rng.normal(0, 0.3, t.size)), "y": np.cumsum(rng.normal(0, 0.3, t.size))}
    got = []
    for flag in (True, False):
        online.ENDPOINTS = flag
        try:
            got.append(_fly(phi, trace, "tree"))
        finally:
            online.ENDPOINTS = True
    (fast, fast_end), (slow, slow_end) = got
    assert [(v.lo, v.hi) for v in [*fast, fast_end]] == [(v.lo, v.hi) for v in [*slow, slow_end]]


@pytest.mark.parametrize(
    "spec",
    [
        "always[1:12](eventually[0:3](x >= 0.2) and always[0:1](y <= 0.5))",
        "always[1:12](eventually[0:3](x >= 0.2) and (y <= 0.5 and always[0.5:2](x <= 1.5)))",
        "eventually[1:12](always[0:3](x >= 0.2) or eventually[0:1](y <= 0.5) or x >= 2)",
        "always[0:9](eventually[0:3](x >= 0.2) and y <= 0.8)",
    ],
)
def test_the_endpoint_shortcut_on_a_conjunction_of_long_windows(spec):
    """A window over a conjunction (always) or a disjunction (eventually) of windows of either
    kind and state formulas: its moving part is aggregated per operand (final values by a
    suffix stack, the open part at its two ends); every interval equals the plain loop's."""
    import payloadstl.stl.online as online

    phi = parse(spec)
    rng = np.random.default_rng(9)
    t = np.arange(300) * 0.1
    trace = {"t": t, "x": np.cumsum(rng.normal(0, 0.3, t.size)), "y": np.cumsum(rng.normal(0, 0.3, t.size))}
    got = []
    for flag in (True, False):
        online.ENDPOINTS = flag
        try:
            got.append(_fly(phi, trace, "tree"))
        finally:
            online.ENDPOINTS = True
    (fast, fast_end), (slow, slow_end) = got
    assert [(v.lo, v.hi) for v in [*fast, fast_end]] == [(v.lo, v.hi) for v in [*slow, slow_end]]
    assert len({(v.lo, v.hi) for v in fast}) > 3  # the intervals move: the comparison has teeth


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    formulas(step=1.0),
    st.lists(
        st.one_of(
            st.tuples(st.floats(0, 3), *[st.floats(-10, 10, allow_nan=False)] * 2),
            st.sampled_from(["bad,line,x", "1,2", "", "nan,1,2", "5,inf,0", " 7 , 1 , 2 "]),
        ),
        max_size=25,
    ),
    st.lists(st.integers(1, 40), min_size=1, max_size=8),
)
def test_blocks_judge_every_line_as_line_by_line_does(phi, rows, cuts):
    """The CLI's block reader (any split of the text, lines across blocks, bad lines among good
    ones, times going back) yields exactly what the line-by-line reader does, in order."""
    from payloadstl.stl.online import SampleRun, monitor_blocks, monitor_csv

    t = 0.0
    lines = ["t,x,y"]
    for r in rows:
        if isinstance(r, str):
            lines.append(r)
        else:
            t += r[0] - 0.5  # sometimes back in time: refused
            lines.append(f"{t!r},{r[1]!r},{r[2]!r}")
    text = "\n".join(lines) + "\n"
    blocks, i = [], 0
    for c in itertools.cycle(cuts):
        if i >= len(text):
            break
        blocks.append(text[i : i + c])
        i += c

    def flat(items):
        out = []
        for it in items:
            if isinstance(it, SampleRun):
                rows_ = zip(it.t, it.lo, it.hi, strict=True)
                out += [("v", float(a), float(b), float(c)) for a, b, c in rows_]
            elif it.value is not None:
                out.append(("end" if it.end else "v", it.value.t, it.value.lo, it.value.hi))
            else:
                out.append(("error", it.error))
        return out

    try:
        expected = flat(monitor_csv(phi, text.splitlines(True)))
    except SpecError as exc:
        with pytest.raises(SpecError, match=re.escape(str(exc)[:40])):
            flat(monitor_blocks(phi, blocks))
        return
    assert flat(monitor_blocks(phi, blocks)) == expected


def test_the_monitor_command_reads_a_pipe(monkeypatch, capsys):
    import io
    import json

    from payloadstl.cli import main

    text = "t,x\n0,0\n0.1,3\nbad,line\n0.2,0.5\n"
    monkeypatch.setattr("sys.stdin", io.StringIO(text))
    assert main(["monitor", "--spec", "eventually[0:0.2](x >= 1)", "--json"]) == 0
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["verdict"] for r in rows] == ["open", "satisfied", "satisfied", "satisfied"]
    assert rows[0] == {"t": 0.0, "lo": -1.0, "hi": "inf", "verdict": "open"}
    assert rows[-1]["end"] is True and rows[-1]["lo"] == rows[-1]["hi"] == 2.0
    assert "line 4: not numbers" in err
    monkeypatch.setattr("sys.stdin", io.StringIO(text))
    assert main(["monitor", "--spec", "eventually[0:0.2](x >= 1)", "--strict"]) == 2
    assert "line 4" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin", io.StringIO("x,y\n1,2\n"))
    assert main(["monitor", "--spec", "always[0:1](x <= 1)"]) == 2
    assert "column t" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin", io.StringIO("t,x\n"))  # a header alone: no verdict, said so
    assert main(["monitor", "--spec", "always[0:1](x <= 1)"]) == 2
    assert "no samples after the CSV header" in capsys.readouterr().err


def test_a_run_folder_shows_the_interval_closing(tmp_path):
    import csv
    import json

    from payloadstl.cli import main

    out = tmp_path / "r"
    assert main(["run", "toy-full", "--backend", "ideal", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    rho = float(summary["robustness"])
    with (out / "monitor.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == summary["control_steps"]
    for r in rows:  # every prefix's interval holds the flown robustness
        assert float(r["rho_lo"]) <= rho + 1e-9 and rho <= float(r["rho_hi"]) + 1e-9
    assert summary["online_verdict"] == ("satisfied" if summary["satisfied"] else "violated")
    assert summary["decided_at"] is not None and 0 <= summary["decided_at"] <= float(rows[-1]["t"])
    assert (out / "monitor.png").stat().st_size > 0 and 'src="monitor.png"' in (
        out / "report.html"
    ).read_text()


def _horizon(f) -> float:
    from payloadstl.stl.syntax import Always, Eventually, Predicate, Until

    if isinstance(f, Predicate):
        return 0.0
    inner = max((_horizon(c) for c in f.children()), default=0.0)
    return inner + f.b if isinstance(f, Always | Eventually | Until) else inner


def _bounded_without_until(f) -> bool:
    """Where RTAMT's pastified online monitor means what ours does: bounded windows, no until,
    and the operands of not/and/or/implies of equal horizon (RTAMT delays a whole formula by its
    horizon, but does not delay the shorter operand of a boolean: x <= 0 implies always[0:1] x <= 0
    differs; its offline monitor agrees with ours, tests/stl/test_robustness.py)."""
    from payloadstl.stl.syntax import Always, Eventually, Predicate, Until

    if isinstance(f, Until) or (isinstance(f, Always | Eventually) and math.isinf(f.b)):
        return False
    children = f.children()
    if not isinstance(f, Predicate | Always | Eventually) and len({_horizon(c) for c in children}) > 1:
        return False
    return all(_bounded_without_until(c) for c in children)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)
@given(formulas(step=1.0).filter(_bounded_without_until), uniform_traces(1.0, max_len=20, min_len=12))
def test_final_values_equal_rtamts_online_monitor(phi, trace):
    """RTAMT's online monitor (pastified: its output delayed by the horizon) gives, sample by
    sample, exactly the values this monitor has made final."""
    rtamt = pytest.importorskip("rtamt")
    from payloadstl.stl.rtamt_bridge import rtamt_text

    try:
        robustness(phi, trace)
    except SpecError:
        return

    def temporal_texts(f):
        out = [str(f)] if isinstance(f, Always | Eventually | Until) else []
        for c in f.children():
            out += temporal_texts(c)
        return out

    texts = temporal_texts(phi)
    # RTAMT (0.3) shares a repeated temporal subformula's node and updates it once per use:
    # "F[0:1] p and F[0:1] p" takes each sample twice into one window (seen: 0.586 for -0.0)
    assume(len(texts) == len(set(texts)))
    spec = rtamt.StlDiscreteTimeOnlineSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = rtamt_text(phi)
    spec.parse()
    spec.pastify()
    mon = OnlineMonitor(phi, ["x", "y"], keep_signal=True)
    h = round(_horizon(phi))
    theirs = []
    for k, (x, y) in enumerate(zip(trace["x"].tolist(), trace["y"].tolist(), strict=True)):
        theirs.append(spec.update(k, [("x", x), ("y", y)]))
        mon.update(float(k), {"x": x, "y": y})
    ours = mon.final_values()
    assert len(ours) == max(0, len(theirs) - h)
    for k, v in enumerate(ours):
        assert theirs[k + h] == pytest.approx(v, abs=1e-9)


def test_every_functions_scalar_form_equals_its_numpy_form():
    from payloadstl.stl.functions import FUNCTIONS

    rng = np.random.default_rng(3)
    for name, fn in FUNCTIONS.items():
        assert fn.scalar is not None, name  # the online monitor would fall back to numpy
        for n in (1, 2, 3, 4, 6):
            if not fn.arity_ok(n):
                continue
            for _ in range(20):
                args = rng.normal(size=n).tolist()
                with np.errstate(invalid="ignore"):  # sqrt of a negative: nan in both forms
                    want = float(fn.evaluate([np.float64(a) for a in args]))
                got = fn.scalar(args)
                assert (math.isnan(want) and math.isnan(got)) or got == want, (name, args)
