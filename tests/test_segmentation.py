"""Segmentation networks: architecture, training steps, resumable training, inference geometry."""

import numpy as np
import pytest
import SimpleITK as sitk
import torch
from torch import nn

from heartmodel import labels as L
from heartmodel.errors import StageError
from heartmodel.preprocess import network_grid
from heartmodel.segmentation.dataset import VIEWS, SampleParams, Source, classes_from_mmwhs, sample_batch, slice_grid
from heartmodel.segmentation.infer import (InferParams, ViewModel, _view_slices, load_models, segment_frame)
from heartmodel.segmentation.synth import SynthParams
from heartmodel.segmentation.toy import toy_heart_labels
from heartmodel.segmentation.train import (TrainParams, class_weight_vector, load_weights, save_weights,
                                           segmentation_loss, train_all)
from heartmodel.segmentation.unet import UNet2D, UNetConfig, count_parameters, fold_batchnorm
from imaging import rotation

torch.set_num_threads(1)
OBLIQUE = rotation((1, 2, 3), 27.0)
TINY = UNetConfig(base_filters=4, depth=3)


def toy_source(seed=0) -> Source:
    labels = toy_heart_labels(size=(40, 36, 34), spacing=(3.0, 3.2, 3.5), direction=OBLIQUE, seed=seed)
    return Source(f"toy{seed}", classes_from_mmwhs(labels), None)


def test_unet_output_shape_and_paper_widths():
    model = UNet2D(TINY)
    assert model(torch.zeros(2, 1, 32, 24)).shape == (2, L.N_CLASSES, 32, 24)
    paper = UNet2D(UNetConfig(base_filters=32, depth=6))
    widths = [block[0].out_channels for block in paper.down]
    assert widths == [32, 64, 128, 256, 512, 1024] and len(paper.up) == 5
    assert paper.head.out_channels == 8
    spec = UNet2D(UNetConfig(base_filters=32, depth=5))
    assert len(spec.down) == 5 and len(spec.up) == 4


def test_batchnorm_folding_keeps_outputs():
    torch.manual_seed(0)
    model = UNet2D(TINY)
    model.train()
    for _ in range(3):  # give the running statistics non-trivial values
        model(torch.randn(4, 1, 16, 16))
    model.eval()
    x = torch.randn(3, 1, 16, 16)
    with torch.no_grad():
        expected = model(x)
        folded = fold_batchnorm(model)(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    assert torch.allclose(expected, folded, atol=1e-4)


def test_loss_is_cross_entropy_plus_n_minus_dice():
    target = torch.randint(0, L.N_CLASSES, (2, 8, 8))
    perfect = torch.nn.functional.one_hot(target, L.N_CLASSES).permute(0, 3, 1, 2).float() * 50.0
    loss, parts = segmentation_loss(perfect, target)
    assert parts["ce"] < 1e-6 and parts["dice_loss"] < 1e-3
    loss_bad, _ = segmentation_loss(torch.zeros_like(perfect), target)
    assert loss_bad > 1.0 + np.log(L.N_CLASSES) - 0.1


def test_class_weights_scale_the_loss_of_their_structure_only():
    target = torch.zeros((1, 8, 8), dtype=torch.long)
    target[:, :4] = 3  # LV in the top half, background below
    logits = torch.nn.functional.one_hot(target, L.N_CLASSES).permute(0, 3, 1, 2).float() * 50.0
    lv_missed = logits.clone()
    lv_missed[:, 3, :2] = 0.0
    lv_missed[:, 1, :2] = 50.0  # a quarter of the LV called myocardium
    assert class_weight_vector({}) is None and class_weight_vector({"LV": 1.0}) is None
    ones = torch.ones(L.N_CLASSES)
    assert torch.allclose(segmentation_loss(lv_missed, target, ones)[0], segmentation_loss(lv_missed, target)[0])
    plain = float(segmentation_loss(lv_missed, target)[0])
    heavy_lv = float(segmentation_loss(lv_missed, target, class_weight_vector({"LV": 3.0}))[0])
    heavy_ra = class_weight_vector({"RA": 3.0})  # absent from both: its terms stay ~0
    assert heavy_lv > plain + 0.5
    assert float(segmentation_loss(lv_missed, target, heavy_ra)[0]) == pytest.approx(plain, rel=0.05)
    with pytest.raises(ValueError, match="unknown structure"):
        class_weight_vector({"left ventricle": 2.0})
    with pytest.raises(ValueError, match="positive"):
        class_weight_vector({"LV": 0.0})
    with pytest.raises(ValueError, match="unknown structure"):
        TrainParams(class_weights={"myocardium": 2.0})


def test_tiny_model_training_lowers_the_loss():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    sample = SampleParams(size=32, crop=0, spacing_mm=(3.0, 3.5))
    images, classes = sample_batch([toy_source()], ["axial"], 8, rng, sample, SynthParams())
    images, classes = torch.from_numpy(images), torch.from_numpy(classes)
    model = UNet2D(TINY)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(30):
        optimiser.zero_grad()
        loss, _ = segmentation_loss(model(images), classes)
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-3:]) < 0.85 * np.mean(losses[:3])


def test_training_writes_weights_log_and_resumes(tmp_path):
    params = TrainParams(base_filters=2, depth=2, batch_size=2, steps_per_epoch=2, shared_epochs=1, view_epochs=1,
                         validation_slices=2, workers=0, learning_rate=1e-3,
                         sample=SampleParams(size=16, crop=0, spacing_mm=(5.0, 6.0)))
    sources = [toy_source(0)]
    written = train_all(sources, [toy_source(1)], params, tmp_path, views=("axial",))
    assert set(written) == {"axial"} and written["axial"].exists()
    log = (tmp_path / "training_log.tsv").read_text(encoding="utf-8").splitlines()
    assert log[0].startswith("stage\tepoch\tlr\tloss") and len(log) == 4  # header, shared, axial start + 0
    model, info = load_weights(written["axial"])
    assert info["view"] == "axial" and info["input_size"] == 16 and model.config.base_filters == 2
    # a second run finds every stage finished: no new epochs, same weights
    train_all(sources, [toy_source(1)], params, tmp_path, views=("axial",))
    assert len((tmp_path / "training_log.tsv").read_text(encoding="utf-8").splitlines()) == 4
    # more epochs: continues from the checkpoint (epoch 1 only)
    train_all(sources, [toy_source(1)], params.__class__(**{**params.__dict__, "view_epochs": 2}), tmp_path,
              views=("axial",))
    rows = [r.split("\t") for r in (tmp_path / "training_log.tsv").read_text(encoding="utf-8").splitlines()[1:]]
    assert [(r[0], r[1]) for r in rows] == [("shared", "0"), ("axial", "-1"), ("axial", "0"), ("axial", "1")]


def test_training_slices_match_inference_slicing():
    """A training slice of a view equals the same slice cut by inference from the LPS-oriented volume."""
    source = toy_source()
    n, spacing = 24, 4.0
    # network grid with a permuted/flipped direction (as a scanner might store it)
    direction = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], float)
    grid = sitk.Image([n] * 3, sitk.sitkUInt8)
    grid.SetSpacing([spacing] * 3)
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin((-direction @ np.full(3, spacing * (n - 1) / 2)).tolist())
    volume = sitk.DICOMOrient(sitk.Resample(source.classes, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0),
                              "LPS")
    array = torch.from_numpy(sitk.GetArrayFromImage(volume).astype(np.int64))
    k = 13
    for view, axis in zip(VIEWS, (2, 1, 0)):  # slice normal: z, y, x
        index = np.full(3, (n - 1) / 2)
        index[axis] = k
        centre = volume.TransformContinuousIndexToPhysicalPoint(index.tolist())
        cut = sitk.Resample(source.classes, slice_grid(centre, spacing, n, view, np.eye(3)), sitk.Transform(),
                            sitk.sitkNearestNeighbor, 0)
        expected = _view_slices(array, view)[k].numpy()
        assert (expected > 0).mean() > 0.05
        assert np.array_equal(sitk.GetArrayFromImage(cut)[0], expected), view


class IntensityOracle(nn.Module):
    """'Network' whose logits pick the class encoded in the input intensity: tests the geometry chain."""

    def forward(self, x):
        classes = torch.round((x[:, 0] + 1.0) / 2.0 * (L.N_CLASSES - 1)).long().clamp(0, L.N_CLASSES - 1)
        return torch.nn.functional.one_hot(classes, L.N_CLASSES).permute(0, 3, 1, 2).float() * 20.0


def oblique_frame_labels(direction=OBLIQUE):
    return toy_heart_labels(size=(44, 40, 18), spacing=(2.9, 3.1, 6.5), direction=direction, seed=3)


# oblique (resliced onto patient axes) and axis-permuted with a flip (exact reorientation only);
# at the models' own input size (0): the oracle's class-coded intensities do not survive averaging
@pytest.mark.parametrize("direction", [OBLIQUE, np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)])
def test_inference_returns_exactly_the_frame_grid_and_its_labels(direction):
    truth = oblique_frame_labels(direction)
    frame = sitk.Image(truth.GetSize(), sitk.sitkFloat32)
    frame.CopyInformation(truth)
    classes = sitk.GetArrayFromImage(classes_from_mmwhs(truth)).astype(np.float32)
    encoded = sitk.GetImageFromArray(classes / (L.N_CLASSES - 1) * 2.0 - 1.0)
    encoded.CopyInformation(truth)
    net_grid = network_grid(frame, 64)
    network = sitk.Resample(encoded, net_grid, sitk.Transform(), sitk.sitkNearestNeighbor, -1.0)
    models = [ViewModel(v, IntensityOracle(), 64) for v in VIEWS]
    out = segment_frame(network, frame, models, InferParams(batch_size=7, input_size=0))
    assert out.GetSize() == frame.GetSize()
    assert out.GetSpacing() == frame.GetSpacing()
    assert out.GetOrigin() == frame.GetOrigin()
    assert out.GetDirection() == frame.GetDirection()
    assert out.GetPixelID() == sitk.sitkUInt16
    a, b = sitk.GetArrayViewFromImage(out), sitk.GetArrayViewFromImage(truth)
    assert set(np.unique(a)) <= set(L.CLASS_TO_LABEL)
    for value in (L.LV, L.LA, L.AO):
        dice = 2 * ((a == value) & (b == value)).sum() / ((a == value).sum() + (b == value).sum())
        assert dice > 0.9, (value, dice)


def test_saved_weights_drive_inference_at_their_input_size(tmp_path):
    torch.manual_seed(0)
    for view in VIEWS:
        save_weights(UNet2D(TINY), tmp_path / f"unet_{view}.pt", view, 16, {"note": "random"})
    models = load_models(tmp_path)
    assert [m.view for m in models] == list(VIEWS) and all(m.input_size == 16 for m in models)
    truth = oblique_frame_labels()
    frame = sitk.Image(truth.GetSize(), sitk.sitkFloat32)
    frame.CopyInformation(truth)
    network = sitk.Resample(frame, network_grid(frame, 32), sitk.Transform(), sitk.sitkLinear, -1.0)
    out = segment_frame(network, frame, models, InferParams(channels_last=True, input_size=0))
    assert out.GetSize() == frame.GetSize() and out.GetDirection() == frame.GetDirection()
    assert count_parameters(models[0].model) > 0


def test_missing_weights_is_a_clear_error(tmp_path):
    from heartmodel.errors import StageError

    with pytest.raises(StageError, match="weights .* are missing"):
        load_models(tmp_path)


@pytest.mark.parametrize("coarse, fine", [(8, 16), (10, 25), (12, 12)])
def test_boundary_only_upsampling_equals_full_trilinear_argmax(coarse, fine):
    from heartmodel.segmentation.infer import _argmax_upsampled

    torch.manual_seed(coarse)
    logits = torch.nn.functional.interpolate(torch.randn(1, L.N_CLASSES, 3, 3, 3) * 4, size=(coarse,) * 3,
                                             mode="trilinear")[0]
    probs = torch.softmax(logits, 0)
    expected = torch.nn.functional.interpolate(probs[None], size=(fine,) * 3, mode="trilinear",
                                               align_corners=False)[0].argmax(0)
    assert torch.equal(_argmax_upsampled(probs, fine).long(), expected)


def test_component_filter_gives_stray_islands_to_the_runner_up():
    from heartmodel.segmentation.infer import keep_large_components

    lv, ao = L.CLASS_TO_LABEL.index(L.LV), L.CLASS_TO_LABEL.index(L.AO)
    probs = torch.full((L.N_CLASSES, 20, 20, 20), 0.01)
    probs[0] = 0.5
    probs[lv, 2:10, 2:10, 2:10] = 0.9     # the LV
    probs[lv, 14:17, 14:17, 14:17] = 0.9  # a stray island, runner-up: aorta
    probs[ao, 14:17, 14:17, 14:17] = 0.6
    probs[ao, 12:19, 2:6, 2:6] = 0.9      # an aorta in two large parts ...
    probs[ao, 12:19, 14:18, 2:6] = 0.9
    probs[ao, 1, 18, 18] = 0.9            # ... and a one-voxel island
    keep_large_components(probs, lv, 1.0)
    keep_large_components(probs, ao, 0.2)
    winners = probs.argmax(0)
    assert (winners == lv).sum() == 8 ** 3
    assert winners[16, 16, 16] == ao
    assert (winners[12:19, 2:6, 2:6] == ao).all() and (winners[12:19, 14:18, 2:6] == ao).all()
    assert winners[1, 18, 18] == 0


def test_component_filter_tracks_the_winners_as_a_fresh_argmax_would():
    """filter_components keeps one argmax up to date instead of recomputing it per structure:
    the result must equal the per-call recomputation on probabilities with many islands."""
    from scipy import ndimage

    from heartmodel.segmentation.infer import filter_components, keep_large_components

    rng = np.random.default_rng(3)
    noise = ndimage.gaussian_filter(rng.random((L.N_CLASSES, 40, 40, 40)), (0, 1.5, 1.5, 1.5))
    tracked = torch.from_numpy(noise.astype(np.float32))
    fresh = tracked.clone()
    fractions = {"LV": 1.0, "LA": 1.0, "Ao": 0.35}
    returned = filter_components(tracked, fractions)
    classes = [(L.CLASS_TO_LABEL.index(L.MMWHS_LABELS[k]), f) for k, f in fractions.items()]
    for _ in range(4):
        if not any([keep_large_components(fresh, c, f) for c, f in classes]):
            break
    assert torch.equal(tracked, fresh)
    assert np.array_equal(returned, fresh.argmax(0).numpy())
    winners = tracked.argmax(0).numpy()
    for c, f in classes:
        sizes = np.bincount(ndimage.label(winners == c, np.ones((3, 3, 3), bool))[0].ravel())[1:]
        assert len(sizes) >= 1 and (sizes >= f * sizes.max()).all()


def test_component_filter_repeats_until_no_structure_has_a_stray_island():
    from heartmodel.segmentation.infer import filter_components

    lv, ao, pa = (L.CLASS_TO_LABEL.index(v) for v in (L.LV, L.AO, L.PA))
    probs = torch.full((L.N_CLASSES, 24, 24, 24), 0.01)
    probs[0] = 0.5
    probs[lv, 2:10, 2:10, 2:10] = 0.9     # the LV
    probs[ao, 12:22, 2:8, 2:8] = 0.9      # the aorta
    # a small "aorta" part far from both, whose runner-up is LV and whose third choice is PA
    probs[ao, 16:19, 16:19, 16:19] = 0.8
    probs[lv, 16:19, 16:19, 16:19] = 0.7
    probs[pa, 16:19, 16:19, 16:19] = 0.6
    filter_components(probs, {"LV": 1.0, "Ao": 0.35})
    winners = probs.argmax(0)
    assert (winners == lv).sum() == 8 ** 3           # no new LV island
    assert (winners[16:19, 16:19, 16:19] == pa).all()
    assert (winners == ao).sum() == 10 * 6 * 6


class SliceCounter(IntensityOracle):
    def __init__(self):
        super().__init__()
        self.seen = 0

    def forward(self, x):
        self.seen += x.shape[0]
        return super().forward(x)


def test_slices_wholly_beyond_the_scan_are_not_run_and_are_background():
    from heartmodel.segmentation.infer import predict_probabilities

    n = 12
    volume = torch.full((n, n, n), 0.2)            # the scan's edge, repeated beyond it
    scanned = torch.zeros((n, n, n), dtype=torch.bool)
    scanned[3:6] = True                            # the scan covers axial slices 3-5 only
    models = [ViewModel(v, SliceCounter(), n) for v in VIEWS]
    probs = predict_probabilities(volume, models, InferParams(batch_size=5), scanned)
    seen = {vm.view: vm.model.seen for vm in models}
    assert seen == {"axial": 3, "coronal": n, "sagittal": n}
    winners = probs.argmax(0)
    assert (winners[3:6] != 0).all()
    # beyond the scan only the views whose slices cross it voted (2 of 3): still their class
    assert torch.allclose(probs[0, :3], torch.tensor(1.0 / 3))


def test_channels_last_layout_gives_the_probabilities_of_the_default_layout():
    from heartmodel.segmentation.infer import predict_probabilities

    torch.manual_seed(1)
    models = []
    for view in VIEWS:
        model = UNet2D(TINY).eval()
        for p in model.parameters():  # random weights, so classes really differ voxel by voxel
            p.data.normal_(0, 0.5)
        models.append(ViewModel(view, fold_batchnorm(model), 16))
    volume = torch.rand(16, 16, 16) * 2 - 1
    contiguous = predict_probabilities(volume, models, InferParams(channels_last=False))
    channels_last = predict_probabilities(volume, models, InferParams(channels_last=True))
    assert contiguous.std() > 0.01  # the networks are not constant
    assert torch.allclose(contiguous, channels_last, atol=1e-5)
    assert torch.equal(contiguous.argmax(0), channels_last.argmax(0))


def test_heart_cube_holds_the_heart_with_its_margin_and_voxel_floor():
    from heartmodel.segmentation.infer import _cube_geometry, _heart_cube

    located = _cube_geometry(sitk.Image([40] * 3, sitk.sitkFloat32), 40)   # 40 mm cube of 1 mm voxels
    winner = np.zeros((40, 40, 40), np.int64)
    winner[20:30, 5:15, 8:14] = 3                  # the heart [z, y, x], off centre
    winner[2, 37, 37] = 5                          # a speck: not part of it
    cube = _heart_cube(located, winner, margin_mm=2.0, size=16)
    assert cube.GetSize() == (16, 16, 16)
    assert np.isclose(cube.GetSpacing()[0] * 16, 18.0)   # longest side 10 mm + 2 x (2 mm + 2 voxels)
    first = np.asarray(cube.TransformContinuousIndexToPhysicalPoint([-0.5] * 3))
    last = np.asarray(cube.TransformContinuousIndexToPhysicalPoint([15.5] * 3))
    assert (first <= np.array([8, 5, 20]) - 0.5 + 1e-9).all() and (last >= np.array([13, 14, 29]) + 0.5 - 1e-9).all()
    assert (first >= -0.5 - 1e-9).all() and (last <= 39.5 + 1e-9).all()   # inside the located cube
    floored = _heart_cube(located, winner, margin_mm=2.0, size=16, min_voxel_mm=1.5)
    assert np.isclose(floored.GetSpacing()[0], 1.5)
    assert _heart_cube(located, np.zeros_like(winner), 2.0, 16) is None


def _toy_heart_scan(widen: int):
    """A toy heart's labels, a frame `widen` times as wide round it, and its class-encoded network
    volume (what IntensityOracle decodes)."""
    truth = toy_heart_labels(size=(60, 56, 50), spacing=(2.0, 2.0, 2.4), direction=OBLIQUE, seed=3)
    frame = sitk.Image([widen * n for n in truth.GetSize()], sitk.sitkFloat32)
    frame.SetSpacing(truth.GetSpacing())
    frame.SetDirection(truth.GetDirection())
    frame.SetOrigin(truth.TransformContinuousIndexToPhysicalPoint([-(widen - 1) // 2 * n for n in truth.GetSize()]))
    truth = sitk.Resample(truth, frame, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    classes = sitk.GetArrayFromImage(classes_from_mmwhs(truth)).astype(np.float32)
    encoded = sitk.GetImageFromArray(classes / (L.N_CLASSES - 1) * 2.0 - 1.0)
    encoded.CopyInformation(truth)
    network = sitk.Resample(encoded, network_grid(frame, 128), sitk.Transform(), sitk.sitkNearestNeighbor, -1.0)
    return truth, frame, network


def test_a_first_pass_narrows_a_wide_field_of_view_to_the_heart(caplog):
    import logging

    truth, frame, network = _toy_heart_scan(widen=3)   # the heart in a field of view three times as wide
    models = [ViewModel(v, IntensityOracle(), 48) for v in VIEWS]
    b = sitk.GetArrayViewFromImage(truth)
    scores = {}
    for locate in (0, 32):
        with caplog.at_level(logging.INFO, logger="heartmodel.segmentation.infer"):
            out = segment_frame(network, frame, models, InferParams(input_size=0, roi_locate_size=locate,
                                                                    roi_margin_mm=10.0, roi_min_voxel_mm=0.0))
        assert out.GetSize() == frame.GetSize() and out.GetDirection() == frame.GetDirection()
        a = sitk.GetArrayViewFromImage(out)
        scores[locate] = [2 * ((a == v) & (b == v)).sum() / ((a == v).sum() + (b == v).sum()) for v in (L.LV, L.LA, L.AO)]
    assert "heart found by a 32³ first pass" in caplog.text
    # 48³ over the heart's cube instead of the whole (3.7 mm voxels, not 7.5): closer to the truth
    assert min(scores[32]) > 0.85, scores
    assert np.mean(scores[32]) > np.mean(scores[0]) + 0.02, scores


def test_the_second_pass_sees_the_scan_renormalised_over_the_heart_cube():
    models = [ViewModel(v, IntensityOracle(), 48) for v in VIEWS]
    params = InferParams(input_size=0, roi_locate_size=32, roi_margin_mm=10.0, roi_min_voxel_mm=0.0)
    truth, frame, network = _toy_heart_scan(widen=3)
    cubes = []

    def same_scan(cube):
        cubes.append(cube)
        return network

    plain = sitk.GetArrayFromImage(segment_frame(network, frame, models, params))
    renormalised = sitk.GetArrayFromImage(segment_frame(network, frame, models, params, same_scan))
    assert len(cubes) == 1 and cubes[0].GetSpacing()[0] < 0.5 * network.GetSpacing()[0] * 128 / 48   # the heart's cube
    np.testing.assert_array_equal(renormalised, plain)           # same volume back: same labels, same grid
    blank = segment_frame(network, frame, models, params, lambda cube: network * 0.0 - 1.0)
    assert not sitk.GetArrayViewFromImage(blank).any()            # the second pass reads what it returns
    truth, frame, network = _toy_heart_scan(widen=1)             # the heart fills the cube: nothing to renormalise
    segment_frame(network, frame, models, params, same_scan)
    assert len(cubes) == 1


def test_an_input_size_the_unet_cannot_halve_is_a_clear_error():
    from heartmodel.errors import StageError

    models = [ViewModel(v, fold_batchnorm(UNet2D(TINY)), 16) for v in VIEWS]   # 3 levels: multiples of 4
    network = sitk.Image([16] * 3, sitk.sitkFloat32) - 1.0
    with pytest.raises(StageError, match="roi_locate_size 10 is not a multiple of 4"):
        segment_frame(network, network, models, InferParams(input_size=16, roi_locate_size=10))
    with pytest.raises(StageError, match="input_size 18 is not a multiple of 4"):
        segment_frame(network, network, models, InferParams(input_size=18))


class HesitantOracle(IntensityOracle):
    """IntensityOracle, but where the truth is LV the myocardium's logit is a little higher."""

    def forward(self, x):
        logits = super().forward(x)
        lv = logits[:, L.CLASS_TO_LABEL.index(L.LV)] > 0
        logits[:, L.CLASS_TO_LABEL.index(L.LV_MYO)][lv] = 20.0 + 0.2     # softmax ratio e^0.2 = 1.22
        return logits


def test_the_class_prior_of_the_scans_modality_tips_a_hesitant_argmax():
    truth, frame, network = _toy_heart_scan(widen=1)
    models = [ViewModel(v, HesitantOracle(), 64) for v in VIEWS]
    params = InferParams(input_size=0, roi_locate_size=0, component_filter={},
                         class_prior={"CT": {"LV": 1.5}, "MR": {"LA": 2.0}})
    t = sitk.GetArrayViewFromImage(truth) == L.LV

    def lv_dice(modality):
        a = sitk.GetArrayFromImage(segment_frame(network, frame, models, params, modality=modality)) == L.LV
        return 2 * (a & t).sum() / (a.sum() + t.sum())

    assert lv_dice("CT") > 0.9          # x 1.5 beats the myocardium's 1.22
    assert lv_dice("MR") < 0.05         # another modality's prior: the myocardium keeps the LV
    assert lv_dice(None) < 0.05


@pytest.mark.parametrize("prior, message", [({"CT": {"LVV": 1.2}}, "unknown structure 'LVV'"),
                                            ({"CT": {"LV": 0.0}}, "must be > 0")])
def test_a_bad_class_prior_is_a_clear_error(prior, message):
    from heartmodel.errors import StageError
    from heartmodel.segmentation.infer import class_weights
    with pytest.raises(StageError, match=message):
        class_weights(InferParams(class_prior=prior), "CT")
    assert class_weights(InferParams(class_prior=prior), "MR") is None


def test_the_boundary_prior_tips_only_voxels_whose_two_likeliest_classes_are_its_pair():
    truth, frame, network = _toy_heart_scan(widen=1)
    models = [ViewModel(v, HesitantOracle(), 64) for v in VIEWS]   # LV voxels: myocardium 1.22 x LV
    t = sitk.GetArrayViewFromImage(truth) == L.LV

    def lv_dice(prior, modality="CT"):
        params = InferParams(input_size=0, roi_locate_size=0, component_filter={}, class_prior={},
                             boundary_prior=prior)
        a = sitk.GetArrayFromImage(segment_frame(network, frame, models, params, modality=modality)) == L.LV
        return 2 * (a & t).sum() / (a.sum() + t.sum())

    assert lv_dice({"CT": {"LV/LV_myocardium": 1.5}}) > 0.9
    assert lv_dice({"CT": {"LV_myocardium/LV": 1 / 1.5}}) > 0.9     # the same boundary, weighed from its other side
    assert lv_dice({"CT": {"LV/Ao": 1.5}}) < 0.05                   # another pair: those voxels are not its
    assert lv_dice({"CT": {"LV/LV_myocardium": 1.1}}) < 0.05        # too weak to beat 1.22
    assert lv_dice({"MR": {"LV/LV_myocardium": 1.5}}) < 0.05        # another modality's


def test_the_boundary_prior_moves_a_soft_edge_by_the_known_amount():
    """LV's probability sigmoid(-x), Ao's the rest: the edge is where w p_LV = p_Ao, x = ln w."""
    from heartmodel.segmentation.infer import weigh_boundaries
    x = torch.linspace(-5, 5, 101)
    lv, ao, myo = (L.CLASS_TO_LABEL.index(v) for v in (L.LV, L.AO, L.LV_MYO))
    probs = torch.full((L.N_CLASSES, 1, 1, 101), 1e-4)
    probs[lv, 0, 0] = torch.sigmoid(-x)
    probs[ao, 0, 0] = 1 - torch.sigmoid(-x)
    before = probs.clone()
    weigh_boundaries(probs, [(lv, ao, 2.0)])
    edge = x[(probs.argmax(0)[0, 0] == lv).sum()]          # the first voxel beyond the LV
    assert abs(edge - np.log(2.0)) <= 0.1 + 1e-6
    untouched = before.clone()
    untouched[ao, 0, 0] = 1e-4
    untouched[myo, 0, 0] = 1 - torch.sigmoid(-x)               # LV against the myocardium: not the pair
    assert torch.equal(weigh_boundaries(untouched.clone(), [(lv, ao, 2.0)]), untouched)


def test_the_boundary_prior_weighs_exactly_the_voxels_a_full_top_two_finds():
    """Its shortcuts (skip voxels where neither class wins or the lower is below the others' mean) change
    nothing: the same probabilities as weighing every voxel whose two likeliest classes are the pair,
    on unnormalised probabilities (a class prior applied) where the background wins most voxels."""
    from heartmodel.segmentation.infer import weigh_boundaries
    torch.manual_seed(3)
    logits = torch.randn(L.N_CLASSES, 24, 24, 24) * 2
    logits[0] += 2.0
    probs = torch.softmax(logits, 0) * torch.tensor([1.0, 1.3, 1.5, 1.0, 0.8, 1.0, 1.0, 1.0]).view(-1, 1, 1, 1)
    pairs = [(L.class_index("LV"), L.class_index("Ao"), 4.48), (L.class_index("Ao"), 0, 0.5),
             (L.class_index("LV"), L.class_index("LA"), 1.49)]
    expected = probs.clone()
    two = probs.topk(2, dim=0).indices
    for a, b, w in pairs:
        where = ((two[0] == a) & (two[1] == b)) | ((two[0] == b) & (two[1] == a))
        assert where.sum() > 20    # each pair has voxels to weigh
        expected[a][where] *= w
    assert torch.equal(weigh_boundaries(probs.clone(), pairs), expected)


def test_the_boundary_prior_names_the_background_and_moves_its_edge():
    """Ao's probability sigmoid(-x), the background's the rest: weight 0.5 on Ao puts the edge at x = ln 0.5;
    the schema takes the name and refuses others."""
    from pathlib import Path

    import jsonschema
    import yaml

    from heartmodel.segmentation.infer import boundary_weights, weigh_boundaries
    ao = L.class_index("Ao")
    pairs = boundary_weights(InferParams(boundary_prior={"MR": {"Ao/background": 0.5}}), "MR")
    assert pairs == [(ao, 0, 0.5)]
    x = torch.linspace(-5, 5, 101)
    probs = torch.full((L.N_CLASSES, 1, 1, 101), 1e-4)
    probs[ao, 0, 0] = torch.sigmoid(-x)
    probs[0, 0, 0] = 1 - torch.sigmoid(-x)
    weigh_boundaries(probs, pairs)
    edge = x[(probs.argmax(0)[0, 0] == ao).sum()]
    assert abs(edge - np.log(0.5)) <= 0.1 + 1e-6

    schema = yaml.safe_load((Path(__file__).parents[1] / "config" / "config.schema.yaml").read_text())
    prior_schema = schema["properties"]["segmentation"]["properties"]["boundary_prior"]
    jsonschema.validate({"MR": {"Ao/background": 0.5}}, prior_schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"MR": {"Ao/bg": 0.5}}, prior_schema)


@pytest.mark.parametrize("prior, message", [({"CT": {"LV-Ao": 1.2}}, "not a pair"),
                                            ({"CT": {"LV/LVV": 1.2}}, "not a pair"),
                                            ({"CT": {"LV/LV": 1.2}}, "not a pair"),
                                            ({"CT": {"background/background": 1.2}}, "not a pair"),
                                            ({"CT": {"LV/Ao": 0.0}}, "must be > 0"),
                                            ({"CT": {"LV/Ao": 1.2, "Ao/LV": 0.8}}, "given twice")])
def test_a_bad_boundary_prior_is_a_clear_error(prior, message):
    from heartmodel.errors import StageError
    from heartmodel.segmentation.infer import boundary_weights
    with pytest.raises(StageError, match=message):
        boundary_weights(InferParams(boundary_prior=prior), "CT")
    assert boundary_weights(InferParams(boundary_prior=prior), "MR") == []


def _cube_grid(origin, spacing=1.5, size=12, direction=OBLIQUE):
    grid = sitk.Image([size] * 3, sitk.sitkUInt8)
    grid.SetOrigin(origin)
    grid.SetSpacing([spacing] * 3)
    grid.SetDirection(direction.flatten().tolist())
    return grid


def _two_class_probs(p_first: np.ndarray) -> torch.Tensor:
    """(N_CLASSES, z, y, x): class 1 with p_first, class 2 the rest, others 0."""
    probs = torch.zeros((L.N_CLASSES, *p_first.shape))
    probs[1], probs[2] = torch.from_numpy(p_first), torch.from_numpy(1.0 - p_first)
    return probs


def test_temporal_fusion_flips_hesitant_voxels_only_and_keeps_the_sum():
    from heartmodel.segmentation.infer import fuse_over_time
    grid = _cube_grid((3.0, -2.0, 5.0))
    p = np.full((12, 12, 12), 0.8, np.float32)      # confident class 1 ...
    p[:, :, :6] = 0.55                               # ... and hesitant class 1 on one half
    probs = _two_class_probs(p)
    neighbour = _two_class_probs(np.zeros_like(p))   # both neighbours: class 2 everywhere
    fused = fuse_over_time(probs.clone(), grid, [(neighbour, grid), (neighbour, grid)], 0.15)
    winner = fused.argmax(0).numpy()
    assert (winner[:, :, 6:] == 1).all() and (winner[:, :, :6] == 2).all()
    assert torch.allclose(fused.sum(0), torch.ones(12, 12, 12), atol=1e-5)
    assert fuse_over_time(probs, grid, [(neighbour, grid)] * 2, 0.0) is probs


def test_temporal_fusion_reads_a_neighbour_on_its_own_cube_in_physical_space():
    from heartmodel.segmentation.infer import fuse_over_time
    grid = _cube_grid((3.0, -2.0, 5.0))
    shift = 3   # the neighbour's cube starts 3 voxels further along the grid's first axis
    origin = grid.TransformIndexToPhysicalPoint((shift, 0, 0))
    other_grid = _cube_grid(origin)
    x = np.arange(12, dtype=np.float32)
    ramp = np.broadcast_to(x / 20.0, (12, 12, 12)).copy()      # varies along the first (x) axis
    probs = _two_class_probs(np.full((12, 12, 12), 0.5, np.float32))
    fused = fuse_over_time(probs.clone(), grid, [(_two_class_probs(ramp), other_grid)], 0.25)
    # where the neighbour's cube reaches (x >= 3): its value at the same point, i.e. its index x - 3
    expected = 0.75 * 0.5 + 0.25 * (x[shift:] - shift) / 20.0
    assert np.allclose(fused[1, 6, 6, shift:].numpy(), expected, atol=1e-5)
    assert np.allclose(fused[1, 6, 6, :shift].numpy(), 0.5, atol=1e-6)   # beyond it: the frame's own


def test_temporal_fusion_weight_that_outweighs_the_frame_is_a_clear_error():
    from heartmodel.errors import StageError
    from heartmodel.segmentation.infer import fuse_over_time
    grid = _cube_grid((0.0, 0.0, 0.0))
    probs = _two_class_probs(np.full((12, 12, 12), 0.5, np.float32))
    with pytest.raises(StageError, match="must be < 1"):
        fuse_over_time(probs, grid, [(probs, grid)] * 2, 0.5)


def test_fused_files_give_a_hesitant_frame_its_neighbours_lv_on_the_frame_grid(tmp_path):
    from heartmodel.segmentation.infer import fuse_files, save_probabilities
    truth, frame, network = _toy_heart_scan(widen=1)     # oblique, anisotropic frame
    params = InferParams(input_size=0, roi_locate_size=0, temporal_fusion=0.15)
    t = sitk.GetArrayViewFromImage(truth) == L.LV
    paths, direct = [], []
    for name, oracle in (("hesitant", HesitantOracle()), ("sure", IntensityOracle())):
        kept = {}
        direct.append(segment_frame(network, frame, [ViewModel(v, oracle, 64) for v in VIEWS], params, keep=kept))
        paths.append(tmp_path / f"{name}.npz")
        save_probabilities(paths[-1], kept["probabilities"], kept["grid"], kept["fine_spacing"])
    frame_path = tmp_path / "frame.nii.gz"
    sitk.WriteImage(frame, str(frame_path))

    def lv_dice(image):
        a = sitk.GetArrayViewFromImage(image) == L.LV
        return 2 * (a & t).sum() / (a.sum() + t.sum())

    alone = fuse_files([paths[0]], frame_path, tmp_path / "alone.nii.gz", params)
    fused = fuse_files([paths[0], paths[1], paths[1]], frame_path, tmp_path / "fused.nii.gz", params)
    written = sitk.ReadImage(str(tmp_path / "fused.nii.gz"))
    assert written.GetSize() == frame.GetSize() and np.allclose(written.GetDirection(), frame.GetDirection())
    assert np.array_equal(sitk.GetArrayViewFromImage(written), sitk.GetArrayViewFromImage(fused))
    # no neighbour: the frame's own labels, as segment_frame gave them
    same = sitk.GetArrayViewFromImage(alone) == sitk.GetArrayViewFromImage(direct[0])
    assert same.mean() > 0.999
    assert lv_dice(direct[0]) < 0.05 and lv_dice(direct[1]) > 0.9
    assert lv_dice(fused) > 0.9           # 0.7 x 0.45 + 0.3 x 1 beats the myocardium's 0.7 x 0.55


def test_no_first_pass_when_the_whole_cube_is_already_as_fine_as_a_heart_cube_may_be(monkeypatch, caplog):
    import logging

    from heartmodel.segmentation import infer

    truth, frame, network = _toy_heart_scan(widen=1)
    models = [ViewModel(v, IntensityOracle(), 48) for v in VIEWS]
    passes = []
    segment_cube = infer._segment_cube

    def counted(oriented, grid, *args, **kwargs):
        passes.append(grid.GetSize()[0])
        return segment_cube(oriented, grid, *args, **kwargs)

    monkeypatch.setattr(infer, "_segment_cube", counted)
    voxel = network.GetSpacing()[0] * network.GetSize()[0] / 48      # the whole cube's at 48³
    labels = {}
    for name, locate, min_voxel in (("none", 0, 0.0), ("floored", 32, voxel * 1.01), ("run", 32, voxel * 0.99)):
        passes.clear()
        with caplog.at_level(logging.INFO, logger="heartmodel.segmentation.infer"):
            out = segment_frame(network, frame, models, InferParams(input_size=0, roi_locate_size=locate,
                                                                    roi_margin_mm=10.0, roi_min_voxel_mm=min_voxel))
        labels[name] = (sitk.GetArrayFromImage(out), list(passes))
    assert labels["none"][1] == [48] and labels["floored"][1] == [48] and labels["run"][1] == [32, 48]
    assert "no 32³ first pass" in caplog.text and "fills the cube" in caplog.text
    for name in ("floored", "run"):    # the same labels: a first pass here can only choose the whole cube
        np.testing.assert_array_equal(labels[name][0], labels["none"][0])


def test_phantom_outflow_tract_range_is_drawn_last_and_reaches_the_training_settings():
    from dataclasses import replace

    from heartmodel.segmentation.sources import random_phantom_params
    from heartmodel.segmentation.train import _apply_overrides

    flat = random_phantom_params(np.random.default_rng(5), "CT", 2)
    raised = random_phantom_params(np.random.default_rng(5), "CT", 2, lvot_mm=(1.5, 4.0))
    assert flat.lvot_mm == 0.0 and 1.5 <= raised.lvot_mm <= 4.0
    assert replace(raised, lvot_mm=0.0) == flat      # every other draw as before: old phantom seeds keep their anatomy
    assert TrainParams.from_config({"phantom_lvot_mm": [1.5, 4.0]}).phantom_lvot_mm == (1.5, 4.0)
    assert _apply_overrides(TrainParams(), ["phantom_lvot_mm=[2, 3]"]).phantom_lvot_mm == (2, 3)


class NormalHeartOracle(IntensityOracle):
    """IntensityOracle that is sure only of slices showing a normal heart: in axial and coronal
    slices (their last axis is the patient's x, to the left) an LV clearly to the right of the RV gets
    weak logits, as networks trained on normal hearts only would be unsure of it."""

    def forward(self, x):
        logits = super().forward(x)
        classes = logits.argmax(1)
        columns = torch.arange(x.shape[-1], dtype=torch.float32)
        for i in range(len(x)):
            lv, rv = (classes[i] == L.class_index("LV")), (classes[i] == L.class_index("RV"))
            if self.shows_x and lv.any() and rv.any() and columns[lv.nonzero()[:, 1]].mean() < \
                    columns[rv.nonzero()[:, 1]].mean() - 3:
                logits[i] = logits[i] / 40.0
        return logits

    def __init__(self, view):
        super().__init__()
        self.shows_x = view in ("axial", "coronal")


def _mirrored_scan(truth: sitk.Image, frame: sitk.Image):
    """The toy scan with the patient's left and right swapped: its labels mirrored in physical space."""
    from heartmodel.phantom.from_labels import flip_patient_axes

    mirrored = flip_patient_axes(truth, "x")
    classes = sitk.GetArrayFromImage(classes_from_mmwhs(mirrored)).astype(np.float32)
    encoded = sitk.GetImageFromArray(classes / (L.N_CLASSES - 1) * 2.0 - 1.0)
    encoded.CopyInformation(mirrored)
    return mirrored, sitk.Resample(encoded, network_grid(frame, 128), sitk.Transform(), sitk.sitkNearestNeighbor, -1.0)


# 32: decided by the first pass; 16: too coarse to find the RV, so the second pass decides; 0: one pass only
@pytest.mark.parametrize("locate", [32, 16, 0])
def test_a_mirrored_heart_is_segmented_through_its_mirror_and_its_labels_come_back_in_place(locate, caplog):
    import logging

    from heartmodel.heart_pose import right_offset_mm

    truth, frame, _ = _toy_heart_scan(widen=2)
    mirrored, network = _mirrored_scan(truth, frame)
    labels = sitk.GetArrayViewFromImage(mirrored)
    assert right_offset_mm(labels == L.LV, labels == L.RV, mirrored) > 20.0      # the LV now on the right
    results = {}
    for arm, oracle, above in (("mirror", NormalHeartOracle, POSE), ("never", NormalHeartOracle, None),
                               ("sure", lambda view: IntensityOracle(), None)):
        models = [ViewModel(v, oracle(v), 48) for v in VIEWS]
        params = InferParams(input_size=0, roi_locate_size=locate, roi_margin_mm=10.0, roi_min_voxel_mm=0.0,
                             pose_check=above)
        keep = {}
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="heartmodel.segmentation.infer"):
            out = segment_frame(network, frame, models, params, keep=keep)
        assert out.GetSize() == frame.GetSize() and out.GetDirection() == frame.GetDirection()
        results[arm] = (keep["flips"], sitk.GetArrayFromImage(out), caplog.text)
    flips, labels_out, text = results["mirror"]
    assert flips == "x" and "surer of the scan flipped left to right" in text
    assert ("the first pass cannot tell how the heart lies" in text) == (locate == 16)
    assert not results["never"][0] and "flipped" not in results["never"][2]
    # the mirror's labels, mirrored back, are those of an oracle sure of either side: exactly, where both
    # place the heart's cube alike (at 16³ the unsure first pass places it a little differently)
    if locate == 16:
        assert (labels_out != results["sure"][1]).mean() < 1e-4
    else:
        np.testing.assert_array_equal(labels_out, results["sure"][1])
    assert (results["never"][1] != labels_out).any()             # the unsure networks' own labels differ
    a, b = labels_out, labels
    for value in (L.LV, L.LA, L.RV):      # in place on the mirrored truth (the toy's thin aorta is coarse at 48³)
        assert 2 * ((a == value) & (b == value)).sum() / ((a == value).sum() + (b == value).sum()) > 0.85


def test_a_normal_heart_is_never_segmented_through_its_mirror(caplog):
    import logging

    truth, frame, network = _toy_heart_scan(widen=2)
    models = [ViewModel(v, NormalHeartOracle(v), 48) for v in VIEWS]
    params = InferParams(input_size=0, roi_locate_size=32, roi_margin_mm=10.0, roi_min_voxel_mm=0.0)
    keep = {}
    with caplog.at_level(logging.INFO, logger="heartmodel.segmentation.infer"):
        segment_frame(network, frame, models, params, keep=keep)
    assert not keep["flips"] and "flipped" not in caplog.text


POSE = {"lv_right_of_rv_mm": 0.0, "la_in_front_of_lv_mm": 0.0, "la_below_lv_mm": 0.0}


def _pose_labels(axes: str = "") -> tuple[np.ndarray, sitk.Image]:
    """Class blocks of a normal heart (LV left of the RV, the LA behind and above the LV) on a 2 mm grid in
    patient axes, flipped along `axes`."""
    grid = sitk.Image([20, 20, 20], sitk.sitkUInt8)
    grid.SetSpacing([2.0, 2.0, 2.0])
    winner = np.zeros((20, 20, 20), np.int64)                 # (z, y, x): z up, y to the back, x to the left
    winner[2:9, 2:9, 12:19] = L.class_index("LV")
    winner[2:9, 2:9, 2:9] = L.class_index("RV")
    winner[12:19, 12:19, 12:19] = L.class_index("LA")
    for axis in axes:
        winner = np.flip(winner, "zyx".index(axis))
    return winner.copy(), grid


def test_heart_pose_finds_the_reversed_axes_and_says_what_it_cannot_measure():
    from heartmodel.heart_pose import reversed_axes

    for axes in ("", "x", "y", "z", "xz", "xyz"):
        winner, grid = _pose_labels(axes)
        masks = {name: winner == L.class_index(name) for name in ("LV", "RV", "LA")}
        found, reasons, measured = reversed_axes(masks, grid, POSE)
        assert found == axes and len(reasons) == len(axes) and measured
        assert reversed_axes(masks, grid, {})[0] == "" and reversed_axes(masks, grid, {"la_below_lv_mm": None})[0] == ""
    winner, grid = _pose_labels("y")
    masks = {name: winner == L.class_index(name) for name in ("LV", "RV", "LA")}
    assert reversed_axes(masks, grid, {**POSE, "la_in_front_of_lv_mm": 40.0})[0] == ""      # 20 mm in front only
    assert "the LA lies 20 mm in front of the LV" in reversed_axes(masks, grid, POSE)[1][0]
    masks["LA"][:] = False                                                            # no LA: two cues unmeasured
    assert reversed_axes(masks, grid, POSE) == ("", [], False)
    assert reversed_axes(masks, grid, {"lv_right_of_rv_mm": 0.0})[2]


def test_the_flip_is_kept_only_where_the_networks_are_surer_of_it(caplog):
    import logging

    from heartmodel.segmentation.infer import flip_if_surer, heart_confidence

    def probs_of(winner, share):
        probs = torch.full((L.N_CLASSES,) + winner.shape, (1 - share) / (L.N_CLASSES - 1))
        probs.scatter_(0, torch.from_numpy(winner)[None], share)
        return probs

    winner, grid = _pose_labels("z")                      # slices stacked in reverse
    assert heart_confidence(probs_of(winner, 0.6), winner) == pytest.approx(0.6)
    assert heart_confidence(probs_of(winner, 0.6) * 3.0, winner) == pytest.approx(0.6)   # a share, whatever the priors
    for own, flipped, kept in ((0.6, 0.9, True), (0.9, 0.6, False)):
        calls = []

        def segment(flips):
            calls.append(flips)
            return probs_of(winner, flipped if flips else own), winner

        caplog.clear()
        with caplog.at_level(logging.INFO, logger="heartmodel.segmentation.infer"):
            probs, _, used, decided = flip_if_surer(segment, grid, POSE)
        assert calls == ["", "z"] and used == ("z" if kept else "") and decided
        assert ("flipped top to bottom" in caplog.text) and ("the LA lies 20 mm below the LV" in caplog.text)
        assert heart_confidence(probs, winner) == pytest.approx(max(own, flipped) if kept else own)
        calls.clear()
        assert flip_if_surer(segment, grid, None)[2] == "" and calls == [""]
        assert flip_if_surer(segment, grid, {**POSE, "la_below_lv_mm": 25.0})[2] == "" and calls == ["", ""]
    normal, grid = _pose_labels()
    calls.clear()
    assert flip_if_surer(lambda f: (calls.append(f), (probs_of(normal, 0.5), normal))[1], grid, POSE)[2:] == ("", True)
    assert calls == [""]
    no_rv = np.where(normal == L.class_index("RV"), 0, normal)          # the side cannot be told: undecided
    calls.clear()
    assert flip_if_surer(lambda f: (calls.append(f), (probs_of(no_rv, 0.5), no_rv))[1], grid, POSE)[2:] == ("", False)
    assert calls == [""]
    with pytest.raises(StageError, match="unknown keys"):
        flip_if_surer(lambda f: (probs_of(normal, 0.5), normal), grid, {"lv_left_of_rv_mm": 0.0})
