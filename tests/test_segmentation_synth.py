"""Domain randomisation and training-slice sampling."""

import numpy as np
import SimpleITK as sitk

from heartmodel import labels as L
from heartmodel.segmentation.dataset import OUTSIDE, SampleParams, Source, classes_from_mmwhs, sample_slice
from heartmodel.segmentation.synth import (BLOOD_CLASSES, MYO_CLASS, SynthParams, _tie_blood, intensity_augment,
                                          synthesise, thick_slices)
from heartmodel.segmentation.toy import toy_heart_image, toy_heart_labels
from imaging import rotation


def slice_classes(seed=0):
    labels = toy_heart_labels(size=(48, 44, 1), spacing=(3.0, 3.0, 3.0), seed=seed)
    return sitk.GetArrayFromImage(classes_from_mmwhs(labels))[0]


def test_synthetic_image_range_shape_and_reproducibility():
    classes = slice_classes()
    a = synthesise(classes, np.random.default_rng(5))
    b = synthesise(classes, np.random.default_rng(5))
    c = synthesise(classes, np.random.default_rng(6))
    assert a.shape == classes.shape and a.dtype == np.float32
    assert a.min() >= -1.0 and a.max() <= 1.0
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_tied_blood_gives_every_cavity_one_intensity_and_a_distinct_myocardium():
    params = SynthParams(dark_blood_probability=0.0)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        means = rng.uniform(0.0, 1.0, L.N_CLASSES + 3)
        _tie_blood(means, rng, params)
        blood = means[BLOOD_CLASSES]
        assert np.ptp(blood) < 0.25 and blood.mean() > 0.4  # one bright blood intensity (+ small jitter)
        assert abs(means[MYO_CLASS] - blood.mean()) > params.min_myo_contrast - 0.05


def test_random_contrasts_differ_between_draws():
    classes = slice_classes()
    means = np.array([[synthesise(classes, np.random.default_rng(s))[classes == c].mean()
                       for c in (MYO_CLASS, 3)] for s in range(8)])
    assert means[:, 0].std() > 0.1 and means[:, 1].std() > 0.1


def test_intensity_augment_keeps_padding():
    image = np.full((20, 20), -1.0, np.float32)
    image[5:15, 5:15] = 0.3
    out = intensity_augment(image, np.random.default_rng(0))
    assert (out[:5] == -1.0).all() and out.min() >= -1.0 and out.max() <= 1.0


def test_sampled_slices_have_labels_images_and_padding_outside_the_source():
    labels = toy_heart_labels(size=(30, 28, 24), spacing=(3.0, 3.2, 3.5), direction=rotation((1, 2, 3), 27.0))
    source = Source("toy", classes_from_mmwhs(labels), None)
    rng = np.random.default_rng(1)
    params = SampleParams(size=64, crop=0, spacing_mm=(2.0, 2.5), foreground_probability=1.0)
    seen = set()
    for view in ("axial", "coronal", "sagittal"):
        image, classes = sample_slice(source, view, rng, params, SynthParams())
        assert image.shape == classes.shape == (64, 64)
        assert classes.max() < L.N_CLASSES and OUTSIDE not in classes
        assert (classes > 0).any()
        seen |= set(np.unique(classes).tolist())
    assert {3} <= seen  # the LV is always hit by foreground slices of this toy heart
    # a slice wider than the source grid: the part outside is padding (-1) and background
    wide = SampleParams(size=64, crop=0, spacing_mm=(4.0, 4.0), foreground_probability=1.0, shift_mm=0.0)
    image, classes = sample_slice(source, "axial", np.random.default_rng(2), wide,
                                  SynthParams(padding_probability=0.0))
    assert (image == -1.0).mean() > 0.2


def test_real_image_is_used_when_asked():
    labels = toy_heart_labels(size=(30, 28, 24), spacing=(3.0, 3.2, 3.5))
    image = toy_heart_image(labels, "CT")
    normalised = sitk.Clamp(image, sitk.sitkFloat32, -750.0, 750.0) / 750.0
    source = Source("toy", classes_from_mmwhs(labels), normalised)
    params = SampleParams(size=48, crop=0, spacing_mm=(2.0, 2.0), real_image_probability=1.0, rotation_deg=0.0)
    synth = SynthParams(blur_px=(0.0, 0.0), bias_amplitude=(0.0, 0.0), noise_std=(0.0, 0.0), gamma_log_std=0.0)
    img, classes = sample_slice(source, "axial", np.random.default_rng(3), params, synth)
    # contrast CT: LV blood (380 HU) brighter than myocardium (80 HU)
    assert img[classes == 3].mean() > img[classes == 1].mean() + 0.2


def test_fat_shell_hugs_the_heart_and_is_nearly_as_bright_as_blood_when_asked():
    from scipy import ndimage

    classes = slice_classes()
    heart = classes > 0
    ring = ndimage.binary_dilation(heart, iterations=1) & ~heart   # the background pixels touching the heart
    flat = dict(texture_std=(0.0, 0.0), blur_px=(0.0, 0.0), bias_amplitude=(0.0, 0.0), noise_std=(0.0, 0.0),
                gamma_log_std=0.0, low_percentile=(0.0, 0.0), high_percentile=(100.0, 100.0),
                padding_probability=0.0, tied_blood_probability=1.0, dark_blood_probability=0.0)

    def shelled(ratio):
        return SynthParams(**flat, fat_shell_probability=1.0, fat_shell_px=(6.0, 6.0), fat_bright_probability=1.0,
                           fat_bright_ratio=(ratio, ratio))

    for seed in range(6):
        dim, bright = (synthesise(classes, np.random.default_rng(seed), shelled(r)) for r in (0.55, 0.9))
        assert np.ptp(bright[ring]) < 1e-5          # one tissue all round the heart, whatever lies beyond
        blood = bright[np.isin(classes, BLOOD_CLASSES)].mean()
        assert dim[ring][0] < bright[ring][0] < blood  # its intensity a fraction of the blood's
    # without it the pixels round the heart belong to several random background tissues
    bare = [np.ptp(synthesise(classes, np.random.default_rng(s), SynthParams(**flat, fat_shell_probability=0.0))[ring])
            for s in range(6)]
    assert max(bare) > 0.05


def _edge_width(profile: np.ndarray) -> int:
    """Pixels of a 0 -> 1 step profile strictly between 0.05 and 0.95."""
    return int(np.count_nonzero((profile > 0.05) & (profile < 0.95)))


def test_thick_slices_blur_across_the_slices_only():
    image = np.zeros((96, 96), np.float32)
    image[:, 48:] = 1.0  # a step along the columns
    across = thick_slices(image, 8.0, 90.0, 0.3)   # the slices' rows run across the step
    along = thick_slices(image, 8.0, 0.0, 0.3)     # ... along it
    assert across.shape == image.shape and across.dtype == image.dtype
    assert 8 <= _edge_width(across[48]) <= 17      # a ramp: box mean + interpolation over ~2 slices
    assert _edge_width(along[48]) <= 2             # sharp: each slice holds one side of the step
    assert np.allclose(thick_slices(np.full((40, 40), 0.25, np.float32), 6.0, 33.0, 0.5), 0.25, atol=1e-5)
    assert np.array_equal(thick_slices(image, 1.0, 30.0, 0.0), image)  # thinner than a pixel: unchanged


def test_thick_slice_samples_keep_their_labels_and_off_means_the_samples_of_before():
    labels = toy_heart_labels(size=(30, 28, 24), spacing=(3.0, 3.2, 3.5))
    source = Source("toy", classes_from_mmwhs(labels), None)
    params = SampleParams(size=64, crop=0, spacing_mm=(1.5, 1.5), foreground_probability=1.0)
    plain = sample_slice(source, "axial", np.random.default_rng(4), params, SynthParams())
    off = sample_slice(source, "axial", np.random.default_rng(4), params,
                       SynthParams(thick_slice_probability=0.0, thick_slice_mm=(8.0, 9.0)))
    thick = sample_slice(source, "axial", np.random.default_rng(4), params,
                         SynthParams(thick_slice_probability=1.0, thick_slice_mm=(8.0, 9.0)))
    assert np.array_equal(plain[0], off[0]) and np.array_equal(plain[1], off[1])
    assert np.array_equal(plain[1], thick[1])
    assert thick[0].min() >= -1.0 and thick[0].max() <= 1.0
    # Thick slices smooth the image: less pixel-to-pixel variation than the same sample without.
    assert np.abs(np.diff(thick[0], axis=0)).mean() + np.abs(np.diff(thick[0], axis=1)).mean() < \
        0.8 * (np.abs(np.diff(plain[0], axis=0)).mean() + np.abs(np.diff(plain[0], axis=1)).mean())
