# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 6: a simply connected surface mapped from an ideal structure to itself
#
# The paper's Figure 6: a quasiconformal map from a simply connected surface
# with an *ideal* (equi-angular: every target angle 60 degrees) conformal
# structure to the same surface with the structure it inherits from R^3.
# That is remeshing (Section 6.2): the map keeps the boundary and the shape
# (normal constraint, Section 4.1) and moves the vertices along the surface
# so that the cells approach equilateral shapes, with the distortion spread
# evenly.  The paper's Figure 22 (row 4) compares this map with the one under
# the area constraint (Section 4.2); both are here, with their `|mu|` per
# iteration.
#
# The surface is `gpp-face.obj` (a face, genus 0, one boundary loop, 2000
# cells; geometry-processing-package, MIT, `data/meshes`).  Quick mode runs
# 15 iterations.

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
    data = qcfem.read_surface(examples.data_mesh("gpp-face.obj"))
    points, cells = data.points, data.cells
surface = qcfem.create_surface_mesh(points, cells, comm, name="face")
if comm.rank == 0:
    s = surface.summary
    print("genus", s["genus"], "boundary loops", s["boundary_loops"], "cells", len(cells))

# %%
results = {
    constraint: remesh(
        surface,
        structure="equiangular",
        constraint=constraint,
        iteration=REMESH_ITERATION.replace(max_iter=max_iter),
    )
    for constraint in ("normal", "area")
}
for constraint, result in results.items():
    r = result.report
    _support.summary(f"equi-angular, {constraint} constraint", r, comm)
    if comm.rank == 0:
        print(
            f"{'':34s} input |mu| mean {r['input_mu_abs_mean']:.4f} "
            f"std {r['input_mu_abs_std']:.4f};"
            f" angles below 30 deg {100 * r['input_share_below_30_deg']:.1f}% -> "
            f"{100 * r['output_share_below_30_deg']:.1f}%; deviation "
            f"{100 * r['deviation_input_to_output']:.2f}% of the size"
        )

# %% [markdown]
# Both maps are fold-free, with fewer angles below 30 degrees and a
# narrower spread of `|mu|` than the input (standard deviation 0.158 ->
# 0.118).  The mean `|mu|` barely moves (0.293 -> 0.294 under the normal
# constraint): the QC Iteration spreads the distortion evenly, it does not
# minimise its mean.  The normal-constrained map keeps the face within 0.5% of
# its size.

# %%
if comm.rank == 0:
    for constraint, result in results.items():
        r = result.report
        assert r["folds"] == 0, constraint
        assert r["mu_abs_std"] < r["input_mu_abs_std"], constraint
        assert r["output_share_below_30_deg"] < r["input_share_below_30_deg"], constraint
    assert results["normal"].report["deviation_input_to_output"] <= 5e-3 * (1 + 1e-9)

# %%
if comm.rank == 0:
    normal, area = results["normal"], results["area"]
    for constraint, result in results.items():
        _support.write_map(out / f"face_{constraint}.vtu", points, result.points, cells, result.mu)
    if pictures:
        from qcfem.post import plot

        plot.render_surfaces(
            out / "face_mu.png",
            [
                (points, cells, np.abs(normal.input_mu), "input (against equi-angular)"),
                (normal.points, cells, np.abs(normal.mu), "normal constraint"),
                (area.points, cells, np.abs(area.mu), "area constraint"),
            ],
            view="xy",
            clim=(0.0, float(np.quantile(np.abs(normal.input_mu), 0.98))),
        )
        plot.mu_histogram(
            out / "face_hist.png",
            [(normal.input_mu, "input"), (normal.mu, "normal"), (area.mu, "area")],
            title="Fig. 6: |mu| against the equi-angular structure",
        )
        _support.history_plot(
            out / "face_history.png",
            [(c, [h.as_dict() for h in r.history]) for c, r in results.items()],
            "Fig. 22, row 4: the face, normal against area constraint",
        )
    print("pictures and ParaView files in", out)
