"""The bundled demo cohort: a few small phantom cases covering the input kinds of the pipeline.

    python -m heartmodel.phantom.demo <cohort_dir> <truth_dir> [--seed N]

Cases (each a folder of `cohort_dir`; ground truth in `truth_dir/<case>/`):
  demo_ct_cycle   CT, 10 frames as separate files phase0 ... phase9 (natural-sort names)
  demo_mr_single  MR-like, one 3D volume as a DICOM series (Modality MR), other anatomy sizes
                  and orientation
  demo_ct_labels  one 3D CT volume plus its label map image_label.nii.gz (label-map import)
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from ..atomic import write_json
from .generate import generate_phantom, write_phantom_case
from .params import PhantomParams

log = logging.getLogger("heartmodel.phantom.demo")


def demo_cases(seed: int = 2026, frames: int = 10) -> dict[str, tuple[PhantomParams, int, dict]]:
    """name -> (params, seed, write options) of the demo cases."""
    base = PhantomParams()
    return {
        "demo_ct_cycle": (replace(base, n_frames=frames, contrast="CT"), seed,
                          {"layout": "frames", "frame_pattern": "phase{}"}),
        "demo_mr_single": (replace(base, n_frames=1, contrast="MR", edv_ml=150.0, ef=0.55,
                                   lv_long_axis_mm=92.0, scale=1.04, myo_thickness_mm=8.5,
                                   heart_rotation_deg=(6.0, -5.0, 10.0), rotation_deg=(-20.0, 15.0, -30.0),
                                   spacing_mm=(1.25, 1.25, 2.0), size=(144, 144, 80)), seed + 1,
                           {"layout": "dicom"}),
        "demo_ct_labels": (replace(base, n_frames=1, contrast="CT", edv_ml=120.0, lv_long_axis_mm=85.0,
                                   heart_rotation_deg=(-4.0, 4.0, -8.0), rotation_deg=(10.0, 20.0, 15.0)),
                           seed + 2, {"layout": "single", "label_in_case": True}),
    }


def make_demo_cohort(cohort_dir: str | os.PathLike, truth_dir: str | os.PathLike, seed: int = 2026,
                     cases: list[str] | None = None, coarsen: float = 1.0, frames: int = 10,
                     **_ignored) -> dict[str, dict]:
    """Write the demo cases to `cohort_dir/<case>/` and their truth to `truth_dir/<case>/`;
    returns a summary per case (EDV, EF, generation time). `coarsen` > 1 makes the voxels that
    much larger over the same field of view (quick test cohorts); `frames` is the length of the
    beating case. Other keyword arguments (the rest of the config's `demo` section) are ignored,
    so `make_demo_cohort(cohort_dir, **config["demo"])` works.

    Everything is written to hidden folders beside the targets first and moved into place at the
    end, so an interrupted run never leaves a complete-looking partial cohort.
    """
    cohort_dir, truth_dir = Path(cohort_dir), Path(truth_dir)
    staging = [_staging(cohort_dir), _staging(truth_dir)]
    summary = {}
    try:
        for name, (params, case_seed, options) in demo_cases(seed, frames).items():
            if cases is not None and name not in cases:
                continue
            if coarsen != 1.0:
                params = replace(params, spacing_mm=tuple(s * coarsen for s in params.spacing_mm),
                                 size=tuple(max(int(round(n / coarsen)), 8) for n in params.size))
            started = time.perf_counter()
            case = generate_phantom(params, seed=case_seed)
            write_phantom_case(case, staging[0] / name, staging[1] / name, **options)
            summary[name] = {"frames": params.n_frames, "contrast": params.contrast,
                             "edv_ml": round(case.truth["edv_ml"], 2),
                             "ef": None if case.truth["ef"] is None else round(case.truth["ef"], 4),
                             "seconds": round(time.perf_counter() - started, 1)}
            log.info("%s: %s", name, summary[name])
        write_json(staging[1] / "cohort_summary.json", summary)
        for tmp, target in zip(staging, (cohort_dir, truth_dir)):
            _move_into_place(tmp, target)
    finally:
        for tmp in staging:
            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _staging(target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))


def _move_into_place(tmp: Path, target: Path) -> None:
    """The whole folder when `target` is new, else entry by entry (replacing same-named ones)."""
    if not target.exists():
        os.replace(tmp, target)
        return
    for entry in tmp.iterdir():
        dest = target / entry.name
        if dest.is_dir():
            shutil.rmtree(dest)
        os.replace(entry, dest)


def main(argv: list[str] | None = None) -> None:
    """Command line: write the demo cohort."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cohort_dir")
    parser.add_argument("truth_dir")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--cases", nargs="*", default=None, help="only these demo cases")
    parser.add_argument("--frames", type=int, default=10, help="frames of the beating CT case")
    parser.add_argument("--coarsen", type=float, default=1.0, help="voxel size factor (quick demos)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    summary = make_demo_cohort(args.cohort_dir, args.truth_dir, seed=args.seed, cases=args.cases,
                               coarsen=args.coarsen, frames=args.frames)
    for name, info in summary.items():
        print(name, info)


if __name__ == "__main__":
    main()
