"""Numbers on meshes, vectorised with numpy: tet volumes and quality, planes, face arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import vtk
from vtk.util.numpy_support import vtk_to_numpy

EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
# for edge (i, j) of a tet, the two other vertices (the faces meeting at the edge hold one each)
OPPOSITE = np.array([(2, 3), (1, 3), (1, 2), (0, 3), (0, 2), (0, 1)])


def points_of(dataset) -> np.ndarray:
    return vtk_to_numpy(dataset.GetPoints().GetData()).astype(float)


def cells_of(dataset, cell_type: int, n: int) -> np.ndarray:
    """Connectivity (m, n) of the cells of one type (tets: VTK_TETRA, 4; triangles: VTK_TRIANGLE, 3)."""
    if dataset.GetNumberOfCells() == 0:
        return np.zeros((0, n), int)
    cells = dataset.GetCells() if isinstance(dataset, vtk.vtkUnstructuredGrid) else dataset.GetPolys()
    offsets = vtk_to_numpy(cells.GetOffsetsArray()).astype(np.int64)
    conn = vtk_to_numpy(cells.GetConnectivityArray()).astype(np.int64)
    sizes = np.diff(offsets)
    keep = sizes == n
    if isinstance(dataset, vtk.vtkUnstructuredGrid):
        keep &= vtk_to_numpy(dataset.GetCellTypes()) == cell_type
    starts = offsets[:-1][keep]
    return conn[starts[:, None] + np.arange(n)]


def tets_of(grid) -> tuple[np.ndarray, np.ndarray]:
    return points_of(grid), cells_of(grid, vtk.VTK_TETRA, 4)


def signed_tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """det[b-a, c-a, d-a] / 6 in mm^3: positive for VTK's tet ordering."""
    a = points[tets[:, 0]]
    return np.einsum("ij,ij->i", points[tets[:, 1]] - a,
                     np.cross(points[tets[:, 2]] - a, points[tets[:, 3]] - a)) / 6.0


def mesh_volume_ml(points: np.ndarray, tets: np.ndarray) -> float:
    # inverted tets subtract: a folded mesh shows up as a smaller volume, not a hidden one
    return float(abs(signed_tet_volumes(points, tets).sum()) / 1000.0)


def dihedral_angles_deg(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The six interior dihedral angles of every tet, (m, 6) degrees."""
    p = points[tets]                                       # (m, 4, 3)
    i, j = EDGES[:, 0], EDGES[:, 1]
    k, l = OPPOSITE[:, 0], OPPOSITE[:, 1]
    edge = p[:, j] - p[:, i]                               # (m, 6, 3)
    edge /= np.linalg.norm(edge, axis=-1, keepdims=True) + 1e-300

    def perpendicular(q):                                  # component of (q - p_i) normal to the edge
        v = p[:, q] - p[:, i]
        v -= np.einsum("mek,mek->me", v, edge)[..., None] * edge
        return v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-300)

    cos = np.einsum("mek,mek->me", perpendicular(k), perpendicular(l))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def radius_ratio(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Circumradius / (3 * inradius): 1 for a regular tet, large for slivers (VTK's measure)."""
    p = points[tets]
    a = p[:, 0]
    m = p[:, 1:] - a[:, None]                              # rows: edge vectors from vertex 0
    rhs = 0.5 * np.einsum("mij,mij->mi", m, m)
    volume = np.abs(np.linalg.det(m)) / 6.0
    ok = volume > 1e-12 * np.maximum(np.einsum("mij,mij->m", m, m), 1e-30) ** 1.5
    circumradius = np.full(len(tets), np.inf)
    if ok.any():
        centre = np.linalg.solve(m[ok], rhs[ok][..., None])[..., 0]
        circumradius[ok] = np.linalg.norm(centre, axis=-1)
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    area = sum(0.5 * np.linalg.norm(np.cross(p[:, f[1]] - p[:, f[0]], p[:, f[2]] - p[:, f[0]]), axis=-1)
               for f in faces)
    with np.errstate(divide="ignore", invalid="ignore"):
        inradius = 3.0 * volume / area
        ratio = circumradius / (3.0 * inradius)
    ratio[~ok] = np.inf
    return ratio


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares plane: centroid, unit normal, max distance of the points from it (mm)."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return centroid, normal, float(np.abs((points - centroid) @ normal).max())


def triangle_area(points: np.ndarray, triangles: np.ndarray) -> float:
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


@dataclass
class TetQuality:
    n_points: int
    n_tets: int
    volume_ml: float
    min_volume_mm3: float
    n_inverted: int
    min_dihedral_deg: float
    max_dihedral_deg: float
    mean_radius_ratio: float
    max_radius_ratio: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def tet_quality(points: np.ndarray, tets: np.ndarray) -> TetQuality:
    if len(tets) == 0:
        nan = float("nan")
        return TetQuality(len(points), 0, 0.0, nan, 0, nan, nan, nan, nan)
    volumes = signed_tet_volumes(points, tets)
    dihedral = dihedral_angles_deg(points, tets)
    ratio = radius_ratio(points, tets)
    finite_ratio = ratio[np.isfinite(ratio)]
    return TetQuality(
        n_points=int(len(points)), n_tets=int(len(tets)), volume_ml=mesh_volume_ml(points, tets),
        min_volume_mm3=float(volumes.min()), n_inverted=int((volumes <= 0).sum()),
        min_dihedral_deg=float(dihedral.min()), max_dihedral_deg=float(dihedral.max()),
        mean_radius_ratio=float(finite_ratio.mean()) if len(finite_ratio) else float("inf"),
        max_radius_ratio=float(ratio.max()))


def face_ids(polydata, name: str = "ModelFaceID") -> np.ndarray | None:
    array = polydata.GetCellData().GetArray(name)
    return None if array is None else vtk_to_numpy(array).astype(int).ravel()


def point_ids(polydata, name: str = "GlobalNodeID") -> np.ndarray | None:
    array = polydata.GetPointData().GetArray(name)
    return None if array is None else vtk_to_numpy(array).astype(np.int64).ravel()
