"""After a map: its report, its ParaView fields and its pictures.

- :mod:`qcfem.post.report`: the figures of a map.
- :mod:`qcfem.post.output`: per-cell and per-vertex fields for ParaView.
- :mod:`qcfem.post.parallel_output`: those fields as XDMF/HDF5 or VTX from every rank.
- :mod:`qcfem.post.plot`: off-screen pictures and histograms.
"""
