"""FCSV: every Slicer dialect reads to the same LPS points; writing round-trips exactly."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from vict.errors import VictError
from vict.io import Markups, describe, read_fcsv, write_fcsv

REFERENCE = Path(__file__).parents[2] / "shared/reference/fcsv"

LABELS = ["nasion", "sella, tip", "ANS"]
LPS = np.array([[1.5, -20.25, 33.0], [-4.125, 12.0, -7.75], [0.0, 60.5, 2.0625]])
RAS = LPS * [-1, -1, 1]
C14 = "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID"
C16 = C14 + ",level,presentation"


def _rows14(points: np.ndarray) -> str:
    return "".join(f'vtkMRMLMarkupsFiducialNode_{k},{x},{y},{z},0,0,0,1,1,1,0,"{label}",,vtkMRMLScalarVolumeNode1\n'
                   for k, (label, (x, y, z)) in enumerate(zip(LABELS, points)))


DIALECTS = {
    "slicer3": ("# Fiducial List file /tmp/F.fcsv\n# version = 2\n# name = F\n# numPoints = 3\n"
                "# symbolScale = 5\n# visibility = 1\n# columns = label,x,y,z,sel,vis\n"
                + "".join(f'"{label}",{x},{y},{z},1,1\n' for label, (x, y, z) in zip(LABELS, RAS))),
    "slicer4_cs0": f"# Markups fiducial file version = 4.4\n# CoordinateSystem = 0\n{C14}\n" + _rows14(RAS),
    "slicer4_cs1": f"# Markups fiducial file version = 4.10\n# CoordinateSystem = 1\n{C14}\n" + _rows14(LPS),
    "slicer411_ras": f"# Markups fiducial file version = 4.11\n# CoordinateSystem = RAS\n{C14}\n" + _rows14(RAS),
    "slicer5_lps16": (f"# Markups fiducial file version = 5.6\n# CoordinateSystem = LPS\n{C16}\n\n"
                      + "".join(f'{k},{x},{y},{z},0,0,0,1,1,1,0,"{label}",desc {k},,2,\n'
                                for k, (label, (x, y, z)) in enumerate(zip(LABELS, LPS), start=1))),
    "no_coordinate_line": f"# Markups fiducial file version = 4.4\n{C14}\n" + _rows14(RAS),
}


@pytest.mark.parametrize("dialect", sorted(DIALECTS))
def test_dialects_read_to_the_same_lps_points(tmp_path, dialect):
    path = tmp_path / f"{dialect}.fcsv"
    path.write_text(DIALECTS[dialect])
    m = read_fcsv(path)
    assert m.labels == LABELS
    np.testing.assert_allclose(m.points_lps, LPS, atol=1e-12)


def test_round_trip_exact_and_slicer5_header(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=50.0, size=(5, 3))
    m = Markups(labels=["a", "b,c", 'd "q"', "e", "f"], points_lps=pts, descriptions=["", "x", "", "", "y"])
    path = write_fcsv(m, tmp_path / "out.fcsv")
    lines = path.read_text().splitlines()
    assert lines[:3] == ["# Markups fiducial file version = 5.6", "# CoordinateSystem = LPS", C16]
    assert len(next(csv.reader([lines[3]]))) == 16
    back = read_fcsv(path)
    assert back.labels == m.labels and back.descriptions == m.descriptions
    assert np.max(np.abs(back.points_lps - pts)) <= 1e-6
    assert np.array_equal(back.points_lps, pts)  # full double precision is written


@pytest.mark.parametrize(("body", "match"), [
    ("1,nan,2,3,0,0,0,1,1,1,0,A,,\n", r"bad\.fcsv:4: .*not finite"),
    ("1,abc,2,3,0,0,0,1,1,1,0,A,,\n", r"bad\.fcsv:4: expected numeric"),
    ("", "no points"),
    ("1,1,2,3,0,0,0,1,1,1,0,A,,\n2,4,5,6,0,0,0,1,1,1,0,A,,\n", r"bad\.fcsv:5: label 'A' already used on line 4"),
])
def test_bad_files_refused_with_file_and_line(tmp_path, body, match):
    path = tmp_path / "bad.fcsv"
    path.write_text(f"# Markups fiducial file version = 5.6\n# CoordinateSystem = LPS\n{C14}\n{body}")
    with pytest.raises(VictError, match=match):
        read_fcsv(path)


def test_ijk_refused(tmp_path):
    path = tmp_path / "ijk.fcsv"
    path.write_text(f"# Markups fiducial file version = 4.6\n# CoordinateSystem = 2\n{C14}\n" + _rows14(LPS))
    with pytest.raises(VictError, match="IJK"):
        read_fcsv(path)


def test_describe_fcsv(tmp_path):
    path = write_fcsv(Markups(labels=LABELS, points_lps=LPS), tmp_path / "m.fcsv")
    text = describe(path)
    assert "3 points" in text and "coordinate system in file: LPS" in text
    assert "sella, tip" in text and "-4.125" in text


@pytest.mark.skipif(not REFERENCE.is_dir(), reason="shared/reference/fcsv not beside the repository")
def test_real_slicer_files():
    l1 = read_fcsv(REFERENCE / "slicer_L1_v4.4_cs0.fcsv")  # CoordinateSystem = 0: RAS
    assert l1.labels == ["L1-P1", "L1-P2"]
    np.testing.assert_allclose(l1.points_lps[0], [-43.3769, -23.1343, 0.0])
    afids = read_fcsv(REFERENCE / "afidsclinical_v4.11_RAS.fcsv")
    assert len(afids.labels) == 32 and afids.labels[0] == "AC" and afids.labels[-1] == "LOSF"
    np.testing.assert_allclose(afids.point("PC"), [0.0729932, 22.9179, -4.88532])
    assert afids.coordinate_system == "RAS"


def test_unversioned_headerless_file_is_slicer3_ras(tmp_path):
    path = tmp_path / "bare.fcsv"
    path.write_text("".join(f'"{label}",{x},{y},{z},1,1,\n' for label, (x, y, z) in zip(LABELS, RAS)))
    m = read_fcsv(path)
    assert m.labels == LABELS and m.coordinate_system == "RAS"
    np.testing.assert_allclose(m.points_lps, LPS, atol=1e-12)
