"""Import an existing label map instead of predicting one.

The map is read (a label file, a frame of a 4D label file, or a folder of TotalSegmentator
per-class masks), translated through a label table into MM-WHS values, and resampled (nearest
neighbour) onto the frame's own grid. Maps that cannot give an LV model fail with a clear
StageError: empty, missing LV / LA / aorta, unknown values (unless told to ignore them), or a
grid that does not cover the image.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from .. import labels as L
from ..errors import StageError
from ..imageio import is_image_file, read_frame, read_image, same_grid

log = logging.getLogger(__name__)

UNKNOWN_POLICIES = ("error", "ignore")
LABEL_PIXEL_TYPE = sitk.sitkUInt16  # MM-WHS values go up to 850


@dataclass(frozen=True)
class ImportParams:
    table: str | dict = "auto"          # built-in table name, "auto", or {source value: MM-WHS value or name}
    unknown_values: str = "error"       # error | ignore (ignored values become background)
    required: tuple[str, ...] = ("LV", "LA", "Ao")
    coverage_tolerance_mm: float = 2.0  # how far the image may reach beyond the map's grid

    @classmethod
    def from_config(cls, section: dict) -> "ImportParams":
        known = {k: (tuple(v) if isinstance(v, list) else v) for k, v in section.items()
                 if k in cls.__dataclass_fields__}
        params = cls(**known)
        if params.unknown_values not in UNKNOWN_POLICIES:
            raise StageError(f"label import: unknown_values must be one of {UNKNOWN_POLICIES}, "
                             f"not {params.unknown_values!r}")
        return params


# --- reading ------------------------------------------------------------------------------------

def read_label_map(path: str | os.PathLike, index: int = 0) -> sitk.Image:
    """A 3D integer label image: a file (frame `index` of a 4D file) or a folder of per-class masks."""
    path = Path(path)
    if path.is_dir() and not _looks_like_dicom(path):
        return _read_mask_folder(path)
    image = read_frame(path, index, labels=True)
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise StageError(f"label map {path}: has {image.GetNumberOfComponentsPerPixel()} components per voxel")
    return image


def _looks_like_dicom(folder: Path) -> bool:
    return not any(is_image_file(p) for p in folder.iterdir())


def _read_mask_folder(folder: Path) -> sitk.Image:
    """TotalSegmentator writes one binary mask per class, named after the class."""
    names = L.LABEL_NAME_TABLES["totalseg_heartchambers_highres"]
    combined = None
    reference = None
    for i, name in enumerate(L.TOTALSEG_HEARTCHAMBERS_NAMES, start=1):
        files = [folder / f"{name}{s}" for s in (".nii.gz", ".nii", ".mha", ".nrrd")]
        found = next((f for f in files if f.exists()), None)
        if found is None:
            continue
        mask = read_image(found, labels=True)
        if reference is None:
            reference = mask
            combined = np.zeros(sitk.GetArrayViewFromImage(mask).shape, np.uint16)
        elif not same_grid(mask, reference, tol=1e-3):
            raise StageError(f"label folder {folder}: {found.name} is on a different grid than the other masks")
        combined[sitk.GetArrayViewFromImage(mask) > 0] = i
    if reference is None:
        raise StageError(f"label folder {folder}: none of the TotalSegmentator masks "
                         f"({', '.join(names)}) is there")
    image = sitk.GetImageFromArray(combined)
    image.CopyInformation(reference)
    return image


# --- tables -------------------------------------------------------------------------------------

def _label_value(target) -> int:
    """A table target: an MM-WHS value or a structure name ('LV', 'Ao', ...)."""
    if isinstance(target, str) and not target.lstrip("-").isdigit():
        if target not in L.MMWHS_LABELS:
            raise StageError(f"label table: unknown structure name {target!r} "
                             f"(known: {', '.join(L.MMWHS_LABELS)})")
        return L.MMWHS_LABELS[target]
    value = int(target)
    if value != 0 and value not in L.MMWHS_LABELS.values():
        raise StageError(f"label table: {value} is not an MM-WHS value ({sorted(L.MMWHS_LABELS.values())})")
    return value


def detect_table(values: np.ndarray) -> str:
    """`mmwhs` or `mmwhs_1to7`, whichever explains more of the non-zero values present."""
    values = set(int(v) for v in values if v != 0)
    scores = {name: len(values & set(L.LABEL_TABLES[name])) for name in ("mmwhs", "mmwhs_1to7")}
    best = max(scores, key=scores.get)
    if scores[best] == 0:
        raise StageError(f"label map values {sorted(values)[:12]} match neither the MM-WHS values "
                         f"{sorted(L.LABEL_TABLES['mmwhs'])} nor 1-7; give a label table")
    return best


def resolve_table(table: str | dict, values: np.ndarray) -> tuple[str, dict[int, int]]:
    """(name, {source value: MM-WHS value}) for a table name, 'auto' or an explicit mapping."""
    if isinstance(table, dict):
        return "custom", {int(k): _label_value(v) for k, v in table.items()}
    if table == "auto":
        table = detect_table(values)
    if table not in L.LABEL_TABLES:
        raise StageError(f"unknown label table {table!r}; built-in: auto, {', '.join(L.LABEL_TABLES)}")
    return table, dict(L.LABEL_TABLES[table])


def translate(array: np.ndarray, mapping: dict[int, int], unknown_values: str = "error") -> np.ndarray:
    """Source values -> MM-WHS values; background stays 0; unknown values per policy."""
    values = np.unique(array)
    unknown = [int(v) for v in values if v != 0 and int(v) not in mapping]
    if unknown and unknown_values == "error":
        raise StageError(f"label map has values {unknown[:12]} that the label table does not know "
                         f"(table values {sorted(mapping)}); set segmentation.import.unknown_values: ignore "
                         "to treat them as background")
    if unknown:
        log.warning("label values %s are not in the label table: treated as background", unknown[:12])
    out = np.zeros(array.shape, np.uint16)
    for source, target in mapping.items():
        out[array == source] = target
    return out


def read_mmwhs(path: str | os.PathLike, table="auto", unknown_values: str = "ignore") -> sitk.Image:
    """A label map file as MM-WHS values (UInt16) on its own grid."""
    label = read_label_map(path)
    array = sitk.GetArrayFromImage(label)
    _, mapping = resolve_table(table, np.unique(array))
    out = sitk.GetImageFromArray(translate(array, mapping, unknown_values))
    out.CopyInformation(label)
    return out


# --- geometry -----------------------------------------------------------------------------------

def _corners(image: sitk.Image) -> np.ndarray:
    size = np.asarray(image.GetSize()) - 1
    return np.array([image.TransformContinuousIndexToPhysicalPoint(
        [float(c) for c in (size * np.array(bits))]) for bits in np.ndindex(2, 2, 2)])


def check_coverage(label: sitk.Image, frame: sitk.Image, tolerance_mm: float) -> None:
    """Every corner of the frame must lie within the label map's grid (plus a tolerance)."""
    direction = np.asarray(label.GetDirection()).reshape(3, 3)
    spacing = np.asarray(label.GetSpacing())
    origin = np.asarray(label.GetOrigin())
    index = ((_corners(frame) - origin) @ direction) / spacing  # continuous indices of the frame corners
    high = np.asarray(label.GetSize()) - 0.5
    outside_mm = np.maximum(np.maximum(-0.5 - index, index - high), 0.0) * spacing
    if outside_mm.max() > tolerance_mm:
        raise StageError(f"label map grid does not cover the image: the image reaches up to "
                         f"{outside_mm.max():.1f} mm beyond the label map (tolerance {tolerance_mm} mm; "
                         f"label size {label.GetSize()}, "
                         f"spacing {tuple(round(s, 3) for s in label.GetSpacing())}); was the map made "
                         "for another image?")


# --- the stage ----------------------------------------------------------------------------------

def import_label_map(label: sitk.Image, frame: sitk.Image, params: ImportParams = ImportParams()) -> sitk.Image:
    """The label map in MM-WHS values (UInt16) on exactly the frame's grid."""
    if label.GetDimension() != 3:
        raise StageError(f"label map is {label.GetDimension()}D; a 3D map is needed")
    array = sitk.GetArrayFromImage(label)
    if array.dtype.kind == "f":
        if not np.isfinite(array).all() or not np.all(array == np.round(array)):
            raise StageError("label map holds non-integer values; is it an image rather than a label map?")
        array = array.astype(np.int64)
    values = np.unique(array)
    if not (values != 0).any():
        raise StageError("label map is empty (all background)")
    name, mapping = resolve_table(params.table, values)
    translated = translate(array, mapping, params.unknown_values)
    out = sitk.GetImageFromArray(translated)
    out.CopyInformation(label)
    if not same_grid(out, frame, tol=1e-3):
        check_coverage(out, frame, params.coverage_tolerance_mm)
        out = sitk.Resample(out, frame, sitk.Transform(), sitk.sitkNearestNeighbor, 0, LABEL_PIXEL_TYPE)
    else:
        out.CopyInformation(frame)  # identical within tolerance: take the frame's exact geometry
    check_required(sitk.GetArrayViewFromImage(out), params.required, f"label map (table '{name}')")
    log.info("label map translated with table '%s' and placed on the frame grid", name)
    return out


def check_required(array: np.ndarray, required, what: str) -> None:
    present = set(np.unique(array).tolist())
    missing = [s for s in required if L.MMWHS_LABELS[s] not in present]
    if missing:
        raise StageError(f"{what} has no " + ", ".join(f"{s} ({L.MMWHS_LABELS[s]})" for s in missing)
                         + " on the image grid; the LV model needs LV, LA and aorta")
