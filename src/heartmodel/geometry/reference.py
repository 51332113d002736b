"""Reference frame choice: the configured frame, else the frame of largest LV volume (end diastole)."""

from __future__ import annotations

import SimpleITK as sitk

from ..errors import StageError
from ..labels import LV
from .cleanup import structure_volume_ml


def lv_volumes_ml(cleaned: dict[str, sitk.Image]) -> dict[str, float]:
    """frame id -> LV volume (mL) of each cleaned frame."""
    return {frame: structure_volume_ml(image, LV) for frame, image in cleaned.items()}


def choose_reference(volumes_ml: dict[str, float], configured: str | int | None = None) -> dict:
    """The reference frame record: {'frame', 'how', 'lv_volume_ml': {frame: mL}}."""
    if not volumes_ml:
        raise StageError("no cleaned frame to choose a reference from")
    if configured is not None and str(configured).strip() != "":
        frame = f"{int(configured):02d}"
        if frame not in volumes_ml:
            raise StageError(f"the configured reference frame {frame} is not one of the case's frames "
                             f"({', '.join(sorted(volumes_ml))})")
        how = "configured"
    else:
        frame = max(sorted(volumes_ml), key=lambda f: volumes_ml[f])
        how = "largest LV volume (end diastole)"
    return {"frame": frame, "how": how, "lv_volume_ml": {f: round(v, 3) for f, v in sorted(volumes_ml.items())}}
