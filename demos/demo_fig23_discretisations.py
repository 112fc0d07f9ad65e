# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 23: one square, three discretisations, one boundary map
#
# The paper's Figure 23 (Appendix): the Teichmüller map (Algorithm 2) of the
# unit square onto a planar domain, for the same boundary data, on three
# meshes made with gmsh:
#
# * **T**: unstructured triangles;
# * **Q1**: a structured grid of squares (gmsh transfinite, recombined);
# * **Q2**: the same grid with its vertices moved by a smooth bijection of the
#   square onto itself (graded cells, same combinatorics).
#
# All maps are computed against the *equi-angular* structure (equilateral
# triangles, squares).  On a planar mesh the QC distortion of a map against
# that structure depends only on the combinatorics and the vertex values,
# not on where the source vertices are (the reference cells are fixed, the
# normal is `e3`): the two quadrilateral meshes therefore give the same map,
# vertex by vertex, to round-off.  The triangle mesh has other combinatorics
# and its map is a different one, with a different `|mu|`.
#
# Boundary data: every boundary vertex goes to `g(p)`, with
# `g(z) = z + 0.1 z^2 + 0.15 conj(z)^2` and `p` its position on the regular
# grid (Q1 and Q2 share it vertex by vertex), or on the triangle mesh.
#
# Run it with `python demos/demo_fig23_discretisations.py` or
# `.venv/bin/mpiexec -n 2 .venv/bin/python demos/demo_fig23_discretisations.py`;
# pictures (PNG) and ParaView files (`.vtu`, cell data `mu_abs`, `mu_re`,
# `mu_im`, `K`, `stretch`) go to `demos/output/` (or `$QCFEM_DEMO_OUTPUT`).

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
size = 0.1 if fast else 0.04
max_iter = 150 if fast else 400


def g(points: np.ndarray) -> np.ndarray:
    """The boundary map (a smooth quasiconformal map of the square, not a Teichmüller map)."""
    z = points[:, 0] + 1j * points[:, 1]
    w = z + 0.1 * z**2 + 0.15 * np.conj(z) ** 2
    return np.column_stack([w.real, w.imag, np.zeros(len(w))])


def warp(points: np.ndarray) -> np.ndarray:
    """A smooth orientation-preserving bijection of the unit square onto itself."""
    x, y = points[:, 0], points[:, 1]
    u = x + 0.12 * np.sin(np.pi * x) * (1.0 - 0.5 * y)
    v = y + 0.1 * np.sin(np.pi * y) * (0.5 + x)
    return np.column_stack([u, v, np.zeros(len(u))])


# %% [markdown]
# ## The meshes (gmsh on rank 0)

# %%
meshes = None
if comm.rank == 0:
    tri = gmsh_shapes.surface("square", size)
    grid = gmsh_shapes.surface("square", size, quads=True, structured=True)
    meshes = {
        "T": (tri[0], tri[1], g(tri[0])),
        "Q1": (grid[0], grid[1], g(grid[0])),
        "Q2": (warp(grid[0]), grid[1], g(grid[0])),
    }
    for name, (p, c, _) in meshes.items():
        kind = "quads" if c.shape[1] == 4 else "triangles"
        print(f"{name}: {p.shape[0]} vertices, {c.shape[0]} {kind}")

# %% [markdown]
# ## Teichmüller maps against the equi-angular structure

# %%
results = {}
for name in ("T", "Q1", "Q2"):
    p, c, target = meshes[name] if comm.rank == 0 else (None, None, None)
    result = qcfem.teichmuller_map(
        p,
        c,
        target=target,
        structure=qcfem.EquiangularStructure(),
        max_iter=max_iter,
        # the paper's Algorithm 4, which is combinatorial: Q1 and Q2 give the same map.
        # qcfem's default smoothing measures the source's cells, which Q2 curves, so
        # there the two maps differ (by 3.7e-3 of the image's size)
        smoothing="edge",
        comm=comm,
    )
    results[name] = result
    _support.summary(name, result.report, comm)

# %% [markdown]
# The two quadrilateral meshes give the same map, vertex by vertex; the
# triangle mesh a different one (compare `|mu|`).

# %%
if comm.rank == 0:
    q1, q2, t = results["Q1"], results["Q2"], results["T"]
    same = np.abs(q1.points - q2.points).max() / np.abs(q1.points).max()
    print(f"Q1 vs Q2: largest vertex difference {same:.2e} of the image's size")
    print(
        f"|mu| mean: T {t.report['mu_abs_mean']:.4f}, Q1 {q1.report['mu_abs_mean']:.4f}, "
        f"Q2 {q2.report['mu_abs_mean']:.4f}"
    )
    assert same < 1e-8
    assert np.abs(q1.mu - q2.mu).max() < 1e-6
    assert all(r.report["folds"] == 0 for r in results.values())
    assert abs(t.report["mu_abs_mean"] - q1.report["mu_abs_mean"]) > 1e-3

# %% [markdown]
# ## Pictures and ParaView files (rank 0)
#
# `fig23_mu_abs.png`: the three images coloured by `|mu|`; `fig23_mu_re.png`:
# the two quad images coloured by `mu_re` (the paper's right column; the real
# part is relative to each cell's first edge, so it is comparable between the
# two quad meshes, which share their cells, and not on the triangles);
# `fig23_sources.png`: the three meshes; `fig23_hist.png`: `|mu|` histograms.

# %%
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    for name, result in results.items():
        p, c, _ = meshes[name]
        point_data, cell_data = map_fields(p, result.points, c, result.mu)
        write_surface(
            out / f"fig23_{name}.vtu", result.points, c, point_data=point_data, cell_data=cell_data
        )
    try:
        from qcfem.post import plot
    except ImportError:  # pragma: no cover
        plot = None
    if plot is not None and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
        order = ("T", "Q1", "Q2")
        plot.render_surfaces(
            out / "fig23_sources.png",
            [(meshes[n][0], meshes[n][1], np.zeros(len(meshes[n][1])), n) for n in order],
            view="xy",
        )
        plot.render_surfaces(
            out / "fig23_mu_abs.png",
            [(results[n].points, meshes[n][1], np.abs(results[n].mu), n) for n in order],
            view="xy",
        )
        # mu_re is relative to each cell's first edge in the reference structure: on
        # the two quad meshes these frames correspond, on the triangles they do not
        plot.render_surfaces(
            out / "fig23_mu_re.png",
            [(results[n].points, meshes[n][1], results[n].mu.real, n) for n in ("Q1", "Q2")],
            scalar_name="mu_re",
            view="xy",
            cmap="coolwarm",
        )
        plot.mu_histogram(out / "fig23_hist.png", [(results[n].mu, n) for n in order])
    print("pictures and ParaView files in", out)
