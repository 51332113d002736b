"""Registration with elastix (itk-elastix), the authors' recipe: the default method.

Kong & Shadden registered the processed segmentations with elastix: translation -> affine ->
B-spline, AdvancedMeanSquares, 256 iterations, final B-spline grid 18 voxels, the label maps
(myocardium, LA, LV, Ao as 100, 110, 120, 130) resampled to 0.8 x their finest spacing. Its
B-spline field is smooth on the scale of its grid, which carries the vessel stubs along with
their valves where the labels show no edge. itk-elastix (with ITK's Python modules, ~1.6 GB
installed) is in requirements.txt; without it this method is refused with a clear message.
"""

from __future__ import annotations

import importlib.util
import tempfile

import numpy as np
import SimpleITK as sitk

from .. import labels as lab
from ..errors import StageError

LABEL_INTENSITIES = ((lab.LV_MYO, 100.0), (lab.LA, 110.0), (lab.LV, 120.0), (lab.AO, 130.0))


def elastix_available() -> bool:
    # find the module without loading it: ITK's Python modules take ~12 s to load
    try:
        return importlib.util.find_spec("itk") is not None and importlib.util.find_spec("itk.ElastixPython") is not None
    except ImportError:
        return False


def elastix_displacement(fixed: sitk.Image, moving: sitk.Image, is_label: bool, final_grid_voxels: int = 18,
                         iterations: int = 256, grid_factor: float = 0.8, seed: int = 1,
                         images: tuple[sitk.Image, sitk.Image] | None = None,
                         image_weight: float = 0.5, prealign_resolutions: int = 4) -> sitk.Image:
    """Displacement (VectorFloat64, mm) on `fixed`'s grid sending fixed points into `moving`.

    `fixed` and `moving` share a grid (the cropped reference); label maps get the authors'
    intensities, images are used as they are. `images` (fixed, moving; on the same grid), with
    label maps: a second channel, the scans' intensities, registered with the labels by one
    transform (elastix's multi-metric registration, the metric weighted `image_weight`, the
    labels 1 - that). `prealign_resolutions`: pyramid levels of the translation and affine
    stages (4, elastix's default, is the recipe; 0 leaves both out, the B-spline alone).
    """
    if not elastix_available():
        raise StageError("registration.method 'elastix' needs itk-elastix (pip install itk-elastix)")
    import itk

    spacing = grid_factor * min(fixed.GetSpacing())
    size = [int(np.ceil(n * s / spacing)) for n, s in zip(fixed.GetSize(), fixed.GetSpacing())]
    interpolator = sitk.sitkNearestNeighbor if is_label else sitk.sitkLinear

    def to_itk(resampled: sitk.Image):
        out = itk.image_from_array(sitk.GetArrayFromImage(resampled))
        out.SetOrigin(resampled.GetOrigin())
        out.SetSpacing(resampled.GetSpacing())
        out.SetDirection(itk.matrix_from_array(np.asarray(resampled.GetDirection()).reshape(3, 3)))
        return out

    def converted(image: sitk.Image):
        return to_itk(sitk.Resample(image, size, sitk.Transform(), sitk.sitkLinear, fixed.GetOrigin(),
                                    [spacing] * 3, fixed.GetDirection(), 0.0, sitk.sitkFloat32))

    def prepared(image: sitk.Image):
        if is_label:
            a = sitk.GetArrayViewFromImage(image)
            values = np.zeros(a.shape, np.float32)
            for label, intensity in LABEL_INTENSITIES:
                values[a == label] = intensity
            source = sitk.GetImageFromArray(values)
            source.CopyInformation(image)
        else:
            source = sitk.Cast(image, sitk.sitkFloat32)
        resampled = sitk.Resample(source, size, sitk.Transform(), interpolator, fixed.GetOrigin(), [spacing] * 3,
                                  fixed.GetDirection(), 0.0, sitk.sitkFloat32)
        return to_itk(resampled)

    fixed_itk = prepared(fixed)
    moving_itk = prepared(moving)
    channels = [(fixed_itk, moving_itk)]
    if images is not None:
        channels.append(tuple(converted(im) for im in intensity_pair(*images)))
    parameters = itk.ParameterObject.New()
    stages = ("translation", "affine", "bspline") if prealign_resolutions > 0 else ("bspline",)
    for name in stages:
        pm = parameters.GetDefaultParameterMap(name)
        if name != "bspline":
            pm["NumberOfResolutions"] = [str(int(prealign_resolutions))]
        pm["RandomSeed"] = [str(int(seed))]
        pm["WriteResultImage"] = ["false"]     # the warped image is not used: ~1/3 of the time
        if name == "bspline":
            pm["Registration"] = ["MultiResolutionRegistration"]
            pm["Metric"] = ["AdvancedMeanSquares"]
            pm["MaximumNumberOfIterations"] = [str(int(iterations))]
            pm["FinalGridSpacingInPhysicalUnits"] = []
            pm["MaximumNumberOfSamplingAttempts"] = ["4"]
            pm["FinalGridSpacingInVoxels"] = [str(int(final_grid_voxels))]
            pm["FinalBSplineInterpolationOrder"] = ["2"]
        if len(channels) > 1:   # one metric (and sampler, pyramid, interpolator) per channel
            pm["Registration"] = ["MultiMetricMultiResolutionRegistration"]
            for key in ("Metric", "ImageSampler", "Interpolator", "FixedImagePyramid", "MovingImagePyramid"):
                pm[key] = list(pm[key][:1]) * len(channels)
            pm["Metric0Weight"] = [repr(1.0 - float(image_weight))]
            pm["Metric1Weight"] = [repr(float(image_weight))]
        parameters.AddParameterMap(pm)
    try:
        method = itk.ElastixRegistrationMethod.New(fixed_itk, moving_itk)
        for fixed_channel, moving_channel in channels[1:]:
            method.AddFixedImage(fixed_channel)
            method.AddMovingImage(moving_channel)
        method.SetParameterObject(parameters)
        method.SetLogToConsole(False)
        method.UpdateLargestPossibleRegion()
        transform = method.GetTransformParameterObject()
        # transformix evaluates the whole chain on the reference grid at half its resolution
        # (the B-spline is smooth on the scale of its ~15 mm grid); it is interpolated after
        coarse = sitk.BinShrink(fixed, [2, 2, 2])
        for index in range(transform.GetNumberOfParameterMaps()):
            for key, value in _grid_parameters(coarse).items():
                transform.SetParameter(index, key, value)
        with tempfile.TemporaryDirectory() as scratch:   # transformix writes its field into a folder
            field = itk.transformix_deformation_field(moving_itk, transform, output_directory=scratch + "/")
            values = np.array(itk.array_from_image(field), np.float64)
    except RuntimeError as exc:
        raise StageError(f"elastix failed: {str(exc).strip().splitlines()[-1][:300]}") from None
    if values.shape[:3] != tuple(reversed(coarse.GetSize())):
        raise StageError(f"transformix returned a field of shape {values.shape[:3]}, not the grid asked for")
    displacement = sitk.GetImageFromArray(values, isVector=True)
    displacement.CopyInformation(coarse)
    # beyond the coarse grid's outer voxel centres the nearest values are kept
    return sitk.Resample(displacement, fixed, sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkVectorFloat64,
                         useNearestNeighborExtrapolator=True)


def intensity_pair(fixed: sitk.Image, moving: sitk.Image) -> tuple[sitk.Image, sitk.Image]:
    """Both scans scaled alike, the fixed one's 1st-99th percentiles to [0, 100] (the label
    channel's range): one mapping, so a voxel's change of intensity between frames is kept."""
    lo, hi = np.percentile(sitk.GetArrayViewFromImage(fixed), [1, 99])
    if hi <= lo:
        raise StageError("the reference scan is constant around the heart: no image to register")
    scale = 100.0 / float(hi - lo)
    return tuple(sitk.Clamp((sitk.Cast(im, sitk.sitkFloat32) - float(lo)) * scale, sitk.sitkFloat32, 0.0, 100.0)
                 for im in (fixed, moving))


def _grid_parameters(image: sitk.Image) -> dict[str, list[str]]:
    """An image grid as elastix parameters (its Direction is stored column by column)."""
    column_major = np.asarray(image.GetDirection()).reshape(3, 3).T.ravel()
    return {"Size": [str(n) for n in image.GetSize()], "Index": ["0", "0", "0"],
            "Spacing": [repr(float(v)) for v in image.GetSpacing()],
            "Origin": [repr(float(v)) for v in image.GetOrigin()],
            "Direction": [repr(float(v)) for v in column_major], "UseDirectionCosines": ["true"]}
