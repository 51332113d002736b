"""Time the `segment` stage on one 256³ frame: wall time and peak memory (RSS) of the whole job.

    python benchmarks/bench_segmentation.py --threads 2 [--weights resources/models] [--repeat 2]
        [--input-size N] [--[no-]channels-last] [--roi-locate-size N]

The frame is a phantom CT image resampled onto an oblique, anisotropic 256³ grid; its network
input (256³) is made with the pipeline's preprocess functions. Each run is a fresh process that
does what the rule does (read both images, load the weights, segment, write the labels), so the
figures include I/O and start-up. Target (issue 3): <= 15 s wall, <= 4 GB peak on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
sys.path.insert(0, {src!r})
import SimpleITK as sitk
sitk.ProcessObject.SetGlobalDefaultNumberOfThreads({threads})
from heartmodel.segmentation.infer import InferParams, segment_files
params = InferParams(weights_dir={weights!r}, channels_last={channels_last}, input_size={input_size},
                     roi_locate_size={roi_locate_size})
segment_files({network!r}, {frame!r}, {out!r}, params, threads={threads})
print(json.dumps({{"wall_s": time.perf_counter() - t0,
                   "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def make_inputs(folder: Path) -> tuple[Path, Path]:
    import numpy as np
    import SimpleITK as sitk

    from heartmodel.phantom import PhantomParams, generate_phantom
    from heartmodel.preprocess import PreprocessParams, network_input

    case = generate_phantom(PhantomParams(n_frames=1, contrast="CT"), seed=95000)
    source = sitk.Cast(case.images[0], sitk.sitkFloat32)
    # a 256³ frame: oblique, anisotropic, covering the phantom's field of view
    size, spacing = [256, 256, 256], [0.7, 0.66, 0.62]
    direction = np.asarray(source.GetDirection()).reshape(3, 3)
    centre = np.asarray(source.TransformContinuousIndexToPhysicalPoint([(n - 1) / 2 for n in source.GetSize()]))
    grid = sitk.Image(size, sitk.sitkFloat32)
    grid.SetSpacing(spacing)
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin((centre - direction @ (np.asarray(spacing) * (np.asarray(size) - 1) / 2)).tolist())
    frame = sitk.Resample(source, grid, sitk.Transform(), sitk.sitkLinear, -1000.0, sitk.sitkFloat32)
    net = network_input(frame, "CT", PreprocessParams())
    frame_path, net_path = folder / "frame.nii.gz", folder / "network.nii.gz"
    sitk.WriteImage(frame, str(frame_path), True)
    sitk.WriteImage(net, str(net_path), True)
    return frame_path, net_path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--weights", default=str(ROOT / "resources" / "models"))
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=None,
                        help="convolution memory layout (segmentation.channels_last; default: the config's)")
    parser.add_argument("--roi-locate-size", type=int, default=None,
                        help="segmentation.roi_locate_size (default: the config's)")
    parser.add_argument("--input-size", type=int, default=None,
                        help="network input side (segmentation.input_size; default: the config's)")
    args = parser.parse_args(argv)
    from heartmodel.segmentation.infer import InferParams

    defaults = InferParams()
    input_size = defaults.input_size if args.input_size is None else args.input_size
    channels_last = defaults.channels_last if args.channels_last is None else args.channels_last
    roi_locate_size = defaults.roi_locate_size if args.roi_locate_size is None else args.roi_locate_size
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        frame, net = make_inputs(tmp)
        results = []
        for _ in range(args.repeat):
            code = CHILD.format(src=str(ROOT / "src"), threads=args.threads, weights=args.weights,
                                network=str(net), frame=str(frame), out=str(tmp / "labels.nii.gz"),
                                channels_last=channels_last,
                                input_size=input_size, roi_locate_size=roi_locate_size)
            t0 = time.perf_counter()
            env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                  encoding="utf-8", errors="replace", env=env)
            if done.returncode:
                print(done.stderr, file=sys.stderr)
                return 1
            result = json.loads(done.stdout.strip().splitlines()[-1])
            result["process_wall_s"] = time.perf_counter() - t0
            results.append(result)
            print(f"threads {args.threads}: wall {result['process_wall_s']:.1f} s (in-process "
                  f"{result['wall_s']:.1f} s), peak RSS {result['peak_rss_mb']:.0f} MB", flush=True)
    best = min(results, key=lambda r: r["process_wall_s"])
    print(json.dumps({"threads": args.threads, "input_size": input_size, "channels_last": channels_last,
                      "roi_locate_size": roi_locate_size,
                      "best_wall_s": round(best["process_wall_s"], 2),
                      "peak_rss_mb": round(max(r["peak_rss_mb"] for r in results))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
