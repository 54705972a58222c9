"""Camera poses from a verified COLMAP database: several mappers, the model the pairs agree with.

On endoscopic video COLMAP's incremental mapper is bistable. The first frames of a sinus video
look down the nasal corridor: smooth near walls without corners and distant structure without
parallax, where a small sideways translation and a small rotation move the image alike. Whether
the mapper resolves that right depends on its random seed and on where it starts: on the default
study's realistic videos the seed alone turned a model of 1.6 degrees mean rotation error into
one of 23-29 degrees (centres 1% vs 18% of the path), and no single setting (seed, initial
triangulation angle, bundle adjustment, frame gaps, corner count) was right on every video.

So :func:`map_candidates` runs the incremental mapper with several seeds on the same database
(and, optionally, COLMAP's global mapper, GLOMAP), and :func:`select_model` keeps the model whose
relative rotations agree best with the pairwise geometries that verification estimated (each
verified pair's relative pose from its essential matrix). That residual needs no truth. On the
study's 24 realistic videos, three seeds and this choice left 2 models over 5 degrees off where the
first seed alone left 12 (median rotation error 2.2 against 5.3 degrees), and were never worse than the
first seed (``python bench/bench_sfm_study.py``; docs/design.md §6). The global mapper is off by default:
rotation averaging minimises this very residual, so its model won the choice in cases where its
positions were wrong (27.99% of the path against 0.76% for the incremental model).

Every mapper runs on one thread with a fixed seed, so the choice is reproducible; the incremental runs
can go to parallel processes (``workers``) without changing it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vict.errors import VictError
from vict.geometry import rotation_angle_deg

__all__ = ["Candidate", "map_candidates", "select_model", "two_view_rotation_residual"]

log = logging.getLogger(__name__)

#: A candidate's frames must average at least this many observed 3D points: the support with which
#: COLMAP's incremental mapper registers a frame (``abs_pose_min_num_inliers``). The global mapper
#: is less strict: it made a 3-frame, 6-point model out of random noise images.
MIN_OBSERVATIONS_PER_FRAME = 30

#: A candidate must register at least this fraction of the frames that the best-registering one
#: registers: a model that drops the hard frames would otherwise win on agreement alone (a
#: correct model dropped 6 of 80 frames where the broken ones kept all 80).
MIN_REGISTERED_OF_BEST = 0.8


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
                "pairs": self.pairs, "observations_per_frame": round(self.observations_per_frame, 1)}


def two_view_rotation_residual(rec, pair_rotations: dict[tuple[str, str], np.ndarray]) -> tuple[float, int]:
    """Mean angle (degrees) between ``rec``'s relative rotations and the verified ones, and the pairs used.

    ``pair_rotations`` maps ``(name1, name2)`` to the rotation of camera 2 from camera 1 that two-view
    verification estimated. Pairs with a frame the model did not register are skipped; no pair gives inf.
    """
    poses = {rec.image(i).name: rec.image(i).cam_from_world().matrix() for i in rec.reg_image_ids()}
    pairs = [(a, b, R_pair) for (a, b), R_pair in pair_rotations.items() if a in poses and b in poses]
    if not pairs:
        return float("inf"), 0
    # R_model R_pair^T with R_model = R_b R_a^T, for every pair at once
    offsets = np.array([poses[b][:, :3] @ poses[a][:, :3].T @ R_pair.T for a, b, R_pair in pairs])
    return float(rotation_angle_deg(offsets).mean()), len(pairs)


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
        candidates.append(Candidate("global", seed, pycolmap.global_mapping(
            database, image_dir, out, options=_global_options(pycolmap, seed, fixed_camera=fixed_camera))))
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


def select_model(candidates: list[Candidate], pair_rotations: dict) -> Candidate | None:
    """Score every candidate and return the one the verified pairs agree with best (None: no model).

    Candidates whose frames average fewer than :data:`MIN_OBSERVATIONS_PER_FRAME` observed points, or that
    register fewer than :data:`MIN_REGISTERED_OF_BEST` of the best count, are not chosen; ties go to the
    earlier candidate; with no pair rotations (nothing verified with a relative pose) the model
    registering most frames is kept.
    """
    for c in candidates:
        rec = c.largest
        c.registered = rec.num_reg_images() if rec is not None else 0
        if c.registered:
            c.observations_per_frame = rec.compute_num_observations() / c.registered
        if c.supported and pair_rotations:
            c.residual_deg, c.pairs = two_view_rotation_residual(rec, pair_rotations)
    best_count = max((c.registered for c in candidates if c.supported), default=0)
    eligible = [c for c in candidates if c.supported and c.registered >= MIN_REGISTERED_OF_BEST * best_count]
    if not eligible:
        return None
    if not pair_rotations:
        return max(eligible, key=lambda c: c.registered)
    chosen = min(eligible, key=lambda c: c.residual_deg)
    log.info("SfM models: %s; kept %s seed %d",
             "; ".join(f"{c.mapper} seed {c.seed}: {c.registered} frames, {c.residual_deg:.2f} deg off the pairs"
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
