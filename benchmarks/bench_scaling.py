"""Strong scaling of the QC Iteration on 1 and 2 processes (200k cells, 50 iterations).

Worker mode (default): run under ``mpiexec -n P``; it runs ``--iterations``
iterations (``tol = 0``) on the benchmark cylinder of ``--sizes`` cells and
writes ``results/scaling_npP.json`` with the MPI size, the set-up, the first
iteration and a steady iteration (mean and median of iterations 2 .. n-1: one
QC iteration; the median resists other jobs on the cores) per phase, and the
whole run, all as seen by the slowest rank::

    mpiexec -n 1 python benchmarks/bench_scaling.py
    mpiexec -n 2 python benchmarks/bench_scaling.py

Driver mode (``--driver``): launches both of these with the venv's own
``mpiexec`` (next to ``sys.executable``; ``--mpiexec`` to override) through
``subprocess``, one after the other, checks that each worker really ran with
the requested number of processes, and writes ``results/scaling.json`` with
the speed-up ``t(1) / t(P)`` per phase, of one iteration and of the run::

    python benchmarks/bench_scaling.py --driver
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import common
import numpy as np
from mpi4py import MPI

PHASES = ("assemble", "solve", "beltrami", "smooth", "line_search", "untimed")


def worker(args) -> int:
    from bench_iteration import run_iteration

    comm = MPI.COMM_WORLD
    out = args.out or common.RESULTS / f"scaling_np{comm.size}.json"
    warm = common.warm_up(comm=comm)
    machine = common.machine_info(comm)
    common.rprint(
        f"scaling worker: {comm.size} process(es), {args.iterations} iterations "
        f"(warm-up {warm:.1f} s)"
    )
    rows = []
    for n in args.sizes:
        t0 = time.perf_counter()
        case = common.cylinder_case(n, comm=comm)
        surface = common.surface_of(case, comm)
        mesh = common.max_over_ranks(time.perf_counter() - t0, comm)
        owned = comm.gather(surface.num_owned_cells, root=0)
        problem = common.make_problem(case, surface, "none", comm)
        setup = common.max_over_ranks(problem.timings.setup, comm)
        result, init, per_iter, walls, total = run_iteration(problem, args.iterations, comm)
        steady = per_iter[1:-1] or per_iter
        row = {
            "cells": case.num_cells,
            "owned_cells_per_rank": owned,
            "problem": case.describe(),
            "mesh": mesh,
            "setup": setup + init,
            "iterations": len(result.history),
            "first": {**per_iter[0], "wall": walls[0]},
            "steady": {
                **{ph: float(np.mean([it[ph] for it in steady])) for ph in PHASES},
                "wall": float(np.mean(walls[1:-1] or walls)),
            },
            # Robust against other jobs on the cores: the median steady iteration.
            "steady_median": {
                **{ph: float(np.median([it[ph] for it in steady])) for ph in PHASES},
                "wall": float(np.median(walls[1:-1] or walls)),
            },
            "totals": {
                **{ph: float(sum(it[ph] for it in per_iter)) for ph in PHASES},
                "wall": total,
            },
            "run": total,
            "final_qc": result.history[-1].qc,
            "final_mu_abs_mean": result.history[-1].mu_abs_mean,
            "memory_mb": common.peak_rss_mb(comm),
            "walls": walls,
        }
        problem.destroy()
        rows.append(row)
        common.rprint(
            f"  {row['cells']} cells: setup {row['setup']:.2f} s, first iteration "
            f"{row['first']['wall']:.3f} s, steady iteration {row['steady']['wall']:.3f} s, "
            f"{row['iterations']} iterations {row['run']:.2f} s"
        )
    common.table(
        [{"what": k, **r[k]} for r in rows for k in ("first", "steady", "steady_median", "totals")],
        [("what", "", "s")] + [(ph, ph, ".3f") for ph in (*PHASES, "wall")],
    )
    common.write_json(
        out,
        {
            "benchmark": "scaling",
            "mpi_size": comm.size,
            "iterations": args.iterations,
            "warm_up_seconds": warm,
            "machine": machine,
            "rows": rows,
        },
        comm,
    )
    return 0


def driver(args) -> int:
    mpiexec = common.launcher(args)
    outdir = args.out.parent if args.out else common.RESULTS
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")  # pure MPI scaling: no hidden threads
    results = {}
    for p in args.procs:
        part = outdir / f"scaling_np{p}.json"
        cmd = [mpiexec, "-n", str(p), sys.executable, str(Path(__file__).resolve())]
        cmd += ["--sizes", *map(str, args.sizes), "--iterations", str(args.iterations)]
        cmd += ["--out", str(part)]
        print("$", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True)
        data = json.loads(part.read_text())
        if data["mpi_size"] != p:
            raise SystemExit(
                f"{part}: the worker ran with {data['mpi_size']} process(es), not {p}: "
                f"{mpiexec} is not the MPI launcher of this venv's mpi4py"
            )
        data["launch_seconds"] = time.perf_counter() - t0
        results[p] = data

    base = results[args.procs[0]]
    combined = {
        "benchmark": "scaling",
        "procs": args.procs,
        "iterations": args.iterations,
        "machine": common.machine_info(MPI.COMM_SELF),
        "parts": {str(p): str(outdir / f"scaling_np{p}.json") for p in args.procs},
        "rows": [],
    }
    lines = []
    for i, row0 in enumerate(base["rows"]):
        entry = {"cells": row0["cells"], "seconds": {}, "speedup": {}}
        for p in args.procs:
            r = results[p]["rows"][i]
            entry["seconds"][str(p)] = {
                k: r[k]
                for k in ("mesh", "setup", "first", "steady", "steady_median", "totals", "run")
            }
        for p in args.procs[1:]:
            r = results[p]["rows"][i]
            sp = {}
            for what in ("first", "steady", "steady_median", "totals"):
                sp[what] = {
                    k: (row0[what][k] / r[what][k] if r[what][k] > 0 else None)
                    for k in (*PHASES, "wall")
                }
            sp["setup"] = row0["setup"] / r["setup"]
            sp["mesh"] = row0["mesh"] / r["mesh"]
            sp["run"] = row0["run"] / r["run"]
            entry["speedup"][str(p)] = sp
            for what in ("first", "steady", "steady_median", "totals"):
                lines.append({"what": f"{row0['cells']} {what} x{p}", **sp[what]})
        combined["rows"].append(entry)
    print()
    print(f"speed-up t({args.procs[0]}) / t(P) per phase:")
    common.table(
        lines, [("what", "", "s")] + [(k, k, ".2f") for k in (*PHASES, "wall")], comm=MPI.COMM_SELF
    )
    for entry in combined["rows"]:
        for p, sp in entry["speedup"].items():
            print(
                f"{entry['cells']} cells on {p} processes: one steady iteration "
                f"x{sp['steady']['wall']:.2f} (mean) x{sp['steady_median']['wall']:.2f} (median), "
                f"{args.iterations}-iteration run x{sp['run']:.2f}, set-up x{sp['setup']:.2f}"
            )
    common.write_json(
        outdir / "scaling.json" if not args.out else args.out, combined, MPI.COMM_SELF
    )
    return 0


def main() -> int:
    p = common.parser("scaling", __doc__.splitlines()[0], [200000])
    p.add_argument("--iterations", type=int, default=50, help="iterations per run (tol = 0)")
    p.add_argument("--driver", action="store_true", help="launch the 1- and 2-process runs")
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2], help="(driver) process counts")
    p.add_argument("--mpiexec", default=None, help="(driver) MPI launcher")
    args = p.parse_args()
    if args.iterations < 3:
        p.error("--iterations must be at least 3")
    return driver(args) if args.driver else worker(args)


if __name__ == "__main__":
    sys.exit(main())
