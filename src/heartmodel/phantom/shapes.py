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
        return self.inside_all(points, (grow,))[0]

    def inside_all(self, points, grows) -> list[np.ndarray]:
        """`inside` for several grow values, testing only points in the bounding box
        (`points`: an (n, 3) array or a PointIndex of it)."""
        index = as_index(points)
        out = [np.zeros(len(index.points), bool) for _ in grows]
        box = index.in_box(*self.bounds(max(grows)))
        local = (index.points[box] - self.center) @ self.axes.T
        for mask, grow in zip(out, grows):
            u = local / (self.semi + grow)
            mask[box] = np.einsum("ij,ij->i", u, u) <= 1.0
        return out

    def bounds(self, grow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        extent = np.sqrt(((self.axes * (self.semi + grow)[:, None]) ** 2).sum(axis=0))
        return self.center - extent, self.center + extent


class Tube:
    """A tube of varying radius around a smooth curve through control points (rounded ends)."""

    def __init__(self, control_points, radii, step_mm: float = 0.4, piece_mm: float = 24.0):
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
        # the centreline in short pieces, each with its own tree: a point is only queried
        # against the pieces whose bounding box it is in (long curved tubes stay cheap)
        per = max(int(piece_mm / step_mm), 2)
        self._pieces = [np.arange(i, min(i + per + 1, len(s))) for i in range(0, len(s) - 1, per)]
        self._trees = [cKDTree(self.centerline[ids]) for ids in self._pieces]

    def inside(self, points: np.ndarray, grow: float = 0.0) -> np.ndarray:
        return self.inside_all(points, (grow,))[0]

    def inside_all(self, points, grows) -> list[np.ndarray]:
        """`inside` for several grow values with one nearest-centreline query per point
        (`points`: an (n, 3) array or a PointIndex of it)."""
        index = as_index(points)
        points = index.points
        out = [np.zeros(len(points), bool) for _ in grows]
        reach = float(self.radius.max() + max(grows))
        excess = np.full(len(points), np.inf)
        for ids, tree in zip(self._pieces, self._trees):
            lo = self.centerline[ids].min(axis=0) - reach
            hi = self.centerline[ids].max(axis=0) + reach
            box = index.in_box(lo, hi)
            if len(box) == 0:
                continue
            dist, nearest = tree.query(points[box], distance_upper_bound=reach + 1e-6)
            hit = np.isfinite(dist)
            box, value = box[hit], dist[hit] - self.radius[ids[nearest[hit]]]
            excess[box] = np.minimum(excess[box], value)
        for mask, grow in zip(out, grows):
            mask[:] = excess <= grow
        return out

    def point_at(self, s_mm: float) -> np.ndarray:
        return np.array([np.interp(s_mm, self.arclength, self.centerline[:, k]) for k in range(3)])

    def tangent_at(self, s_mm: float) -> np.ndarray:
        h = 0.5
        t = self.point_at(min(s_mm + h, self.length)) - self.point_at(max(s_mm - h, 0.0))
        return t / np.linalg.norm(t)

    def bounds(self, grow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius.max() + grow
        return self.centerline.min(axis=0) - r, self.centerline.max(axis=0) + r


class PointIndex:
    """Points bucketed in coarse cubic cells, to find those in a box without scanning them all."""

    def __init__(self, points: np.ndarray, cell_mm: float = 12.0):
        self.points = points
        self.cell = cell_mm
        self.lo = points.min(axis=0) if len(points) else np.zeros(3)
        ijk = np.floor((points - self.lo) / cell_mm).astype(np.int64)
        self.dims = ijk.max(axis=0) + 1 if len(points) else np.ones(3, np.int64)
        key = np.ravel_multi_index(ijk.T, self.dims) if len(points) else np.zeros(0, np.int64)
        self.order = np.argsort(key, kind="stable")
        self.starts = np.r_[0, np.cumsum(np.bincount(key, minlength=int(np.prod(self.dims))))]

    def in_box(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Indices of the points inside the box [lo, hi]."""
        a = np.clip(np.floor((lo - self.lo) / self.cell).astype(int), 0, self.dims - 1)
        b = np.floor((hi - self.lo) / self.cell).astype(int)
        if np.any(b < 0) or np.any(a > self.dims - 1) or len(self.points) == 0:
            return np.zeros(0, np.int64)
        b = np.minimum(b, self.dims - 1)
        chunks = []
        for i in range(a[0], b[0] + 1):
            for j in range(a[1], b[1] + 1):
                first = np.ravel_multi_index((i, j, a[2]), self.dims)
                last = np.ravel_multi_index((i, j, b[2]), self.dims)
                chunks.append(self.order[self.starts[first]:self.starts[last + 1]])
        candidates = np.concatenate(chunks) if chunks else np.zeros(0, np.int64)
        return candidates[in_box(self.points[candidates], lo, hi)]


class _Scan:
    """PointIndex stand-in for a plain array: finds points in a box by scanning them all."""

    def __init__(self, points: np.ndarray):
        self.points = points

    def in_box(self, lo, hi) -> np.ndarray:
        return np.flatnonzero(in_box(self.points, lo, hi))


def as_index(points):
    return points if isinstance(points, PointIndex) else _Scan(np.asarray(points, float))


def in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    mask = points[:, 0] >= lo[0]
    for k in range(3):
        if k:
            mask &= points[:, k] >= lo[k]
        mask &= points[:, k] <= hi[k]
    return mask
