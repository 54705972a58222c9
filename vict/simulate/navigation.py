"""Where to look and how to get there: surface landmarks, view targets and endoscope paths."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vict.simulate.anatomy import SIDES, SIGN
from vict.simulate.surgery import STAGES

if TYPE_CHECKING:
    from vict.simulate.phantom import Phantom

__all__ = ["landmarks", "scope_waypoints", "view_targets", "sample_air", "SCOPE_CLEARANCE_MM"]

#: Clearance from tissue that every waypoint keeps: the 4 mm scope's radius plus 0.5 mm.
SCOPE_CLEARANCE_MM = 2.5


def sample_air(ph: Phantom, stage: str, pts_lps: np.ndarray) -> np.ndarray:
    """Trilinear air fraction of ``stage`` at LPS points ``(N, 3)``."""
    from scipy.ndimage import map_coordinates

    idx = ph.lps_to_index(np.atleast_2d(pts_lps)).T
    return map_coordinates(ph.air_fraction(stage), idx, order=1, mode="nearest")


def _landmark_specs(ph: Phantom, side: str) -> list[tuple[str, tuple, tuple]]:
    """(name, side-local start point in air, direction into the tissue) per landmark."""
    an, sa = ph.params, ph.params.sides[side]
    y_e0 = sa.y_e[0]
    return [
        ("piriform_aperture", (sa.lw - 3.0, an.y_pa + 0.5, an.z_floor + 9.0), (1, 0, 0)),
        ("IT_head", (sa.it_c[0], sa.it_y[0] - 3.0, sa.it_c[1]), (0, 1, 0)),
        ("MT_head", (sa.mt_c[0], sa.mt_y[0] - 3.0, sa.mt_c[1]), (0, 1, 0)),
        ("MT_axilla", (sa.mt_c[0], sa.mt_y[0] - 3.0, min(float(an.z_ceil_ant(sa.mt_y[0], sa)) - 2.0, sa.z_ef + 5.0)),
         (0, 1, 0)),
        ("septum_anterior", (4.0, an.y_pa + 8.0, an.z_floor + 9.0), (-1, 0, 0)),
        ("septum_posterior", (4.0, an.y_ch - 8.0, an.z_floor + 6.0), (-1, 0, 0)),
        ("choana_roof", (4.5, an.y_ch - 1.5, an.z_ch_roof - 2.5), (0, 0, 1)),
        ("sphenoid_rostrum", (max(2.8, an.sep_half + 1.6), sa.sph_y[0] - 4.0, an.z_ch_roof + 4.0), (0, 1, 0)),
        ("nasofrontal_beak", (4.0, y_e0 - 4.0, float(an.z_ceil_ant(y_e0 - 4.0, sa)) - 2.5), (0, 0, 1)),
        ("ethmoid_bulla", (sa.bulla_c[0], sa.bulla_c[1], sa.bulla_c[2] - sa.bulla_ab[2] - 2.0), (0, 0, 1)),
    ]


def landmarks(ph: Phantom) -> list[dict]:
    """Landmarks on the pre air/tissue iso-surface (air fraction 0.5), visible from the nasal cavity.

    Each is found by marching from a point in the nasal airway along a direction into the
    structure until the trilinear pre air fraction crosses 0.5. ``stages`` lists the stages whose
    air fraction at the point and 0.5 mm inside it still matches ``pre`` (within 0.25), i.e. the
    tissue under the landmark has not been resected.
    """
    out = []
    ts = np.arange(-6.0, 15.0, 0.05)
    for side in SIDES:
        s = SIGN[side]
        for name, p0, d in _landmark_specs(ph, side):
            p0w = np.array([s * p0[0], p0[1], p0[2]])
            dw = np.array([s * d[0], d[1], d[2]], float)
            line = p0w + ts[:, None] * dw
            a = sample_air(ph, "pre", line)
            # first air -> tissue crossing at or after the nominal start (backing off up to 6 mm
            # when seeded anatomy puts the start inside tissue)
            j0 = int(np.searchsorted(ts, 0.0))
            in_air = np.nonzero(a >= 0.5)[0]
            first_air = in_air[in_air >= j0][0] if np.any(in_air >= j0) and a[j0] >= 0.5 else (
                in_air[in_air < j0][-1] if np.any(in_air < j0) else -1)
            below = np.nonzero(a[max(first_air, 0):] < 0.5)[0] + max(first_air, 0)
            if first_air < 0 or len(below) == 0:
                raise RuntimeError(f"landmark {side}_{name} of seed {ph.seed}: no air/tissue crossing")
            k = below[0]
            f = (a[k - 1] - 0.5) / (a[k - 1] - a[k])
            p = line[k - 1] + f * (line[k] - line[k - 1])
            probes = np.stack([p, p + 0.5 * dw])
            ref = sample_air(ph, "pre", probes)
            stages = [st for st in STAGES if np.all(np.abs(sample_air(ph, st, probes) - ref) < 0.25)]
            out.append({"label": f"{side}_{name}", "side": side, "xyz_lps": [round(float(c), 4) for c in p],
                        "normal_lps": [float(c) for c in -dw], "stages": stages})
    return out


def _primary_target(ph: Phantom, stage: str, side: str) -> np.ndarray:
    an, sa = ph.params, ph.params.sides[side]
    s = SIGN[side]
    if stage in ("pre", "maxillary"):
        p = (sa.lw + 5.0, sa.antro_c[0], sa.antro_c[1])  # through the antrostomy, in the sinus
    elif stage == "ethmoid":
        p = ((sa.xl_e0 + sa.x_lp0) / 2, (sa.y_e[0] + sa.y_bl0) / 2, (sa.z_ef + float(an.z_sb(sa.y_e[0]))) / 2)
    else:
        p = (sa.sph_open_c[0], sa.sph_y[0] + 4.0, sa.sph_open_c[1])  # through the sphenoidotomy
    return np.array([s * p[0], p[1], p[2]])


def view_targets(ph: Phantom, stage: str, side: str) -> np.ndarray:
    """``(M, 3)`` LPS: the primary target, the centroid of this stage's new resection, 6 samples of it.

    For ``pre`` the targets of ``maxillary`` (where surgery will start).
    """
    st = "maxillary" if stage == "pre" else stage
    prev = STAGES[STAGES.index(st) - 1]
    inc = ph.resection_mask(st, side) & ~ph.resection_mask(prev, side)
    idx = np.argwhere(inc)
    pts = [_primary_target(ph, st, side)]
    if len(idx):
        w = ph.index_to_lps(idx)
        pts.append(w.mean(0))
        rng = np.random.default_rng([ph.seed, STAGES.index(st), 0 if side == "L" else 1])
        pts += list(w[rng.choice(len(w), size=min(6, len(w)), replace=False)])
    return np.asarray(pts, float)


def scope_waypoints(ph: Phantom, stage: str, side: str) -> np.ndarray:
    """Shortest clear path from in front of the nostril toward the primary view target.

    Nodes are voxel centres (a ~1 mm lattice) of the side's half whose clearance, the Euclidean
    distance transform of the stage's air mask (air fraction >= 0.5) minus half a voxel, is at
    least :data:`SCOPE_CLEARANCE_MM`; Dijkstra over the 26-neighbourhood with edges weighted
    toward larger clearance; the path ends at the reachable node nearest the target and is
    thinned to one waypoint about every 2 mm.
    """
    from scipy.ndimage import distance_transform_edt
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    if side not in SIDES:
        raise ValueError(f"unknown side {side!r}; choose one of {SIDES}")
    an, sa = ph.params, ph.params.sides[side]
    s, h = SIGN[side], ph.spacing_mm
    air = ph.air_fraction(stage) >= 0.5
    # the side's half, nostril to nasopharynx, floor to skull base
    xs = sorted((s * 0.5, s * 42.0))
    lo = ph.lps_to_index(np.array([xs[0], -8.0, an.z_floor - 1.0]))
    hi = ph.lps_to_index(np.array([xs[1], 80.0, an.z_sb0 + 2.0]))
    i0 = np.maximum(np.floor(np.minimum(lo, hi)).astype(int), 0)
    i1 = np.minimum(np.ceil(np.maximum(lo, hi)).astype(int) + 1, ph.shape_zyx)
    sub = air[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
    clear = distance_transform_edt(sub, sampling=h) - h / 2
    step = max(1, int(round(1.0 / h)))
    cl = clear[::step, ::step, ::step]
    ok = cl >= SCOPE_CLEARANCE_MM
    nid = -np.ones(cl.shape, np.int64)
    nid[ok] = np.arange(ok.sum())
    rows, cols, wts = [], [], []
    offs = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) > (0, 0, 0)]
    for o in offs:
        sl_a = tuple(slice(max(0, -k), cl.shape[i] - max(0, k)) for i, k in enumerate(o))
        sl_b = tuple(slice(max(0, k), cl.shape[i] - max(0, -k)) for i, k in enumerate(o))
        both = ok[sl_a] & ok[sl_b]
        length = step * h * np.sqrt(sum(k * k for k in o))
        rows.append(nid[sl_a][both])
        cols.append(nid[sl_b][both])
        wts.append(length * (1 + 2.0 / (0.5 * (cl[sl_a][both] + cl[sl_b][both]))))
    n = int(ok.sum())
    g = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    node_idx = np.argwhere(ok)  # lattice [z, y, x]
    node_lps = ph.index_to_lps(i0 + node_idx * step)
    start_lps = np.array([s * sa.vest_c[0], -5.0, sa.vest_c[1]])
    start = int(np.argmin(np.linalg.norm(node_lps - start_lps, axis=1)))
    dist, pred = dijkstra(g, directed=False, indices=start, return_predecessors=True)
    target = _primary_target(ph, stage, side)
    reach = np.isfinite(dist)
    dt = np.linalg.norm(node_lps - target, axis=1)
    dt[~reach] = np.inf
    node = int(np.argmin(dt))
    path = [node]
    while path[-1] != start:
        path.append(int(pred[path[-1]]))
    pts = node_lps[path[::-1]]
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    keep = np.r_[np.nonzero(np.diff(np.floor(seg / 2.0)) > 0)[0] + 1]
    keep = np.unique(np.r_[0, keep, len(pts) - 1])
    return pts[keep]
