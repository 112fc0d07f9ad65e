"""One LSQC solve (Algorithm 1) against mesh size: set-up, assembly, solve.

For every size (approximate numbers of cells of the benchmark cylinder, see
``common.cylinder_case``):

* ``setup_first``: the first :class:`qcfem.lsqc.problem.LSQCProblem` of that mesh
  (UFL forms compiled or loaded from the JIT cache, PETSc matrix, vectors and
  KSP created, boundary conditions); split into ``forms`` (time in
  ``dolfinx.fem.form``), ``petsc`` (``create_matrix``/``create_vector``) and
  the rest.  With ``--cold-cache`` (default) the first size runs with an empty
  JIT cache, so its ``setup_first`` includes compiling every form with FFCx and
  the C compiler;
* ``setup_cached``: a second problem on the same mesh (everything cached);
* ``assemble_1``/``solve_1``: the first solve, where MUMPS does its analysis
  (ordering, symbolic factorisation), numerical factorisation and solve;
* ``assemble_n``/``solve_n``: mean of ``--repeats`` later solves, each for a new
  Beltrami coefficient (same nonzero pattern, so MUMPS reuses the analysis and
  only refactorises numerically);
* ``resolve``: the same matrix solved again (triangular solves only);
* PETSc log events of each (``MatLUFactorSym``, ``MatLUFactorNum``,
  ``MatSolve``) to show what MUMPS did.

Times are those of the slowest rank.  Run ``python benchmarks/bench_lsqc.py``
or ``mpiexec -n 2 python benchmarks/bench_lsqc.py``.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager

import common
from mpi4py import MPI

DEFAULT_SIZES = [10000, 25000, 50000, 100000, 200000]


def _cold_cache(comm: MPI.Comm) -> str:
    """Point the FFCx/dolfinx JIT cache to a new empty directory (before dolfinx is imported)."""
    path = tempfile.mkdtemp(prefix="qcfem-bench-jit-") if comm.rank == 0 else None
    path = comm.bcast(path, root=0)
    os.environ["XDG_CACHE_HOME"] = path
    if "dolfinx" in sys.modules:  # pragma: no cover - guarded by main()
        raise RuntimeError("the JIT cache must be redirected before dolfinx is imported")
    return path


@contextmanager
def setup_profile(out: dict):
    """Accumulate time spent in ``dolfinx.fem.form`` and PETSc object creation."""
    import dolfinx.fem
    import dolfinx.fem.petsc

    saved = {
        (dolfinx.fem, "form"): dolfinx.fem.form,
        (dolfinx.fem.petsc, "create_matrix"): dolfinx.fem.petsc.create_matrix,
        (dolfinx.fem.petsc, "create_vector"): dolfinx.fem.petsc.create_vector,
    }
    out.setdefault("forms", 0.0)
    out.setdefault("petsc", 0.0)

    def timed(func, key):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return func(*args, **kwargs)
            finally:
                out[key] += time.perf_counter() - t0

        return wrapper

    for (mod, name), func in saved.items():
        setattr(mod, name, timed(func, "forms" if name == "form" else "petsc"))
    try:
        yield out
    finally:
        for (mod, name), func in saved.items():
            setattr(mod, name, func)


def build(case, surface, constraint: str, comm: MPI.Comm, options: dict | None = None):
    """A problem and its set-up breakdown (slowest rank)."""
    parts: dict[str, float] = {}
    comm.Barrier()
    t0 = time.perf_counter()
    with setup_profile(parts):
        problem = common.make_problem(case, surface, constraint, comm, options)
    total = time.perf_counter() - t0
    parts["other"] = problem.timings.setup - parts["forms"] - parts["petsc"]
    parts["total"] = problem.timings.setup
    parts["wall"] = total
    return problem, common.max_dict(parts, comm)


def solve_once(problem, events: common.PetscEvents, comm: MPI.Comm, assemble: bool = True):
    """Assemble (optional) and solve; seconds of each and PETSc events (slowest rank)."""
    comm.Barrier()
    events.start()
    t0 = time.perf_counter()
    if assemble:
        problem.system.assemble()
    t1 = time.perf_counter()
    problem.system.solve()
    t2 = time.perf_counter()
    ev = events.stop()
    return common.max_over_ranks(t1 - t0, comm), common.max_over_ranks(t2 - t1, comm), ev


def bench_size(n: int, args, events, comm: MPI.Comm) -> dict:
    import numpy as np

    t0 = time.perf_counter()
    case = common.cylinder_case(n, comm=comm)
    surface = common.surface_of(case, comm)
    mesh_seconds = common.max_over_ranks(time.perf_counter() - t0, comm)
    row: dict = {"cells": case.num_cells, "vertices": case.num_vertices, "mesh": mesh_seconds}
    row["problem"] = case.describe()

    problem, setup = build(case, surface, args.constraint, comm, common.petsc_options(args))
    row["setup_first"] = setup["total"]
    row["setup_first_parts"] = setup
    a1, s1, ev1 = solve_once(problem, events, comm)
    row.update(assemble_1=a1, solve_1=s1, events_1=ev1)
    num_dofs = problem.system.A.getSize()[0]
    row["dofs"] = num_dofs

    later = []
    ncells = problem.frames.angles.shape[0]
    for r in range(args.repeats):
        # A new coefficient each time: constant |mu| = 0.2, turning phase.
        problem.set_mu(np.full(ncells, 0.2 * np.exp(1j * (0.7 + r)), dtype=complex))
        later.append(solve_once(problem, events, comm))
    row["assemble_n"] = float(np.mean([x[0] for x in later]))
    row["solve_n"] = float(np.mean([x[1] for x in later]))
    row["assemble_all"] = [a1] + [x[0] for x in later]
    row["solve_all"] = [s1] + [x[1] for x in later]
    row["events_n"] = later[-1][2] if later else {}
    _, resolve, ev_re = solve_once(problem, events, comm, assemble=False)
    row.update(resolve=resolve, events_resolve=ev_re)
    row["factor_first_minus_later"] = s1 - row["solve_n"]
    problem.destroy()

    problem, setup = build(case, surface, args.constraint, comm, common.petsc_options(args))
    row["setup_cached"] = setup["total"]
    row["setup_cached_parts"] = setup
    problem.destroy()
    row["memory_mb"] = common.peak_rss_mb(comm)
    return row


def main() -> int:
    p = common.parser("lsqc", __doc__.splitlines()[0], DEFAULT_SIZES)
    common.add_constraint(p)
    p.add_argument("--repeats", type=int, default=3, help="later solves per size")
    p.add_argument(
        "--cold-cache",
        action=__import__("argparse").BooleanOptionalAction,
        default=True,
        help="first set-up with an empty JIT cache (compiles every form)",
    )
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    cache = _cold_cache(comm) if args.cold_cache else None
    out = common.output_path(args, "lsqc", common.variant(args))

    import qcfem  # noqa: F401

    events = common.PetscEvents()
    machine = common.machine_info(comm)
    common.rprint(
        f"LSQC solve, constraint={args.constraint}, {comm.size} process(es), "
        f"JIT cache {'cold: ' + cache if cache else 'warm (default)'}"
    )
    rows = []
    try:
        for n in args.sizes:
            rows.append(bench_size(n, args, events, comm))
            r = rows[-1]
            common.rprint(
                f"  {r['cells']} cells: setup {r['setup_first']:.3f}/{r['setup_cached']:.3f} s, "
                f"assemble {r['assemble_n']:.3f} s, solve first {r['solve_1']:.3f} s, "
                f"later {r['solve_n']:.3f} s"
            )
    finally:
        if cache and comm.rank == 0:
            shutil.rmtree(cache, ignore_errors=True)

    def event(ev: dict, kind: str) -> float:  # LU or Cholesky, whichever ran
        return sum(ev[n]["seconds"] for n in (f"MatLUFactor{kind}", f"MatCholFctr{kind}"))

    for r in rows:
        r["factor_sym_1"] = event(r["events_1"], "Sym")
        r["factor_num_1"] = event(r["events_1"], "Num")
        r["factor_sym_n"] = event(r["events_n"], "Sym")
        r["factor_num_n"] = event(r["events_n"], "Num")
        r["matsolve_n"] = r["events_n"]["MatSolve"]["seconds"]
    common.rprint()
    common.table(
        rows,
        [
            ("cells", "cells", "d"),
            ("dofs", "dofs", "d"),
            ("setup_first", "setup 1st", ".3f"),
            ("setup_cached", "setup cached", ".3f"),
            ("assemble_1", "asm 1st", ".3f"),
            ("assemble_n", "asm later", ".3f"),
            ("solve_1", "solve 1st", ".3f"),
            ("solve_n", "solve later", ".3f"),
            ("resolve", "resolve", ".3f"),
            ("factor_sym_1", "analysis 1st", ".3f"),
            ("factor_num_1", "factor 1st", ".3f"),
            ("factor_sym_n", "analysis later", ".3f"),
            ("factor_num_n", "factor later", ".3f"),
            ("matsolve_n", "MatSolve", ".3f"),
        ],
    )
    common.rprint(
        "seconds, slowest rank; 'later' = mean over --repeats solves with a new mu "
        "(MUMPS reuses its analysis); 'resolve' = same matrix again"
    )
    common.write_json(
        out,
        {
            "benchmark": "lsqc",
            "constraint": args.constraint,
            "petsc_options": common.petsc_options(args),
            "repeats": args.repeats,
            "cold_cache": bool(cache),
            "machine": machine,
            "rows": rows,
        },
        comm,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
