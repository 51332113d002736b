"""svMultiPhysics prescribed-motion files ("Temporal_and_spatial_values_file_path").

Format (one file per face): a header `ndof n_times n_nodes`; then the n_times time values, one
per line (first 0, strictly increasing, last = period); then for each face node its
GlobalNodeID on a line of its own followed by n_times lines `dx dy dz`: the displacement from
the reference mesh (mesh units, here mm) at each time. The solver interpolates the times
piecewise-linearly and periodically. A node shared by two faces (a cap rim) appears in both
files with the same values.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..atomic import atomic_path
from ..errors import StageError

NDOF = 3


@dataclass
class DisplacementFile:
    times: np.ndarray           # (n_times,)
    global_ids: np.ndarray      # (n_nodes,)
    displacement: np.ndarray    # (n_times, n_nodes, 3)


def check_times(times: np.ndarray, period: float | None = None, what: str = "times") -> None:
    t = np.asarray(times, float)
    if t.ndim != 1 or len(t) < 2:
        raise StageError(f"{what}: need at least 2 time values")
    if t[0] != 0.0:
        raise StageError(f"{what}: first time must be 0, got {t[0]}")
    if np.any(np.diff(t) <= 0):
        raise StageError(f"{what}: time values must increase strictly")
    if period is not None and abs(t[-1] - period) > 1e-9 * max(period, 1.0):
        raise StageError(f"{what}: last time {t[-1]} differs from the period {period}")


def write_displacement_file(path: str | os.PathLike, times: np.ndarray, global_ids: np.ndarray,
                            displacement: np.ndarray, decimals: int = 5) -> None:
    """Write one face's motion; displacement is (n_times, n_nodes, 3)."""
    times = np.asarray(times, float)
    disp = np.asarray(displacement, float)
    ids = np.asarray(global_ids, np.int64)
    check_times(times, what=str(path))
    if disp.shape != (len(times), len(ids), NDOF):
        raise StageError(f"{path}: displacement shape {disp.shape} != ({len(times)}, {len(ids)}, {NDOF})")
    if not np.isfinite(disp).all():
        raise StageError(f"{path}: displacement has non-finite values")
    row = f"%.{decimals}f %.{decimals}f %.{decimals}f\n"
    block = "%d\n" + row * len(times)       # one node: id line + its n_times rows
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(f"{NDOF} {len(times)} {len(ids)}\n")
        fh.write("".join(f"{t:.9g}\n" for t in times))
        per_node = np.ascontiguousarray(disp.transpose(1, 0, 2).reshape(len(ids), -1))
        for start in range(0, len(ids), 2048):   # format in batches: fast, bounded memory
            chunk = per_node[start:start + 2048]
            fh.write("".join(block % ((gid,) + tuple(vals))
                             for gid, vals in zip(ids[start:start + 2048].tolist(), chunk.tolist())))


def read_displacement_file(path: str | os.PathLike) -> DisplacementFile:
    """Parse a displacement file strictly (the solver's reading), for checks and tests."""
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().split()
        if len(header) != 3:
            raise StageError(f"{path}: header must be 'ndof n_times n_nodes'")
        ndof, n_times, n_nodes = (int(v) for v in header)
        times = np.array([float(fh.readline()) for _ in range(n_times)])
        ids = np.zeros(n_nodes, np.int64)
        disp = np.zeros((n_times, n_nodes, ndof))
        for i in range(n_nodes):
            line = fh.readline().split()
            if len(line) != 1:
                raise StageError(f"{path}: expected a GlobalNodeID line for node {i + 1}, got {line}")
            ids[i] = int(line[0])
            rows = [fh.readline().split() for _ in range(n_times)]
            if any(len(r) != ndof for r in rows):
                raise StageError(f"{path}: node {ids[i]} has rows without {ndof} values")
            disp[:, i] = np.array(rows, float)
        if fh.read().strip():
            raise StageError(f"{path}: trailing data after {n_nodes} nodes")
    return DisplacementFile(times=times, global_ids=ids, displacement=disp)
