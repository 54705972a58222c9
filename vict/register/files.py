"""Register a reconstruction's files to the pCT and write the registered ones (:func:`register_files`).

It reads the landmarks, the mesh, the camera points and the SfM poses, registers by the landmarks
(optionally refined on the pCT's surface) or automatically, checks the result against the pCT
(:mod:`vict.regcheck`) and writes the folder at once. :mod:`vict.register.transforms` holds the frames
and the direction of every matrix (docs/design.md §5).

Files that :func:`register_files` writes, and which way each maps:

``rec_to_ct.json``
    ``"matrix"`` maps reconstruction coordinates to pCT LPS mm (modelling
    direction, ``"direction": "rec -> ct"``), with ``"scale"`` ``s`` reported
    separately (mm per reconstruction unit).
``rec_to_ct.tfm``
    An ITK text transform (``AffineTransform_double_3_3``, scale folded into
    the matrix, centre 0) whose parameters map **ct -> rec**: the inverse of
    the JSON matrix (:func:`~vict.register.transforms.write_itk_transform`, whose
    module says how 3D Slicer and SimpleITK read it). Loaded in Slicer, with the raw
    ``recon.stl`` placed under it, it moves the reconstruction onto the pCT.
``registered.stl``, ``registered_cameras.fcsv``
    The mesh and the camera points (every camera centre and ``origin``) already
    mapped into the pCT frame (LPS mm).
``registered_cameras.json``
    The reconstruction's cameras.json (docs/design.md §5) with every pose mapped into
    the pCT frame, ``"units": "mm"`` (:func:`~vict.register.transforms.cameras_to_ct`
    gives the pose formula; written only when the cameras.json is found).
``register_report.json``
    What :func:`register_files` returns: the method, the landmarks' accuracy, the
    refinement's numbers and the checks against the pCT.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir
from vict.io import Markups, read_ct, read_fcsv, read_stl, write_fcsv, write_stl
from vict.register.automatic import register_automatic
from vict.register.landmarks import estimate_transform, pair_landmarks, registration_report
from vict.register.refine import RobustRefine, refine_anchored, refine_icp
from vict.register.surface import ct_surface
from vict.register.transforms import Mode, apply_transform, cameras_to_ct, transform_scale, write_itk_transform

__all__ = ["register_files"]

log = logging.getLogger(__name__)


def _read_cameras_json(path: Path) -> dict[str, Any]:
    try:
        cameras = json.loads(path.read_text(encoding="utf-8"))
        for frame in cameras["frames"]:
            if np.asarray(frame["cam_from_world"], dtype=float).shape != (4, 4):
                raise ValueError("a cam_from_world is not 4x4")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{path}: not a cameras.json with frames[name, cam_from_world 4x4] ({exc}); pass the "
                        "SfM stage's cameras.json") from exc
    return cameras


def _near_cameras(vertices: np.ndarray, cameras: Markups, factor: float | None) -> np.ndarray:
    """Mask of the vertices within ``factor`` x the median vertex-to-nearest-camera distance."""
    if factor is None:
        return np.ones(len(vertices), bool)
    from scipy.spatial import cKDTree

    centres = np.array([cameras.point(lab) for lab in cameras.labels if lab.strip() != "origin"])
    if len(centres) == 0:
        return np.ones(len(vertices), bool)
    d, _ = cKDTree(centres).query(vertices)
    keep = d <= factor * float(np.median(d))
    return keep if keep.sum() >= 100 else np.ones(len(vertices), bool)


def _load_ct(pct: Any, series_uid: str | None = None) -> Any:
    return read_ct(pct, series_uid=series_uid) if isinstance(pct, (str, os.PathLike)) else pct


def _read_inputs(fixed_fcsv, moving_fcsv, mesh_stl, cameras_fcsv, cameras_json, automatic: bool):
    """The landmark pairs, mesh, camera points and SfM poses of a registration, checked."""
    from vict.io.markups_json import read_markups

    fixed = read_markups(fixed_fcsv) if fixed_fcsv is not None else None
    moving = read_markups(moving_fcsv) if moving_fcsv is not None else None
    if not automatic and (fixed is None or moving is None):
        raise VictError("landmark registration needs both landmarks_ct.fcsv and landmarks_rec_*.fcsv; "
                        "place the landmarks (`vict landmarks-template`, then 3D Slicer) or use automatic "
                        "registration (--automatic; `register: automatic: true` in the study)")
    pairs = None
    if fixed is not None and moving is not None:
        pairs = pair_landmarks(fixed, moving, fixed_name=Path(fixed_fcsv).name,
                               moving_name=Path(moving_fcsv).name)
    cameras = read_fcsv(cameras_fcsv)
    if "origin" not in [lab.strip() for lab in cameras.labels]:
        log.warning("%s: no point labelled 'origin'; the update's paper mode needs it", cameras_fcsv)
    poses_path = Path(cameras_json) if cameras_json is not None else Path(cameras_fcsv).with_name("cameras.json")
    poses = None
    if poses_path.is_file():
        poses = _read_cameras_json(poses_path)
    elif cameras_json is not None:
        raise VictError(f"{poses_path}: cameras.json not found; pass the SfM stage's cameras.json")
    else:
        log.info("no %s: registered_cameras.json (camera poses for the occlusion-aware update) not written",
                 poses_path)
    return fixed, pairs, read_stl(mesh_stl), cameras, poses, poses_path


def _estimate(mesh, cameras, pairs, surface, *, automatic: bool, refine: str, mode: Mode, voxel_mm: float,
              icp_max_distance_mm, icp_near_factor, robust: RobustRefine) -> tuple[np.ndarray, dict[str, Any]]:
    """``rec_to_ct`` by the landmarks (refined), or automatically; with the report's method entries."""
    report: dict[str, Any] = {}
    if automatic:
        rec_to_ct, fitness = register_automatic(mesh, surface, voxel_mm=voxel_mm, mode=mode)
        report["method"] = "automatic"
        report["automatic"] = {"fitness": fitness, "voxel_mm": voxel_mm}
        report["warnings"] = ["automatic (landmark-free) registration: no landmarks on the reconstruction; "
                              "check the registered mesh on the pCT in 3D Slicer"]
        log.warning("automatic (landmark-free) registration, ICP fitness %.3f: check the result in Slicer "
                    "or place landmarks", fitness)
        return rec_to_ct, report
    labels, fixed_pts, moving_pts = pairs
    rec_to_ct, _ = estimate_transform(moving_pts, fixed_pts, mode=mode)
    report["method"] = "landmarks"
    report["landmarks"] = registration_report(labels, fixed_pts, moving_pts, rec_to_ct, mode=mode)
    if refine == "robust":
        vertices = np.asarray(mesh.vertices, dtype=float)
        used = _near_cameras(vertices, cameras, icp_near_factor)
        T_delta, info = refine_anchored(apply_transform(rec_to_ct, vertices[used]), surface,
                                        apply_transform(rec_to_ct, moving_pts), fixed_pts, mode=mode,
                                        settings=robust)
        rec_to_ct = T_delta @ rec_to_ct
        report["refine"] = {"method": "robust", **info, "near_factor": icp_near_factor,
                            "vertices_used": int(used.sum()), "delta": T_delta.tolist()}
        if info["accepted"]:
            report["method"] = "landmarks+robust"
        else:
            report.setdefault("warnings", []).append(
                f"robust refinement refused: it moved a clicked landmark by {info['landmark_moved_max_mm']:.2f} mm "
                f"(guard {info['guard_mm']:g} mm); the landmarks' registration is kept")
    elif refine == "icp":
        vertices = np.asarray(mesh.vertices, dtype=float)
        used = _near_cameras(vertices, cameras, icp_near_factor)
        T_delta, fitness, rmse = refine_icp(apply_transform(rec_to_ct, vertices[used]), surface,
                                            max_distance_mm=icp_max_distance_mm, mode=mode)
        rec_to_ct = T_delta @ rec_to_ct
        report["method"] = "landmarks+icp"
        report["icp"] = {"fitness": fitness, "inlier_rmse_mm": rmse,
                         "max_distance_mm": np.atleast_1d(icp_max_distance_mm).tolist(),
                         "near_factor": icp_near_factor, "vertices_used": int(used.sum()),
                         "delta": T_delta.tolist()}
    return rec_to_ct, report


def _check_against_pct(ct, registered_vertices: np.ndarray, camera_centres: np.ndarray, report: dict[str, Any],
                       *, automatic: bool) -> dict[str, Any]:
    """The camera and surface checks of :mod:`vict.regcheck`; raise :class:`VictError` on a registration no
    anatomy allows."""
    from vict.regcheck import CAMERA_WARN_IN_AIR, camera_check, surface_distance

    checks: dict[str, Any] = {}
    checks["cameras"] = camera_check(camera_centres, ct)
    checks["surface"] = surface_distance(registered_vertices, ct)
    cam = checks["cameras"]
    if not cam["passed"]:
        raise VictError(f"registration refused ({report['method']}): {cam['problem']}. "
                        + ("Landmark-free registration failed here: place landmarks on the reconstruction"
                           if automatic else "Check the landmark files (labels, LPS/RAS) against the pCT in "
                           "3D Slicer"))
    if automatic and checks["surface"]["median_mm"] > 3.0:
        raise VictError(f"automatic registration refused: the registered surface lies "
                        f"{checks['surface']['median_mm']:.1f} mm (median) from the pCT's air/tissue surface; "
                        "place landmarks on the reconstruction")
    if cam["in_air_fraction"] < CAMERA_WARN_IN_AIR:
        msg = (f"only {100 * cam['in_air_fraction']:.0f}% of the registered cameras lie in the pCT's air "
               f"(median {cam['air_distance_mm']['median']:.1f} mm from it): check the registration in 3D Slicer")
        log.warning(msg)
        report.setdefault("warnings", []).append(msg)
    return checks


def register_files(fixed_fcsv: str | os.PathLike | None, moving_fcsv: str | os.PathLike | None,
                   mesh_stl: str | os.PathLike, cameras_fcsv: str | os.PathLike, out_dir: str | os.PathLike, *,
                   mode: Mode = "similarity", icp: bool = False, pct: Any = None, automatic: bool = False,
                   refine: Literal["auto", "none", "robust", "icp"] = "auto",
                   icp_max_distance_mm: float | Sequence[float] = (2.0, 1.0), voxel_mm: float = 2.0,
                   margin_mm: float = 20.0, cameras_json: str | os.PathLike | None = None,
                   icp_near_factor: float | None = 1.5, pct_series_uid: str | None = None,
                   robust: RobustRefine | None = None) -> dict[str, Any]:
    """Register a reconstruction to the pCT and write the registered files into ``out_dir``.

    Writes (atomically, the whole folder at once) ``registered.stl``,
    ``registered_cameras.fcsv``, ``registered_cameras.json`` (when the cameras.json is found),
    ``rec_to_ct.json``, ``rec_to_ct.tfm`` and ``register_report.json``; the module docstring says
    which way each maps. Given the pCT, the registration is checked against it
    (:mod:`vict.regcheck`: landmarks inside the volume and near its air/tissue surface, cameras in
    its airway) and refused with a :class:`VictError` when no correct registration could look so.

    Parameters
    ----------
    fixed_fcsv, moving_fcsv
        Landmarks on the pCT and on the reconstruction. Required unless
        ``automatic``; in automatic mode the pCT landmarks, when given, crop
        the pCT surface, and when both are given their residuals under the
        automatic transform are reported as an independent check.
    mesh_stl, cameras_fcsv
        The reconstruction (rec units) and its camera points (``origin`` included).
    out_dir
        Output folder (replaced when it exists).
    mode
        ``"similarity"`` or ``"rigid"``.
    icp
        Same as ``refine="icp"`` (kept for callers of the earlier signature).
    refine
        After the landmarks: ``"robust"`` (:func:`refine_anchored`: anchored by the landmarks, robust
        kernel, a guard on the landmarks' movement), ``"icp"`` (:func:`refine_icp`, plain coarse-to-fine
        ICP; it drifted on the default study's maxillary cases), ``"none"``, or ``"auto"`` (the default,
        as the study's ``register: refine``): robust when ``pct`` is given, else none. On the default
        study's reconstructions the robust refinement lowered the true TRE from 1.59 to 1.46 mm (better
        in 7 of 9 cases) where ICP raised it to 2.13 mm (``python bench/bench_registration.py``). Both
        refinements need ``pct``.
    pct
        The pCT (a path for :func:`vict.io.read_ct`, or a ``CT``); needed for ``icp`` and ``automatic``,
        and for the checks.
    automatic
        Landmark-free registration (:func:`register_automatic`), needs ``pct``.
    icp_max_distance_mm, voxel_mm, margin_mm
        ICP correspondence distance(s) (see :func:`refine_icp`), automatic mode's feature scale,
        and the margin of the pCT box meshed around the landmarks.
    icp_near_factor
        ICP uses only the mesh vertices within this factor of the median vertex-to-nearest-camera
        distance of a camera centre: surfaces seen from close by are the reconstruction's most
        accurate (on synth01 the far field's depth was several mm short), and far-field errors
        pulled the fit. None uses every vertex.
    cameras_json
        The reconstruction's cameras.json (rec units, the SfM stage's), mapped into
        ``registered_cameras.json`` for the update's occlusion mode. None: ``cameras.json`` beside
        ``cameras_fcsv``, and no ``registered_cameras.json`` when there is none.
    pct_series_uid
        The series to read when the pCT's DICOM folder holds several.
    robust
        Settings of the robust refinement (:class:`RobustRefine`; its defaults when None).

    Returns
    -------
    dict
        The report written to ``register_report.json``.
    """
    import trimesh

    if icp:
        refine = "icp"
    if refine == "auto":
        refine = "robust" if pct is not None else "none"
    if refine not in ("none", "robust", "icp"):
        raise ValueError(f"refine must be auto, none, robust or icp, not {refine!r}")
    if automatic:
        refine = "none"  # automatic mode ends in its own ICP
    if (refine != "none" or automatic) and pct is None:
        raise VictError("ICP refinement and automatic registration need the pCT; pass the pCT (--pct)")
    fixed, pairs, mesh, cameras, poses, poses_path = _read_inputs(fixed_fcsv, moving_fcsv, mesh_stl, cameras_fcsv,
                                                                 cameras_json, automatic)
    inputs = {"fixed": fixed_fcsv, "moving": moving_fcsv, "mesh": mesh_stl, "cameras": cameras_fcsv,
              "cameras_json": poses_path if poses is not None else None,
              "pct": pct if isinstance(pct, (str, os.PathLike)) else None}
    ct = _load_ct(pct, pct_series_uid) if pct is not None else None
    landmark_check = None
    if ct is not None and fixed is not None:  # a RAS/LPS mix-up stops here, before any fitting
        from vict.regcheck import check_landmarks_in_ct

        landmark_check = check_landmarks_in_ct(list(fixed.labels), fixed.points_lps, ct, Path(fixed_fcsv).name)
    surface = None
    if refine != "none" or automatic:
        if fixed is None:
            log.info("no pCT landmarks: meshing the whole pCT surface (slow on a whole head)")
        surface = ct_surface(ct.hu, ct.origin, ct.spacing, ct.direction,
                             around_lps=fixed.points_lps if fixed is not None else None, margin_mm=margin_mm)
    rec_to_ct, method = _estimate(mesh, cameras, pairs, surface, automatic=automatic, refine=refine, mode=mode,
                                  voxel_mm=voxel_mm, icp_max_distance_mm=icp_max_distance_mm,
                                  icp_near_factor=icp_near_factor, robust=robust or RobustRefine())
    report: dict[str, Any] = {"mode": mode, "inputs": {k: None if v is None else str(v) for k, v in inputs.items()},
                              **method}
    scale = transform_scale(rec_to_ct)
    fre = None
    if pairs is not None:
        labels, fixed_pts, moving_pts = pairs
        residuals = np.linalg.norm(apply_transform(rec_to_ct, moving_pts) - fixed_pts, axis=1)
        fre = float(np.sqrt(np.mean(residuals ** 2)))
        report["final_residuals_mm"] = {lab: float(r) for lab, r in zip(labels, residuals)}
    report.update({"scale": scale, "fre_mm": fre, "rec_to_ct": rec_to_ct.tolist()})
    registered = trimesh.Trimesh(vertices=apply_transform(rec_to_ct, mesh.vertices), faces=mesh.faces,
                                 process=False)
    cams = Markups(labels=list(cameras.labels), points_lps=apply_transform(rec_to_ct, cameras.points_lps),
                   descriptions=list(cameras.descriptions))
    if ct is not None:
        centres = cams.points_lps[[lab.strip() != "origin" for lab in cams.labels]]
        report["checks"] = {"ct_landmarks_surface_mm": landmark_check,
                            **_check_against_pct(ct, np.asarray(registered.vertices), centres, report,
                                                 automatic=automatic)}
    else:
        log.info("no pCT given: the registration is not checked against it (give --pct)")
    if poses is not None:
        poses = _with_depth_maps(poses, mesh_stl, out_dir)
    _write_registration(out_dir, registered, cams, poses, rec_to_ct, report, mode=mode, fre=fre, scale=scale)
    log.info("registered %s to the pCT (%s): scale %.4g mm/unit, FRE %s mm", mesh_stl, report["method"], scale,
             "n/a" if fre is None else f"{fre:.3f}")
    return report


def _with_depth_maps(poses: dict[str, Any], mesh_stl: str | os.PathLike, out_dir: str | os.PathLike) -> dict[str, Any]:
    """The cameras with ``depth_maps``: where the depth maps fused into ``mesh_stl`` lie (the ``depth`` of the
    fuse_report.json beside it), relative to ``out_dir``, so that ``vict update`` carves the free space they
    saw (and the path survives moving the results tree whole). The report's ``depth_from_report`` is found from
    its own folder; a report written before it, by its ``depth`` as `vict fuse` was given it (from the current
    folder). Unchanged when the report or the maps are absent."""
    report = Path(mesh_stl).with_name("fuse_report.json")
    try:
        rep = json.loads(report.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        rep = {}
    rel, given = rep.get("depth_from_report"), rep.get("depth")
    depth = report.parent / rel if rel else Path(given) if given else None
    if depth is None or not depth.is_file():
        (log.warning if given else log.info)(
            "%s: %s; `vict update` will cast its rays on the mesh (or give it --depth)", report,
            f"the depth maps it names ({given}) are not there" if given else "no depth maps recorded beside the mesh")
        return poses
    return {**poses, "depth_maps": os.path.relpath(depth.resolve(), Path(out_dir).resolve())}


def _write_registration(out_dir, registered, cams: Markups, poses, rec_to_ct: np.ndarray, report: dict[str, Any],
                        *, mode: Mode, fre: float | None, scale: float) -> None:
    transform_json = {"matrix": rec_to_ct.tolist(), "scale": scale, "mode": mode, "direction": "rec -> ct",
                      "units": "rec units -> mm (LPS)", "method": report["method"], "fre_mm": fre,
                      "tfm": "rec_to_ct.tfm holds the inverse (ct -> rec), ITK resampling convention"}
    with atomic_dir(out_dir) as tmp:
        write_stl(registered, tmp / "registered.stl")
        write_fcsv(cams, tmp / "registered_cameras.fcsv")
        if poses is not None:
            (tmp / "registered_cameras.json").write_text(
                json.dumps(cameras_to_ct(poses, rec_to_ct), indent=1) + "\n", encoding="utf-8")
        write_itk_transform(rec_to_ct, tmp / "rec_to_ct.tfm")
        (tmp / "rec_to_ct.json").write_text(json.dumps(transform_json, indent=2) + "\n", encoding="utf-8")
        (tmp / "register_report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n",
                                                  encoding="utf-8")
