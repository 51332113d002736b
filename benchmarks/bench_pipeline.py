"""Time the whole workflow on a named cohort and print per-stage wall time and peak memory.

    python benchmarks/bench_pipeline.py [--cohort resources/demo_cohort] [--cases demo_ct_cycle ...]
        [--out /tmp/bench] [--cores 2]

Runs `snakemake` into a fresh results folder, then reads the Snakemake `benchmark:` files
(`results/{case}/benchmarks/*.tsv`) and prints, per case and rule, the summed wall time,
the number of jobs and the largest peak resident memory.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from heartmodel.qc.sources import stage_of

ROOT = Path(__file__).resolve().parents[1]


def stage_table(results: Path) -> list[tuple[str, str, int, float, float]]:
    rows = []
    for case_dir in sorted(p for p in results.iterdir() if (p / "benchmarks").is_dir()):
        per_rule: dict[str, list[tuple[float, float]]] = defaultdict(list)
        for tsv in sorted((case_dir / "benchmarks").glob("*.tsv")):
            rule = stage_of(tsv.stem)   # per-frame jobs summed per rule
            with tsv.open() as fh:
                for rec in csv.DictReader(fh, delimiter="\t"):
                    rss = float(rec["max_rss"]) if rec.get("max_rss") not in (None, "", "NA", "-") else 0.0
                    per_rule[rule].append((float(rec["s"]), rss))
        for rule, recs in per_rule.items():
            rows.append((case_dir.name, rule, len(recs), sum(r[0] for r in recs), max(r[1] for r in recs)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cohort", default="resources/demo_cohort")
    ap.add_argument("--out", default="/tmp/heartmodel_bench")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--cases", nargs="*", default=[],
                    help="only these cases of the cohort (default: all), e.g. the 10-frame demo_ct_cycle")
    ap.add_argument("--targets", nargs="*", default=[], help="snakemake targets (default: all)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    cohort = Path(args.cohort).resolve()
    if args.cases:  # a cohort folder holding just these cases (links), so only they are planned
        subset = out / "cohort"
        subset.mkdir(parents=True, exist_ok=True)
        for case in args.cases:
            if not (cohort / case).is_dir():
                ap.error(f"no case '{case}' in {cohort}")
            link = subset / case
            if not link.is_symlink():
                link.symlink_to(cohort / case, target_is_directory=True)
        cohort = subset
    # targets before --config, which takes every word after it
    cmd = [sys.executable, "-m", "snakemake", *args.targets, "--cores", str(args.cores), "--forceall",
           "--config", f"cohort={cohort}", f"results={out / 'results'}", f"logs={out / 'logs'}"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT)
    wall = time.perf_counter() - start
    print(f"\n{'case':24s} {'rule':22s} {'jobs':>4s} {'wall s':>8s} {'peak MB':>8s}")
    for case, rule, n, seconds, rss in stage_table(out / "results"):
        print(f"{case:24s} {rule:22s} {n:4d} {seconds:8.1f} {rss:8.0f}")
    print(f"\nwhole workflow: {wall:.1f} s wall on {args.cores} cores (exit {proc.returncode})")
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
