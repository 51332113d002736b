"""DICOM series: one 3D volume, or a time series whose phases share one series or one stack.

A cardiac CT or MR export often puts every phase of the cycle into one series: each slice
position then holds one image per phase. Cine MR often writes one series per slice position
instead (each with every phase), next to localisers and long-axis views: a folder with several
series is read as the largest stack of parallel images of one matrix and pixel size, and the
other series are left out (logged). An enhanced multi-frame file (`dicom_enhanced`) gives one
header per frame and is then stacked and ordered the same way. The phases are told apart by
TemporalPositionIdentifier (0020,0100), else TriggerTime (0018,1060); at each position the k-th
image in that order belongs to phase k (trigger times of one phase differ slightly from slice to
slice in cine MR, so they are ranked per position, not matched across positions). The cardiac cycle length comes from
NominalInterval (0018,1062, the R-R interval in ms) or HeartRate (0018,1088).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from . import dicom_enhanced
from .atomic import write_json
from .errors import InputError, itk_message
from .shear import resample_sheared

POSITION, ORIENTATION = "0020|0032", "0020|0037"
TEMPORAL_POSITION, TRIGGER_TIME, INSTANCE_NUMBER = "0020|0100", "0018|1060", "0020|0013"
NOMINAL_INTERVAL, HEART_RATE, MODALITY = "0018|1062", "0018|1088", "0008|0060"
CYCLE_RANGE_S = (0.2, 3.0)      # plausible R-R intervals (300 to 20 beats per minute)
ORIENTATION_TOLERANCE = 1e-3    # direction cosines of parallel slices agree to this
log = logging.getLogger(__name__)


@dataclass
class SliceHeader:
    file: str
    position: np.ndarray                # ImagePositionPatient (mm)
    normal_offset: float                # position along the slice normal (mm)
    temporal: float | None              # phase rank key: TemporalPositionIdentifier or TriggerTime
    instance: int
    series: str = ""                    # SeriesInstanceUID as GDCM groups the files
    plane: tuple = ()                   # orientation, matrix and pixel size: the slices of one stack share them
    frame: dicom_enhanced.FrameInfo | None = None   # the frame of a multi-frame (enhanced) file


def _plane(orientation: np.ndarray, size, spacing) -> tuple:
    return tuple(np.asarray(orientation, float)), tuple(size), tuple(float(v) for v in spacing)


def _same_plane(a: tuple, b: tuple) -> bool:
    return (a[1] == b[1] and np.allclose(a[0], b[0], rtol=0, atol=ORIENTATION_TOLERANCE)
            and np.allclose(a[2], b[2], rtol=1e-4, atol=1e-4))


def _group_by_plane(headers: list[SliceHeader]) -> list[list[SliceHeader]]:
    groups: list[list[SliceHeader]] = []
    for h in headers:
        group = next((g for g in groups if _same_plane(g[0].plane, h.plane)), None)
        if group is None:
            groups.append([h])
        else:
            group.append(h)
    return groups


def dicom_series_ids(folder: str | os.PathLike) -> list[str]:
    return list(sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(folder)) or [])


def stack_headers(folder: str | os.PathLike) -> list[SliceHeader]:
    """Headers of the images to read from `folder`: all of them when they share one orientation,
    matrix and pixel size; else the largest such set (most slice positions, then most images),
    leaving out (with a log message) localisers and other views."""
    folder = str(folder)
    ids = dicom_series_ids(folder)
    if not ids:
        raise InputError(f"{folder}: no DICOM series found")
    headers = []
    for uid in ids:
        headers += read_headers(list(sitk.ImageSeriesReader.GetGDCMSeriesFileNames(folder, uid)), uid)
    stacks = _group_by_plane(headers)
    if len(stacks) == 1:
        return headers
    if any(np.isnan(h.position).any() for h in headers):
        raise InputError(f"{folder}: DICOM images of several orientations or matrices without "
                         "ImagePositionPatient cannot be stacked: put one series per folder")

    def extent(stack):
        return len({tuple(np.round(h.position, 2)) for h in stack}), len(stack)
    best = max(stacks, key=extent)
    if extent(best)[0] < 2:
        raise InputError(f"{folder}: no two parallel DICOM slices of one matrix and pixel size at different "
                         "positions: no 3D stack to read")
    left_out = [h for stack in stacks if stack is not best for h in stack]
    log.warning("%s: read one stack of %d images at %d slice positions; left out %d images of another "
                "orientation, matrix or pixel size (localisers, other views?) from %d series: %s",
                folder, len(best), extent(best)[0], len(left_out), len({h.series for h in left_out}),
                ", ".join(sorted({h.series for h in left_out})))
    return best


def _tag(reader: sitk.ImageFileReader, key: str) -> str | None:
    return reader.GetMetaData(key).strip() if reader.HasMetaDataKey(key) else None


def _float(text: str | None) -> float | None:
    try:
        return float(text) if text not in (None, "") else None
    except ValueError:
        return None


def _numbers(text: str, count: int, path: str, name: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split("\\")])
    except ValueError:
        values = np.array([])
    if values.shape != (count,) or not np.isfinite(values).all():
        raise InputError(f"{path}: malformed {name} '{text}' ({count} numbers expected)")
    return values


def read_headers(files: list[str], series: str = "") -> list[SliceHeader]:
    headers = []
    for f in files:
        reader = sitk.ImageFileReader()
        reader.SetFileName(f)
        try:
            reader.ReadImageInformation()
        except RuntimeError as exc:
            raise InputError(f"{f}: unreadable DICOM header ({itk_message(exc)})") from None
        if reader.GetDimension() > 2 and reader.GetSize()[2] > 1:
            headers += _multiframe_headers(f, series, reader.GetSize()[:2])
            continue
        position = _tag(reader, POSITION)
        orientation = _tag(reader, ORIENTATION)
        pos = _numbers(position, 3, f, "ImagePositionPatient") if position else np.full(3, np.nan)
        if orientation:
            o = _numbers(orientation, 6, f, "ImageOrientationPatient")
            normal = np.cross(o[:3], o[3:6])
        else:
            o, normal = np.array([1.0, 0, 0, 0, 1, 0]), np.array([0.0, 0.0, 1.0])
        plane = _plane(o, reader.GetSize()[:2], reader.GetSpacing()[:2])
        temporal = _float(_tag(reader, TEMPORAL_POSITION))
        if temporal is None:
            temporal = _float(_tag(reader, TRIGGER_TIME))
        instance = _float(_tag(reader, INSTANCE_NUMBER))
        headers.append(SliceHeader(f, pos, float(pos @ normal), temporal,
                                   int(instance) if instance is not None else 0, series, plane))
    return headers


def _multiframe_headers(path: str, series: str, size) -> list[SliceHeader]:
    headers = []
    for info in dicom_enhanced.frame_infos(path):
        normal = np.cross(info.orientation[:3], info.orientation[3:6])
        headers.append(SliceHeader(path, info.position, float(info.position @ normal), info.temporal, info.index,
                                   series, _plane(info.orientation, size, info.pixel_spacing), info))
    return headers


def phase_files(folder: str | os.PathLike) -> list[list[str]]:
    """File names per phase (time order), each sorted along the slice normal; one list for an
    ordinary 3D series."""
    return [[h.file for h in phase] for phase in phase_headers(folder)]


def phase_headers(folder: str | os.PathLike) -> tuple[tuple[SliceHeader, ...], ...]:
    folder = os.path.abspath(folder)
    # discovery and reading both ask; the headers of a large series take seconds to read
    return _phase_headers(folder, os.stat(folder).st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _phase_headers(folder: str, mtime_ns: int) -> tuple[tuple[SliceHeader, ...], ...]:
    return tuple(tuple(phase) for phase in _group_phases(folder))


def _group_phases(folder: str) -> list[list[SliceHeader]]:
    headers = stack_headers(folder)
    if any(np.isnan(h.position).any() for h in headers):
        return [headers]                            # no positions: leave the order to GDCM
    by_position: dict[tuple, list[SliceHeader]] = {}
    for h in headers:
        by_position.setdefault(tuple(np.round(h.position, 2)), []).append(h)
    counts = sorted({len(v) for v in by_position.values()})
    if counts == [1]:
        return [sorted(headers, key=lambda h: h.normal_offset)]
    if len(counts) > 1:
        raise InputError(f"{folder}: DICOM series has {counts[0]} to {counts[-1]} images per slice position; "
                         "a time series needs the same number of phases at every position (incomplete export?)")
    if any(h.temporal is None for h in headers):
        n_series = len({h.series for h in headers})
        what = f"{n_series} DICOM series cover" if n_series > 1 else "DICOM series repeats"
        raise InputError(f"{folder}: {what} the same slice positions ({counts[0]} images each) with no "
                         "TemporalPositionIdentifier or TriggerTime (multi-frame: TemporalPositionIndex or "
                         "trigger delay) to tell time frames apart; put one series per folder")
    n_phases = counts[0]
    stacks = [sorted(v, key=lambda h: (h.temporal, h.instance)) for v in by_position.values()]
    for stack in stacks:
        times = [h.temporal for h in stack]
        repeated = [t for t in times if times.count(t) > 1]
        if repeated:
            raise InputError(f"{folder}: several DICOM images share one slice position and time "
                             f"({stack[0].position.round(2).tolist()} mm, time {repeated[0]:g}): two "
                             "reconstructions or acquisitions in one folder? Put one per folder")
    stacks.sort(key=lambda stack: stack[0].normal_offset)
    return [[stack[k] for stack in stacks] for k in range(n_phases)]


def _folder_stamp(folder: str) -> str:
    """Hash of the folder's file names, sizes and modification times (a stat each: microseconds,
    against a millisecond per header read): any added, removed or rewritten file changes it."""
    digest = hashlib.sha1(folder.encode())
    with os.scandir(folder) as entries:
        for entry in sorted(entries, key=lambda e: e.name):
            info = entry.stat()
            digest.update(f"\n{entry.name}\t{info.st_size}\t{info.st_mtime_ns}".encode())
    return digest.hexdigest()


def phase_count(folder: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> int:
    """Number of phases. With `cache_dir`, remembered on disk per folder and its files' sizes and times:
    counting reads every header (~1 ms a file), and the cohort is discovered at every
    Snakemake start, on a cluster in every job."""
    if cache_dir is None:
        return len(phase_headers(folder))
    folder = os.path.abspath(folder)
    path = Path(cache_dir) / f"{_folder_stamp(folder)}.json"
    try:
        return int(json.loads(path.read_text(encoding="utf-8"))["phases"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    count = len(phase_headers(folder))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {"folder": folder, "phases": count})
    except OSError:
        pass                                        # a read-only results folder only costs time
    return count


def read_series(folder: str | os.PathLike, phase: int | None = None) -> sitk.Image:
    """Phase `phase` of the DICOM series in `folder` as a 3D image (geometry from the headers);
    `None`: the series must be a single 3D volume."""
    phases = phase_headers(folder)
    if phase is None:
        if len(phases) > 1:
            raise InputError(f"{folder}: DICOM series holds {len(phases)} time frames; one was expected")
        phase = 0
    if not 0 <= phase < len(phases):
        raise InputError(f"{folder}: frame {phase} requested, the DICOM series has {len(phases)}")
    headers = phases[phase]
    if len(headers) < 2:
        raise InputError(f"{folder}: DICOM series has a single slice; a 3D volume is needed")
    if any(h.frame is not None for h in headers):
        image = _stack_multiframe(headers, str(folder))
        check_spacing(headers, str(folder))
        return image
    files = [h.file for h in headers]
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(files)
    reader.MetaDataDictionaryArrayUpdateOn()
    try:
        image = reader.Execute()
    except RuntimeError as exc:
        raise InputError(f"{folder}: cannot read DICOM series: {itk_message(exc)}") from None
    check_spacing(headers, str(folder))
    return untilt(image, headers, str(folder))


def _stack_multiframe(headers: list[SliceHeader], folder: str) -> sitk.Image:
    """One phase of multi-frame files as a 3D image; `headers` are sorted along the slice normal."""
    if any(h.frame is None for h in headers) or len({h.file for h in headers}) > 1:
        raise InputError(f"{folder}: a time frame spans several multi-frame DICOM files (or mixes them with "
                         "single-frame files); put one acquisition per folder")
    path = headers[0].file
    frames = [h.frame for h in headers]
    image = sitk.GetImageFromArray(dicom_enhanced.read_frames(path, frames))
    row, column = frames[0].orientation[:3], frames[0].orientation[3:6]
    normal = np.cross(row, column)
    step = float((frames[1].position - frames[0].position) @ normal)
    image.SetOrigin(frames[0].position.tolist())
    image.SetSpacing([*frames[0].pixel_spacing, step])
    image.SetDirection(np.column_stack([row, column, normal]).ravel().tolist())
    return untilt(image, frames, folder)


# In-plane shift per slice, relative to the step along the normal, above which a series counts as tilted (0.3 deg).
TILT_TOLERANCE = np.tan(np.radians(0.3))


def untilt(image: sitk.Image, slices, folder: str) -> sitk.Image:
    """A gantry-tilted series (each slice shifted in its own plane) on an orthogonal grid, in true positions.

    ITK stacks the slices as if each lay straight above the first (the spacing the distance between positions), so a
    tilt would misplace every slice but the first. The slices' true positions are an affine (sheared) grid; the
    volume is resampled (linear) onto the orthogonal grid of the slice planes that covers it. Others pass unchanged."""
    positions = np.asarray([h.position for h in slices], float)
    if len(positions) < 2 or np.isnan(positions).any():
        return image
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    normal = direction[:, 2]
    step = (positions[-1] - positions[0]) / (len(positions) - 1)
    along = float(step @ normal)
    shift = step - along * normal                     # in-plane drift per slice
    if along <= 0 or np.linalg.norm(shift) <= TILT_TOLERANCE * along:
        return image
    in_plane = direction[:, :2] * np.asarray(image.GetSpacing()[:2])
    angle = float(np.degrees(np.arctan2(np.linalg.norm(shift), along)))
    log.warning("%s: gantry-tilted series (%.1f deg, %.2f mm in-plane shift per slice): resampled onto an orthogonal "
                "grid in the slices' true positions", folder, angle, np.linalg.norm(shift))
    return resample_sheared(image, np.column_stack([in_plane, step]), positions[0])


def check_spacing(headers, folder: str) -> None:
    """A series with missing slices reads fine but has uneven slice positions: refuse it."""
    positions = [h.position for h in headers if not np.isnan(h.position).any()]
    if len(positions) < 3:
        return
    steps = np.linalg.norm(np.diff(np.asarray(positions), axis=0), axis=1)
    if steps.min() <= 0 or steps.max() > 1.5 * np.median(steps):
        raise InputError(f"{folder}: DICOM series is incomplete or mixed (slice gaps "
                         f"{steps.min():.2f}-{steps.max():.2f} mm)")


def first_header(folder: str | os.PathLike) -> sitk.ImageFileReader | None:
    ids = dicom_series_ids(folder)
    if not ids:
        return None
    # several series: the first image of the stack that is read, not of a localiser
    first = (phase_headers(folder)[0][0].file if len(ids) > 1
             else sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(folder), ids[0])[0])
    reader = sitk.ImageFileReader()
    reader.SetFileName(first)
    reader.ReadImageInformation()
    return reader


def modality(folder: str | os.PathLike) -> str | None:
    """The Modality tag of the first file of the series in `folder`, if any."""
    reader = first_header(folder)
    return _tag(reader, MODALITY) if reader is not None else None


def cycle_duration_s(folder: str | os.PathLike) -> float | None:
    """The cardiac cycle length recorded in the series (NominalInterval or, in a multi-frame file,
    RRIntervalTimeNominal; else HeartRate), if plausible."""
    reader = first_header(folder)
    if reader is None:
        return None
    interval_ms = _float(_tag(reader, NOMINAL_INTERVAL))
    if interval_ms is None and reader.GetDimension() > 2 and reader.GetSize()[2] > 1:
        interval_ms = dicom_enhanced.rr_interval_ms(reader.GetFileName())   # in the functional groups
    heart_rate = _float(_tag(reader, HEART_RATE))
    duration = (interval_ms / 1000.0 if interval_ms and interval_ms > 0
                else 60.0 / heart_rate if heart_rate and heart_rate > 0 else None)
    lo, hi = CYCLE_RANGE_S
    return duration if duration is not None and lo <= duration <= hi else None
