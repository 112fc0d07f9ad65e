"""``qcfem remesh`` from 20k to 1.3M cells: seconds, where they go, and peak memory.

The test meshes are the kitten scan of ``data/meshes`` (``gpp-kitten.nf20k.off``,
20,000 irregular triangles, genus 1) and its midpoint subdivisions (each cell
into 4: 80k, 320k, 1.28M cells).  A subdivided cell keeps its parent's angles,
so every level starts from the same bad angles, on the same surface.
``--mesh`` takes another mesh file (e.g. ``../shared/meshes/igl-3holes.off``,
7,200 cells: 115,200 after two subdivisions) and subdivides it the same way.
``--rtol`` and ``--refactor-after`` change those fields of the remesh's reuse
policy (:data:`qcfem.options.REMESH_SOLVER`), ``--out-of-core`` puts MUMPS's
factor on disk.

Each level runs :func:`qcfem.remeshing.driver.remesh` with its defaults (valence
structure blended towards the input until nothing gets worse, normal
constraint, the iteration's stopping rule and limit, finishing passes)
in its own worker process (``mpiexec -n P``), so that each peak memory is its
own.  Per level: cells, seconds in all and in the QC Iterations
(``seconds_map``) and the finishing passes (``seconds_finish``), iterations
of the accepted run and its stop reason, the blends tried, the smallest angle
and the share of angles below 30 degrees before and after, folds, deviation,
and the peak resident memory (largest rank and all ranks).  With
``--smoother``, the tangential smoother of ``bench_remesh.py`` (best sweep
count of 1, 2, ..., 256) runs on the same mesh in the same worker, for a
side-by-side figure.

``--driver`` runs the levels (``--levels``, default 0 1 2) for each process
count (``--np``) and writes ``results/remesh_scaling.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import common
import numpy as np
from mpi4py import MPI

KITTEN = Path(__file__).resolve().parents[1] / "data" / "meshes" / "gpp-kitten.nf20k.off"


def kitten(level: int, path: str | Path = KITTEN) -> tuple[np.ndarray, np.ndarray]:
    """The kitten scan (or the mesh file ``path``) after ``level`` midpoint subdivisions."""
    import qcfem
    from qcfem.examples.shapes import midpoint_subdivision

    data = qcfem.read_surface(path)
    points, cells = data.points, data.cells
    for _ in range(level):
        points, cells = midpoint_subdivision(points, cells)
    return points, cells


def worker(args: argparse.Namespace) -> None:
    """One level in this process (all ranks)."""
    comm = MPI.COMM_WORLD
    import dataclasses

    import qcfem
    from qcfem.options import REMESH_ITERATION, REMESH_SOLVER, RemeshOptions
    from qcfem.remeshing.driver import remesh

    common.warm_up("normal", comm=comm)
    points = cells = None
    if comm.rank == 0:
        points, cells = kitten(args.level, args.mesh)
    t0 = time.perf_counter()
    surface = qcfem.create_surface_mesh(points, cells, comm)
    mesh_seconds = time.perf_counter() - t0
    iteration = REMESH_ITERATION
    if args.max_iter is not None:
        iteration = iteration.replace(max_iter=args.max_iter)
    policy = {"rtol": args.rtol, "refactor_after": args.refactor_after}
    policy = {k: v for k, v in policy.items() if v is not None}
    solver = dataclasses.replace(
        REMESH_SOLVER, reuse=dataclasses.replace(REMESH_SOLVER.reuse, **policy)
    )
    if args.out_of_core:
        from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS, OUT_OF_CORE_OPTIONS

        petsc = {**DEFAULT_PETSC_OPTIONS, **OUT_OF_CORE_OPTIONS}
        solver = dataclasses.replace(solver, petsc_options=petsc)
    options = RemeshOptions(iteration=iteration, solver=solver, structure=args.structure)
    result = remesh(surface, options=options)
    r = result.report
    keys = (
        "cells",
        "seconds",
        "seconds_map",
        "seconds_finish",
        "iterations",
        "stop_reason",
        "weight",
        "input_min_angle_deg",
        "output_min_angle_deg",
        "map_min_angle_deg",
        "input_share_below_30_deg",
        "output_share_below_30_deg",
        "folds",
        "deviation_input_to_output",
        "deviation_output_to_input",
        "finish_sweeps",
        "processes",
        "solver",
    )
    row = {"mesh": Path(args.mesh).name, "level": args.level, "mesh_seconds": mesh_seconds}
    row.update({k: r.get(k) for k in keys})
    row["tried"] = [
        {k: t.get(k) for k in ("weight", "start", "iterations", "stop_reason")} for t in r["tried"]
    ]
    row["peak_rss_mb"] = common.peak_rss_mb(comm)
    if args.smoother and comm.rank == 0:
        from bench_remesh import best_smoothing

        src = surface.source
        row["smoother"] = best_smoothing(src.points, src.cells, src.used & ~src.boundary_vertices)
    row["peak_rss_mb_after_smoother"] = common.peak_rss_mb(comm)
    common.write_json(args.out, {"machine": common.machine_info(comm), "row": row}, comm)


def driver(args: argparse.Namespace) -> None:
    """Every level and process count, each in its own worker; one JSON of all rows."""
    mpiexec = common.launcher(args)
    rows = []
    out = Path(args.out or common.RESULTS / "remesh_scaling.json")
    for nproc in args.np:
        for level in args.levels:
            part = out.with_name(f"{out.stem}_l{level}_np{nproc}.json")
            cmd = [mpiexec, "-n", str(nproc), sys.executable, __file__, "--level", str(level)]
            cmd += ["--out", str(part), "--mesh", str(args.mesh)]
            cmd += [] if args.max_iter is None else ["--max-iter", str(args.max_iter)]
            cmd += [] if args.rtol is None else ["--rtol", str(args.rtol)]
            ra = args.refactor_after
            cmd += [] if ra is None else ["--refactor-after", str(ra)]
            cmd += ["--out-of-core"] if args.out_of_core else []
            cmd += ["--smoother"] if args.smoother else []
            cmd += ["--structure", args.structure]
            subprocess.run(cmd, env=dict(os.environ), check=True)
            row = json.loads(part.read_text())["row"]
            rows.append(row)
            s = row.get("smoother")
            print(
                f"{row['cells']:8d} cells, {nproc} proc: {row['seconds']:7.1f} s "
                f"(map {row['seconds_map']:.1f}, finish {row['seconds_finish']:.1f}), "
                f"{row['iterations']} its ({row['stop_reason']}), min angle "
                f"{row['input_min_angle_deg']:.2f} -> {row['output_min_angle_deg']:.2f}, "
                f"<30 {row['input_share_below_30_deg']:.3f} -> "
                f"{row['output_share_below_30_deg']:.3f}, folds {row['folds']}, peak "
                f"{row['peak_rss_mb']['sum_ranks']:.0f} MB"
                + (
                    f" | smoother {s['seconds']:.1f} s, {s['min_angle_deg']:.2f} deg, "
                    f"<30 {s['share_below_30_deg']:.3f}"
                    if s
                    else ""
                ),
                flush=True,
            )
            common.write_json(out, {"machine": common.machine_info(), "rows": rows})


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--driver", action="store_true", help="run every level and process count")
    p.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--np", type=int, nargs="+", default=[1])
    p.add_argument("--mpiexec", default=None)
    p.add_argument("--level", type=int, default=0, help="(worker) subdivisions")
    p.add_argument("--mesh", default=str(KITTEN), help="mesh file (default: the kitten scan)")
    p.add_argument("--max-iter", type=int, default=None, help="default: remesh's own")
    p.add_argument("--rtol", type=float, default=None, help="default: remesh's Krylov tolerance")
    p.add_argument(
        "--refactor-after", type=int, default=None, help="default: remesh's (REMESH_SOLVER)"
    )
    p.add_argument("--out-of-core", action="store_true", help="MUMPS factor on disk")
    p.add_argument("--smoother", action="store_true", help="also run the tangential smoother")
    p.add_argument(
        "--structure",
        default="auto",
        help="the remesh's structure (auto: its default; valence: one map, no blends, so "
        "that runs on different process counts do the same work)",
    )
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.driver:
        driver(args)
    else:
        if args.out is None:
            args.out = str(common.RESULTS / f"remesh_scaling_l{args.level}.json")
        worker(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
