"""The known motion of benchmarks/bench_motion_labels.py: what its figures are measured against."""

import sys
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from heartmodel import labels as lab
from heartmodel.geometry.synthetic import synthetic_label_map
from heartmodel.imageio import index_points

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_motion_labels as bench  # noqa: E402


def test_thickening_wall_keeps_the_myocardium_and_reaches_the_ejection_fraction():
    labels, _ = synthetic_label_map(spacing=(1.2, 1.2, 1.2))
    a = sitk.GetArrayViewFromImage(labels)
    apex, base = bench.lv_axis(labels)
    length = float(np.linalg.norm(base - apex))
    lv = index_points(labels, np.argwhere(a == lab.LV)[::5])
    myo = index_points(labels, np.argwhere(a == lab.LV_MYO)[::5])
    cavity = bench.cavity_profile(labels, bench.LVMotion(apex, base, 0.0, 0.0, 1.0, 1.0))
    shortening = 0.1
    ratios = {}
    for wall, profile in (("thinning", None), ("thickening", cavity)):
        def motion(**change):
            return bench.LVMotion(apex, base, **{"shortening": shortening, "contraction": 0.3, "twist_deg": 8.0,
                                                 "radius_mm": 0.6 * length, "fade_mm": 0.4 * length,
                                                 "cavity": profile, **change})
        end_systole = motion(contraction=bench.calibrated_contraction(lv, motion, 0.6))
        assert abs(bench.ejection_fraction(end_systole, lv) - 0.6) < 0.01
        ratios[wall] = 1.0 - bench.ejection_fraction(end_systole, myo)  # mean Jacobian: the volume kept
        moved = end_systole.forward(myo)
        assert np.abs(end_systole.inverse(moved) - myo).max() < 0.05  # the frames' label maps need it
    # a wall that contracts with the cavity loses most of its volume (0.40 here); the thickening
    # one keeps about what the long-axis shortening leaves (0.85 against 1 - 0.1)
    assert ratios["thinning"] < 0.6
    assert 0.8 < ratios["thickening"] <= 1.0 - shortening


def test_a_cycle_is_within_the_motion_criteria_only_when_every_one_holds():
    row = {"frames": 8, "completed": 8, "collapsed_before_repair": 0, "max_boundary_correction_mm": 0.0,
           "max_abs_volume_error_pct": 2.9, "ef_error_pts": -1.9}
    assert bench.within_criteria(row)
    for key, value in (("completed", 7), ("collapsed_before_repair", 1), ("max_boundary_correction_mm", 0.6),
                       ("max_abs_volume_error_pct", 3.1), ("ef_error_pts", 2.1), ("ef_error_pts", -2.1)):
        assert not bench.within_criteria({**row, key: value}), key
    elastix = {f"elastix_{k}": v for k, v in row.items() if k != "frames"}
    assert bench.within_criteria({"frames": 8, **elastix}, "elastix_")


def test_cap_errors_split_a_shifted_and_widened_cap():
    rng = np.random.default_rng(0)
    axis = np.array([0.0, 0.6, 0.8])
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angle = rng.uniform(0, 2 * np.pi, 200)
    radius = rng.uniform(2.0, 12.0, 200)
    truth = np.zeros((201, 3))
    truth[:200] = (radius * np.cos(angle))[:, None] * u + (radius * np.sin(angle))[:, None] * v + [5.0, -3.0, 40.0]
    nodes = np.arange(200)
    centre = truth[:200].mean(0)
    moved = truth.copy()
    moved[:200] = centre + 1.1 * (truth[:200] - centre) - 2.0 * axis     # 10 % wider, 2 mm towards the apex
    along, wider = bench.cap_errors(nodes, moved, truth, axis)
    assert abs(along + 2.0) < 1e-9
    assert abs(wider - 0.1 * np.linalg.norm(truth[:200] - centre, axis=1).mean()) < 1e-9
    along, wider = bench.cap_errors(nodes, truth, truth, axis)
    assert along == 0.0 and wider == 0.0


def test_a_family_drawn_in_another_ejection_fraction_range_keeps_its_other_draws():
    for seed in range(20):
        default = bench.random_cycle(np.random.default_rng([seed, 4711]))
        high = bench.random_cycle(np.random.default_rng([seed, 4711]), ef_range=(0.55, 0.7))
        assert 0.2 <= default["lv_ef"] <= 0.7 and 0.55 <= high["lv_ef"] <= 0.7
        assert {k: v for k, v in high.items() if k != "lv_ef"} == {k: v for k, v in default.items() if k != "lv_ef"}
