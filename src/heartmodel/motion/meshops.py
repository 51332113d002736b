"""Small numpy helpers on tetrahedral meshes: signed volumes, planes, node adjacency.

Kept local to the motion package until `heartmodel.geometry.quality` is shared (the lead
dedups); everything here is vectorised over tets / states.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def signed_tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume det[b-a, c-a, d-a] / 6 of each tet (a, b, c, d) in mm^3.

    `points` may carry leading state axes: (..., n_points, 3) -> (..., n_tets). Coordinates are
    gathered per component from a (..., 3, n) copy: contiguous gathers, ~5x faster than
    gathering xyz rows, which matters when every interpolated state is checked.
    """
    points = np.asarray(points, np.float64)
    lead = points.shape[:-2]
    xyz = np.ascontiguousarray(np.moveaxis(points.reshape((-1,) + points.shape[-2:]), -1, -2))
    corner = [np.ascontiguousarray(tets[:, k]) for k in range(4)]
    a = xyz[:, :, corner[0]]
    u = xyz[:, :, corner[1]] - a
    v = xyz[:, :, corner[2]] - a
    w = xyz[:, :, corner[3]] - a
    det = (u[:, 0] * (v[:, 1] * w[:, 2] - v[:, 2] * w[:, 1])
           + u[:, 1] * (v[:, 2] * w[:, 0] - v[:, 0] * w[:, 2])
           + u[:, 2] * (v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0]))
    return (det / 6.0).reshape(lead + (len(tets),))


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
