"""Obstacles: barrier values, gradients, inflation and fitting to point clusters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from planners import Ellipse, HalfPlane, fit_ellipse, fit_half_plane, obstacles_from_points
from planners.problem import obstacle_quadratic
from torchref.exceptions import NonFiniteError, RangeError, ShapeError


def test_ellipse_h_golden_and_grad():
    ell = Ellipse((1.0, 2.0), (2.0, 1.0), math.pi / 2)
    # Rotated by 90 deg the long axis (a = 2) points along world y:
    # p = (1, 4): local (2, 0) -> (2/2)^2 - 1 = 0;  p = (2, 2): local (0, -1) -> (1/1)^2 - 1 = 0
    # p = (1, 2): the centre -> -1;  p = (1, 6): local (4, 0) -> 4 - 1 = 3
    h = ell.h(np.array([[1.0, 4.0], [2.0, 2.0], [1.0, 2.0], [1.0, 6.0]]))
    np.testing.assert_allclose(h, [0.0, 0.0, -1.0, 3.0], atol=1e-12)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(5, 2))
    eps = 1e-6
    fd = np.stack([(ell.h(p + eps * e) - ell.h(p - eps * e)) / (2 * eps) for e in np.eye(2)], -1)
    np.testing.assert_allclose(ell.grad(p), fd, atol=1e-8)
    # the quadratic form used by the solvers equals h
    M, w, c0 = obstacle_quadratic([ell])
    np.testing.assert_allclose(np.einsum("pi,ij,pj->p", p, M[0], p) + p @ w[0] + c0[0], ell.h(p))


def test_half_plane():
    hp = HalfPlane((0.0, 2.0), 4.0)  # h = 2 y - 4: safe for y >= 2
    np.testing.assert_allclose(hp.h(np.array([[0.0, 3.0], [5.0, 1.0]])), [2.0, -2.0])
    np.testing.assert_allclose(hp.distance_lower_bound(np.array([0.0, 3.0])), 1.0)
    inf = hp.inflate(0.5)  # boundary moves to y = 2.5
    np.testing.assert_allclose(inf.h(np.array([0.0, 2.5])), 0.0, atol=1e-12)


def test_inflate_contains_minkowski_sum():
    ell = Ellipse((0.5, -0.3), (2.0, 0.5), 0.7)  # elongated: a + r, b + r alone would not do
    r = 1.0
    inf = ell.inflate(r)
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    bnd = ell.boundary(4000)
    d = bnd - np.asarray(ell.center)
    normals = d @ ell.shape_matrix  # outward normals (gradient direction)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offset = bnd + r * normals
    assert np.all(inf.h(offset) <= 1e-9)
    # and it is not much larger: the naive (a + r, b + r) ellipse misses part of the sum,
    # the fitted one is within 10 % of it in each axis
    naive = Ellipse(ell.center, (3.0, 1.5), ell.angle)
    assert np.max(naive.h(offset)) > 0.0
    assert inf.semi_axes[0] < 1.1 * 3.0 and inf.semi_axes[1] < 1.1 * 1.5
    del t


def test_fit_ellipse_recovers_shape():
    true = Ellipse((3.0, -1.0), (1.5, 0.6), 0.4)
    rng = np.random.default_rng(1)
    pts = true.boundary(200) + rng.normal(0, 1e-4, (200, 2))
    fit = fit_ellipse(pts)
    assert np.all(fit.h(pts) <= 1e-9)
    np.testing.assert_allclose(fit.center, true.center, atol=2e-3)
    np.testing.assert_allclose(fit.semi_axes, true.semi_axes, atol=3e-3)
    assert abs(math.remainder(fit.angle - true.angle, math.pi)) < 5e-3
    # the enclosing area matches shapely's polygon area of the samples closely
    assert math.pi * fit.semi_axes[0] * fit.semi_axes[1] < 1.02 * Polygon(pts).convex_hull.area
    # an interior cluster (a filled blob) is enclosed too, and a margin inflates it
    blob = rng.uniform(-1, 1, (300, 2)) * [2.0, 0.5]
    fit2 = fit_ellipse(blob, margin=0.3)
    hull = Polygon(blob).convex_hull.buffer(0.3, quad_segs=64)
    ring = np.asarray(hull.exterior.coords)
    assert np.all(fit2.h(ring) <= 1e-6)
    assert Point(0.0, 0.0).within(hull)


def test_fit_half_plane_and_map():
    wall = np.stack([np.linspace(-5, 5, 50), 3.0 + 0.01 * np.sin(np.arange(50))], axis=1)
    hp = fit_half_plane(wall, safe_point_w=(0.0, 0.0), margin=0.4)
    assert np.all(hp.h(wall) <= 0.0)
    assert hp.h(np.zeros(2)) > 0.0
    np.testing.assert_allclose(np.abs(hp.normal), [0.0, 1.0], atol=1e-2)
    # the wall's lowest point is y = 3 - 0.01; inflated by 0.4 the boundary sits at y ~ 2.59
    # (the PCA line tilts by < 1e-3 rad over the +-5 m wall)
    np.testing.assert_allclose(hp.h(np.array([0.0, 2.99 - 0.4])), 0.0, atol=1e-2)
    rng = np.random.default_rng(2)
    blob = Ellipse((6.0, 0.0), (0.5, 0.3)).boundary(40)
    pts = np.vstack([wall, blob, rng.uniform(-10, 10, (3, 2))])
    labels = np.r_[np.zeros(50), np.ones(40), -np.ones(3)].astype(int)
    obs = obstacles_from_points(pts, labels, margin=0.2, walls={0: (0.0, 0.0)})
    assert isinstance(obs[0], HalfPlane) and isinstance(obs[1], Ellipse)
    assert np.all(obs[1].h(blob) < 0)


def test_bad_input():
    with pytest.raises(RangeError, match="semi_axes"):
        Ellipse((0.0, 0.0), (-1.0, 1.0))
    with pytest.raises(RangeError, match="normal"):
        HalfPlane((0.0, 0.0), 1.0)
    with pytest.raises(NonFiniteError, match="center"):
        Ellipse((np.nan, 0.0), (1.0, 1.0))
    with pytest.raises(ShapeError, match="center"):
        Ellipse((0.0, 0.0, 0.0), (1.0, 1.0))
    with pytest.raises(RangeError, match="radius"):
        Ellipse((0.0, 0.0), (1.0, 1.0)).inflate(-0.1)
    with pytest.raises(ShapeError, match="points_w"):
        fit_ellipse(np.zeros((2, 2)))
