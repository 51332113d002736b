"""scripts/calibrate_class_prior.py and calibrate_boundary_prior.py find the weight that undoes a
known boundary bias."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from heartmodel import labels as L

ROOT = Path(__file__).resolve().parents[1]


LV, AO, LA = (L.CLASS_TO_LABEL.index(v) for v in (L.LV, L.AO, L.LA))


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_cli", ROOT / "scripts" / f"{name}.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


def _calibrate(name: str, tmp_path: Path, make_scan) -> tuple[object, dict]:
    """Three CT scans made by `make_scan(path, contrast, seed)`, calibrated by scripts/`name`.py."""
    for k in range(3):
        make_scan(tmp_path / f"ct{k}.npz", "CT", k)
    cli = _script(name)
    out = tmp_path / "prior.json"
    assert cli.main([str(tmp_path), "--out", str(out)]) == 0
    prior = json.loads(out.read_text())
    assert set(prior) == {"CT"}
    return cli, prior


def _biased_scan(path: Path, contrast: str, seed: int):
    """Two nested spheres, LV inside LA's shell; the networks' LA probability ramps across the true
    edge but is scaled by 0.6, so the argmax puts that edge ~inside the truth."""
    rng = np.random.default_rng(seed)
    n = 40
    z, y, x = np.mgrid[:n, :n, :n]
    r = np.sqrt((x - 20) ** 2 + (y - 20) ** 2 + (z - 20) ** 2) + rng.normal(0, 0.2, (n, n, n))
    truth = np.zeros((n, n, n), np.uint8)
    la, lv = L.CLASS_TO_LABEL.index(L.LA), L.CLASS_TO_LABEL.index(L.LV)
    truth[r < 14] = la
    truth[r < 7] = lv
    probs = np.full((L.N_CLASSES, n, n, n), 1e-3, np.float32)
    edge = 1.0 / (1.0 + np.exp(r - 14.0))          # LA's probability: 0.5 at the true edge ...
    probs[la] = 0.6 * edge * (r >= 7)              # ... scaled down: its edge moves inwards
    probs[0] = 1.0 - edge
    probs[lv] = (r < 7).astype(np.float32)
    np.savez(path, probabilities=probs.astype(np.float16), truth=truth, contrast=contrast, spacing=1.0)


def test_the_calibration_undoes_an_under_called_structure(tmp_path, capsys):
    cli, prior = _calibrate("calibrate_class_prior", tmp_path, _biased_scan)
    assert 1.4 < prior["CT"]["LA"] < 2.1      # 1 / 0.6 = 1.67 restores the true edge
    scans = [cli.Scan(p, 8.0) for p in sorted(tmp_path.glob("*.npz"))]
    weights = np.zeros(L.N_CLASSES)
    before = np.mean([s.scores(weights)["LA"][0] for s in scans])
    weights[L.CLASS_TO_LABEL.index(L.LA)] = np.log(prior["CT"]["LA"])
    after = np.mean([s.scores(weights)["LA"][0] for s in scans])
    assert after > before + 0.02
    assert "CT (3 scans)" in capsys.readouterr().out


def _shifted_scan(path: Path, contrast: str, seed: int):
    """A slab: LA | LV | Ao along x, true edges between voxels 11/12 and 27/28. The probabilities
    ramp across each edge over ~3 voxels; the Ao's is scaled x 2.5, so its argmax edge lies
    3 ln 2.5 = 2.7 voxels inside the LV. The LA/LV edge is right, and the background edge of every
    structure is confident: only the LV/Ao boundary is off."""
    rng = np.random.default_rng(seed)
    n = 40
    x = np.broadcast_to(np.arange(n, dtype=np.float32), (n, n, n)) + rng.normal(0, 0.3, (n, n, n))
    truth = np.zeros((n, n, n), np.uint8)
    inside = (slice(4, 36), slice(4, 36))
    truth[(*inside, slice(None))] = LA
    truth[(*inside, slice(12, None))] = LV
    truth[(*inside, slice(28, None))] = AO
    probs = np.full((L.N_CLASSES, n, n, n), 1e-3, np.float32)
    to_ao = 1.0 / (1.0 + np.exp(-(x - 27.5) / 3.0))
    to_lv = 1.0 / (1.0 + np.exp(-(x - 11.5) / 3.0))
    heart = truth > 0
    probs[AO] = np.where(heart, 2.5 * to_ao * to_lv, 1e-3)
    probs[LV] = np.where(heart, (1.0 - to_ao) * to_lv, 1e-3)
    probs[LA] = np.where(heart, 1.0 - to_lv, 1e-3)
    probs[0] = np.where(heart, 1e-3, 1.0)
    np.savez(path, probabilities=probs.astype(np.float16), truth=truth, contrast=contrast, spacing=1.0)


def test_the_calibration_undoes_a_shifted_boundary_and_leaves_a_right_one(tmp_path, capsys):
    cli, prior = _calibrate("calibrate_boundary_prior", tmp_path, _shifted_scan)
    assert 2.0 < prior["CT"]["LV/Ao"] < 3.2        # 2.5 restores the true edge
    assert 0.8 < prior["CT"].get("LV/LA", 1.0) < 1.25   # that edge was right
    scans = [cli.Scan(p, [("LV", "Ao"), ("LV", "LA")]) for p in sorted(tmp_path.glob("*.npz"))]
    before = np.mean([s.scores((1.0, 1.0))["LV"][0] for s in scans])
    after = np.mean([s.scores((prior["CT"]["LV/Ao"], prior["CT"].get("LV/LA", 1.0)))["LV"][0] for s in scans])
    assert after > before + 0.01
    assert "CT (3 scans)" in capsys.readouterr().out
