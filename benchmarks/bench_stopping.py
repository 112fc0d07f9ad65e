"""Iterations and seconds to stop against mesh size: does the stop rule stop when done?

Two problems, each on four refinement levels:

* ``half-annulus``: the unit square onto the half annulus
  ``exp(L y + i pi (1/2 - x))`` (:func:`qcfem.examples.annular_sector_map`
  with ``T = pi``), planar, with an exact Teichmüller map (``|mu| = 0.4818``);
  its least-squares conformal start folds.
* ``sector``: the C-shaped sector of the fold demo (``T = 1.5 pi``, ``|mu| =
  0.6219``), on request: on the finer grids the iteration does not unfold it.
* ``cylinder``: the README's lifted cylinder (:func:`qcfem.examples.cylinder`),
  curved, at four resolutions.

For every level the QC Iteration runs twice in one process: with the default
stop rule, and with ``tol = 0`` for ``--reference`` iterations (the
"1000-iteration run").  Reported: the stop iteration and reason, seconds,
``|mu|`` mean and max at the stop and their relative difference to the
reference run's, and ``needed``: the first iteration after which the
reference run's ``|mu|`` mean and max stay within 0.5% of its final values
(what an oracle stop rule would have needed).  ``--levels`` selects a prefix
of the levels (e.g. ``--levels 2`` for a quick run); ``--anderson M`` runs the stopped run with
Anderson acceleration of depth M (the reference stays the paper's iteration).

Run ``python benchmarks/bench_stopping.py`` (results in
``benchmarks/results/stopping.json``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import common
import numpy as np
from mpi4py import MPI

import qcfem
from qcfem import examples
from qcfem.examples import shapes

LEVELS = {
    "half-annulus": [16, 32, 64, 128],
    "sector": [16, 32, 64, 128],
    "cylinder": [(24, 8), (48, 16), (96, 32), (192, 64)],
}


def case(name: str, level) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, cells and target positions of one problem at one level."""
    if name == "sector":
        return examples.sector(level)
    if name == "half-annulus":
        points, cells = shapes.rectangle(level, level)
        return points, cells, examples.annular_sector_map(points, T=np.pi)[0]
    return examples.cylinder(*level)


def needed(history: list[dict], band: float = 5e-3) -> int:
    """First iteration after which ``|mu|`` mean and max stay within ``band`` of the last."""
    mean = np.array([h["mu_abs_mean"] for h in history])
    top = np.array([h["mu_abs_max"] for h in history])
    outside = (np.abs(mean / mean[-1] - 1) > band) | (np.abs(top / top[-1] - 1) > band)
    bad = np.flatnonzero(outside)
    return int(bad[-1] + 1) if bad.size else 0


def run(points, cells, target, **kwargs) -> tuple[dict, float]:
    """The Teichmüller map's report and wall seconds."""
    t0 = time.perf_counter()
    result = qcfem.teichmuller_map(points, cells, target=target, **kwargs)
    return result.report, time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--problems", nargs="+", default=["half-annulus", "cylinder"], choices=list(LEVELS)
    )
    p.add_argument("--levels", type=int, default=4, help="number of levels per problem")
    p.add_argument("--reference", type=int, default=1000, help="iterations of the tol = 0 run")
    p.add_argument(
        "--anderson", type=int, default=0, help="Anderson depth of the stopped run (0: paper)"
    )
    p.add_argument("--out", type=Path, default=common.RESULTS / "stopping.json")
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    common.warm_up()
    rows = []
    for name in args.problems:
        for level in LEVELS[name][: args.levels]:
            points, cells, target = case(name, level)
            stopped, seconds = run(
                points, cells, target, max_iter=args.reference, anderson=args.anderson
            )
            ref, ref_seconds = run(points, cells, target, max_iter=args.reference, tol=0.0)
            row = {
                "problem": name,
                "level": level,
                "cells": int(cells.shape[0]),
                "iterations": stopped["iterations"],
                "solves": stopped["solves"],
                "stop_reason": stopped["stop_reason"],
                "best_iteration": stopped["best_iteration"],
                "seconds": seconds,
                "mu_abs_mean": stopped["mu_abs_mean"],
                "mu_abs_max": stopped["mu_abs_max"],
                "folds": stopped["folds"],
                "reference_iterations": ref["iterations"],
                "reference_seconds": ref_seconds,
                "reference_mu_abs_mean": ref["mu_abs_mean"],
                "reference_mu_abs_max": ref["mu_abs_max"],
                "mean_vs_reference": stopped["mu_abs_mean"] / ref["mu_abs_mean"] - 1,
                "max_vs_reference": stopped["mu_abs_max"] / ref["mu_abs_max"] - 1,
                "needed": needed(ref["history"]),
                "stopping": stopped["stopping"],
            }
            if name in ("sector", "half-annulus"):
                T = np.pi if name == "half-annulus" else 1.5 * np.pi
                row["exact_mu_abs"] = examples.annular_sector_map(points[:1], T=T)[1]
            rows.append(row)
            common.table(
                [row],
                [
                    ("problem", "problem", "s"),
                    ("cells", "cells", "d"),
                    ("iterations", "its", "d"),
                    ("stop_reason", "reason", "s"),
                    ("seconds", "s", ".1f"),
                    ("needed", "needed", "d"),
                    ("reference_seconds", "ref s", ".1f"),
                    ("mean_vs_reference", "d mean", ".1e"),
                    ("max_vs_reference", "d max", ".1e"),
                    ("folds", "folds", "d"),
                ],
            )
    common.write_json(args.out, {"machine": common.machine_info(comm), "rows": rows}, comm)


if __name__ == "__main__":
    main()
