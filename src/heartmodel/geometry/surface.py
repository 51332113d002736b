"""Stage 4: closed, smooth surface of the cleaned mask, in physical (LPS mm) space.

VTK image data has no direction matrix here, so marching cubes runs in voxel-index space and the
points are mapped with the ITK geometry (origin + direction @ (spacing * index)) before
smoothing, which therefore acts in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import SimpleITK as sitk
import vtk
from vtk.util import numpy_support as nps

from ..errors import StageError
from ..labels import AO, LA, LV
from .meshutil import TriMesh, compact, keep_largest_component
from .quality import is_closed_manifold, surface_checks

MODEL_LABELS = (LV, LA, AO)


@dataclass
class SurfaceParams:
    smoothing_iterations: int = 30     # windowed-sinc iterations
    pass_band: float = 0.05            # windowed-sinc pass band (0..2, smaller = smoother)
    pad_voxels: int = 2                # empty voxels added around the mask so the surface closes at the FOV edge

    @classmethod
    def from_config(cls, cfg: dict | None) -> "SurfaceParams":
        cfg = dict(cfg or {})
        unknown = set(cfg) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown surface keys: {sorted(unknown)}")
        return cls(smoothing_iterations=int(cfg.get("smoothing_iterations", cls.smoothing_iterations)),
                   pass_band=float(cfg.get("pass_band", cls.pass_band)),
                   pad_voxels=int(cfg.get("pad_voxels", cls.pad_voxels)))


def index_to_physical(image: sitk.Image, index_xyz: np.ndarray) -> np.ndarray:
    """Continuous voxel indices (x, y, z order) -> ITK physical points, vectorised."""
    direction = np.asarray(image.GetDirection(), dtype=float).reshape(3, 3)
    spacing = np.asarray(image.GetSpacing(), dtype=float)
    return np.asarray(image.GetOrigin(), dtype=float) + (np.asarray(index_xyz, dtype=float) * spacing) @ direction.T


def physical_to_index(image: sitk.Image, points: np.ndarray) -> np.ndarray:
    """ITK physical points -> continuous voxel indices (x, y, z order)."""
    direction = np.asarray(image.GetDirection(), dtype=float).reshape(3, 3)
    spacing = np.asarray(image.GetSpacing(), dtype=float)
    return ((np.asarray(points, dtype=float) - np.asarray(image.GetOrigin())) @ direction) / spacing


def _marching_cubes(mask_zyx: np.ndarray) -> TriMesh:
    """Iso-surface at 0.5 of a binary array, points in (x, y, z) index units."""
    nz, ny, nx = mask_zyx.shape
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    scalars = nps.numpy_to_vtk(np.ascontiguousarray(mask_zyx, dtype=np.uint8).ravel(), deep=True,
                               array_type=vtk.VTK_UNSIGNED_CHAR)
    img.GetPointData().SetScalars(scalars)
    mc = vtk.vtkDiscreteFlyingEdges3D()
    mc.SetInputData(img)
    mc.SetValue(0, 1)
    mc.ComputeNormalsOff()
    mc.ComputeGradientsOff()
    mc.ComputeScalarsOff()
    mc.Update()
    from .meshutil import from_polydata

    return from_polydata(mc.GetOutput())


def windowed_sinc(mesh: TriMesh, iterations: int, pass_band: float) -> TriMesh:
    if iterations <= 0:
        return mesh
    from .meshutil import from_polydata, to_polydata

    f = vtk.vtkWindowedSincPolyDataFilter()
    f.SetInputData(to_polydata(TriMesh(mesh.points, mesh.triangles)))
    f.SetNumberOfIterations(iterations)
    f.SetPassBand(pass_band)
    f.BoundarySmoothingOff()
    f.FeatureEdgeSmoothingOff()
    f.NonManifoldSmoothingOn()
    f.NormalizeCoordinatesOn()
    f.Update()
    out = from_polydata(f.GetOutput())
    return TriMesh(out.points, mesh.triangles.copy(), mesh.face_ids)


def mask_surface(label_map: sitk.Image, params: SurfaceParams | None = None,
                 labels: tuple[int, ...] = MODEL_LABELS) -> TriMesh:
    """Watertight, outward-oriented triangle surface of the union of `labels`, in LPS mm."""
    params = params or SurfaceParams()
    mask = np.isin(sitk.GetArrayViewFromImage(label_map), labels)
    if not mask.any():
        raise StageError("the cleaned mask is empty")
    pad = params.pad_voxels
    raw = _marching_cubes(np.pad(mask, pad))
    if len(raw.triangles) == 0:
        raise StageError("marching cubes produced no surface")
    raw.points = index_to_physical(label_map, raw.points - pad)
    surf = keep_largest_component(compact(raw))
    surf = windowed_sinc(surf, params.smoothing_iterations, params.pass_band)
    if surface_checks(surf.points, surf.triangles)["enclosed_volume_ml"] < 0:
        surf.triangles = surf.triangles[:, ::-1].copy()  # mirrored direction matrix: flip to outward
    ok, why = is_closed_manifold(surf.points, surf.triangles)
    if not ok and "Euler" not in why:
        raise StageError(f"the surface of the cleaned mask is not a closed manifold: {why}")
    return surf
