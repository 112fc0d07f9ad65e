"""dolfinx's ``LinearProblem`` against qcfem's ``LinearSystem`` for the LSQC solve.

dolfinx 0.11's :class:`dolfinx.fem.petsc.LinearProblem` keeps ``A``, ``b``,
``x`` and the KSP and reassembles in place, like
:class:`qcfem.lsqc.linear.LinearSystem`.  This measures, on the benchmark
cylinder (plain problem, MUMPS LDL^T for both), what a solve with a new
``mu`` costs through each, and checks that they give the same map.  What
``LinearProblem`` does not do is listed in ``benchmarks/README.md`` ("dolfinx's
LinearProblem").  Results in ``results/linearproblem.json``.
"""

import sys
import time

import common
import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.forms import qc as qcforms
from qcfem.lsqc.beltrami import set_cell_values
from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS


def main() -> int:
    p = common.parser("linearproblem", __doc__.splitlines()[0], [100_000])
    p.add_argument("--repeats", type=int, default=5, help="solves with a new mu per size")
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    common.warm_up()
    rows = []
    for n in args.sizes:
        case = common.cylinder_case(n)
        problem = common.make_problem(case)
        V = problem.V
        u, phi = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = qcforms.qc_bilinear(u, phi, problem.mu, problem.kinv, problem.dx)
        L = ufl.inner(dolfinx.fem.Constant(V.mesh, np.zeros(3)), phi) * problem.dx
        theirs = dolfinx.fem.Function(V)
        t = time.perf_counter()
        lp = dolfinx.fem.petsc.LinearProblem(
            a,
            L,
            bcs=problem.system.bcs,
            u=theirs,
            petsc_options=dict(DEFAULT_PETSC_OPTIONS),
            petsc_options_prefix="bench_lp_",
        )
        setup = time.perf_counter() - t
        rng = np.random.default_rng(1)
        ncells = problem.mu.x.array.size // 2
        t_ours, t_theirs, diff = [], [], 0.0
        for k in range(args.repeats + 1):  # the first solve of each (analysis) is not counted
            mu = 0.3 * rng.random(ncells) * np.exp(2j * np.pi * rng.random(ncells))
            set_cell_values(problem.mu, np.stack([mu.real, mu.imag], 1))
            problem.mu.x.scatter_forward()
            comm.barrier()
            t = time.perf_counter()
            problem.solve()
            t1 = time.perf_counter() - t
            comm.barrier()
            t = time.perf_counter()
            lp.solve()
            t2 = time.perf_counter() - t
            if k > 0:
                t_ours.append(t1)
                t_theirs.append(t2)
            scale = np.abs(problem.f.x.array).max()
            diff = max(diff, float(np.abs(theirs.x.array - problem.f.x.array).max() / scale))
        row = {
            "cells": case.num_cells,
            "qcfem_s": common.max_over_ranks(float(np.median(t_ours))),
            "linearproblem_s": common.max_over_ranks(float(np.median(t_theirs))),
            "linearproblem_setup_s": common.max_over_ranks(setup),
            "max_rel_difference": comm.allreduce(diff, op=MPI.MAX),
        }
        row["ratio"] = row["linearproblem_s"] / row["qcfem_s"]
        rows.append(row)
        lp.solver.destroy()
        lp.A.destroy()
        lp.b.destroy()
        lp.x.destroy()
        problem.destroy()
    common.table(
        rows,
        [
            ("cells", "cells", "d"),
            ("qcfem_s", "qcfem solve s", ".3f"),
            ("linearproblem_s", "LinearProblem s", ".3f"),
            ("ratio", "ratio", ".2f"),
            ("max_rel_difference", "max rel diff", ".1e"),
        ],
    )
    common.write_json(
        common.output_path(args, "linearproblem"), {"machine": common.machine_info(), "rows": rows}
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
