"""The mission planner: STL -> a plan inside the barrier fragment, every choice made.

Between the STL language (``stl``) and the barriers (``barriers``): the typed literals of a
spec (``fragment.py``), paths around obstacles (``path.py``: OMPL, the exact path around one
ball), time laws (``timing.py``: Ruckig), and the planner (``planner.py``) that turns a spec
outside the fragment (disjunctions, reach-and-stay, patrols, box goals, box obstacles) into a
conjunction inside it (docs/planner.md).
"""

from __future__ import annotations
