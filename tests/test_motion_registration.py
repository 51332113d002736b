"""Registration (stage 8a): direction of the transform, accuracy on a known motion, identity."""

import re

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel import labels as lab
from heartmodel.errors import StageError
from heartmodel.motion.elastix import edge_band, label_intensities
from heartmodel.motion.features import FeatureParams, label_feature
from heartmodel.motion.lvprior import LVPriorParams, apply_lv_prior
from heartmodel.motion.model import MeshModel
from heartmodel.motion.propagate import sample_field
from heartmodel.motion.registration import (RegistrationParams, identity_field, jacobian_determinant,
                                            label_agreement, on_reference_grid, register_frame,
                                            register_to_reference, warm_start_order)
from heartmodel.motion.syn import syn_available
from heartmodel.motion.synthetic import SyntheticHeart, grid_points
from imaging import rotation as rotation_about

FAST = dict(method="demons", shrink_factors=[2, 1], demons_iterations=[30, 15], affine_iterations=30)


@pytest.fixture(scope="module")
def heart():
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(1)
    h = SyntheticHeart()
    grid = h.reference_grid(spacing=2.0)            # oblique direction, see reference_grid
    points, tets, faces = h.tet_mesh(edge_mm=4.0)
    model = MeshModel(points=points, tets=tets, global_ids=np.arange(1, len(points) + 1),
                      faces={k: np.unique(v) for k, v in faces.items()})
    return h, grid, h.label_map(grid, 0.0), model


def test_grid_is_oblique(heart):
    _, grid, _, _ = heart
    assert not np.allclose(np.asarray(grid.GetDirection()).reshape(3, 3), np.eye(3), atol=0.1)


def test_translation_recovered_with_the_right_sign(heart):
    """Fixed = reference, moving = frame: the field sends reference points to where they are in the
    frame, so a frame whose anatomy moved by +s gives u = +s."""
    h, grid, ref, model = heart
    # a whole number of voxels along each grid axis: nearest resampling then moves it exactly
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    shift = direction @ (np.asarray(grid.GetSpacing()) * np.array([2, -1, 1]))
    moved = sitk.Resample(ref, ref, sitk.TranslationTransform(3, (-shift).tolist()), sitk.sitkNearestNeighbor, 0)
    result = register_frame(ref, moved, RegistrationParams(**FAST))
    disp, outside = sample_field(result.field, model.points)
    assert outside == 0
    np.testing.assert_allclose(np.median(disp, axis=0), shift, atol=0.4)
    assert result.info["rms_difference_after"] < 0.3 * result.info["rms_difference_before"]
    before, after = result.info["label_dice_before"], result.info["label_dice_after"]
    assert set(after) == {"LV", "LA", "Ao"} and all(after[s] > max(before[s], 0.9) for s in after)


METHODS = {
    "demons": FAST,
    "diffeomorphic_demons": dict(FAST, method="diffeomorphic_demons"),
    "bspline": dict(method="bspline", shrink_factors=[2, 1], bspline_iterations=15, bspline_mesh_size=5),
    "elastix": dict(method="elastix", elastix_iterations=128),
    "elastix_bspline_only": dict(method="elastix", elastix_iterations=128, elastix_prealign_resolutions=0),
    "elastix_recipe_one_grid": dict(method="elastix", elastix_iterations=128, elastix_prealign_coarsening=1),
    "elastix_rigid_prealign": dict(method="elastix", elastix_iterations=128,
                                   elastix_prealign_stages=["translation", "rigid"]),
    "elastix_samples_anywhere": dict(method="elastix", elastix_iterations=128, elastix_sample_band_mm=0.0),
    "syn": dict(method="syn"),
}


@pytest.mark.parametrize("method", sorted(METHODS))
def test_cardiac_motion_volume_and_surface(heart, method):
    if method == "syn" and not syn_available():
        pytest.skip("antspyx is not installed (optional: pip install --no-deps antspyx)")
    h, grid, ref, model = heart
    t_es = h.es_fraction
    es = h.label_map(grid, t_es)
    result = register_frame(ref, es, RegistrationParams(**METHODS[method]), crop_points=model.points)
    assert result.info["method"] == METHODS[method]["method"]
    disp, _ = sample_field(result.field, model.points)
    moved = model.points + disp
    truth = model.points + h.displacement(model.points, t_es)
    v_est, v_true = model.volumes(moved).sum(), model.volumes(truth).sum()
    assert abs(v_est - v_true) / v_true < 0.03
    assert (model.volumes(moved) > 0).all()
    # true motion is ~10 mm; what is left is mostly sliding along the wall (invisible to masks)
    assert np.linalg.norm(moved - truth, axis=1).mean() < 2.0
    assert np.linalg.norm(truth - model.points, axis=1).max() > 6.0
    assert result.info["min_jacobian"] > 0


def test_elastix_without_itk_elastix_is_a_clear_config_error(monkeypatch):
    import heartmodel.motion.registration as registration

    monkeypatch.setattr(registration, "elastix_available", lambda: False)
    with pytest.raises(StageError, match="pip install itk-elastix"):
        RegistrationParams.from_config({"method": "elastix"})


def test_syn_without_antspyx_is_a_clear_config_error(monkeypatch):
    import heartmodel.motion.registration as registration

    monkeypatch.setattr(registration, "syn_available", lambda: False)
    with pytest.raises(StageError, match="pip install --no-deps antspyx"):
        RegistrationParams.from_config({"method": "syn"})


def test_image_mode_tracks_the_contraction(heart):
    """Intensity images (blood bright, noisy): less exact than label maps, same direction."""
    h, grid, ref, model = heart
    rng = np.random.default_rng(0)

    def image(labels):
        values = np.zeros(1000, np.float32)
        values[[lab.LV, lab.LA, lab.AO]] = [400.0, 300.0, 350.0]
        array = values[sitk.GetArrayFromImage(labels)] + rng.normal(0, 20, labels.GetSize()[::-1])
        out = sitk.GetImageFromArray(array.astype(np.float32))
        out.CopyInformation(labels)
        return out

    es = h.label_map(grid, h.es_fraction)
    # the workflow's entry: the scans registered, cropped round both frames' label maps
    result = register_to_reference(ref, es, RegistrationParams(source="image", **FAST),
                                   crop_points=model.points, scans=(image(ref), image(es)))
    disp, _ = sample_field(result.field, model.points)
    v_ref = model.volumes().sum()
    v_true = model.volumes(model.points + h.displacement(model.points, h.es_fraction)).sum()
    v_est = model.volumes(model.points + disp).sum()
    assert abs(v_est - v_true) / v_true < 0.10 and v_est < v_ref - 0.5 * (v_ref - v_true)
    assert result.info["rms_difference_after"] < 0.5 * result.info["rms_difference_before"]


def test_scans_beside_the_labels_pull_towards_the_true_wall(heart):
    """source segmentation+image: an over-called end-systolic LV (one voxel too wide) drags a
    label-only registration outwards; the scans (another oblique grid, true anatomy) pull it back."""
    h, grid, ref, model = heart
    rng = np.random.default_rng(1)
    scan_grid = h.reference_grid(spacing=1.7, direction_deg=(-20.0, 5.0, 12.0))

    def scan(t):
        values = np.zeros(1000, np.float32)
        values[[lab.LV_MYO, lab.LV, lab.LA, lab.AO]] = [150.0, 400.0, 300.0, 350.0]
        labels = h.label_map(scan_grid, t)
        out = sitk.GetImageFromArray(values[sitk.GetArrayFromImage(labels)]
                                     + rng.normal(0, 20, labels.GetSize()[::-1]).astype(np.float32))
        out.CopyInformation(labels)
        return out

    es = h.label_map(grid, h.es_fraction)
    over = sitk.GetArrayFromImage(es)
    over[sitk.GetArrayFromImage(sitk.BinaryDilate(es == lab.LV, [1, 1, 1])) > 0] = lab.LV
    over_called = sitk.GetImageFromArray(over)
    over_called.CopyInformation(es)
    v_ref = model.volumes().sum()
    v_true = model.volumes(model.points + h.displacement(model.points, h.es_fraction)).sum()
    errors = {}
    for source in ("segmentation", "segmentation+image"):
        params = RegistrationParams(method="elastix", source=source, elastix_iterations=128)
        result = register_frame(ref, over_called, params, crop_points=model.points,
                                images=(scan(0.0), scan(h.es_fraction)))
        disp, _ = sample_field(result.field, model.points)
        v_est = model.volumes(model.points + disp).sum()
        assert v_est < v_ref and result.info["min_jacobian"] > 0
        errors[source] = abs(v_est - v_true) / v_true
    assert errors["segmentation"] > 0.2                  # the flaw is real
    assert errors["segmentation+image"] < errors["segmentation"] - 0.05


def test_a_negative_number_of_elastix_prealign_levels_is_a_config_error():
    with pytest.raises(StageError, match="elastix_prealign_resolutions must be >= 0"):
        RegistrationParams.from_config({"elastix_prealign_resolutions": -1})
    with pytest.raises(StageError, match="elastix_prealign_coarsening must be >= 1"):
        RegistrationParams.from_config({"elastix_prealign_coarsening": 0})
    for stages in ([], ["translation", "similarity"]):
        with pytest.raises(StageError, match="elastix_prealign_stages must be a non-empty list of translation, rigid"):
            RegistrationParams.from_config({"elastix_prealign_stages": stages})


def test_elastix_keeps_a_coarse_prealignment_in_its_field(heart):
    """The pre-alignment run on the coarser grid starts the B-spline run; the field is their chain,
    so a shift the B-spline alone never sees (it only refines) is in it with the right sign."""
    h, grid, ref, model = heart
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    shift = direction @ (np.asarray(grid.GetSpacing()) * np.array([3, -2, 2]))
    moved = sitk.Resample(ref, ref, sitk.TranslationTransform(3, (-shift).tolist()), sitk.sitkNearestNeighbor, 0)
    params = RegistrationParams(method="elastix", elastix_iterations=32, elastix_prealign_coarsening=2)
    disp, outside = sample_field(register_frame(ref, moved, params).field, model.points)
    assert outside == 0
    np.testing.assert_allclose(np.median(disp, axis=0), shift, atol=0.4)


def test_scans_with_labels_need_elastix_and_the_scans():
    with pytest.raises(StageError, match="needs method 'elastix'"):
        RegistrationParams.from_config({"source": "segmentation+image", "method": "demons"})
    with pytest.raises(StageError, match="image_weight"):
        RegistrationParams.from_config({"source": "segmentation+image", "image_weight": 1.5})
    labels = sitk.Image([8, 8, 8], sitk.sitkUInt16)
    labels[4, 4, 4] = lab.LV
    with pytest.raises(StageError, match="needs the frames' scans"):
        register_frame(labels, labels, RegistrationParams(source="segmentation+image"))
    for source in ("image", "segmentation+image"):
        with pytest.raises(StageError, match=re.escape(f"'{source}' needs the frames' scans")):
            register_to_reference(labels, labels, RegistrationParams(source=source))


def test_frame_on_another_grid_is_resampled(heart):
    h, grid, ref, model = heart
    other = h.reference_grid(spacing=2.3, direction_deg=(-20.0, 5.0, 12.0))
    frame = h.label_map(other, 0.2)
    assert on_reference_grid(frame, ref, True).GetSize() == ref.GetSize()
    result = register_frame(ref, frame, RegistrationParams(**FAST))
    disp, _ = sample_field(result.field, model.points)
    truth = h.displacement(model.points, 0.2)
    v_est = model.volumes(model.points + disp).sum()
    v_true = model.volumes(model.points + truth).sum()
    assert abs(v_est - v_true) / v_true < 0.04


def _constant_field(grid: sitk.Image, vector: np.ndarray, where: np.ndarray | None = None) -> sitk.Image:
    values = np.zeros(tuple(reversed(grid.GetSize())) + (3,))
    values[where if where is not None else ...] = vector
    field = sitk.GetImageFromArray(values, isVector=True)
    field.CopyInformation(grid)
    return field


def test_label_agreement_names_the_structure_a_field_leaves_behind(heart):
    """Moved by whole voxels, the frame's labels pulled back by the true shift agree exactly;
    as they lie, by the overlap of a shifted structure; a field right for the LV and LA but
    not for the Ao leaves the Ao, and only it, short of 1."""
    _, grid, ref, _ = heart
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    shift = direction @ (np.asarray(grid.GetSpacing()) * np.array([2, 0, -1]))
    moved = sitk.Resample(ref, ref, sitk.TranslationTransform(3, (-shift).tolist()), sitk.sitkNearestNeighbor, 0)
    assert label_agreement(ref, moved, _constant_field(ref, shift)) == {"LV": 1.0, "LA": 1.0, "Ao": 1.0}
    before = label_agreement(ref, moved, None)
    a = sitk.GetArrayViewFromImage(ref) == lab.LV
    b = sitk.GetArrayViewFromImage(moved) == lab.LV
    assert before["LV"] == pytest.approx(2 * np.count_nonzero(a & b) / (a.sum() + b.sum()), abs=1e-4)
    assert before["LV"] < 0.95
    # the Ao's voxels (and only they) get no displacement: they sample the frame where the Ao is not
    # (now and then where the LV or LA is, so those stay just short of 1)
    ao_only = sitk.GetArrayViewFromImage(ref) == lab.AO
    partly = label_agreement(ref, moved, _constant_field(ref, shift) - _constant_field(ref, shift, ao_only))
    assert partly["LV"] > 0.99 and partly["LA"] > 0.99 and partly["Ao"] < 0.95
    assert "Ao" not in label_agreement(sitk.ChangeLabel(ref, {lab.AO: 0}), moved, None)


@pytest.mark.parametrize("fallback_works", [True, False])
def test_a_stub_left_behind_is_registered_again_with_the_fallback_stages_and_the_better_kept(heart, monkeypatch,
                                                                                              fallback_works):
    """elastix stands in for itself here: the recipe's stages give no motion, the fallback's the true
    shift (or again none). The fallback runs because the LA and Ao agree poorly, and its field is
    kept only when its labels agree better; a frame that agrees well gets no second run."""
    import heartmodel.motion.registration as registration

    _, grid, ref, model = heart
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    shift = direction @ (np.asarray(grid.GetSpacing()) * np.array([2, 0, -1]))
    moved = sitk.Resample(ref, ref, sitk.TranslationTransform(3, (-shift).tolist()), sitk.sitkNearestNeighbor, 0)
    calls = []

    def stand_in(fixed, moving, is_label, *args, prealign_stages=(), **kwargs):
        calls.append(tuple(prealign_stages))
        right = prealign_stages == ("translation", "rigid") and fallback_works
        return _constant_field(fixed, shift if right else np.zeros(3))

    monkeypatch.setattr(registration, "elastix_registration", stand_in)
    result = register_frame(ref, moved, RegistrationParams(method="elastix"))
    assert calls == [("translation", "affine"), ("translation", "rigid")]
    record = result.info["prealign_fallback"]
    assert record["kept"] is fallback_works and record["stages"] == ["translation", "rigid"]
    assert max(record["label_dice_first"][s] for s in ("LA", "Ao")) < RegistrationParams().min_label_dice
    disp, outside = sample_field(result.field, model.points)
    assert outside == 0
    np.testing.assert_allclose(np.median(disp, axis=0), shift if fallback_works else np.zeros(3), atol=1e-4)
    assert result.info["label_dice_after"] == (record["label_dice_fallback"] if fallback_works
                                               else record["label_dice_first"])

    calls.clear()   # a frame whose labels agree (here: the reference itself) is registered once
    assert "prealign_fallback" not in register_frame(ref, ref, RegistrationParams(method="elastix")).info
    assert calls == [("translation", "affine")]
    calls.clear()   # nor with no fallback stages
    register_frame(ref, moved, RegistrationParams(method="elastix", elastix_fallback_stages=[]))
    assert calls == [("translation", "affine")]


def test_identity_field_for_the_reference(heart):
    _, _, ref, model = heart
    field = identity_field(ref, 15.0)
    assert field.GetNumberOfComponentsPerPixel() == 3
    disp, outside = sample_field(field, model.points)
    assert outside == 0 and np.abs(disp).max() == 0.0
    np.testing.assert_allclose(field.GetDirection(), ref.GetDirection())


def test_jacobian_of_a_known_field_honours_direction(heart):
    _, grid, _, _ = heart
    # u = A x (linear): det(I + A) everywhere, whatever the grid direction
    a = np.array([[0.1, 0.05, 0.0], [0.0, -0.2, 0.1], [0.02, 0.0, 0.05]])
    size = grid.GetSize()
    k, j, i = np.meshgrid(*[np.arange(s) for s in size[::-1]], indexing="ij")
    idx = np.stack([i, j, k], -1).reshape(-1, 3).astype(float)
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    x = np.asarray(grid.GetOrigin()) + (idx * grid.GetSpacing()) @ direction.T
    field = sitk.GetImageFromArray((x @ a.T).reshape(tuple(size[::-1]) + (3,)), isVector=True)
    field.CopyInformation(grid)
    np.testing.assert_allclose(jacobian_determinant(field), np.linalg.det(np.eye(3) + a), rtol=1e-6)


def test_feature_is_zero_far_away_and_ramps_at_interfaces(heart):
    _, _, ref, _ = heart
    feature = sitk.GetArrayFromImage(label_feature(ref, FeatureParams({"LV": 1.0, "LA": 0.3, "Ao": 0.3})))
    labels = sitk.GetArrayFromImage(ref)
    assert abs(np.median(feature[labels == 0])) < 1e-3
    assert np.median(feature[labels == lab.LV]) > np.median(feature[labels == lab.LA]) > 0


def test_outflow_band_keeps_the_stubs_near_the_lv_and_drops_their_far_parts(heart):
    _, _, ref, _ = heart
    weights = {"LV": 1.0, "LA": 0.3, "Ao": 0.3}
    plain = sitk.GetArrayFromImage(label_feature(ref, FeatureParams(weights, smooth_mm=0.0)))
    banded = sitk.GetArrayFromImage(label_feature(ref, FeatureParams(weights, smooth_mm=0.0, outflow_band_mm=6.0)))
    labels = sitk.GetArrayFromImage(ref)
    lv_distance = sitk.GetArrayFromImage(sitk.SignedMaurerDistanceMap(
        sitk.Equal(ref, lab.LV), insideIsPositive=False, squaredDistance=False, useImageSpacing=True))
    stubs = (labels == lab.LA) | (labels == lab.AO)
    near, far = stubs & (lv_distance <= 6.0), stubs & (lv_distance > 6.0 + 3.0)
    assert near.any() and far.any()
    np.testing.assert_allclose(banded[near], plain[near], atol=1e-5)   # the caps' surroundings as before
    assert np.abs(banded[far]).max() < 1e-5 < plain[far].min()          # far stub: no feature at all
    np.testing.assert_allclose(banded[labels == lab.LV], plain[labels == lab.LV], atol=1e-5)


def test_frame_on_a_grid_equal_up_to_float32_rounding_registers(heart):
    """A frame read back from NIfTI (float32 header) differs from the reference by ~1e-6 mm:
    the same grid, which ITK's filters would refuse unless it is made exact."""
    _, _, ref, _ = heart
    frame = sitk.Image(ref)
    frame.SetOrigin([float(np.float32(v)) + 2e-5 for v in ref.GetOrigin()])
    result = register_frame(ref, frame, RegistrationParams(**FAST))
    assert np.abs(sitk.GetArrayViewFromImage(result.field)).max() < 0.5


def test_bad_config_is_refused():
    with pytest.raises(StageError, match="unknown registration config"):
        RegistrationParams.from_config({"nonsense": 1})
    with pytest.raises(StageError, match="method"):
        RegistrationParams.from_config({"method": "optical_flow"})
    with pytest.raises(StageError, match="per shrink factor"):
        RegistrationParams.from_config({"method": "demons", "shrink_factors": [4, 2, 1], "demons_iterations": [10]})
    with pytest.raises(StageError, match="per shrink factor"):
        RegistrationParams.from_config({"method": "syn", "shrink_factors": [4, 2, 1], "syn_iterations": [10]})
    with pytest.raises(StageError, match="syn_metric"):
        RegistrationParams.from_config({"syn_metric": "mattes"})
    with pytest.raises(StageError, match=r"min_label_dice must lie in \[0, 1\], not 94"):
        RegistrationParams.from_config({"min_label_dice": 94})
    with pytest.raises(StageError, match="elastix_fallback_stages must list translation, rigid, affine"):
        RegistrationParams.from_config({"elastix_fallback_stages": ["bspline"]})


def test_elastix_label_intensities_give_each_structure_its_value_and_are_checked(heart):
    labels = sitk.GetArrayFromImage(heart[2])
    labels[:2] = lab.LV_MYO                   # the synthetic heart has no myocardium label
    ref = sitk.GetImageFromArray(labels)
    assert all((labels == v).any() for v in (lab.LV, lab.LA, lab.AO))
    chosen = sitk.GetArrayFromImage(label_intensities(ref, {"LV": 160.0, "LA": 40.0}))
    assert (chosen[labels == lab.LV] == 160).all() and (chosen[labels == lab.LA] == 40).all()
    assert (chosen[labels == lab.AO] == 0).all() and (chosen[labels == 0] == 0).all()   # not named: background
    recipe = sitk.GetArrayFromImage(label_intensities(ref))
    assert [recipe[labels == v][0] for v in (lab.LV_MYO, lab.LA, lab.LV, lab.AO)] == [100, 110, 120, 130]
    for bad in ({"LA": 40}, {"LV": 0}, {"LV": 1, "RAA": 2}):
        with pytest.raises(StageError, match="elastix_label_intensities must give the LV"):
            RegistrationParams.from_config({"elastix_label_intensities": bad})


@pytest.mark.parametrize("method", ["demons", "elastix"])
def test_empty_frame_is_a_stage_error(heart, method):
    """A frame without an LV is refused by name, before any registration (elastix builds no distance maps)."""
    _, _, ref, _ = heart
    empty = sitk.Image(ref.GetSize(), ref.GetPixelID())
    empty.CopyInformation(ref)
    with pytest.raises(StageError, match="no LV"):
        register_frame(ref, empty, RegistrationParams(**dict(FAST, method=method)))


def test_lv_prior_keeps_the_wall_normal_motion_and_takes_the_lv_motion_inside():
    """A spherical LV (radius 20 mm) on an oblique grid, a registration field that contracts it
    radially and slides it sideways, and an LV affine motion that scales it: near the wall only
    the tangential part changes, deep inside the field is the LV motion, far outside untouched."""
    spacing, n, radius = 1.0, 72, 20.0
    grid = sitk.Image([n] * 3, sitk.sitkUInt16)
    grid.SetSpacing([spacing] * 3)
    direction = rotation_about((1.0, 2.0, 3.0), 30.0)
    grid.SetDirection(direction.ravel().tolist())
    centre = np.array([10.0, -20.0, 40.0])
    grid.SetOrigin((centre - direction @ np.full(3, spacing * (n - 1) / 2)).tolist())
    points = grid_points(grid).reshape(n, n, n, 3)
    offset = points - centre
    r = np.linalg.norm(offset, axis=-1)
    labels = sitk.GetImageFromArray(np.where(r <= radius, lab.LV, 0).astype(np.uint16))
    labels.CopyInformation(grid)
    radial = offset / np.maximum(r, 1e-9)[..., None]
    u = -0.1 * offset + np.array([0.0, 0.0, 2.0])            # contraction + a slide along z
    field_image = sitk.GetImageFromArray(u, isVector=True)
    field_image.CopyInformation(grid)
    affine = sitk.AffineTransform(3)
    affine.SetCenter(centre.tolist())
    affine.SetMatrix((0.8 * np.eye(3)).ravel().tolist())     # u_lv = -0.2 * offset
    out = sitk.GetArrayFromImage(apply_lv_prior(field_image, affine, labels, LVPriorParams()))
    change = out - u
    u_lv = -0.2 * offset
    wall = np.abs(r - radius) < 1.5
    normal_change = np.abs((change * radial).sum(-1))[wall]           # the change is ~2.5 mm:
    assert normal_change.mean() < 0.01 and normal_change.max() < 0.1  # normal motion kept ...
    tangential = change - (change * radial).sum(-1, keepdims=True) * radial
    assert np.linalg.norm(tangential, axis=-1)[wall].mean() > 0.5    # ... the slide is corrected
    deep = r < radius - 12
    np.testing.assert_allclose(out[deep], u_lv[deep], atol=0.1)
    far = r > radius + 16
    np.testing.assert_allclose(out[far], u[far], atol=0.05)


@pytest.mark.parametrize("n, reference", [(8, 0), (8, 3), (7, 5), (3, 0), (2, 1), (1, 0)])
def test_warm_start_order_reaches_every_frame_through_a_nearer_neighbour(n, reference):
    frames = [f"{k:02d}" for k in range(n)]
    order = warm_start_order(frames, frames[reference])
    assert sorted(f for f, _ in order) == frames and order[0] == (frames[reference], None)

    def from_reference(f):
        d = (frames.index(f) - reference) % n
        return min(d, n - d)

    done = set()
    for frame, neighbour in order[1:]:
        assert neighbour in done or neighbour == frames[reference]   # registered before it
        assert from_reference(neighbour) == from_reference(frame) - 1
        assert min((frames.index(frame) - frames.index(neighbour)) % n, (frames.index(neighbour) - frames.index(frame)) % n) == 1
        done.add(frame)


def test_elastix_warm_start_composes_the_neighbours_field_with_its_own(heart):
    """Elastix applies the handed field first: with no B-spline iterations the field returned is
    the one handed over (a shift found by another registration), not the identity."""
    h, grid, ref, model = heart
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    shift = direction @ (np.asarray(grid.GetSpacing()) * np.array([3, -2, 2]))
    moved = sitk.Resample(ref, ref, sitk.TranslationTransform(3, (-shift).tolist()), sitk.sitkNearestNeighbor, 0)
    first = register_frame(ref, moved, RegistrationParams(method="elastix", elastix_iterations=32))
    assert not first.info["warm_start"]
    warm = register_frame(ref, moved, RegistrationParams(method="elastix", elastix_iterations=0,
                                                         elastix_warm_start=True), initial=first.field)
    assert warm.info["warm_start"]
    handed, _ = sample_field(first.field, model.points)
    disp, outside = sample_field(warm.field, model.points)
    assert outside == 0
    assert np.abs(disp - handed).max() < 0.05
    np.testing.assert_allclose(np.median(disp, axis=0), shift, atol=0.4)


def test_elastix_warm_start_reaches_end_systole_through_mid_systole(heart):
    h, grid, ref, model = heart
    params = RegistrationParams(method="elastix", elastix_iterations=128, elastix_warm_start=True)
    mid = register_frame(ref, h.label_map(grid, 0.5 * h.es_fraction), params, crop_points=model.points)
    es = register_frame(ref, h.label_map(grid, h.es_fraction), params, crop_points=model.points,
                        initial=mid.field)
    disp, _ = sample_field(es.field, model.points)
    moved = model.points + disp
    truth = model.points + h.displacement(model.points, h.es_fraction)
    v_est, v_true = model.volumes(moved).sum(), model.volumes(truth).sum()
    assert abs(v_est - v_true) / v_true < 0.03
    assert (model.volumes(moved) > 0).all() and es.info["min_jacobian"] > 0
    assert np.linalg.norm(moved - truth, axis=1).mean() < 2.0


def test_warm_start_needs_elastix():
    with pytest.raises(StageError, match="elastix_warm_start needs method 'elastix'"):
        RegistrationParams.from_config({"method": "demons", "elastix_warm_start": True})


def test_elastix_field_follows_the_configured_threads_not_the_process_default(heart):
    """elastix sums its metric thread by thread, so its field depends on the thread count: a job
    given one core must give the field that the config's two threads give elsewhere. Samples
    anywhere in the crop: there the thread count moves the field most (with the band far less)."""
    from heartmodel.motion.elastix import itk_module
    h, grid, ref, model = heart
    es = h.label_map(grid, h.es_fraction)
    params = RegistrationParams(method="elastix", elastix_iterations=32, threads=2, elastix_sample_band_mm=0.0)
    threaders = (sitk.ProcessObject, itk_module().MultiThreaderBase)
    before = [t.GetGlobalDefaultNumberOfThreads() for t in threaders]
    fields = []
    try:
        for process_default in (1, 2):
            for t in threaders:
                t.SetGlobalDefaultNumberOfThreads(process_default)
            fields.append(sitk.GetArrayFromImage(register_frame(ref, es, params, crop_points=model.points).field))
            assert [t.GetGlobalDefaultNumberOfThreads() for t in threaders] == [process_default] * 2   # restored
    finally:
        for t, n in zip(threaders, before):
            t.SetGlobalDefaultNumberOfThreads(n)
    assert np.array_equal(fields[0], fields[1])


def test_registration_threads_must_be_a_whole_number():
    for bad in (0, 1.5, "2"):
        with pytest.raises(StageError, match="registration.threads must be a whole number >= 1"):
            RegistrationParams.from_config({"threads": bad})


def test_edge_band_covers_both_maps_edges_within_its_width():
    """Two cubes on a 1 mm grid, one map each: the band holds what lies within 2 mm of either cube's
    faces, and neither the cubes' centres nor the far background."""
    def cube(lo):
        a = np.zeros((40, 40, 40), np.float32)
        a[lo:lo + 12, lo:lo + 12, lo:lo + 12] = 120.0
        im = sitk.GetImageFromArray(a)
        im.SetDirection(rotation_about((0.0, 0.0, 1.0), 30.0).ravel().tolist())
        return im
    band = sitk.GetArrayFromImage(edge_band((cube(8), cube(18)), 2.0))
    assert band.dtype == np.uint8 and set(np.unique(band)) == {0, 1}
    assert band[14, 14, 14] == 0 and band[24, 24, 24] == 0        # the cubes' centres
    assert band[8, 14, 14] == 1 and band[29, 24, 24] == 1         # on a face of each
    assert band[5, 14, 14] == 1 and band[4, 14, 14] == 0          # 2 mm outside the first face (edge voxels at 7-8)
    assert band[0, 0, 0] == 0 and band[39, 39, 39] == 0


def test_a_negative_sample_band_is_a_config_error():
    with pytest.raises(StageError, match="elastix_sample_band_mm must be >= 0"):
        RegistrationParams.from_config({"elastix_sample_band_mm": -1.0})
