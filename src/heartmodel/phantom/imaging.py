"""Imaging of the phantom: the oblique anisotropic grid, tissue intensities, blur, bias, noise."""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk
from scipy.spatial.transform import Rotation

from . import anatomy as A
from .params import PhantomParams

# CT (HU) and bSSFP-like MR (a.u.) intensity per tissue code
CT_HU = {A.AIR: -1000.0, A.MYO: 100.0, A.LA: None, A.LV: None, A.AO: None, A.RA: "right", A.RV: "right",
         A.PA: "right", A.SOFT: 45.0, A.FAT: -95.0, A.LUNG: -820.0, A.BONE: 700.0, A.WALL: 70.0,
         A.MARROW: 260.0, A.LIVER: 75.0, A.PAPILLARY: 100.0}
MR_AU = {A.AIR: 0.0, A.MYO: 230.0, A.LA: 880.0, A.LV: 900.0, A.AO: 870.0, A.RA: 840.0, A.RV: 850.0,
         A.PA: 830.0, A.SOFT: 300.0, A.FAT: 650.0, A.LUNG: 40.0, A.BONE: 60.0, A.WALL: 260.0,
         A.MARROW: 480.0, A.LIVER: 330.0, A.PAPILLARY: 230.0}


def grid_direction(rotation_deg) -> np.ndarray:
    return Rotation.from_euler("xyz", rotation_deg, degrees=True).as_matrix()


def make_reference(params: PhantomParams, center: np.ndarray) -> sitk.Image:
    """An empty image with the phantom's grid, centred (in physical space) on `center`."""
    size = np.asarray(params.size, int)
    spacing = np.asarray(params.spacing_mm, float)
    direction = grid_direction(params.rotation_deg)
    origin = np.asarray(center, float) - direction @ (spacing * (size - 1) / 2.0)
    ref = sitk.Image([int(v) for v in size], sitk.sitkUInt8)
    ref.SetSpacing(spacing.tolist())
    ref.SetDirection(direction.ravel().tolist())
    ref.SetOrigin(origin.tolist())
    return ref


def fov_center(points: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Centre (body mm) of the points' bounding box in the grid's own axes."""
    local = points @ direction
    return direction @ (0.5 * (local.min(axis=0) + local.max(axis=0)))


def shift_to_cut(ref: sitk.Image, point: np.ndarray) -> sitk.Image:
    """Move the grid along its most superior axis so that its top face passes through `point`."""
    direction = np.asarray(ref.GetDirection()).reshape(3, 3)
    spacing = np.asarray(ref.GetSpacing())
    size = np.asarray(ref.GetSize())
    axis = int(np.argmax(np.abs(direction[2])))
    up = np.sign(direction[2, axis])
    index = np.linalg.solve(direction * spacing, point - np.asarray(ref.GetOrigin()))
    target = size[axis] - 1 if up > 0 else 0
    origin = np.asarray(ref.GetOrigin()) + direction[:, axis] * spacing[axis] * (index[axis] - target)
    out = sitk.Image(ref)
    out.SetOrigin(origin.tolist())
    return out


def voxel_points(ref: sitk.Image, offsets: np.ndarray | None = None) -> np.ndarray:
    """Physical points (n, 3) of the voxel centres in numpy (z, y, x) order, optionally shifted
    by a sub-voxel offset (in index units)."""
    size = ref.GetSize()
    idx = np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in size[::-1]], indexing="ij"), -1)
    idx = idx.reshape(-1, 3)[:, ::-1]               # (i, j, k) per voxel
    if offsets is not None:
        idx = idx + offsets
    direction = np.asarray(ref.GetDirection()).reshape(3, 3)
    m = direction * np.asarray(ref.GetSpacing())
    return idx @ m.T + np.asarray(ref.GetOrigin())


def intensity_table(params: PhantomParams) -> np.ndarray:
    table = np.zeros(max(A.TISSUE_NAMES) + 1)
    if params.contrast.upper() == "CT":
        for code, value in CT_HU.items():
            if value is None:
                value = params.ct_blood_hu
            elif value == "right":
                value = params.ct_right_blood_hu
            table[code] = value
    elif params.contrast.upper() == "MR":
        for code, value in MR_AU.items():
            table[code] = value
    else:
        raise ValueError(f"contrast must be 'CT' or 'MR', not {params.contrast!r}")
    return table


def render(intensity: np.ndarray, ref: sitk.Image, params: PhantomParams,
           rng: np.random.Generator, bias: np.ndarray | None = None) -> sitk.Image:
    """Blur (partial volume), bias field (MR), noise; `intensity` in numpy (z, y, x) order."""
    image = sitk.GetImageFromArray(intensity.astype(np.float32))
    image.CopyInformation(ref)
    if params.blur_mm > 0:
        image = sitk.SmoothingRecursiveGaussian(image, float(params.blur_mm))
    array = sitk.GetArrayFromImage(image)
    if bias is not None:
        array *= bias
    array += rng.normal(0.0, params.noise(), array.shape).astype(np.float32)
    if params.contrast.upper() == "CT":
        out = sitk.GetImageFromArray(np.clip(np.rint(array), -1024, 3071).astype(np.int16))
    else:
        out = sitk.GetImageFromArray(np.maximum(array, 0.0).astype(np.float32))
    out.CopyInformation(ref)
    return out


def bias_field(ref: sitk.Image, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth multiplicative field exp(linear + quadratic) over the normalised grid, (z, y, x)."""
    axes = [np.linspace(-1.0, 1.0, n) for n in ref.GetSize()[::-1]]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    c = rng.normal(0.0, 1.0, 6)
    field = c[0] * x + c[1] * y + c[2] * z + 0.5 * (c[3] * x * y + c[4] * y * z + c[5] * x**2)
    field /= max(np.abs(field).max(), 1e-9)
    return np.exp(amplitude * field).astype(np.float32)


def supersample_offsets(k: int) -> np.ndarray:
    """Sub-voxel offsets (index units) of a k×k×k pattern centred on the voxel."""
    if k <= 1:
        return np.zeros((1, 3))
    g = (np.arange(k) + 0.5) / k - 0.5
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
