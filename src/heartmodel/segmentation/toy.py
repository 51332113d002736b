"""A tiny heart-like label map from ellipsoids and tubes, for tests and quick development.

Not anatomy: just the seven structures in roughly the right places (LPS mm), so that code that
needs "a label map with LV, LA, Ao..." can make one in milliseconds on any grid.
"""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from .. import labels as L


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def toy_heart_labels(size=(48, 44, 40), spacing=(3.0, 3.2, 3.5), direction=None, origin=None,
                     seed: int = 0, values=tuple(L.CLASS_TO_LABEL)) -> sitk.Image:
    """MM-WHS label map (UInt16; `values` remaps class indices 0..7) on the given grid."""
    rng = np.random.default_rng(seed)
    direction = np.eye(3) if direction is None else np.asarray(direction, float).reshape(3, 3)
    spacing = np.asarray(spacing, float)
    size = np.asarray(size)
    if origin is None:  # centre the grid on the heart
        origin = -direction @ (spacing * (size - 1) / 2.0)
    image = sitk.Image([int(s) for s in size], sitk.sitkUInt16)
    image.SetSpacing(spacing.tolist())
    image.SetDirection(direction.ravel().tolist())
    image.SetOrigin(np.asarray(origin, float).tolist())
    idx = np.indices(size[::-1]).reshape(3, -1)[::-1].T  # (x, y, z) index per voxel, array order
    p = np.asarray(origin) + (idx * spacing) @ direction.T
    jitter = lambda: 1.0 + rng.uniform(-0.1, 0.1)  # noqa: E731

    long_axis = _unit([0.6, -0.6, -0.45])            # base -> apex: anterior, left, inferior
    septal = _unit([-0.7, -0.7, 0.0])
    base = np.array([0.0, 5.0, 10.0]) + rng.uniform(-4, 4, 3)

    def ellipsoid(centre, axis, semi_long, semi_short):
        d = p - centre
        along = d @ axis
        perp = np.linalg.norm(d - np.outer(along, axis), axis=1)
        return (along / semi_long) ** 2 + (perp / semi_short) ** 2 <= 1.0

    def tube(start, end, radius):
        seg = end - start
        t = np.clip((p - start) @ seg / seg.dot(seg), 0.0, 1.0)
        return np.linalg.norm(p - (start + np.outer(t, seg)), axis=1) <= radius

    lv_len, lv_r = 40.0 * jitter(), 22.0 * jitter()
    lv_c = base + lv_len * long_axis
    lv = ellipsoid(lv_c, long_axis, lv_len, lv_r)
    myo = ellipsoid(lv_c, long_axis, lv_len + 9.0, lv_r + 9.0)
    rv = ellipsoid(lv_c + 24.0 * septal - 5.0 * long_axis, long_axis, 45.0 * jitter(), 28.0 * jitter())
    la = ellipsoid(base + np.array([5.0, 28.0, 12.0]), _unit([1, 0, 0]), 26.0 * jitter(), 18.0 * jitter())
    ra = ellipsoid(base + np.array([-38.0, 15.0, 2.0]), _unit([0, 0, 1]), 26.0 * jitter(), 20.0 * jitter())
    ao = tube(base + np.array([-8.0, -6.0, -4.0]), base + np.array([-14.0, -12.0, 60.0]), 12.0 * jitter())
    pa = tube(lv_c + 24.0 * septal - 40.0 * long_axis, base + np.array([20.0, 10.0, 45.0]), 11.0 * jitter())

    classes = np.zeros(len(p), np.uint8)
    # priority as in a real label map: later assignments only fill what is still free
    for cls, mask in ((3, lv), (6, ao), (1, myo), (2, la), (5, rv), (7, pa), (4, ra)):
        classes[mask & (classes == 0)] = cls
    table = np.asarray(values, np.uint16)
    image = sitk.GetImageFromArray(table[classes].reshape(size[::-1]))
    image.SetSpacing(spacing.tolist())
    image.SetDirection(direction.ravel().tolist())
    image.SetOrigin(np.asarray(origin, float).tolist())
    return image


def toy_heart_image(labels: sitk.Image, contrast: str = "CT", seed: int = 0) -> sitk.Image:
    """A crude image for a toy label map: CT-like HU or MR-like values, blurred, with noise."""
    rng = np.random.default_rng(seed)
    array = sitk.GetArrayViewFromImage(labels)
    if contrast == "CT":
        lookup = {0: -100.0, L.LV_MYO: 80.0, L.LA: 350.0, L.LV: 380.0, L.RA: 260.0, L.RV: 260.0,
                  L.AO: 380.0, L.PA: 260.0}
        noise = 20.0
    else:
        lookup = {0: 120.0, L.LV_MYO: 80.0, L.LA: 420.0, L.LV: 450.0, L.RA: 430.0, L.RV: 440.0,
                  L.AO: 460.0, L.PA: 430.0}
        noise = 25.0
    out = np.zeros(array.shape, np.float32)
    for value, intensity in lookup.items():
        out[array == value] = intensity
    image = sitk.GetImageFromArray(out)
    image.CopyInformation(labels)
    image = sitk.SmoothingRecursiveGaussian(image, float(min(labels.GetSpacing())))
    noisy = sitk.GetArrayFromImage(image) + rng.normal(0.0, noise, out.shape).astype(np.float32)
    result = sitk.GetImageFromArray(noisy.astype(np.float32))
    result.CopyInformation(labels)
    return result
