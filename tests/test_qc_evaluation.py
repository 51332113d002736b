"""Evaluation against truth: numbers match analytic answers and an independent numpy/scipy recomputation."""

from dataclasses import replace

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage

from heartmodel.imageio import write_image
from heartmodel.labels import AO, LA, LV, LV_MYO
from heartmodel.qc import evaluation, synthetic
from heartmodel.qc.evaluation import label_metrics, structure_metrics, truth_model_region

SPACING = (0.7, 1.1, 2.0)   # x, y, z (mm): anisotropic on purpose


def oblique_grid(shape_zyx, spacing=SPACING) -> sitk.Image:
    grid = sitk.Image([int(s) for s in shape_zyx[::-1]], sitk.sitkUInt8)
    grid.SetSpacing(spacing)
    grid.SetOrigin((-31.0, 12.5, 80.0))
    grid.SetDirection(synthetic.rotation((1, 2, 3), 27.0).ravel().tolist())
    return grid


def contour(mask):
    """Voxels of the mask with a voxel outside it among their 26 neighbours; the edge of the
    field of view is no surface (border_value=1)."""
    return mask & ~ndimage.binary_erosion(mask, ndimage.generate_binary_structure(3, 3), border_value=1)


def reference_metrics(a, b, spacing_xyz):
    """Dice, Jaccard, ASSD, Hausdorff with numpy/scipy only (distances between contour voxel centres)."""
    sampling = np.asarray(spacing_xyz)[::-1]
    d_ab = ndimage.distance_transform_edt(~contour(b), sampling=sampling)[contour(a)]
    d_ba = ndimage.distance_transform_edt(~contour(a), sampling=sampling)[contour(b)]
    inter = np.logical_and(a, b).sum()
    return {"dice": 2 * inter / (a.sum() + b.sum()), "jaccard": inter / np.logical_or(a, b).sum(),
            "assd_mm": np.concatenate([d_ab, d_ba]).mean(), "hausdorff_mm": max(d_ab.max(), d_ba.max())}


def test_offset_cubes_have_the_analytic_dice_and_hausdorff():
    shape = (30, 40, 50)
    a, b = np.zeros(shape, bool), np.zeros(shape, bool)
    side, shift = 20, 4                     # voxels along x (spacing 0.7 mm)
    a[5:25, 8:28, 10:10 + side] = True
    b[5:25, 8:28, 10 + shift:10 + shift + side] = True
    row = structure_metrics(a, b, oblique_grid(shape))
    assert row["dice"] == pytest.approx((side - shift) / side)
    assert row["jaccard"] == pytest.approx((side - shift) / (side + shift))
    assert row["hausdorff_mm"] == pytest.approx(shift * SPACING[0], abs=1e-4)
    expected = reference_metrics(a, b, SPACING)
    assert row["assd_mm"] == pytest.approx(expected["assd_mm"], rel=1e-5)
    assert 0 < row["assd_mm"] < row["hausdorff_mm"]


def test_offset_spheres_match_the_analytic_overlap():
    """Two balls of radius R, centres d apart: Dice = lens volume / ball volume."""
    spacing = (0.4, 0.5, 0.6)
    shape = (60, 72, 90)
    grid = oblique_grid(shape, spacing)
    k, j, i = np.indices(shape)
    xyz = np.stack([i * spacing[0], j * spacing[1], k * spacing[2]], axis=-1)
    centre, radius, d = np.array([18.0, 18.0, 18.0]), 9.0, 4.0
    a = np.linalg.norm(xyz - centre, axis=-1) <= radius
    b = np.linalg.norm(xyz - centre - (d, 0, 0), axis=-1) <= radius
    lens = np.pi * (4 * radius + d) * (2 * radius - d) ** 2 / 12
    row = structure_metrics(a, b, grid)
    assert row["dice"] == pytest.approx(lens / (4 / 3 * np.pi * radius ** 3), abs=0.01)
    assert row["hausdorff_mm"] == pytest.approx(d, abs=0.6)          # within a voxel of the exact d
    assert row["assd_mm"] == pytest.approx(reference_metrics(a, b, spacing)["assd_mm"], rel=1e-5)


@pytest.mark.parametrize("grown_mm", [0.0, 2.0, -2.0])
def test_boundary_offset_says_how_far_and_which_way_the_wall_sits(grown_mm):
    """A ball grown by g mm all round: its surface lies g mm outside the truth's. A ball shifted by
    d lies as far in as out, and ASSD says 'off' as for the grown one; the offset is the mean of
    |c + R n| - R over the sphere, d^2 / 3R (0.33 mm here)."""
    spacing = (0.4, 0.5, 0.6)
    shape = (60, 72, 90)
    k, j, i = np.indices(shape)
    xyz = np.stack([i * spacing[0], j * spacing[1], k * spacing[2]], axis=-1)
    centre, radius = np.array([18.0, 18.0, 18.0]), 9.0
    truth = np.linalg.norm(xyz - centre, axis=-1) <= radius
    seg = np.linalg.norm(xyz - centre, axis=-1) <= radius + grown_mm
    shifted = np.linalg.norm(xyz - centre - (3.0, 0, 0), axis=-1) <= radius
    grid = oblique_grid(shape, spacing)
    assert structure_metrics(seg, truth, grid)["boundary_offset_mm"] == pytest.approx(grown_mm, abs=0.3)
    shifted_row = structure_metrics(shifted, truth, grid)
    assert shifted_row["boundary_offset_mm"] == pytest.approx(3.0 ** 2 / (3 * radius), abs=0.1)
    assert shifted_row["assd_mm"] > 1.0


def test_labels_on_another_grid_are_resampled_and_missing_labels_reported():
    seg = synthetic.heart_labels(synthetic.frame_grid())
    finer = synthetic.frame_grid(size=(80, 72, 52), spacing=(0.5, 0.625, 0.9))
    truth = synthetic.heart_labels(finer)          # the same shapes, sampled twice as finely
    truth = sitk.ChangeLabel(truth, {AO: 0})       # truth without aorta
    rows = {r["label"]: r for r in label_metrics(seg, truth)}
    assert set(rows) == {LV_MYO, LA, LV, AO}
    assert rows[LV]["dice"] > 0.9 and rows[LV]["hausdorff_mm"] <= 2.5   # physical space, not index space
    assert rows[AO]["dice"] == 0.0 and np.isnan(rows[AO]["assd_mm"])


def test_truth_model_region_keeps_the_stub_behind_the_cap_plane():
    grid = synthetic.frame_grid()
    points = synthetic.physical_points(grid) - synthetic.grid_centre(grid)
    labels = np.zeros(points.shape[:3], np.uint16)
    labels[np.all(np.abs(points) <= (8, 8, 6), axis=-1)] = LV
    la = np.all(np.abs(points - (0, 0, 12)) <= (5, 5, 6), axis=-1)      # on top of the LV, z 6..18
    labels[la] = LA
    stray = np.linalg.norm(points - (-14, 0, -10), axis=-1) <= 3        # LA label not touching the LV
    labels[stray] = LA
    image = sitk.GetImageFromArray(labels)
    image.CopyInformation(grid)
    centre = synthetic.grid_centre(grid) + (0, 0, 12.0)
    volume = truth_model_region(image, {"mitral": (centre, np.array([0.0, 0.0, 1.0]))})
    kept = (labels == LV) | (la & (points[..., 2] <= 12.0))
    voxel_ml = np.prod(grid.GetSpacing()) / 1000
    assert volume == pytest.approx(kept.sum() * voxel_ml)
    assert kept.sum() < ((labels == LV) | la).sum()


def test_truth_model_region_leaves_out_a_vessel_part_reached_only_through_another_structure():
    # An aorta whose arch folds back: the descending part lies on the LV's side of the aortic
    # plane and touches the LA, but the model (cut at the plane) holds only the ascending stub.
    grid = synthetic.frame_grid()
    points = synthetic.physical_points(grid) - synthetic.grid_centre(grid)
    labels = np.zeros(points.shape[:3], np.uint16)
    labels[np.all(np.abs(points) <= (8, 8, 6), axis=-1)] = LV
    la = np.all(np.abs(points - (-4, 0, 10)) <= (4, 5, 4), axis=-1)        # z 6..14, x -8..0
    ascending = np.all(np.abs(points - (5, 0, 12)) <= (3, 3, 6), axis=-1)  # z 6..18, x 2..8
    descending = np.all(np.abs(points - (-12, 0, 10)) <= (3, 3, 4), axis=-1)  # x -15..-9: touches LA only
    labels[la], labels[ascending], labels[descending] = LA, AO, AO
    image = sitk.GetImageFromArray(labels)
    image.CopyInformation(grid)
    centre = synthetic.grid_centre(grid) + (5, 0, 14.0)
    volume = truth_model_region(image, {"aortic": (centre, np.array([0.0, 0.0, 1.0]))})
    kept = (labels == LV) | la | (ascending & (points[..., 2] <= 14.0))
    assert volume == pytest.approx(kept.sum() * np.prod(grid.GetSpacing()) / 1000)


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    """A small two-frame phantom with a segmentation that is off by known amounts."""
    generate = pytest.importorskip("heartmodel.phantom.generate")
    from heartmodel.phantom.params import PhantomParams

    root = tmp_path_factory.mktemp("phantom")
    params = replace(PhantomParams(), n_frames=2, size=(72, 72, 44), spacing_mm=(2.0, 2.0, 3.0))
    case = generate.generate_phantom(params, seed=3)
    generate.write_phantom_case(case, root / "cohort" / "ph", root / "truth" / "ph")
    segmentations = []
    for k, truth in enumerate(case.labels):
        array = sitk.GetArrayFromImage(truth)
        if k == 0:   # the whole map one voxel off along i
            array = np.roll(array, 1, axis=2)
        else:        # LV grown by a voxel into the myocardium
            grown = ndimage.binary_dilation(array == LV) & (array == LV_MYO)
            array = np.where(grown, LV, array)
        image = sitk.GetImageFromArray(array.astype(np.uint16))
        image.CopyInformation(truth)
        write_image(image, root / "results" / "ph" / "segmentation" / f"frame{k:02d}.nii.gz")
        segmentations.append(array)
    return root, case, segmentations


def test_phantom_evaluation_matches_an_independent_recomputation(phantom):
    root, case, segmentations = phantom
    result = evaluation.evaluate_case(root / "results", "ph", root / "truth" / "ph", logs_dir=root / "logs")
    assert result is not None and {r["frame"] for r in result.overlap} == {"00", "01"}
    spacing = case.labels[0].GetSpacing()
    checked = 0
    for row in result.overlap:
        truth = sitk.GetArrayFromImage(case.labels[int(row["frame"])])
        seg = segmentations[int(row["frame"])]
        expected = reference_metrics(seg == row["label"], truth == row["label"], spacing)
        for key, value in expected.items():
            assert row[key] == pytest.approx(value, rel=1e-4, abs=1e-4), (row["frame"], row["structure"], key)
        checked += 1
    assert checked >= 2 * 5                     # every label of both frames
    lv1 = next(r for r in result.overlap if r["frame"] == "01" and r["label"] == LV)
    assert lv1["volume_ml"] > lv1["truth_volume_ml"]
    assert 0 < lv1["hausdorff_mm"] <= max(spacing) + 1e-4      # grown by one voxel
    volumes = {r["frame"]: r for r in result.volumes}
    voxel_ml = np.prod(spacing) / 1000
    for k, frame in enumerate(("00", "01")):
        seg_ml = (segmentations[k] == LV).sum() * voxel_ml
        true_ml = case.truth["lv_volume_ml"][k]
        assert volumes[frame]["seg_lv_error_pct"] == pytest.approx(100 * (seg_ml - true_ml) / true_ml, rel=1e-6)
    seg_ef = 1 - (segmentations[1] == LV).sum() / (segmentations[0] == LV).sum()
    assert result.summary["truth_ef"] == pytest.approx(case.truth["ef"])
    assert result.summary["seg_ef_error_points"] == pytest.approx(100 * (seg_ef - case.truth["ef"]), abs=1e-6)


def test_cli_writes_case_and_cohort_tables(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    import pandas as pd

    for name, frames in (("ts", 3), ("single", 1)):
        synthetic.write_case(tmp_path / "results", tmp_path / "logs", name, n_frames=frames,
                             truth_dir=tmp_path / "truth")
    script = Path(__file__).resolve().parents[1] / "scripts" / "evaluate.py"
    spec = importlib.util.spec_from_file_location("evaluate_cli", script)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    assert cli.main(["--results", str(tmp_path / "results"), "--truth", str(tmp_path / "truth"),
                     "--logs", str(tmp_path / "logs")]) == 0
    printed = capsys.readouterr().out
    assert "LV" in printed and "dice" in printed
    cohort = pd.read_csv(tmp_path / "results" / "evaluation.csv", dtype={"frame": str})
    assert len(cohort) == 4 * (3 + 1) and set(cohort["case"]) == {"ts", "single"}
    assert cohort["dice"].between(0.5, 1.0).all()
    per_case = pd.read_csv(tmp_path / "results" / "ts" / "qc" / "evaluation_volumes.csv")
    assert per_case["model_volume_ml"].notna().all() and per_case["truth_model_volume_ml"].notna().all()
