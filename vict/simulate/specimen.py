"""`vict simulate`: a synthetic specimen written in exactly the layout of a real one (docs/design.md §4).

The phantom (:mod:`vict.simulate.phantom`) gives the anatomy, the CT of every
surgical stage and the resections; the renderer (:mod:`vict.simulate.endoscopy`)
films each post-operative interval and side. This module only writes files::

    OUT/pct/                         pCT, DICOM series (stage `pre`)
    OUT/ct_<interval>/               ground-truth interval CT, DICOM, with a small known rigid offset
    OUT/video_<interval>_<side>.mp4  endoscopic video
    OUT/intrinsics.json              pinhole intrinsics of the videos
    OUT/landmarks_ct.fcsv            anatomical landmarks on the pCT (Slicer 5, LPS)
    OUT/simulate.json                summary: seed, preset, sizes, removed volumes, timings
    OUT/truth/anatomy.json           structures, landmarks (with the stages they survive), volumes
    OUT/truth/rescan_<interval>.json T_scan_from_world of each interval CT
    OUT/truth/resection_<interval>_<side>.nrrd   cumulative removed-tissue mask in the pCT grid
    OUT/truth/air_<stage>.nrrd       noise-free air fraction of each stage (uint8, 0-255), pCT grid
    OUT/truth/protected.nrrd         what the surgery keeps (uint8 labels of phantom.PROTECTED), pCT grid
    OUT/truth/cameras_<interval>_<side>.json     every frame's pose, cameras.json format, units mm
    OUT/truth/depth_<interval>_<side>.npz        every frame's z-depth in mm (inf where nothing is hit)

The folder appears complete or not at all (it is written under a temporary name).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from vict.fsutil import atomic_dir

__all__ = ["simulate_specimen", "intrinsics_for", "read_protected"]

log = logging.getLogger(__name__)

INTERVALS = ("maxillary", "ethmoid", "complete")
SIDES = ("L", "R")


def intrinsics_for(width: int, height: int, fov_deg: float | None = None, look: str = "realistic") -> dict:
    """intrinsics.json of the rendered videos (the renderer's pinhole K; COLMAP pixel-centre convention).

    ``fov_deg`` and ``look`` as :func:`vict.simulate.endoscopy.scope_intrinsics` takes them.
    """
    from vict.simulate.endoscopy import scope_intrinsics

    K = scope_intrinsics(width, height, fov_deg, look)
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": int(width), "height": int(height), "dist": [0.0, 0.0, 0.0, 0.0], "model": "PINHOLE"}


def read_protected(truth: str | Path, like=None) -> np.ndarray:
    """The protected structures of a synthetic specimen: uint8 labels ``[z, y, x]`` on its pCT grid.

    Labels are 1 + the index in :data:`vict.simulate.phantom.PROTECTED` (lamina papyracea, skull
    base, orbit), 0 elsewhere. Reads ``truth/protected.nrrd``; a specimen simulated before that file
    existed gets the labels rebuilt from ``truth/anatomy.json`` (seed and grid), after checking that
    the rebuilt anatomy describes itself exactly as the stored one (else the simulator has changed
    since, and the specimen must be simulated again). ``like`` (a CT) checks the grid.
    """
    from vict.errors import VictError
    from vict.io import read_image
    from vict.simulate.phantom import make_phantom

    truth = Path(truth)
    path = truth / "protected.nrrd"
    if path.is_file():
        img = read_image(path)
        labels, spacing, origin = img.hu.astype(np.uint8), tuple(img.spacing), tuple(img.origin)
    else:
        try:
            anatomy = json.loads((truth / "anatomy.json").read_text())
            grid = anatomy["grid"]
            phantom = make_phantom(int(anatomy["seed"]), spacing_mm=float(grid["spacing_mm"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise VictError(f"{truth}: neither protected.nrrd nor a readable anatomy.json with seed and grid "
                            f"({exc}); simulate the specimen again (`vict simulate`)") from None
        if (list(phantom.shape_zyx) != list(grid["shape_zyx"])
                or not np.allclose(phantom.origin_lps, grid["origin_lps"], atol=1e-6)
                or phantom.anatomy()["structures"] != anatomy["structures"]):
            raise VictError(f"{truth}/anatomy.json: the simulator no longer rebuilds this specimen's anatomy "
                            "(grid or structures differ), so its protected structures are unknown; simulate it "
                            "again (`vict simulate`), which writes truth/protected.nrrd")
        log.info("%s: no protected.nrrd (simulated before it was written); rebuilt from anatomy.json", truth)
        labels = phantom.protected_labels()
        spacing, origin = (phantom.spacing_mm,) * 3, tuple(float(v) for v in phantom.origin_lps)
    if like is not None and (labels.shape != like.hu.shape or not np.allclose(spacing, like.spacing, atol=1e-4)
                             or not np.allclose(origin, like.origin, atol=1e-3)):
        raise VictError(f"{truth}: the protected structures' grid {labels.shape} (origin {origin}) is not the pCT's "
                        f"{like.hu.shape} (origin {tuple(like.origin)}); give this specimen's own truth folder")
    return labels


def _json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2))


def _frame_name(index: int) -> str:
    return f"frame_{index:05d}"


def _film(job: dict) -> tuple[str, dict]:
    """Render, encode and write the truth of one interval x side (runs in a worker process)."""
    from vict.simulate.endoscopy import render_video, write_mp4

    video = render_video(job["air"], job["origin"], job["spacing"], job["waypoints"], job["targets"], **job["render"])
    out, truth, key = Path(job["out"]), Path(job["truth"]), job["key"]
    write_mp4(video.frames, out / f"video_{key}.mp4", fps=job["fps"])
    names = [_frame_name(k) for k in range(len(video.frames))]
    _json(truth / f"cameras_{key}.json", {
        "width": int(video.frames.shape[2]), "height": int(video.frames.shape[1]), "K": video.K.tolist(),
        "units": "mm", "fps": job["fps"],
        "frames": [{"name": n, "index": k, "time_s": k / job["fps"], "cam_from_world": video.cam_from_world[k].tolist()}
                   for k, n in enumerate(names)],
    })
    np.savez_compressed(truth / f"depth_{key}.npz", depth_mm=video.depth.astype(np.float32), names=np.array(names))
    centres = np.array([-(T[:3, :3].T @ T[:3, 3]) for T in video.cam_from_world])
    return key, {"frames": int(len(video.frames)),
                 "path_length_mm": round(float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()), 2),
                 "mean_intensity": round(float(video.frames.mean()), 2)}


def simulate_specimen(out: str | Path, *, seed: int, preset: str = "default", specimen_id: str | None = None,
                      workers: int = 2, look: str | None = None) -> dict:
    """Make a synthetic specimen in ``out``; return the summary written to ``out/simulate.json``.

    The six videos render in ``workers`` processes while this one writes the CTs;
    each video has its own seed, so the output does not depend on ``workers``.
    ``look`` (``realistic`` or ``textured``) overrides the preset's look of the videos.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from vict.errors import VictError
    from vict.io import CT, Markups, write_ct_dicom, write_ct_nrrd, write_fcsv
    from vict.simulate.endoscopy import LOOKS
    from vict.simulate.phantom import make_phantom
    from vict.simulate.presets import get_preset

    out = Path(out)
    spec = get_preset(preset)
    look = spec.look if look is None else look
    if look not in LOOKS:
        raise VictError(f"unknown look {look!r}; choose one of {', '.join(LOOKS)}")
    specimen_id = specimen_id or out.name
    identity = {"PatientName": f"VICT^SYNTHETIC^{specimen_id}", "PatientID": f"VICT-{specimen_id}"}
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    phantom = make_phantom(seed, spacing_mm=spec.spacing_mm)
    spacing = (spec.spacing_mm,) * 3
    origin = tuple(float(v) for v in phantom.origin_lps)

    def ct_of(hu: np.ndarray) -> CT:
        return CT(hu=np.round(hu).astype(np.int16), spacing=spacing, origin=origin, direction=np.eye(3), meta={})

    intr = intrinsics_for(spec.video_width, spec.video_height, spec.fov_deg, look)
    with atomic_dir(out) as tmp:
        truth = tmp / "truth"
        truth.mkdir()
        jobs = []
        for i_int, interval in enumerate(INTERVALS):
            for i_side, side in enumerate(SIDES):
                jobs.append({
                    "key": f"{interval}_{side}", "out": str(tmp), "truth": str(truth), "fps": spec.fps,
                    "air": phantom.air_fraction(interval), "origin": phantom.origin_lps, "spacing": spec.spacing_mm,
                    "waypoints": phantom.scope_waypoints(interval, side),
                    "targets": phantom.view_targets(interval, side),
                    "render": {"width": spec.video_width, "height": spec.video_height, "n_frames": spec.n_frames,
                               "fov_deg": spec.fov_deg, "look": look, "clearance_mm": spec.scope_diameter_mm / 2,
                               "seed": seed * 100 + i_int * 10 + i_side, "texture_seed": seed},
                })
        timings["phantom_s"] = time.perf_counter() - t0
        t = time.perf_counter()
        # fork: spawn would re-run the caller's __main__ (a Snakemake script cannot be re-run).
        # This process has not loaded open3d or torch, whose runtimes are not fork-safe.
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        pool = ProcessPoolExecutor(max_workers=max(1, workers), mp_context=multiprocessing.get_context(method))
        with pool:
            futures = [pool.submit(_film, job) for job in jobs]

            grid = ct_of(phantom.ct_hu("pre"))  # the pCT; also the geometry of the truth volumes
            write_ct_dicom(grid, tmp / "pct", identity=identity, description=f"vict synthetic pCT (seed {seed})")
            for stage in ("pre", *INTERVALS):
                air = phantom.air_fraction(stage)
                write_ct_nrrd(np.round(air * 255).astype(np.uint8), truth / f"air_{stage}.nrrd", like=grid)
            write_ct_nrrd(phantom.protected_labels(), truth / "protected.nrrd", like=grid)
            for interval in INTERVALS:
                T_scan_from_world = phantom.rescan_offset(interval)
                hu = phantom.ct_hu(interval, T_scan_from_world=T_scan_from_world)
                write_ct_dicom(ct_of(hu), tmp / f"ct_{interval}", identity=identity,
                               description=f"vict synthetic interval CT after {interval} (seed {seed})")
                _json(truth / f"rescan_{interval}.json", {
                    "T_scan_from_world": T_scan_from_world.tolist(),
                    "meaning": "an anatomical point at p (pCT world, LPS mm) appears at T_scan_from_world @ p "
                               "in this interval CT's frame",
                })
                for side in SIDES:
                    write_ct_nrrd(phantom.resection_mask(interval, side).astype(np.uint8),
                                  truth / f"resection_{interval}_{side}.nrrd", like=grid)

            landmarks = phantom.landmarks()
            pre_landmarks = [lm for lm in landmarks if "pre" in lm["stages"]]
            write_fcsv(Markups(labels=[lm["label"] for lm in pre_landmarks],
                               points_lps=np.array([lm["xyz_lps"] for lm in pre_landmarks], dtype=float),
                               descriptions=[f"side {lm['side']}" for lm in pre_landmarks]),
                       tmp / "landmarks_ct.fcsv")
            _json(tmp / "intrinsics.json", intr)
            anatomy = phantom.anatomy()
            anatomy["landmarks"] = landmarks
            anatomy["removed_ml"] = phantom.removed_ml()
            _json(truth / "anatomy.json", anatomy)
            timings["ct_s"] = time.perf_counter() - t
            videos = dict(f.result() for f in futures)
        timings["videos_done_s"] = time.perf_counter() - t
        timings["total_s"] = time.perf_counter() - t0
        summary = {
            "specimen": specimen_id, "seed": seed, "preset": preset, "look": look, "spacing_mm": spec.spacing_mm,
            "ct_shape_zyx": list(phantom.shape_zyx), "removed_ml": anatomy["removed_ml"],
            "landmarks": len(pre_landmarks), "videos": videos, "timings": {k: round(v, 2) for k, v in timings.items()},
        }
        _json(tmp / "simulate.json", summary)
    log.info("simulated %s (seed %d, preset %s, look %s) in %.1f s", specimen_id, seed, preset, look,
             timings["total_s"])
    return summary
