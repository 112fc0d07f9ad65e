# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 21: a double torus remeshed under the area constraint, LSCM against the QC Iteration
#
# The paper's Figure 21: a closed genus-2 surface mapped to itself with
# respect to the reference structure of Algorithm 5 under the area
# constraint (Section 4.2), once by the least-squares conformal map
# (Algorithm 1 with `mu = 0`) and once by the QC Iteration (Algorithm 2).
# The paper's point: the LSCM has *less* distortion on average but a wide
# spread of `|mu|`, the QC Iteration a near-uniform `|mu|` at a higher mean;
# which one is better is the practitioner's choice.  The bottom row of the
# figure shows the histograms and `mu^1`.
#
# `mu^1` here is the real part of `mu` relative to the tangential part of one
# fixed direction (qcfem gives `mu` relative to each cell's first edge, which
# jumps from cell to cell; `_support.mu_along` turns it).  On a closed surface
# of genus 2 no tangent field is free of zeros, so neither is this picture of
# `mu^1` free of jumps.
#
# The mesh is `double-torus-femus.off` (MyFEMuS, LGPL-2.1, `data/meshes`):
# 1536 cells.  A closed surface needs a constraint; under the area constraint
# qcfem pins one vertex (Remark 4.2).  Quick mode runs 15 iterations.

# %%
import _support
import numpy as np

import qcfem
from qcfem import examples

comm, fast, out, pictures = _support.settings(__file__)
max_iter = 15 if fast else 300

# %%
points = cells = None
if comm.rank == 0:
    data = qcfem.read_surface(examples.data_mesh("double-torus-femus.off"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="double-torus")
if comm.rank == 0:
    print("genus", surface.summary["genus"], "cells", len(cells))

# %%
structure = qcfem.ValenceStructure()
lscm = qcfem.lsqc_map(surface, constraint="area", structure=structure)
teich = qcfem.teichmuller_map(surface, constraint="area", structure=structure, max_iter=max_iter)
source_mu = qcfem.beltrami_coefficient(
    surface, image=points if comm.rank == 0 else None, structure=structure
)
_support.summary("LSCM (mu = 0), area constraint", lscm.report, comm)
_support.summary("QC Iteration, area constraint", teich.report, comm)
if comm.rank == 0:
    print(f"{'input against Algorithm 5':34s} |mu| mean {np.abs(source_mu).mean():.4f}")
    for name, r in (("LSCM", lscm.report), ("QC Iteration", teich.report)):
        print(f"{name:12s} area ratio {r['area_ratio']:.4f}, QC {r['qc_distortion']:.3e}")

# %% [markdown]
# As in the paper: the LSCM's mean `|mu|` is the lower, the QC Iteration's
# spread (standard deviation, and max against mean) the narrower; neither
# folds.

# %%
if comm.rank == 0:
    assert lscm.report["folds"] == 0 and teich.report["folds"] == 0
    assert lscm.report["mu_abs_mean"] < teich.report["mu_abs_mean"]
    assert teich.report["mu_abs_std"] < lscm.report["mu_abs_std"]

# %%
if comm.rank == 0:
    direction = np.array([1.0, 0.4, 0.2])
    mu1 = {
        k: _support.mu_along(points, cells, r.mu, direction).real
        for k, r in (("lscm", lscm), ("qc", teich))
    }
    for key, result in (("lscm", lscm), ("qc", teich)):
        _support.write_map(
            out / f"double_torus_{key}.vtu",
            points,
            result.points,
            cells,
            result.mu,
            {"mu1_along_direction": mu1[key]},
        )
    if pictures:
        from qcfem.post import plot

        plot.render_surfaces(
            out / "double_torus_mu.png",
            [
                (points, cells, np.abs(source_mu), "input"),
                (teich.points, cells, np.abs(teich.mu), "QC Iteration"),
                (lscm.points, cells, np.abs(lscm.mu), "LSCM"),
            ],
        )
        plot.render_surfaces(
            out / "double_torus_mu1.png",
            [
                (teich.points, cells, mu1["qc"], "QC Iteration: mu^1"),
                (lscm.points, cells, mu1["lscm"], "LSCM: mu^1"),
            ],
            scalar_name="mu^1",
            cmap="coolwarm",
        )
        plot.mu_histogram(
            out / "double_torus_hist.png",
            [(source_mu, "input"), (lscm.mu, "LSCM"), (teich.mu, "QC Iteration")],
            title="Fig. 21: |mu| against the Algorithm 5 structure, area constraint",
        )
    print("pictures and ParaView files in", out)
