"""Register a reconstruction to the pCT: landmarks (Umeyama), optional refinement on the pCT's surface, or automatic.

The package is in parts of one job each (docs/design.md §6, Register):

- :mod:`~vict.register.transforms`: the frames (reconstruction units to pCT LPS mm), which way each
  matrix maps, the ITK ``.tfm`` that 3D Slicer loads (and how it reads it) and the camera poses
  mapped into the pCT (docs/design.md §5);
- :mod:`~vict.register.landmarks`: landmarks paired by label, checked, fitted in closed form
  (similarity or rigid), and the fit's FRE and leave-one-out TRE;
- :mod:`~vict.register.surface`: the pCT's air/tissue surface by marching cubes, and the points and
  point clouds that the surface fits take;
- :mod:`~vict.register.refine`: refinement of the landmarks' registration on that surface, plain ICP
  or robust and anchored by the landmarks;
- :mod:`~vict.register.automatic`: landmark-free registration (FPFH + RANSAC, then ICP);
- :mod:`~vict.register.files`: :func:`register_files`, the stage: read the inputs, register, check
  against the pCT (:mod:`vict.regcheck`), write the registered files (its docstring lists them).

The names below are re-exported so that ``from vict.register import register_files`` reads as before
the split. Importing the package is cheap: Open3D, scikit-image, SciPy's KD-tree and trimesh are imported
inside the functions that use them.
"""

from vict.register.automatic import register_automatic
from vict.register.files import register_files
from vict.register.landmarks import (
    COLLINEAR_TOL,
    DUPLICATE_TOL,
    estimate_transform,
    pair_landmarks,
    registration_report,
)
from vict.register.refine import ICP_ITERATIONS, ICP_MAX_POINTS, RobustRefine, refine_anchored, refine_icp
from vict.register.surface import SURFACE_HU, ct_surface
from vict.register.transforms import Mode, apply_transform, cameras_to_ct, write_itk_transform

__all__ = ["pair_landmarks", "estimate_transform", "registration_report", "refine_icp", "refine_anchored",
           "RobustRefine", "ct_surface",
           "register_automatic", "register_files", "cameras_to_ct", "write_itk_transform", "apply_transform",
           "Mode", "COLLINEAR_TOL", "DUPLICATE_TOL", "SURFACE_HU", "ICP_MAX_POINTS", "ICP_ITERATIONS"]
