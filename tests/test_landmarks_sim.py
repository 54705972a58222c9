"""Simulated landmark placement (vict.landmarks_sim) on a sphere with a known similarity."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vict.errors import VictError
from vict.io import Markups, read_fcsv, write_fcsv, write_stl
from vict.landmarks_sim import closest_surface_points, place_landmarks

SCALE = 0.5  # reconstruction units per mm
RADIUS_MM = 20.0
CENTRE_CT = np.array([5.0, 40.0, -3.0])


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


R_TRUE = _rotation(3)
T_TRUE = np.array([1.0, -2.0, 0.5])


def _to_rec(p_ct: np.ndarray) -> np.ndarray:
    return SCALE * np.asarray(p_ct) @ R_TRUE.T + T_TRUE


def _on_sphere(direction, radius=RADIUS_MM) -> list[float]:
    d = np.asarray(direction, float)
    return (CENTRE_CT + radius * d / np.linalg.norm(d)).tolist()


@pytest.fixture
def specimen(tmp_path):
    import trimesh

    lms = [
        {"label": "L_a", "side": "L", "xyz_lps": _on_sphere([1, 0, 0]), "stages": ["pre", "maxillary", "ethmoid"]},
        {"label": "L_b", "side": "L", "xyz_lps": _on_sphere([0, 1, 0]), "stages": ["pre", "maxillary", "ethmoid"]},
        {"label": "L_c", "side": "L", "xyz_lps": _on_sphere([0, 0, 1]), "stages": ["pre", "maxillary", "ethmoid"]},
        {"label": "L_d", "side": "L", "xyz_lps": _on_sphere([1, 1, -1]), "stages": ["pre", "maxillary", "ethmoid"]},
        {"label": "L_gone", "side": "L", "xyz_lps": _on_sphere([-1, 0, 0]), "stages": ["pre", "maxillary"]},
        {"label": "L_far", "side": "L", "xyz_lps": _on_sphere([0, -1, 0], RADIUS_MM + 6),
         "stages": ["pre", "maxillary", "ethmoid"]},
        {"label": "R_a", "side": "R", "xyz_lps": _on_sphere([0, 0, -1]), "stages": ["pre", "maxillary", "ethmoid"]},
    ]
    (tmp_path / "anatomy.json").write_text(json.dumps({"landmarks": lms}))
    write_fcsv(Markups(labels=[lm["label"] for lm in lms], points_lps=np.array([lm["xyz_lps"] for lm in lms])),
               tmp_path / "landmarks_ct.fcsv")
    rng = np.random.default_rng(0)
    centres = CENTRE_CT + rng.uniform(-8, 8, size=(12, 3))
    frames = []
    for k, c in enumerate(centres):
        pose = np.eye(4)
        pose[:3, :3] = _rotation(10 + k)
        pose[:3, 3] = -pose[:3, :3] @ c
        frames.append({"name": f"frame_{k:05d}", "cam_from_world": pose.tolist()})
    (tmp_path / "cameras.json").write_text(json.dumps({"units": "mm", "frames": frames}))
    est = _to_rec(centres)
    write_fcsv(Markups(labels=[f["name"] for f in frames] + ["origin"], points_lps=np.vstack([est, est[:1] + 50])),
               tmp_path / "cameras.fcsv")
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=SCALE * RADIUS_MM)
    sphere.apply_translation(_to_rec(CENTRE_CT))
    write_stl(sphere, tmp_path / "recon.stl")
    args = [tmp_path / n for n in ("landmarks_ct.fcsv", "anatomy.json", "cameras.json", "cameras.fcsv",
                                   "recon.stl")]
    return args, {lm["label"]: np.array(lm["xyz_lps"]) for lm in lms}, tmp_path


def test_places_the_surviving_reconstructed_landmarks(specimen):
    args, truth, tmp = specimen
    out = tmp / "landmarks_rec.fcsv"
    rep = place_landmarks(*args, out, interval="ethmoid", side="L", noise_mm=0.5, seed=4)
    assert rep["placed"] == ["L_a", "L_b", "L_c", "L_d"]
    assert set(rep["dropped"]) == {"L_gone", "L_far"}
    assert "resected" in rep["dropped"]["L_gone"] and "not reconstructed" in rep["dropped"]["L_far"]
    assert rep["scale"] == pytest.approx(SCALE, rel=1e-9)
    assert rep["camera_residual_mm"]["rms"] < 1e-9
    written = read_fcsv(out)
    assert written.labels == rep["placed"]
    centre_rec = _to_rec(CENTRE_CT)
    for lab, p in zip(written.labels, written.points_lps):
        assert abs(np.linalg.norm(p - centre_rec) - SCALE * RADIUS_MM) < 0.02  # on the surface
        err_mm = np.linalg.norm(p - _to_rec(truth[lab])) / SCALE
        assert err_mm == pytest.approx(rep["error_mm"][lab], abs=1e-3)
        assert err_mm < 2.5  # 0.5 mm noise per axis, tangential part survives the snap
    assert max(rep["error_mm"].values()) > 0.05  # noise was applied


def test_without_noise_the_clicks_are_the_mapped_truth(specimen):
    args, truth, tmp = specimen
    rep = place_landmarks(*args, tmp / "exact.fcsv", interval="maxillary", side="L", noise_mm=0.0)
    assert "L_gone" in rep["placed"] and set(rep["dropped"]) == {"L_far"}
    assert max(rep["error_mm"].values()) < 0.05
    again = place_landmarks(*args, tmp / "again.fcsv", interval="maxillary", side="L", noise_mm=0.7, seed=1)
    twice = place_landmarks(*args, tmp / "twice.fcsv", interval="maxillary", side="L", noise_mm=0.7, seed=1)
    assert again["error_mm"] == twice["error_mm"]


def test_too_few_landmarks_is_an_error_naming_the_counts(specimen):
    args, _, tmp = specimen
    with pytest.raises(VictError, match=r"only 1 of the 1 surviving R landmarks"):
        place_landmarks(*args, tmp / "r.fcsv", interval="ethmoid", side="R")
    assert not (tmp / "r.fcsv").exists()


def test_closest_surface_points_on_a_triangle():
    import trimesh

    tri = trimesh.Trimesh(vertices=[[0, 0, 0], [4, 0, 0], [0, 4, 0]], faces=[[0, 1, 2]], process=False)
    q, d = closest_surface_points(tri, np.array([[1.0, 1.0, 3.0], [-2.0, -1.0, 0.0]]))
    assert np.allclose(q, [[1, 1, 0], [0, 0, 0]]) and np.allclose(d, [3.0, np.sqrt(5)])


def test_seen_in_video_needs_a_frame_whose_surface_is_the_point():
    from vict.landmarks_sim import seen_in_video

    K = np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]])
    P = np.eye(4)[None]  # camera at the origin looking along +z
    depth = np.full((1, 10, 10), 20.0)  # a wall at z = 20
    pts = np.array([[0.0, 0.0, 20.0],   # on the wall, in view
                    [0.0, 0.0, 12.0],   # in front of the wall: the wall there is 8 mm off
                    [50.0, 0.0, 20.0],  # outside the image
                    [0.0, 0.0, -5.0]])  # behind the camera
    d = seen_in_video(pts, K, P, depth)
    assert d[0] == 0.0 and d[1] == pytest.approx(8.0) and np.isinf(d[2:]).all()
    depth[0, 5, 5] = np.nan  # nothing hit through that pixel
    assert np.isinf(seen_in_video(pts[:1], K, P, depth)[0])


def test_the_minimum_is_made_up_from_the_nearest_unreconstructed_landmarks(specimen):
    args, _, tmp = specimen
    rep = place_landmarks(*args, tmp / "five.fcsv", interval="ethmoid", side="L", noise_mm=0.0, min_landmarks=5)
    assert rep["placed"] == ["L_a", "L_b", "L_c", "L_d", "L_far"]
    assert set(rep["placed_beyond_snap"]) == {"L_far"} and rep["placed_beyond_snap"]["L_far"] > 3.0
    assert set(rep["dropped"]) == {"L_gone"}  # resected landmarks are never clicked
    assert read_fcsv(tmp / "five.fcsv").labels == rep["placed"]


def test_the_sfm_cameras_json_ties_the_frames_by_centres_and_orientations(specimen):
    args, truth, tmp = specimen
    # The SfM's cameras.json: the same cameras in the reconstruction's frame (x_rec = s R x_ct + t), named
    # by their image files as COLMAP names them.
    true = json.loads((tmp / "cameras.json").read_text())
    frames = []
    for f in true["frames"]:
        pose = np.asarray(f["cam_from_world"])
        rot, centre = pose[:3, :3] @ R_TRUE.T, _to_rec(-pose[:3, :3].T @ pose[:3, 3])
        rec = np.eye(4)
        rec[:3, :3], rec[:3, 3] = rot, -rot @ centre
        frames.append({"name": f["name"] + ".png", "cam_from_world": rec.tolist()})
    (tmp / "sfm_cameras.json").write_text(json.dumps({"frames": frames}))
    rep = place_landmarks(*args, tmp / "poses.fcsv", interval="maxillary", side="L", noise_mm=0.0,
                          rec_cameras_json=tmp / "sfm_cameras.json")
    assert rep["alignment"] == "poses" and rep["camera_pairs"] == 12
    assert rep["scale"] == pytest.approx(SCALE, rel=1e-9) and rep["camera_residual_mm"]["rms"] < 1e-9
    np.testing.assert_allclose(np.asarray(rep["T_rec_from_ct"])[:3, :3], SCALE * R_TRUE, atol=1e-9)
    assert max(rep["error_mm"].values()) < 0.05
    with pytest.raises(VictError, match="not a cameras.json"):
        place_landmarks(*args, tmp / "bad.fcsv", interval="maxillary", side="L", rec_cameras_json=tmp / "nope.json")
