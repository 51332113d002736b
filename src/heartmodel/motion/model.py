"""The reference tet mesh as numpy arrays, with the node sets of its faces.

Read from the svMultiPhysics mesh-complete export: the .vtu (tets, point array GlobalNodeID,
1-based) and one .vtp per face (wall, mitral, aortic) whose GlobalNodeID points into the .vtu.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

from ..errors import StageError
from ..vtkio import read_mesh
from .meshops import node_adjacency, signed_tet_volumes

FACE_NAMES = ("wall", "mitral", "aortic")
CAP_NAMES = ("mitral", "aortic")


@dataclass
class MeshModel:
    points: np.ndarray                      # (n, 3) reference node positions, LPS mm
    tets: np.ndarray                        # (m, 4) node indices (0-based)
    global_ids: np.ndarray                  # (n,) GlobalNodeID (1-based, as in the file)
    faces: dict[str, np.ndarray]            # face name -> sorted 0-based node indices
    face_triangles: dict[str, np.ndarray] = field(default_factory=dict)  # face -> (k, 3) node indices
    orientation: float = 1.0                # sign making reference tet volumes positive
    grid: vtk.vtkUnstructuredGrid | None = None   # the reference mesh itself (arrays kept)
    _adjacency: object = field(default=None, repr=False)

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def boundary(self) -> np.ndarray:
        """Boolean mask of nodes on any face."""
        mask = np.zeros(self.n_points, bool)
        for nodes in self.faces.values():
            mask[nodes] = True
        return mask

    def adjacency(self):
        """Node adjacency from tet edges (sparse, built once)."""
        if self._adjacency is None:
            self._adjacency = node_adjacency(self.tets, self.n_points)
        return self._adjacency

    def volumes(self, points: np.ndarray | None = None) -> np.ndarray:
        """Tet volumes (mm^3), signed so that the reference mesh is positive."""
        return self.orientation * signed_tet_volumes(self.points if points is None else points, self.tets)


def tets_from_grid(grid: vtk.vtkUnstructuredGrid, what: str = "mesh") -> np.ndarray:
    n_cells = grid.GetNumberOfCells()
    if n_cells == 0:
        raise StageError(f"{what}: mesh has no cells")
    types = vtk_to_numpy(grid.GetCellTypes())
    if not np.all(types == vtk.VTK_TETRA):
        raise StageError(f"{what}: mesh has non-tetrahedral cells (VTK types {sorted(set(types.tolist()))})")
    conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
    return conn.reshape(-1, 4).astype(np.int64)


def load_mesh_model(mesh_path: str | os.PathLike, face_paths: dict[str, str | os.PathLike]) -> MeshModel:
    """Read the mesh-complete .vtu and its face .vtp files."""
    grid = read_mesh(mesh_path)
    points = vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
    tets = tets_from_grid(grid, str(mesh_path))
    ids_array = grid.GetPointData().GetArray("GlobalNodeID")
    if ids_array is None:
        raise StageError(f"{mesh_path}: point array GlobalNodeID is missing")
    global_ids = vtk_to_numpy(ids_array).astype(np.int64)
    index_of = _global_id_lookup(global_ids, str(mesh_path))
    faces, triangles = {}, {}
    for name, path in face_paths.items():
        face = read_mesh(path)
        face_ids = face.GetPointData().GetArray("GlobalNodeID")
        if face_ids is None:
            raise StageError(f"{path}: point array GlobalNodeID is missing")
        ids = vtk_to_numpy(face_ids).astype(np.int64)
        if ids.min() < 1 or ids.max() >= len(index_of) or np.any(index_of[ids] < 0):
            raise StageError(f"{path}: GlobalNodeID values not present in {mesh_path}")
        nodes = index_of[ids]
        faces[name] = np.unique(nodes)
        polys = face.GetPolys()
        if polys.GetNumberOfCells():
            tri = vtk_to_numpy(polys.GetConnectivityArray()).reshape(-1, 3)
            triangles[name] = nodes[tri]
    model = MeshModel(points=points, tets=tets, global_ids=global_ids, faces=faces,
                      face_triangles=triangles, grid=grid)
    model.orientation = reference_orientation(model.volumes(), str(mesh_path))
    return model


def load_mesh_complete(folder: str | os.PathLike) -> MeshModel:
    """`load_mesh_model` of a mesh-complete folder laid out as the export stage writes it."""
    folder = Path(folder)
    return load_mesh_model(folder / "mesh-complete.mesh.vtu",
                           {face: folder / "mesh-surfaces" / f"{face}.vtp" for face in FACE_NAMES})


def reference_orientation(volumes: np.ndarray, what: str) -> float:
    """+1 or -1 so that all reference tets are positive; mixed orientation is an error."""
    if np.all(volumes > 0):
        return 1.0
    if np.all(volumes < 0):
        return -1.0
    bad = int(np.sum(volumes <= 0)), int(np.sum(volumes > 0))
    raise StageError(f"{what}: reference mesh has tets of both orientations or zero volume "
                     f"({min(bad)} of {len(volumes)} disagree); the mesh is invalid")


def _global_id_lookup(global_ids: np.ndarray, what: str) -> np.ndarray:
    if global_ids.min() < 1 or len(np.unique(global_ids)) != len(global_ids):
        raise StageError(f"{what}: GlobalNodeID must be unique and 1-based")
    lookup = np.full(global_ids.max() + 1, -1, np.int64)
    lookup[global_ids] = np.arange(len(global_ids))
    return lookup


def moved_grid(model: MeshModel, points: np.ndarray) -> vtk.vtkUnstructuredGrid:
    """A copy of the reference mesh (all arrays kept) with new node positions and a
    point array Displacement (from the reference, mm)."""
    grid = vtk.vtkUnstructuredGrid()
    grid.DeepCopy(model.grid)
    new_points = vtk.vtkPoints()
    new_points.SetDataTypeToDouble()
    new_points.SetData(numpy_to_vtk(np.ascontiguousarray(points, np.float64), deep=True))
    grid.SetPoints(new_points)
    disp = numpy_to_vtk(np.ascontiguousarray(points - model.points, np.float32), deep=True)
    disp.SetName("Displacement")
    grid.GetPointData().AddArray(disp)
    return grid


def read_points(path: str | os.PathLike, model: MeshModel) -> np.ndarray:
    """Node positions of a moved mesh written by `moved_grid`, checked against the model."""
    grid = read_mesh(path)
    points = vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
    if points.shape != model.points.shape or grid.GetNumberOfCells() != len(model.tets):
        raise StageError(f"{path}: node/cell counts differ from the reference mesh")
    return points
