"""Stage 1: read a frame with its geometry, normalise intensities, resample to the network grid."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from .cohort import FrameSource
from .errors import InputError
from .imageio import read_frame, same_grid, validate_volume


@dataclass(frozen=True)
class PreprocessParams:
    network_size: int = 256
    network_spacing: str = "max_extent"      # or "mean_extent"
    outside_fov: str = "replicate"           # network grid beyond the scan: replicate (edge voxel) | constant (-1)
    ct_clip_hu: tuple[float, float] = (-750.0, 750.0)
    mr_percentiles: tuple[float, float] = (20.0, 99.0)
    mr_percentiles_over: str = "heart_cube"  # or "image": the segment stage's cube round the heart, or the scan
    max_voxels: int = 1_000_000_000
    spacing_range_mm: tuple[float, float] = (0.05, 20.0)
    thick_slice_warning_mm: float = 5.0      # warn when voxels are longer than this along an axis

    @classmethod
    def from_config(cls, section: dict) -> "PreprocessParams":
        known = {k: (tuple(v) if isinstance(v, list) else v) for k, v in section.items()
                 if k in cls.__dataclass_fields__}
        return cls(**known)


def load_frame(source: FrameSource, params: PreprocessParams = PreprocessParams()) -> sitk.Image:
    """The frame as a float32 3D image with origin, spacing and direction of the input."""
    image = read_frame(source.path, source.index)     # a DICOM series may hold every phase
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(f"{source}: image has {image.GetNumberOfComponentsPerPixel()} components per voxel; "
                         "a scalar (grey-value) image is needed")
    image = sitk.Cast(image, sitk.sitkFloat32)
    validate_volume(image, str(source), spacing_range_mm=params.spacing_range_mm, max_voxels=params.max_voxels)
    return image


def thick_slice_warning(image: sitk.Image, params: PreprocessParams = PreprocessParams()) -> str | None:
    """Why a scan with thick slices needs a second look, or None (the networks were measured on such scans)."""
    spacing = max(image.GetSpacing())
    if spacing <= params.thick_slice_warning_mm:
        return None
    return (f"voxels {spacing:.1f} mm long along one axis (thick slices, > preprocess.thick_slice_warning_mm "
            f"{params.thick_slice_warning_mm:g} mm): on such scans the networks were measured 0.02-0.04 Dice lower "
            "(cine-like MR with 6-10 mm slices; resources/models/README.md, 'Results: thick slices'); check the "
            "segmentation overlay")


def check_same_grid(image: sitk.Image, reference: sitk.Image, what: str) -> None:
    """All frames of one case must share one grid (a mixed-up series would silently misalign)."""
    if not same_grid(image, reference, tol=1e-3):
        raise InputError(f"{what}: grid (size {image.GetSize()}, spacing "
                         f"{tuple(round(s, 3) for s in image.GetSpacing())}) differs from frame 00 "
                         f"(size {reference.GetSize()}, spacing {tuple(round(s, 3) for s in reference.GetSpacing())})")


def normalise_intensity(array: np.ndarray, modality: str, ct_clip=(-750.0, 750.0),
                        mr_percentiles=(20.0, 99.0), mr_region: np.ndarray | None = None) -> np.ndarray:
    """Map intensities to [-1, 1]: CT clip to a HU window and divide by its larger magnitude;
    MR clip to the given percentiles (of the voxels in `mr_region`, a mask, if given) and
    rescale linearly."""
    array = np.asarray(array, dtype=np.float32)
    if modality == "CT":
        lo, hi = ct_clip
        return (np.clip(array, lo, hi) / max(abs(lo), abs(hi))).astype(np.float32)
    if modality == "MR":
        lo, hi = np.percentile(array if mr_region is None else array[mr_region], mr_percentiles)
        if hi <= lo:
            raise InputError(f"MR intensities are constant between the {mr_percentiles} percentiles")
        return (2.0 * (np.clip(array, lo, hi) - lo) / (hi - lo) - 1.0).astype(np.float32)
    raise InputError(f"unknown modality '{modality}'")


def network_grid(image: sitk.Image, size: int = 256, spacing_mode: str = "max_extent") -> sitk.Image:
    """An empty isotropic size³ grid with the image's direction, centred on the image.

    Spacing = the largest (or mean) physical extent / size, so the whole field of view fits.
    """
    extent = np.asarray(image.GetSize(), float) * np.asarray(image.GetSpacing(), float)
    if spacing_mode == "max_extent":
        spacing = float(extent.max()) / size
    elif spacing_mode == "mean_extent":
        spacing = float(extent.mean()) / size
    else:
        raise ValueError(f"network_spacing must be max_extent or mean_extent, not {spacing_mode!r}")
    direction = np.asarray(image.GetDirection(), float).reshape(3, 3)
    centre_index = (np.asarray(image.GetSize(), float) - 1.0) / 2.0
    centre = np.asarray(image.TransformContinuousIndexToPhysicalPoint(centre_index.tolist()))
    origin = centre - direction @ np.full(3, spacing * (size - 1) / 2.0)
    grid = sitk.Image([size] * 3, sitk.sitkFloat32)
    grid.SetSpacing([spacing] * 3)
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin(origin.tolist())
    return grid


def to_network_grid(image: sitk.Image, size: int = 256, spacing_mode: str = "max_extent",
                    interpolator=sitk.sitkLinear, default_value: float = -1.0,
                    replicate_edges: bool = False) -> sitk.Image:
    """`image` on the network grid; beyond its field of view `default_value`, or with
    `replicate_edges` the nearest voxel of the scan."""
    grid = network_grid(image, size, spacing_mode)
    return sitk.Resample(image, grid, sitk.Transform(), interpolator, default_value, image.GetPixelID(),
                         replicate_edges)


def network_input(frame: sitk.Image, modality: str, params: PreprocessParams = PreprocessParams(),
                  heart_cube: sitk.Image | None = None) -> sitk.Image:
    """The normalised frame on the isotropic network grid.

    `heart_cube` (a grid; MR only): the percentiles are those of the frame's voxels inside it.

    Beyond the field of view (`outside_fov`): `replicate` repeats the scan's edge voxels, so a
    vessel that leaves the scan still looks like one up to the border (a -1 band there made the
    networks call the last few millimetres of an aorta background: randomised-phantom aorta
    Dice 0.75-0.89 -> 0.91-0.95); `constant` fills with -1. Labels beyond the scan are dropped
    when they go back onto the frame's grid either way.
    """
    if params.outside_fov not in ("replicate", "constant"):
        raise InputError(f"preprocess.outside_fov must be 'replicate' or 'constant', not {params.outside_fov!r}")
    region = None if heart_cube is None or modality != "MR" else _voxels_inside(frame, heart_cube)
    normalised = sitk.GetImageFromArray(normalise_intensity(
        sitk.GetArrayViewFromImage(frame), modality, params.ct_clip_hu, params.mr_percentiles, region))
    normalised.CopyInformation(frame)
    return to_network_grid(normalised, params.network_size, params.network_spacing,
                           replicate_edges=params.outside_fov == "replicate")


def heart_cube_normaliser(frame: sitk.Image | str | Path, modality: str,
                          params: PreprocessParams) -> Callable[[sitk.Image], sitk.Image] | None:
    """For the segment stage: given the cube round the heart found by its first pass, the frame's
    network input normalised by the MR percentiles inside that cube (`mr_percentiles_over:
    heart_cube`); None where the image-wide normalisation stands (CT, or `image`).

    Why: in a wide MR field of view the blood is a few per cent of the voxels or less, and the
    99th percentile of the whole image can fall below the blood, clipping it with the fat.
    `frame` may be a path: it is read only if a cube is asked for."""
    if params.mr_percentiles_over not in ("image", "heart_cube"):
        raise InputError(f"preprocess.mr_percentiles_over must be 'image' or 'heart_cube', "
                         f"not {params.mr_percentiles_over!r}")
    if modality != "MR" or params.mr_percentiles_over == "image":
        return None

    def normalise(cube: sitk.Image) -> sitk.Image:
        image = frame if isinstance(frame, sitk.Image) else sitk.ReadImage(str(frame), sitk.sitkFloat32)
        return network_input(image, modality, params, heart_cube=cube)
    return normalise


def _voxels_inside(frame: sitk.Image, cube: sitk.Image, min_voxels: int = 1000) -> np.ndarray | None:
    """Mask [z, y, x] of the frame's voxels inside `cube` (None if fewer than `min_voxels`)."""
    ones = sitk.Image(cube.GetSize(), sitk.sitkUInt8) + 1
    ones.CopyInformation(cube)
    inside = sitk.GetArrayFromImage(sitk.Resample(ones, frame, sitk.Transform(), sitk.sitkNearestNeighbor, 0)) > 0
    return inside if inside.sum() >= min_voxels else None


def to_frame_grid(volume: sitk.Image, frame: sitk.Image, interpolator=sitk.sitkNearestNeighbor) -> sitk.Image:
    """Map a network-grid result (labels or probabilities) back onto the frame's own grid."""
    return sitk.Resample(volume, frame, sitk.Transform(), interpolator, 0, volume.GetPixelID())
