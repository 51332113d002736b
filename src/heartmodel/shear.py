"""Voxels stored on a sheared grid (a gantry tilt) put onto an orthogonal grid, in their true positions.

ITK images have orthogonal axes only; a gantry-tilted CT is a stack of slices each shifted in its own plane.
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk


def shear_deg(matrix: np.ndarray) -> float:
    """How far a grid's axes (the columns of its index-to-physical matrix) are from right angles, in degrees:
    the larger of the in-plane angle's deviation and the slice axis' angle to the plane's normal."""
    m = np.asarray(matrix, float)
    unit = m / np.linalg.norm(m, axis=0)
    normal = np.cross(unit[:, 0], unit[:, 1])
    normal /= np.linalg.norm(normal)
    in_plane = np.degrees(np.arcsin(min(1.0, abs(unit[:, 0] @ unit[:, 1]))))
    slice_axis = np.degrees(np.arccos(min(1.0, abs(unit[:, 2] @ normal))))
    return float(max(in_plane, slice_axis))


def orthogonal_grid(matrix: np.ndarray, origin: np.ndarray, size) -> sitk.Image:
    """An empty orthogonal grid covering voxels at `origin + matrix @ index`: the first two axes' directions
    (the slice planes) and spacings, the slice step along their normal; in-plane from the first to the last
    voxel centre, slice-wise from the first to the last slice."""
    m, origin = np.asarray(matrix, float), np.asarray(origin, float)
    d0 = m[:, 0] / np.linalg.norm(m[:, 0])
    d1 = m[:, 1] - (m[:, 1] @ d0) * d0
    d1 /= np.linalg.norm(d1)
    normal = np.cross(d0, d1)
    if m[:, 2] @ normal < 0:
        normal = -normal                              # keep the slice order
    direction = np.column_stack([d0, d1, normal])
    spacing = np.array([np.linalg.norm(m[:, 0]), m[:, 1] @ d1, m[:, 2] @ normal])
    corners = np.array([[i, j, k] for i in (-0.5, size[0] - 0.5) for j in (-0.5, size[1] - 0.5)
                        for k in (0, size[2] - 1)])
    local = corners @ m.T @ direction                 # grid axes, mm from the first voxel
    lo, hi = local.min(axis=0), local.max(axis=0)
    lo[:2] += spacing[:2] / 2                         # in-plane voxel edges -> first and last voxel centres
    hi[:2] -= spacing[:2] / 2
    grid = sitk.Image([int(np.floor((h - l) / sp + 1e-6)) + 1 for l, h, sp in zip(lo, hi, spacing)], sitk.sitkUInt8)
    grid.SetSpacing(spacing.tolist())
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin((origin + direction @ lo).tolist())
    return grid


def resample_sheared(voxels: sitk.Image, matrix: np.ndarray, origin: np.ndarray,
                     interpolator=sitk.sitkLinear) -> sitk.Image:
    """`voxels` (their own geometry ignored) lie at `origin + matrix @ index`: resampled onto the orthogonal grid
    of `orthogonal_grid`, outside filled with their minimum (air, for a CT)."""
    m, origin = np.asarray(matrix, float), np.asarray(origin, float)
    indexed = sitk.Image(voxels)
    indexed.SetOrigin((0.0, 0.0, 0.0))
    indexed.SetSpacing((1.0, 1.0, 1.0))
    indexed.SetDirection(np.eye(3).ravel().tolist())
    inverse = np.linalg.inv(m)                        # true point -> index
    transform = sitk.AffineTransform(inverse.ravel().tolist(), (-inverse @ origin).tolist())
    reference = orthogonal_grid(m, origin, voxels.GetSize())
    fill = float(np.min(sitk.GetArrayViewFromImage(voxels)))
    return sitk.Resample(indexed, reference, transform, interpolator, fill, voxels.GetPixelID())
