"""Mesh quality measures, pure numpy (reused by the motion and QC stages).

Conventions: points (n, 3) in mm; tets (k, 4) node indices in VTK order (positive volume when
node 3 lies on the side the counter-clockwise triangle 0-1-2 faces); triangles (m, 3).
"""

from __future__ import annotations

import itertools

import numpy as np

_TET_EDGES = list(itertools.combinations(range(4), 2))


def signed_tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume det[b-a, c-a, d-a] / 6 of each tet (a, b, c, d) in mm^3.

    `points` may carry leading state axes: (..., n_points, 3) -> (..., n_tets). Coordinates are
    gathered per component from a (..., 3, n) copy: contiguous gathers, ~5x faster than
    gathering xyz rows, which matters when every interpolated state is checked.
    """
    points = np.asarray(points, np.float64)
    tets = np.asarray(tets)
    lead = points.shape[:-2]
    xyz = np.ascontiguousarray(np.moveaxis(points.reshape((-1,) + points.shape[-2:]), -1, -2))
    corner = [np.ascontiguousarray(tets[:, k]) for k in range(4)]
    a = xyz[:, :, corner[0]]
    u = xyz[:, :, corner[1]] - a
    v = xyz[:, :, corner[2]] - a
    w = xyz[:, :, corner[3]] - a
    det = (u[:, 0] * (v[:, 1] * w[:, 2] - v[:, 2] * w[:, 1])
           + u[:, 1] * (v[:, 2] * w[:, 0] - v[:, 0] * w[:, 2])
           + u[:, 2] * (v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0]))
    return (det / 6.0).reshape(lead + (len(tets),))


def dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The six interior dihedral angles (degrees) of each tetrahedron, shape (k, 6)."""
    p = np.asarray(points, dtype=np.float64)[np.asarray(tets)]
    out = np.empty((len(p), 6))
    for j, (a, b) in enumerate(_TET_EDGES):
        c, d = [k for k in range(4) if k not in (a, b)]
        e = p[:, b] - p[:, a]
        e /= np.maximum(np.linalg.norm(e, axis=1), 1e-300)[:, None]
        u = p[:, c] - p[:, a]
        w = p[:, d] - p[:, a]
        u -= np.einsum("ij,ij->i", u, e)[:, None] * e   # components normal to the edge
        w -= np.einsum("ij,ij->i", w, e)[:, None] * e
        cos = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-300)
        out[:, j] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def radius_ratio(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """3 * inradius / circumradius: 1 for a regular tetrahedron, 0 for a degenerate one."""
    p = np.asarray(points, dtype=np.float64)[np.asarray(tets)]
    vol = np.abs(signed_tet_volumes(points, tets))
    area = np.zeros(len(p))
    for face in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        area += 0.5 * np.linalg.norm(np.cross(p[:, face[1]] - p[:, face[0]], p[:, face[2]] - p[:, face[0]]), axis=1)
    inradius = 3.0 * vol / np.maximum(area, 1e-300)
    # circumradius from the products of opposite edge lengths
    def length(i, j):
        return np.linalg.norm(p[:, i] - p[:, j], axis=1)
    aa, bb, cc = length(0, 1) * length(2, 3), length(0, 2) * length(1, 3), length(0, 3) * length(1, 2)
    prod = (aa + bb + cc) * (aa + bb - cc) * (aa - bb + cc) * (-aa + bb + cc)
    circumradius = np.sqrt(np.maximum(prod, 0.0)) / np.maximum(24.0 * vol, 1e-300)
    return np.where(vol > 0, 3.0 * inradius / np.maximum(circumradius, 1e-300), 0.0)


def tet_quality(mesh, tets: np.ndarray | None = None) -> dict:
    """Summary of a tet mesh: counts, dihedral angles, radius ratio, volumes.

    `mesh` is a vtkUnstructuredGrid of linear tets, or the points array with `tets` given.
    """
    if tets is None:
        from .meshutil import from_unstructured_grid

        points, tets = from_unstructured_grid(mesh)
    else:
        points = np.asarray(mesh)
    vol = signed_tet_volumes(points, tets)
    dih = dihedral_angles(points, tets)
    rr = radius_ratio(points, tets)
    return {
        "nodes": int(len(points)),
        "tets": int(len(tets)),
        "min_dihedral_deg": float(dih.min()) if len(tets) else None,
        "mean_dihedral_deg": float(dih.mean()) if len(tets) else None,   # 70.53 for a regular tet
        "max_dihedral_deg": float(dih.max()) if len(tets) else None,
        "min_radius_ratio": float(rr.min()) if len(tets) else None,
        "mean_radius_ratio": float(rr.mean()) if len(tets) else None,
        "min_tet_volume_mm3": float(vol.min()) if len(tets) else None,
        "non_positive_tets": int((vol <= 0).sum()),
        "volume_ml": float(vol.sum() / 1000.0),
    }


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def triangle_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted (unnormalised x2) normals, right-hand rule."""
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def enclosed_volume_mm3(points: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume enclosed by a closed triangle surface (positive when normals point out)."""
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def mesh_volume_ml(points: np.ndarray, cells: np.ndarray) -> float:
    """Volume in mL of a tet mesh (cells (k, 4)) or of a closed surface (cells (m, 3))."""
    cells = np.asarray(cells)
    if cells.shape[1] == 4:
        return float(signed_tet_volumes(points, cells).sum() / 1000.0)
    if cells.shape[1] == 3:
        return enclosed_volume_mm3(points, cells) / 1000.0
    raise ValueError("cells must be tets (k, 4) or triangles (m, 3)")


def surface_checks(points: np.ndarray, triangles: np.ndarray) -> dict:
    """Watertight / manifold / orientation facts about a triangle surface."""
    from .meshutil import triangle_components, undirected_edge_counts

    tri = np.asarray(triangles)
    _, counts = undirected_edge_counts(tri)
    half = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    # consistent orientation: every directed half-edge appears once
    half = half.astype(np.int64)
    _, dir_counts = np.unique(half[:, 0] * (int(half.max(initial=0)) + 1) + half[:, 1], return_counts=True)
    used = np.unique(tri)
    n_components = int(len(np.unique(triangle_components(tri, len(points))))) if len(tri) else 0
    euler = len(used) - len(counts) + len(tri)
    areas = triangle_areas(points, tri)
    return {
        "triangles": int(len(tri)),
        "boundary_edges": int((counts == 1).sum()),
        "non_manifold_edges": int((counts > 2).sum()),
        "consistently_oriented": bool((dir_counts == 1).all()),
        "components": n_components,
        "euler_characteristic": int(euler),
        "degenerate_triangles": int((areas <= 1e-12).sum()),
        "enclosed_volume_ml": enclosed_volume_mm3(points, tri) / 1000.0,
    }


def is_closed_manifold(points: np.ndarray, triangles: np.ndarray) -> tuple[bool, str]:
    """True and '' for a watertight, manifold, outward-oriented genus-0 surface, else False and why."""
    c = surface_checks(points, triangles)
    problems = []
    if c["boundary_edges"]:
        problems.append(f"{c['boundary_edges']} boundary edges")
    if c["non_manifold_edges"]:
        problems.append(f"{c['non_manifold_edges']} non-manifold edges")
    if not c["consistently_oriented"]:
        problems.append("inconsistent orientation")
    if c["components"] != 1:
        problems.append(f"{c['components']} components")
    if c["euler_characteristic"] != 2:
        problems.append(f"Euler characteristic {c['euler_characteristic']} (not a sphere)")
    if c["enclosed_volume_ml"] <= 0:
        problems.append("normals point inwards")
    return (not problems), "; ".join(problems)
