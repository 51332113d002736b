"""Motion stages on a real label map moved by a known deformation: accuracy and time.

    python benchmarks/bench_motion_labels.py LABEL_MAP [--frames 6] [--shortening 0.12]
        [--contraction 0.18] [--out DIR] [--segment CT|MR [--weights DIR] [--seed N]]
        [--registration KEY=JSON ...] [--cycles N [--first K]] [--elastix] [--only-frames K ...]
        [--wall thinning|thickening] [--temporal-fusion W] [--ef-range LO HI] [--fade-length F]

The phantom's motion (benchmarks/bench_motion.py) follows the phantom's own shapes; this takes
any MM-WHS-style label map (yours, or a manual one) as end diastole and makes a cycle from it
with a smooth, invertible, known map around the LV: long-axis shortening towards the apex and
radial contraction towards the long axis, both fading out with distance from the LV. Every
frame's label map is the reference pulled through the inverse map. With `--wall thickening` the
radial contraction beyond the blood pool keeps each cross-section of the wall's area, so the
myocardium thickens at end systole as it does in a heart (the default, `thinning`, contracts the
wall with the cavity and is what the families recorded before 2026-12-22 used). The reference model is
built with the geometry stages, each frame registered and propagated as the workflow does, and
the moved mesh compared with the true positions of its nodes. Figures, not asserts.

With `--segment CT|MR` the stages see what they see in use: every frame's label map (all seven
structures) is rendered as a scan (`heartmodel.phantom.from_labels`: one oblique anisotropic grid
and one set of intensities for the cycle, fresh noise per frame) and segmented by the networks
in `--weights`; the reference model and the registrations use those predicted labels, and the
errors are still measured against the known motion. A frame whose mesh would fold is reported
and the next frame goes on. Rendered scans, predicted and true label maps are kept in `--out`, so
another `--registration` setting (e.g. `source='"image"'`: the scans' intensities) runs on the
very same frames.

Per frame it prints the volume error of the moved model against the truth and how much of it the
nodes of each cap alone account for (the rest is the wall): label maps show how a wall moves
along its normal, not how a vessel stub slides along itself, so the caps' position along the
stubs is the least observable part of the motion; the mitral cap's error is split further into its
centroid's along the LV's long axis (its rim's beside it) and its mean radial error (> 0: the cap
is wider than the truth). Beside them, how well the reference's labels, pulled back by the field,
agree with the frame's (Dice per structure, `registration.min_label_dice`; a cycle's lowest is
`lowest_label_dice`). ITK's elastix module loads once per process (~12 s; `elastix_load_s`),
before the first frame is timed, as the workflow's `register_frames` job loads it once per case.
Registration runs on one thread (#14's speed target; `--registration threads=2` for two): elastix's
field depends on the thread count, so a figure on one is one draw of that noise.

`--temporal-fusion W` (with `--segment`): every frame's probabilities are blended with its two
neighbours' in the cycle, W each (`segmentation.infer.fuse_over_time`), before the argmax. The
networks' probabilities of each frame are kept in `--out` (`probabilities_NN.npz`, 65 MB each;
`--temporal-fusion 0` keeps them for the unfused arm), so arms with other W on the same `--out`
see the same scans and probabilities and segment nothing again; each arm has its own cleaned
labels and reference mesh. `--elastix` moves the same mesh through the
same frames with itk-elastix and the authors' recipe (translation -> affine -> B-spline,
AdvancedMeanSquares, 256 iterations, final grid 18 voxels, label maps on a 0.8 x min-spacing
grid), propagated and checked the same way, side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import SimpleITK as sitk  # noqa: E402

from heartmodel import labels as lab  # noqa: E402
from heartmodel.atomic import write_json  # noqa: E402
from heartmodel.geometry.cleanup import cleanup_label_map  # noqa: E402
from heartmodel.geometry.meshcomplete import write_mesh_complete  # noqa: E402
from heartmodel.geometry.pipeline import build_model  # noqa: E402
from heartmodel.imageio import index_points  # noqa: E402
from heartmodel.motion.elastix import RECIPE_PREALIGN_STAGES  # noqa: E402
from heartmodel.motion.model import load_mesh_complete  # noqa: E402
from heartmodel.motion.propagate import PropagationParams, project_caps, propagate_mesh  # noqa: E402
from heartmodel.motion.registration import (RegistrationParams, register_frame, register_to_reference,  # noqa: E402
                                            warm_start_order)
from heartmodel.segmentation.labelmap_import import read_mmwhs  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_motion import wall_error_split  # noqa: E402


class LVMotion:
    """A smooth, invertible, known LV motion about its long axis (apex -> base), scaled by s in [0, 1].

    Relative to the apex, a point at height h along the axis and radial offset r moves by
    s * w(x) * D(x): D shortens h by `shortening` (the base descends by shortening x length, and
    what lies beyond it along the axis no further),
    shrinks r by `contraction` (more towards the base or the apex with `asymmetry`, less in a
    hypokinetic sector of `hypokinesis` severity around `sector_deg`) and twists r by
    `twist_deg` x h / length. w fades from 1 within `radius_mm` of the LV centre to 0 (Gaussian),
    so far tissue stays put.

    `cavity` (the blood pool's radius per height and angle, `cavity_profile`) makes the wall
    thicken as myocardium does: within the cavity's radius R r still shrinks by `contraction`,
    beyond it r^2 loses what the cavity lost (R^2 (1 - (1 - c)^2)), so the wall keeps the area of
    each cross-section (without it the wall thins with the cavity: at an LV EF of 0.6 the
    myocardium kept 41 % of its volume).
    """

    def __init__(self, apex, base, shortening, contraction, radius_mm, fade_mm, twist_deg=0.0, asymmetry=0.0,
                 hypokinesis=0.0, sector_deg=0.0, sector_width_deg=60.0, cavity=None):
        self.apex = np.asarray(apex, float)
        self.length = float(np.linalg.norm(np.asarray(base) - self.apex))
        self.axis = (np.asarray(base) - self.apex) / self.length
        self.centre = (self.apex + np.asarray(base)) / 2
        helper = np.eye(3)[np.argmin(np.abs(self.axis))]
        self.e1 = np.cross(self.axis, helper)
        self.e1 /= np.linalg.norm(self.e1)
        self.e2 = np.cross(self.axis, self.e1)
        self.shortening, self.contraction = shortening, contraction
        self.twist, self.asymmetry = np.radians(twist_deg), asymmetry
        self.hypokinesis, self.sector = hypokinesis, np.radians(sector_deg)
        self.sector_width = np.radians(sector_width_deg)
        self.radius, self.fade = radius_mm, fade_mm
        self.cavity = cavity

    def weight(self, x):
        d = np.linalg.norm(x - self.centre, axis=-1)
        return np.exp(-0.5 * (np.maximum(d - self.radius, 0) / self.fade) ** 2)

    def _displacement(self, x):
        r = x - self.apex
        h = r @ self.axis
        radial = r - h[..., None] * self.axis
        t = np.clip(h / self.length, 0.0, 1.2)
        phi = np.arctan2(radial @ self.e2, radial @ self.e1)
        sector = np.exp(-(1.0 - np.cos(phi - self.sector)) / (1.0 - np.cos(self.sector_width / 2)))
        c = self.contraction * (1.0 + self.asymmetry * (t - 0.5)) * (1.0 - self.hypokinesis * sector)
        angle = self.twist * t
        twisted = np.cos(angle)[..., None] * radial + np.sin(angle)[..., None] * np.cross(self.axis, radial)
        factor = 1.0 - c
        if self.cavity is not None:   # the wall keeps its cross-section's area: it thickens
            rho = np.linalg.norm(radial, axis=-1)
            cavity_r = self._cavity_radius(t, phi)
            outside = np.sqrt(np.maximum(rho ** 2 - cavity_r ** 2 * (1.0 - factor ** 2), 0.0)) / np.maximum(rho, 1e-9)
            factor = np.where(rho <= cavity_r, factor, outside)
        # beyond the base (the LA, the aortic root) the descent stays the base's: what lies above
        # moves with the valve planes (fading with w), never more than they do
        return -self.shortening * np.minimum(h, self.length)[..., None] * self.axis \
            + factor[..., None] * twisted - radial

    def _cavity_radius(self, t, phi):
        """Bilinear in height (clamped) and angle (periodic) on the `cavity_profile` grid."""
        from scipy import ndimage

        t_centres, phi_centres, radius = self.cavity
        wrapped = np.concatenate([radius[:, -1:], radius, radius[:, :1]], axis=1)
        step = phi_centres[1] - phi_centres[0]
        coords = [np.interp(t, t_centres, np.arange(len(t_centres))),
                  (phi - phi_centres[0]) % (2 * np.pi) / step + 1.0]
        return ndimage.map_coordinates(wrapped, [c.ravel() for c in coords], order=1,
                                       mode="nearest").reshape(np.shape(t))

    def forward(self, x, scale=1.0):
        return x + scale * self.weight(x)[..., None] * self._displacement(x)

    def inverse(self, y, scale=1.0, iterations=30, start=None):
        """Points x with forward(x) = y; `start` (a close guess) needs fewer iterations."""
        x = y.copy()
        # only where the motion reaches (beyond 4 fade lengths it moves < 0.01 mm)
        near = np.linalg.norm(y - self.centre, axis=-1) < self.radius + 4.0 * self.fade
        yn = y[near]
        xn = yn.copy() if start is None else start[near]
        # fixed point x <- x + a (y - forward(x)): converges while forward's Jacobian has its
        # eigenvalues in (0, 2 / a); the thickening wall stretches by up to 1 / (1 - c), so damped
        # and, slower to converge across the cavity's rim, given up to 8 rounds until within 0.01 mm
        damping, rounds = (1.0, 1) if self.cavity is None else (0.6, 8)
        for _ in range(rounds):
            for _ in range(iterations):
                xn = xn + damping * (yn - self.forward(xn, scale))
            residual = np.abs(self.forward(xn, scale) - yn).max(initial=0.0)
            if residual <= 0.01:
                break
        if residual > 0.05:
            raise RuntimeError(f"motion inverse did not converge ({residual:.2f} mm): motion too strong")
        x[near] = xn
        return x


def lv_axis(label_map: sitk.Image):
    """Apex (LV voxel farthest from the LV/LA+Ao interface) and base (centre of that interface)."""
    from scipy import ndimage
    a = sitk.GetArrayViewFromImage(label_map)
    lv, outflow = a == lab.LV, (a == lab.LA) | (a == lab.AO)
    base_mask = lv & ndimage.binary_dilation(outflow, iterations=2)
    lv_pts = index_points(label_map, np.argwhere(lv)[::50])
    base = index_points(label_map, np.argwhere(base_mask)).mean(axis=0)
    apex = lv_pts[np.argmax(np.linalg.norm(lv_pts - base, axis=1))]
    return apex, base


def cavity_profile(label_map: sitk.Image, frame: "LVMotion", heights: int = 16,
                   sectors: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The LV blood pool's radius about `frame`'s long axis per height (fraction of apex -> base)
    and angle sector: sqrt(2 area / sector angle), the radius of the circular sector of the
    cavity's area there, so an off-centre or oval cavity keeps its own outline. Smoothed over
    neighbouring bins; (height centres, angle centres, radii [height, sector])."""
    from scipy import ndimage

    a = sitk.GetArrayViewFromImage(label_map)
    r = index_points(label_map, np.argwhere(a == lab.LV)) - frame.apex
    t = r @ frame.axis / frame.length
    radial = r - (r @ frame.axis)[:, None] * frame.axis
    phi = np.arctan2(radial @ frame.e2, radial @ frame.e1)
    counts, t_edges, phi_edges = np.histogram2d(t, phi, bins=(heights, sectors), range=((0, 1), (-np.pi, np.pi)))
    area = counts * float(np.prod(label_map.GetSpacing())) / (frame.length / heights)
    area = ndimage.uniform_filter(area, size=3, mode=("nearest", "wrap"))
    radius = np.sqrt(2.0 * area / (2 * np.pi / sectors))
    return 0.5 * (t_edges[:-1] + t_edges[1:]), 0.5 * (phi_edges[:-1] + phi_edges[1:]), radius


def warp_labels(reference: sitk.Image, motion: "LVMotion", scale: float) -> sitk.Image:
    """Frame label map: every voxel takes the reference label at its pulled-back position."""
    size = reference.GetSize()
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in size[::-1]], indexing="ij"), axis=-1)[..., ::-1]
    direction = np.asarray(reference.GetDirection()).reshape(3, 3)
    phys = np.asarray(reference.GetOrigin()) + (idx * np.asarray(reference.GetSpacing())) @ direction.T
    # the inverse on every 4th voxel, interpolated as a start, then refined everywhere: the
    # same map (to < 1e-3 mm) in a fraction of the time
    from scipy import ndimage
    coarse = phys[::4, ::4, ::4]
    shift = motion.inverse(coarse.reshape(-1, 3), scale).reshape(coarse.shape) - coarse
    at = np.stack(np.meshgrid(*[np.arange(n) / 4.0 for n in size[::-1]], indexing="ij"))
    start = phys + np.stack([ndimage.map_coordinates(shift[..., i], at, order=1, mode="nearest")
                             for i in range(3)], axis=-1)
    source = motion.inverse(phys.reshape(-1, 3), scale, iterations=5, start=start.reshape(-1, 3))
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


def heart_grid(label_map: sitk.Image, spacing_mm: float = 1.0, margin_mm: float = 40.0) -> sitk.Image:
    """The map resampled (nearest) onto an axis-aligned grid around its heart: cheap to warp."""
    a = sitk.GetArrayViewFromImage(label_map)
    pts = index_points(label_map, np.argwhere(a > 0)[::20])
    lo, hi = pts.min(axis=0) - margin_mm, pts.max(axis=0) + margin_mm
    grid = sitk.Image(np.ceil((hi - lo) / spacing_mm).astype(int).tolist(), sitk.sitkUInt8)
    grid.SetSpacing([spacing_mm] * 3)
    grid.SetOrigin(lo.tolist())
    return sitk.Resample(label_map, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0, label_map.GetPixelID())


class Segmenter:
    """Scan rendering (fixed grid and intensities per cycle) + the networks, as the workflow runs them."""

    def __init__(self, contrast: str, weights: Path, seed: int, ed_labels: sitk.Image,
                 render: dict | None = None, class_prior: dict | None = None,
                 boundary_prior: dict | None = None):
        from heartmodel.phantom.from_labels import LabelRenderParams, random_grid
        from heartmodel.segmentation.infer import InferParams, load_models

        self.contrast, self.seed = contrast, seed
        self.infer = InferParams(**{k: v for k, v in (("class_prior", class_prior), ("boundary_prior", boundary_prior))
                                    if v is not None})
        self.params = LabelRenderParams(contrast=contrast, **(render or {}))
        self.grid = random_grid(ed_labels, np.random.default_rng([seed, 1]), self.params)
        self.models = load_models(weights)
        self.seconds = []

    def render(self, truth: sitk.Image, frame: int) -> tuple[sitk.Image, sitk.Image]:
        """(scan as float32, truth on its grid): the same for a frame however often it is asked."""
        from heartmodel.phantom.from_labels import render_label_map

        image, truth_on_grid = render_label_map(truth, np.random.default_rng([self.seed, 2]), self.params,
                                                grid=self.grid, noise_rng=np.random.default_rng([self.seed, 3, frame]))
        return sitk.Cast(image, sitk.sitkFloat32), truth_on_grid

    def __call__(self, truth: sitk.Image, frame: int, keep: dict | None = None) -> tuple[sitk.Image, sitk.Image, dict]:
        """(predicted labels, scan, Dice per structure); `keep`: see `segment_frame`."""
        from heartmodel.preprocess import PreprocessParams, heart_cube_normaliser, network_input
        from heartmodel.segmentation.infer import segment_frame

        scan, truth_on_grid = self.render(truth, frame)
        t = time.perf_counter()
        preprocess = PreprocessParams()
        predicted = segment_frame(network_input(scan, self.contrast, preprocess), scan, self.models,
                                  self.infer, heart_cube_normaliser(scan, self.contrast, preprocess), keep=keep,
                                  modality=self.contrast)
        self.seconds.append(time.perf_counter() - t)
        return predicted, scan, label_dice(predicted, truth_on_grid)


def label_dice(predicted: sitk.Image, truth: sitk.Image) -> dict:
    p, q = sitk.GetArrayViewFromImage(predicted), sitk.GetArrayViewFromImage(truth)
    dice = {}
    for name in ("LV", "LA", "Ao"):
        x, y = p == lab.MMWHS_LABELS[name], q == lab.MMWHS_LABELS[name]
        dice[name] = 2.0 * (x & y).sum() / max(x.sum() + y.sum(), 1)
    return dice


FADE_LENGTH = 0.4   # the known motion's default fade (Gaussian s.d.), as a fraction of the LV's length
MOTION_MODEL = 3   # LVMotion's version: change it when the known motion changes, so no cache outlives it
CACHED = ("truth_*.nii.gz", "cleaned_*.nii.gz", "segmentation_*.json", "scan_*.nii.gz", "probabilities_*.npz")


def keep_cache_only_for(work: Path, stamp: dict) -> None:
    """Cached frames in `work` belong to one cycle (motion, frames, contrast, seed, weights): any
    left by another are removed, so a changed motion never meets the old one's labels."""
    record = work / "cycle.json"
    if record.exists() and json.loads(record.read_text()) == json.loads(json.dumps(stamp)):
        return
    stale = [path for pattern in CACHED for path in work.glob(pattern)]
    if stale:
        print(f"{work.name}: {len(stale)} cached frames are of another cycle: removed", flush=True)
    for path in stale:
        path.unlink()
    record.write_text(json.dumps(stamp))


def cycle_scales(n_frames: int, systole: float = 0.35) -> np.ndarray:
    """Contraction s per frame over one cycle: ED (0) -> ES (1) at `systole`, slower refilling."""
    t = np.arange(n_frames) / n_frames
    return np.where(t < systole, 0.5 * (1 - np.cos(np.pi * t / systole)),
                    0.5 * (1 + np.cos(np.pi * (t - systole) / (1 - systole))))


def read_map(path: Path) -> sitk.Image:
    """MM-WHS values (any label table) around the heart, on an axis-aligned 1 mm grid."""
    return heart_grid(read_mmwhs(path, unknown_values="error"))


def run_cycle(labels_img: sitk.Image, motion_args: dict, frames: int, work: Path, registration: dict,
              segment: str | None = None, weights: Path | None = None, seed: int = 0, name: str = "",
              elastix: bool = False, only_frames: list[int] | None = None, wall: str = "thinning",
              render: dict | None = None, temporal_fusion: float | None = None,
              class_prior: dict | None = None, boundary_prior: dict | None = None) -> dict:
    """Register and propagate one known cycle; per-frame lines and a summary dict. `wall`:
    "thinning" (the wall contracts radially with the cavity) or "thickening" (it keeps its area).
    `render`: `LabelRenderParams` of the rendered scans other than the renderer's defaults (e.g. `margin_mm`).
    `temporal_fusion` (with `segment`): each frame's probabilities are kept in `work`, and with a
    weight > 0 blended with its two neighbours' in the cycle by it each (`infer.fuse_over_time`)
    before the argmax; that arm's labels and reference mesh are kept apart from the unfused ones.
    `class_prior`, `boundary_prior` (with `segment`): those `segmentation` settings instead of the defaults."""
    segmenter = Segmenter(segment, weights, seed, labels_img, render, class_prior, boundary_prior) \
        if segment else None
    true_reference = cleanup_label_map(labels_img)
    apex, base = lv_axis(true_reference)
    length = float(np.linalg.norm(base - apex))
    known = {k: v for k, v in motion_args.items() if k not in ("lv_ef", "fade_length")}
    fade_mm = motion_args.get("fade_length", FADE_LENGTH) * length
    lv = index_points(true_reference, np.argwhere(sitk.GetArrayViewFromImage(true_reference) == lab.LV)[::7])

    cavity = cavity_profile(true_reference, LVMotion(apex, base, 0.0, 0.0, 1.0, 1.0)) if wall == "thickening" else None

    def lv_motion(**change) -> LVMotion:
        return LVMotion(apex, base, radius_mm=0.6 * length, fade_mm=fade_mm, cavity=cavity,
                        **{**known, **change})

    summary = {"cycle": name, "contrast": segment or "truth", "frames": frames, "completed": 0,
               "base_descent_mm": motion_args.get("shortening", 0) * length, "wall": wall}
    if "lv_ef" in motion_args:   # the radial contraction that gives the LV blood pool this EF
        known["contraction"] = calibrated_contraction(lv, lv_motion, motion_args["lv_ef"])
        summary["contraction"] = known["contraction"]
        print(f"{name}: contraction {known['contraction']:.3f} for an LV EF of {motion_args['lv_ef']:.3f}",
              flush=True)
    motion = lv_motion()
    summary["true_lv_ef_pct"] = 100.0 * ejection_fraction(motion, lv)
    dice = []
    keep_cache_only_for(work, {"motion": motion_args, "frames": frames, "segment": segment, "seed": seed,
                               "weights": str(weights) if segment else None, "motion_model": MOTION_MODEL,
                               **({"wall": wall} if wall != "thinning" else {}),   # earlier caches stay valid
                               **{key: list(v) if isinstance(v, tuple) else v for key, v in (render or {}).items()},
                               **({"class_prior": segmenter.infer.class_prior} if segmenter else {}),
                               # absent when off: caches made before it existed stay valid
                               **({"boundary_prior": segmenter.infer.boundary_prior}
                                  if segmenter and segmenter.infer.boundary_prior else {})})
    params = RegistrationParams.from_config(registration)
    if params.source != "segmentation" and segmenter is None:
        raise SystemExit(f"registration source '{params.source}' needs --segment (the rendered scans)")

    def frame_scan(k: int, scale: float) -> sitk.Image:
        """The rendered scan of frame k (kept in `work` too), for image registration."""
        cached = work / f"scan_{k:02d}.nii.gz"
        if not cached.exists():
            sitk.WriteImage(segmenter.render(warp_labels(labels_img, motion, scale) if k else labels_img, k)[0],
                            str(cached), True)
        return sitk.ReadImage(str(cached))

    scales = cycle_scales(frames)

    def segmented(k: int) -> tuple[sitk.Image, sitk.Image, dict]:
        """The networks' labels of frame k's scan (their probabilities kept in `work` for fusion)."""
        from heartmodel.segmentation.infer import save_probabilities

        kept = {} if temporal_fusion is not None else None
        out = segmenter(warp_labels(labels_img, motion, scales[k]) if k else labels_img, k, keep=kept)
        if kept is not None:
            save_probabilities(work / f"probabilities_{k:02d}.npz", kept["probabilities"], kept["grid"],
                               kept["fine_spacing"])
        return out

    def fused(k: int) -> tuple[sitk.Image, sitk.Image, dict]:
        """Frame k's labels from its probabilities blended with its neighbours' in the cycle."""
        from heartmodel.segmentation.infer import fused_labels, load_probabilities

        loaded, n_timed = [], len(segmenter.seconds)
        for j in (k, (k - 1) % frames, (k + 1) % frames):
            path = work / f"probabilities_{j:02d}.npz"
            if not path.exists():
                segmented(j)
            loaded.append(load_probabilities(path))
        del segmenter.seconds[n_timed:]   # the fused arm's figure is the fusion's own time
        scan, truth_on_grid = segmenter.render(warp_labels(labels_img, motion, scales[k]) if k else labels_img, k)
        t = time.perf_counter()
        predicted = fused_labels(loaded, scan, temporal_fusion)
        segmenter.seconds.append(time.perf_counter() - t)
        return predicted, scan, label_dice(predicted, truth_on_grid)

    arm = f"_fused{temporal_fusion:g}" if temporal_fusion else ""

    def frame_labels(k: int, scale: float) -> sitk.Image:
        """The cleaned label map registration sees: truth, or the networks' on the rendered scan
        (kept in `work`, so that another registration setting reuses the same segmentations)."""
        if segmenter is None:
            cached = work / f"truth_{k:02d}.nii.gz"
            if not cached.exists():
                sitk.WriteImage(cleanup_label_map(warp_labels(true_reference, motion, scale)), str(cached), True)
            return sitk.ReadImage(str(cached))
        cached, record = work / f"cleaned{arm}_{k:02d}.nii.gz", work / f"segmentation{arm}_{k:02d}.json"
        if cached.exists() and record.exists():
            dice.append(json.loads(record.read_text()))
            segmenter.seconds.append(dice[-1].pop("seconds"))
            return sitk.ReadImage(str(cached))
        predicted, scan, d = fused(k) if arm else segmented(k)
        dice.append(d)
        cleaned = cleanup_label_map(predicted, image=scan)  # may fail: nothing is cached then
        sitk.WriteImage(cleaned, str(cached), True)
        record.write_text(json.dumps({**d, "seconds": segmenter.seconds[-1]}))
        return cleaned

    try:
        reference = frame_labels(0, 0.0)
        t = time.perf_counter()
        write_mesh_complete(build_model(reference).tets, work / f"mesh-complete{arm}")
        model = load_mesh_complete(work / f"mesh-complete{arm}")
    except Exception as exc:  # no model at all: the cycle fails at its reference frame
        summary["failure"] = f"reference model: {exc}"
        print(f"{name}: NO MODEL: {exc}", flush=True)
        return summary
    summary["model_volume_error_pct"] = model_volume_error(model, labels_img)
    print(f"{name}: reference model {model.n_points} nodes in {time.perf_counter() - t:.1f} s; LV long axis "
          f"{length:.1f} mm; volume {summary['model_volume_error_pct']:+.1f} % from the truth behind its caps",
          flush=True)
    tracks = [Track("", model, base - apex)] + ([Track("elastix", model, base - apex)] if elastix else [])
    summary["completed"] = 1
    if elastix or params.method == "elastix":
        # ITK's elastix module loads once per process (register_frames: once per case), not per frame
        from heartmodel.motion.elastix import itk_module
        t = time.perf_counter()
        itk_module().ElastixRegistrationMethod
        summary["elastix_load_s"] = time.perf_counter() - t
    # as register_frames: a warm start registers each frame after its neighbour nearer frame 0
    order = warm_start_order(list(range(frames)), 0)[1:] if params.elastix_warm_start else \
        [(k, None) for k in range(1, frames)]
    fields = {}
    for k, neighbour in order:
        scale = scales[k]
        if only_frames and k not in only_frames:
            continue
        truth, _ = project_caps(model, motion.forward(model.points, scale))
        try:
            frame = frame_labels(k, scale)
            scans = (frame_scan(0, 0.0), frame_scan(k, scale)) if params.source != "segmentation" else None
        except Exception as exc:  # e.g. cleanup refuses the networks' labels: no frame for anyone
            for track in tracks:
                track.failures.append(f"frame {k}: {exc}")
            print(f"{name} frame {k} (s {scale:.2f}): NO LABELS: {exc}", flush=True)
            continue
        for track in tracks:
            try:
                t = time.perf_counter()
                if track.label == "elastix":    # the authors' recipe (heartmodel.motion.elastix), on the labels
                    result = register_frame(reference, frame, ELASTIX, crop_points=model.points)
                else:
                    result = register_to_reference(reference, frame, params, crop_points=model.points,
                                                   scans=scans, initial=fields.get(neighbour))
                    fields[k] = result.field
                field = result.field
                seconds = time.perf_counter() - t
                moved = propagate_mesh(model, field, PropagationParams(), what=f"frame {k}")
            except Exception as exc:  # a fold the repair refuses (or a frame without a model): go on
                named = str(exc).startswith(f"frame {k}:")    # propagate_mesh names the frame itself
                track.failures.append(str(exc) if named else f"frame {k}: {exc}")
                print(f"{name}{track.tag} frame {k} (s {scale:.2f}): NOT PROPAGATED: {exc}", flush=True)
                continue
            print(f"{name}{track.tag} frame {k} (s {scale:.2f}): "
                  + track.add(moved, truth, seconds, result.info.get("label_dice_after", {})), flush=True)
    for track in tracks:
        summary.update(track.summary())
        summary[f"{track.prefix}within_criteria"] = within_criteria(summary, track.prefix)
    summary["segmentation_s"] = float(np.mean(segmenter.seconds)) if segmenter else float("nan")
    for s in ("LV", "LA", "Ao"):
        summary[f"dice_{s}"] = float(np.mean([d[s] for d in dice])) if dice else float("nan")
        summary[f"dice_{s}_min"] = float(np.min([d[s] for d in dice])) if dice else float("nan")
    return summary


ELASTIX = RegistrationParams(method="elastix", elastix_prealign_resolutions=4,   # the recipe, whatever the defaults
                             elastix_prealign_coarsening=1, elastix_prealign_stages=list(RECIPE_PREALIGN_STAGES),
                             elastix_fallback_stages=[], elastix_sample_band_mm=0.0, threads=1)


class Track:
    """One registration method's figures over a cycle, frame by frame."""

    def __init__(self, label: str, model, axis: np.ndarray):
        self.label, self.model, self.axis = label, model, axis / np.linalg.norm(axis)
        self.tag = f" [{label}]" if label else ""
        v0 = model.volumes(model.points).sum()
        self.est, self.true = [v0], [v0]
        self.seconds, self.ratios, self.corrections, self.collapsed, self.kept = [], [], [], [], []
        self.volume_errors, self.normal_errors, self.failures, self.label_dice = [], [], [], []

    def add(self, moved, truth: np.ndarray, seconds: float, label_dice: dict) -> str:
        model = self.model
        v_true, v_est = model.volumes(truth).sum(), model.volumes(moved.points).sum()
        normal, _ = wall_error_split(model, moved.points - truth)
        from_caps = volume_from_caps(model, moved.points, truth)
        mitral = model.faces["mitral"]
        rim = np.intersect1d(mitral, model.faces["wall"])
        along, size = cap_errors(mitral, moved.points, truth, self.axis)
        rim_along = float((moved.points[rim] - truth[rim]).mean(0) @ self.axis)
        self.est.append(v_est)
        self.true.append(v_true)
        self.seconds.append(seconds)
        self.ratios.append(moved.info["min_volume_ratio"])
        self.corrections.append(moved.info.get("boundary_correction_mm", 0.0))
        self.collapsed.append(moved.info.get("collapsed_tets_initial", 0))
        self.kept.append(moved.info.get("nodes_kept_inside_caps", 0))
        self.volume_errors.append(100 * (v_est - v_true) / v_true)
        self.normal_errors.append(normal.mean())
        self.label_dice.append(min(label_dice.values(), default=float("nan")))
        agreement = ", ".join(f"{s} {d:.3f}" for s, d in label_dice.items())
        return (f"registration {seconds:4.1f} s; volume {self.volume_errors[-1]:+5.2f} % (mitral cap's nodes "
                f"{from_caps['mitral']:+5.2f}, aortic {from_caps['aortic']:+5.2f}); wall normal error mean "
                f"{normal.mean():.2f} max {normal.max():.2f} mm; mitral cap {along:+.2f} mm along the long axis "
                f"(centroid; its rim {rim_along:+.2f}), {size:+.2f} mm wider (mean radial); "
                f"tets collapsed before repair {self.collapsed[-1]}; "
                f"min tet volume ratio {self.ratios[-1]:.3f}; boundary correction "
                f"{self.corrections[-1]:.2f} mm; nodes kept inside the caps {self.kept[-1]}; labels agree after "
                f"registration (Dice) {agreement}")

    @property
    def prefix(self) -> str:
        return f"{self.label}_" if self.label else ""

    def summary(self) -> dict:
        p = self.prefix
        v0 = self.est[0]
        return {
            f"{p}completed": len(self.est), f"{p}min_tet_ratio": min(self.ratios, default=float("nan")),
            f"{p}collapsed_before_repair": int(max(self.collapsed, default=0)),
            f"{p}frames_kept_inside_caps": int(np.count_nonzero(self.kept)),
            f"{p}max_boundary_correction_mm": max(self.corrections, default=0.0),
            f"{p}max_abs_volume_error_pct": max(np.abs(self.volume_errors), default=float("nan")),
            f"{p}ef_pct": 100 * (1 - min(self.est) / v0), "true_ef_pct": 100 * (1 - min(self.true) / v0),
            f"{p}ef_error_pts": 100 * (min(self.true) - min(self.est)) / v0,
            f"{p}wall_normal_error_mm": float(np.mean(self.normal_errors)) if self.normal_errors else float("nan"),
            f"{p}registration_s": float(np.mean(self.seconds)) if self.seconds else float("nan"),
            f"{p}lowest_label_dice": min(self.label_dice, default=float("nan")),
            f"{p}failure": "; ".join(self.failures)}


# the motion issue's (#14) criteria for one cycle
MAX_VOLUME_ERROR_PCT, MAX_EF_ERROR_PTS, MAX_BOUNDARY_CORRECTION_MM = 3.0, 2.0, 0.5


def within_criteria(row: dict, prefix: str = "") -> bool:
    """Every frame propagated without a collapsed tet or a boundary correction above the limit,
    every frame's volume error and the EF error within theirs."""
    return bool(row[f"{prefix}completed"] == row["frames"] and row[f"{prefix}collapsed_before_repair"] == 0
                and row[f"{prefix}max_boundary_correction_mm"] <= MAX_BOUNDARY_CORRECTION_MM
                and row[f"{prefix}max_abs_volume_error_pct"] <= MAX_VOLUME_ERROR_PCT
                and abs(row[f"{prefix}ef_error_pts"]) <= MAX_EF_ERROR_PTS)


def cap_errors(nodes: np.ndarray, moved: np.ndarray, truth: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """A cap's estimated position against the truth: its centroid's error along the LV's long axis
    (apex -> base, mm) and its mean radial error from the centroid within the cap (mm, > 0: wider)."""
    est, true = moved[nodes], truth[nodes]
    c_est, c_true = est.mean(0), true.mean(0)
    r_est, r_true = est - c_est, true - c_true
    r_true_in_plane = r_true - np.outer(r_true @ axis, axis)
    unit = r_true_in_plane / np.maximum(np.linalg.norm(r_true_in_plane, axis=1, keepdims=True), 1e-9)
    return float((c_est - c_true) @ axis), float(np.mean(np.einsum("ij,ij->i", r_est - r_true, unit)))


def volume_from_caps(model, moved: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The parts of the volume error (% of the true volume) due to each cap's nodes alone: the
    volume with that cap estimated and everything else true, minus the true volume."""
    v_true = model.volumes(truth).sum()
    parts = {}
    for name in ("mitral", "aortic"):
        mixed = truth.copy()
        mixed[model.faces[name]] = moved[model.faces[name]]
        parts[name] = 100.0 * (model.volumes(mixed).sum() - v_true) / v_true
    return parts


def ejection_fraction(motion: "LVMotion", lv_points: np.ndarray, step_mm: float = 0.5) -> float:
    """The LV blood pool's EF under the known end-systolic map (scale 1): 1 - the mean Jacobian
    determinant of the map over the pool's voxel centres (central differences)."""
    jacobian = np.empty((len(lv_points), 3, 3))
    for axis in range(3):
        step = np.eye(3)[axis] * step_mm
        jacobian[:, :, axis] = (motion.forward(lv_points + step) - motion.forward(lv_points - step)) / (2 * step_mm)
    return 1.0 - float(np.linalg.det(jacobian).mean())


def calibrated_contraction(lv_points: np.ndarray, lv_motion, lv_ef: float, most: float = 0.55) -> float:
    """The radial contraction at which the LV blood pool reaches this EF at end systole. No closed
    form holds: the hypokinetic sector and the fading of the motion away from the LV change it.
    Bisection (the EF grows with the contraction), at most `most` (at 0.63 the inverse map that
    makes the frames did not converge)."""
    def ef(contraction: float) -> float:
        return ejection_fraction(lv_motion(contraction=contraction), lv_points)

    low, high = 0.0, most
    if ef(high) <= lv_ef:
        return high
    for _ in range(20):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if ef(middle) < lv_ef else (low, middle)
    return 0.5 * (low + high)


def model_volume_error(model, truth: sitk.Image) -> float:
    """Reference model volume vs the true label map's LV + stubs behind the model's cap planes (%)."""
    from heartmodel.qc.evaluation import truth_model_region
    from heartmodel.qc.meshstats import fit_plane

    centroid = model.points.mean(axis=0)
    planes = {}
    for name in ("mitral", "aortic"):
        centre, normal, _ = fit_plane(model.points[model.faces[name]])
        planes[name] = (centre, normal if (centre - centroid) @ normal > 0 else -normal)
    true_ml = truth_model_region(truth, planes)
    return 100.0 * (model.volumes(model.points).sum() / 1000.0 - true_ml) / true_ml


EF_RANGE = (0.2, 0.7)   # the randomised families' LV ejection fractions (#14)


def random_cycle(rng: np.random.Generator, length_mm: float = 80.0, ef_range: tuple = EF_RANGE) -> dict:
    """Motion of one randomised cycle: the LV blood pool's EF drawn in `ef_range` (`lv_ef`: run_cycle
    solves for the radial contraction), base descent <= 15 mm, twist <= 15 deg, asymmetric and
    (half of the cycles) regionally hypokinetic contraction. The model's EF (`true_ef_pct`) is
    lower: its LA and aortic stubs contract less, and stretch as the base descends."""
    hypo = rng.random() < 0.5
    shortening = float(min(rng.uniform(0.04, 0.2), 15.0 / length_mm))
    return {"shortening": shortening, "lv_ef": float(rng.uniform(*ef_range)),
            "twist_deg": float(rng.uniform(-15, 15)), "asymmetry": float(rng.uniform(-0.5, 0.5)),
            "hypokinesis": float(rng.uniform(0.4, 0.9) if hypo else 0.0),
            "sector_deg": float(rng.uniform(0, 360)), "sector_width_deg": float(rng.uniform(50, 120))}


SUMMARY_COLUMNS = ["cycle", "contrast", "frames", "completed", "true_lv_ef_pct", "model_volume_error_pct",
                   "min_tet_ratio", "collapsed_before_repair", "frames_kept_inside_caps", "max_boundary_correction_mm",
                   "max_abs_volume_error_pct", "ef_pct", "true_ef_pct", "ef_error_pts", "wall_normal_error_mm",
                   "within_criteria", "registration_s", "lowest_label_dice", "segmentation_s", "dice_LV", "dice_LA",
                   "dice_Ao", "dice_LV_min", "dice_LA_min", "dice_Ao_min"]


ELASTIX_COLUMNS = ["completed", "min_tet_ratio", "collapsed_before_repair", "frames_kept_inside_caps",
                   "max_boundary_correction_mm", "max_abs_volume_error_pct", "ef_pct", "ef_error_pts",
                   "wall_normal_error_mm", "within_criteria", "registration_s", "lowest_label_dice"]


def print_summaries(rows: list[dict]) -> None:
    columns = SUMMARY_COLUMNS + [f"elastix_{c}" for c in ELASTIX_COLUMNS if any(f"elastix_{c}" in r for r in rows)]
    print("| " + " | ".join(columns) + " |")
    print("|" + " --- |" * len(columns))
    for r in rows:
        cells = [f"{r.get(c, float('nan')):.3g}" if isinstance(r.get(c), float) else str(r.get(c, ""))
                 for c in columns]
        print("| " + " | ".join(cells) + " |")
    done = sum(r["completed"] == r["frames"] for r in rows)
    print(f"{done}/{len(rows)} cycles with every frame propagated")
    for prefix, label in (("", "this project"), ("elastix_", "elastix, the authors' recipe")):
        if any(f"{prefix}within_criteria" in r for r in rows):   # a cycle without a model is not
            print(f"{sum(r.get(f'{prefix}within_criteria', False) for r in rows)}/{len(rows)} cycles within "
                  f"#14's criteria ({label})")
    for r in rows:
        for key in ("failure", "elastix_failure"):
            if r.get(key):
                print(f"{r['cycle']} ({key}): {r[key][:300]}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("label_map", type=Path, nargs="+", help="label map(s); --cycles draws among them")
    ap.add_argument("--frames", type=int, default=6, help="frames over the cycle (frame 0 = the label map)")
    ap.add_argument("--shortening", type=float, default=0.12, help="long-axis shortening at end systole")
    ap.add_argument("--contraction", type=float, default=0.18, help="radial contraction at end systole")
    ap.add_argument("--twist", type=float, default=0.0, help="twist of the base against the apex (deg)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--segment", choices=["CT", "MR"], help="register the networks' labels of rendered scans")
    ap.add_argument("--weights", type=Path, default=Path(__file__).resolve().parents[1] / "resources" / "models")
    ap.add_argument("--seed", type=int, default=0, help="with --segment: the cycle's grid, contrast and noise")
    ap.add_argument("--registration", action="append", default=[], metavar="KEY=JSON",
                    help="change a `registration` setting, e.g. method='\"diffeomorphic_demons\"'")
    ap.add_argument("--cycles", type=int, default=0,
                    help="randomised family: this many cycles (maps in turn, half deformed to new anatomies, "
                         "random motion, CT/MR alternating with --segment, seeds from --seed)")
    ap.add_argument("--first", type=int, default=0,
                    help="index of the first cycle of the family (split a family over processes or jobs)")
    ap.add_argument("--json", type=Path, help="write the cycle summaries here")
    ap.add_argument("--only-frames", type=int, nargs="+", help="register only these frames (e.g. end systole)")
    ap.add_argument("--wall", choices=["thinning", "thickening"], default="thinning",
                    help="thinning: the wall contracts radially with the cavity (the families run so far); "
                         "thickening: each cross-section of the wall keeps its area, as myocardium does")
    ap.add_argument("--margin-mm", type=float, nargs=2, metavar=("LO", "HI"),
                    help="with --segment: the rendered scans reach this far beyond the heart (mm, drawn per "
                         "axis; default: the renderer's 20-45), e.g. 80 120 for a wide MR field")
    ap.add_argument("--inplane-mm", type=float, nargs=2, metavar=("LO", "HI"),
                    help="with --segment: the rendered scans' in-plane voxel size (default: the renderer's 0.6-1.0)")
    ap.add_argument("--slice-mm", type=float, nargs=2, metavar=("LO", "HI"),
                    help="with --segment: slice spacing and thickness (default: the renderer's 0.8-2.0, sampled at "
                         "the slice centre); given, each slice averages across itself (e.g. 6 10 for cine MR)")
    ap.add_argument("--contrasts", default="CT,MR",
                    help="with --segment and --cycles: the cycles' contrasts in turn (default CT,MR alternating)")
    ap.add_argument("--ef-range", type=float, nargs=2, default=EF_RANGE, metavar=("LO", "HI"),
                    help="with --cycles: the LV blood pool's EF drawn in this range (the same draws otherwise, "
                         "so a seed gives the same anatomies, grids and other motion)")
    ap.add_argument("--fade-length", type=float, default=None, metavar="F",
                    help="the known motion fades (Gaussian s.d.) over F x the LV's length beyond 0.6 of it from "
                         f"the LV's centre (default {FADE_LENGTH}): smaller, the LA and aortic stubs stretch more "
                         "as the base descends; larger, they move more with it")
    ap.add_argument("--elastix", action="store_true",
                    help="also move the mesh with itk-elastix and the authors' recipe, side by side "
                         "(pip install itk-elastix)")
    ap.add_argument("--temporal-fusion", type=float, default=None, metavar="W",
                    help="with --segment: keep each frame's probabilities in --out and, W > 0, blend them with its "
                         "two neighbours' in the cycle, W each, before the argmax (segmentation.temporal_fusion); "
                         "own labels and reference mesh, same scans and probabilities as W 0 in the same --out")
    ap.add_argument("--class-prior", default="config",
                    help="with --segment: the default segmentation.class_prior ('config'), 'none' (every class's "
                         "weight 1) or a JSON file {modality: {structure: weight}}")
    ap.add_argument("--boundary-prior", default="config",
                    help="with --segment: the default segmentation.boundary_prior ('config'), 'none' or a JSON file "
                         "{modality: {'A/B': weight}}")
    args = ap.parse_args()
    class_prior, boundary_prior = (None if v == "config" else {} if v == "none" else json.loads(Path(v).read_text())
                                   for v in (args.class_prior, args.boundary_prior))
    if args.temporal_fusion is not None and not args.segment:
        raise SystemExit("--temporal-fusion needs --segment (the networks' probabilities)")
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_motion_labels_"))
    work.mkdir(parents=True, exist_ok=True)
    # one thread: #14's speed target (registration.threads fixes it, whatever the process's default)
    registration = {"threads": 1, **{k: json.loads(v) for k, _, v in (item.partition("=") for item in args.registration)}}
    maps = [read_map(path) for path in args.label_map]
    rows = []
    fade = {} if args.fade_length is None else {"fade_length": args.fade_length}   # absent: old caches stay valid
    from heartmodel.phantom.from_labels import grid_overrides

    render = grid_overrides(args.margin_mm, args.inplane_mm, args.slice_mm)
    contrasts = args.contrasts.split(",")
    if not args.cycles:
        labels_img = maps[0]
        motion = {"shortening": args.shortening, "contraction": args.contraction, "twist_deg": args.twist, **fade}
        rows.append(run_cycle(labels_img, motion, args.frames, work, registration, args.segment, args.weights,
                              args.seed, args.label_map[0].name, args.elastix, args.only_frames, args.wall,
                              render, args.temporal_fusion, class_prior, boundary_prior))
    for i in range(args.first, args.first + args.cycles):
        rng = np.random.default_rng([args.seed, 4711, i])
        path, labels_img = args.label_map[i % len(maps)], maps[i % len(maps)]
        name = f"c{i:02d}_{path.name.split('_label')[0]}"
        if rng.random() < 0.5:  # another anatomy: the map deformed (segmentation.shape_augment)
            labels_img = deformed_map(labels_img, rng)
            name += "_deformed"
        contrast = contrasts[i % len(contrasts)] if args.segment else None
        motion = {**random_cycle(rng, ef_range=tuple(args.ef_range)), **fade}
        print(f"{name}: motion {json.dumps({k: round(v, 3) for k, v in motion.items()})}", flush=True)
        (work / name).mkdir(exist_ok=True)
        rows.append(run_cycle(labels_img, motion, args.frames, work / name, registration, contrast, args.weights,
                              args.seed * 1000 + i, name, args.elastix, args.only_frames, args.wall,
                              render, args.temporal_fusion, class_prior, boundary_prior))
        rows[-1]["motion"] = motion
        write_rows(rows, args.json)   # after every cycle: a stopped family keeps the cycles it finished
    print_summaries(rows)
    write_rows(rows, args.json)


def write_rows(rows: list[dict], path: Path | None) -> None:
    if path:
        write_json(path, rows)   # atomic: a reader never sees half a file


def deformed_map(labels_img: sitk.Image, rng: np.random.Generator) -> sitk.Image:
    from heartmodel.segmentation.shape_augment import ShapeAugmentParams, augment_mmwhs

    return heart_grid(augment_mmwhs(labels_img, rng, ShapeAugmentParams(fov_cut_probability=0.0)))


if __name__ == "__main__":
    main()
