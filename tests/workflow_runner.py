"""Run the real workflow from the repository root with results and logs in a temporary folder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "cluster"))
from check_submissions import planned_jobs  # noqa: E402,F401  (the one parser of a dry run's job table)


def snakemake(*args: str, tmp: Path, config: dict | None = None, check: bool = True,
              timeout: float = 900) -> subprocess.CompletedProcess:
    settings = {"results": str(tmp / "results"), "logs": str(tmp / "logs")}
    settings.update(config or {})
    # --config takes every word after it: targets and options go first
    cmd = [sys.executable, "-m", "snakemake", "--cores", "2", *args, "--config",
           *[f"{k}={v}" for k, v in settings.items()]]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, encoding="utf-8", errors="replace",
                          timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}")
    return proc
