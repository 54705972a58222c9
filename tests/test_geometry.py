"""vict.geometry: the similarity between two sets of the same cameras, from centres and orientations."""

import numpy as np
from scipy.spatial.transform import Rotation

from vict.geometry import camera_centres, pose_similarity, rotation_angle_deg, similarity_align


def _poses(centres, rotations):
    P = np.tile(np.eye(4), (len(centres), 1, 1))
    P[:, :3, :3] = rotations
    P[:, :3, 3] = -np.einsum("nij,nj->ni", rotations, centres)
    return P


def _straight_path(rng, n=60):
    """An endoscope-like path: 40 mm nearly along x (0.3 mm wobble), the scope looking forward."""
    x = np.linspace(0.0, 40.0, n)
    centres = np.column_stack([x, 0.3 * np.sin(x / 3.0), 0.3 * np.cos(x / 5.0)])
    rot = Rotation.from_euler("xyz", rng.normal(scale=10.0, size=(n, 3)), degrees=True) * \
        Rotation.from_euler("y", 90.0, degrees=True)
    return _poses(centres, rot.inv().as_matrix())  # cam_from_world rotations


def _map(P, s, R, t):
    """The same cameras in the frame where x' = s R x + t (camera frames rotate with the world, scale with s)."""
    c = camera_centres(P)
    return _poses(s * c @ R.T + t, P[:, :3, :3] @ R.T)


def test_pose_similarity_recovers_the_roll_that_a_straight_path_leaves_free():
    rng = np.random.default_rng(3)
    P_true = _straight_path(rng)
    R = Rotation.from_euler("xyz", [20.0, -35.0, 50.0], degrees=True).as_matrix()
    s, t = 0.4, np.array([5.0, -2.0, 1.0])
    # The estimate in its own frame: the inverse similarity, with a smooth 0.5 mm drift of the centres across
    # the path (SfM errors are correlated along a video) and 1 degree of rotation noise.
    P_est = _map(P_true, 1 / s, R.T, -(R.T @ t) / s)
    noise = Rotation.from_euler("xyz", rng.normal(scale=1.0, size=(len(P_est), 3)), degrees=True).as_matrix()
    x = camera_centres(P_true)[:, 0]
    drift = np.column_stack([np.zeros_like(x), 0.5 * np.sin(x / 7.0 + 1.0), 0.5 * np.cos(x / 9.0)])
    c_est = camera_centres(_map(_poses(camera_centres(P_true) + drift, P_true[:, :3, :3]), 1 / s, R.T,
                                -(R.T @ t) / s))
    P_est = _poses(c_est, noise @ P_est[:, :3, :3])

    def roll_error(R_fit):
        return np.degrees(np.arccos(np.clip((np.trace(R_fit @ R.T) - 1) / 2, -1, 1)))

    s_c, R_c, _, res_c = similarity_align(camera_centres(P_est), camera_centres(P_true))
    s_p, R_p, t_p, res_p = pose_similarity(P_est, P_true)
    assert roll_error(R_c) > 5.0  # the centres alone turn the frame about the path (5.5 degrees)
    assert roll_error(R_p) < min(2.0, 0.4 * roll_error(R_c))  # 1.4: the drift still pulls a little
    assert abs(s_p - s) / s < 0.01 and abs(s_c - s) / s < 0.01
    # The centres fit about as well either way: centre residuals do not see the roll.
    assert np.sqrt(np.mean(res_p ** 2)) < 1.5 * np.sqrt(np.mean(res_c ** 2)) < 0.6
    np.testing.assert_allclose(res_p, np.linalg.norm(s_p * camera_centres(P_est) @ R_p.T + t_p
                                                     - camera_centres(P_true), axis=1))


def test_pose_similarity_is_exact_on_exact_cameras():
    rng = np.random.default_rng(0)
    P = _straight_path(rng, n=10)
    R = Rotation.from_euler("z", 30.0, degrees=True).as_matrix()
    s, R_fit, t, res = pose_similarity(P, _map(P, 2.5, R, np.array([1.0, 2.0, 3.0])))
    assert abs(s - 2.5) < 1e-9 and np.allclose(R_fit, R) and np.allclose(t, [1.0, 2.0, 3.0])
    assert res.max() < 1e-9


def test_rotation_angle_of_one_matrix_and_of_a_stack():
    Rs = Rotation.from_rotvec(np.radians([[0, 0, 0], [0, 30, 0], [0, 0, 179.9]])).as_matrix()
    np.testing.assert_allclose(rotation_angle_deg(Rs), [0, 30, 179.9], atol=1e-6)
    assert abs(float(rotation_angle_deg(Rs[1])) - 30) < 1e-6
