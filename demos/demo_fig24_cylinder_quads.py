# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 24: a cylinder meshed two ways, Algorithm 5 structures
#
# The paper's Figure 24 (Appendix): the Teichmüller map (Algorithm 2) of the
# round cylinder of Figure 5 (radius 1, height 2, the top circle raised
# non-uniformly by up to 80% of the height, the bottom circle fixed) on two
# quadrilateral meshes, each with the reference structure that paper
# Algorithm 5 builds from its own vertex valences:
#
# * **A**: a structured grid, every vertex in four cells (Algorithm 5 gives
#   squares everywhere);
# * **B**: an unstructured gmsh mesh recombined into quadrilaterals, with
#   vertices in three to six cells (Algorithm 5 gives each cell its own
#   angles, summing to `2 pi`; the reference quadrilateral with those angles
#   is the tangential one, see `docs/conventions.md`).
#
# The two structures are different conformal structures on the same
# cylinder, so the maps differ: the Teichmüller map depends on the structure
# (where `|mu|` is largest, its mean, and where its phase jumps), as the
# paper notes.  The boundary data are the same function of position on both.
#
# Run it with `python demos/demo_fig24_cylinder_quads.py` or
# `.venv/bin/mpiexec -n 2 .venv/bin/python demos/demo_fig24_cylinder_quads.py`;
# pictures (PNG) and ParaView files (`.vtu`) go to `demos/output/` (or
# `$QCFEM_DEMO_OUTPUT`).

# %%
import os
from pathlib import Path

import _support
import numpy as np
from mpi4py import MPI

import qcfem
from qcfem.examples import gmsh_shapes
from qcfem.mesh.io import write_surface
from qcfem.post.output import map_fields

comm = MPI.COMM_WORLD
fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(__file__).parent / "output"))
max_iter = 100 if fast else 400


def structured_cylinder(n_around: int, n_along: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadrilaterals of the cylinder of radius 1 and height 2 on a grid, outward."""
    t = 2 * np.pi * np.arange(n_around) / n_around
    h = np.linspace(0.0, 2.0, n_along + 1)
    T, H = np.meshgrid(t, h)
    points = np.column_stack([np.cos(T.ravel()), np.sin(T.ravel()), H.ravel()])
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along))
    i, j = i.ravel(), j.ravel()
    v = lambda a, b: b * n_around + a % n_around  # noqa: E731
    cells = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], axis=1)
    return points, cells


def lifted(points: np.ndarray) -> np.ndarray:
    """Figure 5's boundary data: the top circle raised by up to 80% of the height."""
    target = points.copy()
    top = np.isclose(points[:, 2], 2.0)
    theta = np.arctan2(points[top, 1], points[top, 0])
    target[top, 2] = 2.0 * (1.0 + 0.8 * 0.5 * (1.0 + np.cos(theta)))
    return target


# %% [markdown]
# ## The meshes (rank 0)

# %%
meshes = None
if comm.rank == 0:
    a = structured_cylinder(24, 8) if fast else structured_cylinder(48, 16)
    b = gmsh_shapes.surface("cylinder", 0.5 if fast else 0.25, quads=True)
    meshes = {"A": a, "B": b}
    for name, (p, c) in meshes.items():
        valences = sorted(set(np.bincount(c.ravel()).tolist()))
        print(f"{name}: {p.shape[0]} vertices, {c.shape[0]} quads, valences {valences}")

# %% [markdown]
# ## Teichmüller maps against the Algorithm 5 structures

# %%
results = {}
for name in ("A", "B"):
    p, c = meshes[name] if comm.rank == 0 else (None, None)
    target = lifted(p) if comm.rank == 0 else None
    result = qcfem.teichmuller_map(
        p, c, target=target, structure=qcfem.ValenceStructure(), max_iter=max_iter, comm=comm
    )
    results[name] = result
    _support.summary(name, result.report, comm)

# %% [markdown]
# Both maps fold nowhere and are near-Teichmüller (`|mu|` nearly constant);
# the structures differ, and so do the optimal distortions.

# %%
if comm.rank == 0:
    ra, rb = results["A"].report, results["B"].report
    assert ra["folds"] == 0 and rb["folds"] == 0
    assert ra["mu_abs_std"] < 0.25 * ra["mu_abs_mean"]
    assert abs(ra["mu_abs_mean"] - rb["mu_abs_mean"]) > 1e-3

# %% [markdown]
# ## Pictures and ParaView files (rank 0)

# %%
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    for name, result in results.items():
        p, c = meshes[name]
        point_data, cell_data = map_fields(p, result.points, c, result.mu)
        write_surface(
            out / f"fig24_{name}.vtu",
            result.points,
            c,
            point_data=point_data,
            cell_data=cell_data,
        )
    try:
        from qcfem.post import plot
    except ImportError:  # pragma: no cover
        plot = None
    if plot is not None and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
        plot.render_surfaces(
            out / "fig24_mu_abs.png",
            [
                (meshes[n][0], meshes[n][1], np.zeros(len(meshes[n][1])), f"source {n}")
                for n in ("A", "B")
            ]
            + [(results[n].points, meshes[n][1], np.abs(results[n].mu), n) for n in ("A", "B")],
        )
        plot.mu_histogram(out / "fig24_hist.png", [(results[n].mu, n) for n in ("A", "B")])
    print("pictures and ParaView files in", out)
