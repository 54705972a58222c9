"""Read a published endoscopic SfM reconstruction (Liu et al., CVPR 2020 layout) as a reference.

The real sinus sequence that vict measures itself against (``../shared/reference/endoscopy/
jhu_sinus_seq01``) comes with the authors' own SfM: ``motion.yaml`` (per view a camera centre
``position`` and a quaternion ``orientation`` (x, y, z, w) of the camera in the world, ROS
style), ``visible_view_indexes`` (the source frame index of each pose, in order),
``structure.ply`` (sparse points, same frame and arbitrary scale) and ``intrinsics.json``. It is a
reference, not ground truth: compare camera centres after a similarity alignment, and depth
after a scale fit.

The orientation is world_from_camera in OpenCV's camera axes (x right, y down, z forward); this
was checked on the data: with it, 100% of structure.ply's points in front of the first camera
project inside the field of view, and their depth is positive.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vict.errors import VictError

__all__ = ["PublishedSfm", "read_published_sfm", "quaternion_matrix"]


@dataclass
class PublishedSfm:
    """A published trajectory and sparse cloud (arbitrary, unknown scale)."""

    frame_indices: np.ndarray
    """int [N]: source frame index of each view (``frames/<index, 8 digits>.jpg``)."""
    cam_from_world: np.ndarray
    """float64 [N, 4, 4] OpenCV / COLMAP poses."""
    points: np.ndarray
    """float64 [P, 3] sparse points in the same world frame."""
    intrinsics: dict | None
    """intrinsics.json of the frames, when present."""

    @property
    def centres(self) -> np.ndarray:
        """[N, 3] camera centres in the world."""
        R, t = self.cam_from_world[:, :3, :3], self.cam_from_world[:, :3, 3]
        return -np.einsum("nji,nj->ni", R, t)

    def path_length(self) -> float:
        """Length of the camera path (sum of the steps between consecutive centres)."""
        return float(np.linalg.norm(np.diff(self.centres, axis=0), axis=1).sum())


def quaternion_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] of a unit quaternion (x, y, z, w) (normalised first)."""
    x, y, z, w = np.asarray(q_xyzw, float) / np.linalg.norm(q_xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


_POSE = re.compile(r"position:\s*x:\s*(\S+)\s*y:\s*(\S+)\s*z:\s*(\S+)\s*"
                   r"orientation:\s*x:\s*(\S+)\s*y:\s*(\S+)\s*z:\s*(\S+)\s*w:\s*(\S+)")


def _read_ply_xyz(path: Path) -> np.ndarray:
    """The vertex x, y, z of an ASCII PLY (the first three properties of ``element vertex``)."""
    with open(path) as fh:
        n_vertex, in_header = None, True
        while in_header:
            line = fh.readline()
            if not line:
                raise VictError(f"{path}: PLY header has no end_header")
            if line.startswith("format") and "ascii" not in line:
                raise VictError(f"{path}: only ASCII PLY is read here")
            if line.startswith("element vertex"):
                n_vertex = int(line.split()[2])
            in_header = not line.startswith("end_header")
        if n_vertex is None:
            raise VictError(f"{path}: PLY has no vertex element")
        rows = [fh.readline().split()[:3] for _ in range(n_vertex)]
    return np.asarray(rows, float)


def read_published_sfm(folder: str | os.PathLike) -> PublishedSfm:
    """Read ``motion.yaml``, ``visible_view_indexes``, ``structure.ply`` and ``intrinsics.json``.

    Raises
    ------
    VictError
        A missing file, or as many poses as view indices.
    """
    import json

    folder = Path(folder)
    try:
        text = (folder / "motion.yaml").read_text()
        indices = np.array([int(v) for v in (folder / "visible_view_indexes").read_text().split()])
    except OSError as exc:
        raise VictError(f"{folder}: not a published SfM folder ({exc}); it needs motion.yaml and "
                        "visible_view_indexes") from None
    poses = np.array(_POSE.findall(text), float)
    if len(poses) != len(indices):
        raise VictError(f"{folder}: motion.yaml has {len(poses)} poses for {len(indices)} view indices")
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    for k, p in enumerate(poses):
        R_world_from_cam = quaternion_matrix(p[3:7])
        T[k, :3, :3] = R_world_from_cam.T
        T[k, :3, 3] = -R_world_from_cam.T @ p[:3]
    points = _read_ply_xyz(folder / "structure.ply") if (folder / "structure.ply").is_file() else np.zeros((0, 3))
    intr_path = folder / "intrinsics.json"
    intrinsics = json.loads(intr_path.read_text()) if intr_path.is_file() else None
    return PublishedSfm(indices, T, points, intrinsics)
