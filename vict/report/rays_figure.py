"""The update-rays figure of one case: one axial slice of the volume the update carved, the registered
camera centres and origin near it, some of the update's rays in that plane, the registered surface cut by
the plane, ``M_rec`` and the removed voxels.

The rays are the ones the update carved, read from its ``rays.npz`` (:func:`vict.update.read_rays`,
docs/design.md §6); only a call by hand without that file casts them again from the register folders.
"""

from __future__ import annotations

import inspect
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.io import CT
from vict.report.drawing import (
    MREC_RGBA,
    REMOVED_RGBA,
    SIDE_COLOURS,
    decorate,
    pyplot,
    rgba,
    save_figure,
    scale_bar,
    window_limits,
)
from vict.report.slicing import SliceGrid, axis_aligned, bbox, slice_index

__all__ = ["update_rays_figure"]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike


def _update_defaults() -> dict[str, Any]:
    """The keyword defaults of :func:`vict.update.update_volume`, so a by-hand call casts as the update did."""
    from vict.update import update_volume

    return {k: p.default for k, p in inspect.signature(update_volume).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _in_plane_rays(starts: np.ndarray, ends: np.ndarray, z_mm: float, tol_mm: float, *, max_starts: int,
                   per_start: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``per_start`` rays (spread in angle) of up to ``max_starts`` ray starts, both ends within
    ``tol_mm`` of the plane ``z = z_mm``; as ``[(start (3,), ends (n, 3))]``."""
    near = (np.abs(starts[:, 2] - z_mm) <= tol_mm) & (np.abs(ends[:, 2] - z_mm) <= tol_mm)
    if not near.any():
        return []
    starts, ends = starts[near], ends[near]
    uniq, inverse = np.unique(np.round(starts, 6), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(np.abs(uniq[:, 2] - z_mm))[:max_starts]  # the starts nearest the plane
    out = []
    for u in sorted(order):
        e = ends[inverse == u]
        d = e[:, :2] - uniq[u, :2]
        ang = np.arctan2(d[:, 1], d[:, 0])
        pick = np.argsort(ang)[np.unique(np.linspace(0, len(e) - 1, min(per_start, len(e))).round().astype(int))]
        out.append((uniq[u], e[pick]))
    return out


def _read_update_volumes(source: PathLike, removed: PathLike, mrec: PathLike, source_series_uid: str | None
                         ) -> tuple[CT, np.ndarray, np.ndarray]:
    """The volume the update carved, axis-aligned, and its removed and ``M_rec`` masks (checked on its grid)."""
    from vict.io import read_ct, read_image

    src = read_ct(source, series_uid=source_series_uid)
    rem_ct, mrec_ct = read_image(removed), read_image(mrec)
    for name, other in (("removed mask", rem_ct), ("M_rec", mrec_ct)):
        if other.hu.shape != src.hu.shape or not np.allclose(other.origin, src.origin, atol=1e-3):
            raise VictError(f"{other.source}: the {name} is not on the grid of {source}; give the files of "
                            "one `vict update` run")
    src, rem_ct, mrec_ct = (axis_aligned(c) for c in (src, rem_ct, mrec_ct))
    return src, rem_ct.hu != 0, mrec_ct.hu != 0


def _side_rays(folder: Path, z_mm: float, *, mode: str, opts: Mapping[str, Any], plane_tol_mm: float,
               near_mm: float, max_starts: int, rays_per_start: int,
               carved: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """One side's register folder in the plane ``z = z_mm``: ``section`` (the registered surface cut by it),
    ``centres`` of the cameras and the ``near`` ones, the ``origin`` (or None) and the update's ``rays`` in
    the plane (:func:`_in_plane_rays`): ``carved`` (starts, ends) as the update wrote them, else (a call by
    hand) cast again."""
    import trimesh

    from vict.io import read_fcsv, read_stl
    from vict.update import camera_poses, depth_segments

    mesh = read_stl(folder / "registered.stl")
    cams = read_fcsv(folder / "registered_cameras.fcsv")
    is_origin = np.array([lab == "origin" for lab in cams.labels])
    centres = cams.points_lps[~is_origin]
    origin = cams.points_lps[is_origin][0] if is_origin.any() else None
    section = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, z_mm])
    if carved is not None:
        starts, ends = (np.asarray(a, float) for a in carved)
        starts = np.broadcast_to(starts, ends.shape) if len(starts) == 1 else starts
    elif mode == "occlusion":
        # The update's own ray casting (same cameras, pixel grid and depth filter).
        starts, ends, _ = depth_segments(
            np.asarray(mesh.vertices, float), np.asarray(mesh.faces),
            camera_poses(folder / "registered_cameras.json"), max_cameras=int(opts["occlusion_max_cameras"]),
            pixels=tuple(int(n) for n in opts["occlusion_pixels"]),
            depth_filter=int(opts["occlusion_depth_filter"]))
    else:
        if origin is None:
            raise VictError(f"{folder / 'registered_cameras.fcsv'}: no point labelled 'origin' for the "
                            "paper mode's rays")
        ends = np.asarray(mesh.vertices, float)
        starts = np.broadcast_to(origin, ends.shape)
    rays = _in_plane_rays(starts, ends, z_mm, plane_tol_mm, max_starts=1 if mode == "paper" else max_starts,
                          per_start=rays_per_start * (max_starts if mode == "paper" else 1))
    near = np.abs(centres[:, 2] - z_mm) <= near_mm
    return {"section": section, "centres": centres, "near": near, "origin": origin, "rays": rays}


def _rays_crop(grid: SliceGrid, k: int, mrec_m: np.ndarray, sides: Mapping[str, dict[str, Any]], pad_mm: float
               ) -> tuple[slice, slice, slice]:
    """Crop of slice ``k``: M_rec's box in this slice and the sections and near cameras, plus the margin."""
    xy_pts = []
    for s in sides.values():
        xy_pts += [s["section"].reshape(-1, 3)[:, :2], s["centres"][s["near"], :2]]
    pts = np.concatenate([p for p in xy_pts if len(p)] or [np.zeros((0, 2))])
    mrec_box = bbox(mrec_m[k:k + 1]) or bbox(mrec_m)
    ys = [grid.mm(1, mrec_box[1].start), grid.mm(1, mrec_box[1].stop - 1)] if mrec_box else []
    xs = [grid.mm(0, mrec_box[2].start), grid.mm(0, mrec_box[2].stop - 1)] if mrec_box else []
    xs += pts[:, 0].tolist()
    ys += pts[:, 1].tolist()
    if not xs:
        return (slice(k, k + 1), slice(0, grid.shape[1]), slice(0, grid.shape[2]))
    box = (slice(k, k + 1), slice(grid.index(1, min(ys)), grid.index(1, max(ys)) + 1),
           slice(grid.index(0, min(xs)), grid.index(0, max(xs)) + 1))
    return (slice(k, k + 1), *grid.grow(box, pad_mm)[1:])


def _draw_update_slice(plt, grid: SliceGrid, src: CT, mrec_m: np.ndarray, removed_m: np.ndarray, k: int,
                       box: tuple[slice, slice, slice], window: Sequence[float]):
    """The axial slice ``k`` in ``box`` with M_rec and the removed voxels over it: ``(fig, ax, extent)``."""
    vmin, vmax = window_limits(window)
    img, extent = grid.view(src.hu, "axial", k, box)
    w_mm, h_mm = abs(extent[1] - extent[0]), abs(extent[2] - extent[3])
    fig_w = 11.0
    fig, ax = plt.subplots(figsize=(fig_w, min(max(fig_w * h_mm / w_mm, 5.0), 14.0) + 1.2))
    ax.imshow(img, cmap="gray", vmin=vmin, vmax=vmax, extent=extent, interpolation="nearest")
    overlay = rgba(img.shape, [(grid.view(mrec_m, "axial", k, box)[0], MREC_RGBA),
                                (grid.view(removed_m, "axial", k, box)[0], REMOVED_RGBA)])
    ax.imshow(overlay, extent=extent, interpolation="nearest")
    return fig, ax, extent


def _draw_side_rays(ax, side: str, s: Mapping[str, Any], z_mm: float, near_mm: float
                    ) -> tuple[list, dict[str, int]]:
    """One side's section, in-plane rays, camera path and origin; its legend handles and counts."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    colour = SIDE_COLOURS.get(side, "white")
    if len(s["section"]):
        ax.add_collection(LineCollection(s["section"][:, :, :2], colors=colour, linewidths=1.2))
    segs = [np.stack([start[:2], e[:2]]) for start, ends in s["rays"] for e in ends]
    if segs:
        ax.add_collection(LineCollection(segs, colors="gold", linewidths=0.7, alpha=0.9))
    c = s["centres"]
    ax.plot(c[:, 0], c[:, 1], "-", color=colour, lw=0.6, alpha=0.35)
    ax.plot(c[s["near"], 0], c[s["near"], 1], "o", ms=4, mfc=colour, mec="white", mew=0.5)
    for start, _ in s["rays"]:
        ax.plot(start[0], start[1], "o", ms=6, mfc="gold", mec="black", mew=0.6)
    if s["origin"] is not None:
        o = s["origin"]
        ax.plot(o[0], o[1], "*", ms=14, mfc=colour, mec="white", mew=0.8)
        ax.annotate(f"origin {side} ({o[2] - z_mm:+.1f} mm off the plane)", (o[0], o[1]), xytext=(6, 6),
                    textcoords="offset points", color="white", fontsize=8)
    handles = [Line2D([], [], color=colour, lw=1.2, label=f"{side}: registered surface in this plane"),
               Line2D([], [], ls="", marker="o", ms=5, mfc=colour, mec="white",
                      label=f"{side}: camera centres within {near_mm:g} mm ({int(s['near'].sum())}; "
                            "line: whole path, projected)")]
    return handles, {"cameras_near": int(s["near"].sum()), "rays_drawn": len(segs)}


def _update_axes_title(ax, extent: Sequence[float], *, specimen: str, interval: str, mode: str, z_mm: float,
                       source_label: str, window: Sequence[float]) -> None:
    """Limits, LPS labels and letters, scale bar and the title (case, mode, slice, window)."""
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    decorate(ax, "axial", extent)
    scale_bar(ax, extent)
    level, width = (float(v) for v in window)
    ax.set_title(f"{specimen} {interval}: ray-based update ({mode} mode) on the axial slice z = {z_mm:.1f} mm\n"
                 f"under: {source_label}; window L {level:g} / W {width:g} HU; patient left on the image right",
                 fontsize=10)


def _update_legend(ax, side_handles: Sequence, mode: str, plane_tol_mm: float) -> None:
    """The overlays, each side's handles, the rays and the origin, under the axes."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ray_text = ("pixel rays of the update's cameras (gold dots) to the first surface hit"
                if mode == "occlusion" else "rays from the origin o_c to mesh vertices")
    handles = [Patch(color=MREC_RGBA, label="M_rec (reconstructed cavity)"),
               Patch(color=REMOVED_RGBA, label="removed: tissue set to air"),
               *side_handles,
               Line2D([], [], color="gold", lw=1, label=f"{ray_text}, within {plane_tol_mm:g} mm of the plane"),
               Line2D([], [], ls="", marker="*", ms=10, mfc="white", mec="black",
                      label="camera origin o_c (its distance from the plane, + superior)")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
              frameon=False)


def update_rays_figure(
    source: PathLike,
    removed: PathLike,
    mrec: PathLike,
    registered: Mapping[str, PathLike],
    out: PathLike,
    *,
    mode: str | None = None,
    update_options: Mapping[str, Any] | None = None,
    specimen: str = "",
    interval: str = "",
    source_label: str = "pCT",
    window: Sequence[float] = (400, 2000),
    plane_tol_mm: float = 1.0,
    near_mm: float = 3.0,
    max_starts: int = 4,
    rays_per_start: int = 9,
    pad_mm: float = 4.0,
    dpi: int = 150,
    source_series_uid: str | None = None,
    rays: PathLike | None = None,
) -> dict[str, Any]:
    """The ray-based update on one axial slice through the centroid of the removed voxels.

    Drawn on the volume the update carved (``source``: the pCT, or the previous interval's viCT in the
    sequential chain): ``M_rec`` (blue) and the removed voxels (cyan); per side, the registered surface
    cut by the slice plane (its contour), the registered camera centres within ``near_mm`` of the plane
    (dots; the rest of the trajectory projected, faint), the camera ``origin`` (star), and some of the
    update's rays that lie in the plane (both ends within ``plane_tol_mm``): in occlusion mode the
    pixel rays of the update's cameras up to the surface they hit (:mod:`vict.update`, same cameras,
    pixel grid and depth filter), in paper mode the rays from the origin to the mesh vertices.

    Parameters
    ----------
    source, removed, mrec
        The updated volume's input and the update's ``removed.nrrd`` and ``mrec.nrrd`` (same grid).
    registered
        ``{side: register folder}`` with ``registered.stl``, ``registered_cameras.fcsv`` and
        ``registered_cameras.json`` (LPS mm).
    rays
        The update's ``rays.npz`` (:func:`vict.update.read_rays`): the rays it carved, drawn as they are;
        rule ``update_figure`` passes it. None is for a call by hand without that file: the rays are then
        cast again from the register folders and ``update_options`` (the update's own casting, so the same
        rays where the options are the update's).
    mode, update_options
        The update's options as rule update got them (``mode``, ``occlusion_max_cameras``,
        ``occlusion_pixels``, ``occlusion_depth_filter``; others are ignored), defaults those of
        :func:`vict.update.update_volume`; ``mode`` overrides the options' mode.

    Returns
    -------
    dict
        ``path``, ``index_zyx`` of the slice, and per side the number of ``cameras_near`` the plane and
        of ``rays_drawn``.
    """
    opts = {**_update_defaults(), **dict(update_options or {})}
    mode = mode or opts["mode"]
    if mode not in ("paper", "occlusion"):
        raise ValueError(f"update_rays_figure: mode must be 'paper' or 'occlusion', got {mode!r}")
    if not registered:
        raise VictError("update_rays_figure: give at least one side's register folder")
    src, removed_m, mrec_m = _read_update_volumes(source, removed, mrec, source_series_uid)
    grid = SliceGrid(src)
    k = slice_index(removed_m, fallback=mrec_m)[0]
    z_mm = grid.mm(2, k)
    carved = None
    if rays is not None:
        from vict.update import read_rays

        rays_mode, carved = read_rays(rays)
        if rays_mode != mode or len(carved) != len(registered):
            raise VictError(f"{rays}: rays of a {rays_mode}-mode update of {len(carved)} side(s), but the figure "
                            f"draws {mode} mode for {len(registered)}; pass this update's rays.npz")
    sides = {side: _side_rays(Path(folder), z_mm, mode=mode, opts=opts, plane_tol_mm=plane_tol_mm, near_mm=near_mm,
                              max_starts=max_starts, rays_per_start=rays_per_start,
                              carved=None if carved is None else carved[k])
             for k, (side, folder) in enumerate(registered.items())}
    box = _rays_crop(grid, k, mrec_m, sides, pad_mm)

    plt = pyplot()
    fig, ax, extent = _draw_update_slice(plt, grid, src, mrec_m, removed_m, k, box, window)
    side_handles, counts = [], {}
    for side, s in sides.items():
        handles, counts[side] = _draw_side_rays(ax, side, s, z_mm, near_mm)
        side_handles += handles
    _update_axes_title(ax, extent, specimen=specimen, interval=interval, mode=mode, z_mm=z_mm,
                       source_label=source_label, window=window)
    _update_legend(ax, side_handles, mode, plane_tol_mm)
    fig.tight_layout()
    save_figure(plt, fig, out, dpi)
    result = {"path": str(out), "index_zyx": (k, *slice_index(removed_m, fallback=mrec_m)[1:]), "sides": counts}
    log.info("%s %s update figure: %s", specimen, interval, result)
    return result
