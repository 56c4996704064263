"""Obstacles for the navigation MPC: ellipses and half-planes with barrier values h(p).

Both shapes expose the same small interface, vectorised over points:

* ``h(p_w)``: barrier value, ``Shape: (..., 2) -> (...)``; safe where ``h >= 0``.
* ``grad(p_w)``: ``dh/dp``, ``Shape: (..., 2) -> (..., 2)``.
* ``distance_lower_bound(p_w)``: a cheap lower bound on the Euclidean distance to the shape,
  used to pick the obstacles near a plan.
* ``inflate(radius)``: a shape that contains the Minkowski sum with a disk of ``radius``,
  so a robot of that radius is a point for the planner ("the caller inflates").

All points are in the world frame (``_w``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchref.exceptions import NonFiniteError, PlannerError, RangeError, ShapeError

__all__ = [
    "Ellipse",
    "HalfPlane",
    "Obstacle",
    "fit_ellipse",
    "fit_half_plane",
    "obstacles_from_points",
]


SEMI_AXIS_RANGE_M = (1e-3, 1e4)
"""Semi-axes an :class:`Ellipse` accepts (m)."""
MAX_COORD_M = 1e6
"""Largest obstacle coordinate (m): beyond it float64 squares lose the centimetres that matter."""
MAX_NORMAL = 1e6
"""Largest ``|normal|`` of a :class:`HalfPlane` (its ``h`` scales with it)."""


def _finite_vec(value, name: str, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _points(p_w, name: str = "p_w") -> np.ndarray:
    arr = np.asarray(p_w, dtype=float)
    if arr.ndim < 1 or arr.shape[-1] != 2:
        raise ShapeError(f"{name} must have shape (..., 2), got {arr.shape}")
    return arr


@dataclass(frozen=True)
class Ellipse:
    """Elliptic obstacle, h(p) = (p - c)^T R diag(1/a^2, 1/b^2) R^T (p - c) - 1.

    Attributes:
        center: Ellipse center ``(cx, cy)`` in the world frame [m].
        semi_axes: Semi-axes ``(a, b)`` along the ellipse's own x and y axes [m], both > 0.
        angle: Rotation of the ellipse's x axis from the world x axis [rad].
    """

    center: tuple[float, float]
    semi_axes: tuple[float, float]
    angle: float = 0.0

    def __post_init__(self) -> None:
        c = _finite_vec(self.center, "center", 2)
        ab = _finite_vec(self.semi_axes, "semi_axes", 2)
        if np.any(ab < SEMI_AXIS_RANGE_M[0]) or np.any(ab > SEMI_AXIS_RANGE_M[1]):
            # 1 / a^2 of the barrier overflows (or the plan's scale is meaningless) outside.
            raise RangeError(f"semi_axes must lie in {SEMI_AXIS_RANGE_M} m, got {ab.tolist()}")
        if np.any(np.abs(c) > MAX_COORD_M):
            raise RangeError(f"center must lie within +-{MAX_COORD_M} m, got {c.tolist()}")
        if not math.isfinite(float(self.angle)):
            raise NonFiniteError(f"angle must be finite, got {self.angle}")
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        object.__setattr__(self, "semi_axes", (float(ab[0]), float(ab[1])))
        object.__setattr__(self, "angle", float(self.angle))

    @property
    def shape_matrix(self) -> np.ndarray:
        """``M = R diag(1/a^2, 1/b^2) R^T``, ``Shape: (2, 2)``."""
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        rot = np.array([[ca, -sa], [sa, ca]])
        a, b = self.semi_axes
        return rot @ np.diag([1.0 / a**2, 1.0 / b**2]) @ rot.T

    def h(self, p_w) -> np.ndarray:
        """Barrier value. Shape: ``(..., 2) -> (...)``."""
        d = _points(p_w) - np.asarray(self.center)
        return np.einsum("...i,ij,...j->...", d, self.shape_matrix, d) - 1.0

    def grad(self, p_w) -> np.ndarray:
        """Gradient ``2 M (p - c)``. Shape: ``(..., 2) -> (..., 2)``."""
        d = _points(p_w) - np.asarray(self.center)
        return 2.0 * d @ self.shape_matrix  # M is symmetric

    def distance_lower_bound(self, p_w) -> np.ndarray:
        """``|p - c| - max(a, b)`` (the ellipse lies inside that circle). Shape: ``(...)``."""
        d = _points(p_w) - np.asarray(self.center)
        return np.linalg.norm(d, axis=-1) - max(self.semi_axes)

    def boundary(self, num: int = 128) -> np.ndarray:
        """Points on the boundary, counter-clockwise. Shape: ``(num, 2)``."""
        t = np.linspace(0.0, 2.0 * math.pi, num, endpoint=False)
        a, b = self.semi_axes
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        local = np.stack([a * np.cos(t), b * np.sin(t)], axis=-1)
        return local @ np.array([[ca, sa], [-sa, ca]]) + np.asarray(self.center)

    def inflate(self, radius: float, samples: int = 720) -> Ellipse:
        """Smallest ellipse with semi-axes proportional to ``(a + r, b + r)`` that contains the
        Minkowski sum of this ellipse with a disk of radius ``r``.

        ``(a + r, b + r)`` alone does not contain it for elongated ellipses (the offset curve
        bulges out near the tips), so the scale is fitted on a dense sample of the offset curve
        and padded by 1e-6 relative.
        """
        r = float(radius)
        if not math.isfinite(r) or r < 0.0:
            raise RangeError(f"radius must be finite and >= 0, got {radius}")
        if r == 0.0:
            return self
        a, b = self.semi_axes
        t = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
        pts = np.stack([a * np.cos(t), b * np.sin(t)], axis=-1)
        nrm = np.stack([b * np.cos(t), a * np.sin(t)], axis=-1)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        off = pts + r * nrm
        a2, b2 = a + r, b + r
        # The sampled offset curve misses the true maximum by O(step^2); the pad covers it.
        scale = np.sqrt(np.max((off[:, 0] / a2) ** 2 + (off[:, 1] / b2) ** 2))
        scale = max(scale, 1.0) * (1.0 + 1e-4)
        return Ellipse(self.center, (a2 * scale, b2 * scale), self.angle)


@dataclass(frozen=True)
class HalfPlane:
    """Half-plane obstacle boundary, h(p) = n^T p - b; the safe side is ``h >= 0``.

    Attributes:
        normal: Normal ``(nx, ny)`` pointing into the safe side; non-zero. It is not
            normalised, so ``h`` scales with ``|n|``.
        offset: Offset ``b`` [m * |n|].
    """

    normal: tuple[float, float]
    offset: float

    def __post_init__(self) -> None:
        n = _finite_vec(self.normal, "normal", 2)
        norm = float(np.hypot(n[0], n[1]))
        if not 1e-12 <= norm <= MAX_NORMAL:
            # Up to MAX_NORMAL, h of any point within MAX_COORD_M stays finite.
            raise RangeError(f"|normal| must lie in [1e-12, {MAX_NORMAL:g}], got {n.tolist()}")
        if not math.isfinite(float(self.offset)):
            raise NonFiniteError(f"offset must be finite, got {self.offset}")
        if abs(float(self.offset)) > MAX_COORD_M * norm:
            raise RangeError(
                f"the boundary must lie within {MAX_COORD_M:g} m of the origin "
                f"(|offset| <= {MAX_COORD_M:g} |normal|), got {self.offset}"
            )
        object.__setattr__(self, "normal", (float(n[0]), float(n[1])))
        object.__setattr__(self, "offset", float(self.offset))

    def h(self, p_w) -> np.ndarray:
        """Barrier value. Shape: ``(..., 2) -> (...)``."""
        return _points(p_w) @ np.asarray(self.normal) - self.offset

    def grad(self, p_w) -> np.ndarray:
        """Constant gradient ``n``. Shape: ``(..., 2) -> (..., 2)``."""
        p = _points(p_w)
        return np.broadcast_to(np.asarray(self.normal), p.shape).copy()

    def distance_lower_bound(self, p_w) -> np.ndarray:
        """Signed distance to the boundary line (exact). Shape: ``(...)``."""
        return self.h(p_w) / float(np.linalg.norm(self.normal))

    def inflate(self, radius: float) -> HalfPlane:
        """Shift the boundary by ``radius`` metres into the safe side."""
        r = float(radius)
        if not math.isfinite(r) or r < 0.0:
            raise RangeError(f"radius must be finite and >= 0, got {radius}")
        return HalfPlane(self.normal, self.offset + r * float(np.linalg.norm(self.normal)))


Obstacle = Ellipse | HalfPlane


def fit_ellipse(points_w, margin: float = 0.0, tol: float = 1e-7, max_iter: int = 2000) -> Ellipse:
    """Minimum-volume ellipse enclosing a 2-D point cluster (Khachiyan's algorithm).

    The MVEE is computed on the convex hull's vertices (scipy), which gives the same ellipse
    with far fewer points. A degenerate (collinear) cluster gets a minimum semi-axis of 1 cm.

    Args:
        points_w: Points of one obstacle cluster, e.g. from a lidar map. Shape: ``(P, 2)``.
        margin: Robot radius to inflate the fitted ellipse by (see :meth:`Ellipse.inflate`).
        tol: Convergence tolerance on the Khachiyan weights.
        max_iter: Iteration cap.

    Returns:
        The enclosing (optionally inflated) ellipse.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = _points(points_w, "points_w")
    if pts.ndim != 2 or pts.shape[0] < 3:
        raise ShapeError(f"points_w must have shape (P >= 3, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise NonFiniteError("points_w must be finite")
    try:
        hull = pts[ConvexHull(pts).vertices]
    except QhullError:
        hull = pts  # collinear: Khachiyan still works on the raw points after the floor below
    min_axis = 0.01
    if hull.shape[0] < 3 or np.linalg.matrix_rank(hull - hull.mean(0), tol=1e-9) < 2:
        c = pts.mean(0)
        u, _, vt = np.linalg.svd(pts - c, full_matrices=False)
        direction = vt[0]
        proj = (pts - c) @ direction
        a = max(0.5 * (proj.max() - proj.min()), min_axis)
        c = c + direction * 0.5 * (proj.max() + proj.min())
        ell = Ellipse(tuple(c), (a, min_axis), math.atan2(direction[1], direction[0]))
        return ell.inflate(margin)
    q = np.vstack([hull.T, np.ones(hull.shape[0])])  # (3, P)
    n = hull.shape[0]
    u = np.full(n, 1.0 / n)
    for _ in range(max_iter):
        x = q @ (u[:, None] * q.T)
        mvals = np.einsum("ij,ji->i", q.T, np.linalg.solve(x, q))
        j = int(np.argmax(mvals))
        step = (mvals[j] - 3.0) / (3.0 * (mvals[j] - 1.0))
        new_u = (1.0 - step) * u
        new_u[j] += step
        done = np.linalg.norm(new_u - u) < tol
        u = new_u
        if done:
            break
    c = hull.T @ u
    cov = (hull - c).T @ (u[:, None] * (hull - c))
    shape = np.linalg.inv(cov) / 2.0  # (p - c)^T shape (p - c) <= 1 encloses the hull
    # Khachiyan stops at tol; rescale so every point is exactly inside.
    d = pts - c
    shape /= max(float(np.max(np.einsum("pi,ij,pj->p", d, shape, d))), 1e-12)
    evals, evecs = np.linalg.eigh(shape)  # ascending: the largest semi-axis first
    axes = 1.0 / np.sqrt(np.maximum(evals, 1e-12))
    axes = np.maximum(axes, min_axis)
    angle = math.atan2(evecs[1, 0], evecs[0, 0])
    return Ellipse(tuple(c), (float(axes[0]), float(axes[1])), angle).inflate(margin)


def fit_half_plane(points_w, safe_point_w, margin: float = 0.0) -> HalfPlane:
    """Half-plane bounding a wall-like point cluster, facing ``safe_point_w``.

    The boundary line runs along the cluster's principal direction (PCA) and is pushed so that
    every point is on the unsafe side (``h <= 0``), then inflated by ``margin``.

    Args:
        points_w: Points of the wall. Shape: ``(P, 2)``, ``P >= 2``.
        safe_point_w: A point known to be free (e.g. the robot), which fixes the normal's sign.
            Shape: ``(2,)``.
        margin: Robot radius to inflate by [m].

    Returns:
        The fitted half-plane with a unit normal.
    """
    pts = _points(points_w, "points_w")
    if pts.ndim != 2 or pts.shape[0] < 2:
        raise ShapeError(f"points_w must have shape (P >= 2, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise NonFiniteError("points_w must be finite")
    safe = _finite_vec(safe_point_w, "safe_point_w", 2)
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    normal = vt[-1] if pts.shape[0] > 2 else np.array([-vt[0, 1], vt[0, 0]])
    if (safe - c) @ normal < 0.0:
        normal = -normal
    offset = float(np.max(pts @ normal))
    if safe @ normal - offset <= 0.0:
        raise PlannerError("safe_point_w lies behind the wall cluster; cannot orient a half-plane")
    return HalfPlane(tuple(normal), offset).inflate(margin)


def obstacles_from_points(
    points_w, labels, margin: float = 0.0, walls: dict | None = None
) -> list[Obstacle]:
    """Turn a labelled 2-D point map into obstacles: one ellipse per cluster label.

    Args:
        points_w: Map points. Shape: ``(P, 2)``.
        labels: Cluster label per point (``-1`` = noise, ignored). Shape: ``(P,)``.
        margin: Robot radius every obstacle is inflated by [m].
        walls: Optional ``{label: safe_point_w}``: those clusters become half-planes facing
            the given free point instead of ellipses.

    Returns:
        Obstacles in label order.
    """
    pts = _points(points_w, "points_w")
    lab = np.asarray(labels)
    if lab.shape != pts.shape[:1]:
        raise ShapeError(f"labels must have shape ({pts.shape[0]},), got {lab.shape}")
    walls = walls or {}
    out: list[Obstacle] = []
    for label in sorted(set(lab.tolist()) - {-1}):
        cluster = pts[lab == label]
        if label in walls:
            out.append(fit_half_plane(cluster, walls[label], margin))
        else:
            out.append(fit_ellipse(cluster, margin))
    return out
