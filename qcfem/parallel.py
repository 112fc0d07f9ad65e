"""MPI helpers: work on rank 0 with errors raised everywhere, and work on arrays
that every rank holds, each rank computing a block of the rows.

:func:`run_on_root` runs a check or a file read on rank 0 and raises its error
on every rank; :func:`wait_for_root` lets the other ranks sleep meanwhile.

The finishing passes of a remesh (:func:`qcfem.remeshing.driver.remesh`,
:mod:`qcfem.remeshing.polish`) work on whole-surface numpy arrays: the input, its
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

import time
from collections.abc import Callable
from typing import Any, TypeGuard

import numpy as np
from mpi4py import MPI

from qcfem.errors import QcfemError

__all__ = [
    "any_over_ranks",
    "block",
    "gather_rows",
    "max_over_ranks",
    "rowwise",
    "run_on_root",
    "shares_work",
    "wait_for_root",
]


def wait_for_root(comm: MPI.Comm, poll: float = 1e-3) -> None:
    """Wait until rank 0 gets here, sleeping rather than spinning (collective).

    MPICH waits in a blocking call by polling, which keeps a core busy: while rank
    0 works alone (reading and checking the input), the others would take the
    cores it could use and the memory bandwidth it shares.  Here they test a
    non-blocking barrier every ``poll`` seconds instead.
    """
    if comm.size == 1:
        return
    request = comm.Ibarrier()
    if comm.rank == 0:
        request.Wait()
        return
    while not request.Test():
        time.sleep(poll)


def run_on_root(
    comm: MPI.Comm, func: Callable[..., Any], *args: Any, broadcast: bool = False, **kwargs: Any
) -> Any:
    """Run ``func`` on rank 0; every rank raises its QcfemError if it fails.

    An error found on rank 0 (e.g. by validation) thus ends the run on all
    ranks with the same message instead of leaving the others waiting.

    Returns:
        ``func``'s result on rank 0, and on the other ranks too if
        ``broadcast``, else ``None`` there.
    """
    result, error = None, None
    if comm.rank == 0:
        try:
            result = func(*args, **kwargs)
        except QcfemError as exc:
            error = exc
    wait_for_root(comm)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise error
    return comm.bcast(result, root=0) if broadcast else result


def shares_work(comm: MPI.Comm | None) -> TypeGuard[MPI.Comm]:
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
