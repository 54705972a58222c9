"""The landmark template a user places in 3D Slicer, and Slicer's markups JSON (.mrk.json)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vict.errors import VictError
from vict.io import Markups, write_fcsv
from vict.io.markups_json import read_markups, read_markups_json, write_markups_template
from vict.landmarks import side_labels, write_landmark_template


def test_side_labels_by_prefix_description_or_all():
    labels = ["L_IT_head", "R_IT_head", "nasion", "R-MT"]
    assert side_labels(labels, ["", "", "", ""], "L") == [0, 2]  # unmarked landmarks belong to both sides
    assert side_labels(labels, ["", "", "", ""], "R") == [1, 2, 3]
    assert side_labels(["a", "b", "c"], ["side L", "side R", ""], "R") == [1, 2]
    assert side_labels(["a", "b", "c"], ["", "", ""], "L") == [0, 1, 2]
    with pytest.raises(VictError, match="side must be L or R"):
        side_labels(["a"], [""], "X")


def test_template_of_one_side_is_unplaced_until_placed(tmp_path):
    ct = Markups(["L_a", "L_b", "L_c", "R_a", "R_b", "R_c"], np.arange(18.0).reshape(6, 3),
                 descriptions=["side L"] * 3 + ["side R"] * 3)
    write_fcsv(ct, tmp_path / "landmarks_ct.fcsv")
    summary = write_landmark_template(tmp_path / "landmarks_ct.fcsv", tmp_path / "t.mrk.json", "R")
    assert summary["labels"] == ["R_a", "R_b", "R_c"]
    doc = json.loads((tmp_path / "t.mrk.json").read_text())
    points = doc["markups"][0]["controlPoints"]
    assert doc["markups"][0]["coordinateSystem"] == "LPS"
    assert [p["positionStatus"] for p in points] == ["undefined"] * 3
    with pytest.raises(VictError, match=r"t.mrk.json: 3 of 3 points are not placed yet \(R_a, R_b, R_c\)"):
        read_markups(tmp_path / "t.mrk.json")
    # the user places them in Slicer (here: by hand) and saves; RAS numbers come back as LPS
    doc["markups"][0]["coordinateSystem"] = "RAS"
    for k, p in enumerate(points):
        p["position"], p["positionStatus"] = [1.0 + k, 2.0, 3.0], "defined"
    (tmp_path / "placed.mrk.json").write_text(json.dumps(doc))
    placed = read_markups_json(tmp_path / "placed.mrk.json")
    assert placed.labels == ["R_a", "R_b", "R_c"]
    np.testing.assert_allclose(placed.points_lps, [[-1, -2, 3], [-2, -2, 3], [-3, -2, 3]])
    with pytest.raises(VictError, match=r"\.mrk\.json"):
        write_landmark_template(tmp_path / "landmarks_ct.fcsv", tmp_path / "t.fcsv", "R")


def test_bad_markups_json(tmp_path):
    (tmp_path / "a.mrk.json").write_text("{}")
    with pytest.raises(VictError, match="not a Slicer markups JSON file"):
        read_markups_json(tmp_path / "a.mrk.json")
    write_markups_template(["x", "x"], tmp_path / "b.mrk.json")
    doc = json.loads((tmp_path / "b.mrk.json").read_text())
    for p in doc["markups"][0]["controlPoints"]:
        p["positionStatus"] = "defined"
    (tmp_path / "b.mrk.json").write_text(json.dumps(doc))
    with pytest.raises(VictError, match="duplicate labels x"):
        read_markups_json(tmp_path / "b.mrk.json")


def test_landmarks_template_command(tmp_path):
    vict = [sys.executable, "-m", "vict.cli"]
    write_fcsv(Markups(["L_a", "L_b", "L_c", "R_a"], np.zeros((4, 3))), tmp_path / "ct.fcsv")
    res = subprocess.run([*vict, "landmarks-template", str(tmp_path / "ct.fcsv"), str(tmp_path / "t.mrk.json"),
                          "--side", "L"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["labels"] == ["L_a", "L_b", "L_c"]
    res = subprocess.run([*vict, "landmarks-template", str(tmp_path / "ct.fcsv"), str(tmp_path / "t2.mrk.json"),
                          "--side", "R"], capture_output=True, text=True)
    assert res.returncode == 2 and "1 landmarks for side R; registration needs at least 3" in res.stderr
