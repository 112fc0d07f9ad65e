"""Where the bytes of a remesh go: resident memory through the phases of ``remesh``.

One process runs :func:`qcfem.remeshing.driver.remesh` with its defaults on a level of the
kitten scan (``bench_remesh_scaling.kitten``), while a thread samples the
resident set size every 10 ms.  The phases are marked by wrapping the functions
that delimit them (the map, the problem's set-up and matrices, each factorisation,
each assembly, the map's report, the finishing passes), and for each mark the
script records the resident memory and the largest sample since the previous
mark.  Results in ``results/remesh_memory_L<level>.json``; the printed table is
the marks in order::

    python benchmarks/bench_remesh_memory.py --level 2 --max-iter 3
    python benchmarks/bench_remesh_memory.py --level 3

The wrappers only observe: the remesh is that of ``qcfem remesh``.  Serial only.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import threading
import time

import bench_remesh_scaling
import common

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    """The resident set size of this process, in MB."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


class Trace:
    """Marks with their resident memory, and the largest sample between marks."""

    def __init__(self, interval: float = 0.01) -> None:
        self.samples: list[tuple[float, float]] = []
        self.marks: list[tuple[float, str, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, args=(interval,), daemon=True)
        self._thread.start()

    def _sample(self, interval: float) -> None:
        while not self._stop.is_set():
            self.samples.append((time.perf_counter(), rss_mb()))
            time.sleep(interval)

    def mark(self, name: str) -> None:
        self.marks.append((time.perf_counter(), name, rss_mb()))

    def wrap(self, owner, name: str, label: str | None = None) -> None:
        """Mark the start and end of every call of ``owner.name``."""
        f = getattr(owner, name)
        label = label or name

        @functools.wraps(f)
        def wrapped(*args, **kwargs):
            self.mark(f"{label} >")
            out = f(*args, **kwargs)
            self.mark(f"{label} <")
            return out

        setattr(owner, name, wrapped)

    def rows(self) -> list[dict]:
        self._stop.set()
        self._thread.join()
        t0, rows, last = self.marks[0][0], [], None
        for t, name, rss in self.marks:
            between = [m for s, m in self.samples if last is not None and last <= s <= t]
            rows.append(
                {
                    "seconds": t - t0,
                    "mark": name,
                    "rss_mb": rss,
                    "peak_since_mb": max(between, default=rss),
                }
            )
            last = t
        return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--level", type=int, default=2, help="kitten subdivisions (2: 320k cells)")
    p.add_argument("--max-iter", type=int, default=None, help="QC iterations (default remesh's)")
    p.add_argument("--out", default=None)
    args = p.parse_args()

    import dolfinx.fem.petsc

    import qcfem
    import qcfem.api
    import qcfem.lsqc.linear
    import qcfem.lsqc.problem
    import qcfem.remeshing.driver
    import qcfem.remeshing.passes
    from qcfem.options import REMESH_ITERATION

    trace = Trace()
    trace.wrap(qcfem.remeshing.driver, "run_iteration", "QC Iteration")
    trace.wrap(qcfem.remeshing.driver.MapPass, "_candidate", "passes of a map")
    trace.wrap(qcfem.remeshing.driver, "finished", "finishing passes")
    for name in ("project_to_surface", "restore_fidelity", "best_smoothing", "polish_angles"):
        trace.wrap(qcfem.remeshing.passes, name)
    trace.wrap(qcfem.remeshing.driver, "map_problem", "problem set-up")
    trace.wrap(qcfem.remeshing.driver, "map_result", "map report")
    trace.wrap(dolfinx.fem.petsc, "create_matrix")
    trace.wrap(qcfem.lsqc.linear.LinearSystem, "_assemble_matrix", "assemble matrix")
    trace.wrap(qcfem.lsqc.problem.LSQCProblem, "destroy", "problem destroy")
    attempt = qcfem.lsqc.linear.LinearSystem._attempt

    def marked_attempt(self, refactor):
        out = attempt(self, refactor)
        if refactor:
            trace.mark("factorised")
        return out

    qcfem.lsqc.linear.LinearSystem._attempt = marked_attempt

    trace.mark("start")
    points, cells = bench_remesh_scaling.kitten(args.level)
    surface = qcfem.create_surface_mesh(points, cells)
    trace.mark("surface")
    iteration = REMESH_ITERATION
    if args.max_iter is not None:
        iteration = iteration.replace(max_iter=args.max_iter)
    result = qcfem.remeshing.driver.remesh(surface, iteration=iteration)
    trace.mark("done")
    rows = trace.rows()
    peak = max(r["peak_since_mb"] for r in rows)
    for r in rows:
        print(
            f"{r['seconds']:8.1f} s  {r['mark']:24s} {r['rss_mb']:8.0f} MB"
            f"  (peak since {r['peak_since_mb']:8.0f})"
        )
    print(f"{len(cells)} cells: peak {peak:.0f} MB, {result.report['iterations']} iterations")
    common.write_json(
        args.out or common.RESULTS / f"remesh_memory_L{args.level}.json",
        {
            "benchmark": "remesh_memory",
            "cells": int(len(cells)),
            "level": args.level,
            "iterations": result.report["iterations"],
            "peak_mb": peak,
            "machine": common.machine_info(),
            "marks": rows,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
