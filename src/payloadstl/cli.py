"""Command line: ``payloadstl check | bench | demo``.

Thin by design: each command parses its arguments, calls one library function and
prints. Errors caused by input (:class:`~payloadstl.errors.PayloadSTLError`) print as
one or two lines on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from payloadstl import __version__
from payloadstl.errors import PayloadSTLError, SpecError

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def _read_spec(value: str) -> tuple[str, str]:
    """``--spec`` value -> (text, origin); ``@file`` reads a file."""
    if value.startswith("@"):
        path = Path(value[1:])
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise SpecError(f"cannot read spec file {path}: {exc.strerror}") from None
    return value, ""


def _fmt(value: float) -> str:
    return f"{value:+.6g}"


def cmd_check(args: argparse.Namespace) -> int:
    from payloadstl.stl import Trace, check, parse

    text, origin = _read_spec(args.spec)
    formula = parse(text, origin=origin)
    trace = Trace.from_csv(args.trace)
    result = check(formula, trace)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
        return EXIT_OK
    verdict = "SATISFIED" if result.satisfied else "VIOLATED"
    print(f"trace: {args.trace} ({result.n_samples} samples, t = {result.t_start:g} .. {result.t_end:g} s)")
    print(f"robustness at t = {result.t_start:g}: {_fmt(result.robustness)}  {verdict}")
    if len(result.conjuncts) > 1:
        print("conjuncts:")
        for c in result.conjuncts:
            mark = "ok " if c.satisfied else "NO "
            print(f"  {mark}{_fmt(c.robustness):>12}  {c.spec}")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from payloadstl.bench.model import run_model_bench
    from payloadstl.bench.stl import run_stl_bench

    runners = {
        "stl": lambda: run_stl_bench(rtamt_repeat=0 if args.no_reference else 3, quick=args.quick),
        "model": lambda: run_model_bench(quick=args.quick),
    }
    results: dict[str, object] = {}
    for name in args.what or list(runners):
        res = runners[name]()
        results[name] = res.to_json()
        if not args.json:
            print("\n".join(res.lines()))
    if args.json:
        print(json.dumps(results, indent=2))
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    from payloadstl.examples import example_path

    spec = example_path("delivery.stl")
    trace = example_path("delivery_trace.csv")
    print(f"payloadstl {__version__} demo: the paper's delivery spec on a shipped example trace")
    print(f"  spec:  {spec}")
    ns = argparse.Namespace(spec=f"@{spec}", trace=str(trace), json=False)
    return cmd_check(ns)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="payloadstl",
        description="Multi-UAV payload missions in Signal Temporal Logic.",
    )
    parser.add_argument("--version", action="version", version=f"payloadstl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("check", help="robustness of a trace against an STL spec")
    p.add_argument("--spec", required=True, help="STL text, or @FILE to read it from a file")
    p.add_argument("--trace", required=True, help="CSV file with a header and a 't' column")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("bench", help="benchmarks (medians and ratios against references)")
    p.add_argument("what", nargs="*", choices=["stl", "model"], help="sections to run (default: all)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--no-reference", action="store_true", help="skip slow reference tools")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("demo", help="run the most complete example there is")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``payloadstl`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except PayloadSTLError as exc:
        print(f"payloadstl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("payloadstl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
