"""Surface remeshing by Teichmüller maps (paper Section 6.2).

- :mod:`qcfem.remeshing.driver`: :func:`~qcfem.remeshing.driver.remesh`.
- :mod:`qcfem.remeshing.polish`: angle polishing and smoothing of the result.
- :mod:`qcfem.remeshing.sliding`: boundary vertices that slide along the boundary.

Import :func:`qcfem.remesh` for the function itself.
"""
