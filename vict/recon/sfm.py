"""Structure from motion on endoscopic frames with COLMAP (pycolmap 4.x).

SIFT features on the CPU, sequential matching (video: each frame against its next
neighbours, the default) or exhaustive matching, then COLMAP's incremental mapper. With
known intrinsics the camera is fixed (PINHOLE when there is no distortion, else OPENCV)
and bundle adjustment does not refine it; without them one SIMPLE_RADIAL camera is
shared by all frames and refined.

Outputs, in ``out_dir`` (written to a temporary folder and renamed at the end, so a failed
run leaves nothing behind):

- ``sparse/``: the largest reconstruction as a COLMAP binary model;
- ``cameras.json``: DESIGN §5, ``{"width", "height", "K", "units": "colmap", "frames":
  [{"name", "cam_from_world"}]}`` for the registered frames in name order, plus
  ``camera_model`` and ``camera_params`` (COLMAP's parameter list for that model);
- ``sfm_report.json``: the report that :func:`run_sfm` returns.

Pixel convention (COLMAP): the image's top-left corner is (0, 0), so pixel centres lie at
u + 0.5; intrinsics given to :func:`run_sfm` must use the same convention.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Literal

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir

__all__ = ["run_sfm", "run_sfm_on_frames", "IMAGE_SUFFIXES"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def run_sfm(image_dir: str | os.PathLike, out_dir: str | os.PathLike, *, intrinsics: dict | None = None,
            matching: Literal["sequential", "exhaustive"] = "sequential", min_registered_fraction: float = 0.5,
            max_image_size: int | None = None, seed: int = 0, num_threads: int = 2) -> dict:
    """Reconstruct camera poses and sparse points from the frames in ``image_dir``.

    Parameters
    ----------
    image_dir
        Folder of frames (png/jpg/tif/bmp); sorted names give the video order.
    out_dir
        Output folder (replaced atomically): sparse/, cameras.json, sfm_report.json.
    intrinsics
        Optional known camera: ``{"fx", "fy", "cx", "cy", "width", "height", "dist": [k1, k2, p1, p2]}``
        (pixel centres at u + 0.5). Its width and height must match the frames.
    matching
        ``"sequential"`` for video (each frame against the next 10, quadratic overlap);
        ``"exhaustive"`` for unordered images (all pairs; slow beyond a few hundred).
    min_registered_fraction
        Fail unless at least this fraction of the frames is registered.
    max_image_size
        Downscale frames for feature extraction to at most this many pixels on the long
        side (keypoints are reported at full resolution); None keeps full size.
    seed
        Seeds COLMAP's RANSAC and mapper.
    num_threads
        Ignored: extraction, matching and mapping all run on one thread. With two, COLMAP gave a
        different model from run to run (test study: 1,743, 1,681 and 1,686 points in three runs;
        with matching and mapping alone on one thread the reprojection error still differed in the
        7th digit, enough to change the NeRF downstream), and the study must reproduce bit for bit.

    Returns
    -------
    dict
        ``registered``, ``total``, ``fraction``, ``mean_reprojection_error_px``,
        ``mean_keypoints_per_frame``, ``points3D``, ``mean_track_length``, ``camera_model``,
        ``matching``, ``num_reconstructions``, ``unregistered`` (names), ``wall_s``.

    Raises
    ------
    VictError
        No frames, intrinsics that do not fit the frames, or too few frames registered.
    """
    import pycolmap

    start = time.perf_counter()
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise VictError(f"{image_dir}: not a folder of frames; give the folder written by `vict frames`")
    names = sorted(p.name for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if len(names) < 2:
        raise VictError(f"{image_dir}: found {len(names)} image(s) ({', '.join(IMAGE_SUFFIXES)}); "
                        "SfM needs a sequence of frames: run `vict frames VIDEO OUT` first")
    if matching not in ("sequential", "exhaustive"):
        raise ValueError(f"matching must be 'sequential' or 'exhaustive', got {matching!r}")
    if not 0.0 <= min_registered_fraction <= 1.0:
        raise ValueError(f"min_registered_fraction must be in [0, 1], got {min_registered_fraction}")
    width, height = _image_size(image_dir / names[0])
    camera_model, camera_params = _camera_from_intrinsics(intrinsics, width, height, image_dir / names[0])

    pycolmap.set_random_seed(seed)
    # COLMAP logs every registration step through glog at INFO; keep that for --debug runs.
    glog_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 1
    try:
        report = _run(pycolmap, image_dir, out_dir, names, camera_model, camera_params, matching=matching,
                      min_registered_fraction=min_registered_fraction, max_image_size=max_image_size, seed=seed,
                      num_threads=num_threads, start=start)
    finally:
        pycolmap.logging.minloglevel = glog_level
    log.info("SfM %s: registered %d of %d frames, %.2f px mean reprojection error, %d points, %.1f s",
             image_dir, report["registered"], report["total"], report["mean_reprojection_error_px"],
             report["points3D"], report["wall_s"])
    return report


def _run(pycolmap, image_dir: Path, out_dir, names: list[str], camera_model: str, camera_params, *, matching,
         min_registered_fraction, max_image_size, seed, num_threads, start: float) -> dict:
    """Extraction, matching and mapping in a scratch folder; the outputs into ``out_dir`` atomically."""
    with tempfile.TemporaryDirectory(prefix="vict-sfm-") as scratch, atomic_dir(out_dir) as tmp_out:
        database = Path(scratch) / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = camera_model
        if camera_params is not None:
            reader.camera_params = ",".join(f"{v:.10g}" for v in camera_params)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = 1  # deterministic (see num_threads)
        extraction.use_gpu = False
        if max_image_size is not None:
            extraction.max_image_size = int(max_image_size)
        pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)

        match_opts = pycolmap.FeatureMatchingOptions()
        match_opts.num_threads = 1  # deterministic (see num_threads)
        match_opts.use_gpu = False
        if matching == "sequential":
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = 10
            pairing.quadratic_overlap = True
            pairing.num_threads = 1
            pycolmap.match_sequential(database, matching_options=match_opts, pairing_options=pairing,
                                      device=pycolmap.Device.cpu)
        else:
            pycolmap.match_exhaustive(database, matching_options=match_opts, device=pycolmap.Device.cpu)

        keypoints = _keypoints_per_image(pycolmap, database)

        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = 1
        options.random_seed = seed
        options.mapper.random_seed = seed
        options.mapper.num_threads = 1
        options.triangulation.random_seed = seed
        if camera_params is not None:
            # Known intrinsics stay fixed: no refinement in bundle adjustment or pose estimation.
            options.ba_refine_focal_length = False
            options.ba_refine_principal_point = False
            options.ba_refine_extra_params = False
            options.mapper.abs_pose_refine_focal_length = False
            options.mapper.abs_pose_refine_extra_params = False
        mapper_dir = Path(scratch) / "sparse"
        mapper_dir.mkdir()
        reconstructions = pycolmap.incremental_mapping(database, image_dir, mapper_dir, options=options)

        rec = max(reconstructions.values(), key=lambda r: r.num_reg_images(), default=None)
        registered = rec.num_reg_images() if rec is not None else 0
        need = max(2, math.ceil(min_registered_fraction * len(names)))
        if registered < need:
            raise VictError(
                f"{image_dir}: SfM registered {registered} of {len(names)} frames; need at least {need} "
                f"(min_registered_fraction={min_registered_fraction}); mean {_mean(keypoints.values()):.0f} "
                "SIFT keypoints a frame. Remedy: keep more overlapping frames (a smaller step in `vict frames`), "
                "give the camera with --intrinsics, or check that the frames show sharp, textured tissue")

        sparse = tmp_out / "sparse"
        sparse.mkdir()
        rec.write(sparse)
        camera = next(iter(rec.cameras.values()))
        images = sorted((rec.image(i) for i in rec.reg_image_ids()), key=lambda im: im.name)
        frames = []
        for im in images:
            T = np.eye(4)
            T[:3, :] = im.cam_from_world().matrix()
            frames.append({"name": im.name, "cam_from_world": T.tolist()})
        cameras = {"width": int(camera.width), "height": int(camera.height),
                   "K": np.asarray(camera.calibration_matrix()).tolist(), "units": "colmap",
                   "camera_model": camera.model_name, "camera_params": [float(p) for p in camera.params],
                   "frames": frames}
        reg_names = {im.name for im in images}
        report = {
            "registered": registered,
            "total": len(names),
            "fraction": registered / len(names),
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "mean_keypoints_per_frame": _mean(keypoints.values()),
            "points3D": int(rec.num_points3D()),
            "mean_track_length": float(rec.compute_mean_track_length()),
            "camera_model": camera.model_name,
            "matching": matching,
            "num_reconstructions": len(reconstructions),
            "unregistered": [n for n in names if n not in reg_names],
            "wall_s": round(time.perf_counter() - start, 3),
        }
        (tmp_out / "cameras.json").write_text(json.dumps(cameras, indent=1))
        (tmp_out / "sfm_report.json").write_text(json.dumps(report, indent=1))
    return report


def _mean(values) -> float:
    values = list(values)
    return float(np.mean(values)) if values else 0.0


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise VictError(f"{path}: cannot read this image; replace or remove it")
    return img.shape[1], img.shape[0]


def _camera_from_intrinsics(intrinsics: dict | None, width: int, height: int, example: Path
                            ) -> tuple[str, list[float] | None]:
    """COLMAP camera model name and parameters for ``intrinsics`` (None: unknown, refined)."""
    if intrinsics is None:
        return "SIMPLE_RADIAL", None
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in intrinsics]
    if missing:
        raise VictError(f"intrinsics lack {', '.join(missing)}; give fx, fy, cx, cy, width, height "
                        "and optionally dist [k1, k2, p1, p2]")
    if (int(intrinsics["width"]), int(intrinsics["height"])) != (width, height):
        raise VictError(f"intrinsics are for {intrinsics['width']} x {intrinsics['height']} images but "
                        f"{example} is {width} x {height}; scale fx, fy, cx, cy to the frames' size")
    dist = [float(d) for d in intrinsics.get("dist") or [0.0, 0.0, 0.0, 0.0]]
    if len(dist) != 4:
        raise VictError(f"intrinsics dist must be [k1, k2, p1, p2], got {dist}")
    pinhole = [float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")]
    if not any(dist):
        return "PINHOLE", pinhole
    return "OPENCV", pinhole + dist


def _keypoints_per_image(pycolmap, database: Path) -> dict[str, int]:
    """SIFT keypoints found in each image, by name."""
    db = pycolmap.Database.open(database)
    try:
        return {im.name: int(db.num_keypoints_for_image(im.image_id)) for im in db.read_all_images()}
    finally:
        db.close()


def run_sfm_on_frames(frames_dir: str | os.PathLike, out_dir: str | os.PathLike, *,
                      intrinsics_path: str | os.PathLike | None = None, **options) -> dict:
    """:func:`run_sfm` on the output of the frames stage (or any folder of images).

    ``frames_dir/images/`` is used when present. Intrinsics of the source video
    (``intrinsics.json``) are scaled to the working frames with the scale recorded
    in ``frames_dir/frames.json``, so COLMAP sees the intrinsics of the images it reads.
    """
    from vict.recon.frames import scale_intrinsics

    frames_dir = Path(frames_dir)
    image_dir = frames_dir / "images" if (frames_dir / "images").is_dir() else frames_dir
    intrinsics = None
    if intrinsics_path:
        try:
            intrinsics = json.loads(Path(intrinsics_path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise VictError(f"{intrinsics_path}: cannot read intrinsics ({exc}); expected JSON with "
                            "fx, fy, cx, cy, width, height, dist") from None
        frames_json = frames_dir / "frames.json"
        if frames_json.is_file():
            scale = json.loads(frames_json.read_text()).get("scale", 1.0)
            if scale != 1.0:
                intrinsics = scale_intrinsics(intrinsics, scale)
    return run_sfm(image_dir, out_dir, intrinsics=intrinsics, **options)
