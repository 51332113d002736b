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
