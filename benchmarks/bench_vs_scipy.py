"""qcfem against the straightforward SciPy reference: time of one whole QC iteration.

Both run ``--iterations`` iterations (``tol = 0``) of the QC Iteration on the
benchmark cylinder (``common.cylinder_case``), default 100k cells; the SciPy
reference is ``scipy_reference.ScipyQC`` (NumPy element matrices, COO -> CSR,
Dirichlet elimination by slicing, ``scipy.sparse.linalg.spsolve``).

Reported per size: the wall time of a whole iteration (between callbacks),
first and steady (mean of iterations 2 .. n-1), per phase for both codes
(``assemble``, ``solve``, ``qc``, ``beltrami``, ``smooth``, ``line_search``;
qcfem's ``qc`` is the untimed remainder of the iteration), the speed-up
``scipy / qcfem`` of a steady iteration (target: at least 3), of the first
iteration and of set-up plus all iterations, and the largest difference of
the final positions.  When qcfem is under the target the phase that takes
most of its time is named.

Under ``mpiexec -n 2`` qcfem runs on both processes and the (serial) SciPy
reference on rank 0 only.
"""

from __future__ import annotations

import sys
import time

import common
import numpy as np
from bench_iteration import run_iteration
from mpi4py import MPI
from scipy_reference import PHASES, ScipyQC

TARGET_SPEEDUP = 3.0


def _steady(values: list[float]) -> float:
    inner = values[1:-1]
    return float(np.mean(inner if inner else values))


def qcfem_side(case, iterations: int, comm: MPI.Comm) -> dict:
    t0 = time.perf_counter()
    surface = common.surface_of(case, comm)
    mesh_seconds = common.max_over_ranks(time.perf_counter() - t0, comm)
    problem = common.make_problem(case, surface, "none", comm)
    setup = common.max_over_ranks(problem.timings.setup, comm)
    result, init, per_iter, walls, total = run_iteration(problem, iterations, comm)
    phases = {ph: _steady([it.get(ph, 0.0) for it in per_iter]) for ph in PHASES if ph != "qc"}
    wall = _steady(walls)
    phases["qc"] = _steady([it["untimed"] for it in per_iter])
    image = problem.image()
    problem.destroy()
    return {
        "mesh": mesh_seconds,
        "setup": setup + init,
        "wall_first": walls[0],
        "wall_steady": wall,
        "run": total,
        "phases_steady": phases,
        "per_iteration": per_iter,
        "walls": walls,
        "final_qc": result.history[-1].qc,
        "image": image,
    }


def scipy_side(case, iterations: int) -> dict:
    t0 = time.perf_counter()
    ref = ScipyQC(case.points, case.cells, case.fixed, case.target)
    setup = time.perf_counter() - t0
    stamps: list[float] = []
    start = time.perf_counter()
    f, _, history = ref.run(iterations, callback=lambda r: stamps.append(time.perf_counter()))
    total = time.perf_counter() - start
    walls = np.diff([start, *stamps]).tolist()
    phases = {ph: _steady([r.seconds.get(ph, 0.0) for r in history]) for ph in PHASES}
    return {
        "setup": setup,
        "wall_first": walls[0],
        "wall_steady": _steady(walls),
        "run": total,
        "phases_steady": phases,
        "per_iteration": [r.seconds for r in history],
        "walls": walls,
        "final_qc": history[-1].qc,
        "image": f,
    }


def main() -> int:
    p = common.parser("vs_scipy", __doc__.splitlines()[0], [100000])
    p.add_argument("--iterations", type=int, default=5, help="iterations per code (tol = 0)")
    args = p.parse_args()
    if args.iterations < 3:
        p.error("--iterations must be at least 3")
    comm = MPI.COMM_WORLD
    out = common.output_path(args, "vs_scipy", comm=comm)
    warm = common.warm_up(comm=comm)
    machine = common.machine_info(comm)
    common.rprint(
        f"qcfem ({comm.size} process(es)) vs SciPy reference (serial), "
        f"{args.iterations} iterations, warm-up {warm:.1f} s"
    )
    rows = []
    for n in args.sizes:
        case = common.cylinder_case(n, comm=comm)
        q = qcfem_side(case, args.iterations, comm)
        row: dict = {"cells": case.num_cells, "problem": case.describe(), "qcfem": q}
        if comm.rank == 0:
            s = scipy_side(case, args.iterations)
            row["scipy"] = s
            row["max_position_difference"] = float(np.abs(q["image"] - s["image"]).max())
            row["speedup_steady"] = s["wall_steady"] / q["wall_steady"]
            row["speedup_first"] = s["wall_first"] / q["wall_first"]
            row["speedup_total"] = (s["setup"] + s["run"]) / (q["setup"] + q["run"])
            row["speedup_per_phase"] = {
                ph: s["phases_steady"][ph] / q["phases_steady"][ph]
                if q["phases_steady"][ph] > 0
                else None
                for ph in PHASES
            }
            qp = q["phases_steady"]
            share = {ph: qp[ph] / q["wall_steady"] for ph in PHASES}
            row["qcfem_share_steady"] = share
            row["qcfem_dominant_phase"] = max(share, key=share.get)
            row["target"] = TARGET_SPEEDUP
            row["met"] = bool(row["speedup_steady"] >= TARGET_SPEEDUP)
            for side in ("qcfem", "scipy"):
                row[side].pop("image")
            print(
                f"  {case.num_cells} cells: qcfem {q['wall_steady']:.3f} s/iteration, "
                f"SciPy {s['wall_steady']:.3f} s/iteration, speed-up "
                f"{row['speedup_steady']:.2f} (positions differ by "
                f"{row['max_position_difference']:.1e})",
                flush=True,
            )
        else:
            row["qcfem"].pop("image")
        rows.append(row)
        comm.Barrier()

    if comm.rank == 0:
        print()
        print("seconds of a steady iteration, per phase:")
        trows = []
        for r in rows:
            for side in ("qcfem", "scipy"):
                d = r[side]
                trows.append(
                    {
                        "code": f"{side} {r['cells']}",
                        **d["phases_steady"],
                        "wall": d["wall_steady"],
                        "first": d["wall_first"],
                        "setup": d["setup"],
                    }
                )
            trows.append(
                {
                    "code": "  speed-up",
                    **r["speedup_per_phase"],
                    "wall": r["speedup_steady"],
                    "first": r["speedup_first"],
                }
            )
        cols = [("code", "", "s")] + [(ph, ph, ".4f") for ph in PHASES]
        cols += [("wall", "iteration", ".3f"), ("first", "1st iter", ".3f")]
        cols += [("setup", "setup", ".3f")]
        common.table(trows, cols)
        for r in rows:
            verdict = "met" if r["met"] else "NOT met"
            print(
                f"{r['cells']} cells: speed-up {r['speedup_steady']:.2f} per steady iteration "
                f"(target >= {TARGET_SPEEDUP}: {verdict}), first iteration "
                f"{r['speedup_first']:.2f}, set-up + {args.iterations} iterations "
                f"{r['speedup_total']:.2f}"
            )
            if not r["met"]:
                sh = r["qcfem_share_steady"]
                print(
                    "  qcfem's steady iteration: "
                    + ", ".join(f"{ph} {100 * sh[ph]:.0f}%" for ph in PHASES)
                    + f"; dominant phase: {r['qcfem_dominant_phase']}"
                )
    common.write_json(
        out,
        {
            "benchmark": "vs_scipy",
            "iterations": args.iterations,
            "machine": machine,
            "rows": rows,
        },
        comm,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
