"""Planes: least-squares plane fitting and projection (pure numpy), and the valve planes through
the contact of the LV with the LA or the Ao."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from ..errors import StageError
from ..labels import AO, LA, LV, LABEL_NAMES
from .surface import index_to_physical


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (centroid, unit normal) through points; normal sign is arbitrary."""
    p = np.asarray(points, dtype=np.float64)
    origin = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - origin, full_matrices=False)
    return origin, vt[-1] / np.linalg.norm(vt[-1])


def cap_planarity(points: np.ndarray) -> float:
    """Max distance (mm) of the points from their least-squares plane."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 4:
        return 0.0
    origin, normal = fit_plane(p)
    return float(np.abs((p - origin) @ normal).max())


def project_to_plane(points: np.ndarray, origin: np.ndarray, normal: np.ndarray) -> np.ndarray:
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    p = np.asarray(points, dtype=np.float64)
    return p - ((p - origin) @ n)[:, None] * n


@dataclass
class Plane:
    origin: np.ndarray   # (3,) LPS mm
    normal: np.ndarray   # (3,) unit
    diameter_mm: float = 0.0  # valve planes: diameter of the contact patch (disc-equivalent)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.origin) @ self.normal

    def shifted(self, distance_mm: float) -> "Plane":
        return Plane(self.origin + distance_mm * self.normal, self.normal.copy(), self.diameter_mm)

    def to_dict(self) -> dict:
        return {"origin": [float(v) for v in self.origin], "normal": [float(v) for v in self.normal],
                "diameter_mm": float(self.diameter_mm)}

    @classmethod
    def from_dict(cls, d: dict) -> "Plane":
        n = np.asarray(d["normal"], dtype=float)
        return cls(np.asarray(d["origin"], dtype=float), n / np.linalg.norm(n), float(d.get("diameter_mm", 0.0)))


def interface_points(label_map: sitk.Image, a: int, b: int) -> np.ndarray:
    """Physical midpoints of every face-neighbour voxel pair with labels a and b."""
    arr = sitk.GetArrayViewFromImage(label_map)
    mids = []
    for axis in range(3):  # numpy axes z, y, x
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        x, y = arr[tuple(lo)], arr[tuple(hi)]
        pairs = ((x == a) & (y == b)) | ((x == b) & (y == a))
        idx = np.argwhere(pairs).astype(float)
        idx[:, axis] += 0.5
        mids.append(idx)
    idx_zyx = np.concatenate(mids)
    return index_to_physical(label_map, idx_zyx[:, ::-1])


def valve_plane(label_map: sitk.Image, other: int, lv: int = LV, min_points: int = 6,
                local_radius_mm: float = 20.0) -> Plane:
    """Plane through the LV/`other` contact: origin = centroid, normal pointing into `other`."""
    pts = interface_points(label_map, lv, other)
    name = LABEL_NAMES.get(other, str(other))
    if len(pts) < min_points:
        raise StageError(f"the LV and the {name} share only {len(pts)} voxel faces: no valve plane")
    origin, normal = fit_plane(pts)
    # a uniform disc of radius R has variance R^2/4 along every in-plane axis
    in_plane = np.sort(np.linalg.eigvalsh(np.cov((pts - origin).T)))[1:]
    diameter = 4.0 * float(np.sqrt(in_plane.mean()))
    # orient with the structures near the valve only (a whole aorta may curve back past the LV)
    arr = sitk.GetArrayViewFromImage(label_map)
    side = []
    for value in (lv, other):
        pts_v = index_to_physical(label_map, np.argwhere(arr == value)[:, ::-1].astype(float))
        near = pts_v[np.linalg.norm(pts_v - origin, axis=1) < local_radius_mm]
        side.append((near if len(near) else pts_v).mean(axis=0))
    if (side[1] - side[0]) @ normal < 0:
        normal = -normal
    return Plane(origin, normal, diameter)


def mitral_plane(label_map: sitk.Image) -> Plane:
    return valve_plane(label_map, LA)


def aortic_plane(label_map: sitk.Image) -> Plane:
    return valve_plane(label_map, AO)
