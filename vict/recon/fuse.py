"""Fuse stage: TSDF fusion of depth maps into ``recon.stl``, and the cameras as ``cameras.fcsv``.

Depth maps are integrated into a truncated signed distance field (Curless and Levoy,
"A volumetric method for building complex models from range images", SIGGRAPH 1996) held
in Open3D's sparse :class:`open3d.t.geometry.VoxelBlockGrid` (the legacy
``ScalableTSDFVolume`` of open3d 0.20 returns empty meshes), and the zero level set is
extracted by marching cubes. The mesh is cleaned (duplicate vertices merged, degenerate
and duplicate faces removed, only the largest connected component(s) kept) and its faces
are wound so that the normals face the cameras, i.e. point from tissue into air.

Conventions: cameras are OpenCV / COLMAP pinholes (x right, y down, z forward) with pixel
centres at u + 0.5; ``cam_from_world`` maps world to camera. Open3D's integration looks
up the depth pixel at ``int(u)`` of u = fx x / z + cx, i.e. pixel i covers [i, i + 1): the
same convention, so K is passed unchanged (shifting cx, cy by -0.5 tripled the error on
ray-cast truth depth). All outputs are in the cameras' units (``cameras.json`` ``units``:
arbitrary COLMAP units until registration, or mm); ``recon.stl`` and ``cameras.fcsv`` carry
the LPS/mm labels of their formats, which hold only once registration has mapped them.

``cameras.json`` is a copy of the cameras fused with (the NeRF stage's, which are the SfM's or,
with pose refinement, its corrected ones), so that the surface, its cameras and ``vict register``
(which reads the cameras.json beside cameras.fcsv) agree.

``cameras.fcsv`` holds every camera centre c = -R^T t (label = frame name) and a point
``origin``: the paper's single camera origin o_c, from which the update casts one ray to each
mesh vertex. It is the camera centre nearest the centroid of all centres: a camera centre
is known to be in air (the centroid of a curved scope path may lie in tissue, and rays from
there would carve tissue), and the most central one keeps the rays to every part of the
reconstruction short.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir
from vict.geometry import backproject, camera_centres
from vict.settings import known_options

__all__ = ["FuseConfig", "fuse_depth", "camera_origin", "canonical_mesh_order"]

log = logging.getLogger(__name__)

_BLOCK_RESOLUTION = 8  # voxels per block side; 8^3 voxels x 8 bytes = 4 kB a block


@dataclass(frozen=True)
class FuseConfig:
    """Settings of the fusion: the study's config key ``fuse``, the options of ``vict fuse`` and the
    defaults of :func:`fuse_depth`, so that each gives the study's result."""

    voxel_size: float | None = None
    """TSDF voxel in the cameras' units; None: the largest side of the depth's robust bounding box
    (1st-99th percentile of the back-projected points) divided by ``voxels_across``."""
    voxels_across: float = 150.0
    """See ``voxel_size``."""
    sdf_trunc_voxels: float = 4.0
    """Truncation distance of the TSDF, voxels."""
    depth_max: float | None = None
    """Depth beyond which pixels are ignored, in the cameras' units; None: no limit."""
    min_observations: int = 1
    """Marching cubes skips voxels seen by fewer depth maps than this."""
    min_component_fraction: float = 0.0
    """Connected components with fewer faces than this fraction of all faces are dropped; 0 keeps every one.
    A dropped piece is a hole the update's rays pass through: on synth01's true surfaces (true depth and
    poses, `bench/bench_error_budget.py`) dropping those under 5% (the former default) let the rays carve a
    turbinate whose surface was a piece of its own in the cameras' view (0.64 mL of false air deeper than
    0.5 mm in one case; removal precision 0.25, 0.48 when kept). A floater kept only stops rays early."""
    keep_components: int | None = None
    """Keep at most this many components, largest first; None: every one above
    ``min_component_fraction``. Keeping only the largest dropped a third of a truth surface's faces,
    and the update's rays then ran through the holes."""
    device: str = "CPU:0"
    """Open3D device, ``"CPU:0"`` or ``"CUDA:0"``."""

    def __post_init__(self) -> None:
        for name in ("voxel_size", "depth_max"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise VictError(f"fuse {name} must be positive (or null), got {value}")
        # Open3D's bindings take no int where they want a float (a YAML "2").
        object.__setattr__(self, "sdf_trunc_voxels", float(self.sdf_trunc_voxels))
        if not self.voxels_across > 0 or not self.sdf_trunc_voxels > 0:
            raise VictError(f"fuse voxels_across and sdf_trunc_voxels must be positive, got "
                            f"{self.voxels_across}, {self.sdf_trunc_voxels}")
        if self.min_observations < 1 or (self.keep_components is not None and self.keep_components < 1):
            raise VictError(f"fuse min_observations and keep_components must be >= 1, got "
                            f"{self.min_observations}, {self.keep_components}")
        if not 0 <= self.min_component_fraction <= 1:
            raise VictError(f"fuse min_component_fraction must be in [0, 1], got {self.min_component_fraction}")

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None = None, **more: Any) -> FuseConfig:
        """A config from a mapping (config.yaml's ``fuse`` block) and keywords; None keeps the default,
        an unknown key is refused."""
        return cls(**known_options(cls, {**(options or {}), **more}, "fuse"))


def camera_origin(centres: np.ndarray) -> int:
    """Index of the camera origin o_c: the centre nearest the centroid of all ``centres`` (N, 3)."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    return int(np.argmin(np.linalg.norm(c - c.mean(axis=0), axis=1)))


def _read_cameras(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray], int, int, str]:
    """(K 3x3, {name: cam_from_world 4x4}, width, height, units) from cameras.json."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise VictError(f"{path}: not a readable cameras.json ({exc}); rerun `vict sfm`") from exc
    missing = [k for k in ("width", "height", "K", "frames") if k not in data]
    if missing:
        raise VictError(f"{path}: cameras.json lacks {', '.join(missing)}; rerun `vict sfm`")
    K = np.asarray(data["K"], dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise VictError(f"{path}: K must be a 3x3 pinhole matrix with positive focal lengths")
    poses = {}
    for k, frame in enumerate(data["frames"]):
        try:
            T = np.asarray(frame["cam_from_world"], dtype=np.float64)
            name = str(frame["name"])
        except (KeyError, TypeError, ValueError) as exc:
            raise VictError(f"{path}: frame {k} needs a name and a 4x4 cam_from_world") from exc
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise VictError(f"{path}: frame {name!r}: cam_from_world must be a finite 4x4 matrix")
        if name in poses:
            raise VictError(f"{path}: frame name {name!r} appears twice; names must be unique")
        poses[name] = T
    if not poses:
        raise VictError(f"{path}: no frames; SfM registered no camera")
    return K, poses, int(data["width"]), int(data["height"]), str(data.get("units", "colmap"))


def _read_depth(path: Path) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """(names, depth float32 [N, H, W], valid bool [N, H, W] or None) from depth.npz."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("names", "depth") if k not in z.files]
            if missing:
                raise VictError(f"{path}: depth.npz lacks {', '.join(missing)}; rerun `vict nerf`")
            names = [str(n) for n in z["names"]]
            depth = np.asarray(z["depth"], dtype=np.float32)
            valid = np.asarray(z["valid"], dtype=bool) if "valid" in z.files else None
    except VictError:
        raise
    except (OSError, ValueError) as exc:
        raise VictError(f"{path}: not a readable depth.npz ({exc}); rerun `vict nerf`") from exc
    if depth.ndim != 3 or len(names) != len(depth):
        raise VictError(f"{path}: depth must be [N, H, W] with one name per map, got {depth.shape} for "
                        f"{len(names)} names")
    if valid is not None and valid.shape != depth.shape:
        raise VictError(f"{path}: valid has shape {valid.shape}, depth {depth.shape}; they must match")
    return names, depth, valid


def _auto_voxel_size(depth: np.ndarray, ok: np.ndarray, K: np.ndarray, poses: list[np.ndarray],
                     voxels_across: float) -> float:
    """Largest side of the robust (1st-99th percentile) box of the back-projected points / voxels_across."""
    h, w = depth.shape[1:]
    step = max(1, int(np.sqrt(h * w / 4000)))  # about 4000 points a map is plenty for percentiles
    pts = np.concatenate([backproject(d, K, T, step=step, mask=m) for d, m, T in zip(depth, ok, poses)])
    lo, hi = np.percentile(pts, [1, 99], axis=0)
    extent = float((hi - lo).max())
    if not extent > 0:
        extent = float(np.median(depth[ok]))
    return extent / voxels_across


def fuse_depth(depth_npz: str | os.PathLike, cameras_json: str | os.PathLike, out_dir: str | os.PathLike, *,
               config: FuseConfig | None = None, **options: Any) -> dict:
    """Fuse depth maps into a surface mesh; write ``recon.stl``, ``cameras.fcsv`` and ``fuse_report.json``.

    Parameters
    ----------
    depth_npz
        ``names`` (str [N]), ``depth`` (float32 [N, H, W] z-depth in the cameras' units; NaN,
        inf or <= 0 is invalid) and optionally ``valid`` (bool [N, H, W]). Maps whose size
        differs from the cameras' are fused with K scaled to their size (same aspect).
    cameras_json
        ``{"width", "height", "K", "units", "frames": [{"name", "cam_from_world"}]}``. Frames
        present in both files are fused.
    out_dir
        Output folder, written atomically.
    config
        The fusion's settings (default :class:`FuseConfig`, the study's: voxel size, truncation,
        components kept, device, ...). The largest component is always kept.
    **options
        Fields of :class:`FuseConfig` overriding ``config``'s (``voxel_size=...``, ...).

    Returns
    -------
    dict
        The content of ``fuse_report.json``: units, the settings (``config``), frames fused, voxel size, vertices,
        faces, components found and kept, the origin's frame and point, timings.

    Raises
    ------
    VictError
        Unreadable inputs, no frame in both files, no valid depth, an empty mesh.
    """
    t_start = time.perf_counter()
    cfg = FuseConfig.from_options({**asdict(config or FuseConfig()), **options})
    depth_path, cam_path = Path(depth_npz), Path(cameras_json)
    inp = _load_inputs(depth_path, cam_path, cfg.depth_max)
    d_max = float(cfg.depth_max) if cfg.depth_max is not None else float(inp.depth.max()) * 1.01
    voxel_size = cfg.voxel_size
    if voxel_size is None:
        voxel_size = _auto_voxel_size(inp.depth, inp.ok, inp.K, inp.fused_poses, cfg.voxels_across)
    if not voxel_size > 0:
        raise VictError(f"voxel_size must be positive, got {voxel_size}")

    block_count = _needed_block_count(inp, voxel_size, d_max, cfg)
    w, h = inp.size
    log.info("fusing %d depth maps %dx%d, voxel %.4g %s, %d blocks (%.0f MB)", len(inp.fused_poses), w, h,
             voxel_size, inp.units, block_count, block_count * _BLOCK_RESOLUTION**3 * 8 / 1e6)
    grid = _tsdf_grid(voxel_size, block_count, cfg.device)
    t0 = time.perf_counter()
    _integrate(grid, inp, d_max, cfg)
    t_integrate = time.perf_counter() - t0

    t0 = time.perf_counter()
    vertices, faces = _extract_mesh(grid, cfg.min_observations)
    t_extract = time.perf_counter() - t0
    if vertices is None or faces is None or len(faces) == 0:
        raise VictError(f"{depth_path}: fusion produced an empty mesh (voxel {voxel_size:.4g} {inp.units}); the "
                        "depth maps and poses may disagree: check the cameras, or lower min_observations")

    t0 = time.perf_counter()
    mesh, sizes, keep = _largest_components(vertices, faces, cfg.min_component_fraction, cfg.keep_components)
    toward = _wind_toward_cameras(mesh, inp.fused_poses)
    t_clean = time.perf_counter() - t0

    markups, origin = _camera_markups(inp.poses)
    report = {
        "depth": str(depth_path), "cameras": str(cam_path), "units": inp.units, "config": asdict(cfg),
        # From the report's own folder, which `vict register` reads whatever folder it runs in.
        "depth_from_report": os.path.relpath(Path(depth_path).resolve(), Path(out_dir).resolve()),
        "note": f"recon.stl and cameras.fcsv are in the cameras' frame and units ({inp.units}), not LPS mm, "
                "until registration maps them",
        "frames_fused": int(inp.ok.any(axis=(1, 2)).sum()), "depth_maps": inp.n_maps, "cameras_total": len(inp.poses),
        "depth_size": [w, h], "valid_depth_fraction": round(float(inp.ok.mean()), 4),
        "voxel_size": float(voxel_size), "sdf_trunc": float(voxel_size * cfg.sdf_trunc_voxels),
        "depth_max": d_max, "min_observations": int(cfg.min_observations), "block_count": int(block_count),
        "blocks_used": int(grid.hashmap().size()), "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)), "components_found": int(len(sizes)),
        "components_kept": int(len(keep)), "faces_in_dropped_components": int(sizes.sum() - sizes[keep].sum()),
        "normals_toward_cameras": round(float(toward.mean()), 4),
        "origin": origin,
    }
    _write_outputs(out_dir, mesh, markups, report, t_start,
                   {"integrate": t_integrate, "extract": t_extract, "clean": t_clean}, cam_path)
    log.info("fused %d maps: %d vertices, %d faces, %d of %d components kept", len(inp.fused_poses),
             len(mesh.vertices), len(mesh.faces), len(keep), len(sizes))
    return report


@dataclass(frozen=True)
class _FuseInputs:
    """The depth maps to fuse and their cameras, checked and matched by frame name."""

    K: np.ndarray
    """Intrinsics at the depth maps' size."""
    poses: dict[str, np.ndarray]
    """Every camera of cameras.json: name -> cam_from_world."""
    units: str
    n_maps: int
    """Depth maps in depth.npz, fused or not."""
    fused_poses: list[np.ndarray]
    depth: np.ndarray
    """The fused maps [N, H, W], float32, 0 where invalid (Open3D skips zero depth)."""
    ok: np.ndarray
    """Valid depth [N, H, W]."""
    size: tuple[int, int]
    """Depth map width, height."""


def _load_inputs(depth_path: Path, cam_path: Path, depth_max: float | None) -> _FuseInputs:
    """Read both files, keep the maps that have a camera, scale K to the maps' size, mask invalid depth."""
    for p in (depth_path, cam_path):
        if not p.is_file():
            raise VictError(f"{p}: no such file; run the previous stage first")
    K, poses, cam_w, cam_h, units = _read_cameras(cam_path)
    names, depth, valid = _read_depth(depth_path)
    if "origin" in poses:
        raise VictError(f"{cam_path}: a frame is named 'origin', which cameras.fcsv reserves for o_c; rename it")
    use = [k for k, n in enumerate(names) if n in poses]
    if not use:
        raise VictError(f"{depth_path}: none of its {len(names)} depth maps has a camera in {cam_path}; the two "
                        "files must come from the same reconstruction")
    h, w = depth.shape[1:]
    if (w, h) != (cam_w, cam_h):
        if abs(w / h - cam_w / cam_h) > 0.01 * cam_w / cam_h:
            raise VictError(f"{depth_path}: depth maps are {w}x{h} but the cameras {cam_w}x{cam_h}, another aspect; "
                            "render depth at the cameras' aspect")
        # Whole-image resize in the u + 0.5 convention: every pixel coordinate scales.
        K = np.diag([w / cam_w, h / cam_h, 1.0]) @ K
    depth = depth[use]
    ok = np.isfinite(depth) & (depth > 0)
    if valid is not None:
        ok &= valid[use]
    if depth_max is not None:
        ok &= depth <= depth_max
    if not ok.any():
        raise VictError(f"{depth_path}: no valid depth (all {len(use)} fused maps are NaN, <= 0 or masked); "
                        "check the NeRF / stereo stage")
    fused_poses = [poses[names[k]] for k in use]
    depth = np.where(ok, depth, 0.0).astype(np.float32)  # Open3D skips zero depth
    return _FuseInputs(K=K, poses=poses, units=units, n_maps=len(names), fused_poses=fused_poses, depth=depth,
                       ok=ok, size=(w, h))


def _tsdf_grid(voxel_size: float, capacity: int, device: str) -> Any:
    """An empty voxel-block grid holding a TSDF value and a weight per voxel."""
    import open3d as o3d

    return o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"), attr_dtypes=(o3d.core.float32, o3d.core.float32),
        attr_channels=((1), (1)), voxel_size=float(voxel_size), block_resolution=_BLOCK_RESOLUTION,
        block_count=int(capacity), device=o3d.core.Device(device))


def _frames(inp: _FuseInputs, device: str) -> Iterator[tuple[Any, Any]]:
    """(depth image on ``device``, cam_from_world tensor) of each fused map that has a valid pixel.

    A map with none (every ray marked unsure by the NeRF, or masked) is skipped: Open3D refuses to
    integrate a depth image that touches no block ("No block is touched in TSDF volume").
    """
    import open3d as o3d

    dev = o3d.core.Device(device)
    for d, T, ok in zip(inp.depth, inp.fused_poses, inp.ok):
        if ok.any():
            yield o3d.t.geometry.Image(o3d.core.Tensor(d).to(dev)), o3d.core.Tensor(T, o3d.core.float64)


def _needed_block_count(inp: _FuseInputs, voxel_size: float, d_max: float, cfg: FuseConfig) -> int:
    """Capacity of the hash map: the blocks the depth maps touch, plus a margin."""
    import open3d as o3d

    K_t = o3d.core.Tensor(inp.K, o3d.core.float64)
    probe = _tsdf_grid(voxel_size, 1024, cfg.device)
    coords = [probe.compute_unique_block_coordinates(img, K_t, T, 1.0, d_max, cfg.sdf_trunc_voxels).cpu().numpy()
              for img, T in _frames(inp, cfg.device)]
    n_blocks = len(np.unique(np.concatenate(coords, axis=0), axis=0))
    return int(n_blocks * 1.2) + 256


def _integrate(grid: Any, inp: _FuseInputs, d_max: float, cfg: FuseConfig) -> None:
    """Integrate every fused depth map into ``grid``'s TSDF (Curless and Levoy's weighted running average)."""
    import open3d as o3d

    K_t = o3d.core.Tensor(inp.K, o3d.core.float64)
    for img, T in _frames(inp, cfg.device):
        blocks = grid.compute_unique_block_coordinates(img, K_t, T, 1.0, d_max, cfg.sdf_trunc_voxels)
        grid.integrate(blocks, img, K_t, T, 1.0, d_max, cfg.sdf_trunc_voxels)


def _extract_mesh(grid: Any, min_observations: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(vertices, faces) of the TSDF's zero level set by marching cubes; (None, None) when it has none."""
    vertices = faces = None
    try:
        # Each map adds 1 to a voxel's weight and Open3D keeps weights above the threshold
        # (strictly: at 1.0, voxels seen once vanish), hence the half.
        tmesh = grid.extract_triangle_mesh(weight_threshold=float(min_observations) - 0.5)
        if "positions" in tmesh.vertex and "indices" in tmesh.triangle:
            vertices, faces = canonical_mesh_order(tmesh.vertex.positions.cpu().numpy().astype(np.float64),
                                                   tmesh.triangle.indices.cpu().numpy().astype(np.int64))
    except RuntimeError as exc:  # open3d 0.20 raises on zero triangles instead of returning an empty mesh
        log.debug("extract_triangle_mesh: %s", exc)
    return vertices, faces


def canonical_mesh_order(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with its vertices sorted by (x, y, z), each face rotated to start at its smallest
    index (winding kept) and the faces sorted. Open3D's marching cubes lists the voxel blocks in its
    hash map's order, which varies from run to run: the study's fused meshes had the same vertices in
    another order, and the registration, which subsamples the vertices, moved the true TRE by up to
    0.02 mm (removal precision by up to 0.023) between two runs of the same depth maps."""
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0]))
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    f = rank[faces]
    shift = np.argmin(f, axis=1)
    f = np.take_along_axis(f, (shift[:, None] + np.arange(3)[None]) % 3, axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return vertices[order], f


def _largest_components(vertices: np.ndarray, faces: np.ndarray, min_component_fraction: float,
                        keep_components: int | None) -> tuple[Any, np.ndarray, np.ndarray]:
    """The cleaned mesh (duplicates merged, degenerate and duplicate faces removed) reduced to its largest
    components: (mesh, faces per component found, labels of the components kept)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    sizes = np.bincount(labels)
    order = np.argsort(sizes)[::-1]
    big = order[sizes[order] >= min_component_fraction * len(mesh.faces)]
    keep = big[:keep_components] if keep_components is not None else big
    if len(keep) == 0:
        keep = order[:1]
    mesh.update_faces(np.isin(labels, keep))
    mesh.remove_unreferenced_vertices()
    return mesh, sizes, keep


def _wind_toward_cameras(mesh: Any, fused_poses: list[np.ndarray]) -> np.ndarray:
    """Wind faces so that normals point into air, towards the nearest fused camera (in place); per face,
    whether its normal then faces that camera."""
    from scipy.spatial import cKDTree

    fused_centres = camera_centres(np.stack(fused_poses))
    _, nearest = cKDTree(fused_centres).query(mesh.triangles_center)
    toward = np.einsum("ij,ij->i", mesh.face_normals, fused_centres[nearest] - mesh.triangles_center) > 0
    if toward.mean() < 0.5:
        mesh.invert()
        toward = ~toward
    return toward


def _camera_markups(poses: dict[str, np.ndarray]) -> tuple[Any, dict[str, Any]]:
    """cameras.fcsv's points (every camera centre, then the origin o_c) and the report's ``origin``."""
    from vict.io import Markups

    all_centres = camera_centres(np.stack(list(poses.values())))
    cam_names = list(poses)
    o_idx = camera_origin(all_centres)
    markups = Markups(labels=[*cam_names, "origin"], points_lps=np.vstack([all_centres, all_centres[o_idx]]),
                      descriptions=[""] * len(cam_names) + [f"camera origin o_c (centre of {cam_names[o_idx]})"])
    origin = {"frame": cam_names[o_idx], "point": all_centres[o_idx].tolist(),
              "rule": "camera centre nearest the centroid of all camera centres"}
    return markups, origin


def _write_outputs(out_dir: str | os.PathLike, mesh: Any, markups: Any, report: dict, t_start: float,
                   timings: dict[str, float], cameras_json: Path) -> None:
    """recon.stl, cameras.fcsv, cameras.json (a copy of the cameras fused with) and fuse_report.json
    (with the timings, total included), atomically."""
    from vict.io import write_fcsv, write_stl

    with atomic_dir(out_dir) as tmp:
        write_stl(mesh, tmp / "recon.stl")
        write_fcsv(markups, tmp / "cameras.fcsv")
        (tmp / "cameras.json").write_bytes(cameras_json.read_bytes())
        report["timing_s"] = {**{k: round(v, 3) for k, v in timings.items()},
                              "total": round(time.perf_counter() - t_start, 3)}
        (tmp / "fuse_report.json").write_text(json.dumps(report, indent=2))
