"""Geometry of triangle and quad surfaces on numpy arrays (no dolfinx).

- :mod:`qcfem.geometry.metrics`: angles, areas, folds and distances.
- :mod:`qcfem.geometry.projection`: closest points on a surface.
"""
