# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A planar deformation where the least-squares conformal map folds
#
# The paper's Figures 2 and 17: boundary data of a non-convex target.  The
# unit square is to be mapped onto a C-shaped annular sector, its boundary
# points placed by
#
# $$ (x, y) \mapsto \exp\big(L y + i (T/2 - T x)\big),\qquad T = 3\pi/2,\ L = \log 3. $$
#
# That map is `exp` after an affine map, so it is itself a Teichmüller map
# with `|mu| = (T - L)/(T + L)` everywhere.  The least-squares conformal map
# (Algorithm 1 with `mu = 0`) with these boundary values folds; the QC
# Iteration (Algorithm 2) recovers the fold-free Teichmüller map.

# %%
import _support
import numpy as np

import qcfem
from qcfem.examples import shapes

comm, fast, out, pictures = _support.settings(__file__)

# %%
n = 16 if fast else 24
points, cells = shapes.rectangle(n, n)
T, L = 1.5 * np.pi, np.log(3.0)
w = np.exp(L * points[:, 1] + 1j * (T / 2 - T * points[:, 0]))
target = np.column_stack([w.real, w.imag, np.zeros(len(w))])
exact = (T - L) / (T + L)
surface = qcfem.create_surface_mesh(points, cells, comm, name="square")

# %% [markdown]
# Only the boundary values of `target` are used (the default `fixed` mask).
#
# A caveat, measured: on a 40 x 40 grid the LSCM folds 1050 of 3200 cells
# (with `|mu|` up to 40) and the iteration started from it stalls (the line
# search returns `t = 0`) at a fold-free but worse map, `|mu|` mean 0.71 and
# max 0.90.  The 16 x 16 and 24 x 24 grids used here converge to the exact map.

# %%
lscm = qcfem.lsqc_map(surface, target=target)
teich = qcfem.teichmuller_map(surface, target=target, max_iter=100 if fast else 400)
_support.summary("LSCM (mu = 0)", lscm.report, comm)
_support.summary("QC Iteration (Teichmüller)", teich.report, comm)
if comm.rank == 0:
    print(f"{'exact Teichmüller map':34s} |mu| {exact:.4f}")
    error = np.abs(teich.points - target).max()
    print(f"distance of the Teichmüller result to the exact map: {error:.3e}")

# %%
assert lscm.report["folds"] > 0
assert teich.report["folds"] == 0
assert abs(teich.report["mu_abs_mean"] - exact) < 0.02

# %%
if comm.rank == 0:
    for name, r in [("lscm", lscm), ("teichmuller", teich)]:
        _support.write_map(out / f"planar_fold_{name}.vtu", points, r.points, cells, r.mu)
    print("ParaView files in", out)
if comm.rank == 0 and pictures:
    from qcfem.post import plot

    plot.render_surfaces(
        out / "planar_fold_mu.png",
        [
            (points, cells, np.zeros(cells.shape[0]), "source"),
            (lscm.points, cells, np.abs(lscm.mu), f"LSCM: {lscm.report['folds']} folds"),
            (teich.points, cells, np.abs(teich.mu), "Teichmüller: no folds"),
        ],
        view="xy",
        clim=(0.0, 1.0),  # folded LSCM cells reach |mu| = 55: colour up to 1 only
    )
    plot.mu_histogram(out / "planar_fold_hist.png", [(lscm.mu, "LSCM"), (teich.mu, "Teichmüller")])
    print("pictures in", out)
