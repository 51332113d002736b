"""New training anatomies from one label map (segmentation.shape_augment) and their training use."""

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel.imageio import write_image
from heartmodel.segmentation.dataset import OUTSIDE, classes_from_mmwhs
from heartmodel.segmentation.shape_augment import (CLASS_NAMES, ShapeAugmentParams, augment_label_map,
                                                   augmentation_transform, structure_volumes_ml)
from heartmodel.segmentation.toy import toy_heart_labels
from imaging import rotation

OBLIQUE = rotation((1, 2, 3), 27.0)
COARSE = ShapeAugmentParams(spacing_mm=2.0)
STILL = ShapeAugmentParams(spacing_mm=2.0, rotation_deg=0.0, scale=(1.0, 1.0), shear=0.0, elastic_std_mm=0.0,
                           chamber_probability=0.0, fov_cut_probability=0.0)


@pytest.fixture(scope="module")
def toy():
    return classes_from_mmwhs(toy_heart_labels(size=(56, 52, 48), spacing=(2.5, 2.6, 2.8), direction=OBLIQUE))


def _jacobian_range(transform, grid) -> tuple[float, float]:
    field = sitk.TransformToDisplacementField(transform, sitk.sitkVectorFloat64, grid.GetSize(), grid.GetOrigin(),
                                              grid.GetSpacing(), grid.GetDirection())
    jac = sitk.GetArrayFromImage(sitk.DisplacementFieldJacobianDeterminant(field))  # a copy: the image is temporary
    return float(jac.min()), float(jac.max())


def test_no_deformation_reproduces_the_map_on_its_new_grid(toy):
    out = augment_label_map(toy, np.random.default_rng(0), STILL)
    assert np.allclose(np.asarray(out.GetDirection()).reshape(3, 3), np.eye(3))  # axis-aligned (LPS)
    back = sitk.Resample(out, toy, sitk.Transform(), sitk.sitkNearestNeighbor, OUTSIDE)
    a, b = sitk.GetArrayViewFromImage(toy), sitk.GetArrayViewFromImage(back)
    heart = (a > 0) | ((b > 0) & (b != OUTSIDE))
    assert (a[heart] == b[heart]).mean() > 0.97  # nearest-neighbour twice: only boundary voxels differ
    # the margin holds the whole heart (but where it meets the input grid's own border)
    assert (b[a > 0] == OUTSIDE).mean() < 0.01


def test_draws_are_reproducible_and_differ_between_seeds(toy):
    a = augment_label_map(toy, np.random.default_rng(3), COARSE)
    b = augment_label_map(toy, np.random.default_rng(3), COARSE)
    c = augment_label_map(toy, np.random.default_rng(4), COARSE)
    assert np.array_equal(sitk.GetArrayViewFromImage(a), sitk.GetArrayViewFromImage(b))
    assert structure_volumes_ml(a) != structure_volumes_ml(c)


def test_deformations_are_folding_free_and_change_shape_not_just_size(toy):
    before = structure_volumes_ml(toy)
    ratios = []
    for seed in range(6):
        transform, grid = augmentation_transform(toy, np.random.default_rng(seed), COARSE)
        low, high = _jacobian_range(transform, grid)
        assert 0.2 < low and high < 5.0, (seed, low, high)  # invertible: no torn or folded anatomy
        after = structure_volumes_ml(sitk.Resample(toy, grid, transform, sitk.sitkNearestNeighbor, OUTSIDE))
        assert all(after[name] > 0 for name in CLASS_NAMES.values())
        ratios.append(after["LA"] / after["LV"] / (before["LA"] / before["LV"]))
    assert max(abs(np.log(ratios))) > np.log(1.1)  # chambers are resized relative to each other


@pytest.mark.parametrize("factor", [0.8, 1.25])
def test_chamber_scaling_grows_or_shrinks_the_structures(toy, factor):
    params = ShapeAugmentParams(spacing_mm=2.0, rotation_deg=0.0, scale=(1.0, 1.0), shear=0.0, elastic_std_mm=0.0,
                                chamber_probability=1.0, chamber_scale=(factor, factor), fov_cut_probability=0.0)
    out = augment_label_map(toy, np.random.default_rng(0), params)
    ratio = sum(structure_volumes_ml(out).values()) / sum(structure_volumes_ml(toy).values())
    assert (ratio > 1.2) if factor > 1 else (ratio < 0.85), ratio


def test_field_of_view_cut_puts_part_of_the_heart_beyond_the_grid(toy):
    params = ShapeAugmentParams(spacing_mm=2.0, fov_cut_probability=1.0, fov_cut_fraction=(0.3, 0.3))
    out = sitk.GetArrayFromImage(augment_label_map(toy, np.random.default_rng(1), params))
    faces = [out[0], out[-1], out[:, 0], out[:, -1], out[:, :, 0], out[:, :, -1]]
    assert any(((f > 0) & (f != OUTSIDE)).any() for f in faces)  # the heart reaches a face of the grid
    whole = sum(structure_volumes_ml(toy).values())
    assert np.isin(out, list(CLASS_NAMES)).sum() * 8e-3 < 0.9 * whole  # 2 mm voxels: 8e-3 mL


def test_empty_map_is_refused():
    empty = sitk.Image([8, 8, 8], sitk.sitkUInt8)
    with pytest.raises(ValueError, match="empty"):
        augment_label_map(empty, np.random.default_rng(0))


def test_training_cli_fine_tunes_from_weights_on_deformed_maps_and_holds_out_a_map(tmp_path):
    from heartmodel.segmentation.dataset import SampleParams
    from heartmodel.segmentation.train import TrainParams, label_dir_sources, load_weights, main, train_all

    maps = tmp_path / "maps"
    for seed in range(3):
        write_image(toy_heart_labels(size=(40, 36, 34), spacing=(3.0, 3.2, 3.5), seed=seed), maps / f"heart{seed}.nii.gz")
    start = tmp_path / "start"
    tiny = TrainParams(base_filters=2, depth=2, batch_size=2, steps_per_epoch=1, shared_epochs=0, view_epochs=1,
                       validation_slices=2, workers=0, sample=SampleParams(size=16, crop=0, spacing_mm=(5.0, 6.0)))
    train_all(label_dir_sources([str(maps)]), label_dir_sources([str(maps)]), tiny, start, views=("axial",))

    out = tmp_path / "out"
    argv = ["--out", str(out), "--phantom-cases", "0", "--val-cases", "0", "--label-dir", str(maps),
            "--label-exclude", "heart2*", "--label-variants", "2", "--val-label-variants", "1",
            "--init-weights", str(start), "--cache", str(tmp_path / "cache"), "--views", "axial",
            "--set", "base_filters=2", "--set", "depth=2", "--set", "batch_size=2", "--set", "steps_per_epoch=1",
            "--set", "view_epochs=1", "--set", "validation_slices=2", "--set", "workers=0",
            "--set", "sample.size=16", "--set", "sample.crop=0", "--set", "sample.spacing_mm=[5.0, 6.0]",
            "--set", "shape.spacing_mm=3.0"]
    assert main(argv, configure_logging=False) == 0
    _, info = load_weights(out / "unet_axial.pt")
    sources = info["metadata"]["sources"]
    assert "heart0.nii.gz" in sources and any(name.startswith("heart0_shape0_") for name in sources)
    assert not any(name.startswith("heart2") for name in sources)  # held out
    rows = (out / "training_log.tsv").read_text(encoding="utf-8").splitlines()[1:]
    assert [r.split("\t")[:2] for r in rows] == [["axial", "-1"], ["axial", "0"]]  # fine-tuned, no shared stage
    cached = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len([n for n in cached if n.startswith("heart1_shape0_")]) == 2        # training variants
    assert len([n for n in cached if n.startswith("heart1_shape1000_")]) == 1     # validation variant
    # another deformation setting is not served from that cache
    assert main(argv[:-2] + ["--set", "shape.spacing_mm=3.5", "--out", str(tmp_path / "out2")],
                configure_logging=False) == 0
    assert len([n for n in (tmp_path / "cache").iterdir() if n.name.startswith("heart1_shape0_")]) == 4
    assert info["metadata"]["init_weights"] == str(start)


def test_mmwhs_maps_keep_their_label_values():
    from heartmodel import labels as L
    from heartmodel.segmentation.shape_augment import augment_mmwhs

    heart = toy_heart_labels(size=(40, 36, 34), spacing=(3.0, 3.2, 3.5))
    out = augment_mmwhs(heart, np.random.default_rng(0), COARSE)
    assert set(np.unique(sitk.GetArrayViewFromImage(out))) == set(L.CLASS_TO_LABEL)


@pytest.mark.parametrize("thickening", [3.0, 30.0])
def test_systolic_wall_thickens_inwards_and_keeps_the_openings(toy, thickening):
    from heartmodel import labels as L
    from heartmodel.geometry.cleanup import touches
    from heartmodel.segmentation.shape_augment import thickened_wall

    myo, lv, la, ao = (L.CLASS_TO_LABEL.index(v) for v in (L.LV_MYO, L.LV, L.LA, L.AO))
    out = thickened_wall(toy, thickening, min_cavity=0.3)
    a, b = sitk.GetArrayViewFromImage(toy), sitk.GetArrayViewFromImage(out)
    changed = a != b
    assert changed.any() and (a[changed] == lv).all() and (b[changed] == myo).all()  # cavity -> wall only
    kept = (b == lv).sum() / (a == lv).sum()
    assert 0.3 <= kept < (0.9 if thickening < 10 else 0.4), kept   # 30 mm: stopped at the cavity's floor
    # the wall grew by about the thickening (2.5-2.8 mm voxels): inward, where the cavity was
    depth = sitk.GetArrayViewFromImage(sitk.SignedMaurerDistanceMap(
        sitk.Equal(toy, myo), insideIsPositive=False, squaredDistance=False, useImageSpacing=True))
    if thickening < 10:
        assert depth[changed].max() <= thickening + 1e-6
    open_before = [o for o in (la, ao) if touches(a == lv, a == o)]   # the toy's LV meets its aorta only
    assert open_before
    for opening in open_before:   # the valves stay open
        assert touches(b == lv, b == opening)
