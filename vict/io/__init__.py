"""Reading and writing CT volumes, 3D Slicer markups and meshes (LPS, mm).

Heavy libraries (SimpleITK, pydicom, trimesh) are imported inside the functions
that use them, so importing this package is cheap.
"""

from vict.io.ct import CT, read_ct, read_image, write_ct_dicom, write_ct_nrrd
from vict.io.describe import describe
from vict.io.fcsv import Markups, read_fcsv, write_fcsv
from vict.io.mesh import read_mesh, read_stl, write_stl

__all__ = ["CT", "read_ct", "read_image", "write_ct_dicom", "write_ct_nrrd", "Markups", "read_fcsv",
           "write_fcsv", "read_stl", "write_stl", "read_mesh", "describe"]
