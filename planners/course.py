"""The default long navigation course (>= 70 m) of ellipses and half-planes.

Shared by the closed-loop demo, the benchmark and later the dashboard and notebooks, so all
of them drive the same map. Obstacles are given raw (the physical shapes) and inflated by the
robot radius for the planner.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchref.exceptions import ConfigError

from .obstacles import MAX_COORD_M, Ellipse, HalfPlane, Obstacle

__all__ = [
    "COURSE_FORMAT",
    "Course",
    "course_from_dict",
    "default_course",
    "load_course",
    "random_scene",
    "short_course",
]

COURSE_FORMAT = "torchref-course-1"
"""``format`` tag of a course JSON file (:meth:`Course.to_dict`)."""


@dataclass(frozen=True)
class Course:
    """A navigation task.

    Attributes:
        raw_obstacles: Physical obstacles (not inflated).
        obstacles: Obstacles inflated by ``robot_radius`` (what the planner gets).
        start: Start pose ``[x, y, theta]``. Shape: ``(3,)``.
        waypoints: Goal poses visited in order; the last one is the goal. Shape: ``(W, 3)``.
        robot_radius: Inflation radius [m].
    """

    raw_obstacles: tuple[Obstacle, ...]
    obstacles: tuple[Obstacle, ...]
    start: np.ndarray
    waypoints: np.ndarray
    robot_radius: float

    @property
    def route_length_m(self) -> float:
        """Length of the polyline start -> waypoints [m]."""
        pts = np.vstack([self.start[None, :2], self.waypoints[:, :2]])
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def with_radius(self, robot_radius: float) -> Course:
        """The same course with the raw obstacles inflated by ``robot_radius`` instead."""
        inflated = tuple(ob.inflate(robot_radius) for ob in self.raw_obstacles)
        return Course(self.raw_obstacles, inflated, self.start, self.waypoints, robot_radius)

    def to_dict(self) -> dict:
        """The JSON form: start pose, waypoints, robot radius and the raw obstacles (metres,
        radians); ellipses as ``center``, ``semi_axes``, ``angle``, half-planes as ``normal``,
        ``offset`` (``h = n . p - offset``, safe where ``h >= 0``)."""
        obstacles = []
        for ob in self.raw_obstacles:
            if isinstance(ob, Ellipse):
                obstacles.append({"type": "ellipse", "center": list(ob.center),
                                  "semi_axes": list(ob.semi_axes), "angle": ob.angle})  # fmt: skip
            else:
                obstacles.append({"type": "half_plane", "normal": list(ob.normal),
                                  "offset": ob.offset})  # fmt: skip
        return {
            "format": COURSE_FORMAT,
            "start": [float(v) for v in self.start],
            "waypoints": [[float(v) for v in w] for w in self.waypoints],
            "robot_radius": float(self.robot_radius),
            "obstacles": obstacles,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` as JSON to ``path``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path


def _pose(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:  # a JSON object, a string, a ragged list
        raise ConfigError(f"{name} must be [x, y, theta] poses, got {value!r}") from err
    if arr.ndim == 0 or arr.shape[-1:] != (3,) or not np.isfinite(arr).all():
        raise ConfigError(f"{name} must be finite [x, y, theta] poses, got {value!r}")
    if np.any(np.abs(arr[..., :2]) > MAX_COORD_M) or np.any(np.abs(arr[..., 2]) > 1e6):
        raise ConfigError(f"{name} must lie within +-{MAX_COORD_M:g} m (and +-1e6 rad)")
    return arr


def _obstacle(d) -> Obstacle:
    if not isinstance(d, dict):
        raise ConfigError(f"an obstacle must be a JSON object, got {d!r}")
    kind = d.get("type")
    try:
        if kind == "ellipse":
            return Ellipse(tuple(d["center"]), tuple(d["semi_axes"]), float(d.get("angle", 0.0)))
        if kind == "half_plane":
            return HalfPlane(tuple(d["normal"]), float(d["offset"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"bad {kind} obstacle {d!r}: {err}") from err
    raise ConfigError(f"obstacle type must be 'ellipse' or 'half_plane', got {kind!r}")


def course_from_dict(d: dict) -> Course:
    """The course of a :meth:`Course.to_dict` dictionary (obstacles inflated by its radius).

    Raises:
        ConfigError: A missing or malformed field.
    """
    if not isinstance(d, dict) or d.get("format", COURSE_FORMAT) != COURSE_FORMAT:
        raise ConfigError(f"not a {COURSE_FORMAT} course")
    for key in ("start", "waypoints", "obstacles"):
        if key not in d:
            raise ConfigError(f"course is missing {key!r}")
    start = _pose(d["start"], "start")
    waypoints = _pose(d["waypoints"], "waypoints")
    if start.shape != (3,) or waypoints.ndim != 2 or len(waypoints) == 0:
        raise ConfigError("start must be one pose and waypoints a non-empty list of poses")
    try:
        radius = float(d.get("robot_radius", 0.35))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"robot_radius must be a number, got {d['robot_radius']!r}") from err
    if not (np.isfinite(radius) and 0 <= radius <= 100.0):
        raise ConfigError(f"robot_radius must be in [0, 100] m, got {radius}")
    if not isinstance(d["obstacles"], list):
        raise ConfigError(f"obstacles must be a list, got {d['obstacles']!r}")
    raw = tuple(_obstacle(o) for o in d["obstacles"])
    return Course(raw, tuple(ob.inflate(radius) for ob in raw), start, waypoints, radius)


def load_course(name: str) -> Course:
    """``"default"``, ``"short"``, ``"random:SEED"`` (:func:`random_scene` of
    ``default_rng(SEED)``) or the path of a course JSON file.

    Raises:
        ConfigError: An unknown name, a bad seed or an unreadable / malformed file.
    """
    if name == "default":
        return default_course()
    if name == "short":
        return short_course()
    if name.startswith("random:"):
        try:
            seed = int(name.split(":", 1)[1])
        except ValueError as err:
            raise ConfigError(f"random course needs an integer seed, got {name!r}") from err
        return random_scene(np.random.default_rng(seed))
    path = Path(name)
    if not path.is_file():
        raise ConfigError(
            f"course must be 'default', 'short', 'random:SEED' or a JSON file: {name!r}"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"cannot read course {name!r}: {err}") from err
    return course_from_dict(data)


def default_course(robot_radius: float = 0.35) -> Course:
    """A ~80 m route: east through a boulder field, north-east between trees, east along the
    northern fence and south-east to the goal; fences and the map border are half-planes.
    """
    ellipses = [
        Ellipse((6.0, 0.6), (1.0, 0.6), 0.4),
        Ellipse((11.0, -1.3), (0.8, 0.8)),
        Ellipse((15.5, 0.9), (1.2, 0.5), -0.3),
        Ellipse((20.5, -0.8), (0.7, 1.1), 0.2),
        Ellipse((25.5, 3.0), (0.9, 0.6), 0.8),
        Ellipse((29.0, 8.5), (1.0, 0.7), -0.5),
        Ellipse((31.5, 5.0), (0.6, 0.6)),
        Ellipse((39.0, 10.8), (1.1, 0.6), 0.1),
        Ellipse((44.5, 8.6), (0.8, 0.5), -0.6),
        Ellipse((49.5, 11.2), (0.9, 0.9)),
        Ellipse((54.5, 9.0), (1.3, 0.5), 0.3),
        Ellipse((60.5, 7.6), (0.8, 0.6), 1.0),
        Ellipse((65.0, 3.0), (0.7, 1.0), -0.2),
        Ellipse((69.0, 2.2), (0.6, 0.6)),
    ]
    walls = [
        HalfPlane((0.0, 1.0), -4.0),  # y >= -4: southern fence
        HalfPlane((0.0, -1.0), -14.5),  # y <= 14.5: northern fence
        HalfPlane((-1.0, 0.0), -78.0),  # x <= 78: eastern border
        HalfPlane((1.0, 0.0), -3.0),  # x >= -3: western border
    ]
    raw = tuple(ellipses + walls)
    inflated = tuple(ob.inflate(robot_radius) for ob in raw)
    waypoints = np.array([[22.0, 1.5, 0.0], [34.0, 9.5, 0.6], [57.0, 11.5, 0.0], [74.0, 1.0, -0.5]])
    return Course(raw, inflated, np.array([0.0, 0.0, 0.0]), waypoints, robot_radius)


def short_course(robot_radius: float = 0.35) -> Course:
    """A 6 m route past two ellipses with a fence 2.5 m to the right: the closed loop's smoke
    test (the MuJoCo test and the demo walk it in ~15 s of simulated time). Inflated by the
    G1's 0.45 m each ellipse reaches 0.1-0.2 m across the straight line, on opposite sides, so
    the route is an S between them."""
    raw = (
        Ellipse((2.5, 0.7), (0.4, 0.4)),
        Ellipse((4.5, -0.8), (0.5, 0.3), 0.3),
        HalfPlane((0.0, 1.0), -2.5),  # y >= -2.5
    )
    inflated = tuple(ob.inflate(robot_radius) for ob in raw)
    return Course(raw, inflated, np.zeros(3), np.array([[6.0, 0.0, 0.0]]), robot_radius)


def random_scene(
    rng: np.random.Generator, num_ellipses: int = 6, robot_radius: float = 0.3
) -> Course:
    """A random scene: ellipses between start and goal plus one wall, start/goal outside all,
    with passable gaps between the ellipses.

    Args:
        rng: Random generator (deterministic under its seed).
        num_ellipses: Number of ellipses.
        robot_radius: Inflation radius [m].

    Returns:
        A course with a single waypoint (the goal), 6-9 m from the start.
    """
    start = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    dist = rng.uniform(6.0, 9.0)
    bearing = rng.uniform(-0.4, 0.4)
    goal = np.array([dist * np.cos(bearing), dist * np.sin(bearing), rng.uniform(-np.pi, np.pi)])
    side = rng.choice([-1.0, 1.0])
    wall = HalfPlane((0.0, -side), -rng.uniform(3.5, 4.5))  # a fence on one side
    raw: list[Obstacle] = [wall]
    tries = 0
    while len(raw) < num_ellipses + 1 and tries < 500:
        tries += 1
        c = np.array([rng.uniform(1.5, dist - 1.0), rng.uniform(-3.0, 3.0)])
        ell = Ellipse(tuple(c), tuple(rng.uniform(0.25, 0.7, 2)), rng.uniform(0, np.pi))
        inf = ell.inflate(robot_radius + 0.3)
        # Keep a passable gap (>= 2 r + 1.5 m between bounding circles) so a scene has a
        # collision-free route; overlapping clusters would make it a dead end.
        gap_ok = all(
            np.hypot(*(c - np.asarray(o.center))) > max(ell.semi_axes) + max(o.semi_axes)
            + 2 * robot_radius + 1.5
            for o in raw[1:]
        )  # fmt: skip
        if gap_ok and inf.h(start[:2]) > 0.5 and inf.h(goal[:2]) > 0.5 and wall.h(c) > 1.0:
            raw.append(ell)
    inflated = tuple(ob.inflate(robot_radius) for ob in raw)
    return Course(tuple(raw), inflated, start, goal[None], robot_radius)
