"""The ``qcfem`` command line: ``map``, ``remesh``, ``info``, ``example`` and
``convergence``.  ``qcfem --help`` reads its defaults without importing dolfinx.
"""

from qcfem.cli.commands import main

__all__ = ["main"]
