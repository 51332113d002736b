"""Which side of the patient the LV lies on: left of the RV in a normal heart (LPS +x).

Used twice: the segmentation stage segments a scan's mirror when its first pass finds the LV on
the right (the networks were trained on normal hearts only, so a mirrored one segments badly),
and cleanup warns about such a heart (`geometry.heart_check`).
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

MIN_VOXELS = 50          # fewer voxels of either chamber: no measure
_MAX_CENTRE_POINTS = 200_000


def right_offset_mm(lv: np.ndarray, rv: np.ndarray, grid: sitk.Image) -> float | None:
    """How far (mm) the centre of `lv` lies to the patient's right (LPS -x) of the centre of `rv`:
    negative in a normal heart; None if either has fewer than MIN_VOXELS voxels. `lv`, `rv`: bool
    arrays in numpy (z, y, x) order on `grid` (a SimpleITK image: its direction counts)."""
    centres = []
    for mask in (lv, rv):
        index = np.argwhere(mask)
        if len(index) < MIN_VOXELS:
            return None
        centre = index[:: max(1, len(index) // _MAX_CENTRE_POINTS)].mean(axis=0)[::-1]   # (x, y, z) order
        centres.append(grid.TransformContinuousIndexToPhysicalPoint(centre.tolist()))
    return float(centres[1][0] - centres[0][0])
