"""Images the registration compares: label-aware smoothed signed distance maps.

Binary masks give the registration a force only at their boundary and nothing about where
the LV ends and the LA or aorta begins. Per label we take the signed distance (mm, positive
inside), clamp it to +-`clamp_mm`, shift it so the far field is 0 (the value registration
pads with outside the image) and add the labels with different weights: the result is
smooth, varies ~1 per mm within the clamp band (demons forces are then directly in mm), and
has a ramp across the LV/LA and LV/Ao interfaces, so the motion of the valve planes along the
long axis is seen too. A narrow band (a few mm: a soft mask edge) works best: deep-interior
distances change non-rigidly as a chamber contracts and pull correspondences off the wall;
the capture range then comes from the affine stage and the coarse pyramid levels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from .. import labels as lab
from ..errors import StageError

LABEL_VALUES = {"LV": lab.LV, "LA": lab.LA, "Ao": lab.AO}


@dataclass
class FeatureParams:
    label_weights: dict[str, float]     # label name -> weight of its clamped distance map
    clamp_mm: float = 3.0               # distance maps saturate this far from each boundary
    smooth_mm: float = 1.0              # Gaussian sigma applied to the feature image
    outflow_band_mm: float = 0.0        # > 0: LA and Ao count only within this of the LV (0: everywhere)


def require_lv(labels: sitk.Image) -> None:
    if not np.any(sitk.GetArrayViewFromImage(labels) == lab.LV):
        raise StageError(f"label map has no LV (label {lab.LV}): nothing to register")


def label_feature(labels: sitk.Image, params: FeatureParams) -> sitk.Image:
    """Weighted sum of clamped, shifted signed distance maps (mm, 0 far outside) as float32."""
    require_lv(labels)
    present = sitk.GetArrayViewFromImage(labels)
    feature = None
    for name, weight in params.label_weights.items():
        if name not in LABEL_VALUES:
            raise StageError(f"unknown label '{name}' in registration.label_weights "
                             f"(known: {', '.join(LABEL_VALUES)})")
        if weight == 0:
            continue
        value = LABEL_VALUES[name]
        if not np.any(present == value):
            continue  # a missing LA/Ao in one frame only weakens the feature
        mask = sitk.Equal(labels, value)
        dist = sitk.SignedMaurerDistanceMap(mask, insideIsPositive=True, squaredDistance=False,
                                            useImageSpacing=True)
        dist = sitk.Clamp(sitk.Cast(dist, sitk.sitkFloat32), sitk.sitkFloat32,
                          -params.clamp_mm, params.clamp_mm)
        # +clamp: the saturated far field is 0, the value registration pads with outside
        term = (dist + params.clamp_mm) * float(weight)
        if name != "LV" and params.outflow_band_mm > 0:
            # the mesh ends at the caps: the stubs' far parts (where predicted labels flicker
            # most) get no say, with a smooth fade so no edge of its own is registered
            term = term * _near_lv(labels, params.outflow_band_mm, params.clamp_mm)
        feature = term if feature is None else feature + term
    if feature is None:
        raise StageError("registration.label_weights selects no label present in the label map")
    if params.smooth_mm > 0:
        feature = sitk.SmoothingRecursiveGaussian(feature, params.smooth_mm)
    return sitk.Cast(feature, sitk.sitkFloat32)


def _near_lv(labels: sitk.Image, band_mm: float, fade_mm: float) -> sitk.Image:
    """1 within `band_mm` of the LV, falling linearly to 0 over `fade_mm` beyond it (float32)."""
    lv_distance = sitk.SignedMaurerDistanceMap(sitk.Equal(labels, lab.LV), insideIsPositive=False,
                                               squaredDistance=False, useImageSpacing=True)
    ramp = (float(band_mm + fade_mm) - sitk.Cast(lv_distance, sitk.sitkFloat32)) / float(max(fade_mm, 1e-3))
    return sitk.Clamp(ramp, sitk.sitkFloat32, 0.0, 1.0)


def image_feature(image: sitk.Image, smooth_mm: float = 1.0) -> sitk.Image:
    """Intensity image scaled robustly to ~[0, 100] (1st-99th percentile) for image registration."""
    array = sitk.GetArrayViewFromImage(image).astype(np.float32)
    lo, hi = np.percentile(array, [1, 99])
    if hi <= lo:
        raise StageError("image is constant: nothing to register")
    scaled = sitk.Clamp((sitk.Cast(image, sitk.sitkFloat32) - float(lo)) * float(100.0 / (hi - lo)),
                        sitk.sitkFloat32, 0.0, 100.0)
    if smooth_mm > 0:
        scaled = sitk.SmoothingRecursiveGaussian(scaled, smooth_mm)
    return scaled
