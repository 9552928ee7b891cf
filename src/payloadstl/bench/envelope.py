"""The wind envelope: the guarantee profile with its mean wind held in narrow bands.

``payloadstl bench envelope [--quick] [--seed S]``: for each band of mean wind (m/s) the
``delivery-guarantee`` campaign (Dryden turbulence, drag, payload mass x0.7-1.3, CoM offset,
GPS noise, a rotor at 70 %, latency; its own draws) with ``disturbance.wind_speed`` drawn in
the band, on MuJoCo: satisfied, set down (the mission given up, the payload brought down:
control/degrade.py), violated otherwise, and lost (diverged). The physics estimate of the
limit beside it is in docs/controller.md ("Beyond the envelope").
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass

#: (low, high) mean wind of each band, m/s
BANDS = ((0.0, 2.0), (2.0, 4.0), (4.0, 5.0), (5.0, 6.0), (6.5, 6.5), (7.0, 7.0), (8.0, 10.0))
QUICK_BANDS = ((5.0, 5.0), (6.5, 6.5), (8.0, 10.0))


@dataclass(frozen=True)
class Band:
    """One band's counts."""

    low: float
    high: float
    runs: int
    satisfied: int
    set_down: int
    lost: int

    @property
    def violated(self) -> int:
        return self.runs - self.satisfied - self.set_down - self.lost


@dataclass(frozen=True)
class EnvelopeResult:
    """The bands of :func:`run_envelope`."""

    bands: tuple[Band, ...]
    seed: int
    seconds: float

    def lines(self) -> list[str]:
        head = f"envelope: delivery-guarantee on mujoco, mean wind in bands (seed {self.seed}"
        out = [f"{head}, {self.seconds:.0f} s)"]
        for b in self.bands:
            wind = f"{b.low:g}" if b.low == b.high else f"{b.low:g}-{b.high:g}"
            out.append(f"  {wind:>7} m/s: satisfied {b.satisfied}/{b.runs}, set down {b.set_down}, "
                       f"violated {b.violated}, lost {b.lost}")  # fmt: skip
        return out

    def to_json(self) -> dict[str, object]:
        return {"seed": self.seed, "seconds": self.seconds,
                "bands": [{**b.__dict__, "violated": b.violated} for b in self.bands]}  # fmt: skip


def run_envelope(
    runs: int = 10, seed: int = 9000, quick: bool = False, workers: int = 2, sets: tuple[str, ...] = ()
) -> EnvelopeResult:
    """Fly ``runs`` campaign runs per band (seeds from ``seed``, each band its own block);
    ``sets``: scenario settings (``KEY=VALUE``) for every run."""
    from payloadstl.campaign import CampaignSpec, Distribution, run_campaign
    from payloadstl.scenario import load_scenario

    t0 = time.perf_counter()
    base = load_scenario("delivery-guarantee").campaign
    keep = tuple(d for d in base.vary if not d.startswith("disturbance.wind_speed"))
    bands = []
    for k, (lo, hi) in enumerate(QUICK_BANDS if quick else BANDS):
        vary = (f"disturbance.wind_speed=uniform({lo},{hi})", *keep)
        draws = tuple(Distribution.parse(v) for v in vary)
        spec = CampaignSpec("delivery-guarantee", 4 if quick else runs, seed_start=seed + 1000 * k,
                            vary=draws, sets=sets, backend="mujoco")  # fmt: skip
        with tempfile.TemporaryDirectory(prefix="payloadstl-envelope-") as folder:
            res = run_campaign(spec, folder, workers=workers, keep_worst=0, figures=False)
        down, lost = res.failures.get("set-down", 0), res.failures.get("diverged", 0)
        bands.append(Band(lo, hi, res.runs, res.satisfied, down, lost))
    return EnvelopeResult(tuple(bands), seed, time.perf_counter() - t0)


__all__ = ["BANDS", "Band", "EnvelopeResult", "run_envelope"]
