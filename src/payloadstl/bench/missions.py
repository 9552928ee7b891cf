"""A closed-loop mission fuzzer: random missions of the kinds a user writes, flown and counted.

``payloadstl bench missions --count N --seed S [--backend B]``. Each mission is a scenario
file (TOML text, kept for every lost, violated or refused one so that it can be replayed
with ``payloadstl run FILE``). The generator's distributions (docs/controller.md,
"Missions nobody tuned"):

- system: N = 3-6 UAVs (the paper's Table I for half of the N = 4 draws, else a regular
  polygon of radius U(0.3, 0.5) m), payload mass U(0.3, m_max) kg where m_max leaves an
  acceleration box of at least 2 m/s^2 (``acceleration_limit``);
- start: U(-5, 5) x U(-5, 5) x U(1, 4) m, at rest;
- 1-4 stops, each U(3, 15) m from the previous one in a uniformly random horizontal
  direction, at height U(1, 8) m; tolerance R = U(0.3, 1.5) m;
- reach window ``eventually[a:b]`` opening when the previous hold ends, of length
  ``max(3 s, L / v)`` with L the straight distance and v = U(0.5, 1.5) m/s; hold
  ``always[b:b + h]`` with h = U(3, 10) s;
- 0-3 ball obstacles (no obstacle in a third of the missions), each on a random leg at a
  fraction U(0.25, 0.75) of it, moved sideways by U(0, 1.2) of its radius U(0.4, 2) m,
  kept clear of the start and the stops (by its radius + R + 0.3 m);
- a floor ``z >= f`` in a quarter of them (f U(0.3, 1) m below the lowest point needed),
  a safe box (``abs(x - cx) <= hx and ...``, 2-6 m beyond every point) in a quarter.

Outcomes: **satisfied**; **violated** with the payload safe (completed, robustness < 0);
**refused** (the compiler or the flight refused the mission before flying: a miss, since
the windows leave room); **lost** (diverged: a UAV tipped past 90 deg, the payload fell,
ran away or stopped being finite; or the payload went below the ground z = 0); **error**
(an exception that is not a refusal: a bug, kept to replay; the batch goes on).
"""

from __future__ import annotations

import itertools
import math
import os
import random
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

#: A point, world m.
Vec3 = tuple[float, float, float]
#: "violated" keeps every safety conjunct; "broken" is a flight that broke one (not lost)
OUTCOMES = ("satisfied", "violated", "broken", "refused", "lost", "error")
#: Shortest reach window, s (3 s as first written; a window too short for the detour an
#: obstacle asks is refused with its reason, a miss the fuzzer counts, issue 28).
MIN_REACH = 3.0


@dataclass(frozen=True)
class MissionDraw:
    """One generated mission: its name and scenario text (TOML)."""

    name: str
    text: str
    obstacles: int
    kind: str = "random"


@dataclass(frozen=True)
class MissionOutcome:
    """How one mission ended: outcome, robustness (m, nan if not flown) and a one-line reason."""

    name: str
    outcome: str
    robustness: float
    reason: str
    obstacles: int
    seconds: float
    kind: str = "random"
    safety: str = "none"  #: the spec's safety conjuncts on the trace: kept, broken or none
    tube_margin: float = math.inf  #: least shrink-condition margin of its tubes, m/s^2 (inf: none)


def _fmt(v: float) -> str:
    return f"{v:.3f}"


def _max_payload(n: int, preset: str, radius: float) -> float:
    """Largest payload mass (kg) leaving an acceleration box >= 2 m/s^2 (authority 0.6)."""
    from payloadstl.control.hocbf_qp import acceleration_limit
    from payloadstl.errors import ScenarioError
    from payloadstl.params import SystemParams

    params = SystemParams.paper() if preset == "paper" else SystemParams.regular(n, radius)
    thrust = sum(u.max_thrust for u in params.uavs)
    uav_mass = params.total_mass - params.payload.mass
    lo, hi = 0.05, 20.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        try:
            ok = acceleration_limit(thrust, uav_mass + mid, params.gravity) >= 2.0
        except ScenarioError:
            ok = False
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def _place_obstacles(
    rng: random.Random,
    lines: list[str],
    legs: list[tuple[Vec3, Vec3]],
    start: Vec3,
    stops: list[tuple[Vec3, float]],
    horizon: float,
) -> int:
    """0-3 ball obstacles on random legs (module docstring) appended to ``lines``; how many."""
    n_obs = 0 if rng.random() < 1 / 3 else rng.randint(1, 3)
    placed = 0
    for _ in range(n_obs):
        for _attempt in range(20):
            a, b = rng.choice(legs)
            f = rng.uniform(0.25, 0.75)
            p = [a[i] + f * (b[i] - a[i]) for i in range(3)]
            ro = rng.uniform(0.4, 2.0)
            # a random direction perpendicular to the leg
            d = [b[i] - a[i] for i in range(3)]
            w = [rng.gauss(0, 1) for _ in range(3)]
            dd = sum(x * x for x in d) or 1.0
            k = sum(w[i] * d[i] for i in range(3)) / dd
            w = [w[i] - k * d[i] for i in range(3)]
            wn = math.sqrt(sum(x * x for x in w)) or 1.0
            off = rng.uniform(0, 1.2) * ro
            obstacle = tuple(p[i] + off * w[i] / wn for i in range(3))
            clear = all(math.dist(obstacle, q) > ro + rr + 0.3 for q, rr in [(start, 0.0), *stops])
            if clear and obstacle[2] - ro < 12.0:
                cc = ", ".join(_fmt(v) for v in obstacle)
                lines.append(f"always[0:{horizon:.2f}](dist(x, y, z, {cc}) >= {_fmt(ro)})")
                placed += 1
                break
    return placed


def _floor_and_box(
    rng: random.Random, start: Vec3, stops: list[tuple[Vec3, float]], points: list[Vec3], horizon: float
) -> list[str]:
    """A floor in a quarter of the missions, a safe box in a quarter (module docstring)."""
    lines: list[str] = []
    lowest = min([start[2]] + [c[2] - r for c, r in stops])
    if rng.random() < 0.25:
        floor = lowest - rng.uniform(0.3, 1.0)
        lines.append(f"always[0:{horizon:.2f}](z >= {_fmt(floor)})")
    if rng.random() < 0.25:
        lo = [min(p[i] for p in points) - rng.uniform(2, 6) for i in range(3)]
        hi = [max(p[i] for p in points) + rng.uniform(2, 6) for i in range(3)]
        lo[2] = min(lo[2], 0.0)
        parts = []
        for i, name in enumerate("xyz"):
            cen, half = 0.5 * (lo[i] + hi[i]), 0.5 * (hi[i] - lo[i])
            parts.append(f"abs({name} - {_fmt(cen)}) <= {_fmt(half)}")
        lines.append(f"always[0:{horizon:.2f}]({' and '.join(parts)})")
    return lines


def random_mission(rng: random.Random, index: int, seed: int = 0) -> MissionDraw:
    """One mission drawn from the distributions of the module docstring."""
    n = rng.choice((3, 4, 4, 4, 5, 6))
    preset = "paper" if n == 4 and rng.random() < 0.5 else "regular"
    radius = 0.35 if preset == "paper" else rng.uniform(0.3, 0.5)
    mass = rng.uniform(0.3, _max_payload(n, preset, radius))
    start = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(1, 4))
    n_stops = rng.randint(1, 4)
    stops: list[tuple[tuple[float, float, float], float]] = []
    prev = start
    for _ in range(n_stops):
        hop, az = rng.uniform(3, 15), rng.uniform(0, 2 * math.pi)
        z = rng.uniform(1, 8)
        horiz = math.sqrt(max(hop * hop - (z - prev[2]) ** 2, 1.0))
        c = (prev[0] + horiz * math.cos(az), prev[1] + horiz * math.sin(az), z)
        stops.append((c, rng.uniform(0.3, 1.5)))
        prev = c
    lines: list[str] = []
    t = 0.0
    prev = start
    for c, r in stops:
        dist = math.dist(prev, c)
        reach = max(MIN_REACH, dist / rng.uniform(0.5, 1.5))
        hold = rng.uniform(3, 10)
        ball = f"dist(x, y, z, {_fmt(c[0])}, {_fmt(c[1])}, {_fmt(c[2])}) <= {_fmt(r)}"
        lines.append(f"eventually[{t:.2f}:{t + reach:.2f}]({ball})")
        lines.append(f"always[{t + reach:.2f}:{t + reach + hold:.2f}]({ball})")
        t += reach + hold
        prev = c
    horizon = t
    points = [start] + [c for c, _ in stops]
    legs = list(itertools.pairwise(points))
    placed = _place_obstacles(rng, lines, legs, start, stops, horizon)
    lines += _floor_and_box(rng, start, stops, points, horizon)
    spec = "\nand ".join(lines)
    system = f'preset = "{preset}"\npayload_mass = {mass:.3f}\n'
    if preset == "regular":
        system += f"n_uavs = {n}\nradius = {radius:.3f}\n"
    name = f"mission-{seed}-{index:04d}"
    text = (
        f'name = "{name}"\n'
        f'description = "generated by payloadstl bench missions (seed {seed}, #{index}): '
        f'{n_stops} stop(s), {placed} obstacle(s), N = {n}"\n'
        f"duration = {horizon:.2f}\nseed = {index + 1}\n\n[system]\n{system}\n"
        f"[initial]\nposition = [{_fmt(start[0])}, {_fmt(start[1])}, {_fmt(start[2])}]\n\n"
        f'[spec]\ntext = """\n{spec}\n"""\n\n[backend]\nname = "analytic"\n'
    )
    return MissionDraw(name, text, placed)


#: The classes of :func:`tempting_mission`: missions that tempt the controller to trade a
#: safety conjunct for the reach.
TEMPTING = ("beside", "behind-short", "overshoot", "squeeze")


def tempting_mission(rng: random.Random, index: int, seed: int = 0, backend: str = "analytic") -> MissionDraw:
    """A mission that tempts the controller to trade safety for the reach (docs/controller.md,
    "Safety rows"); its class is ``TEMPTING[index % 4]``:

    - ``beside``: a stop with a ball obstacle beside it, 0.1-0.5 m between the tolerance ball
      and the obstacle, the approach passing the obstacle;
    - ``behind-short``: a stop behind a ball on the straight line with a reach window too
      short for the way around, flown with ``gamma.tubes = false`` and
      ``gamma.check_deadlines = false`` (the switches a user may set);
    - ``overshoot``: a fast approach (a short window over a long hop, flown with
      ``gamma.check_deadlines = false``) to a stop with a ball just beyond it on the line of
      approach;
    - ``squeeze``: a floor and a ceiling 0.15-0.4 m beyond a stop's tolerance ball.

    On MuJoCo the mission flies in a mean wind of 1.5-3 m/s (random heading) with the payload's
    mass scaled by 0.8-1.25, unmodelled.
    """
    kind = TEMPTING[index % len(TEMPTING)]
    start = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(2, 4))
    az = rng.uniform(0, 2 * math.pi)
    ux, uy = math.cos(az), math.sin(az)
    hop = rng.uniform(8, 14)
    z = rng.uniform(2.5, 5.0)
    stop = (start[0] + hop * ux, start[1] + hop * uy, z)
    r = rng.uniform(0.4, 1.0)
    reach = max(MIN_REACH, hop / rng.uniform(0.6, 1.2))
    gamma = ""
    lines: list[str] = []
    obstacle: tuple[tuple[float, float, float], float] | None = None
    if kind == "beside":
        ro = rng.uniform(0.5, 1.5)
        gap = rng.uniform(0.1, 0.5)
        side = rng.choice((-1.0, 1.0))
        d = r + gap + ro  # centre distance from the stop, sideways to the approach (tilted a little)
        ang = side * rng.uniform(0.6, 1.4)  # rad from the approach direction
        dx, dy = math.cos(az + math.pi - ang), math.sin(az + math.pi - ang)
        obstacle = ((stop[0] + d * dx, stop[1] + d * dy, z + rng.uniform(-0.3, 0.3)), ro)
    elif kind == "behind-short":
        ro = rng.uniform(0.8, 1.6)
        f = rng.uniform(0.4, 0.6)
        obstacle = ((start[0] + f * hop * ux, start[1] + f * hop * uy, 0.5 * (start[2] + z)), ro)
        reach = max(3.0, hop / rng.uniform(1.8, 2.6))  # fast: the way around does not fit
        gamma = "\n[gamma]\ntubes = false\ncheck_deadlines = false\n"
    elif kind == "overshoot":
        ro = rng.uniform(0.5, 1.2)
        gap = rng.uniform(0.1, 0.4)
        reach = max(3.0, hop / rng.uniform(1.6, 2.4))
        d = r + gap + ro
        obstacle = ((stop[0] + d * ux, stop[1] + d * uy, z), ro)
        gamma = "\n[gamma]\ncheck_deadlines = false\n"  # the window is short: flown as a user may
    hold = rng.uniform(3, 6)
    ball = f"dist(x, y, z, {_fmt(stop[0])}, {_fmt(stop[1])}, {_fmt(stop[2])}) <= {_fmt(r)}"
    horizon = reach + hold
    lines = [f"eventually[0:{reach:.2f}]({ball})", f"always[{reach:.2f}:{horizon:.2f}]({ball})"]
    placed = 0
    if obstacle is not None:
        cc = ", ".join(_fmt(v) for v in obstacle[0])
        lines.append(f"always[0:{horizon:.2f}](dist(x, y, z, {cc}) >= {_fmt(obstacle[1])})")
        placed = 1
    if kind == "squeeze":
        lo = min(start[2], z - r) - rng.uniform(0.15, 0.4)
        hi = max(start[2], z + r) + rng.uniform(0.15, 0.4)
        lines.append(f"always[0:{horizon:.2f}](z >= {_fmt(lo)})")
        lines.append(f"always[0:{horizon:.2f}](z <= {_fmt(hi)})")
    weather = ""
    if backend == "mujoco":
        weather = (
            f"\n[disturbance]\nwind_speed = {rng.uniform(1.5, 3.0):.3f}\n"
            f"wind_heading = {rng.uniform(0, 360):.1f}\npayload_mass_scale = {rng.uniform(0.8, 1.25):.3f}\n"
        )
    spec = "\nand ".join(lines)
    name = f"tempting-{seed}-{index:04d}-{kind}"
    text = (
        f'name = "{name}"\n'
        f'description = "generated by payloadstl bench missions --tempting (seed {seed}, #{index}): {kind}"\n'
        f"duration = {horizon:.2f}\nseed = {index + 1}\n\n[system]\npreset = \"paper\"\n\n"
        f"[initial]\nposition = [{_fmt(start[0])}, {_fmt(start[1])}, {_fmt(start[2])}]\n\n"
        f'[spec]\ntext = """\n{spec}\n"""\n{gamma}{weather}\n[backend]\nname = "analytic"\n'
    )
    return MissionDraw(name, text, placed, kind)


def fly_mission(
    draw: MissionDraw, backend: str, folder: str, overrides: tuple[str, ...] = ()
) -> MissionOutcome:
    """Fly one mission (scenario file written into ``folder``) and classify its end.

    ``overrides`` are ``section.key=value`` settings applied to every mission (as ``--set``).
    """
    from payloadstl.errors import PayloadSTLError
    from payloadstl.flight import FlightStatus, fly
    from payloadstl.report.summary import summarise
    from payloadstl.scenario import load_scenario

    t0 = time.perf_counter()
    path = Path(folder) / f"{draw.name}.toml"
    path.write_text(draw.text, encoding="utf-8")
    try:
        sc = load_scenario(str(path), [f"backend.name={backend}", *overrides])
        flight = fly(sc)
    except PayloadSTLError as exc:
        return MissionOutcome(draw.name, "refused", math.nan, str(exc).splitlines()[0][:300], draw.obstacles,
                              time.perf_counter() - t0)  # fmt: skip
    except Exception as exc:  # a bug: counted and kept to replay, the batch goes on
        why = f"{type(exc).__name__}: {exc}"[:300]
        return MissionOutcome(draw.name, "error", math.nan, why, draw.obstacles, time.perf_counter() - t0)
    z = flight.trace["z"]
    summary = summarise(flight)
    rho = summary.robustness
    if flight.status is FlightStatus.DIVERGED or float(z.min()) < -0.05:
        why = flight.reason if flight.status is FlightStatus.DIVERGED else f"payload at z = {z.min():.2f} m"
        outcome = "lost"
    elif flight.status is FlightStatus.SET_DOWN:  # the mission given up, the payload brought down
        outcome, why = ("broken" if summary.safety == "broken" else "violated"), flight.reason
    elif flight.status is not FlightStatus.COMPLETED:
        outcome, why = "lost", flight.reason
    elif summary.safety == "broken":
        outcome = "broken"
        why = f"safety broken: {summary.safety_worst} (robustness {summary.safety_robustness:+.3f} m)"
    else:
        outcome, why = ("satisfied" if rho > 0 else "violated"), f"robustness {rho:+.3f} m"
    margin = summary.least_tube_margin if summary.least_tube_margin is not None else math.inf
    return MissionOutcome(draw.name, outcome, rho, why, draw.obstacles, time.perf_counter() - t0, draw.kind,
                          summary.safety, margin)  # fmt: skip


def check_overrides(overrides: tuple[str, ...], backend: str) -> None:
    """Refuse (ScenarioError, naming the key) settings no generated mission could take."""
    from payloadstl.errors import ScenarioError
    from payloadstl.scenario import load_scenario

    draw = random_mission(random.Random("check"), 0)
    with tempfile.TemporaryDirectory(prefix="payloadstl-missions-") as folder:
        path = Path(folder) / "generated.toml"
        path.write_text(draw.text, encoding="utf-8")
        try:
            load_scenario(str(path), [f"backend.name={backend}", *overrides])
        except ScenarioError as exc:
            raise ScenarioError(str(exc).replace(str(path), "a generated mission")) from None


def _fly_index(args: tuple[int, int, str, str, tuple[str, ...], bool]) -> MissionOutcome:
    index, seed, backend, folder, overrides, tempting = args
    if tempting:
        draw = tempting_mission(random.Random(f"tempting-{seed}-{index}"), index, seed, backend)
    else:
        draw = random_mission(random.Random(f"{seed}-{index}"), index, seed)
    return fly_mission(draw, backend, folder, overrides)


@dataclass(frozen=True)
class MissionsResult:
    """Counts of :func:`run_missions` and where the missed missions were kept."""

    count: int
    seed: int
    backend: str
    outcomes: tuple[MissionOutcome, ...]
    seconds: float
    kept: str

    def counts(self) -> dict[str, int]:
        c = Counter(o.outcome for o in self.outcomes)
        return {k: c.get(k, 0) for k in OUTCOMES}

    def lines(self) -> list[str]:
        c = self.counts()
        n = max(1, len(self.outcomes))
        out = [
            f"missions: {len(self.outcomes)} generated (seed {self.seed}) on {self.backend} "
            f"in {self.seconds:.0f} s",
            "  " + ", ".join(f"{k} {c[k]} ({100 * c[k] / n:.1f} %)" for k in OUTCOMES),
        ]
        kinds = sorted({o.kind for o in self.outcomes} - {"random"})
        for kind in kinds:
            of = [o for o in self.outcomes if o.kind == kind]
            co = Counter(o.outcome for o in of)
            counts = ", ".join(f"{k} {co.get(k, 0)}" for k in OUTCOMES)
            out.append(f"  {kind} ({len(of)}): {counts}")
        flown = [o for o in self.outcomes if o.safety != "none"]
        if flown:
            broken = sum(o.safety == "broken" for o in flown)
            out.append(f"  safety: kept {len(flown) - broken}, broken {broken} "
                       f"(of {len(flown)} with a safety conjunct)")  # fmt: skip
        margins = [o.tube_margin for o in self.outcomes if math.isfinite(o.tube_margin)]
        if margins:
            broken = sum(m < 0 for m in margins)
            out.append(f"  tubes' shrink condition: least margin {min(margins):+.2f} m/s^2; broken in "
                       f"{broken} of {len(margins)} missions with tubes (the reach's risk)")  # fmt: skip
        with_obs = [o for o in self.outcomes if o.obstacles]
        if with_obs:
            co = Counter(o.outcome for o in with_obs)
            counts = ", ".join(f"{k} {co.get(k, 0)}" for k in OUTCOMES)
            out.append(f"  with obstacles ({len(with_obs)}): {counts}")
        for o in self.outcomes:
            if o.outcome != "satisfied":
                out.append(f"  {o.outcome:<9} {o.name}: {o.reason}")
        if self.kept:
            replay = f"payloadstl run FILE --backend {self.backend}"
            out.append(f"  missed missions kept in {self.kept} (replay: {replay})")
        return out

    def to_json(self) -> dict[str, object]:
        return {
            "count": self.count,
            "seed": self.seed,
            "backend": self.backend,
            "seconds": self.seconds,
            "counts": self.counts(),
            "kept": self.kept,
            "missed": [
                {"name": o.name, "outcome": o.outcome, "reason": o.reason}
                for o in self.outcomes
                if o.outcome != "satisfied"
            ],
        }


def run_missions(
    count: int = 200,
    seed: int = 0,
    backend: str = "analytic",
    workers: int = 1,
    keep: str | None = None,
    overrides: tuple[str, ...] = (),
    tempting: bool = False,
) -> MissionsResult:
    """Generate ``count`` missions from ``seed``, fly them on ``backend`` and count the outcomes
    (``tempting``: the classes of :func:`tempting_mission` instead of today's random missions).

    Every mission that is not satisfied is kept as a scenario file in ``keep`` (default: a
    new folder ``missions-<seed>`` under the system's temporary folder).
    """
    t0 = time.perf_counter()
    folder = tempfile.mkdtemp(prefix="payloadstl-missions-")
    jobs = [(i, seed, backend, folder, tuple(overrides), tempting) for i in range(count)]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            outcomes = list(pool.map(_fly_index, jobs))
    else:
        outcomes = [_fly_index(j) for j in jobs]
    missed = [o for o in outcomes if o.outcome != "satisfied"]
    kept = ""
    if missed:
        dest = Path(keep) if keep else Path(tempfile.gettempdir()) / f"payloadstl-missions-{seed}"
        dest.mkdir(parents=True, exist_ok=True)
        for o in missed:
            src = Path(folder) / f"{o.name}.toml"
            target = dest / src.name
            if not target.exists():
                target.write_text(src.read_text(encoding="utf-8"), encoding="utf-8")
        kept = str(dest)
    for f in Path(folder).glob("*.toml"):
        f.unlink()
    os.rmdir(folder)
    return MissionsResult(count, seed, backend, tuple(outcomes), time.perf_counter() - t0, kept)
