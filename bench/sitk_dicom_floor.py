"""The I/O floor of ``vict update``: SimpleITK reading a DICOM series and writing it again.

Run as its own process (``python bench/sitk_dicom_floor.py SRC DST``), so that its wall time, like the
``vict update`` command's it is compared with, includes starting Python and importing SimpleITK. The
series is read with ``ImageSeriesReader`` (GDCM) and written slice by slice with ``ImageFileWriter``, as
SimpleITK's DicomSeriesFromArray example does (its ``ImageSeriesWriter`` refuses DICOM): a new series UID,
each slice's position and number, the rest of the header as GDCM makes it. Prints the phases' seconds.
"""

import shutil
import sys
import time
from pathlib import Path

start = time.perf_counter()
import SimpleITK as sitk  # noqa: E402


def read_write(src: str, dst: Path, t_import: float) -> int:
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(src))
    img = reader.Execute()
    t_read = time.perf_counter()
    shutil.rmtree(dst, ignore_errors=True)
    dst.mkdir(parents=True)
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    series_tags = [("0008|0060", "CT"), ("0008|0008", "DERIVED\\SECONDARY"), ("0008|103e", "SimpleITK floor"),
                   ("0020|000e", "1.2.826.0.1.3680043.2.1125.1." + str(int(time.time()))),
                   ("0020|0037", "\\".join(str(v) for v in img.GetDirection()[:6]))]
    for k in range(img.GetDepth()):
        plane = img[:, :, k]
        for tag, value in series_tags:
            plane.SetMetaData(tag, value)
        plane.SetMetaData("0020|0032", "\\".join(str(v) for v in img.TransformIndexToPhysicalPoint((0, 0, k))))
        plane.SetMetaData("0020|0013", str(k + 1))
        writer.SetFileName(str(dst / f"IM{k + 1:05d}.dcm"))
        writer.Execute(plane)
    t_write = time.perf_counter()
    print(f"import {t_import - start:.3f} read {t_read - t_import:.3f} write {t_write - t_read:.3f}")
    return img.GetDepth()


if __name__ == "__main__":
    read_write(sys.argv[1], Path(sys.argv[2]), time.perf_counter())
