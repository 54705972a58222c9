"""Frames stage: decode a video (or an image folder), drop blurred frames, mask what is not tissue.

One pass over the source keeps every n-th frame, downscales it to the working width
(never up), scores its sharpness and writes it; a second, cheap step drops the blurred
frames and writes the masks. The sharpness of a frame is the variance of its Laplacian
over the valid pixels (Pech-Pacheco et al., "Diatom autofocusing in brightfield
microscopy: a comparative study", ICPR 2000). A frame is blurred when its sharpness is
below ``blur_rel_threshold`` times the median sharpness of the video: an absolute
threshold would depend on texture, exposure and resolution, a relative one works on
synthetic and real video alike.

Masks (255 = valid, 0 = ignore) remove two things:

- Specular highlights: bright (HSV value >= ``specular_threshold``) and nearly colourless
  (saturation <= ``_SPECULAR_MAX_SATURATION``) pixels, dilated by ``_SPECULAR_DILATE_PX``:
  wet mucosa reflects the tip light as white spots that move with the camera and would
  mislead feature matching and photometric losses.
- The black border of the scope's field stop. It is fixed for a whole video, so it is found
  once, on the per-pixel maximum over the kept frames (tissue is lit in some frame, the
  stop never): pixels darker than ``_BORDER_THRESHOLD`` there that are connected to the image
  border. When that region's inner edge is a circle (a round field stop, possibly clipped
  by the sensor), a least-squares circle fit replaces it, so that dark tissue touching the
  stop is not cut out. Either mask is grown by ``_BORDER_MARGIN_PX`` to drop the dim rim.

Outputs in ``out_dir``: ``images/<name>.png`` and ``masks/<name>.png`` for each kept
frame and ``frames.json`` (see :func:`extract_frames`). Video frames are named
``frame_<source index, 5 digits>`` as ``vict simulate`` names its truth; image folders keep
each file's stem.

Intrinsics follow COLMAP: the image spans [0, W] x [0, H] and the centre of pixel (i, j) is
(i + 0.5, j + 0.5). Resizing the whole image by s maps every continuous coordinate u to s u,
so fx, fy, cx and cy all scale by s (:func:`scale_intrinsics`). In OpenCV's convention
(centres at integers) the same resize gives cx' = s (cx + 0.5) - 0.5 instead.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir

__all__ = ["extract_frames", "scale_intrinsics", "noise_sigma", "IMAGE_SUFFIXES", "AUTO_MAX_WIDTH"]

log = logging.getLogger(__name__)

#: ``working_width="auto"``: the source's width, but at most this. On real sinus endoscopy
#: (960x540, jhu_sinus_seq01) optical-flow SfM at 640 px put the cameras 1-2% of the path from the
#: published trajectory, at 480 px 3.5% (max 26%); at 320 px SIFT registered 7 of 92 frames.
AUTO_MAX_WIDTH = 640

#: Image files read from a frame folder (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")

# The masks' settings, in [0, 1] of the 8-bit range or in working pixels. No caller varied them: they
# describe a white-light endoscope, not the study.
_SPECULAR_MAX_SATURATION = 0.25
"""A specular highlight is the tip light's own colour (white): saturated pixels are tissue, however bright."""
_SPECULAR_DILATE_PX = 2
"""Growth of the specular mask: a highlight's halo, brighter than the tissue around it, moves with it."""
_BORDER_THRESHOLD = 0.08
"""Grey level (about 20 of 255) at or below which a pixel never lit counts as field stop: the stop is black
but for the sensor's noise, and the per-pixel maximum over the video (after a 3 px median) keeps its peaks."""
_BORDER_MARGIN_PX = 2
"""Growth of the border mask, so that the dim, blurred rim of the stop is not taken for tissue."""


def scale_intrinsics(intrinsics: dict, scale: float) -> dict:
    """Intrinsics of the same camera after resizing its whole image by ``scale``.

    Parameters
    ----------
    intrinsics
        ``{"fx", "fy", "cx", "cy", "width", "height", "dist", ...}`` in COLMAP's pixel
        convention (centre of pixel i at i + 0.5).
    scale
        Working width / source width, as ``frames.json`` reports it.

    Returns
    -------
    dict
        A copy with ``width' = round(width * scale)``, ``height' = round(height * scale)``
        and fx, cx scaled by ``width' / width``, fy, cy by ``height' / height`` (the exact
        factors of the resized pixel grid, which equal ``scale`` unless rounding bites).
        ``dist`` (k1, k2, p1, p2) acts on normalised coordinates and is unchanged.
    """
    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale}")
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in intrinsics]
    if missing:
        raise VictError(f"intrinsics lack {', '.join(missing)}; give fx, fy, cx, cy, width, height")
    width, height = int(intrinsics["width"]), int(intrinsics["height"])
    new_w, new_h = max(1, round(width * scale)), max(1, round(height * scale))
    sx, sy = new_w / width, new_h / height
    out = dict(intrinsics)
    out.update(fx=float(intrinsics["fx"]) * sx, fy=float(intrinsics["fy"]) * sy,
               cx=float(intrinsics["cx"]) * sx, cy=float(intrinsics["cy"]) * sy,
               width=new_w, height=new_h)
    out["dist"] = list(intrinsics.get("dist", [0.0, 0.0, 0.0, 0.0]))
    return out


#: ``frames(decode)`` yields (index, BGR image) for every source frame, the image None where
#: ``decode(index)`` is false (the frame is skipped without decoding it).
FrameSource = Callable[[Callable[[int], bool]], Iterator[tuple[int, np.ndarray | None]]]


def _video_frames(path: Path) -> tuple[FrameSource, float | None]:
    """The frames of a video and its frame rate (None when the container does not say)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise VictError(f"{path}: not a readable video (OpenCV could not open it); check that the file is a "
                        "complete mp4/avi, or pass a folder of images")
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else None

    def frames(decode: Callable[[int], bool]) -> Iterator[tuple[int, np.ndarray | None]]:
        index = 0
        try:
            while True:
                if decode(index):
                    ok, img = cap.read()
                else:
                    ok, img = cap.grab(), None
                if not ok:
                    return
                yield index, img
                index += 1
        finally:
            cap.release()

    return frames, fps


def _folder_frames(path: Path) -> tuple[list[Path], tuple[int, int]]:
    """Sorted image files of a folder and their common (height, width)."""
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise VictError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder; pass a video or a "
                        "folder of frames")
    stems = [p.stem for p in files]
    dup = next((s for s in stems if stems.count(s) > 1), None)
    if dup is not None:
        raise VictError(f"{path}: two images are named {dup!r} (different extensions); frame names must be "
                        "unique, remove one")
    from PIL import Image

    sizes = []
    for p in files:
        try:
            with Image.open(p) as im:  # reads the header only
                sizes.append(im.size)
        except Exception as exc:
            raise VictError(f"{p}: not a readable image ({exc}); remove or replace it") from exc
        if sizes[-1] != sizes[0]:
            raise VictError(f"{p}: image is {sizes[-1][0]}x{sizes[-1][1]} but {files[0].name} is "
                            f"{sizes[0][0]}x{sizes[0][1]}; all frames of a folder must have one size")
    return files, (sizes[0][1], sizes[0][0])


def _specular_mask(hsv: np.ndarray, *, value_min: float, saturation_max: float, dilate_px: int) -> np.ndarray:
    """Boolean mask of specular highlights in an HSV (OpenCV, uint8) image."""
    import cv2

    spec = (hsv[..., 2] >= value_min * 255.0) & (hsv[..., 1] <= saturation_max * 255.0)
    if dilate_px > 0 and spec.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        spec = cv2.dilate(spec.astype(np.uint8), kernel) > 0
    return spec


def _fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares circle (Kasa) through points (P, 2): centre, radius, RMS radial residual."""
    a = np.column_stack([2.0 * xy, np.ones(len(xy))])
    b = (xy**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2]
    radius = math.sqrt(max(sol[2] + centre @ centre, 0.0))
    resid = np.linalg.norm(xy - centre, axis=1) - radius
    return centre, radius, float(np.sqrt(np.mean(resid**2)))


def _border_mask(gray_max: np.ndarray, *, threshold: float, margin_px: int) -> tuple[np.ndarray, str]:
    """Boolean mask of the field stop (True = border) from the per-pixel max image, and the method used."""
    import cv2

    h, w = gray_max.shape
    dark = (gray_max <= threshold * 255.0).astype(np.uint8)
    n, labels = cv2.connectedComponents(dark, connectivity=4)
    edge_labels = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    edge_labels = edge_labels[edge_labels > 0]
    border = np.isin(labels, edge_labels)
    method = "none"
    if border.any():
        method = "dark"
        valid = (~border).astype(np.uint8)
        contours, _ = cv2.findContours(valid, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if contours:
            xy = max(contours, key=len).reshape(-1, 2).astype(np.float64)
            # Points on the sensor's edge belong to the clip, not to the stop.
            inner = xy[(xy[:, 0] > 0) & (xy[:, 0] < w - 1) & (xy[:, 1] > 0) & (xy[:, 1] < h - 1)]
            if len(inner) >= 20:
                pts = inner + 0.5
                keep = np.ones(len(pts), bool)
                # Dark tissue touching the stop bulges the contour inwards: refit on the points
                # that agree with the circle (median-based spread, robust to such outliers).
                for _ in range(20):
                    centre, radius, rms = _fit_circle(pts[keep])
                    resid = np.abs(np.linalg.norm(pts - centre, axis=1) - radius)
                    new_keep = resid < max(3.0 * 1.4826 * np.median(resid), 1.0)
                    if new_keep.sum() < 20 or (new_keep == keep).all():
                        break
                    keep = new_keep
                if keep.sum() >= 20 and rms < 0.02 * radius and keep.mean() > 0.6:
                    yy, xx = np.mgrid[0:h, 0:w]
                    border = np.hypot(xx + 0.5 - centre[0], yy + 0.5 - centre[1]) > radius
                    method = "circle"
        if margin_px > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
            border = cv2.dilate(border.astype(np.uint8), kernel) > 0
    return border, method


def noise_sigma(gray: np.ndarray, valid: np.ndarray) -> float:
    """The standard deviation of a frame's noise in gray levels, by Immerkaer's estimate ("Fast noise variance
    estimation", CVIU 1996: the mean absolute response to a Laplacian-difference kernel that cancels smooth image
    content) over ``valid`` eroded by 3 pixels; NaN when nothing is left."""
    import cv2

    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = cv2.filter2D(np.asarray(gray, np.float32), -1, kernel)
    inner = cv2.erode((np.asarray(valid) > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    return float(np.sqrt(np.pi / 2.0) / 6.0 * np.abs(response[inner]).mean()) if inner.any() else float("nan")


def _sharpness(gray: np.ndarray, valid: np.ndarray) -> float:
    """Variance of the Laplacian over valid pixels away from mask edges (whose steps are not focus)."""
    import cv2

    lap = cv2.Laplacian(gray, cv2.CV_32F, ksize=3)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    vals = lap[inner] if inner.sum() > 16 else lap.ravel()
    return float(np.var(vals))


def extract_frames(source: str | os.PathLike, out_dir: str | os.PathLike, *, every_n: int = 1,
                   working_width: int | str = "auto", blur_rel_threshold: float = 0.35, specular_threshold: float = 0.94,
                   min_frames: int = 8, max_frames: int | None = None) -> dict:
    """Extract working frames and validity masks from a video or an image folder.

    Parameters
    ----------
    source
        A video OpenCV can decode (mp4, avi, ...) or a folder of same-sized images,
        taken in name order.
    out_dir
        Output folder; written atomically (it appears complete or not at all).
    every_n
        Keep source frames whose index is a multiple of ``every_n``.
    working_width
        Width of the written frames; aspect is kept, frames narrower are not upscaled.
        ``"auto"``: the source's width up to :data:`AUTO_MAX_WIDTH` (so a 1080p video is
        worked at 640 x 360, not cut to 320).
    blur_rel_threshold
        A frame is blurred when its sharpness < this x the median sharpness of the
        every-n-th frames.
    specular_threshold
        Specular pixels have HSV value >= ``specular_threshold`` (in [0, 1]) and saturation <=
        ``_SPECULAR_MAX_SATURATION``; the border mask is found as the module docstring says.
    min_frames
        Fewer kept frames than this is an error.
    max_frames
        Keep at most this many sharp frames, evenly spaced over the video (the rest get
        the reason ``"max_frames"``). None: no limit.

    Returns
    -------
    dict
        The content of ``frames.json``: ``source``, ``source_width``, ``source_height``,
        ``width``, ``height``, ``scale`` (working / source width), ``fps`` (None for
        folders), ``every_n``, ``border`` (``"none"``, ``"dark"`` or ``"circle"``),
        ``median_sharpness``, ``frames`` (one entry per source frame: ``name``,
        ``source_index``, ``time_s``, ``kept``, ``reason`` (None, ``"not_nth"``, ``"blur"``
        or ``"max_frames"``), ``sharpness``, ``masked_fraction``), ``kept``, ``total``.

    Raises
    ------
    VictError
        Missing or unreadable source, a video without frames, images of mixed sizes,
        fewer than ``min_frames`` kept frames.
    """
    import cv2

    src = Path(source)
    if every_n < 1:
        raise VictError(f"every_n must be >= 1, got {every_n}")
    if working_width == "auto":
        working_width = AUTO_MAX_WIDTH
    elif isinstance(working_width, str) or working_width < 8:
        raise VictError(f"working_width must be 'auto' or >= 8 pixels, got {working_width!r}")
    if max_frames is not None and max_frames < 1:
        raise VictError(f"max_frames must be >= 1 or None, got {max_frames}")
    if not src.exists():
        raise VictError(f"{src}: no such video or frame folder; check the path")

    if src.is_dir():
        files, (src_h, src_w) = _folder_frames(src)
        fps, names = None, [p.stem for p in files]

        def frames(decode: Callable[[int], bool]) -> Iterator[tuple[int, np.ndarray | None]]:
            for index, path in enumerate(files):
                if not decode(index):
                    yield index, None
                    continue
                img = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if img is None:
                    raise VictError(f"{path}: not a readable image; remove or replace it")
                yield index, img
    else:
        frames, fps = _video_frames(src)
        names, src_w, src_h = None, None, None

    work_shape = None  # (height, width) of the written frames
    records: list[dict] = []
    gray_max = None
    n_total = 0
    with atomic_dir(out_dir) as tmp:
        (tmp / "images").mkdir()
        (tmp / "masks").mkdir()
        spec_masks: dict[int, np.ndarray] = {}
        for index, img in frames(lambda i: i % every_n == 0):
            n_total += 1
            name = names[index] if names is not None else f"frame_{index:05d}"
            rec = {"name": name, "source_index": index,
                   "time_s": round(index / fps, 6) if fps else None, "kept": False,
                   "reason": "not_nth", "sharpness": None, "masked_fraction": None}
            records.append(rec)
            if img is None:
                continue
            if src_w is None:
                src_h, src_w = img.shape[:2]
            if working_width < src_w:
                size = (working_width, max(1, round(src_h * working_width / src_w)))
                # INTER_AREA averages whole source pixels: no aliasing, and pixel edges map to edges.
                img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(tmp / "images" / f"{name}.png"), img)
            gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            # The median ignores isolated noisy pixels of the stop yet keeps its edge in place.
            smooth = cv2.medianBlur(gray, 3)
            gray_max = smooth if gray_max is None else np.maximum(gray_max, smooth)
            spec = _specular_mask(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), value_min=specular_threshold,
                                  saturation_max=_SPECULAR_MAX_SATURATION, dilate_px=_SPECULAR_DILATE_PX)
            spec_masks[index] = np.packbits(spec)
            # Border pixels are flat and the stop's edge is a step: neither says anything about focus.
            rec["sharpness"] = _sharpness(gray, ~spec & (gray > _BORDER_THRESHOLD * 255.0))
            rec["reason"] = None
            work_shape = img.shape[:2]

        if n_total == 0:
            raise VictError(f"{src}: the video has no frames (OpenCV decoded none); re-export it or pass a folder "
                            "of images")
        candidates = [r for r in records if r["reason"] is None]
        if not candidates:
            raise VictError(f"{src}: none of the {n_total} frames is an every-{every_n}th frame; lower every_n")
        height, width = work_shape
        border, border_method = _border_mask(gray_max, threshold=_BORDER_THRESHOLD, margin_px=_BORDER_MARGIN_PX)
        median_sharp = float(np.median([r["sharpness"] for r in candidates]))
        for r in candidates:
            if r["sharpness"] < blur_rel_threshold * median_sharp:
                r["reason"] = "blur"
        sharp = [r for r in candidates if r["reason"] is None]
        if max_frames is not None and len(sharp) > max_frames:
            pick = set(np.round(np.linspace(0, len(sharp) - 1, max_frames)).astype(int).tolist())
            for k, r in enumerate(sharp):
                if k not in pick:
                    r["reason"] = "max_frames"
            sharp = [r for r in sharp if r["reason"] is None]
        n_blur = sum(r["reason"] == "blur" for r in candidates)
        if len(sharp) < min_frames:
            raise VictError(f"{src}: only {len(sharp)} frames kept (< min_frames = {min_frames}): {n_total} frames "
                            f"read, {len(candidates)} every-{every_n}th, {n_blur} blurred; use a longer or sharper "
                            "video, a smaller every_n, or lower blur_rel_threshold / min_frames")
        for r in candidates:
            if r["reason"] is not None:
                (tmp / "images" / f"{r['name']}.png").unlink()
                continue
            spec = np.unpackbits(spec_masks[r["source_index"]], count=width * height).reshape(height, width)
            valid = ~border & (spec == 0)
            r["kept"] = True
            r["masked_fraction"] = round(1.0 - float(valid.mean()), 6)
            cv2.imwrite(str(tmp / "masks" / f"{r['name']}.png"), valid.astype(np.uint8) * 255)
        for r in candidates:
            r["sharpness"] = round(r["sharpness"], 4)
        report = {"source": str(src), "source_width": int(src_w), "source_height": int(src_h),
                  "width": int(width), "height": int(height), "scale": width / src_w, "fps": fps,
                  "every_n": every_n, "border": border_method, "median_sharpness": round(median_sharp, 4),
                  "blur_rel_threshold": blur_rel_threshold, "frames": records, "kept": len(sharp),
                  "total": n_total}
        (tmp / "frames.json").write_text(json.dumps(report, indent=1))
    log.info("%s: kept %d of %d frames (%d blurred), %dx%d, border %s", src, len(sharp), n_total, n_blur,
             width, height, border_method)
    return report
