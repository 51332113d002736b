"""Label-map import: built-in tables, auto detection, geometry, and clear failures."""

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel import labels as L
from heartmodel.errors import StageError
from heartmodel.imageio import same_grid
from heartmodel.segmentation.labelmap_import import (ImportParams, detect_table, import_label_map,
                                                     read_label_map)
from heartmodel.segmentation.toy import toy_heart_labels
from imaging import rotation

OBLIQUE = rotation((1, 2, 3), 27.0)
MMWHS_VALUES = tuple(L.CLASS_TO_LABEL)
ONE_TO_SEVEN = tuple(range(8))


def toy(values=MMWHS_VALUES, **kw):
    kw.setdefault("size", (40, 36, 30))
    kw.setdefault("spacing", (3.5, 3.8, 4.2))
    kw.setdefault("direction", OBLIQUE)
    return toy_heart_labels(values=values, **kw)


def frame_like(label: sitk.Image) -> sitk.Image:
    frame = sitk.Image(label.GetSize(), sitk.sitkFloat32)
    frame.CopyInformation(label)
    return frame


@pytest.mark.parametrize("table, values", [
    ("mmwhs", MMWHS_VALUES),
    ("mmwhs_1to7", ONE_TO_SEVEN),
    ("totalseg_heartchambers_highres", ONE_TO_SEVEN),
    ("auto", MMWHS_VALUES),
    ("auto", ONE_TO_SEVEN),
])
def test_builtin_tables_translate_to_mmwhs(table, values):
    expected = toy()
    source = toy(values=values)
    out = import_label_map(source, frame_like(source), ImportParams(table=table))
    assert out.GetPixelID() == sitk.sitkUInt16
    assert np.array_equal(sitk.GetArrayViewFromImage(out), sitk.GetArrayViewFromImage(expected))


def test_totalsegmentator_order_matches_its_class_names():
    table = L.LABEL_TABLES["totalseg_heartchambers_highres"]
    names = dict(zip(range(1, 8), L.TOTALSEG_HEARTCHAMBERS_NAMES))
    assert names[3] == "heart_ventricle_left" and table[3] == L.LV
    assert names[2] == "heart_atrium_left" and table[2] == L.LA
    assert names[6] == "aorta" and table[6] == L.AO
    assert names[1] == "heart_myocardium" and table[1] == L.LV_MYO
    assert names[7] == "pulmonary_artery" and table[7] == L.PA


def test_auto_detection():
    assert detect_table(np.array([0, 205, 500, 820])) == "mmwhs"
    assert detect_table(np.array([0, 1, 2, 3, 6])) == "mmwhs_1to7"
    with pytest.raises(StageError, match="match neither"):
        detect_table(np.array([0, 11, 12]))


def test_totalsegmentator_mask_folder(tmp_path):
    source = toy(values=ONE_TO_SEVEN)
    array = sitk.GetArrayViewFromImage(source)
    for i, name in enumerate(L.TOTALSEG_HEARTCHAMBERS_NAMES, start=1):
        mask = sitk.GetImageFromArray((array == i).astype(np.uint8))
        mask.CopyInformation(source)
        sitk.WriteImage(mask, str(tmp_path / f"{name}.nii.gz"))
    combined = read_label_map(tmp_path)
    out = import_label_map(combined, frame_like(source), ImportParams(table="totalseg_heartchambers_highres"))
    assert np.array_equal(sitk.GetArrayViewFromImage(out), sitk.GetArrayViewFromImage(toy()))


def test_resampled_onto_another_oblique_anisotropic_frame():
    fine = toy(size=(96, 90, 84), spacing=(2.0, 2.0, 2.0))
    frame_labels = toy(size=(40, 36, 16), spacing=(2.6, 2.5, 5.5), direction=rotation((3, -1, 2), 40.0))
    frame = frame_like(frame_labels)
    out = import_label_map(fine, frame)
    assert same_grid(out, frame, tol=1e-9) and out.GetDirection() == frame.GetDirection()
    a, b = sitk.GetArrayViewFromImage(out), sitk.GetArrayViewFromImage(frame_labels)
    for value in (L.LV, L.LA, L.AO):
        dice = 2 * ((a == value) & (b == value)).sum() / ((a == value).sum() + (b == value).sum())
        assert dice > 0.85, (value, dice)


def test_custom_table_with_names():
    source = toy(values=(0, 7, 6, 5, 4, 3, 2, 1))
    table = {7: "LV_myocardium", 6: "LA", 5: "LV", 4: "RA", 3: "RV", 2: "Ao", 1: 850}
    out = import_label_map(source, frame_like(source), ImportParams(table=table))
    assert np.array_equal(sitk.GetArrayViewFromImage(out), sitk.GetArrayViewFromImage(toy()))


def test_empty_map_fails():
    empty = sitk.Image([10, 10, 10], sitk.sitkUInt8)
    with pytest.raises(StageError, match="empty"):
        import_label_map(empty, frame_like(empty))


@pytest.mark.parametrize("name, value", [("LV", L.LV), ("LA", L.LA), ("Ao", L.AO)])
def test_missing_required_structure_fails(name, value):
    source = toy()
    array = sitk.GetArrayFromImage(source)
    array[array == value] = 0
    broken = sitk.GetImageFromArray(array)
    broken.CopyInformation(source)
    with pytest.raises(StageError, match=f"has no {name} \\({value}\\)"):
        import_label_map(broken, frame_like(source))


def test_unknown_values_error_or_ignore():
    source = toy()
    array = sitk.GetArrayFromImage(source)
    array[:2] = 999
    odd = sitk.GetImageFromArray(array)
    odd.CopyInformation(source)
    with pytest.raises(StageError, match=r"values \[999\] that the label table does not know"):
        import_label_map(odd, frame_like(source), ImportParams(table="mmwhs"))
    out = import_label_map(odd, frame_like(source), ImportParams(table="mmwhs", unknown_values="ignore"))
    assert 999 not in np.unique(sitk.GetArrayViewFromImage(out))


def test_map_that_does_not_cover_the_image_fails():
    source = toy()
    frame = frame_like(source)
    frame.SetOrigin((np.asarray(source.GetOrigin()) + 40.0).tolist())
    with pytest.raises(StageError, match="does not cover the image"):
        import_label_map(source, frame)


def test_image_instead_of_label_map_fails():
    image = sitk.GetImageFromArray(np.random.default_rng(0).normal(size=(8, 9, 10)).astype(np.float32))
    with pytest.raises(StageError, match="non-integer"):
        import_label_map(image, frame_like(image))


def test_unknown_table_name_fails():
    source = toy()
    with pytest.raises(StageError, match="unknown label table 'nnunet'"):
        import_label_map(source, frame_like(source), ImportParams(table="nnunet"))
