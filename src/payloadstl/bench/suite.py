"""The STL planning benchmark families, in 3-D at the payload's scale: planned, flown, counted.

``payloadstl bench suite [--seed S] [--per N] [--backend B]``. The families of stlpy's
``benchmarks/`` (ReachAvoid, EitherOr, NarrowPassage, RandomMultitarget, DoorPuzzle,
SteppingStones, NonlinearReachAvoid) moved to a 20-30 m field at heights of 2-5 m, plus
three patterns mission writers use (a box goal behind a ball, reach-and-stay ``F G``, a
patrol ``G F``). Each instance is drawn from the seed (its own layout, never a shipped
one) as a scenario file and flown like ``payloadstl bench missions`` flies its missions
(:func:`payloadstl.bench.missions.fly_mission`: satisfied, violated with safety kept,
broken, refused, lost). The planning time of each (``plan_mission``: the planner and the
barrier compiler, no flight) is a figure of its own.
"""

from __future__ import annotations

import math
import random
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from payloadstl.bench.missions import OUTCOMES, MissionDraw, MissionOutcome, fly_mission

FAMILIES = (
    "reach-avoid",
    "either-or",
    "narrow-passage",
    "multitarget",
    "door-puzzle",
    "stepping-stones",
    "nonlinear-reach-avoid",
    "box-behind-ball",
    "reach-and-stay",
    "patrol",
)

Vec3 = tuple[float, float, float]


def _f(v: float) -> str:
    return f"{v:.2f}"


def _box(c: Vec3, h: Vec3) -> str:
    return " and ".join(f"abs({_minus(n, c[i])}) <= {_f(h[i])}" for i, n in enumerate("xyz"))


def _minus(name: str, v: float) -> str:
    return f"{name} - {_f(v)}" if v >= 0 else f"{name} + {_f(-v)}"


def _ball(c: Vec3, r: float) -> str:
    return f"dist(x, y, z, {_f(c[0])}, {_f(c[1])}, {_f(c[2])}) <= {_f(r)}"


def _avoid_ball(c: Vec3, r: float) -> str:
    return f"dist(x, y, z, {_f(c[0])}, {_f(c[1])}, {_f(c[2])}) >= {_f(r)}"


def _scenario(name: str, family: str, start: Vec3, duration: float, lines: list[str]) -> str:
    spec = "\nand ".join(lines)
    return (
        f'name = "{name}"\ndescription = "payloadstl bench suite: {family}"\n'
        f"duration = {duration:.1f}\nseed = 1\n\n[system]\npreset = \"paper\"\n\n"
        f"[initial]\nposition = [{_f(start[0])}, {_f(start[1])}, {_f(start[2])}]\n\n"
        f'[spec]\ntext = """\n{spec}\n"""\n\n[backend]\nname = "analytic"\n'
    )


#: A family's spec lines, duration (s) and number of obstacles.
_Built = tuple[list[str], float, int]


def _reach_avoid(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """reach-avoid: F G goal box, G not obstacle box on the way."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    ob = (L / 2, rng.uniform(-1.0, 1.0), z)
    lines.append(f"always[0:{duration:g}](not ({_box(ob, (1.5, rng.uniform(1.5, 3.0), 3.0))}))")
    goal = (L, rng.uniform(-2, 2), z)
    lines.append(f"eventually[0:40](always[0:10]({_box(goal, (1.2, 1.2, 1.2))}))")
    obstacles = 1
    return lines, duration, obstacles


def _either_or(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """either-or: visit T1 or T2, then the goal; avoid the box between."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    ob = (L / 2, 0.0, z)
    lines.append(f"always[0:{duration:g}](not ({_box(ob, (1.5, 1.5, 3.0))}))")
    t1, t2 = (L / 3, 7.0 * side, z), (L / 3, -7.0 * side, z + rng.uniform(-1, 1))
    lines.append(f"(eventually[0:25]({_ball(t1, 1.0)}) or eventually[0:25]({_ball(t2, 1.0)}))")
    lines.append(f"eventually[25:50](always[0:8]({_box((L, 0.0, z), (1.2, 1.2, 1.2))}))")
    obstacles = 1
    return lines, duration, obstacles


def _narrow_passage(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """narrow-passage: two boxes leave a 3 m gap; reach either goal."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    gap = rng.uniform(2.6, 3.4)
    for s in (-1.0, 1.0):
        c = (L / 2, s * (gap / 2 + 3.0), z)
        lines.append(f"always[0:{duration:g}](not ({_box(c, (1.5, 3.0, 4.0))}))")
    g1, g2 = (L, 4.0, z), (L, -4.0, z)
    either = [f"eventually[0:45](always[0:8]({_ball(g, 1.0)}))" for g in (g1, g2)]
    lines.append("(" + " or ".join(either) + ")")
    obstacles = 2
    return lines, duration, obstacles


def _multitarget(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """multitarget: one of each group, any order; a ball obstacle."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    groups = []
    for _group in range(3):
        members = []
        for _ in range(2):
            c = (rng.uniform(4, L), rng.uniform(-10, 10), rng.uniform(2, 5))
            members.append(f"eventually[0:70]({_ball(c, 1.0)})")
        groups.append("(" + " or ".join(members) + ")")
    lines += groups
    lines.append(f"always[0:80]({_avoid_ball((L / 2, rng.uniform(-3, 3), z), 1.2)})")
    duration, obstacles = 80.0, 1
    return lines, duration, obstacles


def _door_puzzle(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """door-puzzle: the door is shut until its key is visited."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    wall_y = 2.5 + 1.5
    key = (rng.uniform(5.0, L / 2 - 3.0), -8.0 * side, z)  # clear of the wall (1 m thick at L / 2)
    door = (L / 2, 0.0, z)
    for s in (-1.0, 1.0):  # walls either side of the doorway
        c = (L / 2, s * (wall_y + 5.0), z)
        lines.append(f"always[0:90](not ({_box(c, (1.0, 5.0, 4.0))}))")
    lines.append(f"(not ({_box(door, (1.0, wall_y, 4.0))})) until[0:50]({_ball(key, 1.0)})")
    lines.append(f"eventually[0:50]({_ball(key, 1.0)})")
    lines.append(f"eventually[50:80](always[0:8]({_ball((L, 0.0, z), 1.0)}))")
    duration, obstacles = 90.0, 3
    return lines, duration, obstacles


def _stepping_stones(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """stepping-stones: stay on a union of stones that turns: reach the last one."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    stones, c = [], (0.0, 0.0, z)
    runs = [rng.randint(1, 2) for _ in range(4)]  # stones ahead, sideways, ahead, sideways
    steps = [(1.0, 0.0) if r % 2 == 0 else (0.0, side) for r, n in enumerate(runs) for _ in range(n)]
    for k in range(len(steps) + 1):
        if k:  # 2.6-3.0 m on from the last stone, ahead or sideways, 0.3 m off its line
            step, jitter = rng.uniform(2.6, 3.0), rng.uniform(-0.3, 0.3)
            dx, dy = steps[k - 1]
            c = (c[0] + dx * step + dy * jitter, c[1] + dy * step + dx * jitter, z)
        stones.append(_box(c, (rng.uniform(2.2, 2.6), rng.uniform(2.2, 2.6), 2.0)))
    lines.append("always[0:60](" + " or ".join(f"({s})" for s in stones) + ")")
    lines.append(f"eventually[0:50](always[0:5]({_ball(c, 1.0)}))")
    return lines, duration, obstacles


def _nonlinear_reach_avoid(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """nonlinear-reach-avoid: the paper's fragment: a ball obstacle, a ball goal."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    lines.append(f"always[0:{duration:g}]({_avoid_ball((L / 2, rng.uniform(-0.5, 0.5), z), 2.5)})")
    goal = (L, 0.0, z)
    lines.append(f"eventually[0:35]({_ball(goal, 1.0)}) and always[35:45]({_ball(goal, 1.0)})")
    duration, obstacles = 45.0, 1
    return lines, duration, obstacles


def _box_behind_ball(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """box-behind-ball: box-behind-ball."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    lines.append(f"always[0:{duration:g}]({_avoid_ball((L / 2, rng.uniform(-0.3, 0.3), z), 2.0)})")
    goal = (L, 0.0, z)
    box = _box(goal, (1.0, 1.0, 1.0))
    lines.append(f"eventually[0:35]({box}) and always[35:45]({box})")
    duration, obstacles = 45.0, 1
    return lines, duration, obstacles


def _reach_and_stay(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """reach-and-stay: reach-and-stay."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    goal = (L * 0.7, 6.0 * side, z + rng.uniform(-1, 1))
    lines.append(f"eventually[10:40](always[0:{rng.uniform(5, 12):.1f}]({_ball(goal, 1.0)}))")
    lines.append(f"always[0:{duration:g}](z >= 1)")
    return lines, duration, obstacles


def _patrol(rng: random.Random, L: float, z: float, side: float) -> _Built:
    """patrol: patrol between two stops."""
    lines: list[str] = []
    duration, obstacles = 60.0, 0
    a, b = (8.0, 2.5 * side, z), (8.0, -2.5 * side, z)
    gap = rng.uniform(18.0, 22.0)
    lines.append(f"always[5:45](eventually[0:{gap:.1f}]({_ball(a, 1.0)}))")
    lines.append(f"always[5:45](eventually[0:{gap:.1f}]({_ball(b, 1.0)}))")
    duration = 45.0 + gap
    return lines, duration, obstacles


#: Each family's spec lines, duration (s) and obstacle count, from the instance's rng and field.
_BUILDERS = {
    "reach-avoid": _reach_avoid,
    "either-or": _either_or,
    "narrow-passage": _narrow_passage,
    "multitarget": _multitarget,
    "door-puzzle": _door_puzzle,
    "stepping-stones": _stepping_stones,
    "nonlinear-reach-avoid": _nonlinear_reach_avoid,
    "box-behind-ball": _box_behind_ball,
    "reach-and-stay": _reach_and_stay,
    "patrol": _patrol,
}


def instance(family: str, rng: random.Random, index: int, seed: int) -> MissionDraw:
    """One instance of ``family`` drawn from ``rng`` (module docstring)."""
    z = rng.uniform(2.5, 4.0)
    start: Vec3 = (0.0, 0.0, z)
    L = rng.uniform(20.0, 28.0)  # the field's length, m
    side = rng.choice((-1.0, 1.0))
    build = _BUILDERS.get(family, _patrol)
    lines, duration, obstacles = build(rng, L, z, side)
    name = f"suite-{seed}-{index:03d}-{family}"
    return MissionDraw(name, _scenario(name, family, start, duration, lines), obstacles, family)


@dataclass(frozen=True)
class SuiteResult:
    """Outcomes per family and the planning times (s) of :func:`run_suite`."""

    seed: int
    backend: str
    outcomes: tuple[MissionOutcome, ...]
    plan_seconds: tuple[float, ...]
    seconds: float

    def to_json(self) -> dict[str, object]:
        return {
            "seed": self.seed,
            "backend": self.backend,
            "seconds": self.seconds,
            "instances": [
                {"name": o.name, "family": o.kind, "outcome": o.outcome, "reason": o.reason,
                 "plan_seconds": p if math.isfinite(p) else None}
                for o, p in zip(self.outcomes, self.plan_seconds, strict=True)
            ],
        }

    def lines(self) -> list[str]:
        n = len(self.outcomes)
        out = [f"suite: {n} instances (seed {self.seed}) on {self.backend} in {self.seconds:.0f} s"]
        for fam in FAMILIES:
            of = [o for o in self.outcomes if o.kind == fam]
            if not of:
                continue
            c = Counter(o.outcome for o in of)
            counts = ", ".join(f"{k} {c[k]}" for k in OUTCOMES if c.get(k))
            rho = [o.robustness for o in of if math.isfinite(o.robustness)]
            out.append(f"  {fam:<22} {counts}" + (f"; robustness min {min(rho):+.3f} m" if rho else ""))
        t = sorted(p for p in self.plan_seconds if math.isfinite(p))
        if t:
            out.append(f"  planning (planner + compiler): median {t[len(t) // 2]:.2f} s, max {t[-1]:.2f} s")
        for o in self.outcomes:
            if o.outcome != "satisfied":
                out.append(f"  {o.outcome:<9} {o.name}: {o.reason[:160]}")
        return out


def _plan_time(draw: MissionDraw, folder: str) -> float:
    from payloadstl.errors import PayloadSTLError
    from payloadstl.flight import plan_mission
    from payloadstl.scenario import load_scenario

    path = Path(folder) / f"{draw.name}.plan.toml"
    path.write_text(draw.text, encoding="utf-8")
    t0 = time.perf_counter()
    try:
        plan_mission(load_scenario(str(path)))
    except PayloadSTLError:
        return math.nan
    return time.perf_counter() - t0


def run_suite(
    seed: int = 0, per: int = 1, backend: str = "analytic", families: tuple[str, ...] = FAMILIES
) -> SuiteResult:
    """Draw ``per`` instances of each family from ``seed``, plan and fly each on ``backend``."""
    t0 = time.perf_counter()
    outcomes, plans = [], []
    with tempfile.TemporaryDirectory(prefix="payloadstl-suite-") as folder:
        for k, fam in enumerate(families):
            for j in range(per):
                draw = instance(fam, random.Random(f"suite-{seed}-{fam}-{j}"), k * per + j, seed)
                plans.append(_plan_time(draw, folder))
                outcomes.append(fly_mission(draw, backend, folder))
    return SuiteResult(seed, backend, tuple(outcomes), tuple(plans), time.perf_counter() - t0)


__all__ = ["FAMILIES", "SuiteResult", "instance", "run_suite"]
