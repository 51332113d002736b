"""Small synthetic MM-WHS label maps (LV ellipsoid, LA blob, aortic tube) for tests and benchmarks.

Shapes are defined by implicit functions in physical space (negative inside), rasterised onto an
oblique, anisotropic grid, so that tests can compare results with the true boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from ..labels import AO, LA, LV, LV_MYO, RV


def rotation_matrix(axis, angle_deg: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


@dataclass
class SyntheticHeart:
    """LV ellipsoid along +z, LA blob above its base, aorta a tube from the base (all in mm)."""
    scale: float = 1.0
    ao_length_mm: float = 75.0
    ao_radius_mm: float = 11.0
    centre: tuple = (10.0, -20.0, 30.0)
    orientation: np.ndarray | None = None     # rotation of the heart in LPS

    def _local(self, pts):
        r = self.orientation if self.orientation is not None else np.eye(3)
        return ((np.asarray(pts, float) - np.asarray(self.centre)) @ r) / self.scale

    def lv(self, p):  # approximately signed distance, mm (negative inside)
        q = self._local(p)
        radii = np.array([24.0, 22.0, 40.0])
        return (np.linalg.norm(q / radii, axis=-1) - 1.0) * 22.0 * self.scale

    def la(self, p):
        q = self._local(p) - np.array([-11.0, 0.0, 52.0])
        radii = np.array([19.0, 21.0, 22.0])
        return (np.linalg.norm(q / radii, axis=-1) - 1.0) * 19.0 * self.scale

    def ao(self, p):
        q = self._local(p)
        start = np.array([12.0, 0.0, 28.0])
        axis = np.array([0.35, 0.0, 1.0]) / np.linalg.norm([0.35, 0.0, 1.0])
        t = (q - start) @ axis
        radial = np.linalg.norm(q - start - t[..., None] * axis, axis=-1)
        length = self.ao_length_mm / self.scale
        tube = radial - self.ao_radius_mm / self.scale
        caps = np.maximum(-t, t - length)
        return np.maximum(tube, caps) * self.scale

    def union(self, p):
        return np.minimum(np.minimum(self.lv(p), self.la(p)), self.ao(p))

    def label(self, p):
        lab = np.zeros(p.shape[:-1], dtype=np.int16)
        lab[self.lv(p) < 4.0 * self.scale] = LV_MYO  # a myocardium shell: must be dropped by cleanup
        lab[self.la(p) < 0] = LA
        lab[self.ao(p) < 0] = AO
        lab[self.lv(p) < 0] = LV
        rv = np.linalg.norm(self._local(p) - np.array([0.0, 32.0, 0.0]), axis=-1) - 18.0
        lab[(rv < 0) & (lab == 0)] = RV
        return lab


def grid_for(heart: SyntheticHeart, spacing=(1.0, 1.3, 2.0), direction=None, margin_mm: float = 10.0,
             crop_top_mm: float | None = None) -> sitk.Image:
    """An empty oblique grid covering the heart; `crop_top_mm` cuts the FOV along the image z axis."""
    direction = np.eye(3) if direction is None else np.asarray(direction, float)
    # bounding box of the shapes in image axes, from a coarse sampling of the union
    lo_box, hi_box = np.full(3, -90.0) * heart.scale, np.full(3, 110.0) * heart.scale
    axes = [np.linspace(lo_box[k], hi_box[k], 60) for k in range(3)]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    r = heart.orientation if heart.orientation is not None else np.eye(3)
    world = local @ r.T * 1.0 + np.asarray(heart.centre)
    inside = world[heart.union(world) < 0]
    in_img = inside @ direction  # coordinates along the image axes
    lo = in_img.min(axis=0) - margin_mm
    hi = in_img.max(axis=0) + margin_mm
    if crop_top_mm is not None:
        hi[2] = lo[2] + margin_mm + crop_top_mm
    spacing = np.asarray(spacing, float)
    size = np.ceil((hi - lo) / spacing).astype(int) + 1
    image = sitk.Image([int(s) for s in size], sitk.sitkInt16)
    image.SetSpacing(spacing.tolist())
    image.SetDirection(direction.ravel().tolist())
    image.SetOrigin((direction @ lo).tolist())
    return image


def voxel_centres(image: sitk.Image) -> np.ndarray:
    """Physical coordinates of every voxel centre, array shape (z, y, x, 3)."""
    size = image.GetSize()
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in size[::-1]], indexing="ij"), axis=-1)[..., ::-1]
    d = np.asarray(image.GetDirection()).reshape(3, 3)
    return np.asarray(image.GetOrigin()) + (idx * np.asarray(image.GetSpacing())) @ d.T


def synthetic_label_map(spacing=(1.0, 1.3, 2.0), rotation_deg: float = 25.0, ao_length_mm: float = 75.0,
                        scale: float = 1.0, crop_top_mm: float | None = None,
                        heart_rotation_deg: float = 20.0) -> tuple[sitk.Image, SyntheticHeart]:
    """A label map on an oblique anisotropic grid and the shapes it was drawn from."""
    heart = SyntheticHeart(scale=scale, ao_length_mm=ao_length_mm,
                           orientation=rotation_matrix((1.0, 0.4, 0.2), heart_rotation_deg))
    direction = rotation_matrix((0.3, 1.0, 0.5), rotation_deg)
    image = grid_for(heart, spacing, direction, crop_top_mm=crop_top_mm)
    labels = heart.label(voxel_centres(image))
    out = sitk.GetImageFromArray(labels)
    out.CopyInformation(image)
    return out, heart
