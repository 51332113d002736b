"""Parameters of the synthetic cardiac phantom (all lengths in mm, volumes in mL)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class PhantomParams:
    # --- time --------------------------------------------------------------
    n_frames: int = 10                  # frames over one cycle; frame 0 is end diastole
    # --- left ventricle ------------------------------------------------------
    edv_ml: float = 135.0               # continuous end-diastolic LV blood volume
    ef: float = 0.58                    # ejection fraction (continuous)
    lv_long_axis_mm: float = 88.0       # apex (endocardium) to base plane at ED
    myo_thickness_mm: float = 9.0       # LV wall at ED (thickens in systole: volume kept)
    base_descent_mm: float = 12.0       # base moves this far towards the fixed apex at ES
    mitral_diameter_mm: float = 26.0    # LV/LA opening at ED
    aortic_diameter_mm: float = 22.0    # LV/Ao opening (valve) at ED
    aorta_diameter_mm: float = 27.0     # ascending aorta tube
    aorta_length_mm: float = 60.0       # valve to start of the arch (ascending part)
    # LV outflow tract: the aortic valve this far up the root from the base plane, the root's blood below it LV.
    # 0 puts the LV/Ao boundary on the base plane beside the mitral one; the real maps in ../shared/data put it
    # 2.0-3.2 mm above the LV/LA boundary along the LV axis, tilted with the root
    lvot_mm: float = 0.0
    papillary_muscles: bool = True     # two muscles in the cavity (labelled LV, imaged as muscle)
    scale: float = 1.0                  # multiplies every length except those setting the EDV
    heart_rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # heart tilt in the body (xyz Euler)
    anatomy_jitter: float = 0.04        # seeded relative size/position jitter of the other chambers
    # --- imaging ---------------------------------------------------------------
    contrast: str = "CT"                # "CT" (HU, int16) or "MR" (bSSFP-like, float32 a.u.)
    size: tuple[int, int, int] = (160, 160, 96)         # voxels (x, y, z image axes)
    spacing_mm: tuple[float, float, float] = (1.1, 1.1, 1.6)
    rotation_deg: tuple[float, float, float] = (18.0, -12.0, 25.0)  # image direction (xyz Euler)
    fov_shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)      # grid centre offset (body LPS)
    fov_truncate_aorta: bool = False    # move the grid so its top cuts the ascending aorta
    truncate_aorta_at_mm: float = 35.0  # ... this far along the aorta from the valve
    blur_mm: float = 0.9                # Gaussian sigma of the point-spread (partial volume)
    noise_sigma: float | None = None    # Gaussian noise; None: 18 HU (CT) / 25 a.u. (MR)
    supersample: int = 1                # evaluate shapes on a grid this much finer, then average
    mr_bias: float = 0.25               # MR: amplitude of the smooth multiplicative bias field
    ct_blood_hu: float = 380.0          # left-heart blood with contrast
    ct_right_blood_hu: float = 260.0    # right-heart blood (less contrast)

    max_island_voxels: int = 27        # label pieces this small (sampling slivers) become wall tissue
    extra: dict = field(default_factory=dict)  # free-form notes carried into truth.json

    def to_dict(self) -> dict:
        return asdict(self)

    def noise(self) -> float:
        if self.noise_sigma is not None:
            return float(self.noise_sigma)
        return 18.0 if self.contrast.upper() == "CT" else 25.0

    @classmethod
    def from_dict(cls, data: dict) -> "PhantomParams":
        known = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        for key in ("heart_rotation_deg", "size", "spacing_mm", "rotation_deg", "fov_shift_mm"):
            if key in known:
                known[key] = tuple(known[key])
        return cls(**known)
