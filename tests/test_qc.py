"""The per-reconstruction QC against truth (vict.qc), on a hand-made scene with known errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vict.io import Markups, write_fcsv
from vict.geometry import backproject
from vict.qc import recon_qc, rotation_errors_deg

W, H, Z = 64, 48, 10.0  # image size and the wall's distance, mm
K = np.array([[32.0, 0, W / 2], [0, 32.0, H / 2], [0, 0, 1]])  # a pixel: 0.31 mm on the wall


def _scene(tmp_path, *, shift_mm=(0.0, 0.0, 0.0), depth_bias_mm=0.0):
    """Cameras along x looking at the wall z = 10 mm; the reconstruction is the truth under a
    similarity (s = 0.2), with a depth bias; the registration is the true one plus ``shift_mm``."""
    s, R, t = 0.2, Rotation.from_euler("xyz", [20, -10, 35], degrees=True).as_matrix(), np.array([1.0, -2.0, 0.5])
    truth, rec, sfm, nerf, fuse, reg = (tmp_path / n for n in ("truth", "rec", "sfm", "nerf", "fuse", "reg"))
    for d in (truth, sfm, nerf, fuse, reg):
        d.mkdir()
    names = [f"frame_{i:05d}" for i in range(6)]
    true_frames, est_frames = [], []
    for i, name in enumerate(names):
        c = np.array([2.0 * i, 0.3 * i * i, 0.5 * np.sin(i)])
        P = np.eye(4)
        P[:3, 3] = -c
        true_frames.append({"name": name, "cam_from_world": P.tolist()})
        Q = np.eye(4)
        Q[:3, :3] = R.T
        Q[:3, 3] = -R.T @ t - s * c
        est_frames.append({"name": f"{name}.png", "cam_from_world": Q.tolist()})
    depth = np.full((6, H, W), Z - 0.0, np.float32)
    (truth / "cameras_complete_L.json").write_text(json.dumps({"width": W, "height": H, "K": K.tolist(),
                                                               "units": "mm", "frames": true_frames}))
    np.savez(truth / "depth_complete_L.npz", depth_mm=depth, names=np.array(names))
    (sfm / "cameras.json").write_text(json.dumps({"width": W, "height": H, "K": K.tolist(), "units": "colmap",
                                                  "frames": est_frames}))
    est = (depth + depth_bias_mm) * s
    np.savez(nerf / "depth.npz", names=np.array([f"{n}.png" for n in names]), depth=est, depth_nerf=est * 1.1,
             valid=np.ones_like(est, bool), depth_stereo=est)
    import trimesh

    v = np.array([[0, 0, Z], [10, 0, Z], [10, 5, Z], [0, 5, Z]], float)  # inside every view's union
    v_rec = s * v @ R.T + t
    trimesh.Trimesh(v_rec, [[0, 1, 2], [0, 2, 3]]).export(fuse / "recon.stl")
    T = np.eye(4)
    T[:3, :3] = R.T / s
    T[:3, 3] = -R.T @ t / s + np.asarray(shift_mm)
    (reg / "rec_to_ct.json").write_text(json.dumps({"matrix": T.tolist(), "scale": 1 / s, "fre_mm": 0.3,
                                                    "method": "landmarks"}))
    write_fcsv(Markups(labels=["L_a", "L_b", "R_c"], points_lps=np.array([[0, 0, Z], [5, 5, Z], [9, 1, Z]])),
               tmp_path / "landmarks_ct.fcsv")
    (truth / "anatomy.json").write_text(json.dumps({"landmarks": [{"label": "L_a", "side": "L"},
                                                                  {"label": "L_b", "side": "L"},
                                                                  {"label": "R_c", "side": "R"}]}))
    return dict(surface_step=1, sfm_dir=sfm, nerf_dir=nerf, fuse_dir=fuse, truth_dir=truth, interval="complete", side="L",
                register_dir=reg, landmarks_ct=tmp_path / "landmarks_ct.fcsv")


def test_exact_reconstruction_has_zero_errors(tmp_path):
    q = recon_qc(**_scene(tmp_path))
    assert q["pose"]["scale_mm_per_unit"] == pytest.approx(5.0)
    assert q["pose"]["centre_rms_mm"] < 1e-9 and q["pose"]["rotation_max_deg"] < 1e-5
    assert q["depth"]["final"]["median_abs_mm"] == pytest.approx(0.0, abs=1e-5)
    assert q["depth"]["nerf_only"]["median_signed_mm"] == pytest.approx(1.0, rel=1e-4)  # 10% too far
    # (the true surface is the true depth maps' points: half a pixel's diagonal from any point of it)
    assert q["surface"]["accuracy_mm"]["max"] < 0.23 and q["surface"]["fraction_within_1mm"] == 1.0
    assert q["registration"]["tre_max_mm"] < 1e-9 and set(q["registration"]["tre_mm"]) == {"L_a", "L_b"}


def test_known_depth_bias_and_registration_shift_are_measured(tmp_path):
    q = recon_qc(**_scene(tmp_path, shift_mm=(0.0, 1.5, 0.0), depth_bias_mm=-0.5))
    assert q["depth"]["final"]["median_signed_mm"] == pytest.approx(-0.5, abs=1e-4)
    assert q["depth"]["final"]["median_abs_mm"] == pytest.approx(0.5, abs=1e-4)
    assert q["registration"]["tre_mean_mm"] == pytest.approx(1.5)
    assert q["registration"]["surface_displacement_mm"]["max"] == pytest.approx(1.5)


def test_rotation_error_and_backprojection():
    R = Rotation.from_euler("z", 3, degrees=True).as_matrix()
    err = rotation_errors_deg(R[None], np.eye(3)[None], np.eye(3))
    assert err[0] == pytest.approx(3.0)
    d = np.full((2, 3), 4.0)
    P = np.eye(4)
    pts = backproject(d, np.array([[1.0, 0, 1.5], [0, 1.0, 1.0], [0, 0, 1]]), P)
    assert np.allclose(pts[:, 2], 4.0) and pts.shape == (6, 3)
    assert np.allclose(pts[0], [(0.5 - 1.5) * 4, (0.5 - 1.0) * 4, 4])
