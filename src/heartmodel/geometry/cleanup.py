"""Stage 3: clean a label map down to LV, LA and Ao on an isotropic grid.

Per structure: largest connected component (for LA and Ao: the component touching the LV most,
which is the largest one unless the field of view splits the vessel); shape-based resampling (the signed distance map on
the native grid, linearly interpolated onto the isotropic grid: smoother than resampling the
binary mask when slices are thick); closing then opening with a Euclidean ball given in mm
(exact distance-transform morphology, so anisotropic grids get a true physical ball); largest
component again. Where LA and Ao touch or nearly touch, both are eroded at the shared boundary so
that they stay separate after surface extraction. The isotropic grid keeps the input's
direction and physical extent.

Anatomy first and last: before anything, the label map must hold a plausible LV
(`heart_check`: else "no heart found: ..."); at the end the LV must meet the LA (mitral opening)
and the Ao (aortic opening). An Ao that ends short of the LV is bridged from the image's blood
pool when the image is given (`root_recovery`), and the cleanup runs again on the repaired map.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi

from ..errors import StageError
from ..labels import AO, LA, LV
from .heart_check import HeartCheckParams, blood_pool_contrast, check_heart, lv_right_of_rv_mm
from .masks import bounding_box, largest_component
from .root_recovery import RootRecoveryParams, describe, recover_aortic_root

STRUCTURES = {"LV": LV, "LA": LA, "Ao": AO}
_OUTSIDE = 1.0e4  # signed distance given to grid points outside a structure's region of interest


@dataclass
class CleanupParams:
    spacing_mm: float = 1.2              # isotropic output voxel size
    closing_diameter_mm: float = 5.0     # ball diameter of the hole-filling closing
    opening_diameter_mm: float = 5.0     # ball diameter of the extrusion-removing opening
    separation_mm: float = 2.4           # minimum LA-Ao gap left where they touched
    crevice_fill_diameter_mm: float = 4.0  # LV+LA and LV+Ao closings fill junction slits narrower than this
    heart: HeartCheckParams = field(default_factory=HeartCheckParams)          # plausible LV, else no heart
    root_recovery: RootRecoveryParams = field(default_factory=RootRecoveryParams)  # Ao short of the LV

    @classmethod
    def from_config(cls, cfg: dict | None) -> "CleanupParams":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"unknown cleanup keys: {sorted(unknown)}")
        nested = {"heart": HeartCheckParams.from_dict(cfg.pop("heart", None)),
                  "root_recovery": RootRecoveryParams.from_dict(cfg.pop("root_recovery", None))}
        return cls(**{k: float(v) for k, v in cfg.items()}, **nested)


def isotropic_grid(image: sitk.Image, spacing_mm: float) -> sitk.Image:
    """An empty image with `spacing_mm` voxels covering the same physical box, same direction."""
    size = np.asarray(image.GetSize(), dtype=float)
    spacing = np.asarray(image.GetSpacing(), dtype=float)
    direction = np.asarray(image.GetDirection(), dtype=float).reshape(3, 3)
    extent = size * spacing
    new_size = np.maximum(1, np.ceil(extent / spacing_mm - 1e-6)).astype(int)
    corner = np.asarray(image.GetOrigin()) - direction @ (0.5 * spacing)
    origin = corner + direction @ np.full(3, 0.5 * spacing_mm)
    grid = sitk.Image([int(s) for s in new_size], sitk.sitkUInt16)
    grid.SetSpacing([spacing_mm] * 3)
    grid.SetOrigin(origin.tolist())
    grid.SetDirection(direction.ravel().tolist())
    return grid


def dilate(mask: np.ndarray, sampling, radius_mm: float) -> np.ndarray:
    """Dilation by a Euclidean ball of `radius_mm` (sampling = voxel size per numpy axis)."""
    if radius_mm <= 0 or not mask.any():
        return mask.copy()
    return ndi.distance_transform_edt(~mask, sampling=sampling) <= radius_mm


def erode(mask: np.ndarray, sampling, radius_mm: float) -> np.ndarray:
    if radius_mm <= 0 or not mask.any():
        return mask.copy()
    return ndi.distance_transform_edt(mask, sampling=sampling) > radius_mm


def close_open(mask: np.ndarray, sampling, closing_radius_mm: float, opening_radius_mm: float) -> np.ndarray:
    """Closing then opening, padded so that nothing is clipped at the array border."""
    pad = int(np.ceil(max(closing_radius_mm, opening_radius_mm) / min(sampling))) + 2
    m = np.pad(mask, pad)
    m = erode(dilate(m, sampling, closing_radius_mm), sampling, closing_radius_mm)
    m = dilate(erode(m, sampling, opening_radius_mm), sampling, opening_radius_mm)
    return m[(slice(pad, -pad),) * m.ndim]


def _signed_distance_image(mask: np.ndarray, reference: sitk.Image, box: tuple[slice, ...]) -> sitk.Image:
    """Signed distance (mm, negative inside) of mask[box] as an image placed at box on reference's grid."""
    sub = mask[box]
    sampling = np.asarray(reference.GetSpacing())[::-1]
    sdf = ndi.distance_transform_edt(~sub, sampling=sampling) - ndi.distance_transform_edt(sub, sampling=sampling)
    image = sitk.GetImageFromArray(sdf.astype(np.float32))
    start = [int(box[2].start), int(box[1].start), int(box[0].start)]  # x, y, z index
    image.SetOrigin(reference.TransformIndexToPhysicalPoint(start))
    image.SetSpacing(reference.GetSpacing())
    image.SetDirection(reference.GetDirection())
    return image


def _structure_on_grid(mask: np.ndarray, native: sitk.Image, grid: sitk.Image) -> np.ndarray:
    """Signed distance of the structure sampled on the grid (large positive far outside)."""
    native_spacing = np.asarray(native.GetSpacing())[::-1]
    margin = np.ceil(3.0 * grid.GetSpacing()[0] / native_spacing).astype(int) + 2
    box = bounding_box(mask, margin)
    sdf = _signed_distance_image(mask, native, box)
    resampled = sitk.Resample(sdf, grid, sitk.Transform(), sitk.sitkLinear, _OUTSIDE, sitk.sitkFloat32)
    return sitk.GetArrayFromImage(resampled)


def _morphology_on_grid(mask: np.ndarray, spacing_mm: float, params: CleanupParams,
                        anchor: np.ndarray | None = None) -> np.ndarray:
    """Closing/opening + main component, computed in the structure's box only (fast)."""
    margin = int(np.ceil(params.closing_diameter_mm / spacing_mm)) + 2
    box = bounding_box(mask, margin)
    if box is None:
        return mask
    out = np.zeros_like(mask)
    sub = close_open(mask[box], (spacing_mm,) * 3, params.closing_diameter_mm / 2, params.opening_diameter_mm / 2)
    out[box] = largest_component(sub, None if anchor is None else anchor[box])
    return out


def separate_touching(a: np.ndarray, b: np.ndarray, spacing_mm: float, gap_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Erode a and b where they come closer than gap_mm, leaving at least gap_mm between them.

    Each loses the voxels within gap_mm of the other (a flat shared boundary opens into a slit
    about twice as wide): a narrower slit would leave sliver tets across it after meshing.
    """
    if gap_mm <= 0:
        return a, b
    union_box = bounding_box(a | b, int(np.ceil(gap_mm / spacing_mm)) + 1)
    if union_box is None:
        return a, b
    sa, sb = a[union_box], b[union_box]
    sampling = (spacing_mm,) * 3
    dist_to_a = ndi.distance_transform_edt(~sa, sampling=sampling) if sa.any() else np.full(sa.shape, np.inf)
    dist_to_b = ndi.distance_transform_edt(~sb, sampling=sampling) if sb.any() else np.full(sb.shape, np.inf)
    a, b = a.copy(), b.copy()
    a[union_box] = sa & (dist_to_b >= gap_mm)
    b[union_box] = sb & (dist_to_a >= gap_mm)
    return a, b


def fill_crevices(final: dict[str, np.ndarray], spacing_mm: float, diameter_mm: float,
                  separation_mm: float) -> dict[str, np.ndarray]:
    """Close the LV with each vessel (never LA with Ao) to fill narrow crevices at their junction.

    A slit narrower than about an edge length (e.g. under an overhanging aortic sinus) cannot be
    meshed without slivers; filling it changes the anatomy only inside the slit. Filled voxels
    join the nearer of the two structures, except within 2 x `separation_mm` of the third (where
    the LA/Ao separation opened slits at the LV): there they join the LV, which may touch either
    vessel, so the vessels stay apart. Left open, such a slit's two smoothed sides cross or nearly
    touch after remeshing: no tet mesh, or a sliver below `tetmesh.min_dihedral_deg`.
    """
    if diameter_mm <= 0:
        return final
    sampling = (spacing_mm,) * 3
    union = final["LV"] | final["LA"] | final["Ao"]
    out = {k: v.copy() for k, v in final.items()}
    # junction crevices lie next to the LV: work in the LV's box only (vessels can be long)
    lv_box = bounding_box(final["LV"], int(np.ceil((diameter_mm + separation_mm) / spacing_mm)) + 3)
    for other, third in (("LA", "Ao"), ("Ao", "LA")):
        pair = final["LV"] | final[other]
        box = bounding_box(pair, int(np.ceil(diameter_mm / spacing_mm)) + 2)
        box = tuple(slice(max(a.start, b.start), min(a.stop, b.stop)) for a, b in zip(box, lv_box))
        sub = pair[box]
        pad = int(np.ceil(diameter_mm / 2 / spacing_mm)) + 2
        closed = erode(dilate(np.pad(sub, pad), sampling, diameter_mm / 2), sampling, diameter_mm / 2)
        closed = closed[(slice(pad, -pad),) * 3]
        added = closed & ~union[box]
        if not added.any():
            continue
        # near the third structure (as near as separate_touching leaves a flat contact, 2 x gap)
        near_third = ndi.distance_transform_edt(~final[third][box], sampling=sampling) < 2 * separation_mm \
            if final[third][box].any() else np.zeros_like(added)
        to_lv = near_third | (ndi.distance_transform_edt(~final["LV"][box], sampling=sampling) <=
                              ndi.distance_transform_edt(~final[other][box], sampling=sampling))
        out["LV"][box] |= added & to_lv
        out[other][box] |= added & ~to_lv
        union[box] |= added
    return out


def touches(a: np.ndarray, b: np.ndarray) -> bool:
    """True when a voxel of a is a face neighbour of a voxel of b."""
    for axis in range(a.ndim):
        lo = [slice(None)] * a.ndim
        hi = [slice(None)] * a.ndim
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        lo, hi = tuple(lo), tuple(hi)
        if (a[lo] & b[hi]).any() or (b[lo] & a[hi]).any():
            return True
    return False


def _clean_structures(labels: np.ndarray, label_map: sitk.Image, grid: sitk.Image, params: CleanupParams,
                      log) -> dict[str, np.ndarray]:
    """Native label array -> LV / LA / Ao masks on the isotropic grid (components, morphology, separation)."""
    sdfs, masks = {}, {}
    lv_native = None
    for name, value in STRUCTURES.items():  # LV first: LA and Ao keep their part touching it
        native = labels == value
        if not native.any():
            raise StageError(f"the segmentation has no {name} (label {value})")
        native = largest_component(native, lv_native)
        if name == "LV":
            lv_native = native
        sdfs[name] = _structure_on_grid(native, label_map, grid)
        masks[name] = _morphology_on_grid(sdfs[name] < 0, params.spacing_mm, params,
                                          None if name == "LV" else masks["LV"])
        if not masks[name].any():
            raise StageError(f"the {name} vanished in cleanup (thinner than the "
                             f"{params.opening_diameter_mm} mm opening or smaller than a voxel)")
        log(f"{name}: {native.sum()} native voxels -> {masks[name].sum()} voxels of {params.spacing_mm} mm")
    # a voxel claimed by several structures goes to the one it lies deepest inside
    names = list(STRUCTURES)
    depth = np.stack([np.where(masks[n], sdfs[n], np.inf) for n in names])
    owner = np.argmin(depth, axis=0)
    inside = np.isfinite(depth.min(axis=0))
    final = {n: inside & (owner == i) for i, n in enumerate(names)}
    final["LA"], final["Ao"] = separate_touching(final["LA"], final["Ao"], params.spacing_mm, params.separation_mm)
    final = fill_crevices(final, params.spacing_mm, params.crevice_fill_diameter_mm, params.separation_mm)
    for name in names:
        final[name] = largest_component(final[name], None if name == "LV" else final["LV"])
        if not final[name].any():
            raise StageError(f"the {name} vanished in cleanup")
    return final


def _image_on_grid(image: sitk.Image, label_map: sitk.Image) -> np.ndarray:
    """The image's intensities on the label map's grid (resampled, linear, where the grids differ)."""
    same = (image.GetSize() == label_map.GetSize()
            and np.allclose(image.GetSpacing(), label_map.GetSpacing())
            and np.allclose(image.GetOrigin(), label_map.GetOrigin(), atol=1e-4)
            and np.allclose(image.GetDirection(), label_map.GetDirection(), atol=1e-6))
    if not same:
        image = sitk.Resample(image, label_map, sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkFloat32)
    return np.asarray(sitk.GetArrayFromImage(image), dtype=np.float32)


def _lv_on_the_right(label_map: sitk.Image, params: CleanupParams, record: dict) -> str | None:
    """A warning where the LV does not lie to the patient's left of the RV (records how far it does)."""
    right = lv_right_of_rv_mm(label_map)
    record["heart"]["lv_right_of_rv_mm"] = right
    limit = params.heart.max_lv_right_of_rv_mm
    if right is None or right <= limit:
        return None
    return (f"the LV lies {right:.0f} mm to the patient's right of the RV (cleanup.heart.max_lv_right_of_rv_mm "
            f"{limit:g}): are the image's left and right swapped in its header? (Or a dextrocardia.) The model lies "
            "in the image's space as given; the segmentation stage's log says whether it segmented the mirror "
            "(segmentation.pose_check)")


def _low_contrast(labels: np.ndarray, intensities: np.ndarray, params: CleanupParams, record: dict) -> str | None:
    """A warning where the LV blood pool hardly stands out from its wall (records the contrast)."""
    found = blood_pool_contrast(labels, intensities)
    record["heart"]["blood_contrast"] = None if found is None else found["contrast"]
    limit = params.heart.min_blood_contrast
    if found is None or abs(found["contrast"]) >= limit:
        return None
    return (f"the LV blood pool hardly stands out from its myocardium (median {found['lv_median']:.0f} against "
            f"{found['myocardium_median']:.0f}, {found['contrast']:.1f} x the myocardium's spread; "
            f"cleanup.heart.min_blood_contrast {limit:g}): a scan without blood-pool contrast (a non-contrast "
            "CT?), where the networks' LV is a guess")


def cleanup_with_record(label_map: sitk.Image, params: CleanupParams | None = None, log=None,
                        image: sitk.Image | None = None, warn=None) -> tuple[sitk.Image, dict]:
    """MM-WHS label map (any grid) -> (label map with LV 500 / LA 420 / Ao 820 on the isotropic grid,
    record of what was measured and done: `heart` measures, `root_recovery` or None, `warnings`).

    `image` (the frame the labels were drawn on, physical space) lets a lost aortic root be
    recovered from its blood pool; `warn` receives messages worth surfacing in QC (default `log`).
    """
    params = params or CleanupParams()
    log = log or (lambda message: None)
    warn = warn or log
    if label_map.GetDimension() != 3:
        raise StageError(f"the label map is {label_map.GetDimension()}D; 3D is needed")
    labels = sitk.GetArrayViewFromImage(label_map)
    sampling = np.asarray(label_map.GetSpacing(), dtype=float)[::-1]
    record: dict = {"heart": check_heart(labels, sampling, params.heart), "root_recovery": None, "warnings": []}

    def surface(message: str) -> None:            # to the caller and into the record
        warn(message)
        record["warnings"].append(message)

    if message := _lv_on_the_right(label_map, params, record):
        surface(message)
    intensities = None if image is None else _image_on_grid(image, label_map)
    if intensities is not None and (message := _low_contrast(labels, intensities, params, record)):
        surface(message)
    grid = isotropic_grid(label_map, params.spacing_mm)
    final = _clean_structures(labels, label_map, grid, params, log)
    if not touches(final["LV"], final["Ao"]):
        if image is None or not params.root_recovery.enabled:
            why = "no image given" if image is None else "cleanup.root_recovery.enabled is false"
            raise StageError(f"the Ao does not touch the LV after cleanup and its root was not looked for in the "
                             f"image ({why}): no aortic valve plane can be found")
        repaired, info = recover_aortic_root(labels, intensities, sampling, params.root_recovery)
        record["root_recovery"] = info
        surface(describe(info))
        final = _clean_structures(repaired, label_map, grid, params, log)
        if not touches(final["LV"], final["Ao"]):
            raise StageError(f"the Ao does not touch the LV after cleanup, even with its root recovered from the "
                             f"image ({info['voxels']} voxels across {info['gap_mm']:.1f} mm, lost again in the "
                             f"morphology): no aortic valve plane can be found")
    if not touches(final["LV"], final["LA"]):
        raise StageError("the LA does not touch the LV after cleanup: no mitral valve plane can be found")
    out = np.zeros(final["LV"].shape, dtype=np.uint16)
    for name, value in STRUCTURES.items():
        out[final[name]] = value
    cleaned = sitk.GetImageFromArray(out)
    cleaned.CopyInformation(grid)
    voxel_ml = params.spacing_mm ** 3 / 1000.0
    record["volumes_ml"] = {name: float(final[name].sum() * voxel_ml) for name in STRUCTURES}
    return cleaned, record


def cleanup_label_map(label_map: sitk.Image, params: CleanupParams | None = None, log=None,
                      image: sitk.Image | None = None) -> sitk.Image:
    """MM-WHS label map (any grid) -> label map with LV 500 / LA 420 / Ao 820 on the isotropic grid."""
    return cleanup_with_record(label_map, params, log, image)[0]


def structure_volume_ml(label_map: sitk.Image, value: int = LV) -> float:
    """Volume of one label in mL."""
    count = int((sitk.GetArrayViewFromImage(label_map) == value).sum())
    return count * float(np.prod(label_map.GetSpacing())) / 1000.0
