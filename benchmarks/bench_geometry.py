"""Time every geometry stage (cleanup -> export) on a demo-size case and print the figures.

    python benchmarks/bench_geometry.py                       # demo-size CT phantom (seed 2026)
    python benchmarks/bench_geometry.py --contrast MR --truncate-aorta
    python benchmarks/bench_geometry.py --label-map my_labels.nii.gz [--table mmwhs_1to7]

Prints seconds per stage, the cleanup -> export total (target: <= 30 s on 2 cores at the
defaults), mesh sizes and the quality record's key figures. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time


def load_labels(args):
    import numpy as np
    import SimpleITK as sitk

    if args.label_map:
        from heartmodel.labels import LABEL_TABLES

        image = sitk.ReadImage(args.label_map)
        if args.table != "mmwhs":
            table = LABEL_TABLES[args.table]
            arr = sitk.GetArrayFromImage(image)
            out = np.zeros(arr.shape, np.int16)
            for src, dst in table.items():
                out[arr == src] = dst
            mapped = sitk.GetImageFromArray(out)
            mapped.CopyInformation(image)
            image = mapped
        return image, args.label_map
    from dataclasses import replace

    from heartmodel.phantom import PhantomParams, generate_phantom

    params = replace(PhantomParams(n_frames=1), contrast=args.contrast, fov_truncate_aorta=args.truncate_aorta)
    case = generate_phantom(params, seed=args.seed)
    return case.labels[0], f"phantom {args.contrast} seed {args.seed} {params.size} @ {params.spacing_mm} mm" + (
        " (aorta cut by the FOV)" if args.truncate_aorta else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--label-map", help="an MM-WHS label map instead of the phantom")
    parser.add_argument("--table", default="mmwhs", help="label table of --label-map (e.g. mmwhs_1to7)")
    parser.add_argument("--contrast", default="CT")
    parser.add_argument("--truncate-aorta", action="store_true")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--backend", default="auto", help="tetmesh backend: auto | gmsh | pytetwild")
    args = parser.parse_args()
    os.environ["OMP_NUM_THREADS"] = str(args.threads)

    import SimpleITK as sitk

    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(args.threads)
    from heartmodel.geometry.meshcomplete import write_mesh_complete
    from heartmodel.geometry.meshqc import mesh_quality_record
    from heartmodel.geometry.pipeline import GeometryParams, build_model
    from heartmodel.geometry.tetmesh import TetmeshParams

    labels, what = load_labels(args)
    params = GeometryParams(tetmesh=TetmeshParams(backend=args.backend))
    # the stages exactly as the pipeline runs them (build_model times each), then export and QC
    model = build_model(labels, params, threads=args.threads)
    seconds, tets, remeshed = model.seconds, model.tets, model.remeshed

    def timed(name, fn, *a, **k):
        start = time.perf_counter()
        out = fn(*a, **k)
        seconds[name] = time.perf_counter() - start
        return out

    with tempfile.TemporaryDirectory() as folder:
        timed("export", write_mesh_complete, tets, folder)
    record = timed("quality (qc/mesh.json)", mesh_quality_record, tets, model.cleaned, model.trim_record,
                   tets.info, model.warnings)

    print(f"case: {what}; label grid {labels.GetSize()} @ {tuple(round(s, 3) for s in labels.GetSpacing())} mm; "
          f"threads {args.threads}; tet backend {tets.info['backend']}")
    for name, value in seconds.items():
        print(f"  {name:<24s} {value:7.2f} s")
    core = sum(v for k, v in seconds.items() if not k.startswith("quality"))
    print(f"  {'cleanup -> export':<24s} {core:7.2f} s   (target <= 30 s on 2 cores)")
    t = record["tets"]
    print(f"surface {len(remeshed.points)} nodes; volume mesh {t['nodes']} nodes, {t['tets']} tets, "
          f"{t['volume_ml']:.1f} mL; min/mean dihedral {t['min_dihedral_deg']:.2f}/{t['mean_dihedral_deg']:.2f} deg; "
          f"min radius ratio {t['min_radius_ratio']:.3f}; min tet volume {t['min_tet_volume_mm3']:.4f} mm3")
    print("caps:", json.dumps({k: {"planarity_mm": v["planarity_mm"], "area_mm2": round(v["area_mm2"], 1)}
                                for k, v in record["caps"].items()}))
    print("cuts:", json.dumps(record["trimming"]))
    print("surface to cleaned mask:", json.dumps(record["surface_to_label"]), "| valid:", record["valid"])
    for w in record["warnings"]:
        print("warning:", w)


if __name__ == "__main__":
    main()
