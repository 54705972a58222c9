"""Real sinus endoscopy (../shared/reference/endoscopy/jhu_sinus_seq01; GPL-3.0, Liu et al., CVPR 2020):
the published SfM reads in its documented convention, and vict's default frames + SfM register a
real clip close to the published trajectory. Skipped where ../shared is absent (a clean clone)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

SEQ = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "endoscopy" / "jhu_sinus_seq01"
pytestmark = pytest.mark.skipif(not SEQ.is_dir(), reason="../shared/reference/endoscopy is absent")


@pytest.fixture(scope="module")
def published():
    from vict.io.published_sfm import read_published_sfm

    return read_published_sfm(SEQ)


def test_published_sfm_reads_and_projects_into_the_field_of_view(published):
    import cv2

    assert len(published.frame_indices) == 381 and published.frame_indices[0] == 2603
    assert published.points.shape == (26230, 3)
    R = published.cam_from_world[:, :3, :3]
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-6)
    # The first pose's centre is motion.yaml's first position (1.68832, -2.52721, 1.63187).
    assert np.allclose(published.centres[0], [1.68832, -2.52721, 1.63187], atol=1e-5)
    # With world_from_camera quaternions, the cloud lies in front of the cameras and most of it
    # projects into the round field of view (the other reading of the quaternion puts a third there).
    mask = cv2.imread(str(SEQ / "mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    intr = published.intrinsics
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
    k = 200
    cam = published.points @ R[k].T + published.cam_from_world[k, :3, 3]
    assert (cam[:, 2] > 0).mean() > 0.95
    uv = cam[cam[:, 2] > 0] @ K.T
    col, row = (uv[:, 0] / uv[:, 2]).astype(int), (uv[:, 1] / uv[:, 2]).astype(int)
    inside = (col >= 0) & (col < 960) & (row >= 0) & (row < 540)
    assert mask[row[inside], col[inside]].mean() > 0.8


def test_default_frames_and_sfm_register_a_real_clip(published, tmp_path):
    """60 consecutive real frames through the study's default frames and SfM stages."""
    from vict.geometry import camera_centres, similarity_align
    from vict.recon.frames import extract_frames
    from vict.recon.sfm import run_sfm_on_frames

    clip = tmp_path / "clip"
    clip.mkdir()
    for index in range(2700, 2760):
        shutil.copy(SEQ / "frames" / f"{index:08d}.jpg", clip)
    frames = extract_frames(clip, tmp_path / "frames")
    assert (frames["width"], frames["height"]) == (640, 360)  # auto: the 960x540 source up to 640 wide
    report = run_sfm_on_frames(tmp_path / "frames", tmp_path / "sfm", intrinsics_path=SEQ / "intrinsics.json")
    assert report["features"] == "flow" and report["camera"] == "given"
    assert report["registered"] >= 57  # 95% of 60
    cams = json.loads((tmp_path / "sfm" / "cameras.json").read_text())
    by_index = {int(i): k for k, i in enumerate(published.frame_indices)}
    ref = published.centres[[by_index[int(Path(f["name"]).stem)] for f in cams["frames"]]]
    est = camera_centres(np.array([f["cam_from_world"] for f in cams["frames"]]))
    _, _, _, residuals = similarity_align(est, ref)
    path = np.linalg.norm(np.diff(published.centres[by_index[2700]:by_index[2759] + 1], axis=0), axis=1).sum()
    assert residuals.mean() < 0.03 * path, f"{100 * residuals.mean() / path:.2f}% of the clip's path"
