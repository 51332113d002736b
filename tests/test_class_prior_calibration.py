"""scripts/calibrate_class_prior.py finds the weight that undoes a known boundary bias."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from heartmodel import labels as L

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("calibrate_cli", ROOT / "scripts" / "calibrate_class_prior.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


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
    for k in range(3):
        _biased_scan(tmp_path / f"ct{k}.npz", "CT", k)
    cli = _script()
    out = tmp_path / "prior.json"
    assert cli.main([str(tmp_path), "--out", str(out)]) == 0
    prior = json.loads(out.read_text())
    assert set(prior) == {"CT"}
    assert 1.4 < prior["CT"]["LA"] < 2.1      # 1 / 0.6 = 1.67 restores the true edge
    scans = [cli.Scan(p, 8.0) for p in sorted(tmp_path.glob("*.npz"))]
    weights = np.zeros(L.N_CLASSES)
    before = np.mean([s.scores(weights)["LA"][0] for s in scans])
    weights[L.CLASS_TO_LABEL.index(L.LA)] = np.log(prior["CT"]["LA"])
    after = np.mean([s.scores(weights)["LA"][0] for s in scans])
    assert after > before + 0.02
    assert "CT (3 scans)" in capsys.readouterr().out
