"""The real-depth bench's swap of the two SfMs' frames (bench/bench_real_depth.py --swap)."""

import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).parents[1] / "bench"))

from bench_real_depth import project_points, swap_frames  # noqa: E402


def _poses(n: int, rng) -> np.ndarray:
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.2, (n, 3))).as_matrix()
    P[:, :3, 3] = rng.normal(0, 0.5, (n, 3)) + [0, 0, 6]
    return P


def test_swapped_points_project_where_the_other_sfm_sees_them():
    # vict's SfM is the published one seen through a similarity (another unit, origin and orientation): the
    # published points brought into vict's world project with vict's poses to the published pixels, their
    # depths in vict's unit; vict's points brought into the published world likewise.
    rng = np.random.default_rng(3)
    P_pub = _poses(12, rng)
    s, R = 0.37, Rotation.from_rotvec([0.3, -1.1, 0.4]).as_matrix()
    t = np.array([2.0, -5.0, 1.5])
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = s * R, t  # x_pub = s R x_vict + t
    P_vict = P_pub @ S
    P_vict[:, :3, :] /= s  # a camera of vict's world: unit rotation, translation in vict's unit
    pts_pub = rng.normal(0, 1.0, (200, 3))
    pts_vict = ((pts_pub - t) @ R) / s
    pub_in_vict, vict_in_pub = swap_frames(P_vict, P_pub, pts_pub, pts_vict)
    np.testing.assert_allclose(pub_in_vict, pts_vict, atol=1e-9)
    np.testing.assert_allclose(vict_in_pub, pts_pub, atol=1e-9)
    K = np.array([[300.0, 0, 320], [0, 300, 180], [0, 0, 1]])
    uv_p, z_p = project_points(pts_pub, P_pub[0], K, (640, 360))
    uv_v, z_v = project_points(pub_in_vict, P_vict[0], K, (640, 360))
    np.testing.assert_allclose(uv_v, uv_p, atol=1e-6)
    np.testing.assert_allclose(z_v * s, z_p, rtol=1e-9)
