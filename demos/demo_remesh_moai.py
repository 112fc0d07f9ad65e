# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 18: quasiconformal remeshing of a moai statue, normal against area constraint
#
# The paper's Figure 18: a moai statue remeshed by the QC Iteration with
# respect to the structure of Algorithm 5 (target angles from the vertex
# valences), coloured by `|mu|`.  Under the normal constraint (Section 4.1)
# the result keeps the statue's extrinsic features, with only minimal
# rounding of its sharp edges; under the area constraint (Section 4.2) it
# has lower distortion (its `|mu|` histogram is "significantly
# left-shifted") at the cost of a rounder shape.
#
# The mesh is `moai.off` (MyFEMuS, LGPL-2.1, `data/meshes`): 20000 cells,
# closed.  It is the largest demo: the default runs at most 60 iterations per
# constraint (about a minute each on an idle 2-core machine), quick mode
# (`QCFEM_DEMO_FAST=1`) 3.

# %%
import _support
import numpy as np

import qcfem
from qcfem import examples
from qcfem.options import REMESH_ITERATION
from qcfem.remeshing.driver import remesh

comm, fast, out, pictures = _support.settings(__file__)
max_iter = 3 if fast else 60

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("moai.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="moai")
if comm.rank == 0:
    print("genus", surface.summary["genus"], "cells", surface.num_input_cells)

# %%
results = {}
for constraint in ("normal", "area"):
    results[constraint] = remesh(
        surface,
        structure="valence",
        constraint=constraint,
        iteration=REMESH_ITERATION.replace(max_iter=max_iter),
    )
    r = results[constraint].report
    _support.summary(f"remesh, {constraint} constraint", r, comm)
    if comm.rank == 0:
        print(
            f"{'':34s} input |mu| mean {r['input_mu_abs_mean']:.4f} std "
            f"{r['input_mu_abs_std']:.4f}; angles below 30 deg "
            f"{100 * r['input_share_below_30_deg']:.1f}% -> "
            f"{100 * r['output_share_below_30_deg']:.1f}%; input within "
            f"{100 * r['deviation_input_to_output']:.2f}% of its size of the result"
        )

# %% [markdown]
# Both results are fold-free, with a lower mean `|mu|` and fewer small angles
# than the input; the area-constrained one leaves the input farther (the
# rounding).  Measured with 200 iterations: the area-constrained map has the
# lower mean `|mu|` (0.194 against 0.215), as in the paper, but not the
# narrower spread (std 0.163 against 0.054: a few hundred cells near the
# statue's sharp edges stay far from their ideal shape), and the
# normal-constrained mean rises along the iteration as `|mu|` evens out
# (0.139 after 3 iterations, 0.215 after 200).

# %%
if comm.rank == 0:
    normal, area = results["normal"].report, results["area"].report
    for r in (normal, area):
        assert r["folds"] == 0
        assert r["mu_abs_mean"] < r["input_mu_abs_mean"]
        assert r["output_share_below_30_deg"] < r["input_share_below_30_deg"]
    assert normal["mu_abs_std"] < normal["input_mu_abs_std"]
    assert area["deviation_input_to_output"] > normal["deviation_input_to_output"]

# %%
if comm.rank == 0:
    input_mu = results["normal"].input_mu
    for constraint, result in results.items():
        _support.write_map(out / f"moai_{constraint}.vtu", points, result.points, cells, result.mu)
    if pictures:
        from qcfem.post import plot

        _support.remesh_picture(
            out / "moai_mu.png",
            [
                (points, cells, input_mu, "input"),
                (results["normal"].points, cells, results["normal"].mu, "normal"),
                (results["area"].points, cells, results["area"].mu, "area"),
            ],
            mu_clim=(0.0, float(np.quantile(np.abs(input_mu), 0.98))),
        )
        plot.mu_histogram(
            out / "moai_hist.png",
            [(input_mu, "input"), (results["normal"].mu, "normal"), (results["area"].mu, "area")],
            title="Fig. 18: |mu| against the Algorithm 5 structure",
        )
    print("pictures and ParaView files in", out)
