"""Exceptions raised by qcfem.

Every error a user can cause (a bad mesh, inconsistent boundary data, a solve
that fails) is a :class:`QcfemError`; the command line prints its message and
exits with a non-zero status instead of showing a traceback.
"""

from collections.abc import Iterable
from typing import SupportsInt


class QcfemError(Exception):
    """Base class of all errors that qcfem reports to a user."""


class MeshError(QcfemError):
    """The surface mesh is unusable (bad file, bad geometry or topology)."""


class InputError(QcfemError):
    """Arguments or data arrays are inconsistent with the mesh."""


class SolverError(QcfemError):
    """A linear solve failed (singular system, factorisation failure)."""


def format_indices(indices: Iterable[SupportsInt], limit: int = 10) -> str:
    """Format indices for an error message: ``"3, 7, 12 and 40 more"``."""
    indices = [int(i) for i in indices]
    text = ", ".join(map(str, indices[:limit]))
    if len(indices) > limit:
        text += f" and {len(indices) - limit} more"
    return text
