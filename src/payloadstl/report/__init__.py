"""Run folders: trace.csv, summary.json, figures (matplotlib) and report.html."""

from __future__ import annotations

from payloadstl.report.output import load_run, summarise, write_run

__all__ = ["load_run", "summarise", "write_run"]
