"""Endoscopic sinus surgery on the implicit phantom: cumulative, seeded resections per side.

Stages (cumulative, as in the viCT study):

- ``maxillary``: uncinectomy and a maxillary antrostomy (an elliptical window, 8-15 mm wide,
  through the medial maxillary wall into the middle meatus, above the inferior turbinate);
- ``ethmoid``: adds the ethmoid bulla and the anterior ethmoid cell septa (up to, not through,
  the basal lamella);
- ``complete``: adds the basal lamella and the posterior ethmoid septa, and opens the sphenoid
  face around its ostium (sphenoidotomy).

Each resection is a part on channel ``R`` (the fraction of a voxel removed). The phantom removes
only outside the protected structures grown by the safety margin (channel ``Q`` of
:mod:`vict.simulate.anatomy`), so the lamina papyracea, the skull base and the orbit are never
touched; the middle turbinate, the inferior turbinate and the septum lie outside every shape.
"""

from __future__ import annotations

import numpy as np

from vict.simulate.anatomy import Anatomy, Part, SideAnatomy, ellipsoid_sdf
from vict.simulate.shapes import intersect, ramp, union

__all__ = ["STAGES", "POSTOP_STAGES", "resection_parts"]

STAGES = ("pre", "maxillary", "ethmoid", "complete")
POSTOP_STAGES = STAGES[1:]


def _maxillary(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    it_top = sa.it_c[1] + sa.it_ab[1]
    k = 0.5

    def uncinectomy(x, y, z, h):
        yf = sa.unc_y0 + k * (sa.z_ef - z)
        d = intersect(np.abs(x - sa.unc_x) - 1.0, (yf - 1.0 - y) / np.sqrt(1 + k * k),
                      (y - yf - sa.unc_len - 1.0) / np.sqrt(1 + k * k), it_top + 0.4 - z, z - (sa.z_ef - 0.2))
        return {"R": ramp(d, h)}

    def antrostomy(x, y, z, h):
        (cy, cz), (ay, az) = sa.antro_c, sa.antro_ab
        d2 = (np.sqrt(((y - cy) / ay) ** 2 + ((z - cz) / az) ** 2) - 1) * min(ay, az)
        d = intersect(d2, (sa.lw - 2.0) - x, x - (sa.lw + 3.5), it_top + 0.4 - z, z - (sa.z_ef - 0.8))
        return {"R": ramp(d, h)}

    (cy, cz), (ay, az) = sa.antro_c, sa.antro_ab
    y_u1 = sa.unc_y0 + k * (sa.z_ef - sa.unc_z0) + sa.unc_len + 2
    return [
        Part(f"{sa.side}_uncinectomy", sa.side, (sa.unc_x - 2, sa.unc_y0 - 2, it_top - 1),
             (sa.unc_x + 2, y_u1, sa.z_ef + 1), uncinectomy),
        Part(f"{sa.side}_antrostomy", sa.side, (sa.lw - 3, cy - ay - 1, cz - az - 1), (sa.lw + 4.5, cy + ay + 1,
                                                                                       cz + az + 1), antrostomy),
    ]


def _ethmoid(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    y_e0 = sa.y_e[0]
    x0 = sa.xl_e0 + 0.5  # keep the medial ethmoid plate beside the middle turbinate

    def anterior(x, y, z, h):
        d = intersect(x0 - x, x - sa.x_lp(y), (y_e0 - 0.6) - y, y - (sa.y_bl(z) - sa.eth_keep_bl),
                      (sa.z_ef - 1.2) - z, z - (an.z_sb(y) - sa.eth_sb_gap))
        db = ellipsoid_sdf(x, y, z, sa.bulla_c, sa.bulla_ab) - 0.8
        return {"R": ramp(intersect(union(d, db), x0 - x), h)}

    bc, ba = sa.bulla_c, sa.bulla_ab
    return [Part(f"{sa.side}_anterior_ethmoidectomy", sa.side, (x0 - 1, y_e0 - 2, bc[2] - ba[2] - 2),
                 (float(sa.x_lp(sa.y_bl0)) + 1, sa.y_bl(an.z_sb0) + 1, float(an.z_sb(y_e0)) + 1), anterior)]


def _complete(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    y_e1 = sa.y_e[1]
    x0 = sa.xl_e0 + 0.5
    y_sf = sa.sph_y[0]

    def posterior(x, y, z, h):
        d = intersect(x0 - x, x - sa.x_lp(y), (sa.y_bl(z) - sa.eth_keep_bl - 0.5) - y, y - (y_e1 + 0.2),
                      (sa.z_ef - 1.2) - z, z - (an.z_sb(y) - sa.post_sb_gap))
        return {"R": ramp(d, h)}

    # keep the nasal septum and the intersinus septum
    x_min = max(1.9 + abs(an.sep_dev[0]) * 0.1 + an.sep_half, sa.sph_xl0 + 0.2)

    def sphenoidotomy(x, y, z, h):
        (cx, cz), (ax, az) = sa.sph_open_c, sa.sph_open_ab
        d2 = (np.sqrt(((x - cx) / ax) ** 2 + ((z - cz) / az) ** 2) - 1) * min(ax, az)
        d = intersect(d2, (y_sf - 6.0) - y, y - (y_sf + 3.5), x_min - x)
        return {"R": ramp(d, h)}

    (cx, cz), (ax, az) = sa.sph_open_c, sa.sph_open_ab
    return [
        Part(f"{sa.side}_posterior_ethmoidectomy", sa.side, (x0 - 1, sa.y_bl0 - 6, sa.z_ef - 2),
             (float(sa.x_lp(y_e1)) + 1, y_e1 + 1.5, float(an.z_sb(sa.y_bl0)) + 1), posterior),
        Part(f"{sa.side}_sphenoidotomy", sa.side, (cx - ax - 1, y_sf - 7, cz - az - 1), (cx + ax + 1, y_sf + 4.5,
                                                                                         cz + az + 1), sphenoidotomy),
    ]


_BUILDERS = {"maxillary": _maxillary, "ethmoid": _ethmoid, "complete": _complete}


def resection_parts(an: Anatomy, stage: str, side: str) -> list[Part]:
    """Resection parts (channel ``R``) of ``side`` up to and including ``stage`` (cumulative)."""
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; choose one of {STAGES}")
    parts: list[Part] = []
    for st in POSTOP_STAGES[: STAGES.index(stage)]:
        parts += _BUILDERS[st](an, an.sides[side])
    return parts
