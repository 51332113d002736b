"""Time interpolation (stage 9): periodic states, checks of every state, volume curve, outputs."""

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from heartmodel.errors import StageError
from heartmodel.motion import cycle
from heartmodel.motion.interpolate import InterpolationParams, Trajectory
from heartmodel.motion.meshops import planarity_mm
from heartmodel.motion.model import MeshModel
from heartmodel.motion.propagate import PropagationParams
from heartmodel.motion.synthetic import SyntheticHeart
from heartmodel.motion.volume import cardiac_phases, ejection_fraction, lv_tets

N_FRAMES, REF = 8, 3          # frame 03 is end diastole: simulation time starts there
PERIOD = 0.8


@pytest.fixture(scope="module")
def case():
    h = SyntheticHeart()
    points, tets, faces = h.tet_mesh(edge_mm=4.0)
    model = MeshModel(points=points, tets=tets, global_ids=np.arange(1, len(points) + 1) + 100,
                      faces={k: np.unique(v) for k, v in faces.items()})
    # exact motion; frame k is at cycle fraction (k - REF) / N_FRAMES after end diastole
    frames = [f"{k:02d}" for k in range(N_FRAMES)]
    frame_points = [points + h.displacement(points, ((k - REF) % N_FRAMES) / N_FRAMES) for k in range(N_FRAMES)]
    labels = h.label_map(h.reference_grid(spacing=2.0), 0.0)
    lv = lv_tets(model, labels)
    params = InterpolationParams(n_times=41, pvd_states=6)
    motion = cycle.interpolate_cycle(model, frame_points, frames, frames[REF], PERIOD, lv, params,
                                     PropagationParams())
    return h, model, frames, frame_points, lv, motion


def test_trajectory_is_periodic_and_passes_through_frames(case):
    _, model, frames, frame_points, _, _ = case
    traj = Trajectory(np.stack(frame_points), REF, PERIOD, "cubic")
    for k in range(N_FRAMES):
        np.testing.assert_allclose(traj(traj.frame_tau(k))[0], frame_points[k], atol=1e-9)
    np.testing.assert_allclose(traj(0.0), traj(PERIOD), atol=1e-9)
    np.testing.assert_allclose(traj(0.0)[0], model.points, atol=1e-12)
    assert traj.frame_tau(REF) == 0.0
    assert traj.frame_tau((REF + 1) % N_FRAMES) == pytest.approx(PERIOD / N_FRAMES)


def test_every_state_valid_and_planar(case):
    _, model, _, _, _, motion = case
    assert motion.taus[0] == 0.0 and motion.taus[-1] == pytest.approx(PERIOD)
    assert np.all(np.diff(motion.taus) > 0)
    assert motion.min_volume_ratio.min() > 0.02
    assert motion.cap_planarity_mm["mitral"] < 0.01 and motion.cap_planarity_mm["aortic"] < 0.01
    assert np.abs(motion.boundary_displacement[0]).max() < 1e-9          # starts at the reference mesh
    np.testing.assert_allclose(motion.boundary_displacement[-1], motion.boundary_displacement[0], atol=1e-6)


def test_volume_curve_and_ef_match_truth(case):
    h, model, frames, frame_points, lv, motion = case
    true_lv = np.array([model.volumes(p)[lv].sum() / 1000 for p in frame_points])
    true_model = np.array([model.volumes(p).sum() / 1000 for p in frame_points])
    order = [(REF + k) % N_FRAMES for k in range(N_FRAMES)]
    np.testing.assert_allclose(motion.frame_lv_volume_ml, true_lv[order], rtol=0.01)
    np.testing.assert_allclose(motion.frame_model_volume_ml, true_model[order], rtol=0.01)
    assert abs(100 * motion.ef - 100 * ejection_fraction(true_lv)) < 3.0
    assert motion.ef > 0.3
    assert motion.phases.ed_tau == 0.0
    assert abs(motion.phases.es_tau - h.es_fraction * PERIOD) <= PERIOD / N_FRAMES


def test_phases_tolerate_overshoot_next_to_end_diastole():
    taus = np.linspace(0, 1, 11)
    volumes = np.array([100, 80, 60, 50, 60, 70, 80, 90, 99, 100.4, 100])
    phases = cardiac_phases(taus, volumes, 1.0, ed_tolerance_percent=1.0)
    assert phases.ed_tau == 0.0 and phases.es_tau == pytest.approx(0.3)
    assert list(phases.phase_at([0.05, 0.29, 0.31, 0.95])) == ["systole", "systole", "diastole", "diastole"]
    strict = cardiac_phases(taus, volumes, 1.0, ed_tolerance_percent=0.0)
    assert strict.ed_tau == pytest.approx(0.9)


def test_outputs(case, tmp_path):
    _, model, frames, _, _, motion = case
    mask = {f: 50.0 + k for k, f in enumerate(frames)}
    cycle.write_volume_csv(tmp_path / "volume_curve.csv", motion, mask)
    table = pd.read_csv(tmp_path / "volume_curve.csv", dtype={"frame": str})
    assert (table.kind == "frame").sum() == N_FRAMES and (table.kind == "interpolated").sum() == 41
    first = table[table.kind == "frame"].iloc[0]
    assert first.frame == frames[REF] and first.time_s == 0.0 and first.mask_lv_volume_ml == 50.0 + REF
    assert set(table.phase) == {"systole", "diastole"}
    cycle.write_ef_csv(tmp_path / "ef.csv", motion, mask)
    ef = pd.read_csv(tmp_path / "ef.csv").iloc[0]
    assert ef.ef_percent == pytest.approx(100 * motion.ef, abs=1e-3) and ef.edv_ml > ef.esv_ml
    cycle.write_volume_plot(tmp_path / "volume_curve.png", motion, "test", mask)
    assert (tmp_path / "volume_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cycle.write_trajectory(tmp_path / "trajectory.npz", motion, model)
    with np.load(tmp_path / "trajectory.npz") as data:
        assert data["boundary_displacement"].shape == (41, model.boundary.sum(), 3)
        np.testing.assert_array_equal(data["boundary_global_ids"], model.global_ids[model.boundary])
    written = cycle.write_pvd(tmp_path / "motion.pvd", tmp_path / "states", motion, model)
    datasets = ET.parse(tmp_path / "motion.pvd").getroot().findall(".//DataSet")
    assert len(datasets) == len(written) == 6
    times = [float(d.get("timestep")) for d in datasets]
    assert times[0] == 0.0 and np.all(np.diff(times) > 0) and times[-1] < PERIOD
    assert all((tmp_path / d.get("file")).exists() for d in datasets)
    summary = cycle.write_summary(tmp_path / "summary.json", motion, mask_lv_ml=mask)
    assert summary["reference_frame"] == frames[REF] and 0 < summary["ef"] < 1


def test_interpolated_states_are_all_checked(case):
    """A limit no state can meet (tets must keep 99 % of their volume) fails the case."""
    _, model, frames, frame_points, lv, _ = case
    with pytest.raises(StageError, match="interpolated state|collapsed|fold"):
        cycle.interpolate_cycle(model, frame_points, frames, frames[REF], PERIOD, lv,
                                InterpolationParams(n_times=11, pvd_states=0),
                                PropagationParams(min_volume_ratio=0.99, relax_rounds=2))


def test_linear_interpolation_and_caps_reprojected(case):
    _, model, frames, frame_points, lv, _ = case
    motion = cycle.interpolate_cycle(model, frame_points, frames, frames[REF], PERIOD, lv,
                                     InterpolationParams(n_times=17, method="linear", pvd_states=17),
                                     PropagationParams())
    for points in motion.pvd_states.values():
        assert planarity_mm(points[model.faces["aortic"]]) < 0.01
    assert motion.min_volume_ratio.min() > 0.02


def test_bad_interpolation_config():
    with pytest.raises(StageError):
        InterpolationParams.from_config({"n_times": 2})
    with pytest.raises(StageError):
        InterpolationParams.from_config({"method": "quintic"})
