"""``qcfem remesh INPUT -o OUTPUT``: better cells with the same connectivity, by
a quasiconformal map of the surface onto itself (paper Section 6.2,
:func:`qcfem.remesh`).

The options are those of :class:`~qcfem.options.RemeshOptions`, with its QC
Iteration (:data:`~qcfem.options.REMESH_ITERATION`) and linear solves
(:data:`~qcfem.options.REMESH_SOLVER`); they are checked before anything is read.
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Any

from qcfem.cli.arguments import (
    add_krylov_rtol,
    add_option,
    add_out_of_core,
    add_petsc_option,
    build_options,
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
from qcfem.errors import InputError
from qcfem.options import (
    CORNER_ANGLE,
    REMESH_CONSTRAINTS,
    REMESH_ITERATION,
    REMESH_PROJECTIONS,
    REMESH_SLIDES,
    REMESH_SOLVER,
    REMESH_STRUCTURES,
    STRAIGHT_ANGLE,
    RemeshOptions,
)

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

__all__ = ["add_parser", "check", "check_options", "run"]

log = logging.getLogger("qcfem")


def _slide_mode(value: str) -> str:
    """``--slide-boundary``'s value: one of :data:`qcfem.options.REMESH_SLIDES` (the flag
    alone, ``all``, takes no value: before INPUT it would take INPUT's name)."""
    if value not in REMESH_SLIDES:
        raise argparse.ArgumentTypeError(
            f"{value!r} is not one of {', '.join(REMESH_SLIDES)} (the flag alone means "
            "'all': write --slide-boundary all before INPUT, or the flag after it)"
        )
    return value


def _add_remesh_options(r: argparse.ArgumentParser) -> None:
    """The flags of :class:`~qcfem.options.RemeshOptions` and its QC Iteration."""
    add_option(
        r,
        RemeshOptions,
        "structure",
        choices=REMESH_STRUCTURES,
        help="ideal cell shapes: '{default}' (default) blends paper Algorithm 5's valence "
        "angles with the input's own until the smallest angle does not get worse",
    )
    r.add_argument(
        "--angles", help=".npy (cells, 3) or (cells, 4) target angles in radians (overrides)"
    )
    add_option(
        r,
        RemeshOptions,
        "constraint",
        choices=REMESH_CONSTRAINTS,
        help="{default} (default): the vertices stay on the surface (paper Section 4.1); "
        "area: the cells keep their areas instead (Section 4.2)",
    )
    add_option(r, REMESH_ITERATION, "max_iter", help="QC Iteration limit (default {default})")
    add_option(r, REMESH_ITERATION, "tol", help="QC Iteration stop rule (see map)")
    add_option(
        r,
        RemeshOptions,
        "project",
        flag="--no-project",
        help="do not project the interior vertices onto the input surface",
    )
    add_option(
        r,
        RemeshOptions,
        "slide_boundary",
        type=_slide_mode,
        nargs="?",
        const="all",
        metavar="WHICH",
        help="which boundary vertices slide along the boundary (normal constraint): "
        "'{default}' (default), those where it is straight (turning by at most "
        f"{STRAIGHT_ANGLE:g} degrees), so the outline stays the input's; 'all' (the flag "
        f"alone), all but the corners (turning by more than {CORNER_ANGLE:g} degrees), "
        "kept fixed at a blend where sliding is not acceptable; 'none'",
    )
    add_option(
        r,
        RemeshOptions,
        "projection",
        choices=REMESH_PROJECTIONS,
        help="where the moved vertices end: 'smooth', on the smooth (Phong) surface through "
        "the input's vertices, flat at creases (what a PDE solve on a curved surface sees), "
        "or 'flat', on the input's triangles; '{default}' (default): smooth under the normal "
        "constraint, else flat",
    )
    add_option(
        r,
        RemeshOptions,
        "crease_angle",
        metavar="DEG",
        help="keep the vertices of sharp creases on them (fixed in the map, then slid along "
        "them): connected edges whose cells' normals are more than DEG degrees apart, at "
        "least 6 of them and 0.3 of the surface's size long (default {default}; 180: none)",
    )
    add_option(
        r,
        RemeshOptions,
        "finish",
        flag="--no-finish",
        help="return the map's result without the finishing passes (tangential smoothing and "
        "accept-if-better moves of the worst vertices, qcfem.remeshing.polish)",
    )


def add_parser(sub: Any) -> None:
    """Add ``qcfem remesh`` to the subcommands ``sub``."""
    r = sub.add_parser(
        "remesh",
        help="better cells, same connectivity: a quasiconformal map of a surface onto itself",
        description="Move the vertices of INPUT along its surface so that the cells approach "
        "an ideal shape (paper Section 6.2); connectivity, boundary vertices and sharp creases "
        "are kept.",
    )
    r.add_argument(
        "source",
        metavar="INPUT",
        help="triangle or quadrilateral mesh (.off .obj .ply .stl .vtu .vtk .msh .xdmf); an "
        ".xdmf with HDF5 data is read on every rank (for a cluster)",
    )
    r.add_argument(
        "-o",
        "--output",
        required=True,
        help="remeshed mesh (same vertices, cells); .bp (ADIOS2 VTX), and .xdmf of an HDF5 "
        "input, are written from every rank",
    )
    r.add_argument(
        "--merge-vertices",
        action="store_true",
        help="join the vertices at exactly the same position first (a triangle soup, "
        "duplicated seam vertices; .stl always is): the output has the joined numbering",
    )
    _add_remesh_options(r)
    add_krylov_rtol(r, REMESH_SOLVER.reuse, "remeshing, whose result is measured in degrees")
    add_petsc_option(r, "PETSc option for the linear solver (repeatable), as for map")
    add_out_of_core(r)
    r.add_argument("--report", help="write a JSON report")
    r.add_argument(
        "--picture",
        help="PNG of input and output coloured by the smallest angle of each cell, and "
        "below by |mu| (needs the plot extra)",
    )
    r.add_argument(
        "--histogram", help="PNG histograms of |mu| and of the angles, input against output"
    )
    r.add_argument("--quiet", action="store_true", help="no progress or messages")


def check_options(args: argparse.Namespace) -> RemeshOptions:
    """The :class:`~qcfem.options.RemeshOptions` of the parsed flags, before any work.

    Raises:
        InputError: An option value out of range, naming its flag.
    """
    iteration = build_options(args, REMESH_ITERATION)
    solver = solver_options(args, REMESH_SOLVER)
    return build_options(args, RemeshOptions(), iteration=iteration, solver=solver)


def check(args: argparse.Namespace, comm: MPI.Comm) -> RemeshOptions:
    """The options (:func:`check_options`) and the output paths
    (:func:`~qcfem.cli.common.check_outputs`, rank 0), before anything is read.

    Raises:
        InputError: Options or outputs a user can correct.
    """
    from qcfem.parallel import run_on_root

    options = check_options(args)
    if args.merge_vertices and _read_on_every_rank(args.source):
        raise InputError(
            f"--merge-vertices: {args.source} is read on every rank (XDMF with HDF5 data); "
            "join its vertices before (qcfem.merge_coincident_vertices)"
        )
    run_on_root(comm, check_outputs, args)
    return options


def _read_on_every_rank(path: str) -> bool:
    """Whether ``path`` is an XDMF file with HDF5 data (read without importing dolfinx
    for any other file)."""
    if not path.lower().endswith(".xdmf"):
        return False
    from qcfem.mesh.parallel_io import is_parallel_file

    return is_parallel_file(path)


def run(args: argparse.Namespace, comm: MPI.Comm, options: RemeshOptions) -> None:
    """Run ``qcfem remesh`` with the :func:`check` ed ``options``: read on rank 0 (an
    XDMF/HDF5 file on every rank), remesh, write (``.xdmf`` of a distributed input and
    ``.bp`` from every rank, the rest from rank 0).

    Raises:
        InputError: Inputs a user can correct.
    """
    from qcfem.lsqc.structure import AngleStructure
    from qcfem.mesh.io import SurfaceData, merge_coincident_vertices, read_surface
    from qcfem.mesh.parallel_io import is_parallel_file, read_distributed
    from qcfem.parallel import run_on_root
    from qcfem.remeshing.driver import remesh

    def read() -> dict[str, Any]:
        data = None if distributed else read_surface(args.source)
        merged = 0
        if data is not None and args.merge_vertices:
            points, cells, _ = merge_coincident_vertices(data.points, data.cells)
            merged = data.points.shape[0] - points.shape[0]
            data = SurfaceData(points, cells, data.cell_type)
        angles = load_npy(args.angles, "--angles") if args.angles else None
        return {"data": data, "angles": angles, "merged": merged}

    distributed = is_parallel_file(args.source)  # XDMF/HDF5: read on every rank
    inputs = run_on_root(comm, read) or {}
    data = inputs.get("data")
    if args.merge_vertices:
        log.info("joined %d vertices at the same position as another", inputs.get("merged", 0))
    mesh = read_distributed(args.source, comm) if distributed else surface(args, data, comm)
    for note in mesh.summary.get("notes", []):  # reoriented cells, overlaps, ... (as map)
        log.info(note)
    structure = AngleStructure(inputs.get("angles"), name="angles") if args.angles else None
    progress = Progress(options.iteration.max_iter, enabled=comm.rank == 0 and not args.quiet)
    pictures = bool(args.picture or args.histogram)
    gather = True if pictures else None  # the pictures ask for it
    try:
        result = remesh(
            mesh, options=options, structure=structure, callback=progress, gather=gather
        )
    finally:
        progress.close()
    report = dict(result.report.as_dict(), source=args.source, output=args.output)
    if args.merge_vertices:
        report["merged_vertices"] = inputs.get("merged", 0)
    source = input_arrays(mesh, data) if pictures else None
    write_outputs(args, mesh, source, result, report, result.input_mu)
    log.info(result.report.summary(args.source, args.output))
    if result.report.worse_than_input:  # an explicit structure can do this; say so, even --quiet
        before = result.report.input_angles.min_angle_deg
        after = result.report.accepted.output.angles.min_angle_deg
        log.warning(
            "%s: the smallest angle is worse than the input's (%.2f -> %.2f deg) with the "
            "structure %s; --structure auto is never worse than the input",
            args.output,
            before,
            after,
            result.report.structure,
        )
