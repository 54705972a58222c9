"""The synthetic sinonasal phantom: truth fractions, CT intensities, resections and volumes.

Frame and grid: world = LPS millimetres; volumes are indexed ``[z, y, x]`` with identity
direction and ``x(i) = origin + spacing * i`` for each axis (``origin_lps`` is the centre of voxel
``[0, 0, 0]`` in x, y, z order). The grid covers 84 mm (L-R) x 88 mm (A-P) x 58 mm (S-I) around
the nasal cavity, with room air in front of the face so that the nostrils open anteriorly.

Every value is computed from the implicit anatomy (:mod:`vict.simulate.anatomy`) and resections
(:mod:`vict.simulate.surgery`) evaluated at voxel centres, with analytic partial volume; an
interval CT with a rigid offset is evaluated at the transformed points, never resampled.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from vict.simulate.anatomy import SIDES, Anatomy, anatomy_parts, sample_anatomy
from vict.simulate.surgery import STAGES, resection_parts
from vict.simulate.voxelize import evaluate_parts as _evaluate

__all__ = ["STAGES", "SIDES", "PROTECTED", "Phantom", "make_phantom", "HU"]

log = logging.getLogger(__name__)

#: The structures a surgeon keeps, by their anatomy part names (label 1, 2, 3 of :meth:`Phantom.protected_labels`).
PROTECTED = ("lamina_papyracea", "skull_base", "orbit")
#: Grid extent (world LPS, mm): [lo, hi) per axis x, y, z.
EXTENT = ((-42.0, 42.0), (-8.0, 80.0), (-30.0, 28.0))


@dataclass(frozen=True)
class _HU:
    air: float = -1000.0
    soft: float = 40.0
    fat: float = -80.0
    psf_fwhm_mm: float = 0.65
    noise_sd: float = 15.0
    noise_corr_vox: float = 0.7


#: CT intensity model (bone density is seeded per head: :attr:`Anatomy.bone_hu`).
HU = _HU()


@dataclass
class _Fractions:
    air: np.ndarray
    bone: np.ndarray
    fat: np.ndarray


@dataclass
class Phantom:
    """A synthetic head: truth fractions, CT and resections per stage (see module docstring)."""

    seed: int
    spacing_mm: float
    origin_lps: np.ndarray
    shape_zyx: tuple[int, int, int]
    params: Anatomy = field(repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    # -- grid ----------------------------------------------------------------------------------
    @property
    def voxel_ml(self) -> float:
        """Volume of one voxel in mL."""
        return self.spacing_mm ** 3 / 1000.0

    def index_to_lps(self, idx_zyx: np.ndarray) -> np.ndarray:
        """Voxel indices ``(..., 3)`` in [z, y, x] order to LPS points ``(..., 3)`` (x, y, z)."""
        return self.origin_lps + self.spacing_mm * np.asarray(idx_zyx, float)[..., ::-1]

    def lps_to_index(self, pts_lps: np.ndarray) -> np.ndarray:
        """LPS points ``(..., 3)`` to fractional voxel indices ``(..., 3)`` in [z, y, x] order."""
        return ((np.asarray(pts_lps, float) - self.origin_lps) / self.spacing_mm)[..., ::-1]

    # -- truth -----------------------------------------------------------------------------------
    def _check_stage(self, stage: str) -> None:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}; choose one of {STAGES}")

    def _fractions(self, stage: str, T_scan_from_world: np.ndarray | None = None) -> _Fractions:
        self._check_stage(stage)
        key = ("frac", stage)
        if T_scan_from_world is None and key in self._cache:
            return self._cache[key]
        h, o, sh = self.spacing_mm, self.origin_lps, self.shape_zyx
        if stage == "pre" or T_scan_from_world is not None:
            ch = _evaluate(anatomy_parts(self.params), o, h, sh, T_scan_from_world, ("C", "A", "S", "K", "W", "F", "M"))
            air = ch["A"] * (1 - ch["S"])
            bone = np.minimum(np.maximum(ch["K"], ch["W"] * (1 - ch["C"])), 1 - air)
            fat = ch["F"] * (1 - ch["M"]) * (1 - air - bone)
            base = _Fractions(air, bone, np.clip(fat, 0, 1))
            del ch
            log.debug("seed %d: evaluated the anatomy on %s voxels (offset: %s)", self.seed, sh,
                      T_scan_from_world is not None)
        else:
            base = self._fractions("pre")
        if stage == "pre":
            res = base
        else:
            removed = self._removal(stage, T_scan_from_world)
            r = np.maximum(removed["L"], removed["R"])
            res = _Fractions(base.air + r * (1 - base.air), base.bone * (1 - r), base.fat * (1 - r))
            if T_scan_from_world is None:
                for side in SIDES:
                    a_side = base.air + removed[side] * (1 - base.air)
                    self._cache[("mask", stage, side)] = (base.air < 0.5) & (a_side >= 0.5)
        if T_scan_from_world is None:
            self._cache[key] = res
        return res

    def _removal(self, stage: str, T_scan_from_world: np.ndarray | None) -> dict[str, np.ndarray]:
        """Per side: fraction of each voxel resected at ``stage`` (cumulative), outside the protected zone."""
        h, o, sh = self.spacing_mm, self.origin_lps, self.shape_zyx
        key = ("Q",)
        if T_scan_from_world is None and key in self._cache:
            q = self._cache[key]
        else:
            q = _evaluate(anatomy_parts(self.params), o, h, sh, T_scan_from_world, ("Q",))["Q"]
            if T_scan_from_world is None:
                self._cache[key] = q
        out = {}
        for side in SIDES:
            r = _evaluate(resection_parts(self.params, stage, side), o, h, sh, T_scan_from_world, ("R",))["R"]
            out[side] = r * (1 - q)
        return out

    def air_fraction(self, stage: str) -> np.ndarray:
        """Noise-free air fraction (1 = air), float32 ``[z, y, x]`` in the pCT grid (cached)."""
        return self._fractions(stage).air

    def bone_fraction(self, stage: str) -> np.ndarray:
        """Noise-free bone fraction, float32 ``[z, y, x]`` in the pCT grid (cached)."""
        return self._fractions(stage).bone

    def protected_fraction(self) -> np.ndarray:
        """Occupancy of the walls a surgeon keeps (lamina papyracea, skull base), float32 ``[z, y, x]``."""
        if ("P",) not in self._cache:
            self._cache[("P",)] = _evaluate(anatomy_parts(self.params), self.origin_lps, self.spacing_mm,
                                            self.shape_zyx, None, ("P",))["P"]
        return self._cache[("P",)]

    def protected_labels(self) -> np.ndarray:
        """Where the anatomy a surgeon keeps lies: uint8 ``[z, y, x]`` in the pCT grid (cached).

        Labels are 1 + the index in :data:`PROTECTED` (1 lamina papyracea, 2 skull base, 3 orbit), 0
        elsewhere: every voxel that the structure occupies at all (protected bone ``P`` or orbit ``F``
        occupancy above 0), either side. The surgery never removes any of them (it stops at the safety
        margin ``Q`` around them).
        """
        if ("protected",) not in self._cache:
            labels = np.zeros(self.shape_zyx, np.uint8)
            parts = anatomy_parts(self.params)
            for label, name in reversed(list(enumerate(PROTECTED, start=1))):  # where they touch, bone wins
                own = [p for p in parts if p.side is not None and p.name == f"{p.side}_{name}"]
                ch = _evaluate(own, self.origin_lps, self.spacing_mm, self.shape_zyx, None, ("P", "F"))
                labels[(ch["P"] > 0) | (ch["F"] > 0)] = label
            self._cache[("protected",)] = labels
        return self._cache[("protected",)]

    # -- CT --------------------------------------------------------------------------------------
    def ct_hu(self, stage: str, *, T_scan_from_world: np.ndarray | None = None, noise: bool = True) -> np.ndarray:
        """CT of the specimen at ``stage``: float32 HU ``[z, y, x]`` on the pCT grid, blurred and noisy.

        Materials: air -1000, soft tissue / mucosa 40, orbital fat -80, bone ``params.bone_hu``
        (1300-1450), mixed by the analytic partial-volume fractions, then a Gaussian PSF
        (FWHM 0.65 mm) and correlated Gaussian noise (SD 15 HU). Deterministic per
        ``(seed, stage)``; the noise field depends only on them, not on the offset.

        Parameters
        ----------
        stage
            One of :data:`STAGES`.
        T_scan_from_world
            Optional 4x4 rigid transform. The returned scan is of the specimen displaced so that
            the anatomical point ``p`` (pCT world coordinates) appears at ``T_scan_from_world @ p``:
            the value at grid point ``x`` is the anatomy evaluated exactly at
            ``inv(T_scan_from_world) @ x`` (no resampling). Registering this scan to the pCT
            should recover ``inv(T_scan_from_world)`` as the map from scan to pCT coordinates.
        noise
            Add the noise field (the blur is always applied).
        """
        from scipy.ndimage import gaussian_filter

        if T_scan_from_world is not None:
            T_scan_from_world = np.asarray(T_scan_from_world, float)
            if T_scan_from_world.shape != (4, 4):
                raise ValueError("T_scan_from_world must be a 4x4 matrix")
            if np.allclose(T_scan_from_world, np.eye(4)):
                T_scan_from_world = None
        fr = self._fractions(stage, T_scan_from_world)
        soft = 1 - fr.air - fr.bone - fr.fat
        hu = (HU.air * fr.air + self.params.bone_hu * fr.bone + HU.fat * fr.fat + HU.soft * soft).astype(np.float32)
        sigma = HU.psf_fwhm_mm / 2.3548 / self.spacing_mm
        hu = gaussian_filter(hu, sigma, mode="nearest", truncate=3.0)
        if noise:
            hu += self._noise(stage)
        return hu

    def _noise(self, stage: str) -> np.ndarray:
        from scipy.ndimage import gaussian_filter

        key = ("noise", stage)
        if key not in self._cache:
            rng = np.random.default_rng([self.seed, STAGES.index(stage), 99])
            n = gaussian_filter(rng.standard_normal(self.shape_zyx, dtype=np.float32), HU.noise_corr_vox, mode="wrap")
            n *= np.float32(HU.noise_sd / float(n.std()))
            self._cache[key] = n
        return self._cache[key]

    def rescan_offset(self, stage: str) -> np.ndarray:
        """Seeded rigid ``T_scan_from_world`` (4x4) of the interval CT at ``stage``; identity for ``pre``.

        A rotation of 1-3 degrees about a random axis through the grid centre, then a translation
        of 1-3 mm in a random direction.
        """
        self._check_stage(stage)
        if stage == "pre":
            return np.eye(4)
        rng = np.random.default_rng([self.seed, STAGES.index(stage), 7])
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = np.deg2rad(rng.uniform(1.0, 3.0))
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
        t_dir = rng.normal(size=3)
        t = t_dir / np.linalg.norm(t_dir) * rng.uniform(1.0, 3.0)
        c = self.origin_lps + self.spacing_mm * (np.array(self.shape_zyx[::-1]) - 1) / 2
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ c + t
        return T

    # -- resections ------------------------------------------------------------------------------
    def resection_mask(self, stage: str, side: str) -> np.ndarray:
        """Bool ``[z, y, x]``: tissue (air < 0.5) in ``pre`` and air (>= 0.5) at ``stage`` on ``side``.

        Cumulative over stages; all False for ``pre``.
        """
        self._check_stage(stage)
        if side not in SIDES:
            raise ValueError(f"unknown side {side!r}; choose one of {SIDES}")
        if stage == "pre":
            return np.zeros(self.shape_zyx, bool)
        self._fractions(stage)
        return self._cache[("mask", stage, side)]

    def removed_ml(self) -> dict:
        """Removed tissue volume (mL): ``{stage: {side: {"cumulative_ml", "increment_ml"}}}``."""
        out: dict = {}
        for side in SIDES:
            prev = 0.0
            for stage in STAGES:
                cum = float(self.resection_mask(stage, side).sum()) * self.voxel_ml
                out.setdefault(stage, {})[side] = {"cumulative_ml": round(cum, 4), "increment_ml": round(cum - prev, 4)}
                prev = cum
        return out

    # -- descriptions ----------------------------------------------------------------------------
    def anatomy(self) -> dict:
        """JSON-able description: structures with key dimensions, centres, bounding boxes, volumes."""
        from vict.simulate.describe import describe_anatomy

        if ("anatomy",) not in self._cache:
            self._cache[("anatomy",)] = describe_anatomy(self)
        return self._cache[("anatomy",)]

    def landmarks(self) -> list[dict]:
        """Named surface landmarks (6-10 per side) with the stages in which they survive."""
        from vict.simulate.navigation import landmarks

        if ("landmarks",) not in self._cache:
            self._cache[("landmarks",)] = landmarks(self)
        return self._cache[("landmarks",)]

    def scope_waypoints(self, stage: str, side: str) -> np.ndarray:
        """``(K, 3)`` LPS path through the air of ``stage`` from outside the nostril to the operated region.

        Every waypoint is a voxel centre with at least 2.5 mm clearance from tissue (air fraction
        >= 0.5 mask, Euclidean distance transform minus half a voxel).
        """
        from vict.simulate.navigation import scope_waypoints

        return scope_waypoints(self, stage, side)

    def view_targets(self, stage: str, side: str) -> np.ndarray:
        """``(M, 3)`` LPS points the scope should look at: the operated regions of ``stage`` and ``side``.

        For ``pre`` (nothing operated yet) the targets of ``maxillary`` (the middle meatus).
        """
        from vict.simulate.navigation import view_targets

        return view_targets(self, stage, side)


def make_phantom(seed: int, *, spacing_mm: float = 0.5) -> Phantom:
    """Make the synthetic head of ``seed`` on an isotropic grid of ``spacing_mm``.

    Nothing is evaluated until asked for; results are cached on the returned object.
    """
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
    h = float(spacing_mm)
    lo = np.array([e[0] for e in EXTENT])
    n = np.array([int(round((e[1] - e[0]) / h)) for e in EXTENT])
    origin = lo + h / 2
    return Phantom(seed=int(seed), spacing_mm=h, origin_lps=origin, shape_zyx=(int(n[2]), int(n[1]), int(n[0])),
                   params=sample_anatomy(seed))
