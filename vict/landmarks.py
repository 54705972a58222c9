"""The landmark file a user makes for a reconstruction: a template of the CT landmarks to place in 3D Slicer.

Registration pairs the landmarks on the pCT (``landmarks_ct.fcsv``) with the same labels placed on the
reconstruction of one interval and side (``landmarks_rec_<interval>_<side>.fcsv`` or ``.mrk.json``). The
template lists the CT landmarks of that side as unplaced points of a Slicer point list; loaded in Slicer
beside ``fuse/recon.stl``, its points are placed one after another (data/README.md gives the steps).
"""

from __future__ import annotations

import os
from pathlib import Path

from vict.errors import VictError
from vict.io.markups_json import read_markups, write_markups_template

__all__ = ["side_labels", "write_landmark_template"]


def side_labels(labels: list[str], descriptions: list[str], side: str) -> list[int]:
    """Indices of the landmarks of ``side`` (``L``/``R``): label prefix ``L_``/``R_`` (or ``L-``, ``L ``) or a
    description naming the side; every landmark when none is marked with a side."""
    if side not in ("L", "R"):
        raise VictError(f"side must be L or R, got {side!r}")

    def side_of(label: str, desc: str) -> str | None:
        head = label.strip()[:2].upper()
        if head in ("L_", "L-", "L ", "R_", "R-", "R "):
            return head[0]
        words = desc.lower().replace(",", " ").split()
        for k, w in enumerate(words[:-1]):
            if w == "side" and words[k + 1] in ("l", "r", "left", "right"):
                return words[k + 1][0].upper()
        return None

    sides = [side_of(lab, desc) for lab, desc in zip(labels, descriptions)]
    if all(s is None for s in sides):
        return list(range(len(labels)))
    return [k for k, s in enumerate(sides) if s == side or s is None]


def write_landmark_template(ct_landmarks: str | os.PathLike, out: str | os.PathLike, side: str) -> dict:
    """Write a .mrk.json template with the CT landmarks of ``side`` as unplaced points; return a summary."""
    out = Path(out)
    if not out.name.lower().endswith(".mrk.json"):
        raise VictError(f"{out}: the template is a Slicer markups JSON file (.mrk.json): only that format "
                        "records unplaced points")
    markups = read_markups(ct_landmarks)
    keep = side_labels(markups.labels, markups.descriptions, side)
    if len(keep) < 3:
        raise VictError(f"{ct_landmarks}: {len(keep)} landmarks for side {side}; registration needs at least 3")
    labels = [markups.labels[k] for k in keep]
    write_markups_template(labels, out, descriptions=[markups.descriptions[k] for k in keep],
                           name=out.name.removesuffix(".mrk.json"))
    return {"template": str(out), "side": side, "labels": labels}
