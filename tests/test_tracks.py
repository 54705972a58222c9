"""Tests of the optical-flow tracker: sub-pixel motion, the mask, pairs of frames, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from vict.recon.tracks import TrackerConfig, pair_matches, track_features


def _texture(h=240, w=320, seed=0):
    """Smooth random blobs (low-texture mucosa in spirit) as uint8."""
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 2.5)
    img = (img - img.min()) / (img.max() - img.min())
    return (40 + 170 * img).astype(np.uint8)


def _shifted(img, dx, dy):
    import cv2

    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.fixture(scope="module")
def sequence():
    base = _texture()
    shifts = [(1.3 * k, -0.7 * k) for k in range(6)]  # sub-pixel steps of a known motion
    return [_shifted(base, dx, dy) for dx, dy in shifts], shifts


def test_tracks_follow_a_known_translation(sequence):
    images, shifts = sequence
    tracks = track_features(images, config=TrackerConfig(max_features=300, clahe_clip=0.0))
    assert all(200 <= len(k) <= 300 for k in tracks.keypoints)
    m = pair_matches(tracks, 0, 5)
    assert len(m) > 100
    moved = tracks.keypoints[5][m[:, 1]] - tracks.keypoints[0][m[:, 0]]
    expected = np.subtract(shifts[5], shifts[0])
    err = np.linalg.norm(moved - expected, axis=1)
    # Away from the reflected border, LK recovers the motion to a small fraction of a pixel.
    inner = np.all((tracks.keypoints[0][m[:, 0]] > 30) & (tracks.keypoints[0][m[:, 0]] < [290, 210]), axis=1)
    assert np.median(err[inner]) < 0.1
    # Every pair index points at the same track in both frames.
    assert np.array_equal(tracks.track_ids[0][m[:, 0]], tracks.track_ids[5][m[:, 1]])


def test_keypoints_are_in_colmap_pixel_convention():
    import cv2

    img = np.zeros((64, 64), np.uint8)
    cv2.rectangle(img, (20, 20), (43, 43), 255, -1)  # corners at pixel centres 20 and 43
    tracks = track_features([img], config=TrackerConfig(max_features=10, clahe_clip=0.0, quality_level=0.1,
                                                        border_px=0))
    kp = tracks.keypoints[0]
    assert len(kp) >= 4
    # OpenCV's corner at integer pixel 20 is COLMAP's 20.5, give or take the corner response's offset.
    assert np.all((np.abs(kp - 20.5) < 1.5) | (np.abs(kp - 43.5) < 1.5))


def test_mask_keeps_tracks_on_tissue(sequence):
    images, _ = sequence
    mask = np.zeros(images[0].shape, bool)
    mask[:, 160:] = True
    tracks = track_features(images, [mask] * len(images), config=TrackerConfig(max_features=200, border_px=4))
    for kp in tracks.keypoints:
        assert len(kp) > 50
        assert kp[:, 0].min() >= 160 + 4 - 0.5 - 2.0  # the eroded mask, plus the motion of one step


def test_same_frames_same_tracks(sequence):
    images, _ = sequence
    a = track_features(images, config=TrackerConfig(max_features=150))
    b = track_features(images, config=TrackerConfig(max_features=150))
    assert all(np.array_equal(x, y) for x, y in zip(a.keypoints, b.keypoints))
    assert all(np.array_equal(x, y) for x, y in zip(a.track_ids, b.track_ids))
    assert a.mean_track_length() > 4.0  # most corners survive all six frames of a pure translation


def test_bad_input():
    with pytest.raises(ValueError, match="at least one image"):
        track_features([])
    with pytest.raises(ValueError, match="one size"):
        track_features([np.zeros((20, 20), np.uint8), np.zeros((20, 30), np.uint8)])
    with pytest.raises(ValueError, match="masks for"):
        track_features([np.zeros((20, 20), np.uint8)], [])


def test_flatten_removes_a_smooth_shading_and_keeps_the_texture():
    """A texture under a smooth light falloff, flattened, is the texture alone (up to the blur's reach), so the
    flow no longer sees a shading that moves with the camera; outside the mask it is black."""
    import cv2

    from vict.recon.tracks import flatten

    rng = np.random.default_rng(0)
    h, w = 120, 160
    texture = 0.8 + 0.4 * cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.5)
    yy, xx = np.mgrid[0:h, 0:w]
    shading = 1.0 / (1.0 + ((xx - 30) ** 2 + (yy - 40) ** 2) / 60.0 ** 2)  # brightest near one corner
    valid = np.ones((h, w), bool)
    valid[:, :10] = False
    lit = np.clip(150 * texture * shading, 0, 255).astype(np.uint8)
    flat_lit = flatten(lit, valid, 8.0).astype(float)
    flat_unlit = flatten(np.clip(150 * texture, 0, 255).astype(np.uint8), valid, 8.0).astype(float)
    inner = (slice(20, -20), slice(30, -20))
    raw_ratio = (shading[inner].max() / shading[inner].min())
    assert raw_ratio > 3  # the shading varies a lot over the image
    assert np.median(np.abs(flat_lit[inner] - flat_unlit[inner])) < 4  # of about 128: the shading is gone
    corr_flat = np.corrcoef(flat_lit[inner].ravel(), texture[inner].ravel())[0, 1]
    corr_raw = np.corrcoef(lit[inner].astype(float).ravel(), texture[inner].ravel())[0, 1]
    assert corr_flat > 0.8 and corr_raw < 0.5, (corr_flat, corr_raw)
    assert (flatten(np.full((h, w), 200, np.uint8), valid, 8.0)[:, :10] == 0).all()


def test_a_static_field_stop_does_not_hold_the_tracks_back():
    """Tissue sliding behind a fixed round stop (black outside, as an endoscope's): the flow's tracks near the rim
    follow the tissue when the outside is filled; left black, the rim's edge holds back a tail of them, unless each
    point is anchored on its first patch."""
    import cv2

    h, w = 240, 320
    base = (100 + (_texture(h + 80, w + 80, seed=3).astype(float) - 40) * (40 / 170)).astype(np.uint8)  # faint
    yy, xx = np.mgrid[0:h, 0:w]
    stop = np.hypot(xx - w / 2, yy - h / 2) < 105
    step = (2.6, 1.1)  # px a frame
    images = []
    for k in range(6):
        M = np.float32([[1, 0, step[0] * k - 40], [0, 1, step[1] * k - 40]])
        moved = cv2.warpAffine(base, M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        images.append(np.where(stop, moved, 0).astype(np.uint8))

    def rim_error(config):
        tracks = track_features(images, [stop] * len(images), config=config)
        m = pair_matches(tracks, 0, 1)
        start = tracks.keypoints[0][m[:, 0]]
        err = np.linalg.norm(tracks.keypoints[1][m[:, 1]] - start - step, axis=1)
        rim = np.hypot(start[:, 0] - w / 2, start[:, 1] - h / 2) > 80
        assert rim.sum() > 50
        return float(np.percentile(err[rim], 90))

    for flat in (0.0, 15.0):  # the fill's level: the median inside, or the flattened frame's 128
        flow = dict(max_features=400, flatten_sigma_px=flat, border_px=6, anchor=False)
        filled = rim_error(TrackerConfig(fill_outside=True, **flow))
        black = rim_error(TrackerConfig(fill_outside=False, **flow))
        assert filled < 0.4, filled
        assert black > 1.0, black
        anchored = rim_error(TrackerConfig(max_features=400, flatten_sigma_px=flat, border_px=6, fill_outside=False,
                                           anchor=True))
        assert anchored < 0.4, anchored


def test_fill_outside():
    from vict.recon.tracks import fill_outside

    gray = np.arange(16, dtype=np.uint8).reshape(4, 4)
    valid = np.zeros((4, 4), bool)
    valid[1:3, 1:3] = True  # 5, 6, 9, 10: median 7
    out = fill_outside(gray, valid)
    assert (out[valid] == gray[valid]).all() and (out[~valid] == 7).all()
    assert (fill_outside(gray, valid, 128)[~valid] == 128).all()
    assert fill_outside(gray, np.ones((4, 4), bool)) is gray


def _zoomed(img, scale, dx, dy):
    """``img`` magnified by ``scale`` about its centre and moved by (dx, dy): the scope advancing."""
    import cv2

    h, w = img.shape
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    M = np.hstack([scale * np.eye(2), (c - scale * c + [dx, dy])[:, None]]).astype(np.float32)
    return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT), M


@pytest.fixture(scope="module")
def advancing():
    """16 noisy frames of a texture growing 2% and moving (1.1, -0.6) px a frame, with each frame's map."""
    base = _texture(seed=3)
    rng = np.random.default_rng(1)
    frames, maps = [], []
    for k in range(16):
        img, M = _zoomed(base, 1.02 ** k, 1.1 * k, -0.6 * k)
        noisy = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        frames.append(noisy)
        maps.append(M)
    return frames, maps


def _errors_from_first_frame(tracks, maps, k):
    """Pixel errors in frame k of the tracks that started in frame 0, well inside the frame."""
    m = pair_matches(tracks, 0, k)
    p0 = tracks.keypoints[0][m[:, 0]] - 0.5  # OpenCV coordinates
    pk = tracks.keypoints[k][m[:, 1]] - 0.5
    M0, Mk = (np.vstack([M, [0, 0, 1]]) for M in (maps[0], maps[k]))
    src = (np.linalg.inv(M0) @ np.c_[p0, np.ones(len(p0))].T).T  # where in the base texture
    want = (Mk @ src.T).T[:, :2]
    inner = np.all((want > 40) & (want < [280, 200]), axis=1)
    return np.linalg.norm(pk - want, axis=1)[inner]


def test_anchored_tracks_do_not_drift(advancing):
    frames, maps = advancing
    cfg = dict(max_features=300, clahe_clip=0.0, flatten_sigma_px=0.0)
    chained = track_features(frames, config=TrackerConfig(anchor=False, **cfg))
    anchored = track_features(frames, config=TrackerConfig(anchor=True, **cfg))
    e_chained, e_anchored = (_errors_from_first_frame(t, maps, 15) for t in (chained, anchored))
    assert len(e_chained) > 30 and len(e_anchored) > 30
    # Frame-to-frame flow adds up its errors over 15 frames of zoom; the anchored point stays on its patch.
    assert np.median(e_anchored) < 0.5 * np.median(e_chained)
    assert np.median(e_anchored) < 0.15


def test_anchor_points_recovers_a_similarity_and_rejects_a_stranger():
    from vict.recon.tracks import _patch_offsets, _sample, anchor_points

    base = _texture(seed=5).astype(np.float32)
    img, M = _zoomed(base.astype(np.uint8), 1.08, 2.3, -1.7)
    offsets, weights = _patch_offsets(21)
    pts0 = np.array([[100.0, 90.0], [200.0, 150.0], [160.0, 120.0]], np.float32)
    templ = _sample(base, pts0[:, :1] + offsets[None, :, 0], pts0[:, 1:] + offsets[None, :, 1])
    ok = np.ones_like(templ)
    truth = (M[:, :2] @ pts0.T).T + M[:, 2]
    start = truth + np.float32([[0.8, -0.6], [-0.7, 0.5], [0.6, 0.9]])  # where a drifting flow might put them
    warps = np.tile(np.eye(2, dtype=np.float32), (3, 1, 1))
    c, A, ncc = anchor_points(img.astype(np.float32), np.ones(img.shape, bool), start, warps, templ, ok,
                              offsets, weights)
    assert np.abs(c - truth).max() < 0.1
    assert np.allclose(A, 1.08 * np.eye(2), atol=0.02)
    assert (ncc > 0.95).all()
    # A patch from elsewhere does not correlate: the track ends there.
    stranger = _sample(base, pts0[:1, :1] + 60 + offsets[None, :, 0], pts0[:1, 1:] + offsets[None, :, 1])
    _, _, ncc2 = anchor_points(img.astype(np.float32), np.ones(img.shape, bool), start[:1], warps[:1], stranger,
                               ok[:1], offsets, weights)
    assert ncc2[0] < 0.75
