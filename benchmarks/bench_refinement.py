"""The QC Iteration under refinement: iterations, seconds, |mu| and folds per level (issue 24).

One problem at one level per process (so the timings do not share caches)::

    OMP_NUM_THREADS=1 python benchmarks/bench_refinement.py sector 64 \
        [--opts '{"smoothing": "edge"}'] [--out FILE.jsonl] [--tag TAG]

``--opts`` is a JSON object of :class:`qcfem.options.IterationOptions` overrides
(``{"smoothing": "edge"}`` is the paper's Algorithm 4 with the line search, the
default before issue 24; the default here is ``max_iter = 1000``).  One JSON line
per run is printed (and appended to ``--out``).

Problems (``level`` is the grid parameter):

* ``sector``: :func:`qcfem.examples.sector` (``2 n^2`` cells), exact |mu| 0.6219,
  the least-squares conformal start folds;
* ``half-annulus``: the unit square grid onto the half annulus (``T = pi``),
  exact |mu| 0.4818;
* ``cylinder-stretch``: the cylinder of radius 1, height 2, top circle lifted to
  3, normal constraint, exact |mu| 0.2 (``level`` = cells around; ``2 n (n/pi)``
  cells);
* ``bent``: :func:`bent_map` on the unit square grid, exact |mu| 0.5, a phase
  that turns by 3 rad (not parallel: tests the bias of strong smoothing);
* ``sector-gmsh``, ``half-annulus-gmsh``, ``bent-gmsh``: the same on a gmsh
  (Delaunay) mesh of the square of size ``1/level``; ``sector-perturbed``: the grid
  with its interior vertices moved by 30% of the spacing;
* ``torus``: the shipped torus-with-boundary.off refined ``level`` times by
  midpoint subdivision, the demo's boundary data (no exact map);
* ``intersection``: the shipped intersection.off (genus 0, six boundary loops)
  refined ``level`` times, ``demo_intersection``'s boundary data (no exact map).

Reported: cells, iterations, stop reason, best iterate, seconds, |mu| mean/max of
the result, the exact |mu| and the max of |mu| of the vertex interpolant of the
exact map, folds, the Teichmüller-form gap (max - mean)/mean.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import qcfem
from qcfem import examples
from qcfem.examples import refinement, shapes
from qcfem.options import IterationOptions

BENT_A, BENT_K = 1.5, 0.5


def bent_map(x: np.ndarray) -> np.ndarray:
    """``z -> u^2``, ``u = w + k conj(w)``, ``w = exp(a z)``: a Teichmüller map whose
    phase is not parallel.

    ``u^2`` is conformal (``u`` stays in the right half plane), so ``mu = k conj(w')/w'
    = k exp(-2 i a y)``: |mu| = k, the phase turns by ``2 a`` (3 rad) across the
    square, ``q = (w')^2`` holomorphic without zeros.  Not harmonic (the LSCM start
    is not exact).
    """
    w = np.exp(BENT_A * (x[:, 0] + 1j * x[:, 1]))
    f = (w + BENT_K * np.conj(w)) ** 2
    return np.column_stack([f.real, f.imag, np.zeros(len(f))])


def case(name: str, level: int):
    """points, cells, target, exact map (or None), exact |mu| (or None), options."""
    if name == "sector":
        p, c = shapes.rectangle(level, level)
        f = lambda x: examples.annular_sector_map(x)[0]  # noqa: E731
        return p, c, f(p), f, examples.annular_sector_map(p[:1])[1], {}
    if name in ("sector-gmsh", "half-annulus-gmsh", "bent-gmsh"):
        from qcfem.examples import gmsh_shapes

        p, c = gmsh_shapes.surface("square", 1.0 / level)
        base = name.rsplit("-", 1)[0]
        if base == "bent":
            return p, c, bent_map(p), bent_map, BENT_K, {}
        T = 1.5 * np.pi if base == "sector" else np.pi
        f = lambda x: examples.annular_sector_map(x, T=T)[0]  # noqa: E731
        return p, c, f(p), f, examples.annular_sector_map(p[:1], T=T)[1], {}
    if name == "sector-perturbed":
        p, c = shapes.rectangle(level, level, perturb=0.3, seed=1)
        f = lambda x: examples.annular_sector_map(x)[0]  # noqa: E731
        return p, c, f(p), f, examples.annular_sector_map(p[:1])[1], {}
    if name == "half-annulus":
        p, c = shapes.rectangle(level, level)
        f = lambda x: examples.annular_sector_map(x, T=np.pi)[0]  # noqa: E731
        return p, c, f(p), f, examples.annular_sector_map(p[:1], T=np.pi)[1], {}
    if name == "bent":
        p, c = shapes.rectangle(level, level)
        f = bent_map
        return p, c, f(p), f, BENT_K, {}
    if name == "cylinder-stretch":
        n_along = max(2, round(level / np.pi))
        p, c = shapes.cylinder(level, n_along, radius=1.0, length=2.0)
        f = refinement._stretch
        a = refinement.STRETCH
        return p, c, f(p), f, (a - 1) / (a + 1), {"constraint": "normal"}
    if name == "torus":
        data = qcfem.read_surface(examples.data_mesh("torus-with-boundary.off"))
        p, c = data.points, data.cells
        for _ in range(level):
            p, c = shapes.midpoint_subdivision(p, c)
        s = qcfem.create_surface_mesh(p, c)
        b = s.boundary_vertices
        m = p[b].mean(axis=0)
        t = p.copy()
        t[b] = m + (p[b] - m) * [1.6, 1.0, 0.6] + [0.0, 1.0, 0.0]
        return p, c, t, None, None, {}
    if name == "intersection":  # genus 0, six boundary loops; demo_intersection's data
        data = qcfem.read_surface(examples.data_mesh("intersection.off"))
        p, c = data.points, data.cells
        for _ in range(level):
            p, c = shapes.midpoint_subdivision(p, c)
        b = qcfem.create_surface_mesh(p, c).boundary_vertices
        t, end = p.copy(), np.abs(p).max()
        on = [b & np.isclose(np.abs(p[:, axis]), end) for axis in range(3)]
        t[on[0], 0] += 0.75 * np.sign(p[on[0], 0])
        t[on[1]] = p[on[1]] * [1.4, 1.0, 1.4]
        t[on[2]] = p[on[2]] * [1.3, 0.7, 1.0]
        return p, c, t, None, None, {}
    raise SystemExit(f"unknown problem {name}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem")
    ap.add_argument("level", type=int)
    ap.add_argument("--opts", default="{}", help="JSON object of IterationOptions overrides")
    ap.add_argument("--out", default=None, help="append the row (JSON line) to this file")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    points, cells, target, exact, mu_exact, kw = case(args.problem, args.level)
    opts = {"max_iter": 1000, **json.loads(args.opts)}
    iteration = IterationOptions(**opts)
    t0 = time.perf_counter()
    result = qcfem.teichmuller_map(points, cells, target=target, iteration=iteration, **kw)
    seconds = time.perf_counter() - t0
    r = result.report
    row = {
        "tag": args.tag,
        "problem": args.problem,
        "level": args.level,
        "cells": int(cells.shape[0]),
        "options": opts,
        "iterations": r["iterations"],
        "reason": r["stop_reason"],
        "best": r["best_iteration"],
        "solves": r["solves"],
        "seconds": seconds,
        "mu_abs_mean": r["mu_abs_mean"],
        "mu_abs_max": r["mu_abs_max"],
        "folds": r["folds"],
        "phase_seconds": {
            key: sum(h.seconds.get(key, 0.0) for h in result.history)
            for key in ("assemble", "solve", "beltrami", "smooth", "line_search")
        },
        "stages": [h.stage for h in result.history],
        "teichmuller_gap": r["teichmuller_gap"],
    }
    if exact is not None:
        mu_i = np.abs(qcfem.beltrami_coefficient(points, cells, image=exact(points)))
        row["mu_exact"] = float(mu_exact)
        row["interp_max"] = float(mu_i.max())
        row["interp_mean"] = float(mu_i.mean())
        row["mean_err"] = (r["mu_abs_mean"] - mu_exact) / mu_exact
        row["max_over_interp"] = (r["mu_abs_max"] - row["interp_max"]) / row["interp_max"]
    line = json.dumps(row)
    print(
        f"{args.tag:10s} {args.problem:16s} {row['cells']:7d} it {row['iterations']:4d} "
        f"{str(row['reason']):11s} best {row['best']} {seconds:7.2f}s "
        f"mean {row['mu_abs_mean']:.4f} max {row['mu_abs_max']:.4f} "
        f"exact {row.get('mu_exact', float('nan')):.4f} "
        f"imax {row.get('interp_max', float('nan')):.4f} "
        f"folds {row['folds']} gap {row['teichmuller_gap']:.4f}",
        file=sys.stderr,
        flush=True,
    )
    print(line, flush=True)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(line + "\n")


if __name__ == "__main__":
    sys.exit(main())
