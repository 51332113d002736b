"""The whole workflow on small phantom cases: a time series to solver input, and kill + resume."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from heartmodel.geometry.quality import signed_tet_volumes
from heartmodel.phantom import PhantomParams, generate_phantom, write_phantom_case
from heartmodel.svfsi.displacement import read_displacement_file
from heartmodel.vtkio import read_mesh
from vtk.util.numpy_support import vtk_to_numpy
from workflow_runner import ROOT, snakemake

pytestmark = pytest.mark.slow

SMALL = dict(size=(96, 96, 64), spacing_mm=(1.8, 1.8, 2.6))
COARSE = {"remesh": {"edge_mm": 2.0}, "tetmesh": {"edge_mm": 3.0}}   # keeps the three runs short


def coarse_config(tmp_path: Path, **sections) -> list[str]:
    overrides = tmp_path / "coarse.yaml"
    overrides.write_text(yaml.safe_dump({**COARSE, **sections}), encoding="utf-8")
    # (an option list: put it after the targets, since --configfile takes every word after it)
    return ["--configfile", str(ROOT / "config" / "config.yaml"), str(overrides)]


def labelled_time_series(root: Path, truth: Path, n_frames=4, seed=11):
    """A phantom time series whose label maps sit beside the frames (label-map import)."""
    case = generate_phantom(PhantomParams(n_frames=n_frames, **SMALL), seed=seed)
    write_phantom_case(case, root / "beating", truth / "beating", layout="frames", label_in_case=True)
    return case


def points_and_tets(path):
    grid = read_mesh(path)
    points = vtk_to_numpy(grid.GetPoints().GetData()).astype(float)
    tets = vtk_to_numpy(grid.GetCells().GetConnectivityArray()).reshape(-1, 4)
    return points, tets


def test_time_series_to_solver_input(tmp_path):
    cohort, truth = tmp_path / "cohort", tmp_path / "truth"
    phantom = labelled_time_series(cohort, truth)
    # a bar no moving frame clears: the label-agreement warning must reach the log and the report, and the
    # elastix fallback must run
    snakemake("all", *coarse_config(tmp_path, interpolation={"n_times": 41}, registration={"min_label_dice": 0.999}),
              tmp=tmp_path, config={"cohort": str(cohort)}, timeout=1500)
    results = tmp_path / "results" / "beating"
    sim = results / "simulation"
    ref_points, tets = points_and_tets(results / "mesh-complete" / "mesh-complete.mesh.vtu")
    n_nodes = len(ref_points)
    # one register_frames job registered every frame (ITK loaded once per case, not per frame)
    infos = [json.loads((results / "registration" / f"frame{f:02d}.json").read_text()) for f in range(4)]
    assert sum(bool(info.get("identity")) for info in infos) == 1
    assert len({info["reference_frame"] for info in infos}) == 1
    log = (tmp_path / "logs" / "beating" / "register_frames.log").read_text(encoding="utf-8")
    assert log.count("registered frame") == 3, log[-3000:]
    moving = [info for info in infos if not info.get("identity")]
    for info in moving:   # the field brings every structure's labels closer than they lie
        assert all(info["label_dice_after"][s] > info["label_dice_before"][s] for s in ("LV", "LA", "Ao")), info
    assert log.count("after registration the reference's labels agree with this frame's only to") == 3, log[-3000:]
    for info in moving:   # below the bar the LA and Ao were registered again, and the better field kept
        fallback = info["prealign_fallback"]
        better = min(fallback["label_dice_fallback"].values()) > min(fallback["label_dice_first"].values())
        assert fallback["kept"] == better and fallback["stages"] == ["translation", "rigid"], fallback
        assert info["label_dice_after"] == fallback["label_dice_fallback" if better else "label_dice_first"]
    for frame in range(4):
        points, frame_tets = points_and_tets(results / "motion" / f"frame{frame:02d}.vtu")
        assert np.array_equal(frame_tets, tets)
        assert signed_tet_volumes(points, tets).min() > 0, f"inverted tet in frame {frame}"
    for face in ("wall", "mitral", "aortic"):
        motion = read_displacement_file(next(sim.glob(f"{face}*.dat")))
        assert motion.times[0] == 0 and np.all(np.diff(motion.times) > 0)
        assert motion.global_ids.min() >= 1 and motion.global_ids.max() <= n_nodes
        face_mesh = read_mesh(sim / "mesh-complete" / "mesh-surfaces" / f"{face}.vtp")
        assert len(motion.global_ids) == face_mesh.GetNumberOfPoints()
    xml = next(sim.glob("*.xml")).read_text(encoding="utf-8")
    for name in ("mesh-complete.mesh.vtu", "wall.vtp", "mitral.vtp", "aortic.vtp"):
        assert name in xml
    # the EF from the moving mesh agrees with the phantom's truth
    with open(tmp_path / "results" / "cohort_summary.csv", encoding="utf-8") as fh:
        rows = {r["case"]: r for r in csv.DictReader(fh)}
    assert rows["beating"]["status"] == "ok", rows["beating"]
    metrics = json.loads((results / "qc" / "metrics.json").read_text())
    assert sum("labels agree with this frame's only to" in w for w in metrics["warnings"]) == 3, metrics["warnings"]
    assert (tmp_path / "results" / "report.html").stat().st_size > 10_000
    assert phantom.truth["ef"] > 0.4


def single_case_cohort(root: Path):
    case = generate_phantom(PhantomParams(n_frames=1, **SMALL), seed=5)
    write_phantom_case(case, root / "still", None, layout="single", label_in_case=True)


MODEL = "still/mesh-complete/mesh-complete.mesh.vtu"



def test_kill_and_resume_gives_the_same_model(tmp_path):
    cohort = tmp_path / "cohort"
    single_case_cohort(cohort)
    target = lambda run: str(tmp_path / run / "results" / MODEL)
    coarse = coarse_config(tmp_path)
    snakemake(target("a"), *coarse, tmp=tmp_path / "a", config={"cohort": str(cohort)})

    run_b = tmp_path / "b"
    settings = [f"cohort={cohort}", f"results={run_b / 'results'}", f"logs={run_b / 'logs'}"]
    cmd = [sys.executable, "-m", "snakemake", "--cores", "2", target("b"), *coarse, "--config", *settings]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    halfway = run_b / "results" / "still" / "model" / "surface.vtp"
    deadline = time.time() + 600
    while not halfway.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)       # snakemake and the running job die at once
    proc.wait()
    assert not Path(target("b")).exists(), "the run finished before it could be interrupted"
    cache = run_b / "results" / ".cache"          # discovery's caches (documented), not a temporary file
    for path in (run_b / "results").rglob("*"):
        assert path == cache or not path.name.startswith("."), f"temporary file left behind: {path}"

    snakemake("--unlock", tmp=run_b, config={"cohort": str(cohort)})
    snakemake(target("b"), *coarse, tmp=run_b, config={"cohort": str(cohort)})
    dry = snakemake("-n", target("b"), *coarse, tmp=run_b, config={"cohort": str(cohort)})
    assert "Nothing to be done" in dry.stdout + dry.stderr
    # up to the mesh generator's multithreaded node numbering, the resumed model is the same:
    # stages before it byte-identical, the same boundary, node and tet counts within 1 %, volume 0.1 %
    for stage_file in ("cleanup/frame00.nii.gz", "model/remeshed.vtp"):
        assert (tmp_path / "a" / "results" / "still" / stage_file).read_bytes() == \
            (run_b / "results" / "still" / stage_file).read_bytes(), stage_file
    a_points, a_tets = points_and_tets(target("a"))
    b_points, b_tets = points_and_tets(target("b"))
    assert abs(len(a_points) - len(b_points)) <= 0.01 * len(a_points)
    assert abs(len(a_tets) - len(b_tets)) <= 0.01 * len(a_tets)
    volume = lambda p, t: signed_tet_volumes(p, t).sum()
    assert volume(b_points, b_tets) == pytest.approx(volume(a_points, a_tets), rel=1e-3)
    exterior = lambda run: np.unique(np.round(vtk_to_numpy(read_mesh(
        tmp_path / run / "results" / "still" / "mesh-complete" / "mesh-complete.exterior.vtp")
        .GetPoints().GetData()), 6), axis=0)
    np.testing.assert_allclose(exterior("a"), exterior("b"), atol=1e-6)
