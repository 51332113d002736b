"""Train the three view networks (CLI: `python -m heartmodel.segmentation.train --help`).

Data: labelled sources (phantom cases generated from seeds, and/or label maps from folders),
sliced at random poses (`dataset.py`), images synthesised by domain randomisation (`synth.py`)
or, for phantom sources, their own image. Loss: cross-entropy + (N - sum of soft Dice over the
N classes). Adam; learning rate x `lr_factor` after `lr_patience` epochs without a gain in
validation Dice, floor `lr_min`; the best-validation weights are kept.

Stages: an optional `shared` stage trains one network on slices of all three views; each view
network then starts from it (or from scratch when `shared_epochs` is 0) and is fine-tuned on its
own view. Everything is resumable: `<out>/checkpoints/<stage>.last.pt` holds model, optimiser,
scheduler and epoch; a run that is started again continues where it stopped. Per-epoch figures
go to `<out>/training_log.tsv`.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import platform
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .. import labels as L
from .dataset import VIEWS, SampleParams, Source, sample_batch
from .shape_augment import ShapeAugmentParams
from .synth import SynthParams
from .unet import UNet2D, UNetConfig

log = logging.getLogger(__name__)
WEIGHTS_NAME = "unet_{view}.pt"


@dataclass(frozen=True)
class TrainParams:
    base_filters: int = 12
    depth: int = 5
    norm: str = "batch"
    batch_size: int = 10
    learning_rate: float = 1e-4
    lr_factor: float = 0.8
    lr_patience: int = 5
    lr_min: float = 5e-6
    steps_per_epoch: int = 50
    shared_epochs: int = 90         # epochs of the all-views network the view networks start from (0: none)
    view_epochs: int = 8            # epochs per view network
    validation_slices: int = 48     # per view, fixed (seeded) slices of the validation sources
    seed: int = 0
    threads: int = 1
    workers: int = 1                # processes drawing samples beside the training process (0: inline)
    view_sample: dict = field(default_factory=dict)  # SampleParams changes for the view fine-tuning stage
    class_weights: dict = field(default_factory=dict)  # loss weight per structure (MM-WHS name, e.g. "LV"); others 1
    phantom_lvot_mm: tuple[float, float] = (0.0, 0.0)  # phantoms' LV outflow tract (PhantomParams.lvot_mm), uniform
    sample: SampleParams = field(default_factory=SampleParams)
    synth: SynthParams = field(default_factory=SynthParams)
    shape: ShapeAugmentParams = field(default_factory=ShapeAugmentParams)  # deformed anatomies of label maps

    def __post_init__(self):
        class_weight_vector(self.class_weights)  # a bad name fails now, not after the sources are built

    @classmethod
    def from_config(cls, section: dict) -> "TrainParams":
        section = dict(section)
        sample = SampleParams(**_tuples(section.pop("sample", {}), SampleParams))
        synth = SynthParams(**_tuples(section.pop("synth", {}), SynthParams))
        shape = ShapeAugmentParams(**_tuples(section.pop("shape", {}), ShapeAugmentParams))
        known = {k: v for k, v in section.items() if k in cls.__dataclass_fields__}
        if "phantom_lvot_mm" in known:
            known["phantom_lvot_mm"] = tuple(known["phantom_lvot_mm"])
        return cls(**known, sample=sample, synth=synth, shape=shape)


def _tuples(section: dict, cls) -> dict:
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in section.items() if k in cls.__dataclass_fields__}


# --- loss and metrics ---------------------------------------------------------------------------

def soft_dice(probs: torch.Tensor, target_onehot: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Soft Dice per class over the whole batch, shape (C,)."""
    dims = (0, 2, 3)
    inter = (probs * target_onehot).sum(dims)
    return (2 * inter + eps) / (probs.sum(dims) + target_onehot.sum(dims) + eps)


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor,
                      weights: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
    """Cross-entropy + (N - sum_i Dice_i) (Kong & Shadden 2020).

    With per-class `weights` w: weighted cross-entropy + sum_i w_i (1 - Dice_i); all ones is the
    unweighted loss.
    """
    n = logits.shape[1]
    ce = F.cross_entropy(logits, target, weight=weights)
    onehot = F.one_hot(target, n).permute(0, 3, 1, 2).to(logits.dtype)
    dice = soft_dice(torch.softmax(logits, dim=1), onehot)
    dice_loss = n - dice.sum() if weights is None else (weights * (1.0 - dice)).sum()
    return ce + dice_loss, {"ce": float(ce.detach()), "dice_loss": float(dice_loss.detach())}


def class_weight_vector(class_weights: dict) -> torch.Tensor | None:
    """Loss weights in class order from {structure name: weight}; None when all are 1."""
    names = _class_names()
    unknown = sorted(set(class_weights) - set(names))
    if unknown:
        raise ValueError(f"class_weights: unknown structure(s) {unknown}; known: {names}")
    if any(float(w) <= 0 for w in class_weights.values()):
        raise ValueError(f"class_weights: weights must be positive, got {class_weights}")
    if all(float(w) == 1.0 for w in class_weights.values()):
        return None
    return torch.tensor([float(class_weights.get(name, 1.0)) for name in names])


def hard_dice(pred: np.ndarray, target: np.ndarray, n_classes: int = L.N_CLASSES) -> np.ndarray:
    """Dice per class (NaN where the class is absent from both)."""
    out = np.full(n_classes, np.nan)
    for c in range(n_classes):
        p, t = pred == c, target == c
        denom = p.sum() + t.sum()
        if denom:
            out[c] = 2.0 * (p & t).sum() / denom
    return out


# --- model files --------------------------------------------------------------------------------

def save_weights(model: UNet2D, path: Path, view: str, input_size: int, metadata: dict) -> None:
    """The shipped file: half-precision state dict + everything inference needs to rebuild it."""
    from ..atomic import atomic_path

    state = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    payload = {"format": "heartmodel-unet2d-v1", "view": view, "input_size": int(input_size),
               "orientation": "LPS", "class_to_label": list(L.CLASS_TO_LABEL),
               "config": model.config.to_dict(), "state_dict": state, "metadata": json.dumps(metadata)}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_weights(path: str | os.PathLike) -> tuple[UNet2D, dict]:
    """(model in eval mode, float32; info dict) from a file written by `save_weights`."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != "heartmodel-unet2d-v1":
        raise ValueError(f"{path}: not a heartmodel U-Net weight file")
    model = UNet2D(UNetConfig(**payload["config"]))
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()})
    model.eval()
    info = {k: payload[k] for k in ("view", "input_size", "orientation", "class_to_label")}
    info["metadata"] = json.loads(payload.get("metadata") or "{}")
    return model, info


# --- data streams -------------------------------------------------------------------------------

class SliceStream(torch.utils.data.IterableDataset):
    """Endless batches for one epoch's seed; run in worker processes when `workers` > 0."""

    def __init__(self, sources, views, params: TrainParams, seed: int, n_batches: int):
        self.sources, self.views, self.params, self.seed, self.n_batches = sources, views, params, seed, n_batches

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        worker, n_workers = (info.id, info.num_workers) if info else (0, 1)
        import SimpleITK as sitk

        sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(1)
        rng = np.random.default_rng([self.seed, worker])
        for _ in range(worker, self.n_batches, n_workers):
            images, classes = sample_batch(self.sources, self.views, self.params.batch_size, rng,
                                           self.params.sample, self.params.synth)
            yield torch.from_numpy(images), torch.from_numpy(classes)


def _batches(sources, views, params: TrainParams, seed: int, n_batches: int):
    stream = SliceStream(sources, views, params, seed, n_batches)
    if params.workers <= 0:
        return iter(stream)
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=params.workers,
                                         worker_init_fn=lambda _: torch.set_num_threads(1),
                                         multiprocessing_context="fork", prefetch_factor=4)
    return iter(loader)


def validation_set(sources, view: str, params: TrainParams, seed: int):
    rng = np.random.default_rng([seed, 7919, VIEWS.index(view)])
    # half real phantom images, half synthetic: selection should favour both
    sample = replace(params.sample, real_image_probability=0.5, flip_probability=0.0, crop=0, class_balance=0.0)
    images, classes = sample_batch(sources, [view], params.validation_slices, rng, sample, params.synth)
    return torch.from_numpy(images), classes


@torch.inference_mode()
def evaluate(model: UNet2D, val: list[tuple[torch.Tensor, np.ndarray]], batch: int = 16) -> np.ndarray:
    """Dice per class over all validation slices (pooled voxels), averaged over the views given."""
    model.eval()
    scores = []
    for images, classes in val:
        pred = np.concatenate([model(images[i:i + batch]).argmax(1).numpy() for i in range(0, len(images), batch)])
        scores.append(hard_dice(pred, classes))
    model.train()
    with warnings.catch_warnings():  # a class absent from every validation slice stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(np.stack(scores), axis=0)


# --- one training stage -------------------------------------------------------------------------

def train_stage(stage: str, views: list[str], model: UNet2D, train_sources, val_sources,
                params: TrainParams, epochs: int, out: Path, log_path: Path, metadata: dict,
                learning_rate: float | None = None, baseline: bool = False) -> tuple[UNet2D, float]:
    """Train `model` on `views` for `epochs` epochs (resuming if a checkpoint exists).

    Returns the best-validation model and the final learning rate. With `baseline` (a model that
    starts from trained weights) the starting weights are scored first and count as a candidate,
    so fine-tuning can only improve the selected model.
    """
    checkpoint = out / "checkpoints" / f"{stage}.last.pt"
    best_path = out / "checkpoints" / f"{stage}.best.pt"
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate or params.learning_rate)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode="max", factor=params.lr_factor, patience=params.lr_patience, min_lr=params.lr_min)
    start_epoch, best = 0, -1.0
    if checkpoint.exists():
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, best = state["epoch"] + 1, state["best"]
        log.info("%s: resuming after epoch %d (best validation Dice %.4f)", stage, state["epoch"], best)
    val = [validation_set(val_sources, v, params, params.seed) for v in views]
    if baseline and start_epoch == 0:
        dice = evaluate(model, val)
        best = float(np.nanmean(dice[1:]))
        torch.save({"model": model.state_dict(), "epoch": -1, "score": best}, best_path)
        _append_log(log_path, _log_row(stage, -1, optimizer, {}, params, best, dice, True, 0.0))
        log.info("%s: starting weights score %.4f", stage, best)
    weights = class_weight_vector(params.class_weights)
    model.train()
    for epoch in range(start_epoch, epochs):
        t0 = time.perf_counter()
        sums = {"loss": 0.0, "ce": 0.0, "dice_loss": 0.0}
        seed = params.seed * 100003 + VIEWS.index(views[0]) * 1009 * (len(views) == 1) + epoch + 17 * len(views)
        for images, classes in _batches(train_sources, views, params, seed, params.steps_per_epoch):
            optimizer.zero_grad(set_to_none=True)
            loss, parts = segmentation_loss(model(images), classes, weights)
            loss.backward()
            optimizer.step()
            sums["loss"] += float(loss.detach())
            sums["ce"] += parts["ce"]
            sums["dice_loss"] += parts["dice_loss"]
        dice = evaluate(model, val)
        score = float(np.nanmean(dice[1:]))
        scheduler.step(score)
        improved = score > best
        if improved:
            best = score
            torch.save({"model": model.state_dict(), "epoch": epoch, "score": score}, best_path)
        row = _log_row(stage, epoch, optimizer, sums, params, score, dice, improved, time.perf_counter() - t0)
        _append_log(log_path, row)
        log.info("%s epoch %d: loss %.4f, val Dice %.4f (LV %.3f LA %.3f Ao %.3f) %s%.0f s", stage, epoch,
                 row["loss"], score, dice[3], dice[2], dice[6], "* " if improved else "", row["seconds"])
        torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(), "epoch": epoch, "best": best,
                    "params": asdict(params), "metadata": metadata}, checkpoint)
    final_lr = optimizer.param_groups[0]["lr"]
    if best_path.exists():
        model.load_state_dict(torch.load(best_path, map_location="cpu", weights_only=True)["model"])
    return model, final_lr


def _log_row(stage, epoch, optimizer, sums, params, score, dice, improved, seconds) -> dict:
    return {"stage": stage, "epoch": epoch, "lr": optimizer.param_groups[0]["lr"],
            **{k: sums.get(k, float("nan")) / params.steps_per_epoch for k in ("loss", "ce", "dice_loss")},
            "val_dice_mean": score, **{f"val_dice_{n}": dice[i] for i, n in enumerate(_class_names())},
            "best": int(improved), "seconds": seconds}


def _class_names() -> list[str]:
    return ["background"] + [L.LABEL_NAMES[v] for v in L.CLASS_TO_LABEL[1:]]


def _append_log(path: Path, row: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(row), delimiter="\t")
        if new:
            writer.writeheader()
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def train_all(train_sources: list[Source], val_sources: list[Source], params: TrainParams, out: str | os.PathLike,
              views: tuple[str, ...] = VIEWS, metadata: dict | None = None,
              init_weights: str | os.PathLike | None = None) -> dict[str, Path]:
    """Train (or resume) the shared stage and every view; write `<out>/unet_<view>.pt`.

    With `init_weights` (a folder of `unet_<view>.pt`) each view network is fine-tuned from its
    file there instead (no shared stage); its starting weights compete for "best".
    """
    out = Path(out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(params.threads)
    torch.manual_seed(params.seed)
    config = UNetConfig(base_filters=params.base_filters, depth=params.depth, norm=params.norm)
    metadata = {**(metadata or {}), "train_params": asdict(params), "torch": torch.__version__,
                "python": platform.python_version()}
    log_path = out / "training_log.tsv"
    shared, shared_lr = None, None
    if params.shared_epochs > 0 and init_weights is None:
        shared, shared_lr = train_stage("shared", list(VIEWS), UNet2D(config), train_sources, val_sources, params,
                                        params.shared_epochs, out, log_path, metadata)
    written = {}
    for view in views:
        torch.manual_seed(params.seed + VIEWS.index(view) + 1)
        model = UNet2D(config)
        if init_weights is not None:
            start, _ = load_weights(Path(init_weights) / WEIGHTS_NAME.format(view=view))
            if start.config != config:
                raise ValueError(f"{init_weights}: {view} network is {start.config}, training {config}")
            model.load_state_dict(start.state_dict())
        elif shared is not None:
            model.load_state_dict(shared.state_dict())
        # fine-tuning continues at the learning rate the shared stage ended with
        view_params = replace(params, sample=replace(params.sample, **_tuples(params.view_sample, SampleParams)))
        model, _ = train_stage(view, [view], model, train_sources, val_sources, view_params, params.view_epochs,
                               out, log_path, metadata, learning_rate=shared_lr,
                               baseline=shared is not None or init_weights is not None)
        path = out / WEIGHTS_NAME.format(view=view)
        save_weights(model, path, view, params.sample.size, metadata)
        written[view] = path
        log.info("wrote %s", path)
    return written


# --- sources ------------------------------------------------------------------------------------

def phantom_sources(n_cases: int, first_seed: int, frames_per_case: int = 2, randomise: bool = True,
                    contrasts=("CT", "MR"), cache_dir=None, lvot_mm=(0.0, 0.0)) -> list[Source]:
    """Phantom cases `first_seed .. first_seed + n_cases - 1` (contrasts alternate): labels + images."""
    from .sources import phantom_case_sources

    sources = []
    for k in range(n_cases):
        seed = first_seed + k
        sources += phantom_case_sources(seed, contrasts[k % len(contrasts)], frames_per_case, randomise, cache_dir,
                                        lvot_mm)
    return sources


def label_dir_sources(folders: list[str], table="auto", exclude: tuple[str, ...] = (), variants: int = 0,
                      seed: int = 0, keep_original: bool = True, shape: ShapeAugmentParams = ShapeAugmentParams(),
                      cache_dir=None) -> list[Source]:
    from .sources import label_map_sources

    return [s for folder in folders for s in label_map_sources(folder, table, exclude, variants, seed, keep_original,
                                                               shape, cache_dir)]


def build_parser() -> argparse.ArgumentParser:
    """The command line; its data defaults are config.yaml's `segmentation.training` ones."""
    parser = argparse.ArgumentParser(prog="python -m heartmodel.segmentation.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="folder for unet_<view>.pt, checkpoints and the log")
    parser.add_argument("--config", help="YAML file whose `segmentation.training` section sets TrainParams")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a TrainParams field (JSON value), e.g. --set view_epochs=30")
    parser.add_argument("--phantom-cases", type=int, default=20, help="training phantom cases")
    parser.add_argument("--phantom-seed", type=int, default=10000, help="seed of the first training phantom")
    parser.add_argument("--phantom-frames", type=int, default=2, help="frames (cardiac phases) per phantom")
    parser.add_argument("--val-cases", type=int, default=3, help="validation phantom cases")
    parser.add_argument("--val-seed", type=int, default=20000, help="seed of the first validation phantom")
    parser.add_argument("--label-dir", action="append", default=[],
                        help="extra folder of label maps (shapes only; images are synthesised)")
    parser.add_argument("--label-table", default="auto", help="label table of the --label-dir maps")
    parser.add_argument("--label-exclude", action="append", default=[], metavar="GLOB",
                        help="leave out --label-dir files whose name matches (held-out anatomies)")
    parser.add_argument("--label-variants", type=int, default=20,
                        help="randomly deformed anatomies per label map for training (shape augmentation)")
    parser.add_argument("--val-label-variants", type=int, default=2,
                        help="deformed anatomies per label map (other seed) added to the validation set")
    parser.add_argument("--init-weights", help="folder of unet_<view>.pt to fine-tune from (no shared stage)")
    parser.add_argument("--views", default=",".join(VIEWS), help="views to train (comma separated)")
    parser.add_argument("--cache", help="folder to keep generated phantom sources in (reused when present)")
    parser.add_argument("--log", help="also log to this file")
    return parser


def main(argv: list[str] | None = None, configure_logging: bool = True) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    if configure_logging:
        handlers = [logging.StreamHandler(sys.stderr)] + ([logging.FileHandler(args.log)] if args.log else [])
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", handlers=handlers)
    section = {}
    if args.config:
        import yaml

        section = (yaml.safe_load(open(args.config)) or {}).get("segmentation", {}).get("training", {}) or {}
    params = TrainParams.from_config(section)
    params = _apply_overrides(params, args.set)
    import SimpleITK as sitk

    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(params.threads)
    t0 = time.perf_counter()
    train_sources = phantom_sources(args.phantom_cases, args.phantom_seed, args.phantom_frames,
                                    cache_dir=args.cache, lvot_mm=params.phantom_lvot_mm)
    exclude = tuple(args.label_exclude)
    train_sources += label_dir_sources(args.label_dir, args.label_table, exclude, args.label_variants,
                                       params.seed, True, params.shape, args.cache)
    val_sources = phantom_sources(args.val_cases, args.val_seed, 1, cache_dir=args.cache,
                                  lvot_mm=params.phantom_lvot_mm)
    if args.val_label_variants:
        val_sources += label_dir_sources(args.label_dir, args.label_table, exclude, args.val_label_variants,
                                         params.seed + 1000, False, params.shape, args.cache)
    if not train_sources:
        parser.error("no training data: give --phantom-cases > 0 or --label-dir")
    if not val_sources:
        parser.error("no validation data: give --val-cases > 0 or --val-label-variants > 0 with --label-dir")
    log.info("%d training sources, %d validation sources ready in %.0f s", len(train_sources),
             len(val_sources), time.perf_counter() - t0)
    metadata = {"command": " ".join(["python -m heartmodel.segmentation.train"] + (argv or sys.argv[1:])),
                "phantom_cases": args.phantom_cases, "phantom_seed": args.phantom_seed,
                "phantom_frames": args.phantom_frames, "val_cases": args.val_cases, "val_seed": args.val_seed,
                "label_dirs": args.label_dir, "label_table": args.label_table, "label_exclude": args.label_exclude,
                "label_variants": args.label_variants, "val_label_variants": args.val_label_variants,
                "init_weights": args.init_weights,
                "sources": [s.name for s in train_sources]}
    train_all(train_sources, val_sources, params, args.out, tuple(args.views.split(",")), metadata,
              args.init_weights)
    log.info("training done in %.1f min", (time.perf_counter() - t0) / 60)
    return 0


def _apply_overrides(params: TrainParams, items: list[str]) -> TrainParams:
    """`key=JSON` overrides; `sample.size=96` or `sample={"size": 96}` for the nested groups."""
    for item in items:
        key, _, text = item.partition("=")
        value = json.loads(text)
        group, _, sub = key.partition(".")
        if group not in TrainParams.__dataclass_fields__:
            raise SystemExit(f"--set {key}: unknown training parameter")
        if group in ("sample", "synth", "shape"):
            inner = getattr(params, group)
            updates = value if not sub else {sub: value}
            params = replace(params, **{group: replace(inner, **_tuples(updates, type(inner)))})
        else:
            params = replace(params, **{key: tuple(value) if isinstance(value, list) else value})
    return params


if __name__ == "__main__":
    sys.exit(main())
