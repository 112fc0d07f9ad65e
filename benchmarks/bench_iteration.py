"""Per-phase timings of the QC Iteration (Algorithm 2) against mesh size.

For every size, a fixed number of iterations (``--iterations``, ``tol = 0``)
on the benchmark cylinder (``common.cylinder_case``), after a warm-up on a
tiny mesh so that no JIT compilation is timed.  Reported per size:

* the phases of :class:`qcfem.lsqc.problem.Timings`, summed over the iterations:
  ``assemble``, ``solve``, ``beltrami``, ``smooth``, ``line_search`` (slowest
  rank);
* ``overhead = (assemble + beltrami + smooth + line_search) / solve``, over all
  iterations (``ratio``) and over the steady iterations (``ratio_steady``:
  iterations 2 .. n-1, i.e. without the first solve, where MUMPS does its
  analysis, and without the last, which has no smoothing or line search);
  the target is ``ratio <= 0.30`` at 100k cells;
* the wall time of a whole iteration (between callbacks, so it includes the
  untimed ``QC_mu(f)`` evaluation after each solve): first and steady mean,
  and ``untimed`` (wall time minus the phases, per rank, then the maximum);
* set-up of the problem and of :class:`qcfem.iteration.qc.QCIteration`.

Run ``python benchmarks/bench_iteration.py`` or under ``mpiexec -n 2``.
"""

from __future__ import annotations

import sys
import time

import common
import numpy as np
from mpi4py import MPI

DEFAULT_SIZES = [10000, 50000, 100000, 200000]
PHASES = ("assemble", "solve", "beltrami", "smooth", "line_search")
OVERHEAD = ("assemble", "beltrami", "smooth", "line_search")
TARGET_RATIO = 0.30


def run_iteration(problem, iterations: int, comm: MPI.Comm):
    """Run the QC Iteration; per-iteration phase seconds (slowest rank) and wall times."""
    from qcfem.iteration.qc import QCIteration
    from qcfem.options import IterationOptions

    stamps: list[float] = []
    comm.Barrier()
    t0 = time.perf_counter()
    iteration = QCIteration(
        problem,
        IterationOptions(max_iter=iterations, tol=0.0),
        callback=lambda record: stamps.append(time.perf_counter()),
    )
    init = common.max_over_ranks(time.perf_counter() - t0, comm)
    comm.Barrier()
    start = time.perf_counter()
    result = iteration.run()
    comm.Barrier()
    total = time.perf_counter() - start
    walls = np.diff([start, *stamps]).tolist()
    per_iter = []
    for rec, wall in zip(result.history, walls, strict=True):
        secs = {ph: rec.seconds.get(ph, 0.0) for ph in PHASES}
        # What no phase timed (QC_mu(f) after the solve, |mu| statistics), this rank.
        secs["untimed"] = wall - sum(secs.values())
        per_iter.append(common.max_dict(secs, comm))
    # The wall clock of the slowest rank per iteration.
    walls = [common.max_over_ranks(w, comm) for w in walls]
    return result, init, per_iter, walls, common.max_over_ranks(total, comm)


def summarise(per_iter: list[dict], walls: list[float]) -> dict:
    """Totals, ratios and steady means of per-iteration phase seconds."""
    totals = {ph: float(sum(it[ph] for it in per_iter)) for ph in PHASES}
    out: dict = {"totals": totals}
    out["ratio"] = sum(totals[ph] for ph in OVERHEAD) / totals["solve"]
    steady = per_iter[1:-1]
    if steady:
        st = {ph: float(np.mean([it[ph] for it in steady])) for ph in PHASES}
        out["steady_mean"] = st
        out["ratio_steady"] = sum(st[ph] for ph in OVERHEAD) / st["solve"]
        out["wall_steady"] = float(np.mean(walls[1:-1]))
        out["untimed_steady"] = float(np.mean([it["untimed"] for it in steady]))
    out["first"] = per_iter[0]
    out["wall_first"] = walls[0]
    out["wall_mean"] = float(np.mean(walls))
    return out


def bench_size(n: int, args, comm: MPI.Comm) -> dict:
    t0 = time.perf_counter()
    case = common.cylinder_case(n, comm=comm)
    surface = common.surface_of(case, comm)
    mesh_seconds = common.max_over_ranks(time.perf_counter() - t0, comm)
    problem = common.make_problem(case, surface, args.constraint, comm, common.petsc_options(args))
    setup = common.max_over_ranks(problem.timings.setup, comm)
    result, init, per_iter, walls, total = run_iteration(problem, args.iterations, comm)
    s = summarise(per_iter, walls)
    last = result.history[-1]
    row = {
        "cells": case.num_cells,
        "vertices": case.num_vertices,
        "problem": case.describe(),
        "mesh": mesh_seconds,
        "setup": setup,
        "iteration_init": init,
        "iterations": len(result.history),
        "run": total,
        **s,
        "per_iteration": per_iter,
        "walls": walls,
        "final_qc": last.qc,
        "final_mu_abs_mean": last.mu_abs_mean,
        "final_mu_abs_max": last.mu_abs_max,
        "steps": [r.step for r in result.history],
        "memory_mb": common.peak_rss_mb(comm),
    }
    problem.destroy()
    return row


def main() -> int:
    p = common.parser("iteration", __doc__.splitlines()[0], DEFAULT_SIZES)
    common.add_constraint(p)
    p.add_argument("--iterations", type=int, default=10, help="iterations per size (tol = 0)")
    args = p.parse_args()
    if args.iterations < 3:
        p.error("--iterations must be at least 3 (first, steady and last iterations differ)")
    comm = MPI.COMM_WORLD
    out = common.output_path(args, "iteration", common.variant(args))

    warm = common.warm_up(args.constraint, comm=comm)
    common.rprint(
        f"QC Iteration, {args.iterations} iterations, constraint={args.constraint}, "
        f"{comm.size} process(es) (warm-up {warm:.1f} s)"
    )
    machine = common.machine_info(comm)
    rows = []
    for n in args.sizes:
        rows.append(bench_size(n, args, comm))
        r = rows[-1]
        common.rprint(
            f"  {r['cells']} cells: run {r['run']:.2f} s, ratio {r['ratio']:.3f}, "
            f"steady {r.get('ratio_steady', float('nan')):.3f}, "
            f"|mu| mean {r['final_mu_abs_mean']:.4f}"
        )

    table_rows = []
    for r in rows:
        t = {"cells": r["cells"], **r["totals"], "ratio": r["ratio"]}
        t["ratio_steady"] = r.get("ratio_steady")
        t["wall_first"] = r["wall_first"]
        t["wall_steady"] = r.get("wall_steady")
        t["untimed"] = r.get("untimed_steady")
        t["setup"] = r["setup"] + r["iteration_init"]
        table_rows.append(t)
    common.rprint()
    common.rprint(f"seconds summed over {args.iterations} iterations (slowest rank):")
    common.table(
        table_rows,
        [
            ("cells", "cells", "d"),
            ("setup", "setup", ".3f"),
            ("assemble", "assemble", ".3f"),
            ("solve", "solve", ".3f"),
            ("beltrami", "beltrami", ".3f"),
            ("smooth", "smooth", ".3f"),
            ("line_search", "line_search", ".3f"),
            ("ratio", "ratio", ".3f"),
            ("ratio_steady", "ratio steady", ".3f"),
            ("wall_first", "iter 1st", ".3f"),
            ("wall_steady", "iter steady", ".3f"),
            ("untimed", "untimed/iter", ".4f"),
        ],
    )
    common.rprint(
        "ratio = (assemble+beltrami+smooth+line_search)/solve; steady = iterations 2..n-1; "
        "iter = wall time of one whole iteration; untimed = wall - phases (QC evaluation)"
    )
    near = [r for r in rows if abs(r["cells"] - 100000) <= 5000]
    verdict = None
    if near:
        r = near[0]
        verdict = {
            "cells": r["cells"],
            "ratio": r["ratio"],
            "ratio_steady": r.get("ratio_steady"),
            "target": TARGET_RATIO,
            "met": bool(r["ratio"] <= TARGET_RATIO),
        }
        common.rprint(
            f"overhead ratio at {r['cells']} cells: {r['ratio']:.3f} "
            f"(target <= {TARGET_RATIO}: {'met' if verdict['met'] else 'NOT met'})"
        )
    common.write_json(
        out,
        {
            "benchmark": "iteration",
            "constraint": args.constraint,
            "petsc_options": common.petsc_options(args),
            "iterations": args.iterations,
            "warm_up_seconds": warm,
            "machine": machine,
            "target_100k": verdict,
            "rows": rows,
        },
        comm,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
