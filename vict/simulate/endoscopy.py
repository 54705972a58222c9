"""Synthetic endoscopic video of an air cavity: camera path, ray casting, mucosa shading.

The air/tissue surface of a fractional air volume is extracted by marching cubes, the
scope's camera follows a smoothed path through the air that keeps a clearance from the
walls, and each frame is ray cast with Open3D and shaded as an endoscope sees mucosa:
a light at the scope tip (inverse-square falloff, Lambertian and Blinn-Phong specular
terms) and a solid mucosa texture defined in world coordinates (so every view of a point
agrees, and the same ``texture_seed`` gives the same texture in every interval of a
specimen). Two looks:

- ``realistic`` (default), calibrated against real in-vivo sinus endoscopy
  (``bench/bench_sim_realism.py``): a round field stop slightly clipped by the 16:9 sensor,
  smooth moist mucosa with sparse vessels, highlights broken up by the liquid film,
  auto-exposure that lags and drifts, motion blur, soft optics, shot and read noise, and the
  real scope's fall-off away from the axis (:func:`radial_gain`, from the radial gain the NeRF
  learns on real sinus video: half as bright at the stop's rim in the frames' values).
- ``textured``: the earlier look, a full rectangular field of dense vessel and cell-like
  texture under one fixed exposure, cos^2 vignetting and a little noise. SIFT finds about six times
  more keypoints in it than in real video.

Conventions (docs/design.md §5): world = LPS mm; volumes indexed [z, y, x] with identity
direction, voxel [0, 0, 0] at ``origin_lps``; cameras are OpenCV / COLMAP pinholes
(x right, y down, z forward) with pixel centres at ``u + 0.5`` (the image's top-left
corner is (0, 0)), poses stored as ``cam_from_world`` 4x4.
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.fft
from scipy import ndimage
from scipy.interpolate import make_interp_spline

from vict.errors import VictError
from vict.fsutil import atomic_file

__all__ = ["Video", "TubeScene", "render_video", "write_mp4", "read_mp4", "tube_cavity",
           "intrinsics_matrix", "scope_intrinsics", "field_stop_radius", "radial_gain", "Look", "LOOKS", "LOOK_FOV_DEG",
           "SHUTTER"]

log = logging.getLogger(__name__)

# Surfaces further than this from every waypoint are not meshed: the tip light makes them
# black long before (inverse-square falloff), and a smaller mesh is faster to build.
_VIEW_MARGIN_MM = 45.0
# Side of the periodic noise volume (voxels) that every texture octave samples.
_NOISE_SIZE = 128  # a power of two (see _sample_periodic)

Look = Literal["realistic", "textured"]
#: The looks :func:`render_video` can give, the default first.
LOOKS: tuple[str, ...] = ("realistic", "textured")
#: Each look's field of view (degrees) when none is given: across the field stop's diameter
#: (realistic; real sinus scopes see 70-90 degrees) or across the image width (textured).
LOOK_FOV_DEG = {"realistic": 80.0, "textured": 90.0}
#: Radius of the realistic field stop / image height: a little over half, so the 16:9 sensor
#: clips the circle's top and bottom, as on real endoscopy video.
STOP_RADIUS = 0.54

# The realistic look's constants, tuned so that the frames stage's output matches real sinus
# endoscopy in SIFT density, gray level and gradient statistics (bench/bench_sim_realism.py).
_PALE = np.array([0.92, 0.40, 0.31], dtype=np.float32)  # mucosa albedo, linear RGB
_DEEP = np.array([0.80, 0.26, 0.20], dtype=np.float32)
_VESSEL_RGB = np.array([0.50, 0.08, 0.08], dtype=np.float32)
_VESSEL = 0.45  # darkening at a vessel's centre line
_CAPILLARY = 0.2
_VESSEL_PATCH = 1.0  # noise level (unit variance) above which vessels show: a sixth of the surface
_GRAIN = 0.03  # relative albedo variation of the mucosa's fine grain
_SPECULAR = 1.0  # highlight strength relative to a white Lambertian wall
_SHININESS = 300.0
_WET_TILT = 0.006  # ripple of the liquid film, as a change of the highlight's cosine
_EXPOSURE_TARGET = 0.22  # mean linear sensor level the auto-exposure aims at
_EXPOSURE_RATE = 0.35  # fraction of the gap to its target the exposure closes each frame
_EXPOSURE_DRIFT = 0.08  # standard deviation of the slow exposure drift, in log gain
#: Exposure time / frame interval of the realistic look: the length of its motion blur as a fraction of a frame's
#: image motion. A real endoscope films at 25-30 frames a second and exposes each frame for at most its 33 ms (at
#: 30 frames a second); the preset's video has 10 frames a second so that 80 frames cover a surgical path, and
#: its frames are those that the frames stage would keep of a 30 frames-a-second video (every third), each with
#: a 30 frames-a-second camera's exposure: 35% of 1/30 s, 11.7 ms, which is 0.117 of the 10 frames-a-second
#: interval. Before 2026-12-25 it was 0.35 of the 10 frames-a-second interval, 35 ms, an exposure no 30 frames-a-
#: second camera can make: three times the blur (scratch renders of synth01 ethmoid L and synth03 complete L
#: with the SfM's defaults, against run 15's: rotation 0.81 -> 0.31 and 0.85 -> 0.45 degrees, sparse points'
#: depth 5.9 -> 5.1% and 7.7 -> 6.8% off the truth; bench/bench_sim_realism.py, seed 1: SIFT density 1.91x the
#: real frames' at 320 px and 0.75x at 640, against 1.82x and 0.64x; README "Results of the default study").
SHUTTER = 0.117
_OPTICS_BLUR = 0.0025  # Gaussian sigma of the optics / field stop radius
# Sensor noise, calibrated on the real sequence's noise (Immerkaer's estimate over the mask at 640x360, median
# over frames; bench/bench_sim_realism.py): real 1.12 gray levels. At 1/400 and 0.004 the video had 2.65, more than
# twice as much, and fresh corners survived one frame of tracking 57% of the time against the real video's 93%.
_SHOT_NOISE = 1.0 / 2500.0  # 1 / full-well electrons at the gain used
_READ_NOISE = 0.0016  # of full scale
_GAMMA = 2.2
# Passes of vertex-normal averaging (realistic look; about 0.5 mm of surface each at the default voxel). About
# half of the phantom's boundary voxels have no partial volume (seed 1, complete), and marching cubes turns them
# into terraces; 3 passes left neighbouring normals turning by up to 12.9 degrees on a binary sphere of 14 voxels
# whose true normals turn by 5.5 (99th against 90th percentile), 10 by 6.8 (tests/test_endoscopy.py). The
# terraces' shading edges were SIFT corners that real mucosa lacks (bench/bench_sim_realism.py, seed 1: 2.26x the
# real frames' density at 320 px wide with 3 passes, 0.77x at 640; 10 gives 1.82x and 0.64x, 30 1.58x and 0.53x).
_NORMAL_SMOOTHING = 10
_BLACK = 0.01  # sensor level shown as black: the toe of the camera's tone curve
# The light's angular spread and the optics' vignetting together, in linear light: ln v = sum_k c_k x^k with
# x = sin^2 of the off-axis angle. Calibrated on the real sequence: the NeRF's learned radial gain there
# (``bench/bench_real_depth.py``, qc.json ``vignetting``: -0.548 s - 0.761 s^2 - 0.922 s^3 in the frames' values,
# s = x / 0.739) times the display gamma 2.2. It gives 0.64 at 25 degrees, 0.29 at 37 and 0.21 at the stop's
# 40 degrees, where the cos^2 of before gave 0.82, 0.64 and 0.59: the real scope's rim is 2.8x darker.
_RADIAL_GAIN = (-1.63, -3.07, -5.03)


@dataclass
class Video:
    """A rendered endoscopic video and its ground truth."""

    frames: np.ndarray
    """uint8 [N, H, W, 3] RGB frames."""
    K: np.ndarray
    """3x3 pinhole intrinsics, pixel centres at u + 0.5 (COLMAP)."""
    cam_from_world: np.ndarray
    """float64 [N, 4, 4] OpenCV / COLMAP camera poses; world = LPS mm."""
    depth: np.ndarray
    """float32 [N, H, W] z-depth in mm (along the optical axis); np.inf where a ray hits nothing."""


@dataclass
class TubeScene:
    """A curved, bumpy tube of air in tissue: a stand-in sinus cavity for tests and benchmarks."""

    air_fraction: np.ndarray
    """float32 [z, y, x] in [0, 1], 1 = air."""
    origin_lps: np.ndarray
    """(3,) LPS mm of voxel [0, 0, 0]."""
    spacing_mm: float
    """Isotropic voxel size."""
    waypoints_lps: np.ndarray
    """(M, 3) scope path from the entry to the deepest point."""
    targets_lps: np.ndarray
    """(T, 3) points on the wall that the surgeon looks at."""


def intrinsics_matrix(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Pinhole K with horizontal field of view ``fov_deg``, square pixels, centred principal point.

    Pixel centres at u + 0.5, so the principal point of a W x H image is (W / 2, H / 2).
    """
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def radial_gain(cos_theta: np.ndarray, look: Look = "realistic") -> np.ndarray:
    """Linear-light gain (float32, 1 on the axis) of rays at cos(theta) ``cos_theta`` off the optical axis.

    ``realistic``: the real scope's profile (``_RADIAL_GAIN``, calibrated on real sinus endoscopy);
    ``textured``: cos^2, the lens's vignetting alone, as before.
    """
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    if look == "textured":
        return (c * c).astype(np.float32)
    x = 1.0 - c * c
    a1, a2, a3 = _RADIAL_GAIN
    return np.exp(x * (a1 + x * (a2 + x * a3))).astype(np.float32)


def field_stop_radius(height: int) -> float:
    """Radius in pixels of the realistic look's round field stop, centred on the image of ``height`` rows."""
    return STOP_RADIUS * height


def scope_intrinsics(width: int, height: int, fov_deg: float | None = None, look: Look = "realistic") -> np.ndarray:
    """The pinhole K that :func:`render_video` uses for ``look``.

    Parameters
    ----------
    width, height
        Image size in pixels.
    fov_deg
        Field of view that is seen: across the round field stop's diameter (``realistic``) or
        across the image width (``textured``, no stop). None: the look's own (:data:`LOOK_FOV_DEG`).
    look
        ``"realistic"`` or ``"textured"``.

    Returns
    -------
    np.ndarray
        3x3 K, square pixels, principal point at the image centre (pixel centres at u + 0.5).
    """
    if look not in LOOK_FOV_DEG:
        raise ValueError(f"look must be one of {', '.join(LOOK_FOV_DEG)}, got {look!r}")
    fov = LOOK_FOV_DEG[look] if fov_deg is None else float(fov_deg)
    if look == "textured":
        return intrinsics_matrix(width, height, fov)
    if not 0.0 < fov < 180.0:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov}")
    f = field_stop_radius(height) / np.tan(np.radians(fov) / 2.0)
    return intrinsics_matrix(width, height, float(np.degrees(2.0 * np.arctan(0.5 * width / f))))


def render_video(air_fraction: np.ndarray, origin_lps, spacing_mm: float, waypoints_lps, targets_lps, *,
                 width: int, height: int, n_frames: int, fov_deg: float | None = None, look: Look = "realistic",
                 clearance_mm: float = 2.0, seed: int = 0, texture_seed: int = 0, shutter: float = SHUTTER) -> Video:
    """Render an endoscopic video along a scope path through the air of ``air_fraction``.

    Parameters
    ----------
    air_fraction
        float [z, y, x] in [0, 1] (1 = air), identity direction, isotropic ``spacing_mm``.
    origin_lps
        LPS mm of voxel [0, 0, 0].
    spacing_mm
        Voxel size in mm.
    waypoints_lps
        (M >= 2, 3) LPS mm points of the scope path, first = entry. They are smoothed by a
        spline, pushed to ``clearance_mm`` from tissue where needed, and travelled at roughly
        constant speed with a small oscillation, as a hand-held scope moves.
    targets_lps
        (T, 3) LPS mm points (operated regions); each camera looks along the path, turned
        halfway towards the nearest target. May be empty.
    width, height, n_frames
        Video size.
    fov_deg
        Field of view that is seen (see :func:`scope_intrinsics`); None: the look's own.
    look
        ``"realistic"`` (default): a round field stop slightly clipped by the sensor, smooth
        moist mucosa with sparse vessels, wet specular highlights, auto-exposure that lags and
        drifts, motion blur, soft optics and shot plus read noise, calibrated against real sinus
        endoscopy (``bench/bench_sim_realism.py``). ``"textured"``: the earlier look, a full
        rectangular field of dense vessel and cell texture under one fixed exposure, which SIFT
        finds far easier than real video.
    clearance_mm
        Minimum distance of every camera centre from tissue (half the scope diameter).
    seed
        Seeds the path's oscillation and roll, the exposure's drift and the sensor noise.
    texture_seed
        Seeds the mucosa texture; keep it fixed across the intervals of one specimen.
    shutter
        Realistic look: exposure time as a fraction of the frame interval, the length of each pixel's
        motion blur along its image motion (0 = none); :data:`SHUTTER` by default.

    Returns
    -------
    Video
        Frames, intrinsics, poses and z-depth (np.inf also outside the field stop, where no
        tissue is seen). Same inputs give identical output.
    """
    import open3d as o3d
    from skimage.measure import marching_cubes

    air = np.asarray(air_fraction, dtype=np.float32)
    origin = np.asarray(origin_lps, dtype=np.float64).reshape(3)
    waypoints = np.asarray(waypoints_lps, dtype=np.float64).reshape(-1, 3)
    targets = np.asarray(targets_lps, dtype=np.float64).reshape(-1, 3)
    K = scope_intrinsics(width, height, fov_deg, look)
    if air.ndim != 3:
        raise ValueError(f"air_fraction must be 3-D [z, y, x], got shape {air.shape}")
    if len(waypoints) < 2:
        raise ValueError("need at least 2 waypoints")
    if n_frames < 2 or width < 8 or height < 8:
        raise ValueError("need n_frames >= 2 and an image of at least 8 x 8 pixels")
    if not 0.0 <= shutter <= 1.0:
        raise ValueError(f"shutter is the exposure's share of the frame interval, in [0, 1]; got {shutter}")
    rng = np.random.default_rng(seed)

    centres, cam_rot = _camera_path(air, origin, spacing_mm, waypoints, targets, n_frames=n_frames,
                                    clearance_mm=clearance_mm, rng=rng)

    # Mesh only the region the scope can see; the padding closes the surface at the crop.
    lo, hi = _crop_box(air.shape, origin, spacing_mm, waypoints, _VIEW_MARGIN_MM)
    sub = np.pad(air[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], 1, constant_values=0.0)
    verts_zyx, faces, normals_zyx, _ = marching_cubes(sub, 0.5, spacing=(spacing_mm,) * 3)
    sub_origin = origin + (np.array(lo[::-1]) - 1) * spacing_mm
    verts = (verts_zyx[:, ::-1] + sub_origin).astype(np.float32)
    vnormals = np.ascontiguousarray(normals_zyx[:, ::-1], dtype=np.float32)
    if look == "realistic":
        # Marching cubes leaves faint voxel terraces in the normals; smooth mucosa under a sharp
        # highlight would show them as stripes, and their shading edges give SIFT corners that real
        # mucosa does not have.
        vnormals = _smooth_normals(vnormals, faces, n_iter=_NORMAL_SMOOTHING)
    texture = _texture(texture_seed, look)
    # Per-vertex attributes, interpolated barycentrically at every hit: the normal and the
    # texture's smooth octaves (wavelengths of 5 mm and more vary little over a 0.5 mm triangle,
    # so sampling them once per vertex instead of once per pixel costs nothing visible).
    vattr = np.concatenate([vnormals, _sample_group(verts.astype(np.float64), texture[0])], 1)
    faces = faces.astype(np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(faces))

    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    # Camera-frame rays with z = 1, so the hit parameter t is the z-depth.
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_cam = rays_cam.reshape(-1, 3).astype(np.float32)
    ray_len = np.linalg.norm(rays_cam, axis=1)
    vignette = radial_gain(1.0 / ray_len, look)
    footprint = ray_len / np.float32(K[0, 0])  # mm per pixel per mm of depth

    def cast(i, sel):
        """Frame i's rays ``sel``: z-depth (all), hit mask, and at hits depth, |cos|, points, light, smooth texture."""
        dirs = _affine_t(rays_cam[sel], cam_rot[i].T, np.zeros(3)).T.astype(np.float32)  # R^T cam
        rays = np.empty((len(dirs), 6), dtype=np.float32)
        rays[:, :3] = centres[i]
        rays[:, 3:] = dirs
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        t_all = hit["t_hit"].numpy()
        ok = np.isfinite(t_all)
        every = ok.all()  # the usual case in a closed cavity: skip the fancy indexing
        t = t_all if every else t_all[ok]
        bary = hit["primitive_uvs"].numpy()
        prim = hit["primitive_ids"].numpy()
        if not every:
            bary, prim, dirs = bary[ok], prim[ok], dirs[ok]
        w = np.concatenate([1.0 - bary.sum(1, keepdims=True), bary], 1)
        attr = np.einsum("pc,pck->pk", w, vattr[faces[prim]])
        n = attr[:, :3]
        length = ray_len[sel] if every else ray_len[sel][ok]
        # |cos| between the interpolated normal and the ray (normals may face either way).
        cos = np.abs(np.einsum("pk,pk->p", n, dirs)) / (np.linalg.norm(n, axis=1) * length + 1e-12)
        dist = t * length
        pts = centres[i] + t[:, None].astype(np.float64) * dirs
        light = (vignette[sel] if every else vignette[sel][ok]) / (dist * dist + 1.0)
        return t_all, ok, t, cos, pts, light, attr[:, 3:]

    shade = _shade_textured if look == "textured" else _shade_realistic
    shade_options = {"shutter": float(shutter)} if look == "realistic" else {}
    frames, depth = shade(cast, texture, rng, width=width, height=height, n_frames=n_frames, K=K, **shade_options,
                          footprint=footprint, centres=centres, cam_rot=cam_rot)

    cam_from_world = np.tile(np.eye(4), (n_frames, 1, 1))
    cam_from_world[:, :3, :3] = cam_rot
    cam_from_world[:, :3, 3] = -np.einsum("nij,nj->ni", cam_rot, centres)
    return Video(frames=frames, K=K, cam_from_world=cam_from_world,
                 depth=depth.reshape(n_frames, height, width))


def _smooth_normals(normals: np.ndarray, faces: np.ndarray, *, n_iter: int) -> np.ndarray:
    """Vertex normals (V, 3) averaged ``n_iter`` times over the vertices of their faces, unit length."""
    n = normals.astype(np.float64)
    idx = faces.ravel()
    for _ in range(n_iter):
        face_sum = n[faces].sum(axis=1)  # (F, 3)
        n = np.stack([np.bincount(idx, weights=np.repeat(face_sum[:, k], 3), minlength=len(n)) for k in range(3)], 1)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return n.astype(np.float32)


def _shade_textured(cast, texture, rng, *, width, height, n_frames, K, footprint, centres, cam_rot):
    """The ``textured`` look: frames uint8 [N, H, W, 3] and z-depth [N, H * W] of every pixel."""

    def tip_light(albedo, cos, light):
        # Light at the tip: the half vector equals the view direction, so Blinn-Phong is
        # cos^shininess; the highlight is white (wet mucosa), the diffuse part takes the albedo.
        return (albedo * (0.9 * cos)[:, None] + (0.8 * cos ** 60)[:, None]) * light[:, None]

    # One exposure for the whole video keeps it photometrically consistent (as a locked
    # camera gain would): from a sparse pre-pass with the texture's mean albedo, the 70th
    # percentile of luminance maps to mid grey.
    sparse = (np.arange(height)[::8, None] * width + np.arange(width)[None, ::8]).ravel()
    lum = []
    for i in range(n_frames):
        _, _, _, cos, _, light, _ = cast(i, sparse)
        lum.append(tip_light(np.full((len(cos), 1), 0.5, np.float32), cos, light)[:, 0])
    lum = np.concatenate(lum)
    gain = np.float32(1.0 / max(float(np.percentile(lum, 70)), 1e-12) if len(lum) else 1.0)

    n_pix = width * height
    every_pixel = np.arange(n_pix)
    frames = np.zeros((n_frames, n_pix, 3), dtype=np.uint8)
    depth = np.empty((n_frames, n_pix), dtype=np.float32)
    for i in range(n_frames):
        depth[i], ok, t, cos, pts, light, smooth = cast(i, every_pixel)
        if not len(t):
            continue
        albedo = _mucosa_albedo(pts, texture, smooth=smooth,
                                pixel_mm=t * (footprint if ok.all() else footprint[ok]))
        radiance = tip_light(albedo, cos, light)
        # Reinhard tone mapping of luminance, colour scaled with it: near walls saturate
        # softly and stay pink instead of bleaching to white; x -> inf tends to 0.8.
        x = gain * radiance.mean(axis=1)
        img = radiance * (0.8 * gain / (1.0 + x))[:, None]
        np.clip(img, 0.0, 1.0, out=img)
        img **= np.float32(1.0 / 1.5)
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(1.2 / 255.0)
        img *= 255.0
        np.clip(img, 0.0, 255.0, out=img)
        frames[i, ok] = np.rint(img).astype(np.uint8)
    return frames.reshape(n_frames, height, width, 3), depth


def _shade_realistic(cast, texture, rng, *, width, height, n_frames, K, footprint, centres, cam_rot, shutter):
    """The ``realistic`` look: frames uint8 [N, H, W, 3] and z-depth [N, H * W] (inf outside the stop).

    Radiance of the tip light on wet mucosa, scaled by an auto-exposure gain, is blurred along
    each pixel's image motion (the shutter is open for part of the frame interval) and by the
    optics, gets shot and read noise, clips at the sensor's full well and goes through a
    display gamma; the field stop then blacks out everything beyond its circle.
    """
    import cv2

    n_pix = width * height
    radius = field_stop_radius(height)
    dist_c = np.hypot(np.arange(width)[None, :] + 0.5 - width / 2.0,
                      np.arange(height)[:, None] + 0.5 - height / 2.0).ravel()
    inside = np.flatnonzero(dist_c <= radius)  # pixels whose centre the stop lets through
    # Edge pixels are partly covered by the stop; the depth of a pixel is that of its centre ray.
    coverage = np.where(dist_c <= radius, np.clip(radius - dist_c + 0.5, 0.0, 1.0), 0.0)
    coverage = coverage.astype(np.float32).reshape(height, width, 1)

    def tip_light(albedo, cos, light, wet):
        # Lambertian mucosa and a white highlight of the liquid film on it: the half vector is the
        # view direction (light at the tip), and the film's ripples (``wet``) tilt it a little,
        # which breaks the highlight of a wall facing the scope into patches and spots.
        spec = np.clip(cos + _WET_TILT * wet, 0.0, 1.0) ** _SHININESS
        return (albedo * cos[:, None] + (_SPECULAR * spec)[:, None]) * light[:, None]

    # Auto-exposure: each frame's meter reading (mean luminance over the stop, from a sparse
    # pre-pass with the mean albedo) sets the gain it wants; the camera follows with a lag of a
    # few frames and a slow drift, so exposure changes smoothly but visibly as walls come near.
    step = max(1, int(round(np.sqrt(len(inside) / 1500.0))))
    sparse = inside[::step * step]
    want = np.empty(n_frames)
    for i in range(n_frames):
        _, _, _, cos, _, light, _ = cast(i, sparse)
        lum = tip_light(np.full((len(cos), 1), 0.5, np.float32), cos, light, np.zeros_like(cos))[:, 0]
        want[i] = np.log(_EXPOSURE_TARGET / max(float(lum.mean()) if len(lum) else 0.0, 1e-12))
    # Smoothed white noise, scaled by the filter's gain on unit noise (1 / sqrt(2 sqrt(pi) sigma)).
    sigma = 4.0
    drift = ndimage.gaussian_filter1d(rng.standard_normal(n_frames), sigma=sigma, mode="reflect")
    drift *= _EXPOSURE_DRIFT * np.sqrt(2.0 * np.sqrt(np.pi) * sigma)
    log_gain = np.empty(n_frames)
    log_gain[0] = want[0]
    for i in range(1, n_frames):
        log_gain[i] = log_gain[i - 1] + _EXPOSURE_RATE * (want[i] - log_gain[i - 1])
    gains = np.exp(log_gain + drift).astype(np.float32)

    blur_px = _OPTICS_BLUR * radius
    jj, ii = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    frames = np.zeros((n_frames, height, width, 3), dtype=np.uint8)
    depth = np.full((n_frames, n_pix), np.inf, dtype=np.float32)
    for i in range(n_frames):
        t_all, ok, t, cos, pts, light, smooth = cast(i, inside)
        depth[i, inside] = t_all
        if not len(t):
            continue
        hits = inside[ok]
        albedo, wet = _mucosa_albedo_realistic(pts, texture, smooth=smooth, pixel_mm=t * footprint[hits])
        lin = np.zeros((n_pix, 3), dtype=np.float32)
        lin[hits] = tip_light(albedo, cos, light, wet) * gains[i]
        flow = np.zeros((n_pix, 2), dtype=np.float32)
        flow[hits] = _image_motion(pts, i, K, centres, cam_rot) * np.float32(shutter)
        img = _motion_blur(lin.reshape(height, width, 3), flow.reshape(height, width, 2), jj, ii)
        if blur_px > 0.3:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        img += np.sqrt(np.maximum(img, 0.0) * np.float32(_SHOT_NOISE) + np.float32(_READ_NOISE ** 2)) \
            * rng.standard_normal(img.shape, dtype=np.float32)
        img -= np.float32(_BLACK)
        img *= np.float32(1.0 / (1.0 - _BLACK))
        np.clip(img, 0.0, 1.0, out=img)
        img **= np.float32(1.0 / _GAMMA)
        img *= coverage * np.float32(255.0)
        frames[i] = np.rint(img).astype(np.uint8)
    return frames, depth


def _image_motion(pts: np.ndarray, i: int, K: np.ndarray, centres: np.ndarray, cam_rot: np.ndarray) -> np.ndarray:
    """Pixel motion (P, 2) per frame interval of world points ``pts`` seen in frame i.

    The central difference of their projections in the neighbouring frames (one-sided at the
    ends); points behind or very close to a neighbouring camera do not move (no valid projection).
    """
    n = len(centres)
    prev, nxt = max(i - 1, 0), min(i + 1, n - 1)
    uv, good = [], np.ones(len(pts), bool)
    for j in (prev, nxt):
        cam = _affine_t(pts - centres[j], cam_rot[j], np.zeros(3))
        z = cam[2]
        good &= z > 0.1
        zs = np.where(z > 0.1, z, 1.0)
        uv.append(np.stack([K[0, 0] * cam[0] / zs + K[0, 2], K[1, 1] * cam[1] / zs + K[1, 2]], 1))
    motion = (uv[1] - uv[0]) / max(nxt - prev, 1)
    motion[~good] = 0.0
    return motion.astype(np.float32)


def _motion_blur(img: np.ndarray, flow: np.ndarray, jj: np.ndarray, ii: np.ndarray) -> np.ndarray:
    """Average of ``img`` [H, W, 3] over each pixel's motion segment ``flow`` [H, W, 2] (centred on it).

    Taps are spaced at most two pixels apart along the longest segments (99th percentile), up to
    8: finer steps cost remaps and the optics blur hides them.
    """
    import cv2

    length = np.hypot(flow[..., 0], flow[..., 1])
    n_taps = int(np.clip(np.ceil(np.percentile(length, 99) / 2.0), 1, 8))
    if n_taps == 1:
        return img
    out = np.zeros_like(img)
    for s in np.linspace(-0.5, 0.5, n_taps, dtype=np.float32):
        out += cv2.remap(img, jj + s * flow[..., 0], ii + s * flow[..., 1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    out *= np.float32(1.0 / n_taps)
    return out


def _crop_box(shape, origin, spacing_mm, pts_lps, margin_mm):
    """Voxel index box [lo, hi) in [z, y, x] around ``pts_lps`` grown by ``margin_mm``."""
    ijk = (pts_lps - origin) / spacing_mm  # x, y, z voxel coordinates
    m = margin_mm / spacing_mm
    lo = np.floor(ijk.min(0) - m).astype(int)[::-1]
    hi = np.ceil(ijk.max(0) + m).astype(int)[::-1] + 1
    return np.clip(lo, 0, shape), np.clip(hi, 0, shape)


def _camera_path(air, origin, spacing_mm, waypoints, targets, *, n_frames, clearance_mm, rng):
    """Camera centres (N, 3) and rotations cam_from_world (N, 3, 3) along the smoothed waypoints."""
    # Distance to tissue, in a box around the path (the rest of the head cannot matter).
    margin = max(4.0 * clearance_mm, 10.0)
    lo, hi = _crop_box(air.shape, origin, spacing_mm, waypoints, margin)
    air_sub = air[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] >= 0.5
    # The air/tissue surface lies about half a voxel from the last air voxel centre.
    clear = ndimage.distance_transform_edt(air_sub, sampling=spacing_mm) - 0.5 * spacing_mm
    grad = np.stack(np.gradient(clear, spacing_mm), 0)
    sub_origin = origin + np.array(lo[::-1]) * spacing_mm

    def sample(vol, pts):
        zyx = ((pts - sub_origin) / spacing_mm)[:, ::-1].T
        return ndimage.map_coordinates(vol, zyx, order=1, mode="nearest")

    # Centreline: interpolating spline through the waypoints, resampled by arc length and smoothed.
    keep = np.r_[True, np.linalg.norm(np.diff(waypoints, axis=0), axis=1) > 1e-6]
    wp = waypoints[keep]
    if len(wp) < 2:
        raise ValueError("waypoints must not all coincide")
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
    spline = make_interp_spline(chord, wp, k=min(3, len(wp) - 1))
    dense = spline(np.linspace(0.0, chord[-1], 2000))
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    step = 0.25  # mm
    s_uniform = np.arange(0.0, arc[-1] + step / 2, step)
    line = np.stack([np.interp(s_uniform, arc, dense[:, k]) for k in range(3)], 1)
    line = ndimage.gaussian_filter1d(line, sigma=2.0 / step, axis=0, mode="nearest")
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    length = arc[-1]

    # A hand-held scope: roughly constant speed with a gentle surge, a small lateral sway.
    tau = np.linspace(0.0, 1.0, n_frames)
    surge_f, surge_a = rng.uniform(1.5, 2.5), rng.uniform(0.2, 0.35)
    s = length * (tau + surge_a * np.sin(2 * np.pi * surge_f * tau) / (2 * np.pi * surge_f))
    s = np.clip(s, 0.0, length)
    centres = np.stack([np.interp(s, arc, line[:, k]) for k in range(3)], 1)
    tangent = np.gradient(line, axis=0)
    tangent = ndimage.gaussian_filter1d(tangent, sigma=3.0 / step, axis=0, mode="nearest")
    tangent = np.stack([np.interp(s, arc, tangent[:, k]) for k in range(3)], 1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    side1 = np.cross(tangent, _any_perpendicular(tangent[0]))
    side1 -= np.einsum("ij,ij->i", side1, tangent)[:, None] * tangent
    side1 /= np.linalg.norm(side1, axis=1, keepdims=True)
    side2 = np.cross(tangent, side1)
    sway_f = rng.uniform(1.5, 3.0, size=2)
    sway_p = rng.uniform(0.0, 2 * np.pi, size=2)
    sway_a = min(0.6, 0.1 * length)
    centres += sway_a * (np.sin(2 * np.pi * sway_f[0] * tau + sway_p[0])[:, None] * side1
                         + np.sin(2 * np.pi * sway_f[1] * tau + sway_p[1])[:, None] * side2)

    def clear_at(pts):
        return sample(clear, pts)

    def uphill_at(pts):
        return np.stack([sample(grad[k], pts) for k in range(3)], 1)[:, ::-1]  # zyx -> xyz

    centres = _push_to_clearance(centres, clear_at, uphill_at, clearance_mm, spacing_mm)
    final = clear_at(centres)
    inside_box = np.all((centres - sub_origin) / spacing_mm >= 0, axis=1) & np.all(
        (centres - sub_origin) / spacing_mm <= np.array(air_sub.shape[::-1]) - 1, axis=1)
    if not inside_box.all() or final.min() <= 0.0:
        raise VictError(f"the scope path leaves the air of the volume (closest approach "
                        f"{final.min():.2f} mm); move the waypoints into the cavity")
    if final.min() < clearance_mm - 1e-3:
        log.warning("scope path comes within %.2f mm of tissue (clearance asked: %.2f mm): the cavity "
                    "is narrower than the scope there", final.min(), clearance_mm)

    # Viewing direction: along the path, turned halfway towards the nearest target.
    look = tangent.copy()
    if len(targets):
        to_t = targets[None, :, :] - centres[:, None, :]
        dist_t = np.linalg.norm(to_t, axis=2)
        w = np.exp(-(dist_t - dist_t.min(1, keepdims=True)) / 5.0)  # soft nearest, no jumps
        aim = np.einsum("nt,ntk->nk", w, to_t / np.maximum(dist_t, 1e-6)[..., None])
        aim /= np.linalg.norm(aim, axis=1, keepdims=True) + 1e-12
        blend = look + aim
        ok = np.linalg.norm(blend, axis=1) > 0.3
        look[ok] = blend[ok]
    look = ndimage.gaussian_filter1d(look, sigma=max(1.0, n_frames / 40), axis=0, mode="nearest")
    look /= np.linalg.norm(look, axis=1, keepdims=True)

    # Image "down" starts as LPS inferior (-z, superior up on screen) and is carried along
    # by parallel transport, so it never flips; then a small smooth roll of the scope.
    down = np.array([0.0, 0.0, -1.0])
    if abs(down @ look[0]) > 0.9:
        down = np.array([0.0, 1.0, 0.0])
    roll_a = np.radians(rng.uniform(4.0, 8.0))
    roll_f, roll_p = rng.uniform(0.5, 1.5), rng.uniform(0.0, 2 * np.pi)
    roll = roll_a * np.sin(2 * np.pi * roll_f * tau + roll_p)
    rot = np.empty((n_frames, 3, 3))
    for i in range(n_frames):
        z = look[i]
        y = down - (down @ z) * z
        y /= np.linalg.norm(y)
        down = y
        x = np.cross(y, z)
        c, sn = np.cos(roll[i]), np.sin(roll[i])
        rot[i] = np.stack([c * x + sn * y, -sn * x + c * y, z])
    return centres, rot


def _any_perpendicular(v):
    a = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return a - (a @ v) * v


_PUSH_STEPS = 200
"""Most steps of each pass of :func:`_push_to_clearance`: a step moves a point at most a quarter voxel, so a pass
can move it 50 voxels (25 mm at 0.5 mm); it ends earlier once every point has its clearance."""


def _push_to_clearance(centres, clear_at, uphill_at, clearance_mm, spacing_mm):
    """Move centres up the distance field until each has ``clearance_mm``, keeping the path smooth."""
    pts = centres.copy()
    for _ in range(4):
        for _ in range(_PUSH_STEPS):
            deficit = clearance_mm + 0.05 - clear_at(pts)
            bad = deficit > 0
            if not bad.any():
                break
            g = uphill_at(pts[bad])
            g /= np.linalg.norm(g, axis=1, keepdims=True) + 1e-9
            pts[bad] += np.minimum(deficit[bad], 0.25 * spacing_mm)[:, None] * g
        # Smooth the correction so that the path bends gently around a bump, and keep a
        # smoothed point only where it is no worse than the pushed one.
        smoothed = centres + ndimage.gaussian_filter1d(pts - centres, sigma=1.5, axis=0, mode="nearest")
        if clear_at(smoothed).min() >= clearance_mm:
            return smoothed
        pts = np.where((clear_at(smoothed) >= np.minimum(clear_at(pts), clearance_mm))[:, None], smoothed, pts)
    return pts


# Each look's texture octaves, in two groups: each group is one periodic noise volume with a
# channel per octave, sampled at the group's voxel size (so one set of trilinear weights
# serves all its channels). Values are (voxel size mm, {octave: wavelength mm}); the
# periods (128 voxels: 32 mm and 6.4 mm) are well above the wavelengths. The first group is
# sampled per mesh vertex, the second per pixel. Textured: octaves down to 0.2 mm keep
# detail in view when the scope is 2 mm from a wall. Realistic: colour tone, a vessel network
# the patches where vessels show and the liquid film's ripples; capillaries and a faint grain.
_LOOK_GROUPS = {
    "textured": ((0.25, {"blotch": 9.0, "vessel": 5.0}),
                 (0.05, {"capillary": 1.8, "mid": 0.9, "high": 0.4, "fine": 0.2})),
    "realistic": ((0.25, {"tone": 9.0, "vessel": 5.0, "patch": 12.0, "wet": 3.0}),
                  (0.05, {"capillary": 1.8, "grain": 0.4})),
}


@functools.lru_cache(maxsize=4)
def _texture(texture_seed: int, look: str = "textured"):
    """Per group of ``look``: (noise [n^3, C] float32, rotation 3x3, offset (3,), voxel mm) for ``texture_seed``.

    Each channel is white noise band-passed in the Fourier domain around its octave's
    wavelength (so it tiles seamlessly) and scaled to unit variance; a random rotation and
    offset per group keep the lattice axes and the two groups' periods unrelated.
    """
    n = _NOISE_SIZE
    rng = np.random.default_rng(np.random.SeedSequence([texture_seed, 0x6D75636F]))
    f = np.fft.fftfreq(n).astype(np.float32)
    fr = np.fft.rfftfreq(n).astype(np.float32)
    rad = np.sqrt(f[:, None, None] ** 2 + f[None, :, None] ** 2 + fr[None, None, :] ** 2)
    groups = []
    for voxel_mm, octaves in _LOOK_GROUPS[look]:
        chans = []
        for wavelength in octaves.values():
            f0 = voxel_mm / wavelength  # cycles per voxel
            band = np.exp(-0.5 * ((rad - f0) / (0.35 * f0)) ** 2)
            white = rng.standard_normal((n, n, n), dtype=np.float32)
            chan = scipy.fft.irfftn(scipy.fft.rfftn(white) * band, s=(n, n, n), axes=(0, 1, 2))
            chans.append(chan / chan.std())
        q = rng.standard_normal(4)
        a, b, c, d = q / np.linalg.norm(q)
        rot = np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                        [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
                        [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]])
        flat = np.ascontiguousarray(np.stack(chans, -1).reshape(n ** 3, len(chans)))
        groups.append((flat, rot, rng.uniform(0, n, 3), voxel_mm))
    return tuple(groups)


def _sample_periodic(flat: np.ndarray, qt: np.ndarray) -> np.ndarray:
    """Trilinear sample of a periodic [n^3, C] volume at voxel coordinates qt (3, P); returns (P, C).

    n is a power of two, so the wrap-around is a bit mask (much faster than map_coordinates'
    grid-wrap mode, which dominated the frame time).
    """
    n = _NOISE_SIZE
    shift = n.bit_length() - 1
    fl = np.floor(qt)
    w1 = (qt - fl).astype(np.float32)
    w0 = 1.0 - w1
    i0 = (fl.astype(np.int64) & (n - 1)).astype(np.int32)
    i1 = (i0 + 1) & (n - 1)
    i0[0] <<= 2 * shift
    i1[0] <<= 2 * shift
    i0[1] <<= shift
    i1[1] <<= shift
    out = np.zeros((qt.shape[1], flat.shape[1]), dtype=np.float32)
    for iz, wz in ((i0[0], w0[0]), (i1[0], w1[0])):
        for iy, wy in ((i0[1], w0[1]), (i1[1], w1[1])):
            base, wzy = iz + iy, wz * wy
            for ix, wx in ((i0[2], w0[2]), (i1[2], w1[2])):
                term = np.take(flat, base + ix, axis=0)
                term *= (wzy * wx)[:, None]
                out += term
    return out


def _affine_t(pts: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A @ pts.T + b[:, None]) for (P, 3) points, as (3, P); written out because a BLAS call on
    such thin matrices costs more in thread start-up than the arithmetic."""
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    return np.stack([A[k, 0] * x + A[k, 1] * y + A[k, 2] * z + b[k] for k in range(3)])


def _sample_group(pts_lps: np.ndarray, group) -> np.ndarray:
    """The octaves of one texture group (an item of :func:`_texture`) at world points (P, 3), LPS mm; (P, C) float32."""
    flat, rot, offset, voxel_mm = group
    return _sample_periodic(flat, _affine_t(pts_lps, rot / voxel_mm, offset))


def _mucosa_albedo(pts_lps: np.ndarray, texture, *, smooth: np.ndarray, pixel_mm: np.ndarray) -> np.ndarray:
    """Solid mucosa albedo (P, 3) float32 in [0, 1] at world points ``pts_lps`` (P, 3), LPS mm.

    Pale-to-deep pink blotches, a network of dark red vessels and capillaries (thin bands
    around the zero set of band-limited noise, which cuts any surface in curves), and sharp
    cell-like mid/high-frequency detail (noise through a steep tanh) that SIFT can key on.
    ``smooth`` (P, 2) holds the first group's octaves (blotch, vessel) at the points, already
    interpolated from the mesh vertices; the fine group is sampled here. ``pixel_mm`` (the
    footprint of a pixel at each point, mm) fades octaves finer than about four pixels.
    """
    val, lod = _octaves(pts_lps, texture, smooth, pixel_mm, "textured")
    pale = np.array([0.92, 0.52, 0.46], dtype=np.float32)
    deep = np.array([0.78, 0.27, 0.25], dtype=np.float32)
    vessel_rgb = np.array([0.45, 0.05, 0.08], dtype=np.float32)
    m = 1.0 / (1.0 + np.exp(-1.8 * val["blotch"]))
    albedo = pale * (1.0 - m[:, None]) + deep * m[:, None]
    vessel = 0.8 * np.exp(-(val["vessel"] / 0.2) ** 2)
    vessel = np.maximum(vessel, 0.6 * np.exp(-(val["capillary"] / 0.25) ** 2) * lod("capillary"))
    albedo = albedo * (1.0 - vessel[:, None]) + vessel_rgb * vessel[:, None]
    detail = (0.5 * np.tanh(2.5 * val["mid"]) * lod("mid") + 0.4 * np.tanh(2.5 * val["high"]) * lod("high")
              + 0.35 * np.tanh(2.5 * val["fine"]) * lod("fine"))
    albedo *= (1.0 + 0.35 * detail)[:, None]
    return np.clip(albedo, 0.0, 1.0)


def _octaves(pts_lps, texture, smooth, pixel_mm, look):
    """Every octave of ``look`` at the points by name, and ``lod(name)``: its weight in [0, 1].

    Octaves finer than about four pixels (``pixel_mm``: the footprint of a pixel at each
    point, mm) fade out, a cheap mip-map that stops far walls from aliasing into flicker.
    """
    groups = _LOOK_GROUPS[look]
    fine = _sample_group(pts_lps, texture[1])
    val = {name: smooth[:, k] for k, name in enumerate(groups[0][1])}
    val.update({name: fine[:, k] for k, name in enumerate(groups[1][1])})
    wavelengths = {name: w for _, octaves in groups for name, w in octaves.items()}

    def lod(name):
        return np.clip(wavelengths[name] / (4.0 * pixel_mm) - 0.5, 0.0, 1.0).astype(np.float32)

    return val, lod


def _mucosa_albedo_realistic(pts_lps: np.ndarray, texture, *, smooth: np.ndarray,
                             pixel_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Realistic mucosa albedo (P, 3) float32 in [0, 1] and the liquid film's ripple (P,) at world points.

    Smooth pink mucosa whose tone varies over centimetres; a vessel network (thin bands
    around the zero set of band-limited noise) that shows only in scattered patches, as
    submucosal vessels do, with fainter capillaries in the same patches; and a faint grain.
    ``smooth`` (P, 4) holds the first group's octaves (tone, vessel, patch, wet) interpolated from
    the mesh vertices; ``pixel_mm`` fades octaves finer than about four pixels.
    """
    val, lod = _octaves(pts_lps, texture, smooth, pixel_mm, "realistic")
    m = 1.0 / (1.0 + np.exp(-1.5 * val["tone"]))
    albedo = _PALE * (1.0 - m[:, None]) + _DEEP * m[:, None]
    show = 1.0 / (1.0 + np.exp(-4.0 * (val["patch"] - _VESSEL_PATCH)))
    vessel = _VESSEL * np.exp(-(val["vessel"] / 0.12) ** 2)
    vessel = np.maximum(vessel, _CAPILLARY * np.exp(-(val["capillary"] / 0.15) ** 2) * lod("capillary"))
    vessel *= show
    albedo = albedo * (1.0 - vessel[:, None]) + _VESSEL_RGB * vessel[:, None]
    albedo *= (1.0 + _GRAIN * np.tanh(2.0 * val["grain"]) * lod("grain"))[:, None]
    return np.clip(albedo, 0.0, 1.0), val["wet"] * lod("wet")


_CRF = 14
"""libx264's constant quality of :func:`write_mp4`: visually lossless, so SIFT keypoints survive the compression."""


def write_mp4(frames: np.ndarray, path: str | os.PathLike, *, fps: float) -> None:
    """Write uint8 RGB frames [N, H, W, 3] as an H.264 mp4, atomically.

    Uses imageio-ffmpeg's bundled ffmpeg: libx264, yuv420p (plays everywhere), constant
    quality ``_CRF``. Width and height must be even (yuv420p halves the chroma planes).
    """
    import imageio_ffmpeg

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[3] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [N, H, W, 3], got {frames.dtype} {frames.shape}")
    n, h, w, _ = frames.shape
    if w % 2 or h % 2:
        raise ValueError(f"H.264 yuv420p needs even width and height, got {w} x {h}")
    with atomic_file(path) as tmp:
        writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, codec="libx264", quality=None,
                                             pix_fmt_out="yuv420p", macro_block_size=2,
                                             output_params=["-crf", str(_CRF), "-preset", "medium"])
        writer.send(None)
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
        writer.close()


def read_mp4(path: str | os.PathLike) -> np.ndarray:
    """Decode a video into uint8 RGB frames [N, H, W, 3] (imageio-ffmpeg)."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3) for buf in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)


def tube_cavity(*, spacing_mm: float = 0.5, seed: int = 0) -> TubeScene:
    """A curved tube of air (radius about 5 mm, 60 mm long) with bumps on its wall.

    A small stand-in for a nasal passage: tests and benchmarks use it when no phantom is
    at hand. The tube runs along LPS +y (posterior, as a scope enters the nose), waving in
    x and z; its wall carries random Gaussian bumps up to 1.5 mm high.
    """
    rng = np.random.default_rng(seed)
    ext = np.array([30.0, 70.0, 30.0])  # x, y, z extent in mm
    shape = tuple(int(round(e / spacing_mm)) + 1 for e in ext[::-1])  # z, y, x
    origin = np.array([-15.0, 0.0, -15.0])
    z, y, x = (np.arange(m) * spacing_mm + origin[k] for m, k in zip(shape, (2, 1, 0), strict=True))
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")

    def centre(yv):
        return 3.0 * np.sin(yv / 14.0), 2.0 * np.sin(yv / 19.0 + 1.0)

    cx, cz = centre(yy)
    dx, dz = xx - cx, zz - cz
    r = np.hypot(dx, dz)
    ang = np.arctan2(dz, dx)
    # Round ends: the radius shrinks to nothing over the first and last 5 mm.
    ends = np.clip(np.minimum(yy - 1.0, 69.0 - yy) / 5.0, 0.0, 1.0)
    radius = (5.0 + 0.8 * np.sin(yy / 9.0)) * np.sqrt(ends * (2.0 - ends))
    for _ in range(25):
        yb, ab = rng.uniform(0.0, 70.0), rng.uniform(-np.pi, np.pi)
        dang = np.angle(np.exp(1j * (ang - ab)))
        radius -= rng.uniform(0.6, 1.5) * np.exp(-((yy - yb) ** 2 / 8.0 + dang ** 2 / 0.3))
    # Fraction of air: a one-voxel linear ramp across the wall, so the 0.5 level is the wall.
    air = np.clip(0.5 + (radius - r) / spacing_mm, 0.0, 1.0).astype(np.float32)
    wy = np.linspace(6.0, 58.0, 8)
    wx, wz = centre(wy)
    waypoints = np.stack([wx + rng.normal(0, 0.3, 8), wy, wz + rng.normal(0, 0.3, 8)], 1)
    ty = np.array([40.0, 66.0])
    tx, tz = centre(ty)
    targets = np.stack([tx + np.array([4.0, 0.0]), ty, tz + np.array([0.0, 1.0])], 1)
    return TubeScene(air_fraction=air, origin_lps=origin, spacing_mm=spacing_mm, waypoints_lps=waypoints,
                     targets_lps=targets)
