"""3D Slicer markups JSON (.mrk.json): read point lists into LPS, write templates of points to place.

Slicer 5 saves a point list as ``.mrk.json`` by default: ``{"@schema": ..., "markups": [{"type":
"Fiducial", "coordinateSystem": "LPS" | "RAS", "controlPoints": [{"label", "position": [x, y, z],
"positionStatus": "defined" | "preview" | "undefined", ...}]}]}``. Unlike .fcsv it records whether each
point was placed, so a *template* (labels, no positions) can be loaded in Slicer and its points placed one
after another with the Markups module's place tool; :func:`read_markups` refuses a file with points that
are still unplaced, naming them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_file
from vict.io.fcsv import Markups, read_fcsv

__all__ = ["read_markups_json", "write_markups_template", "read_markups", "SCHEMA"]

SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/"
          "markups-schema-v1.0.3.json#")
_LPS_FROM_RAS = np.array([-1.0, -1.0, 1.0])


def read_markups_json(path: str | os.PathLike) -> Markups:
    """Read the first point list of a Slicer .mrk.json into LPS mm; every point must be placed."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        node = doc["markups"][0]
        points = node.get("controlPoints", [])
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise VictError(f"{path}: not a Slicer markups JSON file ({exc}); save the point list from Slicer "
                        "as .mrk.json or .fcsv") from None
    system = str(node.get("coordinateSystem", "LPS")).upper()
    if system not in ("LPS", "RAS"):
        raise VictError(f"{path}: coordinateSystem {system!r}; expected LPS or RAS")
    unplaced = [str(p.get("label", "")) for p in points if p.get("positionStatus", "defined") != "defined"]
    if unplaced:
        raise VictError(f"{path}: {len(unplaced)} of {len(points)} points are not placed yet "
                        f"({', '.join(unplaced[:6])}{', ...' if len(unplaced) > 6 else ''}); place them in "
                        "Slicer (Markups module, place tool) and save again")
    labels = [str(p.get("label", "")).strip() or f"P-{k + 1}" for k, p in enumerate(points)]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise VictError(f"{path}: duplicate labels {', '.join(dup)}; labels pair landmarks across files")
    try:
        xyz = np.array([[float(v) for v in p["position"]] for p in points], dtype=float).reshape(-1, 3)
    except (KeyError, TypeError, ValueError) as exc:
        raise VictError(f"{path}: a control point has no valid position ({exc})") from None
    if system == "RAS":
        xyz = xyz * _LPS_FROM_RAS
    return Markups(labels=labels, points_lps=xyz,
                   descriptions=[str(p.get("description", "")) for p in points], coordinate_system=system)


def read_markups(path: str | os.PathLike) -> Markups:
    """A Slicer point list, .fcsv (any dialect) or .mrk.json, in LPS mm."""
    name = Path(path).name.lower()
    return read_markups_json(path) if name.endswith(".json") else read_fcsv(path)


def write_markups_template(labels: list[str], path: str | os.PathLike, *, descriptions: list[str] | None = None,
                           name: str = "landmarks") -> Path:
    """Write a Slicer .mrk.json point list with these labels and no positions (every point unplaced)."""
    descriptions = descriptions or [""] * len(labels)
    points = [{"id": str(k + 1), "label": lab, "description": desc, "associatedNodeID": "",
               "position": [0.0, 0.0, 0.0], "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
               "selected": True, "locked": False, "visibility": True, "positionStatus": "undefined"}
              for k, (lab, desc) in enumerate(zip(labels, descriptions, strict=True))]
    doc = {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "coordinateSystem": "LPS",
                                          "coordinateUnits": "mm", "locked": False, "labelFormat": "%N-%d",
                                          "controlPoints": points, "name": name}]}
    path = Path(path)
    with atomic_file(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return path
