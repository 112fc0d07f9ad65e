# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 15: a genus-0 surface with six boundary loops
#
# The paper's Figure 15: an optimal quasiconformal map of a multiply
# connected surface by the (unconstrained) QC Iteration, for prescribed
# boundary data.  Top row: source and target coloured by `|mu|`, and the
# histogram of `|mu|`; bottom row: the Laplacian of `mu^1` and the two
# components of `mu`.  The paper's observation: `|mu|` is nearly constant, and
# `mu` is discontinuous at the zeros and poles of its quadratic differential
# and nearly harmonic away from them.
#
# The surface is `intersection.off` (MyFEMuS, LGPL-2.1, `data/meshes`): three
# orthogonal tubes of radius 0.5 through each other, 9072 cells, genus 0, six
# boundary circles at distance 2.5 from the centre.  The boundary data: the
# two circles on the x axis are pulled out by 0.75, the two on the y axis are
# widened by 40%, the two on the z axis are squeezed into ellipses (x 1.3, y
# 0.7).  Everything else follows from the map.
#
# `mu^1` and `mu^2` are the components of `mu` relative to the tangential part
# of one fixed direction (`_support.mu_along`; qcfem's own frame, each cell's
# first edge, jumps from cell to cell).  The Laplacian is the cells'
# graph Laplacian of `mu^1` (`_support.cell_laplacian`).
#
# Quick mode runs 20 iterations.

# %%
import _support
import numpy as np

import qcfem
from qcfem import examples

comm, fast, out, pictures = _support.settings(__file__)
max_iter = 20 if fast else 300

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("intersection.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="intersection")
if comm.rank == 0:
    s = surface.summary
    print("genus", s["genus"], "boundary loops", s["boundary_loops"], "cells", len(cells))

# %% [markdown]
# ## Boundary data

# %%
target = None
if comm.rank == 0:
    target = points.copy()
    b = surface.boundary_vertices
    end = np.abs(points).max()  # the tubes end at |coordinate| = 2.5
    on = {axis: b & np.isclose(np.abs(points[:, axis]), end) for axis in range(3)}
    target[on[0], 0] += 0.75 * np.sign(points[on[0], 0])  # x ends pulled out
    target[on[1]] = points[on[1]] * [1.4, 1.0, 1.4]  # y ends widened (x and z)
    target[on[2]] = points[on[2]] * [1.3, 0.7, 1.0]  # z ends squeezed into ellipses
    assert sum(int(v.sum()) for v in on.values()) == int(b.sum())

# %%
lscm = qcfem.lsqc_map(surface, target=target)
# the paper's iteration (Algorithm 4 with the line search), as in its Figure 15
teich = qcfem.teichmuller_map(surface, target=target, max_iter=max_iter, smoothing="edge")
# qcfem's default: the phase smoothed at a length scale, then, on a surface that is
# not a disk (Remark 5.1), a stage of Algorithm 4 when that stops on no progress
# (measured: 49 iterations to the same |mu| max 0.1482 as the paper's 219)
default = qcfem.teichmuller_map(surface, target=target, max_iter=max_iter)
_support.summary("LSCM", lscm.report, comm)
_support.summary("QC Iteration (Teichmüller)", teich.report, comm)
_support.summary("QC Iteration, qcfem's default", default.report, comm)
if comm.rank == 0:
    a = np.abs(teich.mu)
    band = np.mean(np.abs(a - np.median(a)) < 0.05)
    print(f"cells with |mu| within 0.05 of the median {np.median(a):.3f}: {100 * band:.1f}%")

# %% [markdown]
# `|mu|` is nearly constant (the standard deviation a fraction of the
# LSCM's), and the map is fold-free.

# %%
if comm.rank == 0:
    assert teich.report["folds"] == 0
    assert teich.report["mu_abs_std"] < 0.5 * lscm.report["mu_abs_std"]

# %%
if comm.rank == 0:
    mu = _support.mu_along(points, cells, teich.mu, np.array([0.3, 0.5, 0.8]))
    laplacian = _support.cell_laplacian(cells, mu.real)
    _support.write_map(
        out / "intersection_map.vtu",
        points,
        teich.points,
        cells,
        teich.mu,
        {
            "mu1_along_direction": mu.real,
            "mu2_along_direction": mu.imag,
            "laplacian_mu1": laplacian,
        },
    )
    if pictures:
        from qcfem.post import plot

        plot.render_surfaces(
            out / "intersection_mu.png",
            [
                (points, cells, np.abs(lscm.mu), "source, |mu| of the LSCM"),
                (lscm.points, cells, np.abs(lscm.mu), "LSCM"),
                (teich.points, cells, np.abs(teich.mu), "QC Iteration"),
            ],
            clim=(0.0, float(np.quantile(np.abs(lscm.mu), 0.99))),
        )
        lim = float(np.quantile(np.abs(laplacian), 0.95))
        plot.render_surfaces(
            out / "intersection_laplacian.png",
            [(teich.points, cells, laplacian, "Laplacian of mu^1")],
            scalar_name="lap mu^1",
            clim=(-lim, lim),
            cmap="coolwarm",
        )
        plot.render_surfaces(
            out / "intersection_mu12.png",
            [
                (teich.points, cells, mu.real, "mu^1"),
                (teich.points, cells, mu.imag, "mu^2"),
            ],
            scalar_name="mu^i",
            cmap="coolwarm",
        )
        plot.mu_histogram(
            out / "intersection_hist.png",
            [(lscm.mu, "LSCM"), (teich.mu, "QC Iteration")],
            title="Fig. 15: |mu|",
        )
    print("pictures and ParaView files in", out)
