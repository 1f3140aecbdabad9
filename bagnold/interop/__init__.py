"""Interoperability: runs made elsewhere in, bagnold's runs out to the field's viewers.

Contract
--------
Sits beside the adapters in the data flow: it writes run directories (:mod:`bagnold.rundir`)
and reads them, and imports nothing from the analysis, studies or report.

* :mod:`~bagnold.interop.importer` -- :func:`import_dumps` turns LAMMPS / LIGGGHTS text dumps
  (``dump custom``, optionally with per-contact ``dump local`` files) into a run directory that
  ``bagnold analyze`` reads. What a dump cannot say (tilt, g, dt, law, which atom types are the
  fixed base) comes from :class:`ImportSettings` or a scene file. Reduced units (d = m = g = 1)
  are checked, not assumed: a dump whose flowing particles do not have diameter about 1, or
  whose masses do not follow from the diameters, is refused with the offending value.
* :mod:`~bagnold.interop.exporter` -- :func:`export_run` writes a run directory's snapshots as
  a LAMMPS dump or extended XYZ (OVITO), VTU files with a ParaView ``.pvd`` index (through
  ``meshio``), and its depth profiles as CSV and Parquet.
"""

from bagnold.interop.exporter import EXPORT_FORMATS, ExportError, export_run
from bagnold.interop.importer import DumpImportError, ImportSettings, import_dumps

__all__ = [
    "EXPORT_FORMATS",
    "DumpImportError",
    "ExportError",
    "ImportSettings",
    "export_run",
    "import_dumps",
]
