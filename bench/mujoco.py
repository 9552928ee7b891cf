"""Benchmark: ``python bench/mujoco.py [--json]`` (same as ``payloadstl bench mujoco``)."""

from __future__ import annotations

import sys

from payloadstl.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", "mujoco", *sys.argv[1:]]))
