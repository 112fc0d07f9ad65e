"""The solver strategies of the QC Iteration: refactorise every solve or reuse the factor.

Worker mode (default, one strategy and one constraint per process, so that the
peak memory is that of the configuration): ``--iterations`` iterations
(``tol = 0``) of the QC Iteration on the perturbed benchmark cylinder
(``common.cylinder_case``, ``perturb = 0.3``) for each of ``--sizes``, with
``--solver direct|reuse`` and ``--constraint none|normal|area``.  Per size it
records the phases of :class:`qcfem.lsqc.problem.Timings` per iteration (slowest
rank), the wall time of each iteration, the factorisations and Krylov
iterations of each iteration (:class:`qcfem.lsqc.linear.SolverStats`), the PETSc
events (MUMPS factorisation, triangular solves, products), the peak resident
memory, and writes the final map to ``results/solver_map_*.npy`` (rank 0)::

    python benchmarks/bench_solver.py --sizes 100000 --solver reuse --constraint normal
    mpiexec -n 2 python benchmarks/bench_solver.py --sizes 100000 --solver reuse

Driver mode (``--driver``): runs a worker for every strategy of ``--solvers``
and constraint of ``--constraints`` under the venv's ``mpiexec -n P`` for every
``P`` of ``--np``, one after the other, compares each strategy's final map with
that of ``direct``, prints the table and writes ``results/solver.json``::

    python benchmarks/bench_solver.py --driver --sizes 100000 400000

``--compare-factorisations``: MUMPS LDL^T against LU on the unconstrained
matrix, alternating in one process (``results/solver_factorisations.json``)::

    python benchmarks/bench_solver.py --compare-factorisations --sizes 100000

"Steady" figures are over iterations 2 .. n-1 (the first solve does MUMPS's
analysis; the last iteration has no smoothing or line search); the table's
``s/iter`` and ``speed-up`` use the median wall time of a steady iteration, which
resists the other jobs on the machine's two cores; ``best s/iter`` is the fastest
steady iteration (``wall_steady_min``), the figure least disturbed by the host.  ``1 factor`` and
``cpu s/iter`` is the median CPU time of the process (slowest rank) in a steady
iteration: on a loaded machine it is closer to what the iteration costs than the
wall time.  ``1 MatSolve`` are the mean seconds of one MUMPS numerical factorisation and of
one forward and backward substitution (PETSc events).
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

PHASES = ("assemble", "solve", "beltrami", "smooth", "line_search")
EVENTS = ("MatCholFctrNum", "MatLUFactorNum", "MatSolve", "MatMult")
PERTURB = 0.3


def _name(args, n: int, size: int, solver: str, constraint: str) -> str:
    extra = "".join(f"_{x.replace('=', '-')}" for x in args.petsc or [])
    return f"{constraint}_{solver}_{n}{extra}_np{size}"


def policy(args) -> dict:
    """The :class:`qcfem.options.ReusePolicy` fields given on the command line."""
    fields = ("rtol", "refactor_after", "max_iterations")
    return {k: getattr(args, k) for k in fields if getattr(args, k) is not None}


def memory_breakdown(problem, comm: MPI.Comm) -> dict:
    """Where the bytes go: MUMPS's factorisation memory and the PETSc matrices, in MB."""
    from petsc4py import PETSc

    system = problem.system
    out: dict = {}
    pc = system.ksp.getPC()
    if pc.getType() in ("lu", "cholesky") and pc.getFactorSolverType() == "mumps":
        F = pc.getFactorMatrix()
        out["mumps_factor_entries"] = int(F.getMumpsInfog(29))
        out["mumps_memory_max_rank_mb"] = int(F.getMumpsInfog(21))
        out["mumps_memory_total_mb"] = int(F.getMumpsInfog(22))
    # P is None between factorisations when the system frees it (large systems)
    mats = {"A": system.A} if system.P in (None, system.A) else {"A": system.A, "P": system.P}
    if system.A.getType() == PETSc.Mat.Type.NEST:  # its own blocks, each counted
        rows, cols = system.A.getNestSize()
        del mats["A"]
        for i in range(rows):
            for j in range(cols):
                block = system.A.getNestSubMatrix(i, j)
                if block is not None and block.handle:
                    mats[f"A{i}{j}"] = block
    for name, M in mats.items():
        info = M.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)
        bs = M.getBlockSize() if "baij" in M.getType() else 1
        nz = info["nz_allocated"]
        # values, column indices (per block for BAIJ), row pointers
        nbytes = 8 * nz + 4 * nz / (bs * bs) + 4 * M.getSize()[0] / bs
        out[f"matrix_{name}_{M.getType()}_mb"] = nbytes / 2**20
    return out


def bench_size(n: int, args, comm: MPI.Comm) -> dict:
    """One worker row: ``--iterations`` iterations at about ``n`` cells."""
    from qcfem.iteration.qc import QCIteration
    from qcfem.lsqc.boundary import PrescribedBoundary
    from qcfem.lsqc.problem import LSQCProblem
    from qcfem.options import IterationOptions, ReusePolicy, SolverOptions

    t0 = time.perf_counter()
    case = common.cylinder_case(n, comm=comm, perturb=PERTURB)
    surface = common.surface_of(case, comm)
    mesh_seconds = common.max_over_ranks(time.perf_counter() - t0, comm)
    problem = LSQCProblem(
        surface,
        constraint=args.constraint,
        boundary=PrescribedBoundary(fixed=case.fixed, target=case.target),
        solver=SolverOptions(
            method=args.solver,
            reuse=ReusePolicy(**policy(args)),
            petsc_options=common.petsc_options(args),
        ),
    )
    setup = common.max_over_ranks(problem.timings.setup, comm)
    stats = problem.timings.solver
    events = common.PetscEvents()
    stamps: list[float] = []
    cpu: list[float] = []
    counts: list[tuple[int, int, int]] = []

    def callback(record) -> None:
        stamps.append(time.perf_counter())
        cpu.append(time.process_time())
        counts.append((stats.factorisations, stats.krylov_iterations, stats.retries))

    iteration = QCIteration(
        problem, IterationOptions(max_iter=args.iterations, tol=0.0), callback=callback
    )
    comm.Barrier()
    events.start()
    start, cpu0 = time.perf_counter(), time.process_time()
    result = iteration.run()
    comm.Barrier()
    total = common.max_over_ranks(time.perf_counter() - start, comm)
    petsc = events.stop()
    walls = [common.max_over_ranks(w, comm) for w in np.diff([start, *stamps])]
    cpus = [common.max_over_ranks(c, comm) for c in np.diff([cpu0, *cpu])]
    per_iter = [
        common.max_dict({ph: rec.seconds.get(ph, 0.0) for ph in PHASES}, comm)
        for rec in result.history
    ]
    previous = (0, 0, 0)
    factorisations, krylov, retries = [], [], []
    for c in counts:
        factorisations.append(c[0] - previous[0])
        krylov.append(c[1] - previous[1])
        retries.append(c[2] - previous[2])
        previous = c
    steady = slice(1, len(per_iter) - 1)
    row = {
        "cells": case.num_cells,
        "vertices": case.num_vertices,
        "problem": {**case.describe(), "perturb": PERTURB},
        "solver": args.solver,
        "constraint": args.constraint,
        "krylov": problem.system.ksp.getType(),
        "reusing": problem.system.reusing,
        "policy": policy(args),
        "mesh": mesh_seconds,
        "setup": setup,
        "iterations": len(result.history),
        "run": total,
        "wall_first": walls[0],
        "wall_steady": float(np.mean(walls[steady])),
        "wall_steady_median": float(np.median(walls[steady])),
        "wall_steady_min": float(np.min(walls[steady])),
        "cpu_steady_median": float(np.median(cpus[steady])),
        "cpu": cpus,
        "steady_mean": {ph: float(np.mean([it[ph] for it in per_iter[steady]])) for ph in PHASES},
        "totals": {ph: float(sum(it[ph] for it in per_iter)) for ph in PHASES},
        "stats": stats.as_dict(),
        "factorisations_per_iteration": factorisations,
        "krylov_per_iteration": krylov,
        "retries_per_iteration": retries,
        "walls": walls,
        "per_iteration": per_iter,
        "petsc_events": {k: v for k, v in petsc.items() if v["count"]},
        "final_mu_abs_mean": result.history[-1].mu_abs_mean,
        "memory_mb": common.peak_rss_mb(comm),
        "memory_breakdown": memory_breakdown(problem, comm),
    }
    image = problem.image()
    if comm.rank == 0:
        path = (
            common.RESULTS
            / f"solver_map_{_name(args, n, comm.size, args.solver, args.constraint)}.npy"
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, image)
        row["map_file"] = str(path)
    problem.destroy()
    return row


def compare_factorisations(args) -> int:
    """MUMPS LDL^T against LU on the unconstrained matrix, alternating, in one process.

    For each size: the matrix of the benchmark cylinder with a smooth ``mu``, factorised
    ``--repeats`` times by each (after one analysis each), best wall and CPU seconds
    of one numerical factorisation and of one forward and backward substitution.
    LDL^T (``pc_type cholesky``) calls the BLAS routine ``dgemmt`` in its symmetric
    updates when MUMPS was built with ``-DGEMMT_AVAILABLE``; LU does not.
    """
    from petsc4py import PETSc

    from qcfem.lsqc.boundary import PrescribedBoundary
    from qcfem.lsqc.problem import LSQCProblem
    from qcfem.options import SolverOptions

    comm = MPI.COMM_WORLD
    rows = []
    for n in args.sizes:
        case = common.cylinder_case(n, comm=comm, perturb=PERTURB)
        surface = common.surface_of(case, comm)
        problem = LSQCProblem(
            surface,
            boundary=PrescribedBoundary(fixed=case.fixed, target=case.target),
            solver=SolverOptions(method="direct"),
        )
        problem.set_mu(np.full(problem.frames.angles.shape[0], 0.2 + 0.1j))
        system = problem.system
        system.assemble()
        kinds = {}
        for pc_type in ("cholesky", "lu"):
            ksp = PETSc.KSP().create(comm)
            ksp.setOperators(system.P)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType(pc_type)
            pc.setFactorSolverType("mumps")
            ksp.setUp()
            kinds[pc_type] = ksp
        x = system.x.duplicate()
        times: dict = {k: {"factor": [], "factor_cpu": [], "solve": []} for k in kinds}
        for _ in range(args.repeats):
            for pc_type, ksp in kinds.items():
                system.P.stateIncrease()  # a new matrix state: numerical refactorisation
                comm.Barrier()
                t, c = time.perf_counter(), time.process_time()
                ksp.getPC().setUp()
                times[pc_type]["factor"].append(common.max_over_ranks(time.perf_counter() - t))
                times[pc_type]["factor_cpu"].append(common.max_over_ranks(time.process_time() - c))
                t = time.perf_counter()
                ksp.solve(system.b, x)
                times[pc_type]["solve"].append(common.max_over_ranks(time.perf_counter() - t))
        row = {"cells": case.num_cells}
        for pc_type, ksp in kinds.items():
            F = ksp.getPC().getFactorMatrix()
            row[pc_type] = {k: float(min(v)) for k, v in times[pc_type].items()}
            row[pc_type]["factor_entries"] = int(F.getMumpsInfog(29))
            row[pc_type]["flops"] = float(F.getMumpsRinfog(3))
            ksp.destroy()
        x.destroy()
        problem.destroy()
        rows.append(row)
        common.rprint(
            f"{row['cells']} cells: LDL^T factor {row['cholesky']['factor']:.3f} s "
            f"(cpu {row['cholesky']['factor_cpu']:.3f}), solve {row['cholesky']['solve']:.4f} s; "
            f"LU factor {row['lu']['factor']:.3f} s (cpu {row['lu']['factor_cpu']:.3f}), "
            f"solve {row['lu']['solve']:.4f} s"
        )
    common.write_json(
        args.out or common.RESULTS / "solver_factorisations.json",
        {"benchmark": "solver_factorisations", "machine": common.machine_info(comm), "rows": rows},
        comm,
    )
    return 0


def worker(args) -> int:
    comm = MPI.COMM_WORLD
    warm = common.warm_up(args.constraint, comm=comm)
    machine = common.machine_info(comm)
    rows = []
    for n in args.sizes:
        rows.append(bench_size(n, args, comm))
        r = rows[-1]
        common.rprint(
            f"{r['constraint']:>6} {r['solver']:>6} {r['cells']:>8} cells, {comm.size} proc: "
            f"steady {r['wall_steady']:.3f} s/iter (solve {r['steady_mean']['solve']:.3f}, "
            f"assemble {r['steady_mean']['assemble']:.3f}), {r['stats']['factorisations']} "
            f"factorisations, {r['stats']['krylov_iterations']} Krylov its, "
            f"peak {r['memory_mb']['max_rank']:.0f} MB/rank"
        )
    name = f"solver_{args.constraint}_{args.solver}" + (f"_np{comm.size}" if comm.size > 1 else "")
    out = args.out or common.RESULTS / f"{name}.json"
    common.write_json(
        out,
        {
            "benchmark": "solver",
            "solver": args.solver,
            "constraint": args.constraint,
            "petsc_options": common.petsc_options(args),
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
    results = []
    for p in args.np:
        for constraint in args.constraints:
            for solver in args.solvers:
                extra = "".join(f"_{x.replace('=', '-')}" for x in args.petsc or [])
                out = common.RESULTS / f"solver_{constraint}_{solver}{extra}_np{p}.json"
                cmd = [mpiexec, "-n", str(p), sys.executable, str(Path(__file__).resolve())]
                cmd += ["--solver", solver, "--constraint", constraint, "--out", str(out)]
                cmd += ["--iterations", str(args.iterations), "--sizes", *map(str, args.sizes)]
                if args.petsc:
                    cmd += ["--petsc", *args.petsc]
                for key, value in policy(args).items():
                    cmd += [f"--{key.replace('_', '-')}", str(value)]
                subprocess.run(cmd, env=dict(os.environ), check=True)
                data = json.loads(out.read_text())
                if data["machine"]["mpi_size"] != p:
                    raise SystemExit(f"worker ran with {data['machine']['mpi_size']} != {p}")
                results.extend({**row, "np": p} for row in data["rows"])
    table = []
    for r in results:
        ref = next(
            (
                q
                for q in results
                if q["solver"] == "direct"
                and q["constraint"] == r["constraint"]
                and q["cells"] == r["cells"]
                and q["np"] == r["np"]
            ),
            None,
        )
        r["map_vs_direct"] = r["speedup_steady"] = None
        if ref is not None:
            a, b = np.load(r["map_file"]), np.load(ref["map_file"])
            r["map_vs_direct"] = float(np.abs(a - b).max() / np.abs(b).max())
            r["speedup_steady"] = ref["wall_steady_median"] / r["wall_steady_median"]
        events = r["petsc_events"]
        factor = events.get("MatCholFctrNum", events.get("MatLUFactorNum", {}))
        solve = events.get("MatSolve", {})
        table.append(
            {
                "cells": r["cells"],
                "constraint": r["constraint"],
                "solver": r["solver"],
                "np": r["np"],
                "steady": r["wall_steady_median"],
                "best": r.get("wall_steady_min"),
                "cpu": r["cpu_steady_median"],
                "factor_s": factor.get("seconds", 0.0) / max(factor.get("count", 0), 1),
                "msolve_s": solve.get("seconds", 0.0) / max(solve.get("count", 0), 1),
                "solve": r["steady_mean"]["solve"],
                "assemble": r["steady_mean"]["assemble"],
                "fact": r["stats"]["factorisations"],
                "krylov": r["stats"]["krylov_iterations"],
                "retries": r["stats"]["retries"],
                "mem": r["memory_mb"]["max_rank"],
                "speedup": r["speedup_steady"],
                "diff": r["map_vs_direct"],
            }
        )
    common.table(
        table,
        [
            ("cells", "cells", "d"),
            ("constraint", "constraint", "s"),
            ("solver", "solver", "s"),
            ("np", "np", "d"),
            ("steady", "s/iter", ".3f"),
            ("best", "best s/iter", ".3f"),
            ("cpu", "cpu s/iter", ".3f"),
            ("factor_s", "1 factor", ".3f"),
            ("msolve_s", "1 MatSolve", ".4f"),
            ("solve", "solve", ".3f"),
            ("assemble", "assemble", ".3f"),
            ("fact", "factorisations", "d"),
            ("krylov", "Krylov its", "d"),
            ("retries", "retries", "d"),
            ("mem", "peak MB/rank", ".0f"),
            ("speedup", "speed-up", ".2f"),
            ("diff", "map vs direct", ".1e"),
        ],
    )
    common.write_json(
        args.out or common.RESULTS / "solver.json",
        {
            "benchmark": "solver",
            "iterations": args.iterations,
            "np": args.np,
            "machine": common.machine_info(),
            "table": table,
            "rows": results,
        },
    )
    return 0


def main() -> int:
    p = common.parser("solver", __doc__.splitlines()[0], [100000])
    common.add_constraint(p)
    p.add_argument("--solver", choices=("direct", "reuse"), default="reuse", help="(worker)")
    p.add_argument("--iterations", type=int, default=20, help="iterations per size (tol = 0)")
    p.add_argument("--rtol", type=float, default=None, help="ReusePolicy.rtol")
    p.add_argument("--refactor-after", type=int, default=None, help="ReusePolicy.refactor_after")
    p.add_argument("--max-iterations", type=int, default=None, help="ReusePolicy.max_iterations")
    p.add_argument("--driver", action="store_true", help="run every configuration")
    p.add_argument(
        "--compare-factorisations",
        action="store_true",
        help="time MUMPS LDL^T against LU on the unconstrained matrix instead",
    )
    p.add_argument("--repeats", type=int, default=3, help="(--compare-factorisations)")
    p.add_argument("--solvers", nargs="+", default=["direct", "reuse"], help="(driver)")
    p.add_argument("--constraints", nargs="+", default=["none", "normal", "area"], help="(driver)")
    p.add_argument("--np", type=int, nargs="+", default=[1], help="(driver) process counts")
    p.add_argument("--mpiexec", default=None, help="(driver) MPI launcher")
    args = p.parse_args()
    if args.iterations < 3:
        p.error("--iterations must be at least 3")
    if args.compare_factorisations:
        return compare_factorisations(args)
    return driver(args) if args.driver else worker(args)


if __name__ == "__main__":
    sys.exit(main())
