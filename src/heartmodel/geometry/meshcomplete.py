"""svMultiPhysics `mesh-complete` export: the tet mesh and its tagged boundary faces.

Every file carries Int32 `GlobalNodeID` (1-based index into the .vtu points); every face cell
carries Int32 `GlobalElementID` (1-based id of its parent tet) and `ModelFaceID`. The boundary is
recomputed from the tets, so each face triangle's nodes are nodes of its parent tet by
construction.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import StageError
from ..vtkio import write_mesh
from .meshutil import AORTIC, FACE_NAMES, MITRAL, WALL, TriMesh, int32_array, to_polydata, to_unstructured_grid
from .tetmesh import TetModel, boundary_faces, face_keys

NODE_ID = "GlobalNodeID"
ELEMENT_ID = "GlobalElementID"
FACE_ID = "ModelFaceID"


def tagged_boundary(tm: TetModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(faces, parent tet, ModelFaceID) of the tet boundary, tags looked up from tm.faces."""
    faces, parent = boundary_faces(tm.tets)
    keys = face_keys(faces)
    tag_keys = face_keys(tm.faces)
    order = np.argsort(tag_keys)
    pos = np.clip(np.searchsorted(tag_keys[order], keys), 0, max(len(order) - 1, 0))
    if len(faces) != len(tm.faces) or not np.array_equal(tag_keys[order][pos], keys):
        raise StageError("the tagged boundary does not match the boundary of the tets")
    return faces, parent, tm.face_ids[order][pos]


def face_polydata(points: np.ndarray, faces: np.ndarray, parent: np.ndarray, face_ids: np.ndarray):
    """A face surface with face-local points and the solver's id arrays."""
    used = np.unique(faces)
    remap = np.full(len(points), -1, np.int64)
    remap[used] = np.arange(len(used))
    pd = to_polydata(TriMesh(points[used], remap[faces], face_ids.astype(np.int32)))
    pd.GetPointData().AddArray(int32_array(used + 1, NODE_ID))
    pd.GetCellData().AddArray(int32_array(parent + 1, ELEMENT_ID))
    return pd


def volume_grid(tm: TetModel):
    ug = to_unstructured_grid(tm.points, tm.tets)
    ug.GetPointData().AddArray(int32_array(np.arange(1, len(tm.points) + 1), NODE_ID))
    ug.GetCellData().AddArray(int32_array(np.arange(1, len(tm.tets) + 1), ELEMENT_ID))
    ug.GetCellData().AddArray(int32_array(np.ones(len(tm.tets)), "ModelRegionID"))
    return ug


def mesh_complete(tm: TetModel, face_names: dict[int, str] | None = None) -> dict[str, object]:
    """Relative path -> VTK object of every mesh-complete file."""
    face_names = face_names or FACE_NAMES
    faces, parent, ids = tagged_boundary(tm)
    out = {"mesh-complete.mesh.vtu": volume_grid(tm),
           "mesh-complete.exterior.vtp": face_polydata(tm.points, faces, parent, ids)}
    wall = ids == WALL
    out["walls_combined.vtp"] = face_polydata(tm.points, faces[wall], parent[wall], ids[wall])
    for fid, name in face_names.items():
        sel = ids == fid
        if not sel.any():
            raise StageError(f"the model has no {name} face (ModelFaceID {fid})")
        out[f"mesh-surfaces/{name}.vtp"] = face_polydata(tm.points, faces[sel], parent[sel], ids[sel])
    return out


def write_mesh_complete(tm: TetModel, folder: str | os.PathLike, face_names: dict[int, str] | None = None) -> list[Path]:
    folder = Path(folder)
    written = []
    for rel, obj in mesh_complete(tm, face_names).items():
        write_mesh(obj, folder / rel)
        written.append(folder / rel)
    return written


MESH_COMPLETE_FILES = ("mesh-complete.mesh.vtu", "mesh-complete.exterior.vtp", "walls_combined.vtp",
                       *(f"mesh-surfaces/{FACE_NAMES[f]}.vtp" for f in (WALL, MITRAL, AORTIC)))


def read_mesh_complete(folder: str | os.PathLike) -> tuple[TetModel, dict[str, object]]:
    """Read a mesh-complete folder back: the TetModel (tags from the face files) and the raw objects."""
    from vtk.util import numpy_support as nps

    from ..vtkio import read_mesh
    from .meshutil import from_polydata, from_unstructured_grid

    folder = Path(folder)
    objects = {rel: read_mesh(folder / rel) for rel in MESH_COMPLETE_FILES}
    points, tets = from_unstructured_grid(objects["mesh-complete.mesh.vtu"])
    faces, ids = [], []
    for fid in (WALL, MITRAL, AORTIC):
        pd = objects[f"mesh-surfaces/{FACE_NAMES[fid]}.vtp"]
        local = from_polydata(pd)
        gid = nps.vtk_to_numpy(pd.GetPointData().GetArray(NODE_ID)).astype(np.int64) - 1
        faces.append(gid[local.triangles])
        ids.append(np.full(len(local.triangles), fid, np.int32))
    return TetModel(points, tets, np.concatenate(faces), np.concatenate(ids)), objects
