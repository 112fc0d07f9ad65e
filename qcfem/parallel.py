"""MPI helpers: work on rank 0 with errors raised everywhere, and rows sent to ranks.

:func:`run_on_root` runs a check or a file read on rank 0 and raises its error
on every rank; :func:`wait_for_root` lets the other ranks sleep meanwhile.
:func:`exchange` sends each row of some arrays to a given rank (``MPI_Alltoallv``):
the remesh's parts of the input are built and searched with it
(:mod:`qcfem.remeshing.halo`, :mod:`qcfem.geometry.parallel_search`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from mpi4py import MPI

from qcfem.errors import QcfemError

__all__ = [
    "exchange",
    "run_on_root",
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


def exchange(
    comm: MPI.Comm, dest: np.ndarray, *arrays: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Send row ``i`` of every array to rank ``dest[i]`` (``MPI_Alltoallv``, collective).

    Returns:
        The rank each received row came from, and the received rows of each array,
        in the order of their source ranks (and, from one rank, as sent).
    """
    size = comm.size
    order = np.argsort(dest, kind="stable")
    counts = np.bincount(dest, minlength=size).astype(np.int64)
    recv_counts = np.asarray(comm.alltoall(counts.tolist()), dtype=np.int64)
    received = []
    for array in arrays:
        data = np.ascontiguousarray(array[order])
        width = int(np.prod(array.shape[1:], dtype=np.int64))
        out = np.empty((int(recv_counts.sum()), *array.shape[1:]), dtype=array.dtype)
        if data.dtype == bool:
            data, view = data.view(np.uint8), out.view(np.uint8)
        else:
            view = out
        comm.Alltoallv([data, (counts * width).tolist()], [view, (recv_counts * width).tolist()])
        received.append(out)
    return np.repeat(np.arange(size), recv_counts), received
