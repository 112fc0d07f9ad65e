"""Memory bandwidth per process and in all: the ceiling of a memory-bound phase's speed-up.

A remesh's largest phases are memory-bound: MUMPS's triangular substitutions
(the map's ``MatSolve``) and numpy's passes over arrays of the mesh's size.  On
one machine every process shares the same memory bus, so such a phase runs on
``P`` processes at most (bandwidth of ``P`` processes together) / (bandwidth of
one) times faster, whatever the code does.  This measures both numbers with the
kernel of a numpy pass, ``c = a + b`` on arrays far larger than the caches (24
bytes moved per element), the best of ``--repeat`` runs, all ranks at once::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_bandwidth.py
    OMP_NUM_THREADS=1 .venv/bin/mpiexec -n 2 .venv/bin/python benchmarks/bench_bandwidth.py

Each writes ``results/bandwidth_npP.json`` (GB/s per process and summed over
the ranks).  ``docs/scaling.md`` compares them with the map's ``MatSolve`` on 1
and 2 processes.
"""

from __future__ import annotations

import argparse
import time

import common
import numpy as np
from mpi4py import MPI


def bandwidth(n: int, repeat: int, comm: MPI.Comm) -> float:
    """GB/s of ``c = a + b`` on ``n`` doubles in this rank, all ranks running at once."""
    a, b, c = np.ones(n), np.ones(n), np.empty(n)
    best = np.inf
    for _ in range(repeat):
        comm.Barrier()
        t0 = time.perf_counter()
        np.add(a, b, out=c)
        comm.Barrier()
        best = min(best, time.perf_counter() - t0)
    return 3 * 8 * n / best / 1e9


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mbytes", type=int, default=320, help="size of each array, MB")
    p.add_argument("--repeat", type=int, default=8)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    mine = bandwidth(args.mbytes * 1_000_000 // 8, args.repeat, comm)
    per_rank = comm.gather(mine)
    row = {
        "processes": comm.size,
        "array_mb": args.mbytes,
        "gb_per_s_per_process": per_rank,
        "gb_per_s_in_all": None if per_rank is None else float(sum(per_rank)),
    }
    common.rprint(
        f"{comm.size} processes: {min(per_rank or [0]):.1f}-{max(per_rank or [0]):.1f} GB/s "
        f"each, {row['gb_per_s_in_all'] or 0:.1f} GB/s in all",
        comm=comm,
    )
    out = args.out or common.RESULTS / f"bandwidth_np{comm.size}.json"
    common.write_json(out, {"machine": common.machine_info(comm), "row": row}, comm=comm)


if __name__ == "__main__":
    main()
