#!/usr/bin/env python3
"""Per-modality weights on the boundaries between two structures (`segmentation.boundary_prior`).

Reads the scans written by `evaluate_segmentation.py --dump DIR` (the networks' mean softmax, the
config's class prior applied, and the true classes on the networks' cube). For each pair "A/B"
(default LV/Ao and LV/LA; `background` names class 0, e.g. Ao/background), the voxels whose two
likeliest classes are A and B go to A where w x p_A > p_B. Per contrast, it searches w of every
pair on a grid of log-weights (all combinations) for the highest mean Dice of LV, LA and aorta
over the scans, and prints the Dice and volume ratios with and without. Only such boundary voxels
can change: a structure's edge against a class of none of its pairs stays where it is.

Calibrate on scans you will not evaluate on, then judge the weights on others
(`evaluate_segmentation.py --boundary-prior FILE`).

    python scripts/calibrate_boundary_prior.py /tmp/cal/dump --out boundary_prior.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from heartmodel import labels as L  # noqa: E402

SCORED = ("LV", "LA", "Ao")          # the structures the model is built from


def overlap_counts(pred: np.ndarray, truth: np.ndarray, c: int) -> np.ndarray:
    """(both, predicted, true) voxel counts of class c: what Dice and the volume ratio need."""
    return np.array([np.count_nonzero((pred == c) & (truth == c)), np.count_nonzero(pred == c),
                     np.count_nonzero(truth == c)])


class Scan:
    """A scan's voxels outside every pair as fixed counts; each pair's boundary voxels kept."""

    def __init__(self, path: Path, pairs: list[tuple[str, str]]):
        data = np.load(path)
        probs = data["probabilities"].astype(np.float32).reshape(len(L.CLASS_TO_LABEL), -1)
        truth = data["truth"].reshape(-1)
        self.contrast = str(data["contrast"])
        order = np.argsort(probs, axis=0)
        first, second = order[-1], order[-2]
        in_pair = np.zeros(truth.shape, bool)
        self.pairs = []
        for a, b in pairs:
            ca, cb = L.class_index(a), L.class_index(b)
            mask = ((first == ca) & (second == cb)) | ((first == cb) & (second == ca))
            self.pairs.append((ca, cb, probs[ca, mask], probs[cb, mask], truth[mask]))
            in_pair |= mask
        fixed_pred, fixed_truth = first[~in_pair], truth[~in_pair]
        self.fixed = {s: overlap_counts(fixed_pred, fixed_truth, L.class_index(s)) for s in SCORED}

    def scores(self, weights: tuple[float, ...]) -> dict:
        """Per scored structure: (Dice, predicted / true volume) with these pair weights."""
        counts = {s: c.copy() for s, c in self.fixed.items()}
        for (ca, cb, pa, pb, truth), w in zip(self.pairs, weights):
            pred = np.where(w * pa > pb, ca, cb)
            for s in SCORED:
                counts[s] += overlap_counts(pred, truth, L.class_index(s))
        return {s: (2.0 * both / (p + t) if p + t else np.nan, p / t if t else np.nan)
                for s, (both, p, t) in counts.items()}


def mean_dice(scans: list[Scan], weights: tuple[float, ...]) -> float:
    return float(np.nanmean([[d for d, _ in s.scores(weights).values()] for s in scans]))


def search(scans: list[Scan], log_steps: np.ndarray) -> tuple[float, ...]:
    n_pairs = len(scans[0].pairs)
    best, best_score = (1.0,) * n_pairs, mean_dice(scans, (1.0,) * n_pairs)
    for logs in itertools.product(log_steps, repeat=n_pairs):
        weights = tuple(float(np.exp(v)) for v in logs)
        score = mean_dice(scans, weights)
        if score > best_score + 1e-6:
            best, best_score = weights, score
    return best


def report(scans: list[Scan], weights: tuple[float, ...]) -> str:
    rows = [s.scores(weights) for s in scans]
    return ", ".join(f"{s} Dice {np.nanmean([r[s][0] for r in rows]):.4f} (min {np.nanmin([r[s][0] for r in rows]):.4f})"
                     f" vol x{np.nanmean([r[s][1] for r in rows]):.3f}" for s in SCORED)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dump", help="folder written by evaluate_segmentation.py --dump")
    parser.add_argument("--pairs", default="LV/Ao,LV/LA", help="comma-separated pairs A/B (weight on A)")
    parser.add_argument("--log-range", type=float, nargs=2, default=(-0.5, 1.5), metavar=("LO", "HI"),
                        help="natural-log weights searched, in steps of 0.1")
    parser.add_argument("--out", help="write {contrast: {'A/B': weight}} here (pairs at 1 left out)")
    args = parser.parse_args(argv)
    pairs = [tuple(p.split("/")) for p in args.pairs.split(",")]
    if any(len(p) != 2 or not set(p) <= set(L.CLASS_NAMES) for p in pairs):
        parser.error(f"--pairs: each must be A/B of {', '.join(L.CLASS_NAMES)}")
    scans = [Scan(p, pairs) for p in sorted(Path(args.dump).glob("*.npz"))]
    if not scans:
        parser.error(f"no .npz scans in {args.dump}")
    steps = np.round(np.arange(args.log_range[0], args.log_range[1] + 1e-9, 0.1), 2)
    prior = {}
    for contrast in sorted({s.contrast for s in scans}):
        group = [s for s in scans if s.contrast == contrast]
        weights = search(group, steps)
        prior[contrast] = {f"{a}/{b}": round(w, 2) for (a, b), w in zip(pairs, weights) if round(w, 2) != 1.0}
        print(f"{contrast} ({len(group)} scans) weights {prior[contrast]}")
        print(f"  without: {report(group, (1.0,) * len(pairs))}")
        print(f"  with:    {report(group, weights)}")
    if args.out:
        Path(args.out).write_text(json.dumps(prior, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
