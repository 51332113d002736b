"""Image files with sheared axes (a gantry-tilted CT converted without tilt correction) are read in their voxels'
true positions: ITK refuses a sheared NIfTI sform, or places it by its qform, and keeps an NRRD's shear in a
direction that is not orthonormal."""

import nibabel
import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel.cohort import FrameSource
from heartmodel.errors import InputError
from heartmodel.imageio import extract_frame, read_frame, read_image
from heartmodel.modality import read_frame_array
from imaging import TiltedBall

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def nifti_affine(ball: TiltedBall) -> np.ndarray:
    affine = np.eye(4)
    affine[:3, :3], affine[:3, 3] = ball.matrix, ball.origin
    return LPS_TO_RAS @ affine


def write_nifti(voxels: np.ndarray, ball: TiltedBall, path, qform: bool) -> None:
    """`voxels` in numpy (z, y, x) order, 3D or with time first."""
    data = np.moveaxis(voxels, range(voxels.ndim), range(voxels.ndim)[::-1])     # -> (x, y, z[, t])
    image = nibabel.Nifti1Image(data, None)
    image.set_sform(nifti_affine(ball), code=1)
    image.set_qform(nifti_affine(ball), code=1 if qform else 0)     # a qform cannot hold the shear
    nibabel.save(image, str(path))


def write_itk(ball: TiltedBall, path) -> None:
    image = sitk.Image(ball.image)
    image.SetDirection((ball.matrix / np.linalg.norm(ball.matrix, axis=0)).ravel().tolist())
    image.SetSpacing(np.linalg.norm(ball.matrix, axis=0).tolist())
    sitk.WriteImage(image, str(path))


@pytest.mark.parametrize("kind", ["nifti", "nifti_with_qform", "nrrd"])
def test_a_sheared_volume_lies_where_its_header_says(tmp_path, caplog, kind):
    ball = TiltedBall(15.0)
    if kind == "nrrd":
        path = tmp_path / "scan.nrrd"
        write_itk(ball, path)
    else:
        path = tmp_path / "scan.nii.gz"
        write_nifti(sitk.GetArrayFromImage(ball.image), ball, path, qform=kind == "nifti_with_qform")
    with caplog.at_level("WARNING"):
        read = read_image(path)
    assert "15.00 deg from right angles" in caplog.text
    ball.assert_read_in_place(read)


def test_a_sheared_time_series_and_label_map(tmp_path):
    """Every frame of a sheared 4D NIfTI in place; a label map keeps its labels (nearest neighbour)."""
    frames = [TiltedBall(10.0, offset=(0, 0, 0)), TiltedBall(10.0, offset=(3, -2, 1))]
    path = tmp_path / "cine.nii.gz"
    write_nifti(np.stack([sitk.GetArrayFromImage(f.image) for f in frames]), frames[0], path, qform=True)
    cine = read_image(path)
    assert cine.GetDimension() == 4 and cine.GetSize()[3] == 2
    for t, ball in enumerate(frames):
        ball.assert_read_in_place(extract_frame(cine, t))
    # one frame alone (what preprocessing and the modality detection read): the same voxels
    np.testing.assert_array_equal(sitk.GetArrayFromImage(read_frame(path, 1)),
                                  sitk.GetArrayFromImage(extract_frame(cine, 1)))
    np.testing.assert_array_equal(read_frame_array(FrameSource(str(path), 1)),
                                  sitk.GetArrayFromImage(extract_frame(cine, 1)))
    with pytest.raises(InputError, match="frame 2 requested, the image has 2 frame"):
        read_frame(path, 2)

    labels = tmp_path / "labels.nii.gz"
    write_nifti(np.where(sitk.GetArrayFromImage(frames[0].image) > 0, 3, 0).astype(np.uint8), frames[0], labels,
                qform=False)
    read = read_image(labels, labels=True)
    assert set(np.unique(sitk.GetArrayFromImage(read))) == {0, 3}
    frames[0].assert_read_in_place(read)


def test_axes_at_right_angles_are_read_as_they_are(tmp_path):
    ball = TiltedBall(0.0)
    path = tmp_path / "scan.nii.gz"
    write_nifti(sitk.GetArrayFromImage(ball.image), ball, path, qform=True)
    read = read_image(path)
    assert read.GetSize() == ball.image.GetSize()
    np.testing.assert_array_equal(sitk.GetArrayFromImage(read), sitk.GetArrayFromImage(ball.image))
    ball.assert_read_in_place(read)
