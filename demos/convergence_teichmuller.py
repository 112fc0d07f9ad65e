# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Convergence of the Teichmüller map (QC Iteration) under refinement
#
# Algorithm 2 of the paper on two problems whose extremal (Teichmüller) map
# is known, on gmsh meshes refined by halving the edge length:
#
# * **planar, the half annulus**: the unit square onto
#   `exp(log 3 y + i pi (1/2 - x))`, the boundary fixed by that map.  It is
#   `exp` after an affine map, so it is the Teichmüller map of its boundary
#   values, `|mu| = (pi - log 3) / (pi + log 3) = 0.4818` everywhere; its
#   least-squares conformal start folds.  (Anderson acceleration of depth 5,
#   stop tolerance 1e-3.)
# * **curved, the stretched cylinder**: the cylinder of radius 1 and height 2
#   whose top circle is lifted to height 3, the bottom one fixed, under the
#   normal constraint (Section 4.1: the image stays on the cylinder).  The
#   extremal map is the stretch `z -> 1.5 z`, `|mu| = 0.2`.  Without the
#   constraint it is not extremal: a map into R^3 may bulge off the cylinder,
#   and qcfem's best-iterate rule then returns an early iterate with `|mu|`
#   max 0.186 although the iteration converges to the stretch.
#
# Per level: `|mu|` mean and max against the exact value, and the map's
# relative L2 and H1 errors against the exact map
# (`qcfem.examples.refinement.map_errors`).
#
# Run `python demos/convergence_teichmuller.py` (five levels of the square up
# to 15k cells, four of the cylinder up to 12k cells, about a minute; a fifth
# cylinder level, 47k cells, takes three minutes more:
# `qcfem convergence cylinder-stretch --sizes 0.025`) or with
# `QCFEM_DEMO_FAST=1` (three levels each); tables and plots go to
# `demos/output/` (or `$QCFEM_DEMO_OUTPUT`).

# %%
import os
from pathlib import Path

from mpi4py import MPI

from qcfem.examples import refinement as convergence

comm = MPI.COMM_WORLD
fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(__file__).parent / "output"))
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)

# %%
levels = {
    "half-annulus": [0.2, 0.1, 0.05] if fast else [0.2, 0.1, 0.05, 0.025, 0.0125],
    "cylinder-stretch": [0.4, 0.2, 0.1] if fast else [0.4, 0.2, 0.1, 0.05],
}
studies = {}
for name, sizes in levels.items():
    studies[name] = convergence.study(
        name, sizes, output=out / f"convergence_teichmuller_{name}.json", comm=comm
    )
    if comm.rank == 0:
        s = studies[name]
        s.write(out / f"convergence_teichmuller_{name}.csv")
        exact = convergence.PROBLEMS[name].exact_mu_abs
        print(f"\n== {name}: {s.description}")
        print(s.table())
        print(f"exact |mu| {exact:.4f}; relative error of |mu| mean and max per level:")
        for r in s.rows:
            print(
                f"  {r['cells']:6d} cells: mean {r['mu_abs_mean_error']:.2e}, "
                f"max {r['mu_abs_max_error']:.2e}, {r['stop_reason']}"
            )

# %% [markdown]
# ## What converges, and how fast
#
# Measured (default mode):
#
# | relative error | half annulus, 66 -> 14772 cells | cylinder, 200 -> 11794 cells |
# | --- | --- | --- |
# | `|mu|` max | 27% -> 2.2%, rate 0.92 | 163% -> 36%, rate 0.79 |
# | `|mu|` mean | 2.3% -> 0.04% | 2.8% -> 0.01% |
# | map, L2 | 4.8% -> 0.42%, rate 0.75 | 3.7% -> 0.06%, rate 2.15 |
# | map, H1 | 18% -> 1.9%, rate 0.74 | 12% -> 1.0%, rate 1.27 |
#
# * The `|mu|` mean converges to the exact value on both problems, fast.
# * The `|mu|` max converges at first order: a few cells (at the corners of
#   the square, next to the boundary circles of the cylinder) carry the
#   largest distortion, and their excess shrinks like `h`.  On the cylinder
#   the chordal cells' normals are not horizontal, so the discrete stretch
#   violates the discrete normal constraint by `O(h)` there.
# * The map converges on the cylinder at the rates of the LSQC study (L2
#   about `h^2`, H1 about `h`).  On the half annulus it converges, but
#   irregularly and slower (fitted rate 0.75 in L2 and H1; no gain from 946 to
#   3700 cells, then a factor 6): the returned map is the iteration's fixed
#   point of the phase smoothing (Algorithm 4) on that mesh, not the discrete
#   extremal map, and more iterations do not change it (1000 plain
#   iterations at 946 cells move the L2 error by 7%).

# %%
if comm.rank == 0:
    for name, s in studies.items():
        rows = s.rows
        print(
            f"{name:18s} rates: |mu| max error {s.rates['mu_abs_max_error']:.2f}, "
            f"L2 {s.rates['l2']:.2f}, H1 {s.rates['h1']:.2f}"
        )
        assert all(r["folds"] == 0 for r in rows), name
        # |mu| max approaches the exact value from above, closer on every level
        errors = [r["mu_abs_max_error"] for r in rows]
        assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), (name, errors)
        assert rows[-1]["mu_abs_mean_error"] < 0.01, (name, rows[-1])
    cylinder = studies["cylinder-stretch"]
    assert cylinder.rows[-1]["l2"] < cylinder.rows[0]["l2"] / 10
    assert cylinder.rates["l2"] > 1.5, cylinder.rates

# %%
if comm.rank == 0 and not os.environ.get("QCFEM_DEMO_NO_PICTURES"):
    convergence.plot(
        list(studies.values()),
        out / "convergence_teichmuller_mu.png",
        ("mu_abs_max_error", "mu_abs_mean_error"),
        slopes=(1.0,),
        title="Teichmüller map: relative error of |mu| against h",
    )
    convergence.plot(
        list(studies.values()),
        out / "convergence_teichmuller_map.png",
        ("l2", "h1"),
        title="Teichmüller map: relative map error against h",
    )
    print("pictures in", out)
