"""scripts/calibrate_boundary_prior.py finds the pair weight that undoes a known boundary shift."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from heartmodel import labels as L

ROOT = Path(__file__).resolve().parents[1]
LV, AO, LA = (L.CLASS_TO_LABEL.index(v) for v in (L.LV, L.AO, L.LA))


def _script():
    spec = importlib.util.spec_from_file_location("calibrate_boundary_cli",
                                                  ROOT / "scripts" / "calibrate_boundary_prior.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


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
    for k in range(3):
        _shifted_scan(tmp_path / f"ct{k}.npz", "CT", k)
    cli = _script()
    out = tmp_path / "prior.json"
    assert cli.main([str(tmp_path), "--out", str(out)]) == 0
    prior = json.loads(out.read_text())
    assert set(prior) == {"CT"}
    assert 2.0 < prior["CT"]["LV/Ao"] < 3.2        # 2.5 restores the true edge
    assert 0.8 < prior["CT"].get("LV/LA", 1.0) < 1.25   # that edge was right
    scans = [cli.Scan(p, [("LV", "Ao"), ("LV", "LA")]) for p in sorted(tmp_path.glob("*.npz"))]
    before = np.mean([s.scores((1.0, 1.0))["LV"][0] for s in scans])
    after = np.mean([s.scores((prior["CT"]["LV/Ao"], prior["CT"].get("LV/LA", 1.0)))["LV"][0] for s in scans])
    assert after > before + 0.01
    assert "CT (3 scans)" in capsys.readouterr().out
