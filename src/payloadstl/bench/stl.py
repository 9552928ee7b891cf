"""STL robustness benchmark: payloadstl against RTAMT's offline monitor, same run."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from payloadstl.bench import median_ms
from payloadstl.errors import BackendUnavailable
from payloadstl.examples import delivery_spec_text, synthetic_delivery_trace
from payloadstl.stl import parse, robustness_signal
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
    return STLBenchResult(
        samples_100hz=len(tr100["t"]),
        payloadstl_ms=ours_100,
        rtamt_ms=rtamt_ms,
        speedup=speedup,
        max_abs_diff=diff,
        payloadstl_1khz_ms=ours_1k,
        payloadstl_10khz_ms=ours_10k,
        window_independence=ours_1k / short_ms,
    )


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |a - b|, counting equal infinities (empty windows) as 0 and unequal as inf."""
    same = a == b
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, np.abs(a - b))
    return float(np.max(diff)) if diff.size else 0.0


def _scaled_windows(text: str, factor: float) -> str:
    from payloadstl.stl.syntax import Always, And, Eventually, Formula, Until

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
