# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Figs. 19 and 20: remeshing a kitten with holes, equi-angular against Algorithm 5
#
# The paper's Figure 19: a kitten mesh of genus one with many boundary loops
# (here `kitten-18-holes.off`: genus 1, 18 boundary loops, 932 cells; MyFEMuS,
# LGPL-2.1) remeshed by the QC Iteration with respect to the *equi-angular*
# structure (every target angle 60 degrees), under the normal constraint
# (Section 4.1) and under the area constraint (4.2).  Figure 20 repeats the
# comparison with the structure of *Algorithm 5* (target angles from the
# vertex valences), which the paper finds more dilatation-uniform because it
# is adapted to the mesh's connectivity.
#
# Boundary vertices stay where they are.  The input is a hard case: its
# smallest angle is 0.2 degrees, and a few cells stay far from their ideal
# shape (`|mu|` max near 1) in every variant; the paper too calls it "a more
# challenging example" that is "greatly improved on average (although not
# quite dilatation-uniform)".
#
# Quick mode (`QCFEM_DEMO_FAST=1`) runs at most 15 iterations per remesh.

# %%
import _support

import qcfem
from qcfem import examples
from qcfem.options import REMESH_ITERATION
from qcfem.remeshing.driver import remesh

comm, fast, out, pictures = _support.settings(__file__)
max_iter = 15 if fast else 200

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("kitten-18-holes.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="kitten-18-holes")
if comm.rank == 0:
    s = surface.summary
    print("genus", s["genus"], "boundary loops", s["boundary_loops"], "cells", len(cells))

# %% [markdown]
# ## Four remeshings: two structures, two constraints

# %%
results = {}
for structure in ("equiangular", "valence"):
    for constraint in ("normal", "area"):
        key = (structure, constraint)
        results[key] = remesh(
            surface,
            structure=structure,
            constraint=constraint,
            iteration=REMESH_ITERATION.replace(max_iter=max_iter),
        )
        r = results[key].report
        _support.summary(f"{structure}, {constraint} constraint", r, comm)
        if comm.rank == 0:
            print(
                f"{'':34s} input |mu| mean {r['input_mu_abs_mean']:.4f} "
                f"std {r['input_mu_abs_std']:.4f}; smallest angle "
                f"{r['input_min_angle_deg']:.1f} -> {r['output_min_angle_deg']:.1f} deg"
            )

# %% [markdown]
# Every result is fold-free and on average closer to its ideal structure than
# the input.  The Algorithm 5 structure starts closer to the mesh (lower input
# `|mu|`) and ends lower too.

# %%
if comm.rank == 0:
    for key, result in results.items():
        r = result.report
        assert r["folds"] == 0, key
        assert r["mu_abs_mean"] < r["input_mu_abs_mean"], key
    for constraint in ("normal", "area"):
        valence = results[("valence", constraint)].report["mu_abs_mean"]
        assert valence < results[("equiangular", constraint)].report["mu_abs_mean"], constraint

# %%
if comm.rank == 0:
    for (structure, constraint), result in results.items():
        _support.write_map(
            out / f"kitten_{structure}_{constraint}.vtu", points, result.points, cells, result.mu
        )
    if pictures:
        from qcfem.post import plot

        for structure in ("equiangular", "valence"):
            normal, area = results[(structure, "normal")], results[(structure, "area")]
            _support.remesh_picture(
                out / f"kitten_{structure}_mu.png",
                [
                    (points, cells, normal.input_mu, f"input ({structure})"),
                    (normal.points, cells, normal.mu, "normal constraint"),
                    (area.points, cells, area.mu, "area constraint"),
                ],
                mu_clim=(0.0, 1.0),
            )
            plot.mu_histogram(
                out / f"kitten_{structure}_hist.png",
                [(normal.input_mu, "input"), (normal.mu, "normal"), (area.mu, "area")],
                title=f"kitten, {structure} structure: |mu|",
            )
    print("pictures and ParaView files in", out)
