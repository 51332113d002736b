#!/usr/bin/env python
"""Evaluate pipeline results against ground truth label maps (the repo's accuracy benchmark).

    python scripts/evaluate.py --results results --truth resources/demo_truth [--cases A B]

For every case with both results and truth (`<truth>/<case>/labels/frameNN.nii.gz`, optional
`<truth>/<case>/truth.json`): Dice, Jaccard, ASSD, Hausdorff and HD95 per label and frame of the
segmentation, LV/model volume errors per frame, EF error. Writes
`<results>/<case>/qc/evaluation{,_volumes}.csv` + `evaluation.json`, the cohort tables
`<results>/evaluation.csv` and `evaluation_volumes.csv`, and prints a summary table.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
os.environ.setdefault("OMP_NUM_THREADS", "1")

from heartmodel.qc.evaluation import evaluate_case, format_table, write_case_evaluation  # noqa: E402
from heartmodel.qc.summary import write_cohort_evaluation  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", default="results", help="results folder (default: results)")
    parser.add_argument("--truth", required=True, help="truth folder with one sub-folder per case")
    parser.add_argument("--cases", nargs="*", help="only these cases (default: every case with truth)")
    parser.add_argument("--logs", default="logs", help="logs folder (for the pipeline's LV volumes)")
    parser.add_argument("--percentile", type=float, default=95.0, help="HDxx percentile (default 95)")
    parser.add_argument("--out", help="cohort CSV (default: <results>/evaluation.csv)")
    args = parser.parse_args(argv)
    results, truth = Path(args.results), Path(args.truth)
    if not truth.is_dir():
        parser.error(f"truth folder {truth} does not exist")
    cases = args.cases or sorted(p.name for p in truth.iterdir() if p.is_dir() and (results / p.name).is_dir())
    evaluations = []
    for case in cases:
        evaluation = evaluate_case(results, case, truth / case, args.percentile, args.logs)
        if evaluation is None or not (evaluation.overlap or evaluation.volumes):
            print(f"{case}: nothing to evaluate (no truth labels or no segmentation)", file=sys.stderr)
            continue
        write_case_evaluation(evaluation, results / case / "qc")
        evaluations.append(evaluation)
    if not evaluations:
        print("no case evaluated", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else results / "evaluation.csv"
    write_cohort_evaluation(results, [e.case for e in evaluations], out)
    print(format_table(evaluations))
    print(f"\nwritten: {out} and {out.with_name(out.stem + '_volumes.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
