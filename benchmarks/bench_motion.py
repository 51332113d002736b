"""Time and check stages 8-10 (registration, propagation, interpolation, solver input) on a phantom.

    python benchmarks/bench_motion.py [--frames 10] [--seed 0] [--jobs 2] [--out DIR] [--reuse]
        [--registration KEY=JSON ...]

Builds a 10-frame phantom (heartmodel.phantom), cleans its label maps and builds the reference
model with the geometry stages (not timed as motion), then runs the motion stages the way the
workflow does: one registration + propagation job per frame, `--jobs` at a time with one thread
each, then interpolation and the solver input. Prints per-stage and whole-case wall time, peak
memory (resident set of this process and its workers, sampled), and accuracy against the
phantom's true motion: mesh volume per frame, LV ejection fraction, node error, collapsed tets,
cap planarity. Figures, not asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import psutil  # noqa: E402
import SimpleITK as sitk  # noqa: E402

from heartmodel.imageio import read_image, write_image  # noqa: E402
from heartmodel.motion import cycle  # noqa: E402
from heartmodel.motion.interpolate import InterpolationParams  # noqa: E402
from heartmodel.motion.model import load_mesh_complete  # noqa: E402
from heartmodel.motion.propagate import PropagationParams, project_caps, propagate_mesh  # noqa: E402
from heartmodel.motion.registration import RegistrationParams, identity_field, register_frame  # noqa: E402
from heartmodel.motion.volume import ejection_fraction, lv_tets, mask_lv_volume_ml  # noqa: E402
from heartmodel.svfsi.simulation import SimulationParams, build_simulation  # noqa: E402


class PeakMemory:
    """Largest resident set (MB) of this process plus its children, sampled every 50 ms."""

    def __init__(self):
        self.peak = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        me = psutil.Process()
        while not self._stop.is_set():
            try:
                rss = me.memory_info().rss + sum(c.memory_info().rss for c in me.children(recursive=True))
            except psutil.Error:
                rss = 0
            self.peak = max(self.peak, rss / 2**20)
            time.sleep(0.05)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def frame_job(args):
    """Registration + propagation of one frame in a worker (one thread), as the workflow runs it."""
    frame, ref_frame, work, params_cfg = args
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(1)
    params = RegistrationParams.from_config(params_cfg)
    mc = work / "mesh-complete"
    model = load_mesh_complete(mc)
    ref = read_image(work / "cleanup" / f"frame{ref_frame}.nii.gz")
    start = time.perf_counter()
    if frame == ref_frame:
        field, info = identity_field(ref, params.crop_margin_mm), {}
    else:
        scans = None
        if params.source != "segmentation":     # the phantom's own images
            scans = tuple(read_image(work / "images" / f"frame{k}.nii.gz") for k in (ref_frame, frame))
        if params.source == "image":
            result = register_frame(*scans, params, crop_masks=[ref], crop_points=model.points)
        else:
            result = register_frame(ref, read_image(work / "cleanup" / f"frame{frame}.nii.gz"), params,
                                    crop_points=model.points, images=scans)
        field, info = result.field, result.info
    t_reg = time.perf_counter() - start
    write_image(field, work / "registration" / f"frame{frame}.nii.gz")
    start = time.perf_counter()
    moved = propagate_mesh(model, field, PropagationParams(), what=f"frame {frame}")
    t_prop = time.perf_counter() - start
    np.save(work / "motion" / f"frame{frame}.npy", moved.points)
    import resource
    return frame, t_reg, t_prop, info, moved.info, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def wall_error_split(model, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|normal| and tangential parts of the node error on the wall (reference normals). The
    label maps show only the normal part; sliding along the wall is invisible in them."""
    wall = model.face_triangles["wall"]
    p = model.points
    normals = np.zeros_like(p)
    face_normals = np.cross(p[wall[:, 1]] - p[wall[:, 0]], p[wall[:, 2]] - p[wall[:, 0]])
    for corner in range(3):
        np.add.at(normals, wall[:, corner], face_normals)
    nodes = np.unique(wall)
    n = normals[nodes] / np.linalg.norm(normals[nodes], axis=1)[:, None]
    along = (error[nodes] * n).sum(axis=1)
    return np.abs(along), np.linalg.norm(error[nodes] - along[:, None] * n, axis=1)


def build_inputs(n_frames: int, seed: int, work: Path, reuse: bool = False):
    from heartmodel.geometry.cleanup import cleanup_label_map
    from heartmodel.geometry.meshcomplete import write_mesh_complete
    from heartmodel.geometry.pipeline import build_model
    from heartmodel.phantom import PhantomParams, generate_phantom

    t = time.perf_counter()
    case = generate_phantom(PhantomParams(n_frames=n_frames), seed=seed)
    print(f"phantom: {n_frames} frames in {time.perf_counter() - t:.1f} s; truth EF {case.truth['ef']:.3f} "
          f"(continuous {case.truth['ef_continuous']:.3f}), ED frame {case.truth['ed_frame']:02d}")
    t = time.perf_counter()
    for k, image in enumerate(case.images):
        write_image(image, work / "images" / f"frame{k:02d}.nii.gz")
    cached = [work / "cleanup" / f"frame{k:02d}.nii.gz" for k in range(n_frames)]
    if reuse and all(p.exists() for p in cached):
        cleaned = [read_image(p) for p in cached]
    else:
        cleaned = [cleanup_label_map(lbl) for lbl in case.labels]
        for img, path in zip(cleaned, cached):
            write_image(img, path)
    print(f"cleanup: {time.perf_counter() - t:.1f} s, grid {cleaned[0].GetSize()} at {cleaned[0].GetSpacing()[0]} mm")
    ref = case.truth["ed_frame"]
    if reuse and (work / "mesh-complete" / "mesh-complete.mesh.vtu").exists():
        print("geometry: reusing", work / "mesh-complete")
        return case, f"{ref:02d}"
    t = time.perf_counter()
    model = build_model(cleaned[ref])
    write_mesh_complete(model.tets, work / "mesh-complete")
    print(f"geometry (reference model): {time.perf_counter() - t:.1f} s, {len(model.tets.points)} nodes, "
          f"{len(model.tets.tets)} tets")
    return case, f"{ref:02d}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="frames registered in parallel (one thread each)")
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--reuse", action="store_true", help="reuse cleaned frames and mesh found in --out")
    ap.add_argument("--registration", action="append", default=[], metavar="KEY=JSON",
                    help="change a `registration` setting (once per setting), e.g. method='\"elastix\"'")
    args = ap.parse_args()
    registration = {k: json.loads(v) for k, _, v in (item.partition("=") for item in args.registration)}
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_motion_"))
    for sub in ("images", "cleanup", "registration", "motion"):
        (work / sub).mkdir(parents=True, exist_ok=True)
    print(f"work folder: {work}")
    case, ref_frame = build_inputs(args.frames, args.seed, work, args.reuse)
    frames = [f"{k:02d}" for k in range(args.frames)]
    mc = work / "mesh-complete"
    model = load_mesh_complete(mc)

    times = {}
    with PeakMemory() as memory:
        t_case = time.perf_counter()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(frame_job, [(f, ref_frame, work, registration) for f in frames]))
        times["frames (registration + propagation, wall)"] = time.perf_counter() - t_case
        frame_points = [np.load(work / "motion" / f"frame{f}.npy") for f in frames]
        t = time.perf_counter()
        ref_labels = read_image(work / "cleanup" / f"frame{ref_frame}.nii.gz")
        lv = lv_tets(model, ref_labels)
        motion = cycle.interpolate_cycle(model, frame_points, frames, ref_frame, 1.0, lv,
                                         InterpolationParams(), PropagationParams())
        mask_lv = {f: mask_lv_volume_ml(read_image(work / "cleanup" / f"frame{f}.nii.gz")) for f in frames}
        cycle.write_volume_csv(work / "motion" / "volume_curve.csv", motion, mask_lv)
        cycle.write_volume_plot(work / "motion" / "volume_curve.png", motion, "phantom", mask_lv)
        cycle.write_trajectory(work / "motion" / "trajectory.npz", motion, model)
        cycle.write_pvd(work / "motion" / "motion.pvd", work / "motion" / "states", motion, model)
        times["interpolation + volume curve + pvd"] = time.perf_counter() - t
        t = time.perf_counter()
        with np.load(work / "motion" / "trajectory.npz") as data:
            trajectory = {k: data[k] for k in data.files}
        description = build_simulation(work / "simulation", mc, trajectory, SimulationParams(), "phantom")
        times["solver input"] = time.perf_counter() - t
        times["whole case (stages 8-10)"] = time.perf_counter() - t_case

    print("\n== time per frame (1 thread each, %d in parallel) ==" % args.jobs)
    for frame, t_reg, t_prop, info, pinfo, rss in results:
        print(f"frame {frame}: registration {t_reg:5.1f} s  propagation {t_prop:4.1f} s  worker peak {rss:6.0f} MB"
              f"  min Jacobian {info.get('min_jacobian', 1.0):.3f}  repaired tets {pinfo['collapsed_tets_initial']}")
    reg = [r[1] for r in results if r[0] != ref_frame]
    print(f"registration: mean {np.mean(reg):.1f} s, max {np.max(reg):.1f} s per frame (target <= 20 s)")
    print("\n== wall time per stage ==")
    for name, value in times.items():
        print(f"{name:45s} {value:7.1f} s")
    print(f"peak memory (process + workers): {memory.peak:.0f} MB (target <= 6144 MB)")

    print("\n== accuracy against the phantom's true motion ==")
    true_lv = []
    for k, f in enumerate(frames):
        truth = case.position(model.points, k)
        truth_caps, _ = project_caps(model, truth)
        v_true, v_est = model.volumes(truth).sum(), model.volumes(frame_points[k]).sum()
        err = np.linalg.norm(frame_points[k] - truth_caps, axis=1)
        true_lv.append(model.volumes(truth)[lv].sum() / 1000)
        normal, tangential = wall_error_split(model, frame_points[k] - truth_caps)
        print(f"frame {f}: model volume {v_est / 1000:7.2f} mL vs true {v_true / 1000:7.2f} "
              f"({100 * (v_est - v_true) / v_true:+5.2f} %)  node error mean {err.mean():.2f} max {err.max():.2f} mm;"
              f" wall nodes: normal mean {normal.mean():.2f} max {normal.max():.2f}, tangential mean "
              f"{tangential.mean():.2f} max {tangential.max():.2f} mm")
    edges = np.linalg.norm(model.points[model.tets[:, 0]] - model.points[model.tets[:, 1]], axis=1)
    print(f"mesh edge: median {np.median(edges):.2f} mm")
    print(f"LV EF: mesh frames {100 * motion.ef:.1f} %, interpolated curve {100 * motion.interpolated_ef:.1f} %, "
          f"true mesh motion {100 * ejection_fraction(true_lv):.1f} %, truth labels {100 * case.truth['ef']:.1f} %, "
          f"label maps {100 * ejection_fraction(list(mask_lv.values())):.1f} %")
    print(f"min tet volume ratio over all {len(motion.taus)} states: {motion.min_volume_ratio.min():.3f}; "
          f"repaired states {motion.repaired_states}")
    print(f"cap planarity (max over states): {motion.cap_planarity_mm}")
    sizes = {p.name: p.stat().st_size / 2**20 for p in (work / "simulation").glob("*.dat")}
    print(f"solver input: {description['n_time_steps']} steps of {description['time_step_s']:.2e} s, "
          f"segments {[s['phase'] for s in description['segments']]}, files "
          + ", ".join(f"{k} {v:.1f} MB" for k, v in sizes.items()))


if __name__ == "__main__":
    main()
