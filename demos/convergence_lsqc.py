# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Convergence of the least-squares quasiconformal map under refinement
#
# Algorithm 1 of the paper with P1 elements, checked against maps whose
# answer is known.  For a smooth quasiconformal map `f` with a non-constant
# Beltrami coefficient `mu`, we give qcfem `mu` (one value per cell: `f`'s
# own coefficient at the cell centroid, in the cell's frame,
# `qcfem.examples.refinement.exact_mu`) and `f` on the boundary, and measure how far
# the computed map is from `f` as the mesh is refined (gmsh meshes with edges
# of about `h`, halved at every level):
#
# * **planar**: `f(z) = z + k conj(z) + c z^2` on the unit square, so
#   `mu = k / (1 + 2 c z)`, with `k = 0.3 + 0.1i`, `c = 0.15 - 0.1i`;
# * **curved**: the cylinder of radius 1 and height 2 in its conformal
#   coordinate `w = theta + i z` composed with the planar quasiconformal map
#   `theta + i z -> theta + i h(theta, z)`, `h = z (1 + 0.3 cos theta) + 0.15 z^2`:
#   `mu = (1 - h_z + i h_theta) / (1 + h_z + i h_theta)`.  The image is on the
#   same cylinder and has the source's normal at every point, which is when the
#   quaternionic Beltrami equation (Definition 3.3, written with the source's
#   normal) holds exactly for the map's own coefficient: on a surface that is
#   not developable, only the identity keeps every normal.
#
# The theory for P1 elements with smooth data: the H1 error is `O(h)` and the
# L2 error `O(h^2)`.  `mu` is only piecewise constant, an `O(h)` error per
# cell.  Does that limit the L2 error to `O(h)`?  Not by itself: sampled at
# the centroid, the coefficient's error has zero mean over each cell to
# `O(h^2)` (the midpoint rule), and the L2 error stays `O(h^2)`, as for a
# one-point quadrature of the coefficients.  Two cruder samplings on the
# square show when it does:
#
# * at the cell's first vertex: an `O(h)` error whose sign changes from cell
#   to cell on the unstructured mesh.  It averages out in the L2 error
#   (the error is a smooth dual solution tested against it), which stays
#   `O(h^2)`, with a larger constant;
# * at the centroid moved by `sqrt(area)` along one fixed direction: an `O(h)`
#   error of one sign, the same as solving with the coefficient of a map
#   shifted by `O(h)`.  The L2 rate drops to 1: the DG0 data, not the P1
#   space, then limits it.
#
# Run `python demos/convergence_lsqc.py` (five levels) or with
# `QCFEM_DEMO_FAST=1` (three); tables (JSON and CSV) and the plot go to
# `demos/output/` (or `$QCFEM_DEMO_OUTPUT`).  Your own study:
# `qcfem convergence planar-lsqc --sizes 0.2 0.1 0.05 -o table.csv`, or
# `qcfem.examples.refinement.study(problem, sizes)` with a `qcfem.examples.refinement.Problem`.

# %%
import dataclasses
import os
from pathlib import Path

from mpi4py import MPI

from qcfem.examples import refinement as convergence

comm = MPI.COMM_WORLD
fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(__file__).parent / "output"))
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The studies
#
# Mesh sizes (gmsh edge lengths), halved at each level: five levels by
# default (up to about 15k cells on the square and 47k on the cylinder).

# %%
planar_sizes = [0.2, 0.1, 0.05] if fast else [0.2, 0.1, 0.05, 0.025, 0.0125]
cylinder_sizes = [0.4, 0.2, 0.1] if fast else [0.4, 0.2, 0.1, 0.05, 0.025]
planar = convergence.PROBLEMS["planar-lsqc"]
vertex_mu = dataclasses.replace(planar, name="planar-lsqc-vertex-mu", mu_at="vertex")
shifted_mu = dataclasses.replace(planar, name="planar-lsqc-shifted-mu", mu_at="shifted")
studies = {}
for name, problem, sizes in [
    ("planar", planar, planar_sizes),
    ("cylinder", "cylinder-lsqc", cylinder_sizes),
    ("planar, mu at a vertex", vertex_mu, planar_sizes),
    ("planar, mu shifted", shifted_mu, planar_sizes),
]:
    stem = "convergence_lsqc_" + name.replace(", ", "_").replace(" ", "_")
    studies[name] = convergence.study(problem, sizes, output=out / f"{stem}.json", comm=comm)
    if comm.rank == 0:
        studies[name].write(out / f"{stem}.csv")
        print(f"\n== {name}: {studies[name].description}")
        print(studies[name].table())

# %% [markdown]
# ## What to expect and what we see
#
# The H1 error halves and the L2 error quarters with `h` on both surfaces.
# On the cylinder the mesh is polygonal (chordal triangles) and the exact map
# is evaluated on the projection of each quadrature point: that geometric
# error is `O(h^2)` too and does not show.  With the coefficient sampled at a
# vertex the rates stay (about 4 times the L2 error of the centroid
# sampling); shifted by `O(h)` in one direction, the H1 rate stays 1 and the
# L2 rate falls to about 1.

# %%
if comm.rank == 0:
    expected = {
        "planar": (2, 1),
        "cylinder": (2, 1),
        "planar, mu at a vertex": (2, 1),
        "planar, mu shifted": (1, 1),
    }
    for name, s in studies.items():
        l2, h1 = expected[name]
        print(
            f"{name:24s} L2 rate {s.rates['l2']:.2f} fitted, {s.pairwise['l2'][-1]:.2f} on the "
            f"finest pair (theory {l2}); H1 rate {s.rates['h1']:.2f} (theory {h1})"
        )
        assert abs(s.rates["h1"] - h1) < 0.2, (name, s.rates)
        assert all(r["folds"] == 0 for r in s.rows)
        if name != "planar, mu shifted":
            assert abs(s.rates["l2"] - l2) < 0.3, (name, s.rates)
    # the shifted coefficient: second order on coarse meshes, first order asymptotically
    finest = studies["planar, mu shifted"].pairwise["l2"][-1]
    assert finest < studies["planar"].pairwise["l2"][-1] - 0.3, finest
    if not fast:
        assert abs(finest - 1) < 0.25, finest

# %%
if comm.rank == 0 and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
    convergence.plot(
        list(studies.values()),
        out / "convergence_lsqc.png",
        ("l2", "h1"),
        title="LSQC with exact mu: relative errors against h",
    )
    print("pictures in", out)
