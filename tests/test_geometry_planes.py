"""Least-squares plane fitting and projection with known answers."""

import numpy as np
import pytest

from heartmodel.geometry.planes import cap_planarity, fit_plane, project_to_plane


def test_cap_planarity_and_plane_fit():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-10, 10, (200, 2))
    normal = np.array([1.0, 2.0, 2.0]) / 3.0
    u = np.cross(normal, [1, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    pts = np.array([5.0, -3.0, 7.0]) + uv[:, :1] * u + uv[:, 1:] * v
    assert cap_planarity(pts) < 1e-10
    origin, n = fit_plane(pts)
    assert abs(abs(n @ normal) - 1) < 1e-10
    bumped = pts.copy()
    bumped[0] += 0.05 * normal
    assert cap_planarity(bumped) == pytest.approx(0.05, rel=0.05)


def test_projection_moves_points_along_the_normal_onto_the_plane():
    rng = np.random.default_rng(1)
    pts = rng.normal(0, 5, (50, 3))
    normal = np.array([0.0, 0.0, 2.0])                       # not unit: normalised inside
    flat = project_to_plane(pts, np.array([0.0, 0.0, 1.5]), normal)
    assert np.allclose(flat[:, 2], 1.5) and np.allclose(flat[:, :2], pts[:, :2])
