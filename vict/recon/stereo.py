"""Virtual stereo: depth of a training view from its image and a NeRF-rendered neighbour.

The virtual camera has the training camera's orientation and sits at ``b (cos theta, sin theta, 0)``
in the training camera's frame (OpenCV: x right, y down), so for a pinhole with square pixels a
point at depth Z moves by ``-(f b / Z) (cos theta, sin theta)`` pixels between the two images.
Rotating both images by -theta about the principal point makes that motion horizontal: the
training image is then the left image of a rectified pair with disparity ``d = f b / Z``.
Non-square pixels are first resampled to fx (an affine scale of the rows), so the rectification
stays one affine warp per image (cv2.warpAffine), inverted exactly to bring depth back.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["zncc", "best_baseline_angle", "rectifying_affine", "stereo_depth", "stereo_depth_rotated",
           "virtual_camera"]

# The matcher's settings. The stage gates each stereo depth against the field's own
# (NerfConfig.stereo_max_rel_diff), which is the threshold that decides what supervises; these only shape
# the disparity map it gates.
_REFINE_POINTS = 5
"""Angles per refinement round of the baseline-direction search, spanning the two coarse steps around the
best: the best, its neighbours and the half steps between."""
_BLOCK_SIZE = 5
"""SGBM matching block, px (odd): small, as the stage's renders are 80 px wide; P1 = 8 and P2 = 32 times
its area are OpenCV's suggested smoothness penalties."""
_UNIQUENESS = 5
"""SGBM uniqueness margin, percent (OpenCV suggests 5-15): the best match must beat the second by this."""
_LR_TOLERANCE_PX = 1.0
"""Left-right check: the right view's disparity at the matched pixel must agree within a pixel."""
_MIN_DISPARITY_PX = 0.5
"""Smallest disparity kept: below half a pixel, Z = f b / d runs off to infinity on quantisation alone."""


def zncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Zero-mean normalised cross-correlation of two images (grey or colour, averaged to grey).

    Returns a value in [-1, 1]; 0 when either image is constant over ``mask``.
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} vs {b.shape}")
    if a.ndim == 3:
        a, b = a.mean(2), b.mean(2)
    sel = np.ones(a.shape, bool) if mask is None else np.asarray(mask, bool)
    x, y = a[sel], b[sel]
    if x.size < 2:
        return 0.0
    x = x - x.mean()
    y = y - y.mean()
    den = math.sqrt(float((x * x).sum()) * float((y * y).sum()))
    return float((x * y).sum() / den) if den > 0 else 0.0


def best_baseline_angle(render_fn: Callable[[Sequence[float]], Sequence[np.ndarray]], image: np.ndarray,
                        angles: Sequence[float], *, refine_iters: int = 2,
                        mask: np.ndarray | None = None) -> float:
    """In-plane baseline angle (radians) whose rendered view best matches ``image`` by ZNCC.

    A coarse search over ``angles``, then ``refine_iters`` rounds of ``_REFINE_POINTS`` angles spanning
    the neighbouring coarse steps around the best, each round narrowing the span by the grid step.
    ``render_fn(thetas)`` renders several angles at once (one batch of rays is much cheaper than
    many small ones) and returns one image of ``image``'s shape per angle.
    """
    angles = [float(a) for a in angles]
    if not angles:
        raise ValueError("need at least one angle")

    def score(batch):
        batch = [a for a in batch if a not in scores]
        for a, im in zip(batch, render_fn(batch), strict=True):
            scores[a] = zncc(image, im, mask)

    scores: dict[float, float] = {}
    score(angles)
    best = max(scores, key=scores.get)
    step = (2.0 * math.pi / len(angles)) if len(angles) > 1 else 0.0
    for _ in range(refine_iters):
        if step == 0.0:
            break
        score([float(a) for a in np.linspace(best - step, best + step, _REFINE_POINTS)])
        best = max(scores, key=scores.get)
        step *= 2.0 / (_REFINE_POINTS - 1)
    return float(math.remainder(best, 2.0 * math.pi)) % (2.0 * math.pi)


def virtual_camera(cam_from_world: np.ndarray, baseline: float, theta: float) -> np.ndarray:
    """cam_from_world of the camera with the same orientation, centre moved by b (cos, sin, 0) in camera axes."""
    out = np.array(cam_from_world, dtype=np.float64, copy=True)
    out[:3, 3] -= baseline * np.array([math.cos(theta), math.sin(theta), 0.0])
    return out


def rectifying_affine(K: np.ndarray, theta: float, width: int, height: int) -> tuple[np.ndarray, tuple[int, int]]:
    """2x3 affine (cv2 pixel coordinates) and canvas size (w, h) that rotate an image by -theta
    about the principal point, after scaling rows to square pixels, keeping the whole image.

    cv2 puts pixel centres at integers while K (COLMAP) puts them at u + 0.5, hence the shift.
    """
    fx, fy = float(K[0, 0]), float(K[1, 1])
    c = np.array([K[0, 2] - 0.5, K[1, 2] - 0.5])
    S = np.diag([1.0, fx / fy])
    ct, st = math.cos(theta), math.sin(theta)
    A = np.array([[ct, st], [-st, ct]]) @ S
    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], float) - c
    q = corners @ A.T
    lo, hi = np.floor(q.min(0)) - 1, np.ceil(q.max(0)) + 1
    M = np.hstack([A, (-lo - A @ c)[:, None]])  # p -> A (p - c) - lo
    return M, (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)


def stereo_depth(left: np.ndarray, right: np.ndarray, f: float, b: float, *, num_disparities: int | None = None,
                 valid: np.ndarray | None = None) -> np.ndarray:
    """Z-depth [H, W] (NaN where invalid) of a rectified pair: right = left shifted by -d, Z = f b / d.

    ``num_disparities`` (a multiple of 16, default 64) bounds the disparity searched.
    Disparity from cv2.StereoSGBM (both directions, images flipped for the right one), kept where
    the left-right check agrees within ``_LR_TOLERANCE_PX``, ``d >= _MIN_DISPARITY_PX`` and ``valid``.
    """
    import cv2

    def grey(im):
        im = np.asarray(im)
        if im.ndim == 3:
            im = im.mean(2)
        if im.dtype != np.uint8:
            im = np.clip(np.rint(im * (255.0 if im.max() <= 1.0 + 1e-6 else 1.0)), 0, 255)
        return np.ascontiguousarray(im.astype(np.uint8))

    gl, gr = grey(left), grey(right)
    h, w = gl.shape
    nd = num_disparities or 64
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=_BLOCK_SIZE,
                                 P1=8 * _BLOCK_SIZE ** 2, P2=32 * _BLOCK_SIZE ** 2, disp12MaxDiff=-1,
                                 uniquenessRatio=_UNIQUENESS, speckleWindowSize=0, speckleRange=0,
                                 mode=cv2.STEREO_SGBM_MODE_HH)

    def disparity(a, c):
        # SGBM leaves the first numDisparities columns empty: pad them on and crop them off.
        pad = lambda im: cv2.copyMakeBorder(im, 0, 0, nd, 0, cv2.BORDER_REPLICATE)  # noqa: E731
        return sgbm.compute(pad(a), pad(c))[:, nd:].astype(np.float32) / 16.0

    d_left = disparity(gl, gr)
    # Right-view disparity: match the mirrored pair (the mirrored right image is the left one).
    d_right = np.fliplr(disparity(np.fliplr(gr).copy(), np.fliplr(gl).copy()))
    ok = d_left >= _MIN_DISPARITY_PX
    xs = np.arange(w)[None, :] - d_left
    xr = np.clip(np.rint(xs), 0, w - 1).astype(int)
    back = np.take_along_axis(d_right, xr, 1)
    ok &= (xs >= 0) & (np.abs(back - d_left) <= _LR_TOLERANCE_PX)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    depth = np.full((h, w), np.nan, np.float32)
    depth[ok] = f * b / d_left[ok]
    return depth


def stereo_depth_rotated(image: np.ndarray, novel: np.ndarray, K: np.ndarray, baseline: float, theta: float, *,
                         mask: np.ndarray | None = None, num_disparities: int | None = None) -> np.ndarray:
    """Depth [H, W] of the training ``image`` from the ``novel`` view at baseline ``b`` and angle ``theta``.

    Rectifies both by :func:`rectifying_affine`, runs :func:`stereo_depth`, and warps the depth back
    (nearest neighbour, so no depth is blended across edges); pixels outside the rotated frame,
    outside ``mask`` or without a consistent disparity are NaN.
    """
    import cv2

    h, w = image.shape[:2]
    M, (cw, ch) = rectifying_affine(K, theta, w, h)
    flags = cv2.INTER_LINEAR
    left = cv2.warpAffine(np.ascontiguousarray(image), M, (cw, ch), flags=flags)
    right = cv2.warpAffine(np.ascontiguousarray(novel), M, (cw, ch), flags=flags)
    inside = np.ones((h, w), np.uint8) if mask is None else (np.asarray(mask) > 0).astype(np.uint8)
    # Erode by a pixel so that interpolation with the black outside never counts as valid.
    valid = cv2.erode(cv2.warpAffine(inside * 255, M, (cw, ch), flags=cv2.INTER_NEAREST), np.ones((3, 3), np.uint8))
    depth_r = stereo_depth(left, right, float(K[0, 0]), baseline, num_disparities=num_disparities, valid=valid > 0)
    depth_r = np.nan_to_num(depth_r, nan=0.0)
    back = cv2.warpAffine(depth_r, M, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    back[back <= 0] = np.nan
    if mask is not None:
        back[np.asarray(mask) == 0] = np.nan
    return back
