"""End-diastolic anatomy of the phantom: heart chambers, great vessels and thorax as implicit shapes.

Coordinates are body LPS millimetres (x: patient left, y: posterior, z: superior). The LV is
described in its own frame (`LVGeometry`): origin at the endocardial apex, z along the long
axis towards the base. The blood pool is the half ellipsoid {x²+y² ≤ a²(1-((z-L)/L)²), z ≤ L}
so its volume is 2/3·π·a²·L exactly, and the base plane z = L holds the mitral and aortic
openings. With `lvot_mm` > 0 the aortic valve sits that far up the root (an outflow tract, labelled
LV, beyond the analytic volume).

`Anatomy.classify(points)` gives a tissue code per point, in a fixed priority so that every
point has exactly one code: codes 1-7 are the heart labels in `labels.CLASS_TO_LABEL` order
(1 LV myocardium, 2 LA, 3 LV, 4 RA, 5 RV, 6 Ao, 7 PA), the rest are thorax tissues.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .params import PhantomParams
from .shapes import Ellipsoid, PointIndex, Tube, in_box

# tissue codes beyond the heart labels (1-7 follow labels.CLASS_TO_LABEL)
AIR, MYO, LA, LV, RA, RV, AO, PA = 0, 1, 2, 3, 4, 5, 6, 7
SOFT, FAT, LUNG, BONE, WALL, MARROW, LIVER, PAPILLARY = 8, 9, 10, 11, 12, 13, 14, 15
TISSUE_NAMES = {AIR: "air", MYO: "lv_myocardium", LA: "la", LV: "lv", RA: "ra", RV: "rv", AO: "ao",
                PA: "pa", SOFT: "soft_tissue", FAT: "fat", LUNG: "lung", BONE: "bone", WALL: "heart_wall",
                MARROW: "marrow", LIVER: "liver", PAPILLARY: "papillary_muscle"}
LABEL_OF_CODE = {PAPILLARY: LV}   # tissues inside a heart label (papillary muscles belong to the LV cavity)
HEART_CODES = (MYO, LA, LV, RA, RV, AO, PA)

BASAL_CAP_MM = 4.0      # myocardial roof over the base outside the two openings
WALL_MM = 2.5           # unlabelled chamber walls (RV free wall, atrial walls)
LA_AO_OVERLAP_MM = 2.0  # the LA reaches this far into the aortic sinus (they share a boundary)
EPICARDIAL_FAT_MM = 7.0  # fat layer around the heart before the lungs start


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


@dataclass
class LVGeometry:
    """The LV in its own frame: `frame` columns are the local x (septum), y, z (apex->base) in body."""
    apex: np.ndarray
    frame: np.ndarray
    length: float          # L: apex to base plane (endocardium)
    radius: float          # a: blood-pool radius at the base
    thickness: float       # myocardial wall at ED

    def to_local(self, points: np.ndarray) -> np.ndarray:
        return (points - self.apex) @ self.frame

    def to_body(self, local: np.ndarray) -> np.ndarray:
        return local @ self.frame.T + self.apex

    def blood_inside(self, local: np.ndarray) -> np.ndarray:
        a, L = self.radius, self.length
        q = local[:, 0] ** 2 + local[:, 1] ** 2
        return (q / a**2 + (local[:, 2] - L) ** 2 / L**2 <= 1.0) & (local[:, 2] <= L)

    def outer_inside(self, local: np.ndarray, grow: float = 0.0, top: float = 0.0) -> np.ndarray:
        """Inside the epicardial half ellipsoid (enlarged by `grow`), up to `top` mm above the base."""
        a, L, t = self.radius + self.thickness + grow, self.length, self.thickness + grow
        q = local[:, 0] ** 2 + local[:, 1] ** 2
        z = local[:, 2]
        below = (q / a**2 + (z - L) ** 2 / (L + t) ** 2 <= 1.0) & (z <= L)
        roof = (z > L) & (z <= L + top) & (q <= a**2)
        return below | roof


class Anatomy:
    def __init__(self, lv: LVGeometry, shapes: dict, landmarks: dict, thorax: dict,
                 papillary: dict | None = None, outflow_valve: tuple | None = None):
        self.lv = lv
        self.outflow_valve = outflow_valve   # (centre, normal up the root, radius) of a valve above the base plane
        self.papillary = papillary or {}   # muscles inside the LV cavity (labelled LV)
        self.shapes = shapes          # name -> Ellipsoid | Tube (heart chambers and vessels)
        self.landmarks = landmarks    # name -> point or vector (body mm)
        self.thorax = thorax

    # ------------------------------------------------------------------ classification
    def heart_codes(self, points: np.ndarray, grows=(0.0,)) -> list[np.ndarray]:
        """Heart label code per point (0 where none) for the chambers enlarged by each of `grows`
        mm (the enlarged ones serve as walls and fat; only whether a code is set matters there)."""
        n, s = len(points), self.shapes
        local = self.lv.to_local(points)
        index = PointIndex(points)
        inside = {name: shape.inside_all(index, grows) for name, shape in s.items()}
        inside.update({name: shape.inside_all(index, grows) for name, shape in self.papillary.items()})
        results = []
        for g, grow in enumerate(grows):
            codes = np.zeros(n, np.uint8)
            free = np.ones(n, bool)

            def claim(mask, code):
                take = mask & free
                codes[take] = code
                free[take] = False

            def union(prefix):
                out = np.zeros(n, bool)
                for name in s:
                    if name == prefix or name.startswith(prefix + "_"):
                        out |= inside[name][g]
                return out

            if grow == 0.0:
                blood = self.lv.blood_inside(local)
                for name in self.papillary:
                    claim(blood & inside[name][g], PAPILLARY)
                claim(blood, LV)
                if self.outflow_valve is not None:   # the root below the valve is the LV's outflow tract
                    centre, normal, radius = self.outflow_valve
                    # near the valve only: the descending aorta also lies below the valve's plane
                    near_valve = np.linalg.norm(points - centre, axis=1) < 2.0 * radius
                    claim(inside["ao"][g] & near_valve & (local[:, 2] > self.lv.length)
                          & ((points - centre) @ normal < 0.0), LV)
                openings = (inside["ao"][g] | inside["la_neck"][g]) & (local[:, 2] > self.lv.length)
                claim(self.lv.outer_inside(local, top=BASAL_CAP_MM) & ~openings, MYO)
            else:
                claim(self.lv.outer_inside(local, grow=grow, top=BASAL_CAP_MM + grow), MYO)
            claim(inside["ao"][g], AO)
            claim(inside["la"][g] | inside["la_neck"][g] | union("pv"), LA)
            infundibulum = inside["pa_trunk"][g] & ((points - self.landmarks["pulmonary_center"])
                                                     @ self.landmarks["pulmonary_normal"] <= 0.0)
            claim(inside["rv"][g] | infundibulum, RV)
            claim(union("pa"), PA)
            claim(inside["ra"][g] | union("cava"), RA)
            results.append(codes)
        return results

    def classify(self, points: np.ndarray) -> np.ndarray:
        """Tissue code per point (heart labels first, then walls, fat, lungs, bone, body)."""
        codes = np.full(len(points), AIR, np.uint8)
        near = np.flatnonzero(in_box(points, *self.heart_bounds(EPICARDIAL_FAT_MM + 1.0)))
        heart_near, wall_near, fat_near = self.heart_codes(points[near], (0.0, WALL_MM, EPICARDIAL_FAT_MM))

        th = self.thorax
        xy = points[:, :2] - th["body_center"]
        body_r = np.sqrt((xy[:, 0] / th["body_semi"][0]) ** 2 + (xy[:, 1] / th["body_semi"][1]) ** 2)
        in_body = body_r <= 1.0
        codes[in_body] = SOFT
        codes[in_body & (body_r > 1.0 - th["subcut_fat_mm"] / th["body_semi"].min())] = FAT
        below = points[:, 2] < _diaphragm_z(points, th["diaphragm"])
        for lung, medial_x in zip(th["lungs"], th["lung_medial_x"]):
            side = points[:, 0] * np.sign(medial_x) > abs(medial_x)
            codes[lung.inside(points) & in_body & side & ~below] = LUNG
        codes[below & in_body & (points[:, 0] < th["liver_left_x"]) & (body_r < 0.9)] = LIVER
        codes[near[fat_near > 0]] = FAT
        spine_xy = points[:, :2] - th["spine_center"]
        spine_r = np.hypot(spine_xy[:, 0], spine_xy[:, 1])
        codes[spine_r <= th["spine_radius"]] = BONE
        codes[spine_r <= th["spine_radius"] - th["cortex_mm"]] = MARROW
        codes[th["sternum"].inside(points)] = BONE
        codes[near[wall_near > 0]] = WALL
        codes[near[heart_near > 0]] = heart_near[heart_near > 0]
        return codes

    def heart_bounds(self, grow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        los, his = [], []
        for shape in self.shapes.values():
            lo, hi = shape.bounds(grow)
            los.append(lo)
            his.append(hi)
        lv_lo, lv_hi = self._lv_bounds(grow)
        return np.minimum(np.min(los, axis=0), lv_lo), np.maximum(np.max(his, axis=0), lv_hi)

    def _lv_bounds(self, grow: float):
        lv = self.lv
        r = lv.radius + lv.thickness + grow
        corners = np.array([[x, y, z] for x in (-r, r) for y in (-r, r)
                            for z in (-lv.thickness - grow, lv.length + BASAL_CAP_MM + grow)])
        body = lv.to_body(corners)
        return body.min(axis=0), body.max(axis=0)

    def focus_points(self, step_mm: float = 4.0) -> np.ndarray:
        """Coarse sample of the heart (chambers, ascending aorta, arch, PA trunk) that the field of
        view should cover: the descending aorta below the LV, the venae cavae, pulmonary veins
        and PA branches are left out (they may leave the image, as in real scans)."""
        lo, hi = self.heart_bounds()
        apex_z = (self.lv.apex - self.lv.thickness * self.lv.frame[:, 2])[2]
        lo[2] = max(lo[2], apex_z - 25.0)
        axes = [np.arange(lo[k], hi[k] + step_mm, step_mm) for k in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        codes = self.heart_codes(grid)[0]
        peripheral = np.zeros(len(grid), bool)
        for name, shape in self.shapes.items():
            if name.split("_")[0] in ("cava", "pv") or name in ("pa_left", "pa_right"):
                peripheral |= shape.inside(grid)
        keep = (codes > 0) & ~peripheral
        keep &= ~((codes == AO) & (grid[:, 2] < apex_z + 30.0))
        return grid[keep]


def _diaphragm_z(points: np.ndarray, dome: dict) -> np.ndarray:
    """Height of the diaphragm under each point: two domes (the right one higher) over a floor."""
    x, y = points[:, 0], points[:, 1]
    bowl = dome["floor"] - dome["ap_curve"] * (y - dome["y0"]) ** 2
    right = dome["right"] * np.exp(-((x - dome["right_x"]) / dome["width"]) ** 2)
    left = dome["left"] * np.exp(-((x - dome["left_x"]) / dome["width"]) ** 2)
    return bowl + right + left


def _ellipsoid(center, axes_rows, semi) -> Ellipsoid:
    axes = np.asarray(axes_rows, float)
    # orthonormalise (Gram-Schmidt) so that sloppy directions still give a true ellipsoid
    q, _ = np.linalg.qr(axes.T)
    q = q * np.sign(np.diag(q.T @ axes.T))
    return Ellipsoid(np.asarray(center, float), q.T, np.asarray(semi, float))


def build_anatomy(params: PhantomParams, rng: np.random.Generator) -> Anatomy:
    """The end-diastolic anatomy for `params`, with seeded jitter of the non-LV structures."""
    s = params.scale
    jit = params.anatomy_jitter

    def j(value, rel=1.0):   # seeded relative jitter of a size
        return value * (1.0 + jit * rel * rng.uniform(-1.0, 1.0))

    def jv(scale_mm):        # seeded jitter of a position (mm)
        return rng.uniform(-1.0, 1.0, 3) * jit * 50.0 * scale_mm

    # --- LV frame: long axis from apex (anterior-left-inferior) to base (posterior-right-superior)
    tilt = Rotation.from_euler("xyz", params.heart_rotation_deg, degrees=True).as_matrix()
    ez = tilt @ _unit([-0.6, 0.6, 0.45])
    ex = tilt @ _unit([-0.707, -0.707, 0.0])     # towards the septum / RV (right-anterior)
    ex = _unit(ex - ex.dot(ez) * ez)
    ey = np.cross(ez, ex)
    frame = np.stack([ex, ey, ez], axis=1)
    L = params.lv_long_axis_mm * s
    a = float(np.sqrt(3.0 * params.edv_ml * 1000.0 / (2.0 * np.pi * L)))
    t = params.myo_thickness_mm * s
    base_center = np.array([-5.0, 5.0, 10.0])
    apex = base_center - L * ez
    lv = LVGeometry(apex=apex, frame=frame, length=L, radius=a, thickness=t)

    def at_base(angle_deg, dist, height=0.0):
        th = np.deg2rad(angle_deg)
        return lv.to_body(np.array([[dist * np.cos(th), dist * np.sin(th), L + height]]))[0]

    # --- openings on the base plane: mitral (posterior-lateral) and aortic (antero-septal)
    r_m = 0.5 * params.mitral_diameter_mm * s
    r_v = 0.5 * params.aortic_diameter_mm * s
    rim, min_gap = 1.0, 3.0
    # a small base cannot hold full-size valves: shrink both openings alike until they fit
    # side by side (the diameters used are reported in the truth)
    fit = (2.0 * a - 2.0 * rim - min_gap) / (2.0 * (r_m + r_v))
    if fit < 1.0:
        if fit < 0.6:
            raise ValueError(f"LV radius {a:.1f} mm is far too small for mitral and aortic openings of "
                             f"{2 * r_m:.0f} and {2 * r_v:.0f} mm; raise edv_ml or shorten lv_long_axis_mm")
        r_m, r_v = r_m * fit, r_v * fit
    # the aortic opening sits antero-septal, ~150° around the base from the mitral one; on a
    # small base the two are spread further apart (up to opposite) so that they do not touch
    for separation in np.linspace(150.0, 180.0, 31):
        mitral = at_base(195.0, a - r_m - rim)
        aortic = at_base(195.0 - separation, a - r_v - rim)
        if np.linalg.norm(mitral - aortic) - r_m - r_v >= min_gap - 1e-9:
            break

    posterior, superior, left = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])

    # --- aorta: valve -> sinus -> ascending -> arch -> descending along the spine
    r_asc = 0.5 * params.aorta_diameter_mm * s
    outward = _unit(aortic - base_center - (aortic - base_center).dot(ez) * ez)
    root_dir = _unit(ez + 0.35 * outward)
    asc_dir = _unit([-0.3, -0.35, 1.0])
    asc_len = params.aorta_length_mm * s
    sinus = aortic + 14.0 * s * root_dir
    asc_mid = sinus + 0.45 * asc_len * _unit(root_dir + 2.0 * asc_dir)
    asc_top = aortic + asc_len * asc_dir + 6.0 * s * root_dir
    spine_center = np.array([0.0, 78.0 * s])
    desc_xy = np.array([26.0 * s, 62.0 * s])
    arch_top = 0.5 * (asc_top + np.r_[desc_xy, asc_top[2]]) + np.array([0.0, 0.0, 14.0 * s])
    desc_top = np.r_[desc_xy, asc_top[2] - 8.0 * s]
    ao_points = [aortic - 3.0 * ez, aortic + 3.0 * s * ez, sinus, asc_mid, asc_top, arch_top, desc_top,
                 np.r_[desc_xy + [1.0, 2.0], asc_top[2] - 70.0 * s],
                 np.r_[desc_xy + [2.0, 3.0], asc_top[2] - 400.0]]
    ao_radii = [r_v, r_v, 1.12 * r_asc, r_asc, r_asc, 0.9 * r_asc, 0.85 * r_asc, 0.82 * r_asc, 0.8 * r_asc]
    aorta = Tube(ao_points, ao_radii)

    # --- left atrium: body posterior-superior of the mitral valve, neck through the opening
    post_perp = _unit(posterior - posterior.dot(ez) * ez)
    la_dir = _unit(ez + 0.9 * post_perp)
    la_center = mitral + 27.0 * s * la_dir + jv(s) * 0.5
    la_semi = np.array([j(29.0 * s), j(19.0 * s), j(21.0 * s)])
    la = _ellipsoid(la_center, [left, posterior, superior], la_semi)
    # the LA's anterior wall lies against the aortic root (sinus): move the LA towards the root
    # until it overlaps the sinus tube by `LA_AO_OVERLAP_MM` (the aorta wins the overlap)
    sinus_center = aorta.point_at(3.0 + 14.0 * s)
    toward = sinus_center - la.center
    w = toward / np.linalg.norm(toward)
    reach = 1.0 / np.linalg.norm((la.axes @ w) / la.semi)
    need = np.linalg.norm(toward) - (1.12 * r_asc - LA_AO_OVERLAP_MM)
    if reach < need:
        la = Ellipsoid(la.center + (need - reach) * w, la.axes, la.semi)
    la_center = la.center
    la_neck = Tube([mitral - 3.0 * ez, mitral + 5.0 * s * ez, mitral + 10.0 * s * ez + 6.0 * s * la_dir,
                    la_center], [r_m, r_m, 1.05 * r_m, 1.2 * r_m])
    pvs = {}
    for k, (side, up) in enumerate(((-1, 1), (-1, -1), (1, 1), (1, -1))):
        start = la_center + side * 0.75 * la_semi[0] * left + up * 0.45 * la_semi[2] * superior
        radii = [j(6.5 * s), j(5.5 * s)]
        planned = _unit(side * 0.9 * left + (0.8 if side < 0 else 0.45) * posterior + up * 0.3 * superior)
        # veins run clear of the LV wall: turn a vein that would pass through it backwards/upwards
        for turn in np.linspace(0.0, 1.5, 7):
            direction = _unit(planned + turn * (posterior + 0.5 * superior))
            path = start + np.linspace(0.3, 1.0, 8)[:, None] * 26.0 * s * direction
            if not lv.outer_inside(lv.to_local(path), grow=radii[0] + 2.0, top=BASAL_CAP_MM + radii[0] + 2.0).any():
                break
        pvs[f"pv_{k}"] = Tube([start, start + 26.0 * s * direction], radii)

    # --- right ventricle: crescent on the septal side (carved by the LV)
    rv_center = lv.to_body(np.array([[a + t - 7.0 * s, 2.0 * s, 0.47 * L]]))[0] + jv(s) * 0.3
    rv = _ellipsoid(rv_center, [ex, ey, ez], [j(30.0 * s), j(41.0 * s), j(47.0 * s)])
    anterior = -posterior
    # pulmonary valve: anterior, left and well above the aortic valve (clear of the LV wall)
    pulm_valve = aortic + s * (22.0 * left + 22.0 * anterior + 32.0 * superior)

    # --- right atrium: right of the LA, above the RV inflow; the venae cavae enter it
    ra_center = la_center + s * np.array([-42.0, -14.0, -12.0]) + jv(s) * 0.5
    ra = _ellipsoid(ra_center, [superior, left, posterior], [j(28.0 * s), j(22.0 * s), j(21.0 * s)])
    cava = {"cava_svc": Tube([ra_center + 18.0 * s * superior, ra_center + 70.0 * s * superior + 6.0 * s * posterior],
                             [10.0 * s, 9.5 * s]),
            "cava_ivc": Tube([ra_center - 18.0 * s * superior, ra_center - 60.0 * s * superior + 10.0 * s * posterior
                              + 5.0 * s * left], [12.0 * s, 11.0 * s])}

    # --- pulmonary artery: trunk up, back and left of the aorta; branches below the arch
    pa_bif = pulm_valve + s * (6.0 * left + 30.0 * posterior + 18.0 * superior)
    # one tube from inside the RV (its superior horn) around the LV wall, through the pulmonary
    # valve to the bifurcation: the part before the valve plane is RV (infundibulum), the rest
    # PA, so the two meet on a clean disc
    r_pa = j(12.5 * s)
    rvot_start = rv_center + 0.7 * rv.semi[1] * ey + 0.2 * rv.semi[2] * ez
    p_start, p_valve = lv.to_local(np.array([rvot_start, pulm_valve]))
    angle = 0.5 * (np.arctan2(p_start[1], p_start[0]) + np.arctan2(p_valve[1], p_valve[0]))
    radius = max(np.hypot(*p_start[:2]), np.hypot(*p_valve[:2]), a + t + r_pa + 3.0)
    waypoint = lv.to_body(np.array([[radius * np.cos(angle), radius * np.sin(angle),
                                     0.5 * (p_start[2] + p_valve[2])]]))[0]
    pa_trunk = Tube([rvot_start, waypoint, pulm_valve,
                     pulm_valve + s * (3.0 * left + 14.0 * posterior + 10.0 * superior), pa_bif],
                    [r_pa, r_pa, r_pa, r_pa, 0.95 * r_pa])
    pa = {"pa_trunk": pa_trunk,
          "pa_left": Tube([pa_bif, pa_bif + s * (24.0 * left + 16.0 * posterior - 2.0 * superior)],
                          [0.75 * r_pa, 0.65 * r_pa]),
          "pa_right": Tube([pa_bif, pa_bif + s * (-22.0 * left + 8.0 * posterior - 3.0 * superior),
                            pa_bif + s * (-42.0 * left + 10.0 * posterior - 5.0 * superior)],
                           [0.72 * r_pa, 0.68 * r_pa, 0.62 * r_pa])}

    shapes = {"ao": aorta, "la": la, "la_neck": la_neck, **pvs, "rv": rv, "ra": ra, **cava, **pa}

    thorax = {
        "body_center": np.array([0.0, 10.0 * s]),
        "body_semi": np.array([165.0 * s, 118.0 * s]),
        "subcut_fat_mm": 14.0 * s,
        # lungs reach the heart (the fat around it carves them) and the spine, not the midline
        "lungs": [_ellipsoid([-72.0 * s, 20.0 * s, 20.0], [left, posterior, superior], [78.0 * s, 96.0 * s, 160.0]),
                  _ellipsoid([74.0 * s, 22.0 * s, 20.0], [left, posterior, superior], [76.0 * s, 94.0 * s, 160.0])],
        "lung_medial_x": [-11.0 * s, 9.0 * s],
        # the heart rests on the central tendon; the right dome (liver) rises beside it
        "diaphragm": {"floor": apex[2] - t - 10.0 * s, "ap_curve": 0.0015 / s, "y0": 10.0 * s,
                      "right": 32.0 * s, "right_x": -70.0 * s, "left": 16.0 * s, "left_x": 75.0 * s,
                      "width": 48.0 * s},
        "liver_left_x": 25.0 * s,
        "spine_center": spine_center,
        "spine_radius": 17.0 * s,
        "cortex_mm": 2.5,
        "sternum": _ellipsoid([0.0, -96.0 * s, 0.0], [left, posterior, superior], [13.0 * s, 6.0 * s, 400.0]),
    }
    papillary = {}
    if params.papillary_muscles:
        for name, angle in (("papillary_anterolateral", 235.0), ("papillary_posteromedial", 150.0)):
            th = np.deg2rad(angle)
            radial = np.array([np.cos(th), np.sin(th), 0.0])
            z0 = 0.42 * L
            r_wall = a * np.sqrt(1.0 - ((z0 - L) / L) ** 2)
            centre = lv.to_body(((r_wall - 4.0 * s) * radial + [0.0, 0.0, z0])[None])[0]
            papillary[name] = _ellipsoid(centre, [frame @ radial, frame @ np.cross([0.0, 0.0, 1.0], radial), ez],
                                         [j(5.5 * s), j(5.0 * s), j(15.0 * s)])

    valve = aortic + params.lvot_mm * s * root_dir
    landmarks = {"mitral_center": mitral, "aortic_center": valve, "base_center": base_center,
                 "apex": apex.copy(), "arch_top": aorta.centerline[np.argmax(aorta.centerline[:, 2])],
                 "mitral_radius": r_m, "aortic_radius": r_v, "pulmonary_center": pulm_valve,
                 "pulmonary_normal": pa_trunk.tangent_at(pa_trunk.arclength[np.argmin(
                     np.linalg.norm(pa_trunk.centerline - pulm_valve, axis=1))])}
    return Anatomy(lv, shapes, landmarks, thorax, papillary, (valve, root_dir, r_v) if params.lvot_mm > 0 else None)
