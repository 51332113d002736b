"""QC pictures: written, decodable, not blank; masks overlaid in physical space."""

import matplotlib.image
import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel.labels import LV
from heartmodel.qc import figures, synthetic
from heartmodel.qc.metrics import case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.qc.sources import CasePaths, read_volume_curve

FAST = QCParams(renderer="matplotlib", figure_dpi=50)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("figs")
    synthetic.write_case(root / "results", root / "logs", "c", n_frames=3)
    return CasePaths(root / "results", "c"), root


def assert_picture(path, min_pixels=(150, 200)):
    assert path.exists() and path.stat().st_size > 2000
    pixels = matplotlib.image.imread(str(path))
    assert pixels.shape[0] >= min_pixels[0] and pixels.shape[1] >= min_pixels[1]
    assert pixels[..., :3].std() > 0.02          # something drawn, not a blank canvas


def test_cleaned_mask_lands_on_the_segmentation_in_physical_space(case):
    paths, _ = case
    image = sitk.ReadImage(str(paths.image("00")))
    clean = sitk.ReadImage(str(paths.cleanup("00")))          # 1.2 mm isotropic, another grid
    assert clean.GetSize() != image.GetSize()
    seg = figures.on_grid(sitk.ReadImage(str(paths.segmentation("00"))), image) == LV
    moved = figures.on_grid(clean, image) == LV
    dice = 2 * (seg & moved).sum() / (seg.sum() + moved.sum())
    assert dice > 0.9
    centre = figures.lv_centre_index(seg.astype(np.uint16) * LV)
    assert np.allclose(centre, np.argwhere(seg).mean(axis=0), atol=0.5)


def test_overlay_volume_curve_and_tet_quality_pictures(case):
    paths, root = case
    figures.overlay_figure(paths.image("00"), paths.segmentation("00"), paths.cleanup("00"),
                           paths.qc / "overlay.png", FAST, title="c")
    assert_picture(paths.qc / "overlay.png", (300, 500))
    metrics = case_metrics(paths.results, "c", root / "logs", FAST)
    figures.volume_curve_figure(metrics, paths.qc / "volume_curve.png", FAST, curve=read_volume_curve(paths))
    assert_picture(paths.qc / "volume_curve.png")
    figures.tet_quality_figure(paths.volume_mesh, paths.qc / "tet_quality.png", FAST, motion=metrics["motion"])
    assert_picture(paths.qc / "tet_quality.png", (150, 600))


def test_model_picture_with_vtk_or_its_fallback(case, monkeypatch):
    paths, _ = case
    used = figures.model_figure(paths.surface, paths.qc / "model.png", QCParams(figure_dpi=50))
    assert used in ("vtk", "matplotlib")
    assert_picture(paths.qc / "model.png", (200, 400))
    # without offscreen OpenGL the matplotlib fallback draws the faces
    monkeypatch.setattr(figures, "render_with_vtk", lambda *a, **k: None)
    assert figures.model_figure(paths.surface, paths.qc / "model_fallback.png", QCParams(figure_dpi=50)) == "matplotlib"
    assert_picture(paths.qc / "model_fallback.png", (200, 400))
    with pytest.raises(RuntimeError, match="offscreen"):
        figures.model_figure(paths.surface, paths.qc / "never.png", QCParams(renderer="vtk"))
    assert not (paths.qc / "never.png").exists()
    with pytest.raises(ValueError, match="view 'frontal'"):
        figures.model_figure(paths.surface, paths.qc / "never.png", QCParams(model_views=("frontal",)))


def test_fallback_decimates_large_surfaces_per_face(case):
    paths, _ = case
    from heartmodel.vtkio import read_mesh

    surface = read_mesh(paths.surface)
    points, triangles, ids = figures.decimated_faces(surface, max_triangles=120)
    assert len(triangles) < surface.GetNumberOfCells() and set(np.unique(ids)) == {1, 2, 3}
    assert triangles.max() < len(points)
