"""The planned scene of a flight as typed objects: one reader of the barrier terms' records.

A flight's barrier terms are written to summary.json as records (``Term.to_dict``: a
``kind`` and its fields). Every output that draws the plan (path3d.png, view3d.html, the
MCAP log's /scene, the SIL node's scene topic) reads them through :func:`scene_of_terms`
into a :class:`Scene` of :class:`BallObstacle` and :class:`TubeCentre`, instead of each
re-reading the records by their ``kind`` string. The stops, box obstacles, corridors and
the safe box are typed already (``RunSummary.waypoints``, ``box_obstacles``,
``corridor_boxes``, ``safe_box``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class BallObstacle:
    """A ball the payload keeps out of: centre (world m), radius (m), its literal's text."""

    center: Vec3
    radius: float
    label: str


@dataclass(frozen=True)
class TubeCentre:
    """A tube's planned centre and radius, sampled over its motion (s, world m, m)."""

    label: str
    t: tuple[float, ...]
    x: tuple[float, ...]
    y: tuple[float, ...]
    z: tuple[float, ...]
    gamma: tuple[float, ...]
    radius_in_time: bool = False

    def points(self) -> list[Vec3]:
        """The centre's samples as points (world m)."""
        return list(zip(self.x, self.y, self.z, strict=True))


@dataclass(frozen=True)
class Scene:
    """What a flight planned to go around and along."""

    obstacles: tuple[BallObstacle, ...] = ()
    tubes: tuple[TubeCentre, ...] = ()


def scene_of_terms(terms: Iterable[Mapping[str, Any]]) -> Scene:
    """The scene of barrier-term records (summary.json's ``barrier_terms``, or each compiled
    term's ``to_dict()``); records of other kinds (balls, half-spaces) are the mission's, not
    the scene's."""
    obstacles, tubes = [], []
    for term in terms:
        kind = term.get("kind")
        if kind == "outside":
            c = term["center"]
            obstacles.append(BallObstacle((float(c[0]), float(c[1]), float(c[2])), float(term["radius"]),
                                          str(term.get("label", ""))))  # fmt: skip
        elif kind == "tube":
            s = term["samples"]
            t, x, y, z, g = (tuple(float(v) for v in s[k]) for k in ("t", "x", "y", "z", "gamma"))
            tubes.append(
                TubeCentre(str(term.get("label", "")), t, x, y, z, g, bool(term.get("radius_in_time", False)))
            )
    return Scene(tuple(obstacles), tuple(tubes))


__all__ = ["BallObstacle", "Scene", "TubeCentre", "scene_of_terms"]
