"""The viCT update rule (docs/design.md §6 "Update"): set tissue that the endoscope saw through to air.

In the pCT's native grid, with the geometry of docs/design.md §5
(``x(i) = o + D · diag(s) · i``, arrays indexed [z, y, x]):

1. ``M_pCT = [I_pCT > tau]`` (tissue; tau = :data:`~vict.ct_constants.TAU_HU`, -300 HU, by default).
2. Rays ``r_m(t) = o + t d_m``, ``d_m = (v_m - o) / l_m``, ``t ∈ [0, l_m]``, ``l_m = |v_m - o|``, from a
   ray start ``o`` to mesh vertices ``v_m`` (LPS mm), sampled every ``step = step_fraction · min(s)`` mm
   (both ends included), mapped to voxels with ``i = round(diag(s)^-1 D^-1 (x - o_CT))``; the hit voxels
   form the carve mask.

   - ``mode="paper"``: one start per side, the camera origin ``o_c``, and a ray to every vertex.
   - ``mode="occlusion"``: the free space each camera observed (docs/design.md §6, "every camera centre and its
     depth map"). For each of up to ``occlusion_max_cameras`` cameras ``j`` (centre ``c_j``, pose
     ``cam_from_world``, intrinsics ``K``), a grid of pixel rays ``d = R_j^T K^-1 [u + 1/2, v + 1/2, 1]^T``
     (normalised) is cast against the mesh; a ray whose first hit is a front face gives the segment
     ``c_j -> c_j + t_hit d``, the depth the camera measured along that pixel. The segments are then
     sampled exactly like the paper's rays. Tissue outside every camera's field of view, or behind the
     first surface a camera saw, is never on a segment, even where the open reconstruction has no faces
     there (a fused mesh holds only what the scope saw). Rays with no hit, or whose first hit is a back
     face (the ray left the reconstructed cavity through a hole), carve nothing. Given the cameras' own
     depth maps (``depth_maps``; the study's way, :func:`depth_map_segments`), each pixel ray ends at the
     depth its map gives instead, and the mesh is not consulted: a fused mesh loses thin plates seen from
     both sides and pieces seen at grazing angles, and a ray through such a hole carves the wall behind it.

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

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vict.ct_constants import AIR_HU, TAU_HU
from vict.errors import VictError
from vict.settings import known_options

__all__ = ["UpdateConfig", "UpdateResult", "update_volume", "update_ct_files", "structuring_element", "depth_segments",
           "depth_map_segments", "read_depth_maps", "recorded_depth_maps",
           "camera_poses", "read_rays", "TAU_HU"]

log = logging.getLogger(__name__)

Mode = Literal["paper", "occlusion"]


@dataclass(frozen=True)
class UpdateConfig:
    """Settings of the update: the study's config key ``update``, the options of ``vict update``, and the
    defaults of :func:`update_volume` and :func:`update_ct_files`, so that each gives the study's result.
    """

    mode: Mode = "occlusion"
    """occlusion: each camera's pixel rays up to the surface it sees; paper: the paper's rays from one
    camera origin to every mesh vertex, which cross structures between them (on a truth surface of the
    tiny specimen: DSC 0.97 occlusion, 0.94-0.95 paper, 0.96 static pCT)."""
    chain: Literal["sequential", "from_pct"] = "sequential"
    """Workflow only: each interval updates the previous interval's viCT (sequential) or the pCT."""
    tau_hu: float = TAU_HU
    """Tissue threshold tau of ``M_pCT = [I > tau]``, HU."""
    air_hu: float = AIR_HU
    """HU of removed voxels; must fit the volume's dtype."""
    step_fraction: float = 0.5
    """Ray sampling step as a fraction of the smallest voxel spacing (finer than a voxel)."""
    dilation_mm: float = 0.0
    """Dilation radius of ``M_rec``, mm. No dilation by default: on synth01 complete (true registration) 0.5 mm
    gave DSC 0.955/0.958 (L/R) against 0.962/0.963 without; it only carves past the surface."""
    closing_mm: float = 1.0
    """Closing radius of ``M_rec``, mm."""
    fill_holes: bool = True
    """Fill cavities of ``M_rec`` that do not reach its region's border."""
    surface_offset_mm: float | None = None
    """Rays stop this far short of the surface; None: half the smallest voxel size (see update_volume)."""
    occlusion_max_cameras: int = 32
    """Occlusion mode: cameras used per side, evenly spread over the trajectory."""
    occlusion_pixels: tuple[int, int] = (64, 48)
    """Occlusion mode: ``(n_u, n_v)`` pixel rays cast from each camera."""
    occlusion_depth_filter: int = 3
    """Occlusion mode: ray depths become their minimum over this many neighbours per image axis."""
    min_views: int = 6
    """Occlusion mode: a voxel is carved only when the free space of at least this many cameras crosses it
    (several views agree); 1 carves what any camera saw through. Agreement is the better lever than the
    margin. With the free space from the NeRF's depth maps, on run 17's 24 registered reconstructions
    (``python bench/bench_update_variants.py``; removal precision / recall / DSC, false air deeper than 0.5 mm
    a side): 6 views and no margin 0.914 / 0.481 / 0.616 and 0.035 mL, in both halves of the specimens alike
    (0.914 / 0.914 precision); 8 views and 0.05, the default for rays on the mesh, 0.972 / 0.366 / 0.522;
    5 views 0.861 / 0.510 / 0.625; 4 views 0.765 / 0.536 / 0.616 and 0.105 mL. The rays on the fused mesh
    with 8 views and 0.05 gave 0.879 / 0.416 / 0.554 and 0.038 mL. A side whose video gave fewer cameras than
    this carves nothing (a warning says so). A camera counts where one of its ``occlusion_pixels`` rays samples
    the voxel, so the count depends on the ray grid as well as on the cameras: far voxels fall between a coarse
    grid's rays. At 128 x 96 rays the same 6 views gave precision 0.457 and recall 0.611 (run 17): change the
    two together."""
    margin_rel: float = 0.0
    """Rays stop ``surface_offset + margin_rel * l`` short of the surface they reach (``l`` their length): a
    margin that grows with the depth, whose error grows with it (0 = the fixed offset alone, the default: with
    the depth maps' free space a margin of 0.05 cut recall more than it raised precision, 6 views 0.944 /
    0.423 / 0.571); see ``min_views``."""
    free_space: Literal["depth", "mesh"] = "depth"
    """Occlusion mode, :func:`update_ct_files`: where each camera's free space ends. depth: at the depth its
    NeRF depth map gives (the maps given, else those ``vict register`` recorded; rays on the mesh, with a
    warning, for a side without); mesh: at the fused, registered mesh, whose holes let rays through thin walls
    (the update before 2026-12-25; on run 17 removal precision 0.879 against 0.914 with the maps)."""
    anonymize: bool = False
    """Write the viCT without the pCT's patient identity (DICOM basic confidentiality profile)."""

    def __post_init__(self) -> None:
        if self.mode not in ("paper", "occlusion"):
            raise VictError(f"update mode must be 'paper' or 'occlusion', got {self.mode!r}")
        if self.free_space not in ("depth", "mesh"):
            raise VictError(f"update free_space must be 'depth' or 'mesh', got {self.free_space!r}")
        if self.chain not in ("sequential", "from_pct"):
            raise VictError(f"update chain must be 'sequential' or 'from_pct', got {self.chain!r}")
        if not 0 < self.step_fraction <= 1:
            raise VictError(f"update step_fraction must be in (0, 1], got {self.step_fraction}")
        if self.dilation_mm < 0 or self.closing_mm < 0:
            raise VictError(f"update dilation_mm and closing_mm must be >= 0, got {self.dilation_mm}, "
                            f"{self.closing_mm}")
        if self.min_views < 1 or not 0 <= self.margin_rel < 1:
            raise VictError(f"update min_views must be >= 1 and margin_rel in [0, 1), got {self.min_views}, "
                            f"{self.margin_rel}")
        if len(self.occlusion_pixels) != 2 or min(self.occlusion_pixels) < 1 or self.occlusion_max_cameras < 1:
            raise VictError(f"update occlusion_pixels {self.occlusion_pixels} (two counts) and "
                            f"occlusion_max_cameras {self.occlusion_max_cameras} must be positive")

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None = None, **more: Any) -> UpdateConfig:
        """A config from a mapping (config.yaml's ``update`` block) and keywords; None keeps the default,
        an unknown key is refused."""
        values = known_options(cls, {**(options or {}), **more}, "update")
        if "occlusion_pixels" in values:
            values["occlusion_pixels"] = tuple(int(n) for n in values["occlusion_pixels"])
        return cls(**values)

    def volume_options(self) -> dict[str, Any]:
        """The keywords of :func:`update_volume` (every field but ``chain``, ``free_space`` and ``anonymize``)."""
        return {k: v for k, v in asdict(self).items() if k not in ("chain", "free_space", "anonymize")}


_DEFAULTS = UpdateConfig()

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
        and, in occlusion mode, ``n_cameras_used``, ``n_pixel_rays``, ``n_hits`` and ``n_back_face_hits``
        (summed over sides).
    side_masks
        Per input mesh (side): ``(box, mask)``, that side's ``M_rec`` inside its box (a tuple of
        slices of the full grid); :meth:`side_m_rec` expands one to the full grid.
    rays
        Per input mesh (side): ``(starts, ends)`` of the rays carved, float32 LPS mm, (R, 3) each; in
        paper mode ``starts`` is the one origin, (1, 3). What the update figure draws.
    """

    hu: np.ndarray
    m_rec: np.ndarray
    removed: np.ndarray
    roi_bbox: tuple[int, int, int, int, int, int]
    stats: dict[str, Any] = field(default_factory=dict)
    side_masks: list[tuple[tuple[slice, ...], np.ndarray]] = field(default_factory=list)
    rays: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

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


CameraPoses = tuple[np.ndarray, np.ndarray, int, int]
"""One side's cameras: ``cam_from_world`` (K, 4, 4) in the CT frame (mm), intrinsics 3x3, width, height."""


def _pick_cameras(n_all: int, n_max: int) -> np.ndarray:
    """At most ``n_max`` indices evenly spread over ``0..n_all-1`` (the trajectory order)."""
    return np.unique(np.round(np.linspace(0, n_all - 1, min(n_all, n_max))).astype(int))


def _pixel_grid(width: int, height: int, n_u: int, n_v: int) -> np.ndarray:
    """(n_v * n_u, 3) homogeneous pixel centres ``(u + 1/2, v + 1/2, 1)`` spread evenly over the image."""
    u = np.floor((np.arange(n_u) + 0.5) * width / n_u) + 0.5
    v = np.floor((np.arange(n_v) + 0.5) * height / n_v) + 0.5
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])


def _camera_rays(cameras: CameraPoses, max_cameras: int, pixels: tuple[int, int]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The cameras an occlusion-mode side casts from and their pixel rays: (pick, pixel centres (P, 3),
    rays with z = 1 in the camera (P, 3), camera centres of the picked (k, 3) = -R^T t)."""
    poses, K, width, height = cameras
    pick = _pick_cameras(len(poses), max_cameras)
    pix = _pixel_grid(int(width), int(height), *pixels)
    centres = np.einsum("kji,kj->ki", poses[pick, :3, :3], -poses[pick, :3, 3])
    return pick, pix, pix @ np.linalg.inv(K).T, centres


def _nearest_depth_minimum(z: np.ndarray, depth_filter: int) -> np.ndarray:
    """Each camera's ray depths (k, n_v, n_u; 0 = no depth) as their minimum over ``depth_filter`` x
    ``depth_filter`` neighbours: a ray beside a gap, a miss or a hole stops at its neighbours' depth."""
    from scipy import ndimage

    return ndimage.minimum_filter(z, size=(1, depth_filter, depth_filter), mode="nearest") if depth_filter > 1 else z


def depth_segments(vertices_lps: np.ndarray, faces: np.ndarray, cameras: CameraPoses, *, max_cameras: int,
                    pixels: tuple[int, int], depth_filter: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Observed free space: (starts, ends) of the pixel rays of the chosen cameras up to their first hit.

    Front and back faces are told apart by the majority of first hits: cameras inside the cavity see
    the walls from the air side, whichever way fusion wound the faces. A first hit on a back face means
    the ray left the reconstruction through a hole and reached a surface from the tissue side; like a ray
    with no hit it has no depth. Each camera's depth map (z along the optical axis, on the ray grid) is
    then replaced by its minimum over ``depth_filter`` x ``depth_filter`` neighbours: a ray slipping
    through a hole in the fused mesh (a dropped component, a thin plate lost in the TSDF) reaches a
    surface far behind its neighbours' and would carve the tissue in between; the minimum stops it at
    the neighbours' depth. At true occluding edges that gives up a little free space, which other
    cameras see. ``info["camera_of_ray"]`` is the index (among the cameras used) of each segment's camera.
    """
    o3d = _open3d()
    poses = cameras[0]
    n_u, n_v = pixels
    pick, _, rays_cam, centres = _camera_rays(cameras, max_cameras, pixels)
    norm = np.linalg.norm(rays_cam, axis=1)
    dirs = np.einsum("pj,kji->kpi", rays_cam / norm[:, None], poses[pick, :3, :3])  # R^T d, unit
    starts_lps = np.repeat(centres, len(rays_cam), axis=0)
    dirs_lps = dirs.reshape(-1, 3)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices_lps, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    hits = scene.cast_rays(o3d.core.Tensor(np.concatenate([starts_lps, dirs_lps], 1).astype(np.float32)))
    t_hit = hits["t_hit"].numpy().astype(float)
    hit = np.isfinite(t_hit)
    facing = np.einsum("ij,ij->i", hits["primitive_normals"].numpy().astype(float), dirs_lps)
    front = facing < 0
    if np.count_nonzero(front & hit) < np.count_nonzero(~front & hit):
        front = ~front  # the mesh is wound with normals into tissue
    # No depth counts as depth 0 in the filter: a ray beside a hole or a miss is dropped too.
    z = _nearest_depth_minimum(np.where(hit & front, t_hit, 0.0).reshape(len(pick), n_v, n_u) / norm.reshape(n_v, n_u),
                               depth_filter)
    t_free = (z * norm.reshape(n_v, n_u)).ravel()
    keep = t_free > 0
    ends_lps = starts_lps[keep] + dirs_lps[keep] * t_free[keep, None]
    camera_of_ray = np.repeat(np.arange(len(pick)), len(rays_cam))[keep]
    info = {"camera_of_ray": camera_of_ray,
            "n_cameras_used": int(len(pick)), "n_pixel_rays": int(len(t_hit)), "n_hits": int(hit.sum()),
            "n_back_face_hits": int(np.count_nonzero(hit & ~front)),
            "n_shortened_rays": int(np.count_nonzero(t_free[keep] < t_hit[keep] - 1e-6)),
            "n_free_rays": int(keep.sum())}
    if len(pick) < len(poses):
        log.info("occlusion mode: %d of %d cameras, %dx%d pixel rays each", len(pick), len(poses), n_u, n_v)
    return np.ascontiguousarray(starts_lps[keep]), ends_lps, info


def depth_map_segments(depth_mm: np.ndarray, cameras: CameraPoses, *, max_cameras: int, pixels: tuple[int, int],
                       depth_filter: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Observed free space from the cameras' own depth maps: (starts, ends) of the pixel rays of the
    chosen cameras up to the depth their map gives (as :func:`depth_segments`, without a mesh).

    ``depth_mm`` is (K, H, W) z-depth along each camera's optical axis in mm, one map per pose of
    ``cameras`` (any resolution: a ray reads the map's pixel under it); NaN, infinite or non-positive
    where the camera has no depth (outside the field stop, rays the NeRF is unsure of), and such a ray
    carves nothing. The same ``depth_filter`` minimum as for the mesh shortens rays beside a gap. A
    fused mesh loses what its TSDF averages away (thin plates seen from both sides, pieces at grazing
    angles) and a ray through such a hole carves the wall behind it; the maps keep what each camera saw:
    on synth01 maxillary (true depth, true poses, every camera that saw a voxel carving it) removal
    precision 0.98-0.99 from the maps against 0.54 (L) and 0.83 (R) from the surface fused from them.
    """
    poses, _, width, height = cameras
    depth_mm = np.asarray(depth_mm, float)
    if depth_mm.ndim != 3 or len(depth_mm) != len(poses):
        raise VictError(f"update: {depth_mm.shape} depth maps for {len(poses)} cameras; give one (H, W) map a camera")
    n_u, n_v = pixels
    pick, pix, rays_cam, centres = _camera_rays(cameras, max_cameras, pixels)
    h_d, w_d = depth_mm.shape[1:]
    col = np.clip((pix[:, 0] * w_d / int(width)).astype(int), 0, w_d - 1)
    row = np.clip((pix[:, 1] * h_d / int(height)).astype(int), 0, h_d - 1)
    z = depth_mm[pick][:, row, col]
    z = _nearest_depth_minimum(np.where(np.isfinite(z) & (z > 0), z, 0.0).reshape(len(pick), n_v, n_u), depth_filter)
    z = z.reshape(len(pick), -1)
    keep = z > 0
    rot = poses[pick, :3, :3]
    cam_idx, ray_idx = np.nonzero(keep)
    points_cam = rays_cam[ray_idx] * z[cam_idx, ray_idx, None]
    ends = np.einsum("pj,pji->pi", points_cam, rot[cam_idx]) + centres[cam_idx]  # R^T x_c + c
    starts = centres[cam_idx]
    info = {"camera_of_ray": cam_idx, "n_cameras_used": int(len(pick)),
            "n_pixel_rays": int(keep.size), "n_free_rays": int(keep.sum())}
    if len(pick) < len(poses):
        log.info("occlusion mode (depth maps): %d of %d cameras, %dx%d pixel rays each", len(pick), len(poses), n_u, n_v)
    return np.ascontiguousarray(starts), np.ascontiguousarray(ends), info


def _open3d() -> Any:
    """open3d, imported without its plotting front end when no one has imported it yet.

    ``import open3d`` imports ``open3d.visualization``, and with it dash and plotly: 40% of its
    import time (0.5 s of a `vict update` run) for ray casting that never draws. A placeholder
    stands in for that package during the import and is removed after, so a later
    ``import open3d.visualization`` imports the real one.
    """
    import sys
    import types

    if "open3d" in sys.modules:
        return sys.modules["open3d"]
    placeholder = types.ModuleType("open3d.visualization")
    sys.modules["open3d.visualization"] = placeholder
    try:
        import open3d
    finally:
        if sys.modules.get("open3d.visualization") is placeholder:
            del sys.modules["open3d.visualization"]
    if getattr(sys.modules.get("open3d"), "visualization", None) is placeholder:
        del open3d.visualization
    return open3d


def _check_cameras(cameras: Any, k: int) -> CameraPoses:
    try:
        poses, K, width, height = cameras
    except (TypeError, ValueError):
        raise ValueError(f"update_volume: camera_poses[{k}] must be (cam_from_world [K, 4, 4], K 3x3, width, "
                         "height)") from None
    poses = np.asarray(poses, float).reshape(-1, 4, 4)
    K = np.asarray(K, float)
    if len(poses) == 0 or K.shape != (3, 3) or int(width) < 1 or int(height) < 1:
        raise ValueError(f"update_volume: camera_poses[{k}] needs >= 1 pose, a 3x3 K and a positive image "
                         f"size, got {len(poses)} poses, K {K.shape}, {width}x{height}")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(K))):
        raise ValueError(f"update_volume: camera_poses[{k}] holds NaN or infinite values")
    return poses, K, int(width), int(height)


def _check_points(name: str, points: Any, k: int) -> np.ndarray:
    arr = np.asarray(points, float)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise ValueError(f"update_volume: {name}[{k}] must be a non-empty (N, 3) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"update_volume: {name}[{k}] holds NaN or infinite coordinates")
    return arr


def _check_grid(hu: np.ndarray, mode: str, spacing_xyz: Sequence[float], origin_xyz: Sequence[float],
                direction: np.ndarray, step_fraction: float, dilation_mm: float, closing_mm: float,
                air_hu: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The volume, its geometry and the rule's settings, checked: (spacing, origin, D, air in hu's dtype)."""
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
    return spacing, origin, D, air


def _check_sides(mode: str, meshes_vertices_lps: list[np.ndarray], origins_lps: list[np.ndarray] | None,
                 meshes_faces: list[np.ndarray] | None, camera_poses: list[CameraPoses] | None,
                 occlusion_pixels: tuple[int, int], occlusion_max_cameras: int,
                 ) -> tuple[list[np.ndarray], list[Any], tuple[int, int] | None]:
    """Each side's inputs, checked: (vertices, ray sources, pixel grid).

    A side's ray source is its origin ``o_c`` as a (1, 3) array in paper mode, its cameras in occlusion
    mode; the pixel grid ``(n_u, n_v)`` is None in paper mode.
    """
    n_sides = len(meshes_vertices_lps)
    if n_sides == 0:
        raise ValueError("update_volume: meshes_vertices_lps is empty; give one vertex array per side")
    vertices = [_check_points("meshes_vertices_lps", v, k) for k, v in enumerate(meshes_vertices_lps)]
    if mode == "paper":
        if origins_lps is None or len(origins_lps) != n_sides:
            raise ValueError(f"update_volume: paper mode needs one origin per mesh ({n_sides}), got "
                             f"{None if origins_lps is None else len(origins_lps)}")
        starts = [_check_points("origins_lps", np.reshape(o, (1, 3)), k) for k, o in enumerate(origins_lps)]
        return vertices, starts, None
    if meshes_faces is None or camera_poses is None or len(meshes_faces) != n_sides \
            or len(camera_poses) != n_sides:
        raise ValueError(f"update_volume: occlusion mode needs meshes_faces and camera_poses, one "
                         f"per mesh ({n_sides})")
    cameras = [_check_cameras(c, k) for k, c in enumerate(camera_poses)]
    n_u, n_v = (int(n) for n in occlusion_pixels)
    if n_u < 1 or n_v < 1 or occlusion_max_cameras < 1:
        raise ValueError(f"update_volume: occlusion_pixels {occlusion_pixels} and occlusion_max_cameras "
                         f"{occlusion_max_cameras} must be positive")
    return vertices, cameras, (n_u, n_v)


@dataclass(frozen=True)
class _RayGrid:
    """How rays map to the volume: LPS to index, sampling step, surface offset, ROI margin, grid size."""

    origin_xyz: np.ndarray
    index_from_offset: np.ndarray
    step_mm: float
    offset_mm: float
    margin_xyz: np.ndarray
    shape_xyz: np.ndarray
    margin_rel: float = 0.0
    min_views: int = 1


def _side_rays(mode: str, vertices_lps: np.ndarray, faces: Any, source: Any, *, max_cameras: int,
               pixels: tuple[int, int] | None, depth_filter: int, depth_mm: np.ndarray | None = None,
               ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """One side's rays as (starts, ends, info): ``o_c`` to every vertex (paper), or the cameras' pixel rays
    up to the surface they saw (occlusion: in their depth maps when given, :func:`depth_map_segments`, else
    on the mesh, :func:`depth_segments`)."""
    if mode == "paper":
        return np.broadcast_to(source[0], vertices_lps.shape), vertices_lps, {}
    if depth_mm is not None:
        return depth_map_segments(depth_mm, source, max_cameras=max_cameras, pixels=pixels, depth_filter=depth_filter)
    return depth_segments(vertices_lps, np.asarray(faces).reshape(-1, 3), source, max_cameras=max_cameras,
                           pixels=pixels, depth_filter=depth_filter)


def _carve_side(k: int, starts_lps: np.ndarray, ends_lps: np.ndarray, grid: _RayGrid,
                camera_of_ray: np.ndarray | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """One side's carve mask in its region of interest: (carve, box_lo_xyz, box_hi_xyz, samples per ray).

    The rays stop ``offset_mm + margin_rel * l`` short of their ends. With ``grid.min_views > 1`` and each
    ray's camera given, a voxel is carved only where the rays of that many cameras cross it. None when
    every ray lies outside the volume.
    """
    lengths = np.linalg.norm(ends_lps - starts_lps, axis=1)
    if grid.offset_mm > 0 or grid.margin_rel > 0:
        short = grid.offset_mm + grid.margin_rel * lengths
        keep = np.maximum(lengths - short, 0.0) / np.maximum(lengths, 1e-12)
        ends_lps = starts_lps + (ends_lps - starts_lps) * keep[:, None]
        lengths = lengths * keep
    a_idx = _index_from_lps(starts_lps, grid.origin_xyz, grid.index_from_offset)
    b_idx = _index_from_lps(ends_lps, grid.origin_xyz, grid.index_from_offset)
    counts = _samples_per_ray(lengths, grid.step_mm)
    # Rays are straight, so their samples' voxels lie within the rounded bounding box of the ends.
    lo = np.floor(np.minimum(a_idx.min(0), b_idx.min(0)) + 0.5).astype(np.int64)
    hi = np.floor(np.maximum(a_idx.max(0), b_idx.max(0)) + 0.5).astype(np.int64)
    shape_xyz = grid.shape_xyz
    clip = bool(np.any(lo < 0) or np.any(hi >= shape_xyz))
    box_lo = np.maximum(lo - grid.margin_xyz, 0)
    box_hi = np.minimum(hi + grid.margin_xyz, shape_xyz - 1)
    if np.any(np.maximum(lo, 0) > np.minimum(hi, shape_xyz - 1)):
        log.warning("side %d: every ray lies outside the volume; nothing to carve", k)
        return None
    box_shape = tuple(int(v) for v in (box_hi - box_lo + 1)[::-1])
    if grid.min_views <= 1 or camera_of_ray is None:
        return _carve(a_idx, b_idx, counts, box_lo, box_shape, clip), box_lo, box_hi, counts
    views = np.zeros(box_shape, np.uint16)
    for cam in np.unique(camera_of_ray):
        sel = camera_of_ray == cam
        views += _carve(a_idx[sel], b_idx[sel], counts[sel], box_lo, box_shape, clip)
    return views >= grid.min_views, box_lo, box_hi, counts


def _morphology(carve: np.ndarray, se_dil: np.ndarray, se_close: np.ndarray, fill_holes: bool) -> np.ndarray:
    """``M_rec = fill_holes(closing(dilation(carve, B_d), B_c))``, each step skipped when off."""
    from scipy import ndimage

    rec = carve
    if se_dil.size > 1:
        rec = ndimage.binary_dilation(rec, structure=se_dil)
    if se_close.size > 1:
        rec = ndimage.binary_closing(rec, structure=se_close)
    if fill_holes:
        rec = ndimage.binary_fill_holes(rec)
    return rec


def _roi_bbox(side_bboxes: list[tuple[int, ...]]) -> tuple[int, int, int, int, int, int]:
    """The half-open box enclosing every side's box; all zeros when there is none."""
    if not side_bboxes:
        return (0, 0, 0, 0, 0, 0)
    b = np.array(side_bboxes)
    return (int(b[:, 0].min()), int(b[:, 1].max()), int(b[:, 2].min()), int(b[:, 3].max()),
            int(b[:, 4].min()), int(b[:, 5].max()))


def update_volume(
    hu: np.ndarray,
    *,
    origin_xyz: Sequence[float],
    spacing_xyz: Sequence[float],
    direction: np.ndarray,
    meshes_vertices_lps: list[np.ndarray],
    origins_lps: list[np.ndarray] | None = None,
    mode: Mode = _DEFAULTS.mode,
    meshes_faces: list[np.ndarray] | None = None,
    camera_poses: list[CameraPoses] | None = None,
    tau_hu: float = _DEFAULTS.tau_hu,
    air_hu: float = _DEFAULTS.air_hu,
    step_fraction: float = _DEFAULTS.step_fraction,
    dilation_mm: float = _DEFAULTS.dilation_mm,
    closing_mm: float = _DEFAULTS.closing_mm,
    fill_holes: bool = _DEFAULTS.fill_holes,
    surface_offset_mm: float | None = _DEFAULTS.surface_offset_mm,
    occlusion_max_cameras: int = _DEFAULTS.occlusion_max_cameras,
    occlusion_pixels: tuple[int, int] = _DEFAULTS.occlusion_pixels,
    occlusion_depth_filter: int = _DEFAULTS.occlusion_depth_filter,
    min_views: int = 1,
    margin_rel: float = 0.0,
    depth_maps: list[np.ndarray | None] | None = None,
) -> UpdateResult:
    """Apply the viCT rule to a CT volume (module docstring for the formulas).

    Defaults are :class:`UpdateConfig`'s, the study's (``update_volume(..., **config.volume_options())``),
    except the confidence of the carving: ``min_views`` 1 and ``margin_rel`` 0 here are the rule itself,
    every ray carving to its surface; the study, ``vict update`` and :func:`update_ct_files` pass
    UpdateConfig's (6 views, no margin).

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
        ``"paper"`` (rays from ``o_c`` to every vertex) or ``"occlusion"`` (each camera's pixel rays up to
        the surface they hit).
    meshes_faces
        Occlusion mode: one (F, 3) triangle index array per side.
    camera_poses
        Occlusion mode: per side ``(cam_from_world, K, width, height)``: (K, 4, 4) poses mapping LPS mm to
        the OpenCV camera frame in mm (``registered_cameras.json``), 3x3 intrinsics, image size in pixels.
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
    occlusion_max_cameras
        Occlusion mode: at most this many cameras per side, evenly spread over the given order.
    occlusion_pixels
        Occlusion mode: ``(n_u, n_v)`` pixel rays per camera, spread evenly over the image.
    occlusion_depth_filter
        Occlusion mode: each camera's ray depths become their minimum over this many neighbouring rays
        per image axis (odd; 1 = off), so rays through holes of the open mesh stop at their neighbours'
        depth.
    min_views
        Occlusion mode: carve a voxel only where the free space of at least this many cameras crosses
        it (1: any camera).
    margin_rel
        Rays stop a further ``margin_rel`` times their length short of the surface (depth errors grow
        with depth).
    depth_maps
        Occlusion mode: per side None or the (K, H, W) z-depth maps in mm of that side's ``camera_poses``
        (:func:`depth_map_segments`); a side with maps carves the free space they saw, one without
        casts its rays on its mesh.

    Returns
    -------
    UpdateResult
        The viCT, ``M_rec``, the removed voxels, the region of interest and statistics.
    """
    t_start = time.perf_counter()
    hu = np.asarray(hu)
    spacing, origin, D, air = _check_grid(hu, mode, spacing_xyz, origin_xyz, direction, step_fraction,
                                          dilation_mm, closing_mm, air_hu)
    vertices, sources, pixels = _check_sides(mode, meshes_vertices_lps, origins_lps, meshes_faces, camera_poses,
                                             occlusion_pixels, occlusion_max_cameras)
    if int(min_views) < 1 or not 0 <= float(margin_rel) < 1:
        raise ValueError(f"update_volume: min_views must be >= 1 and margin_rel in [0, 1), got {min_views}, "
                         f"{margin_rel}")
    spacing_zyx = spacing[::-1]
    se_dil = structuring_element(dilation_mm, spacing_zyx)
    se_close = structuring_element(closing_mm, spacing_zyx)
    grid = _RayGrid(
        origin_xyz=origin, index_from_offset=np.linalg.inv(D @ np.diag(spacing)),
        step_mm=step_fraction * float(spacing.min()),
        offset_mm=0.5 * float(spacing.min()) if surface_offset_mm is None else float(surface_offset_mm),
        margin_xyz=(np.array(se_dil.shape[::-1]) // 2) + (np.array(se_close.shape[::-1]) // 2) + 1,
        shape_xyz=np.array(hu.shape[::-1]), margin_rel=float(margin_rel), min_views=int(min_views))

    out = hu.copy()
    m_rec = np.zeros(hu.shape, bool)
    side_masks: list[tuple[tuple[slice, ...], np.ndarray]] = []
    removed = np.zeros(hu.shape, bool)
    timings = {"raycast_s": 0.0, "rays_s": 0.0, "morphology_s": 0.0, "apply_s": 0.0}
    n_rays = n_samples = 0
    side_bboxes: list[tuple[int, ...]] = []
    extra: dict[str, Any] = {}
    rays: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(len(vertices)):
        t0 = time.perf_counter()
        starts_lps, ends_lps, info = _side_rays(mode, vertices[k], meshes_faces[k] if mode == "occlusion" else None,
                                                sources[k], max_cameras=occlusion_max_cameras, pixels=pixels,
                                                depth_filter=int(occlusion_depth_filter),
                                                depth_mm=None if depth_maps is None else depth_maps[k])
        camera_of_ray = info.pop("camera_of_ray", None)
        if mode == "occlusion" and int(min_views) > info.get("n_cameras_used", 0):
            log.warning("side %d: %d cameras but min_views %d: no voxel can be carved; lower update min_views "
                        "(--min-views) for a video this short", k, info.get("n_cameras_used", 0), int(min_views))
        for key, value in info.items():
            extra[key] = extra.get(key, 0) + value
        rays.append((np.asarray(starts_lps[:1] if mode == "paper" else starts_lps, np.float32).reshape(-1, 3),
                     np.asarray(ends_lps, np.float32).reshape(-1, 3)))
        t1 = time.perf_counter()
        timings["raycast_s"] += t1 - t0
        if len(ends_lps) == 0:
            log.warning("side %d: no ray to carve (no pixel ray hit the mesh's front faces)", k)
            continue
        carved = _carve_side(k, starts_lps, ends_lps, grid, camera_of_ray)
        if carved is None:
            continue
        carve, box_lo, box_hi, counts = carved
        n_rays += len(counts)
        n_samples += int(counts.sum())
        t2 = time.perf_counter()
        timings["rays_s"] += t2 - t1

        rec = _morphology(carve, se_dil, se_close, fill_holes)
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

    roi_bbox = _roi_bbox(side_bboxes)
    z0, z1, y0, y1, x0, x1 = roi_bbox
    n_removed = int(np.count_nonzero(removed[z0:z1, y0:y1, x0:x1]))
    timings["total_s"] = time.perf_counter() - t_start
    stats = {"n_rays": n_rays, "n_samples": n_samples, "removed_voxels": n_removed,
             "removed_ml": n_removed * float(np.prod(spacing)) / 1000.0, "timings": timings,
             "side_bboxes": side_bboxes, "mode": mode, **extra}
    log.info("viCT update (%s): %d rays, %d samples, %d voxels (%.2f mL) set to air in %.2f s", mode, n_rays,
             n_samples, n_removed, stats["removed_ml"], timings["total_s"])
    return UpdateResult(hu=out, m_rec=m_rec, removed=removed, roi_bbox=roi_bbox, stats=stats, side_masks=side_masks,
                        rays=rays)


def _origin(path: Path) -> np.ndarray:
    """The point labelled ``origin`` of a cameras.fcsv (the paper's camera origin ``o_c``)."""
    from vict.io import read_fcsv

    markups = read_fcsv(path)
    if "origin" not in markups.labels:
        raise VictError(f"{path}: no point labelled 'origin' (the camera origin o_c of the paper's update); "
                        "add it, or use the cameras.fcsv written by `vict fuse` / `vict register`")
    return markups.point("origin")


def camera_poses(path: Path) -> CameraPoses:
    """``(cam_from_world [K, 4, 4], K, width, height)`` of a cameras.json in the CT frame (mm).

    A cameras.fcsv stands for the ``registered_cameras.json`` that ``vict register`` writes beside it.
    """
    if path.suffix.lower() == ".fcsv":
        path = path.with_name("registered_cameras.json")
    if not path.is_file():
        raise VictError(f"{path}: not found; occlusion mode needs the camera poses in the pCT frame that "
                        "`vict register` writes (give it the SfM cameras.json), or use --mode paper")
    try:
        cams = json.loads(path.read_text(encoding="utf-8"))
        poses = np.array([f["cam_from_world"] for f in cams["frames"]], float).reshape(-1, 4, 4)
        K, width, height, units = np.asarray(cams["K"], float).reshape(3, 3), cams["width"], cams["height"], \
            cams.get("units")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{path}: not a cameras.json with width, height, K and frames[cam_from_world 4x4] "
                        f"({exc}); use the registered_cameras.json written by `vict register`") from exc
    if units != "mm" or len(poses) == 0:
        raise VictError(f"{path}: units {units!r} and {len(poses)} frames; occlusion mode needs poses in the "
                        "pCT frame in mm (\"units\": \"mm\"), i.e. registered_cameras.json from `vict register`")
    return poses, K, int(width), int(height)


def read_depth_maps(depth_npz: str | os.PathLike, cameras_json: str | os.PathLike) -> np.ndarray:
    """A NeRF stage's depth maps (``depth.npz``: ``names``, ``depth``) as (K, H, W) mm, one per frame of the
    registered ``cameras_json`` (a .fcsv stands for the registered_cameras.json beside it), by frame name.

    The maps are in the reconstruction's units; the cameras' ``depth_scale`` (mm per unit, written by
    ``vict register``; else the ``scale`` of the rec_to_ct.json beside them) converts them. Frames without a
    map get an empty one (no ray).
    """
    path, cam_path = Path(depth_npz), Path(cameras_json)
    if cam_path.suffix.lower() == ".fcsv":
        cam_path = cam_path.with_name("registered_cameras.json")
    try:
        cams = json.loads(cam_path.read_text(encoding="utf-8"))
        with np.load(path) as z:
            names, depth = [Path(str(n)).stem for n in z["names"]], np.asarray(z["depth"], np.float32)
    except (OSError, ValueError, KeyError) as exc:
        raise VictError(f"{path}, {cam_path}: need a depth.npz of `vict nerf` (names, depth) and the "
                        f"registered_cameras.json of `vict register` ({exc})") from exc
    scale = cams.get("depth_scale")
    beside = cam_path.with_name("rec_to_ct.json")
    if scale is None and beside.is_file():  # a registration written before registered cameras carried it
        scale = json.loads(beside.read_text(encoding="utf-8")).get("scale")
    if scale is None:
        raise VictError(f"{cam_path}: no depth_scale (mm per reconstruction unit); rerun `vict register`, which "
                        "writes it, or leave out the depth maps")
    index = {n: k for k, n in enumerate(names)}
    frames = [Path(str(f["name"])).stem for f in cams["frames"]]
    missing = [n for n in frames if n not in index]
    if len(missing) == len(frames):
        raise VictError(f"{path}: none of the {len(frames)} registered cameras' frames has a depth map; give the "
                        "depth.npz of the same reconstruction")
    out = np.full((len(frames), *depth.shape[1:]), np.nan, np.float32)
    for k, n in enumerate(frames):
        if n in index:
            out[k] = depth[index[n]] * float(scale)
    if missing:
        log.info("%s: %d of %d cameras have no depth map and carve nothing", path, len(missing), len(frames))
    return out


def recorded_depth_maps(cameras: str | os.PathLike) -> Path | None:
    """The depth.npz that ``vict register`` recorded in the registered cameras (``depth_maps``, relative to
    their folder); None when it recorded none. A .fcsv stands for the registered_cameras.json beside it."""
    path = Path(cameras)
    if path.suffix.lower() == ".fcsv":
        path = path.with_name("registered_cameras.json")
    try:
        rel = json.loads(path.read_text(encoding="utf-8")).get("depth_maps")
    except (OSError, ValueError, AttributeError):
        return None
    if rel is None:
        return None
    depth = (path.parent / rel).resolve()
    if not depth.is_file():
        raise VictError(f"{path}: its depth maps {rel} ({depth}) are not there; keep the results tree whole, give "
                        "the depth.npz of `vict nerf` (--depth), or register again")
    return depth


def _side_depth_maps(depths: list | None, cameras: list, n_sides: int) -> list[np.ndarray | None] | None:
    """Each side's depth maps in mm (:func:`read_depth_maps`): those given, else those the registration recorded
    (:func:`recorded_depth_maps`); None for a side without, None when no side has any."""
    if depths is None:
        depths = [recorded_depth_maps(c) for c in cameras]
        if all(d is None for d in depths):
            log.warning("update: no depth maps given or recorded by the registration; the free space comes from rays "
                        "cast on the fused meshes, which cross walls where the fusion left holes (give each side's "
                        "depth.npz of `vict nerf`)")
            return None
    if len(depths) != n_sides:
        raise VictError(f"update: give one depth.npz per mesh (got {len(depths)} for {n_sides} meshes)")
    return [None if d is None else read_depth_maps(d, c) for d, c in zip(depths, cameras)]


def _refuse_overwrite(pct: Path, target: Path, what: str) -> None:
    p, t = pct.resolve(), target.resolve()
    if t == p or p.is_relative_to(t) or (p.is_dir() and t.is_relative_to(p)):
        raise VictError(f"{target}: the {what} would overwrite or write into the pCT {pct}; "
                        "the pCT is never written: choose an output outside it")


def _write_rays(path: str | os.PathLike, mode: str, rays: list[tuple[np.ndarray, np.ndarray]]) -> None:
    from vict.fsutil import atomic_file

    arrays = {"mode": np.array(mode), "sides": np.array(len(rays))}
    for k, (starts, ends) in enumerate(rays):
        arrays[f"starts_{k}"], arrays[f"ends_{k}"] = starts, ends
    with atomic_file(path) as tmp:
        np.savez(tmp, **arrays)


def read_rays(path: str | os.PathLike) -> tuple[str, list[tuple[np.ndarray, np.ndarray]]]:
    """The rays an update carved (``rays_path`` of :func:`update_ct_files`): mode and per side (starts, ends)."""
    try:
        with np.load(path) as z:
            return str(z["mode"]), [(z[f"starts_{k}"], z[f"ends_{k}"]) for k in range(int(z["sides"]))]
    except (OSError, KeyError, ValueError) as exc:
        raise VictError(f"{path}: not the rays file of an update ({exc}); rerun rule update") from exc


def update_ct_files(
    pct: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    meshes: list[str | os.PathLike],
    cameras: list[str | os.PathLike],
    config: UpdateConfig | None = None,
    mrec_path: str | os.PathLike | None = None,
    removed_path: str | os.PathLike | None = None,
    side_mrec_paths: list[str | os.PathLike] | None = None,
    description: str = "vict viCT",
    series_uid: str | None = None,
    rays_path: str | os.PathLike | None = None,
    depths: list[str | os.PathLike | None] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Update a pCT on disk: read it, apply :func:`update_volume`, write a derived DICOM series and masks.

    ``series_uid`` picks the pCT's series when its DICOM folder holds several.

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
        One per side. Paper mode: the cameras.fcsv holding a point labelled ``origin`` (a .json path
        stands for the .fcsv of the same name beside it). Occlusion mode: the registered_cameras.json
        (poses in the pCT frame, mm); a .fcsv path stands for the registered_cameras.json beside it.
    config
        The rule's settings (default :class:`UpdateConfig`, the study's): ``mode`` (``"paper"`` or
        ``"occlusion"``, see :func:`update_volume`), ``anonymize`` (write the viCT for sharing, without
        the pCT's patient identity: DICOM basic profile, see :func:`vict.io.write_ct_dicom`) and the
        options of :func:`update_volume`.
    mrec_path, removed_path
        ``M_rec`` and the removed voxels as .nrrd (uint8 0/1, the pCT's geometry); default
        ``<out_dir>_mrec.nrrd`` and ``<out_dir>_removed.nrrd`` beside the series folder.
    side_mrec_paths
        Optional: one path per mesh for that side's own ``M_rec`` (.nrrd), the ROI of its evaluation.
    depths
        Occlusion mode: one depth.npz of the NeRF stage per mesh (or None for a side): the update carves the
        free space each camera's depth map saw instead of casting rays on the mesh (:func:`depth_map_segments`;
        the study's way). None: the maps ``vict register`` recorded in the registered cameras
        (:func:`recorded_depth_maps`), and rays on the mesh where it recorded none. The maps are in the
        reconstruction's units; the registered cameras' ``depth_scale`` (mm per unit) makes them mm. The
        setting ``free_space="mesh"`` casts every side's rays on its mesh and leaves the maps unread.
    rays_path
        Optional .npz of the rays carved (``mode``, ``starts_<k>``, ``ends_<k>`` per side k, as
        :attr:`UpdateResult.rays`), which the update figure draws instead of casting them again.
    description
        SeriesDescription of the viCT.
    **options
        Fields of :class:`UpdateConfig` overriding ``config``'s (``mode="paper"``, ``dilation_mm``, ...).

    Returns
    -------
    dict
        ``removed_voxels``, ``removed_ml``, ``n_rays``, ``n_samples``, ``roi_bbox``, the output paths and
        ``timings`` (``read_s`` of which ``read_ct_s``, ``compute_s``, ``write_s`` of which
        ``write_dicom_s`` and ``write_masks_s``, ``total_s``, and the compute breakdown).
    """
    from vict.io import read_ct, write_ct_dicom, write_ct_nrrd
    from vict.io.mesh import read_stl_arrays

    t0 = time.perf_counter()
    cfg = UpdateConfig.from_options({**asdict(config or _DEFAULTS), **options})
    mode = cfg.mode
    pct, out = Path(pct), Path(out_dir)
    if len(meshes) == 0 or len(meshes) != len(cameras):
        raise VictError(f"update: give one cameras file per mesh (got {len(meshes)} meshes, {len(cameras)} "
                        "camera files)")
    mrec = Path(mrec_path) if mrec_path is not None else out.with_name(f"{out.name}_mrec.nrrd")
    gone = Path(removed_path) if removed_path is not None else out.with_name(f"{out.name}_removed.nrrd")
    if side_mrec_paths is not None and len(side_mrec_paths) != len(meshes):
        raise VictError(f"update: give one side M_rec path per mesh (got {len(side_mrec_paths)} for "
                        f"{len(meshes)} meshes)")
    for target, what in ((out, "viCT series"), (mrec, "M_rec mask"), (gone, "removed mask"),
                         *((Path(p), "side M_rec mask") for p in side_mrec_paths or [])):
        _refuse_overwrite(pct, target, what)

    ct = read_ct(pct, series_uid=series_uid)
    t_ct = time.perf_counter()
    vertices, faces, origins, poses = [], [], [], []
    for mesh_path, cam_path in zip(meshes, cameras):
        mesh_vertices, mesh_faces = read_stl_arrays(mesh_path)
        vertices.append(mesh_vertices)
        faces.append(mesh_faces)
        cam_path = Path(cam_path)
        if mode == "occlusion":
            poses.append(camera_poses(cam_path))
        else:
            origins.append(_origin(cam_path.with_suffix(".fcsv") if cam_path.suffix.lower() == ".json"
                                   else cam_path))
    if mode == "occlusion" and cfg.free_space == "mesh" and depths is not None and any(d is not None for d in depths):
        raise VictError("update: depth maps given with free_space 'mesh'; give one or the other")
    maps = _side_depth_maps(depths, cameras, len(meshes)) if mode == "occlusion" and cfg.free_space == "depth" \
        else None
    t1 = time.perf_counter()

    result = update_volume(ct.hu, origin_xyz=ct.origin, spacing_xyz=ct.spacing, direction=ct.direction,
                           meshes_vertices_lps=vertices, origins_lps=origins or None, mode=mode,
                           meshes_faces=faces, camera_poses=poses or None, depth_maps=maps,
                           **{k: v for k, v in cfg.volume_options().items() if k != "mode"})
    t2 = time.perf_counter()

    write_ct_dicom(ct.with_values(result.hu), out, source=ct, description=description, anonymize=cfg.anonymize)
    t_dicom = time.perf_counter()
    write_ct_nrrd(result.m_rec, mrec, like=ct)
    write_ct_nrrd(result.removed, gone, like=ct)
    for k, path in enumerate(side_mrec_paths or []):
        write_ct_nrrd(result.side_m_rec(k), path, like=ct)
    if rays_path is not None:
        _write_rays(rays_path, mode, result.rays)
    t3 = time.perf_counter()

    timings = {"read_s": t1 - t0, "read_ct_s": t_ct - t0, "compute_s": t2 - t1, "write_s": t3 - t2,
               "write_dicom_s": t_dicom - t2, "write_masks_s": t3 - t_dicom, "total_s": t3 - t0,
               **{f"compute_{k}": v for k, v in result.stats["timings"].items()}}
    report = {"pct": str(pct), "vict": str(out), "mrec": str(mrec), "removed": str(gone), "mode": mode,
              "free_space": None if mode != "occlusion" else
              ["depth maps" if maps is not None and maps[k] is not None else "mesh" for k in range(len(meshes))],
              "removed_voxels": result.stats["removed_voxels"], "removed_ml": result.stats["removed_ml"],
              "n_rays": result.stats["n_rays"], "n_samples": result.stats["n_samples"],
              "roi_bbox": list(result.roi_bbox), "config": asdict(cfg), "timings": timings}
    log.info("%s -> %s: %.2f mL removed; read %.2f s, compute %.2f s, write %.2f s", pct, out,
             report["removed_ml"], timings["read_s"], timings["compute_s"], timings["write_s"])
    return report
