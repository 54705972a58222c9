"""Virtual stereo: ZNCC, the baseline-angle search, and depth from a rectified rotated pair."""

from __future__ import annotations

import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from vict.recon.stereo import best_baseline_angle, stereo_depth, stereo_depth_rotated, virtual_camera, zncc  # noqa: E402


def _shift(img, dx, dy):
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT101)


def _texture(h, w, seed=0):
    g = np.random.default_rng(seed)
    noise = g.random((h // 2, w // 2)).astype(np.float32)
    tex = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(tex, 0, 1)


def test_zncc_values():
    a = _texture(40, 50)
    assert zncc(a, a) == pytest.approx(1.0)
    assert zncc(a, 2 * a + 3) == pytest.approx(1.0)
    assert zncc(a, -a) == pytest.approx(-1.0)
    assert zncc(a, np.ones_like(a)) == 0.0
    assert abs(zncc(a, _texture(40, 50, seed=1))) < 0.2


def test_angle_search_recovers_stripe_direction():
    # Stripes running along 40 deg: a shift along 40 deg (or 220) leaves the image unchanged,
    # so the novel view that best matches the image is the one displaced along the stripes.
    h, w = 30, 40
    true = math.radians(40.0)
    normal = np.array([-math.sin(true), math.cos(true)])
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    profile = np.random.default_rng(2).random(200).astype(np.float32)
    s = (u - w / 2) * normal[0] + (v - h / 2) * normal[1]
    img = np.interp(s.ravel() / 1.5 + 100, np.arange(200), profile).reshape(h, w).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[5:-5, 5:-5] = True

    def render(thetas):
        return [_shift(img, 3 * math.cos(t), 3 * math.sin(t)) for t in thetas]

    theta = best_baseline_angle(render, img, np.arange(12) * (2 * math.pi / 12), mask=mask)
    err = min(abs(math.degrees(theta) - 40.0), abs(math.degrees(theta) - 220.0))
    assert err < 4.0


@pytest.mark.parametrize("theta_deg", [0.0, 30.0, 200.0])
def test_depth_of_fronto_parallel_plane(theta_deg):
    h, w, f, b, z = 120, 160, 100.0, 0.4, 8.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    tex = (255 * _texture(h, w, seed=3)).astype(np.uint8)
    theta = math.radians(theta_deg)
    d = f * b / z  # 5 px
    # The novel camera sits at b (cos, sin, 0): the plane moves by -d (cos, sin) in its image.
    novel = _shift(tex, -d * math.cos(theta), -d * math.sin(theta))
    depth = stereo_depth_rotated(tex, novel, K, b, theta)
    ok = np.isfinite(depth)
    assert ok.mean() > 0.6
    assert np.median(np.abs(depth[ok] - z) / z) < 0.02


def test_stereo_depth_masks_and_lr_check():
    h, w = 60, 80
    tex = (255 * _texture(h, w, seed=4)).astype(np.uint8)
    right = _shift(tex, -4.0, 0.0)
    valid = np.ones((h, w), bool)
    valid[:, :20] = False
    depth = stereo_depth(tex, right, 50.0, 1.0, valid=valid)
    assert np.isnan(depth[:, :20]).all()
    ok = np.isfinite(depth)
    assert np.median(depth[ok]) == pytest.approx(12.5, rel=0.02)
    # An unrelated right image gives mostly rejected (LR-inconsistent / non-unique) matches.
    noise = (255 * np.random.default_rng(5).random((h, w))).astype(np.uint8)
    assert np.isfinite(stereo_depth(tex, noise, 50.0, 1.0)).mean() < 0.3


def test_virtual_camera_centre():
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    V = virtual_camera(T, 0.5, math.radians(90))
    centre = -V[:3, :3].T @ V[:3, 3]
    assert np.allclose(centre, -T[:3, 3] + [0.0, 0.5, 0.0])
