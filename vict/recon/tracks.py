"""Feature tracks through a video from pyramidal Lucas-Kanade optical flow (OpenCV).

Wet sinus mucosa has little texture: on real endoscopy COLMAP's SIFT finds about 0.6 keypoints
per visible kilopixel at 320 px wide and registers 7 of 92 frames. Between consecutive video
frames, though, the image moves by a few pixels, and a corner too weak for a scale-invariant
descriptor is still followed reliably by optical flow. This module follows Shi-Tomasi corners
(Shi and Tomasi, "Good features to track", CVPR 1994) from frame to frame with pyramidal
Lucas-Kanade flow (Bouguet's implementation in OpenCV), keeps a point only while its
forward-backward flow returns to within ``fb_max_px`` of where it started, and tops the frame up
with new corners wherever the tracks have thinned out. The result is what COLMAP's matcher would
have produced: keypoints per frame and, for every pair of frames, the keypoints that belong to
one track (:func:`pair_matches`), which :mod:`vict.recon.sfm` imports as matches.

Each frame is first divided by its own local mean (``flatten_sigma_px``): the scope's tip light
shades the mucosa by distance and angle, and that shading moves with the camera, not with the tissue;
Lucas-Kanade flow assumes that brightness moves with the tissue, so a shading gradient drags every
track the same way frame after frame. On the study's realistic videos that drag bent COLMAP's
trajectory (camera rotation 23.5 degrees off the truth on synth03 maxillary L, 34.3 on synth01 ethmoid R;
with the camera self-calibrated instead, COLMAP fitted a barrel distortion of k = -0.056 to it).
Optionally (``fill_outside``, off: measured, it did not make a better viCT) everything outside the mask is
set to the flattened tissue's neutral level: left black, the stop's rim is a strong edge that stays put while
the tissue slides past it, and it holds back the tracks near it and, at the pyramid's coarse levels, those that
move far.
Then both images are contrast-limited histogram equalised (CLAHE; Zuiderveld, Graphics Gems IV, 1994),
which lifts the faint vessels and folds of dim mucosa out of the noise.

Flow from frame to frame adds up its errors: a track that is 0.1 px off per frame is a pixel off ten
frames on, and a point that slides over the tissue is triangulated at the wrong depth. With ``anchor``
each point, after the flow has moved it, is aligned again against its track's first patch (a
similarity warp, for the scope's advance and roll, with a gain and offset, for the tip light;
:func:`anchor_points`, after Shi and Tomasi's affine monitoring), and the track ends where that
alignment no longer correlates or moves the point too far, unless the point's patch of the previous
frame still aligns (``anchor_reanchor``): then the track goes on, anchored anew there. Everything runs on
one thread with fixed parameters, so the same frames give the same tracks.

Coordinates: keypoints are returned in COLMAP's convention (the image's top-left corner is (0, 0),
the centre of pixel (i, j) at (i + 0.5, j + 0.5)); OpenCV's flow works with pixel centres at
integers, so 0.5 is added on the way out.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Tracks", "TrackerConfig", "track_features", "pair_matches", "equalize", "flatten", "fill_outside"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :func:`track_features` (lengths in pixels of the frames given)."""

    max_features: int = 1200
    """Corners kept a frame (tracked ones first, then new ones where the tracks have thinned)."""
    min_distance_px: float = 7.0
    """Least distance between two corners of a frame."""
    quality_level: float = 0.002
    """Shi-Tomasi quality, relative to the frame's strongest corner: low, because mucosa is faint."""
    window_px: int = 21
    """Lucas-Kanade window side."""
    pyramid_levels: int = 3
    """Pyramid levels above the full image (motion of up to about 2^levels x window/2 pixels)."""
    fb_max_px: float = 0.7
    """Largest forward-backward round trip error of a kept point."""
    clahe_clip: float = 2.0
    """CLAHE clip limit (OpenCV's, per 8x8 tile grid)."""
    border_px: int = 4
    """Corners and tracks within this distance of the mask's edge are dropped (the stop's rim). With the outside
    filled (``fill_outside``), measured against the truth on 3 study videos (synth01 ethmoid L, synth02 complete R,
    synth03 maxillary L at 640x360; all tracks before any geometric check; median error one frame after a track's
    first observation, mean of the three): border 4 px 2.02 px, 8 px 1.91, 12 px 1.82, 16 px 1.75 with 5% fewer
    observations than 12 px; the default, 4 px and the outside black: 2.21 px (90th percentile 35.7 px; 18.3 px
    filled with 12 px)."""
    fill_outside: bool = False
    """Give the pixels outside the mask (the field stop, specular highlights) the tissue's neutral level before the
    flow sees them. Left black, the stop's rim is the strongest edge in every frame and it does not move: windows
    near it, and every window at the pyramid's coarse levels, are pulled towards zero motion. On synth01
    ethmoid L the tracks 160-200 px from the centre (the stop's radius is 216) were 11.5 px off the truth one
    frame on, moving 9 px less outward than the tissue, and tracks moving 20-100 px a frame stayed almost put
    (26.6 px short); filled (with ``border_px`` 12), 1.5 and 4.2 px. Off by default because the cleaner tracks did
    not make a better viCT: over run 5's 24 study videos (before the sensor noise was calibrated) the SfM with
    it (and 12 px) registered 1776 frames against 1759, with a mean rotation error of 2.28 against 2.19 degrees
    and the sparse points' depth 12.95% against 12.71% off; on the real sequence the centres came 0.63% of the
    path off against 0.71% but the NeRF's depth 13.3% against 11.8%; and synth01's six cases, rerun end to end,
    had a better depth (5 of 6) but a worse registration (true TRE 1.17 against 0.82 mm) and viCT (removal
    precision 0.75 against 0.82). On run 6's calibrated video the SfM alone was a little better with it (rotation
    1.48 against 1.58 degrees, sparse depth 10.3% against 10.9%). With ``anchor`` (on) the rim no longer holds the
    tracks back: each point is pulled back onto its own patch (tests/test_tracks.py)."""
    flatten_sigma_px: float = 15.0
    """Divide each frame by its own Gaussian blur of this sigma (over the mask) before CLAHE, so that the tip
    light's shading, which moves with the camera, does not move the flow; 0 = off. The same default as
    :class:`vict.recon.sfm.SfmConfig`'s, which passes its own value."""
    anchor: bool = True
    """Re-align every tracked point, after each frame's flow, against its track's first patch with a similarity
    warp and a gain and offset (:func:`anchor_points`), and end the track where that fails (but see
    ``anchor_reanchor``): frame-to-frame flow adds up its errors, the anchored point does not drift. On synth01
    ethmoid L (all tracks, before any geometric check, 1200 corners) the median error 8-15 frames after a track's
    first observation fell from 5.1 to 1.7-2.1 px, its 90th percentile over all gaps from 28.9 to 6-9 px.
    :class:`vict.recon.sfm.SfmConfig` has what it did to the SfM."""
    anchor_min_ncc: float = 0.75
    """Least normalised cross-correlation of an anchored patch with its first one."""
    anchor_max_shift_px: float = 2.0
    """Largest move of the anchoring away from where the flow put the point."""
    anchor_reanchor: bool = True
    """Where the anchoring fails, align the point's patch of the previous frame instead, and where that correlates
    by at least ``anchor_recent_ncc``, go on from there with it as the track's new anchor instead of ending the
    track."""
    anchor_recent_ncc: float = 0.9
    """Least normalised cross-correlation with the previous frame's patch for a track to be anchored anew."""


@dataclass
class Tracks:
    """Keypoints of every frame and the track each belongs to."""

    keypoints: list[np.ndarray]
    """Per frame, float32 [M_i, 2] (x, y) in COLMAP pixel coordinates (pixel centres at u + 0.5)."""
    track_ids: list[np.ndarray]
    """Per frame, int64 [M_i]: the track of each keypoint; a track appears at most once a frame."""

    @property
    def num_tracks(self) -> int:
        return int(max((ids.max() for ids in self.track_ids if ids.size), default=-1)) + 1

    def mean_track_length(self) -> float:
        """Mean number of frames a track spans."""
        if not self.track_ids:
            return 0.0
        counts = np.bincount(np.concatenate(self.track_ids), minlength=self.num_tracks)
        counts = counts[counts > 0]
        return float(counts.mean()) if counts.size else 0.0


def equalize(gray: np.ndarray, clip: float) -> np.ndarray:
    """CLAHE of a uint8 gray image (8x8 tiles); ``clip`` <= 0 returns it unchanged."""
    import cv2

    if clip <= 0:
        return gray
    return cv2.createCLAHE(clipLimit=float(clip), tileGridSize=(8, 8)).apply(gray)


def flatten(gray: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    """``gray`` over its local mean (a Gaussian of ``sigma`` px, normalised over ``valid``), as uint8 with 1 -> 128."""
    import cv2

    g = gray.astype(np.float32)
    m = valid.astype(np.float32)
    num = cv2.GaussianBlur(g * m, (0, 0), sigma)
    den = cv2.GaussianBlur(m, (0, 0), sigma)
    local = num / np.maximum(den, 1e-3)
    ratio = g / np.maximum(local, 1.0)
    return np.clip(128.0 * ratio, 0, 255).astype(np.uint8) * (m > 0)


def fill_outside(gray: np.ndarray, valid: np.ndarray, level: int | None = None) -> np.ndarray:
    """``gray`` with its pixels outside ``valid`` set to ``level`` (default: the median inside), so that the mask's
    edge is no edge to the flow."""
    if valid.all():
        return gray
    if level is None:
        level = int(np.median(gray[valid])) if valid.any() else 0
    return np.where(valid, gray, np.uint8(level)).astype(np.uint8)


_REMAP_MAX_ROWS = 32767
_LM_DAMPING = 0.1  # Levenberg-Marquardt damping of the anchoring's steps, relative to the Hessian's diagonal


def _patch_offsets(window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets [P, 2] (x, y) of a window's pixels from its centre, and Gaussian weights [P] (sigma half the window)."""
    half = window_px // 2
    o = np.arange(-half, half + 1, dtype=np.float32)
    ox, oy = np.meshgrid(o, o)
    off = np.stack([ox.ravel(), oy.ravel()], axis=1)
    w = np.exp(-0.5 * (off ** 2).sum(axis=1) / (0.5 * half) ** 2).astype(np.float32)
    return off, w


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at OpenCV coordinates ``x``, ``y`` (any equal 2-D shapes)."""
    import cv2

    if x.size == 0:
        return np.zeros(x.shape, np.float32)
    if len(x) >= _REMAP_MAX_ROWS:  # OpenCV's remap takes maps of fewer than 32767 rows
        return np.concatenate([_sample(img, x[i:i + _REMAP_MAX_ROWS - 1], y[i:i + _REMAP_MAX_ROWS - 1])
                               for i in range(0, len(x), _REMAP_MAX_ROWS - 1)])
    return cv2.remap(img, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def _patches(img: np.ndarray, valid: np.ndarray, pts: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unwarped window around each point of ``pts`` [N, 2]: gray values [N, P] of the float32 ``img`` and
    whether each pixel lies on ``valid`` (float32 0 / 1)."""
    x = pts[:, :1] + offsets[None, :, 0]
    y = pts[:, 1:] + offsets[None, :, 1]
    return _sample(img, x, y), (_sample(valid.astype(np.float32), x, y) > 0.99).astype(np.float32)


def anchor_points(image: np.ndarray, valid: np.ndarray, centres: np.ndarray, warps: np.ndarray,
                  templates: np.ndarray, template_ok: np.ndarray, offsets: np.ndarray, weights: np.ndarray, *,
                  iterations: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton alignment of each point's first patch to ``image`` (Shi and Tomasi's affine monitoring).

    Each template pixel ``o`` maps to ``c + A o`` in the image, with ``A`` a similarity (scale and
    roll); the fit minimises the weighted squared difference of ``gain * image + offset`` there and
    the template over ``c`` (2) and ``A`` (2), with the photometric pair solved in closed form at
    every step, starting from the given centres (the flow's) and warps. Pixels of the template off
    the tissue, or warped off it, do not count.

    Parameters
    ----------
    image
        float32 [H, W], the frame as the flow sees it.
    valid
        bool [H, W]; image pixels outside it do not count.
    centres, warps
        [N, 2] and [N, 2, 2]: the starting point and affine of each point (OpenCV coordinates).
    templates, template_ok
        [N, P] the first patch of each track and whether each of its pixels was on tissue.
    offsets, weights
        :func:`_patch_offsets`.

    Returns
    -------
    centres, warps, ncc
        The aligned points, their warps, and the weighted normalised cross-correlation of each aligned patch
        with its template (-1 where the fit broke down).
    """
    import cv2

    n = len(centres)
    if n == 0:
        return centres, warps, np.zeros(0, np.float32)
    img = np.ascontiguousarray(image, np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    vimg = valid.astype(np.float32)
    c = centres.astype(np.float32).copy()
    A = warps.astype(np.float32).copy()
    T = templates.astype(np.float32)
    ox, oy = offsets[None, :, 0], offsets[None, :, 1]
    base_w = weights[None, :] * template_ok
    def warped(idx):
        x = c[idx, :1] + A[idx, 0, :1] * ox + A[idx, 0, 1:] * oy
        y = c[idx, 1:] + A[idx, 1, :1] * ox + A[idx, 1, 1:] * oy
        w = base_w[idx] * (_sample(vimg, x, y) > 0.99)
        return x, y, w, w.sum(1, keepdims=True) + 1e-6

    idx = np.arange(n)  # the points still moving: a converged point's rows are left alone
    for _ in range(iterations):
        x, y, w, sw = warped(idx)
        smp, Ti = _sample(img, x, y), T[idx]
        # Photometric pair first, in closed form, mapping the image onto the template (the other way round a
        # patch shrunk onto flat tissue with a gain of zero would fit perfectly).
        dt = Ti - (w * Ti).sum(1, keepdims=True) / sw
        di = smp - (w * smp).sum(1, keepdims=True) / sw
        gain = (w * dt * di).sum(1, keepdims=True) / np.maximum((w * di * di).sum(1, keepdims=True), 1e-6)
        r = gain * di - dt
        gw = gain * w
        Ix, Iy = _sample(gx, x, y), _sample(gy, x, y)
        # Similarity warp A = [[a, -b], [b, a]]: scale and roll, which is what the scope's motion does to a
        # small patch; a full affine is too free for faint mucosa (its warps fold).
        J = (Ix, Iy, Ix * ox + Iy * oy, Iy * ox - Ix * oy)
        m = len(idx)
        H = np.empty((m, 4, 4), np.float32)
        g = np.empty((m, 4), np.float32)
        for i in range(4):
            Jwi = J[i] * gw
            g[:, i] = (Jwi * r).sum(1)
            for j in range(i, 4):
                H[:, i, j] = H[:, j, i] = (Jwi * J[j]).sum(1) * gain[:, 0]
        diag = np.einsum("nii->ni", H)
        H += (1e-3 + _LM_DAMPING * diag)[:, :, None] * np.eye(4, dtype=np.float32)
        step = -np.linalg.solve(H.astype(np.float64), g[..., None].astype(np.float64))[..., 0].astype(np.float32)
        c[idx] += step[:, :2]
        A[idx, 0, 0] += step[:, 2]
        A[idx, 1, 1] += step[:, 2]
        A[idx, 1, 0] += step[:, 3]
        A[idx, 0, 1] -= step[:, 3]
        idx = idx[np.abs(step[:, :2]).max(1) >= 0.01]
        if not idx.size:
            break
    x, y, w, sw = warped(np.arange(n))
    smp = _sample(img, x, y)
    dt = T - (w * T).sum(1, keepdims=True) / sw
    di = smp - (w * smp).sum(1, keepdims=True) / sw
    ncc = (w * dt * di).sum(1) / np.sqrt((w * dt * dt).sum(1) * (w * di * di).sum(1) + 1e-12)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    # A patch that mostly left the tissue, or a warp that shrank or grew out of all reason, is no alignment.
    broken = ~np.isfinite(ncc) | (w.sum(1) < 0.5 * weights.sum()) | (det < 0.25) | (det > 4.0)
    ncc = np.where(broken, -1.0, ncc)
    return c.astype(np.float32), A.astype(np.float32), ncc.astype(np.float32)


def _inside(pts: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Which points (OpenCV coordinates, [P, 2]) fall on True pixels of ``valid``."""
    h, w = valid.shape
    col = np.floor(pts[:, 0] + 0.5).astype(np.int64)
    row = np.floor(pts[:, 1] + 0.5).astype(np.int64)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(len(pts), bool)
    out[ok] = valid[row[ok], col[ok]]
    return out


def track_features(images: Sequence[np.ndarray], masks: Sequence[np.ndarray] | None = None, *,
                   config: TrackerConfig = TrackerConfig()) -> Tracks:
    """Follow corners through ``images`` (in video order) with forward-backward checked LK flow.

    Parameters
    ----------
    images
        uint8 gray [H, W] frames (BGR [H, W, 3] are converted), all of one size, in video order.
    masks
        Optional bool [H, W] per frame, True where the image shows tissue (not the field stop, not a
        specular highlight); corners are neither made nor followed outside it.
    config
        Tracker settings.

    Returns
    -------
    Tracks
        Keypoints and track ids of every frame.
    """
    import cv2

    if len(images) == 0:
        raise ValueError("track_features needs at least one image")
    if masks is not None and len(masks) != len(images):
        raise ValueError(f"{len(masks)} masks for {len(images)} images")
    cv2.setNumThreads(1)
    kernel = np.ones((2 * config.border_px + 1,) * 2, np.uint8)
    lk = dict(winSize=(config.window_px, config.window_px), maxLevel=config.pyramid_levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    keypoints: list[np.ndarray] = []
    track_ids: list[np.ndarray] = []
    prev = None
    pts = np.zeros((0, 2), np.float32)
    ids = np.zeros(0, np.int64)
    next_id = 0
    if config.anchor:
        offsets, weights = _patch_offsets(config.window_px)
        templ = np.zeros((0, len(offsets)), np.float32)
        templ_ok = np.zeros((0, len(offsets)), np.float32)
        warps = np.zeros((0, 2, 2), np.float32)
    prev_valid = None
    for k, img in enumerate(images):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        if prev is not None and gray.shape != prev.shape:
            raise ValueError(f"frame {k} is {gray.shape[::-1]}, frame 0 {prev.shape[::-1]}: one size for all")
        valid = np.ones(gray.shape, np.uint8) if masks is None else np.asarray(masks[k], np.uint8)
        if config.flatten_sigma_px > 0:
            gray = flatten(gray, valid > 0, config.flatten_sigma_px)
        if config.fill_outside:
            gray = fill_outside(gray, valid > 0, 128 if config.flatten_sigma_px > 0 else None)
        eq = equalize(gray, config.clahe_clip)
        valid = cv2.erode(valid, kernel) > 0
        eq_f = eq.astype(np.float32) if config.anchor else None
        if prev is not None and len(pts):
            fwd, st1, _ = cv2.calcOpticalFlowPyrLK(prev, eq, pts.reshape(-1, 1, 2), None, **lk)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(eq, prev, fwd, None, **lk)
            fwd, back = fwd.reshape(-1, 2), back.reshape(-1, 2)
            fb = np.linalg.norm(back - pts, axis=1)
            keep = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < config.fb_max_px) & _inside(fwd, valid)
            before = pts[keep]
            pts, ids = fwd[keep], ids[keep]
            if config.anchor:
                templ, templ_ok, warps = templ[keep], templ_ok[keep], warps[keep]
                c, a, ncc = anchor_points(eq, valid, pts, warps, templ, templ_ok, offsets, weights)
                ok = (ncc >= config.anchor_min_ncc) & (np.linalg.norm(c - pts, axis=1) <= config.anchor_max_shift_px) \
                    & _inside(c, valid)
                if config.anchor_reanchor:
                    # Where the anchoring fails but the point's patch of the previous frame still aligns well (the
                    # tissue's look changed slowly, not the flow that jumped), the track goes on from there,
                    # anchored anew.
                    bad = np.flatnonzero(~ok)
                    if bad.size:
                        eye = np.tile(np.eye(2, dtype=np.float32), (bad.size, 1, 1))
                        recent, recent_ok = _patches(prev.astype(np.float32), prev_valid, before[bad], offsets)
                        c2, _, ncc2 = anchor_points(eq, valid, pts[bad], eye, recent, recent_ok, offsets, weights)
                        good = (ncc2 >= config.anchor_recent_ncc) \
                            & (np.linalg.norm(c2 - pts[bad], axis=1) <= config.anchor_max_shift_px) & _inside(c2, valid)
                        again = bad[good]
                        c[again], a[again] = c2[good], np.eye(2, dtype=np.float32)
                        templ[again], templ_ok[again] = _patches(eq_f, valid, c[again], offsets)
                        ok[again] = True
                pts, ids, warps, templ, templ_ok = c[ok], ids[ok], a[ok], templ[ok], templ_ok[ok]
        else:
            pts, ids = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        # Top up with new corners away from the surviving tracks.
        need = config.max_features - len(pts)
        if need > 0:
            free = valid.astype(np.uint8) * 255
            for x, y in pts:
                cv2.circle(free, (int(round(x)), int(round(y))), int(config.min_distance_px), 0, -1)
            new = cv2.goodFeaturesToTrack(eq, maxCorners=need, qualityLevel=config.quality_level,
                                          minDistance=config.min_distance_px, mask=free, blockSize=5)
            if new is not None:
                new = new.reshape(-1, 2).astype(np.float32)
                # Sub-pixel corners: a track starts where later flow would put it.
                new = cv2.cornerSubPix(eq, new.reshape(-1, 1, 2), (3, 3), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)).reshape(-1, 2)
                pts = np.concatenate([pts, new])
                ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
                next_id += len(new)
                if config.anchor:
                    t, t_ok = _patches(eq_f, valid, new, offsets)
                    templ, templ_ok = np.concatenate([templ, t]), np.concatenate([templ_ok, t_ok])
                    warps = np.concatenate([warps, np.tile(np.eye(2, dtype=np.float32), (len(new), 1, 1))])
        keypoints.append((pts + 0.5).astype(np.float32))
        track_ids.append(ids.copy())
        prev, prev_valid = eq, valid
    tracks = Tracks(keypoints, track_ids)
    log.info("tracks: %d frames, %.0f keypoints a frame, %d tracks, mean length %.1f frames", len(images),
             np.mean([len(p) for p in keypoints]), tracks.num_tracks, tracks.mean_track_length())
    return tracks


def pair_matches(tracks: Tracks, i: int, j: int) -> np.ndarray:
    """uint32 [P, 2]: indices into frame i's and frame j's keypoints of the tracks both frames hold."""
    a, b = tracks.track_ids[i], tracks.track_ids[j]
    common, ia, ib = np.intersect1d(a, b, assume_unique=True, return_indices=True)
    return np.stack([ia, ib], axis=1).astype(np.uint32) if common.size else np.zeros((0, 2), np.uint32)
