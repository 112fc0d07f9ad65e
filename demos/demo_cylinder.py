# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Least-squares conformal versus Teichmüller maps of a cylinder
#
# The paper's Figures 5 and 9: an open round cylinder whose top circle is
# raised non-uniformly, by up to 80% of the height, while the bottom circle
# stays.  The least-squares conformal map (Algorithm 1 with `mu = 0`) has to
# absorb the stretch somewhere and distorts unevenly; the QC Iteration
# (Algorithm 2) spreads the distortion so that `|mu|` is nearly constant.
#
# Run it with `python demos/demo_cylinder.py` or, distributed,
# `.venv/bin/mpiexec -n 2 .venv/bin/python demos/demo_cylinder.py`; the
# pictures go to `demos/output/` (or `$QCFEM_DEMO_OUTPUT`).

# %%
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

import qcfem
from qcfem import shapes

comm = MPI.COMM_WORLD
fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(__file__).parent / "output"))

# %% [markdown]
# ## The surface and the boundary data
#
# `shapes.cylinder` gives a structured, consistently oriented triangulation.
# The target positions matter only where coordinates are prescribed: by
# default every coordinate of every boundary vertex.

# %%
n_around, n_along = (32, 10) if fast else (64, 24)
points, cells = shapes.cylinder(n_around, n_along, radius=1.0, length=2.0)
target = points.copy()
top = np.isclose(points[:, 2], 2.0)
theta = np.arctan2(points[top, 1], points[top, 0])
target[top, 2] = 2.0 * (1.0 + 0.8 * 0.5 * (1.0 + np.cos(theta)))
surface = qcfem.create_surface_mesh(points, cells, comm, name="cylinder")

# %% [markdown]
# ## Least-squares conformal map and Teichmüller map

# %%
lscm = qcfem.lsqc_map(surface, target=target)
teich = qcfem.teichmuller_map(surface, target=target, max_iter=60 if fast else 300)

for name, result in [("LSCM", lscm), ("Teichmüller", teich)]:
    r = result.report
    if comm.rank == 0:
        print(
            f"{name:12s} QC {r['qc_distortion']:.3e}  |mu| mean {r['mu_abs_mean']:.4f} "
            f"max {r['mu_abs_max']:.4f} std {r['mu_abs_std']:.4f}  folds {r['folds']}"
        )

# %% [markdown]
# The Teichmüller map has a much narrower `|mu|` distribution (its standard
# deviation is the measure of non-uniformity) at the price of a larger mean.

# %%
if comm.rank == 0:
    assert teich.report["mu_abs_std"] < lscm.report["mu_abs_std"]
    assert teich.report["folds"] == 0

# %% [markdown]
# ## Pictures (rank 0, off-screen)

# %%
if comm.rank == 0:
    try:
        from qcfem import plot
    except ImportError:  # pragma: no cover
        plot = None
    if plot is not None and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
        out.mkdir(parents=True, exist_ok=True)
        plot.render_surfaces(
            out / "cylinder_mu.png",
            [
                (points, cells, np.zeros(cells.shape[0]), "source"),
                (lscm.points, cells, np.abs(lscm.mu), "LSCM"),
                (teich.points, cells, np.abs(teich.mu), "Teichmüller"),
            ],
        )
        plot.mu_histogram(
            out / "cylinder_hist.png",
            [(lscm.mu, "LSCM"), (teich.mu, "Teichmüller")],
        )
        print("pictures in", out)
