"""Benchmark: the error budget of the viCT, one stage replaced by its truth at a time (issue 12 item 4).

On the synthetic specimens of a study's results (default: this checkout's results/), every specimen x
interval is updated and evaluated again, as the study does it (both sides, the sequential chain, the
study's update, fusion and registration settings from config/config.yaml), with:

- ``as run``: the study's own depth maps and poses (results/recon/), fused, landmarks placed and registered as
  the study does, by this checkout's code (so a change of fusion or registration shows without a rerun);
- ``true registration``: the study's depth and poses fused, mapped into the pCT by the similarity that brings its
  SfM cameras onto the simulator's (:func:`vict.qc.align_to_truth`) instead of the clicked landmarks:
  the best the registration could do with this reconstruction;
- ``true depth``: the simulator's depth maps (resampled to the working frames, inside the frames' masks,
  in the SfM's units) fused with the SfM's poses in place of the NeRF's depth, then landmarks placed on that
  surface and registered as in the study;
- ``true poses``: the NeRF trained on the simulator's poses (``--true-poses``; minutes per case), fused, landmarks,
  registration as in the study;
- ``truth (all three)``: the true depth fused with the true poses straight into the pCT frame (no
  registration): what the update rule itself costs.

Each variant is scored against the interval CT as the study scores it (ROI DSC and HD95 in each side's ROI,
the resection metrics of docs/design.md §7), the static pCT beside it. The table says which stage costs what.

Usage: ``python bench/bench_error_budget.py [--results DIR] [--specimens synth01 ...] [--intervals ...]
[--true-poses]``. Writes ``bench/results/error_budget.json`` and ``bench/results/error_budget.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

from common import RESULTS, row, true_sparse_views, write  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
INTERVALS = ("maxillary", "ethmoid", "complete")
SIDES = ("L", "R")
METRICS = (("dsc", "ROI DSC", 3), ("hd95_mm", "HD95 (mm)", 2), ("removed_dsc", "removal DSC", 3),
           ("removed_precision", "removal precision", 3), ("removed_recall", "removal recall", 3),
           ("false_air_deep_ml", "false air > 0.5 mm (mL)", 2), ("false_air_protected_ml", "protected false air (mL)", 3))
VARIANTS = ("as run", "true registration", "true depth", "true poses", "truth (all three)")

log = logging.getLogger("bench_error_budget")


def study_config() -> dict:
    return yaml.safe_load((REPO / "config" / "config.yaml").read_text())


def specimen_seed(spec: str, cfg: dict) -> int:
    """The seed the study's place_landmarks rule gives ``spec``'s simulated clicks (config/specimens.tsv)."""
    from vict.config import load_study

    return load_study(cfg, REPO).specimens[spec].seed


def _write_mesh(vertices: np.ndarray, faces: np.ndarray, path: Path) -> None:
    import trimesh

    trimesh.Trimesh(vertices, faces, process=False).export(path)


def registered_by_truth(results: Path, spec: str, interval: str, side: str, out: Path, cfg: dict) -> Path:
    """The study's depth and poses fused (this checkout's settings) and mapped into the pCT by the camera
    similarity to the truth."""
    import trimesh

    from vict.qc import align_to_truth
    from vict.recon.fuse import FuseConfig, fuse_depth
    from vict.register import cameras_to_ct

    recon = results / "recon" / spec / f"{interval}_{side}"
    _, _, _, (s, R, t, _res) = align_to_truth(recon / "sfm", results / "specimens" / spec / "truth", interval, side)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = s * R, t
    out.mkdir(parents=True, exist_ok=True)
    fuse_depth(recon / "nerf" / "depth.npz", recon / "sfm" / "cameras.json", out / "fuse",
               config=FuseConfig.from_options(cfg.get("fuse") or {}))
    mesh = trimesh.load(out / "fuse" / "recon.stl", process=False)
    _write_mesh(np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3], np.asarray(mesh.faces), out / "registered.stl")
    cams = json.loads((recon / "sfm" / "cameras.json").read_text())
    (out / "registered_cameras.json").write_text(json.dumps(cameras_to_ct(cams, T)))
    return out


def true_depth_npz(results: Path, spec: str, interval: str, side: str, out: Path, *, scale: float,
                   names_of: Path | None = None) -> Path:
    """The simulator's depth on the working frames' grid, inside their masks, divided by ``scale`` (mm per unit);
    maps named as the frames of the cameras.json ``names_of`` (same stems), else as the truth names them."""
    import cv2

    from vict.qc import resample_depth

    recon = results / "recon" / spec / f"{interval}_{side}"
    frames = json.loads((recon / "frames" / "frames.json").read_text())
    truth = np.load(results / "specimens" / spec / "truth" / f"depth_{interval}_{side}.npz")
    names = [str(n) for n in truth["names"]]
    depth = resample_depth(truth["depth_mm"], (frames["height"], frames["width"]))
    keep = [k for k, n in enumerate(names) if (recon / "frames" / "masks" / f"{n}.png").is_file()]
    valid = np.stack([cv2.imread(str(recon / "frames" / "masks" / f"{names[k]}.png"), cv2.IMREAD_GRAYSCALE) > 127
                      for k in keep])
    d = depth[keep] / scale
    valid &= np.isfinite(d) & (d > 0)
    if names_of is not None:
        own = {Path(f["name"]).stem: f["name"] for f in json.loads(names_of.read_text())["frames"]}
        names = [own.get(n, n) for n in names]
    np.savez(out, names=np.array([names[k] for k in keep]), depth=np.where(valid, d, np.nan).astype(np.float32),
             valid=valid)
    return out


def _truth_cameras_at(results: Path, spec: str, interval: str, side: str, width: int, height: int) -> dict:
    cams = json.loads((results / "specimens" / spec / "truth" / f"cameras_{interval}_{side}.json").read_text())
    f = width / cams["width"]
    K = np.asarray(cams["K"], float)
    K[:2] *= f
    return {**cams, "width": width, "height": height, "K": K.tolist()}


def reconstruct_and_register(results: Path, spec: str, interval: str, side: str, depth_npz: Path,
                             cameras_json: Path, work: Path, cfg: dict) -> Path:
    """Fuse ``depth_npz`` with ``cameras_json`` (SfM units), place the landmarks on it, register as the study."""
    from vict.recon.fuse import FuseConfig, fuse_depth

    fuse_depth(depth_npz, cameras_json, work / "fuse", config=FuseConfig.from_options(cfg.get("fuse") or {}))
    (work / "sfm").mkdir(exist_ok=True)
    (work / "sfm" / "cameras.json").write_text(cameras_json.read_text())
    return register_study_recon(results, spec, interval, side, work, work, cfg)


def register_study_recon(results: Path, spec: str, interval: str, side: str, recon: Path, work: Path,
                         cfg: dict) -> Path:
    """The study's fused reconstruction, landmarks placed and registered as the study does."""
    from vict.landmarks_sim import place_landmarks
    from vict.register import register_files

    root = results / "specimens" / spec
    work.mkdir(parents=True, exist_ok=True)
    place_landmarks(root / "landmarks_ct.fcsv", root / "truth" / "anatomy.json",
                    root / "truth" / f"cameras_{interval}_{side}.json", recon / "fuse" / "cameras.fcsv",
                    recon / "fuse" / "recon.stl", work / "landmarks_rec.fcsv", interval=interval, side=side,
                    noise_mm=cfg["place_landmarks"]["noise_mm"], max_snap_mm=cfg["place_landmarks"]["max_snap_mm"],
                    seed=specimen_seed(spec, cfg),
                    truth_depth_npz=root / "truth" / f"depth_{interval}_{side}.npz",
                    rec_cameras_json=recon / "sfm" / "cameras.json")
    reg = cfg["register"]
    register_files(root / "landmarks_ct.fcsv", work / "landmarks_rec.fcsv", recon / "fuse" / "recon.stl",
                   recon / "fuse" / "cameras.fcsv", work / "register", mode=reg["mode"], refine=reg["refine"],
                   pct=root / "pct", icp_max_distance_mm=reg["icp_max_distance_mm"],
                   icp_near_factor=reg["icp_near_factor"], cameras_json=recon / "sfm" / "cameras.json")
    return work / "register"


def truth_surface(results: Path, spec: str, interval: str, side: str, work: Path, cfg: dict) -> Path:
    """True depth fused with the true poses in the pCT frame (mm): the registered reconstruction of a perfect
    reconstruction."""
    import trimesh

    from vict.recon.fuse import FuseConfig, fuse_depth

    recon = results / "recon" / spec / f"{interval}_{side}"
    frames = json.loads((recon / "frames" / "frames.json").read_text())
    cams = _truth_cameras_at(results, spec, interval, side, frames["width"], frames["height"])
    work.mkdir(parents=True, exist_ok=True)
    (work / "cameras_true.json").write_text(json.dumps(cams))
    npz = true_depth_npz(results, spec, interval, side, work / "depth_true.npz", scale=1.0)
    fuse_depth(npz, work / "cameras_true.json", work / "fuse", config=FuseConfig.from_options(cfg.get("fuse") or {}))
    out = work / "register"
    out.mkdir(exist_ok=True)
    mesh = trimesh.load(work / "fuse" / "recon.stl", process=False)
    _write_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), out / "registered.stl")
    (out / "registered_cameras.json").write_text(json.dumps({**cams, "depth_scale": 1.0}))  # mm already
    return out


def true_pose_nerf(results: Path, spec: str, interval: str, side: str, work: Path, cfg: dict) -> tuple[Path, Path]:
    """The NeRF stage on the simulator's poses (cameras.json in mm) with, per frame, 200 sparse observations
    of the true depth with 1% noise (about COLMAP's points against the truth) as its sparse depth, as
    bench_nerf_realistic.py does; returns (depth.npz, cameras.json)."""

    from vict.recon.nerf_stage import run_nerf_stage
    from vict.workflow import nerf_config

    recon = results / "recon" / spec / f"{interval}_{side}"
    frames = json.loads((recon / "frames" / "frames.json").read_text())
    w, h = frames["width"], frames["height"]
    cams = _truth_cameras_at(results, spec, interval, side, w, h)
    work.mkdir(parents=True, exist_ok=True)
    npz = np.load(true_depth_npz(results, spec, interval, side, work / "depth_true.npz", scale=1.0))
    by_name = {f["name"]: f for f in cams["frames"]}
    out_frames, points = true_sparse_views(npz["names"], npz["depth"], npz["valid"],
                                           [by_name[str(n)]["cam_from_world"] for n in npz["names"]], cams["K"])
    sfm = work / "sfm_true"
    sfm.mkdir(parents=True, exist_ok=True)
    (sfm / "cameras.json").write_text(json.dumps({**cams, "frames": out_frames,
                                                  "points": points.round(4).tolist()}))
    run_nerf_stage(recon / "frames", sfm, work / "nerf", config=nerf_config(cfg.get("nerf") or {}))
    return work / "nerf" / "depth.npz", sfm / "cameras.json"


def registered_dirs(variant: str, results: Path, spec: str, interval: str, work: Path,
                    cfg: dict) -> list[tuple[Path, Path]]:
    """Per side, the folder with registered.stl and registered_cameras.json of ``variant`` and the depth.npz
    whose maps the update carves with."""
    from vict.qc import align_to_truth

    dirs = []
    for side in SIDES:
        case = work / f"{interval}_{side}"
        if variant == "as run":  # the study's depth and poses, fused, clicked and registered by this checkout
            recon = results / "recon" / spec / f"{interval}_{side}"
            case.mkdir(parents=True, exist_ok=True)
            dirs.append((reconstruct_and_register(results, spec, interval, side, recon / "nerf" / "depth.npz",
                                                  recon / "sfm" / "cameras.json", case, cfg), recon / "nerf" / "depth.npz"))
        elif variant == "true registration":
            recon = results / "recon" / spec / f"{interval}_{side}"
            dirs.append((registered_by_truth(results, spec, interval, side, case, cfg), recon / "nerf" / "depth.npz"))
        elif variant == "true depth":
            recon = results / "recon" / spec / f"{interval}_{side}"
            _, _, _, (s, _R, _t, _res) = align_to_truth(recon / "sfm", results / "specimens" / spec / "truth",
                                                        interval, side)
            case.mkdir(parents=True, exist_ok=True)
            npz = true_depth_npz(results, spec, interval, side, case / "depth_true.npz", scale=s,
                                 names_of=recon / "sfm" / "cameras.json")
            dirs.append((reconstruct_and_register(results, spec, interval, side, npz, recon / "sfm" / "cameras.json",
                                                  case, cfg), npz))
        elif variant == "true poses":
            npz, cams = true_pose_nerf(results, spec, interval, side, case, cfg)
            dirs.append((reconstruct_and_register(results, spec, interval, side, npz, cams, case, cfg), npz))
        else:
            dirs.append((truth_surface(results, spec, interval, side, case, cfg), case / "depth_true.npz"))
    return dirs


def run_variant(variant: str, results: Path, spec: str, intervals: list[str], work: Path, cfg: dict) -> list[dict]:
    """Update (sequential chain, both sides) and evaluate every interval of ``spec``; one dict per side."""
    from vict.evaluate import evaluate_files
    from vict.update import UpdateConfig, update_ct_files

    root = results / "specimens" / spec
    upd = UpdateConfig.from_options(cfg.get("update") or {})
    prev, out = None, []
    for interval in INTERVALS:
        if interval not in intervals:
            continue
        case = work / interval
        t0 = time.perf_counter()
        regs, depths = zip(*registered_dirs(variant, results, spec, interval, case, cfg))
        src = prev if (upd.chain == "sequential" and prev is not None) else root / "pct"
        (case / "mrec").mkdir(parents=True, exist_ok=True)
        update_ct_files(src, case / "vict", meshes=[r / "registered.stl" for r in regs],
                        cameras=[r / "registered_cameras.json" for r in regs], config=upd,
                        depths=list(depths) if upd.free_space == "depth" else None,  # mesh: --set update.free_space=mesh
                        mrec_path=case / "mrec.nrrd", removed_path=case / "removed.nrrd",
                        side_mrec_paths=[case / "mrec" / f"mrec_{s}.nrrd" for s in SIDES])
        prev = case / "vict"
        for side in SIDES:
            ct_reg = results / "register_ct" / spec / f"{interval}.json"
            m = evaluate_files(case / "vict", root / f"ct_{interval}", root / "pct", case / "mrec" / f"mrec_{side}.nrrd",
                               case / f"metrics_{side}.json", specimen=spec, interval=interval, side=side,
                               rescan_truth_json=root / "truth" / f"rescan_{interval}.json", truth_dir=root / "truth",
                               threads=2, ct_registration_json=ct_reg if ct_reg.is_file() else None)
            out.append({"variant": variant, "specimen": spec, "interval": interval, "side": side,
                        "viCT": {k: m["viCT"].get(k) for k, _, _ in METRICS},
                        "static_pCT": {k: m["static_pCT"].get(k) for k, _, _ in METRICS}})
        log.info("%s %s %s: %.0f s", variant, spec, interval, time.perf_counter() - t0)
    return out


def _mean(cases: list[dict], method: str, key: str) -> float | None:
    v = [c[method][key] for c in cases if c[method].get(key) is not None]
    return float(np.mean(v)) if v else None


def markdown(cases: list[dict], variants: list[str]) -> str:
    head = "| stage replaced by truth | cases | " + " | ".join(name for _, name, _ in METRICS) + " |"
    lines = [head, "|" + "---|" * (len(METRICS) + 2)]
    static = [c for c in cases if c["variant"] == variants[0]]
    for v in ["static pCT", *variants]:
        sel = static if v == "static pCT" else [c for c in cases if c["variant"] == v]
        method = "static_pCT" if v == "static pCT" else "viCT"
        cells = []
        for key, _, digits in METRICS:
            m = _mean(sel, method, key)
            cells.append("" if m is None else f"{m:.{digits}f}")
        label = "none (unchanged pCT)" if v == "static pCT" else ("none (as run)" if v == "as run" else v)
        lines.append(f"| {label} | {len(sel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=REPO / "results", help="a study's results directory")
    ap.add_argument("--specimens", nargs="*", help="synthetic specimens (default: every one with registrations)")
    ap.add_argument("--intervals", nargs="*", default=list(INTERVALS))
    ap.add_argument("--true-poses", action="store_true", help="also train the NeRF on the true poses (minutes a case)")
    ap.add_argument("--variants", nargs="*", choices=VARIANTS, help="only these (default: all but true poses unless "
                    "--true-poses)")
    ap.add_argument("--work", type=Path, help="keep the scratch files here")
    ap.add_argument("--name", default="error_budget", help="results name: bench/results/NAME.json and NAME.md")
    ap.add_argument("--set", nargs="*", default=[], metavar="BLOCK.KEY=VALUE",
                    help="override a config.yaml key for every variant, e.g. update.min_views=2 (YAML values)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    cfg = study_config()
    for item in args.set:
        key, _, value = item.partition("=")
        block, _, name = key.partition(".")
        cfg[block] = {**(cfg.get(block) or {}), name: yaml.safe_load(value)}
    results = args.results.resolve()
    specs = args.specimens or sorted(p.name for p in (results / "register").iterdir()
                                     if (results / "specimens" / p.name / "truth").is_dir())
    variants = args.variants or [v for v in VARIANTS if v != "true poses" or args.true_poses]
    t_start = time.perf_counter()
    cases: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for v in variants:
            for spec in specs:
                cases += run_variant(v, results, spec, args.intervals, work / v.replace(" ", "_") / spec, cfg)
    table = markdown(cases, variants)
    print(table)
    rows = []
    for v in variants:
        sel = [c for c in cases if c["variant"] == v]
        rows += [row(f"{v}: {name}", None if _mean(sel, "viCT", key) is None else round(_mean(sel, "viCT", key), digits),
                     note=f"{len(sel)} cases of {', '.join(specs)}") for key, name, digits in METRICS]
    write(args.name, rows, cases=cases, wall_s=round(time.perf_counter() - t_start, 1))
    (RESULTS / f"{args.name}.md").write_text(
        f"Error budget on {', '.join(specs)} ({results}), `python bench/bench_error_budget.py`; mean over cases "
        f"(specimen x interval x side); {time.perf_counter() - t_start:.0f} s.\n\n" + table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
