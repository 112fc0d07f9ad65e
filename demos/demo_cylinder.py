# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Figs. 5 and 9: least-squares conformal versus Teichmüller maps of a cylinder
#
# The paper's Figures 5 and 9: an open round cylinder whose top circle is
# raised non-uniformly, by up to 80% of the height, while the bottom circle
# stays.  The least-squares conformal map (Algorithm 1 with `mu = 0`) has to
# absorb the stretch somewhere and distorts unevenly; the QC Iteration
# (Algorithm 2) spreads the distortion so that `|mu|` is nearly constant.
# Figure 9 lifts the top by 95% and shows `mu^1`, the real part of `mu`
# relative to the circumferential direction: its jumps mark the simple pole
# (in front, where the lift is largest) and the simple zero (at the back) of
# the quadratic differential of the Teichmüller map, whose indices cancel.
#
# Run it with `python demos/demo_cylinder.py` or, distributed,
# `.venv/bin/mpiexec -n 2 .venv/bin/python demos/demo_cylinder.py`; the
# pictures go to `demos/output/` (or `$QCFEM_DEMO_OUTPUT`).

# %%
import os
from pathlib import Path

import _support
import numpy as np
from mpi4py import MPI

import qcfem
from qcfem.examples import shapes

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
top = np.isclose(points[:, 2], 2.0)
theta = np.arctan2(points[top, 1], points[top, 0])


def lifted(fraction: float) -> np.ndarray:
    """The target: the top circle raised by up to ``fraction`` of the height."""
    target = points.copy()
    target[top, 2] = 2.0 * (1.0 + fraction * 0.5 * (1.0 + np.cos(theta)))
    return target


target = lifted(0.8)
surface = qcfem.create_surface_mesh(points, cells, comm, name="cylinder")

# %% [markdown]
# ## Least-squares conformal map and Teichmüller map

# %%
lscm = qcfem.lsqc_map(surface, target=target)
teich = qcfem.teichmuller_map(surface, target=target, max_iter=60 if fast else 300)
teich95 = qcfem.teichmuller_map(surface, target=lifted(0.95), max_iter=60 if fast else 300)

for name, result in [("LSCM", lscm), ("Teichmüller", teich), ("Teichmüller, 95%", teich95)]:
    _support.summary(name, result.report, comm)

# %% [markdown]
# The Teichmüller map has a much narrower `|mu|` distribution (its standard
# deviation is the measure of non-uniformity) at the price of a larger mean.

# %%
if comm.rank == 0:
    assert teich.report["mu_abs_std"] < lscm.report["mu_abs_std"]
    assert teich.report["folds"] == 0 and teich95.report["folds"] == 0
    assert teich95.report["mu_abs_mean"] > teich.report["mu_abs_mean"]  # the larger lift

# %% [markdown]
# ## Pictures (rank 0, off-screen) and ParaView files
#
# `mu` is given relative to each cell's first edge; relative to the
# circumferential direction at the angle `theta` from that edge it is
# `exp(-2 i theta) mu` (Lemma 3.4).


# %%
def _mu_along(points, cells, mu, direction):
    """``mu`` relative to the tangential part of ``direction`` (one 3-vector per cell)."""
    p = points[cells]
    e1 = p[:, 1] - p[:, 0]
    n = np.cross(e1, p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = direction - np.einsum("ij,ij->i", direction, n)[:, None] * n
    theta = np.arctan2(np.einsum("ij,ij->i", np.cross(e1, d), n), np.einsum("ij,ij->i", e1, d))
    return np.exp(-2j * theta) * mu


# %%
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    try:
        from qcfem.post import plot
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
            [(lscm.mu, "LSCM"), (teich.mu, "Teichmüller"), (teich95.mu, "Teichmüller, 95%")],
        )
        # mu relative to the circumferential direction (-y, x, 0) instead of each
        # cell's first edge (Lemma 3.4): mu^1 = Re, as in the paper's Figs. 5 and 9
        centre = points[cells].mean(axis=1)
        around = np.column_stack([-centre[:, 1], centre[:, 0], np.zeros(len(cells))])
        mu1 = {
            k: _mu_along(points, cells, r.mu, around).real
            for k, r in (("lscm", lscm), ("80", teich), ("95", teich95))
        }
        plot.render_surfaces(
            out / "cylinder_mu1.png",
            [
                (lscm.points, cells, mu1["lscm"], "LSCM, 80%: mu^1"),
                (teich.points, cells, mu1["80"], "Teichmüller, 80%: mu^1"),
                (teich95.points, cells, mu1["95"], "Teichmüller, 95%: mu^1"),
            ],
            scalar_name="mu^1",
            cmap="coolwarm",
        )
        print("pictures in", out)
    for name, result in (("lscm", lscm), ("teichmuller", teich), ("teichmuller_95", teich95)):
        from qcfem.mesh.io import write_surface
        from qcfem.post.output import map_fields

        point_data, cell_data = map_fields(points, result.points, cells, result.mu)
        write_surface(
            out / f"cylinder_{name}.vtu",
            result.points,
            cells,
            cell_data=cell_data,
            point_data=point_data,
        )
