"""pytest configuration: hypothesis profiles.

CI runs with ``HYPOTHESIS_PROFILE=ci`` (set in ``.ci/run``): derandomised, so a landing
is judged on the same examples every time; local runs explore new random examples.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# DDS in tests stays on this machine: the shipped loopback configuration (payloadstl/sil), never
# a configuration from the environment (subprocesses inherit this)
os.environ.pop("CYCLONEDDS_URI", None)
