"""STL robustness benchmark: payloadstl against RTAMT's offline monitor, same run."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from payloadstl.bench import median_ms
from payloadstl.errors import BackendUnavailable
from payloadstl.examples import delivery_spec_text, synthetic_delivery_trace
from payloadstl.stl import Formula, parse, robustness_signal
from payloadstl.stl.rtamt_bridge import rtamt_robustness_signal


@dataclass(frozen=True)
class STLBenchResult:
    """Medians in milliseconds; ``speedup = rtamt_ms / payloadstl_ms`` on the 100 Hz trace."""

    samples_100hz: int
    payloadstl_ms: float
    rtamt_ms: float | None
    speedup: float | None
    max_abs_diff: float | None
    payloadstl_1khz_ms: float
    payloadstl_10khz_ms: float
    window_independence: float
    #: the online monitor (payloadstl.stl.online): us per 50 Hz update, p50, of the delivery spec
    online_us: float | None = None
    #: RTAMT's online monitor (pastified) on the same spec and samples, same run, us per update
    rtamt_online_us: float | None = None
    #: us per update of always[0:W](x <= 1) for W = 1, 10, 100 s: ours, and RTAMT's
    online_by_window: dict[str, float] | None = None
    rtamt_online_by_window: dict[str, float] | None = None

    def to_json(self) -> dict[str, object]:
        return asdict(self)

    def lines(self) -> list[str]:
        out = [
            "STL robustness, delivery spec phi_1..phi_4 on a 90 s trace (medians)",
            f"  100 Hz ({self.samples_100hz} samples): payloadstl {self.payloadstl_ms:8.3f} ms",
        ]
        if self.rtamt_ms is not None:
            out.append(
                f"                           RTAMT      {self.rtamt_ms:8.1f} ms   "
                f"speedup x{self.speedup:,.0f}   max |diff| {self.max_abs_diff:.2e}"
            )
        else:
            out.append("                           RTAMT      not installed (pip install rtamt)")
        out += [
            f"  1 kHz  (90,001 samples):  payloadstl {self.payloadstl_1khz_ms:8.3f} ms",
            f"  10 kHz (900,001 samples): payloadstl {self.payloadstl_10khz_ms:8.3f} ms",
            f"  window length x10 at 1 kHz changes time by x{self.window_independence:.2f}",
        ]
        if self.online_us is not None:
            ref = "   RTAMT online: not measured (not installed, or --no-reference)"
            if self.rtamt_online_us:
                ratio = self.rtamt_online_us / self.online_us
                ref = f"   RTAMT online {self.rtamt_online_us:7.1f} us   ratio x{ratio:.1f}"
            out.append(
                f"Online monitor, delivery spec at 50 Hz, per update p50: payloadstl {self.online_us:.1f} us"
            )
            out.append(f"  {ref.strip()}")
            if self.online_by_window:
                ours = ", ".join(f"{k} s: {v:.1f} us" for k, v in self.online_by_window.items())
                out.append(f"  always[0:W](x <= 1) per update, W = {ours}")
                if self.rtamt_online_by_window:
                    theirs = ", ".join(f"{k} s: {v:.1f} us" for k, v in self.rtamt_online_by_window.items())
                    out.append(f"  RTAMT online, same W: {theirs}")
        return out


def run_stl_bench(rtamt_repeat: int = 3, quick: bool = False) -> STLBenchResult:
    """Time robustness of the delivery spec; RTAMT (if installed) on the 100 Hz trace only.

    Parameters
    ----------
    rtamt_repeat : int
        RTAMT runs (about 2.4 s each here); 0 skips RTAMT.
    quick : bool
        Fewer repetitions (for smoke tests of the benchmark itself).
    """
    formula = parse(delivery_spec_text())
    rep = 3 if quick else 15
    tr100 = synthetic_delivery_trace(100.0)
    ours_100 = median_ms(lambda: robustness_signal(formula, tr100), rep)
    rtamt_ms = speedup = diff = None
    if rtamt_repeat > 0:
        try:
            ref = rtamt_robustness_signal(formula, tr100)
        except BackendUnavailable:
            ref = None
        if ref is not None:
            rtamt_ms = median_ms(lambda: rtamt_robustness_signal(formula, tr100), rtamt_repeat)
            speedup = rtamt_ms / ours_100
            diff = max_abs_diff(robustness_signal(formula, tr100), ref)
    tr1k = synthetic_delivery_trace(1000.0)
    ours_1k = median_ms(lambda: robustness_signal(formula, tr1k), rep)
    tr10k = synthetic_delivery_trace(10000.0)
    ours_10k = median_ms(lambda: robustness_signal(formula, tr10k), max(3, rep // 3))
    # same spec with every window 10x shorter: time must not depend on window length
    short = parse(_scaled_windows(delivery_spec_text(), 0.1))
    short_ms = median_ms(lambda: robustness_signal(short, tr1k), rep)
    online = _online_bench(formula, quick, rtamt_repeat > 0)
    return STLBenchResult(
        samples_100hz=len(tr100["t"]),
        payloadstl_ms=ours_100,
        rtamt_ms=rtamt_ms,
        speedup=speedup,
        max_abs_diff=diff,
        payloadstl_1khz_ms=ours_1k,
        payloadstl_10khz_ms=ours_10k,
        window_independence=ours_1k / short_ms,
        **online,
    )


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |a - b|, counting equal infinities (empty windows) as 0 and unequal as inf."""
    same = a == b
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, np.abs(a - b))
    return float(np.max(diff)) if diff.size else 0.0


def _scaled_windows(text: str, factor: float) -> str:
    from payloadstl.stl.syntax import Always, And, Eventually, Until

    def scale(f: Formula) -> Formula:
        if isinstance(f, And):
            return And(tuple(scale(a) for a in f.args))
        if isinstance(f, Always):
            return Always(scale(f.arg), f.a, f.a + (f.b - f.a) * factor)
        if isinstance(f, Eventually):
            return Eventually(scale(f.arg), f.a, f.a + (f.b - f.a) * factor)
        if isinstance(f, Until):
            return Until(scale(f.left), scale(f.right), f.a, f.a + (f.b - f.a) * factor)
        return f

    return str(scale(parse(text)))


def _per_update_us(update: Callable[[int], object], n: int) -> float:
    """Median wall time (us) of ``update(k)`` for k = 0..n-1."""
    times = []
    for k in range(n):
        t0 = time.perf_counter()
        update(k)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def _rtamt_online(text: str, names: list[str], period_ms: float) -> Any:
    import rtamt

    spec = rtamt.StlDiscreteTimeOnlineSpecification()
    for name in names:
        spec.declare_var(name, "float")
    spec.spec = text
    spec.set_sampling_period(round(period_ms), "ms", 0.1)
    spec.parse()
    spec.pastify()  # bounded future -> past with a delay: RTAMT's way to monitor online
    return spec


def _online_bench(formula: Formula, quick: bool, reference: bool) -> dict[str, Any]:
    """Per-update cost of the online monitor, beside RTAMT's online monitor (same samples)."""
    from payloadstl.stl.online import OnlineMonitor
    from payloadstl.stl.rtamt_bridge import rtamt_text

    tr = synthetic_delivery_trace(50.0)
    n = len(tr["t"]) if not quick else 1000
    mon = OnlineMonitor(formula)
    cols = [np.asarray(tr[c], dtype=float).tolist() for c in mon.signals]
    ts = np.asarray(tr["t"], dtype=float).tolist()
    rows = [{c: cols[j][k] for j, c in enumerate(mon.signals)} for k in range(n)]
    ours = _per_update_us(lambda k: mon.update(ts[k], rows[k]), n)
    theirs = None
    rtamt_ok = False
    if reference:
        try:
            spec = _rtamt_online(rtamt_text(formula), list(mon.signals), 20.0)
            rtamt_ok = True
        except ImportError:
            spec = None
        if spec is not None:
            pairs = [[(c, cols[j][k]) for j, c in enumerate(mon.signals)] for k in range(n)]
            theirs = _per_update_us(lambda k: spec.update(k * 0.02, pairs[k]), n)
    by_w, by_w_ref = {}, {}
    m = 600 if quick else 3000
    x = np.sin(np.arange(m) * 0.05).tolist()
    for w in (1, 10, 100):
        text = f"always[0:{w}](x <= 1)"
        mw = OnlineMonitor(text)

        def ours_w(k: int, mw: OnlineMonitor = mw) -> object:
            return mw.update(k * 0.02, {"x": x[k]})

        by_w[str(w)] = _per_update_us(ours_w, m)
        if rtamt_ok:
            sw = _rtamt_online(text, ["x"], 20.0)

            def theirs_w(k: int, sw: Any = sw) -> object:
                return sw.update(k * 0.02, [("x", x[k])])

            by_w_ref[str(w)] = _per_update_us(theirs_w, m)
    return {
        "online_us": ours,
        "rtamt_online_us": theirs,
        "online_by_window": by_w,
        "rtamt_online_by_window": by_w_ref or None,
    }
