"""STL: binary round trip with the Slicer header, RAS conversion, empty meshes, describe."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vict.errors import VictError
from vict.io import describe, read_stl, write_stl
from vict.io.mesh import STL_HEADER, read_stl_arrays


def _box() -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    box.apply_translation((5.0, -7.0, 12.0))
    return box


def test_round_trip_header_and_normals(tmp_path):
    box = _box()
    path = write_stl(box, tmp_path / "box.stl")
    raw = path.read_bytes()
    assert raw[:80] == STL_HEADER.ljust(80, b" ") and b"SPACE=LPS" in raw[:80]
    assert int(np.frombuffer(raw[80:84], "<u4")[0]) == 12
    records = np.frombuffer(raw[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    np.testing.assert_allclose(records["n"], box.face_normals, atol=1e-6)  # outward, from the winding
    back = read_stl(path)
    assert len(back.vertices) == 8 and len(back.faces) == 12 and back.is_watertight
    np.testing.assert_allclose(back.bounds, box.bounds, atol=1e-5)
    assert back.volume == pytest.approx(6000.0, rel=1e-6)


def test_ras_header_converted_to_lps(tmp_path):
    path = write_stl(_box(), tmp_path / "ras.stl")
    raw = bytearray(path.read_bytes())
    raw[:80] = b"3D Slicer output. SPACE=RAS".ljust(80, b" ")
    path.write_bytes(bytes(raw))
    back = read_stl(path)
    np.testing.assert_allclose(back.bounds, [[-10.0, -3.0, -3.0], [0.0, 17.0, 27.0]], atol=1e-5)
    assert back.volume == pytest.approx(6000.0, rel=1e-6)  # a half turn: the winding stays outward


@pytest.mark.parametrize("space", ["LPS", "RAS", "ascii"])
def test_read_stl_arrays_equals_trimesh(tmp_path, space):
    # The update reads meshes without trimesh; vertices (merged, in order of first use) and faces
    # must be the arrays read_stl's trimesh gives, so the update's rays are the same.
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=7.5)
    sphere.apply_translation((-31.25, 12.5, 40.0))
    path = write_stl(sphere, tmp_path / "s.stl")
    if space == "RAS":
        raw = bytearray(path.read_bytes())
        raw[:80] = b"3D Slicer output. SPACE=RAS".ljust(80, b" ")
        path.write_bytes(bytes(raw))
    elif space == "ascii":
        sphere.export(path, file_type="stl_ascii")
    vertices, faces = read_stl_arrays(path)
    mesh = read_stl(path)
    assert len(vertices) == len(sphere.vertices) == 642
    assert vertices.dtype == np.float64 and faces.dtype == np.int64
    assert np.array_equal(vertices, mesh.vertices) and np.array_equal(faces, mesh.faces)
    if space == "RAS":
        assert vertices[:, 0].mean() == pytest.approx(31.25, abs=0.1)


def test_read_stl_arrays_refuses_truncated_and_empty(tmp_path):
    path = write_stl(_box(), tmp_path / "box.stl")
    path.write_bytes(path.read_bytes()[:-10])  # no longer 84 + 50 n bytes: read as ASCII, which fails
    with pytest.raises(VictError, match="box.stl"):
        read_stl_arrays(path)
    (tmp_path / "empty.stl").write_bytes(b" " * 80 + np.uint32(0).tobytes())
    with pytest.raises(VictError, match="no triangles"):
        read_stl_arrays(tmp_path / "empty.stl")


def test_empty_mesh_refused_on_write_and_read(tmp_path):
    with pytest.raises(VictError, match="empty mesh"):
        write_stl(trimesh.Trimesh(), tmp_path / "e.stl")
    assert not (tmp_path / "e.stl").exists()
    (tmp_path / "e.stl").write_bytes(b"3D Slicer output. SPACE=LPS".ljust(80, b" ") + b"\0\0\0\0")
    with pytest.raises(VictError, match="no triangles"):
        read_stl(tmp_path / "e.stl")


def test_describe_mesh(tmp_path):
    text = describe(write_stl(_box(), tmp_path / "box.stl"))
    assert "vertices: 8, faces: 12" in text and "watertight: yes" in text
    assert "volume: 6000 mm^3" in text and "surface area: 2200 mm^2" in text
    assert "min (0.000, -17.000, -3.000)" in text


def test_describe_unknown_type(tmp_path):
    (tmp_path / "x.csv").write_text("a")
    with pytest.raises(VictError, match="unknown file type"):
        describe(tmp_path / "x.csv")
