"""Find an svMultiPhysics executable and run a simulation folder's segments with it."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ENV_VAR = "SVMULTIPHYSICS"


def find_solver(install_scripts: tuple[str | os.PathLike, ...] = ()) -> tuple[str | None, str]:
    """(path, how it was found) or (None, why not).

    Order: the SVMULTIPHYSICS environment variable, `svmultiphysics` on PATH, then each given
    install script (run; its last output line is the binary's path).
    """
    tried = []
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        path = shutil.which(env) or (env if os.access(env, os.X_OK) else None)
        if path:
            return path, f"{ENV_VAR}={env}"
        tried.append(f"{ENV_VAR}={env} is not an executable")
    on_path = shutil.which("svmultiphysics")
    if on_path:
        return on_path, "svmultiphysics on PATH"
    tried.append("no svmultiphysics on PATH")
    for script in map(Path, install_scripts):
        if not script.is_file():
            tried.append(f"no {script}")
            continue
        run = subprocess.run(["bash", str(script)], capture_output=True, encoding="utf-8", errors="replace")
        last = run.stdout.strip().splitlines()[-1:] if run.stdout.strip() else []
        if run.returncode == 0 and last and os.access(last[0], os.X_OK):
            return last[0], f"installed by {script}"
        tried.append(f"{script} failed (exit {run.returncode}): {run.stderr.strip()[-300:]}")
    return None, "; ".join(tried)


def solver_command(solver: str, xml: str, ranks: int) -> tuple[list[str], dict]:
    """The command and environment that run one solver XML on `ranks` MPI ranks, as the run script does."""
    launcher = mpi_launcher()
    env = dict(os.environ)
    if os.geteuid() == 0:       # Open MPI refuses root unless told; other MPIs ignore these
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    return ([launcher, "-n", str(ranks)] if launcher else []) + [solver, xml], env


def mpi_launcher() -> str | None:
    return shutil.which("mpiexec") or shutil.which("mpirun")


def run_simulation(folder: str | os.PathLike, solver: str, ranks: int = 2,
                   timeout_s: float | None = None) -> subprocess.CompletedProcess:
    """Run `run_svmultiphysics.sh` in the folder as a user would (SVMP, NPROC, MPIEXEC)."""
    launcher = mpi_launcher()
    env = dict(os.environ, SVMP=solver, NPROC=str(ranks), MPIEXEC=launcher or "")
    return subprocess.run(["bash", str(Path(folder) / "run_svmultiphysics.sh")], env=env, capture_output=True,
                          encoding="utf-8", errors="replace", timeout=timeout_s)
