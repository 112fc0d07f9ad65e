"""``qcfem remesh --slide-boundary`` on surfaces with boundaries: the figures and seconds.

Each mesh is remeshed with :func:`qcfem.remeshing.driver.remesh`, the defaults
and ``slide_boundary=True``, and beside it with the boundary fixed (the
default), in one run:

* ``graded_square``: ``bench_downstream.graded_square``, a 50 x 50 grid under
  ``(x, y) -> (x^3, y^3)`` (5000 cells, smallest angle 0.01 degrees);
* ``graded_rectangle``: a 12 x 12 grid under ``(x, y) -> (x^2, y^1.6)``;
* ``graded_disc``: pyvista's disc (12 rings, 48 sectors), radii ``r -> r^1.5``;
* the shipped meshes with boundaries: ``torus-with-boundary.off``,
  ``gpp-face.obj``, ``gpp-eight.open.off``, ``kitten-18-holes.off``.

Results in ``results/slide_boundary.json`` and a table on stdout.  Serial only::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_slide_boundary.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import common
import meshio
import numpy as np
import pyvista as pv
from bench_downstream import graded_square

from qcfem.examples import data_mesh, shapes
from qcfem.remeshing.driver import remesh

SHIPPED = ("torus-with-boundary.off", "gpp-face.obj", "gpp-eight.open.off", "kitten-18-holes.off")


def cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The meshes, by name: ``(points, cells)``."""
    out = {}
    g = graded_square()
    out["graded_square"] = (g.points, g.cells)
    points, cells = shapes.rectangle(12, 12)
    points[:, 0] **= 2.0
    points[:, 1] **= 1.6
    out["graded_rectangle"] = (points, cells)
    disc = pv.Disc(inner=0.0, outer=1.0, r_res=12, c_res=48).triangulate().clean()
    points = np.asarray(disc.points, dtype=np.float64).copy()
    r = np.linalg.norm(points[:, :2], axis=1)
    points[:, :2] *= np.where(r > 0, np.sqrt(r), 0.0)[:, None]
    out["graded_disc"] = (points, np.asarray(disc.faces).reshape(-1, 4)[:, 1:])
    for name in SHIPPED:
        mesh = meshio.read(data_mesh(name))
        out[name] = (np.asarray(mesh.points, dtype=np.float64), mesh.cells_dict["triangle"])
    return out


def figures(points: np.ndarray, cells: np.ndarray, slide: bool) -> dict:
    """The report's figures of one remesh, and its seconds."""
    t0 = time.perf_counter()
    report = remesh(points, cells, slide_boundary=slide).report
    keys = ("weight", "vertices_put_back", "folds", "deviation_input_to_output")
    keys += ("input_min_angle_deg", "output_min_angle_deg", "output_share_below_30_deg")
    return {"seconds": time.perf_counter() - t0, **{k: report.get(k) for k in keys}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "slide_boundary.json"))
    args = p.parse_args()
    common.warm_up("normal")
    rows = []
    for name, (points, cells) in cases().items():
        row = {"mesh": name, "cells": int(cells.shape[0])}
        row["fixed"], row["sliding"] = (figures(points, cells, s) for s in (False, True))
        rows.append(row)
        f, s = row["fixed"], row["sliding"]
        angle, share = "output_min_angle_deg", "output_share_below_30_deg"
        common.rprint(
            f"{name}: min angle {f['input_min_angle_deg']:.2f} -> fixed {f[angle]:.2f}"
            f" / sliding {s[angle]:.2f} deg, below 30 deg "
            f"{100 * f[share]:.2f}% / {100 * s[share]:.2f}%,"
            f" {f['seconds']:.1f} / {s['seconds']:.1f} s"
        )
    common.write_json(args.out, {"rows": rows, "machine": common.machine_info()})


if __name__ == "__main__":
    main()
