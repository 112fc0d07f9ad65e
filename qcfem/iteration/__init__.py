"""The quaternionic QC Iteration (Algorithm 2) toward a Teichmüller map.

- :mod:`qcfem.iteration.qc`: :class:`~qcfem.iteration.qc.QCIteration`, with the
  line search of Section 5.4, and :func:`~qcfem.iteration.qc.run_iteration`.
- :mod:`qcfem.iteration.phase`: edge phase smoothing of ``mu`` (Algorithm 4).
- :mod:`qcfem.iteration.stopping`: when the iteration has converged.
- :mod:`qcfem.iteration.anderson`: Anderson mixing of the iterates.
- :mod:`qcfem.iteration.history`: every iterate written as a time series.
"""
