"""Mesh quality measures (pure numpy) on tetrahedra and surfaces with known answers."""

import numpy as np
import pytest

from heartmodel.geometry.quality import (dihedral_angles, is_closed_manifold, mesh_volume_ml, radius_ratio,
                                         signed_tet_volumes, surface_checks, tet_quality)

REGULAR = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
CORNER = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
CUBE_POINTS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 10.0
CUBE_TRIS = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def test_signed_volume_of_corner_tet_and_its_mirror():
    assert signed_tet_volumes(CORNER, np.array([[0, 1, 2, 3]]))[0] == pytest.approx(1 / 6)
    assert signed_tet_volumes(CORNER, np.array([[0, 2, 1, 3]]))[0] == pytest.approx(-1 / 6)


def test_regular_tet_angles_and_radius_ratio():
    tet = np.array([[0, 1, 2, 3]])
    if signed_tet_volumes(REGULAR, tet)[0] < 0:
        tet = tet[:, [0, 2, 1, 3]]
    assert np.allclose(dihedral_angles(REGULAR, tet), np.degrees(np.arccos(1 / 3)))
    assert radius_ratio(REGULAR, tet)[0] == pytest.approx(1.0)
    q = tet_quality(REGULAR, tet)
    assert q["non_positive_tets"] == 0 and q["min_dihedral_deg"] == pytest.approx(70.5288, abs=1e-3)


def test_corner_tet_angles_and_flat_tet_ratio():
    angles = np.sort(dihedral_angles(CORNER, np.array([[0, 1, 2, 3]]))[0])
    assert np.allclose(angles[:3], np.degrees(np.arccos(1 / np.sqrt(3))))
    assert np.allclose(angles[3:], 90.0)
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-6]])
    assert radius_ratio(flat, np.array([[0, 1, 2, 3]]))[0] < 1e-4


def test_cube_surface_and_tets_volume():
    assert mesh_volume_ml(CUBE_POINTS, CUBE_TRIS) == pytest.approx(1.0)
    ok, why = is_closed_manifold(CUBE_POINTS, CUBE_TRIS)
    assert ok, why
    ok, why = is_closed_manifold(CUBE_POINTS, CUBE_TRIS[:, ::-1])
    assert not ok and "inwards" in why
    checks = surface_checks(CUBE_POINTS, CUBE_TRIS[:-1])
    assert checks["boundary_edges"] == 3
    # five tets of a cube (corner tets + the middle one)
    tets = np.array([[0, 1, 2, 4], [3, 2, 1, 7], [5, 4, 7, 1], [6, 7, 4, 2], [1, 2, 4, 7]])
    vols = signed_tet_volumes(CUBE_POINTS, tets)
    tets[vols < 0] = tets[vols < 0][:, [0, 2, 1, 3]]
    assert mesh_volume_ml(CUBE_POINTS, tets) == pytest.approx(1.0)
