"""Writing a phantom volume as a DICOM series (one file per slice, oblique geometry kept)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import SimpleITK as sitk

from ..atomic import atomic_path

UID_ROOT = "1.2.826.0.1.3680043.2.1125."   # a root for locally generated UIDs


def _uid(*parts) -> str:
    digits = str(int(hashlib.sha1("/".join(map(str, parts)).encode()).hexdigest(), 16))[:24]
    return UID_ROOT + digits.lstrip("0")


def write_dicom_series(image: sitk.Image, folder: str | os.PathLike, modality: str, key: str,
                       description: str = "heartmodel phantom") -> list[Path]:
    """Slices of a 3D image as `folder/slice0000.dcm ...` (int16) with position, orientation,
    spacing and modality tags; UIDs derive from `key`, so the same case gives the same files."""
    folder = Path(folder)
    image = sitk.Cast(sitk.Round(image) if image.GetPixelID() in (sitk.sitkFloat32, sitk.sitkFloat64) else image,
                      sitk.sitkInt16)
    series, study = _uid(key, "series"), _uid(key, "study")
    d = image.GetDirection()
    orientation = "\\".join(f"{v:.9f}" for v in (d[0], d[3], d[6], d[1], d[4], d[7]))
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    written = []
    for k in range(image.GetDepth()):
        slice_ = image[:, :, k]
        position = image.TransformIndexToPhysicalPoint((0, 0, k))
        tags = {
            "0008|0060": modality,
            "0008|103e": description,
            "0020|000d": study,
            "0020|000e": series,
            "0008|0018": f"{series}.{k + 1}",
            "0020|0013": str(k + 1),
            "0020|0032": "\\".join(f"{v:.6f}" for v in position),
            "0020|0037": orientation,
            "0018|0050": f"{image.GetSpacing()[2]:.6f}",
            "0028|0030": f"{image.GetSpacing()[1]:.6f}\\{image.GetSpacing()[0]:.6f}",
        }
        for tag, value in tags.items():
            slice_.SetMetaData(tag, value)
        path = folder / f"slice{k:04d}.dcm"
        with atomic_path(path) as tmp:
            writer.SetFileName(str(tmp))
            writer.Execute(slice_)
        written.append(path)
    return written
