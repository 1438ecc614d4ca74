import numpy as np

from insim.base import rotations as r


def _random_rph(rng, n=500):
    return np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n),
                            rng.uniform(-np.pi, np.pi, n)])


def test_euler_dcm_round_trip(rng):
    rph = _random_rph(rng)
    C = r.euler_to_dcm(rph)
    np.testing.assert_allclose(C @ np.swapaxes(C, -1, -2), np.broadcast_to(np.eye(3), C.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, atol=1e-13)
    np.testing.assert_allclose(r.dcm_to_euler(C), rph, atol=1e-10)


def test_heading_rotates_forward_axis_to_east():
    C = r.euler_to_dcm([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    C = r.euler_to_dcm([0.0, 0.3, 0.0])  # nose up: forward axis points up (negative down)
    assert (C @ [1, 0, 0])[2] < 0
    C = r.euler_to_dcm([0.3, 0.0, 0.0])  # right wing down: body y gains a down component
    assert (C @ [0, 1, 0])[2] > 0


def test_quaternion_and_rotvec_round_trips(rng):
    C = r.euler_to_dcm(_random_rph(rng))
    np.testing.assert_allclose(r.quat_to_dcm(r.dcm_to_quat(C)), C, atol=1e-13)
    rv = rng.normal(size=(300, 3))
    rv *= (rng.uniform(0, 3.0, 300) / np.linalg.norm(rv, axis=1))[:, None]
    np.testing.assert_allclose(r.dcm_to_rotvec(r.rotvec_to_dcm(rv)), rv, atol=1e-10)


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 50, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r.skew(a), b), np.cross(a, b),
                               atol=1e-14)


def test_small_angle_error_convention():
    phi = np.array([1e-4, -2e-4, 3e-4])
    C = r.euler_to_dcm([0.1, 0.2, 0.3])
    C_est = (np.eye(3) - r.skew(phi)) @ C
    np.testing.assert_allclose(r.small_angle_error(C_est, C), phi, rtol=1e-3)
