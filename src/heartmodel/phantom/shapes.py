"""Implicit shapes evaluated at points in physical space (mm): ellipsoids and tubes along curves.

Each shape answers `inside(points, grow)`: whether points (n, 3) lie inside the shape
enlarged by `grow` mm (approximately, for ellipsoids), so walls and fat layers around the
chambers come from the same description.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree


@dataclass
class Ellipsoid:
    center: np.ndarray          # (3,)
    axes: np.ndarray            # (3, 3) rows: unit directions of the semi-axes
    semi: np.ndarray            # (3,) semi-axis lengths

    def inside(self, points: np.ndarray, grow: float = 0.0) -> np.ndarray:
        local = (points - self.center) @ self.axes.T
        return np.einsum("ij,ij->i", local / (self.semi + grow), local / (self.semi + grow)) <= 1.0

    def bounds(self, grow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        extent = np.sqrt(((self.axes * (self.semi + grow)[:, None]) ** 2).sum(axis=0))
        return self.center - extent, self.center + extent


class Tube:
    """A tube of varying radius around a smooth curve through control points (rounded ends)."""

    def __init__(self, control_points, radii, step_mm: float = 0.4):
        control_points = np.asarray(control_points, float)
        chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(control_points, axis=0), axis=1))]
        spline = CubicSpline(chord, control_points, bc_type="natural")
        fine = np.linspace(0.0, chord[-1], max(int(chord[-1] / (step_mm / 4)), 8))
        dense = spline(fine)
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
        self.length = float(arc[-1])
        s = np.linspace(0.0, self.length, max(int(self.length / step_mm), 4) + 1)
        self.centerline = np.stack([np.interp(s, arc, dense[:, k]) for k in range(3)], axis=1)
        self.arclength = s
        # radii given at the control points' arc positions
        control_arc = np.interp(chord, fine, arc)
        self.radius = np.interp(s, control_arc, np.broadcast_to(np.asarray(radii, float), (len(chord),)))
        self._tree = cKDTree(self.centerline)

    def inside(self, points: np.ndarray, grow: float = 0.0) -> np.ndarray:
        dist, idx = self.nearest(points, grow)
        ok = np.isfinite(dist)
        out = np.zeros(len(points), bool)
        out[ok] = dist[ok] <= self.radius[idx[ok]] + grow
        return out

    def nearest(self, points: np.ndarray, grow: float = 0.0):
        return self._tree.query(points, distance_upper_bound=float(self.radius.max() + grow + 1e-6))

    def point_at(self, s_mm: float) -> np.ndarray:
        return np.array([np.interp(s_mm, self.arclength, self.centerline[:, k]) for k in range(3)])

    def tangent_at(self, s_mm: float) -> np.ndarray:
        h = 0.5
        t = self.point_at(min(s_mm + h, self.length)) - self.point_at(max(s_mm - h, 0.0))
        return t / np.linalg.norm(t)

    def bounds(self, grow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius.max() + grow
        return self.centerline.min(axis=0) - r, self.centerline.max(axis=0) + r


def in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.all((points >= lo) & (points <= hi), axis=1)
