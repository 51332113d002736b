"""Recover an aortic root that the segmentation lost, from the image's blood pool.

On contrast CT/MR the networks sometimes label the aortic root just above the valve as LA or
background: the Ao then ends short of the LV and no aortic valve plane can be found. When the
image shows blood pool between the two, the voxels of that path are relabelled Ao; when it does
not, the StageError says what is missing. Called only when the Ao does not touch the LV after
cleanup, on the label map's own grid, every measure in physical mm.

What counts as blood pool: the LV label's own intensities say (median m, robust spread
s = 1.4826 x MAD, of its voxels more than `blood_depth_mm` inside it: the label's rim mixes in
wall by partial volume, or where the networks over-call the LV): a voxel is blood-like when
brighter than both m - `blood_sigmas` x s and the midpoint between m and the median of the
tissue around the LV (a shell `wall_mm` thick outside it, labelled background or myocardium).
An image whose tissue median is not below m - `blood_sigmas` x s does not tell blood from wall:
nothing is recovered.

The path: blood-like voxels labelled background, LV myocardium or LA (never RA, RV or PA, other
blood pools), within `max_gap_mm` + `path_tolerance_mm` of both the LV and the Ao. Shortest
path lengths through them (26-neighbour steps of their physical length) from the Ao and from
the LV give, for every voxel, the length of the shortest Ao -> voxel -> LV path; the shortest of
all, L, must be at most `max_gap_mm` (plus one voxel step). The bridge is every voxel whose path
is at most L + `path_tolerance_mm`: the whole lumen straight across the gap, but not a detour
through the LA's interior. Two anatomical guards keep it a root: paths stay inside the Ao's end
continued towards the LV (`root_cylinder`), and the bridge's mean cross-section (volume / path
length) is at least `min_width_fraction` of the Ao's (pi r^2, r the Ao's inscribed radius), so a
seam of LA blood along the Ao's side is no root.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from itertools import product

import numpy as np
from scipy import ndimage as ndi
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..errors import StageError
from ..labels import AO, LABEL_NAMES, LV, LV_MYO, PA, RA, RV
from .masks import bounding_box, largest_component

BLOCKED = (RA, RV, PA)  # other blood pools: a root path never runs through them
_MAD_TO_SIGMA = 1.4826


@dataclass
class RootRecoveryParams:
    enabled: bool = True
    max_gap_mm: float = 25.0         # longest blood-pool path from the Ao's end to the LV that is bridged
    path_tolerance_mm: float = 5.0   # voxels on paths at most this much longer than the shortest join the bridge
    blood_sigmas: float = 3.0        # blood-like: brighter than the LV median - this x its robust spread
    wall_mm: float = 4.0             # shell outside the LV whose median intensity stands for tissue
    blood_depth_mm: float = 2.0      # the LV's intensities from its voxels this deep inside its label
    min_width_fraction: float = 0.4  # the bridge's mean cross-section is at least this fraction of the Ao's

    @classmethod
    def from_dict(cls, cfg: dict | None) -> "RootRecoveryParams":
        cfg = dict(cfg or {})
        unknown = set(cfg) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown cleanup.root_recovery keys: {sorted(unknown)}")
        return cls(**{k: (bool(v) if k == "enabled" else float(v)) for k, v in cfg.items()})


def path_lengths(nodes: np.ndarray, seeds: np.ndarray, open_: np.ndarray, sampling) -> np.ndarray:
    """Shortest path length (mm) from any seed voxel to every voxel of `nodes`, stepping between
    26-neighbours of which at least one is `open_` (inf where unreachable)."""
    ids = -np.ones(nodes.shape, dtype=np.int64)
    ids[nodes] = np.arange(int(nodes.sum()))
    rows, cols, weights = [], [], []
    shape = np.asarray(nodes.shape)
    for step in product((-1, 0, 1), repeat=3):
        if step <= (0, 0, 0):  # each undirected pair once (13 half-neighbourhood steps)
            continue
        step = np.asarray(step)
        a = tuple(slice(max(0, -s), n - max(0, s)) for s, n in zip(step, shape))
        b = tuple(slice(max(0, s), n - max(0, -s)) for s, n in zip(step, shape))
        pair = nodes[a] & nodes[b] & (open_[a] | open_[b])
        rows.append(ids[a][pair])
        cols.append(ids[b][pair])
        weights.append(np.full(int(pair.sum()), float(np.linalg.norm(step * sampling))))
    n = int(nodes.sum())
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    out = np.full(nodes.shape, np.inf)
    sources = ids[seeds & nodes]
    if len(sources):
        out[nodes] = dijkstra(graph, directed=False, indices=sources, min_only=True)
    return out


def root_cylinder(ao: np.ndarray, lv: np.ndarray, dist_lv: np.ndarray, gap: float, sampling: np.ndarray,
                  tolerance: float) -> np.ndarray:
    """Where a lost root can lie: the Ao continued towards the LV, as wide as the Ao's end.

    The end is the Ao's part within `gap` + `tolerance` of the LV; the cylinder runs from its
    centroid to the LV voxel nearest that centroid (`tolerance` longer at both ends), its radius the
    farthest end voxel from that axis plus a voxel. This keeps the path out of a neighbouring LA
    that touches both the Ao's side and the LV (the mitral opening).
    """
    end = np.argwhere(ao & (dist_lv <= gap + tolerance)) * sampling
    centre = end.mean(axis=0)
    lv_points = np.argwhere(lv) * sampling
    target = lv_points[np.argmin(((lv_points - centre) ** 2).sum(axis=1))]
    length = float(np.linalg.norm(target - centre))
    axis = (target - centre) / length if length > 0 else np.array([1.0, 0.0, 0.0])
    radius = float(np.linalg.norm(np.cross(end - centre, axis), axis=-1).max()) + float(sampling.max())
    # per numpy axis offsets from the centre, broadcast: no (z, y, x, 3) array
    rel = [(np.arange(n) * s - c).reshape([-1 if k == i else 1 for k in range(3)])
           for i, (n, s, c) in enumerate(zip(lv.shape, sampling, centre))]
    along = rel[0] * axis[0] + rel[1] * axis[1] + rel[2] * axis[2]
    radial2 = rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2 - along ** 2
    return (along >= -tolerance) & (along <= length + tolerance) & (radial2 <= radius ** 2)


def lv_interior_values(lv: np.ndarray, image: np.ndarray, sampling: np.ndarray, depth_mm: float,
                       min_voxels: int = 200) -> np.ndarray:
    """The image inside the LV label, more than `depth_mm` from its boundary; all of the LV where
    fewer than `min_voxels` lie that deep (a small or thin LV)."""
    inside = ndi.distance_transform_edt(lv, sampling=sampling) > depth_mm
    return image[inside if inside.sum() >= min_voxels else lv].astype(float)


def recover_aortic_root(labels: np.ndarray, image: np.ndarray, sampling,
                        params: RootRecoveryParams | None = None) -> tuple[np.ndarray, dict]:
    """`labels` with the blood-pool path from the Ao to the LV relabelled Ao, and what was done.

    `labels`, `image`: arrays on the same grid, numpy (z, y, x) order; `sampling`: voxel size per
    numpy axis (mm). StageError naming the missing connection when there is no such path.
    """
    params = params or RootRecoveryParams()
    sampling = np.asarray(sampling, dtype=float)
    lead = "the Ao does not reach the LV"
    lv_all, ao_all = labels == LV, labels == AO
    if not lv_all.any() or not ao_all.any():
        raise StageError(f"{lead}: the segmentation has no {'LV' if not lv_all.any() else 'Ao'}")
    reach = params.max_gap_mm + params.path_tolerance_mm
    margin = np.ceil(max(reach, params.wall_mm) / sampling).astype(int) + 1
    # work in a box: the Ao near the LV, grown by the reach, inside the LV's box grown by it
    lv_box = bounding_box(lv_all, margin)
    ao_near = np.zeros(labels.shape, bool)
    ao_near[lv_box] = ao_all[lv_box]
    ao_box = bounding_box(ao_near, margin)
    if ao_box is None:
        raise StageError(f"{lead}: the Ao ends more than {reach:g} mm from the LV (cleanup.root_recovery."
                         f"max_gap_mm {params.max_gap_mm:g}): no aortic valve plane can be found")
    box = tuple(slice(max(a.start, b.start), min(a.stop, b.stop)) for a, b in zip(lv_box, ao_box))
    lab, img = labels[box], np.asarray(image[box], dtype=float)
    # the LV's main component, labelled in its own box only (the whole image can be large)
    lv = largest_component(lv_all[lv_box])[tuple(slice(b.start - a.start, b.stop - a.start) for a, b in zip(lv_box, box))]
    ao = ao_all[box]
    if not lv.any():
        raise StageError(f"{lead}: the Ao ends more than {reach:g} mm from the LV's main part: no aortic valve "
                         f"plane can be found")
    dist_lv = ndi.distance_transform_edt(~lv, sampling=sampling)
    dist_ao = ndi.distance_transform_edt(~ao, sampling=sampling)
    gap = float(dist_lv[ao].min())  # between the nearest Ao and LV voxel centres
    if gap > reach:
        raise StageError(f"{lead}: the Ao ends {gap:.1f} mm from it, farther than a root can be recovered "
                         f"(cleanup.root_recovery.max_gap_mm {params.max_gap_mm:g}): no aortic valve plane can be "
                         f"found")
    # what blood looks like here: the LV blood pool's inside (its rim mixes in wall: partial volume, an
    # over-called label), and the tissue around it
    blood = lv_interior_values(lv_all[lv_box], np.asarray(image[lv_box]), sampling, params.blood_depth_mm)
    median = float(np.median(blood))
    sigma = _MAD_TO_SIGMA * float(np.median(np.abs(blood - median)))
    shell = (dist_lv > 0) & (dist_lv <= params.wall_mm) & np.isin(lab, (0, LV_MYO))
    wall = float(np.median(img[shell])) if shell.any() else float("nan")
    low = median - params.blood_sigmas * sigma
    info = {"gap_mm": gap, "blood_median": median, "blood_sigma": sigma, "wall_median": wall}
    if not np.isfinite(wall) or wall >= low:
        raise StageError(f"{lead} (it ends {gap:.1f} mm from it) and the image does not tell blood from tissue "
                         f"around the LV (LV blood pool median {median:.4g}, spread {sigma:.3g}; tissue median "
                         f"{wall:.4g}): no blood-pool path to recover the aortic root along, no aortic valve plane "
                         f"can be found")
    threshold = max(low, 0.5 * (median + wall))
    info["threshold"] = threshold
    corridor = (dist_lv <= reach) & (dist_ao <= reach) & root_cylinder(ao, lv, dist_lv, gap, sampling,
                                                                        params.path_tolerance_mm)
    bright = img >= threshold
    open_ = corridor & ~lv & ~ao & bright & ~np.isin(lab, BLOCKED)
    # paths start in the Ao's and end in the LV's blood pool: a wall labelled Ao (or LV) is no way out
    seeds_ao, seeds_lv = ao & bright & corridor, lv & bright & corridor
    nodes = open_ | seeds_ao | seeds_lv
    from_ao = path_lengths(nodes, seeds_ao, open_, sampling)
    from_lv = path_lengths(nodes, seeds_lv, open_, sampling)
    total = np.where(open_, from_ao + from_lv, np.inf)
    shortest = float(total.min()) if open_.any() else float("inf")
    if not np.isfinite(shortest):
        raise StageError(f"{lead} (it ends {gap:.1f} mm from it) and the image shows no blood-pool path "
                         f"between them (no connected voxels as bright as the LV blood pool, >= {threshold:.4g}, "
                         f"across the gap): no aortic root to recover, no aortic valve plane can be found")
    if shortest > params.max_gap_mm + float(sampling.max()):
        raise StageError(f"{lead}: the shortest blood-pool path from the Ao to the LV is {shortest:.1f} mm "
                         f"(cleanup.root_recovery.max_gap_mm {params.max_gap_mm:g}): no aortic root to recover, "
                         f"no aortic valve plane can be found")
    bridge = total <= shortest + params.path_tolerance_mm
    n = int(bridge.sum())
    # as wide as the Ao (a lumen), not a seam along a neighbouring LA that meets both
    ao_area = np.pi * float(ndi.distance_transform_edt(np.pad(ao, 1), sampling=sampling).max()) ** 2
    area = n * float(np.prod(sampling)) / max(shortest - float(sampling.min()), float(sampling.min()))
    info.update({"path_mm": shortest, "voxels": n, "width_fraction": area / ao_area})
    if area < params.min_width_fraction * ao_area:
        raise StageError(f"{lead} (it ends {gap:.1f} mm from it) and the only blood-pool path between them in the "
                         f"image is a {area:.0f} mm2 seam, {area / ao_area:.0%} of the Ao's cross-section (at least "
                         f"{params.min_width_fraction:.0%} for a root; e.g. along an LA that meets both): no aortic "
                         f"root to recover, no aortic valve plane can be found")
    previous = lab[bridge]
    out = labels.copy()
    out[box][bridge] = AO
    info.update({"volume_ml": n * float(np.prod(sampling)) / 1000.0,
                 "relabelled": {LABEL_NAMES.get(int(v), "background" if v == 0 else str(int(v))): int(c)
                                for v, c in zip(*np.unique(previous, return_counts=True))}})
    return out, info


def describe(info: dict) -> str:
    """One line for the log and the report."""
    was = ", ".join(f"{c} {name}" for name, c in info["relabelled"].items())
    return (f"aortic root recovered from the image: the Ao ended {info['gap_mm']:.1f} mm from the LV; "
            f"{info['voxels']} voxels ({info['volume_ml']:.2f} mL) of LV-blood-pool-like intensity "
            f"(>= {info['threshold']:.4g}) on a {info['path_mm']:.1f} mm path between them, labelled {was}, "
            f"are now Ao")
