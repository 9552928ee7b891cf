"""Software in the loop in two processes: the simulator as a child, the node here.

:func:`fly_sil` starts ``python -m payloadstl sim`` on a DDS domain, flies the scenario
with :func:`payloadstl.sil.node.fly_node` and collects the simulator's report. The child is
always reaped: it ends by itself when the flight ends, and is terminated (then killed)
otherwise; no process is left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from payloadstl.errors import BackendUnavailable
from payloadstl.flight import Flight
from payloadstl.scenario import Scenario
from payloadstl.sil.node import fly_node


@dataclass(frozen=True)
class SILResult:
    """A flight over DDS: the node's flight, what the simulator reported (``sim.json``) and the
    node's measurements (wait, compute, period; ms)."""

    flight: Flight
    sim: dict[str, Any]
    node: dict[str, Any]
    domain_id: int
    mode: str
    peer_lost: bool = False  #: the simulator went away mid-flight (the flight is ``stopped``)


def sim_command(
    scenario: str,
    backend: str | None,
    domain_id: int,
    mode: str,
    drop: float,
    report: Path,
    overrides: list[str],
) -> list[str]:
    """The ``payloadstl sim`` command line of the child."""
    cmd = [
        sys.executable,
        "-m",
        "payloadstl",
        "sim",
        scenario,
        "--domain",
        str(domain_id),
        "--report",
        str(report),
    ]
    if backend:
        cmd += ["--backend", backend]
    if mode == "realtime":
        cmd.append("--realtime")
    if drop:
        cmd += ["--drop", repr(drop)]
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def fly_sil(
    sc: Scenario,
    scenario: str,
    backend: str | None = None,
    *,
    domain_id: int | None = None,
    mode: str = "lockstep",
    drop: float = 0.0,
    overrides: list[str] | None = None,
    timeout: float = 5.0,
    workdir: Path | None = None,
) -> SILResult:
    """Fly ``sc`` (loaded from ``scenario`` with ``overrides``) with the simulator in a child process.

    ``domain_id`` defaults to a free one: a domain this machine's other ``fly_sil`` calls do not
    hold (each holds a lock file on its domain while it flies). ``workdir``: where the child's
    report and stderr are kept while it flies (a hidden folder, removed at the end; default the
    system's temporary directory), so that a ``sil`` killed hard leaves its leftovers beside its
    run folder, not in the temporary directory.
    """
    with contextlib.ExitStack() as stack:
        dom = stack.enter_context(free_domain()) if domain_id is None else domain_id
        if workdir is not None:
            Path(workdir).mkdir(parents=True, exist_ok=True)
        return _fly_sil(sc, scenario, backend, dom, mode, drop, list(overrides or []), timeout, workdir)


@contextlib.contextmanager
def free_domain(first: int = 1, last: int = 200) -> Iterator[int]:
    """A DDS domain id in ``[first, last]`` that no other holder of this lock uses, held while inside.

    Starts from one derived from the process id; each candidate is claimed by an exclusive
    ``flock`` on ``payloadstl-dds-<id>.lock`` in the temporary directory (released by the
    kernel when the process ends, however it ends).
    """
    import fcntl

    span = last - first + 1
    start = os.getpid() % span
    lock_dir = Path(tempfile.gettempdir())
    for k in range(span):
        dom = first + (start + k) % span
        fh = (lock_dir / f"payloadstl-dds-{dom}.lock").open("a")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield dom
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            fh.close()
        return
    raise BackendUnavailable(f"every DDS domain {first}-{last} is in use on this machine; pass --domain")


def _fly_sil(
    sc: Scenario,
    scenario: str,
    backend: str | None,
    dom: int,
    mode: str,
    drop: float,
    overrides: list[str],
    timeout: float,
    workdir: Path | None,
) -> SILResult:
    with tempfile.TemporaryDirectory(prefix=".payloadstl-sil-", dir=workdir) as tmp:
        report = Path(tmp) / "sim.json"
        cmd = sim_command(scenario, backend, dom, mode, drop, report, overrides)
        err_path = Path(tmp) / "sim.err"  # a file, not a pipe: a chatty child never blocks on it
        err_file = err_path.open("w")
        child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file, text=True)
        try:
            try:
                flight, remote = fly_node(sc, dom, timeout=timeout, connect_timeout=60.0,
                                          alive=lambda: child.poll() is None)  # fmt: skip
            except BackendUnavailable as exc:
                _reap(child)
                said = err_path.read_text().strip().splitlines()
                raise BackendUnavailable(
                    f"{exc}; the simulator said: {' | '.join(said[-3:]) or 'nothing'}"
                ) from None
            try:
                child.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                child.terminate()
        finally:
            _reap(child)
            err_file.close()
        err = err_path.read_text()
        sim = (
            json.loads(report.read_text())
            if report.is_file()
            else {"status": "no report", "stderr": err[-2000:]}
        )
    return SILResult(flight, sim, remote.stats.summary(), dom, mode, remote.lost)


def _reap(child: subprocess.Popen[str]) -> None:
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


__all__ = ["SILResult", "fly_sil", "free_domain", "sim_command"]
