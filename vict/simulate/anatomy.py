"""Seeded sinonasal anatomy as implicit parts evaluated at arbitrary LPS points.

Frame: world = LPS millimetres (+x patient Left, +y Posterior, +z Superior). Each side's
structures are written in a side-local frame ``(xl, y, z)`` with ``xl = s * x`` the distance
lateral of the midplane (``s = +1`` for L, ``-1`` for R), so the two sides are mirror images
whose parameters are drawn independently (seeded asymmetry). The nostrils open at the anterior
face (``y ~ 0``); the nasal cavity runs posteriorly to the choana; the paranasal sinuses sit
lateral (maxillary), superolateral (ethmoid, under the skull base, medial to the orbit) and
posterosuperior (sphenoid).

A :class:`Part` maps points to occupancies (fractions of a voxel of edge ``h``) on named channels,
which :mod:`vict.simulate.phantom` composites into air / bone / fat / soft tissue:

``C`` cavity region (mucosa included), ``A`` cavity air (region shrunk by the mucosa),
``S`` solid structure inside a cavity (turbinate, septum, lamella), ``K`` bone core of a solid,
``W`` bone outside cavities (walls, plates), ``F`` orbital fat region, ``M`` soft tissue inside fat,
``P`` protected bone a surgeon keeps (lamina papyracea, skull base), ``Q`` the protected
structures grown by the safety margin (resection never reaches inside ``Q``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vict.simulate.shapes import box_sdf, ellipse_sdf, extrude, intersect, ramp, slab, superellipsoid_sdf, union

__all__ = ["SIDES", "SideAnatomy", "Anatomy", "Part", "sample_anatomy", "anatomy_parts", "safety_margin_mm",
           "ellipsoid_sdf"]

SIDES = ("L", "R")
SIGN = {"L": 1.0, "R": -1.0}

#: Mucosa thickness lining the nasal airway and the sinuses (mm).
MUCOSA_NASAL = 0.5
MUCOSA_SINUS = 0.3
#: Sinus wall thickness where no other structure is adjacent (mm).
WALL = 1.5

Channels = dict[str, np.ndarray]


def safety_margin_mm(h: float) -> float:
    """Distance kept between a resection and the protected walls.

    At least 0.75 mm and at least one voxel, so that the box-filtered resection never touches a
    voxel that the box-filtered protected wall occupies.
    """
    return max(0.75, float(h))


@dataclass(frozen=True)
class Part:
    """One implicit structure: occupancies on channels inside a side-local bounding box."""

    name: str
    side: str | None
    """``"L"``, ``"R"`` or ``None`` (midline part, evaluated in world x)."""
    lo: tuple[float, float, float]
    """Side-local bounding box minimum (xl, y, z), mm."""
    hi: tuple[float, float, float]
    fn: Callable[[np.ndarray, np.ndarray, np.ndarray, float], Channels]
    """``fn(xl, y, z, h) -> {channel: occupancy}``; arrays broadcast."""


@dataclass(frozen=True)
class SideAnatomy:
    """Parameters of one side (mm, side-local frame ``xl = s * x``)."""

    side: str
    lw: float  # lateral nasal wall (medial maxillary wall, nasal face)
    it_c: tuple[float, float]  # inferior turbinate centre (xl, z)
    it_ab: tuple[float, float]  # inferior turbinate semi-axes (xl, z)
    it_y: tuple[float, float]  # inferior turbinate anterior / posterior ends
    mt_c: tuple[float, float]  # middle turbinate body centre (xl, z)
    mt_ab: tuple[float, float]
    mt_y: tuple[float, float]
    z_ef: float  # ethmoid floor (roof of the middle meatus)
    xl_e0: float  # medial face of the ethmoid labyrinth
    x_lp0: float  # lamina papyracea at the front of the ethmoid
    lp_slope: float  # lamina moves laterally posteriorly (mm per mm)
    lp_t: float  # lamina thickness
    y_e: tuple[float, float]  # ethmoid front / back
    y_bl0: float  # basal lamella at the ethmoid floor
    bulla_c: tuple[float, float, float]
    bulla_ab: tuple[float, float, float]
    unc_x: float  # uncinate process plane
    unc_y0: float  # uncinate anterior edge at the ethmoid floor
    unc_len: float
    unc_z0: float  # uncinate inferior edge
    os_yz: tuple[float, float]  # maxillary ostium centre
    os_r: float
    max_c: tuple[float, float, float]
    max_a: tuple[float, float, float]
    sph_xl0: float  # sphenoid medial wall (intersinus septum face)
    sph_y: tuple[float, float]  # sphenoid face / back
    sph_z: tuple[float, float]
    sph_os: tuple[float, float]  # sphenoid ostium (xl, z)
    sph_os_r: float
    vest_c: tuple[float, float]  # nostril / vestibule centre (xl, z)
    vest_ab: tuple[float, float]
    cells_ant: np.ndarray = field(repr=False)  # (N, 3) Voronoi seeds, side-local
    cells_post: np.ndarray = field(repr=False)
    septa_w: float = 0.15  # half-thickness of ethmoid cell septa
    # surgery extents (seeded)
    antro_c: tuple[float, float] = (0.0, 0.0)  # antrostomy centre (y, z)
    antro_ab: tuple[float, float] = (5.0, 4.0)  # antrostomy semi-axes (y, z)
    eth_keep_bl: float = 1.0  # anterior ethmoidectomy stops this far in front of the basal lamella
    eth_sb_gap: float = 0.5  # extra distance kept below the skull base (anterior)
    post_sb_gap: float = 0.5  # the same for the posterior ethmoidectomy
    sph_open_c: tuple[float, float] = (4.0, 8.0)  # sphenoidotomy centre (xl, z)
    sph_open_ab: tuple[float, float] = (4.0, 5.0)

    def x_lp(self, y):
        """Lamina papyracea (ethmoid side) at ``y``."""
        return self.x_lp0 + self.lp_slope * (np.clip(y, self.y_e[0], self.y_e[1]) - self.y_e[0])

    def y_bl(self, z):
        """Basal lamella (coronal plate, slightly oblique) at height ``z``."""
        return self.y_bl0 + 0.25 * (z - self.z_ef)


@dataclass(frozen=True)
class Anatomy:
    """Seeded parameters of one synthetic head (mm, LPS)."""

    seed: int
    y_pa: float  # piriform aperture
    y_ch: float  # choana (posterior end of the nasal floor / septum)
    z_floor: float  # nasal floor
    z_ch_roof: float  # roof of the choana
    z_sb0: float  # skull base (ethmoid roof) at y_sb_ref
    sb_slope: float
    y_sb_ref: float
    sep_half: float  # septum half-thickness (mucosa included)
    sep_core: float  # septal bone / cartilage core half-thickness
    sep_dev: tuple[float, float, float]  # deviation amplitude (mm, +x), centre y, centre z
    x_iss: float  # intersinus septum of the sphenoid (world x)
    bone_hu: float
    sides: dict[str, SideAnatomy]

    def z_sb(self, y):
        """Ethmoid roof (underside of the skull base) at ``y``; it descends posteriorly."""
        return self.z_sb0 - self.sb_slope * (y - self.y_sb_ref)

    def x_sep(self, y, z):
        """Septum mid-surface (world x) at ``(y, z)``."""
        a, yc, zc = self.sep_dev
        return a * np.exp(-(((y - yc) / 9.0) ** 2) - ((z - zc) / 9.0) ** 2)

    def z_ceil_ant(self, y, side: SideAnatomy):
        """Nasal roof in front of the ethmoid (under the nasal bones): it slopes down anteriorly."""
        return self.z_sb(side.y_e[0]) - 1.5 - 0.9 * (side.y_e[0] - y)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


_POISSON_DARTS = 600
"""Darts thrown per box by :func:`_poisson_seeds`. Part of the specimens' definition: the seeds are the darts
that fit, and the darts come from the specimen's random stream, so another count would change every synthetic
specimen's ethmoid cells and everything drawn after them."""


def _poisson_seeds(rng: np.random.Generator, lo, hi, min_dist: float) -> np.ndarray:
    """Dart-throwing seeds in a box, at least ``min_dist`` apart: Voronoi cells of even size."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts: list[np.ndarray] = []
    for cand in rng.uniform(lo, hi, size=(_POISSON_DARTS, 3)):
        if all(np.linalg.norm(cand - p) >= min_dist for p in pts):
            pts.append(cand)
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


def _sample_side(rng: np.random.Generator, side: str, g: dict) -> SideAnatomy:
    y_pa, y_ch, z_floor, z_ch_roof = g["y_pa"], g["y_ch"], g["z_floor"], g["z_ch_roof"]
    lw = _u(rng, 14.5, 15.7)
    it_ab = (_u(rng, 2.3, 2.7), _u(rng, 4.4, 5.0))
    it_c = (lw - 4.0 + _u(rng, -0.3, 0.3), z_floor + _u(rng, 6.6, 7.4))
    it_y = (y_pa + _u(rng, 3.0, 5.5), y_ch - _u(rng, 2.0, 4.0))
    z_ef = _u(rng, 1.8, 3.4)
    mt_ab = (_u(rng, 1.6, 2.0), _u(rng, 3.8, 4.6))
    mt_c = (_u(rng, 4.7, 5.3), z_ef - _u(rng, 5.5, 6.5))
    mt_y = (y_pa + _u(rng, 9.5, 12.5), y_ch - _u(rng, 7.0, 10.0))
    xl_e0 = mt_c[0] + 1.25
    y_sf = y_ch - _u(rng, 4.0, 6.0)
    y_e = (mt_y[0] - _u(rng, 0.5, 1.5), y_sf - 1.5)
    x_lp0 = _u(rng, 13.6, 14.6)
    lp_slope = _u(rng, 0.03, 0.06)
    y_bl0 = y_e[0] + _u(rng, 0.45, 0.55) * (y_e[1] - y_e[0])
    bulla_ab = (min(3.3, (x_lp0 - xl_e0) / 2 - 0.2), _u(rng, 4.2, 5.2), _u(rng, 3.6, 4.4))
    bulla_c = ((xl_e0 + x_lp0) / 2 + 0.2, y_e[0] + bulla_ab[1] + _u(rng, 1.2, 2.5), z_ef + _u(rng, 1.0, 2.0))
    unc_x = lw - _u(rng, 2.3, 2.8)
    unc_y0 = y_e[0] - _u(rng, 2.0, 3.5)
    unc_len = _u(rng, 8.0, 10.5)
    unc_z0 = it_c[1] + it_ab[1] - 1.0
    os_r = _u(rng, 1.3, 2.0)
    os_yz = (bulla_c[1] - _u(rng, 1.0, 2.5), z_ef - _u(rng, 3.8, 5.0))
    max_a = (_u(rng, 9.5, 10.5), _u(rng, 18.0, 20.0), _u(rng, 11.8, 12.8))
    max_top = z_ef - 1.0
    max_c = (lw + 1.0 + max_a[0], y_pa + _u(rng, 20.0, 22.5), max_top - max_a[2])
    s = SIGN[side]
    sph_xl0 = s * g["x_iss"] + 0.5
    sph_z = (z_ch_roof + 1.5, min(g["z_sb_at"](y_sf) - 3.0, _u(rng, 14.0, 16.0)))
    sph_os = (float(np.clip(sph_xl0 + 2.2, 2.8, 4.6)), _u(rng, 7.0, 9.5))
    vest_c = (_u(rng, 6.0, 7.0), z_floor + _u(rng, 7.5, 9.0))
    cells_ant = _poisson_seeds(rng, (xl_e0 + 1.0, y_e[0] + 1.0, z_ef + 1.5),
                               (x_lp0 - 1.0, y_bl0 - 1.5, g["z_sb_at"](y_e[0]) - 1.5), 4.4)
    cells_post = _poisson_seeds(rng, (xl_e0 + 1.0, y_bl0 + 1.5, z_ef + 1.5),
                                (x_lp0 + lp_slope * (y_e[1] - y_e[0]) - 1.0, y_e[1] - 1.0,
                                 g["z_sb_at"](y_e[1]) - 1.5), 4.9)
    antro_ab = (_u(rng, 4.0, 7.5), _u(rng, 3.6, 5.0))
    antro_c = (os_yz[0] + _u(rng, 0.0, 3.0), os_yz[1] - _u(rng, 0.5, 1.5))
    sph_open_ab = (_u(rng, 5.0, 6.0), _u(rng, 5.0, 6.0))
    sph_open_c = (sph_os[0] + _u(rng, 2.5, 3.5), sph_os[1] + _u(rng, -0.5, 0.5))
    return SideAnatomy(
        side=side, lw=lw, it_c=it_c, it_ab=it_ab, it_y=it_y, mt_c=mt_c, mt_ab=mt_ab, mt_y=mt_y,
        z_ef=z_ef, xl_e0=xl_e0, x_lp0=x_lp0, lp_slope=lp_slope, lp_t=_u(rng, 0.3, 0.5), y_e=y_e,
        y_bl0=y_bl0, bulla_c=bulla_c, bulla_ab=bulla_ab, unc_x=unc_x, unc_y0=unc_y0, unc_len=unc_len,
        unc_z0=unc_z0, os_yz=os_yz, os_r=os_r, max_c=max_c, max_a=max_a, sph_xl0=sph_xl0,
        sph_y=(y_sf, y_sf + _u(rng, 15.0, 17.5)), sph_z=sph_z, sph_os=sph_os, sph_os_r=_u(rng, 1.0, 1.5),
        vest_c=vest_c, vest_ab=(_u(rng, 3.5, 3.9), _u(rng, 5.0, 6.0)), cells_ant=cells_ant,
        cells_post=cells_post, septa_w=_u(rng, 0.1, 0.22), antro_c=antro_c, antro_ab=antro_ab,
        eth_keep_bl=_u(rng, 0.8, 2.5), eth_sb_gap=_u(rng, 0.0, 2.0), post_sb_gap=_u(rng, 0.0, 2.0),
        sph_open_c=sph_open_c, sph_open_ab=sph_open_ab,
    )


def sample_anatomy(seed: int) -> Anatomy:
    """Draw one head's parameters from ``seed`` (same seed, same head)."""
    rng = np.random.default_rng([int(seed), 20240611])
    y_pa = _u(rng, 9.0, 11.0)
    y_ch = y_pa + _u(rng, 51.5, 57.5)
    z_floor = _u(rng, -22.8, -21.2)
    z_sb0, sb_slope, y_sb_ref = _u(rng, 21.0, 23.0), _u(rng, 0.10, 0.16), y_pa + 10.0
    g = {
        "y_pa": y_pa, "y_ch": y_ch, "z_floor": z_floor, "z_ch_roof": z_floor + _u(rng, 15.0, 17.0),
        "x_iss": _u(rng, -2.0, 2.0), "z_sb_at": lambda y: z_sb0 - sb_slope * (y - y_sb_ref),
    }
    sep_dev = (_u(rng, -1.0, 1.0), y_pa + _u(rng, 12.0, 30.0), z_floor + _u(rng, 6.0, 20.0))
    sides = {s: _sample_side(rng, s, g) for s in SIDES}
    return Anatomy(
        seed=int(seed), y_pa=y_pa, y_ch=y_ch, z_floor=z_floor, z_ch_roof=g["z_ch_roof"], z_sb0=z_sb0,
        sb_slope=sb_slope, y_sb_ref=y_sb_ref, sep_half=_u(rng, 1.1, 1.4), sep_core=_u(rng, 0.4, 0.55),
        sep_dev=sep_dev, x_iss=g["x_iss"], bone_hu=_u(rng, 1300.0, 1450.0), sides=sides,
    )


# ---------------------------------------------------------------------------------------------
# Parts


def _plane_box(x, y, z, lo, hi):
    """Cheap bound of the box ``lo..hi`` (max of plane distances; exact inside)."""
    return intersect(lo[0] - x, x - hi[0], lo[1] - y, y - hi[1], lo[2] - z, z - hi[2])


def _cavity(d: np.ndarray, h: float, mucosa: float, wall: float = 0.0) -> Channels:
    out = {"C": ramp(d, h), "A": ramp(d + np.float32(mucosa), h)}
    if wall > 0:
        out["W"] = slab(d - np.float32(wall / 2), wall / 2, h)
    return out


def _global_parts(an: Anatomy) -> list[Part]:
    y_sf_max = max(s.sph_y[0] for s in an.sides.values())
    x_ext, z_lo, z_hi = 60.0, -40.0, 40.0

    def outside_air(x, y, z, h):
        # skin of the face curves back laterally; in front of it is room air
        d = (y - (0.004 * x * x + 0.002 * (z - an.z_floor) ** 2 - 1.0)) / 1.0
        return {"C": ramp(d, h), "A": ramp(d, h)}

    def septum(x, y, z, h):
        u = x - an.x_sep(y, z)
        zt = an.z_sb(y) + 0.3
        # unbounded in x (a zero-width x range would cap the occupancy at 1/2)
        bound = union(_plane_box(0, y, z, (-99, 0.0, an.z_floor - 1.0), (99, an.y_ch, an.z_ch_roof)),
                      intersect(_plane_box(0, y, z, (-99, 0.0, an.z_ch_roof - 1.0), (99, y_sf_max + 0.5, 99)),
                                z - zt))
        occ = slab(u, an.sep_half, h) * ramp(bound, h)
        # the anterior septum is cartilage (soft-tissue density); bone from 10 mm behind the aperture
        core = slab(u, an.sep_core, h) * ramp(intersect(bound, an.y_pa + 10.0 - y), h)
        return {"S": occ, "K": core}

    def palate(x, y, z, h):
        u = z - (an.z_floor - 2.25)
        b = _plane_box(x, y, z, (-22.0, an.y_pa - 2.0, -99), (22.0, an.y_ch + 1.0, 99))
        return {"W": slab(u, 2.25, h) * ramp(b, h)}

    def face_plate(x, y, z, h):
        # maxillary / nasal-bone face with the pear-shaped piriform aperture cut out
        u = y - (an.y_pa - 1.5)
        ap = ellipse_sdf(x, z - (an.z_floor + 12.0), 13.0, 17.5)
        b = _plane_box(x, y, z, (-x_ext, -99, z_lo), (x_ext, 99, an.z_sb0 + 4.0))
        return {"W": slab(u, 1.0, h) * ramp(intersect(-ap, b), h)}

    span = (max(abs(an.x_sep(0, 0)), abs(an.sep_dev[0])) + an.sep_half + 1.0)
    return [
        Part("outside_air", None, (-x_ext, -20.0, z_lo), (x_ext, 12.0, z_hi), outside_air),
        Part("septum", None, (-span, -1.0, an.z_floor - 2.0), (span, y_sf_max + 1.5, an.z_sb0 + 5.0), septum),
        Part("hard_palate", None, (-23.0, an.y_pa - 3.0, an.z_floor - 5.5), (23.0, an.y_ch + 2.0, an.z_floor + 1.0),
             palate),
        Part("face_plate", None, (-x_ext, an.y_pa - 3.5, z_lo), (x_ext, an.y_pa + 0.5, an.z_sb0 + 5.0), face_plate),
    ]


def _side_part(sa: SideAnatomy, name: str, lo, hi, fn) -> Part:
    """A part of side ``sa`` named ``<side>_<name>``, its box as floats."""
    return Part(f"{sa.side}_{name}", sa.side, tuple(map(float, lo)), tuple(map(float, hi)), fn)


def _nasal_cavity_parts(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    """Vestibule, nasal airway (to the nasopharynx) and the nasal bone over its anterior roof."""
    y_sf = sa.sph_y[0]
    y_e0 = sa.y_e[0]
    zsb_e0 = float(an.z_sb(y_e0))

    def vestibule(x, y, z, h):
        d2 = ellipse_sdf(x - sa.vest_c[0], z - sa.vest_c[1], *sa.vest_ab)
        d = intersect(d2, -8.0 - y, y - (an.y_pa + 1.5))
        return _cavity(d, h, 0.2)

    def airway(x, y, z, h):
        ya = an.y_pa - 1.0
        top_b = intersect(z - (an.z_sb(y) - 1.5), z - an.z_ceil_ant(y, sa))
        d = union(
            _plane_box(x, y, z, (-4, ya, an.z_floor), (sa.lw, an.y_ch, an.z_ch_roof)),  # inferior, to the choana
            _plane_box(x, y, z, (-4, ya, an.z_floor), (sa.lw, y_sf - 1.5, sa.z_ef)),  # up to the middle meatus
            intersect(_plane_box(x, y, z, (-4, ya, an.z_floor), (sa.xl_e0, y_sf - 1.5, 99)), top_b),  # olfactory cleft
            intersect(_plane_box(x, y, z, (-4, ya, an.z_floor), (sa.lw, y_e0, 99)),
                      z - an.z_ceil_ant(y, sa)),  # in front of the ethmoid
            _plane_box(x, y, z, (-4, an.y_ch - 3.0, an.z_floor + 1.5), (14.0, 77.5, an.z_ch_roof)),  # nasopharynx
        )
        return _cavity(d, h, MUCOSA_NASAL)

    def nasal_bone(x, y, z, h):
        # under-surface follows the anterior nasal roof; a 2 mm plate above it
        k = 0.9
        u = (z - an.z_ceil_ant(y, sa) - 1.0) / np.sqrt(1 + k * k)
        b = _plane_box(x, y, z, (-1.0, an.y_pa - 2.5, -99), (sa.lw + 1.0, y_e0 + 0.5, 99))
        return {"W": slab(u, 1.0, h) * ramp(b, h)}

    return [
        _side_part(sa, "vestibule", (sa.vest_c[0] - 5, -9, sa.vest_c[1] - 7),
                   (sa.vest_c[0] + 5, an.y_pa + 2.5, sa.vest_c[1] + 7), vestibule),
        _side_part(sa, "nasal_airway", (-5, an.y_pa - 2, an.z_floor - 1), (sa.lw + 1, 78.5, zsb_e0 + 1), airway),
        _side_part(sa, "nasal_bone", (-1.5, an.y_pa - 3, an.z_ceil_ant(an.y_pa - 3, sa) - 1),
                   (sa.lw + 1.5, y_e0 + 1, zsb_e0 + 2), nasal_bone),
    ]


def _turbinate_body(x, y, z, ab, c, y_range):
    """A turbinate's elliptic cross-section (in x, z) extruded along y: (section sdf, |y| excess, body sdf)."""
    d2 = ellipse_sdf(x - c[0], z - c[1], ab[0], ab[1])
    yc, hl = (y_range[0] + y_range[1]) / 2, (y_range[1] - y_range[0]) / 2
    dy = np.abs(y - yc) - hl
    return d2, dy, extrude(d2, dy, 2.0)


def _turbinate_parts(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    """Inferior turbinate (scroll on a stalk from the lateral wall) and middle turbinate (on its lamella)."""
    zsb_e0 = float(an.z_sb(sa.y_e[0]))

    def turbinate_it(x, y, z, h):
        ax, az = sa.it_ab
        cx, cz = sa.it_c
        d2, dy, body = _turbinate_body(x, y, z, sa.it_ab, sa.it_c, sa.it_y)
        z_st = cz + az - 1.2
        stalk_b = _plane_box(x, y, z, (cx, sa.it_y[0] + 2, -99), (sa.lw + 0.5, sa.it_y[1] - 2, 99))
        solid = np.maximum(ramp(body, h), slab(z - z_st, 0.9, h) * ramp(stalk_b, h))
        # scroll: a bony shell 1.1 mm under the mucosa, open on its lateral-inferior quadrant
        ring = slab(ellipse_sdf(x - cx, z - cz, ax - 1.1, az - 1.1), 0.3, h)
        ring = ring * np.maximum(ramp(x - cx, h), ramp(z - cz - 0.5, h)) * ramp(extrude(d2, dy + 2.5, 1.0), h)
        bone = np.maximum(ring, slab(z - z_st, 0.3, h) * ramp(stalk_b, h))
        return {"S": solid, "K": bone}

    def turbinate_mt(x, y, z, h):
        ax, az = sa.mt_ab
        cx, cz = sa.mt_c
        d2, dy, body = _turbinate_body(x, y, z, sa.mt_ab, sa.mt_c, sa.mt_y)
        lam_b = intersect(dy, cz - z, z - (an.z_sb(y) - 1.2))
        solid = np.maximum(ramp(body, h), slab(x - cx, 0.9, h) * ramp(lam_b, h))
        ring = slab(ellipse_sdf(x - cx, z - cz, ax - 0.9, az - 0.9), 0.3, h) * ramp(extrude(d2, dy + 1.5, 1.0), h)
        lam = slab(x - cx, 0.3, h) * ramp(intersect(dy + 0.8, cz - z, z - (an.z_sb(y) - 1.0)), h)
        return {"S": solid, "K": np.maximum(ring, lam)}

    return [
        _side_part(sa, "inferior_turbinate",
                   (sa.it_c[0] - sa.it_ab[0] - 1, sa.it_y[0] - 1, sa.it_c[1] - sa.it_ab[1] - 1),
                   (sa.lw + 1.5, sa.it_y[1] + 1, sa.it_c[1] + sa.it_ab[1] + 1), turbinate_it),
        _side_part(sa, "middle_turbinate",
                   (sa.mt_c[0] - sa.mt_ab[0] - 1, sa.mt_y[0] - 1, sa.mt_c[1] - sa.mt_ab[1] - 1),
                   (sa.mt_c[0] + sa.mt_ab[0] + 1, sa.mt_y[1] + 1, zsb_e0 + 1), turbinate_mt),
    ]


def _maxillary_parts(sa: SideAnatomy) -> list[Part]:
    """The maxillary drainage path and sinus: uncinate process, maxillary ostium, maxillary sinus."""

    def uncinate(x, y, z, h):
        k = 0.5
        yf = sa.unc_y0 + k * (sa.z_ef - z)
        plane = intersect((yf - y) / np.sqrt(1 + k * k), (y - yf - sa.unc_len) / np.sqrt(1 + k * k),
                          sa.unc_z0 - z, z - (sa.z_ef + 0.3))
        inplane = ramp(plane, h)
        return {"S": slab(x - sa.unc_x, 0.6, h) * inplane, "K": slab(x - sa.unc_x, 0.22, h) * inplane}

    def max_ostium(x, y, z, h):
        d = intersect(np.sqrt((y - sa.os_yz[0]) ** 2 + (z - sa.os_yz[1]) ** 2) - sa.os_r,
                      (sa.lw - 2.0) - x, x - (sa.lw + 2.5))
        return _cavity(d, h, MUCOSA_SINUS)

    def maxillary(x, y, z, h):
        # coronal taper: wide under the orbit, narrowing toward the alveolar recess; the medial
        # wall stays at lw + 1 (first-order distance, scaled back by the taper)
        ax, ay, az = sa.max_a
        taper = 0.97 + 0.15 * np.clip((z - sa.max_c[2]) / az, -1.0, 1.0)
        xm = sa.lw + 1.0
        xs = xm + (x - xm) / taper
        d = superellipsoid_sdf(xs, y, z, sa.max_c, sa.max_a, 3.0) * np.minimum(taper, 1.0)
        return _cavity(d, h, MUCOSA_SINUS, WALL)

    lo = tuple(c - a - WALL - 1 for c, a in zip(sa.max_c, sa.max_a))
    hi = tuple(c + a * (1.15 if k == 0 else 1.0) + WALL + 1 for k, (c, a) in enumerate(zip(sa.max_c, sa.max_a)))
    return [
        _side_part(sa, "uncinate", (sa.unc_x - 1.5, sa.unc_y0 - 1, sa.unc_z0 - 1),
                   (sa.unc_x + 1.5, sa.unc_y0 + 0.5 * (sa.z_ef - sa.unc_z0) + sa.unc_len + 1, sa.z_ef + 1.5),
                   uncinate),
        _side_part(sa, "maxillary_ostium", (sa.lw - 3.0, sa.os_yz[0] - 3, sa.os_yz[1] - 3),
                   (sa.lw + 3.5, sa.os_yz[0] + 3, sa.os_yz[1] + 3), max_ostium),
        _side_part(sa, "maxillary_sinus", lo, hi, maxillary),
    ]


def _voronoi_septum_u(x, y, z, yb, trees, seeds) -> np.ndarray:
    """Distance to the bisector of the two nearest cell seeds, per ethmoid half (in front of / behind ``yb``)."""
    vor_u = np.full(x.shape, 99.0, np.float32)
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    for half, sel in enumerate((y.ravel() < yb.ravel(), y.ravel() >= yb.ravel())):
        if not sel.any() or len(seeds[half]) < 2:
            continue
        _, idx = trees[half].query(pts[sel], k=2)
        p1, p2 = seeds[half][idx[:, 0]], seeds[half][idx[:, 1]]
        q = pts[sel]
        n = p2 - p1
        u = (np.sum((q - p2) ** 2, 1) - np.sum((q - p1) ** 2, 1)) / (2 * np.linalg.norm(n, axis=1))
        vor_u.ravel()[sel] = u
    return vor_u


def _ethmoid_parts(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    """The ethmoid labyrinth: its air region, then its bony lamellae (cell septa, basal lamella, bulla)."""
    from scipy.spatial import cKDTree

    y_e0, y_e1 = sa.y_e
    x_lp1 = float(sa.x_lp(y_e1))
    zsb_e0 = float(an.z_sb(y_e0))
    trees = (cKDTree(sa.cells_ant), cKDTree(sa.cells_post))
    seeds = (sa.cells_ant, sa.cells_post)

    def eth_box(x, y, z):
        return intersect(sa.xl_e0 - x, x - sa.x_lp(y), y_e0 - y, y - y_e1, sa.z_ef - z, z - an.z_sb(y))

    def ethmoid(x, y, z, h):
        return _cavity(eth_box(x, y, z), h, 0.25)

    def ethmoid_lamellae(x, y, z, h):
        x, y, z = np.broadcast_arrays(x, y, z)
        box = eth_box(x, y, z)
        db = ellipsoid_sdf(x, y, z, sa.bulla_c, sa.bulla_ab)
        not_bulla = ramp(-db, h)  # outside the bulla
        yb = sa.y_bl(z)
        septa = slab(_voronoi_septum_u(x, y, z, yb, trees, seeds), sa.septa_w, h) * not_bulla
        floor = slab(z - sa.z_ef, 0.25, h) * not_bulla
        medial = slab(x - sa.xl_e0, 0.25, h) * ramp(intersect(y_e0 - y, y - y_e1, sa.z_ef - 0.3 - z,
                                                                 z - an.z_sb(y) - 0.3), h)
        front = slab(y - y_e0, 0.3, h)
        basal = slab((y - yb) / np.sqrt(1 + 0.25 ** 2), 0.35, h)
        plates = np.maximum(np.maximum(septa, basal), np.maximum(floor, front))
        plates = plates * ramp(box - 0.25, h)
        shell = slab(db, 0.22, h) * ramp(intersect(box - 0.25, -(sa.z_ef - 3.0 - z)), h)
        bone = np.maximum(np.maximum(plates, medial), shell)
        # the bulla's face toward the middle meatus carries mucosa
        bulla_soft = slab(db, 0.7, h) * ramp(z - sa.z_ef, h) * ramp(x - sa.x_lp(y) + 0.3, h)
        return {"S": np.maximum(bone, bulla_soft), "K": bone}

    return [
        _side_part(sa, "ethmoid_region", (sa.xl_e0 - 1, y_e0 - 1, sa.z_ef - 1), (x_lp1 + 1, y_e1 + 1, zsb_e0 + 1),
                   ethmoid),
        _side_part(sa, "ethmoid_lamellae", (sa.xl_e0 - 1, y_e0 - 1, sa.z_ef - sa.bulla_ab[2] - 1),
                   (x_lp1 + 1, y_e1 + 1, zsb_e0 + 1), ethmoid_lamellae),
    ]


def _protected_wall_parts(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    """The walls a surgeon keeps (lamina papyracea, skull base roof and cribriform plate), with their margin."""
    y_sf = sa.sph_y[0]
    y_e0, y_e1 = sa.y_e
    x_lp1 = float(sa.x_lp(y_e1))
    zsb_e0 = float(an.z_sb(y_e0))

    def lamina(x, y, z, h):
        u = x - (sa.x_lp(y) + sa.lp_t / 2)
        b = intersect(y_e0 - 1.0 - y, y - y_e1 - 1.5, sa.z_ef - 0.5 - z, z - an.z_sb(y) - 0.5)
        occ = slab(u, sa.lp_t / 2, h) * ramp(b, h)
        grow = safety_margin_mm(h)
        q = ramp(intersect(np.abs(u) - sa.lp_t / 2, b) - grow, h)
        return {"W": occ, "P": occ, "Q": q}

    def skull_base(x, y, z, h):
        zsb = an.z_sb(y)
        b_y = intersect(y_e0 - 1.0 - y, y - y_sf - 0.5)
        roof = slab(z - (zsb + 0.75), 0.75, h) * ramp(intersect(b_y, sa.xl_e0 - 0.3 - x, x - sa.x_lp(y) - 4.0), h)
        crib = slab(z - (zsb - 1.1), 0.4, h) * ramp(intersect(b_y, -0.5 - x, x - sa.xl_e0 - 0.3), h)
        grow = safety_margin_mm(h)
        q = np.maximum(
            ramp(intersect(np.abs(z - (zsb + 0.75)) - 0.75, b_y, sa.xl_e0 - 0.3 - x, x - sa.x_lp(y) - 4.0) - grow, h),
            ramp(intersect(np.abs(z - (zsb - 1.1)) - 0.4, b_y, -0.5 - x, x - sa.xl_e0 - 0.3) - grow, h))
        occ = np.maximum(roof, crib)
        return {"W": occ, "P": occ, "Q": q}

    return [
        _side_part(sa, "lamina_papyracea", (sa.x_lp0 - 3, y_e0 - 3, sa.z_ef - 3), (x_lp1 + 3, y_e1 + 3.5, zsb_e0 + 3),
                   lamina),
        _side_part(sa, "skull_base", (-1.5, y_e0 - 4, float(an.z_sb(y_sf)) - 4), (x_lp1 + 6, y_sf + 3, zsb_e0 + 4),
                   skull_base),
    ]


def _orbit_part(an: Anatomy, sa: SideAnatomy) -> Part:
    """The orbit: fat lateral to the lamina above the maxillary roof, the medial rectus in it, grown margin."""
    y_e0, y_e1 = sa.y_e
    z_of = sa.max_c[2] + sa.max_a[2] + WALL

    def orbit(x, y, z, h):
        d = intersect(sa.x_lp(y) + sa.lp_t - x, z_of - z, z - (an.z_sb0 + 5.0), (y_e0 - 8.0) - y, y - (y_e1 + 6.0))
        mr = extrude(ellipse_sdf(x - (sa.x_lp(y) + 3.8), z - (sa.z_ef + 9.0), 2.0, 4.5),
                     np.abs(y - (y_e0 + y_e1) / 2 - 3) - (y_e1 - y_e0) / 2, 2.0)
        return {"F": ramp(d, h), "M": ramp(mr, h), "Q": ramp(d - safety_margin_mm(h), h)}

    return _side_part(sa, "orbit", (sa.x_lp0 - 1, y_e0 - 9, z_of - 1), (45, y_e1 + 7, an.z_sb0 + 6), orbit)


def _sphenoid_parts(sa: SideAnatomy) -> list[Part]:
    """The sphenoid sinus and its ostium in the sphenoid face."""
    y_sf = sa.sph_y[0]

    def sphenoid(x, y, z, h):
        d = box_sdf(x, y, z, (sa.sph_xl0, y_sf, sa.sph_z[0]), (15.5, sa.sph_y[1], sa.sph_z[1]), 3.0)
        return _cavity(d, h, MUCOSA_SINUS, WALL)

    def sph_ostium(x, y, z, h):
        d = intersect(np.sqrt((x - sa.sph_os[0]) ** 2 + (z - sa.sph_os[1]) ** 2) - sa.sph_os_r,
                      (y_sf - 3.5) - y, y - (y_sf + 2.5))
        return _cavity(d, h, MUCOSA_SINUS)

    return [
        _side_part(sa, "sphenoid_sinus", (sa.sph_xl0 - 3, y_sf - 3, sa.sph_z[0] - 3),
                   (18.5, sa.sph_y[1] + 3, sa.sph_z[1] + 3), sphenoid),
        _side_part(sa, "sphenoid_ostium", (sa.sph_os[0] - 3, y_sf - 4.5, sa.sph_os[1] - 3),
                   (sa.sph_os[0] + 3, y_sf + 3.5, sa.sph_os[1] + 3), sph_ostium),
    ]


def _side_parts(an: Anatomy, sa: SideAnatomy) -> list[Part]:
    """The parts of one side, in compositing order (later parts overwrite earlier ones in the phantom)."""
    return [
        *_nasal_cavity_parts(an, sa),
        *_turbinate_parts(an, sa),
        *_maxillary_parts(sa),
        *_ethmoid_parts(an, sa),
        *_protected_wall_parts(an, sa),
        _orbit_part(an, sa),
        *_sphenoid_parts(sa),
    ]


def ellipsoid_sdf(x, y, z, c, ab):
    """First-order signed distance to an axis-aligned ellipsoid."""
    return superellipsoid_sdf(x, y, z, c, ab, 2.0)


def anatomy_parts(an: Anatomy) -> list[Part]:
    """All parts of the intact head (stage ``pre``)."""
    parts = _global_parts(an)
    for s in SIDES:
        parts += _side_parts(an, an.sides[s])
    return parts
