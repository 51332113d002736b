"""Motion the label maps cannot show, taken from the LV's own affine motion.

A label map shows how a wall moves along its normal, not how it slides along itself, nor how
the blood pool inside moves. There the deformable registration returns a smoothed mix of the
neighbours' motion, and its coarse levels spread the smaller motion of the atrium and aorta
into the LV (the mid LV then lags its true long-axis shortening by 1-2 mm). The LV's affine
motion (long-axis shortening, radial contraction) is the better guess there. So, weighted by
the closeness to the LV:
  - deep inside the LV the field becomes the LV's affine motion;
  - near the wall only its tangential part does: the normal motion stays the registration's,
    which is what the labels show (regional wall motion is kept, the volume is unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from .. import labels as lab


@dataclass
class LVPriorParams:
    blend_mm: float = 4.0           # Gaussian sigma of the LV mask that weights the prior
    wall_band_mm: float = 3.0       # within this depth of the LV wall the normal motion stays the registration's
    wall_fade_mm: float = 5.0       # ... fading to the full prior over this much deeper
    normal_smooth_mm: float = 2.0   # Gaussian sigma of the distance map whose gradient gives the wall normal


def _array(image: sitk.Image) -> np.ndarray:
    return sitk.GetArrayFromImage(image).astype(np.float64, copy=False)


def apply_lv_prior(displacement: sitk.Image, lv_affine: sitk.Transform, fixed_labels: sitk.Image,
                   params: LVPriorParams) -> sitk.Image:
    """`displacement` (on `fixed_labels`' grid) with the LV affine motion put in where the labels
    say nothing, as described above; VectorFloat64."""
    lv = sitk.Equal(fixed_labels, lab.LV)
    u = _array(displacement)
    u_lv = _array(sitk.TransformToDisplacementField(
        lv_affine, sitk.sitkVectorFloat64, displacement.GetSize(), displacement.GetOrigin(),
        displacement.GetSpacing(), displacement.GetDirection()))
    weight = _array(sitk.SmoothingRecursiveGaussian(sitk.Cast(lv, sitk.sitkFloat32), params.blend_mm))[..., None]
    depth = sitk.SignedMaurerDistanceMap(lv, insideIsPositive=True, squaredDistance=False, useImageSpacing=True)
    depth = sitk.SmoothingRecursiveGaussian(sitk.Cast(depth, sitk.sitkFloat32), params.normal_smooth_mm)
    gradient = _array(sitk.Gradient(depth, useImageSpacing=True, useImageDirection=True))
    normal = gradient / np.maximum(np.linalg.norm(gradient, axis=-1, keepdims=True), 1e-6)
    keep_normal = np.clip(1.0 - (_array(depth)[..., None] - params.wall_band_mm) / params.wall_fade_mm, 0.0, 1.0)
    change = u_lv - u
    change -= keep_normal * (change * normal).sum(axis=-1, keepdims=True) * normal
    out = sitk.GetImageFromArray(u + weight * change, isVector=True)
    out.CopyInformation(displacement)
    return out
