"""STL robustness benchmark: ``python bench/stl.py [--json]`` (same as ``payloadstl bench stl``)."""

from __future__ import annotations

import sys

from payloadstl.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", "stl", *sys.argv[1:]]))
