"""Small test images: oblique, anisotropic volumes and DICOM series written from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import SimpleITK as sitk


def rotation(axis, angle_deg) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def oblique_image(size=(40, 32, 20), spacing=(0.8, 1.1, 2.5), origin=(-12.0, 30.5, 101.0),
                  angle_deg=27.0, seed=0, dtype=np.float32, low=-1000, high=1200) -> sitk.Image:
    """A random-valued, smooth-ish volume on an oblique, anisotropic grid."""
    rng = np.random.default_rng(seed)
    array = rng.uniform(low, high, size=size[::-1]).astype(dtype)
    image = sitk.GetImageFromArray(array)
    image.SetSpacing(spacing)
    image.SetOrigin(origin)
    image.SetDirection(rotation((1, 2, 3), angle_deg).ravel().tolist())
    return image


class TiltedBall:
    """A ball (1000 inside, -1000 outside) drawn in the true positions of a gantry-tilted, oblique, anisotropic
    grid: slice k is shifted by k x `shift` in its own plane. `image` holds the voxels on the untilted grid, as
    a reader ignoring the tilt would place them; `matrix` and `origin` map an index to its true point."""

    def __init__(self, tilt_deg: float, size=(48, 44, 30), spacing=(0.9, 1.1, 2.0), radius=12.0, offset=(0, 0, 0)):
        grid = oblique_image(size=size, spacing=spacing)
        d = np.asarray(grid.GetDirection()).reshape(3, 3)
        self.origin, spacing = np.asarray(grid.GetOrigin()), np.asarray(grid.GetSpacing())
        self.shift = np.tan(np.radians(tilt_deg)) * spacing[2] * d[:, 1]     # per slice, along the columns
        self.matrix = d * spacing + np.outer(self.shift, [0, 0, 1])
        self.direction, self.spacing, self.radius = d, spacing, radius
        self.centre = self.origin + d @ (spacing * (np.asarray(size) / 2 + offset))
        k, j, i = np.mgrid[:size[2], :size[1], :size[0]]
        true_points = self.origin + np.stack([i, j, k], axis=-1) @ self.matrix.T
        array = np.where(np.linalg.norm(true_points - self.centre, axis=-1) < radius, 1000, -1000).astype(np.int16)
        self.image = sitk.GetImageFromArray(array)
        self.image.CopyInformation(grid)

    def slice_position(self, k: int) -> np.ndarray:
        return self.origin + self.matrix[:, 2] * k

    def assert_read_in_place(self, read: sitk.Image, tol_mm: float = 0.3) -> None:
        direction = np.asarray(read.GetDirection()).reshape(3, 3)
        assert np.allclose(direction @ direction.T, np.eye(3), atol=1e-6), "axes not orthonormal"
        ball = sitk.GetArrayFromImage(read) > 0
        points = np.array([read.TransformIndexToPhysicalPoint(p[::-1].tolist()) for p in np.argwhere(ball)])
        assert np.linalg.norm(points.mean(axis=0) - self.centre) < tol_mm
        volume = ball.sum() * np.prod(read.GetSpacing())
        assert abs(volume / (4 / 3 * np.pi * self.radius ** 3) - 1) < 0.05


def write_dicom_series(image: sitk.Image, folder: Path, modality: str = "CT",
                       series_uid: str | None = None, prefix: str = "slice",
                       extra_tags=None, first_instance: int = 1) -> Path:
    """Write a 3D image as a DICOM series (one file per slice) with position/orientation tags.
    `extra_tags`: tag -> value, or a function of the slice index giving that dict; instance
    numbers (and SOP UIDs) start at `first_instance` (several phases in one series)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image = sitk.Cast(image, sitk.sitkInt16)
    series_uid = series_uid or "1.2.826.0.1.3680043.2.1125." + str(abs(hash(str(folder))) % 10**12)
    direction = image.GetDirection()
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    for k in range(image.GetDepth()):
        slice_ = image[:, :, k]
        position = image.TransformIndexToPhysicalPoint((0, 0, k))
        tags = {
            "0008|0060": modality,
            "0020|000e": series_uid,
            "0020|000d": series_uid + ".1",
            "0008|0018": f"{series_uid}.{k + first_instance}",
            "0020|0013": str(k + first_instance),
            "0020|0032": "\\".join(f"{v:.6f}" for v in position),
            "0020|0037": "\\".join(f"{v:.9f}" for v in (direction[0], direction[3], direction[6],
                                                        direction[1], direction[4], direction[7])),
            "0018|0050": f"{image.GetSpacing()[2]:.6f}",
            "0028|0030": f"{image.GetSpacing()[1]:.6f}\\{image.GetSpacing()[0]:.6f}",
        }
        tags.update((extra_tags(k) if callable(extra_tags) else extra_tags) or {})
        for key, value in tags.items():
            slice_.SetMetaData(key, value)
        writer.SetFileName(str(folder / f"{prefix}{k:04d}.dcm"))
        writer.Execute(slice_)
    return folder


def write_enhanced_dicom(phases: list[sitk.Image], path: Path, modality: str = "MR",
                         rescale: tuple[float, float] | None = None, temporal: str = "index",
                         shuffle_seed: int | None = 0, rr_interval_ms: float | None = None,
                         slice_position=None) -> Path:
    """Every phase (3D images on one grid) as frames of one enhanced multi-frame DICOM file,
    geometry in the functional groups as scanners write it; frames in a shuffled order.
    `rescale` (slope, intercept): stored values are (value - intercept) / slope. `temporal`:
    'index' (TemporalPositionIndex) or 'trigger' (NominalCardiacTriggerDelayTime). `slice_position(k)`: the
    ImagePositionPatient of slice k where it is not the grid's (e.g. a gantry tilt)."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.sequence import Sequence
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    first = phases[0]
    direction = np.asarray(first.GetDirection()).reshape(3, 3)
    spacing = first.GetSpacing()
    frames = [(t, k) for t in range(len(phases)) for k in range(first.GetDepth())]
    if shuffle_seed is not None:
        np.random.default_rng(shuffle_seed).shuffle(frames)
    slope, intercept = rescale or (1.0, 0.0)
    sop_class = "1.2.840.10008.5.1.4.1.1.4.1" if modality == "MR" else "1.2.840.10008.5.1.4.1.1.2.1"
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = sop_class, meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID = generate_uid(), generate_uid(), generate_uid()
    ds.Modality, ds.PatientID, ds.InstanceNumber = modality, "phantom", 1
    ds.Rows, ds.Columns, ds.NumberOfFrames = first.GetSize()[1], first.GetSize()[0], len(frames)
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    measures, orientation = Dataset(), Dataset()
    measures.PixelSpacing = [f"{spacing[1]:.6f}", f"{spacing[0]:.6f}"]
    measures.SliceThickness = f"{spacing[2]:.6f}"
    orientation.ImageOrientationPatient = [f"{v:.9f}" for v in (*direction[:, 0], *direction[:, 1])]
    shared = Dataset()
    shared.PixelMeasuresSequence, shared.PlaneOrientationSequence = Sequence([measures]), Sequence([orientation])
    if rescale:
        transform = Dataset()
        transform.RescaleSlope, transform.RescaleIntercept, transform.RescaleType = slope, intercept, "US"
        shared.PixelValueTransformationSequence = Sequence([transform])
    if rr_interval_ms:
        rr = Dataset()
        rr.RRIntervalTimeNominal = rr_interval_ms
        shared.CardiacSynchronizationSequence = Sequence([rr])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    per_frame, planes = [], []
    for t, k in frames:
        item, position, content = Dataset(), Dataset(), Dataset()
        where = slice_position(k) if slice_position else first.TransformIndexToPhysicalPoint((0, 0, k))
        position.ImagePositionPatient = [f"{v:.6f}" for v in where]
        item.PlanePositionSequence = Sequence([position])
        content.InStackPositionNumber = k + 1
        if temporal == "index":
            content.TemporalPositionIndex = t + 1
        else:
            sync = Dataset()
            sync.NominalCardiacTriggerDelayTime = 90.0 * t + 0.5 * k
            item.CardiacSynchronizationSequence = Sequence([sync])
        item.FrameContentSequence = Sequence([content])
        per_frame.append(item)
        stored = (sitk.GetArrayFromImage(phases[t])[k].astype(np.float64) - intercept) / slope
        planes.append(np.round(stored).astype(np.int16))
    ds.PerFrameFunctionalGroupsSequence = Sequence(per_frame)
    ds.PixelData = np.stack(planes).tobytes()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.save_as(path, enforce_file_format=True)
    return path
