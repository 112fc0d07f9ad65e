# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A torus with boundary: LSCM versus the QC Iteration
#
# The paper's Figures 10, 13 and 16: a genus-1 surface with one boundary loop
# whose boundary is stretched and pulled out.  qcfem needs no cutting or
# flattening: the quaternionic formulation works on the surface directly.
#
# The mesh is `torus-with-boundary.off` (MyFEMuS, LGPL-2.1), one of the real
# meshes shipped in the repository's `data/meshes` (see its SOURCES.md).

# %%
import os
from pathlib import Path

import _support
import numpy as np
from mpi4py import MPI

import qcfem
from qcfem import examples

comm = MPI.COMM_WORLD
fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(__file__).parent / "output"))

# %% [markdown]
# ## The surface
#
# Read on rank 0 only; `create_surface_mesh` validates and distributes it.

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("torus-with-boundary.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="torus-with-boundary")
if comm.rank == 0:
    print("genus", surface.summary["genus"], "boundary loops", surface.summary["boundary_loops"])

# %% [markdown]
# ## Boundary data
#
# The boundary loop lies in a plane; stretch it by 1.6 along x, squeeze it
# to 0.6 along z, and pull it out by 1 along y.  A similarity of the loop
# would be too easy: the conformal map (the same similarity of the whole
# surface) would solve it exactly.

# %%
target = None
if comm.rank == 0:
    b = surface.boundary_vertices
    c = points[b].mean(axis=0)
    target = points.copy()
    target[b] = c + (points[b] - c) * [1.6, 1.0, 0.6] + [0.0, 1.0, 0.0]

# %%
lscm = qcfem.lsqc_map(surface, target=target)
teich = qcfem.teichmuller_map(surface, target=target, max_iter=40 if fast else 300)
for name, result in [("LSCM", lscm), ("Teichmüller", teich)]:
    _support.summary(name, result.report, comm)

# %% [markdown]
# The iteration trades a larger mean distortion for a much more uniform one.

# %%
assert teich.report["folds"] == 0
assert teich.report["mu_abs_std"] < lscm.report["mu_abs_std"]

# %%
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
comm.barrier()
lscm.save(out / "torus_with_boundary_lscm.vtu")  # collective: rank 0 writes
teich.save(out / "torus_with_boundary_teichmuller.vtu")

# %%
if comm.rank == 0 and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
    from qcfem.post import plot

    out.mkdir(parents=True, exist_ok=True)
    plot.render_surfaces(
        out / "torus_with_boundary_mu.png",
        [
            (points, cells, np.zeros(cells.shape[0]), "source"),
            (lscm.points, cells, np.abs(lscm.mu), "LSCM"),
            (teich.points, cells, np.abs(teich.mu), "Teichmüller"),
        ],
    )
    plot.mu_histogram(
        out / "torus_with_boundary_hist.png", [(lscm.mu, "LSCM"), (teich.mu, "Teichmüller")]
    )
    print("pictures in", out)
