"""Fuzzing the spec pipeline: generated STL text through parse, check and compile.

:func:`random_spec` writes a spec from the grammar with hostile choices (numeric
extremes, huge and empty windows, deep unary nesting, long binary and until chains,
constant divisions by zero, unknown names) or mangles a valid one (random cuts,
insertions, bytes). :func:`run_fuzz` sends each one through :func:`~payloadstl.stl.parse`,
:func:`~payloadstl.stl.check` on a small trace and the barrier compiler, and counts the
outcomes. Every outcome must be a result or a :class:`~payloadstl.errors.PayloadSTLError`;
anything else is an uncaught exception and a bug. ``payloadstl bench fuzz``.
"""

from __future__ import annotations

import random
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from payloadstl.errors import PayloadSTLError

NUMBERS = (
    "0", "1", "2.5", "-3", "1e400", "-1e400", "1e308", "1e-320", "4.9e-324", "1e307", "0.0",
    "123456789012345678901234567890", ".5", "5.", "1e-5", "9" * 400, "1_000", "0x10", "inf", "nan",
)  # fmt: skip
NAMES = ("x", "y", "z", "t", "vx", "b", "G", "F", "U", "inf", "nan", "foo", "x.y", "_")
FUNCS = ("abs", "sqrt", "min", "max", "dist", "norminf", "exp", "log")
OPS = ("<=", "<", ">=", ">", "==", "!=")
JUNK = ("(", ")", "[", "]", ":", ",", "&", "|", "!", "->", "#", "\n", "\x00", "é", "∞", " ", "@", ";", "{")


def _number(r: random.Random) -> str:
    return r.choice(NUMBERS) if r.random() < 0.5 else repr(r.uniform(-100, 100))


def _interval(r: random.Random) -> str:
    if r.random() < 0.2:
        return ""
    a = r.choice(("0", "1", "5", "1e307", "1e300", "1e400", "0.1", "-1", "2", "1e-300"))
    b = r.choice(("inf", "5", "10", "1e308", "1e301", "1e400", "1", "0", "0.9", "1.2", "90"))
    sep = r.choice((":", ","))
    return f"[{a}{sep}{b}]"


def _expr(r: random.Random, depth: int) -> str:
    k = r.random()
    if depth <= 0 or k < 0.3:
        return r.choice(NAMES) if r.random() < 0.6 else _number(r)
    if k < 0.5:
        op = r.choice("+-*/")
        return f"{_expr(r, depth - 1)} {op} {_expr(r, depth - 1)}"
    if k < 0.6:
        return f"-{_expr(r, depth - 1)}"
    if k < 0.7:
        return f"({_expr(r, depth - 1)})"
    if k < 0.75:
        return f"{_number(r)} / 0"
    name = r.choice(FUNCS)
    n = r.choice((0, 1, 2, 3, 6)) if name != "dist" else r.choice((6, 6, 4, 3, 2))
    return f"{name}({', '.join(_expr(r, depth - 1) for _ in range(n))})"


def _formula(r: random.Random, depth: int) -> str:
    k = r.random()
    if depth <= 0 or k < 0.25:
        return f"{_expr(r, 2)} {r.choice(OPS)} {_expr(r, 2)}"
    if k < 0.35:
        return f"not {_formula(r, depth - 1)}"
    if k < 0.55:
        op = r.choice(("always", "eventually", "G", "F"))
        return f"{op}{_interval(r)}({_formula(r, depth - 1)})"
    if k < 0.65:
        return f"({_formula(r, depth - 1)}) until{_interval(r)} ({_formula(r, depth - 1)})"
    if k < 0.85:
        op = r.choice(("and", "or", "implies", "&", "|", "->"))
        return f"({_formula(r, depth - 1)}) {op} ({_formula(r, depth - 1)})"
    return f"({_formula(r, depth - 1)})"


def _deep(r: random.Random) -> str:
    n = r.choice((50, 100, 200, 201, 330, 500, 999, 1000, 3000))
    kind = r.randrange(6)
    if kind == 0:
        return "not " * n + "x <= 1"
    if kind == 1:
        return "always " * n + "x <= 1"
    if kind == 2:
        return " + ".join(["x"] * n) + " <= 1"
    if kind == 3:
        return " until ".join(["x <= 1"] * n)
    if kind == 4:
        return "(" * n + "x <= 1" + ")" * n
    return "-" * n + "x <= 1"


def _mangle(r: random.Random, text: str) -> str:
    chars = list(text)
    for _ in range(r.randint(1, 4)):
        op = r.randrange(3)
        pos = r.randrange(len(chars) + 1)
        if op == 0 and chars:
            del chars[min(pos, len(chars) - 1)]
        elif op == 1:
            chars.insert(pos, r.choice(JUNK))
        else:
            chars = chars[:pos]
    return "".join(chars)


def _plausible(r: random.Random, depth: int) -> str:
    """A spec a user might write: position predicates, sane windows, conjunctions."""
    if depth <= 0 or r.random() < 0.3:
        c = ", ".join(f"{r.uniform(-5, 5):.2f}" for _ in range(3))
        kind = r.randrange(4)
        if kind == 0:
            return f"dist(x, y, z, {c}) <= {r.uniform(0.2, 3):.2f}"
        if kind == 1:
            return f"norminf(x, y, z) <= {r.uniform(1, 20):.1f}"
        if kind == 2:
            return f"{r.choice(('x', 'y', 'z'))} {r.choice(OPS[:4])} {r.uniform(-3, 3):.2f}"
        return f"dist(x, y, z, {c}) >= {r.uniform(0.2, 2):.2f}"
    a = r.uniform(0, 5)
    b = a + r.uniform(0, 5)
    k = r.randrange(5)
    if k == 0:
        return f"eventually[{a:.2f}:{b:.2f}]({_plausible(r, depth - 1)})"
    if k == 1:
        return f"always[{a:.2f}:{b:.2f}]({_plausible(r, depth - 1)})"
    if k == 2:
        return f"({_plausible(r, depth - 1)}) until[{a:.2f}:{b:.2f}] ({_plausible(r, depth - 1)})"
    if k == 3:
        return f"({_plausible(r, depth - 1)}) and ({_plausible(r, depth - 1)})"
    return f"not ({_plausible(r, depth - 1)})" if r.random() < 0.3 else f"({_plausible(r, depth - 1)})"


def random_spec(r: random.Random) -> str:
    """One generated spec text (grammar-based, hostile numbers, deep chains, or mangled)."""
    k = r.random()
    if k < 0.08:
        return _deep(r)
    if k > 0.7:
        return _plausible(r, r.randint(0, 4))
    text = _formula(r, r.randint(0, 4))
    if k < 0.3:
        return _mangle(r, text)
    if k < 0.33:
        return "".join(r.choice(JUNK + NAMES + OPS) for _ in range(r.randint(0, 12)))
    return text


@dataclass(frozen=True)
class FuzzResult:
    """Counts by outcome of :func:`run_fuzz`."""

    n: int
    counts: dict[str, int]
    uncaught: tuple[tuple[str, str], ...]  # (exception type: message, spec) examples
    seconds: float
    seed: int = 0
    examples: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        out = [f"fuzz: {self.n} generated specs (seed {self.seed}) in {self.seconds:.1f} s"]
        for key, count in sorted(self.counts.items(), key=lambda kv: -kv[1]):
            out.append(f"  {count:>8}  {key}")
        bad = sum(v for k, v in self.counts.items() if k.startswith("uncaught"))
        out.append(f"  uncaught exceptions: {bad}")
        for err, spec in self.uncaught[:5]:
            out.append(f"    {err}  <- {spec[:100]!r}")
        return out

    def to_json(self) -> dict[str, object]:
        return {
            "n": self.n,
            "seed": self.seed,
            "seconds": self.seconds,
            "counts": self.counts,
            "uncaught": [list(u) for u in self.uncaught],
        }


def _trace() -> dict[str, np.ndarray]:
    t = np.arange(0.0, 10.01, 0.5)
    return {
        "t": t,
        "x": np.sin(t),
        "y": np.cos(t),
        "z": 0.1 * t,
        "vx": np.cos(t),
        "b": np.ones_like(t),
        "G": t,
        "F": -t,
        "U": t * 0,
        "foo": t,
        "_": t,
        "x.y": t,
    }


def fuzz_one(text: str, trace: dict[str, np.ndarray]) -> str:
    """The outcome of one spec: 'checked', 'compiled', an error class name, or 'uncaught ...'."""
    from payloadstl.barriers.synthesis import SynthesisOptions, compile_spec
    from payloadstl.stl import check, parse

    try:
        formula = parse(text)
    except PayloadSTLError as exc:
        return f"refused at parse: {type(exc).__name__}"
    try:
        check(formula, trace)
    except PayloadSTLError as exc:
        return f"refused at check: {type(exc).__name__}"
    try:
        compile_spec(formula, np.zeros(3), 10.0, SynthesisOptions(accel_limit=4.0))
    except PayloadSTLError as exc:
        return f"checked; not compiled: {type(exc).__name__}"
    return "checked and compiled"


def run_fuzz(n: int = 100_000, seed: int = 0) -> FuzzResult:
    """Fuzz ``n`` generated specs; uncaught exceptions are counted, not raised."""
    r = random.Random(seed)
    trace = _trace()
    counts: Counter[str] = Counter()
    uncaught: list[tuple[str, str]] = []
    t0 = time.perf_counter()
    for _ in range(n):
        text = random_spec(r)
        try:
            outcome = fuzz_one(text, trace)
        except Exception as exc:
            outcome = f"uncaught {type(exc).__name__}"
            if len(uncaught) < 50:
                uncaught.append((f"{type(exc).__name__}: {str(exc)[:80]}", text))
        counts[outcome] += 1
    return FuzzResult(n, dict(counts), tuple(uncaught), time.perf_counter() - t0, seed)
