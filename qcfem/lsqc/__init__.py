"""The least-squares quasiconformal solve (Algorithm 1) and what it is made of.

- :mod:`qcfem.lsqc.problem`: :class:`~qcfem.lsqc.problem.LSQCProblem`, the
  blocked system of ``QC_mu`` with the normal (4.1) or area (4.2) constraint.
- :mod:`qcfem.lsqc.boundary`: the prescribed coordinates, a strategy object
  (:class:`~qcfem.lsqc.boundary.PrescribedBoundary` for rank-0 arrays).
- :mod:`qcfem.lsqc.linear`: the PETSc linear system and its factor reuse.
- :mod:`qcfem.lsqc.structure`: reference conformal structures (Algorithm 5).
- :mod:`qcfem.lsqc.beltrami`: Beltrami coefficients of a map (Algorithm 3).
- :mod:`qcfem.lsqc.folds`: folded cells of a map.
"""
