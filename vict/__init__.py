"""vict: Virtual Intraoperative CT for endoscopic sinus surgery.

The library behind the vict Snakemake study. Heavy dependencies (torch, open3d,
pycolmap, SimpleITK) are imported inside the modules that use them, so that
``import vict`` and the ``vict`` command start quickly.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
