"""Numpy helpers on tetrahedral meshes vectorised over motion states: planes, node adjacency.

Signed tet volumes live in `heartmodel.geometry.quality` (batched over states too).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..geometry.quality import signed_tet_volumes  # noqa: F401  (re-exported for the motion stage)


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane through `points` (..., n, 3): (centroid (...,3), unit normal (...,3))."""
    centroid = points.mean(axis=-2)
    centred = points - centroid[..., None, :]
    cov = np.einsum("...ni,...nj->...ij", centred, centred)
    _, vectors = np.linalg.eigh(cov)          # ascending eigenvalues: first = normal
    return centroid, vectors[..., :, 0]


def project_to_plane(points: np.ndarray, centroid: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Orthogonal projection of points (..., n, 3) onto planes given per leading index."""
    dist = np.einsum("...ni,...i->...n", points - centroid[..., None, :], normal)
    return points - dist[..., None] * normal[..., None, :]


def planarity_mm(points: np.ndarray) -> np.ndarray:
    """Max distance of the points (..., n, 3) from their least-squares plane."""
    centroid, normal = fit_plane(points)
    dist = np.einsum("...ni,...i->...n", points - centroid[..., None, :], normal)
    return np.abs(dist).max(axis=-1)


def node_adjacency(tets: np.ndarray, n_points: int) -> sp.csr_matrix:
    """Symmetric 0/1 node adjacency matrix from tet edges."""
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
    i = tets[:, pairs[:, 0]].ravel()
    j = tets[:, pairs[:, 1]].ravel()
    a = sp.coo_matrix((np.ones(len(i) * 2, np.float32), (np.r_[i, j], np.r_[j, i])),
                      shape=(n_points, n_points)).tocsr()
    a.data[:] = 1.0                           # duplicates summed: back to 0/1
    return a


def edge_lengths(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
    return np.linalg.norm(points[tets[:, pairs[:, 0]]] - points[tets[:, pairs[:, 1]]], axis=-1)
