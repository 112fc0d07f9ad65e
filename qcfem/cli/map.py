"""``qcfem map SOURCE -o OUTPUT``: a least-squares quasiconformal map (``--method
lsqc``, paper Algorithm 1) or a Teichmüller map by the QC Iteration (``--method
teichmuller``, Algorithm 2; the default without ``--mu``), written as a mesh
with the same vertices and cells as SOURCE.  Runs unchanged under ``mpiexec``.

The options and outputs are checked (:func:`check`) before anything is read.
"""

from __future__ import annotations

import argparse
import logging
import time
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from qcfem.cli.arguments import (
    add_krylov_rtol,
    add_option,
    add_out_of_core,
    add_petsc_option,
    build_options,
    dest,
    given_flags,
    solver_options,
)
from qcfem.cli.common import (
    Progress,
    check_outputs,
    input_arrays,
    load_npy,
    surface,
    write_outputs,
)
from qcfem.errors import InputError, format_indices
from qcfem.options import (
    CONSTRAINTS,
    SMOOTHINGS,
    SOLVER_METHODS,
    IterationOptions,
    ReusePolicy,
    SolverOptions,
)

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

    from qcfem.lsqc.structure import ReferenceStructure
    from qcfem.mesh.parallel_io import XdmfGrid

__all__ = ["MapSettings", "add_parser", "check", "check_options", "run"]

log = logging.getLogger("qcfem")

#: ``--structure`` choices; the first is the default (the source's own angles).
STRUCTURES = ("native", "equiangular", "valence", "valence-paper")


class MapSettings(NamedTuple):
    """The checked options of ``qcfem map``."""

    method: str  #: ``"lsqc"`` or ``"teichmuller"``
    iteration: IterationOptions  #: the QC Iteration's (``teichmuller`` only)
    solver: SolverOptions
    structure: str  #: a name of :data:`STRUCTURES` (``--angles`` overrides)


def _add_inputs(m: argparse.ArgumentParser) -> None:
    m.add_argument(
        "source",
        help="source mesh (.off .obj .ply .stl .vtu .vtk .msh .xdmf); an .xdmf with HDF5 "
        "data is read on every rank (for a cluster)",
    )
    m.add_argument(
        "-o",
        "--output",
        required=True,
        help="mapped mesh (same vertices and cells); .bp (ADIOS2 VTX), and .xdmf of an "
        "HDF5 source, are written from every rank",
    )
    m.add_argument(
        "--target",
        help="mesh with the same vertices and cells whose positions give the prescribed "
        "coordinates (default: SOURCE)",
    )
    m.add_argument(
        "--mu",
        help=".npy complex array, one Beltrami coefficient per cell relative to the edge from "
        "the cell's first to its second vertex (default 0)",
    )
    m.add_argument(
        "--fixed",
        help=".npy bool array (vertices, 3) of prescribed coordinates (default: all "
        "coordinates of boundary vertices)",
    )
    m.add_argument(
        "--angles",
        help=".npy array (cells, 3) (quadrilaterals: (cells, 4)) of target interior angles in "
        "radians: the reference "
        "structure (default: the native angles of SOURCE)",
    )
    m.add_argument(
        "--structure",
        choices=STRUCTURES,
        help="reference conformal structure: the source's own angles (default), equilateral "
        "triangles, or angles from vertex valences (paper Algorithm 5; 'valence' wishes "
        "pi/m at a boundary vertex of m cells, 'valence-paper' the paper's literal 2 pi/m); "
        "--angles overrides",
    )
    m.add_argument("--report", help="write a JSON report of the map")
    m.add_argument(
        "--picture",
        help="PNG of the source and the result coloured by |mu| (needs the plot extra)",
    )
    m.add_argument("--histogram", help="PNG histogram of |mu| per cell (needs matplotlib)")
    m.add_argument(
        "--constraint",
        choices=CONSTRAINTS,
        default="none",
        help="none (default): only the prescribed coordinates; normal: the vertices move "
        "in the surface's tangent planes, for a map of a closed or partly prescribed "
        "surface onto itself (paper Section 4.1, see --eps); area: the map keeps the cell "
        "areas (Section 4.2)",
    )


def _add_iteration(m: argparse.ArgumentParser) -> None:
    """The QC Iteration's flags: :class:`~qcfem.options.IterationOptions`, ``None`` when not
    given (so that :func:`check_options` sees them with ``--method lsqc``)."""
    add_option(
        m,
        IterationOptions,
        "max_iter",
        default=None,
        help="QC Iteration limit, >= 1 (default {default})",
    )
    add_option(
        m,
        IterationOptions,
        "tol",
        default=None,
        help="stop when the estimated remaining relative change of QC, of the map (largest "
        "vertex displacement over twice the largest distance from the centroid) and of |mu| "
        "mean and max over --window iterations is below this; 0 runs all --max-iter "
        "iterations (default {default})",
    )
    add_option(
        m,
        IterationOptions,
        "window",
        default=None,
        help="iterations per window of --tol, >= 1 (default {default})",
    )
    add_option(
        m,
        IterationOptions,
        "clip",
        help="clip the line-search step to [0, 1] (default: any step >= 0 that keeps |mu| < 1)",
    )
    add_option(m, IterationOptions, "area_weighted", help="area-weighted mean of |mu|")
    add_option(
        m,
        IterationOptions,
        "anderson",
        default=None,
        metavar="M",
        help="Anderson acceleration of depth M with full smoothing steps instead of the line "
        "search (5x-10x fewer iterations on simply connected problems; default {default}: "
        "the paper's iteration)",
    )
    add_option(m, IterationOptions, "smoothing", default=None, choices=SMOOTHINGS)
    add_option(m, IterationOptions, "smoothing_length", default=None, metavar="L")
    m.add_argument(
        "--history-file",
        metavar="SERIES",
        help="write every iterate of the QC Iteration (displacement, |mu|, K, folded) as a time "
        "series: SERIES.xdmf (XDMF/HDF5) or SERIES.bp (ADIOS2 VTX), for ParaView",
    )


def _add_solver(m: argparse.ArgumentParser) -> None:
    """The linear solves' flags: :class:`~qcfem.options.SolverOptions`."""
    add_petsc_option(
        m,
        "PETSc option for the linear solver (repeatable), "
        "e.g. pc_factor_mat_solver_type=superlu_dist",
    )
    defaults = SolverOptions()
    add_option(
        m,
        defaults,
        "method",
        flag="--solver",
        choices=SOLVER_METHODS,
        help="{default} (default): keep the last MUMPS factor as the preconditioner of CG "
        "(FGMRES with a constraint), refactorise when it needs more than "
        f"{defaults.reuse.refactor_after} iterations; direct: refactorise on every solve",
    )
    add_krylov_rtol(m, defaults.reuse, "a map")
    add_out_of_core(m)


def add_parser(sub: Any) -> None:
    """Add ``qcfem map`` to the subcommands ``sub``."""
    m = sub.add_parser(
        "map",
        help="map a surface mesh (LSQC or Teichmüller)",
        description="Compute a quasiconformal map of SOURCE with prescribed boundary data.  "
        "The progress lines of the QC Iteration give QC/E: the QC distortion QC_mu(f), "
        "the squared L2 norm of the Beltrami residual f_zbar - mu f_z of the map f for the "
        "current mu, which the least-squares solve minimises (docs/conventions.md), over "
        "the conformal energy E of f (so it does not depend on the units); mu_max and "
        "mu_mean are the largest and mean |mu| over the cells, folds the number of folded "
        "cells.",
    )
    _add_inputs(m)
    add_option(
        m,
        SolverOptions,
        "eps",
        default=None,
        help="normal-constraint regularisation (with --constraint normal), relative to the "
        "mean cell area of SOURCE (the solve uses eps * area / cells, so results do not "
        "depend on the units); positive (default {default})",
    )
    m.add_argument(
        "--method",
        choices=["lsqc", "teichmuller"],
        help="lsqc: one solve for --mu; teichmuller: QC Iteration (default without --mu)",
    )
    _add_iteration(m)
    _add_solver(m)
    m.add_argument("--quiet", action="store_true", help="no progress bar or messages")


# -- options (every rank, before any work) --------------------------------------------------
def check_options(args: argparse.Namespace) -> MapSettings:
    """Check the options of ``qcfem map`` against each other, before any work.

    The values are validated by :class:`~qcfem.options.IterationOptions` and
    :class:`~qcfem.options.SolverOptions`; options left out take their defaults.

    Raises:
        InputError: An option value out of range, or an option that does not
            apply to the chosen method, constraint, solver or structure.
    """
    method = args.method or ("lsqc" if args.mu else "teichmuller")
    if method == "teichmuller" and args.mu:
        raise InputError("--mu goes with --method lsqc (the QC Iteration starts from mu = 0)")
    if method == "lsqc":
        given = given_flags(args, IterationOptions)
        given += ["--history-file"] if args.history_file else []
        if given:
            raise InputError(
                f"{', '.join(given)} {'goes' if len(given) == 1 else 'go'} with --method "
                "teichmuller (the QC Iteration), not with --method lsqc (one solve)"
            )
    iteration = build_options(args, IterationOptions())
    solver = solver_options(args, SolverOptions())
    if solver.method == "direct" and getattr(args, dest(ReusePolicy, "rtol")) is not None:
        raise InputError(
            "--krylov-rtol goes with --solver reuse (--solver direct refactorises every "
            "solve and has no Krylov method)"
        )
    if args.history_file:
        from qcfem.iteration.history import check_history_path

        check_history_path(args.history_file)
    if getattr(args, dest(SolverOptions, "eps")) is not None and args.constraint != "normal":
        raise InputError("--eps goes with --constraint normal (it regularises that constraint)")
    if args.angles and args.structure:
        raise InputError(
            f"--angles and --structure {args.structure} both give the reference structure; "
            "choose one"
        )
    return MapSettings(method, iteration, solver, args.structure or STRUCTURES[0])


# -- inputs (rank 0) ------------------------------------------------------------------------
def _read_target(args: argparse.Namespace, data: Any) -> np.ndarray:
    """The positions of ``--target``, checked to have the vertices and cells of SOURCE."""
    from qcfem.mesh.io import read_surface

    n, m = data.points.shape[0], data.cells.shape[0]
    target = read_surface(args.target)
    if target.points.shape[0] != n:
        raise InputError(
            f"--target {args.target} has {target.points.shape[0]} vertices, "
            f"{args.source} has {n}: they must have the same vertices"
        )
    if target.cells.shape != data.cells.shape:
        raise InputError(
            f"--target {args.target} has {target.cells.shape[0]} cells, {args.source} has "
            f"{m}: they must have the same cells"
        )
    bad = np.flatnonzero(np.any(target.cells != data.cells, axis=1))
    if bad.size:
        raise InputError(
            f"cells {format_indices(bad)} of --target {args.target} differ from those of "
            f"{args.source}: the target must have the same cells in the same order"
        )
    return target.points


def _read_inputs(args: argparse.Namespace, grid: XdmfGrid | None = None) -> dict[str, Any]:
    """SOURCE and the arrays of ``--target``, ``--mu``, ``--fixed``, ``--angles``, checked;
    for an XDMF/HDF5 SOURCE (``grid``), read in parallel, only the arrays."""
    from qcfem.mesh.io import read_surface

    out: dict[str, Any] = {"data": None, "target": None}
    if grid is not None:
        k = 3 if grid.cell_type == "triangle" else 4
        out.update(_read_arrays(args, grid.num_nodes, grid.num_cells, k, grid.cell_type))
        return out
    data = read_surface(args.source)
    out["data"] = data
    if args.target:
        out["target"] = _read_target(args, data)
    n, m = data.points.shape[0], data.cells.shape[0]
    out.update(_read_arrays(args, n, m, data.cells.shape[1], data.cell_type))
    return out


def _read_arrays(
    args: argparse.Namespace, n: int, m: int, k: int, cell_type: str | None
) -> dict[str, Any]:
    """The arrays of ``--mu``, ``--fixed`` and ``--angles`` for ``n`` vertices and ``m``
    cells of ``k`` corners, checked."""
    out: dict[str, Any] = {"mu": None, "fixed": None, "angles": None}
    if args.mu:
        mu = load_npy(args.mu, "--mu")
        if mu.shape != (m,) or not np.issubdtype(mu.dtype, np.number):
            raise InputError(
                f"--mu {args.mu} must hold one number per cell ({m}), got {mu.dtype} {mu.shape}"
            )
        out["mu"] = mu.astype(np.complex128)
    if args.fixed:
        fixed = load_npy(args.fixed, "--fixed")
        if fixed.dtype != bool or fixed.shape not in ((n, 3), (n,)):
            raise InputError(
                f"--fixed {args.fixed} must be a boolean array of shape ({n}, 3), "
                f"got {fixed.dtype} {fixed.shape}"
            )
        out["fixed"] = fixed
    if args.angles:
        angles = load_npy(args.angles, "--angles")
        if angles.shape != (m, k):
            raise InputError(
                f"--angles {args.angles} must have shape ({m}, {k}) (one angle per corner of "
                f"each {cell_type}), got {angles.shape}"
            )
        out["angles"] = angles.astype(np.float64)
    return out


# -- the map --------------------------------------------------------------------------------
def _structure(args: argparse.Namespace, name: str, angles: Any) -> ReferenceStructure:
    """The reference structure of ``--angles`` or of ``--structure`` ``name``."""
    from qcfem.lsqc.structure import (
        AngleStructure,
        EquiangularStructure,
        NativeStructure,
        ValenceStructure,
    )

    if args.angles:
        return AngleStructure(angles, name="angles")
    if name == "valence-paper":
        return ValenceStructure(paper_boundary=True)
    return {
        "native": NativeStructure,
        "equiangular": EquiangularStructure,
        "valence": ValenceStructure,
    }[name]()


def _compute(
    args: argparse.Namespace,
    settings: MapSettings,
    inputs: dict[str, Any],
    mesh: Any,
    structure: ReferenceStructure,
    comm: MPI.Comm,
    gather: bool | None = None,
) -> Any:
    """The LSQC or Teichmüller map of the distributed surface ``mesh`` (gathered on rank
    0 if ``gather``; default: if ``mesh`` was read there)."""
    from qcfem import api

    common: dict[str, Any] = dict(
        target=inputs.get("target"),
        fixed=inputs.get("fixed"),
        constraint=args.constraint,
        structure=structure,
        solver=settings.solver,
        gather=gather,
    )
    if settings.method == "lsqc":
        mu = inputs.get("mu") if comm.rank == 0 else None
        return api.lsqc_map(mesh, mu=mu, **common)
    progress = Progress(settings.iteration.max_iter, enabled=comm.rank == 0 and not args.quiet)
    try:
        return api.teichmuller_map(
            mesh,
            iteration=settings.iteration,
            callback=progress,
            history_file=args.history_file,
            **common,
        )
    finally:
        progress.close()


def check(args: argparse.Namespace, comm: MPI.Comm) -> MapSettings:
    """The options (:func:`check_options`) and the output paths
    (:func:`~qcfem.cli.common.check_outputs`, rank 0), before anything is read.

    Raises:
        InputError: Options or outputs a user can correct.
    """
    from qcfem.parallel import run_on_root

    settings = check_options(args)
    run_on_root(comm, check_outputs, args)
    return settings


def run(args: argparse.Namespace, comm: MPI.Comm, settings: MapSettings) -> None:
    """Run ``qcfem map`` with the :func:`check` ed ``settings``: read on rank 0 (an
    XDMF/HDF5 file on every rank), map, write (``.xdmf`` of a distributed input and
    ``.bp`` from every rank, the rest from rank 0).

    Raises:
        InputError: Inputs a user can correct.
    """
    from qcfem import api
    from qcfem.mesh.parallel_io import is_parallel_file, read_distributed, xdmf_grid
    from qcfem.parallel import run_on_root

    t0 = time.perf_counter()
    grid = xdmf_grid(args.source) if is_parallel_file(args.source) else None
    if grid is not None and (args.target or args.fixed):  # XDMF/HDF5: read on every rank
        raise InputError(
            f"{'--target' if args.target else '--fixed'} needs {args.source} read on rank 0, "
            "in its vertex order; an XDMF file with HDF5 data is read in parallel, without "
            "one (give boundary data through qcfem.fenicsx, or convert SOURCE to .vtu)"
        )
    inputs = run_on_root(comm, _read_inputs, args, grid) or {}
    data = inputs.get("data")
    mesh = read_distributed(args.source, comm) if grid else surface(args, data, comm)
    for note in mesh.summary.get("notes", []):
        log.info(note)
    structure = _structure(args, settings.structure, inputs.get("angles"))
    pictures = bool(args.picture or args.histogram)
    result = _compute(args, settings, inputs, mesh, structure, comm, pictures or None)
    source = source_mu = None
    if pictures:  # |mu| of the source itself, for comparison
        source = input_arrays(mesh, data)
        image = source.points if source is not None else None
        source_mu = api.beltrami_coefficient(mesh, image=image, structure=structure)
    seconds = time.perf_counter() - t0
    report = {**result.report.as_dict(), "seconds": seconds}
    report.update(source=args.source, output=args.output)
    write_outputs(args, mesh, source, result, report, source_mu)
    log.info(result.report.summary(args.source, args.output, seconds))
