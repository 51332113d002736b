"""Label values and label-table translation (MM-WHS values are the internal convention)."""

from __future__ import annotations

BACKGROUND = 0
LV_MYO = 205
LA = 420
LV = 500
RA = 550
RV = 600
AO = 820
PA = 850

MMWHS_LABELS = {"LV_myocardium": LV_MYO, "LA": LA, "LV": LV, "RA": RA, "RV": RV, "Ao": AO, "PA": PA}
# network class index -> MM-WHS value (class 0 = background); SPEC order
CLASS_TO_LABEL = [BACKGROUND, LV_MYO, LA, LV, RA, RV, AO, PA]
N_CLASSES = len(CLASS_TO_LABEL)


# the networks' class 0 by name, where a setting names classes (segmentation.boundary_prior)
BACKGROUND_NAME = "background"
CLASS_NAMES = (*MMWHS_LABELS, BACKGROUND_NAME)   # every name class_index knows


def class_index(name: str) -> int:
    """The network class of a structure named as in MMWHS_LABELS (e.g. "Ao" -> 6), or of the background."""
    return 0 if name == BACKGROUND_NAME else CLASS_TO_LABEL.index(MMWHS_LABELS[name])


# --- label tables: source value -> MM-WHS value ------------------------------------------------
# A table translates the values of an imported label map into the internal MM-WHS values.
# TotalSegmentator `heartchambers_highres` (class ids of its multilabel output; class names are
# also the file names of its per-class masks): 1 heart_myocardium, 2 heart_atrium_left,
# 3 heart_ventricle_left, 4 heart_atrium_right, 5 heart_ventricle_right, 6 aorta, 7 pulmonary_artery.
MMWHS_ORDER = [LV_MYO, LA, LV, RA, RV, AO, PA]  # the order of the 1-7 convention
TOTALSEG_HEARTCHAMBERS_NAMES = ["heart_myocardium", "heart_atrium_left", "heart_ventricle_left",
                                "heart_atrium_right", "heart_ventricle_right", "aorta", "pulmonary_artery"]

LABEL_TABLES: dict[str, dict[int, int]] = {
    "mmwhs": {v: v for v in MMWHS_ORDER},
    "mmwhs_1to7": {i + 1: v for i, v in enumerate(MMWHS_ORDER)},
    "totalseg_heartchambers_highres": {i + 1: v for i, v in enumerate(MMWHS_ORDER)},
}
# class name -> MM-WHS value, for label maps given as one binary mask per class name
LABEL_NAME_TABLES: dict[str, dict[str, int]] = {
    "totalseg_heartchambers_highres": dict(zip(TOTALSEG_HEARTCHAMBERS_NAMES, MMWHS_ORDER)),
}
LABEL_NAMES = {value: name for name, value in MMWHS_LABELS.items()}
# the structures the LV model needs: an imported map without them is refused
REQUIRED_LABELS = (LV, LA, AO)
