"""svMultiPhysics input (stage 10): motion files, phase segments, XML, simulation folder."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from heartmodel.errors import StageError
from heartmodel.svfsi.displacement import check_times, read_displacement_file, write_displacement_file
from heartmodel.svfsi.simulation import SimulationParams, build_simulation, face_global_ids, phase_segments
from heartmodel.svfsi.solver_xml import TEMPLATE, referenced_paths

from simulation_case import synthetic_motion

PERIOD, N_TIMES = 0.9, 31


def test_displacement_file_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    times = np.linspace(0, 0.8, 5)
    ids = np.array([7, 3, 12])
    disp = rng.normal(size=(5, 3, 3))
    path = tmp_path / "face.dat"
    write_displacement_file(path, times, ids, disp)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].split() == ["3", "5", "3"]
    assert len(lines) == 1 + 5 + 3 * (1 + 5)
    assert lines[6] == "7" and len(lines[7].split()) == 3
    back = read_displacement_file(path)
    np.testing.assert_allclose(back.times, times)
    np.testing.assert_array_equal(back.global_ids, ids)
    np.testing.assert_allclose(back.displacement, disp, atol=1e-5)


@pytest.mark.parametrize("times", [[0.1, 0.5, 1.0], [0.0, 0.5, 0.5, 1.0], [0.0]])
def test_bad_times_refused(times):
    with pytest.raises(StageError):
        check_times(np.array(times))
    with pytest.raises(StageError):
        check_times(np.array([0.0, 0.5, 0.9]), period=1.0)


def test_phase_segments():
    params = SimulationParams(steps_per_interval=10)
    segs = phase_segments(1.0, 100, params, ed_tau=0.0, es_tau=0.35)
    assert [s.phase for s in segs] == ["systole", "diastole"]
    assert segs[0].first_step == 1 and segs[0].last_step == 350 and segs[1].last_step == 1000
    assert segs[0].dt == pytest.approx(1e-3) and not segs[0].continue_previous and segs[1].continue_previous
    # end diastole after the reference frame, two cycles: segments alternate and chain up
    segs = phase_segments(1.0, 100, SimulationParams(steps_per_interval=10, n_cycles=2), ed_tau=0.9, es_tau=0.2)
    assert [s.phase for s in segs] == ["systole", "diastole", "systole", "diastole", "systole"]
    assert all(b.first_step == a.last_step + 1 for a, b in zip(segs, segs[1:]))
    assert segs[-1].last_step == 2000 and segs[1].end_time == pytest.approx(0.9)


@pytest.fixture(scope="module")
def simulation(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    model, trajectory = synthetic_motion(root, PERIOD, N_TIMES)
    params = SimulationParams(steps_per_interval=4)
    description = build_simulation(root / "simulation", root / "mesh-complete", trajectory, params, "synthetic",
                                   template=TEMPLATE)
    return root / "simulation", model, description, params


def test_motion_files_parse_as_the_solver_expects(simulation):
    folder, model, description, _ = simulation
    mesh_ids = set(model.global_ids.tolist())
    for name in ("wall", "mitral", "aortic"):
        data = read_displacement_file(folder / f"{name}_displacement.dat")
        face_ids = face_global_ids(folder / "mesh-complete" / "mesh-surfaces" / f"{name}.vtp")
        assert len(data.global_ids) == len(face_ids)                     # header n_nodes = face nodes
        np.testing.assert_array_equal(np.sort(data.global_ids), np.sort(face_ids))
        assert set(data.global_ids.tolist()) <= mesh_ids
        assert data.times[0] == 0.0 and np.all(np.diff(data.times) > 0)
        assert data.times[-1] == pytest.approx(PERIOD) and len(data.times) == N_TIMES
        assert np.abs(data.displacement[0]).max() == 0.0                 # from the reference mesh
        assert np.abs(data.displacement).max() > 2.0                     # it does move
    # a rim node has the same motion in the wall and in its cap file
    wall = read_displacement_file(folder / "wall_displacement.dat")
    mitral = read_displacement_file(folder / "mitral_displacement.dat")
    shared = np.intersect1d(wall.global_ids, mitral.global_ids)
    assert len(shared)
    i = list(wall.global_ids).index(shared[0])
    j = list(mitral.global_ids).index(shared[0])
    np.testing.assert_allclose(wall.displacement[:, i], mitral.displacement[:, j])


def test_solver_xmls(simulation):
    folder, _, description, params = simulation
    segments = description["segments"]
    assert [s["phase"] for s in segments] == ["systole", "diastole"]
    dt = PERIOD / ((N_TIMES - 1) * params.steps_per_interval)
    for seg in segments:
        text = (folder / seg["xml"]).read_text(encoding="utf-8")
        root = ET.fromstring(text.encode())
        assert root.tag == "svMultiPhysicsFile"
        assert all((folder / p).is_file() for p in referenced_paths(text))
        general = root.find("GeneralSimulationParameters")
        assert int(general.find("Number_of_time_steps").text) == seg["last_step"]
        assert float(general.find("Time_step_size").text) == pytest.approx(dt)
        assert general.find("Continue_previous_simulation").text.strip() == ("false" if seg["first_step"] == 1 else "true")
        fsi = root.find("Add_equation[@type='FSI']")
        fluid = fsi.find("Domain")
        assert fluid.find("Equation").text.strip() == "fluid"
        assert float(fluid.find("Density").text) == pytest.approx(1.06e-3)
        assert float(fluid.find("Viscosity/Value").text) == pytest.approx(4.0e-3)
        bcs = {bc.get("name"): bc for bc in fsi.findall("Add_BC")}
        open_cap = "aortic" if seg["phase"] == "systole" else "mitral"
        closed_cap = "mitral" if open_cap == "aortic" else "aortic"
        assert bcs[open_cap].find("Type").text.strip() == "Neu"
        for name in ("wall", closed_cap):
            bc = bcs[name]
            assert bc.find("Type").text.strip() == "Dir"
            assert bc.find("Time_dependence").text.strip() == "General"
            assert bc.find("Impose_on_state_variable_integral").text.strip() == "true"
            assert bc.find("Temporal_and_spatial_values_file_path").text.strip() == f"{name}_displacement.dat"
        mesh_eq = root.find("Add_equation[@type='mesh']")
        mesh_bcs = {bc.get("name"): bc for bc in mesh_eq.findall("Add_BC")}
        assert set(mesh_bcs) == {"wall", "mitral", "aortic"}
        assert all(bc.find("Type").text.strip() == "Dir" for bc in mesh_bcs.values())
        assert "mm" in text and "Pa" in text                             # units stated in the comment
    script = (folder / "run_svmultiphysics.sh").read_text(encoding="utf-8")
    assert script.index(segments[0]["xml"]) < script.index(segments[1]["xml"])
    assert json.loads((folder / "simulation.json").read_text(encoding="utf-8"))["n_time_steps"] == (N_TIMES - 1) * 4


def test_missing_face_motion_is_an_error(simulation, tmp_path):
    folder, model, _, params = simulation
    trajectory = {"taus": np.linspace(0, 1, 3), "period": 1.0, "boundary_global_ids": model.global_ids[:10],
                  "boundary_displacement": np.zeros((3, 10, 3)), "ed_tau": 0.0, "es_tau": 0.4}
    with pytest.raises(StageError, match="no motion"):
        build_simulation(tmp_path / "sim", folder / "mesh-complete", trajectory, params, "x")


def test_bad_simulation_config():
    with pytest.raises(StageError):
        SimulationParams.from_config({"n_cycles": 0})
    with pytest.raises(StageError):
        SimulationParams.from_config({"unknown": 1})


def test_cost_estimate_and_rebuild(simulation, tmp_path):
    import shutil

    from heartmodel.svfsi.simulation import rebuild_xmls

    folder, model, description, params = simulation
    cost = description["estimated_cost"]
    assert description["n_nodes"] == len(model.points)
    expected = params.cost_ms_per_step_per_1k_nodes * len(model.points) / 1e6
    assert cost["seconds_per_step"] == pytest.approx(expected, rel=0.01)
    assert cost["hours_per_cycle"] == pytest.approx(expected * (N_TIMES - 1) * 4 / 3600, rel=0.01)
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    again = rebuild_xmls(copy, {"steps_per_interval": 2, "fsi_tolerance": 1e-3})
    assert again["n_time_steps"] == (N_TIMES - 1) * 2 and again["settings"]["fsi_tolerance"] == 1e-3
    root = ET.fromstring((copy / again["segments"][0]["xml"]).read_text(encoding="utf-8").encode())
    assert float(root.find("GeneralSimulationParameters/Time_step_size").text) == pytest.approx(PERIOD / 60)
    assert float(root.find("Add_equation[@type='FSI']/Tolerance").text) == pytest.approx(1e-3)
    assert (copy / "wall_displacement.dat").read_bytes() == (folder / "wall_displacement.dat").read_bytes()
    with pytest.raises(StageError, match="motion files"):
        rebuild_xmls(copy, {"decimals": 3})
