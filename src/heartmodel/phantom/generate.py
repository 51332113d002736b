"""Generate a phantom case (images, label maps, ground truth) and write it to disk."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from .. import labels as L
from ..atomic import write_json
from ..imageio import write_image
from . import anatomy as A
from .anatomy import Anatomy, build_anatomy
from .dicom import write_dicom_series
from .imaging import (bias_field, fov_center, grid_direction, intensity_table, make_reference, render, shift_to_cut,
                      supersample_offsets, voxel_points)
from .motion import LVDeformation, volume_curve
from .params import PhantomParams

CODE_TO_LABEL = np.zeros(max(A.TISSUE_NAMES) + 1, np.uint16)
CODE_TO_LABEL[: len(L.CLASS_TO_LABEL)] = L.CLASS_TO_LABEL
for _code, _inside in A.LABEL_OF_CODE.items():
    CODE_TO_LABEL[_code] = L.CLASS_TO_LABEL[_inside]
LABEL_NAMES = {v: k for k, v in L.MMWHS_LABELS.items()}


@dataclass
class PhantomCase:
    params: PhantomParams
    seed: int
    images: list[sitk.Image]
    labels: list[sitk.Image]
    lv_volume_ml: list[float]
    truth: dict
    anatomy: Anatomy
    deformations: list[LVDeformation] = field(repr=False, default_factory=list)

    def displacement(self, points_mm, frame: int) -> np.ndarray:
        """True motion (n, 3) of reference (ED, frame `truth['ed_frame']`) points to `frame`."""
        points = np.atleast_2d(np.asarray(points_mm, float))
        return self.deformations[frame].forward(points) - points

    def position(self, points_mm, frame: int) -> np.ndarray:
        points = np.atleast_2d(np.asarray(points_mm, float))
        return self.deformations[frame].forward(points)


def generate_phantom(params: PhantomParams | None = None, seed: int = 0) -> PhantomCase:
    """Images, MM-WHS label maps and ground truth of one beating phantom, reproducible from `seed`."""
    params = params or PhantomParams()
    # spacings a NIfTI header (float32) holds exactly, so volumes read back from files agree
    params = replace(params, spacing_mm=tuple(float(np.float32(s)) for s in params.spacing_mm))
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    anat = build_anatomy(params, rng)
    lv = anat.lv

    targets = volume_curve(params.edv_ml, params.ef, params.n_frames)
    esv = params.edv_ml * (1.0 - params.ef)
    stroke = max(params.edv_ml - esv, 1e-9)
    deformations = [LVDeformation.for_volume(lv, v, params.edv_ml,
                                             params.base_descent_mm * params.scale * (params.edv_ml - v) / stroke)
                    for v in targets]

    center = fov_center(anat.focus_points(), grid_direction(params.rotation_deg))
    center = center + np.asarray(params.fov_shift_mm, float)
    ref = make_reference(params, center)
    aorta = anat.shapes["ao"]
    if params.fov_truncate_aorta:
        ref = shift_to_cut(ref, aorta.point_at(3.0 + params.truncate_aorta_at_mm * params.scale))
    centres = voxel_points(ref)
    offsets = supersample_offsets(params.supersample)
    table = intensity_table(params)
    bias = bias_field(ref, params.mr_bias, rng) if params.contrast.upper() == "MR" else None
    shape = ref.GetSize()[::-1]
    voxel_ml = float(np.prod(ref.GetSpacing())) / 1000.0

    images, label_maps, volumes = [], [], []
    static_codes = anat.classify(centres)       # outside the moving region every frame is the same
    for k, deform in enumerate(deformations):
        codes = static_codes.copy()
        moving = np.flatnonzero(deform.moving(centres))
        codes[moving] = anat.classify(deform.inverse(centres[moving]))
        codes = drop_islands(codes.reshape(shape), params.max_island_voxels).ravel()
        label_array = CODE_TO_LABEL[codes].reshape(shape).astype(np.uint16)
        if len(offsets) == 1:
            intensity = table[codes]
        else:
            intensity = np.zeros(len(centres))
            for off in offsets:
                intensity += table[anat.classify(deform.inverse(voxel_points(ref, off)))]
            intensity /= len(offsets)
        images.append(render(intensity.reshape(shape), ref, params, rng, bias))
        label_image = sitk.GetImageFromArray(label_array)
        label_image.CopyInformation(ref)
        label_maps.append(label_image)
        volumes.append({name: float(np.count_nonzero(label_array == value)) * voxel_ml
                        for name, value in L.MMWHS_LABELS.items()})

    lv_ml = [v["LV"] for v in volumes]
    ed = int(np.argmax(lv_ml))
    es = int(np.argmin(lv_ml))
    truth = {
        "seed": int(seed),
        "params": params.to_dict(),
        "n_frames": params.n_frames,
        "voxel_volume_ml": voxel_ml,
        "lv_volume_ml": lv_ml,
        "lv_volume_continuous_ml": [float(v) for v in targets],
        "label_volumes_ml": volumes,
        "ed_frame": ed,
        "es_frame": es,
        "edv_ml": lv_ml[ed],
        # one frame holds no cycle: no end-systolic volume, no ejection fraction
        "esv_ml": lv_ml[es] if len(lv_ml) > 1 else None,
        "ef": (lv_ml[ed] - lv_ml[es]) / lv_ml[ed] if len(lv_ml) > 1 else None,
        "edv_continuous_ml": float(targets.max()),
        "ef_continuous": float((targets.max() - targets.min()) / targets.max()) if len(lv_ml) > 1 else None,
        "frames": [_frame_truth(anat, d) for d in deformations],
        "lv_long_axis_ed_mm": lv.length,
        "lv_radius_ed_mm": lv.radius,
        "aorta_truncated": bool(params.fov_truncate_aorta),
        "grid": {"size": list(ref.GetSize()), "spacing": list(ref.GetSpacing()),
                 "origin": list(ref.GetOrigin()), "direction": list(ref.GetDirection())},
        "generation_s": time.perf_counter() - started,
    }
    return PhantomCase(params, seed, images, label_maps, lv_ml, truth, anat, deformations)


def drop_islands(codes: np.ndarray, max_voxels: int) -> np.ndarray:
    """Merge the tiny pieces of a heart label that sampling cut off from the rest (a few voxels
    where two shapes graze each other at a shallow angle) into their most common neighbour, so
    that each label is one face-connected component; larger pieces (e.g. an aorta cut in two by
    the field of view) are kept."""
    if max_voxels <= 0:
        return codes
    codes = codes.copy()
    for code in A.HEART_CODES:
        mask = codes == code
        if not mask.any():
            continue
        box = tuple(slice(max(s.start - 1, 0), s.stop + 1) for s in ndimage.find_objects(mask.astype(np.uint8))[0])
        components, n = ndimage.label(mask[box])
        if n < 2:
            continue
        sizes = np.bincount(components.ravel())[1:]
        sub = codes[box]                     # a view: writes go to `codes`
        for piece in np.flatnonzero(sizes <= max_voxels) + 1:
            if piece == np.argmax(sizes) + 1:
                continue
            island = components == piece
            ring = ndimage.binary_dilation(island) & ~island
            sub[island] = np.bincount(sub[ring]).argmax()
    return codes


def _frame_truth(anat: Anatomy, deform: LVDeformation) -> dict:
    """Landmarks of one frame: apex, base centre, valve centres and normals (towards LA / Ao)."""
    lm = anat.landmarks
    axis = anat.lv.frame[:, 2]
    pts = deform.forward(np.array([lm["apex"], lm["base_center"], lm["mitral_center"], lm["aortic_center"]]))
    return {
        "apex_mm": pts[0].tolist(),
        "base_center_mm": pts[1].tolist(),
        "base_descent_mm": float(deform.descent),
        "lv_long_axis_mm": float(deform.lam * anat.lv.length),
        "mitral_center_mm": pts[2].tolist(),
        "mitral_normal": axis.tolist(),
        "mitral_diameter_mm": float(2 * lm["mitral_radius"] * deform.sigma),
        "aortic_center_mm": pts[3].tolist(),
        "aortic_normal": (axis if anat.outflow_valve is None else anat.outflow_valve[1]).tolist(),
        "aortic_diameter_mm": float(2 * lm["aortic_radius"] * deform.sigma),
    }


def write_phantom_case(case: PhantomCase, image_dir: str | os.PathLike, truth_dir: str | os.PathLike | None,
                       layout: str = "frames", frame_pattern: str = "phase{:02d}",
                       label_in_case: bool = False) -> list[Path]:
    """Write the images and the ground truth. Layouts: 'frames' (one file per frame,
    `frame_pattern`.nii.gz), '4d' (image.nii.gz, 4th axis time), 'single' (image.nii.gz, frame 0),
    'dicom' (frame 0 as a DICOM series slice0000.dcm ..., int16, modality tag from the contrast).

    `truth_dir` gets labels/frameNN.nii.gz and truth.json. With `label_in_case` the label maps are
    also written beside the images (label-map import): one `frame_pattern`_label.nii.gz per frame
    for 'frames', else the frame-0 map as image_label.nii.gz.
    """
    image_dir = Path(image_dir)
    written = []
    if layout == "frames":
        for k, image in enumerate(case.images):
            path = image_dir / f"{frame_pattern.format(k)}.nii.gz"
            write_image(image, path)
            written.append(path)
    elif layout == "4d":
        path = image_dir / "image.nii.gz"
        write_image(sitk.JoinSeries(case.images), path)
        written.append(path)
    elif layout == "single":
        path = image_dir / "image.nii.gz"
        write_image(case.images[0], path)
        written.append(path)
    elif layout == "dicom":
        written += write_dicom_series(case.images[0], image_dir, case.params.contrast.upper(),
                                      key=f"{case.seed}/{image_dir.name}")
    else:
        raise ValueError(f"layout must be 'frames', '4d', 'single' or 'dicom', not {layout!r}")
    if label_in_case and layout == "frames":
        for k, label in enumerate(case.labels):
            path = image_dir / f"{frame_pattern.format(k)}_label.nii.gz"
            write_image(label, path)
            written.append(path)
    elif label_in_case:
        path = image_dir / "image_label.nii.gz"
        write_image(case.labels[0], path)
        written.append(path)
    if truth_dir is not None:
        truth_dir = Path(truth_dir)
        n = len(case.labels) if layout in ("frames", "4d") else 1
        for k in range(n):
            write_image(case.labels[k], truth_dir / "labels" / f"frame{k:02d}.nii.gz")
        truth = dict(case.truth, layout=layout, files=[p.name for p in written][:100])
        write_json(truth_dir / "truth.json", truth)
    return written
