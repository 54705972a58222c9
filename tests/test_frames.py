"""Frames stage: blur rejection, every-n, downscaling, border and specular masks, intrinsics, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vict.errors import VictError
from vict.recon.frames import extract_frames, scale_intrinsics

BLURRED = {4, 9, 15}


def _texture(rng, h, w):
    """Sharp random texture (blocks of 2x2 px, so mp4 compression keeps it)."""
    small = rng.integers(30, 220, size=(h // 2, w // 2, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)


def _write_video(path, n=20, size=(64, 48), fps=10.0):
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        img = _texture(rng, size[1], size[0])
        if i in BLURRED:
            img = cv2.GaussianBlur(img, (0, 0), 2.5)
        writer.write(img)
    writer.release()
    return path


def test_video_blur_dropped_and_json(tmp_path):
    video = _write_video(tmp_path / "v.mp4")
    rep = extract_frames(video, tmp_path / "out", min_frames=8)
    assert rep["total"] == 20 and rep["fps"] == pytest.approx(10.0)
    blurred = {f["source_index"] for f in rep["frames"] if f["reason"] == "blur"}
    assert blurred == BLURRED
    assert rep["kept"] == 17
    # Source smaller than the working width: not upscaled.
    assert (rep["width"], rep["height"], rep["scale"]) == (64, 48, 1.0)
    on_disk = json.loads((tmp_path / "out" / "frames.json").read_text())
    assert on_disk["kept"] == 17
    f7 = on_disk["frames"][7]
    assert f7["name"] == "frame_00007" and f7["time_s"] == pytest.approx(0.7) and f7["kept"]
    images = sorted(p.stem for p in (tmp_path / "out" / "images").glob("*.png"))
    masks = sorted(p.stem for p in (tmp_path / "out" / "masks").glob("*.png"))
    assert images == masks == sorted(f["name"] for f in rep["frames"] if f["kept"])
    sharp = [f["sharpness"] for f in rep["frames"] if f["kept"]]
    worst_blur = max(f["sharpness"] for f in rep["frames"] if f["reason"] == "blur")
    assert worst_blur < 0.35 * np.median(sharp)


def test_every_n(tmp_path):
    video = _write_video(tmp_path / "v.mp4")
    rep = extract_frames(video, tmp_path / "out", every_n=3, min_frames=2)
    kept = [f["source_index"] for f in rep["frames"] if f["kept"]]
    assert kept == [0, 3, 6, 12, 18]  # 9 and 15 are every-3rd but blurred
    assert sum(f["reason"] == "not_nth" for f in rep["frames"]) == 13
    assert all(f["sharpness"] is None for f in rep["frames"] if f["reason"] == "not_nth")


def _scope_frames(folder, n=10, shape=(270, 480), *, circle=True, spot=True):
    """Stand-ins for 1920x1080 endoscope frames: texture in a round field stop, one specular spot."""
    rng = np.random.default_rng(1)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    inside = np.hypot(xx + 0.5 - w / 2, yy + 0.5 - h / 2) < 0.55 * h if circle else np.ones((h, w), bool)
    folder.mkdir()
    for i in range(n):
        img = cv2.GaussianBlur(_texture(rng, h, w), (0, 0), 0.7)
        # Dark tissue that touches the stop: the circle fit must not let it into the border.
        img[h // 2 - 10:h // 2 + 10, int(w / 2 - 0.55 * h):w // 2 - 60] = 8
        if spot:
            cv2.circle(img, (w // 2 + 90, h // 2 - 60), 9, (255, 255, 255), -1)
        img[~inside] = rng.integers(0, 6, size=(int((~inside).sum()), 3))
        cv2.imwrite(str(folder / f"img_{i:03d}.png"), img)
    return inside


def test_round_field_stop_and_specular_masked(tmp_path):
    inside = _scope_frames(tmp_path / "frames")
    rep = extract_frames(tmp_path / "frames", tmp_path / "out", working_width=160, min_frames=5)
    assert (rep["width"], rep["height"]) == (160, 90)
    assert rep["scale"] == pytest.approx(1 / 3)
    assert rep["border"] == "circle" and rep["fps"] is None and rep["kept"] == 10
    assert rep["frames"][0]["name"] == "img_000" and rep["frames"][0]["time_s"] is None
    mask = cv2.imread(str(tmp_path / "out" / "masks" / "img_000.png"), cv2.IMREAD_GRAYSCALE)
    assert mask.shape == (90, 160) and set(np.unique(mask)) <= {0, 255}
    inside_w = cv2.resize(inside.astype(np.uint8), (160, 90), interpolation=cv2.INTER_AREA) > 0
    outside = ~cv2.dilate(inside_w.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (mask[outside] == 0).all()  # the whole border is masked
    core = cv2.erode(inside_w.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    core[18:33, 100:121] = False  # the spot and its dilation are tested below
    assert (mask[core] == 255).mean() > 0.99  # tissue kept, including dark tissue at the stop
    assert (mask[43:48, 35:60] == 255).all()  # the dark strip touching the stop is tissue, not border
    # Specular spot (radius 3 px at working size, centre (110, 24.5)) masked, and dilated by 2 px.
    assert (mask[22:28, 108:113] == 0).all()
    assert mask[24, 106] == 0 and mask[24, 114] == 0
    assert mask[24, 103] == 255 and mask[24, 117] == 255
    assert rep["frames"][0]["masked_fraction"] == pytest.approx(1 - inside_w.mean(), abs=0.04)


def test_rectangular_border_masked_by_dark_connection(tmp_path):
    rng = np.random.default_rng(2)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(6):
        img = _texture(rng, 60, 80)
        img[:, :10] = 0
        img[:, -10:] = 3
        cv2.imwrite(str(folder / f"{i}.png"), img)
    rep = extract_frames(folder, tmp_path / "out", min_frames=6, specular_threshold=1.0)
    assert rep["border"] == "dark"
    mask = cv2.imread(str(tmp_path / "out" / "masks" / "0.png"), cv2.IMREAD_GRAYSCALE)
    assert (mask[:, :12] == 0).all() and (mask[:, -12:] == 0).all()
    assert (mask[:, 13:-13] == 255).mean() > 0.99


def test_max_frames(tmp_path):
    rep = extract_frames(_write_video(tmp_path / "v.mp4"), tmp_path / "out", max_frames=5, min_frames=5)
    kept = [f["source_index"] for f in rep["frames"] if f["kept"]]
    assert len(kept) == 5 and kept[0] == 0 and kept[-1] == 19
    assert sum(f["reason"] == "max_frames" for f in rep["frames"]) == 12


def test_scale_intrinsics_pixel_centres():
    k = {"fx": 1000.0, "fy": 1002.0, "cx": 960.0, "cy": 540.0, "width": 1920, "height": 1080,
         "dist": [0.1, -0.01, 0.0, 0.0]}
    out = scale_intrinsics(k, 320 / 1920)
    assert (out["width"], out["height"]) == (320, 180)
    assert out["cx"] == pytest.approx(160.0) and out["cy"] == pytest.approx(90.0)
    assert out["fx"] == pytest.approx(1000 / 6) and out["fy"] == pytest.approx(167.0)
    assert out["dist"] == k["dist"]
    # A point's continuous pixel coordinate scales with the image: u' = s u (COLMAP convention).
    x = 0.2
    assert out["fx"] * x + out["cx"] == pytest.approx((k["fx"] * x + k["cx"]) / 6)


@pytest.mark.parametrize("case", ["missing", "empty", "garbage", "too_few", "mixed", "no_images"])
def test_errors_leave_nothing(tmp_path, case):
    if case == "missing":
        src = tmp_path / "nope.mp4"
    elif case == "empty":
        src = tmp_path / "e.mp4"
        src.write_bytes(b"")
    elif case == "garbage":
        src = tmp_path / "g.mp4"
        src.write_bytes(b"not a video" * 50)
    elif case == "too_few":
        src = _write_video(tmp_path / "v.mp4", n=6)
    elif case == "mixed":
        src = tmp_path / "frames"
        src.mkdir()
        for i, shape in enumerate([(48, 64), (48, 64), (50, 64), (48, 64)]):
            cv2.imwrite(str(src / f"{i}.png"), np.full((*shape, 3), 100, np.uint8))
    else:
        src = tmp_path / "frames"
        src.mkdir()
        (src / "notes.txt").write_text("x")
    out = tmp_path / "out"
    with pytest.raises(VictError) as err:
        extract_frames(src, out)
    assert not out.exists()
    assert list(tmp_path.glob(".out*")) == []
    msg = str(err.value)
    if case == "too_few":
        assert "6 frames read" in msg and "1 blurred" in msg
    if case == "mixed":
        assert "2.png" in msg


def test_noise_sigma_measures_white_noise_and_ignores_smooth_content():
    from vict.recon.frames import noise_sigma

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:180, 0:320]
    smooth = 60 + 0.3 * xx + 40 * np.sin(yy / 25.0)  # shading and a slow ramp: no noise
    valid = np.ones((180, 320), bool)
    valid[:, :40] = False
    assert noise_sigma(smooth, valid) < 0.1
    for sigma in (1.0, 3.0):
        assert abs(noise_sigma(smooth + rng.normal(0, sigma, smooth.shape), valid) - sigma) < 0.1 * sigma
    assert np.isnan(noise_sigma(smooth, np.zeros((180, 320), bool)))
