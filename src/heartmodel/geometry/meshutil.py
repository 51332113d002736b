"""Plain-array triangle meshes and their conversion to and from VTK.

The geometry stages work on numpy arrays (points (n, 3) float64, triangles (m, 3) int) and
convert to vtkPolyData / vtkUnstructuredGrid only at the file boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import vtk
from vtk.util import numpy_support as nps

FACE_ID_ARRAY = "ModelFaceID"
WALL, MITRAL, AORTIC = 1, 2, 3
FACE_NAMES = {WALL: "wall", MITRAL: "mitral", AORTIC: "aortic"}


@dataclass
class TriMesh:
    points: np.ndarray                      # (n, 3) float64, LPS mm
    triangles: np.ndarray                   # (m, 3) int64
    face_ids: np.ndarray | None = None      # (m,) int32 ModelFaceID
    point_data: dict = field(default_factory=dict)

    def copy(self) -> "TriMesh":
        return TriMesh(self.points.copy(), self.triangles.copy(),
                       None if self.face_ids is None else self.face_ids.copy(),
                       {k: v.copy() for k, v in self.point_data.items()})


def int32_array(values, name: str, components: int = 1) -> vtk.vtkIntArray:
    """A vtkIntArray (Int32): the solver rejects Int64 id arrays."""
    arr = np.ascontiguousarray(np.asarray(values, dtype=np.int32))
    if components > 1:
        arr = arr.reshape(-1, components)
    out = nps.numpy_to_vtk(arr, deep=True, array_type=vtk.VTK_INT)
    out.SetName(name)
    return out


def _vtk_points(points: np.ndarray) -> vtk.vtkPoints:
    pts = vtk.vtkPoints()
    pts.SetDataTypeToDouble()
    pts.SetData(nps.numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True))
    return pts


def _cell_array(cells: np.ndarray) -> vtk.vtkCellArray:
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    n, k = cells.shape
    offsets = np.arange(0, (n + 1) * k, k, dtype=np.int64)
    ca = vtk.vtkCellArray()
    ca.SetData(nps.numpy_to_vtkIdTypeArray(offsets, deep=True),
               nps.numpy_to_vtkIdTypeArray(cells.ravel(), deep=True))
    return ca


def to_polydata(mesh: TriMesh, cell_arrays: dict | None = None, point_arrays: dict | None = None) -> vtk.vtkPolyData:
    pd = vtk.vtkPolyData()
    pd.SetPoints(_vtk_points(mesh.points))
    pd.SetPolys(_cell_array(mesh.triangles))
    if mesh.face_ids is not None:
        pd.GetCellData().AddArray(int32_array(mesh.face_ids, FACE_ID_ARRAY))
    for name, values in (cell_arrays or {}).items():
        pd.GetCellData().AddArray(_add_array(values, name))
    for name, values in {**mesh.point_data, **(point_arrays or {})}.items():
        pd.GetPointData().AddArray(_add_array(values, name))
    return pd


def _add_array(values, name):
    values = np.asarray(values)
    if values.dtype.kind in "iu":
        return int32_array(values, name, values.shape[1] if values.ndim > 1 else 1)
    arr = nps.numpy_to_vtk(np.ascontiguousarray(values, dtype=np.float64), deep=True)
    arr.SetName(name)
    return arr


def from_polydata(pd: vtk.vtkPolyData) -> TriMesh:
    """Triangles of a vtkPolyData (polygons are triangulated), with ModelFaceID if present."""
    if pd.GetNumberOfPolys() and not _all_triangles(pd):
        tri = vtk.vtkTriangleFilter()
        tri.SetInputData(pd)
        tri.Update()
        pd = tri.GetOutput()
    points = nps.vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64) if pd.GetPoints() else np.zeros((0, 3))
    polys = pd.GetPolys()
    if polys.GetNumberOfCells():
        triangles = nps.vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64).reshape(-1, 3)
    else:
        triangles = np.zeros((0, 3), dtype=np.int64)
    ids = pd.GetCellData().GetArray(FACE_ID_ARRAY)
    face_ids = nps.vtk_to_numpy(ids).astype(np.int32) if ids is not None else None
    return TriMesh(points, triangles, face_ids)


def _all_triangles(pd) -> bool:
    offsets = nps.vtk_to_numpy(pd.GetPolys().GetOffsetsArray())
    return bool(np.all(np.diff(offsets) == 3)) and pd.GetNumberOfVerts() == 0 and pd.GetNumberOfLines() == 0


def to_unstructured_grid(points: np.ndarray, tets: np.ndarray) -> vtk.vtkUnstructuredGrid:
    ug = vtk.vtkUnstructuredGrid()
    ug.SetPoints(_vtk_points(points))
    types = np.full(len(tets), vtk.VTK_TETRA, dtype=np.uint8)
    ug.SetCells(nps.numpy_to_vtk(types, deep=True, array_type=vtk.VTK_UNSIGNED_CHAR), _cell_array(tets))
    return ug


def from_unstructured_grid(ug: vtk.vtkUnstructuredGrid) -> tuple[np.ndarray, np.ndarray]:
    """(points, tets) of a tetrahedral grid; other cell types are refused."""
    points = nps.vtk_to_numpy(ug.GetPoints().GetData()).astype(np.float64)
    types = nps.vtk_to_numpy(ug.GetDistinctCellTypesArray())
    if not np.all(types == vtk.VTK_TETRA):
        raise ValueError("grid holds cells that are not linear tetrahedra")
    tets = nps.vtk_to_numpy(ug.GetCells().GetConnectivityArray()).astype(np.int64).reshape(-1, 4)
    return points, tets


def compact(mesh: TriMesh) -> TriMesh:
    """Drop points no triangle uses (renumbering triangles)."""
    used = np.unique(mesh.triangles)
    remap = np.full(len(mesh.points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return TriMesh(mesh.points[used], remap[mesh.triangles], mesh.face_ids,
                   {k: v[used] for k, v in mesh.point_data.items()})


def edges_of(triangles: np.ndarray) -> np.ndarray:
    """All directed half-edges (m*3, 2) in triangle order."""
    return np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])


def edge_keys(edges: np.ndarray) -> np.ndarray:
    """Order-independent int64 key per edge (faster than np.unique(axis=0))."""
    e = np.sort(np.asarray(edges, dtype=np.int64), axis=1)
    return e[:, 0] * (1 << 32) + e[:, 1]  # fixed base: keys of different calls compare


def undirected_edge_counts(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.sort(edges_of(triangles), axis=1)
    _, first, counts = np.unique(edge_keys(e), return_index=True, return_counts=True)
    return e[first], counts


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of the boundary (edges used by one triangle), oriented as the triangles."""
    half = edges_of(triangles)
    _, inverse, counts = np.unique(edge_keys(half), return_inverse=True, return_counts=True)
    border = half[counts[inverse.ravel()] == 1]
    nxt: dict[int, int] = {}
    for a, b in border:
        if a in nxt:
            raise ValueError("boundary is not a set of simple loops (non-manifold vertex)")
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt.get(v)
            if v is None:
                raise ValueError("open boundary chain")
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def vertex_adjacency(n_points: int, triangles: np.ndarray):
    """Sparse symmetric vertex adjacency (scipy csr)."""
    from scipy import sparse

    e = edges_of(triangles)
    data = np.ones(len(e), dtype=np.int8)
    a = sparse.coo_matrix((data, (e[:, 0], e[:, 1])), shape=(n_points, n_points)).tocsr()
    return ((a + a.T) > 0).astype(np.int8)


def triangle_components(triangles: np.ndarray, n_points: int) -> np.ndarray:
    """Connected component label per triangle (connected through shared vertices)."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    _, labels = connected_components(vertex_adjacency(n_points, triangles), directed=False)
    return labels[triangles[:, 0]]


def keep_largest_component(mesh: TriMesh) -> TriMesh:
    comp = triangle_components(mesh.triangles, len(mesh.points))
    largest = np.bincount(comp).argmax()
    keep = comp == largest
    out = TriMesh(mesh.points, mesh.triangles[keep],
                  None if mesh.face_ids is None else mesh.face_ids[keep], mesh.point_data)
    return compact(out)
