"""Planar caps: constrained Delaunay triangulation of a boundary loop lying in a plane."""

from __future__ import annotations

import numpy as np
import triangle

from ..errors import StageError


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (u, v) with u x v = normal, so counter-clockwise (u, v) triangles face +normal."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    helper = np.eye(3)[np.argmin(np.abs(n))]
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return u, v


def triangulate_cap(loop_points: np.ndarray, origin: np.ndarray, normal: np.ndarray,
                    max_edge_mm: float | None = None, min_angle_deg: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the planar region bounded by a closed loop, facing +normal.

    Returns (new_points (k, 3), triangles (t, 3)); triangle indices < len(loop_points) refer to the
    loop's own points (in loop order), larger ones to new interior points. The loop is never split
    (no Steiner points on the rim), so the cap stays conforming with the wall.
    """
    loop_points = np.asarray(loop_points, dtype=float)
    n_loop = len(loop_points)
    if n_loop < 3:
        raise StageError("a cap rim has fewer than 3 vertices")
    u, v = plane_basis(normal)
    rel = loop_points - origin
    uv = np.column_stack([rel @ u, rel @ v])
    segments = np.column_stack([np.arange(n_loop), (np.arange(n_loop) + 1) % n_loop])
    switches = f"pYQq{min_angle_deg:g}"
    if max_edge_mm:
        switches += f"a{np.sqrt(3) / 4 * max_edge_mm ** 2:.6f}"
    result = triangle.triangulate({"vertices": uv, "segments": segments}, switches)
    tris = np.asarray(result.get("triangles", np.zeros((0, 3), int)), dtype=np.int64)
    out_uv = np.asarray(result["vertices"], dtype=float)
    if len(tris) == 0 or len(out_uv) < n_loop or not np.allclose(out_uv[:n_loop], uv):
        raise StageError("cap triangulation failed (self-intersecting rim?)")
    # triangle's output is counter-clockwise in (u, v): it faces +normal
    new_points = origin + out_uv[n_loop:, :1] * u + out_uv[n_loop:, 1:] * v
    _check_cap(tris, n_loop)
    return new_points, tris


def _check_cap(tris: np.ndarray, n_loop: int) -> None:
    """The cap's boundary must be exactly the loop (no extra boundary, no split rim)."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    border = uniq[counts == 1]
    if len(border) != n_loop or border.max() >= n_loop:
        raise StageError("cap triangulation does not match its rim (self-intersecting rim?)")
