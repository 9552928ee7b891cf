"""Software in the loop in two processes: the simulator as a child, the node here.

:func:`fly_sil` starts ``python -m payloadstl sim`` on a DDS domain, flies the scenario
with :func:`payloadstl.sil.node.fly_node` and collects the simulator's report. The child is
always reaped: it ends by itself when the flight ends, and is terminated (then killed)
otherwise; no process is left behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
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
) -> SILResult:
    """Fly ``sc`` (loaded from ``scenario`` with ``overrides``) with the simulator in a child process.

    ``domain_id`` defaults to one derived from this process id (so parallel flights do not meet).
    """
    dom = domain_id if domain_id is not None else 1 + os.getpid() % 200
    with tempfile.TemporaryDirectory(prefix="payloadstl-sil-") as tmp:
        report = Path(tmp) / "sim.json"
        cmd = sim_command(scenario, backend, dom, mode, drop, report, list(overrides or []))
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
    return SILResult(flight, sim, remote.stats.summary(), dom, mode)


def _reap(child: subprocess.Popen[str]) -> None:
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


__all__ = ["SILResult", "fly_sil", "sim_command"]
