"""The `qc:` config section as a typed object (defaults = config/config.yaml defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields


@dataclass
class QCFlags:
    """Thresholds that mark a finished model as worth a second look in the summary."""

    min_dihedral_deg: float = 5.0        # smallest tet dihedral angle
    max_radius_ratio: float = 20.0       # VTK radius ratio R/(3r), 1 = regular tet
    max_cap_planarity_mm: float = 0.1    # cap nodes' max distance from their plane
    ef_range: tuple[float, float] = (0.2, 0.8)
    min_lv_dice: float = 0.85            # only when truth is given


@dataclass
class QCParams:
    truth_dir: str = ""                  # manual/truth labels: <truth_dir>/<case>/labels/frameNN.nii.gz
    figure_dpi: int = 90
    display_percentiles: tuple[float, float] = (1.0, 99.0)   # grey window of the overlay slices
    overlay_alpha: float = 0.45
    model_views: tuple[str, ...] = ("anterior+left", "posterior+right+superior")
    renderer: str = "auto"               # auto | vtk | matplotlib
    render_timeout_s: float = 120.0
    max_plot_triangles: int = 40000      # matplotlib fallback decimates larger surfaces
    histogram_bins: int = 60
    distance_percentile: float = 95.0    # HDxx reported beside the (max) Hausdorff distance
    flags: QCFlags = field(default_factory=QCFlags)

    @classmethod
    def from_config(cls, section: dict | None) -> "QCParams":
        section = dict(section or {})
        flags = section.pop("flags", None) or {}
        known = {f.name for f in fields(cls)}
        kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in section.items() if k in known}
        flag_known = {f.name for f in fields(QCFlags)}
        flag_kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in flags.items() if k in flag_known}
        return cls(**kwargs, flags=QCFlags(**flag_kwargs))
