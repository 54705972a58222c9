"""Camera poses from a verified COLMAP database: several mappers, the model the pairs agree with.

On endoscopic video COLMAP's incremental mapper is bistable. The first frames of a sinus video
look down the nasal corridor: smooth near walls without corners and distant structure without
parallax, where a small sideways translation and a small rotation move the image alike. Whether
the mapper resolves that right depends on its random seed and on where it starts: on the default
study's realistic videos the seed alone turned a model of 1.6 degrees mean rotation error into
one of 23-29 degrees (centres 1% vs 18% of the path), and no single setting (seed, initial
triangulation angle, bundle adjustment, frame gaps, corner count) was right on every video.

So :func:`map_candidates` runs the incremental mapper with several seeds on the same database and
COLMAP's global mapper (GLOMAP), and :func:`select_model` keeps the model whose relative rotations agree
best with the pairwise geometries that verification estimated (each verified pair's relative pose from its
essential matrix). That residual needs no truth. Where a video's tracks are biased every incremental
seed can bend the same way (after the SfM frames were flattened, 5 of the study's 24 videos had all
three seeds 8.6-31 degrees off), while rotation averaging, which fits all the pairs at once, did not. The
global mapper's weakness is the other way round: it also places the frames that the incremental runs
refuse, featureless close-ups at the ends of the videos, and placed them 30-100 degrees off. So
:func:`drop_unconfirmed_frames` takes out of its model every frame that no incremental run registered
before the choice. On the 24 videos (2026-12-21, the candidates of every case scored against the true
cameras; ``python bench/bench_sfm_study.py --variants default,no_global`` compares the two): mean rotation error
2.16 degrees against 5.44 for the incremental seeds alone, 1 case over 9 degrees against 5, centres 1.29%
of the path against 2.80%. Before the SfM frames were flattened the global mapper's model won the choice
where its positions were wrong (27.99% of the path against 0.76%), and it was off by default.

Every mapper runs on one thread with a fixed seed, so the choice is reproducible; the incremental runs
can go to parallel processes (``workers``) without changing it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vict.errors import VictError
from vict.geometry import rotation_angle_deg

__all__ = ["Candidate", "map_candidates", "select_model", "two_view_rotation_residual", "pair_residuals",
           "drop_unconfirmed_frames"]

log = logging.getLogger(__name__)

#: A candidate's frames must average at least this many observed 3D points: the support with which
#: COLMAP's incremental mapper registers a frame (``abs_pose_min_num_inliers``). The global mapper
#: is less strict: it made a 3-frame, 6-point model out of random noise images.
MIN_OBSERVATIONS_PER_FRAME = 30

#: A candidate must register at least this fraction of the frames that the best-registering one
#: registers: a model that drops the hard frames would otherwise win on agreement alone (a
#: correct model dropped 6 of 80 frames where the broken ones kept all 80).
MIN_REGISTERED_OF_BEST = 0.8

#: A global model replaces the best incremental one only when its relative rotations are this much closer to
#: the verified pairs' (mean over the pairs both register, degrees). Where every incremental seed had bent
#: (6 of the study's 24 videos, 4.5-30.5 degrees off) the global model was 0.25-1.6 degrees closer; on the
#: real sequence, where all four models were within 0.1 degrees of one another, it was 0.045 closer but its
#: centres were 1.13% of the path off the published ones against 0.71% (2026-12-21).
GLOBAL_MARGIN_DEG = 0.2


@dataclass
class Candidate:
    """One mapper's largest model and how well it agrees with the verified pairs."""

    mapper: str
    """``"incremental"`` or ``"global"``."""
    seed: int
    reconstructions: dict
    """Every model the mapper made (COLMAP ``{index: Reconstruction}``)."""
    registered: int = 0
    residual_deg: float = float("inf")
    """Mean angle between the model's relative rotations and the verified pairs' (degrees)."""
    pairs: int = 0
    """Verified pairs with both frames registered, over which the residual is taken."""
    observations_per_frame: float = 0.0
    gain_deg: float | None = None
    """Global models: how much less their relative rotations differ from the verified pairs' than the best
    incremental model's do, over the pairs both register (degrees; :func:`select_model`)."""
    dropped: list[str] = field(default_factory=list)
    """Frames taken out of the model by :func:`drop_unconfirmed_frames` (names)."""

    @property
    def supported(self) -> bool:
        """A model at all: frames registered, each with enough observed points."""
        return self.registered > 0 and self.observations_per_frame >= MIN_OBSERVATIONS_PER_FRAME

    @property
    def largest(self):
        return max(self.reconstructions.values(), key=lambda r: r.num_reg_images(), default=None)

    def summary(self) -> dict:
        return {"mapper": self.mapper, "seed": self.seed, "registered": self.registered,
                "rotation_residual_deg": None if not np.isfinite(self.residual_deg) else round(self.residual_deg, 4),
                "pairs": self.pairs, "observations_per_frame": round(self.observations_per_frame, 1),
                "gain_deg": None if self.gain_deg is None else round(self.gain_deg, 4), "dropped": list(self.dropped)}


def two_view_rotation_residual(rec, pair_rotations: dict[tuple[str, str], np.ndarray]) -> tuple[float, int]:
    """Mean angle (degrees) between ``rec``'s relative rotations and the verified ones, and the pairs used.

    ``pair_rotations`` maps ``(name1, name2)`` to the rotation of camera 2 from camera 1 that two-view
    verification estimated. Pairs with a frame the model did not register are skipped; no pair gives inf.
    """
    return _mean_residual(pair_residuals(rec, pair_rotations))


def _mean_residual(per_pair: dict[tuple[str, str], float]) -> tuple[float, int]:
    """(mean, count) of per-pair residuals; (inf, 0) when there are none."""
    if not per_pair:
        return float("inf"), 0
    return float(np.mean(list(per_pair.values()))), len(per_pair)


def pair_residuals(rec, pair_rotations: dict[tuple[str, str], np.ndarray]) -> dict[tuple[str, str], float]:
    """Angle (degrees) between ``rec``'s relative rotation and the verified one, for every pair it registered."""
    poses = {rec.image(i).name: rec.image(i).cam_from_world().matrix() for i in rec.reg_image_ids()}
    pairs = [(a, b, R_pair) for (a, b), R_pair in pair_rotations.items() if a in poses and b in poses]
    if not pairs:
        return {}
    # R_model R_pair^T with R_model = R_b R_a^T, for every pair at once
    offsets = np.array([poses[b][:, :3] @ poses[a][:, :3].T @ R_pair.T for a, b, R_pair in pairs])
    return {(a, b): float(e) for (a, b, _), e in zip(pairs, np.atleast_1d(rotation_angle_deg(offsets)))}


def verified_pair_rotations(pycolmap, database: Path) -> dict[tuple[str, str], np.ndarray]:
    """Relative rotations of the verified pairs (verification must have run with compute_relative_pose)."""
    db = pycolmap.Database.open(database)
    try:
        names = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, geometries = db.read_two_view_geometries()
    finally:
        db.close()
    out = {}
    for pair_id, geometry in zip(pair_ids, geometries):
        pose = geometry.cam2_from_cam1
        if pose is None or geometry.inlier_matches is None or len(geometry.inlier_matches) == 0:
            continue
        R = np.asarray(pose.rotation.matrix(), float)
        if not np.allclose(R, np.eye(3)) or np.linalg.norm(np.asarray(pose.translation)) > 0:
            i1, i2 = pycolmap.pair_id_to_image_pair(pair_id)
            out[(names[i1], names[i2])] = R
    return out


def map_candidates(pycolmap, database: Path, image_dir: Path, work_dir: Path, *,
                   incremental_options: Callable[[int], object], seeds: list[int], use_global: bool,
                   fixed_camera: bool, workers: int = 1) -> list[Candidate]:
    """Run the incremental mapper once per seed (``incremental_options(seed)`` gives its options) and,
    with ``use_global``, the global mapper; each into a folder of its own under ``work_dir``.

    With ``workers`` > 1 the incremental runs go to up to that many worker processes (``python -m
    vict.recon.mapping``, a fresh interpreter that imports none of the caller's script), each running
    one mapper on one thread. Every model is read back from the folder its mapper wrote, so the
    candidates are the same whatever ``workers`` is. Threads are not used: two mappers in one process
    shared state and differed in the eighth digit from run to run.
    """
    import pickle

    jobs = []
    for seed in seeds:
        out = work_dir / f"incremental_{seed}"
        out.mkdir(parents=True)
        jobs.append({"database": str(database), "image_dir": str(image_dir), "out": str(out), "seed": seed,
                     "log_level": pycolmap.logging.minloglevel, "options": incremental_options(seed)})
    if min(workers, len(jobs)) <= 1:
        for job in jobs:
            _incremental_job(job)
    else:
        import shutil

        paths = []
        for job in jobs:
            # each worker maps from its own copy of the database: COLMAP opens it for writing, and two
            # workers opening one file at once failed under load ("No registered database factory")
            copy = Path(job["out"]).parent / f"{Path(job['out']).name}.db"
            shutil.copyfile(database, copy)
            paths.append(Path(job["out"]) / "job.pickle")
            paths[-1].write_bytes(pickle.dumps({**job, "database": str(copy)}))
        _run_workers(paths, workers)
    candidates = [Candidate("incremental", job["seed"], _read_models(pycolmap, Path(job["out"]))) for job in jobs]
    if use_global:
        seed = seeds[0] if seeds else 0
        out = work_dir / "global"
        out.mkdir(parents=True)
        # its solver logs failed Levenberg-Marquardt steps, which it retries, as warnings; --debug keeps them
        level = pycolmap.logging.minloglevel
        pycolmap.logging.minloglevel = level if level == 0 else max(level, 2)
        try:
            models = pycolmap.global_mapping(database, image_dir, out,
                                             options=_global_options(pycolmap, seed, fixed_camera=fixed_camera))
        finally:
            pycolmap.logging.minloglevel = level
        candidates.append(Candidate("global", seed, models))
    return candidates


def _incremental_job(job: dict) -> None:
    """One incremental mapper run (here or in a worker process); its models go to ``job["out"]``."""
    import pycolmap

    pycolmap.logging.minloglevel = job["log_level"]
    pycolmap.set_random_seed(job["seed"])
    pycolmap.incremental_mapping(job["database"], job["image_dir"], job["out"], options=job["options"])


def _run_workers(job_paths: list[Path], workers: int) -> None:
    """Run every job file in a worker process, at most ``workers`` at once; a failed worker raises."""
    import os
    import subprocess
    import sys
    import time

    env = dict(os.environ)
    # the worker imports this package from where the caller did, installed or not
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    pending, running = list(job_paths), []
    try:
        while pending or running:
            while pending and len(running) < workers:
                path = pending.pop(0)
                running.append((path, subprocess.Popen([sys.executable, "-m", "vict.recon.mapping", str(path)],
                                                       env=env)))
            for path, proc in list(running):
                code = proc.poll()
                if code is None:
                    continue
                running.remove((path, proc))
                if code != 0:
                    raise VictError(f"SfM: COLMAP's mapper worker for {path.parent.name} failed (exit status {code}); "
                                    "its messages are above; --workers 1 runs the mappers in this process")
            time.sleep(0.05)
    finally:
        for _, proc in running:  # an error or Ctrl-C here ends the other workers too
            proc.kill()
            proc.wait()


def _read_models(pycolmap, out: Path) -> dict:
    """The models a mapper wrote to ``out`` (COLMAP numbers them 0, 1, ...)."""
    folders = sorted((p for p in out.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    return {int(p.name): pycolmap.Reconstruction(p) for p in folders}


def _global_options(pycolmap, seed: int, *, fixed_camera: bool):
    """COLMAP's global mapper on one thread, seeded, on the CPU; a known camera stays fixed."""
    options = pycolmap.GlobalPipelineOptions()
    options.random_seed = seed
    options.num_threads = 1
    mapper = options.mapper
    mapper.random_seed = seed
    mapper.num_threads = 1
    mapper.rotation_averaging.random_seed = seed
    mapper.global_positioning.random_seed = seed
    mapper.retriangulation.random_seed = seed
    mapper.global_positioning.use_gpu = False
    mapper.bundle_adjustment.ceres.use_gpu = False
    if fixed_camera:
        mapper.bundle_adjustment.refine_focal_length = False
        mapper.bundle_adjustment.refine_principal_point = False
        mapper.bundle_adjustment.refine_extra_params = False
    return options


def drop_unconfirmed_frames(candidates: list[Candidate]) -> None:
    """Take out of the global mapper's model every frame that no incremental mapper registered.

    The incremental mapper registers a frame only when RANSAC finds at least 30 of its points in the model
    (COLMAP's ``abs_pose_min_num_inliers``); the global mapper places every frame the view graph reaches,
    weak ones too. On the study's videos those were the last frames, featureless close-ups of a sinus wall
    with a few wrong pair geometries: 30-100 degrees off while the rest of the model was right, which took
    its mean rotation error from 1.6 to 9.6 degrees (synth01 complete R). The incremental runs thus confirm
    frames, the global one gives them their poses. Nothing changes without both kinds of candidate.
    """
    confirmed = set()
    for c in candidates:
        if c.mapper == "incremental" and c.largest is not None:
            confirmed.update(c.largest.image(i).name for i in c.largest.reg_image_ids())
    if not confirmed:
        return
    for c in candidates:
        rec = c.largest
        if c.mapper != "global" or rec is None:
            continue
        drop = sorted((rec.image(i) for i in rec.reg_image_ids() if rec.image(i).name not in confirmed),
                      key=lambda im: im.name)
        for im in drop:
            rec.deregister_frame(im.frame_id)
        c.dropped = [im.name for im in drop]
        if drop:
            log.info("SfM: global mapper's model: %d frame(s) no incremental mapper registered taken out (%s)",
                     len(drop), ", ".join(c.dropped[:10]) + (" ..." if len(drop) > 10 else ""))


def select_model(candidates: list[Candidate], pair_rotations: dict) -> Candidate | None:
    """Score every candidate and return the one the verified pairs agree with best (None: no model).

    Candidates whose frames average fewer than :data:`MIN_OBSERVATIONS_PER_FRAME` observed points, or that
    register fewer than :data:`MIN_REGISTERED_OF_BEST` of the best count, are not chosen. Among the rest the
    incremental model with the least residual is kept (ties: the earlier seed), unless a global model agrees
    better with the pairs both register by more than :data:`GLOBAL_MARGIN_DEG` (its ``gain_deg``); without an
    eligible incremental model the global one with the least residual is. With no pair rotations (nothing
    verified with a relative pose) the model registering most frames is kept.
    """
    per_pair = {}
    for c in candidates:
        rec = c.largest
        c.registered = rec.num_reg_images() if rec is not None else 0
        if c.registered:
            c.observations_per_frame = rec.compute_num_observations() / c.registered
        if c.supported and pair_rotations:
            per_pair[id(c)] = pair_residuals(rec, pair_rotations)
            c.residual_deg, c.pairs = _mean_residual(per_pair[id(c)])
    best_count = max((c.registered for c in candidates if c.supported), default=0)
    eligible = [c for c in candidates if c.supported and c.registered >= MIN_REGISTERED_OF_BEST * best_count]
    if not eligible:
        return None
    if not pair_rotations:
        return max(eligible, key=lambda c: c.registered)
    incremental = [c for c in eligible if c.mapper != "global"]
    chosen = min(incremental or eligible, key=lambda c: c.residual_deg)
    if incremental:
        best, base = chosen, per_pair[id(chosen)]
        for c in eligible:
            if c.mapper != "global":
                continue
            own = per_pair[id(c)]
            common = [k for k in own if k in base]
            c.gain_deg = float(np.mean([base[k] - own[k] for k in common])) if common else None
            if c.gain_deg is not None and c.gain_deg > max(GLOBAL_MARGIN_DEG, best.gain_deg or GLOBAL_MARGIN_DEG):
                best = c
        chosen = best
    log.info("SfM models: %s; kept %s seed %d",
             "; ".join(f"{c.mapper} seed {c.seed}: {c.registered} frames, {c.residual_deg:.2f} deg off the pairs"
                       + (f" ({c.gain_deg:+.2f} against the best incremental)" if c.gain_deg is not None else "")
                       for c in candidates), chosen.mapper, chosen.seed)
    return chosen


def _worker_main(argv: list[str]) -> int:
    """``python -m vict.recon.mapping JOB``: one mapper run of :func:`map_candidates`' job file."""
    import pickle
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it ends the workers
    (path,) = argv
    _incremental_job(pickle.loads(Path(path).read_bytes()))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_worker_main(sys.argv[1:]))
