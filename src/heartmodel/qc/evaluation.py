"""Accuracy against ground truth: label overlap and surface distances, volumes and EF.

Truth for a case lives in `<truth_dir>/<case>/labels/frameNN.nii.gz` (MM-WHS label maps) with
an optional `<truth_dir>/<case>/truth.json` (LV volume per frame, EF), as the phantom writes
them; a user's manual labels use the same layout. Distances are in mm on the segmentation's
own (anisotropic, oblique) grid: SimpleITK measures with the real spacing. A structure's surface
is its voxels with a background voxel among their 26 neighbours (the border ITK's Maurer
distance map uses); where a structure leaves the field of view the image edge is no surface.
Surface distances are between voxel centres of the two surfaces.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from ..atomic import atomic_path
from ..labels import AO, LA, LABEL_NAMES, LV
from . import meshstats
from .sources import CasePaths, find_key, finite, per_frame, read_json

OVERLAP_COLUMNS = ["case", "frame", "structure", "label", "dice", "jaccard", "assd_mm", "hausdorff_mm",
                   "hd95_mm", "boundary_offset_mm", "volume_ml", "truth_volume_ml", "volume_error_pct"]
VOLUME_COLUMNS = ["case", "frame", "truth_lv_volume_ml", "seg_lv_volume_ml", "seg_lv_error_pct",
                  "pipeline_lv_volume_ml", "pipeline_lv_error_pct", "model_volume_ml",
                  "truth_model_volume_ml", "model_volume_error_pct"]
FRAME_NAME = re.compile(r"frame(\d+)")


@dataclass
class Truth:
    folder: Path
    labels: dict[str, Path] = field(default_factory=dict)     # frame id -> label map
    lv_volume_ml: dict[str, float] = field(default_factory=dict)
    ef: float | None = None


def _frame_values(value) -> dict[str, float]:
    """Per-frame numbers from a list/dict, or from the first sub-dict that holds them."""
    if isinstance(value, list) and value and isinstance(value[0], dict):
        return per_frame([finite(find_key(v, "lv_volume_ml", "lv_volume", "volume_ml")) for v in value])
    direct = per_frame(value)
    if direct or not isinstance(value, dict):
        return direct
    for key in ("continuous", "analytic", "exact", "labels", "voxel", "label_map"):
        if key in value and (found := per_frame(value[key])):
            return found
    return next((found for v in value.values() if (found := per_frame(v))), {})


def _number(value) -> float | None:
    if isinstance(value, dict):
        for key in ("continuous", "analytic", "exact", "labels", "voxel"):
            if (v := finite(value.get(key))) is not None:
                return v
        return next((v for x in value.values() if (v := finite(x)) is not None), None)
    return finite(value)


def read_truth(case_dir: str | Path) -> Truth | None:
    """The truth of one case, or None when it has no label maps."""
    from ..cohort import natural_sorted
    from ..imageio import is_image_file

    case_dir = Path(case_dir)
    folder = case_dir / "labels" if (case_dir / "labels").is_dir() else case_dir
    files = natural_sorted([p for p in folder.glob("*") if p.is_file() and is_image_file(p)], key=lambda p: p.name)
    if not files:
        return None
    truth = Truth(folder=case_dir)
    for index, path in enumerate(files):
        match = FRAME_NAME.search(path.name)
        truth.labels[f"{int(match.group(1)) if match else index:02d}"] = path
    data = read_json(case_dir / "truth.json") or {}
    truth.lv_volume_ml = _frame_values(find_key(data, "lv_volume_ml", "lv_volumes_ml", "lv_volume", "frames"))
    ef = _number(find_key(data, "ef", "ejection_fraction", "lv_ef"))
    truth.ef = ef / 100.0 if ef is not None and ef > 1.5 else ef
    return truth


# --- label maps ----------------------------------------------------------------------------

def onto(image: sitk.Image, grid: sitk.Image) -> sitk.Image:
    """`image` on `grid` (nearest neighbour), unless it already is."""
    from ..imageio import same_grid

    if same_grid(image, grid):
        image = sitk.Image(image)
        image.CopyInformation(grid)
        return image
    return sitk.Resample(image, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0, image.GetPixelID())


def _crop_box(a: np.ndarray, b: np.ndarray, margin: int = 3) -> tuple[list[int], list[int]]:
    """ITK index and size (x, y, z) of the box around both masks (arrays are z, y, x)."""
    hit = np.argwhere(a | b)
    lo = np.maximum(hit.min(axis=0) - margin, 0)
    hi = np.minimum(hit.max(axis=0) + margin + 1, a.shape)
    return [int(v) for v in lo[::-1]], [int(v) for v in (hi - lo)[::-1]]


def boundary_offset(source: sitk.Image, target: sitk.Image) -> np.ndarray:
    """Signed distances (mm) from the contour voxels of `source` to `target`'s contour: positive
    outside `target`, negative inside, 0 on it. Their mean says which way a segmentation's wall
    sits (an over-call all round by one voxel: + one voxel), which Dice and ASSD do not."""
    # the surface: object voxels with a background voxel among their 26 neighbours, the border
    # the Maurer distance map measures to (so both directions use the same surface).
    # GetArrayFromImage (a copy): a view of a temporary image would dangle.
    contour = sitk.GetArrayFromImage(sitk.LabelContour(source, fullyConnected=True)) > 0
    distance = sitk.SignedMaurerDistanceMap(target, insideIsPositive=False, squaredDistance=False,
                                            useImageSpacing=True)
    return sitk.GetArrayFromImage(distance)[contour].astype(float)


def structure_metrics(seg: np.ndarray, truth: np.ndarray, grid: sitk.Image, percentile: float = 95.0) -> dict:
    """Dice, Jaccard, ASSD, Hausdorff, HDxx and the mean boundary offset (`boundary_offset`) of two
    boolean masks on `grid` ([z, y, x] arrays)."""
    voxel_ml = float(np.prod(grid.GetSpacing())) / 1000.0
    out = {"volume_ml": float(seg.sum()) * voxel_ml, "truth_volume_ml": float(truth.sum()) * voxel_ml}
    nan = float("nan")
    if not seg.any() or not truth.any():
        out.update(dice=0.0 if (seg.any() or truth.any()) else nan, jaccard=0.0 if (seg.any() or truth.any()) else nan,
                   assd_mm=nan, hausdorff_mm=nan, hd95_mm=nan, boundary_offset_mm=nan)
        return _with_error(out)
    index, size = _crop_box(seg, truth)
    images = []
    for mask in (seg, truth):
        image = sitk.GetImageFromArray(mask.astype(np.uint8))
        image.CopyInformation(grid)
        images.append(sitk.RegionOfInterest(image, size, index))
    overlap = sitk.LabelOverlapMeasuresImageFilter()
    overlap.Execute(images[1], images[0])   # (target = truth, source = segmentation)
    offset = boundary_offset(images[0], images[1])
    d_ab, d_ba = np.abs(offset), np.abs(boundary_offset(images[1], images[0]))
    both = np.concatenate([d_ab, d_ba])
    out.update(dice=overlap.GetDiceCoefficient(1), jaccard=overlap.GetJaccardCoefficient(1),
               assd_mm=float(both.mean()), hausdorff_mm=float(max(d_ab.max(), d_ba.max())),
               hd95_mm=float(max(np.percentile(d_ab, percentile), np.percentile(d_ba, percentile))),
               boundary_offset_mm=float(offset.mean()))
    return _with_error(out)


def _with_error(row: dict) -> dict:
    truth = row.get("truth_volume_ml")
    row["volume_error_pct"] = 100.0 * (row["volume_ml"] - truth) / truth if truth else float("nan")
    return row


def label_metrics(segmentation: sitk.Image, truth: sitk.Image, labels: list[int] | None = None,
                  percentile: float = 95.0) -> list[dict]:
    """One row per label present in either map (or per label asked for)."""
    truth = onto(truth, segmentation)
    seg = sitk.GetArrayViewFromImage(segmentation)
    ref = sitk.GetArrayViewFromImage(truth)
    if labels is None:
        labels = sorted((set(np.unique(seg).tolist()) | set(np.unique(ref).tolist())) - {0})
    rows = []
    for label in labels:
        row = {"structure": LABEL_NAMES.get(int(label), str(label)), "label": int(label)}
        row.update(structure_metrics(seg == label, ref == label, segmentation, percentile))
        rows.append(row)
    return rows


# --- model volume against the truth region it stands for -----------------------------------

def cap_node_ids(paths: CasePaths, mesh_points: np.ndarray) -> dict[str, np.ndarray]:
    """0-based node ids of the mitral and aortic caps in the volume mesh."""
    from scipy.spatial import cKDTree

    from .metrics import read_grid

    caps = {}
    for name in ("mitral", "aortic"):
        face = read_grid(paths.face(name))
        if face is None or face.GetNumberOfPoints() < 3:
            continue
        ids = meshstats.point_ids(face)
        if ids is None or ids.max() > len(mesh_points) or ids.min() < 1:
            ids = cKDTree(mesh_points).query(meshstats.points_of(face))[1] + 1
        caps[name] = ids - 1
    return caps


def truth_model_region(truth: sitk.Image, planes: dict[str, tuple[np.ndarray, np.ndarray]]) -> float:
    """Volume (mL) of truth LV + the LA/Ao parts on the model's side of its cap planes.

    The model holds a stub of LA and Ao cut at the cap planes, so this is the truth counterpart
    of the model's volume. Each plane only trims its own structure (like the stage's trimmer),
    and of each structure only the part connected to the LV through that structure counts: an
    aortic arch that folds back to the LV's side of the plane stays out, even where it touches
    the LA.
    """
    labels = sitk.GetArrayFromImage(truth)
    lv = labels == LV
    keep = lv.copy()
    spacing, origin = np.asarray(truth.GetSpacing()), np.asarray(truth.GetOrigin())
    direction = np.asarray(truth.GetDirection()).reshape(3, 3)
    for name, label in (("mitral", LA), ("aortic", AO)):
        hit = np.argwhere(labels == label)
        if not len(hit):
            continue
        part = np.zeros_like(lv)
        if name in planes:
            centre, outward = planes[name]
            points = origin + (hit[:, ::-1] * spacing) @ direction.T      # [z, y, x] index -> LPS mm
            hit = hit[(points - centre) @ outward <= 0]
        part[tuple(hit.T)] = True
        keep |= part & _connected_to(lv, part, truth)
    return float(keep.sum()) * float(np.prod(truth.GetSpacing())) / 1000.0


def _connected_to(seed: np.ndarray, part: np.ndarray, grid: sitk.Image) -> np.ndarray:
    """Voxels of `seed | part` in a (26-)connected component that holds a seed voxel."""
    region = sitk.GetImageFromArray((seed | part).astype(np.uint8))
    region.CopyInformation(grid)
    components = sitk.GetArrayFromImage(sitk.ConnectedComponent(region, True))
    touching = np.setdiff1d(np.unique(components[seed]), [0])
    return np.isin(components, touching)


def model_frames(paths: CasePaths, reference: str | None) -> dict[str, Path]:
    frames = {f: paths.motion(f) for f in paths.motion_frames()}
    if not frames and paths.volume_mesh.exists():
        frames[reference or "00"] = paths.volume_mesh
    return frames


def model_volumes(paths: CasePaths, truth: Truth, reference: str | None) -> dict[str, dict]:
    """Per frame: tet-mesh volume and the truth region's volume behind the same cap planes."""
    from .metrics import read_grid

    static = read_grid(paths.volume_mesh)
    caps = cap_node_ids(paths, meshstats.points_of(static)) if static is not None else {}
    out = {}
    for frame, path in model_frames(paths, reference).items():
        grid = read_grid(path)
        if grid is None:
            continue
        points, tets = meshstats.tets_of(grid)
        if not len(tets):
            continue
        row = {"model_volume_ml": meshstats.mesh_volume_ml(points, tets)}
        if frame in truth.labels:
            centroid = points.mean(axis=0)
            planes = {}
            for name, ids in caps.items():
                if ids.max() < len(points):
                    centre, normal, _ = meshstats.fit_plane(points[ids])
                    planes[name] = (centre, normal if (centre - centroid) @ normal > 0 else -normal)
            row["truth_model_volume_ml"] = truth_model_region(sitk.ReadImage(str(truth.labels[frame])), planes)
        out[frame] = row
    return out


# --- a whole case --------------------------------------------------------------------------

@dataclass
class CaseEvaluation:
    case: str
    overlap: list[dict]
    volumes: list[dict]
    summary: dict


def pct(value, truth) -> float:
    return 100.0 * (value - truth) / truth if value is not None and truth else float("nan")


def ef_of(volumes: dict[str, float]) -> float | None:
    values = list(volumes.values())
    return (max(values) - min(values)) / max(values) if len(values) > 1 and max(values) > 0 else None


def evaluate_case(results: str | Path, case: str, truth_case_dir: str | Path, percentile: float = 95.0,
                  logs_dir: str | Path = "logs") -> CaseEvaluation | None:
    """Compare every segmented frame with its truth label map; volumes and EF when available."""
    from .metrics import case_metrics

    truth = read_truth(truth_case_dir)
    if truth is None:
        return None
    paths = CasePaths(Path(results), case)
    overlap = []
    for frame, truth_path in truth.labels.items():
        if not paths.segmentation(frame).exists():
            continue
        rows = label_metrics(sitk.ReadImage(str(paths.segmentation(frame))), sitk.ReadImage(str(truth_path)),
                             percentile=percentile)
        overlap += [{"case": case, "frame": frame, **row} for row in rows]
    pipeline = case_metrics(results, case, logs_dir, light=True)
    seg_lv = {r["frame"]: r["volume_ml"] for r in overlap if r["label"] == LV}
    models = model_volumes(paths, truth, pipeline.get("reference_frame"))
    volumes = []
    for frame in sorted(set(truth.lv_volume_ml) | set(seg_lv) | set(models)):
        t = truth.lv_volume_ml.get(frame)
        p = (pipeline.get("lv_volume_ml") or {}).get(frame)
        m = models.get(frame, {})
        volumes.append({"case": case, "frame": frame, "truth_lv_volume_ml": t, "seg_lv_volume_ml": seg_lv.get(frame),
                        "seg_lv_error_pct": pct(seg_lv.get(frame), t), "pipeline_lv_volume_ml": p,
                        "pipeline_lv_error_pct": pct(p, t), "model_volume_ml": m.get("model_volume_ml"),
                        "truth_model_volume_ml": m.get("truth_model_volume_ml"),
                        "model_volume_error_pct": pct(m.get("model_volume_ml"), m.get("truth_model_volume_ml"))})
    truth_ef = truth.ef if truth.ef is not None else ef_of({f: v for f, v in truth.lv_volume_ml.items()})
    summary = {"case": case, "frames_evaluated": sorted({r["frame"] for r in overlap}), "truth_ef": truth_ef,
               "pipeline_ef": pipeline.get("ef"), "seg_ef": ef_of(seg_lv)}
    for key in ("pipeline_ef", "seg_ef"):
        value = summary[key]
        summary[key.replace("_ef", "_ef_error_points")] = (100.0 * (value - truth_ef)
                                                         if value is not None and truth_ef is not None else None)
    for row in overlap:
        name = row["structure"]
        summary.setdefault("mean_dice", {}).setdefault(name, []).append(row["dice"])
        summary.setdefault("mean_assd_mm", {}).setdefault(name, []).append(row["assd_mm"])
    for key in ("mean_dice", "mean_assd_mm"):
        summary[key] = {k: float(np.nanmean(v)) if np.isfinite(v).any() else None
                        for k, v in summary.get(key, {}).items()}
    return CaseEvaluation(case, overlap, volumes, summary)


# --- output --------------------------------------------------------------------------------

def write_csv(rows: list[dict], columns: list[str], path: str | Path) -> None:
    import pandas as pd

    frame = pd.DataFrame(rows, columns=columns)
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.6g")


def write_case_evaluation(evaluation: CaseEvaluation, out_dir: str | Path) -> list[Path]:
    from ..atomic import write_json

    out_dir = Path(out_dir)
    written = [out_dir / "evaluation.csv", out_dir / "evaluation_volumes.csv", out_dir / "evaluation.json"]
    write_csv(evaluation.overlap, OVERLAP_COLUMNS, written[0])
    write_csv(evaluation.volumes, VOLUME_COLUMNS, written[1])
    write_json(written[2], evaluation.summary)
    return written


def format_table(evaluations: list[CaseEvaluation]) -> str:
    """Per case and structure: mean over frames of each measure; volumes and EF below."""
    import pandas as pd

    overlap = pd.DataFrame([r for e in evaluations for r in e.overlap], columns=OVERLAP_COLUMNS)
    if overlap.empty:
        return "no segmentation with a truth label map to evaluate"
    measures = ["dice", "jaccard", "assd_mm", "hausdorff_mm", "hd95_mm", "boundary_offset_mm", "volume_error_pct"]
    table = overlap.groupby(["case", "structure"], sort=False)[measures].mean()
    table.insert(0, "frames", overlap.groupby(["case", "structure"], sort=False)["frame"].count())
    lines = [table.to_string(float_format=lambda v: f"{v:.3f}")]
    efs = [e.summary for e in evaluations if e.summary.get("truth_ef") is not None]
    if efs:
        ef = pd.DataFrame(efs)[["case", "truth_ef", "pipeline_ef", "pipeline_ef_error_points", "seg_ef",
                                "seg_ef_error_points"]]
        lines += ["", ef.to_string(index=False, float_format=lambda v: f"{v:.3f}")]
    volumes = pd.DataFrame([r for e in evaluations for r in e.volumes], columns=VOLUME_COLUMNS)
    if not volumes.empty and volumes["model_volume_error_pct"].notna().any():
        model = volumes.groupby("case")[["model_volume_error_pct"]].agg(lambda s: s.abs().max())
        lines += ["", "max |model volume error| vs truth region behind the same caps (%):",
                  model.to_string(float_format=lambda v: f"{v:.2f}")]
    return "\n".join(lines)
