"""QC pictures (PNG, offscreen): mask overlays, the model by face, volume curve, tet quality."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on cluster nodes
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import SimpleITK as sitk  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ..atomic import atomic_path  # noqa: E402
from ..labels import LABEL_NAMES, LV  # noqa: E402
from . import meshstats  # noqa: E402
from .params import QCParams  # noqa: E402
from .render import FACE_COLOURS, FACE_NAMES, view_direction  # noqa: E402

log = logging.getLogger(__name__)

LABEL_COLOURS = {205: "#f28e2b", 420: "#4e79a7", 500: "#e15759", 550: "#b07aa1",
                 600: "#76b7b2", 820: "#59a14f", 850: "#edc948"}


def save(fig, path: str | os.PathLike, dpi: int) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    plt.close(fig)


def on_grid(mask: sitk.Image, grid: sitk.Image) -> np.ndarray:
    """Label map resampled (nearest) onto the image grid, as an array [k, j, i]."""
    resampled = sitk.Resample(mask, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0, mask.GetPixelID())
    return sitk.GetArrayFromImage(resampled)


def lv_centre_index(*label_arrays: np.ndarray) -> tuple[int, ...]:
    """Voxel index [k, j, i] of the LV centroid (first map that has LV, else any foreground)."""
    for wanted in (lambda a: a == LV, lambda a: a > 0):
        for array in label_arrays:
            if array is not None and (hit := np.argwhere(wanted(array))).size:
                return tuple(int(round(c)) for c in hit.mean(axis=0))
    return tuple(s // 2 for s in label_arrays[0].shape)


def slice_planes(shape, centre, spacing):
    """(name, slicer, row spacing, column spacing) of the three planes of the image's own axes."""
    k, j, i = centre
    sx, sy, sz = spacing
    return [(f"k = {k} (i-j plane)", (k, slice(None), slice(None)), sy, sx),
            (f"j = {j} (i-k plane)", (slice(None), j, slice(None)), sz, sx),
            (f"i = {i} (j-k plane)", (slice(None), slice(None), i), sz, sy)]


def label_rgba(labels: np.ndarray, alpha: float) -> np.ndarray:
    rgba = np.zeros(labels.shape + (4,))
    for value, colour in LABEL_COLOURS.items():
        hit = labels == value
        if hit.any():
            rgba[hit] = (*to_rgb(colour), alpha)
    return rgba


def overlay_figure(image_path, segmentation_path, cleanup_path, out_png, params: QCParams | None = None,
                   title: str = "") -> None:
    """Segmentation (filled) and cleaned mask (outlines) on three orthogonal slices through the LV."""
    params = params or QCParams()
    image = sitk.Cast(sitk.ReadImage(str(image_path)), sitk.sitkFloat32)
    array = sitk.GetArrayFromImage(image)
    seg = on_grid(sitk.ReadImage(str(segmentation_path)), image) if segmentation_path else None
    clean = on_grid(sitk.ReadImage(str(cleanup_path)), image) if cleanup_path else None
    centre = lv_centre_index(*(a for a in (seg, clean) if a is not None), array)
    sample = array[::2, ::2, ::2]
    lo, hi = np.percentile(sample, params.display_percentiles)
    rows = [("segmentation", seg), ("cleaned mask", clean)]
    rows = [(name, a) for name, a in rows if a is not None]
    fig, axes = plt.subplots(len(rows), 3, figsize=(13, 4.4 * len(rows)), squeeze=False)
    for r, (name, labels) in enumerate(rows):
        for c, (plane, where, row_sp, col_sp) in enumerate(slice_planes(array.shape, centre, image.GetSpacing())):
            ax = axes[r, c]
            grey = array[where]
            ax.imshow(grey, cmap="gray", vmin=lo, vmax=hi, origin="lower", aspect=row_sp / col_sp,
                      interpolation="nearest")
            cut = labels[where]
            if name == "segmentation":
                ax.imshow(label_rgba(cut, params.overlay_alpha), origin="lower", aspect=row_sp / col_sp,
                          interpolation="nearest")
            else:
                for value, colour in LABEL_COLOURS.items():
                    if (cut == value).any():
                        ax.contour(cut == value, levels=[0.5], colors=[colour], linewidths=1.4)
            ax.set_title(f"{name}: {plane}", fontsize=10)
            ax.set_xticks([])
            ax.set_yticks([])
    present = sorted(set().union(*(np.unique(a).tolist() for _, a in rows)) & set(LABEL_COLOURS))
    fig.legend(handles=[Patch(color=LABEL_COLOURS[v], label=LABEL_NAMES.get(v, str(v))) for v in present],
               loc="lower center", ncol=max(len(present), 1), frameon=False)
    fig.suptitle(title or "masks on the image", fontsize=12)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    save(fig, out_png, params.figure_dpi)


# --- the model by face -----------------------------------------------------------------------

def render_with_vtk(surface_path, views, timeout_s: float, size: int = 640) -> list[np.ndarray] | None:
    """View images from a child VTK process, or None when offscreen rendering is unavailable."""
    src = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
    with tempfile.TemporaryDirectory(prefix="qc-render-") as tmp:
        prefix = str(Path(tmp) / "view")
        try:
            proc = subprocess.run([sys.executable, "-m", "heartmodel.qc.render", str(surface_path), prefix,
                                   *views, "--size", str(size)], env=env, capture_output=True, text=True,
                                  encoding="utf-8", errors="replace", timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("VTK offscreen rendering timed out after %.0f s; using matplotlib", timeout_s)
            return None
        pictures = [Path(f"{prefix}_{n}.png") for n in range(len(views))]
        if proc.returncode != 0 or not all(p.exists() for p in pictures):
            log.warning("VTK offscreen rendering failed (%s); using matplotlib",
                        (proc.stderr.strip().splitlines() or ["exit %d" % proc.returncode])[-1])
            return None
        images = [plt.imread(str(p)) for p in pictures]
    if any(np.ptp(img[..., :3]) < 1e-3 for img in images):   # a blank frame buffer
        log.warning("VTK offscreen rendering gave blank images; using matplotlib")
        return None
    return images


def decimated_faces(surface, max_triangles: int):
    """(points, triangles, face ids), reduced per face when there are too many to plot."""
    import vtk

    ids = meshstats.face_ids(surface)
    n = surface.GetNumberOfCells()
    if n <= max_triangles or ids is None:
        triangles = meshstats.cells_of(surface, vtk.VTK_TRIANGLE, 3)
        return meshstats.points_of(surface), triangles, ids if ids is not None else np.ones(len(triangles), int)
    parts = []
    for face in np.unique(ids):
        threshold = vtk.vtkThreshold()
        threshold.SetInputData(surface)
        threshold.SetInputArrayToProcess(0, 0, 0, vtk.vtkDataObject.FIELD_ASSOCIATION_CELLS, "ModelFaceID")
        threshold.SetLowerThreshold(face - 0.5)
        threshold.SetUpperThreshold(face + 0.5)
        geometry = vtk.vtkGeometryFilter()
        geometry.SetInputConnection(threshold.GetOutputPort())
        triangulate = vtk.vtkTriangleFilter()
        triangulate.SetInputConnection(geometry.GetOutputPort())
        decimate = vtk.vtkQuadricDecimation()
        decimate.SetInputConnection(triangulate.GetOutputPort())
        decimate.SetTargetReduction(max(0.0, 1.0 - max_triangles / n))
        decimate.Update()
        part = decimate.GetOutput()
        triangles = meshstats.cells_of(part, vtk.VTK_TRIANGLE, 3)
        parts.append((meshstats.points_of(part), triangles, np.full(len(triangles), face)))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    return (np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] + o for p, o in zip(parts, offsets)]),
            np.concatenate([p[2] for p in parts]))


def draw_with_matplotlib(ax, points, triangles, ids, view: str) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    direction, _ = view_direction(view)
    tri = points[triangles]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    shade = 0.35 + 0.65 * np.abs(normals @ np.asarray(direction, float))   # headlight
    base = np.array([FACE_COLOURS.get(int(i), (0.6, 0.6, 0.6)) for i in ids])
    ax.add_collection3d(Poly3DCollection(tri, facecolors=base * shade[:, None], linewidths=0))
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = (hi - lo).max() / 2
    mid = (hi + lo) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    d = np.asarray(direction, float)
    ax.view_init(elev=float(np.degrees(np.arcsin(d[2]))), azim=float(np.degrees(np.arctan2(d[1], d[0]))))
    ax.set_axis_off()


def model_figure(surface_path, out_png, params: QCParams | None = None, title: str = "") -> str:
    """The final surface coloured by ModelFaceID from the configured views; returns the renderer used."""
    from ..vtkio import read_mesh

    params = params or QCParams()
    views = list(params.model_views)
    for view in views:
        view_direction(view)   # a typo in the config fails here, with the allowed names
    surface = read_mesh(surface_path)
    if surface.GetNumberOfCells() == 0:
        raise ValueError(f"{surface_path}: the surface has no cells")
    pictures = None
    if params.renderer in ("auto", "vtk"):
        pictures = render_with_vtk(surface_path, views, params.render_timeout_s)
        if pictures is None and params.renderer == "vtk":
            raise RuntimeError("VTK offscreen rendering failed (qc.renderer: vtk); set it to auto or matplotlib")
    used = "vtk" if pictures is not None else "matplotlib"
    fig = plt.figure(figsize=(6 * len(views), 6.4))
    if pictures is None:
        points, triangles, ids = decimated_faces(surface, params.max_plot_triangles)
    for n, view in enumerate(views):
        if pictures is not None:
            ax = fig.add_subplot(1, len(views), n + 1)
            ax.imshow(pictures[n])
            ax.set_axis_off()
        else:
            ax = fig.add_subplot(1, len(views), n + 1, projection="3d")
            draw_with_matplotlib(ax, points, triangles, ids, view)
        ax.set_title(f"{view} view", fontsize=11)
    present = np.unique(meshstats.face_ids(surface)) if meshstats.face_ids(surface) is not None else [1]
    fig.legend(handles=[Patch(color=FACE_COLOURS[int(i)], label=FACE_NAMES[int(i)]) for i in present
                        if int(i) in FACE_COLOURS], loc="lower center", ncol=3, frameon=False)
    fig.suptitle(title or "model faces", fontsize=12)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    save(fig, out_png, params.figure_dpi)
    return used


# --- curves and histograms -------------------------------------------------------------------

def volume_curve_figure(metrics: dict, out_png, params: QCParams | None = None, cycle_duration_s: float = 1.0,
                        curve=None, truth_ml: dict[str, float] | None = None, title: str = "") -> None:
    """LV volume over the cycle: frame samples, the interpolated curve, the model volume, truth."""
    params = params or QCParams()
    frames = metrics.get("lv_volume_ml") or {}
    n = max(len(metrics.get("frames") or frames), 1)
    times = curve.frame_times_s if curve and curve.frame_times_s else {}

    def t_of(frame: str) -> float:
        return times.get(frame, int(frame) * cycle_duration_s / n)

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    if curve and len(curve.volumes_ml) > len(frames):
        ax.plot(curve.times_s, curve.volumes_ml, "-", color="#4e79a7", lw=1.5, label="interpolated")
    if frames:
        ax.plot([t_of(f) for f in frames], list(frames.values()), "o", color="#e15759",
                label=f"frames ({metrics.get('lv_volume_source') or 'LV'})")
    model = metrics.get("model_volume_ml") or {}
    if len(model) > 1:
        ax.plot([t_of(f) for f in model], list(model.values()), "s--", color="#999999", ms=4,
                label="tet mesh volume (incl. LA/Ao stubs)")
    if truth_ml:
        ax.plot([t_of(f) for f in truth_ml], list(truth_ml.values()), "x:", color="#59a14f", label="truth")
    stats = [f"{k} {metrics[key]:.1f} mL" for k, key in (("EDV", "edv_ml"), ("ESV", "esv_ml"))
             if metrics.get(key) is not None]
    if metrics.get("ef") is not None:
        stats.append(f"EF {metrics['ef']:.1%}")
    ax.set_xlabel("time in cycle (s)")
    ax.set_ylabel("LV volume (mL)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title((title + ": " if title else "") + ", ".join(stats), fontsize=11)
    fig.tight_layout()
    save(fig, out_png, params.figure_dpi)


def tet_quality_figure(mesh_path, out_png, params: QCParams | None = None, motion: dict | None = None,
                       title: str = "") -> None:
    """Histograms of dihedral angles and radius ratio; minimum tet volume per frame if moving."""
    from ..vtkio import read_mesh

    params = params or QCParams()
    points, tets = meshstats.tets_of(read_mesh(mesh_path))
    if not len(tets):
        raise ValueError(f"{mesh_path}: no tetrahedra")
    dihedral = meshstats.dihedral_angles_deg(points, tets).ravel()
    ratio = meshstats.radius_ratio(points, tets)
    panels = 3 if motion else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4))
    axes[0].hist(dihedral, bins=params.histogram_bins, range=(0, 180), color="#4e79a7")
    axes[0].set_xlabel("dihedral angle (deg)")
    axes[0].set_title(f"min {dihedral.min():.1f}, max {dihedral.max():.1f} deg", fontsize=10)
    shown = np.clip(ratio[np.isfinite(ratio)], 1, 10)
    axes[1].hist(shown, bins=params.histogram_bins, range=(1, 10), color="#f28e2b")
    axes[1].set_xlabel("radius ratio R/(3r) (1 = regular; clipped at 10)")
    axes[1].set_title(f"mean {np.mean(shown):.2f}, max {ratio.max():.2f}", fontsize=10)
    for ax in axes[:2]:
        ax.set_yscale("log")
        ax.set_ylabel("count")
    if motion:
        frames = sorted(motion)
        values = [motion[f]["min_tet_volume_mm3"] for f in frames]
        axes[2].bar(frames, values, color=["#e15759" if v <= 0 else "#59a14f" for v in values])
        axes[2].axhline(0, color="k", lw=0.8)
        axes[2].set_xlabel("frame")
        axes[2].set_ylabel("min tet volume (mm$^3$)")
        axes[2].set_title("smallest tet per moved frame", fontsize=10)
    fig.suptitle(title or f"{len(tets)} tets, {len(points)} nodes", fontsize=12)
    fig.tight_layout()
    save(fig, out_png, params.figure_dpi)
