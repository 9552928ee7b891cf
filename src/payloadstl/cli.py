"""Command line: ``payloadstl run | show | list | report | check | bench | demo``.

Thin by design: each command parses its arguments, calls one library function and
prints. Errors caused by input (:class:`~payloadstl.errors.PayloadSTLError`) print as
one or two lines on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from payloadstl import __version__
from payloadstl.errors import BackendUnavailable, PayloadSTLError, ScenarioError, SpecError
from payloadstl.sim.backend import BACKENDS

EXIT_OK = 0  # ran (a violated spec included) and the run folder is written
EXIT_BAD_INPUT = 2  # bad input: one line on stderr, nothing flown or nothing changed
EXIT_DIVERGED = 3  # the flight stopped as diverged; its partial trace is written
EXIT_RUN_ERRORS = 4  # a campaign ran, but some runs could not fly (listed, not counted)
EXIT_PEER_LOST = 5  # software in the loop: the other side (simulator or node) went away mid-flight
EXIT_SIGINT = 130  # stopped by Ctrl-C; the partial trace is written
EXIT_SIGTERM = 143  # stopped by SIGTERM; the partial trace is written


def _read_spec(value: str) -> tuple[str, str]:
    """``--spec`` value -> (text, origin); ``@file`` reads a file."""
    if value.startswith("@"):
        path = Path(value[1:])
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise SpecError(f"cannot read spec file {path}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise SpecError(f"spec file {path} is not UTF-8 text (byte {exc.start}: {exc.reason})") from None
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


def cmd_monitor(args: argparse.Namespace) -> int:
    import numpy as np

    from payloadstl.stl import parse
    from payloadstl.stl.online import SampleRun, monitor_blocks

    text, origin = _read_spec(args.spec)
    formula = parse(text, origin=origin)
    bad = 0
    judged = 0
    out = sys.stdout
    for item in monitor_blocks(formula, _stdin_blocks()):
        if isinstance(item, SampleRun):
            judged += len(item.t)
            out.write(_monitor_lines(item, args.json))
            continue
        judged += item.value is not None
        if item.value is None:
            bad += 1
            out.flush()
            print(f"payloadstl monitor: {item.error}", file=sys.stderr)
            if args.strict:
                return EXIT_BAD_INPUT
            continue
        v = item.value
        run = SampleRun(np.array([v.t]), np.array([v.lo]), np.array([v.hi]))
        out.write(_monitor_lines(run, args.json, end=item.end))
        out.flush()
    out.flush()
    if not judged:  # a header and nothing else (or only bad lines): there is no verdict to give
        print("payloadstl monitor: no samples after the CSV header: nothing to judge", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_BAD_INPUT if bad and args.strict else EXIT_OK


def _stdin_blocks() -> Iterator[str]:
    """Standard input as it arrives: what one read returns (up to 64 KiB), decoded; the output
    of each block is flushed before the next read, so a pipe reader sees each line judged."""
    import codecs
    import io

    try:
        fd = sys.stdin.fileno()
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):  # a text stream (tests)
        while block := sys.stdin.read(1 << 16):
            yield block
        return
    decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
    while True:
        sys.stdout.flush()
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            tail = decoder.decode(b"", final=True)
            if tail:
                yield tail
            return
        yield decoder.decode(chunk)


def _monitor_lines(run: Any, as_json: bool, end: bool = False) -> str:
    """The output lines of judged samples: text (``t = ... rho in [lo, hi]  verdict``) or JSON."""
    from payloadstl.stl.online import verdict_of

    out = []
    for t, lo, hi in zip(run.t.tolist(), run.lo.tolist(), run.hi.tolist(), strict=True):
        verdict = verdict_of(lo, hi)
        if as_json:
            tail = ', "end": true' if end else ""
            pair = f'"lo": {_json_num(lo)}, "hi": {_json_num(hi)}'
            out.append(f'{{"t": {t!r}, {pair}, "verdict": "{verdict}"{tail}}}')
        else:
            head = "end of input" if end else f"t = {t:<10g}"
            out.append(f"{head} rho in [{_fmt(lo)}, {_fmt(hi)}]  {verdict}")
    return "\n".join(out) + "\n" if out else ""


def _json_num(v: float) -> str:
    """A float as JSON (what ``json.dumps`` of :func:`payloadstl.stl.check.json_float` writes)."""
    if math.isfinite(v):
        return repr(v)
    return '"nan"' if math.isnan(v) else ('"inf"' if v > 0 else '"-inf"')


def cmd_bench(args: argparse.Namespace) -> int:
    from payloadstl.bench.controller import run_controller_bench
    from payloadstl.bench.fuzz import run_fuzz
    from payloadstl.bench.model import run_model_bench
    from payloadstl.bench.mujoco import run_mujoco_bench
    from payloadstl.bench.speed import run_speed_bench
    from payloadstl.bench.stl import run_stl_bench

    runners: dict[str, Callable[[], Any]] = {
        "stl": lambda: run_stl_bench(rtamt_repeat=0 if args.no_reference else 3, quick=args.quick),
        "model": lambda: run_model_bench(quick=args.quick),
        "controller": lambda: run_controller_bench(quick=args.quick),
        "mujoco": lambda: run_mujoco_bench(quick=args.quick),
        "speed": lambda: run_speed_bench(quick=args.quick),
        "fuzz": lambda: run_fuzz(10_000 if args.quick else 100_000, seed=0),
        "missions": lambda: _bench_missions(args),
        "suite": lambda: _bench_suite(args),
        "envelope": lambda: _bench_envelope(args),
    }
    results: dict[str, object] = {}
    flying = ("missions", "suite", "envelope")  # these fly many missions: only when asked
    for name in args.what or [n for n in runners if n not in flying]:
        res = runners[name]()
        results[name] = res.to_json()
        if not args.json:
            print("\n".join(res.lines()))
    if args.json:
        print(json.dumps(results, indent=2))
    return EXIT_OK


def _bench_envelope(args: argparse.Namespace) -> Any:
    from payloadstl.bench.envelope import run_envelope

    sets = tuple(args.set or ())
    return run_envelope(seed=args.seed or 9000, quick=args.quick, workers=args.workers, sets=sets)


def _bench_suite(args: argparse.Namespace) -> Any:
    from payloadstl.bench.suite import run_suite

    if args.seed < 0:
        raise ScenarioError(f"--seed must be >= 0, got {args.seed}")
    return run_suite(args.seed, max(1, args.count if args.count != 200 else 1), args.backend)


def _bench_missions(args: argparse.Namespace) -> Any:
    from payloadstl.bench.missions import check_overrides, run_missions

    if args.count < 1:
        raise ScenarioError(f"--count must be at least 1, got {args.count}")
    if args.seed < 0:
        raise ScenarioError(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 1:
        raise ScenarioError(f"--workers must be at least 1, got {args.workers}")
    overrides = tuple(args.set or ())
    check_overrides(overrides, args.backend)
    return run_missions(args.count, args.seed, args.backend, args.workers, args.keep, overrides,
                        tempting=args.tempting)  # fmt: skip


class _Progress:
    """A one-line progress bar on stderr (only when stderr is a terminal)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label = label
        self.enabled = enabled

    def __call__(self, t: float, total: float) -> None:
        if not self.enabled:
            return
        frac = min(1.0, t / total) if total > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {t:5.1f}/{total:.0f} s")
        sys.stderr.flush()
        if frac >= 1.0:
            sys.stderr.write("\n")


class _CampaignBar:
    """tqdm bar of a campaign with the running satisfaction rate (plain lines without tqdm)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.bar: Any = None

    def __enter__(self) -> _CampaignBar:
        return self

    def __call__(self, done: int, total: int, ok: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            try:
                from tqdm import tqdm  # type: ignore[import-untyped]
            except ImportError:
                sys.stderr.write(f"\r{self.label}: {done}/{total} runs, {ok} satisfied")
                sys.stderr.flush()
                return
            self.bar = tqdm(total=total, initial=done, desc=self.label, unit="run", file=sys.stderr)
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        if done:
            self.bar.set_postfix_str(f"satisfied {ok}/{done} ({100.0 * ok / done:.1f} %)")

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.enabled:
            sys.stderr.write("\n")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that a flight stops cleanly with its partial trace."""

    what = "terminated (SIGTERM)"


class _Signals:
    """SIGINT/SIGTERM handling for a run: interrupt the flight, but never the writing of its folder."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.deferring = False
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: object) -> None:
        self.received = self.received or signum
        if self.deferring:
            return  # remembered; the run folder is finished first
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def __enter__(self) -> _Signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def exit_code(self) -> int | None:
        if self.received is None:
            return None
        return EXIT_SIGTERM if self.received == signal.SIGTERM else EXIT_SIGINT


def cmd_run(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime

    from payloadstl.flight import FlightStatus, backend_for, fly
    from payloadstl.report import write_run
    from payloadstl.report.output import check_output, safe_run_name
    from payloadstl.scenario import load_scenario

    overrides = list(args.set or [])
    if args.seed is not None:
        if args.seed < 0:
            raise ScenarioError(f"--seed must be >= 0, got {args.seed}")
        overrides.append(f"seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    stamp = f"{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
    if args.out:
        out = Path(args.out)
    else:  # a new folder: a second run in the same second gets -2, -3, ...
        out = base = Path("runs") / f"{safe_run_name(sc.name)}-{stamp}"
        k = 1
        while out.exists():
            k += 1
            out = base.with_name(f"{base.name}-{k}")
    check_output(out, args.force)  # before a flight is spent on it
    if args.video:
        from payloadstl.report.video import prepare_gl

        prepare_gl()
    backend = backend_for(sc, args.backend)
    recorder = None
    if args.video:
        if not backend.renders:
            raise BackendUnavailable(
                f"--video needs a backend that renders, such as mujoco (this run uses {backend.name!r})"
            )
        from payloadstl.report.video import VideoRecorder

        recorder = VideoRecorder(backend, out.parent / f".{out.name}.video.mp4", fps=args.fps)
        backend.frame_hook = recorder
    progress = _Progress(f"{sc.name} ({backend.name})", sys.stderr.isatty() and not args.quiet)
    with _Signals() as signals:
        try:
            flight = fly(sc, backend=backend, progress=progress)
        finally:
            signals.deferring = True
            if recorder is not None:
                recorder.close()
        try:
            path, summary = write_run(
                flight,
                out,
                figures=not args.no_figures,
                video=recorder.path if recorder else None,
                force=args.force,
                mcap=args.mcap,
            )
        finally:
            if recorder is not None:
                recorder.path.unlink(missing_ok=True)  # moved into the run folder unless writing failed
    _print_flight(flight, summary, path)
    code = signals.exit_code()
    if code is not None:
        return code
    return EXIT_DIVERGED if flight.status in (FlightStatus.DIVERGED, FlightStatus.ERROR) else EXIT_OK


def _print_flight(flight: Any, summary: Any, path: Path) -> None:
    """The verdict line, a warning for a partial trace or the binding conjunct, the report path."""
    verdict = "SATISFIED" if summary.satisfied else "VIOLATED"
    if not flight.completed:  # robustness of a partial trace is not the mission's verdict
        verdict = f"{flight.status.value.upper()} (partial trace)"
    print(
        f"{flight.scenario.name} on {summary.backend}: {verdict}, robustness {summary.robustness:+.3f} m; "
        f"min b {_fmt_opt(summary.min_b)}; infeasible steps {summary.infeasible_steps}; "
        f"recovery steps {summary.recovery_steps}; "
        f"{summary.real_time_factor or 0.0:.1f}x real time"
    )
    if summary.safety != "none":
        print(f"safety {summary.safety}: worst {summary.safety_worst} "
              f"(robustness {summary.safety_robustness:+.3f} m); safety rows slack on "
              f"{summary.safety_slack_steps} steps")  # fmt: skip
    if not flight.completed:
        print(
            f"warning: {flight.reason}; the partial trace is in {path}",
            file=sys.stderr,
        )
    elif not summary.satisfied and summary.conjuncts:  # name the conjunct that binds
        low = min(summary.conjuncts, key=lambda c: c.robustness)
        print(f"binding conjunct: {low.spec} (robustness {low.robustness:+.3f} m)")
    print(f"report: {path / 'report.html'}")


def _domain(value: str) -> int:
    try:
        d = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a DDS domain id is an integer 0-232, got {value!r}") from None
    if not 0 <= d <= 232:
        raise argparse.ArgumentTypeError(f"a DDS domain id is 0-232, got {d}")
    return d


def _drop(value: str) -> float:
    try:
        p = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--drop is a probability in [0, 1), got {value!r}") from None
    if not 0.0 <= p < 1.0:
        raise argparse.ArgumentTypeError(f"--drop is a probability in [0, 1), got {p}")
    return p


def cmd_sim(args: argparse.Namespace) -> int:
    from payloadstl.flight import backend_for, check_disturbances
    from payloadstl.scenario import load_scenario
    from payloadstl.sil.server import SimOptions, serve, write_report

    sc = load_scenario(args.scenario, list(args.set or []))
    backend = backend_for(sc, args.backend)
    check_disturbances(sc, backend)
    mode = "realtime" if args.realtime else "lockstep"
    options = SimOptions(mode, args.domain, args.drop, drop_seed=sc.seed, node_timeout=args.node_timeout)
    with _Signals() as signals:
        report = serve(sc, backend, options)
    if args.report or args.out:
        write_report(report, Path(args.report) if args.report else Path(args.out) / "sim.json")
    print(f"{sc.name} simulator ({report.backend}, {report.mode}): {report.status}: {report.reason}; "
          f"{report.steps} steps, {report.held} held, {report.failsafe_steps} failsafe, "
          f"{report.dropped} dropped, {report.deadline_misses} deadline misses")  # fmt: skip
    return _sil_exit(signals, report.status in ("node-lost", "no-node"), report.status == "completed")


def _sil_exit(signals: _Signals, peer_lost: bool, completed: bool) -> int:
    """The exit code of ``sim``, ``node`` and ``sil``: a signal first, then a peer that went away."""
    code = signals.exit_code()
    if code is not None:
        return code
    if peer_lost:
        return EXIT_PEER_LOST
    return EXIT_OK if completed else EXIT_DIVERGED


def cmd_node(args: argparse.Namespace) -> int:
    from payloadstl.report import write_run
    from payloadstl.report.output import check_output
    from payloadstl.scenario import load_scenario
    from payloadstl.sil.node import fly_node

    sc = load_scenario(args.scenario, list(args.set or []))
    out = Path(args.out)
    check_output(out, args.force)
    with _Signals() as signals:
        try:
            flight, remote = fly_node(sc, args.domain, timeout=args.timeout)
        finally:
            signals.deferring = True
        sil = {"mode": remote.info.mode, "domain_id": args.domain, "node": remote.stats.summary(),
               "simulator": {"backend": remote.info.backend}}  # fmt: skip
        path, summary = write_run(flight, out, figures=not args.no_figures, force=args.force, mcap=True,
                                  sil=sil)  # fmt: skip
    _print_flight(flight, summary, path)
    return _sil_exit(signals, remote.lost, flight.completed)


def cmd_sil(args: argparse.Namespace) -> int:
    from payloadstl.report import write_run
    from payloadstl.report.output import check_output
    from payloadstl.scenario import load_scenario
    from payloadstl.sil.launch import fly_sil

    overrides = list(args.set or [])
    sc = load_scenario(args.scenario, overrides)
    out = Path(args.out)
    check_output(out, args.force)
    mode = "realtime" if args.realtime else "lockstep"
    with _Signals() as signals:
        try:
            res = fly_sil(sc, args.scenario, args.backend, domain_id=args.domain, mode=mode, drop=args.drop,
                          overrides=overrides, workdir=out.parent)  # fmt: skip
        finally:
            signals.deferring = True
        sil = {"mode": mode, "domain_id": res.domain_id, "node": res.node, "simulator": res.sim}
        path, summary = write_run(
            res.flight, out, figures=not args.no_figures, force=args.force, mcap=True, sil=sil
        )
    _print_flight(res.flight, summary, path)
    print(sil_line(res.sim))
    return _sil_exit(signals, res.peer_lost, res.flight.completed)


def sil_line(sim: dict[str, Any]) -> str:
    """The simulator's line of ``payloadstl sil``: its status, counts and latencies (those it has)."""
    counts = ", ".join(f"{sim.get(k, 0)} {k.replace('_steps', '').replace('_', ' ')}"
                       for k in ("held", "failsafe_steps", "dropped", "deadline_misses"))  # fmt: skip
    lat = sim.get("latency_ms") or {}
    timing = "".join(f", {k} {lat[k]:.2f} ms" for k in ("p50", "p99", "max") if k in lat)
    return f"simulator: {sim.get('status')}: {counts}" + (f"; command latency{timing[1:]}" if timing else "")


def _fmt_opt(value: float | None) -> str:
    return "none active" if value is None else f"{value:.3f}"


def cmd_plan(args: argparse.Namespace) -> int:
    from payloadstl.flight import plan_mission
    from payloadstl.scenario import load_scenario

    planned = plan_mission(load_scenario(args.scenario, list(args.set or [])))
    print("\n".join(planned.lines()))
    if args.out:
        Path(args.out).write_text(json.dumps(planned.to_json(), indent=2) + "\n", encoding="utf-8")
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    from payloadstl.scenario import dump_scenario, load_scenario

    print(dump_scenario(load_scenario(args.scenario, list(args.set or []))), end="")
    return EXIT_OK


def cmd_campaign(args: argparse.Namespace) -> int:
    from payloadstl.campaign import CampaignError, CampaignSpec, Distribution, run_campaign
    from payloadstl.scenario import load_scenario

    defaults = load_scenario(args.scenario, list(args.set or [])).campaign  # [campaign] of the file
    runs = args.runs if args.runs is not None else defaults.runs
    if args.runs is not None and args.runs < 1:
        raise CampaignError(f"--runs must be at least 1, got {args.runs}")
    if not runs:
        raise CampaignError("--runs is required (the scenario has no [campaign] runs)")
    spec = CampaignSpec(
        scenario=args.scenario,
        runs=runs,
        seed_start=args.seed_start,
        vary=tuple(Distribution.parse(v) for v in (args.vary or defaults.vary)),
        sets=tuple(args.set or []),
        backend=args.backend,
        stop_decided=args.stop_decided,
    )
    with _Signals(), _CampaignBar(f"campaign {args.scenario}", sys.stderr.isatty()) as bar:
        result = run_campaign(
            spec, args.out, workers=args.workers, scheduler=args.scheduler, progress=bar,
            keep_worst=args.keep_worst, figures=not args.no_figures,
        )  # fmt: skip
    print("\n".join(result.lines()))
    return EXIT_RUN_ERRORS if result.errors else EXIT_OK


class _FalsifyBar:
    """tqdm bar of a falsification with the lowest robustness so far (silent without a terminal)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.bar: Any = None

    def __enter__(self) -> _FalsifyBar:
        return self

    def __call__(self, done: int, total: int, best: float) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            try:
                from tqdm import tqdm
            except ImportError:
                sys.stderr.write(f"\r{self.label}: {done}/{total} flights, lowest {best:+.3f} m")
                sys.stderr.flush()
                return
            self.bar = tqdm(total=total, desc=self.label, unit="flight", file=sys.stderr)
        self.bar.update(done - self.bar.n)
        self.bar.set_postfix_str(f"lowest robustness {best:+.3f} m")

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()


def cmd_falsify(args: argparse.Namespace) -> int:
    from payloadstl.campaign import CampaignSpec, Distribution, FalsifyInterrupted, falsify

    spec = CampaignSpec(
        scenario=args.scenario,
        runs=1,
        seed_start=args.seed,
        vary=tuple(Distribution.parse(v) for v in args.vary or []),
        sets=tuple(args.set or []),
        backend=args.backend,
    )
    signals = _Signals()
    try:
        with signals, _FalsifyBar(f"falsify {args.scenario}", sys.stderr.isatty()) as bar:
            result = falsify(spec, args.budget, args.out, progress=bar)
    except FalsifyInterrupted as exc:
        print("\n".join(exc.result.lines()))
        print(f"payloadstl falsify: interrupted; the best so far is in {Path(args.out) / 'falsify.json'}",
              file=sys.stderr)  # fmt: skip
        return signals.exit_code() or EXIT_SIGINT
    print("\n".join(result.lines()))
    return EXIT_OK


def cmd_list(args: argparse.Namespace) -> int:
    from payloadstl.scenario import scenario_infos

    infos = scenario_infos()
    width = max(len(i.name) for i in infos)
    print(f"{'scenario':<{width}}  {'backend':<8} {'duration':>8}  {'N':>2}  description")
    for i in infos:
        print(f"{i.name:<{width}}  {i.backend:<8} {i.duration:>7g}s  {i.n_uavs:>2}  {i.description}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from payloadstl.report.output import rebuild_report

    if (Path(args.run_dir) / "manifest.json").is_file():  # a campaign folder
        from payloadstl.campaign.runner import rebuild_campaign_report

        print(f"report: {rebuild_campaign_report(args.run_dir)}")
        return EXIT_OK
    print(f"report: {rebuild_report(args.run_dir)}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    ns = argparse.Namespace(
        scenario="delivery",
        backend=None,
        out=args.out,
        seed=None,
        set=[],
        quiet=False,
        no_figures=False,
        video=False,
        fps=10.0,
        force=True,  # the demo replaces its own earlier run (never a folder it did not write)
        mcap=False,
    )
    return cmd_run(ns)


def _fps(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 1.0 <= value <= 120.0:
        raise argparse.ArgumentTypeError(f"must be between 1 and 120 frames per second, got {text}")
    return value


#: The scenario argument of sim, node and sil.
SIL_SCENARIO_HELP = "the scenario (shipped name or .toml; the node and the simulator must load the same)"


def _parser_monitor(sub: Any) -> None:
    """The ``monitor`` command's arguments."""
    p = sub.add_parser(
        "monitor", help="judge samples as they come: CSV lines on stdin -> robustness interval"
    )
    p.add_argument("--spec", required=True, help="the STL text, or @FILE")
    p.add_argument("--json", action="store_true", help='one object per sample: {"t", "lo", "hi", "verdict"}')
    p.add_argument("--strict", action="store_true", help="stop at the first bad line (exit 2)")
    p.set_defaults(func=cmd_monitor)


def _parser_check(sub: Any) -> None:
    """The ``check`` command's arguments."""
    p = sub.add_parser("check", help="robustness of a trace against an STL spec")
    p.add_argument("--spec", required=True, help="STL text, or @FILE to read it from a file")
    p.add_argument("--trace", required=True, help="CSV file with a header and a 't' column")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_check)


def _parser_bench(sub: Any) -> None:
    """The ``bench`` command's arguments."""
    p = sub.add_parser("bench", help="benchmarks (medians and ratios against references)")
    p.add_argument(
        "what",
        nargs="*",
        choices=["stl", "model", "controller", "mujoco", "speed", "fuzz", "missions", "suite", "envelope"],
        help="sections to run (default: all but missions, suite and envelope, which fly many missions)",
    )
    p.add_argument("--count", type=int, default=200, help="missions: how many to generate and fly")
    p.add_argument("--tempting", action="store_true",
                   help="missions: the classes that tempt the controller to trade safety")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="missions: seed of the generator")
    p.add_argument("--backend", default="analytic", choices=BACKENDS.names(), help="missions: the simulator")
    p.add_argument("--workers", type=int, default=2, help="missions: processes flying in parallel")
    p.add_argument("--keep", help="missions: folder for the missed missions' scenario files")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="missions, envelope: a setting for every mission"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--no-reference", action="store_true", help="skip slow reference tools")
    p.set_defaults(func=cmd_bench)


def _parser_run(sub: Any) -> None:
    """The ``run`` command's arguments."""
    p = sub.add_parser("run", help="fly a scenario and write its run folder")
    p.add_argument("scenario", help="shipped scenario name (payloadstl list) or a .toml file")
    p.add_argument("--backend", choices=BACKENDS.names(), help="simulator (default: the scenario's)")
    p.add_argument("--out", help="run folder (default runs/<scenario>-<UTC time>)")
    p.add_argument("--seed", type=int, help="random seed (sensor noise, wind)")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a scenario key, e.g. controller.k1=3"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--video", action="store_true", help="render video.mp4 offscreen (MuJoCo backend)")
    p.add_argument("--fps", type=_fps, default=10.0, help="video frame rate, 1-120 (default 10)")
    p.add_argument("--force", action="store_true", help="replace an earlier run folder at --out")
    p.add_argument(
        "--mcap", action="store_true", help="also write flight.mcap (ROS 2 log for Foxglove; sil extra)"
    )
    p.set_defaults(func=cmd_run)


def _parser_sim(sub: Any) -> None:
    """The ``sim`` command's arguments."""
    p = sub.add_parser("sim", help="serve a simulator over DDS (ROS 2 topics) for a payloadstl node")
    p.add_argument("scenario", help=SIL_SCENARIO_HELP)
    p.add_argument("--backend", choices=BACKENDS.names(), help="simulator (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="wall-clock periods (default: lockstep)")
    p.add_argument("--drop", type=_drop, default=0.0, help="inject message loss: drop this share of commands")
    p.add_argument("--domain", type=_domain, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
                   help="DDS domain id (default $ROS_DOMAIN_ID or 0)")  # fmt: skip
    p.add_argument("--node-timeout", type=float, default=3.0, help="s without a command: the node is lost")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--report", help="write the simulator's report (JSON) to this file")
    p.add_argument("--out", help="write sim.json into this folder")
    p.set_defaults(func=cmd_sim)


def _parser_node(sub: Any) -> None:
    """The ``node`` command's arguments."""
    p = sub.add_parser("node", help="fly a scenario as a DDS node against a payloadstl sim")
    p.add_argument("scenario", help=SIL_SCENARIO_HELP)
    p.add_argument("--domain", type=_domain, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
                   help="DDS domain id (default $ROS_DOMAIN_ID or 0)")  # fmt: skip
    p.add_argument("--timeout", type=float, default=5.0, help="s without a state: the simulator is lost")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", required=True, help="run folder (with flight.mcap and sil.json)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--force", action="store_true", help="replace an earlier run folder at --out")
    p.set_defaults(func=cmd_node)


def _parser_sil(sub: Any) -> None:
    """The ``sil`` command's arguments."""
    p = sub.add_parser(
        "sil", help="software in the loop: the simulator and the node as two processes over DDS"
    )
    p.add_argument("scenario", help=SIL_SCENARIO_HELP)
    p.add_argument("--backend", choices=BACKENDS.names(), help="simulator (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="wall-clock periods (default: lockstep)")
    p.add_argument("--drop", type=_drop, default=0.0, help="inject message loss: drop this share of commands")
    p.add_argument("--domain", type=_domain, help="DDS domain id (default: a free one, locked while flying)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", required=True, help="run folder (with flight.mcap and sil.json)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--force", action="store_true", help="replace an earlier run folder at --out")
    p.set_defaults(func=cmd_sil)


def _parser_campaign(sub: Any) -> None:
    """The ``campaign`` command's arguments."""
    p = sub.add_parser("campaign", help="fly many seeded missions with drawn disturbances (Dask)")
    p.add_argument("scenario", help="shipped scenario name or a .toml file")
    p.add_argument("--runs", type=int, help="number of missions (default: the scenario's [campaign] runs)")
    p.add_argument("--seed-start", type=int, default=1, help="seed of the first run (default 1)")
    p.add_argument(
        "--vary",
        action="append",
        metavar="KEY=DIST",
        help="uniform(a,b), normal(mu,sigma), choice(a,...), ball(r)",
    )
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a scenario key for every run"
    )
    p.add_argument("--backend", choices=BACKENDS.names(), help="simulator (default: the scenario's)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, help="LocalCluster worker processes (default 2)")
    group.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument(
        "--keep-worst",
        type=int,
        default=3,
        metavar="K",
        help="run folders of the K lowest satisfied runs (OUT/worst)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the campaign figures and report.html")
    p.add_argument(
        "--stop-decided",
        action="store_true",
        help="stop each run once its verdict is certain (online monitor): the same verdicts, less flight",
    )
    p.add_argument(
        "--out", required=True, help="campaign folder (results.csv, summary.json); rerun to continue"
    )
    p.set_defaults(func=cmd_campaign)


def _parser_falsify(sub: Any) -> None:
    """The ``falsify`` command's arguments."""
    p = sub.add_parser("falsify", help="search the --vary ranges for the lowest robustness")
    p.add_argument("scenario", help="shipped scenario name or a .toml file")
    p.add_argument(
        "--vary", action="append", metavar="KEY=DIST", help="the ranges searched (as for campaign)"
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--backend", choices=BACKENDS.names(), help="simulator (default: the scenario's)")
    p.add_argument("--budget", type=int, default=40, help="number of flights (default 40)")
    p.add_argument("--seed", type=int, default=1, help="run seed of every flight (default 1)")
    p.add_argument("--out", required=True, help="folder for falsify.json and the worst run's folder")
    p.set_defaults(func=cmd_falsify)


def _parser_plan(sub: Any) -> None:
    """The ``plan`` command's arguments."""
    p = sub.add_parser("plan", help="plan a scenario without flying it: the choices, the legs, their windows")
    p.add_argument("scenario", help="shipped scenario name (payloadstl list) or a .toml file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", help="also write the plan as JSON to this file")
    p.set_defaults(func=cmd_plan)


def _parser_show(sub: Any) -> None:
    """The ``show`` command's arguments."""
    p = sub.add_parser("show", help="print a scenario fully resolved (every key, defaults included) as TOML")
    p.add_argument("scenario", help="shipped scenario name (payloadstl list) or a .toml file")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a scenario key, e.g. controller.k1=3"
    )
    p.set_defaults(func=cmd_show)


def _parser_list(sub: Any) -> None:
    """The ``list`` command's arguments."""
    p = sub.add_parser("list", help="list the shipped scenarios")
    p.set_defaults(func=cmd_list)


def _parser_report(sub: Any) -> None:
    """The ``report`` command's arguments."""
    p = sub.add_parser("report", help="rebuild the figures and report.html of a run or campaign folder")
    p.add_argument("run_dir", help="a run folder (summary.json, trace.csv) or a campaign folder")
    p.set_defaults(func=cmd_report)


def _parser_demo(sub: Any) -> None:
    """The ``demo`` command's arguments."""
    p = sub.add_parser("demo", help="fly the delivery mission (as make demo does)")
    p.add_argument("--out", default="runs/demo-delivery", help="run folder (default runs/demo-delivery)")
    p.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="payloadstl",
        description="Multi-UAV payload missions in Signal Temporal Logic.",
    )
    parser.add_argument("--version", action="version", version=f"payloadstl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _parser_monitor(sub)
    _parser_check(sub)
    _parser_bench(sub)
    _parser_run(sub)
    _parser_sim(sub)
    _parser_node(sub)
    _parser_sil(sub)
    _parser_campaign(sub)
    _parser_falsify(sub)
    _parser_plan(sub)
    _parser_show(sub)
    _parser_list(sub)
    _parser_report(sub)
    _parser_demo(sub)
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
    except KeyboardInterrupt as exc:
        detail = f": {exc}" if type(exc).__name__ == "CampaignInterrupted" else ""
        print(f"payloadstl {args.command}: interrupted{detail}", file=sys.stderr)
        term = isinstance(exc, Terminated) or isinstance(exc.__cause__, Terminated)
        return EXIT_SIGTERM if term else EXIT_SIGINT
    except BrokenPipeError:  # the reader went away (| head): the work is done, say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
