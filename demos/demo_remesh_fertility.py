# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 1: quasiconformal remeshing of a genus-4 statue
#
# The paper's Figure 1: the fertility statue (genus 4, closed) remeshed by
# the QC Iteration with respect to the reference conformal structure of
# Algorithm 5 (target angles from the vertex valences), once under the normal
# constraint (Section 4.1: the vertices stay on the surface) and once under
# the area constraint (Section 4.2: the total area is kept, the shape may
# round off).  The input has nearly degenerate angles (down to 2.9 degrees);
# the remeshed surfaces have the same connectivity and more regular cells.
# Bottom of the figure: the histogram of `|mu|`, the distortion of each cell
# against its ideal shape, for the input and both results.
#
# `qcfem.remeshing.driver.remesh` does the work: the QC Iteration, then (normal
# constraint) every interior vertex projected back onto the input, folds
# repaired locally, and vertices put back where the result would leave the
# input by more than 0.5% of its size.
#
# The mesh is `fertility-femus.off` (MyFEMuS, LGPL-2.1, `data/meshes`).
# Quick mode (`QCFEM_DEMO_FAST=1`) runs 15 iterations instead of up to 200.

# %%
import _support
import numpy as np

import qcfem
from qcfem import examples
from qcfem.options import REMESH_ITERATION
from qcfem.remeshing.driver import remesh

comm, fast, out, pictures = _support.settings(__file__)
max_iter = 15 if fast else 200

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("fertility-femus.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="fertility")
if comm.rank == 0:
    print("genus", surface.summary["genus"], "cells", surface.num_input_cells)

# %% [markdown]
# ## Remeshing under the normal and under the area constraint

# %%
results = {}
for constraint in ("normal", "area"):
    results[constraint] = remesh(
        surface,
        structure="valence",
        constraint=constraint,
        iteration=REMESH_ITERATION.replace(max_iter=max_iter),
    )
    _support.summary(f"remesh, {constraint} constraint", results[constraint].report, comm)
if comm.rank == 0:
    r = results["normal"].report
    print(
        f"input  |mu| mean {r['input_mu_abs_mean']:.4f} max {r['input_mu_abs_max']:.4f} "
        f"(against the valence structure); smallest angle {r['input_min_angle_deg']:.1f} deg"
    )
    for constraint, result in results.items():
        r = result.report
        print(
            f"{constraint:6s} smallest angle {r['output_min_angle_deg']:.1f} deg, angles below "
            f"30 deg {100 * r['input_share_below_30_deg']:.1f}% -> "
            f"{100 * r['output_share_below_30_deg']:.1f}%, deviation from the input "
            f"{100 * r['deviation_input_to_output']:.2f}% of its size"
        )

# %% [markdown]
# As in the paper, both results are fold-free and their `|mu|` is far more
# concentrated than the input's; the area-constrained map is the less
# distorted of the two (its histogram lies to the left), at the price of a
# rounder shape.

# %%
if comm.rank == 0:
    for result in results.values():
        r = result.report
        assert r["folds"] == 0
        assert r["mu_abs_mean"] < r["input_mu_abs_mean"]
        assert r["mu_abs_std"] < r["input_mu_abs_std"]
    if not fast:
        assert results["area"].report["mu_abs_mean"] < results["normal"].report["mu_abs_mean"]

# %%
if comm.rank == 0:
    input_mu = results["normal"].input_mu
    for constraint, result in results.items():
        _support.write_map(
            out / f"fertility_{constraint}.vtu", points, result.points, cells, result.mu
        )
    if pictures:
        from qcfem.post import plot

        clim = (0.0, float(np.quantile(np.abs(input_mu), 0.98)))
        _support.remesh_picture(
            out / "fertility_mu.png",
            [
                (points, cells, input_mu, "input"),
                (results["normal"].points, cells, results["normal"].mu, "normal constraint"),
                (results["area"].points, cells, results["area"].mu, "area constraint"),
            ],
            mu_clim=clim,
        )
        plot.mu_histogram(
            out / "fertility_hist.png",
            [
                (input_mu, "input"),
                (results["normal"].mu, "normal constraint"),
                (results["area"].mu, "area constraint"),
            ],
            title="Fig. 1: |mu| against the Algorithm 5 structure",
        )
    print("pictures and ParaView files in", out)
