"""Structure from motion on endoscopic frames with COLMAP (pycolmap 4.x).

Two front ends feed COLMAP's mappers:

- ``features="flow"`` (the default): corners followed from frame to frame by forward-backward
  checked optical flow on contrast-equalised frames (:mod:`vict.recon.tracks`), imported into
  COLMAP's database as keypoints and matches between frames 1, 2, 3, 5 and 8 apart, then
  geometrically verified by COLMAP. On real sinus endoscopy (jhu_sinus_seq01, 381 frames at
  640 x 360) this registered 381 of 381 frames with camera centres 0.56% of the path from the
  published trajectory (1.73% with one mapper seed), where SIFT registered 110
  (``python bench/bench_sfm_real.py``).
- ``features="sift"``: COLMAP's SIFT on the CPU with sequential (video) or exhaustive matching,
  as COLMAP's own pipeline does; it needs textured tissue.

The verified database goes to COLMAP's incremental mapper ``mapper_seeds`` times with different
seeds and to its global mapper (whose model keeps only the frames an incremental run registered), and
the model whose relative rotations agree best with the verified pairs' is kept (:mod:`vict.recon.mapping`):
one seed alone broke 12 of the study's 24 realistic videos (``python bench/bench_sfm_study.py``).

With known intrinsics the camera is fixed (PINHOLE when there is no distortion, else OPENCV)
and bundle adjustment does not refine it; without them one SIMPLE_RADIAL camera is shared by
all frames and refined, and the report says ``"camera": "estimated"``. Global bundle
adjustment runs when the model has grown by ``ba_global_ratio`` (COLMAP: 1.1) and refines once
(COLMAP: five times): on the real sequence that cut the mapper from over 10 minutes to 2 with
the same registered frames.

Everything runs on one thread with seeded RANSAC: on two threads COLMAP gave a different model
from run to run (test study: 1,743, 1,681 and 1,686 points in three runs), and the study must
reproduce bit for bit. The mapper runs of the seeds go to parallel processes instead (``workers``),
one thread each, which gives the same model as one after another.

Outputs, in ``out_dir`` (written to a temporary folder and renamed at the end, so a failed
run leaves nothing behind):

- ``sparse/``: the largest reconstruction as a COLMAP binary model;
- ``cameras.json``: docs/design.md §5, ``{"width", "height", "K", "units": "colmap", "frames":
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
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir
from vict.settings import known_options

__all__ = ["SfmConfig", "run_sfm", "run_sfm_on_frames", "read_intrinsics", "INTRINSICS_KEYS", "IMAGE_SUFFIXES"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")



@dataclass(frozen=True)
class SfmConfig:
    """Settings of :func:`run_sfm`; the study's config key ``sfm`` and ``vict sfm`` set the same fields."""

    features: Literal["flow", "sift"] = "flow"
    """Optical-flow tracks (low-texture mucosa, real endoscopy) or COLMAP's SIFT."""
    matching: Literal["sequential", "exhaustive"] = "sequential"
    """SIFT only: each frame against its next neighbours (video) or all pairs (slow)."""
    pair_gaps: tuple[int, ...] = (1, 2, 3, 5, 8)
    """Flow only: frames this many apart are matched through their shared tracks."""
    max_features: int = 500
    """Flow only: corners tracked a frame. 500 registered all 381 real frames at 0.65% of the path;
    1,200 was no more accurate and tripled bundle adjustment's time."""
    clahe_clip: float = 2.0
    """Flow only: CLAHE clip limit before tracking (0 = off)."""
    fb_max_px: float = 0.7
    """Flow only: largest forward-backward round-trip error of a tracked point. 0.3 made the study's SfM
    points more accurate (median relative depth error 10.9% against 12.7% over run 5's 24 videos) but
    registered fewer frames (1682 against 1759), and synth01's 6 cases rerun end to end had worse poses and a
    worse viCT (rotation 2.62 against 1.85 degrees, removal precision 0.70 against 0.82): not the default."""
    flatten_sigma_px: float = 15.0
    """Flow only: each frame is divided by its local mean (a Gaussian of this sigma, in pixels of the
    frames) before tracking, so that the tip light's shading, which travels with the scope, does not drag
    the flow (:func:`vict.recon.tracks.flatten`); 0 = off. Without it 8 of the 24 study videos' trajectories
    were bent 9-34 degrees (2026-12-20, run 2), with it 5 (run 3): e.g. 34.3 -> 1.9 degrees on synth01
    ethmoid R and 23.5 -> 4.8 on synth03 maxillary L, but 1.55 -> 30.5 on synth02 maxillary L. Real
    sequence: 381 of 381 frames, centres 0.71% of the path off the published ones (0.56% without)."""
    anchor: bool = True
    """Flow only: after each frame's flow, re-align every point against its track's first patch (a similarity
    warp with gain and offset, :func:`vict.recon.tracks.anchor_points`) and end the track where that fails, so
    that a track's errors do not add up from frame to frame; where that fails, a track whose patch of the previous
    frame still aligns goes on, anchored anew there (``TrackerConfig.anchor_reanchor``). Measured with the SfM
    alone on 6 of run 6's study videos against the truth (2026-12-21): mean rotation error 0.67 against 1.80
    degrees, the sparse points' median depth error 6.6% against 11.9%, the tracks 8-15 frames on about half as far
    off, 404 frames registered against 419 (the frames lost are close-ups at the videos' ends); on the real
    sequence 381 of 381 frames, centres 0.67% of the path off (0.71% without). Ending every track whose anchoring
    fails was better still on the study's videos (0.50 degrees, 6.1%) but cut the real sequence's tracks from 32
    to 21 frames, and its centres came 2.48% off."""
    min_registered_fraction: float = 0.5
    """Fail unless at least this fraction of the frames is registered."""
    max_image_size: int | None = None
    """SIFT only: downscale frames for extraction to at most this many pixels on the long side."""
    ba_global_ratio: float = 1.4
    """Global bundle adjustment when the registered frames or points grew by this factor."""
    ba_global_max_iterations: int = 20
    """Iterations of each global bundle adjustment."""
    final_ba_loss_px: float = 0.25
    """Scale (pixels) of the Cauchy loss of one last global bundle adjustment of the kept model (0 = none). The
    mappers' own bundle adjustments use a squared loss (COLMAP's default) and stop early (``ba_global_max_iterations``);
    the flow's tracks have a heavy tail (a track that slid over the tissue), which the squared loss spreads over
    poses and points. Measured on the study's models (run 10, 2026-12-22, the truth-scored pose and the sparse
    points' median depth error; README "The SfM's final bundle adjustment, and the points the NeRF trusts"):
    synth01 ethmoid L rotation 0.46 -> 0.20 degrees, centres 0.51% -> 0.20% of the path, points 6.4% -> 4.4% off;
    scale 1 px 0.28 degrees / 5.3%, 0.1 px 0.21 / 4.5%; the squared loss changed nothing. Over the 24 study videos
    (run 11) 1.25 -> 0.89 degrees, points 7.1% -> 6.0%. On the real sequence the centres came 0.62% of the path off
    (0.67% without it) but the NeRF's depth 9.1% off the published points against 8.1% (README "Real endoscopy")."""
    final_ba_iterations: int = 50
    """Most iterations of that bundle adjustment. 50 did what 300 did (synth01 ethmoid L 0.203 against 0.202
    degrees; the real sequence's centres 0.624% against 0.627% of the path) in a sixth of the time: 30 s against 167
    s on the real sequence's 381 frames, on a loaded core; 20 iterations were as good on both."""
    seed: int = 0
    """Seeds RANSAC and the mapper."""
    mapper_seeds: int = 2
    """Incremental mapper runs (seeds seed, seed + 1, ...); the model the verified pairs agree with best
    is kept (:mod:`vict.recon.mapping`). One seed is COLMAP's plain pipeline: on the study's realistic
    videos a single seed left 12 of 24 models over 5 degrees off, three seeds 2 (bench/bench_sfm_study.py,
    without the global mapper). With the global mapper, two seeds chose models 2.19 degrees off on average
    over run 4's 24 videos against three seeds' 2.16 (1 over 9 degrees either way; centres 1.35% against
    1.30% of the path) and the same model of the real sequence, for one mapper run less: the two seeds run
    side by side in the two worker processes. One seed with the global mapper was better on the study (1.72
    degrees) but kept the real sequence's model whose centres are 1.06% of the path off (the target is 1%)."""
    global_mapper: bool = True
    """Also run COLMAP's global mapper (GLOMAP) as a candidate, restricted to the frames an incremental run
    registered (:func:`vict.recon.mapping.drop_unconfirmed_frames`) and kept only when its rotations agree
    with the verified pairs clearly better than the best incremental model's
    (:data:`vict.recon.mapping.GLOBAL_MARGIN_DEG`). On the flattened frames of the 24 study videos
    (2026-12-21) that took the mean rotation error from 5.44 to 2.16 degrees, the cases over 9 degrees from 5
    to 1 and the centres from 2.80% to 1.30% of the path; the real sequence kept its incremental model
    (0.71% of the path). Before the flattening (2026-12-19) its positions were wrong where it won, and it
    was off."""

    def __post_init__(self) -> None:
        if self.features not in ("flow", "sift"):
            raise ValueError(f"features must be 'flow' or 'sift', got {self.features!r}")
        if self.matching not in ("sequential", "exhaustive"):
            raise ValueError(f"matching must be 'sequential' or 'exhaustive', got {self.matching!r}")
        if not 0.0 <= self.min_registered_fraction <= 1.0:
            raise ValueError(f"min_registered_fraction must be in [0, 1], got {self.min_registered_fraction}")
        if not self.pair_gaps or min(self.pair_gaps) < 1:
            raise ValueError(f"pair_gaps must be positive frame gaps, got {self.pair_gaps}")
        if self.ba_global_ratio <= 1.0:
            raise ValueError(f"ba_global_ratio must be > 1, got {self.ba_global_ratio}")
        if self.mapper_seeds < 1:
            raise ValueError(f"mapper_seeds must be >= 1, got {self.mapper_seeds}")
        if self.final_ba_loss_px < 0 or self.final_ba_iterations < 1:
            raise ValueError(f"final_ba_loss_px must be >= 0 and final_ba_iterations >= 1, got "
                             f"{self.final_ba_loss_px} and {self.final_ba_iterations}")

    @classmethod
    def from_options(cls, **options) -> SfmConfig:
        """A config from keyword options (config.yaml's ``sfm`` block); None keeps the default."""
        values = known_options(cls, options, "SfM")
        if "pair_gaps" in values:
            values["pair_gaps"] = tuple(int(g) for g in values["pair_gaps"])
        return replace(cls(), **values)

    def tracker_config(self):
        """The :class:`vict.recon.tracks.TrackerConfig` that the flow front end tracks with."""
        from vict.recon.tracks import TrackerConfig

        return TrackerConfig(max_features=self.max_features, clahe_clip=self.clahe_clip, fb_max_px=self.fb_max_px,
                             flatten_sigma_px=self.flatten_sigma_px, anchor=self.anchor)


def run_sfm(image_dir: str | os.PathLike, out_dir: str | os.PathLike, *, intrinsics: dict | None = None,
            mask_dir: str | os.PathLike | None = None, config: SfmConfig | None = None, workers: int | None = None,
            **options) -> dict:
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
    mask_dir
        Optional folder of masks named as the frames (PNG, 255 = tissue): flow tracks stay inside.
    config
        Settings (:class:`SfmConfig`); ``options`` override single fields of it.
    workers
        Processes for the incremental mapper runs (one thread each); None: one per CPU core this
        process may use, at most one per seed. The model does not depend on it.

    Returns
    -------
    dict
        ``registered``, ``total``, ``fraction``, ``mean_reprojection_error_px``,
        ``mean_keypoints_per_frame``, ``points3D``, ``mean_track_length``, ``camera_model``,
        ``camera`` (``"given"`` or ``"estimated"``), ``features``, ``matching``,
        ``num_reconstructions``, ``unregistered`` (names), ``wall_s``, ``stage_s`` (seconds of
        features, matching and mapping), ``settings``, ``mappers`` (each candidate mapper: kind,
        seed, frames registered, rotation residual against the verified pairs, whether kept).

    Raises
    ------
    VictError
        No frames, intrinsics that do not fit the frames, or too few frames registered.
    """
    import pycolmap

    cfg = replace(config or SfmConfig(), **options) if options else (config or SfmConfig())
    start = time.perf_counter()
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise VictError(f"{image_dir}: not a folder of frames; give the folder written by `vict frames`")
    names = sorted(p.name for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if len(names) < 2:
        raise VictError(f"{image_dir}: found {len(names)} image(s) ({', '.join(IMAGE_SUFFIXES)}); "
                        "SfM needs a sequence of frames: run `vict frames VIDEO OUT` first")
    width, height = _image_size(image_dir / names[0])
    camera_model, camera_params = _camera_from_intrinsics(intrinsics, width, height, image_dir / names[0])
    if camera_params is None:
        log.warning("%s: no intrinsics given; COLMAP estimates one %s camera for all frames (give the "
                    "video's intrinsics.json for a fixed, calibrated camera)", image_dir, camera_model)

    pycolmap.set_random_seed(cfg.seed)
    # COLMAP logs every registration step through glog at INFO; keep that for --debug runs.
    glog_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 1
    try:
        with tempfile.TemporaryDirectory(prefix="vict-sfm-") as scratch, atomic_dir(out_dir) as tmp_out:
            database = Path(scratch) / "database.db"
            stage_s = {}
            t0 = time.perf_counter()
            if cfg.features == "flow":
                stats = _flow_database(pycolmap, database, image_dir, names, camera_model, camera_params,
                                       mask_dir=None if mask_dir is None else Path(mask_dir), cfg=cfg)
                stage_s["tracks"] = round(time.perf_counter() - t0, 3)
                t0 = time.perf_counter()
                _verify(pycolmap, database, Path(scratch) / "pairs.txt", stats.pop("pairs"), cfg.seed)
                stage_s["verification"] = round(time.perf_counter() - t0, 3)
            else:
                stats = _sift_database(pycolmap, database, image_dir, names, camera_model, camera_params, cfg=cfg)
                stage_s["features_and_matching"] = round(time.perf_counter() - t0, 3)
            t0 = time.perf_counter()
            reconstructions, candidates = _map(pycolmap, database, image_dir, Path(scratch) / "sparse",
                                               fixed_camera=camera_params is not None, cfg=cfg,
                                               workers=_usable_cores() if workers is None else workers)
            stage_s["mapping"] = round(time.perf_counter() - t0, 3)
            t0 = time.perf_counter()
            final_ba = _final_bundle_adjustment(pycolmap, reconstructions, fixed_camera=camera_params is not None,
                                                cfg=cfg)
            stage_s["final_bundle_adjustment"] = round(time.perf_counter() - t0, 3)
            report = _write_model(reconstructions, names, tmp_out, image_dir=image_dir, cfg=cfg, stats=stats)
            report["mappers"] = candidates
            report["final_bundle_adjustment"] = final_ba
            report.update(camera="given" if camera_params is not None else "estimated", stage_s=stage_s,
                          wall_s=round(time.perf_counter() - start, 3), settings=_settings(cfg))
            (tmp_out / "sfm_report.json").write_text(json.dumps(report, indent=1))
    finally:
        pycolmap.logging.minloglevel = glog_level
    if report["unregistered"]:
        shown = report["unregistered"][:20]
        log.warning("%s: %d frame(s) not registered: %s%s", image_dir, len(report["unregistered"]),
                    ", ".join(shown), " ..." if len(report["unregistered"]) > len(shown) else "")
    log.info("SfM %s (%s): registered %d of %d frames, %.2f px mean reprojection error, %d points, %.1f s",
             image_dir, cfg.features, report["registered"], report["total"], report["mean_reprojection_error_px"],
             report["points3D"], report["wall_s"])
    return report


def _settings(cfg: SfmConfig) -> dict:
    out = asdict(cfg)
    out["pair_gaps"] = list(cfg.pair_gaps)
    return out


def _reader_options(pycolmap, camera_model: str, camera_params):
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    if camera_params is not None:
        reader.camera_params = ",".join(f"{v:.10g}" for v in camera_params)
    return reader


def _flow_database(pycolmap, database: Path, image_dir: Path, names: list[str], camera_model: str, camera_params,
                   *, mask_dir: Path | None, cfg: SfmConfig) -> dict:
    """Optical-flow tracks of the frames written into a new COLMAP database as keypoints and matches."""
    import cv2

    from vict.recon.tracks import pair_matches, track_features

    images, masks = [], []
    for name in names:
        img = cv2.imread(str(image_dir / name), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise VictError(f"{image_dir / name}: cannot read this image; replace or remove it")
        images.append(img)
        mask = None
        if mask_dir is not None:
            path = mask_dir / f"{Path(name).stem}.png"
            mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
        masks.append(np.ones(img.shape, bool) if mask is None else mask > 127)
    tracks = track_features(images, masks, config=cfg.tracker_config())
    pycolmap.Database.open(database).close()  # import_images wants the file to exist
    pycolmap.import_images(database, image_dir, camera_mode=pycolmap.CameraMode.SINGLE, image_names=names,
                           options=_reader_options(pycolmap, camera_model, camera_params))
    db = pycolmap.Database.open(database)
    pairs = []
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        for k, name in enumerate(names):
            db.write_keypoints(ids[name], tracks.keypoints[k])
        for i in range(len(names)):
            for gap in cfg.pair_gaps:
                j = i + gap
                if j >= len(names):
                    continue
                matches = pair_matches(tracks, i, j)
                if len(matches) >= _MIN_PAIR_MATCHES:
                    db.write_matches(ids[names[i]], ids[names[j]], matches)
                    pairs.append((names[i], names[j]))
    finally:
        db.close()
    return {"keypoints": {n: len(k) for n, k in zip(names, tracks.keypoints)}, "pairs": pairs,
            "tracks": tracks.num_tracks, "flow_track_length": round(tracks.mean_track_length(), 3)}


#: Fewest shared tracks for a pair of frames to be matched (COLMAP's own verification minimum).
_MIN_PAIR_MATCHES = 15


def _verify(pycolmap, database: Path, pairs_path: Path, pairs: list[tuple[str, str]], seed: int) -> None:
    """COLMAP's geometric verification (essential / fundamental / homography RANSAC) of the pairs."""
    pairs_path.write_text("\n".join(f"{a} {b}" for a, b in pairs) + "\n")
    pycolmap.verify_matches(database, pairs_path, _verification_options(pycolmap, seed))


def _verification_options(pycolmap, seed: int):
    """Seeded, one-thread two-view verification that also keeps each pair's relative pose (the
    evidence :mod:`vict.recon.mapping` scores the models against)."""
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.random_seed = seed
    options.ransac.num_threads = 1
    options.compute_relative_pose = True
    return options


def _sift_database(pycolmap, database: Path, image_dir: Path, names: list[str], camera_model: str, camera_params,
                   *, cfg: SfmConfig) -> dict:
    """COLMAP's SIFT extraction and matching into a new database."""
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1  # deterministic (module docstring)
    extraction.use_gpu = False
    if cfg.max_image_size is not None:
        extraction.max_image_size = int(cfg.max_image_size)
    pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=_reader_options(pycolmap, camera_model, camera_params),
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    match_opts = pycolmap.FeatureMatchingOptions()
    match_opts.num_threads = 1
    match_opts.use_gpu = False
    if cfg.matching == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = 10
        pairing.quadratic_overlap = True
        pairing.num_threads = 1
        pycolmap.match_sequential(database, matching_options=match_opts, pairing_options=pairing,
                                  verification_options=_verification_options(pycolmap, cfg.seed),
                                  device=pycolmap.Device.cpu)
    else:
        pycolmap.match_exhaustive(database, matching_options=match_opts,
                                  verification_options=_verification_options(pycolmap, cfg.seed),
                                  device=pycolmap.Device.cpu)
    return {"keypoints": _keypoints_per_image(pycolmap, database)}


def _map(pycolmap, database: Path, image_dir: Path, mapper_dir: Path, *, fixed_camera: bool,
         cfg: SfmConfig, workers: int) -> tuple[dict, list[dict]]:
    """The candidate mappers (:mod:`vict.recon.mapping`) and the models of the one kept, with every
    candidate's summary for the report."""
    from vict.recon.mapping import drop_unconfirmed_frames, map_candidates, select_model, verified_pair_rotations

    candidates = map_candidates(pycolmap, database, image_dir, mapper_dir,
                                incremental_options=partial(_incremental_options, fixed_camera=fixed_camera, cfg=cfg),
                                seeds=[cfg.seed + k for k in range(cfg.mapper_seeds)], use_global=cfg.global_mapper,
                                fixed_camera=fixed_camera, workers=workers)
    drop_unconfirmed_frames(candidates)
    chosen = select_model(candidates, verified_pair_rotations(pycolmap, database))
    summaries = [dict(c.summary(), kept=c is chosen) for c in candidates]
    return ({} if chosen is None else chosen.reconstructions), summaries


def _largest(reconstructions: dict):
    """The model with the most registered frames (the one refined and written), or None."""
    return max(reconstructions.values(), key=lambda r: r.num_reg_images(), default=None)


def _final_bundle_adjustment(pycolmap, reconstructions: dict, *, fixed_camera: bool, cfg: SfmConfig) -> dict | None:
    """One robust (Cauchy) global bundle adjustment of the largest model, in place; its summary for the report
    (None when off or there is no model). A known camera stays fixed, an estimated one is refined with the rest."""
    rec = _largest(reconstructions)
    if rec is None or cfg.final_ba_loss_px <= 0:
        return None
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_principal_point = options.refine_extra_params = not fixed_camera
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    options.ceres.loss_function_scale = cfg.final_ba_loss_px
    options.ceres.solver_options.max_num_iterations = cfg.final_ba_iterations
    options.ceres.solver_options.num_threads = 1
    before = float(rec.compute_mean_reprojection_error())
    pycolmap.bundle_adjustment(rec, options)
    return {"loss": "cauchy", "loss_scale_px": cfg.final_ba_loss_px, "reprojection_error_before_px": round(before, 4),
            "reprojection_error_after_px": round(float(rec.compute_mean_reprojection_error()), 4)}


def _incremental_options(seed: int, *, fixed_camera: bool, cfg: SfmConfig):
    """COLMAP's incremental mapper on one thread, seeded; the camera fixed when it is known."""
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = 1
    options.random_seed = seed
    options.mapper.random_seed = seed
    options.mapper.num_threads = 1
    options.triangulation.random_seed = seed
    options.ba_global_frames_ratio = cfg.ba_global_ratio
    options.ba_global_points_ratio = cfg.ba_global_ratio
    options.ba_global_max_num_iterations = cfg.ba_global_max_iterations
    options.ba_global_max_refinements = 1
    options.ba_local_max_refinements = 1
    if fixed_camera:
        # Known intrinsics stay fixed: no refinement in bundle adjustment or pose estimation.
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        options.mapper.abs_pose_refine_focal_length = False
        options.mapper.abs_pose_refine_extra_params = False
    return options


def _write_model(reconstructions: dict, names: list[str], tmp_out: Path, *, image_dir: Path, cfg: SfmConfig,
                 stats: dict) -> dict:
    """The largest model as sparse/ and cameras.json; the report's counts (fails when too few registered)."""
    keypoints = stats["keypoints"]
    rec = _largest(reconstructions)
    registered = rec.num_reg_images() if rec is not None else 0
    need = max(2, math.ceil(cfg.min_registered_fraction * len(names)))
    if registered < need:
        raise VictError(
            f"{image_dir}: SfM registered {registered} of {len(names)} frames; need at least {need} "
            f"(min_registered_fraction={cfg.min_registered_fraction}); mean {_mean(keypoints.values()):.0f} "
            f"{'tracked corners' if cfg.features == 'flow' else 'SIFT keypoints'} a frame. Remedy: keep more "
            "overlapping frames (a smaller step in `vict frames`), give the camera with --intrinsics, or check "
            "that the frames show sharp tissue")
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
    (tmp_out / "cameras.json").write_text(json.dumps(cameras, indent=1))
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
        "features": cfg.features,
        "matching": cfg.matching if cfg.features == "sift" else "tracks",
        "num_reconstructions": len(reconstructions),
        "unregistered": [n for n in names if n not in reg_names],
    }
    report.update({k: v for k, v in stats.items() if k != "keypoints"})
    return report


def _usable_cores() -> int:
    """CPU cores this process may run on (its affinity, e.g. a SLURM allocation; else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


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
    missing = [k for k in INTRINSICS_KEYS if k not in intrinsics]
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
                      intrinsics_path: str | os.PathLike | None = None, workers: int | None = None,
                      **options) -> dict:
    """:func:`run_sfm` on the output of the frames stage (or any folder of images).

    ``frames_dir/images/`` is used when present, and ``frames_dir/masks/`` keeps flow tracks on
    tissue. Intrinsics of the source video (``intrinsics.json``) are scaled to the working frames
    with the scale recorded in ``frames_dir/frames.json``, so COLMAP sees the intrinsics of the
    images it reads. ``options`` are :class:`SfmConfig` fields (None keeps the default);
    ``workers`` as in :func:`run_sfm`.
    """
    from vict.recon.frames import scale_intrinsics

    cfg = SfmConfig.from_options(**options)
    frames_dir = Path(frames_dir)
    image_dir = frames_dir / "images" if (frames_dir / "images").is_dir() else frames_dir
    mask_dir = frames_dir / "masks" if (frames_dir / "masks").is_dir() else None
    intrinsics = None
    if intrinsics_path:
        intrinsics = read_intrinsics(intrinsics_path)
        frames_json = frames_dir / "frames.json"
        if frames_json.is_file():
            scale = json.loads(frames_json.read_text()).get("scale", 1.0)
            if scale != 1.0:
                intrinsics = scale_intrinsics(intrinsics, scale)
    return run_sfm(image_dir, out_dir, intrinsics=intrinsics, mask_dir=mask_dir, config=cfg, workers=workers)


#: Keys of intrinsics.json; ``dist`` is optional.
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height")


def read_intrinsics(path: str | os.PathLike) -> dict:
    """Read and check an intrinsics.json; errors name the file and the key.

    Raises
    ------
    VictError
        Unreadable JSON, a missing or unknown key, a value that is not a positive number, or a
        ``dist`` that is not four numbers.
    """
    path = Path(path)
    try:
        intr = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise VictError(f"{path}: cannot read intrinsics ({exc}); expected JSON with "
                        "fx, fy, cx, cy, width, height and optionally dist [k1, k2, p1, p2]") from None
    if not isinstance(intr, dict):
        raise VictError(f"{path}: intrinsics must be a JSON object with fx, fy, cx, cy, width, height")
    missing = [k for k in INTRINSICS_KEYS if k not in intr]
    unknown = sorted(set(intr) - set(INTRINSICS_KEYS) - {"dist", "model"})
    if missing:
        extra = f" (it has unknown key(s) {', '.join(unknown)})" if unknown else ""
        raise VictError(f"{path}: intrinsics lack {', '.join(missing)}{extra}; give fx, fy, cx, cy, "
                        "width, height (pixels, COLMAP convention) and optionally dist [k1, k2, p1, p2]")
    if unknown:
        log.warning("%s: ignoring unknown intrinsics key(s) %s", path, ", ".join(unknown))
    for k in INTRINSICS_KEYS:
        v = intr[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise VictError(f"{path}: intrinsics key {k!r} must be a positive number, got {v!r}")
    dist = intr.get("dist")
    if dist is not None and (not isinstance(dist, list) or len(dist) != 4
                             or not all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in dist)):
        raise VictError(f"{path}: intrinsics key 'dist' must be four numbers [k1, k2, p1, p2], got {dist!r}")
    return intr
