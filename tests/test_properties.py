"""Property-based tests of the geometry helpers on random valid inputs (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from heartmodel.cohort import natural_sorted
from heartmodel.geometry import planes, quality
from heartmodel.motion import meshops
from heartmodel.motion.interpolate import Trajectory

finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
unit = arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.2).map(
    lambda v: v / np.linalg.norm(v))


def plane_basis(normal):
    helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)


@settings(max_examples=60, deadline=None)
@given(origin=vec3, normal=unit, seed=st.integers(0, 2**31 - 1), n=st.integers(5, 200),
       noise=st.floats(0, 0.5))
def test_plane_fit_recovers_plane_and_projection_makes_it_flat(origin, normal, seed, n, noise):
    rng = np.random.default_rng(seed)
    u, v = plane_basis(normal)
    coords = rng.uniform(-20, 20, size=(n, 2))
    coords[:3] = [[-20, -20], [20, -20], [0, 20]]         # never degenerate (collinear)
    points = origin + coords[:, :1] * u + coords[:, 1:] * v + rng.normal(0, noise, (n, 1)) * normal
    for fit in (planes.fit_plane, meshops.fit_plane):
        centre, fitted = fit(points)
        assert abs(abs(fitted @ normal) - 1) < 1e-3 + 0.05 * noise
        assert abs((centre - origin) @ normal) <= 3 * noise + 1e-9
        flat = planes.project_to_plane(points, centre, fitted)
        assert planes.cap_planarity(flat) < 1e-8
        # projection moves each point only along the normal, by its distance to the plane
        moved = points - flat
        assert np.allclose(np.cross(moved, fitted), 0, atol=1e-8)
    assert np.isclose(planes.cap_planarity(points), meshops.planarity_mm(points), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(corners=arrays(np.float64, (4, 3), elements=finite), shift=vec3,
       matrix=arrays(np.float64, (3, 3), elements=st.floats(-3, 3)))
def test_signed_tet_volume_is_orientation_and_affine_consistent(corners, shift, matrix):
    tets = np.array([[0, 1, 2, 3]])
    vol = quality.signed_tet_volumes(corners, tets)[0]
    u, v, w = corners[1:] - corners[0]
    assert np.isclose(vol, np.linalg.det(np.array([u, v, w])) / 6.0, rtol=1e-9, atol=1e-9)
    swapped = quality.signed_tet_volumes(corners, np.array([[1, 0, 2, 3]]))[0]
    assert np.isclose(swapped, -vol, rtol=1e-9, atol=1e-9)
    assert np.isclose(quality.signed_tet_volumes(corners + shift, tets)[0], vol, rtol=1e-6, atol=1e-6)
    mapped = quality.signed_tet_volumes(corners @ matrix.T, tets)[0]
    assert np.isclose(mapped, np.linalg.det(matrix) * vol, rtol=1e-6, atol=1e-6 * (1 + abs(vol)) * 30)


@settings(max_examples=40, deadline=None)
@given(n_frames=st.integers(3, 20), n_nodes=st.integers(1, 30), reference=st.integers(0, 19),
       period=st.floats(0.3, 2.0), seed=st.integers(0, 2**31 - 1))
def test_periodic_cubic_interpolation_passes_through_frames_and_closes(n_frames, n_nodes, reference,
                                                                    period, seed):
    reference %= n_frames
    rng = np.random.default_rng(seed)
    frames = rng.normal(0, 5, size=(n_frames, n_nodes, 3))
    trajectory = Trajectory(frames, reference, period, method="cubic")
    for index in range(n_frames):
        np.testing.assert_allclose(trajectory(trajectory.frame_tau(index))[0], frames[index], atol=1e-9)
    np.testing.assert_allclose(trajectory(0.0)[0], frames[reference], atol=1e-9)
    np.testing.assert_allclose(trajectory(period)[0], trajectory(0.0)[0], atol=1e-9)
    # periodic in its first derivative too: no kink where the cycle closes
    # (a kink would differ by the order of the velocity scale, max|x| * n_frames / period)
    eps = 1e-7 * period
    left = (trajectory(period - eps)[0] - trajectory(period - 2 * eps)[0]) / eps
    right = (trajectory(eps)[0] - trajectory(0.0)[0]) / eps
    np.testing.assert_allclose(left, right, atol=1e-3 * np.abs(frames).max() * n_frames / period)


@given(st.lists(st.integers(0, 10**6), min_size=1, max_size=30, unique=True), st.sampled_from(["phase", "t_", "x"]))
def test_natural_sort_orders_frame_numbers_numerically(numbers, prefix):
    names = [f"{prefix}{n}.nii.gz" for n in numbers]
    assert natural_sorted(names) == [f"{prefix}{n}.nii.gz" for n in sorted(numbers)]
