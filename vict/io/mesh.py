"""STL meshes in mm, LPS, tagged ``SPACE=LPS`` as 3D Slicer tags them.

Slicer writes model files with the header ``3D Slicer output. SPACE=LPS``
(``SPACE=RAS`` from older versions or by choice): in an ASCII STL it follows
``solid``, in a binary STL it is the 80-byte header. :func:`write_stl` writes
binary STL with that header, space-padded. :func:`read_stl` converts
``SPACE=RAS`` files to LPS (x and y negated: a half turn about z, so the face
winding and outward normals stay valid) and reads files without a SPACE tag
as LPS.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_file

__all__ = ["read_stl", "read_stl_arrays", "write_stl", "read_mesh", "stl_space", "STL_HEADER"]

log = logging.getLogger(__name__)

STL_HEADER = b"3D Slicer output. SPACE=LPS"
_STL_RECORD = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])


def stl_space(path: str | os.PathLike) -> str | None:
    """The ``SPACE=`` tag of an STL header (``"LPS"``, ``"RAS"``), or None when absent."""
    with open(path, "rb") as fh:
        head = fh.read(80)
    match = re.search(rb"SPACE\s*=\s*([A-Za-z]+)", head)
    return match.group(1).decode("ascii").upper() if match else None


def read_mesh(path: str | os.PathLike) -> Any:
    """Read an .stl / .ply / .obj mesh with trimesh (STL through :func:`read_stl`)."""
    import trimesh

    p = Path(path)
    if p.suffix.lower() == ".stl":
        return read_stl(p)
    try:
        mesh = trimesh.load(p, force="mesh")
    except Exception as exc:
        raise VictError(f"{p}: could not read the mesh ({exc})") from exc
    if len(mesh.faces) == 0:
        raise VictError(f"{p}: the mesh has no faces")
    return mesh


def read_stl(path: str | os.PathLike) -> Any:
    """Read an STL (binary or ASCII) into a ``trimesh.Trimesh`` in LPS mm.

    Duplicate vertices are merged. A ``SPACE=RAS`` header is converted to LPS
    (logged); no header tag means LPS.

    Raises
    ------
    VictError
        Missing, unreadable or empty (no triangles) file.
    """
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise VictError(f"{p}: no such mesh file")
    try:
        mesh = trimesh.load(p, file_type="stl", force="mesh")
    except Exception as exc:
        raise VictError(f"{p}: not a readable STL ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise VictError(f"{p}: the STL has no triangles; regenerate the mesh")
    if stl_space(p) == "RAS":
        log.info("%s: header says SPACE=RAS; converting to LPS (x, y negated)", p)
        mesh = trimesh.Trimesh(vertices=mesh.vertices * np.array([-1.0, -1.0, 1.0]),
                               faces=mesh.faces, process=False)
    return mesh


def read_stl_arrays(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64, faces (F, 3) int64)`` of an STL in LPS mm, as :func:`read_stl` gives them.

    A binary STL is decoded with NumPy, without importing trimesh (a second of a command's start):
    vertices equal after rounding to 1e-8 mm are merged and kept in order of first use, which is
    trimesh's merge (``Trimesh(process=True)``) and gives the same arrays. ASCII STL goes through
    :func:`read_stl`. ``SPACE=RAS`` is converted to LPS.

    Raises
    ------
    VictError
        Missing, unreadable, truncated or empty file, or non-finite coordinates.
    """
    p = Path(path)
    if not p.is_file():
        raise VictError(f"{p}: no such mesh file")
    with open(p, "rb") as fh:
        head = fh.read(84)
        n_faces = int(np.frombuffer(head[80:84], "<u4")[0]) if len(head) == 84 else -1
        size = os.fstat(fh.fileno()).st_size
        binary = n_faces >= 0 and size == 84 + n_faces * _STL_RECORD.itemsize
        records = np.fromfile(fh, dtype=_STL_RECORD, count=n_faces) if binary else None
    if records is None:
        mesh = read_stl(p)
        return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if n_faces == 0:
        raise VictError(f"{p}: the STL has no triangles; regenerate the mesh")
    corners = records["vertices"].reshape(-1, 3).astype(np.float64)
    if not np.all(np.isfinite(corners)):
        raise VictError(f"{p}: the STL holds NaN or infinite coordinates; regenerate the mesh")
    keys = np.ascontiguousarray(np.round(corners * 1e8).astype(np.int64)).view(np.dtype((np.void, 24))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vertices, faces = corners[first[order]], rank[inverse.reshape(-1)].reshape(-1, 3).astype(np.int64)
    if re.search(rb"SPACE\s*=\s*RAS", head[:80], flags=re.IGNORECASE):
        log.info("%s: header says SPACE=RAS; converting to LPS (x, y negated)", p)
        vertices = vertices * np.array([-1.0, -1.0, 1.0])
    return vertices, faces


def write_stl(mesh: Any, path: str | os.PathLike) -> Path:
    """Write a mesh (LPS mm) as binary STL with the header ``3D Slicer output. SPACE=LPS``.

    Face normals are computed from the vertices (right-hand rule), so they are
    right even when the mesh carries none.

    Raises
    ------
    VictError
        The mesh has no faces.
    """
    p = Path(path)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise VictError(f"{p}: refusing to write an empty mesh (no faces); the surface extraction found "
                        "nothing: check the inputs")
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    records = np.zeros(len(faces), dtype=_STL_RECORD)
    records["normal"] = normals
    records["vertices"] = tri
    with atomic_file(p) as tmp, open(tmp, "wb") as fh:
        fh.write(STL_HEADER.ljust(80, b" "))
        fh.write(np.uint32(len(faces)).tobytes())
        fh.write(records.tobytes())
    return p
