"""The synthetic cardiac phantom: anatomy topology, volumes, motion, imaging, files, demo cohort."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage

from heartmodel import labels as L
from heartmodel.phantom import PhantomParams, generate_phantom, make_demo_cohort, write_phantom_case

# coarse grid with the default field of view (~168 x 168 x 156 mm), oblique and anisotropic
SMALL = dict(size=(84, 84, 52), spacing_mm=(2.2, 2.2, 3.0))


@pytest.fixture(scope="module")
def ct_case():
    return generate_phantom(PhantomParams(n_frames=10, **SMALL), seed=3)


@pytest.fixture(scope="module")
def written(ct_case, tmp_path_factory):
    root = tmp_path_factory.mktemp("phantom")
    files = write_phantom_case(ct_case, root / "case", root / "truth", layout="frames")
    return root, files


def arrays(images):
    return [sitk.GetArrayFromImage(im) for im in images]


def touching(arr: np.ndarray, a: int, b: int) -> int:
    """Number of face-neighbour voxel pairs with labels a and b."""
    count = 0
    for ax in range(3):
        lo = np.take(arr, range(arr.shape[ax] - 1), ax)
        hi = np.take(arr, range(1, arr.shape[ax]), ax)
        count += int(np.count_nonzero(((lo == a) & (hi == b)) | ((lo == b) & (hi == a))))
    return count


def lv_volume_ml(label_image: sitk.Image) -> float:
    arr = sitk.GetArrayViewFromImage(label_image)
    return float(np.count_nonzero(arr == L.LV)) * float(np.prod(label_image.GetSpacing())) / 1000.0


def physical(image: sitk.Image, mask: np.ndarray) -> np.ndarray:
    idx = np.argwhere(mask)[:, ::-1].astype(float)
    d = np.asarray(image.GetDirection()).reshape(3, 3) * np.asarray(image.GetSpacing())
    return idx @ d.T + np.asarray(image.GetOrigin())


def test_every_label_present_once_connected(ct_case):
    es = ct_case.truth["es_frame"]
    for frame in (0, es):
        arr = sitk.GetArrayFromImage(ct_case.labels[frame])
        assert set(np.unique(arr)) == {0, *L.MMWHS_LABELS.values()}
        for name, value in L.MMWHS_LABELS.items():
            n = ndimage.label(arr == value)[1]     # face connectivity
            assert n == 1, f"frame {frame}: {name} has {n} components"


def test_chambers_share_boundaries_every_frame(ct_case):
    for frame, arr in enumerate(arrays(ct_case.labels)):
        for a, b in ((L.LV, L.LA), (L.LV, L.AO), (L.LA, L.AO), (L.RV, L.PA), (L.LA, L.RA), (L.RV, L.LV_MYO)):
            assert touching(arr, a, b) > 0, f"frame {frame}: {a}/{b} do not touch"
        # the LV blood pool only meets myocardium, LA and aorta (the base is closed elsewhere)
        assert touching(arr, L.LV, 0) == 0 and touching(arr, L.LV, L.RV) == 0


def test_openings_have_the_planned_widths():
    p = PhantomParams(n_frames=1, size=(120, 120, 80), spacing_mm=(1.4, 1.4, 2.0))
    case = generate_phantom(p, seed=1)
    arr = sitk.GetArrayFromImage(case.labels[0])
    lv = arr == L.LV
    for other, expected in ((L.LA, p.mitral_diameter_mm), (L.AO, p.aortic_diameter_mm)):
        near = ndimage.binary_dilation(arr == other, ndimage.generate_binary_structure(3, 1))
        pts = physical(case.labels[0], lv & near)
        centred = pts - pts.mean(axis=0)
        extent = np.ptp(centred @ np.linalg.svd(centred, full_matrices=False)[2].T, axis=0)
        assert abs(extent[0] - expected) < 4.0 and abs(extent[1] - expected) < 4.0
        assert extent[2] < 4.0                       # a flat opening (one voxel layer)
    frame = case.truth["frames"][0]
    assert frame["mitral_diameter_mm"] == pytest.approx(p.mitral_diameter_mm)
    centre = physical(case.labels[0], lv & ndimage.binary_dilation(arr == L.LA)).mean(axis=0)
    assert np.linalg.norm(centre - frame["mitral_center_mm"]) < 2.5


def test_volumes_from_written_label_files(ct_case, written):
    root, _ = written
    files = sorted((root / "truth" / "labels").glob("frame*.nii.gz"))
    assert [f.name for f in files] == [f"frame{k:02d}.nii.gz" for k in range(10)]
    volumes = [lv_volume_ml(sitk.ReadImage(str(f))) for f in files]
    edv, esv = max(volumes), min(volumes)
    assert int(np.argmax(volumes)) == 0
    assert 110.0 <= edv <= 160.0
    assert 0.50 <= (edv - esv) / edv <= 0.65
    assert volumes == pytest.approx(ct_case.lv_volume_ml, rel=1e-9)
    # voxelisation stays close to the continuous shape
    assert volumes == pytest.approx(ct_case.truth["lv_volume_continuous_ml"], rel=0.04)
    truth = json.loads((root / "truth" / "truth.json").read_text(encoding="utf-8"))
    assert truth["edv_ml"] == pytest.approx(edv) and truth["ef"] == pytest.approx((edv - esv) / edv)
    assert truth["seed"] == 3 and truth["params"]["n_frames"] == 10


def test_volume_curve_is_physiological(ct_case):
    v = np.asarray(ct_case.truth["lv_volume_continuous_ml"])
    es = int(np.argmin(v))
    assert 2 <= es <= 4                               # ejection takes about a third of the cycle
    assert np.all(np.diff(v[: es + 1]) < 0)           # volume falls through systole
    assert v[es + 2] - v[es] > 0.5 * (v[0] - v[es])   # rapid early filling
    assert v[-1] < v[0] and v[-1] > v[-3]             # atrial kick completes the filling


def test_written_geometry_is_oblique_anisotropic_and_shared(ct_case, written):
    root, files = written
    assert [f.name for f in files] == [f"phase{k:02d}.nii.gz" for k in range(10)]
    image = sitk.ReadImage(str(files[3]))
    label = sitk.ReadImage(str(root / "truth" / "labels" / "frame03.nii.gz"))
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    assert np.abs(direction - np.eye(3)).max() > 0.2
    assert np.allclose(direction @ direction.T, np.eye(3), atol=1e-6)
    assert len(set(np.round(image.GetSpacing(), 4))) > 1
    assert image.GetSize() == label.GetSize()
    assert np.allclose(image.GetOrigin(), label.GetOrigin()) and np.allclose(image.GetDirection(), label.GetDirection())
    assert np.allclose(image.GetSpacing(), label.GetSpacing())
    assert image.GetPixelID() == sitk.sitkInt16 and label.GetPixelID() in (sitk.sitkUInt8, sitk.sitkUInt16)
    assert np.array_equal(sitk.GetArrayFromImage(label), sitk.GetArrayFromImage(ct_case.labels[3]))


def test_base_moves_towards_fixed_apex(ct_case):
    labels = ct_case.labels
    ed = physical(labels[0], sitk.GetArrayFromImage(labels[0]) == L.LV)
    centred = ed - ed.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    base_dir = np.asarray(ct_case.truth["frames"][0]["mitral_normal"])
    axis = axis if axis @ base_dir > 0 else -axis
    assert axis @ base_dir > 0.95                     # the long axis is what the truth says
    apex, base = [], []
    for lab in labels:
        mask = sitk.GetArrayFromImage(lab) == L.LV
        myo = sitk.GetArrayFromImage(lab) == L.LV_MYO
        proj = physical(lab, mask) @ axis
        apex.append(np.percentile(physical(lab, mask | myo) @ axis, 0.1))
        base.append(proj.max())
    apex, base = np.asarray(apex), np.asarray(base)
    es = ct_case.truth["es_frame"]
    assert np.ptp(apex) < 3.5                          # within about a voxel
    assert 8.0 < base[0] - base[es] < 16.0
    truth_apex = np.array([f["apex_mm"] for f in ct_case.truth["frames"]])
    assert np.ptp(truth_apex, axis=0).max() < 1e-9


def test_true_displacement_moves_ed_blood_into_frame_blood(ct_case):
    es = ct_case.truth["es_frame"]
    ed_lab, es_lab = ct_case.labels[0], ct_case.labels[es]
    pts = physical(ed_lab, sitk.GetArrayFromImage(ed_lab) == L.LV)
    moved = pts + ct_case.displacement(pts, es)
    idx = np.array([es_lab.TransformPhysicalPointToIndex(p.tolist()) for p in moved[::7]])
    arr = sitk.GetArrayFromImage(es_lab)
    hits = arr[idx[:, 2], idx[:, 1], idx[:, 0]] == L.LV
    assert hits.mean() > 0.93
    assert np.allclose(ct_case.displacement(pts[:50], 0), 0.0)
    # the base plane descends by the reported amount
    frame = ct_case.truth["frames"][es]
    assert 10.0 <= frame["base_descent_mm"] <= 13.0


def test_same_seed_same_output_other_seed_other_noise():
    p = PhantomParams(n_frames=2, size=(40, 40, 26), spacing_mm=(4.2, 4.2, 6.0))
    a, b, c = generate_phantom(p, seed=5), generate_phantom(p, seed=5), generate_phantom(p, seed=6)
    for x, y in zip(arrays(a.images + a.labels), arrays(b.images + b.labels)):
        assert np.array_equal(x, y)
    assert a.truth["lv_volume_ml"] == b.truth["lv_volume_ml"]
    assert not np.array_equal(arrays(a.images)[0], arrays(c.images)[0])


def median_in(image: sitk.Image, label: sitk.Image, value: int) -> float:
    inner = ndimage.binary_erosion(sitk.GetArrayFromImage(label) == value, iterations=1)
    return float(np.median(sitk.GetArrayFromImage(image)[inner]))


def test_ct_and_mr_intensities(ct_case):
    image, label = ct_case.images[0], ct_case.labels[0]
    assert image.GetPixelID() == sitk.sitkInt16
    assert 300 <= median_in(image, label, L.LV) <= 450
    assert 60 <= median_in(image, label, L.LV_MYO) <= 140
    arr = sitk.GetArrayFromImage(image)
    assert arr.min() <= -900 and np.percentile(arr, 99.9) >= 400    # air/lung and bone/blood present
    mr = generate_phantom(PhantomParams(n_frames=1, contrast="MR", **SMALL), seed=3)
    image, label = mr.images[0], mr.labels[0]
    assert image.GetPixelID() == sitk.sitkFloat32
    marr = sitk.GetArrayFromImage(image)
    assert marr.min() >= 0.0 and marr.max() < 2000.0
    blood, myo = median_in(image, label, L.LV), median_in(image, label, L.LV_MYO)
    assert blood > 2.5 * myo                          # bright-blood bSSFP contrast
    assert np.percentile(marr, 5) < 150                # dark lungs and air


def test_truncated_fov_cuts_the_aorta():
    p = PhantomParams(n_frames=1, **SMALL)
    full = generate_phantom(p, seed=2)
    cut = generate_phantom(replace(p, fov_truncate_aorta=True, truncate_aorta_at_mm=30.0), seed=2)
    label = cut.labels[0]
    arr = sitk.GetArrayFromImage(label)
    axis = int(np.argmax(np.abs(np.asarray(label.GetDirection()).reshape(3, 3)[2])))
    up = np.asarray(label.GetDirection()).reshape(3, 3)[2, axis] > 0
    top = np.take(arr, -1 if up else 0, axis=2 - axis)
    assert np.count_nonzero(top == L.AO) > 20                     # the aorta leaves through the top
    arch = cut.anatomy.landmarks["arch_top"]
    index = np.asarray(label.TransformPhysicalPointToContinuousIndex(arch.tolist()))
    assert np.any(index < -0.5) or np.any(index > np.asarray(label.GetSize()) - 0.5)
    assert cut.truth["label_volumes_ml"][0]["Ao"] < 0.7 * full.truth["label_volumes_ml"][0]["Ao"]
    assert cut.truth["lv_volume_ml"][0] == pytest.approx(full.truth["lv_volume_ml"][0], rel=0.03)
    assert cut.truth["aorta_truncated"]


def test_write_layouts(tmp_path):
    case = generate_phantom(PhantomParams(n_frames=3, size=(40, 40, 26), spacing_mm=(4.2, 4.2, 6.0)), seed=0)
    write_phantom_case(case, tmp_path / "four", tmp_path / "t4", layout="4d")
    image = sitk.ReadImage(str(tmp_path / "four" / "image.nii.gz"))
    assert image.GetDimension() == 4 and image.GetSize()[3] == 3
    write_phantom_case(case, tmp_path / "one", tmp_path / "t1", layout="single", label_in_case=True)
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["image.nii.gz", "image_label.nii.gz"]
    assert [p.name for p in (tmp_path / "t1" / "labels").iterdir()] == ["frame00.nii.gz"]
    write_phantom_case(case, tmp_path / "frames", None, layout="frames", label_in_case=True)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        f"phase{k:02d}{suffix}.nii.gz" for k in range(3) for suffix in ("", "_label")]
    label = sitk.ReadImage(str(tmp_path / "frames" / "phase02_label.nii.gz"))
    assert np.array_equal(sitk.GetArrayFromImage(label), sitk.GetArrayFromImage(case.labels[2]))
    with pytest.raises(ValueError):
        write_phantom_case(case, tmp_path / "x", None, layout="movie")


def test_demo_cohort_layout(tmp_path):
    summary = make_demo_cohort(tmp_path / "cohort", tmp_path / "truth", seed=7, coarsen=3.0)
    cohort = tmp_path / "cohort"
    assert sorted(p.name for p in cohort.iterdir()) == ["demo_ct_cycle", "demo_ct_labels", "demo_mr_single"]
    assert sorted(p.name for p in (cohort / "demo_ct_cycle").iterdir()) == sorted(
        f"phase{k}.nii.gz" for k in range(10))
    mr_files = sorted(p.name for p in (cohort / "demo_mr_single").iterdir())
    assert mr_files[0] == "slice0000.dcm" and all(f.endswith(".dcm") for f in mr_files)
    assert sorted(p.name for p in (cohort / "demo_ct_labels").iterdir()) == ["image.nii.gz", "image_label.nii.gz"]
    for name in summary:
        truth = json.loads((tmp_path / "truth" / name / "truth.json").read_text(encoding="utf-8"))
        assert 100.0 < truth["edv_ml"] < 170.0
        assert (truth["ef"] is None) == (truth["n_frames"] == 1)
    # the cohort reads back as the pipeline sees it: modality, frames, label-map import, geometry
    from heartmodel.cohort import discover_cohort
    from heartmodel.imageio import read_image
    cases, problems = discover_cohort(cohort)
    assert not problems and set(cases) == set(summary)
    assert cases["demo_mr_single"].modality == "MR" and cases["demo_ct_cycle"].modality == "CT"
    assert cases["demo_ct_cycle"].frames == [f"{k:02d}" for k in range(10)]
    assert cases["demo_ct_labels"].has_label_maps and not cases["demo_ct_cycle"].has_label_maps
    mr = read_image(cohort / "demo_mr_single")
    truth_label = sitk.ReadImage(str(tmp_path / "truth" / "demo_mr_single" / "labels" / "frame00.nii.gz"))
    assert mr.GetSize() == truth_label.GetSize()
    assert np.allclose(mr.GetOrigin(), truth_label.GetOrigin(), atol=1e-3)
    assert np.allclose(mr.GetDirection(), truth_label.GetDirection(), atol=1e-5)
    assert np.allclose(mr.GetSpacing(), truth_label.GetSpacing(), atol=1e-4)
    assert not list(tmp_path.glob(".*partial*"))           # staging folders are gone
    assert 0.5 <= summary["demo_ct_cycle"]["ef"] <= 0.65
    mr = json.loads((tmp_path / "truth" / "demo_mr_single" / "truth.json").read_text(encoding="utf-8"))
    ct = json.loads((tmp_path / "truth" / "demo_ct_cycle" / "truth.json").read_text(encoding="utf-8"))
    assert mr["params"]["contrast"] == "MR" and mr["grid"]["direction"] != ct["grid"]["direction"]


def valve_heights(label: sitk.Image) -> dict:
    """scripts/measure_valve_heights.py's measure (the model card's table)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "measure_valve_heights.py"
    spec = importlib.util.spec_from_file_location("measure_valve_heights_cli", path)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli.valve_heights(label)


def test_outflow_tract_raises_the_aortic_valve_above_the_mitral_one():
    """`lvot_mm`: the aorta's root below the raised valve becomes LV; nothing else changes."""
    params = PhantomParams(n_frames=1, size=(96, 96, 64), spacing_mm=(1.6, 1.6, 2.0))
    flat, raised = (generate_phantom(replace(params, lvot_mm=v), seed=4) for v in (0.0, 3.0))
    a, b = (sitk.GetArrayFromImage(c.labels[0]) for c in (flat, raised))
    changed = a != b
    assert changed.any() and np.all(a[changed] == L.AO) and np.all(b[changed] == L.LV)
    ml = np.prod(params.spacing_mm) / 1000.0
    assert 0.3 < changed.sum() * ml < 3.0      # a disc of the root ~3 mm deep, not the whole aorta

    # along the LV axis the LV/Ao boundary now lies ~3 mm (less the root's tilt) above the LV/LA one, and tilted
    rise = [valve_heights(c.labels[0]) for c in (flat, raised)]
    assert abs(rise[0]["ao_above_la_mm"]) < 1.5 and 1.5 < rise[1]["ao_above_la_mm"] - rise[0]["ao_above_la_mm"] < 4.0
    assert rise[0]["ao_height_sd_mm"] < 1.0 < rise[1]["ao_height_sd_mm"], rise
    t0, t1 = flat.truth["frames"][0], raised.truth["frames"][0]
    # the truth's aortic valve moves up the root with it, tilted from the LV axis
    moved = np.subtract(t1["aortic_center_mm"], t0["aortic_center_mm"])
    assert np.linalg.norm(moved) == pytest.approx(3.0 * params.scale, abs=1e-6)
    assert 0.8 < np.dot(t1["aortic_normal"], t1["mitral_normal"]) < 0.999
    assert t0["aortic_normal"] == t0["mitral_normal"]
