"""Work on arrays that every rank holds: each rank computes a block of the rows.

The finishing passes of a remesh (:func:`qcfem.remesh.remesh`,
:mod:`qcfem.polish`) work on whole-surface numpy arrays: the input, its
k-d tree and the current positions.  Under MPI every rank holds the same
copy of them and runs the same code; the row-wise work (closest points,
smoothing moves, polishing trials) is split in contiguous blocks of rows,
one per rank, and every rank gets every block back (``MPI_Allgatherv``).
Each row is computed by exactly one rank, by the serial code, so the
results are those of one process, bit for bit, and every rank keeps the
same arrays: the decisions that follow (accept a sweep count, stop the
polishing) are taken alike everywhere.  That needs every rank to compute the
same bits from the same arrays: one numpy build on one kind of CPU (one
machine, or a cluster of identical nodes), which is what one venv under its
own ``mpiexec`` gives.

With ``comm`` ``None`` or of one process, everything here is the plain serial
call.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from mpi4py import MPI

__all__ = ["any_over_ranks", "block", "gather_rows", "max_over_ranks", "rowwise", "shares_work"]


def shares_work(comm: MPI.Comm | None) -> bool:
    """Whether ``comm`` has more than one process to split rows over."""
    return comm is not None and comm.size > 1


def block(comm: MPI.Comm | None, n: int) -> slice:
    """This rank's contiguous block of ``n`` rows (sizes differ by at most one; all
    rows without ``comm``)."""
    if not shares_work(comm):
        return slice(0, n)
    return slice(n * comm.rank // comm.size, n * (comm.rank + 1) // comm.size)


def gather_rows(comm: MPI.Comm | None, local: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` rows whose :func:`block` each rank holds in ``local``, on every rank
    (``local`` itself without ``comm``)."""
    if not shares_work(comm):
        return local
    local = np.ascontiguousarray(local)
    out = np.empty((n, *local.shape[1:]), dtype=local.dtype)
    width = int(np.prod(local.shape[1:], dtype=np.int64))
    ends = np.array([n * r // comm.size for r in range(comm.size + 1)])
    counts = np.diff(ends) * width
    comm.Allgatherv(local, [out, (counts.tolist(), (ends[:-1] * width).tolist())])
    return out


def rowwise(
    comm: MPI.Comm | None,
    func: Callable[..., tuple[np.ndarray, ...]],
    *arrays: np.ndarray | None,
) -> tuple[np.ndarray, ...]:
    """``func(*arrays)``, computed block by block of rows on the ranks of ``comm``.

    Args:
        comm: The ranks that share the work, all with the same ``arrays``.
        func: Row-wise: row ``i`` of each output depends on row ``i`` of each
            input only, and an input of ``r`` rows gives outputs of ``r`` rows
            (also for ``r = 0``).
        arrays: Inputs with the same number of rows (``None`` is passed on).

    Returns:
        ``func``'s outputs for all rows, on every rank.
    """
    if not shares_work(comm):
        return func(*arrays)
    n = next(a.shape[0] for a in arrays if a is not None)
    part = block(comm, n)
    local = func(*(None if a is None else a[part] for a in arrays))
    return tuple(gather_rows(comm, out, n) for out in local)


def max_over_ranks(comm: MPI.Comm | None, value: float) -> float:
    """The largest of every rank's ``value`` (``value`` itself without ``comm``)."""
    return comm.allreduce(value, op=MPI.MAX) if shares_work(comm) else value


def any_over_ranks(comm: MPI.Comm | None, mask: np.ndarray) -> np.ndarray:
    """``mask`` or-ed over every rank's ``mask`` (``mask`` itself without ``comm``)."""
    if not shares_work(comm):
        return mask
    out = np.ascontiguousarray(mask, dtype=bool).copy()
    comm.Allreduce(MPI.IN_PLACE, out, op=MPI.LOR)
    return out
