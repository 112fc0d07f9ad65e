"""UFL forms of qcfem (only UFL here; no dolfinx objects are created).

* :mod:`qcfem.forms.quaternion`: quaternion algebra on UFL expressions;
* :mod:`qcfem.forms.qc`: the QC_mu functional, its bilinear form, the
  Beltrami coefficient of a map and the line-search step;
* :mod:`qcfem.forms.constraints`: normal and area constraint forms.
"""

from . import constraints, qc, quaternion

__all__ = ["constraints", "qc", "quaternion"]
