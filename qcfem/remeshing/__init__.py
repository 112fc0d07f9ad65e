"""Surface remeshing by Teichmüller maps (paper Section 6.2).

- :mod:`qcfem.remeshing.driver`: :func:`~qcfem.remeshing.driver.remesh`, a short
  driver: for each blend weight, map then run the passes, then accept.
- :mod:`qcfem.remeshing.passes`: the passes after a map on numpy arrays (project,
  repair, restore fidelity, finish, measure, accept), without dolfinx.
- :mod:`qcfem.remeshing.polish`: angle polishing and smoothing of the result.
- :mod:`qcfem.remeshing.sliding`: boundary vertices that slide along the boundary.

Import :func:`qcfem.remesh` for the function itself.
"""
