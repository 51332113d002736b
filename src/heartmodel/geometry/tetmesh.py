"""Stage 7: tetrahedral volume mesh of the capped, remeshed model, boundary tags kept.

Backends:
- `gmsh` (HXT Delaunay): keeps the input surface triangles exactly, so tags and cap planarity
  carry over unchanged; about a second for an LV model at 1.5 mm.
- `pytetwild` (fTetWild): does not keep the surface; its boundary faces take the tag of the
  nearest input face and cap nodes are projected back onto their cap planes; the boundary
  deviation from the input surface is measured and returned. Slow (tens of seconds at 1.5 mm).
- `auto`: gmsh when it is installed, else pytetwild.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from ..errors import StageError
from .meshutil import TriMesh
from .planes import Plane
from .quality import dihedral_angles, signed_tet_volumes
from .remesh import cap_planes

# the four faces of a positively oriented VTK tetra, each ordered so that its normal points out
TET_FACES = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


@dataclass
class TetmeshParams:
    edge_mm: float = 1.5                 # target tet edge length inside
    backend: str = "auto"                # auto | gmsh | pytetwild
    min_dihedral_deg: float = 5.0        # refuse meshes with a smaller dihedral angle
    # gmsh optimisers tried in turn while the angle is still too small; Netgen's (swaps and
    # smoothing, ~10x slower) last: it freed a 3 mm mesh whose sliver two default passes kept
    optimizers: tuple[str, ...] = ("default", "default", "Netgen")
    sliver_target_deg: float = 8.0       # free nodes of tets with a smaller dihedral angle are moved
    sliver_peel_rounds: int = 5          # rounds of removing flat tets pinned to the boundary; 0 = never
    pytetwild_epsilon: float = 1e-3      # fTetWild envelope, fraction of the bounding-box diagonal
    pytetwild_stop_energy: float = 10.0  # fTetWild AMIPS energy to stop optimising at
    max_boundary_deviation_mm: float = 0.5  # pytetwild: refuse a boundary further than this from the surface
    # limits the quality record (qc/mesh.json) judges the finished model by
    max_cap_planarity_mm: float = 0.01
    max_surface_to_label_mean_mm: float = 0.7

    @classmethod
    def from_config(cls, cfg: dict | None) -> "TetmeshParams":
        cfg = dict(cfg or {})
        types = {f.name: f.type for f in fields(cls)}
        unknown = set(cfg) - set(types)
        if unknown:
            raise ValueError(f"unknown tetmesh keys: {sorted(unknown)}")
        conv = {"int": int, "float": float, "str": str, "tuple[str, ...]": lambda v: tuple(map(str, v))}
        return cls(**{k: conv[types[k]](v) for k, v in cfg.items()})


@dataclass
class TetModel:
    points: np.ndarray        # (n, 3)
    tets: np.ndarray          # (k, 4) VTK order, positive volume
    faces: np.ndarray         # (m, 3) boundary triangles, outward
    face_ids: np.ndarray      # (m,) ModelFaceID
    info: dict = field(default_factory=dict)


def boundary_faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces used by exactly one tet, oriented outward, and the index of that parent tet."""
    faces = tets[:, TET_FACES].reshape(-1, 3)
    parent = np.repeat(np.arange(len(tets)), 4)
    _, inverse, counts = np.unique(face_keys(faces), return_inverse=True, return_counts=True)
    once = counts[inverse.ravel()] == 1
    return faces[once], parent[once]


def face_keys(faces: np.ndarray) -> np.ndarray:
    """Order-independent key of each triangle (a view usable with np.unique / searchsorted)."""
    s = np.sort(np.asarray(faces, dtype=np.int64), axis=1)
    return s[:, 0] * (2 ** 42) + s[:, 1] * (2 ** 21) + s[:, 2]


def gmsh_available() -> bool:
    try:
        import gmsh  # noqa: F401
    except (ImportError, OSError, AttributeError):
        return False
    return True


def _gmsh_tets(model: TriMesh, params: TetmeshParams, log) -> tuple[np.ndarray, np.ndarray]:
    import gmsh

    try:
        gmsh.initialize(interruptible=False)
    except TypeError:  # older API
        gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        # One thread whatever the job has: HXT gives another (equally valid) mesh for another
        # thread count, and the model must not depend on the machine; 2 threads saved ~8 %.
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("lv")
        surf = gmsh.model.addDiscreteEntity(2)
        n = len(model.points)
        gmsh.model.mesh.addNodes(2, surf, np.arange(1, n + 1), model.points.ravel())
        gmsh.model.mesh.addElementsByType(surf, 2, [], (model.triangles + 1).ravel())
        loop = gmsh.model.geo.addSurfaceLoop([surf])
        gmsh.model.geo.addVolume([loop])
        gmsh.model.geo.synchronize()
        for name, value in (("Mesh.MeshSizeExtendFromBoundary", 0), ("Mesh.MeshSizeFromPoints", 0),
                            ("Mesh.MeshSizeFromCurvature", 0), ("Mesh.MeshSizeMax", params.edge_mm),
                            ("Mesh.MeshSizeMin", params.edge_mm), ("Mesh.Optimize", 1)):
            gmsh.option.setNumber(name, value)
        errors = []
        for algorithm in (10, 1):  # HXT, then the classic Delaunay
            gmsh.option.setNumber("Mesh.Algorithm3D", algorithm)
            try:
                gmsh.model.mesh.generate(3)
                if len(gmsh.model.mesh.getElementsByType(4)[0]):
                    break
                # the classic Delaunay (TetGen) reports a self-intersecting surface and returns no tets
                errors.append(f"algorithm {algorithm}: no tetrahedra (does the surface intersect itself?)")
            except Exception as exc:  # gmsh raises plain Exceptions
                errors.append(f"algorithm {algorithm}: {exc}")
            log(f"gmsh {errors[-1]}")
            gmsh.model.mesh.clear(gmsh.model.getEntities(3))
        else:
            raise StageError(f"gmsh could not mesh the volume ({'; '.join(errors)})")
        points, tets = _gmsh_arrays(gmsh)
        points = improve_slivers(points, _orient(points, tets), _surface_nodes(gmsh, n),
                                 params.sliver_target_deg, log=log)
        for attempt, method in enumerate(params.optimizers):
            worst = dihedral_angles(points, tets).min()
            if worst >= params.min_dihedral_deg:
                break
            log(f"gmsh: min dihedral {worst:.2f} deg, optimisation pass {attempt + 1} ({method})")
            try:
                gmsh.model.mesh.optimize("" if method == "default" else method, force=True)
            except Exception as exc:  # e.g. a gmsh built without Netgen
                log(f"gmsh optimiser {method} failed: {exc}")
                continue
            points, tets = _gmsh_arrays(gmsh)  # Netgen's swaps change the interior nodes
            points = improve_slivers(points, _orient(points, tets), _surface_nodes(gmsh, n),
                                     params.sliver_target_deg, log=log)
        return points, tets
    finally:
        gmsh.finalize()


def _surface_nodes(gmsh, n_surface: int) -> np.ndarray:
    """Mask of the input surface's nodes (gmsh tags 1..n) among the nodes sorted by tag."""
    tags = np.sort(gmsh.model.mesh.getNodes()[0])
    fixed = np.zeros(len(tags), bool)
    fixed[np.searchsorted(tags, np.arange(1, n_surface + 1))] = True
    return fixed


def _gmsh_arrays(gmsh) -> tuple[np.ndarray, np.ndarray]:
    tags, coords, _ = gmsh.model.mesh.getNodes()
    order = np.argsort(tags)
    tags = tags[order]
    points = coords.reshape(-1, 3)[order]
    _, nodes = gmsh.model.mesh.getElementsByType(4)
    tets = np.searchsorted(tags, nodes.reshape(-1, 4)).astype(np.int64)
    return points, tets


def improve_slivers(points: np.ndarray, tets: np.ndarray, fixed: np.ndarray, target_deg: float,
                    rounds: int = 6, log=None) -> np.ndarray:
    """Move free nodes of tets with a dihedral angle below target_deg where that helps.

    Each candidate position (towards the centroid of the node's neighbours, or along the normal
    of the opposite face) is kept only if the node's tets improve: fewer inverted ones, else a
    larger worst dihedral angle. Also repairs tets inverted by moving boundary nodes (pytetwild
    caps). Boundary (fixed) nodes never move.
    """
    points = points.copy()
    order = np.argsort(tets.ravel(), kind="stable")
    starts = np.searchsorted(tets.ravel()[order], np.arange(len(points) + 1))
    def incident(node):
        return order[starts[node]:starts[node + 1]] // 4
    def score(local):  # an inverted tet outweighs any angle
        vol = signed_tet_volumes(points, local)
        if (vol <= 0).any():
            return -1e6 * (vol <= 0).sum() + vol.min()
        return dihedral_angles(points, local).min()

    for _ in range(rounds):
        worst = dihedral_angles(points, tets).min(axis=1)
        bad = np.flatnonzero((worst < target_deg) | (signed_tet_volumes(points, tets) <= 0))
        if len(bad) == 0:
            break
        moved = 0
        for node in np.unique(tets[bad]):
            if fixed[node]:
                continue
            inc = incident(node)
            local = tets[inc]
            before = score(local)
            old = points[node].copy()
            neighbours = np.unique(local)
            centre = points[neighbours[neighbours != node]].mean(axis=0)
            scale = np.linalg.norm(points[neighbours] - old, axis=1).mean()
            candidates = [old + a * (centre - old) for a in (1.0, 0.6, 0.3)]
            for t in bad[np.isin(bad, inc)]:  # along the opposite face's normal, both ways
                k = int(np.flatnonzero(tets[t] == node)[0])
                face = points[np.delete(tets[t], k)]
                nrm = np.cross(face[1] - face[0], face[2] - face[0])
                nrm /= max(np.linalg.norm(nrm), 1e-12)
                candidates += [old + f * scale * nrm for f in (0.15, -0.15, 0.3, -0.3)]
            best, best_q = None, before
            for cand in candidates:
                points[node] = cand
                q = score(local)
                if q > best_q + 1e-6:
                    best, best_q = cand, q
            points[node] = best if best is not None else old
            moved += best is not None
        if moved == 0:
            break
    if log:
        log(f"sliver repair: min dihedral {dihedral_angles(points, tets).min():.2f} deg")
    return points


def peel_boundary_slivers(points: np.ndarray, tets: np.ndarray, faces: np.ndarray, face_ids: np.ndarray,
                          min_dihedral_deg: float, rounds: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Remove flat tets that no node move can fix: all four nodes on the boundary, one at least on
    the wall alone.

    Such slivers sit in sharp grooves of the surface (e.g. where LA and Ao were separated) or at a
    cap's rim where the wall meets the cap at a sharp angle (an exposed face whose three nodes are
    that cap's becomes cap: they lie on its plane);
    removing one exposes its two inner faces, moving the wall by the sliver's thickness (a small
    fraction of an edge). A sliver is only removed when its exposed edge is not already a
    boundary edge, so the boundary stays a closed manifold. Returns (tets, faces, ids, removed).
    """
    from .meshutil import edge_keys

    wall_only = np.zeros(len(points), bool)
    wall_only[np.unique(faces[face_ids == 1])] = True
    for fid in np.unique(face_ids):
        if fid != 1:
            wall_only[np.unique(faces[face_ids == fid])] = False
    on_cap = {int(fid): np.isin(np.arange(len(points)), np.unique(faces[face_ids == fid]))
              for fid in np.unique(face_ids) if fid != 1}
    on_boundary = np.zeros(len(points), bool)
    on_boundary[np.unique(faces)] = True
    removed_total = 0
    worst = dihedral_angles(points, tets).min(axis=1)
    # flat tets whose four nodes were all projected onto one cap plane (pytetwild route) go as well
    flat = np.abs(signed_tet_volumes(points, tets)) <= 1e-9 * max(1.0, float(np.ptp(points, axis=0).max())) ** 3
    # all four nodes on the boundary, one at least on the wall alone: in a groove or at a cap's rim
    # (wall and cap meeting at a sharp angle), where no node may move
    all_on_boundary = on_boundary[tets].all(axis=1)
    pinned = all_on_boundary & wall_only[tets].any(axis=1)
    candidates = set(np.flatnonzero(((worst < min_dihedral_deg) & pinned) | (flat & all_on_boundary)).tolist())
    for _ in range(rounds):
        if not candidates:
            break
        boundary_keys = set(face_keys(faces).tolist())
        boundary_edges = set(edge_keys(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])).tolist())
        drop, touched = [], set()
        for t in sorted(candidates):
            if touched & set(tets[t].tolist()):
                continue  # one sliver per neighbourhood per round keeps the checks below valid
            tet_faces = tets[t][TET_FACES]
            outer = np.array([k in boundary_keys for k in face_keys(tet_faces).tolist()])
            if outer.sum() == 2:
                inner = tet_faces[~outer]
                shared = np.intersect1d(inner[0], inner[1])  # the edge the exposed faces share
                if len(shared) != 2 or int(edge_keys(shared[None])[0]) in boundary_edges:
                    continue
            elif outer.sum() != 3:  # three outer faces: the fourth simply takes their place
                continue
            drop.append(t)
            touched |= set(tets[t].tolist())
        if not drop:
            break
        keep = np.ones(len(tets), bool)
        keep[drop] = False
        index = np.cumsum(keep) - 1  # tet ids after the removal
        candidates = {int(index[t]) for t in candidates if keep[t]}
        tets = tets[keep]
        new_faces, _ = boundary_faces(tets)
        old = dict(zip(face_keys(faces).tolist(), face_ids.tolist()))
        face_ids = np.array([old.get(k, _exposed_face_id(f, on_cap)) for k, f in
                             zip(face_keys(new_faces).tolist(), new_faces)], dtype=np.int32)
        faces = new_faces
        removed_total += len(drop)
    return tets, faces, face_ids, removed_total


def _exposed_face_id(face: np.ndarray, on_cap: dict[int, np.ndarray]) -> int:
    """A face exposed by peeling is cap when its three nodes are that cap's nodes, else wall."""
    for fid, nodes in on_cap.items():
        if nodes[face].all():
            return fid
    return 1


def _pytetwild_tets(model: TriMesh, params: TetmeshParams, threads: int) -> tuple[np.ndarray, np.ndarray]:
    import os
    import tempfile

    import pytetwild

    # fTetWild writes a scratch file (__tracked_surface.stl) into the working directory
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="tetwild-") as scratch:
        os.chdir(scratch)
        try:
            points, tets = pytetwild.tetrahedralize(
                np.asarray(model.points, float), np.asarray(model.triangles, np.int32),
                edge_length_abs=params.edge_mm, epsilon=params.pytetwild_epsilon,
                stop_energy=params.pytetwild_stop_energy, simplify=False, vtk_ordering=True,
                num_threads=max(1, threads), quiet=True)
        finally:
            os.chdir(cwd)
    return np.asarray(points, float), np.asarray(tets, np.int64)


def _orient(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    vol = signed_tet_volumes(points, tets)
    tets = tets.copy()
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    return tets


def _drop_unused(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(tets)
    if len(used) == len(points):
        return points, tets
    remap = np.full(len(points), -1, np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[tets]


def _drop_unused_all(points, tets, faces):
    used = np.unique(tets)
    if len(used) == len(points):
        return points, tets, faces
    remap = np.full(len(points), -1, np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[tets], remap[faces]


def _tags_exact(model: TriMesh, faces: np.ndarray) -> np.ndarray:
    """Tags of boundary faces that are input triangles (same node ids): exact lookup."""
    in_keys = face_keys(model.triangles)
    order = np.argsort(in_keys)
    keys = face_keys(faces)
    pos = np.clip(np.searchsorted(in_keys[order], keys), 0, len(order) - 1)
    found = in_keys[order][pos] == keys
    if not found.all():
        raise StageError(f"the tet mesh boundary differs from the surface ({(~found).sum()} faces)")
    return model.face_ids[order][pos]


def _tags_nearest(model: TriMesh, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Tag of the input face nearest to each boundary face's centroid."""
    from scipy.spatial import cKDTree

    centres = model.points[model.triangles].mean(axis=1)
    _, nearest = cKDTree(centres).query(points[faces].mean(axis=1))
    return model.face_ids[nearest]


def point_to_surface_distance(points: np.ndarray, mesh: TriMesh) -> np.ndarray:
    """Unsigned distance (mm) from each point to the triangle surface `mesh`."""
    import vtk

    from .meshutil import to_polydata

    locator = vtk.vtkStaticCellLocator()
    locator.SetDataSet(to_polydata(TriMesh(mesh.points, mesh.triangles)))
    locator.BuildLocator()
    closest = [0.0, 0.0, 0.0]
    cell, sub = vtk.reference(0), vtk.reference(0)
    d2 = vtk.reference(0.0)
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        locator.FindClosestPoint(p, closest, cell, sub, d2)
        out[i] = float(d2)
    return np.sqrt(out)


def boundary_deviation(points: np.ndarray, faces: np.ndarray, model: TriMesh) -> dict:
    """Distance (mm) of the tet boundary (nodes and face centroids) from the input surface."""
    samples = np.concatenate([points[np.unique(faces)], points[faces].mean(axis=1)])
    d = point_to_surface_distance(samples, model)
    return {"max": float(d.max()), "mean": float(d.mean()),
            "note": "tet boundary nodes and face centroids to the remeshed surface"}


def tetrahedralize(model: TriMesh, params: TetmeshParams | None = None, threads: int = 1, log=None) -> TetModel:
    """Closed tagged surface -> tet mesh with tagged, outward boundary faces."""
    params = params or TetmeshParams()
    log = log or (lambda message: None)
    backend = params.backend
    if backend == "auto":
        backend = "gmsh" if gmsh_available() else "pytetwild"
    elif backend == "gmsh" and not gmsh_available():
        raise StageError("tetmesh.backend is gmsh but gmsh is not installed (pip install gmsh)")
    if backend not in ("gmsh", "pytetwild"):
        raise StageError(f"unknown tetmesh.backend '{params.backend}' (auto, gmsh or pytetwild)")
    start = time.perf_counter()
    notes = []
    if backend == "gmsh":
        try:
            points, tets = _gmsh_tets(model, params, log)
        except StageError as exc:
            if params.backend != "auto":
                raise
            notes.append(f"{exc.reason}: fell back to pytetwild")
            log(notes[-1])
            backend = "pytetwild"
    if backend == "pytetwild":
        points, tets = _pytetwild_tets(model, params, threads)
    points, tets = _drop_unused(points, tets)
    tets = _orient(points, tets)
    faces, _ = boundary_faces(tets)
    info = {"backend": backend, "mesh_time_s": round(time.perf_counter() - start, 3), "notes": notes}
    if backend == "gmsh":
        face_ids = _tags_exact(model, faces)
        info["boundary_deviation_mm"] = {"max": 0.0, "mean": 0.0, "note": "input surface kept exactly"}
    else:
        face_ids = _tags_nearest(model, points, faces)
        planes = cap_planes(model)
        _project_caps(points, faces, face_ids, planes)
        nodes = np.unique(faces)
        info["boundary_deviation_mm"] = dev = boundary_deviation(points, faces, model)
        if dev["max"] > params.max_boundary_deviation_mm:
            raise StageError(f"the tet boundary deviates {dev['max']:.2f} mm from the surface "
                             f"(> tetmesh.max_boundary_deviation_mm = {params.max_boundary_deviation_mm})")
        fixed = np.zeros(len(points), bool)
        fixed[nodes] = True
        points = improve_slivers(points, tets, fixed, params.sliver_target_deg, log=log)
    tets, faces, face_ids, peeled = peel_boundary_slivers(points, tets, faces, face_ids, params.min_dihedral_deg,
                                                          rounds=params.sliver_peel_rounds)
    if peeled:
        info["peeled_slivers"] = peeled
        log(f"removed {peeled} flat wall tets from surface grooves")
        points, tets, faces = _drop_unused_all(points, tets, faces)
        info["boundary_deviation_mm"] = boundary_deviation(points, faces, model)
    vol = signed_tet_volumes(points, tets)
    if (vol <= 0).any():
        raise StageError(f"{int((vol <= 0).sum())} tetrahedra have non-positive volume")
    worst = float(dihedral_angles(points, tets).min())
    if worst < params.min_dihedral_deg:
        raise StageError(f"the tet mesh has a dihedral angle of {worst:.2f} deg "
                         f"(< tetmesh.min_dihedral_deg = {params.min_dihedral_deg})")
    missing = set(np.unique(model.face_ids)) - set(np.unique(face_ids))
    if missing:
        raise StageError(f"faces {sorted(missing)} were lost in tetrahedralisation")
    info["min_dihedral_deg"] = worst
    return TetModel(points, tets, faces, face_ids.astype(np.int32), info)


def _project_caps(points: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, planes: dict[int, Plane]) -> None:
    """Move the nodes of each cap's faces onto the cap plane (in place)."""
    for fid, plane in planes.items():
        nodes = np.unique(faces[face_ids == fid])
        points[nodes] -= plane.signed_distance(points[nodes])[:, None] * plane.normal


# --- volume.vtu: tets + the tagged boundary as field data ------------------------------------
BOUNDARY_FACES = "BoundaryTriangles"
BOUNDARY_IDS = "BoundaryModelFaceID"


def to_vtu(tm: TetModel):
    from .meshutil import int32_array, to_unstructured_grid

    ug = to_unstructured_grid(tm.points, tm.tets)
    fd = ug.GetFieldData()
    fd.AddArray(int32_array(tm.faces, BOUNDARY_FACES, components=3))
    fd.AddArray(int32_array(tm.face_ids, BOUNDARY_IDS))
    return ug


def from_vtu(ug) -> TetModel:
    from vtk.util import numpy_support as nps

    from .meshutil import from_unstructured_grid

    points, tets = from_unstructured_grid(ug)
    fd = ug.GetFieldData()
    if fd.GetArray(BOUNDARY_FACES) is None or fd.GetArray(BOUNDARY_IDS) is None:
        raise StageError("volume mesh has no tagged boundary (field data BoundaryTriangles / BoundaryModelFaceID)")
    faces = nps.vtk_to_numpy(fd.GetArray(BOUNDARY_FACES)).reshape(-1, 3).astype(np.int64)
    ids = nps.vtk_to_numpy(fd.GetArray(BOUNDARY_IDS)).astype(np.int32)
    return TetModel(points, tets, faces, ids)
