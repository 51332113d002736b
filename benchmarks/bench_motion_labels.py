"""Motion stages on a real label map moved by a known deformation: accuracy and time.

    python benchmarks/bench_motion_labels.py LABEL_MAP [--frames 6] [--shortening 0.12]
        [--contraction 0.18] [--out DIR]

The phantom's motion (benchmarks/bench_motion.py) follows the phantom's own shapes; this takes
any MM-WHS-style label map (yours, or a manual one) as end diastole and makes a cycle from it
with a smooth, invertible, known map around the LV: long-axis shortening towards the apex and
radial contraction towards the long axis, both fading out with distance from the LV. Every
frame's label map is the reference pulled through the inverse map. The reference model is
built with the geometry stages, each frame registered and propagated as the workflow does, and
the moved mesh compared with the true positions of its nodes. Figures, not asserts.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import SimpleITK as sitk  # noqa: E402

from heartmodel import labels as lab  # noqa: E402
from heartmodel.geometry.cleanup import cleanup_label_map  # noqa: E402
from heartmodel.geometry.meshcomplete import write_mesh_complete  # noqa: E402
from heartmodel.geometry.pipeline import build_model  # noqa: E402
from heartmodel.motion.model import load_mesh_complete  # noqa: E402
from heartmodel.motion.propagate import PropagationParams, project_caps, propagate_mesh  # noqa: E402
from heartmodel.motion.registration import RegistrationParams, register_frame  # noqa: E402
from heartmodel.segmentation.labelmap_import import resolve_table, translate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_motion import wall_error_split  # noqa: E402


class AxisContraction:
    """x -> x + w(x) * (A - I)(x - apex): A shortens the long axis by `shortening` (about the
    apex) and shrinks distances from the axis by `contraction`; w fades from 1 within `radius_mm`
    of the LV centre to 0 (Gaussian), so far tissue stays put."""

    def __init__(self, apex, base, shortening, contraction, radius_mm, fade_mm):
        self.apex = np.asarray(apex, float)
        self.axis = (np.asarray(base) - self.apex) / np.linalg.norm(np.asarray(base) - self.apex)
        self.centre = (self.apex + np.asarray(base)) / 2
        e = np.outer(self.axis, self.axis)
        self.linear = (1 - shortening) * e + (1 - contraction) * (np.eye(3) - e) - np.eye(3)
        self.radius, self.fade = radius_mm, fade_mm

    def weight(self, x):
        d = np.linalg.norm(x - self.centre, axis=-1)
        return np.exp(-0.5 * (np.maximum(d - self.radius, 0) / self.fade) ** 2)

    def forward(self, x, scale=1.0):
        return x + scale * self.weight(x)[..., None] * ((x - self.apex) @ self.linear.T)

    def inverse(self, y, scale=1.0, iterations=30):
        x = y.copy()
        for _ in range(iterations):       # fixed point: contraction, as the map's gradient is small
            x = y - scale * self.weight(x)[..., None] * ((x - self.apex) @ self.linear.T)
        return x


def lv_axis(label_map: sitk.Image):
    """Apex (LV voxel farthest from the LV/LA+Ao interface) and base (centre of that interface)."""
    from scipy import ndimage
    a = sitk.GetArrayViewFromImage(label_map)
    lv, outflow = a == lab.LV, (a == lab.LA) | (a == lab.AO)
    base_mask = lv & ndimage.binary_dilation(outflow, iterations=2)
    to_phys = lambda idx: np.array([label_map.TransformContinuousIndexToPhysicalPoint(p[::-1].tolist())
                                    for p in idx.astype(float)])
    lv_pts = to_phys(np.argwhere(lv)[::50])
    base = to_phys(np.argwhere(base_mask)).mean(axis=0)
    apex = lv_pts[np.argmax(np.linalg.norm(lv_pts - base, axis=1))]
    return apex, base


def warp_labels(reference: sitk.Image, motion: AxisContraction, scale: float) -> sitk.Image:
    """Frame label map: every voxel takes the reference label at its pulled-back position."""
    size = reference.GetSize()
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in size[::-1]], indexing="ij"), axis=-1)[..., ::-1]
    direction = np.asarray(reference.GetDirection()).reshape(3, 3)
    phys = np.asarray(reference.GetOrigin()) + (idx * np.asarray(reference.GetSpacing())) @ direction.T
    source = motion.inverse(phys.reshape(-1, 3), scale)
    cont = ((source - np.asarray(reference.GetOrigin())) @ direction) / np.asarray(reference.GetSpacing())
    nearest = np.rint(cont).astype(int)
    inside = np.all((nearest >= 0) & (nearest < np.asarray(size)), axis=1)
    ref = sitk.GetArrayViewFromImage(reference)
    out = np.zeros(len(nearest), ref.dtype)
    n = nearest[inside]
    out[inside] = ref[n[:, 2], n[:, 1], n[:, 0]]
    image = sitk.GetImageFromArray(out.reshape(ref.shape))
    image.CopyInformation(reference)
    return image


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("label_map", type=Path)
    ap.add_argument("--frames", type=int, default=6, help="frames over the cycle (frame 0 = the label map)")
    ap.add_argument("--shortening", type=float, default=0.12, help="long-axis shortening at end systole")
    ap.add_argument("--contraction", type=float, default=0.18, help="radial contraction at end systole")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_motion_labels_"))
    work.mkdir(parents=True, exist_ok=True)
    raw = sitk.ReadImage(str(args.label_map))
    values = np.unique(sitk.GetArrayViewFromImage(raw))
    table, mapping = resolve_table("auto", values)
    array = translate(sitk.GetArrayFromImage(raw), mapping)
    labels_img = sitk.GetImageFromArray(array)
    labels_img.CopyInformation(raw)
    t = time.perf_counter()
    reference = cleanup_label_map(labels_img)
    print(f"{args.label_map.name}: table {table}, cleaned to {reference.GetSize()} at "
          f"{reference.GetSpacing()[0]} mm in {time.perf_counter() - t:.1f} s")
    apex, base = lv_axis(reference)
    length = np.linalg.norm(base - apex)
    motion = AxisContraction(apex, base, args.shortening, args.contraction, radius_mm=0.6 * length,
                             fade_mm=0.4 * length)
    t = time.perf_counter()
    model_result = build_model(reference)
    write_mesh_complete(model_result.tets, work / "mesh-complete")
    model = load_mesh_complete(work / "mesh-complete")
    print(f"reference model: {model.n_points} nodes, {len(model.tets)} tets in {time.perf_counter() - t:.1f} s; "
          f"LV long axis {length:.1f} mm")
    edges = np.linalg.norm(model.points[model.tets[:, 0]] - model.points[model.tets[:, 1]], axis=1)
    params = RegistrationParams()
    # cycle: ED (scale 0) -> ES (scale 1) -> ED, as a smooth bump
    scales = 0.5 * (1 - np.cos(2 * np.pi * np.arange(args.frames) / args.frames))
    for k, scale in enumerate(scales[1:], start=1):
        frame = cleanup_label_map(warp_labels(reference, motion, scale))
        t = time.perf_counter()
        result = register_frame(reference, frame, params, crop_points=model.points)
        t_reg = time.perf_counter() - t
        moved = propagate_mesh(model, result.field, PropagationParams(), what=f"frame {k}")
        truth, _ = project_caps(model, motion.forward(model.points, scale))
        error = moved.points - truth
        err = np.linalg.norm(error, axis=1)
        normal, tangential = wall_error_split(model, error)
        v_est, v_true = model.volumes(moved.points).sum(), model.volumes(truth).sum()
        print(f"frame {k} (scale {scale:.2f}): registration {t_reg:4.1f} s; volume {100 * (v_est - v_true) / v_true:+5.2f} %;"
              f" node error mean {err.mean():.2f} max {err.max():.2f} mm; wall normal mean {normal.mean():.2f} "
              f"max {normal.max():.2f}, tangential mean {tangential.mean():.2f} max {tangential.max():.2f} mm; "
              f"min tet volume ratio {moved.info['min_volume_ratio']:.3f}")
    print(f"mesh edge: median {np.median(edges):.2f} mm")


if __name__ == "__main__":
    main()
