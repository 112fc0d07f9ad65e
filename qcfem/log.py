"""Logging for qcfem: one ``qcfem`` logger whose records come from rank 0 only."""

from __future__ import annotations

import logging

from mpi4py import MPI

logger = logging.getLogger("qcfem")


class RankZeroFilter(logging.Filter):
    """Let through records of MPI rank 0 only (so messages appear once)."""

    def __init__(self, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
        super().__init__()
        self.rank = comm.rank

    def filter(self, record: logging.LogRecord) -> bool:  # noqa: D102
        return self.rank == 0


def configure(level: int = logging.INFO, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
    """Send qcfem messages to stderr, from rank 0 only."""
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("qcfem: %(message)s"))
    handler.addFilter(RankZeroFilter(comm))
    logger.handlers[:] = [handler]
    logger.setLevel(level)
    logger.propagate = False
