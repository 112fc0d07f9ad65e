# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Fig. 22: `|mu|` max, `|mu|` mean and QC per iteration
#
# The paper's Figure 22: for a cross-section of its experiments, `|mu|_inf`
# and `|mu|_avg` at the end of each iteration of the QC Iteration (they
# become near-equal when a Teichmüller map is approximated well) and the
# quasiconformal distortion `QC_mu(f)` (the line search, Section 5.4, makes it
# non-increasing).  The paper finds genus-0 surfaces with boundary very well
# approximated, and remeshings relatively far from the Teichmüller criterion,
# with only a handful of cells at the maximum.
#
# The rows here, each from the report's per-iteration `history`:
#
# 1. the planar fold (Figs. 2, 17): the unit square onto a C-shaped sector;
# 2. the torus with boundary (Figs. 10, 13, 16);
# 3. the face (Fig. 6) from the equi-angular structure, normal against area
#    constraint (the paper's row 4);
# 4. the kitten (Fig. 20), equi-angular against Algorithm 5 structures under
#    the normal constraint (rows 5 and 6);
# 5. the double torus (Fig. 21) under the area against the normal constraint
#    (row 7).
#
# Every run uses `tol = 0` (all iterations, no early stop) so that the curves
# show the whole run.  Quick mode runs 12 iterations per run.

# %%
import _support
import numpy as np

import qcfem
from qcfem import examples

comm, fast, out, pictures = _support.settings(__file__)
n = 12 if fast else 150


def read(name: str) -> qcfem.SurfaceMesh:
    """A shipped mesh, read on rank 0 and distributed."""
    points = cells = None
    if comm.rank == 0:
        data = qcfem.read_surface(examples.data_mesh(name))
        points, cells = data.points, data.cells
    return qcfem.create_surface_mesh(points, cells, comm, name=name)


def run(label: str, surface, **kwargs) -> tuple[str, list[dict]]:
    """The QC Iteration for ``n`` iterations; its summary line and history."""
    # the paper's iteration (Algorithm 4 and the line search, whose QC decreases);
    # qcfem's default takes full steps of a smoothing at a length scale instead
    result = qcfem.teichmuller_map(surface, max_iter=n, tol=0.0, smoothing="edge", **kwargs)
    _support.summary(label, result.report, comm)
    slug = "".join(c if c.isalnum() else "_" for c in label.lower()).strip("_")
    result.save(out / f"history_{slug}.vtu")  # collective: rank 0 writes
    return label, result.report["history"]


# %%
rows = {}
points, cells, target = examples.sector(16)
rows["planar fold (Fig. 17)"] = [
    run("sector", qcfem.create_surface_mesh(points, cells, comm), target=target)
]

torus = read("torus-with-boundary.off")
target = None
if comm.rank == 0:
    p = torus.source.points
    b = torus.boundary_vertices
    c = p[b].mean(axis=0)
    target = p.copy()
    target[b] = c + (p[b] - c) * [1.6, 1.0, 0.6] + [0.0, 1.0, 0.0]
rows["torus with boundary (Fig. 16)"] = [run("torus with boundary", torus, target=target)]

face = read("gpp-face.obj")
equi = qcfem.EquiangularStructure()
rows["face, equi-angular (Fig. 6)"] = [
    run(f"face, {c} constraint", face, structure=equi, constraint=c) for c in ("normal", "area")
]

kitten = read("kitten-18-holes.off")
rows["kitten, normal constraint (Fig. 20)"] = [
    run(f"kitten, {name}, normal constraint", kitten, structure=s, constraint="normal")
    for name, s in (("equi-angular", equi), ("Algorithm 5", qcfem.ValenceStructure()))
]

double = read("double-torus-femus.off")
rows["double torus, Algorithm 5 (Fig. 21)"] = [
    run(f"double torus, {c} constraint", double, structure=qcfem.ValenceStructure(), constraint=c)
    for c in ("area", "normal")
]

# %% [markdown]
# What the curves show: QC decreases at every iteration of the unconstrained
# runs (the line search).  Under the normal constraint it may rise by a few
# parts in a million: the solve minimises QC plus the constraint's
# regularisation (`eps`), not QC alone (measured on the kitten, whose map
# keeps a folded cell: 42 rises of at most 2e-6 relative).  `|mu|` max and
# mean approach each other closely on the simply connected planar fold
# (within 2%), less so on the multiply connected surfaces and the
# remeshings, where a few cells keep the maximum.

# %%
if comm.rank == 0:
    gaps = {}
    for runs in rows.values():
        for label, history in runs:
            qc = np.array([h["qc"] for h in history])
            rise = float(np.max(np.diff(qc) / qc[:-1], initial=0.0))
            # the line search: QC never increases without a constraint (up to
            # round-off), by at most a few parts in a million with one
            assert rise <= (1e-9 if "constraint" not in label else 1e-4), (label, rise)
            last = history[-1]
            gaps[label] = last["mu_abs_max"] / last["mu_abs_mean"] - 1
            print(
                f"{label:34s} |mu| max over mean - 1 at the end: {gaps[label]:.3f}; "
                f"largest relative rise of QC {rise:.1e}"
            )
    if not fast:
        assert gaps["sector"] < 0.05
        assert gaps["sector"] < min(v for k, v in gaps.items() if k.startswith("kitten"))

# %%
if comm.rank == 0 and pictures:
    for i, (title, runs) in enumerate(rows.items()):
        _support.history_plot(out / f"history_{i + 1}.png", runs, f"Fig. 22: {title}")
    print("pictures in", out)
