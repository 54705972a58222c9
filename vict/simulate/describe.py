"""JSON-able description of a phantom's anatomy: structures, key dimensions, sinus volumes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vict.simulate.anatomy import SIDES, SIGN, anatomy_parts

if TYPE_CHECKING:
    from vict.simulate.phantom import Phantom

__all__ = ["describe_anatomy", "ethmoid_cell_diameters"]


def _world(side: str, xl: float, y: float, z: float) -> list[float]:
    return [round(SIGN[side] * float(xl), 3), round(float(y), 3), round(float(z), 3)]


def _bbox(side: str, lo, hi) -> list[list[float]]:
    xs = sorted((SIGN[side] * lo[0], SIGN[side] * hi[0]))
    return [[round(xs[0], 3), round(float(lo[1]), 3), round(float(lo[2]), 3)],
            [round(xs[1], 3), round(float(hi[1]), 3), round(float(hi[2]), 3)]]


def _region(ph: Phantom, name: str) -> np.ndarray:
    """Cavity-region occupancy (channel C) of the part called ``name`` on the pCT grid."""
    from vict.simulate.voxelize import evaluate_parts

    parts = [p for p in anatomy_parts(ph.params) if p.name == name]
    return evaluate_parts(parts, ph.origin_lps, ph.spacing_mm, ph.shape_zyx, None, ("C",))["C"]


def ethmoid_cell_diameters(ph: Phantom, side: str) -> np.ndarray:
    """Equivalent-sphere diameters (mm) of the ethmoid air cells of ``side`` in ``pre``.

    Each air voxel of the ethmoid region (outside the bulla) belongs to its nearest Voronoi seed
    (anterior or posterior group by the basal lamella); a cell of ``n`` voxels has diameter
    ``(6 n v / pi)^(1/3)``.
    """
    from scipy.spatial import cKDTree

    sa = ph.params.sides[side]
    air = ph.air_fraction("pre")
    reg = _region(ph, f"{side}_ethmoid_region")
    idx = np.argwhere((air >= 0.5) & (reg >= 0.5))
    pts = ph.index_to_lps(idx)
    xl, y, z = SIGN[side] * pts[:, 0], pts[:, 1], pts[:, 2]
    c, ab = np.array(sa.bulla_c), np.array(sa.bulla_ab)
    out_bulla = (((np.stack([xl, y, z], 1) - c) / ab) ** 2).sum(1) > 1.0
    diam = []
    for seeds, sel in ((sa.cells_ant, y < sa.y_bl(z)), (sa.cells_post, y >= sa.y_bl(z))):
        sel = sel & out_bulla
        _, lab = cKDTree(seeds).query(np.stack([xl[sel], y[sel], z[sel]], 1))
        counts = np.bincount(lab, minlength=len(seeds))
        diam += list((6 * counts[counts > 0] * ph.spacing_mm ** 3 / np.pi) ** (1 / 3))
    return np.asarray(diam)


def describe_anatomy(ph: Phantom) -> dict:
    """Structures of ``ph`` (name, side, kind, dimensions mm, centre LPS, bbox LPS, volume mL)."""
    an = ph.params
    air = ph.air_fraction("pre")
    v = ph.voxel_ml
    structs: list[dict] = []
    structs.append({
        "name": "nasal_septum", "side": "C", "kind": "bone_cartilage_mucosa",
        "dims_mm": {"thickness": round(2 * an.sep_half, 3), "bone_core": round(2 * an.sep_core, 3),
                    "deviation": round(an.sep_dev[0], 3)},
        "centre_lps": [0.0, round((an.y_pa + an.y_ch) / 2, 3), round((an.z_floor + an.z_sb0) / 2, 3)],
        "bbox_lps": [[-an.sep_half, 0.0, an.z_floor], [an.sep_half, an.y_ch, an.z_sb0]],
    })
    for s in SIDES:
        sa = an.sides[s]
        vol = {}
        for key, part in (("maxillary", "maxillary_sinus"), ("ethmoid", "ethmoid_region"),
                          ("sphenoid", "sphenoid_sinus")):
            vol[key] = round(float((air * _region(ph, f"{s}_{part}")).sum()) * v, 3)
        cells = ethmoid_cell_diameters(ph, s)
        mx, ma = sa.max_c, sa.max_a
        y_e0, y_e1 = sa.y_e
        structs += [
            {"name": "nasal_cavity", "side": s, "kind": "airway",
             "dims_mm": {"length": round(an.y_ch - an.y_pa, 3), "piriform_aperture_y": round(an.y_pa, 3),
                         "choana_y": round(an.y_ch, 3), "floor_z": round(an.z_floor, 3),
                         "width_at_floor": round(sa.lw - an.sep_half, 3)},
             "centre_lps": _world(s, sa.lw / 2, (an.y_pa + an.y_ch) / 2, (an.z_floor + an.z_sb0) / 2),
             "bbox_lps": _bbox(s, (0, an.y_pa, an.z_floor), (sa.lw, an.y_ch, an.z_sb0))},
            {"name": "inferior_turbinate", "side": s, "kind": "turbinate",
             "dims_mm": {"length": round(sa.it_y[1] - sa.it_y[0], 3), "width": round(2 * sa.it_ab[0], 3),
                         "height": round(2 * sa.it_ab[1], 3)},
             "centre_lps": _world(s, sa.it_c[0], sum(sa.it_y) / 2, sa.it_c[1]),
             "bbox_lps": _bbox(s, (sa.it_c[0] - sa.it_ab[0], sa.it_y[0], sa.it_c[1] - sa.it_ab[1]),
                               (sa.lw, sa.it_y[1], sa.it_c[1] + sa.it_ab[1]))},
            {"name": "middle_turbinate", "side": s, "kind": "turbinate",
             "dims_mm": {"length": round(sa.mt_y[1] - sa.mt_y[0], 3), "width": round(2 * sa.mt_ab[0], 3),
                         "height": round(2 * sa.mt_ab[1], 3)},
             "centre_lps": _world(s, sa.mt_c[0], sum(sa.mt_y) / 2, sa.mt_c[1]),
             "bbox_lps": _bbox(s, (sa.mt_c[0] - sa.mt_ab[0], sa.mt_y[0], sa.mt_c[1] - sa.mt_ab[1]),
                               (sa.mt_c[0] + sa.mt_ab[0], sa.mt_y[1], float(an.z_sb(sa.mt_y[0]))))},
            {"name": "uncinate_process", "side": s, "kind": "bony_plate",
             "dims_mm": {"thickness_bone": 0.44, "length": round(sa.unc_len, 3), "height": round(sa.z_ef - sa.unc_z0, 3)},
             "centre_lps": _world(s, sa.unc_x, sa.unc_y0 + sa.unc_len / 2, (sa.unc_z0 + sa.z_ef) / 2),
             "bbox_lps": _bbox(s, (sa.unc_x - 0.6, sa.unc_y0, sa.unc_z0),
                               (sa.unc_x + 0.6, sa.unc_y0 + sa.unc_len + 0.5 * (sa.z_ef - sa.unc_z0), sa.z_ef))},
            {"name": "maxillary_sinus", "side": s, "kind": "sinus", "volume_ml": vol["maxillary"],
             "dims_mm": {"width": round(2 * ma[0], 3), "depth": round(2 * ma[1], 3), "height": round(2 * ma[2], 3),
                         "ostium_diameter": round(2 * sa.os_r, 3)},
             "centre_lps": _world(s, *mx),
             "bbox_lps": _bbox(s, [c - a for c, a in zip(mx, ma)], [c + a for c, a in zip(mx, ma)])},
            {"name": "ethmoid_labyrinth", "side": s, "kind": "sinus", "volume_ml": vol["ethmoid"],
             "dims_mm": {"width_front": round(sa.x_lp0 - sa.xl_e0, 3), "length": round(y_e1 - y_e0, 3),
                         "basal_lamella_y": round(sa.y_bl0, 3), "n_cells": int(len(cells)),
                         "cell_diameters": [round(float(d), 2) for d in cells],
                         "septum_thickness": round(2 * sa.septa_w, 3)},
             "centre_lps": _world(s, (sa.xl_e0 + sa.x_lp0) / 2, (y_e0 + y_e1) / 2, (sa.z_ef + an.z_sb0) / 2),
             "bbox_lps": _bbox(s, (sa.xl_e0, y_e0, sa.z_ef), (float(sa.x_lp(y_e1)), y_e1, float(an.z_sb(y_e0))))},
            {"name": "ethmoid_bulla", "side": s, "kind": "air_cell",
             "dims_mm": {k: round(2 * a, 3) for k, a in zip(("width", "depth", "height"), sa.bulla_ab)},
             "centre_lps": _world(s, *sa.bulla_c),
             "bbox_lps": _bbox(s, [c - a for c, a in zip(sa.bulla_c, sa.bulla_ab)],
                               [c + a for c, a in zip(sa.bulla_c, sa.bulla_ab)])},
            {"name": "lamina_papyracea", "side": s, "kind": "protected_bone",
             "dims_mm": {"thickness": round(sa.lp_t, 3), "x_front": round(sa.x_lp0, 3),
                         "x_back": round(float(sa.x_lp(y_e1)), 3)},
             "centre_lps": _world(s, float(sa.x_lp((y_e0 + y_e1) / 2)), (y_e0 + y_e1) / 2, (sa.z_ef + an.z_sb0) / 2),
             "bbox_lps": _bbox(s, (sa.x_lp0, y_e0, sa.z_ef), (float(sa.x_lp(y_e1)) + sa.lp_t, y_e1, an.z_sb0))},
            {"name": "skull_base", "side": s, "kind": "protected_bone",
             "dims_mm": {"thickness": 1.5, "z_front": round(float(an.z_sb(y_e0)), 3),
                         "z_back": round(float(an.z_sb(y_e1)), 3)},
             "centre_lps": _world(s, sa.x_lp0 / 2, (y_e0 + y_e1) / 2, float(an.z_sb((y_e0 + y_e1) / 2))),
             "bbox_lps": _bbox(s, (0, y_e0, float(an.z_sb(y_e1))), (float(sa.x_lp(y_e1)) + 4, sa.sph_y[0],
                                                                     float(an.z_sb(y_e0)) + 1.5))},
            {"name": "sphenoid_sinus", "side": s, "kind": "sinus", "volume_ml": vol["sphenoid"],
             "dims_mm": {"width": round(15.5 - sa.sph_xl0, 3), "depth": round(sa.sph_y[1] - sa.sph_y[0], 3),
                         "height": round(sa.sph_z[1] - sa.sph_z[0], 3), "ostium_diameter": round(2 * sa.sph_os_r, 3),
                         "face_y": round(sa.sph_y[0], 3)},
             "centre_lps": _world(s, (sa.sph_xl0 + 15.5) / 2, sum(sa.sph_y) / 2, sum(sa.sph_z) / 2),
             "bbox_lps": _bbox(s, (sa.sph_xl0, sa.sph_y[0], sa.sph_z[0]), (15.5, sa.sph_y[1], sa.sph_z[1]))},
        ]
    return {
        "seed": ph.seed,
        "frame": "LPS mm; arrays [z, y, x]; x(i) = origin + spacing * i",
        "grid": {"origin_lps": [float(c) for c in ph.origin_lps], "spacing_mm": ph.spacing_mm,
                 "shape_zyx": list(ph.shape_zyx)},
        "bone_hu": round(an.bone_hu, 1),
        "structures": structs,
        "removed_ml": ph.removed_ml(),
    }
