"""Enhanced (multi-frame) DICOM: one file holding every slice, and maybe every phase.

The geometry of each frame lives in its functional groups (per frame, else shared):
PlanePositionSequence, PlaneOrientationSequence, PixelMeasuresSequence; its time in
FrameContentSequence (TemporalPositionIndex) or CardiacSynchronizationSequence
(NominalCardiacTriggerDelayTime); its rescale in PixelValueTransformationSequence. GDCM reads
such a file as one block of frames without that geometry, so the frames are described here and
`dicomio` stacks and orders them like single-slice files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pydicom
from pydicom.dataset import Dataset
from pydicom.pixels import iter_pixels

from .errors import InputError, itk_message


@dataclass
class FrameInfo:
    index: int                          # 0-based frame number in the file
    position: np.ndarray                # ImagePositionPatient (mm)
    orientation: np.ndarray             # row and column direction cosines
    pixel_spacing: tuple[float, float]  # along x (columns), along y (rows), mm
    temporal: float | None              # TemporalPositionIndex, else the trigger delay (ms)
    slope: float
    intercept: float


def _lookup(frame: Dataset, shared: Dataset, sequence: str, attribute: str):
    for group in (frame, shared):
        items = group.get(sequence)
        if items and attribute in items[0]:
            return items[0].get(attribute)
    return None


def _read_header(path: str) -> Dataset:
    try:
        return pydicom.dcmread(path, stop_before_pixels=True)
    except Exception as exc:    # pydicom raises many types on broken files
        raise InputError(f"{path}: unreadable multi-frame DICOM ({exc})") from None


def _shared_group(ds: Dataset) -> Dataset:
    return ds.SharedFunctionalGroupsSequence[0] if ds.get("SharedFunctionalGroupsSequence") else Dataset()


def frame_infos(path: str) -> list[FrameInfo]:
    ds = _read_header(path)
    n_frames = int(ds.get("NumberOfFrames", 1) or 1)
    shared = _shared_group(ds)
    per_frame = list(ds.get("PerFrameFunctionalGroupsSequence") or [])
    if len(per_frame) != n_frames:
        raise InputError(f"{path}: multi-frame DICOM describes {len(per_frame)} of its {n_frames} frames "
                         "(PerFrameFunctionalGroupsSequence); its geometry is unknown")
    infos = []
    for i, item in enumerate(per_frame):
        position = _lookup(item, shared, "PlanePositionSequence", "ImagePositionPatient")
        orientation = _lookup(item, shared, "PlaneOrientationSequence", "ImageOrientationPatient")
        spacing = _lookup(item, shared, "PixelMeasuresSequence", "PixelSpacing")
        if position is None or orientation is None or spacing is None:
            raise InputError(f"{path}: frame {i + 1} of the multi-frame DICOM has no position, orientation "
                             "or pixel spacing in its functional groups")
        temporal = _lookup(item, shared, "FrameContentSequence", "TemporalPositionIndex")
        if temporal is None:
            temporal = _lookup(item, shared, "CardiacSynchronizationSequence", "NominalCardiacTriggerDelayTime")
        slope = _lookup(item, shared, "PixelValueTransformationSequence", "RescaleSlope")
        intercept = _lookup(item, shared, "PixelValueTransformationSequence", "RescaleIntercept")
        try:
            info = FrameInfo(
                index=i, position=np.asarray(position, float), orientation=np.asarray(orientation, float),
                pixel_spacing=(float(spacing[1]), float(spacing[0])),
                temporal=float(temporal) if temporal is not None else None,
                slope=float(slope if slope is not None else ds.get("RescaleSlope", 1.0)),
                intercept=float(intercept if intercept is not None else ds.get("RescaleIntercept", 0.0)))
            valid = info.position.shape == (3,) and info.orientation.shape == (6,) and min(info.pixel_spacing) > 0
        except (TypeError, ValueError, IndexError):
            valid = False
        if not valid:
            raise InputError(f"{path}: frame {i + 1} of the multi-frame DICOM has a malformed position, "
                             "orientation or pixel spacing")
        infos.append(info)
    return infos


def rr_interval_ms(path: str) -> float | None:
    """The nominal R-R interval of a multi-frame file (CardiacSynchronizationSequence), if any."""
    ds = _read_header(path)
    per_frame = ds.get("PerFrameFunctionalGroupsSequence") or [Dataset()]
    value = _lookup(per_frame[0], _shared_group(ds), "CardiacSynchronizationSequence", "RRIntervalTimeNominal")
    return float(value) if value is not None else None


def read_frames(path: str, frames: list[FrameInfo]) -> np.ndarray:
    """The frames' pixels as a (z, y, x) array in the order given, rescaled (float32) when the
    file says so, else in their stored type. pydicom reads only these frames; where it cannot
    decode them (a compressed transfer syntax without its plugin) GDCM reads the whole file."""
    wanted = [f.index for f in frames]
    try:
        by_index = dict(zip(sorted(wanted), iter_pixels(path, indices=sorted(wanted))))
    except Exception as exc:    # no decoder for this transfer syntax, or broken pixel data
        return _read_frames_gdcm(path, frames, exc)
    volume = np.stack([by_index[i] for i in wanted])
    if all(f.slope == 1.0 and f.intercept == 0.0 for f in frames):
        return volume
    slopes = np.array([f.slope for f in frames], np.float32)[:, None, None]
    intercepts = np.array([f.intercept for f in frames], np.float32)[:, None, None]
    return volume.astype(np.float32) * slopes + intercepts


def _read_frames_gdcm(path: str, frames: list[FrameInfo], reason: Exception) -> np.ndarray:
    """GDCM (SimpleITK) decodes every transfer syntax and applies the rescale, one for all
    frames: refused when the file's frames differ in rescale."""
    import SimpleITK as sitk

    if len({(f.slope, f.intercept) for f in frame_infos(path)}) > 1:
        raise InputError(f"{path}: cannot decode the multi-frame DICOM pixels with pydicom ({reason}), and "
                         "its frames differ in rescale, which GDCM would apply as one") from None
    try:
        image = sitk.ReadImage(path)
    except RuntimeError as exc:
        raise InputError(f"{path}: cannot decode the multi-frame DICOM pixels (pydicom: {reason}; "
                         f"GDCM: {itk_message(exc)})") from None
    array = sitk.GetArrayViewFromImage(image)
    volume = np.stack([array[f.index] for f in frames])
    rescaled = any(f.slope != 1.0 or f.intercept != 0.0 for f in frames)
    return volume.astype(np.float32) if rescaled else volume
