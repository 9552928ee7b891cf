"""Run folders: trace.csv, summary.json, figures (matplotlib) and report.html."""

from __future__ import annotations

from payloadstl.report.output import load_run, write_run
from payloadstl.report.summary import RunSummary, summarise

__all__ = ["RunSummary", "load_run", "summarise", "write_run"]
