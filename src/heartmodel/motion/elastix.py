"""Registration with elastix (itk-elastix), the authors' recipe: the default method (by default its
translation and affine stages on a 2x coarser grid, `prealign_coarsening`, and its samples drawn
only near the label maps' edges, `sample_band_mm`).

Kong & Shadden registered the processed segmentations with elastix: translation -> affine ->
B-spline, AdvancedMeanSquares, 256 iterations, final B-spline grid 18 voxels, the label maps
(myocardium, LA, LV, Ao as 100, 110, 120, 130: `registration.elastix_label_intensities`)
resampled to 0.8 x their finest spacing. Its B-spline field is smooth on the scale of its grid,
which carries the vessel stubs along with their valves where the labels show no edge. itk-elastix
(with ITK's Python modules, ~1.6 GB installed) is in requirements.txt; without it this method is
refused with a clear message.
"""

from __future__ import annotations

import importlib.util
import tempfile

import numpy as np
import SimpleITK as sitk

from .. import labels as lab
from ..errors import StageError

RECIPE_LABEL_INTENSITIES = {"LV_myocardium": 100.0, "LA": 110.0, "LV": 120.0, "Ao": 130.0}   # structure -> intensity


def itk_module():
    import itk   # loaded on first use: ITK's Python modules take ~12 s
    return itk


def elastix_available() -> bool:
    # find the module without loading it: ITK's Python modules take ~12 s to load
    try:
        return importlib.util.find_spec("itk") is not None and importlib.util.find_spec("itk.ElastixPython") is not None
    except ImportError:
        return False


RECIPE_PREALIGN_STAGES = ("translation", "affine")   # Kong & Shadden: translation -> affine -> B-spline


def elastix_registration(fixed: sitk.Image, moving: sitk.Image, is_label: bool, final_grid_voxels: int = 18,
                         iterations: int = 256, grid_factor: float = 0.8, seed: int = 1,
                         images: tuple[sitk.Image, sitk.Image] | None = None,
                         image_weight: float = 0.5, prealign_resolutions: int = 4,
                         prealign_coarsening: int = 1, initial: sitk.Image | None = None,
                         prealign_stages: tuple[str, ...] = RECIPE_PREALIGN_STAGES,
                         intensities: dict[str, float] | None = None, sample_band_mm: float = 0.0) -> sitk.Image:
    """The displacement (VectorFloat64, mm) on `fixed`'s grid sending fixed points into `moving`.

    `fixed` and `moving` share a grid (the cropped reference); label maps get the authors'
    intensities, images are used as they are. `images` (fixed, moving; on the same grid), with
    label maps: a second channel, the scans' intensities, registered with the labels by one
    transform (elastix's multi-metric registration, the metric weighted `image_weight`, the
    labels 1 - that). `prealign_resolutions`: pyramid levels of the translation and affine
    stages (4, elastix's default, is the recipe; 0 leaves both out, the B-spline alone).
    `prealign_coarsening` > 1: those two stages see the maps on a grid this many times coarser,
    in a first elastix run whose transform starts the B-spline's (1, the recipe: one run, one grid).
    `prealign_stages`: elastix's default maps run in turn before the B-spline (the recipe: translation,
    affine; `rigid` is elastix's Euler transform, no scaling or shear).
    `intensities`: label maps' structure -> intensity (MM-WHS names; the recipe's when None).
    `sample_band_mm` > 0, label maps alone: the B-spline draws its samples only within this of an
    edge of either map (a fixed-image mask), where a label map's mean squares has a gradient; 0 (the
    recipe): anywhere in the crop, where most samples fall inside a structure and carry nothing.
    The pre-alignment samples anywhere: masked, it doubled the synthetic heart's volume error.
    `initial`: a displacement (any grid over the same space) this function returned for another
    frame against the same fixed map (a warm start): elastix applies it first (an external ITK
    transform) and the B-spline alone, no translation or affine stage, finds what is left; the
    field returned is the two composed. One interpolation of `initial` per sample, where a chain
    of elastix transforms would evaluate every B-spline of the chain (1.4 x slower, measured).
    """
    if not elastix_available():
        raise StageError("registration.method 'elastix' needs itk-elastix (pip install itk-elastix)")
    itk = itk_module()

    spacing = grid_factor * min(fixed.GetSpacing())

    interpolator = sitk.sitkNearestNeighbor if is_label else sitk.sitkLinear
    sources = [tuple(label_intensities(im, intensities) if is_label else im for im in (fixed, moving))]
    if images is not None:
        sources.append(intensity_pair(*images))

    start = _on_fixed_grid(initial, fixed) if initial is not None else None

    def channels_on(step: float) -> list[tuple]:
        # every channel on a `step` mm grid: the first (labels) as they are interpolated, scans linearly
        return [tuple(_on_grid(im, fixed, step, interpolator if k == 0 else sitk.sitkLinear) for im in pair)
                for k, pair in enumerate(sources)]

    channels = channels_on(spacing)
    mask = None
    if sample_band_mm > 0 and is_label and images is None:
        mask = _to_itk(edge_band(sources[0], sample_band_mm))
    maps = dict(n_channels=len(channels), prealign_resolutions=prealign_resolutions, iterations=iterations,
                final_grid_voxels=final_grid_voxels, seed=seed, image_weight=image_weight)
    bspline = _parameter_maps(("bspline",), **maps, masked=mask is not None)   # the band: the B-spline's samples only
    prealign = tuple(prealign_stages) if prealign_resolutions > 0 else ()
    try:
        if start is not None:   # the B-spline alone, applied after the warm start's field
            transform = _run(channels, bspline, external=_itk_field_transform(start), mask=mask)
            transform = _last_map_alone(transform)
        elif prealign and (int(prealign_coarsening) > 1 or mask is not None):
            # a first run (on the coarser grid) whose transform starts the B-spline's; the chain is kept
            coarser = channels_on(spacing * int(prealign_coarsening)) if int(prealign_coarsening) > 1 else channels
            prealigned = _run(coarser, _parameter_maps(prealign, **maps))
            transform = _run(channels, bspline, prealigned, mask=mask)
        elif prealign:   # the recipe: one run, one grid
            transform = _run(channels, _parameter_maps(prealign + ("bspline",), **maps))
        else:
            transform = _run(channels, bspline, mask=mask)
        # transformix evaluates the whole chain on the reference grid at half its resolution
        # (the B-spline is smooth on the scale of its ~15 mm grid); it is interpolated after
        coarse = sitk.BinShrink(fixed, [2, 2, 2])
        for index in range(transform.GetNumberOfParameterMaps()):
            for key, value in _grid_parameters(coarse).items():
                transform.SetParameter(index, key, value)
        with tempfile.TemporaryDirectory() as scratch:   # transformix writes its field into a folder
            field = itk.transformix_deformation_field(channels[0][1], transform, output_directory=scratch + "/")
            values = np.array(itk.array_from_image(field), np.float64)
    except RuntimeError as exc:
        raise StageError(f"elastix failed: {str(exc).strip().splitlines()[-1][:300]}") from None
    if values.shape[:3] != tuple(reversed(coarse.GetSize())):
        raise StageError(f"transformix returned a field of shape {values.shape[:3]}, not the grid asked for")
    displacement = sitk.GetImageFromArray(values, isVector=True)
    displacement.CopyInformation(coarse)
    if start is not None:   # x -> x + u0(x) -> that + b(that): elastix applies its initial transform first
        start_coarse = _on_fixed_grid(start, coarse)
        displacement = start_coarse + sitk.Resample(displacement, coarse, sitk.DisplacementFieldTransform(
            sitk.Image(start_coarse)), sitk.sitkLinear, 0.0, sitk.sitkVectorFloat64, useNearestNeighborExtrapolator=True)
    return _on_fixed_grid(displacement, fixed)


def _on_fixed_grid(displacement: sitk.Image, fixed: sitk.Image) -> sitk.Image:
    # beyond the field's outer voxel centres the nearest values are kept
    return sitk.Resample(sitk.Cast(displacement, sitk.sitkVectorFloat64), fixed, sitk.Transform(), sitk.sitkLinear,
                         0.0, sitk.sitkVectorFloat64, useNearestNeighborExtrapolator=True)


def _to_itk(image: sitk.Image):
    out = itk_module().image_from_array(sitk.GetArrayFromImage(image))
    out.SetOrigin(image.GetOrigin())
    out.SetSpacing(image.GetSpacing())
    out.SetDirection(itk_module().matrix_from_array(np.asarray(image.GetDirection()).reshape(3, 3)))
    return out


def _on_grid(image: sitk.Image, reference: sitk.Image, step: float, interpolator: int):
    """`image` on an isotropic grid of `step` mm over the reference's extent, as an ITK image."""
    size = [int(np.ceil(n * s / step)) for n, s in zip(reference.GetSize(), reference.GetSpacing())]
    return _to_itk(sitk.Resample(image, size, sitk.Transform(), interpolator, reference.GetOrigin(), [step] * 3,
                                 reference.GetDirection(), 0.0, sitk.sitkFloat32))


def edge_band(maps: tuple[sitk.Image, sitk.Image], band_mm: float) -> sitk.Image:
    """1 within `band_mm` of a label edge of either map (same grid, as they lie), else 0."""
    near = None
    for values in maps:
        edges = sitk.Cast(sitk.GradientMagnitude(sitk.Cast(values, sitk.sitkFloat32)) > 0, sitk.sitkUInt8)
        distance = sitk.SignedMaurerDistanceMap(edges, insideIsPositive=False, squaredDistance=False,
                                                useImageSpacing=True)
        band = distance <= float(band_mm)
        near = band if near is None else (near | band)
    return near


def label_intensities(labels: sitk.Image, intensities: dict[str, float] | None = None) -> sitk.Image:
    """The label map as elastix registers it: each structure its intensity (the recipe's by default;
    others background), float32."""
    a = sitk.GetArrayViewFromImage(labels)
    values = np.zeros(a.shape, np.float32)
    for name, intensity in (RECIPE_LABEL_INTENSITIES if intensities is None else intensities).items():
        values[a == lab.MMWHS_LABELS[name]] = float(intensity)
    out = sitk.GetImageFromArray(values)
    out.CopyInformation(labels)
    return out


def _parameter_maps(names: tuple[str, ...], n_channels: int, prealign_resolutions: int, iterations: int,
                    final_grid_voxels: int, seed: int, image_weight: float, masked: bool = False):
    parameters = itk_module().ParameterObject.New()
    for name in names:
        pm = parameters.GetDefaultParameterMap(name)
        if name != "bspline":
            pm["NumberOfResolutions"] = [str(int(prealign_resolutions))]
        pm["RandomSeed"] = [str(int(seed))]
        pm["WriteResultImage"] = ["false"]     # the warped image is not used: ~1/3 of the time
        if masked:   # random voxels among the mask's (random coordinates would rarely land in a thin band)
            pm["ImageSampler"] = ["RandomSparseMask"]
            pm["ErodeMask"] = ["false"]        # a band of a few mm: eroded per level it would vanish
        if name == "bspline":
            pm["Registration"] = ["MultiResolutionRegistration"]
            pm["Metric"] = ["AdvancedMeanSquares"]
            pm["MaximumNumberOfIterations"] = [str(int(iterations))]
            pm["FinalGridSpacingInPhysicalUnits"] = []
            pm["MaximumNumberOfSamplingAttempts"] = ["4"]
            pm["FinalGridSpacingInVoxels"] = [str(int(final_grid_voxels))]
            pm["FinalBSplineInterpolationOrder"] = ["2"]
        if n_channels > 1:   # one metric (and sampler, pyramid, interpolator) per channel
            pm["Registration"] = ["MultiMetricMultiResolutionRegistration"]
            for key in ("Metric", "ImageSampler", "Interpolator", "FixedImagePyramid", "MovingImagePyramid"):
                pm[key] = list(pm[key][:1]) * n_channels
            pm["Metric0Weight"] = [repr(1.0 - float(image_weight))]
            pm["Metric1Weight"] = [repr(float(image_weight))]
        parameters.AddParameterMap(pm)
    return parameters


def _itk_field_transform(displacement: sitk.Image):
    itk = itk_module()
    field = itk.image_from_array(sitk.GetArrayFromImage(displacement).astype(np.float64), is_vector=True)
    field.SetOrigin(displacement.GetOrigin())
    field.SetSpacing(displacement.GetSpacing())
    field.SetDirection(itk.matrix_from_array(np.asarray(displacement.GetDirection()).reshape(3, 3)))
    transform = itk.DisplacementFieldTransform[itk.D, 3].New()
    transform.SetDisplacementField(field)
    return transform


def _last_map_alone(transform):
    """The last parameter map of `transform`, without the initial transform it refers to."""
    alone = itk_module().ParameterObject.New()
    alone.AddParameterMap(transform.GetParameterMap(transform.GetNumberOfParameterMaps() - 1))
    alone.SetParameter(0, "InitialTransformParameterFileName", "NoInitialTransform")
    return alone


def _run(channels: list[tuple], parameters, initial=None, external=None, mask=None):
    """One elastix run over (fixed, moving) channel pairs; its transform parameter object (with
    `initial`'s maps ahead of its own when given)."""
    method = itk_module().ElastixRegistrationMethod.New(*channels[0])
    for fixed_channel, moving_channel in channels[1:]:
        method.AddFixedImage(fixed_channel)
        method.AddMovingImage(moving_channel)
    method.SetParameterObject(parameters)
    if mask is not None:   # samples drawn only where it is 1
        method.SetFixedMask(mask)
    if initial is not None:
        method.SetInitialTransformParameterObject(initial)
    if external is not None:   # an ITK transform elastix applies before its own
        method.SetExternalInitialTransform(external)
    method.SetLogToConsole(False)
    method.UpdateLargestPossibleRegion()
    return method.GetTransformParameterObject()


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
