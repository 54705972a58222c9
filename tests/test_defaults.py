"""One set of defaults (issue 13 item 5): ``vict update`` and ``vict fuse`` run by hand with no flags give
the study's rule outputs of the same inputs, and the typed configs agree with config.yaml and its schema.

The inputs are the test specimen's (config/test.yaml: tiny01, seed 7, tiny preset, interval complete, side L)
without its videos: its pCT, and as the reconstruction its true post-operative surface seen from cameras
along its scope path (exact depth), in the pCT frame, so that registration is the identity.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, look_at

from vict.ct_constants import TAU_HU
from vict.recon.fuse import FuseConfig
from vict.update import UpdateConfig

VICT = [sys.executable, "-m", "vict.cli", "-q"]
RECON = "results/recon/tiny01/complete_L"
REGISTER = "results/register/tiny01/complete_L"
UPDATE = "results/update/tiny01/complete"
W, H = 64, 48


def _specimen_inputs(work: Path) -> None:
    """The test specimen's pCT, and nerf/ holding the exact depth of its true surface and its cameras."""
    import open3d as o3d
    from skimage import measure

    from vict.io import CT, write_ct_dicom
    from vict.simulate.phantom import make_phantom

    phantom = make_phantom(7, spacing_mm=1.0)  # tiny01: seed 7, the tiny preset's 1 mm grid
    origin = np.asarray(phantom.origin_lps, float)
    pct = CT(hu=np.round(phantom.ct_hu("pre")).astype(np.int16), spacing=(1.0, 1.0, 1.0), origin=tuple(origin))
    write_ct_dicom(pct, work / "results/specimens/tiny01/pct", description="tiny01 pCT")
    verts_zyx, faces, _, _ = measure.marching_cubes(phantom.air_fraction("complete"), level=0.5)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((verts_zyx[:, ::-1] + origin).astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    path = phantom.scope_waypoints("complete", "L")
    target = phantom.view_targets("complete", "L").mean(axis=0)
    along = np.linspace(0.4, 1.0, 16) * (len(path) - 1)
    centres = np.array([np.interp(along, np.arange(len(path)), path[:, a]) for a in range(3)]).T
    K = np.array([[W / 2, 0.0, W / 2], [0.0, W / 2, H / 2], [0.0, 0.0, 1.0]])  # 90 degrees across
    poses, depth = [], []
    for c in centres:
        T = look_at(c, target)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(T), W, H)
        depth.append(scene.cast_rays(rays)["t_hit"].numpy())  # z-depth: the rays have z = 1 in the camera
        poses.append(T)
    names = [f"frame_{k:05d}" for k in range(len(poses))]
    (work / RECON / "nerf").mkdir(parents=True)
    np.savez(work / RECON / "nerf/depth.npz", names=np.array(names), depth=np.stack(depth).astype(np.float32))
    cams = {"width": W, "height": H, "K": K.tolist(), "units": "mm",
            "frames": [{"name": n, "cam_from_world": T.tolist()} for n, T in zip(names, poses)]}
    (work / RECON / "nerf/cameras.json").write_text(json.dumps(cams))  # the NeRF stage's: its depth maps' cameras


def _register_as_identity(work: Path) -> None:
    """What `vict register` writes, for a reconstruction already in the pCT frame."""
    reg = work / REGISTER
    reg.mkdir(parents=True)
    shutil.copy(work / RECON / "fuse/recon.stl", reg / "registered.stl")
    shutil.copy(work / RECON / "fuse/cameras.fcsv", reg / "registered_cameras.fcsv")
    cams = json.loads((work / RECON / "nerf/cameras.json").read_text())
    cams.update(depth_scale=1.0, depth_maps=os.path.relpath(work / RECON / "nerf/depth.npz", reg))
    (reg / "registered_cameras.json").write_text(json.dumps(cams))


@pytest.fixture(scope="module")
def rule_outputs(tmp_path_factory, snakemake_bin):
    """The fuse and update rules of the test study run by Snakemake on the specimen's inputs."""
    work = tmp_path_factory.mktemp("defaults")
    _specimen_inputs(work)
    cmd = [snakemake_bin, "-s", str(REPO / "Snakefile"), "-d", str(work), "--configfile",
           str(REPO / "config/test.yaml"), "--cores", "2"]
    for rule, target in (("fuse", f"{RECON}/fuse"), ("update", f"{UPDATE}/update.json")):
        res = subprocess.run([*cmd, "--allowed-rules", rule, "--", target], capture_output=True, text=True,
                             timeout=300)
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        if rule == "fuse":
            _register_as_identity(work)
    return work


def _triangles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The mesh as its triangles' corner coordinates in a canonical order (Open3D's parallel TSDF lists the
    same triangles in another order on each run): each triangle starts at its smallest corner (the winding
    kept), and the triangles are sorted."""
    tri = vertices[faces].tolist()  # (F, 3 corners, 3)
    rolled = []
    for t in tri:
        k = min(range(3), key=lambda i: t[i])
        rolled.append(t[k:] + t[:k])
    rolled = np.array(rolled).reshape(len(tri), 9)
    return rolled[np.lexsort(rolled.T[::-1])]


def test_vict_fuse_by_hand_reproduces_the_rule(rule_outputs, tmp_path):
    from vict.io import read_fcsv
    from vict.io.mesh import read_stl_arrays

    work = rule_outputs
    res = subprocess.run([*VICT, "fuse", str(work / RECON / "nerf"), str(work / RECON / "nerf"), str(tmp_path / "fuse")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rule, hand = work / RECON / "fuse", tmp_path / "fuse"
    tri_rule, tri_hand = (_triangles(*read_stl_arrays(d / "recon.stl")) for d in (rule, hand))
    assert len(tri_rule) > 1000
    np.testing.assert_array_equal(tri_rule, tri_hand)
    cams_rule, cams_hand = read_fcsv(rule / "cameras.fcsv"), read_fcsv(hand / "cameras.fcsv")
    assert cams_rule.labels == cams_hand.labels
    np.testing.assert_array_equal(cams_rule.points_lps, cams_hand.points_lps)
    rule_report, hand_report = (json.loads((d / "fuse_report.json").read_text()) for d in (rule, hand))
    assert hand_report["config"] == rule_report["config"] == asdict(FuseConfig())
    assert hand_report["components_kept"] == rule_report["components_kept"]


def test_vict_update_by_hand_reproduces_the_rule(rule_outputs, tmp_path):
    from vict.io import read_ct, read_image

    work = rule_outputs
    reg = work / REGISTER
    res = subprocess.run([*VICT, "update", str(work / "results/specimens/tiny01/pct"), str(tmp_path / "vict"),
                          "--mesh", str(reg / "registered.stl"), "--cameras", str(reg / "registered_cameras.fcsv")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    hand = json.loads(res.stdout)
    rule = json.loads((work / UPDATE / "update.json").read_text())
    assert hand["mode"] == rule["mode"] == "occlusion"
    assert hand["config"] == rule["config"] == json.loads(json.dumps(asdict(UpdateConfig())))
    assert rule["removed_voxels"] > 100 and hand["removed_voxels"] == rule["removed_voxels"]
    np.testing.assert_array_equal(read_ct(tmp_path / "vict").hu, read_ct(work / UPDATE / "vict").hu)
    np.testing.assert_array_equal(read_image(hand["mrec"]).hu, read_image(work / UPDATE / "mrec.nrrd").hu)
    np.testing.assert_array_equal(read_image(hand["removed"]).hu, read_image(work / UPDATE / "removed.nrrd").hu)


def _schema_defaults(block: str) -> dict:
    schema = yaml.safe_load((REPO / "config/schemas/config.schema.yaml").read_text())
    return {k: v["default"] for k, v in schema["properties"][block]["properties"].items()}


@pytest.mark.parametrize("block, cls", [("update", UpdateConfig), ("fuse", FuseConfig)])
def test_config_yaml_schema_and_dataclass_hold_the_same_defaults(block, cls):
    defaults = asdict(cls())
    study = yaml.safe_load((REPO / "config/config.yaml").read_text())[block]
    for source, values in (("schema", _schema_defaults(block)), ("config.yaml", study)):
        assert set(values) <= set(defaults), f"{source} keys unknown to {cls.__name__}: {set(values) - set(defaults)}"
        for key, value in values.items():
            expected = list(defaults[key]) if isinstance(defaults[key], tuple) else defaults[key]
            assert value == expected, f"{source} {block}.{key} = {value!r}, {cls.__name__} has {expected!r}"
    assert cls.from_options(study) == cls()


def test_from_options_refuses_unknown_keys_and_keeps_defaults_for_null():
    from vict.errors import VictError

    with pytest.raises(VictError, match="unknown update option.*dilation"):
        UpdateConfig.from_options({"dilation": 0.5})
    with pytest.raises(VictError, match="unknown fuse option.*keep"):
        FuseConfig.from_options({"keep": 1})
    assert UpdateConfig.from_options({"dilation_mm": None, "occlusion_pixels": [32, 24]}).occlusion_pixels == (32, 24)
    assert FuseConfig.from_options({"voxel_size": None}, keep_components=2).keep_components == 2
    with pytest.raises(VictError, match="mode"):
        UpdateConfig(mode="fast")


def test_help_shows_the_study_defaults():
    cfg = UpdateConfig()
    assert cfg.mode == "occlusion" and cfg.dilation_mm == 0.0 and cfg.tau_hu == TAU_HU == -300.0
    assert FuseConfig().keep_components is None and FuseConfig().min_component_fraction == 0.0
    for command, expected in (("update", ["(default occlusion)", "(default -300)", "(default 0)",
                                          "(default 64 48)", "(default 32)"]),
                              ("fuse", ["(default 150)", "every one above", "(default 0)"])):
        text = subprocess.run([*VICT, command, "--help"], capture_output=True, text=True, timeout=60).stdout
        flat = " ".join(text.split())
        for snippet in expected:
            assert snippet in flat, f"vict {command} --help lacks {snippet!r}"


def test_place_landmarks_keys_hold_the_functions_defaults():
    """config.yaml's place_landmarks keys, the schema's defaults and vict.landmarks_sim.place_landmarks agree."""
    import inspect

    from vict.landmarks_sim import place_landmarks

    params = inspect.signature(place_landmarks).parameters
    study = yaml.safe_load((REPO / "config/config.yaml").read_text())["place_landmarks"]
    for source, values in (("schema", _schema_defaults("place_landmarks")), ("config.yaml", study)):
        for key, value in values.items():
            assert value == params[key].default, f"{source} place_landmarks.{key} = {value!r}, not the default"
