"""Benchmark: ``python bench/model.py [--json]`` (same as ``payloadstl bench model``)."""

from __future__ import annotations

import sys

from payloadstl.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", "model", *sys.argv[1:]]))
