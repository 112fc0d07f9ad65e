"""``qcfem remesh`` against the tangential smoother users would otherwise run.

For every triangle mesh of ``../shared/meshes`` (or ``--meshes``), in one
process: :func:`qcfem.remeshing.driver.remesh` with its defaults, and the reference,
:func:`qcfem.remeshing.polish.tangential_smoothing`: each interior vertex moves half-way to the
centroid of its neighbours within its tangent plane (the plane of its
area-weighted vertex normal), then every vertex is projected back onto the
input triangles; sweeps ``1, 2, 4, ..., 256``, keeping the best sweep count
(largest min angle, then smallest share of angles below 30 degrees) among
those that are fold-free and whose input lies within 0.5% of the output.  On a
mesh with sharp creases (:mod:`qcfem.geometry.creases`) the same smoother with the
crease vertices fixed too (``smoother_creases_fixed``), as a user would run it on a
CAD part.  ``--cad`` adds the gmsh CAD parts of ``cad_meshes.py``.

Reported per mesh and method: min angle, share of angles below 30 degrees,
angle std, folds, the pairs of cells that cross (``self_intersections``, not
timed), deviation both ways over the input's size
(:func:`qcfem.geometry.metrics.extent`), seconds; for qcfem also the structure used,
iterations, stop reason and ``|mu|`` mean/max; and peak memory of the run.
Results in ``benchmarks/results/remesh.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import time
from pathlib import Path

import cad_meshes
import common
import numpy as np

import qcfem
from qcfem.geometry import metrics
from qcfem.geometry.creases import crease_vertex_ids
from qcfem.geometry.metrics import angle_statistics
from qcfem.lsqc.structure import BlendedStructure, ValenceStructure
from qcfem.mesh.surface import SurfaceMesh, create_surface_mesh
from qcfem.options import REMESH_SOLVER, RemeshOptions
from qcfem.remeshing.driver import RemeshResult, remesh
from qcfem.remeshing.polish import Slides, tangential_smoothing

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"


def figures(source: np.ndarray, image: np.ndarray, cells: np.ndarray) -> dict:
    size = metrics.extent(source)
    return {
        **angle_statistics(image, cells),
        "folds": int(metrics.folds(source, image, cells).size),
        "deviation_output_to_input": float(
            metrics.distance_to_surface(image, source, cells).max() / size
        ),
        "deviation_input_to_output": float(
            metrics.distance_to_surface(source, image, cells).max() / size
        ),
    }


#: The smoother's sweep counts (each continues the previous).
SWEEPS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


def smoothed(
    points: np.ndarray, cells: np.ndarray, movable: np.ndarray, slides: Slides | None = None
) -> tuple[np.ndarray, dict]:
    """The tangential smoother at its best admissible sweep count: its positions and
    figures (the input itself, 0 sweeps, when no count is admissible).  With ``slides``,
    their sliding vertices move too, along their curves (the sweep of
    :class:`qcfem.remeshing.polish.Slides`, as qcfem's finishing moves its sliding
    boundary vertices)."""
    t0 = time.perf_counter()
    best: tuple[tuple[float, float], np.ndarray, dict] | None = None
    image, done = points.copy(), 0
    for sweeps in SWEEPS:  # continue from the previous count
        image = tangential_smoothing(
            image, cells, movable, sweeps - done, reference=points, slides=slides
        )
        done = sweeps
        f = figures(points, image, cells)
        ok = f["folds"] == 0 and f["deviation_input_to_output"] <= 5e-3
        key = (f["min_angle_deg"], -f["share_below_30_deg"])
        if ok and (best is None or key > best[0]):
            best = (key, image.copy(), {"sweeps": sweeps, **f})
    if best is None:
        image, out = points.copy(), {"sweeps": 0, **figures(points, points, cells)}
    else:
        image, out = best[1], best[2]
    out["seconds"] = time.perf_counter() - t0
    return image, out


def best_smoothing(points: np.ndarray, cells: np.ndarray, movable: np.ndarray) -> dict:
    """The figures of the tangential smoother at its best admissible sweep count."""
    return smoothed(points, cells, movable)[1]


def crossings(image: np.ndarray, cells: np.ndarray) -> int:
    """The pairs of cells of ``image`` that cross (:func:`qcfem.self_intersections`)."""
    return int(qcfem.self_intersections(image, cells).shape[0])


def chosen_alone(
    surface: SurfaceMesh, options: RemeshOptions, result: RemeshResult
) -> float | None:
    """Seconds of a remesh with the blend of ``auto``'s ``result`` as its only structure
    (no probe of the other weights; the same map, to round-off), ``None`` for the
    native weight (no map); it must give ``result``'s positions."""
    weight = result.report.weight
    if options.structure != "auto" or weight == 0.0:
        return None
    t0 = time.perf_counter()
    alone = remesh(surface, options=options, structure=BlendedStructure(ValenceStructure(), weight))
    seconds = time.perf_counter() - t0
    scale = metrics.extent(result.points)
    gap = float(np.abs(alone.points - result.points).max()) / scale
    if gap > 1e-6:
        raise RuntimeError(f"the chosen weight alone gave other positions ({gap:.1e} of the size)")
    return seconds


def repeated(
    surface: SurfaceMesh,
    options: RemeshOptions,
    movable: np.ndarray,
    row: dict,
    repeat: int,
    points: np.ndarray,
) -> None:
    """Time ``repeat - 1`` more pairs of runs of the row's mesh, the smoother first in
    each (the first pair ran qcfem first), and put every time, the medians and the
    median of the pairs' ratios into ``row``: the host's load moves one run's time by
    up to 30% (the same remesh of ``gpp-kitten.nf20k`` took 5.5 to 8.5 s in one
    process), and a ratio of two single runs by as much.  Each qcfem run must give
    the first run's ``points`` (to 1e-9 of the size: solver round-off)."""
    q, s = row["qcfem"], row["smoother"]
    src = surface.source
    q_times, s_times = [q["seconds"]], [s["seconds"]]
    for _ in range(repeat - 1):
        s_times.append(smoothed(src.points, src.cells, movable)[1]["seconds"])
        t0 = time.perf_counter()
        again = remesh(surface, options=options)
        q_times.append(time.perf_counter() - t0)
        if np.abs(again.points - points).max() > 1e-9 * metrics.extent(points):
            raise RuntimeError(f"{row['mesh']}: a repeated remesh gave other positions")
    q["seconds_runs"], s["seconds_runs"] = q_times, s_times
    q["seconds_median"] = float(np.median(q_times))
    s["seconds_median"] = float(np.median(s_times))
    row["time_ratio"] = float(np.median(np.divide(q_times, s_times)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--meshes", nargs="+", type=Path, default=None)
    p.add_argument("--out", type=Path, default=common.RESULTS / "remesh.json")
    p.add_argument("--max-iter", type=int, default=None, help="remesh's max_iter (its default)")
    p.add_argument(
        "--rtol", type=float, default=None, help="remesh's Krylov tolerance (its default)"
    )
    p.add_argument(
        "--patience", type=int, default=None, help="remesh's QC Iteration patience (its default)"
    )
    p.add_argument(
        "--backtracks",
        type=int,
        default=None,
        help="remesh's QC Iteration max_backtracks (its default)",
    )
    p.add_argument(
        "--projection", default=None, help="remesh's projection, flat or smooth (its default)"
    )
    p.add_argument(
        "--smoother-from",
        type=Path,
        default=None,
        help="take the smoother's rows from this earlier results file (it does not "
        "depend on qcfem's map) instead of running it again",
    )
    p.add_argument(
        "--chosen-alone",
        action="store_true",
        help="also time a remesh given the blend weight auto took (no probes of the "
        "others): what auto would take if it knew the weight in advance",
    )
    p.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="time qcfem and the smoother this many times each, alternating, and "
        "report the medians and the median of the pairs' ratios (time_ratio)",
    )
    p.add_argument(
        "--cad",
        action="store_true",
        help="also the CAD parts of cad_meshes.py (gmsh; sharp creases), written to "
        "benchmarks/results/cad",
    )
    args = p.parse_args()
    files = args.meshes or sorted(
        f for f in SHARED.glob("*") if f.suffix in (".off", ".obj") and "quads" not in f.name
    )
    if args.cad:
        files = [*(files if args.meshes else []), *cad_meshes.write_all(common.RESULTS / "cad")]
    common.warm_up()
    earlier = {}
    if args.smoother_from is not None:
        earlier = {
            r["mesh"]: r["smoother"] for r in json.loads(args.smoother_from.read_text())["rows"]
        }
    rows = []
    for path in files:
        data = qcfem.read_surface(path)
        if data.cells.shape[1] != 3:
            continue
        surface = create_surface_mesh(data.points, data.cells)
        src = surface.source
        movable = src.used & ~src.boundary_vertices
        row = {"mesh": path.name, "cells": int(src.cells.shape[0])}
        row["input"] = figures(src.points, src.points, src.cells)
        t0 = time.perf_counter()
        options = RemeshOptions()
        if args.projection is not None:
            options = dataclasses.replace(options, projection=args.projection)
        changes = {
            "max_iter": args.max_iter,
            "patience": args.patience,
            "max_backtracks": args.backtracks,
        }
        changes = {k: v for k, v in changes.items() if v is not None}
        if changes:
            iteration = options.iteration.replace(**changes)
            options = dataclasses.replace(options, iteration=iteration)
        if args.rtol is not None:
            reuse = dataclasses.replace(REMESH_SOLVER.reuse, rtol=args.rtol)
            solver = dataclasses.replace(REMESH_SOLVER, reuse=reuse)
            options = dataclasses.replace(options, solver=solver)
        result = remesh(surface, options=options)
        seconds = time.perf_counter() - t0  # remesh alone, not the figures below
        q = result.report
        row["qcfem"] = {
            **figures(src.points, result.points, src.cells),
            "seconds": seconds,
            **{k: q[k] for k in ("structure", "iterations", "stop_reason", "mu_abs_mean")},
            **{k: q.get(k) for k in ("seconds_map", "seconds_finish")},
            **{k: q.get(k) for k in ("map_min_angle_deg", "map_share_below_30_deg")},
            **{k: q.get(k) for k in ("finish_sweeps", "finish_vertices_polished")},
            "mu_abs_max": q["mu_abs_max"],
        }
        if args.chosen_alone:
            row["qcfem"]["seconds_chosen_alone"] = chosen_alone(surface, options, result)
        if path.name in earlier:
            row["smoother"] = dict(earlier[path.name], from_file=str(args.smoother_from))
        else:
            image, row["smoother"] = smoothed(src.points, src.cells, movable)
            row["smoother"]["self_intersections"] = crossings(image, src.cells)
        if args.repeat > 1 and path.name not in earlier:
            repeated(surface, options, movable, row, args.repeat, result.points)
        else:
            row["time_ratio"] = row["qcfem"]["seconds"] / row["smoother"]["seconds"]
        # not timed: where the surface crosses itself (docs/remeshing.md, pass 8)
        row["input"]["self_intersections"] = crossings(src.points, src.cells)
        row["qcfem"]["self_intersections"] = crossings(result.points, src.cells)
        row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        q, s, i = row["qcfem"], row["smoother"], row["input"]
        row["qcfem_at_least_as_good"] = bool(
            q["min_angle_deg"] >= s["min_angle_deg"] - 1e-9
            and q["share_below_30_deg"] <= s["share_below_30_deg"] + 1e-12
        )
        creases = crease_vertex_ids(src.points, src.cells, metrics.extent(src.points))
        if creases.size:  # the smoother a user would run on a CAD part: creases fixed
            held = movable.copy()
            held[creases] = False
            image, fixed = smoothed(src.points, src.cells, held)
            fixed["self_intersections"] = crossings(image, src.cells)
            row["smoother_creases_fixed"] = fixed
            row["qcfem_at_least_as_good_as_creases_fixed"] = bool(
                q["min_angle_deg"] >= fixed["min_angle_deg"] - 1e-9
                and q["share_below_30_deg"] <= fixed["share_below_30_deg"] + 1e-12
            )
        rows.append(row)
        print(
            f"{path.name:28s} {row['cells']:6d}  min angle {i['min_angle_deg']:6.2f} -> qcfem "
            f"{q['min_angle_deg']:6.2f} (map {q['map_min_angle_deg']:6.2f}) / smoother "
            f"{s['min_angle_deg']:6.2f}   <30: "
            f"{i['share_below_30_deg']:.3f} -> {q['share_below_30_deg']:.3f} / "
            f"{s['share_below_30_deg']:.3f}   dev in {q['deviation_input_to_output']:.1e} / "
            f"{s['deviation_input_to_output']:.1e}  folds {q['folds']}  crossings "
            f"{i['self_intersections']} -> {q['self_intersections']} / "
            f"{s.get('self_intersections', '-')}  "
            f"{q['seconds']:.1f} s / {s['seconds']:.1f} s ({s['sweeps']} sweeps)"
            + (
                f", medians of {args.repeat} {q['seconds_median']:.1f} s / "
                f"{s['seconds_median']:.1f} s"
                if args.repeat > 1 and "seconds_median" in q
                else ""
            )
            + f", time ratio {row['time_ratio']:.2f}"
            + (
                f", its weight alone {q['seconds_chosen_alone']:.1f} s"
                if q.get("seconds_chosen_alone") is not None
                else ""
            ),
            flush=True,
        )
        if creases.size:
            f = row["smoother_creases_fixed"]
            print(
                f"{'':28s} {creases.size:6d} crease vertices; the smoother with them fixed: "
                f"{f['min_angle_deg']:6.2f}, <30: {f['share_below_30_deg']:.3f}, "
                f"{f['seconds']:.1f} s ({f['sweeps']} sweeps)",
                flush=True,
            )
        common.write_json(args.out, {"machine": common.machine_info(), "rows": rows})
    wins = sum(r["qcfem_at_least_as_good"] for r in rows)
    slow = [f"{r['mesh']} {r['time_ratio']:.2f}" for r in rows if r["time_ratio"] > 1.5]
    print(f"time ratio above 1.5 on {len(slow)} of {len(rows)}: {', '.join(slow) or '-'}")
    print(f"qcfem at least as good as the smoother (min angle and share < 30): {wins}/{len(rows)}")
    held = [
        r["qcfem_at_least_as_good_as_creases_fixed"] for r in rows if "smoother_creases_fixed" in r
    ]
    if held:
        print(f"... as the smoother with the crease vertices fixed: {sum(held)}/{len(held)}")


if __name__ == "__main__":
    main()
