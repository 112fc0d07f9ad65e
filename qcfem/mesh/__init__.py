"""Surface meshes: reading and writing files, validating input, and the
distributed dolfinx mesh with its maps to the input numbering.

- :mod:`qcfem.mesh.io`: mesh files in and out on rank 0 (OFF, OBJ, VTU, XDMF, ...).
- :mod:`qcfem.mesh.parallel_io`: XDMF/HDF5 read on every rank at once.
- :mod:`qcfem.mesh.validate`: checks of a surface before it is meshed.
- :mod:`qcfem.mesh.surface`: :class:`~qcfem.mesh.surface.SurfaceMesh`.
"""
