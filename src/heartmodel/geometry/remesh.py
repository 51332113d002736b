"""Stage 6: isotropic remeshing with sharp rims and exactly planar caps.

The wall (ModelFaceID 1) is remeshed on its own as an open surface: pymeshlab's isotropic
remesher keeps boundary vertices on the boundary, so the rims stay in their cut planes (and are
re-projected onto them to remove round-off). Each cap is then triangulated afresh inside its rim
(constrained Delaunay, no Steiner points on the rim), which keeps the rim edge sharp, the cap
exactly planar and the model conforming.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..errors import StageError
from .caps import triangulate_cap
from .meshutil import WALL, TriMesh, boundary_loops, compact
from .planes import Plane, fit_plane
from .quality import is_closed_manifold, triangle_normals


@dataclass
class RemeshParams:
    edge_mm: float = 1.0             # target edge length
    iterations: int = 6              # remeshing iterations
    feature_angle_deg: float = 60.0  # wall edges sharper than this stay as creases
    check_surface_distance: bool = False  # refuse edits that move the wall further than the next key
    max_surface_distance_mm: float = 0.1  # (vertices are re-projected onto the input wall anyway)
    cap_min_angle_deg: float = 28.0  # minimum triangle angle inside the caps
    wall_min_angle_deg: float = 20.0  # wall triangles with a smaller angle get their vertices relaxed
    min_rim_edge_fraction: float = 0.3  # rim edges shorter than this x edge_mm are collapsed

    @classmethod
    def from_config(cls, cfg: dict | None) -> "RemeshParams":
        cfg = dict(cfg or {})
        types = {f.name: f.type for f in fields(cls)}
        unknown = set(cfg) - set(types)
        if unknown:
            raise ValueError(f"unknown remesh keys: {sorted(unknown)}")
        conv = {"int": int, "float": float, "bool": bool, int: int, float: float, bool: bool}
        return cls(**{k: conv[types[k]](v) for k, v in cfg.items()})


def cap_planes(mesh: TriMesh) -> dict[int, Plane]:
    """Least-squares plane of each cap face id, normal pointing out of the model."""
    planes = {}
    for fid in np.unique(mesh.face_ids):
        if fid == WALL:
            continue
        tris = mesh.triangles[mesh.face_ids == fid]
        origin, normal = fit_plane(mesh.points[np.unique(tris)])
        p = mesh.points[tris]
        area_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]).sum(axis=0)
        if area_normal @ normal < 0:
            normal = -normal
        planes[int(fid)] = Plane(origin, normal)
    return planes


def remesh_wall(points: np.ndarray, triangles: np.ndarray, params: RemeshParams) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, float), face_matrix=np.asarray(triangles, np.int32)))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=int(params.iterations), targetlen=pymeshlab.PureValue(params.edge_mm),
        featuredeg=float(params.feature_angle_deg), checksurfdist=bool(params.check_surface_distance),
        maxsurfdist=pymeshlab.PureValue(params.max_surface_distance_mm))
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64)


def triangle_min_angles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = points[triangles]
    out = np.full(len(triangles), 180.0)
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        out = np.minimum(out, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return out


def relax_bad_triangles(points: np.ndarray, triangles: np.ndarray, min_angle_deg: float,
                        rounds: int = 10, relax: float = 0.5) -> np.ndarray:
    """Tangential Laplacian relaxation of the vertices around triangles with a small angle.

    The remesher leaves a few needles where the wall has a sharp groove (e.g. where LA and Ao
    were separated); moving their vertices within the tangent plane fixes them and moves the
    wall by far less than an edge length. Boundary (rim) vertices stay fixed.
    """
    from .meshutil import vertex_adjacency
    from .quality import triangle_normals

    points = points.copy()
    rim = np.zeros(len(points), bool)
    for loop in boundary_loops(triangles):
        rim[loop] = True
    adj = vertex_adjacency(len(points), triangles).astype(float).tocsr()
    degree = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)
    for _ in range(rounds):
        bad = triangle_min_angles(points, triangles) < min_angle_deg
        if not bad.any():
            break
        # the bad triangles' vertices and their neighbours move
        move = np.zeros(len(points), bool)
        move[triangles[bad].ravel()] = True
        move = (np.asarray(adj @ move.astype(float)).ravel() > 0) | move
        move &= ~rim
        normals = np.zeros_like(points)
        tn = triangle_normals(points, triangles)
        for k in range(3):
            np.add.at(normals, triangles[:, k], tn)
        normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
        step = (adj @ points) / degree[:, None] - points
        step -= np.einsum("ij,ij->i", step, normals)[:, None] * normals  # tangential part only
        points[move] += relax * step[move]
    return points


def collapse_short_rim_edges(points: np.ndarray, triangles: np.ndarray, min_length_mm: float) -> np.ndarray:
    """Merge the two ends of each rim (boundary) edge shorter than min_length_mm into one.

    The remesher leaves boundary vertices where the cut put them, so a rim edge can be a few
    hundredths of a mm long: its wall triangle is a needle, the cap's triangulation closes it with
    a flat ear, and a tet on either is a sliver that no optimiser frees (seen: a 0.06 mm edge, a
    3.3 deg tet). The kept end stays in its cap plane, so the rim moves by less than the edge's
    length. A collapse that would make the wall non-manifold or flip a triangle is skipped.
    Returns the triangles (the merged-away vertices are left unused).
    """
    tris = np.asarray(triangles, np.int64).copy()
    for _ in range(3):  # neighbouring short edges take another pass
        collapsed = False
        for loop in boundary_loops(tris):
            if len(loop) <= 4:
                continue
            ends = np.column_stack([loop, np.roll(loop, -1)])
            length = np.linalg.norm(points[ends[:, 0]] - points[ends[:, 1]], axis=1)
            gone: set[int] = set()
            for k in np.argsort(length):
                if length[k] >= min_length_mm:
                    break
                keep, drop = (int(v) for v in ends[k])
                if keep in gone or drop in gone:
                    continue
                fan = np.flatnonzero((tris == drop).any(axis=1))
                edge = fan[(tris[fan] == keep).any(axis=1)]
                if len(edge) != 1:
                    continue
                # link condition: the ends share no neighbour but the edge's third vertex
                third = set(tris[edge[0]].tolist()) - {keep, drop}
                around_keep = set(tris[(tris == keep).any(axis=1)].ravel().tolist())
                if (around_keep & set(tris[fan].ravel().tolist())) - {keep, drop} != third:
                    continue
                rest = np.setdiff1d(fan, edge)
                moved = tris[rest]
                after = np.where(moved == drop, keep, moved)
                if (np.einsum("ij,ij->i", triangle_normals(points, moved), triangle_normals(points, after)) <= 0).any():
                    continue
                tris[rest] = after
                tris = np.delete(tris, edge[0], axis=0)
                gone |= {keep, drop}
                collapsed = True
        if not collapsed:
            break
    return tris


def remesh_model(model: TriMesh, params: RemeshParams | None = None) -> TriMesh:
    """Tagged closed model -> isotropically remeshed tagged closed model with planar caps."""
    params = params or RemeshParams()
    if model.face_ids is None:
        raise StageError("the model has no ModelFaceID")
    planes = cap_planes(model)
    if not planes:
        raise StageError("the model has no caps")
    wall = compact(TriMesh(model.points, model.triangles[model.face_ids == WALL]))
    points, triangles = remesh_wall(wall.points, wall.triangles, params)
    triangles = collapse_short_rim_edges(points, triangles, params.min_rim_edge_fraction * params.edge_mm)
    wall = compact(TriMesh(points, triangles))
    wall.points = relax_bad_triangles(wall.points, wall.triangles, params.wall_min_angle_deg)
    loops = boundary_loops(wall.triangles)
    if len(loops) < len(planes):
        raise StageError(f"the remeshed wall has {len(loops)} openings for {len(planes)} caps")
    all_points, all_tris = [wall.points], [wall.triangles]
    ids = [np.full(len(wall.triangles), WALL, np.int32)]
    n = len(wall.points)
    for loop in loops:
        dist = {fid: np.abs(pl.signed_distance(wall.points[loop])).max() for fid, pl in planes.items()}
        fid = min(dist, key=dist.get)
        if dist[fid] > max(0.05, 0.1 * params.edge_mm):
            raise StageError(f"a rim moved {dist[fid]:.3f} mm off its cap plane in remeshing")
        plane = planes[fid]
        wall.points[loop] -= plane.signed_distance(wall.points[loop])[:, None] * plane.normal  # exact planarity
        new_pts, cap = triangulate_cap(wall.points[loop], plane.origin, plane.normal,
                                       max_edge_mm=params.edge_mm, min_angle_deg=params.cap_min_angle_deg)
        index = np.concatenate([loop, n + np.arange(len(new_pts))])
        all_points.append(new_pts)
        all_tris.append(index[cap])
        ids.append(np.full(len(cap), fid, np.int32))
        n += len(new_pts)
    out = TriMesh(np.concatenate(all_points), np.concatenate(all_tris), np.concatenate(ids))
    ok, why = is_closed_manifold(out.points, out.triangles)
    if not ok and "Euler" not in why:
        raise StageError(f"the remeshed model is not a closed manifold: {why}")
    return out
