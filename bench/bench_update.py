"""Benchmark: the viCT update on a 512 x 512 x 300 pCT (docs/design.md §10).

Targets: update compute under 0.5 s; at least 10x faster than the plain whole-volume rule
(:func:`reference_update_volume`, also the tests' reference); under 5 s wall from DICOM in to DICOM out.
Input: a synthetic head (soft tissue, a bony shell, an air cavity, noise) at 0.45 x 0.45 x 0.8 mm and a
reconstructed-surface mesh of about 60k vertices over a 40 mm region in one corner, as a sinus cavity is.

The I/O floor: SimpleITK reading the same pCT series and writing it again (bench/sitk_dicom_floor.py), run as
a command beside the ``vict update`` command in the same run, alternately: paper mode, occlusion mode with the
free space of depth maps that the registered cameras record (rendered from the mesh 80 wide and brought to
the frames' 320 x 240, as the NeRF stage writes them; the study's way), and occlusion mode with rays cast on
the mesh (``--free-space mesh``); target: the command at most 1.5x the floor (issue 15).

Usage: ``python bench/bench_update.py [--repeats N] [--commands-only]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import peak_rss_mb, row, timer, write  # noqa: E402

from vict.update import UpdateConfig  # noqa: E402
from vict.update_reference import reference_update_volume  # noqa: E402

_STUDY = UpdateConfig()

SHAPE_ZYX = (300, 512, 512)
SPACING_XYZ = (0.45, 0.45, 0.8)


def camera_poses(centres: np.ndarray, target: np.ndarray, *, size: tuple[int, int] = (320, 240),
                 focal: float = 160.0) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``(cam_from_world, K, width, height)``: OpenCV pinhole cameras at ``centres`` looking at ``target``
    (a 90 x 74 degree field of view at the default size)."""
    width, height = size
    poses = np.tile(np.eye(4), (len(centres), 1, 1))
    for pose, c in zip(poses, centres):
        z = (target - c) / np.linalg.norm(target - c)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        R = np.vstack([x, np.cross(z, x), z])
        pose[:3, :3], pose[:3, 3] = R, -R @ c
    K = np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    return poses, K, width, height


def synthetic_case(seed: int = 0):
    """pCT (int16, [z, y, x]), geometry, and a cavity mesh with its origin and camera path (LPS mm)."""
    from skimage import measure

    rng = np.random.default_rng(seed)
    spacing = np.array(SPACING_XYZ)
    origin = np.array([-115.0, -115.0, -120.0])
    direction = np.eye(3)
    nz, ny, nx = SHAPE_ZYX
    x = origin[0] + spacing[0] * np.arange(nx)
    y = origin[1] + spacing[1] * np.arange(ny)
    z = origin[2] + spacing[2] * np.arange(nz)
    r2 = (z[:, None, None] / 105.0) ** 2 + (y[None, :, None] / 100.0) ** 2 + (x[None, None, :] / 90.0) ** 2
    hu = np.full(SHAPE_ZYX, -1000, np.int16)
    hu[r2 < 1.0] = 1200  # bone shell
    hu[r2 < 0.94] = 40  # soft tissue
    sinus_c = np.array([-45.0, -40.0, 10.0])  # a sinus in one corner of the head
    s2 = (((z[:, None, None] - sinus_c[2]) / 14.0) ** 2 + ((y[None, :, None] - sinus_c[1]) / 16.0) ** 2
          + ((x[None, None, :] - sinus_c[0]) / 12.0) ** 2)
    hu[(s2 < 1.0) & (s2 >= 0.8)] = 900  # its bony wall
    hu[s2 < 0.8] = -1000  # its air
    hu += rng.integers(-20, 21, size=SHAPE_ZYX, dtype=np.int16)

    # The resected cavity as the reconstruction sees it: a lumpy blob ~40 mm across around the sinus.
    h = 0.35
    g = np.arange(-24.0, 24.0 + h / 2, h)
    gz, gy, gx = np.meshgrid(g, g, g, indexing="ij", sparse=True)
    rho = np.sqrt((gx / 19.0) ** 2 + (gy / 17.0) ** 2 + (gz / 15.0) ** 2)
    lumps = 0.06 * np.sin(gx / 3.1) * np.sin(gy / 2.7 + 1.0) * np.cos(gz / 3.7)
    verts_zyx, faces, _, _ = measure.marching_cubes(rho - lumps, level=1.0, spacing=(h, h, h))
    vertices = verts_zyx[:, ::-1] + (sinus_c - 24.0)
    cavity_origin = sinus_c + np.array([6.0, 5.0, 0.0])
    t = np.linspace(0, 1, 60)[:, None]
    cameras = sinus_c + np.array([12.0, 8.0, -4.0]) * (1 - t) + np.array([-8.0, -6.0, 4.0]) * t
    return hu, origin, spacing, direction, vertices, faces.astype(np.int64), cavity_origin, cameras


def _files_run(pct_dir: str, work: str, repeats: int, profile: bool) -> dict:
    """DICOM in to DICOM out, in a process started before the benchmark allocated, so that its peak
    memory is its own (Linux keeps a parent's peak RSS across fork and exec)."""
    import cProfile
    import io
    import pstats

    from vict.io import read_ct, write_ct_dicom
    from vict.update import update_ct_files

    def once(k: int) -> dict:
        start = time.perf_counter()
        rep = update_ct_files(pct_dir, Path(work) / f"vict{k}", meshes=[Path(work) / "recon.stl"],
                              cameras=[Path(work) / "cameras.fcsv"])  # the study's: the recorded depth maps
        rep["wall_s"] = time.perf_counter() - start
        return rep

    reports = [once(k) for k in range(repeats)]
    peak = peak_rss_mb()
    ct = read_ct(pct_dir)
    start = time.perf_counter()
    write_ct_dicom(ct, Path(work) / "plain", description="no source")
    plain_s = time.perf_counter() - start
    text = None
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        once(repeats)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(25)
        text = buf.getvalue()
    return {"reports": reports, "peak_mb": peak, "plain_dicom_write_s": plain_s, "profile": text}


def _command_runs(work: Path, repeats: int, before: Path | None
                  ) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall and CPU (user + system) seconds of the SimpleITK floor and of ``vict update`` in both modes (and
    of the ``before`` source tree's, if given), run alternately so that a change in the machine's load
    reaches them all alike."""
    import os
    import resource

    floor = [sys.executable, str(Path(__file__).with_name("sitk_dicom_floor.py")), str(work / "pct"),
             str(work / "sitk_out")]
    def update(mode: str, tag: str, *more: str) -> list[str]:
        return [sys.executable, "-m", "vict.cli", "-q", "update", str(work / "pct"), str(work / f"cmd_{tag}"),
                "--mesh", str(work / "recon.stl"), "--cameras", str(work / "cameras.fcsv"), "--mode", mode, *more]

    commands = {"floor": floor, **{mode: update(mode, mode) for mode in ("paper", "occlusion")},
                "occlusion mesh": update("occlusion", "occlusion_mesh", "--free-space", "mesh")}
    if before is not None:
        commands.update({f"{mode} before": update(mode, f"{mode}_before") for mode in ("paper", "occlusion")})
    # cwd: the work folder, so that `python -m` finds vict installed, or in PYTHONPATH for `before`
    env = {name: dict(os.environ, PYTHONPATH=str(before)) if name.endswith("before") else None
           for name in commands}
    walls: dict[str, list[float]] = {name: [] for name in commands}
    cpus: dict[str, list[float]] = {name: [] for name in commands}

    def children_cpu() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    for _ in range(repeats):
        for name, cmd in commands.items():
            cpu, start = children_cpu(), time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=work, env=env[name])
            walls[name].append(time.perf_counter() - start)
            cpus[name].append(children_cpu() - cpu)
    return walls, cpus


def _command_rows(work: Path, repeats: int, reference: Path | None, before: Path | None = None) -> list[dict]:
    from vict.io import read_ct

    walls, cpus = _command_runs(work, repeats, before)
    floor, floor_cpu = statistics.median(walls["floor"]), statistics.median(cpus["floor"])
    rows = [row("SimpleITK DICOM read + write (I/O floor)", round(floor, 2), "s",
                note=f"median of {repeats}, command incl. Python start and import (bench/sitk_dicom_floor.py); "
                     f"runs s: {', '.join(f'{w:.2f}' for w in walls['floor'])}; CPU {floor_cpu:.2f} s")]
    labels = {"occlusion": "occlusion (depth maps, the study's)", "occlusion mesh": "occlusion --free-space mesh"}
    for mode in [m for m in ("paper", "occlusion", "occlusion mesh", "paper before", "occlusion before") if m in walls]:
        wall, cpu = statistics.median(walls[mode]), statistics.median(cpus[mode])
        same = ""
        if reference is not None and mode == "occlusion":
            same = f"; viCT pixels equal to update_ct_files': " \
                   f"{bool(np.array_equal(read_ct(work / 'cmd_occlusion').hu, read_ct(reference).hu))}"
        label = labels.get(mode, mode)
        if mode.endswith("before"):
            plain = mode.split()[0]
            equal = np.array_equal(read_ct(work / f"cmd_{plain}_before").hu, read_ct(work / f"cmd_{plain}").hu)
            same = f"; {before}; viCT pixels equal to this tree's: {bool(equal)}"
            label = f"{plain} (before)"
        rows.append(row(f"vict update --mode {label} (command)", round(wall, 2), "s",
                        note=f"median of {repeats}, DICOM in -> DICOM + 2 nrrd masks out; runs s: "
                             f"{', '.join(f'{w:.2f}' for w in walls[mode])}; CPU {cpu:.2f} s{same}"))
        rows.append(row(f"vict update --mode {label} / I/O floor", round(wall / floor, 2), "x", target=1.5,
                        note=f"wall medians of the same run; CPU seconds {cpu / floor_cpu:.2f}x"))
    return rows


def depth_maps(vertices, faces, poses: np.ndarray, K: np.ndarray, width: int, height: int,
               render_width: int = 80) -> np.ndarray:
    """(K, height, width) z-depth (mm, float32, NaN where a ray misses) of the mesh seen by the cameras, as the
    NeRF stage writes its maps: rendered ``render_width`` wide (its training width) and brought to the frames'
    size by nearest neighbour."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32)))
    w, h = render_width, round(height * render_width / width)
    Ks = np.diag([w / width, h / height, 1.0]) @ K
    out = np.array([scene.cast_rays(o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(Ks), o3d.core.Tensor(T), w, h))["t_hit"].numpy() for T in poses])  # z = 1 rays: z-depth
    rows = (np.arange(height) * h // height)[:, None]
    cols = (np.arange(width) * w // width)[None, :]
    return np.where(np.isfinite(out), out, np.nan).astype(np.float32)[:, rows, cols]


def _write_inputs(work: Path, hu, origin, spacing, direction, vertices, faces, cavity_origin, cameras) -> None:
    """pct/ (DICOM), recon.stl, cameras.fcsv, nerf/depth.npz (as `vict nerf` writes it) and
    registered_cameras.json recording it (occlusion mode, as `vict register` writes them) in ``work``."""
    import trimesh

    from vict.io import CT, Markups, write_ct_dicom, write_fcsv, write_stl

    write_ct_dicom(CT(hu=hu, spacing=tuple(spacing), origin=tuple(origin), direction=direction), work / "pct",
                   description="synthetic pCT")
    write_stl(trimesh.Trimesh(vertices=vertices, faces=faces, process=False), work / "recon.stl")
    write_fcsv(Markups(labels=["origin", *[f"cam{k:03d}" for k in range(len(cameras))]],
                       points_lps=np.vstack([cavity_origin, cameras])), work / "cameras.fcsv")
    poses, K, width, height = camera_poses(cameras, cameras[-1] + 10 * (cameras[-1] - cameras[0]))
    depth = depth_maps(vertices, faces, poses, K, width, height)
    (work / "nerf").mkdir()
    extra = {name: np.zeros_like(depth) for name in ("depth_nerf", "depth_stereo", "spread", "opacity")}
    np.savez_compressed(work / "nerf" / "depth.npz", names=np.array([f"cam{k:03d}" for k in range(len(poses))]),
                        depth=depth, valid=np.isfinite(depth), **extra)
    (work / "registered_cameras.json").write_text(json.dumps(
        {"units": "mm", "width": width, "height": height, "K": K.tolist(), "depth_maps": "nerf/depth.npz",
         "depth_scale": 1.0,
         "frames": [{"name": f"cam{k:03d}", "cam_from_world": p.tolist()} for k, p in enumerate(poses)]}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="also profile one DICOM-to-DICOM run")
    parser.add_argument("--commands-only", action="store_true",
                        help="only the I/O floor and the `vict update` commands (no result file written)")
    parser.add_argument("--before", type=Path, metavar="SRC",
                        help="with --commands-only: also time the `vict update` of this source tree (a folder "
                             "holding vict/, e.g. `git archive REV vict | tar -x -C SRC`), alternately")
    args = parser.parse_args()
    if args.commands_only:
        with tempfile.TemporaryDirectory() as work:
            _write_inputs(Path(work), *synthetic_case())
            rows = _command_rows(Path(work), max(1, args.repeats), None,
                                 args.before.resolve() if args.before else None)
            print(json.dumps(rows, indent=2))
        return
    # Started now, before the benchmark allocates anything (see _files_run).
    pool = multiprocessing.get_context("spawn").Pool(1)

    from vict.update import update_volume

    hu, origin, spacing, direction, vertices, faces, cavity_origin, cameras = synthetic_case()
    geometry = dict(origin_xyz=origin, spacing_xyz=spacing, direction=direction)
    rows = []

    fast, results = [], None
    for _ in range(args.repeats):
        with timer() as t:
            results = update_volume(hu, **geometry, meshes_vertices_lps=[vertices], origins_lps=[cavity_origin],
                                    mode="paper")
        fast.append(t())
    fast_s = statistics.median(fast)
    st = results.stats
    z0, z1, y0, y1, x0, x1 = results.roi_bbox
    phases = ", ".join(f"{k[:-2]} {v:.3f}" for k, v in st["timings"].items() if k != "total_s")
    rows.append(row("update compute (paper mode)", round(fast_s, 3), "s", target=0.5,
                    note=f"median of {args.repeats} (min {min(fast):.3f}); {st['n_rays']} rays, "
                         f"{st['n_samples'] / 1e6:.1f} M samples, ROI {z1 - z0}x{y1 - y0}x{x1 - x0} of "
                         f"{'x'.join(map(str, hu.shape))} [z,y,x]; last run s: {phases}"))

    slow = []
    ref_hu = ref_mrec = None
    for _ in range(max(1, min(2, args.repeats))):
        with timer() as t:
            ref_hu, ref_mrec = reference_update_volume(hu, **geometry, meshes_vertices_lps=[vertices],
                                                       origins_lps=[cavity_origin])
        slow.append(t())
    slow_s = statistics.median(slow)
    same = bool(np.array_equal(ref_hu, results.hu) and np.array_equal(ref_mrec, results.m_rec))
    rows.append(row("whole-volume baseline", round(slow_s, 3), "s",
                    note=f"median of {len(slow)}; plain rule on the full grid; identical output: {same}"))
    rows.append(row("speed-up vs whole volume", round(slow_s / fast_s, 1), "x", target=10,
                    note="baseline / ROI-box compute, same run"))
    rows.append(row("removed tissue", round(st["removed_ml"], 2), "mL", note=f"{st['removed_voxels']} voxels"))
    del ref_hu, ref_mrec

    poses = camera_poses(cameras, cameras[-1] + 10 * (cameras[-1] - cameras[0]))  # looking along the path
    maps = depth_maps(vertices, faces, *poses)
    for source, extra in (("rays on the mesh", {}), ("depth maps, the study's", {"depth_maps": [maps]})):
        occ, occ_stats = [], None
        for _ in range(max(1, min(3, args.repeats))):
            with timer() as t:
                occ_stats = update_volume(hu, **geometry, meshes_vertices_lps=[vertices], mode="occlusion",
                                          meshes_faces=[faces], camera_poses=[poses], **extra).stats
            occ.append(t())
        rows.append(row(f"update compute (occlusion mode, {source})", round(statistics.median(occ), 3), "s",
                        note=f"median of {len(occ)}; {occ_stats['n_cameras_used']} of {len(cameras)} cameras, "
                             f"{occ_stats['n_pixel_rays']} pixel rays, {occ_stats['n_free_rays']} carved, "
                             f"ray casting / depth lookup {occ_stats['timings']['raycast_s']:.3f} s, "
                             f"{occ_stats['removed_ml']:.2f} mL removed"))

    with tempfile.TemporaryDirectory() as work:
        _write_inputs(Path(work), hu, origin, spacing, direction, vertices, faces, cavity_origin, cameras)
        del hu
        n_files = max(1, min(3, args.repeats))
        out = pool.apply(_files_run, (str(Path(work) / "pct"), work, n_files, args.profile))
        pool.close()
        command_rows = _command_rows(Path(work), max(1, min(5, args.repeats)), Path(work) / "vict0")
    walls = [r["wall_s"] for r in out["reports"]]
    mid = out["reports"][int(np.argsort(walls)[len(walls) // 2])]["timings"]
    rows.append(row("DICOM in -> DICOM out (update_ct_files)", round(statistics.median(walls), 2), "s",
                    target=5.0, note=f"median of {len(walls)}; read_ct {mid['read_ct_s']:.2f} s, other inputs "
                                     f"{mid['read_s'] - mid['read_ct_s']:.2f} s, compute {mid['compute_s']:.2f} s, "
                                     f"write DICOM {mid['write_dicom_s']:.2f} s, write 2 nrrd masks "
                                     f"{mid['write_masks_s']:.2f} s"))
    rows.append(row("write_ct_dicom without source (same volume)", round(out["plain_dicom_write_s"], 2), "s",
                    note="no ReferencedSeriesSequence: shows the cost of listing every pCT instance in "
                         "every slice when source= is a DICOM pCT"))
    rows.extend(command_rows)
    rows.append(row("peak RSS, DICOM in -> DICOM out", round(out["peak_mb"]), "MB",
                    note="own process: read_ct + update + write"))
    rows.append(row("peak RSS, whole benchmark", round(peak_rss_mb()), "MB"))
    if out["profile"]:
        print(out["profile"])
    write("update", rows)


if __name__ == "__main__":
    main()
