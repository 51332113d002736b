"""The LV blood pool's contrast to its myocardium (`heart_check.blood_pool_contrast`) on rendered scans, with the
true labels and with the networks': with blood-pool contrast as the generators draw it, and CT without it
(the blood at the myocardium's HU) or with a weak one. Prints one row per scan; used to choose
`cleanup.heart.min_blood_contrast`.

    python scripts/measure_blood_contrast.py --seeds 97000-97003 --label-maps ../shared/data
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import SimpleITK as sitk

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from heartmodel.geometry.heart_check import blood_pool_contrast  # noqa: E402
from heartmodel.phantom.generate import generate_phantom  # noqa: E402
from heartmodel.phantom.imaging import CT_HU  # noqa: E402
from heartmodel.phantom import anatomy as A  # noqa: E402
from heartmodel.preprocess import PreprocessParams, heart_cube_normaliser, network_input  # noqa: E402
from heartmodel.segmentation.infer import InferParams, load_models, segment_frame  # noqa: E402
from heartmodel.segmentation.sources import random_phantom_params  # noqa: E402

MYOCARDIUM_HU = CT_HU[A.MYO]


def parse_seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def predicted(image: sitk.Image, contrast: str, models) -> sitk.Image:
    frame = sitk.Cast(image, sitk.sitkFloat32)
    params = PreprocessParams()
    return segment_frame(network_input(frame, contrast, params), frame, models, InferParams(),
                         heart_cube_normaliser(frame, contrast, params), modality=contrast)


def row(name: str, image: sitk.Image, truth: sitk.Image, contrast: str, models) -> None:
    values = sitk.GetArrayFromImage(sitk.Cast(image, sitk.sitkFloat32))
    out = [name]
    for labels in (truth, predicted(image, contrast, models) if models else None):
        if labels is None:
            continue
        found = blood_pool_contrast(sitk.GetArrayFromImage(labels), values)
        out.append("none" if found is None else
                   f"{found['contrast']:6.2f} (LV {found['lv_median']:.0f}, myo {found['myocardium_median']:.0f} "
                   f"+- {found['myocardium_spread']:.0f})")
    print(" | ".join(out), flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="97000-97003")
    parser.add_argument("--label-maps", help="folder of real label maps to render too")
    parser.add_argument("--weak-hu", type=float, default=160.0, help="blood HU of the weakly enhanced CT")
    parser.add_argument("--no-networks", action="store_true", help="true labels only")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    models = None if args.no_networks else load_models(ROOT / "resources" / "models")
    print("scan | true labels | networks' labels")
    for seed in parse_seeds(args.seeds):
        for contrast, blood in (("CT", None), ("MR", None), ("CT", MYOCARDIUM_HU), ("CT", args.weak_hu)):
            params = random_phantom_params(np.random.default_rng([seed, 777]), contrast, 1)
            if blood is not None:
                params = replace(params, ct_blood_hu=blood, ct_right_blood_hu=blood)
            case = generate_phantom(params, seed=seed)
            label = f"phantom {seed} {contrast}" + (f" blood {blood:.0f} HU" if blood is not None else "")
            row(label, case.images[0], case.labels[0], contrast, models)
    if args.label_maps:
        from heartmodel.imageio import is_image_file
        from heartmodel.phantom.from_labels import LabelRenderParams, render_label_map
        from heartmodel.segmentation.labelmap_import import read_mmwhs

        for path in sorted(p for p in Path(args.label_maps).iterdir() if is_image_file(p)):
            mmwhs = read_mmwhs(path)
            for seed in parse_seeds(args.seeds)[:2]:
                for contrast in ("CT", "MR"):
                    image, truth = render_label_map(mmwhs, np.random.default_rng([seed, 4242]),
                                                    LabelRenderParams(contrast=contrast))
                    row(f"{path.name.split('.')[0]} {seed} {contrast}", image, truth, contrast, models)
    return 0


if __name__ == "__main__":
    sys.exit(main())
