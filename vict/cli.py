"""The ``vict`` command: one subcommand per stage of the study (docs/design.md §8).

Each subcommand parses plain arguments and calls one library function, so the
same code runs from Snakemake scripts, tests and the shell. Library modules are
imported inside the handlers: ``vict --help`` must not pay for torch or open3d.

Bad input ends with exit status 2 and one line ``vict: error: <message>``; the
traceback is shown only with ``--debug``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence

from vict import __version__
from vict.errors import VictError

__all__ = ["main", "build_parser"]

log = logging.getLogger("vict")


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line error convention."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        sys.stderr.write(f"vict: error: {self.prog}: {message} (see `{self.prog} --help`)\n")
        raise SystemExit(2)


def _cmd_info(args: argparse.Namespace) -> int:
    from vict.io import describe

    for path in args.paths:
        print(describe(path))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    import json

    from vict.simulate.specimen import simulate_specimen

    summary = simulate_specimen(args.out, seed=args.seed, preset=args.preset, specimen_id=args.id,
                                workers=args.workers, look=args.look)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_sfm(args: argparse.Namespace) -> int:
    from vict.recon.sfm import run_sfm_on_frames

    _print_json(run_sfm_on_frames(args.frames, args.out, intrinsics_path=args.intrinsics, features=args.features,
                                  matching=args.matching, max_features=args.max_features,
                                  min_registered_fraction=args.min_registered_fraction,
                                  mapper_seeds=args.mapper_seeds, global_mapper=args.global_mapper,
                                  flatten_sigma_px=args.flatten_sigma_px, anchor=args.anchor,
                                  final_ba_loss_px=args.final_ba_loss_px, workers=args.workers))
    return 0


def _width(text: str) -> int | str:
    """argparse type of --width: a pixel count or ``auto``."""
    return text if text == "auto" else int(text)


def _print_json(obj) -> None:
    import json

    print(json.dumps(obj, indent=2, default=str))


def _cmd_frames(args: argparse.Namespace) -> int:
    from vict.recon.frames import extract_frames

    _print_json(extract_frames(args.source, args.out, every_n=args.every_n, working_width=args.width,
                               blur_rel_threshold=args.blur, min_frames=args.min_frames))
    return 0


def _cmd_nerf(args: argparse.Namespace) -> int:
    from vict.recon.nerf_stage import run_nerf_stage
    from vict.workflow import nerf_config

    config = nerf_config({"preset": args.preset, "device": args.device, "seed": args.seed,
                          "depth_render_width": args.depth_width})
    _print_json(run_nerf_stage(args.frames, args.sfm, args.out, config=config))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vict.evaluate import evaluate_files

    out = Path(args.out)
    out_json = out / "metrics.json" if out.suffix != ".json" else out
    _print_json(evaluate_files(args.vict, args.gt, args.pct, args.roi, out_json, specimen=args.specimen,
                               interval=args.interval, side=args.side, tau_hu=args.tau_hu,
                               roi_margin_mm=args.roi_margin_mm, register=not args.no_register,
                               gt_series_uid=args.gt_series, pct_series_uid=args.pct_series,
                               ct_registration_json=args.ct_registration))
    return 0


_FUSE_OPTIONS = ("voxel_size", "voxels_across", "sdf_trunc_voxels", "depth_max", "min_observations",
                 "min_component_fraction", "keep_components", "device")


def _cmd_fuse(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vict.recon.fuse import FuseConfig, fuse_depth

    depth = Path(args.depth)
    depth = depth / "depth.npz" if depth.is_dir() else depth
    sfm = Path(args.sfm)
    cameras = sfm / "cameras.json" if sfm.is_dir() else sfm
    _print_json(fuse_depth(depth, cameras, args.out, config=FuseConfig.from_options(
        {k: getattr(args, k) for k in _FUSE_OPTIONS})))
    return 0


def _cmd_register(args: argparse.Namespace) -> int:
    from vict.register import register_files

    _print_json(register_files(args.fixed, args.moving, args.mesh, args.cameras, args.out, mode=args.mode,
                               refine="icp" if args.icp else args.refine, pct=args.pct, automatic=args.automatic,
                               pct_series_uid=args.pct_series))
    return 0


def _cmd_landmarks_template(args: argparse.Namespace) -> int:
    from vict.landmarks import write_landmark_template

    _print_json(write_landmark_template(args.ct_landmarks, args.out, args.side))
    return 0


_UPDATE_OPTIONS = ("mode", "tau_hu", "step_fraction", "dilation_mm", "closing_mm", "fill_holes",
                   "occlusion_max_cameras", "occlusion_pixels", "min_views", "margin_rel", "free_space", "anonymize")


def _cmd_update(args: argparse.Namespace) -> int:
    from vict.update import UpdateConfig, update_ct_files

    if len(args.mesh) != len(args.cameras):
        raise VictError(f"give one --cameras per --mesh (got {len(args.mesh)} meshes, {len(args.cameras)} camera files)")
    if args.depth is not None and len(args.depth) != len(args.mesh):
        raise VictError(f"give one --depth per --mesh (got {len(args.mesh)} meshes, {len(args.depth)} depth files)")
    config = UpdateConfig.from_options({k: getattr(args, k) for k in _UPDATE_OPTIONS})
    _print_json(update_ct_files(args.pct, args.out, meshes=args.mesh, cameras=args.cameras, config=config,
                                series_uid=args.series, depths=args.depth))
    return 0


def _add(sub, name: str, func: Callable[[argparse.Namespace], int], help_: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_, description=help_)
    p.set_defaults(func=func)
    return p


def _parser_info(sub) -> None:
    """Subcommand `vict info`."""
    p = _add(sub, "info", _cmd_info, "describe a CT (DICOM folder, .nrrd, .nii.gz), an FCSV or a mesh")
    p.add_argument("paths", nargs="+", metavar="PATH")


def _parser_simulate(sub) -> None:
    """Subcommand `vict simulate`."""
    p = _add(sub, "simulate", _cmd_simulate, "make a synthetic specimen in the layout of a real one")
    p.add_argument("out", metavar="OUT", help="folder to create (replaced atomically when complete)")
    p.add_argument("--seed", type=int, default=0, help="seed of anatomy, surgery and video (default 0)")
    p.add_argument("--preset", default="default", choices=["default", "tiny"],
                   help="size: default (0.5 mm CT, 960x540 video) or tiny (1 mm, 320x180; for tests)")
    p.add_argument("--look", default=None, choices=["realistic", "textured"],
                   help="video appearance: realistic (field stop, sparse vessels, auto-exposure, motion blur, "
                        "noise; as hard as real endoscopy) or textured (the earlier dense full-frame texture); "
                        "default: the preset's (realistic)")
    p.add_argument("--id", default=None, help="specimen id written into the DICOM identity (default: OUT's name)")
    p.add_argument("--workers", type=int, default=2, help="processes that render the videos (default 2)")


def _parser_sfm(sub) -> None:
    """Subcommand `vict sfm`."""
    p = _add(sub, "sfm", _cmd_sfm, "structure from motion (COLMAP) on a folder of frames; writes OUT/cameras.json")
    p.add_argument("frames", metavar="FRAMES", help="the frames stage's folder (its images/), or a folder of PNG/JPEG")
    p.add_argument("out", metavar="OUT")
    p.add_argument("--intrinsics", metavar="FILE",
                   help="intrinsics.json of the source video (fx, fy, cx, cy, width, height, dist); scaled to the frames")
    from vict.recon.sfm import SfmConfig

    sfm_defaults = SfmConfig()
    p.add_argument("--features", choices=["flow", "sift"], default=sfm_defaults.features,
                   help="flow: optical-flow tracks (low-texture mucosa, real video); sift: COLMAP's SIFT "
                        f"(default {sfm_defaults.features}, as the study)")
    p.add_argument("--matching", choices=["sequential", "exhaustive"], default=sfm_defaults.matching,
                   help=f"SIFT pairs: video neighbours or all pairs (default {sfm_defaults.matching})")
    p.add_argument("--max-features", type=int, default=sfm_defaults.max_features,
                   help=f"flow: corners tracked a frame (default {sfm_defaults.max_features})")
    p.add_argument("--min-registered-fraction", type=float, default=sfm_defaults.min_registered_fraction,
                   help=f"fail below this fraction of registered frames (default {sfm_defaults.min_registered_fraction})")
    p.add_argument("--flatten-sigma", dest="flatten_sigma_px", type=float, default=sfm_defaults.flatten_sigma_px,
                   metavar="PX", help="flow only: divide each frame by its local mean (Gaussian of this sigma) before "
                                      f"tracking, against the tip light's moving shading; 0 = off (default {sfm_defaults.flatten_sigma_px:g})")
    p.add_argument("--anchor", action=argparse.BooleanOptionalAction, default=sfm_defaults.anchor,
                   help="flow only: re-align each tracked point against its track's first patch every frame, so "
                        f"that the flow's errors do not add up (default {sfm_defaults.anchor})")
    p.add_argument("--final-ba-loss", dest="final_ba_loss_px", type=float, default=sfm_defaults.final_ba_loss_px,
                   metavar="PX", help="scale of the Cauchy loss of a last global bundle adjustment of the kept model, "
                                      f"robust to tracks that slid; 0 = none (default {sfm_defaults.final_ba_loss_px:g})")
    p.add_argument("--mapper-seeds", type=int, default=sfm_defaults.mapper_seeds,
                   help="incremental mapper runs; the model the verified pairs agree with best is kept "
                        f"(default {sfm_defaults.mapper_seeds}; 1 = COLMAP's plain pipeline)")
    p.add_argument("--global-mapper", action=argparse.BooleanOptionalAction, default=sfm_defaults.global_mapper,
                   help=f"also run COLMAP's global mapper as a candidate (default {sfm_defaults.global_mapper})")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for the mapper seeds, one thread each; the model is the same for any "
                        "number (default: one per CPU core, at most one per seed)")


def _parser_frames(sub) -> None:
    """Subcommand `vict frames`."""
    p = _add(sub, "frames", _cmd_frames, "keep sharp frames of a video (or image folder), mask highlights and border")
    p.add_argument("source", metavar="VIDEO_OR_DIR")
    p.add_argument("out", metavar="OUT", help="folder for images/, masks/ and frames.json")
    p.add_argument("--every-n", type=int, default=1, help="keep every n-th frame (default 1)")
    p.add_argument("--width", type=_width, default="auto",
                   help="working width in pixels, never upscaled; auto = the source's up to 640 (default auto)")
    p.add_argument("--blur", type=float, default=0.35,
                   help="drop frames sharper than this fraction of the median sharpness only (default 0.35)")
    p.add_argument("--min-frames", type=int, default=8, help="fewest frames to keep (default 8)")


def _parser_nerf(sub) -> None:
    """Subcommand `vict nerf`."""
    p = _add(sub, "nerf", _cmd_nerf, "depth maps by a hash-grid NeRF refined with virtual stereo (OUT/depth.npz)")
    p.add_argument("frames", metavar="FRAMES", help="the frames stage's folder (images/, masks/)")
    p.add_argument("sfm", metavar="SFM", help="the SfM stage's folder (cameras.json)")
    p.add_argument("out", metavar="OUT")
    p.add_argument("--preset", choices=["default", "tiny"], default="default")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                   help="auto: CUDA when torch sees a GPU, else the CPU")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth-width", type=int, default=None, metavar="W",
                   help="render the final depth maps W pixels wide (default: the training width, 80)")


def _parser_evaluate(sub) -> None:
    """Subcommand `vict evaluate`."""
    p = _add(sub, "evaluate", _cmd_evaluate, "compare a viCT with the interval CT inside a side's ROI (metrics.json)")
    p.add_argument("vict", metavar="VICT", help="the viCT (DICOM folder, .nrrd)")
    p.add_argument("gt", metavar="GT", help="the interval CT; registered to the pCT (or the viCT) first")
    p.add_argument("--roi", required=True, metavar="MASK", help="the side's M_rec (.nrrd, the viCT's grid)")
    p.add_argument("out", metavar="OUT", help="metrics.json, or a folder for it")
    p.add_argument("--pct", metavar="PCT", help="the pCT: registration target and the static-navigation baseline")
    p.add_argument("--specimen", default="")
    p.add_argument("--interval", default="")
    p.add_argument("--side", default="")
    from vict.ct_constants import TAU_HU

    p.add_argument("--tau-hu", type=float, default=TAU_HU, help=f"cavity: HU <= tau (default {TAU_HU:g})")
    p.add_argument("--roi-margin-mm", type=float, default=3.0, help="ROI = MASK dilated by this (default 3 mm)")
    p.add_argument("--no-register", action="store_true", help="GT is already in the viCT's grid")
    p.add_argument("--ct-registration", metavar="JSON",
                   help="GT's registration to the pCT as rule register_interval_ct wrote it (default: register here)")
    p.add_argument("--gt-series", metavar="UID", help="SeriesInstanceUID of GT when its folder holds several")
    p.add_argument("--pct-series", metavar="UID", help="SeriesInstanceUID of the pCT when its folder holds several")


def _parser_fuse(sub) -> None:
    """Subcommand `vict fuse`."""
    p = _add(sub, "fuse", _cmd_fuse, "TSDF fusion of depth maps into recon.stl and cameras.fcsv")
    p.add_argument("depth", metavar="DEPTH", help="depth.npz or the NeRF stage's folder holding it")
    p.add_argument("sfm", metavar="CAMERAS",
                   help="cameras.json of the depth maps, or a folder holding it: the NeRF stage's (its poses, "
                        "refined when it refines them) or the SfM stage's")
    p.add_argument("out", metavar="OUT")
    from vict.recon.fuse import FuseConfig

    fus = FuseConfig()  # the study's settings (config.yaml's `fuse`)
    p.add_argument("--voxel-size", type=float, default=fus.voxel_size,
                   help="TSDF voxel in the cameras' units (default: the depth's extent / --voxels-across)")
    p.add_argument("--voxels-across", type=float, default=fus.voxels_across,
                   help=f"automatic voxel: voxels across the depth's robust extent (default {fus.voxels_across:g})")
    p.add_argument("--sdf-trunc-voxels", type=float, default=fus.sdf_trunc_voxels,
                   help=f"TSDF truncation, voxels (default {fus.sdf_trunc_voxels:g})")
    p.add_argument("--depth-max", type=float, default=fus.depth_max,
                   help="depth beyond which pixels are not fused, in the cameras' units (default: no limit)")
    p.add_argument("--min-observations", type=int, default=fus.min_observations,
                   help=f"depth maps that must see a voxel (default {fus.min_observations})")
    p.add_argument("--min-component-fraction", type=float, default=fus.min_component_fraction,
                   help="drop components with fewer faces than this fraction of all (default "
                        f"{fus.min_component_fraction:g})")
    p.add_argument("--keep-components", type=int, default=fus.keep_components,
                   help="keep at most this many components, largest first (default: every one above "
                        "--min-component-fraction)")
    p.add_argument("--device", choices=["CPU:0", "CUDA:0"], default=fus.device,
                   help=f"Open3D device (default {fus.device})")


def _parser_register(sub) -> None:
    """Subcommand `vict register`."""
    p = _add(sub, "register", _cmd_register, "register a reconstruction to the pCT by landmarks (similarity by default)")
    p.add_argument("--fixed", required=True, metavar="CT.fcsv", help="landmarks on the pCT")
    p.add_argument("--moving", metavar="REC.fcsv", help="the same labels placed on the reconstruction")
    p.add_argument("--mesh", required=True, metavar="REC.stl")
    p.add_argument("--cameras", required=True, metavar="CAMERAS.fcsv")
    p.add_argument("out", metavar="OUT")
    p.add_argument("--mode", choices=["similarity", "rigid"], default="similarity",
                   help="similarity (COLMAP has no scale) or rigid for metric reconstructions")
    p.add_argument("--refine", choices=["auto", "none", "robust", "icp"], default="auto",
                   help="after the landmarks, refine on the pCT's surface (needs --pct): robust (anchored by the "
                        "landmarks, guarded) or icp (plain; drifts on changed or distorted surfaces); default "
                        "auto, as the study: robust with --pct, none without")
    p.add_argument("--icp", action="store_true", help="same as --refine icp")
    p.add_argument("--automatic", action="store_true", help="landmark-free: global features then ICP (needs --pct)")
    p.add_argument("--pct", metavar="PCT",
                   help="the pCT: checks the registration against it (landmarks on its walls, cameras in its "
                        "airway); needed for --icp / --automatic")
    p.add_argument("--pct-series", metavar="UID", help="SeriesInstanceUID of the pCT when its folder holds several")


def _parser_landmarks_template(sub) -> None:
    """Subcommand `vict landmarks-template`."""
    p = _add(sub, "landmarks-template", _cmd_landmarks_template,
             "the CT landmarks of one side as unplaced points of a Slicer point list (.mrk.json), to place on "
             "a reconstruction")
    p.add_argument("ct_landmarks", metavar="CT.fcsv", help="landmarks on the pCT (.fcsv or .mrk.json)")
    p.add_argument("out", metavar="OUT.mrk.json",
                   help="the template; load it in Slicer beside recon.stl and place each point")
    p.add_argument("--side", required=True, choices=["L", "R"],
                   help="keep the landmarks of this side (label prefix L_/R_ or 'side L' in the description)")


def _parser_update(sub) -> None:
    """Subcommand `vict update`."""
    p = _add(sub, "update", _cmd_update, "set resected tissue to air: the viCT as a derived DICOM series")
    p.add_argument("pct", metavar="PCT", help="pCT: DICOM folder, .nrrd or .nii.gz (never written)")
    p.add_argument("out", metavar="OUT", help="folder of the viCT DICOM series")
    p.add_argument("--series", metavar="UID", help="SeriesInstanceUID of the pCT when its folder holds several")
    p.add_argument("--mesh", action="append", required=True, metavar="STL",
                   help="registered reconstruction (mm, LPS); repeat for both sides")
    p.add_argument("--cameras", action="append", required=True, metavar="FCSV",
                   help="registered_cameras.fcsv of `vict register`, one per --mesh: occlusion mode reads the "
                        "registered_cameras.json beside it, paper mode its `origin`")
    p.add_argument("--depth", action="append", metavar="NPZ",
                   help="occlusion mode: the depth.npz of `vict nerf`, one per --mesh: carve the free space the "
                        "cameras' depth maps saw, as the study does (default: the maps `vict register` recorded in "
                        "registered_cameras.json; rays cast on the mesh where it recorded none)")
    from vict.update import UpdateConfig

    upd = UpdateConfig()  # the study's settings (config.yaml's `update`)
    p.add_argument("--mode", choices=["paper", "occlusion"], default=upd.mode,
                   help="occlusion: from every camera to the surface it sees; paper: rays from one origin to every "
                        f"vertex (default {upd.mode})")
    p.add_argument("--tau-hu", type=float, default=upd.tau_hu,
                   help=f"tissue: HU > tau (default {upd.tau_hu:g})")
    p.add_argument("--step-fraction", type=float, default=upd.step_fraction,
                   help=f"ray sampling step / smallest voxel size (default {upd.step_fraction:g})")
    p.add_argument("--dilation-mm", type=float, default=upd.dilation_mm,
                   help=f"dilation of M_rec, mm (default {upd.dilation_mm:g})")
    p.add_argument("--closing-mm", type=float, default=upd.closing_mm,
                   help=f"closing of M_rec, mm (default {upd.closing_mm:g})")
    p.add_argument("--fill-holes", action=argparse.BooleanOptionalAction, default=upd.fill_holes,
                   help=f"fill enclosed holes of M_rec (default {'yes' if upd.fill_holes else 'no'})")
    p.add_argument("--occlusion-max-cameras", type=int, default=upd.occlusion_max_cameras,
                   help=f"occlusion mode: cameras used per side (default {upd.occlusion_max_cameras})")
    p.add_argument("--occlusion-pixels", type=int, nargs=2, default=upd.occlusion_pixels, metavar=("NU", "NV"),
                   help="occlusion mode: pixel rays per camera across and down (default "
                        f"{' '.join(map(str, upd.occlusion_pixels))})")
    p.add_argument("--min-views", type=int, default=upd.min_views,
                   help="occlusion mode: carve a voxel only where at least this many cameras saw through it "
                        f"(default {upd.min_views})")
    p.add_argument("--margin-rel", type=float, default=upd.margin_rel,
                   help="rays stop this fraction of their length short of the surface, a margin that grows "
                        f"with the depth (default {upd.margin_rel:g})")
    p.add_argument("--free-space", choices=["depth", "mesh"], default=upd.free_space,
                   help="occlusion mode: the cameras' free space ends at their depth maps' depth, or at the mesh "
                        "(rays cast on it; they cross walls where the fusion left holes; the update before "
                        f"2026-12-25) (default {upd.free_space})")
    p.add_argument("--anonymize", action="store_true", default=upd.anonymize,
                   help="write the viCT without the pCT's patient identity (DICOM basic profile), for sharing "
                        "(default: the pCT's patient and study)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``vict`` command."""
    parser = _Parser(prog="vict", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"vict {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add in (_parser_info, _parser_simulate, _parser_sfm, _parser_frames, _parser_nerf, _parser_evaluate,
                _parser_fuse, _parser_register, _parser_landmarks_template, _parser_update):
        add(sub)  # one function per subcommand, in the order of `vict --help`
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vict`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except VictError as exc:
        if args.debug:
            raise
        sys.stderr.write(f"vict: error: {exc}\n")
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        if args.debug:
            raise
        sys.stderr.write(f"vict: error: {exc.strerror or exc}: {exc.filename}; check the path\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("vict: interrupted\n")
        return 130
    except BrokenPipeError:
        # The reader (`vict info ... | head`) went away: nothing more to say, and flushing the
        # rest at exit would raise again, so stdout is pointed at the null device.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
