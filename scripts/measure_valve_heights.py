#!/usr/bin/env python3
"""Where the LV meets the aorta relative to where it meets the LA, along the LV's long axis.

For each label map (any table `read_mmwhs` knows) or, with `--phantom-seeds`, phantoms (`--lvot-mm`): the LV voxels
that touch the aorta and those that touch the LA, their mean height along the LV's long axis (from the apex, the LV
voxel farthest from the two boundaries' centre, to that centre) and the spread of the LV/Ao boundary's height. Real
maps put the aortic boundary 2-3 mm above the mitral one; a phantom without an outflow tract ~0 (model card).

    python scripts/measure_valve_heights.py ../shared/data/*_label.nii.gz --phantom-seeds 1,2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from heartmodel import labels as L  # noqa: E402


def valve_heights(label: sitk.Image) -> dict:
    array = sitk.GetArrayFromImage(label)
    lv = array == L.LV
    spacing, direction = np.array(label.GetSpacing()), np.array(label.GetDirection()).reshape(3, 3)
    physical = lambda mask: (np.argwhere(mask)[:, ::-1] * spacing) @ direction.T   # origin left out: heights only
    touching = {name: physical(lv & ndimage.binary_dilation(array == value)) for name, value in
                (("Ao", L.AO), ("LA", L.LA))}
    if any(len(p) == 0 for p in touching.values()):
        raise ValueError("the LV touches no aorta or no LA")
    base = 0.5 * (touching["Ao"].mean(axis=0) + touching["LA"].mean(axis=0))
    cavity = physical(lv)
    apex = cavity[np.argmax(np.linalg.norm(cavity - base, axis=1))]
    axis = (base - apex) / np.linalg.norm(base - apex)
    ao, la = ((touching[n] - apex) @ axis for n in ("Ao", "LA"))
    return {"lv_length_mm": float(np.linalg.norm(base - apex)), "ao_above_la_mm": float(ao.mean() - la.mean()),
            "ao_height_sd_mm": float(ao.std()), "la_height_sd_mm": float(la.std())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("label_maps", nargs="*", help="label map files")
    parser.add_argument("--phantom-seeds", default="", help="comma-separated phantom seeds (default phantom)")
    parser.add_argument("--lvot-mm", type=float, default=0.0, help="the phantoms' PhantomParams.lvot_mm")
    args = parser.parse_args(argv)
    items = []
    if args.label_maps:
        from heartmodel.segmentation.labelmap_import import read_mmwhs

        items += [(Path(p).name, read_mmwhs(p)) for p in args.label_maps]
    if args.phantom_seeds:
        from heartmodel.phantom import PhantomParams, generate_phantom

        params = PhantomParams(n_frames=1, size=(128, 128, 96), spacing_mm=(1.2, 1.2, 1.5), lvot_mm=args.lvot_mm)
        items += [(f"phantom seed {s}, lvot_mm {args.lvot_mm:g}", generate_phantom(params, seed=int(s)).labels[0])
                  for s in args.phantom_seeds.split(",")]
    if not items:
        parser.error("give label maps or --phantom-seeds")
    for name, label in items:
        h = valve_heights(label)
        print(f"{name}: LV/Ao boundary {h['ao_above_la_mm']:+.1f} mm above the LV/LA one (sd of its height "
              f"{h['ao_height_sd_mm']:.1f} mm; LV/LA {h['la_height_sd_mm']:.1f}); LV length {h['lv_length_mm']:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
