"""Stage 5: cut the LA and the Ao parallel to their valve planes and cap the openings.

The trimmer that isolates a vessel is the connected piece of surface beyond the cut plane whose
vertices are mostly that vessel (vertex labels = label of the nearest voxel of the cleaned map):
only that piece is removed, so no other part of the model beyond the plane is clipped. Where a
vessel is too short for the configured distance (FOV truncation, small segmentation), the cut
moves towards the valve in `retry_step_mm` steps down to `min_distance_mm`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi
from scipy.sparse.csgraph import connected_components

from ..errors import StageError
from ..labels import AO, LA, LV
from .caps import triangulate_cap
from .meshutil import AORTIC, MITRAL, WALL, TriMesh, boundary_loops, compact, triangle_components, vertex_adjacency
from .planes import Plane, aortic_plane, mitral_plane
from .quality import is_closed_manifold, triangle_areas
from .surface import physical_to_index


@dataclass
class TrimParams:
    la_distance_mm: float = 22.0          # LA cut: this far from the mitral plane
    ao_distance_mm: float = 45.0          # Ao cut: this far from the aortic plane
    retry_step_mm: float = 2.0            # step towards the valve when a vessel is too short
    min_distance_mm: float = 5.0          # give up below this distance
    min_overhang_mm: float = 3.0          # the vessel must reach this far beyond a cut
    min_label_fraction: float = 0.5       # share of trimmer vertices that must belong to the vessel
    max_stub_length_factor: float = 2.0   # kept vessel wall may reach factor x distance + valve diameter
    max_rim_diameter_factor: float = 2.5  # an opening may be this many valve diameters across
    fov_margin_mm: float = 4.0            # wall this close to the image border is not anatomy (FOV cut)
    min_rim_angle_deg: float = 20.0       # the wall must meet a cap at least at this angle (no sliver wedge)
    snap_mm: float = 0.15                 # vertices this close to a cut plane are moved onto it (no slivers)
    rim_smoothing_mm: float = 3.0         # vertices this close to a rim are smoothed after cutting
    rim_smoothing_iterations: int = 5

    @classmethod
    def from_config(cls, cfg: dict | None) -> "TrimParams":
        cfg = dict(cfg or {})
        types = {f.name: f.type for f in fields(cls)}
        unknown = set(cfg) - set(types)
        if unknown:
            raise ValueError(f"unknown trim keys: {sorted(unknown)}")
        return cls(**{k: (int(v) if types[k] in (int, "int") else float(v)) for k, v in cfg.items()})


def vertex_labels(points: np.ndarray, label_map: sitk.Image) -> np.ndarray:
    """Label of the labelled voxel nearest to each point (the points lie on the mask's surface)."""
    arr = sitk.GetArrayViewFromImage(label_map)
    idx = np.rint(physical_to_index(label_map, points)[:, ::-1]).astype(int)  # z, y, x
    lo = np.maximum(idx.min(axis=0) - 2, 0)
    hi = np.minimum(idx.max(axis=0) + 3, arr.shape)
    sub = np.asarray(arr[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    if not sub.any():
        return np.zeros(len(points), dtype=int)
    nearest = ndi.distance_transform_edt(sub == 0, return_distances=False, return_indices=True)
    local = np.clip(idx - lo, 0, np.asarray(sub.shape) - 1)
    where = tuple(nearest[k][local[:, 0], local[:, 1], local[:, 2]] for k in range(3))
    return sub[where].astype(int)


def fov_border_vertices(points: np.ndarray, label_map: sitk.Image, margin_mm: float = 0.0) -> np.ndarray:
    """Vertices on or within margin_mm of the image's border: shaped by the field of view, not anatomy.

    The mask's surface closes on the border half a voxel outside the last voxel centres, and
    cleanup's morphology rounds it within about its ball radius of the border.
    """
    idx = physical_to_index(label_map, points)
    size = np.asarray(label_map.GetSize(), float)
    spacing = np.asarray(label_map.GetSpacing(), float)
    to_border = np.minimum(idx + 0.5, size - 0.5 - idx) * spacing  # mm to the FOV's box, per axis
    return (to_border < margin_mm + 0.3 * spacing).any(axis=1)


def _clip(mesh: TriMesh, s: np.ndarray, removed: np.ndarray) -> TriMesh:
    """Remove the part of `mesh` where `removed` (vertices with s > 0), cutting triangles at s = 0.

    Kept vertices have s <= 0; new points are placed on edges where s changes sign, exactly on
    the plane s = 0 (s is linear in position).
    """
    tri = mesh.triangles
    rem_t = removed[tri]
    keep_all = ~rem_t.any(axis=1)
    mixed = rem_t.any(axis=1) & ~rem_t.all(axis=1)  # fully removed triangles just go
    points = [mesh.points]
    n_pts = len(mesh.points)
    new_index: dict[tuple[int, int], int] = {}
    new_pts = []
    out_tris = [tri[keep_all]]
    out_ids = [mesh.face_ids[keep_all]] if mesh.face_ids is not None else None
    for t_index in np.flatnonzero(mixed):
        t = tri[t_index]
        poly = []
        for k in range(3):
            p, q = int(t[k]), int(t[(k + 1) % 3])
            if not removed[p]:
                poly.append(p)
            if removed[p] != removed[q] and s[p] != 0 and s[q] != 0:
                key = (min(p, q), max(p, q))
                if key not in new_index:
                    w = s[p] / (s[p] - s[q])
                    new_index[key] = n_pts + len(new_pts)
                    new_pts.append(mesh.points[p] + w * (mesh.points[q] - mesh.points[p]))
                poly.append(new_index[key])
        if len(poly) < 3:
            continue
        fan = [[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)]
        out_tris.append(np.asarray(fan, dtype=np.int64))
        if out_ids is not None:
            out_ids.append(np.full(len(fan), mesh.face_ids[t_index], dtype=np.int32))
    if new_pts:
        points.append(np.asarray(new_pts))
    result = TriMesh(np.concatenate(points), np.concatenate(out_tris),
                     None if out_ids is None else np.concatenate(out_ids))
    for name, values in mesh.point_data.items():
        extra = np.zeros((len(new_pts),) + values.shape[1:], dtype=values.dtype)
        for (p, q), i in new_index.items():  # new rim points inherit the kept end's value
            extra[i - n_pts] = values[p] if not removed[p] else values[q]
        result.point_data[name] = np.concatenate([values, extra])
    # drop triangles that collapsed onto the plane
    areas = triangle_areas(result.points, result.triangles)
    good = areas > 1e-10
    result.triangles = result.triangles[good]
    if result.face_ids is not None:
        result.face_ids = result.face_ids[good]
    return compact(result)


def _beyond_components(mesh: TriMesh, s: np.ndarray) -> tuple[np.ndarray, int]:
    """Component id (>= 0) of each vertex with s > 0, connected through edges beyond the plane."""
    beyond = s > 0
    adj = vertex_adjacency(len(mesh.points), mesh.triangles).tocoo()
    keep = beyond[adj.row] & beyond[adj.col]
    from scipy import sparse

    sub = sparse.coo_matrix((np.ones(keep.sum()), (adj.row[keep], adj.col[keep])), shape=adj.shape)
    n, comp = connected_components(sub, directed=False)
    comp = np.where(beyond, comp, -1)
    return comp, n


def _keep_model_component(mesh: TriMesh, labels_key: str = "label") -> tuple[TriMesh, int]:
    """Keep the component holding most LV vertices; return it and how many LV vertices were dropped."""
    comp = triangle_components(mesh.triangles, len(mesh.points))
    vert_comp = np.full(len(mesh.points), -1)
    vert_comp[mesh.triangles.ravel()] = np.repeat(comp, 3)
    lv = mesh.point_data[labels_key] == LV
    counts = np.bincount(vert_comp[lv & (vert_comp >= 0)], minlength=comp.max() + 1)
    best = counts.argmax() if counts.any() else np.bincount(comp).argmax()
    dropped_lv = int(counts.sum() - counts[best])
    keep = comp == best
    out = TriMesh(mesh.points, mesh.triangles[keep], None if mesh.face_ids is None else mesh.face_ids[keep],
                  mesh.point_data)
    return compact(out), dropped_lv


def cut_vessel(mesh: TriMesh, cut: Plane, vessel: int, params: TrimParams,
               distance_mm: float) -> tuple[TriMesh | None, str]:
    """Remove the vessel's piece beyond `cut` (`distance_mm` from its valve). Returns (mesh, '') or (None, why it is impossible)."""
    s = cut.signed_distance(mesh.points)
    comp, _ = _beyond_components(mesh, s)
    labels = mesh.point_data["label"]
    best, best_size = -1, 0
    for c in np.unique(comp[comp >= 0]):
        members = comp == c
        if (labels[members] == vessel).mean() >= params.min_label_fraction and members.sum() > best_size:
            best, best_size = c, int(members.sum())
    if best < 0:
        return None, "the vessel does not reach the cut plane"
    trimmer = comp == best
    overhang = float(s[trimmer].max())
    if overhang < params.min_overhang_mm:
        return None, f"the vessel ends {overhang:.1f} mm beyond the cut plane (< {params.min_overhang_mm} mm)"
    # snap near-plane vertices next to the trimmer onto the plane, so the cut makes no slivers
    mesh = mesh.copy()
    near = (np.abs(s) < params.snap_mm) & ((comp == best) | (s <= 0))
    adj = vertex_adjacency(len(mesh.points), mesh.triangles)
    touching = np.asarray(adj[:, np.flatnonzero(trimmer)].sum(axis=1)).ravel() > 0
    snap = near & (touching | trimmer)
    mesh.points[snap] -= s[snap, None] * cut.normal
    s = np.where(snap, 0.0, s)
    removed = trimmer & (s > 0)
    # wall triangles lying in the cut plane (snapped) would sit inside the cap: they go too
    flat = (np.abs(s[mesh.triangles]) <= 1e-12).all(axis=1) & (touching | trimmer)[mesh.triangles].any(axis=1)
    if flat.any():
        mesh.triangles = mesh.triangles[~flat]
        mesh.face_ids = mesh.face_ids[~flat]
    clipped = _clip(mesh, s, removed)
    clipped, dropped_lv = _keep_model_component(clipped)
    lv_total = int((labels == LV).sum())
    if dropped_lv > 0.01 * max(lv_total, 1):
        return None, f"the cut would separate {dropped_lv} LV vertices from the model"
    # a plane through a curving vessel (e.g. the aortic arch) leaves more than a stub: the
    # vessel wall then reaches far further from the valve (along the wall) than the cut distance
    try:
        loops = _loops_on_plane(clipped, cut)
    except ValueError as exc:  # a rim touching itself
        return None, f"the cut leaves a non-manifold rim ({exc})"
    if not loops:
        return None, "no opening on the cut plane"
    valve_diameter = max(cut.diameter_mm, 1.0)
    for loop in loops:
        rim = clipped.points[loop]
        rim_diameter = float(np.max(np.linalg.norm(rim[:, None] - rim[None, ::max(1, len(rim) // 64)], axis=2)))
        if rim_diameter > params.max_rim_diameter_factor * valve_diameter:
            return None, (f"the opening is {rim_diameter:.0f} mm across, more than "
                          f"{params.max_rim_diameter_factor:g} x the valve ({valve_diameter:.0f} mm): "
                          "the plane runs along the vessel")
    allowed = params.max_stub_length_factor * distance_mm + valve_diameter
    reach = stub_reach(clipped, vessel)
    if reach > allowed:
        return None, (f"the cut leaves {reach:.0f} mm of vessel wall beyond the valve (more than "
                      f"{allowed:.0f} mm): the plane crosses a bend of the vessel")
    for loop in loops:
        wedge = rim_wedge_angles(clipped, loop, cut)
        if wedge.min() < params.min_rim_angle_deg:
            return None, (f"the wall meets the cut plane at {wedge.min():.0f} deg (< {params.min_rim_angle_deg:g}): "
                          "the plane grazes the vessel wall")
    for loop in loops:  # the openings must be capable of a cap
        triangulate_cap(clipped.points[loop], cut.origin, cut.normal)
    return clipped, ""


def rim_wedge_angles(mesh: TriMesh, loop: np.ndarray, plane: Plane, near_mm: tuple = (1.0, 4.0)) -> np.ndarray:
    """Interior angle (deg) between the cap and the wall along a rim, per rim vertex.

    The wall direction at a rim vertex is towards the mean of the wall vertices 1-4 mm from it;
    the cap direction is in the plane, towards the opening's centre. 90 deg for a tube cut square.
    """
    from scipy.spatial import cKDTree

    rim = mesh.points[loop]
    centre = rim.mean(axis=0)
    off_rim = np.ones(len(mesh.points), bool)
    off_rim[loop] = False
    candidates = np.flatnonzero(off_rim)
    tree = cKDTree(mesh.points[candidates])
    angles = np.full(len(loop), 90.0)
    for i, p in enumerate(rim):
        idx = candidates[tree.query_ball_point(p, near_mm[1])]
        if len(idx) == 0:
            continue
        q = mesh.points[idx]
        q = q[np.linalg.norm(q - p, axis=1) >= near_mm[0]]
        if len(q) == 0:
            continue
        t = q.mean(axis=0) - p
        u = centre - p
        u -= (u @ plane.normal) * plane.normal
        nt, nu = np.linalg.norm(t), np.linalg.norm(u)
        if nt > 1e-9 and nu > 1e-9:
            angles[i] = np.degrees(np.arccos(np.clip(t @ u / (nt * nu), -1.0, 1.0)))
    return angles


def stub_reach(mesh: TriMesh, vessel: int) -> float:
    """Longest path (mm) along the vessel's wall from where it meets the LV."""
    from scipy import sparse
    from scipy.sparse.csgraph import dijkstra

    labels = mesh.point_data["label"]
    e = np.unique(np.sort(np.concatenate([mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]],
                                          mesh.triangles[:, [2, 0]]]), axis=1), axis=0)
    lv, ves = labels == LV, labels == vessel
    use = (ves[e[:, 0]] | ves[e[:, 1]]) & ((ves | lv)[e[:, 0]] & (ves | lv)[e[:, 1]])
    e = e[use]
    sources = np.unique(np.concatenate([e[lv[e[:, 0]], 0], e[lv[e[:, 1]], 1]]))
    if len(sources) == 0 or len(e) == 0:
        return 0.0
    w = np.linalg.norm(mesh.points[e[:, 0]] - mesh.points[e[:, 1]], axis=1)
    n = len(mesh.points)
    graph = sparse.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    dist = dijkstra(graph, directed=False, indices=sources, min_only=True)
    reach = dist[ves & np.isfinite(dist)]
    return float(reach.max()) if len(reach) else 0.0


def _loops_on_plane(mesh: TriMesh, plane: Plane, tol: float = 1e-6) -> list[np.ndarray]:
    return [loop for loop in boundary_loops(mesh.triangles)
            if np.abs(plane.signed_distance(mesh.points[loop])).max() < tol]


def smooth_near_rims(mesh: TriMesh, band_mm: float, iterations: int, relax: float = 0.5) -> TriMesh:
    """Umbrella smoothing of the vertices within band_mm of a rim; rim vertices stay fixed."""
    if iterations <= 0 or band_mm <= 0:
        return mesh
    rim = np.zeros(len(mesh.points), bool)
    for loop in boundary_loops(mesh.triangles):
        rim[loop] = True
    if not rim.any():
        return mesh
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(mesh.points[rim]).query(mesh.points, distance_upper_bound=band_mm)
    move = np.isfinite(dist) & ~rim
    adj = vertex_adjacency(len(mesh.points), mesh.triangles).astype(float).tocsr()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    pts = mesh.points.copy()
    for _ in range(iterations):
        mean = (adj @ pts) / np.maximum(degree, 1)[:, None]
        pts[move] += relax * (mean[move] - pts[move])
    out = mesh.copy()
    out.points = pts
    return out


def trim_and_cap(surface: TriMesh, label_map: sitk.Image, params: TrimParams | None = None,
                 warn=None, planes: dict[str, Plane] | None = None) -> tuple[TriMesh, dict]:
    """Closed surface + cleaned label map -> capped model with ModelFaceID, and the trim record."""
    params = params or TrimParams()
    warn = warn or (lambda message: None)
    planes = planes or {"mitral": mitral_plane(label_map), "aortic": aortic_plane(label_map)}
    mesh = surface.copy()
    mesh.point_data["label"] = vertex_labels(mesh.points, label_map)
    mesh.point_data["fov"] = fov_border_vertices(mesh.points, label_map, params.fov_margin_mm)
    mesh.face_ids = np.full(len(mesh.triangles), WALL, dtype=np.int32)
    record: dict = {"planes": {}, "cuts": {}}
    cut_planes = {}
    for face, vessel, name, configured in (("mitral", LA, "LA", params.la_distance_mm),
                                           ("aortic", AO, "Ao", params.ao_distance_mm)):
        valve = planes[face]
        record["planes"][face] = valve.to_dict()
        if configured < params.min_distance_mm:
            raise StageError(f"the {name} cut distance {configured:g} mm is below trim.min_distance_mm "
                             f"({params.min_distance_mm:g} mm)")
        distance, reasons, near_fov = configured, [], None
        while distance >= params.min_distance_mm - 1e-9:
            cut = valve.shifted(distance)
            try:
                result, why = cut_vessel(mesh, cut, vessel, params, distance)
            except StageError as exc:  # e.g. a rim that cannot be capped
                result, why = None, exc.reason
            if result is not None:
                rim = np.concatenate(_loops_on_plane(result, cut))
                share = float(fov_border_vertices(result.points[rim], label_map, params.fov_margin_mm).mean())
                if share == 0:
                    break
                # the opening would lie where the image border shapes the vessel: closer may be clear
                if near_fov is None or share < near_fov[0]:
                    near_fov = (share, distance, cut, result)
                result, why = None, "the opening lies where the field of view cuts the vessel"
            reasons.append(f"{distance:g} mm: {why}")
            distance -= params.retry_step_mm
        else:
            if near_fov is None:
                raise StageError(f"the {name} is too short to cut between {params.min_distance_mm:g} and "
                                 f"{configured:g} mm from the {face} plane ({'; '.join(reasons[-2:])})")
            _, distance, cut, result = near_fov
            warn(f"the {name} opening at {distance:g} mm touches the field-of-view border: no cut between "
                 f"{params.min_distance_mm:g} and {configured:g} mm avoids it")
        if distance < configured - 1e-9:
            warn(f"{name} cut moved towards the valve: {distance:g} mm instead of {configured:g} mm "
                 f"({reasons[0]})")
        mesh = result
        cut_planes[face] = cut
        record["cuts"][face] = {"vessel": name, "configured_distance_mm": configured,
                                "distance_mm": float(distance), "reduced": bool(distance < configured - 1e-9),
                                "cut_plane": cut.to_dict()}
    if mesh.point_data["fov"].any():
        names = {LV: "LV", LA: "LA", AO: "Ao"}
        which = sorted({names.get(int(v), str(v)) for v in mesh.point_data["label"][mesh.point_data["fov"]]})
        warn(f"the model touches the image border ({', '.join(which)} cut by the field of view)")
    mesh = smooth_near_rims(mesh, params.rim_smoothing_mm, params.rim_smoothing_iterations)
    model = cap_loops(mesh, cut_planes)
    for face in cut_planes:
        fid = MITRAL if face == "mitral" else AORTIC
        record["cuts"][face]["cap_area_mm2"] = float(triangle_areas(model.points, model.triangles[model.face_ids == fid]).sum())
        record["cuts"][face]["rims"] = int(len(_loops_on_plane(mesh, cut_planes[face])))
        if record["cuts"][face]["rims"] > 1:
            warn(f"the {face} cut plane crosses its vessel {record['cuts'][face]['rims']} times: "
                 "all openings get the same face")
    ok, why = is_closed_manifold(model.points, model.triangles)
    if not ok and "Euler" not in why:
        raise StageError(f"the capped model is not a closed manifold: {why}")
    model.point_data = {}
    return model, record


def cap_loops(mesh: TriMesh, cut_planes: dict[str, Plane], max_edge_mm: float | None = None) -> TriMesh:
    """Close every boundary loop with a planar cap tagged by the cut plane it lies on."""
    points = [mesh.points]
    tris = [mesh.triangles]
    ids = [mesh.face_ids if mesh.face_ids is not None else np.full(len(mesh.triangles), WALL, np.int32)]
    n = len(mesh.points)
    loops = boundary_loops(mesh.triangles)
    for loop in loops:
        face = min(cut_planes, key=lambda f: np.abs(cut_planes[f].signed_distance(mesh.points[loop])).max())
        plane = cut_planes[face]
        if np.abs(plane.signed_distance(mesh.points[loop])).max() > 1e-5:
            raise StageError("an opening of the model does not lie on a cut plane")
        new_pts, cap = triangulate_cap(mesh.points[loop], plane.origin, plane.normal, max_edge_mm)
        index = np.concatenate([loop, n + np.arange(len(new_pts))])
        points.append(new_pts)
        tris.append(index[cap])
        ids.append(np.full(len(cap), MITRAL if face == "mitral" else AORTIC, np.int32))
        n += len(new_pts)
    return TriMesh(np.concatenate(points), np.concatenate(tris), np.concatenate(ids))
