"""Sphinx configuration of the qcfem documentation (``sphinx-build -W docs docs/_build``)."""

import qcfem

project = "qcfem"
author = "qcfem developers"
release = qcfem.__version__
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
html_theme = "alabaster"

# Docstrings write |mu| in prose; in reStructuredText that is a substitution reference.
rst_prolog = r"""
.. |mu| replace:: \|mu\|
"""
