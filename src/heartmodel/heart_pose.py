"""How a heart lies in the patient's axes (LPS: x to the left, y to the back, z up), from its labels.

In a normal heart the LV lies to the patient's left of the RV, and the LA behind and above the LV.
A label map where one of these is the other way round shows a heart with that axis reversed: a
dextrocardia or a header whose left and right are swapped (x), a header whose front and back are
swapped (y), slices stacked in reverse (z). Used twice: the segmentation stage segments the scan
flipped along such axes where its networks, trained on normal hearts, are surer of it, and cleanup
warns about a heart whose LV lies on the right (`geometry.heart_check`).
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

MIN_VOXELS = 50          # fewer voxels of a structure: no centre
_MAX_CENTRE_POINTS = 200_000
# cue name -> (the axis it tells, the structure pair (a, b), the LPS axis): the cue's value in mm is
# centre of b - centre of a along that axis (a lies towards -axis of b), > 0 where the axis is reversed
CUES = {"lv_right_of_rv_mm": ("x", ("LV", "RV"), 0),
        "la_in_front_of_lv_mm": ("y", ("LA", "LV"), 1),
        "la_below_lv_mm": ("z", ("LA", "LV"), 2)}
_WORDS = {"lv_right_of_rv_mm": "to the patient's right of", "la_in_front_of_lv_mm": "in front of",
          "la_below_lv_mm": "below"}


def centre_mm(mask: np.ndarray, grid: sitk.Image) -> np.ndarray | None:
    """The physical centre (LPS mm) of a bool array in numpy (z, y, x) order on `grid` (its direction
    counts); None below MIN_VOXELS voxels."""
    index = np.argwhere(mask)
    if len(index) < MIN_VOXELS:
        return None
    centre = index[:: max(1, len(index) // _MAX_CENTRE_POINTS)].mean(axis=0)[::-1]   # (x, y, z) order
    return np.asarray(grid.TransformContinuousIndexToPhysicalPoint(centre.tolist()))


def right_offset_mm(lv: np.ndarray, rv: np.ndarray, grid: sitk.Image) -> float | None:
    """How far (mm) the centre of `lv` lies to the patient's right (LPS -x) of the centre of `rv`:
    negative in a normal heart; None if either has fewer than MIN_VOXELS voxels."""
    a, b = centre_mm(lv, grid), centre_mm(rv, grid)
    return None if a is None or b is None else float(b[0] - a[0])


def reversed_axes(masks: dict[str, np.ndarray], grid: sitk.Image,
                  limits: dict[str, float | None]) -> tuple[str, list[str], bool]:
    """(the axes, of "xyz", that the labels show reversed, a sentence per cue that says so, whether
    every cue checked could be measured). `masks`: "LV", "RV", "LA" bool arrays on `grid`; `limits`:
    cue (`CUES`) -> mm beyond which it counts (None or absent: not checked)."""
    centres = {name: centre_mm(mask, grid) for name, mask in masks.items()}
    axes, reasons, measured = "", [], True
    for cue, (axis, (a, b), along) in CUES.items():
        limit = limits.get(cue)
        if limit is None:
            continue
        if centres.get(a) is None or centres.get(b) is None:
            measured = False
            continue
        value = float(centres[b][along] - centres[a][along])
        if value > limit:
            axes += axis
            reasons.append(f"the {a} lies {value:.0f} mm {_WORDS[cue]} the {b}")
    return axes, reasons, measured
