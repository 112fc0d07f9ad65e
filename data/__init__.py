"""Data files shipped with qcfem (installed as ``qcfem.data``): ``meshes/``, see SOURCES.md."""
