"""Reading and writing images with their physical geometry (ITK / LPS millimetres)."""

from __future__ import annotations

import gzip
import os
import zlib
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from .atomic import atomic_path
from .dicomio import dicom_series_ids  # noqa: F401  (re-exported)
from .dicomio import modality as dicom_modality  # noqa: F401
from .dicomio import read_series as read_dicom_series
from .errors import InputError, itk_message

IMAGE_SUFFIXES = (".nii.gz", ".nii", ".mha", ".mhd", ".nrrd", ".nhdr")


def is_image_file(path: str | os.PathLike) -> bool:
    name = Path(path).name.lower()
    return any(name.endswith(s) for s in IMAGE_SUFFIXES) and not name.startswith(".")


def read_image(path: str | os.PathLike) -> sitk.Image:
    """Read a 3D or 4D image file or a (single-phase) DICOM series folder, geometry kept."""
    path = Path(path)
    if path.is_dir():
        return read_dicom_series(path)
    if not path.exists():
        raise InputError(f"{path}: file does not exist")
    if path.name.lower().endswith(".gz"):
        _check_gzip_complete(path)
    try:
        return sitk.ReadImage(str(path))
    except RuntimeError as exc:
        raise InputError(f"{path}: {_unreadable(exc, 'unreadable or truncated image file')}") from None


SHEARED_HINT = ("its axes are not at right angles (a sheared affine, e.g. a gantry-tilted CT converted without tilt "
                "correction); give the DICOM series (a tilt is corrected on reading) or resample it onto an "
                "orthogonal grid")


def _unreadable(exc: RuntimeError, what: str) -> str:
    message = itk_message(exc)
    return f"{SHEARED_HINT} ({message})" if "orthonormal" in message else f"{what} ({message})"


def _check_gzip_complete(path: Path) -> None:
    """ITK pads a truncated .gz stream with zeros instead of failing: check the stream ends."""
    try:
        with gzip.open(path, "rb") as stream:
            while stream.read(1 << 24):
                pass
    except (EOFError, OSError, zlib.error) as exc:
        raise InputError(f"{path}: unreadable or truncated compressed file ({exc})") from None


def nifti_time_points(path: str | os.PathLike) -> int | None:
    """Length of the 4th axis of a NIfTI file from its header (ITK hides a singleton 4th axis)."""
    name = Path(path).name.lower()
    if not (name.endswith(".nii") or name.endswith(".nii.gz")):
        return None
    import nibabel

    header = nibabel.load(str(path)).header
    ndim = int(header["dim"][0])
    return int(header["dim"][4]) if ndim >= 4 else None


def _header(path: Path) -> sitk.ImageFileReader:
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
    except RuntimeError as exc:
        raise InputError(f"{path}: {_unreadable(exc, 'unreadable image header')}") from None
    return reader


def image_frame_count(path: str | os.PathLike) -> int:
    """Number of time frames: 4th dimension of a 4D file, else 1 (header only)."""
    path = Path(path)
    if path.is_dir():
        return 1
    size = _header(path).GetSize()
    return int(size[3]) if len(size) == 4 else 1


def check_image_layout(path: str | os.PathLike) -> None:
    """Refuse, from the header, a file that is neither a 3D volume nor a 4D time series of grey values.
    Needed before counting frames: ITK reads a vector NIfTI (dim 5) as 3D, a 4D image with one frame."""
    path = Path(path)
    if path.is_dir():
        return
    header = _header(path)
    if (components := header.GetNumberOfComponents()) != 1:
        raise InputError(f"{path.name} has {components} values per voxel (a vector, colour or complex image); "
                         "a scalar (grey-value) image is needed")
    if (dimension := header.GetDimension()) > 4:
        raise InputError(f"{path.name} is a {dimension}D image (size {header.GetSize()}); "
                         "a 3D volume or a 4D time series is needed")


def extract_frame(image: sitk.Image, index: int) -> sitk.Image:
    """Frame `index` of a 4D image as a 3D image, or the image itself when 3D."""
    if image.GetDimension() == 3:
        if index != 0:
            raise InputError(f"frame {index} requested from a 3D image")
        return image
    if image.GetDimension() != 4:
        raise InputError(f"image is {image.GetDimension()}D; a 3D volume (or a 4D time series) is needed")
    size = list(image.GetSize())
    if index >= size[3]:
        raise InputError(f"frame {index} requested, 4D image has {size[3]} frames")
    size[3] = 0
    return sitk.Extract(image, size, [0, 0, 0, index])


def validate_volume(image: sitk.Image, what: str,
                    min_size: int = 8, spacing_range_mm: tuple[float, float] = (0.05, 20.0),
                    max_voxels: int = 2_000_000_000) -> None:
    """Refuse 2D images, single slices, absurd spacings/sizes and non-finite values."""
    if image.GetDimension() != 3:
        raise InputError(f"{what}: image is {image.GetDimension()}D; a 3D volume is needed")
    size = image.GetSize()
    if min(size) < min_size:
        raise InputError(f"{what}: image size {size} is too thin (a single slice or 2D image?); "
                         f"at least {min_size} voxels per axis are needed")
    if int(np.prod(size)) > max_voxels:
        raise InputError(f"{what}: image size {size} is absurdly large")
    spacing = image.GetSpacing()
    lo, hi = spacing_range_mm
    if not all(lo <= s <= hi for s in spacing):
        raise InputError(f"{what}: voxel spacing {tuple(round(s, 4) for s in spacing)} mm is outside "
                         f"the plausible range [{lo}, {hi}] mm")
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    if abs(abs(np.linalg.det(direction)) - 1.0) > 1e-3:
        raise InputError(f"{what}: direction matrix is not orthonormal")
    array = sitk.GetArrayViewFromImage(image)
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise InputError(f"{what}: image contains NaN or infinite values")


def write_image(image: sitk.Image, path: str | os.PathLike, compress: bool = True) -> None:
    with atomic_path(path) as tmp:
        sitk.WriteImage(image, str(tmp), compress)


def same_grid(a: sitk.Image, b: sitk.Image, tol: float = 1e-4) -> bool:
    return (a.GetSize() == b.GetSize()
            and np.allclose(a.GetSpacing(), b.GetSpacing(), atol=tol)
            and np.allclose(a.GetOrigin(), b.GetOrigin(), atol=tol * 10)
            and np.allclose(a.GetDirection(), b.GetDirection(), atol=tol))


def index_points(image: sitk.Image, index_zyx: np.ndarray) -> np.ndarray:
    """Physical (LPS mm) points of voxel indices given in numpy (z, y, x) order, e.g. from
    np.argwhere on the image's array; honours the grid direction."""
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    index = np.asarray(index_zyx, float).reshape(-1, 3)[:, ::-1]
    return np.asarray(image.GetOrigin()) + (index * np.asarray(image.GetSpacing())) @ direction.T
