"""Cardiac motion of the phantom: a volume curve and an invertible deformation around the LV.

The deformation `LVDeformation` maps end-diastolic (reference) points to a frame. In the LV
frame (apex at the origin, z along the long axis) it is the composition of
  1. a longitudinal map z -> z + w(r)·(h(z) - z): h scales the LV by λ = L_t/L about the fixed
     apex, lowers the base by d = L - L_t and fades to identity over `fade_up_mm` above the
     base; w(r) fades the same with distance from the axis;
  2. a radial map in q = r² at the new height: blood pool q -> σ²q (σ: endocardial radius
     ratio), myocardium with slope 1/λ (incompressible: the wall thickens as it shortens),
     then a linear fade to identity at `fade_radial_mm` outside the epicardium.
Both parts are piecewise linear in z (resp. q) with monotone slopes, so the map is a
homeomorphism with a closed-form inverse (labels are evaluated by pulling frame points back to
the reference anatomy), the blood pool stays an exact half ellipsoid (σa, λL), and its volume
is V_t = σ²λ·V_ED exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from .anatomy import LVGeometry

# normalised filling f(phase) (1 = end diastole, 0 = end systole): fast ejection, isovolumic
# relaxation, rapid early filling, diastasis, atrial kick
_PHASE = np.array([0.00, 0.05, 0.12, 0.20, 0.28, 0.35, 0.40, 0.47, 0.55, 0.65, 0.78, 0.86, 0.93, 1.00])
_FILL = np.array([1.00, 0.99, 0.72, 0.35, 0.08, 0.00, 0.01, 0.30, 0.62, 0.76, 0.80, 0.84, 0.97, 1.00])


def filling_fraction(phase) -> np.ndarray:
    """Normalised LV volume (1 at ED, 0 at ES) at cycle phase(s) in [0, 1), periodic."""
    # extend by one period on each side so the monotone cubic is smooth across the wrap
    x = np.r_[_PHASE[:-1] - 1.0, _PHASE, _PHASE[1:] + 1.0]
    y = np.r_[_FILL[:-1], _FILL, _FILL[1:]]
    return np.clip(PchipInterpolator(x, y)(np.mod(phase, 1.0)), 0.0, 1.0)


def volume_curve(edv_ml: float, ef: float, n_frames: int) -> np.ndarray:
    """Continuous LV volume (mL) at the frame phases k / n_frames."""
    f = filling_fraction(np.arange(n_frames) / n_frames)
    esv = edv_ml * (1.0 - ef)
    return esv + (edv_ml - esv) * f


@dataclass
class LVDeformation:
    lv: LVGeometry
    lam: float                  # L_t / L
    sigma: float                # endocardial radius ratio
    fade_up_mm: float = 50.0    # above the base, the motion fades over this distance
    fade_down_mm: float = 20.0  # below the apex
    fade_radial_mm: float = 30.0  # outside the epicardium (radial and longitudinal motion)

    @classmethod
    def for_volume(cls, lv: LVGeometry, volume_ml: float, edv_ml: float, descent_mm: float, **kw):
        lam = (lv.length - descent_mm) / lv.length
        sigma = float(np.sqrt(volume_ml / (edv_ml * lam)))
        return cls(lv, lam, sigma, **kw)

    # ---- pieces ---------------------------------------------------------------------
    @property
    def descent(self) -> float:
        return self.lv.length * (1.0 - self.lam)

    def _z_knots(self, r: np.ndarray):
        """Per point: knots z_k (reference) and their images (frame) of the longitudinal map."""
        L, d, up = self.lv.length, self.descent, self.fade_up_mm
        r_epi = self.lv.radius + self.lv.thickness
        w = np.clip(1.0 - (r - (r_epi + 5.0)) / (self.fade_radial_mm - 5.0), 0.0, 1.0)
        zk = np.array([0.0, L, L + up])
        hk = np.array([0.0, L - d, L + up])
        images = zk[None, :] + w[:, None] * (hk - zk)[None, :]
        return np.broadcast_to(zk, images.shape), images

    def _q_knots(self, z: np.ndarray):
        """Per point at (frame) height z: knots in q = r² (reference) and their images."""
        lv, lam, sig = self.lv, self.lam, self.sigma
        Lz = lam * lv.length
        a2, b2 = lv.radius**2, (lv.radius + lv.thickness) ** 2
        t = lv.thickness
        zz = np.clip(z, -t, Lz)
        q1 = np.where(z >= 0.0, a2 * np.clip(1.0 - ((np.minimum(z, Lz) - Lz) / Lz) ** 2, 0.0, 1.0), 0.0)
        q2 = b2 * np.clip(1.0 - ((zz - Lz) / (Lz + t)) ** 2, 0.0, 1.0)
        q2 = np.where(z < -t, 0.0, q2)
        q2 = np.maximum(q2, q1 + 1e-9)
        q3 = np.full_like(z, (lv.radius + lv.thickness + self.fade_radial_mm) ** 2)
        p1 = sig**2 * q1
        p2 = p1 + (q2 - q1) / lam
        # weight: full motion along the LV, fading above the base and below the apex
        v = np.where(z > Lz, np.clip(1.0 - (z - Lz) / self.fade_up_mm, 0.0, 1.0),
                     np.where(z < 0.0, np.clip(1.0 + z / self.fade_down_mm, 0.0, 1.0), 1.0))
        knots = np.stack([np.zeros_like(z), q1, q2, q3], axis=1)
        images = np.stack([np.zeros_like(z), p1, p2, q3], axis=1)
        images = knots + v[:, None] * (images - knots)
        return knots, images

    # ---- maps ------------------------------------------------------------------------
    def _support(self, local: np.ndarray) -> np.ndarray:
        """Points the map can move (it is the identity elsewhere)."""
        r_max = self.lv.radius + self.lv.thickness + self.fade_radial_mm + 1.0
        z = local[:, 2]
        return ((local[:, 0] ** 2 + local[:, 1] ** 2 < r_max**2)
                & (z > -self.fade_down_mm - 1.0) & (z < self.lv.length + self.fade_up_mm + 1.0))

    def moving(self, points: np.ndarray) -> np.ndarray:
        """Mask of the points that this map (or its inverse) may move; the rest stay put."""
        if self.lam == 1.0 and self.sigma == 1.0:
            return np.zeros(len(points), bool)
        return self._support(self.lv.to_local(np.asarray(points, float)))

    def forward(self, points: np.ndarray) -> np.ndarray:
        """Reference (ED) body points -> their positions in this frame."""
        return self._apply(points, self._forward_local)

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """Frame body points -> the reference (ED) points that move there."""
        return self._apply(points, self._inverse_local)

    def _apply(self, points, local_map) -> np.ndarray:
        points = np.asarray(points, float)
        out = points.copy()
        if self.lam == 1.0 and self.sigma == 1.0:
            return out
        local = self.lv.to_local(points)
        moving = np.flatnonzero(self._support(local))
        out[moving] = self.lv.to_body(local_map(local[moving]))
        return out

    def _forward_local(self, local: np.ndarray) -> np.ndarray:
        r = np.hypot(local[:, 0], local[:, 1])
        zk, zi = self._z_knots(r)
        z = _piecewise(local[:, 2], zk, zi)
        qk, qi = self._q_knots(z)
        q = r**2
        q_new = _piecewise(q, qk, qi)
        factor = _radial_factor(q, q_new, qi[:, 1] / np.maximum(qk[:, 1], 1e-12))
        return np.stack([local[:, 0] * factor, local[:, 1] * factor, z], axis=1)

    def _inverse_local(self, local: np.ndarray) -> np.ndarray:
        z = local[:, 2]
        q_new = local[:, 0] ** 2 + local[:, 1] ** 2
        qk, qi = self._q_knots(z)
        q = _piecewise(q_new, qi, qk)
        factor = _radial_factor(q_new, q, qk[:, 1] / np.maximum(qi[:, 1], 1e-12))
        r = np.sqrt(q)
        zk, zi = self._z_knots(r)
        z0 = _piecewise(z, zi, zk)
        return np.stack([local[:, 0] * factor, local[:, 1] * factor, z0], axis=1)


def _piecewise(x: np.ndarray, knots: np.ndarray, images: np.ndarray) -> np.ndarray:
    """Per-point piecewise-linear map through (knots, images) (rows: points, increasing knots),
    shifted identity outside the knots."""
    x = np.asarray(x, float)
    out = x - knots[:, 0] + images[:, 0]
    above = x >= knots[:, -1]
    out[above] = x[above] - knots[above, -1] + images[above, -1]
    for k in range(1, knots.shape[1]):
        lo, hi = knots[:, k - 1], knots[:, k]
        seg = (x >= lo) & (x < hi)
        if not seg.any():
            continue
        lo, hi = lo[seg], hi[seg]
        slope = (images[seg, k] - images[seg, k - 1]) / (hi - lo)
        out[seg] = images[seg, k - 1] + slope * (x[seg] - lo)
    return out


def _radial_factor(q_from: np.ndarray, q_to: np.ndarray, slope0: np.ndarray) -> np.ndarray:
    """Scale of (x, y) taking radius sqrt(q_from) to sqrt(q_to); on the axis the first slope."""
    small = q_from < 1e-9
    f = np.sqrt(np.where(small, slope0, q_to / np.where(small, 1.0, q_from)))
    return f
