"""Dice of the segmentation networks on phantom cases never used in training; prints a table.

Each case goes through the pipeline's own path: phantom frame -> `preprocess.network_input`
(normalisation + 256³ network grid) -> `segmentation.infer.segment_frame` -> labels on the
frame's grid, compared with the phantom's true label map.

    python scripts/evaluate_segmentation.py --seeds 90000-90003 --contrasts CT,MR
    python scripts/evaluate_segmentation.py --randomised --frames 2   # random anatomies and grids
    python scripts/evaluate_segmentation.py --label-maps ../shared/data --include 'wholeheart_template2*' \
        --variants 3 --seeds 5000-5001      # real label maps rendered as CT/MR (phantom.from_labels)

With `--label-maps`, each map (MM-WHS values or 1-7) is rendered as a scan by
`heartmodel.phantom.from_labels` (3D, anatomical intensities, an oblique anisotropic grid): as it
is (variant 0) and as `--variants` randomly deformed anatomies (`segmentation.shape_augment`,
drawn from the evaluation seed, never the training seeds); one scan per seed, variant and contrast.

Training used seeds 10000-10019 (training) and 20000-20002 (validation): keep evaluation seeds
outside those ranges.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from heartmodel import labels as L  # noqa: E402
from heartmodel.phantom import PhantomParams, generate_phantom  # noqa: E402
from heartmodel.preprocess import PreprocessParams, heart_cube_normaliser, network_input  # noqa: E402
from heartmodel.qc.evaluation import boundary_offset  # noqa: E402
from heartmodel.segmentation.infer import InferParams, load_models, segment_frame  # noqa: E402
from heartmodel.segmentation.sources import random_phantom_params  # noqa: E402

TRAINING_SEEDS = set(range(10000, 10020)) | set(range(20000, 20003))
STRUCTURES = ["LV", "LA", "Ao", "LV_myocardium", "RA", "RV", "PA"]
OFFSET_STRUCTURES = ["LV", "LV_myocardium", "LA", "Ao"]
TARGETS = {"LV": 0.95, "LA": 0.90, "Ao": 0.90}


def dice(a: np.ndarray, b: np.ndarray, value: int) -> float:
    x, y = a == value, b == value
    denom = x.sum() + y.sum()
    return float(2.0 * (x & y).sum() / denom) if denom else float("nan")


def volume_ratio(pred: np.ndarray, truth: np.ndarray, value: int) -> float:
    """Predicted over true voxel count: > 1 is an over-call (Dice hides its sign)."""
    n = int((truth == value).sum())
    return float((pred == value).sum() / n) if n else float("nan")


def parse_seeds(text: str) -> list[int]:
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=str(ROOT / "resources" / "models"))
    parser.add_argument("--seeds", default="90000-90003")
    parser.add_argument("--contrasts", default="CT,MR")
    parser.add_argument("--frames", type=int, default=1, help="cardiac phases per phantom (ED first)")
    parser.add_argument("--randomised", action="store_true", help="random anatomy/grid/imaging parameters")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", help="write the per-frame results here")
    parser.add_argument("--input-size", type=int, default=InferParams().input_size,
                        help="network input side (segmentation.input_size; 0: the size trained at)")
    parser.add_argument("--roi-locate-size", type=int, default=InferParams().roi_locate_size,
                        help="segmentation.roi_locate_size (0: no first pass, the whole cube)")
    parser.add_argument("--mr-percentiles", default=None,
                        help="preprocess.mr_percentiles as LO,HI (default: the config's)")
    parser.add_argument("--mr-percentiles-over", choices=["image", "heart_cube"],
                        default=PreprocessParams().mr_percentiles_over, help="preprocess.mr_percentiles_over")
    parser.add_argument("--label-maps", help="folder of real label maps to render instead of phantoms")
    parser.add_argument("--margin-mm", default=None,
                        help="with --label-maps: field of view beyond the heart, LO,HI mm (default: the renderer's)")
    parser.add_argument("--inplane-mm", default=None,
                        help="with --label-maps: in-plane voxel size, LO,HI mm (default: the renderer's 0.6-1.0)")
    parser.add_argument("--slice-mm", default=None,
                        help="with --label-maps: slice spacing and thickness, LO,HI mm (default: the renderer's "
                             "0.8-2.0, sampled at the slice centre); given, each slice averages across itself")
    parser.add_argument("--flip", default="",
                        help="with --label-maps: flip each map along these patient axes before rendering, e.g. x "
                             "(its sides swapped: a dextrocardia, or a header with left and right swapped) or z "
                             "(slices stacked in reverse)")
    parser.add_argument("--pose-check", default="config",
                        help="segmentation.pose_check: 'config' (config/config.yaml's), 'none' or a JSON file")
    parser.add_argument("--include", default="*", help="with --label-maps: file-name glob")
    parser.add_argument("--variants", type=int, default=0, help="with --label-maps: deformed anatomies per map")
    parser.add_argument("--class-prior", default="config",
                        help="segmentation.class_prior: 'config' (config/config.yaml's), 'none', or a JSON file")
    parser.add_argument("--boundary-prior", default="config",
                        help="segmentation.boundary_prior: 'config' (config/config.yaml's), 'none', or a JSON file")
    parser.add_argument("--dump", help="folder: each scan's probabilities and truth on the networks' cube "
                                       "(scripts/calibrate_class_prior.py, calibrate_boundary_prior.py)")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(args.threads)
    models = load_models(args.weights)
    infer = InferParams(input_size=args.input_size, roi_locate_size=args.roi_locate_size,
                        class_prior=read_prior(args.class_prior, "class_prior"),
                        boundary_prior=read_prior(args.boundary_prior, "boundary_prior"),
                        pose_check=read_prior(args.pose_check, "pose_check") or None)
    print(f"class prior: {infer.class_prior or 'none'}; boundary prior: {infer.boundary_prior or 'none'}",
          file=sys.stderr, flush=True)
    percentiles = tuple(float(v) for v in args.mr_percentiles.split(",")) if args.mr_percentiles else None
    preprocess = PreprocessParams(**({"mr_percentiles": percentiles} if percentiles else {}),
                                  mr_percentiles_over=args.mr_percentiles_over)
    seeds = parse_seeds(args.seeds)
    if TRAINING_SEEDS & set(seeds):
        parser.error(f"seeds {sorted(TRAINING_SEEDS & set(seeds))} were used in training")
    if args.label_maps:
        rows = label_map_rows(args, models, seeds, infer, preprocess)
        print_table(rows)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1), encoding="utf-8")
        return 0
    rows = []
    for contrast in args.contrasts.split(","):
        for seed in seeds:
            rng = np.random.default_rng([seed, 777])
            params = (random_phantom_params(rng, contrast, args.frames) if args.randomised
                      else PhantomParams(n_frames=args.frames, contrast=contrast))
            case = generate_phantom(params, seed=seed)
            for k, (image, truth) in enumerate(zip(case.images, case.labels)):
                dump = Path(args.dump) / f"phantom_{contrast}_s{seed}_f{k}.npz" if args.dump else None
                row = {"contrast": contrast, "seed": seed, "frame": k,
                       **segment_and_score(image, truth, contrast, models, infer, preprocess, dump)}
                rows.append(row)
                print(f"{contrast} seed {seed} frame {k}: " + " ".join(f"{s} {row[s]:.3f}" for s in STRUCTURES)
                      + f"  ({row['seconds']:.1f} s)", file=sys.stderr, flush=True)
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1), encoding="utf-8")
    failed = [c for c in args.contrasts.split(",") for s, target in TARGETS.items()
              if np.nanmean([r[s] for r in rows if r["contrast"] == c]) < target]
    return 1 if failed else 0


def read_prior(source: str, key: str) -> dict:
    """`segmentation.<key>` (class_prior, boundary_prior, pose_check): 'none', 'config' or a JSON file's."""
    if source == "none":
        return {}
    if source == "config":
        import yaml
        config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text(encoding="utf-8"))
        return config["segmentation"].get(key) or {}
    return json.loads(Path(source).read_text(encoding="utf-8"))


def segment_and_score(image: sitk.Image, truth: sitk.Image, contrast: str, models,
                      infer: InferParams = InferParams(), preprocess: PreprocessParams = PreprocessParams(),
                      dump: Path | None = None) -> dict:
    t0 = time.perf_counter()
    frame = sitk.Cast(image, sitk.sitkFloat32)
    kept = {}
    pred = segment_frame(network_input(frame, contrast, preprocess), frame, models, infer,
                         heart_cube_normaliser(frame, contrast, preprocess), keep=kept, modality=contrast)
    if dump:
        dump_probabilities(dump, kept, truth, contrast)
    p, t = sitk.GetArrayViewFromImage(pred), sitk.GetArrayViewFromImage(truth)
    return {"seconds": time.perf_counter() - t0, "flips": kept["flips"],
            **{s: dice(p, t, L.MMWHS_LABELS[s]) for s in STRUCTURES},
            **{f"{s}_volume_ratio": volume_ratio(p, t, L.MMWHS_LABELS[s]) for s in STRUCTURES},
            **{f"{s}_boundary_offset_mm": mean_offset(pred, truth, L.MMWHS_LABELS[s]) for s in OFFSET_STRUCTURES}}


def dump_probabilities(path: Path, kept: dict, truth: sitk.Image, contrast: str) -> None:
    """The networks' probabilities (float16) and the true classes on the cube they lie on."""
    from heartmodel.segmentation.dataset import classes_from_mmwhs

    on_cube = sitk.Resample(truth, kept["grid"], sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, probabilities=kept["probabilities"].numpy().astype(np.float16),
             truth=sitk.GetArrayFromImage(classes_from_mmwhs(on_cube)), contrast=contrast,
             spacing=kept["grid"].GetSpacing()[0])


def mean_offset(pred: sitk.Image, truth: sitk.Image, value: int) -> float:
    """Mean signed distance (mm) of the predicted surface from the true one: > 0 lies outside."""
    a, b = sitk.Equal(pred, value), sitk.Equal(truth, value)
    if not (sitk.GetArrayViewFromImage(a).any() and sitk.GetArrayViewFromImage(b).any()):
        return float("nan")
    return float(boundary_offset(a, b).mean())


def label_map_rows(args, models, seeds: list[int], infer: InferParams, preprocess: PreprocessParams) -> list[dict]:
    import fnmatch

    from heartmodel.imageio import is_image_file
    from heartmodel.phantom.from_labels import LabelRenderParams, flip_patient_axes, grid_overrides, render_label_map
    from heartmodel.segmentation.labelmap_import import read_mmwhs
    from heartmodel.segmentation.shape_augment import augment_mmwhs

    rows = []
    ranges = (args.margin_mm, args.inplane_mm, args.slice_mm)
    grid = grid_overrides(*(text.split(",") if text else None for text in ranges))
    paths = sorted(p for p in Path(args.label_maps).iterdir()
                   if is_image_file(p) and fnmatch.fnmatch(p.name, args.include))
    for path in paths:
        mmwhs = flip_patient_axes(read_mmwhs(path), args.flip) if args.flip else read_mmwhs(path)
        for seed in seeds:
            for variant in range(args.variants + 1):
                rng = np.random.default_rng([seed, 31337, variant])
                shape = augment_mmwhs(mmwhs, rng) if variant else mmwhs
                for contrast in args.contrasts.split(","):
                    render = LabelRenderParams(contrast=contrast, **grid)
                    image, truth = render_label_map(shape, rng, render)
                    dump = (Path(args.dump) / f"{path.name.split('.')[0]}_{contrast}_s{seed}_v{variant}.npz"
                            if args.dump else None)
                    row = {"map": path.name, "contrast": contrast, "seed": seed, "variant": variant,
                           "flip": args.flip,
                           **segment_and_score(image, truth, contrast, models, infer, preprocess, dump)}
                    rows.append(row)
                    print(f"{path.name} {contrast} seed {seed} variant {variant}: "
                          + " ".join(f"{s} {row[s]:.3f}" for s in STRUCTURES) + f"  ({row['seconds']:.1f} s)"
                          + (f"  [segmented flipped along {row['flips']}]" if row["flips"] else ""),
                          file=sys.stderr, flush=True)
    return rows


def print_table(rows: list[dict]) -> None:
    print("| contrast | frames | " + " | ".join(STRUCTURES) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in STRUCTURES) + " |")
    volume_lines = []  # printed after the table, which must stay one block of rows
    for contrast in sorted({r["contrast"] for r in rows}):
        sel = [r for r in rows if r["contrast"] == contrast]
        cells = []
        for s in STRUCTURES:
            v = np.array([r[s] for r in sel])
            cells.append(f"{np.nanmean(v):.3f} (min {np.nanmin(v):.3f})")
        print(f"| {contrast} | {len(sel)} | " + " | ".join(cells) + " |")
        volume_lines.append(f"{contrast}: segmented flipped in {sum(bool(r['flips']) for r in sel)} of {len(sel)}")
        ratios = {s: np.array([r[f"{s}_volume_ratio"] for r in sel]) for s in ("LV", "LV_myocardium", "LA", "Ao")}
        volume_lines.append(f"{contrast} volume predicted / true, mean (range): " + ", ".join(
            f"{s} {np.nanmean(v):.3f} ({np.nanmin(v):.3f}-{np.nanmax(v):.3f})" for s, v in ratios.items()))
        offsets = {s: np.array([r.get(f"{s}_boundary_offset_mm", np.nan) for r in sel]) for s in OFFSET_STRUCTURES}
        volume_lines.append(f"{contrast} surface offset from the true one (mm, > 0 outside), mean (range): " + ", ".join(
            f"{s} {np.nanmean(v):+.2f} ({np.nanmin(v):+.2f} to {np.nanmax(v):+.2f})" for s, v in offsets.items()))
    print("\n".join(volume_lines))
    print("targets: " + ", ".join(f"{s} >= {t}" for s, t in TARGETS.items()))


if __name__ == "__main__":
    sys.exit(main())
