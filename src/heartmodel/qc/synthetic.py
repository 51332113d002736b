"""Small synthetic results folders shaped like the stage outputs (for tests and report demos).

Blobs on an oblique, anisotropic grid stand in for the heart; a box of tets with its top
split into a mitral and an aortic cap stands in for the model. Nothing here is anatomy:
it only has the file layout, arrays and physical space of the real outputs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import SimpleITK as sitk
import vtk

from ..atomic import write_json, write_text
from ..geometry.meshutil import TriMesh, to_polydata, to_unstructured_grid
from ..imageio import write_image
from ..labels import AO, LA, LV, LV_MYO
from ..svfsi.simulation import SimulationParams, estimated_cost
from ..vtkio import write_mesh

GRID_SIZE = (40, 36, 26)
GRID_SPACING = (1.0, 1.25, 1.8)
GRID_ORIGIN = (-20.0, 35.0, 90.0)


def rotation(axis, angle_deg) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def frame_grid(size=GRID_SIZE, spacing=GRID_SPACING, origin=GRID_ORIGIN, angle_deg: float = 25.0) -> sitk.Image:
    grid = sitk.Image([int(s) for s in size], sitk.sitkFloat32)
    grid.SetSpacing(spacing)
    grid.SetOrigin(origin)
    grid.SetDirection(rotation((1, 2, 3), angle_deg).ravel().tolist())
    return grid


def physical_points(grid: sitk.Image) -> np.ndarray:
    """LPS mm of every voxel, array [z, y, x, 3]."""
    size = grid.GetSize()
    k, j, i = np.meshgrid(*(np.arange(n) for n in size[::-1]), indexing="ij")
    index = np.stack([i, j, k], axis=-1) * np.asarray(grid.GetSpacing())
    return np.asarray(grid.GetOrigin()) + index @ np.asarray(grid.GetDirection()).reshape(3, 3).T


def grid_centre(grid: sitk.Image) -> np.ndarray:
    return np.asarray(grid.TransformContinuousIndexToPhysicalPoint([(s - 1) / 2 for s in grid.GetSize()]))


def heart_labels(grid: sitk.Image, lv_scale: float = 1.0, lv_semi_mm=(11.0, 9.0, 8.0), shift_mm=(0, 0, 0)):
    """LV ellipsoid (+ myocardium shell), LA and Ao spheres, as a label image on `grid`."""
    points = physical_points(grid) - grid_centre(grid) - np.asarray(shift_mm, float)
    semi = np.asarray(lv_semi_mm) * lv_scale
    r_lv = np.sqrt(((points / semi) ** 2).sum(-1))
    labels = np.zeros(points.shape[:3], np.uint16)
    labels[r_lv <= 1.0 + 3.0 / semi.min()] = LV_MYO
    labels[r_lv <= 1.0] = LV
    labels[np.linalg.norm(points - (0, 0, semi[2] + 6.0), axis=-1) <= 6.5] = LA
    labels[np.linalg.norm(points - (semi[0] + 4.0, 0, 4.0), axis=-1) <= 5.0] = AO
    image = sitk.GetImageFromArray(labels)
    image.CopyInformation(grid)
    return image


def box_tets(centre, size_mm=(20.0, 16.0, 18.0), cells=(5, 4, 4)) -> tuple[np.ndarray, np.ndarray]:
    """Points and positively oriented tets (6 per hexahedron) of a box."""
    axes = [np.linspace(-s / 2, s / 2, n + 1) for s, n in zip(size_mm, cells)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) + np.asarray(centre)
    nx, ny, nz = (n + 1 for n in cells)

    def node(i, j, k):
        return (i * ny + j) * nz + k

    tets = []
    for i in range(cells[0]):
        for j in range(cells[1]):
            for k in range(cells[2]):
                v = [node(i + a, j + b, k + c) for a, b, c in
                     ((0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1))]
                # Kuhn split around the 0-6 diagonal: conforming between neighbouring boxes
                ring = (1, 2, 3, 7, 4, 5)
                tets += [[v[0], v[ring[n]], v[ring[(n + 1) % 6]], v[6]] for n in range(6)]
    tets = np.asarray(tets)
    from .meshstats import signed_tet_volumes

    flip = signed_tet_volumes(grid, tets) < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    return grid, tets


def boundary_triangles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Outward triangles of the faces that belong to one tet only."""
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]])
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]


def polydata(points: np.ndarray, triangles: np.ndarray, cell_arrays=None, point_arrays=None) -> vtk.vtkPolyData:
    return to_polydata(TriMesh(np.asarray(points, float), np.asarray(triangles, np.int64)), cell_arrays, point_arrays)


def face_tags(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """1 wall; the top (z max) face split in x: 2 mitral, 3 aortic."""
    centres = points[triangles].mean(axis=1)
    top = np.isclose(points[triangles][:, :, 2], points[:, 2].max()).all(axis=1)
    ids = np.ones(len(triangles), np.int32)
    mid = np.median(points[:, 0])
    ids[top & (centres[:, 0] < mid)] = 2
    ids[top & (centres[:, 0] >= mid)] = 3
    return ids


def write_model(root: Path, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    points, tets = box_tets(centre)
    write_mesh(to_unstructured_grid(points, tets), root / "mesh-complete" / "mesh-complete.mesh.vtu")
    triangles = boundary_triangles(points, tets)
    ids = face_tags(points, triangles)
    write_mesh(polydata(points, triangles, {"ModelFaceID": ids}), root / "model" / "remeshed.vtp")
    for face, name in ((1, "wall"), (2, "mitral"), (3, "aortic")):
        used = np.unique(triangles[ids == face])
        local = np.searchsorted(used, triangles[ids == face])
        write_mesh(polydata(points[used], local, {"ModelFaceID": np.full(len(local), face)},
                            {"GlobalNodeID": used + 1}), root / "mesh-complete" / "mesh-surfaces" / f"{name}.vtp")
    return points, tets


def frame_scale(frame: int, n_frames: int) -> float:
    """LV size over the cycle: 1 at end diastole (frame 0), about 0.8 at end systole."""
    return 1.0 - 0.2 * np.sin(np.pi * frame / n_frames) ** 2 if n_frames > 1 else 1.0


def write_case(results: str | Path, logs: str | Path, case: str, n_frames: int = 1,
               failed_stage: str | None = None, truth_dir: str | Path | None = None,
               reason: str = "LV label missing in the segmentation", seed: int = 0) -> Path:
    """One case's results; with `failed_stage` only what exists before that stage, and its marker."""
    rng = np.random.default_rng(seed)
    root = Path(results) / case
    grid = frame_grid()
    iso = sitk.Image([int(round(s * sp / 1.2)) + 4 for s, sp in zip(GRID_SIZE, GRID_SPACING)], sitk.sitkUInt8)
    iso.SetSpacing((1.2,) * 3)
    iso.SetDirection(grid.GetDirection())
    iso.SetOrigin(grid.TransformContinuousIndexToPhysicalPoint([-2.0, -2.0, -2.0]))
    volumes = {}
    for f in range(n_frames):
        frame = f"{f:02d}"
        labels = heart_labels(grid, frame_scale(f, n_frames))
        array = sitk.GetArrayFromImage(labels)
        intensity = np.where(np.isin(array, (LV, LA, AO)), 350.0, np.where(array == LV_MYO, 80.0, -50.0))
        image = sitk.GetImageFromArray((intensity + rng.normal(0, 25, intensity.shape)).astype(np.float32))
        image.CopyInformation(grid)
        write_image(image, root / "images" / f"frame{frame}.nii.gz")
        if failed_stage == "segment":
            continue
        write_image(labels, root / "segmentation" / f"frame{frame}.nii.gz")
        clean = sitk.Resample(labels, iso, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt16)
        clean = sitk.ChangeLabel(clean, {LV_MYO: 0})
        write_image(clean, root / "cleanup" / f"frame{frame}.nii.gz")
        volumes[frame] = float((array == LV).sum() * np.prod(GRID_SPACING) / 1000.0)
        if truth_dir is not None:
            truth = heart_labels(grid, frame_scale(f, n_frames), shift_mm=(1.0, 0.0, 0.0))
            write_image(truth, Path(truth_dir) / case / "labels" / f"frame{frame}.nii.gz")
    _write_bookkeeping(root, Path(logs) / case, n_frames, failed_stage)
    if truth_dir is not None:
        truth_volumes = [float(4 / 3 * np.pi * np.prod(np.asarray((11.0, 9.0, 8.0)) * frame_scale(f, n_frames)) / 1000)
                         for f in range(n_frames)]
        write_json(Path(truth_dir) / case / "truth.json",
                   {"n_frames": n_frames, "lv_volume_ml": truth_volumes,
                    "ef": (max(truth_volumes) - min(truth_volumes)) / max(truth_volumes) if n_frames > 1 else None})
    if failed_stage is not None:
        name = f"{failed_stage}_frame00" if failed_stage == "segment" else failed_stage
        marker = root / "status" / f"{name}.failed"
        write_text(marker, f"case '{case}' stage '{failed_stage}': {reason}\n")
        return root
    write_json(root / "reference.json", {"frame": "00", "lv_volume_ml": volumes})
    centre = grid_centre(grid)
    points, tets = write_model(root, centre)
    write_json(root / "qc" / "mesh.json", {"n_nodes": int(len(points)), "n_tets": int(len(tets)),
                                           "trim": {"mitral_distance_mm": 22.0, "aortic_distance_mm": 30.0},
                                           "warnings": ["aortic trimming distance reduced from 45.0 to 30.0 mm"]})
    if n_frames > 1:
        base = centre - (0, 0, 9.0)
        rows = ["frame,time_s,volume_ml"]
        for f in range(n_frames):
            moved = base + (points - base) * (1, 1, frame_scale(f, n_frames))
            write_mesh(to_unstructured_grid(moved, tets), root / "motion" / f"frame{f:02d}.vtu")
            rows.append(f"{f},{f / n_frames:.4f},{volumes[f'{f:02d}']:.4f}")
        write_text(root / "motion" / "volume_curve.csv", "\n".join(rows) + "\n")
        params = SimulationParams()
        steps = 200 * params.steps_per_interval
        write_json(root / "simulation" / "simulation.json",
                   {"case": case, "n_time_steps": steps, "time_step_s": 1.0 / steps, "n_cycles": 1,
                    "n_nodes": int(len(points)), "segments": [{"phase": "systole"}, {"phase": "diastole"}],
                    "estimated_cost": estimated_cost(len(points), steps, params)})
    return root


def _write_bookkeeping(root: Path, log_dir: Path, n_frames: int, failed_stage: str | None) -> None:
    header = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
    for f in range(n_frames):
        write_text(root / "benchmarks" / f"preprocess_frame{f:02d}.tsv",
                   header + "1.50\t0:00:01\t210.5\t400\t1\t1\t0\t0\t0\t1\n")
    write_text(log_dir / "preprocess_frame00.log",
               "2026-01-01 10:00:00,000 INFO [preprocess:x:frame00] start\n"
               "2026-01-01 10:00:01,000 WARNING [preprocess:x:frame00] large slice gap 2.5 mm\n")
    if failed_stage is None:
        write_text(root / "benchmarks" / "tetmesh.tsv", header + "12.25\t0:00:12\t1024.0\t2000\t1\t1\t0\t0\t0\t12\n")
