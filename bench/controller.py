"""Benchmark: ``python bench/controller.py [--json]`` (same as ``payloadstl bench controller``)."""

from __future__ import annotations

import sys

from payloadstl.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", "controller", *sys.argv[1:]]))
