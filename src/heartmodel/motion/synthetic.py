"""A small synthetic left heart with known motion, for tests and benchmarks of stages 8-10.

The model lives in a "heart frame" (u, v, w): w is the LV long axis (apex at w=0, base plane
at w=L), the LA stub leaves the base along +w, the aortic stub leaves the LV side along +u.
The heart frame is rotated and shifted into LPS; label maps are sampled on an oblique grid.
The mesh is a structured tet mesh (6 tets per cube) of the model, so its caps are exactly the
planes w = w_mitral (LA stub) and u = u_aortic (Ao stub), and its faces carry the tags and ids
of an svMultiPhysics mesh-complete export.

Motion: radial contraction of the LV, descent of the base towards the apex and a twist, all
smooth, scaled by a cycle function s(t) in [0, 1] (0 at end diastole, 1 at end systole).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk
import vtk
from vtk.util.numpy_support import numpy_to_vtk

from .. import labels as lab
from ..vtkio import write_mesh

FACE_TAGS = {"wall": 1, "mitral": 2, "aortic": 3}


def rotation_matrix(angles_deg) -> np.ndarray:
    ax, ay, az = np.radians(angles_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass
class SyntheticHeart:
    lv_radius: float = 22.0          # LV equator radius at the base (mm)
    lv_length: float = 60.0          # apex to base (mm)
    la_radius: float = 11.0
    la_offset_u: float = -7.0        # LA axis position in the base plane
    ao_radius: float = 8.5
    ao_height: float = 52.0          # aortic stub axis height (w) on the LV side
    mitral_cut: float = 18.0         # mesh LA cap this far above the base (w = L + cut)
    aortic_cut: float = 20.0         # mesh Ao cap this far outside the LV radius (u)
    contraction: float = 0.22        # radial shortening at end systole (fraction)
    descent_mm: float = 9.0          # base descent at end systole
    twist_deg: float = 8.0           # base rotation at end systole
    es_fraction: float = 0.35        # end systole at this fraction of the cycle
    heart_rotation_deg: tuple = (25.0, -15.0, 40.0)
    heart_center: tuple = (12.0, -30.0, 150.0)

    # --- geometry in the heart frame ----------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        return rotation_matrix(self.heart_rotation_deg)

    def to_lps(self, local: np.ndarray) -> np.ndarray:
        return np.asarray(self.heart_center) + local @ self.rotation.T

    def to_local(self, lps: np.ndarray) -> np.ndarray:
        return (lps - np.asarray(self.heart_center)) @ self.rotation

    def label_local(self, p: np.ndarray) -> np.ndarray:
        """MM-WHS labels of heart-frame points (n, 3)."""
        u, v, w = p[:, 0], p[:, 1], p[:, 2]
        L, R = self.lv_length, self.lv_radius
        lv = ((u ** 2 + v ** 2) / R ** 2 + ((w - L) / L) ** 2 <= 1.0) & (w <= L)
        la = (((u - self.la_offset_u) ** 2 + v ** 2) <= self.la_radius ** 2) & (w > L - 6) & (w <= L + 40)
        ao = ((v ** 2 + (w - self.ao_height) ** 2) <= self.ao_radius ** 2) & (u > 0) & (u <= R + 40)
        out = np.zeros(len(p), np.int16)
        out[la] = lab.LA
        out[ao] = lab.AO
        out[lv] = lab.LV                     # LV wins where the stubs enter it
        return out

    def mesh_inside_local(self, p: np.ndarray) -> np.ndarray:
        """The mesh region: the labels, with the stubs cut at their cap planes."""
        labels = self.label_local(p)
        keep = labels > 0
        keep &= ~((labels == lab.LA) & (p[:, 2] > self.lv_length + self.mitral_cut))
        keep &= ~((labels == lab.AO) & (p[:, 0] > self.lv_radius + self.aortic_cut))
        return keep

    # --- motion ---------------------------------------------------------------------------
    def amplitude(self, t_fraction: np.ndarray | float) -> np.ndarray:
        """Cycle function s(t): 0 at end diastole (t=0), 1 at end systole, periodic."""
        t = np.mod(np.asarray(t_fraction, float), 1.0)
        es = self.es_fraction
        return np.where(t <= es, 0.5 * (1 - np.cos(np.pi * t / es)),
                        0.5 * (1 + np.cos(np.pi * (t - es) / (1 - es))))

    def deform_local(self, p: np.ndarray, s: float) -> np.ndarray:
        """Heart-frame positions at amplitude s of reference heart-frame points p."""
        L = self.lv_length
        u, v, w = p[:, 0], p[:, 1], p[:, 2]
        g = (w / L) / (1.0 + np.abs(w / L) ** 6) ** (1.0 / 6.0)       # ~w/L in the LV, -> 1 above
        h = 1.0 / (1.0 + np.exp((w - L) / 6.0))                        # 1 in the LV, -> 0 in the stubs
        scale = 1.0 - s * self.contraction * h
        angle = np.radians(self.twist_deg) * s * g
        c, sn = np.cos(angle), np.sin(angle)
        uu, vv = u * scale, v * scale
        return np.stack([c * uu - sn * vv, sn * uu + c * vv, w - s * self.descent_mm * g], axis=1)

    def displacement(self, points_lps: np.ndarray, t_fraction: float) -> np.ndarray:
        """True displacement (LPS mm) of reference points at cycle fraction t."""
        s = float(self.amplitude(t_fraction))
        local = self.to_local(points_lps)
        return self.to_lps(self.deform_local(local, s)) - points_lps

    def inverse_local(self, q: np.ndarray, s: float, iterations: int = 30) -> np.ndarray:
        """Reference points that move to q (fixed-point iteration; the motion is mild)."""
        p = q.copy()
        for _ in range(iterations):
            p = p + (q - self.deform_local(p, s))
        return p

    # --- images -----------------------------------------------------------------------------
    def reference_grid(self, spacing: float = 1.2, direction_deg=(10.0, 20.0, -30.0),
                       margin: float = 12.0) -> sitk.Image:
        """An empty oblique image covering the model with `margin` mm to spare."""
        corners = np.array([[x, y, z] for x in (-self.lv_radius - 5, self.lv_radius + 45)
                            for y in (-self.lv_radius - 5, self.lv_radius + 5)
                            for z in (-5, self.lv_length + 45)], float)
        direction = rotation_matrix(direction_deg)
        idx = (self.to_lps(corners) @ direction)      # coordinates along the grid axes
        lo, hi = idx.min(axis=0) - margin, idx.max(axis=0) + margin
        size = np.ceil((hi - lo) / spacing).astype(int) + 1
        image = sitk.Image([int(s) for s in size], sitk.sitkInt16)
        image.SetSpacing([spacing] * 3)
        image.SetDirection(direction.ravel().tolist())
        image.SetOrigin((direction @ lo).tolist())
        return image

    def label_map(self, grid: sitk.Image, t_fraction: float = 0.0) -> sitk.Image:
        """MM-WHS label map of the frame at cycle fraction t on `grid`."""
        lps = grid_points(grid)
        local = self.to_local(lps)
        s = float(self.amplitude(t_fraction))
        if s > 0:
            local = self.inverse_local(local, s)
        labels = self.label_local(local).reshape(grid.GetSize()[::-1])
        image = sitk.GetImageFromArray(labels.astype(np.int16))
        image.CopyInformation(grid)
        return image

    # --- mesh -------------------------------------------------------------------------------
    def tet_mesh(self, edge_mm: float = 2.0):
        """Structured tet mesh of the model: (points LPS (n,3), tets (m,4), face triangles)."""
        L, R = self.lv_length, self.lv_radius
        h = edge_mm
        # grid planes on the cap planes so the caps are exactly planar
        w_top = L + self.mitral_cut
        u_right = R + self.aortic_cut
        us = np.arange(u_right, -R - 2 * h, -h)[::-1]
        vs = np.arange(-R - h, R + 2 * h, h)
        vs = vs - vs[np.argmin(np.abs(vs))]
        ws = np.arange(w_top, -2 * h, -h)[::-1]
        nu, nv, nw = len(us), len(vs), len(ws)
        cu, cv, cw = np.meshgrid(0.5 * (us[1:] + us[:-1]), 0.5 * (vs[1:] + vs[:-1]),
                                 0.5 * (ws[1:] + ws[:-1]), indexing="ij")
        centres = np.stack([cu.ravel(), cv.ravel(), cw.ravel()], axis=1)
        inside = self.mesh_inside_local(centres).reshape(cu.shape)
        cells = np.argwhere(inside)
        node_id = lambda i, j, k: (i * nv + j) * nw + k  # noqa: E731
        corner = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                           [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]])
        cn = np.stack([node_id(cells[:, 0] + c[0], cells[:, 1] + c[1], cells[:, 2] + c[2]) for c in corner], 1)
        # Kuhn split along the main diagonal 0-6: conforming between neighbouring cubes
        kuhn = np.array([[0, 1, 2, 6], [0, 2, 3, 6], [0, 3, 7, 6], [0, 7, 4, 6], [0, 4, 5, 6], [0, 5, 1, 6]])
        tets = cn[:, kuhn].reshape(-1, 4)
        used, tets = np.unique(tets, return_inverse=True)
        tets = tets.reshape(-1, 4)
        gi, gj, gk = np.unravel_index(used, (nu, nv, nw))
        local = np.stack([us[gi], vs[gj], ws[gk]], axis=1)
        vol = _volumes(local, tets)
        tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
        triangles = boundary_triangles(tets)
        tri_local = local[triangles]
        on_top = np.all(np.abs(tri_local[:, :, 2] - w_top) < 1e-6, axis=1)
        on_right = np.all(np.abs(tri_local[:, :, 0] - u_right) < 1e-6, axis=1)
        faces = {"mitral": triangles[on_top], "aortic": triangles[on_right],
                 "wall": triangles[~on_top & ~on_right]}
        return self.to_lps(local), tets, faces


def grid_points(grid: sitk.Image) -> np.ndarray:
    """Physical (LPS) coordinates of every voxel, in numpy (z, y, x) raveled order."""
    size = grid.GetSize()
    k, j, i = np.meshgrid(np.arange(size[2]), np.arange(size[1]), np.arange(size[0]), indexing="ij")
    index = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.float64)
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    return np.asarray(grid.GetOrigin()) + (index * np.asarray(grid.GetSpacing())) @ direction.T


def _volumes(points, tets):
    a = points[tets[:, 0]]
    return np.einsum("ij,ij->i", points[tets[:, 1]] - a,
                     np.cross(points[tets[:, 2]] - a, points[tets[:, 3]] - a)) / 6.0


def boundary_triangles(tets: np.ndarray) -> np.ndarray:
    """Faces used by exactly one tet, oriented outwards (for positively oriented tets)."""
    # faces opposite each vertex, ordered so that the normal points away from that vertex
    local_faces = np.array([[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]])
    faces = tets[:, local_faces].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]


def write_mesh_complete(folder: str | os.PathLike, points: np.ndarray, tets: np.ndarray,
                        faces: dict[str, np.ndarray]) -> dict[str, Path]:
    """Write an svMultiPhysics mesh-complete folder (vtu + exterior + walls_combined + faces)."""
    folder = Path(folder)
    (folder / "mesh-surfaces").mkdir(parents=True, exist_ok=True)
    grid = vtk.vtkUnstructuredGrid()
    grid.SetPoints(_vtk_points(points))
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtk(np.arange(0, 4 * len(tets) + 1, 4), array_type=vtk.VTK_ID_TYPE),
                  numpy_to_vtk(tets.ravel().astype(np.int64), array_type=vtk.VTK_ID_TYPE))
    grid.SetCells(vtk.VTK_TETRA, cells)
    grid.GetPointData().AddArray(_int_array("GlobalNodeID", np.arange(1, len(points) + 1)))
    grid.GetCellData().AddArray(_int_array("GlobalElementID", np.arange(1, len(tets) + 1)))
    paths = {"mesh": folder / "mesh-complete.mesh.vtu"}
    write_mesh(grid, paths["mesh"])
    parent = _parent_tets(tets)
    all_faces = []
    for name, tri in faces.items():
        poly = _face_polydata(points, tri, parent, FACE_TAGS[name])
        paths[name] = folder / "mesh-surfaces" / f"{name}.vtp"
        write_mesh(poly, paths[name])
        all_faces.append((tri, FACE_TAGS[name]))
    exterior = _face_polydata(points, np.concatenate([t for t, _ in all_faces]), parent,
                              np.concatenate([np.full(len(t), tag) for t, tag in all_faces]))
    write_mesh(exterior, folder / "mesh-complete.exterior.vtp")
    write_mesh(_face_polydata(points, faces["wall"], parent, 1), folder / "walls_combined.vtp")
    return paths



def mesh_complete_model(heart: SyntheticHeart, folder: str | os.PathLike, edge_mm: float = 4.0):
    """The heart's tet mesh written as a mesh-complete folder and read back as the motion stages
    read the exported model (`MeshModel`)."""
    from .model import load_mesh_complete

    write_mesh_complete(folder, *heart.tet_mesh(edge_mm=edge_mm))
    return load_mesh_complete(folder)


def _vtk_points(points):
    pts = vtk.vtkPoints()
    pts.SetDataTypeToDouble()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, np.float64), deep=True))
    return pts


def _int_array(name, values):
    array = numpy_to_vtk(np.ascontiguousarray(values, np.int32), deep=True, array_type=vtk.VTK_INT)
    array.SetName(name)
    return array


def _parent_tets(tets):
    local_faces = np.array([[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]])
    keys = np.sort(tets[:, local_faces].reshape(-1, 3), axis=1)
    owner = np.repeat(np.arange(len(tets)), 4)
    return {tuple(k): o for k, o in zip(keys.tolist(), owner.tolist())}


def _face_polydata(points, tri, parent, tag):
    nodes, local = np.unique(tri, return_inverse=True)
    poly = vtk.vtkPolyData()
    poly.SetPoints(_vtk_points(points[nodes]))
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtk(np.arange(0, 3 * len(tri) + 1, 3), array_type=vtk.VTK_ID_TYPE),
                  numpy_to_vtk(local.ravel().astype(np.int64), array_type=vtk.VTK_ID_TYPE))
    poly.SetPolys(cells)
    poly.GetPointData().AddArray(_int_array("GlobalNodeID", nodes + 1))
    owners = [parent[tuple(k)] + 1 for k in np.sort(tri, axis=1).tolist()]
    poly.GetCellData().AddArray(_int_array("GlobalElementID", owners))
    poly.GetCellData().AddArray(_int_array("ModelFaceID", np.broadcast_to(tag, (len(tri),))))
    return poly
