"""The cleanup's two warning measures on rendered scans, with the true labels and with the networks': the LV
blood pool's contrast to its myocardium (`heart_check.blood_pool_contrast`), with blood-pool contrast as the
generators draw it and CT without it (the blood at the myocardium's HU) or with a weak one; and how far the
LV lies to the patient's right of the RV (`heart_check.lv_right_of_rv_mm`), as rendered and with the header's
left and right swapped (`--flip`: the same voxels, the axis nearest left-right reversed; with `--axial` the
scans' axes are the patient's, so that is an exact mirror). One row per scan; used to choose
`cleanup.heart.min_blood_contrast` and `max_lv_right_of_rv_mm`.

    python scripts/measure_heart_checks.py --seeds 97000-97003 --label-maps ../shared/data
    python scripts/measure_heart_checks.py --seeds 97000-97003 --label-maps ../shared/data --flip --axial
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

from heartmodel.geometry.heart_check import blood_pool_contrast, lv_right_of_rv_mm  # noqa: E402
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


def flip_header(image: sitk.Image) -> sitk.Image:
    """The same voxels with the header's axis nearest the patient's left-right reversed: left and right swapped."""
    out = sitk.Image(image)
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    axis = int(np.argmax(np.abs(direction[0])))
    out.SetOrigin((np.asarray(image.GetOrigin())
                   + direction[:, axis] * image.GetSpacing()[axis] * (image.GetSize()[axis] - 1)).tolist())
    direction[:, axis] *= -1
    out.SetDirection(direction.ravel().tolist())
    return out


def row(name: str, image: sitk.Image, truth: sitk.Image, contrast: str, models, flip: bool = False) -> None:
    if flip:
        image, truth, name = flip_header(image), flip_header(truth), f"{name} flipped"
    values = sitk.GetArrayFromImage(sitk.Cast(image, sitk.sitkFloat32))
    out = [name]
    for labels in (truth, predicted(image, contrast, models) if models else None):
        if labels is None:
            continue
        found = blood_pool_contrast(sitk.GetArrayFromImage(labels), values)
        right = lv_right_of_rv_mm(labels)
        out.append(("contrast none" if found is None else
                    f"contrast {found['contrast']:6.2f} (LV {found['lv_median']:.0f}, myo "
                    f"{found['myocardium_median']:.0f} +- {found['myocardium_spread']:.0f})")
                   + (", no RV" if right is None else f", LV right of RV {right:6.1f} mm"))
    print(" | ".join(out), flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="97000-97003")
    parser.add_argument("--label-maps", help="folder of real label maps to render too")
    parser.add_argument("--weak-hu", type=float, default=160.0, help="blood HU of the weakly enhanced CT")
    parser.add_argument("--no-networks", action="store_true", help="true labels only")
    parser.add_argument("--flip", action="store_true", help="each scan also with left and right swapped")
    parser.add_argument("--axial", action="store_true", help="scan axes along the patient's (no obliquity)")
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
            if args.axial:
                params = replace(params, rotation_deg=(0.0, 0.0, 0.0))
            case = generate_phantom(params, seed=seed)
            label = f"phantom {seed} {contrast}" + (f" blood {blood:.0f} HU" if blood is not None else "")
            for flip in (False, True) if args.flip and blood is None else (False,):
                row(label, case.images[0], case.labels[0], contrast, models, flip)
    if args.label_maps:
        from heartmodel.imageio import is_image_file
        from heartmodel.phantom.from_labels import LabelRenderParams, render_label_map
        from heartmodel.segmentation.labelmap_import import read_mmwhs

        render = replace(LabelRenderParams(), **({"rotation_deg": 0.0} if args.axial else {}))
        for path in sorted(p for p in Path(args.label_maps).iterdir() if is_image_file(p)):
            mmwhs = read_mmwhs(path)
            for seed in parse_seeds(args.seeds)[:2]:
                for contrast in ("CT", "MR"):
                    image, truth = render_label_map(mmwhs, np.random.default_rng([seed, 4242]),
                                                    replace(render, contrast=contrast))
                    for flip in (False, True) if args.flip else (False,):
                        row(f"{path.name.split('.')[0]} {seed} {contrast}", image, truth, contrast, models, flip)
    return 0


if __name__ == "__main__":
    sys.exit(main())
