#!/usr/bin/env python3
"""Per-modality class weights for the networks' probabilities (`segmentation.class_prior`).

Reads the scans written by `evaluate_segmentation.py --dump DIR` (the networks' mean softmax and
the true classes on the networks' cube) and, per contrast, searches multiplicative weights on
the LV myocardium, LA, LV and aorta probabilities (the other classes 1) that maximise the mean
Dice of those four over the scans, by coordinate descent over log-weights. A weight > 1 moves
a structure's boundary outwards where the networks hesitate; it cannot change confident voxels.
Prints the Dice and volume ratios with and without, and writes the weights as JSON.

Calibrate on scans you will not evaluate on (e.g. training anatomies with fresh seeds), then
judge the weights on others: `evaluate_segmentation.py` applies the config's prior.

    python scripts/calibrate_class_prior.py /tmp/cal/dump --out class_prior.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from heartmodel import labels as L  # noqa: E402

STRUCTURES = ("LV_myocardium", "LA", "LV", "Ao")
CLASS_OF = {name: L.class_index(name) for name in STRUCTURES}
STEPS = np.round(np.arange(-1.0, 1.01, 0.1), 2)     # log-weights tried for each class


class Scan:
    """A scan's confident voxels as fixed counts; the voxels a weight in range could flip, kept."""

    def __init__(self, path: Path, max_ratio: float):
        data = np.load(path)
        probs = data["probabilities"].astype(np.float32).reshape(len(L.CLASS_TO_LABEL), -1)
        truth = data["truth"].reshape(-1)
        top2 = np.sort(probs, axis=0)[-2:]
        open_ = top2[1] <= max_ratio * top2[0]
        fixed_pred, fixed_truth = probs[:, ~open_].argmax(0), truth[~open_]
        self.fixed = {c: (np.count_nonzero((fixed_pred == c) & (fixed_truth == c)), np.count_nonzero(fixed_pred == c),
                          np.count_nonzero(fixed_truth == c)) for c in CLASS_OF.values()}
        self.probs, self.truth = probs[:, open_], truth[open_]
        self.contrast = str(data["contrast"])

    def scores(self, log_weights: np.ndarray) -> dict:
        pred = (self.probs * np.exp(log_weights)[:, None]).argmax(0)
        out = {}
        for name, c in CLASS_OF.items():
            both, p, t = self.fixed[c]
            both += np.count_nonzero((pred == c) & (self.truth == c))
            p += np.count_nonzero(pred == c)
            t += np.count_nonzero(self.truth == c)
            out[name] = (2.0 * both / (p + t) if p + t else np.nan, p / t if t else np.nan)
        return out


def mean_dice(scans: list[Scan], log_weights: np.ndarray) -> float:
    return float(np.nanmean([[d for d, _ in s.scores(log_weights).values()] for s in scans]))


def search(scans: list[Scan], sweeps: int = 3) -> np.ndarray:
    log_weights = np.zeros(len(L.CLASS_TO_LABEL))
    best = mean_dice(scans, log_weights)
    for _ in range(sweeps):
        moved = False
        for c in CLASS_OF.values():
            for step in STEPS:
                trial = log_weights.copy()
                trial[c] = step
                score = mean_dice(scans, trial)
                if score > best + 1e-5:
                    best, log_weights, moved = score, trial, True
        if not moved:
            break
    return log_weights


def report(scans: list[Scan], log_weights: np.ndarray) -> str:
    rows = [s.scores(log_weights) for s in scans]
    return ", ".join(f"{name} Dice {np.nanmean([r[name][0] for r in rows]):.4f} vol x{np.nanmean([r[name][1] for r in rows]):.3f}"
                     for name in STRUCTURES)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dump", help="folder written by evaluate_segmentation.py --dump")
    parser.add_argument("--out", help="write {contrast: {structure: weight}} here")
    parser.add_argument("--max-ratio", type=float, default=float(np.exp(STEPS.max() - STEPS.min())),
                        help="voxels whose runner-up is within this factor of the winner are searched")
    args = parser.parse_args(argv)
    scans = [Scan(p, args.max_ratio) for p in sorted(Path(args.dump).glob("*.npz"))]
    if not scans:
        parser.error(f"no .npz scans in {args.dump}")
    prior = {}
    for contrast in sorted({s.contrast for s in scans}):
        group = [s for s in scans if s.contrast == contrast]
        log_weights = search(group)
        prior[contrast] = {name: round(float(np.exp(log_weights[c])), 3) for name, c in CLASS_OF.items()}
        print(f"{contrast} ({len(group)} scans) weights {prior[contrast]}")
        print(f"  without: {report(group, np.zeros_like(log_weights))}")
        print(f"  with:    {report(group, log_weights)}")
    if args.out:
        Path(args.out).write_text(json.dumps(prior, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
