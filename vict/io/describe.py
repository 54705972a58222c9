"""Human-readable descriptions of vict's inputs and outputs (``vict info PATH``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vict.errors import VictError

__all__ = ["describe"]

_MESH_SUFFIXES = (".stl", ".ply", ".obj")


def _vec(values: object, fmt: str = "{:.4g}") -> str:
    return "(" + ", ".join(fmt.format(float(v)) for v in np.asarray(values, float).ravel()) + ")"


def _describe_ct(path: Path) -> list[str]:
    from vict.io.ct import read_ct
    from vict.io.dicom_series import scan_folder

    lines = []
    if path.is_dir():
        series = scan_folder(path)
        lines.append(f"DICOM folder with {len(series)} series:")
        for s in series.values():
            lines.append(f"  series {s.uid}: {s.description or '(no description)'}, modality {s.modality}, "
                         f"patient {s.patient_id or '(none)'}, {len(s.files)} slices")
        if len(series) > 1:
            lines.append("  (several series: read one with series_uid)")
            return lines
    ct = read_ct(path)
    nz, ny, nx = ct.hu.shape
    hu = ct.hu
    p = np.percentile(hu, [1, 50, 99])
    lines += [
        f"CT volume {path}",
        f"  size (x, y, z): {nx} x {ny} x {nz} voxels, dtype {hu.dtype}",
        f"  spacing (x, y, z): {_vec(ct.spacing)} mm",
        f"  origin (LPS): {_vec(ct.origin, '{:.3f}')} mm",
        "  direction (columns = x, y, z axes):",
        *(f"    {_vec(row, '{:+.4f}')}" for row in np.asarray(ct.direction)),
        f"  HU min / max: {float(hu.min()):g} / {float(hu.max()):g}; p1 / p50 / p99: "
        f"{p[0]:g} / {p[1]:g} / {p[2]:g}",
    ]
    if ct.meta.get("resampled"):
        lines.append("  (slices resampled: uneven spacing or gantry tilt)")
    return lines


def _describe_fcsv(path: Path) -> list[str]:
    from vict.io.fcsv import read_fcsv

    m = read_fcsv(path)
    lines = [f"Markups {path}", f"  coordinate system in file: {m.coordinate_system}",
             f"  {len(m.labels)} points (LPS mm):"]
    width = max(len(label) for label in m.labels)
    lines += [f"    {label:<{width}}  {_vec(pt, '{:9.3f}')}" for label, pt in zip(m.labels, m.points_lps)]
    return lines


def _describe_mesh(path: Path) -> list[str]:
    from vict.io.mesh import read_mesh, stl_space

    mesh = read_mesh(path)
    lo, hi = mesh.bounds
    lines = [f"Mesh {path}"]
    if path.suffix.lower() == ".stl":
        lines.append(f"  header SPACE: {stl_space(path) or '(none, read as LPS)'}")
    lines += [
        f"  vertices: {len(mesh.vertices)}, faces: {len(mesh.faces)}",
        f"  bounds (LPS mm): min {_vec(lo, '{:.3f}')}, max {_vec(hi, '{:.3f}')}",
        f"  watertight: {'yes' if mesh.is_watertight else 'no'}",
    ]
    if mesh.is_watertight:
        lines.append(f"  volume: {abs(float(mesh.volume)):.4g} mm^3")
    lines.append(f"  surface area: {float(mesh.area):.4g} mm^2")
    return lines


def describe(path: str | os.PathLike) -> str:
    """Describe a CT (DICOM folder, .nrrd, .nii.gz), a .fcsv markups file or a mesh (.stl, .ply, .obj).

    Returns
    -------
    str
        Several lines, no trailing newline.

    Raises
    ------
    VictError
        Missing path or a type vict does not know.
    """
    from vict.io.ct import volume_kind

    p = Path(path)
    if not p.exists():
        raise VictError(f"{p}: no such file or folder")
    name = p.name.lower()
    if volume_kind(p) is not None:
        lines = _describe_ct(p)
    elif name.endswith(".fcsv"):
        lines = _describe_fcsv(p)
    elif name.endswith(_MESH_SUFFIXES):
        lines = _describe_mesh(p)
    else:
        raise VictError(f"{p}: unknown file type; vict info reads DICOM folders, .nrrd, .nii.gz, .fcsv, "
                        ".stl, .ply and .obj")
    return "\n".join(lines)
