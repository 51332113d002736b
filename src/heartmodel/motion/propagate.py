"""Move the reference tet mesh into a frame with a registration displacement field (stage 8).

Every node moves by the field (trilinear sampling in physical space); the nodes of each cap
are then projected onto the cap's least-squares plane, so the openings stay planar, with the
correction faded out over a few node rings around the caps where that keeps the rim tets
larger (over more rings where the rim would collapse). A tet that would collapse (volume
below `min_volume_ratio` of its reference volume, inverted included) is repaired by Laplacian
relaxation of the displacement of the interior nodes around it (boundary fixed: the boundary
motion is what the solver will impose); only if that fails, the displacement of nearby
boundary nodes is smoothed too, within a limit. A frame that still has a collapsed tet fails
with a StageError: an inverted mesh is never written.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import SimpleITK as sitk
from scipy.ndimage import map_coordinates

from ..errors import StageError
from .meshops import fit_plane, planarity_mm, project_to_plane
from .model import CAP_NAMES, MeshModel


@dataclass
class PropagationParams:
    min_volume_ratio: float = 0.02          # a tet must keep this fraction of its reference volume
    relax_sweeps: int = 20                  # Jacobi sweeps between checks
    relax_rounds: int = 30                  # checks (each grows the relaxed region by one ring)
    relax_rings: int = 2                    # initial neighbourhood (node rings) around bad tets
    boundary_relax: bool = True             # last resort: smooth boundary displacement too
    max_boundary_correction_mm: float = 0.5  # ... but never move a boundary node more than this
    cap_blend_rings: int = 3                # cap planarisation fades out over this many node rings
    cap_blend_max_rings: int = 24           # ... twice as many while tets collapse, up to this

    @classmethod
    def from_config(cls, cfg: dict | None) -> "PropagationParams":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(map(str, set(cfg) - known))
        if unknown:
            raise StageError(f"unknown registration.propagation keys: {', '.join(unknown)}")
        return cls(**cfg)


@dataclass
class PropagationResult:
    points: np.ndarray
    info: dict


def sample_field(field: sitk.Image, points: np.ndarray) -> tuple[np.ndarray, int]:
    """Displacement (n, 3) at physical points (trilinear) and how many lie outside the field."""
    array = sitk.GetArrayViewFromImage(field)                 # (z, y, x, 3)
    direction = np.asarray(field.GetDirection()).reshape(3, 3)
    index = ((points - np.asarray(field.GetOrigin())) @ direction) / np.asarray(field.GetSpacing())
    size = np.asarray(field.GetSize())
    outside = int(np.sum(np.any((index < -0.5) | (index > size - 0.5), axis=1)))
    coords = index[:, ::-1].T                                 # numpy axis order (z, y, x)
    disp = np.stack([map_coordinates(np.ascontiguousarray(array[..., c]), coords, order=1, mode="nearest")
                     for c in range(3)], axis=1)
    return disp.astype(np.float64), outside


def project_caps(model: MeshModel, points: np.ndarray) -> tuple[np.ndarray, dict]:
    """Project each cap's nodes onto its least-squares plane; returns points and planarity (mm)."""
    points = points.copy()
    planarity = {}
    for name in CAP_NAMES:
        nodes = model.faces.get(name)
        if nodes is None or len(nodes) < 3:
            continue
        centroid, normal = fit_plane(points[nodes])
        points[nodes] = project_to_plane(points[nodes], centroid, normal)
        planarity[name] = float(planarity_mm(points[nodes]))
    return points, planarity


def planarise_caps(model: MeshModel, points: np.ndarray, blend_rings: int) -> tuple[np.ndarray, dict]:
    """Cap nodes onto their least-squares planes, the correction fading out harmonically over
    `blend_rings` node rings around the caps: moving the cap nodes alone can crush the thin
    tets at a cap's rim when a smooth registration field bends the opening by a millimetre or
    more. A field that bends only the cap itself is better undone at the cap alone: of the two,
    the one whose smallest tet volume ratio is larger is kept."""
    projected, planarity = project_caps(model, points)
    if blend_rings <= 0:
        return projected, planarity
    blended = _blend_cap_correction(model, points, projected, blend_rings)
    if _min_ratio(model, blended) >= _min_ratio(model, projected):
        return blended, planarity
    return projected, planarity


def _blend_cap_correction(model: MeshModel, points: np.ndarray, projected: np.ndarray,
                          blend_rings: int) -> np.ndarray:
    """`projected` with the cap nodes' correction extended harmonically over the rings around them."""
    caps = _cap_nodes(model)
    adjacency = model.adjacency()
    ring = _rings_from(caps, adjacency, blend_rings + 1)
    free = np.nonzero((ring >= 1) & (ring <= blend_rings))[0]
    if not len(free):
        return projected
    correction = projected - points                  # zero off the caps
    laplacian = (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
    fixed = np.nonzero(caps)[0]                      # the outermost ring and beyond stay at 0
    rhs = -(laplacian[free][:, fixed] @ correction[fixed])
    blended = projected.copy()
    blended[free] += spla.spsolve(laplacian[free][:, free].tocsc(), rhs).reshape(len(free), 3)
    return blended


def _cap_nodes(model: MeshModel) -> np.ndarray:
    caps = np.zeros(model.n_points, bool)
    for name in CAP_NAMES:
        if name in model.faces:
            caps[model.faces[name]] = True
    return caps


def _rings_from(seeds: np.ndarray, adjacency: sp.csr_matrix, rings: int) -> np.ndarray:
    """Node ring index from the seed nodes (0) out to `rings`; -1 beyond."""
    ring = np.where(seeds, 0, -1)
    frontier = seeds
    for r in range(1, rings + 1):
        frontier = ((adjacency @ frontier.astype(np.float32)) > 0) & (ring < 0)
        ring[frontier] = r
    return ring


def keep_inside_caps(model: MeshModel, planar: np.ndarray, rings: int, keep: float = 0.5) -> tuple[np.ndarray, int]:
    """Nodes within `rings` of a planar cap pushed back along its normal to keep at least `keep` of
    their reference depth inside its plane.

    Planarising a bent opening can carry a cap past the wall node just below its rim: the sliver
    between them (four surface nodes) turns inside out, and the repair, which keeps the caps
    planar, cannot undo it. Returns the points and how many nodes moved."""
    points = planar.copy()
    inner = model.points.mean(axis=0)
    adjacency = model.adjacency()
    moved = np.zeros(model.n_points, bool)
    caps = _cap_nodes(model)
    for name in CAP_NAMES:
        if name not in model.faces:
            continue
        cap = model.faces[name]
        seeds = np.zeros(model.n_points, bool)
        seeds[cap] = True
        near = np.nonzero((_rings_from(seeds, adjacency, rings) >= 1) & ~caps)[0]
        c0, n0 = fit_plane(model.points[cap])
        c1, n1 = fit_plane(points[cap])
        n0 = n0 if np.dot(inner - c0, n0) < 0 else -n0          # outward
        n1 = n1 if np.dot(n0, n1) > 0 else -n1
        depth = (model.points[near] - c0) @ n0                   # < 0 inside
        now = (points[near] - c1) @ n1
        push = np.clip(np.where(depth < 0, now - keep * depth, 0.0), 0.0, None)
        points[near] -= push[:, None] * n1[None, :]
        moved[near[push > 0]] = True
    return points, int(moved.sum())


def planarise_without_collapse(model: MeshModel, points: np.ndarray,
                               params: PropagationParams) -> tuple[np.ndarray, int, int]:
    """`planarise_caps` over `cap_blend_rings`, then, while tets collapse, the nodes near the caps
    kept inside them (`keep_inside_caps`) and, where the field alone (`points`) collapses none,
    the correction faded over twice as many rings, up to `cap_blend_max_rings`: the first without
    a collapsed tet, else the one with the largest smallest tet (the repair has its try).
    Returns the points, how many nodes were kept inside and the rings the correction was faded over."""
    best, best_ratio, kept_inside, used = None, -np.inf, 0, params.cap_blend_rings
    rings = params.cap_blend_rings
    widen = None    # does the field alone keep every tet? asked only once a rim collapses
    while True:
        planar, _ = planarise_caps(model, points, rings)
        candidates = [(planar, 0, _min_ratio(model, planar))]
        if rings > 0 and candidates[0][2] < params.min_volume_ratio:
            inside, n_moved = keep_inside_caps(model, planar, rings)
            candidates.append((inside, n_moved, _min_ratio(model, inside)))
        for candidate, n_moved, ratio in candidates:
            if ratio > best_ratio:
                best, best_ratio, kept_inside, used = candidate, ratio, n_moved, rings
        if best_ratio >= params.min_volume_ratio or rings <= 0 or 2 * rings > params.cap_blend_max_rings:
            return best, kept_inside, used
        if widen is None:
            widen = _min_ratio(model, points) >= params.min_volume_ratio   # else the field folds: the repair's
        if not widen:
            return best, kept_inside, used
        rings *= 2


def _min_ratio(model: MeshModel, points: np.ndarray) -> float:
    return float((model.volumes(points) / model.volumes()).min())


def collapsed_tets(model: MeshModel, points: np.ndarray, min_ratio: float,
                   reference_volumes: np.ndarray | None = None) -> np.ndarray:
    ref = model.volumes() if reference_volumes is None else reference_volumes
    return np.nonzero(model.volumes(points) < min_ratio * ref)[0]


def propagate_mesh(model: MeshModel, field: sitk.Image, params: PropagationParams,
              what: str = "frame") -> PropagationResult:
    """Reference mesh moved by `field` (reference -> frame displacement), caps planar, no collapse."""
    disp, outside = sample_field(field, model.points)
    if outside:
        raise StageError(f"{what}: {outside} mesh nodes lie outside the registration field; "
                         f"increase registration.crop_margin_mm")
    planar, kept_inside, rings = planarise_without_collapse(model, model.points + disp, params)
    try:
        points, info = repair(model, planar, params, what)
    except StageError as error:
        where = describe_fold(model, planar, params.min_volume_ratio, model.points + disp)
        raise StageError(f"{error}; {where}") from None
    _, planarity = project_caps(model, points)
    info.update({"max_displacement_mm": float(np.linalg.norm(points - model.points, axis=1).max()),
                 "nodes_kept_inside_caps": kept_inside, "cap_blend_rings_used": rings,
                 "cap_planarity_mm": planarity})
    return PropagationResult(points=points, info=info)


def describe_fold(model: MeshModel, points: np.ndarray, min_ratio: float,
                  field_points: np.ndarray | None = None) -> str:
    """Where the moved mesh (field + cap planarisation, before repair) collapses tets: at the wall,
    a cap rim or inside; and which of the two collapses them when `field_points` (the nodes moved
    by the field alone) are given.

    A tet's volume ratio is the Jacobian determinant of the piecewise-linear map the field gives
    the mesh; a tet counts where a boundary face's node is one of its nodes.
    """
    ratio = model.volumes(points) / model.volumes()
    culprit = "the registration field"
    if field_points is not None:
        field_ratio = _min_ratio(model, field_points)
        if field_ratio >= min_ratio:    # the field alone keeps every tet: the planarisation crushes them
            culprit = f"the cap planarisation (the field alone keeps every tet >= {field_ratio:.3f} of its volume)"
    bad = np.nonzero(ratio < min_ratio)[0]
    worst = int(np.argmin(ratio))
    where_of = {name: np.zeros(model.n_points, bool) for name in ("wall", *CAP_NAMES) if name in model.faces}
    for name, mask in where_of.items():
        mask[model.faces[name]] = True

    def place(tet: int) -> str:
        nodes = model.tets[tet]
        caps = [name for name in CAP_NAMES if name in where_of and where_of[name][nodes].any()]
        if caps:
            return f"{caps[0]} cap rim" if "wall" in where_of and where_of["wall"][nodes].any() else f"{caps[0]} cap"
        return "wall" if "wall" in where_of and where_of["wall"][nodes].any() else "interior"

    places: dict[str, int] = {}
    for tet in bad.tolist():
        places[place(tet)] = places.get(place(tet), 0) + 1
    centre = points[model.tets[worst]].mean(axis=0)
    counted = ", ".join(f"{n} {p}" for p, n in sorted(places.items(), key=lambda kv: -kv[1])) or "none"
    return (f"{culprit} collapses {len(bad)} tets below {min_ratio} of their volume ({counted}); "
            f"min Jacobian {ratio[worst]:.3f} at the {place(worst)}, "
            f"LPS ({centre[0]:.1f}, {centre[1]:.1f}, {centre[2]:.1f}) mm")


def repair(model: MeshModel, points: np.ndarray, params: PropagationParams,
           what: str = "frame") -> tuple[np.ndarray, dict]:
    """Relax the displacement around collapsed tets; StageError if some remain."""
    ref_vol = model.volumes()
    bad = collapsed_tets(model, points, params.min_volume_ratio, ref_vol)
    info = {"collapsed_tets_initial": int(len(bad)), "relaxed_interior_nodes": 0,
            "boundary_correction_mm": 0.0}
    if len(bad) == 0:
        info["min_volume_ratio"] = float((model.volumes(points) / ref_vol).min())
        return points, info
    adjacency = model.adjacency()
    boundary = model.boundary
    points, bad, n_relaxed = _relax(model, points, bad, ~boundary, adjacency, params, ref_vol)
    info["relaxed_interior_nodes"] = n_relaxed
    if len(bad) and params.boundary_relax:
        before = points.copy()
        free = np.ones(model.n_points, bool)
        points, bad, _ = _relax(model, points, bad, free, adjacency, params, ref_vol, reproject=True)
        correction = float(np.linalg.norm(points - before, axis=1)[boundary].max())
        info["boundary_correction_mm"] = correction
        if correction > params.max_boundary_correction_mm:
            raise StageError(
                f"{what}: repairing collapsed tets would move boundary nodes by {correction:.2f} mm "
                f"(limit registration.propagation.max_boundary_correction_mm = "
                f"{params.max_boundary_correction_mm}); the moved mesh folds")
    if len(bad):
        ratio = (model.volumes(points) / ref_vol).min()
        raise StageError(f"{what}: {len(bad)} tets stay collapsed or inverted after relaxation "
                         f"(min volume ratio {ratio:.3f} < {params.min_volume_ratio}); "
                         f"the moved mesh folds (try a larger registration.field_sigma_mm)")
    info["min_volume_ratio"] = float((model.volumes(points) / ref_vol).min())
    return points, info


def _relax(model, points, bad, movable, adjacency, params, ref_vol, reproject=False):
    """Jacobi smoothing of the displacement of movable nodes near bad tets, growing the region."""
    disp = points - model.points
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    region = np.zeros(model.n_points, bool)
    region[model.tets[bad].ravel()] = True
    for _ in range(params.relax_rings):
        region |= (adjacency @ region.astype(np.float32)) > 0
    touched = np.zeros(model.n_points, bool)
    for _ in range(params.relax_rounds):
        free = np.nonzero(region & movable)[0]
        if len(free):
            rows = adjacency[free]
            inv_deg = sp.diags(1.0 / degree[free])
            for _ in range(params.relax_sweeps):
                disp[free] = inv_deg @ (rows @ disp)
            touched[free] = True
        points = model.points + disp
        if reproject:
            points, _ = project_caps(model, points)
            disp = points - model.points
        bad = collapsed_tets(model, points, params.min_volume_ratio, ref_vol)
        if len(bad) == 0:
            break
        region[model.tets[bad].ravel()] = True
        region |= (adjacency @ region.astype(np.float32)) > 0
    return points, bad, int(touched.sum())
