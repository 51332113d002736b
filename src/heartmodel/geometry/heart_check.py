"""Is there a heart in this label map? A plausible LV blood pool before any valve-plane logic.

A scan without a heart in view (an abdominal CT, a head scan) still gets labels from the
networks: a few scattered voxels, a sliver or a tube called LV. Such a case must fail as
"no heart found: <what is wrong>", not later with a message about valve planes. Checked on the
label map's own grid, every measure in physical mm (voxel spacing; distances do not depend on
the grid's direction):

- the LV blood pool (its largest face-connected component) holds a plausible volume;
- it is thick: the widest ball that fits inside it has a plausible diameter (no sheet or thread);
- it is compact: the ratio of its longest to its shortest principal axis (standard deviations
  of its voxel positions) is bounded (no long tube);
- where the label map has LV myocardium at all, enough of the LV's surface borders it;
- the LA or the Ao lies near it (a missing or far one alone fails later, with its own message).

Two measures warn rather than fail. Where the labels hold an RV, the LV lies to the patient's
left of it (`lv_right_of_rv_mm`, in LPS physical space): the other way round is a header whose
left and right are swapped or a dextrocardia (the segmentation stage has then segmented the
scan's mirror where its networks were surer of it: `segmentation.infer.flip_if_surer`).
Given the image, it also measures how far the LV blood pool stands out from its wall
(`blood_pool_contrast`): a scan without blood-pool contrast (a non-contrast CT) still gets a
plausible-looking LV from the networks, which cannot be told from the myocardium; that is a
warning, not a failure.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi
from scipy.spatial import cKDTree

from ..errors import StageError
from ..heart_pose import right_offset_mm
from ..labels import AO, LA, LV, LV_MYO, RV
from .masks import bounding_box, largest_component

_MAX_PCA_POINTS = 200_000  # principal axes from a regular subsample of at most this many voxels


@dataclass
class HeartCheckParams:
    min_lv_ml: float = 10.0              # smallest plausible LV blood pool (mL)
    max_lv_ml: float = 500.0             # largest plausible LV blood pool (mL)
    min_lv_diameter_mm: float = 10.0     # the widest ball inside the LV blood pool is at least this wide
    max_lv_elongation: float = 5.0       # longest / shortest principal axis of the LV blood pool
    min_myocardium_cover: float = 0.3    # fraction of the LV surface bordering myocardium (when labelled)
    max_vessel_distance_mm: float = 30.0  # the LA or the Ao lies within this of the LV blood pool
    min_blood_contrast: float = 1.0      # warn below this LV-to-myocardium contrast (blood_pool_contrast)
    max_lv_right_of_rv_mm: float = 10.0  # warn where the LV's centre lies more than this to the RV's right

    @classmethod
    def from_dict(cls, cfg: dict | None) -> "HeartCheckParams":
        cfg = dict(cfg or {})
        unknown = set(cfg) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown cleanup.heart keys: {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in cfg.items()})


def no_heart(reason: str) -> StageError:
    return StageError(f"no heart found: {reason}")


def _surface_points(mask: np.ndarray, sampling: np.ndarray) -> np.ndarray:
    """Physical offsets (mm, numpy axis order) of the voxels of `mask` with a face neighbour outside it."""
    surface = mask & ~ndi.binary_erosion(mask, border_value=0)
    return np.argwhere(surface) * sampling


def lv_elongation(lv: np.ndarray, sampling: np.ndarray) -> float:
    """Longest / shortest principal axis (standard deviation of the voxel positions, mm)."""
    points = np.argwhere(lv)
    if len(points) > _MAX_PCA_POINTS:
        points = points[:: int(np.ceil(len(points) / _MAX_PCA_POINTS))]
    if len(points) < 4:
        return float("inf")
    eig = np.linalg.eigvalsh(np.cov((points * sampling).T))
    return float(np.sqrt(eig[-1] / eig[0])) if eig[0] > 0 else float("inf")


def check_heart(labels: np.ndarray, sampling, params: HeartCheckParams | None = None) -> dict:
    """The measures of a plausible LV (mL, mm); StageError 'no heart found: ...' otherwise.

    `labels`: MM-WHS label array in numpy (z, y, x) order; `sampling`: voxel size per numpy axis (mm).
    """
    params = params or HeartCheckParams()
    sampling = np.asarray(sampling, dtype=float)
    lv_all = labels == LV
    if not lv_all.any():
        raise no_heart(f"the segmentation has no LV blood pool (label {LV})")
    box = bounding_box(lv_all, 1)
    lv = largest_component(lv_all[box])
    lv_ml = float(lv.sum() * np.prod(sampling) / 1000.0)
    measures = {"lv_ml": lv_ml}
    if not params.min_lv_ml <= lv_ml <= params.max_lv_ml:
        raise no_heart(f"the LV blood pool is {lv_ml:.3g} mL, outside the plausible "
                       f"{params.min_lv_ml:g}-{params.max_lv_ml:g} mL (cleanup.heart)")
    diameter = 2.0 * float(ndi.distance_transform_edt(np.pad(lv, 1), sampling=sampling).max())
    measures["lv_diameter_mm"] = diameter
    if diameter < params.min_lv_diameter_mm:
        raise no_heart(f"the LV blood pool is only {diameter:.1f} mm thick (a sheet or thread, not a "
                       f"ventricle; at least {params.min_lv_diameter_mm:g} mm expected)")
    elongation = lv_elongation(lv, sampling)
    measures["lv_elongation"] = elongation
    if elongation > params.max_lv_elongation:
        raise no_heart(f"the LV blood pool is {elongation:.1f} times longer than wide (a tube, not a "
                       f"ventricle; at most {params.max_lv_elongation:g} expected)")
    myo = labels == LV_MYO
    if myo.any():
        surface = lv & ~ndi.binary_erosion(lv, border_value=0)
        cover = float((surface & ndi.binary_dilation(myo[box])).sum() / max(1, surface.sum()))
        measures["myocardium_cover"] = cover
        if cover < params.min_myocardium_cover:
            raise no_heart(f"only {cover:.0%} of the LV blood pool's surface borders LV myocardium "
                           f"(at least {params.min_myocardium_cover:.0%} expected)")
    # the vessels: nearest surface voxels, searched in the LV's box grown by the distance allowed
    reach = params.max_vessel_distance_mm
    near_box = bounding_box(lv_all, np.ceil(reach / sampling) + 1)
    offset = np.array([s.start for s in near_box]) * sampling
    lv_full = np.zeros(labels[near_box].shape, bool)
    lv_full[tuple(slice(b.start - n.start, b.stop - n.start) for b, n in zip(box, near_box))] = lv
    tree = cKDTree(_surface_points(lv_full, sampling) + offset)
    near = {}
    for name, value in (("LA", LA), ("Ao", AO)):
        vessel = labels[near_box] == value
        if not vessel.any():
            near[name] = None
            continue
        d, _ = tree.query(_surface_points(vessel, sampling) + offset, distance_upper_bound=reach + 1e-6)
        near[name] = float(d.min()) if np.isfinite(d).any() else None
        measures[f"{name.lower()}_distance_mm"] = near[name]
    if all(v is None for v in near.values()):
        raise no_heart(f"neither an LA nor an Ao lies within {reach:g} mm of the LV blood pool")
    return measures


def blood_pool_contrast(labels: np.ndarray, intensities: np.ndarray) -> dict | None:
    """How far the LV blood pool stands out from its myocardium: the difference of their median intensities in
    robust standard deviations of the myocardium's (IQR / 1.349), each eroded by a voxel so that partial-volume
    voxels at their border count for neither. Negative for dark blood. None without both."""
    heart = (labels == LV) | (labels == LV_MYO)
    if not heart.any():
        return None
    box = bounding_box(heart, 1)
    lv = ndi.binary_erosion(labels[box] == LV)
    myo = ndi.binary_erosion(labels[box] == LV_MYO)
    if lv.sum() < 50 or myo.sum() < 50:
        return None
    blood, wall = intensities[box][lv], intensities[box][myo]
    q1, median, q3 = np.percentile(wall, [25, 50, 75])
    spread = max(float(q3 - q1) / 1.349, 1e-6 * max(1.0, abs(float(median))))
    blood_median = float(np.median(blood))
    return {"contrast": (blood_median - float(median)) / spread, "lv_median": blood_median,
            "myocardium_median": float(median), "myocardium_spread": spread}


def lv_right_of_rv_mm(label_map) -> float | None:
    """How far (mm) the LV blood pool's centre lies to the patient's right (LPS -x) of the RV's, negative in a
    normal heart; None without both. `label_map`: a SimpleITK MM-WHS label image (its direction counts)."""
    labels = sitk.GetArrayViewFromImage(label_map)
    return right_offset_mm(labels == LV, labels == RV, label_map)
