"""The viCT update rule (DESIGN §6 "Update"): set tissue that the endoscope saw through to air.

In the pCT's native grid, with the geometry of DESIGN §5
(``x(i) = o + D · diag(s) · i``, arrays indexed [z, y, x]):

1. ``M_pCT = [I_pCT > tau]`` (tissue; tau = -300 HU).
2. Rays ``r_m(t) = o + t d_m``, ``d_m = (v_m - o) / l_m``, ``t ∈ [0, l_m]``, ``l_m = |v_m - o|``, from a
   ray start ``o`` to mesh vertices ``v_m`` (LPS mm), sampled every ``step = step_fraction · min(s)`` mm
   (both ends included), mapped to voxels with ``i = round(diag(s)^-1 D^-1 (x - o_CT))``; the hit voxels
   form the carve mask.

   - ``mode="paper"``: one start per side, the camera origin ``o_c``, and a ray to every vertex.
   - ``mode="occlusion"``: every camera centre ``c_j`` is a start, with a ray ``c_j -> v_m`` only where
     ``v_m`` is visible from ``c_j``: the first mesh hit along the ray lies within ``visibility_tol_mm``
     of ``l_m``. Tissue behind a surface, seen from elsewhere, is then not carved.

3. ``M_rec = fill_holes(closing(dilation(carve, B_d), B_c))`` with ellipsoidal structuring elements of
   radius ``dilation_mm`` / ``closing_mm`` expressed per axis in voxels (anisotropic spacing), face
   connectivity for the hole filling. With several sides, ``M_rec`` is the union of the sides' masks.
4. ``M_viCT = M_pCT ∧ ¬M_rec``; ``I_viCT = I_pCT`` where ``M_viCT`` else ``I_air`` (-1000 HU): only
   tissue voxels inside ``M_rec`` change; air voxels keep their HU, the dtype is kept.

Everything runs inside each side's region of interest: the bounding box of the ray samples plus a margin
of ``r_dilation + r_closing + 1`` voxels per axis. That margin makes the result identical to the same rule
on the whole volume: the closing's dilation stays inside the box, so its erosion sees the same
neighbourhood, and the background outside the box is connected to the volume border, so hole filling
agrees.

:func:`update_volume` works on arrays; :func:`update_ct_files` reads the pCT, meshes and cameras and
writes the derived DICOM series and the masks.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import ndimage

from vict.errors import VictError

__all__ = ["UpdateResult", "update_volume", "update_ct_files", "structuring_element"]

log = logging.getLogger(__name__)

Mode = Literal["paper", "occlusion"]

_SAMPLES_PER_CHUNK = 1 << 18  # ray samples held at once: 2 MB per temporary, cache-sized


@dataclass
class UpdateResult:
    """The viCT and what the rule did.

    Attributes
    ----------
    hu
        The viCT, same shape and dtype as the input, indexed [z, y, x].
    m_rec
        ``M_rec`` on the full grid (bool).
    removed
        Tissue voxels set to air, ``M_pCT ∧ M_rec`` (bool, full grid).
    roi_bbox
        ``(z0, z1, y0, y1, x0, x1)``, half-open, enclosing every side's region of interest;
        voxels outside it are untouched. All zeros when no ray sample falls in the volume.
    stats
        ``n_rays``, ``n_samples``, ``removed_voxels``, ``removed_ml``, ``timings`` (s), ``side_bboxes``
        and, in occlusion mode, ``n_cameras_used`` and ``n_visible_pairs``.
    side_masks
        Per input mesh (side): ``(box, mask)``, that side's ``M_rec`` inside its box (a tuple of
        slices of the full grid); :meth:`side_m_rec` expands one to the full grid.
    """

    hu: np.ndarray
    m_rec: np.ndarray
    removed: np.ndarray
    roi_bbox: tuple[int, int, int, int, int, int]
    stats: dict[str, Any] = field(default_factory=dict)
    side_masks: list[tuple[tuple[slice, ...], np.ndarray]] = field(default_factory=list)

    def side_m_rec(self, k: int) -> np.ndarray:
        """``M_rec`` of side ``k`` alone on the full grid (each side is evaluated in its own ROI)."""
        box, mask = self.side_masks[k]
        full = np.zeros(self.m_rec.shape, bool)
        full[box] = mask
        return full


def structuring_element(radius_mm: float, spacing_zyx: Sequence[float]) -> np.ndarray:
    """Ellipsoidal structuring element of a physical radius on an anisotropic grid.

    Offsets ``k`` (voxels, [z, y, x]) with ``sum_a (k_a s_a / r)^2 <= 1``; the half-width along axis ``a``
    is ``floor(r / s_a)``, so an axis coarser than ``r`` gets no extent.

    Parameters
    ----------
    radius_mm
        Radius ``r`` in mm (0 gives the single centre voxel).
    spacing_zyx
        Voxel size per array axis, mm.
    """
    s = np.asarray(spacing_zyx, float)
    if radius_mm < 0:
        raise ValueError(f"radius must be >= 0 mm, got {radius_mm}")
    if radius_mm == 0:
        return np.ones((1, 1, 1), bool)
    half = np.floor(radius_mm / s + 1e-9).astype(int)
    axes = [np.arange(-h, h + 1) * sa / radius_mm for h, sa in zip(half, s)]
    zz, yy, xx = np.meshgrid(*axes, indexing="ij")
    return zz ** 2 + yy ** 2 + xx ** 2 <= 1.0 + 1e-9


def _index_from_lps(points_lps: np.ndarray, origin_xyz: np.ndarray, index_from_offset: np.ndarray) -> np.ndarray:
    """Continuous voxel index (x, y, z) of LPS points: ``diag(s)^-1 D^-1 (p - o)``."""
    return (np.asarray(points_lps, float) - origin_xyz) @ index_from_offset.T


def _samples_per_ray(lengths_mm: np.ndarray, step_mm: float) -> np.ndarray:
    """Samples on ``[0, l]`` every ``step`` or finer, both ends included (at least 2)."""
    return np.maximum(np.ceil(lengths_mm / step_mm).astype(np.int64) + 1, 2)


def _carve(starts_idx: np.ndarray, ends_idx: np.ndarray, n_samples: np.ndarray, box_lo_xyz: np.ndarray,
           box_shape_zyx: tuple[int, int, int], clip: bool) -> np.ndarray:
    """Voxels of ``box`` hit by the samples ``a + (k / (n-1)) (b - a)``, k = 0..n-1, of each ray.

    Rays are sorted by sample count and processed in chunks as a dense (rays x samples) block, padded
    samples repeating the ray's end, so no per-sample ray index is ever gathered. A sample's voxel is
    ``floor(index + 0.5)`` (round half up), shifted into the box.
    """
    nz, ny, nx = box_shape_zyx
    carve = np.zeros(box_shape_zyx, bool)
    flat = carve.reshape(-1)
    order = np.argsort(n_samples, kind="stable")
    n_sorted = n_samples[order]
    deltas = ends_idx - starts_idx
    bias = starts_idx + (0.5 - box_lo_xyz)
    dims = (nx, ny, nz)
    i, n_rays = 0, len(order)
    while i < n_rays:
        j = min(n_rays, i + max(1, _SAMPLES_PER_CHUNK // int(n_sorted[i])))
        while j > i + 1 and (j - i) * int(n_sorted[j - 1]) > 2 * _SAMPLES_PER_CHUNK:
            j = i + (j - i) // 2
        sel = order[i:j]
        m = n_sorted[i:j]
        u = np.arange(int(m[-1]), dtype=np.float64)[None, :] / (m - 1).astype(np.float64)[:, None]
        np.minimum(u, 1.0, out=u)
        lin, c = np.empty_like(u), np.empty_like(u)
        valid = None
        for k, axis in enumerate((2, 1, 0)):  # z, y, x: the C-order linear index of [z, y, x]
            dst = lin if k == 0 else c
            np.multiply(u, deltas[sel, axis, None], out=dst)
            dst += bias[sel, axis, None]
            np.floor(dst, out=dst)
            if clip:
                ok = (dst >= 0) & (dst < dims[axis])
                valid = ok if valid is None else valid & ok
            if k:
                lin *= dims[axis]
                lin += c
        idx = lin.astype(np.int64).ravel()
        flat[idx[valid.ravel()] if clip else idx] = True
        i = j
    return carve


def _visible_pairs(vertices_lps: np.ndarray, faces: np.ndarray, centres_lps: np.ndarray, *, tol_mm: float,
                   max_cameras: int, max_rays: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Camera-vertex pairs (j, m) with ``v_m`` visible from ``c_j``: first hit within ``tol`` of ``l``,
    and ``v_m``'s surface facing ``c_j``.

    The facing test matters on open meshes: a fused reconstruction holds only the surfaces the
    scope saw, so a thin plate seen from one side has no back face to stop a ray from a camera
    behind it; without the test those rays carved the turbinates and septa they crossed. Normals
    are oriented so that most ray-visible pairs face their camera (fusion winds them into air).

    At most ``max_cameras`` cameras, evenly spread over the list (the trajectory order). When
    cameras x vertices exceeds ``max_rays``, camera ``j`` tests only every ``stride``-th vertex starting at
    ``j mod stride``, so the cameras together still cover every vertex.
    """
    import open3d as o3d

    k_all = len(centres_lps)
    pick = np.unique(np.round(np.linspace(0, k_all - 1, min(k_all, max_cameras))).astype(int))
    centres = centres_lps[pick]
    n_v = len(vertices_lps)
    stride = max(1, int(np.ceil(len(centres) * n_v / max_rays)))
    cams, verts = [], []
    for j in range(len(centres)):
        m = np.arange(j % stride, n_v, stride)
        cams.append(np.full(len(m), j))
        verts.append(m)
    cam_idx, vert_idx = np.concatenate(cams), np.concatenate(verts)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices_lps, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    offsets = vertices_lps[vert_idx] - centres[cam_idx]
    lengths = np.linalg.norm(offsets, axis=1)
    keep = lengths > tol_mm  # a vertex at the camera centre gives no ray
    cam_idx, vert_idx, offsets, lengths = cam_idx[keep], vert_idx[keep], offsets[keep], lengths[keep]
    rays = np.concatenate([centres[cam_idx], offsets / lengths[:, None]], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    # No hit at all (a ray slipping through a shared edge in float32) cannot be an occlusion.
    visible = ~(t_hit < lengths - tol_mm)
    facing = np.einsum("ij,ij->i", _vertex_normals(vertices_lps, faces)[vert_idx], -offsets)
    if np.median(facing[visible]) < 0:
        facing = -facing  # the mesh is wound with normals into tissue
    visible &= facing > 0
    if len(centres) < k_all or stride > 1:
        log.info("occlusion mode: %d of %d cameras, each testing every %d-th of %d vertices", len(centres),
                 k_all, stride, n_v)
    info = {"n_cameras_used": int(len(centres)), "vertex_stride": stride,
            "n_visibility_rays": int(len(rays)), "n_visible_pairs": int(visible.sum())}
    return centres[cam_idx[visible]], vert_idx[visible], info


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N, 3) from the faces' winding (unnormalised is enough for signs)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, f[:, corner], face_n)
    return normals


def _check_points(name: str, points: Any, k: int) -> np.ndarray:
    arr = np.asarray(points, float)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise ValueError(f"update_volume: {name}[{k}] must be a non-empty (N, 3) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"update_volume: {name}[{k}] holds NaN or infinite coordinates")
    return arr


def update_volume(
    hu: np.ndarray,
    *,
    origin_xyz: Sequence[float],
    spacing_xyz: Sequence[float],
    direction: np.ndarray,
    meshes_vertices_lps: list[np.ndarray],
    origins_lps: list[np.ndarray] | None = None,
    mode: Mode = "paper",
    meshes_faces: list[np.ndarray] | None = None,
    camera_centres_lps: list[np.ndarray] | None = None,
    tau_hu: float = -300.0,
    air_hu: float = -1000.0,
    step_fraction: float = 0.5,
    dilation_mm: float = 0.5,
    closing_mm: float = 1.0,
    fill_holes: bool = True,
    surface_offset_mm: float | None = None,
    visibility_tol_mm: float = 0.5,
    occlusion_max_cameras: int = 16,
    occlusion_max_rays: int = 200_000,
) -> UpdateResult:
    """Apply the viCT rule to a CT volume (module docstring for the formulas).

    Parameters
    ----------
    hu
        pCT (or the previous viCT, in sequential mode) in HU, indexed [z, y, x]; not modified.
    origin_xyz, spacing_xyz, direction
        Geometry ``x(i) = o + D · diag(s) · i``: LPS origin (mm), voxel size (x, y, z) in mm, and the
        3x3 direction whose columns are the LPS directions of the x, y, z index axes.
    meshes_vertices_lps
        One (M, 3) vertex array (LPS mm) per side.
    origins_lps
        Paper mode: one camera origin ``o_c`` (3,) per side.
    mode
        ``"paper"`` (rays from ``o_c``) or ``"occlusion"`` (rays from every camera centre to the vertices
        it sees).
    meshes_faces
        Occlusion mode: one (F, 3) triangle index array per side.
    camera_centres_lps
        Occlusion mode: one (K, 3) array of camera centres (LPS mm) per side.
    tau_hu
        Tissue threshold: ``M_pCT = [I > tau]``.
    air_hu
        HU given to removed voxels; must be representable in ``hu``'s dtype.
    step_fraction
        Ray sampling step as a fraction of the smallest voxel size (< 1 samples finer than a voxel).
    dilation_mm, closing_mm
        Radii (mm) of the dilation and closing structuring elements; 0 skips the operation.
    fill_holes
        Fill cavities of ``M_rec`` that do not reach the region's border (face connectivity).
    surface_offset_mm
        Rays stop this far short of the surface, ``t in [0, max(l_m - offset, 0)]``. Sampling up to
        ``l_m`` carves the voxel the surface point lies in, which is half tissue on average: on a
        truth surface that eroded every visible wall by about half a voxel (13 mL on a synthetic
        nasal cavity whose resection was 1.5 mL). None = half the smallest voxel size; 0 = the
        paper's ``t in [0, l_m]``.
    visibility_tol_mm
        Occlusion mode: ``v_m`` is visible from ``c_j`` when the first hit is at ``t >= l_m - tol``.
    occlusion_max_cameras
        Occlusion mode: at most this many cameras per side, evenly spread over the given order.
    occlusion_max_rays
        Occlusion mode: cap on camera-vertex pairs tested per side; above it each camera tests an
        interleaved subset of the vertices (every ``stride``-th, offset by the camera's rank).

    Returns
    -------
    UpdateResult
        The viCT, ``M_rec``, the removed voxels, the region of interest and statistics.
    """
    t_start = time.perf_counter()
    hu = np.asarray(hu)
    if hu.ndim != 3:
        raise ValueError(f"update_volume: hu must be a 3D [z, y, x] array, got shape {hu.shape}")
    if mode not in ("paper", "occlusion"):
        raise ValueError(f"update_volume: mode must be 'paper' or 'occlusion', got {mode!r}")
    spacing = np.asarray(spacing_xyz, float)
    origin = np.asarray(origin_xyz, float)
    D = np.asarray(direction, float).reshape(3, 3)
    if spacing.shape != (3,) or np.any(spacing <= 0) or not np.all(np.isfinite(spacing)):
        raise ValueError(f"update_volume: spacing_xyz must be 3 positive numbers, got {spacing_xyz}")
    if abs(np.linalg.det(D)) < 1e-6:
        raise ValueError(f"update_volume: direction is singular: {D.tolist()}")
    if not 0 < step_fraction <= 1:
        raise ValueError(f"update_volume: step_fraction must be in (0, 1], got {step_fraction}")
    if dilation_mm < 0 or closing_mm < 0:
        raise ValueError("update_volume: dilation_mm and closing_mm must be >= 0")
    air = np.asarray(air_hu).astype(hu.dtype)
    if float(air) != float(air_hu):
        raise ValueError(f"update_volume: air_hu {air_hu} does not fit the volume's dtype {hu.dtype}")
    n_sides = len(meshes_vertices_lps)
    if n_sides == 0:
        raise ValueError("update_volume: meshes_vertices_lps is empty; give one vertex array per side")
    vertices = [_check_points("meshes_vertices_lps", v, k) for k, v in enumerate(meshes_vertices_lps)]
    if mode == "paper":
        if origins_lps is None or len(origins_lps) != n_sides:
            raise ValueError(f"update_volume: paper mode needs one origin per mesh ({n_sides}), got "
                             f"{None if origins_lps is None else len(origins_lps)}")
        starts = [_check_points("origins_lps", np.reshape(o, (1, 3)), k) for k, o in enumerate(origins_lps)]
    else:
        if meshes_faces is None or camera_centres_lps is None or len(meshes_faces) != n_sides \
                or len(camera_centres_lps) != n_sides:
            raise ValueError(f"update_volume: occlusion mode needs meshes_faces and camera_centres_lps, one "
                             f"per mesh ({n_sides})")
        starts = [_check_points("camera_centres_lps", c, k) for k, c in enumerate(camera_centres_lps)]

    index_from_offset = np.linalg.inv(D @ np.diag(spacing))
    step_mm = step_fraction * float(spacing.min())
    offset_mm = 0.5 * float(spacing.min()) if surface_offset_mm is None else float(surface_offset_mm)
    spacing_zyx = spacing[::-1]
    se_dil = structuring_element(dilation_mm, spacing_zyx)
    se_close = structuring_element(closing_mm, spacing_zyx)
    margin_xyz = (np.array(se_dil.shape[::-1]) // 2) + (np.array(se_close.shape[::-1]) // 2) + 1
    shape_xyz = np.array(hu.shape[::-1])

    out = hu.copy()
    m_rec = np.zeros(hu.shape, bool)
    side_masks: list[tuple[tuple[slice, ...], np.ndarray]] = []
    removed = np.zeros(hu.shape, bool)
    timings = {"visibility_s": 0.0, "rays_s": 0.0, "morphology_s": 0.0, "apply_s": 0.0}
    n_rays = n_samples = 0
    side_bboxes: list[tuple[int, ...]] = []
    extra: dict[str, Any] = {}
    for k in range(n_sides):
        t0 = time.perf_counter()
        if mode == "paper":
            ends_lps = vertices[k]
            starts_lps = np.broadcast_to(starts[k][0], ends_lps.shape)
        else:
            faces = np.asarray(meshes_faces[k]).reshape(-1, 3)
            starts_lps, vert_idx, info = _visible_pairs(
                vertices[k], faces, starts[k], tol_mm=visibility_tol_mm, max_cameras=occlusion_max_cameras,
                max_rays=occlusion_max_rays)
            ends_lps = vertices[k][vert_idx]
            for key, value in info.items():
                extra[key] = extra.get(key, 0) + value
        t1 = time.perf_counter()
        timings["visibility_s"] += t1 - t0
        if len(ends_lps) == 0:
            log.warning("side %d: no ray to carve (no visible vertex)", k)
            continue
        lengths = np.linalg.norm(ends_lps - starts_lps, axis=1)
        if offset_mm > 0:
            keep = np.maximum(lengths - offset_mm, 0.0) / np.maximum(lengths, 1e-12)
            ends_lps = starts_lps + (ends_lps - starts_lps) * keep[:, None]
            lengths = lengths * keep
        a_idx = _index_from_lps(starts_lps, origin, index_from_offset)
        b_idx = _index_from_lps(ends_lps, origin, index_from_offset)
        counts = _samples_per_ray(lengths, step_mm)
        # Rays are straight, so their samples' voxels lie within the rounded bounding box of the ends.
        lo = np.floor(np.minimum(a_idx.min(0), b_idx.min(0)) + 0.5).astype(np.int64)
        hi = np.floor(np.maximum(a_idx.max(0), b_idx.max(0)) + 0.5).astype(np.int64)
        clip = bool(np.any(lo < 0) or np.any(hi >= shape_xyz))
        box_lo = np.maximum(lo - margin_xyz, 0)
        box_hi = np.minimum(hi + margin_xyz, shape_xyz - 1)
        if np.any(np.maximum(lo, 0) > np.minimum(hi, shape_xyz - 1)):
            log.warning("side %d: every ray lies outside the volume; nothing to carve", k)
            continue
        box_shape = tuple(int(v) for v in (box_hi - box_lo + 1)[::-1])
        carve = _carve(a_idx, b_idx, counts, box_lo, box_shape, clip)
        n_rays += len(counts)
        n_samples += int(counts.sum())
        t2 = time.perf_counter()
        timings["rays_s"] += t2 - t1

        rec = carve
        if se_dil.size > 1:
            rec = ndimage.binary_dilation(rec, structure=se_dil)
        if se_close.size > 1:
            rec = ndimage.binary_closing(rec, structure=se_close)
        if fill_holes:
            rec = ndimage.binary_fill_holes(rec)
        t3 = time.perf_counter()
        timings["morphology_s"] += t3 - t2

        box = tuple(slice(int(box_lo[a]), int(box_hi[a]) + 1) for a in (2, 1, 0))
        m_rec[box] |= rec
        side_masks.append((box, rec))
        gone = rec & (hu[box] > tau_hu)
        removed[box] |= gone
        out[box][gone] = air
        side_bboxes.append((box[0].start, box[0].stop, box[1].start, box[1].stop, box[2].start, box[2].stop))
        timings["apply_s"] += time.perf_counter() - t3

    if side_bboxes:
        b = np.array(side_bboxes)
        roi_bbox = (int(b[:, 0].min()), int(b[:, 1].max()), int(b[:, 2].min()), int(b[:, 3].max()),
                    int(b[:, 4].min()), int(b[:, 5].max()))
    else:
        roi_bbox = (0, 0, 0, 0, 0, 0)
    z0, z1, y0, y1, x0, x1 = roi_bbox
    n_removed = int(np.count_nonzero(removed[z0:z1, y0:y1, x0:x1]))
    timings["total_s"] = time.perf_counter() - t_start
    stats = {"n_rays": n_rays, "n_samples": n_samples, "removed_voxels": n_removed,
             "removed_ml": n_removed * float(np.prod(spacing)) / 1000.0, "timings": timings,
             "side_bboxes": side_bboxes, "mode": mode, **extra}
    log.info("viCT update (%s): %d rays, %d samples, %d voxels (%.2f mL) set to air in %.2f s", mode, n_rays,
             n_samples, n_removed, stats["removed_ml"], timings["total_s"])
    return UpdateResult(hu=out, m_rec=m_rec, removed=removed, roi_bbox=roi_bbox, stats=stats, side_masks=side_masks)


def _cameras(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The ``origin`` point and the camera centres (every other point) of a cameras.fcsv."""
    from vict.io import read_fcsv

    markups = read_fcsv(path)
    if "origin" not in markups.labels:
        raise VictError(f"{path}: no point labelled 'origin' (the camera origin o_c of the paper's update); "
                        "add it, or use the cameras.fcsv written by `vict fuse` / `vict register`")
    keep = [k for k, label in enumerate(markups.labels) if label != "origin"]
    return markups.point("origin"), markups.points_lps[keep]


def _refuse_overwrite(pct: Path, target: Path, what: str) -> None:
    p, t = pct.resolve(), target.resolve()
    if t == p or p.is_relative_to(t) or (p.is_dir() and t.is_relative_to(p)):
        raise VictError(f"{target}: the {what} would overwrite or write into the pCT {pct}; "
                        "the pCT is never written: choose an output outside it")


def update_ct_files(
    pct: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    meshes: list[str | os.PathLike],
    cameras: list[str | os.PathLike],
    mode: Mode = "paper",
    mrec_path: str | os.PathLike | None = None,
    removed_path: str | os.PathLike | None = None,
    side_mrec_paths: list[str | os.PathLike] | None = None,
    description: str = "vict viCT",
    **rule_options: Any,
) -> dict[str, Any]:
    """Update a pCT on disk: read it, apply :func:`update_volume`, write a derived DICOM series and masks.

    Parameters
    ----------
    pct
        The pCT (or previous viCT): DICOM series folder, .nrrd or .nii.gz. Never written.
    out_dir
        Folder of the viCT DICOM series (replaced atomically): same geometry, patient and study as the
        pCT, new Series / SOP Instance UIDs, ImageType DERIVED, a reference to the pCT series.
    meshes
        Registered reconstruction STL (LPS mm), one per side.
    cameras
        The matching cameras.fcsv, one per side: camera centres plus a point labelled ``origin``.
    mode
        ``"paper"`` or ``"occlusion"`` (see :func:`update_volume`).
    mrec_path, removed_path
        ``M_rec`` and the removed voxels as .nrrd (uint8 0/1, the pCT's geometry); default
        ``<out_dir>_mrec.nrrd`` and ``<out_dir>_removed.nrrd`` beside the series folder.
    side_mrec_paths
        Optional: one path per mesh for that side's own ``M_rec`` (.nrrd), the ROI of its evaluation.
    description
        SeriesDescription of the viCT.
    **rule_options
        Passed to :func:`update_volume` (``tau_hu``, ``dilation_mm``, ...).

    Returns
    -------
    dict
        ``removed_voxels``, ``removed_ml``, ``n_rays``, ``n_samples``, ``roi_bbox``, the output paths and
        ``timings`` (``read_s`` of which ``read_ct_s``, ``compute_s``, ``write_s`` of which
        ``write_dicom_s`` and ``write_masks_s``, ``total_s``, and the compute breakdown).
    """
    from vict.io import read_ct, read_stl, write_ct_dicom, write_ct_nrrd

    t0 = time.perf_counter()
    pct, out = Path(pct), Path(out_dir)
    if len(meshes) == 0 or len(meshes) != len(cameras):
        raise VictError(f"update: give one cameras.fcsv per mesh (got {len(meshes)} meshes, {len(cameras)} "
                        "camera files)")
    mrec = Path(mrec_path) if mrec_path is not None else out.with_name(f"{out.name}_mrec.nrrd")
    gone = Path(removed_path) if removed_path is not None else out.with_name(f"{out.name}_removed.nrrd")
    if side_mrec_paths is not None and len(side_mrec_paths) != len(meshes):
        raise VictError(f"update: give one side M_rec path per mesh (got {len(side_mrec_paths)} for "
                        f"{len(meshes)} meshes)")
    for target, what in ((out, "viCT series"), (mrec, "M_rec mask"), (gone, "removed mask"),
                         *((Path(p), "side M_rec mask") for p in side_mrec_paths or [])):
        _refuse_overwrite(pct, target, what)

    ct = read_ct(pct)
    t_ct = time.perf_counter()
    vertices, faces, origins, centres = [], [], [], []
    for mesh_path, cam_path in zip(meshes, cameras):
        mesh = read_stl(mesh_path)
        vertices.append(np.asarray(mesh.vertices, float))
        faces.append(np.asarray(mesh.faces, np.int64))
        o, c = _cameras(Path(cam_path))
        origins.append(o)
        if mode == "occlusion" and len(c) == 0:
            raise VictError(f"{cam_path}: no camera centres besides 'origin'; occlusion mode needs them")
        centres.append(c)
    t1 = time.perf_counter()

    result = update_volume(ct.hu, origin_xyz=ct.origin, spacing_xyz=ct.spacing, direction=ct.direction,
                           meshes_vertices_lps=vertices, origins_lps=origins, mode=mode, meshes_faces=faces,
                           camera_centres_lps=centres, **rule_options)
    t2 = time.perf_counter()

    write_ct_dicom(ct.with_values(result.hu), out, source=ct, description=description)
    t_dicom = time.perf_counter()
    write_ct_nrrd(result.m_rec, mrec, like=ct)
    write_ct_nrrd(result.removed, gone, like=ct)
    for k, path in enumerate(side_mrec_paths or []):
        write_ct_nrrd(result.side_m_rec(k), path, like=ct)
    t3 = time.perf_counter()

    timings = {"read_s": t1 - t0, "read_ct_s": t_ct - t0, "compute_s": t2 - t1, "write_s": t3 - t2,
               "write_dicom_s": t_dicom - t2, "write_masks_s": t3 - t_dicom, "total_s": t3 - t0,
               **{f"compute_{k}": v for k, v in result.stats["timings"].items()}}
    report = {"pct": str(pct), "vict": str(out), "mrec": str(mrec), "removed": str(gone), "mode": mode,
              "removed_voxels": result.stats["removed_voxels"], "removed_ml": result.stats["removed_ml"],
              "n_rays": result.stats["n_rays"], "n_samples": result.stats["n_samples"],
              "roi_bbox": list(result.roi_bbox), "timings": timings}
    log.info("%s -> %s: %.2f mL removed; read %.2f s, compute %.2f s, write %.2f s", pct, out,
             report["removed_ml"], timings["read_s"], timings["compute_s"], timings["write_s"])
    return report
