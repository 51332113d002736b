"""Reading and writing images with their physical geometry (ITK / LPS millimetres)."""

from __future__ import annotations

import gzip
import logging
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
from .shear import resample_sheared, shear_deg

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".nii.gz", ".nii", ".mha", ".mhd", ".nrrd", ".nhdr")


def is_image_file(path: str | os.PathLike) -> bool:
    name = Path(path).name.lower()
    return any(name.endswith(s) for s in IMAGE_SUFFIXES) and not name.startswith(".")


def read_image(path: str | os.PathLike, labels: bool = False) -> sitk.Image:
    """Read a 3D or 4D image file or a (single-phase) DICOM series folder, geometry kept. A file with sheared
    axes is resampled onto an orthogonal grid (`labels`: nearest neighbour, else linear)."""
    path = Path(path)
    if path.is_dir():
        return read_dicom_series(path)
    interpolator = _check_file(path, labels)
    if (sform := sheared_sform(path)) is not None:
        return _read_sheared_nifti(path, *sform, interpolator)
    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        raise InputError(f"{path}: {_unreadable(exc, 'unreadable or truncated image file')}") from None
    return _unsheared(image, path, interpolator)


def read_frame(path: str | os.PathLike, index: int = 0, labels: bool = False) -> sitk.Image:
    """Frame `index` of an image file (of a 4D file only that frame is read) or of a DICOM series folder, as a
    3D image in physical space; sheared axes resampled as by `read_image`."""
    path = Path(path)
    if path.is_dir():
        return read_dicom_series(path, index)
    interpolator = _check_file(path, labels)
    if (sform := sheared_sform(path)) is not None:
        return _read_sheared_nifti(path, *sform, interpolator, index)
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
        size = reader.GetSize()
        if len(size) == 4:
            if not 0 <= index < size[3]:
                raise InputError(f"{path}: frame {index} requested, the 4D image has {size[3]} frames")
            reader.SetExtractIndex([0, 0, 0, int(index)])
            reader.SetExtractSize([size[0], size[1], size[2], 0])
        elif index != 0:
            raise InputError(f"{path}: frame {index} requested from a 3D image")
        image = reader.Execute()
    except RuntimeError as exc:
        raise InputError(f"{path}: {_unreadable(exc, 'unreadable or truncated image file')}") from None
    return _unsheared(image, path, interpolator)


def _check_file(path: Path, labels: bool) -> int:
    """Refuse a missing or truncated file; the interpolator for resampling it (label maps: nearest neighbour)."""
    if not path.exists():
        raise InputError(f"{path}: file does not exist")
    if path.name.lower().endswith(".gz"):
        _check_gzip_complete(path)
    return sitk.sitkNearestNeighbor if labels else sitk.sitkLinear


def _unsheared(image: sitk.Image, path: Path, interpolator) -> sitk.Image:
    """ITK keeps the sheared axes of an NRRD or MetaImage file as a direction that is not orthonormal, which
    nothing downstream expects: resample it onto orthogonal axes."""
    if image.GetDimension() not in (3, 4):
        return image
    n = image.GetDimension()
    direction = np.asarray(image.GetDirection()).reshape(n, n)[:3, :3]
    if shear_deg(direction) <= SHEAR_TOLERANCE_DEG:
        return image
    matrix = direction * np.asarray(image.GetSpacing()[:3])
    origin = np.asarray(image.GetOrigin()[:3])
    frames = [image] if n == 3 else [extract_frame(image, t) for t in range(image.GetSize()[3])]
    _log_resampled(path, direction)
    resampled = [resample_sheared(f, matrix, origin, interpolator) for f in frames]
    return resampled[0] if n == 3 else sitk.JoinSeries(resampled)


SHEARED_HINT = ("its axes are not at right angles (a sheared grid, e.g. a gantry-tilted CT converted without tilt "
                "correction) and ITK cannot read it; give the DICOM series or a NIfTI file with the shear in its "
                "sform (both are resampled on reading), or resample it onto an orthogonal grid")
# ITK orthonormalises a NIfTI sform up to a few thousandths of a degree off right angles; beyond, it refuses the
# file or places it by the qform, which cannot hold a shear (voxels off by up to tan(tilt) x the stack's height).
# NRRD and MetaImage keep the shear in a direction that is not orthonormal.
SHEAR_TOLERANCE_DEG = 0.003


def _is_nifti(path: Path) -> bool:
    name = path.name.lower()
    return name.endswith((".nii", ".nii.gz"))


def sheared_sform(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """(index-to-LPS matrix, origin) of a NIfTI file whose sform's axes are not at right angles; else None."""
    path = Path(path)
    if not _is_nifti(path):
        return None
    import nibabel

    try:
        header = nibabel.load(str(path)).header
    except Exception:                                 # left to ITK to report
        return None
    if int(header["sform_code"]) <= 0:
        return None
    affine = np.diag([-1.0, -1.0, 1.0, 1.0]) @ header.get_sform()     # RAS -> LPS
    matrix = affine[:3, :3]
    if not np.all(np.isfinite(matrix)) or np.any(np.linalg.norm(matrix, axis=0) == 0):
        return None
    return (matrix, affine[:3, 3]) if shear_deg(matrix) > SHEAR_TOLERANCE_DEG else None


def _read_sheared_nifti(path: Path, matrix: np.ndarray, origin: np.ndarray, interpolator,
                        index: int | None = None) -> sitk.Image:
    """Every frame (`index` None: a 4D image for a 4D file) or frame `index`, resampled."""
    import nibabel

    proxy = nibabel.load(str(path)).dataobj
    shape = proxy.shape
    if len(shape) not in (3, 4):
        raise InputError(f"{path.name} is a {len(shape)}D image (size {shape}); "
                         "a 3D volume or a 4D time series is needed")
    count = 1 if len(shape) == 3 else shape[3]
    if index is not None and not 0 <= index < count:
        raise InputError(f"{path}: frame {index} requested, the image has {count} frame(s)")
    wanted = range(count) if index is None else [index]
    _log_resampled(path, matrix)
    resampled = []
    for t in wanted:
        data = np.asanyarray(proxy if len(shape) == 3 else proxy[..., t])
        if data.dtype == np.float64:
            data = data.astype(np.float32)            # scaled values (scl_slope), as ITK gives them
        voxels = sitk.GetImageFromArray(np.ascontiguousarray(data.transpose(2, 1, 0)))
        resampled.append(resample_sheared(voxels, matrix, origin, interpolator))
    return sitk.JoinSeries(resampled) if index is None and len(shape) == 4 else resampled[0]


def _log_resampled(path: Path, matrix: np.ndarray) -> None:
    log.warning("%s: its axes are %.2f deg from right angles (a gantry tilt?): resampled onto an orthogonal grid "
                "in the voxels' true positions", path, shear_deg(matrix))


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
    if not _is_nifti(Path(path)):
        return None
    import nibabel

    header = nibabel.load(str(path)).header
    ndim = int(header["dim"][0])
    return int(header["dim"][4]) if ndim >= 4 else None


class _ShearedNiftiHeader:
    """What discovery asks of a header, for a NIfTI file ITK cannot open (its voxels are read by nibabel)."""

    def __init__(self, path: Path):
        import nibabel

        header = nibabel.load(str(path)).header
        shape = list(header.get_data_shape())
        vector = header.get_intent()[0] == "vector" and len(shape) == 5
        self.components = shape.pop() if vector else 1
        while len(shape) > 3 and shape[-1] == 1:      # as ITK: a trailing single time point is no axis
            shape.pop()
        self.size = tuple(int(n) for n in shape)

    # SimpleITK's reader's names
    def GetSize(self):
        return self.size

    def GetDimension(self):
        return len(self.size)

    def GetNumberOfComponents(self):
        return self.components


def image_header(path: Path):
    """The header of an image file: size, dimension and values per voxel (ITK's reader, unread voxels)."""
    if sheared_sform(path) is not None:
        return _ShearedNiftiHeader(path)
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
    except RuntimeError as exc:
        raise InputError(f"{path}: {_unreadable(exc, 'unreadable image header')}") from None
    return reader


def check_image_layout(path: str | os.PathLike) -> int:
    """Refuse, from the header, a file that is neither a 3D volume nor a 4D time series of grey values;
    return its number of frames (the 4th dimension of a 4D file, else 1).
    Needed before counting frames: ITK reads a vector NIfTI (dim 5) as 3D, a 4D image with one frame."""
    path = Path(path)
    if path.is_dir():
        return 1
    header = image_header(path)
    if (components := header.GetNumberOfComponents()) != 1:
        raise InputError(f"{path.name} has {components} values per voxel (a vector, colour or complex image); "
                         "a scalar (grey-value) image is needed")
    if (dimension := header.GetDimension()) > 4:
        raise InputError(f"{path.name} is a {dimension}D image (size {header.GetSize()}); "
                         "a 3D volume or a 4D time series is needed")
    size = header.GetSize()
    return int(size[3]) if len(size) == 4 else 1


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
