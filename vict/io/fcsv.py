"""3D Slicer point lists (.fcsv): read every Slicer dialect, write Slicer 5 style in LPS.

Dialects read (docs/design.md §5):

- Slicer 3 ``# Fiducial List file``: rows ``label,x,y,z,sel,vis``, RAS.
- Slicer 4.x ``# Markups fiducial file version = 4.x`` with ``# CoordinateSystem = 0``
  (RAS) or ``1`` (LPS); ``2`` (IJK) is refused: it needs the volume it refers to.
- Slicer 4.11+ / 5.x with ``# CoordinateSystem = RAS`` or ``LPS``, and the 14- or
  16-column ``# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID[,level,presentation]``.

A file without a CoordinateSystem line is RAS: Slicer 3 files are RAS, and
Slicer 4's reader starts from RAS (``coordinateSystemFlag = 0``) unless the
line says otherwise. Columns are located by the ``# columns`` header when it
is present, else by the fixed layout of the dialect (as Slicer does: a file
without a ``# Markups fiducial file version`` line is Slicer 3). Fields are parsed
as CSV (quoted labels may contain commas). Duplicate labels are an error:
labels join landmarks across files (registration pairs them by label), so a
duplicate would pair the wrong points. A point with an empty label is named
``P-<n>`` (its 1-based position in the file).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_file

__all__ = ["Markups", "read_fcsv", "write_fcsv", "WRITE_VERSION", "WRITE_COLUMNS"]

#: The header Slicer 5.6 writes; vict writes the same.
WRITE_VERSION = "5.6"
WRITE_COLUMNS = ("id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc",
                 "associatedNodeID", "level", "presentation")
_SLICER4_COLUMNS = WRITE_COLUMNS[:14]
_SLICER3_COLUMNS = ("label", "x", "y", "z", "sel", "vis")
_LPS_FROM_RAS = np.array([-1.0, -1.0, 1.0])


@dataclass
class Markups:
    """Named points in LPS mm.

    Attributes
    ----------
    labels
        One label per point, unique.
    points_lps
        (N, 3) LPS coordinates in mm.
    descriptions
        One description per point ("" when none).
    coordinate_system
        The frame the file stored ("RAS" or "LPS"); informational.
    """

    labels: list[str]
    points_lps: np.ndarray
    descriptions: list[str] = field(default_factory=list)
    coordinate_system: str = "LPS"

    def __post_init__(self) -> None:
        self.points_lps = np.asarray(self.points_lps, dtype=float).reshape(-1, 3)
        if len(self.labels) != len(self.points_lps):
            raise ValueError(f"{len(self.labels)} labels for {len(self.points_lps)} points")
        if not self.descriptions:
            self.descriptions = [""] * len(self.labels)
        if len(self.descriptions) != len(self.labels):
            raise ValueError(f"{len(self.descriptions)} descriptions for {len(self.labels)} points")

    def point(self, label: str) -> np.ndarray:
        """The LPS point with this label."""
        try:
            return self.points_lps[self.labels.index(label)]
        except ValueError:
            raise KeyError(label) from None


def _coordinate_system(value: str, path: Path, line_no: int) -> str:
    v = value.strip().upper()
    if v in ("0", "RAS"):
        return "RAS"
    if v in ("1", "LPS"):
        return "LPS"
    if v in ("2", "IJK"):
        raise VictError(f"{path}:{line_no}: CoordinateSystem IJK (voxel indices) is not supported; "
                        "save the markups from Slicer in LPS or RAS")
    raise VictError(f"{path}:{line_no}: unknown CoordinateSystem {value.strip()!r}; expected RAS, LPS, 0 or 1")


def read_fcsv(path: str | os.PathLike) -> Markups:
    """Read a Slicer .fcsv file (any dialect) into LPS points.

    Raises
    ------
    VictError
        Unreadable file, IJK coordinates, non-numeric or NaN coordinates, no
        points, or duplicate labels; the message names the file and line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise VictError(f"{p}: cannot read the markups file ({exc})") from exc
    system = "RAS"
    columns: tuple[str, ...] | None = None
    versioned = False
    rows: list[tuple[int, list[str]]] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped.lstrip("#").strip()
            key, _, value = body.partition("=")
            key = key.strip().lower()
            if key == "markups fiducial file version":
                versioned = True
            elif key == "coordinatesystem":
                system = _coordinate_system(value, p, line_no)
            elif key == "columns":
                columns = tuple(c.strip() for c in value.split(","))
            continue
        rows.append((line_no, next(csv.reader([line], skipinitialspace=False))))
    if columns is None:
        columns = _SLICER4_COLUMNS if versioned else _SLICER3_COLUMNS
    index = {name: i for i, name in enumerate(columns)}
    if not {"x", "y", "z"} <= index.keys():
        raise VictError(f"{p}: the '# columns' header has no x, y, z columns: {', '.join(columns)}")
    label_col = index.get("label")
    desc_col = index.get("desc")

    labels, descriptions, points = [], [], []
    seen: dict[str, int] = {}
    for line_no, fields in rows:
        try:
            xyz = [float(fields[index[c]]) for c in ("x", "y", "z")]
        except (IndexError, ValueError):
            raise VictError(f"{p}:{line_no}: expected numeric x, y, z in columns "
                            f"{index['x'] + 1}-{index['z'] + 1}, got {fields[1:4]!r}; fix the line") from None
        if not all(math.isfinite(v) for v in xyz):
            raise VictError(f"{p}:{line_no}: coordinates {xyz} are not finite (an unplaced point?); "
                            "place or delete the point in Slicer")
        label = fields[label_col].strip() if label_col is not None and label_col < len(fields) else ""
        label = label or f"P-{len(labels) + 1}"
        if label in seen:
            raise VictError(f"{p}:{line_no}: label {label!r} already used on line {seen[label]}; labels "
                            "pair landmarks across files, so make them unique")
        seen[label] = line_no
        desc = fields[desc_col] if desc_col is not None and desc_col < len(fields) else ""
        labels.append(label)
        descriptions.append(desc)
        points.append(xyz)
    if not points:
        raise VictError(f"{p}: no points in the markups file; place landmarks in Slicer and save again")
    pts = np.array(points, dtype=float)
    if system == "RAS":
        pts = pts * _LPS_FROM_RAS
    return Markups(labels=labels, points_lps=pts, descriptions=descriptions, coordinate_system=system)


def _number(v: float) -> str:
    # repr gives the shortest string that reads back to the same double.
    text = repr(float(v) + 0.0)
    return re.sub(r"\.0$", "", text)


def write_fcsv(markups: Markups, path: str | os.PathLike) -> Path:
    """Write markups as Slicer 5.6 writes them: LPS, 16 columns, labels CSV-quoted when needed.

    Coordinates are written with full double precision, so a round trip is exact.
    """
    p = Path(path)
    if len(markups.labels) == 0:
        raise ValueError("write_fcsv: no points to write")
    if len(set(markups.labels)) != len(markups.labels):
        raise ValueError("write_fcsv: labels must be unique")
    buf = io.StringIO()
    buf.write(f"# Markups fiducial file version = {WRITE_VERSION}\n")
    buf.write("# CoordinateSystem = LPS\n")
    buf.write(f"# columns = {','.join(WRITE_COLUMNS)}\n")
    writer = csv.writer(buf, lineterminator="\n")
    for k, (label, desc, pt) in enumerate(zip(markups.labels, markups.descriptions, markups.points_lps),
                                          start=1):
        writer.writerow([k, *(_number(v) for v in pt), 0, 0, 0, 1, 1, 1, 0, label, desc, "", "", ""])
    with atomic_file(p) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")
    return p
