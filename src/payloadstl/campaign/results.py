"""A campaign folder's records: the manifest, results.csv (one writer, whole rows), the summary.

- :class:`Manifest` (``manifest.json``, written before the first flight): what the campaign
  flies (the resolved scenario, each ``--vary``, the fixed ``--set``, the seed range start,
  the backend, the payloadstl version). A resume whose manifest differs is refused, naming
  the difference: results of different campaigns never mix.
- :class:`ResultsFile` (``results.csv``): held by one campaign at a time (a lock file naming
  its holder); each row written whole and flushed; on resume a torn last line (a killed
  process, a full disk) is cut off, so that run is flown again, and the header is checked;
  one row per seed (the first kept).
- :class:`CampaignResult` (``summary.json``): the satisfied rate and its Wilson interval over
  the runs that flew; runs that errored are listed with their message, not counted.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.draws import CampaignError
from payloadstl.stl.check import json_float

#: Columns of results.csv after the seed and the drawn values.
RESULT_COLUMNS = (
    "robustness", "satisfied", "completed", "status", "min_b", "infeasible_steps", "recovery_steps",
    "wall_s", "error", "rho_lo", "rho_hi", "decided_at", "simulated_s", "saved_s",
)  # fmt: skip

#: What a campaign folder may hold; a folder with anything else is not a campaign's.
CAMPAIGN_ENTRIES = frozenset(
    {
        "manifest.json",
        "results.csv",
        "summary.json",
        "report.html",
        "robustness.png",
        "sensitivity.png",
        "worst.png",
        "failures",
        "worst",
        ".lock",
    }
)


def version() -> str:
    """The installed payloadstl version."""
    from payloadstl import __version__

    return __version__


@dataclass(frozen=True)
class Manifest:
    """What a campaign flies; fixed at its start (``manifest.json``)."""

    scenario: str  # as given: a shipped name or a file
    resolved: str  # the scenario as ``payloadstl show`` prints it, the fixed --set applied
    vary: tuple[str, ...]
    sets: tuple[str, ...]
    seed_start: int
    backend: str
    version: str
    stop_decided: bool = False

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["vary"], d["sets"] = list(self.vary), list(self.sets)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Manifest:
        return cls(
            str(d["scenario"]), str(d["resolved"]), tuple(d["vary"]), tuple(d["sets"]), int(d["seed_start"]),
            str(d["backend"]), str(d["version"]), bool(d.get("stop_decided", False)),
        )  # fmt: skip

    def differences(self, other: Manifest) -> list[str]:
        """What differs from ``other`` (the earlier campaign), one phrase each."""
        out = []
        for name in ("scenario", "vary", "sets", "seed_start", "backend", "version", "stop_decided"):
            a, b = getattr(other, name), getattr(self, name)
            if a != b:
                out.append(f"{name} was {_show(a)}, now {_show(b)}")
        if self.resolved != other.resolved and self.scenario == other.scenario and self.sets == other.sets:
            out.append("the scenario file's content changed")
        return out


def _show(v: Any) -> str:
    if isinstance(v, tuple):
        return "[" + ", ".join(v) + "]" if v else "none"
    return str(v)


def check_campaign_out(out: Path, manifest: Manifest) -> None:
    """Refuse an ``--out`` that is not new, empty or this campaign's folder (nothing else is replaced).

    Raises
    ------
    CampaignError
        For a file, a folder holding what a campaign does not write (a run folder, a
        user's files), or a campaign folder of other settings (the differences named).
    """
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise CampaignError(
            f"--out {out}: a file of that name exists; choose another folder (nothing was changed)"
        )
    if not out.is_dir():
        return
    names = {p.name for p in out.iterdir()} - {".lock"}
    if not names:
        return
    if "manifest.json" not in names:
        what = (
            "an earlier campaign of an older payloadstl"
            if "results.csv" in names
            else "files payloadstl did not write"
        )
        raise CampaignError(
            f"--out {out}: holds {what} ({', '.join(sorted(names)[:4])}); choose a new or empty folder "
            "(nothing was changed)"
        )
    stray = sorted(names - CAMPAIGN_ENTRIES)
    if stray:
        raise CampaignError(
            f"--out {out}: holds files a campaign does not write ({', '.join(stray[:4])}); choose another "
            "folder (nothing was changed)"
        )
    try:
        earlier = Manifest.from_json(json.loads((out / "manifest.json").read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CampaignError(
            f"--out {out}: manifest.json is unreadable ({exc}); choose another folder"
        ) from None
    diff = manifest.differences(earlier)
    if diff:
        raise CampaignError(
            f"--out {out}: holds a campaign of other settings ({'; '.join(diff)}); resume it with the same "
            "settings or choose another --out (nothing was changed)"
        )


def write_manifest(out: Path, manifest: Manifest) -> None:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "manifest.json"
    if not path.is_file():
        path.write_text(json.dumps(manifest.to_json(), indent=2) + "\n", encoding="utf-8")


class ResultsFile:
    """``results.csv`` of a campaign folder, held by one process (see module docstring).

    Use as a context manager: entering takes the lock (``.lock``: pid, host, start time),
    calls ``on_lock`` (checks that need the lock held), repairs a torn last line and checks
    the header; leaving releases the lock.
    """

    def __init__(self, out: Path, columns: Sequence[str], on_lock: Callable[[], None] | None = None) -> None:
        self.out, self.path, self.columns = out, out / "results.csv", list(columns)
        self._on_lock = on_lock
        self._lock = out / ".lock"
        self._handle: io.TextIOWrapper | None = None

    def __enter__(self) -> ResultsFile:
        self.out.mkdir(parents=True, exist_ok=True)
        self._take_lock()
        try:
            if self._on_lock is not None:
                self._on_lock()  # checks that must hold while no one else writes
            self._repair()
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
        self._release()

    # ---------------------------------------------------------------- lock
    def _take_lock(self) -> None:
        me = f"{os.getpid()} {socket.gethostname()} {time.strftime('%Y-%m-%dT%H:%M:%S')}"
        for _ in range(2):
            try:
                fd = os.open(self._lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._lock.read_text(encoding="utf-8", errors="replace").split()
                if _stale(holder):
                    self._lock.unlink(missing_ok=True)  # its holder is gone: take it over
                    continue
                pid, host, since = [*holder, "?", "?", "?"][:3]
                raise CampaignError(
                    f"--out {self.out}: another campaign is writing there (pid {pid} on {host}, since "
                    f"{since}); wait for it to end or choose another --out"
                ) from None
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(me + "\n")
            return
        raise CampaignError(f"--out {self.out}: cannot take the lock {self._lock}")

    def _release(self) -> None:
        try:
            holder = self._lock.read_text(encoding="utf-8").split()
        except OSError:
            return
        if holder and holder[0] == str(os.getpid()):
            self._lock.unlink(missing_ok=True)

    # ---------------------------------------------------------------- rows
    def _repair(self) -> None:
        """Cut a torn last line; check the header; write it if the file is new."""
        if not self.path.is_file() or self.path.stat().st_size == 0:
            with self.path.open("w", newline="", encoding="utf-8") as handle:
                handle.write(_line(self.columns))
            return
        data = self.path.read_bytes()
        if not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with self.path.open("r+b") as handle:
                handle.truncate(cut)
            if cut == 0:  # not even the header was whole
                with self.path.open("w", newline="", encoding="utf-8") as handle:
                    handle.write(_line(self.columns))
                return
        with self.path.open(newline="", encoding="utf-8") as handle:
            header = next(csv.reader(handle), [])
        if header != self.columns:
            raise CampaignError(
                f"{self.path}: its columns ({', '.join(header[:6])}...) are not this campaign's; "
                "choose another --out"
            )

    def rows(self) -> list[dict[str, str]]:
        """The rows, one per seed (the first kept), in file order."""
        return read_rows(self.path)

    def append(self, row: dict[str, Any]) -> None:
        """Append one whole row and flush it."""
        if self._handle is None:
            self._handle = self.path.open("a", newline="", encoding="utf-8")
        self._handle.write(_line([_cell(row.get(c, "")) for c in self.columns]))
        self._handle.flush()


def _stale(holder: list[str]) -> bool:
    """A lock whose holder process is gone (same host only; another host's lock is kept)."""
    if len(holder) < 2 or holder[1] != socket.gethostname():
        return False
    try:
        pid = int(holder[0])
    except ValueError:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def _cell(v: Any) -> str:
    return "" if v is None else str(v)


def _line(cells: Sequence[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def read_rows(path: Path) -> list[dict[str, str]]:
    """The whole rows of a results.csv, one per seed (the first kept); [] when there is none."""
    if not path.is_file():
        return []
    data = path.read_text(encoding="utf-8")
    if not data.endswith("\n"):
        data = data[: data.rfind("\n") + 1]  # a torn last line is not a row
    rows = list(csv.DictReader(io.StringIO(data)))
    seen: set[str] = set()
    out = []
    for r in rows:
        if None in r or any(v is None for v in r.values()) or r.get("seed") in seen:
            continue
        seen.add(r["seed"])
        out.append(r)
    return out


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class CampaignResult:
    """The campaign's summary (summary.json) and where its files are.

    ``runs`` counts the runs that flew (the rate's denominator); ``errors`` lists the runs
    that could not fly (seed, message), which are not in the rate.
    """

    out: Path
    runs: int
    satisfied: int
    rate: float
    interval: tuple[float, float]
    robustness_quantiles: dict[str, float]
    failures: dict[str, int]
    wall_s: float
    run_wall_s: float
    new_runs: int
    worst: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    manifest: Manifest | None = None
    #: runs stopped once their verdict was certain (--stop-decided), and the flight time saved (s)
    decided_runs: int = 0
    saved_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "satisfied": self.satisfied,
            "rate": self.rate,
            "wilson_95": list(self.interval),
            "robustness_quantiles": {k: json_float(v) for k, v in self.robustness_quantiles.items()},
            "failures_by_status": self.failures,
            "errors": self.errors,
            "wall_s": self.wall_s,
            "mean_run_wall_s": self.run_wall_s,
            "worst": self.worst,
            "manifest": self.manifest.to_json() if self.manifest is not None else None,
            "decided_runs": self.decided_runs,
            "saved_flight_s": self.saved_s,
        }

    def lines(self) -> list[str]:
        lo, hi = self.interval
        out = [
            f"campaign: {self.satisfied} of {self.runs} satisfied ({self.rate:.1%}, Wilson 95 % "
            f"[{lo:.1%}, {hi:.1%}]); {self.new_runs} flown now, {self.wall_s:.1f} s",
            "robustness quantiles: "
            + (
                ", ".join(f"{k} {v:+.3f}" for k, v in self.robustness_quantiles.items())
                or "none (no run flew)"
            ),
            f"failures by status: {self.failures or 'none'}",
        ]
        if self.decided_runs:
            out.append(
                f"stopped once decided: {self.decided_runs} run(s), {self.saved_s:.0f} s of flight saved "
                "(their robustness is the bound that decided them; quantiles are over the others)"
            )
        if self.errors:
            first = self.errors[0]
            out.append(
                f"ERRORS: {len(self.errors)} run(s) could not fly and are not counted; seed {first['seed']}: "
                f"{first['message']}"
            )
        out.append(f"results: {self.out / 'results.csv'}")
        return out


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _robustness(r: dict[str, str]) -> float:
    try:
        v = float(r["robustness"])
    except ValueError:
        return -math.inf
    return -math.inf if math.isnan(v) else v


def lowest(rows: Sequence[dict[str, str]]) -> list[dict[str, str]]:
    """The flown rows by robustness, lowest first (errors left out)."""
    return sorted((r for r in rows if r["status"] != "error"), key=_robustness)


def summarise(
    out: Path, rows: Sequence[dict[str, str]], wall: float, new_runs: int, manifest: Manifest | None
) -> CampaignResult:
    """The summary of ``rows`` (this campaign's), written to ``out/summary.json``."""
    flown = [r for r in rows if r["status"] != "error"]
    n = len(flown)
    ok = sum(r["satisfied"] == "True" for r in flown)
    # quantiles of robustness values: a run stopped once decided has an interval, not a value
    rho = np.array([float(r["robustness"]) for r in flown if r["status"] != "decided"])
    decided = [r for r in flown if r["status"] == "decided"]
    # nearest-rank quantiles: an infinite robustness keeps its value (interpolation gives nan)
    q = (
        {f"p{p}": float(np.percentile(rho, p, method="nearest")) for p in (0, 5, 50, 95, 100)}
        if rho.size
        else {}
    )
    failures: dict[str, int] = {}
    for r in flown:
        if r["satisfied"] != "True":
            why = "violated" if r["status"] in ("completed", "decided") else r["status"]
            failures[why] = failures.get(why, 0) + 1
    errors = [{"seed": int(r["seed"]), "message": r["error"]} for r in rows if r["status"] == "error"]
    worst = [
        {"seed": int(r["seed"]), "robustness": json_float(_robustness(r)), "status": r["status"]}
        for r in lowest(rows)[:5]
    ]
    saved = sum(
        max(0.0, _float(r.get("saved_s", ""))) for r in decided if math.isfinite(_float(r.get("saved_s", "")))
    )
    result = CampaignResult(
        out, n, ok, ok / n if n else 0.0, wilson(ok, n), q, failures, wall,
        float(np.mean([float(r["wall_s"]) for r in flown])) if flown else 0.0, new_runs,
        worst, errors, manifest, len(decided), saved,
    )  # fmt: skip
    (out / "summary.json").write_text(
        json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    return result


__all__ = [
    "CAMPAIGN_ENTRIES",
    "RESULT_COLUMNS",
    "CampaignResult",
    "Manifest",
    "ResultsFile",
    "check_campaign_out",
    "lowest",
    "read_rows",
    "summarise",
    "wilson",
    "write_manifest",
]
