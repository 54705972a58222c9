"""Figures of a specimen's data: orthogonal CT slices and video frame montages.

Slices follow the radiological convention that 3D Slicer shows: axial and
coronal views have the patient's right on the viewer's left, coronal and
sagittal views have superior up, and the sagittal view has anterior on the
left. Pixel extents are in mm, so anisotropic voxels are drawn to scale.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vict.config import INTERVALS
from vict.errors import VictError
from vict.fsutil import atomic_file

__all__ = ["ct_slices_figure", "video_montage_figure", "orthogonal_slices", "read_video_frames", "resection_focus"]

log = logging.getLogger(__name__)


def orthogonal_slices(hu: np.ndarray, spacing_xyz, index_zyx) -> dict[str, tuple[np.ndarray, list[float]]]:
    """Axial, coronal and sagittal slices through ``index_zyx`` of a [z, y, x] volume.

    Returns ``{view: (image, extent)}`` with images oriented for display
    (rows top to bottom) and matplotlib extents ``[left, right, bottom, top]`` in mm.
    """
    k, j, i = (int(v) for v in index_zyx)
    sx, sy, sz = (float(v) for v in spacing_xyz)
    nz, ny, nx = hu.shape
    return {
        # [y, x]: anterior at the top, patient left (+x) on the viewer's right.
        "axial": (hu[k], [0, nx * sx, ny * sy, 0]),
        # [z, x] flipped so superior is up.
        "coronal": (hu[::-1, j, :], [0, nx * sx, 0, nz * sz]),
        # [z, y] flipped so superior is up; posterior (+y) to the right, anterior on the left.
        "sagittal": (hu[::-1, :, i], [0, ny * sy, 0, nz * sz]),
    }


def _focus_index(ct, focus_lps) -> np.ndarray:
    if focus_lps is None:
        return np.array(ct.hu.shape) // 2
    ijk = np.linalg.solve(np.asarray(ct.direction) * np.asarray(ct.spacing), np.asarray(focus_lps) - ct.origin)
    zyx = np.round(ijk[::-1]).astype(int)
    return np.clip(zyx, 0, np.array(ct.hu.shape) - 1)


def resection_focus(truth_dir: str | Path, side: str = "L"):
    """LPS centroid of a synthetic specimen's resection on ``side`` (latest interval found), or None.

    Slices through it show the operated sinuses rather than the midline septum.
    """
    from vict.io import read_image

    for interval in reversed(INTERVALS):
        path = Path(truth_dir) / f"resection_{interval}_{side}.nrrd"
        if path.is_file():
            mask = read_image(path)
            idx = np.argwhere(mask.hu > 0)
            if len(idx):
                ijk = idx.mean(0)[::-1]
                return np.asarray(mask.origin) + np.asarray(mask.direction) @ (np.asarray(mask.spacing) * ijk)
    return None


def ct_slices_figure(pct: str | Path, interval_cts: Sequence[str | Path], out: str | Path, *, specimen: str = "",
                     window: Sequence[float] = (400, 2000), focus_lps=None, pct_series_uid: str | None = None,
                     ct_series_uids: Sequence[str | None] | None = None) -> Path:
    """Axial, coronal and sagittal slices of the pCT and each interval CT, a row each.

    ``pct_series_uid`` and ``ct_series_uids`` (one per interval CT) pick the series of a DICOM folder that
    holds several.

    ``focus_lps`` (mm, LPS) is the point the three slices pass through; the
    volume centre when None. Interval CTs are shown in their own grids, as
    scanned (a rescan sits slightly off the pCT until registered).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vict.io import read_ct

    rows = [("pCT", read_ct(pct, series_uid=pct_series_uid))]
    series = list(ct_series_uids) if ct_series_uids is not None else [None] * len(interval_cts)
    for path, uid in zip(interval_cts, series, strict=True):
        name = Path(path).name.removeprefix("ct_").split(".")[0]
        rows.append((f"CT {name}", read_ct(path, series_uid=uid)))
    level, width = window
    vmin, vmax = level - width / 2, level + width / 2
    fig, axes = plt.subplots(len(rows), 3, figsize=(10.5, 3.4 * len(rows)), squeeze=False)
    for r, (label, ct) in enumerate(rows):
        views = orthogonal_slices(ct.hu, ct.spacing, _focus_index(ct, focus_lps))
        for c, (view, (img, extent)) in enumerate(views.items()):
            ax = axes[r, c]
            ax.imshow(img, cmap="gray", vmin=vmin, vmax=vmax, extent=extent, interpolation="nearest")
            ax.set_title(f"{label}: {view}", fontsize=10)
            ax.set_xlabel("mm")
            ax.tick_params(labelsize=7)
    fig.suptitle(f"{specimen}  (window level {level:g}, width {width:g} HU; patient right on the left)", fontsize=11)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(out)


def read_video_frames(path: str | Path, indices: Sequence[int] | None = None) -> np.ndarray:
    """Frames of an mp4 or of a folder of images as uint8 RGB [N, H, W, 3].

    All frames, or those at the sorted, distinct ``indices`` (indices past the end are skipped).
    """
    import cv2

    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})
        if not files:
            raise VictError(f"{path}: no image files (png, jpg, bmp, tif); put the video's frames there")
        pick = files if indices is None else [files[i] for i in sorted(set(indices)) if i < len(files)]
        frames = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in pick]
    else:
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise VictError(f"{path}: cannot open the video; check that it exists and is an mp4 that ffmpeg reads")
        frames = []
        wanted = None if indices is None else set(int(i) for i in indices)
        n = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if wanted is None or n in wanted:
                frames.append(frame)
            n += 1
        cap.release()
        if n == 0:
            raise VictError(f"{path}: the video has no frames; re-export it")
    return np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames])


def _frame_count(path: Path) -> int:
    import cv2

    if path.is_dir():
        return len([p for p in path.iterdir() if p.suffix.lower() in {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}])
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


def video_montage_figure(videos: Sequence[str | Path], out: str | Path, *, specimen: str = "",
                         n_frames: int = 12) -> Path:
    """A row of ``n_frames`` evenly spaced frames for each video (interval and side)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not videos:
        raise VictError("no videos to show; the specimen lists no interval and side")
    fig, axes = plt.subplots(len(videos), n_frames, figsize=(1.6 * n_frames, 1.45 * len(videos) + 0.4), squeeze=False)
    for r, video in enumerate(videos):
        video = Path(video)
        total = _frame_count(video)
        idx = np.unique(np.linspace(0, max(total - 1, 0), n_frames).round().astype(int))
        frames = read_video_frames(video, idx)
        label = video.stem.removeprefix("video_").removeprefix("frames_")
        for c in range(n_frames):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(frames):
                ax.imshow(frames[c])
                ax.set_title(f"#{idx[c]}", fontsize=7)
        axes[r, 0].text(-0.08, 0.5, label, transform=axes[r, 0].transAxes, rotation=90, va="center", ha="right",
                        fontsize=8)
    fig.suptitle(f"{specimen}: endoscopic video frames per interval and side", fontsize=10)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(out)
