"""CT- or MR-like 3D images rendered from a real whole-heart label map (evaluation scans).

The heart comes from the label map (MM-WHS values); what the map does not label is made up
around it as a simple thorax: epicardial fat in a shell around the heart, soft tissue, lungs
left and right of the mediastinum, a spine behind it. Each draw randomises the intensities
(CT: blood 250-500 HU, right heart 55-100 % of it; MR: bright blood, dark myocardium), the
oblique anisotropic grid, blur, noise and (MR) a smooth bias field. Its way of making images
(3D, anatomical intensities) is unlike the training images' 2D domain randomisation, so it
serves as an evaluation generator that the networks were not fitted to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from .. import labels as L
from ..imageio import index_points
from .imaging import bias_field, grid_direction, voxel_points


@dataclass(frozen=True)
class LabelRenderParams:
    contrast: str = "CT"
    spacing_xy_mm: tuple[float, float] = (0.6, 1.0)
    spacing_z_mm: tuple[float, float] = (0.8, 2.0)
    rotation_deg: float = 30.0         # grid obliquity per axis (uniform +-)
    margin_mm: tuple[float, float] = (20.0, 45.0)  # field of view beyond the heart
    blur_mm: tuple[float, float] = (0.4, 1.2)
    ct_noise_hu: tuple[float, float] = (8.0, 35.0)
    mr_noise: tuple[float, float] = (0.01, 0.05)   # of the blood intensity
    mr_bias: tuple[float, float] = (0.05, 0.4)
    # > 0: each slice is the mean of sub-slices at most this far apart (a box slice profile), so a
    # thick slice mixes what lies across it as a scanner's does, instead of sampling its centre.
    slice_profile_mm: float = 0.0


def grid_overrides(margin_mm=None, inplane_mm=None, slice_mm=None) -> dict:
    """`LabelRenderParams` fields for the scan grid's (lo, hi) ranges given (None: the renderer's own).
    Slices given are averaged across their thickness (1 mm sub-slices), as a scanner's are."""
    fields = {key: tuple(float(v) for v in value) for key, value in
              [("margin_mm", margin_mm), ("spacing_xy_mm", inplane_mm), ("spacing_z_mm", slice_mm)] if value}
    if slice_mm:
        fields["slice_profile_mm"] = 1.0
    return fields


def render_label_map(label: sitk.Image, rng: np.random.Generator,
                     params: LabelRenderParams = LabelRenderParams(), grid: sitk.Image | None = None,
                     noise_rng: np.random.Generator | None = None) -> tuple[sitk.Image, sitk.Image]:
    """(image, label map on the image's grid) for an MM-WHS label map; CT in HU (int16), MR float.

    `rng` draws the grid (unless `grid` is given), intensities, blur and bias; `noise_rng` (default
    `rng`) the noise. The frames of one cycle share `grid` and an `rng` seed, and differ in noise.
    """
    grid = random_grid(label, rng, params) if grid is None else grid
    noise_rng = rng if noise_rng is None else noise_rng
    sub_slices = (int(np.ceil(grid.GetSpacing()[2] / params.slice_profile_mm - 1e-6))
                  if params.slice_profile_mm > 0 else 1)
    fine = subdivided_slices(grid, sub_slices)
    labels = sitk.Resample(label, fine, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkInt16)
    array = sitk.GetArrayFromImage(labels)
    intensity = _intensities(array, labels, rng, params)
    image = sitk.GetImageFromArray(intensity.astype(np.float32))
    image.CopyInformation(labels)
    image = sitk.SmoothingRecursiveGaussian(image, float(rng.uniform(*params.blur_mm)))
    if sub_slices > 1:
        image = sitk.BinShrink(image, [1, 1, sub_slices])
        if image.GetSize() != grid.GetSize() or not np.allclose(image.GetOrigin(), grid.GetOrigin(), atol=1e-3):
            raise RuntimeError("thick slices: the averaged sub-slices do not give back the scan's grid")
        image.CopyInformation(grid)  # the same grid up to rounding
        labels = sitk.Resample(label, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkInt16)
    values = sitk.GetArrayFromImage(image)
    if params.contrast.upper() == "CT":
        values += noise_rng.normal(0.0, rng.uniform(*params.ct_noise_hu), values.shape).astype(np.float32)
        out = sitk.GetImageFromArray(np.clip(np.rint(values), -1024, 3071).astype(np.int16))
    else:
        values *= bias_field(labels, rng.uniform(*params.mr_bias), rng)
        sigma = rng.uniform(*params.mr_noise) * float(values.max())
        noisy = np.hypot(values + noise_rng.normal(0, sigma, values.shape), noise_rng.normal(0, sigma, values.shape))
        out = sitk.GetImageFromArray(noisy.astype(np.float32))  # magnitude image: Rician noise
    out.CopyInformation(labels)
    return out, sitk.Cast(labels, sitk.sitkUInt16)


def random_grid(label: sitk.Image, rng, params: LabelRenderParams = LabelRenderParams()) -> sitk.Image:
    """An oblique anisotropic scan grid holding the label map's heart with a random margin."""
    array = sitk.GetArrayViewFromImage(label)
    idx = np.argwhere(array > 0)[::50]
    points = index_points(label, idx)
    direction = grid_direction(rng.uniform(-params.rotation_deg, params.rotation_deg, 3))
    local = points @ direction
    margin = rng.uniform(*params.margin_mm, 3)
    lo, hi = local.min(axis=0) - margin, local.max(axis=0) + margin
    spacing = np.array([rng.uniform(*params.spacing_xy_mm)] * 2 + [rng.uniform(*params.spacing_z_mm)])
    size = np.ceil((hi - lo) / spacing).astype(int)
    grid = sitk.Image(size.tolist(), sitk.sitkUInt8)
    grid.SetSpacing(spacing.tolist())
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin((direction @ lo).tolist())
    return grid


def subdivided_slices(grid: sitk.Image, n: int) -> sitk.Image:
    """`grid` with each slice (third axis) split into n, so that `sitk.BinShrink(.., [1, 1, n])` gives it back."""
    if n <= 1:
        return grid
    spacing = np.array(grid.GetSpacing())
    direction = np.array(grid.GetDirection()).reshape(3, 3)
    fine = sitk.Image([grid.GetSize()[0], grid.GetSize()[1], grid.GetSize()[2] * n], sitk.sitkUInt8)
    fine.SetSpacing((spacing[0], spacing[1], spacing[2] / n))
    fine.SetDirection(grid.GetDirection())
    # BinShrink puts a bin's voxel at the mean of its sub-voxels' centres, i.e. at the thick slice's centre.
    fine.SetOrigin(tuple(np.array(grid.GetOrigin()) - direction[:, 2] * spacing[2] * (n - 1) / (2 * n)))
    return fine


def _intensities(array: np.ndarray, labels: sitk.Image, rng, params: LabelRenderParams) -> np.ndarray:
    heart = array > 0
    dist = sitk.GetArrayFromImage(sitk.SignedMaurerDistanceMap(  # mm outside the heart
        _with_grid(heart, labels), insideIsPositive=False, squaredDistance=False, useImageSpacing=True))
    points = voxel_points(labels)
    centre = points[heart.ravel()].mean(axis=0)
    rel = points - centre
    # LPS: x to the patient's left, y posterior; lungs either side, spine behind the heart
    lateral = np.abs(rel[:, 0]).reshape(array.shape)
    posterior = rel[:, 1].reshape(array.shape)
    fat_mm = rng.uniform(2.0, 6.0)
    lung = (~heart) & (dist > fat_mm + rng.uniform(3.0, 10.0)) & (lateral > rng.uniform(25.0, 45.0))
    spine = (~heart) & (posterior > rng.uniform(45.0, 65.0)) & (lateral < rng.uniform(15.0, 22.0))
    fat = (~heart) & (dist <= fat_mm)
    ct = params.contrast.upper() == "CT"
    if ct:
        blood = rng.uniform(250.0, 500.0)
        right = blood * rng.uniform(0.55, 1.0)
        table = {L.LV_MYO: rng.uniform(70.0, 140.0), L.LA: blood, L.LV: blood, L.AO: blood,
                 L.RA: right, L.RV: right, L.PA: right}
        tissue, fat_v = rng.uniform(30.0, 60.0), rng.uniform(-120.0, -70.0)
        lung_v, bone_v = rng.uniform(-880.0, -750.0), rng.uniform(400.0, 900.0)
    else:
        blood = rng.uniform(700.0, 1000.0)
        table = {v: blood * rng.uniform(0.93, 1.0) for v in (L.LA, L.LV, L.AO, L.RA, L.RV, L.PA)}
        table[L.LV_MYO] = blood * rng.uniform(0.2, 0.35)
        tissue, fat_v, lung_v, bone_v = (blood * rng.uniform(0.25, 0.4), blood * rng.uniform(0.55, 0.8),
                                         blood * rng.uniform(0.02, 0.08), blood * rng.uniform(0.05, 0.15))
    out = np.full(array.shape, tissue, np.float32)
    out[fat] = fat_v
    out[lung] = lung_v
    out[spine] = bone_v
    for value, level in table.items():
        out[array == value] = level
    return out


def _with_grid(mask: np.ndarray, ref: sitk.Image) -> sitk.Image:
    image = sitk.GetImageFromArray(mask.astype(np.uint8))
    image.CopyInformation(ref)
    return image


def flip_patient_axes(label: sitk.Image, axes: str = "x") -> sitk.Image:
    """The same map flipped across each array axis nearest one of the patient's `axes` ("x": left-right,
    "y": front-back, "z": up-down; LPS), about the grid's centre: "x" gives a heart with its sides
    swapped (dextrocardia-like), "z" one whose slices are stacked in reverse. On the same grid, for
    testing scans the networks were not trained on."""
    direction = np.asarray(label.GetDirection(), float).reshape(3, 3)
    array = sitk.GetArrayFromImage(label)
    for axis in axes:
        index_axis = int(np.argmax(np.abs(direction["xyz".index(axis)])))   # the index axis it varies most along
        array = np.flip(array, axis=2 - index_axis)                          # numpy axes are (z, y, x)
    flipped = sitk.GetImageFromArray(array.copy())
    flipped.CopyInformation(label)
    return flipped
