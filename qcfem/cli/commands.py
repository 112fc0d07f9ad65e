"""The ``qcfem`` command line.

``qcfem map SOURCE -o OUTPUT`` computes a least-squares quasiconformal map
(``--method lsqc``) or a Teichmüller map by the QC Iteration (``--method
teichmuller``, the default without ``--mu``) and writes the mapped mesh with
the same vertices and cells as SOURCE.  Runs unchanged under ``mpiexec``.

Errors a user can cause print one line on stderr and exit with status 2; no
output file is left behind.  Options are checked (:func:`check_options`)
before anything is read or computed, and ``qcfem --help`` and ``qcfem
--version`` load neither MPI nor dolfinx.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qcfem import __version__
from qcfem.errors import InputError, QcfemError, format_indices

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

log = logging.getLogger("qcfem")

#: qcfem.remeshing.driver.REMESH_MAX_ITER, without importing dolfinx for --help (a test checks it).
_REMESH_MAX_ITER = 20

#: The Krylov tolerances of the reuse solver: qcfem.lsqc.linear.ReusePolicy().rtol for a map
#: and qcfem.remeshing.driver.REMESH_REUSE.rtol for remeshing (repeated for --help; a test checks).
_MAP_RTOL = 1e-10
_REMESH_RTOL = 1e-6


def _add_krylov_rtol(parser: argparse.ArgumentParser, default: float, what: str) -> None:
    parser.add_argument(
        "--krylov-rtol",
        type=float,
        default=None,
        metavar="RTOL",
        help="tolerance of the reuse solver's Krylov method, relative to the identity map's "
        f"residual (default {default:g} for {what}); the residual check of every solve "
        "stays in force",
    )


def _add_solver_memory_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out-of-core",
        action="store_true",
        help="keep the MUMPS factor on disk (in $MUMPS_OOC_TMPDIR, else /tmp) instead of in "
        "memory: a third less peak memory for large meshes, the map about 15%% slower",
    )


def _check_krylov_rtol(rtol: float | None) -> None:
    if rtol is not None and not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise InputError(f"--krylov-rtol must be in (0, 1), got {rtol}")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qcfem",
        description="Quasiconformal and Teichmüller maps of surface meshes (FEniCSx).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    m = sub.add_parser(
        "map",
        help="map a surface mesh (LSQC or Teichmüller)",
        description="Compute a quasiconformal map of SOURCE with prescribed boundary data.",
    )
    m.add_argument("source", help="source mesh (.off .obj .ply .stl .vtu .vtk .msh .xdmf)")
    m.add_argument("-o", "--output", required=True, help="mapped mesh (same vertices and cells)")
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
        choices=["native", "equiangular", "valence", "valence-paper"],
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
    m.add_argument("--constraint", choices=["none", "normal", "area"], default="none")
    m.add_argument(
        "--eps",
        type=float,
        help="normal-constraint regularisation (with --constraint normal), relative to the "
        "mean cell area of SOURCE (the solve uses eps * area / cells, so results do not "
        "depend on the units); positive (default 1e-3)",
    )
    m.add_argument(
        "--method",
        choices=["lsqc", "teichmuller"],
        help="lsqc: one solve for --mu; teichmuller: QC Iteration (default without --mu)",
    )
    m.add_argument("--max-iter", type=int, help="QC Iteration limit, >= 1 (default 200)")
    m.add_argument(
        "--tol",
        type=float,
        help="stop when the estimated remaining relative change of QC, of the map (largest "
        "vertex displacement over twice the largest distance from the centroid) and of |mu| "
        "mean and max over "
        "--window iterations is below this; 0 runs all --max-iter iterations (default 5e-3)",
    )
    m.add_argument("--window", type=int, help="iterations per window of --tol, >= 1 (default 5)")
    m.add_argument(
        "--clip",
        action="store_true",
        help="clip the line-search step to [0, 1] (default: any step >= 0 that keeps |mu| < 1)",
    )
    m.add_argument("--area-weighted", action="store_true", help="area-weighted mean of |mu|")
    m.add_argument(
        "--anderson",
        type=int,
        default=None,
        metavar="M",
        help="Anderson acceleration of depth M with full smoothing steps instead of the line "
        "search (5x-10x fewer iterations on simply connected problems; default 0: the paper's "
        "iteration)",
    )
    m.add_argument(
        "--history-file",
        metavar="SERIES",
        help="write every iterate of the QC Iteration (displacement, |mu|, K, folded) as a time "
        "series: SERIES.xdmf (XDMF/HDF5) or SERIES.bp (ADIOS2 VTX), for ParaView",
    )
    m.add_argument(
        "--petsc-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="PETSc option for the linear solver (repeatable), "
        "e.g. pc_factor_mat_solver_type=superlu_dist",
    )
    m.add_argument(
        "--solver",
        choices=["reuse", "direct"],
        default="reuse",
        help="reuse (default): keep the last MUMPS factor as the preconditioner of CG "
        "(FGMRES with a constraint), refactorise when it needs more than 6 iterations; "
        "direct: refactorise on every solve",
    )
    _add_krylov_rtol(m, _MAP_RTOL, "a map")
    _add_solver_memory_options(m)
    m.add_argument("--quiet", action="store_true", help="no progress bar or messages")

    r = sub.add_parser(
        "remesh",
        help="better cells, same connectivity: a quasiconformal map of a surface onto itself",
        description="Move the vertices of INPUT along its surface so that the cells approach "
        "an ideal shape (paper Section 6.2); connectivity and boundary vertices are kept.",
    )
    r.add_argument("source", metavar="INPUT", help="triangle mesh (.off .obj .ply .stl .vtu ...)")
    r.add_argument("-o", "--output", required=True, help="remeshed mesh (same vertices, cells)")
    r.add_argument(
        "--structure",
        choices=["auto", "valence", "equiangular", "native"],
        default="auto",
        help="ideal cell shapes: 'auto' (default) blends paper Algorithm 5's valence angles "
        "with the input's own until the smallest angle does not get worse",
    )
    r.add_argument(
        "--angles", help=".npy (cells, 3) or (cells, 4) target angles in radians (overrides)"
    )
    r.add_argument("--constraint", choices=["normal", "area"], default="normal")
    r.add_argument(
        "--max-iter",
        type=int,
        default=_REMESH_MAX_ITER,
        help=f"QC Iteration limit (default {_REMESH_MAX_ITER})",
    )
    r.add_argument("--tol", type=float, default=5e-3, help="QC Iteration stop rule (see map)")
    r.add_argument(
        "--no-project",
        action="store_true",
        help="do not project the interior vertices onto the input surface",
    )
    r.add_argument(
        "--slide-boundary",
        action="store_true",
        help="let boundary vertices slide along their boundary loop (corners stay; normal "
        "constraint)",
    )
    r.add_argument(
        "--no-finish",
        action="store_true",
        help="return the map's result without the finishing passes (tangential smoothing and "
        "accept-if-better moves of the worst vertices, qcfem.remeshing.polish)",
    )
    _add_krylov_rtol(r, _REMESH_RTOL, "remeshing, whose result is measured in degrees")
    r.add_argument(
        "--petsc-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="PETSc option for the linear solver (repeatable), as for map",
    )
    _add_solver_memory_options(r)
    r.add_argument("--report", help="write a JSON report")
    r.add_argument("--picture", help="PNG of input and output coloured by |mu|")
    r.add_argument(
        "--histogram", help="PNG histograms of |mu| and of the angles, input against output"
    )
    r.add_argument("--quiet", action="store_true", help="no progress or messages")

    i = sub.add_parser("info", help="validate a mesh and print its topology")
    i.add_argument("source")

    from qcfem.examples import DATA_MESHES, DEFAULT_SIZE, EXAMPLES, GMSH_EXAMPLES

    e = sub.add_parser(
        "example",
        help="write a built-in example (source and target meshes) or a shipped real mesh",
        description="Write NAME.vtu and NAME-target.vtu for a built-in example, or NAME.vtu "
        "for a real mesh of data/meshes (origins and licences in its SOURCES.md).  With "
        "--size, the example is meshed by gmsh with that edge length.",
    )
    names = sorted(set(EXAMPLES) | set(GMSH_EXAMPLES))
    e.add_argument(
        "name",
        choices=names + sorted(DATA_MESHES),
        metavar="NAME",
        help=f"built-in: {', '.join(names)}; real meshes: {', '.join(DATA_MESHES)}",
    )
    e.add_argument("-o", "--output-dir", default=".", help="folder for NAME.vtu, NAME-target.vtu")
    e.add_argument(
        "--size",
        type=float,
        help=f"mesh the example with gmsh, edges of about this length ({', '.join(GMSH_EXAMPLES)}; "
        f"default {DEFAULT_SIZE} for {', '.join(sorted(set(GMSH_EXAMPLES) - set(EXAMPLES)))}, "
        "which only gmsh makes)",
    )
    _add_convergence_parser(sub)
    return parser


def _add_convergence_parser(sub) -> None:
    """``qcfem convergence PROBLEM --sizes H [H ...] [-o TABLE]``.

    The study is :mod:`qcfem.examples.refinement`.
    """
    from qcfem.examples.refinement import PROBLEMS

    c = sub.add_parser(
        "convergence",
        help="run a problem with a known exact map over mesh sizes and tabulate the errors",
        description="Refinement study (qcfem.examples.refinement.study): mesh the problem "
        "with gmsh at each size, compute its map, and print (and write, .json or .csv) the "
        "relative L2 and H1 errors, |mu| mean/max, folds, iterations and seconds per level, "
        "with the observed rates.  Problems: "
        + "; ".join(f"{name}: {p.description}" for name, p in PROBLEMS.items()),
    )
    c.add_argument("problem", choices=sorted(PROBLEMS), metavar="PROBLEM", help="problem name")
    c.add_argument(
        "--sizes", type=float, nargs="+", required=True, help="gmsh mesh sizes, coarse to fine"
    )
    c.add_argument("-o", "--output", help="table file (.json with the rates, or .csv)")
    c.add_argument("--quiet", action="store_true", help="print the table only")


# -- option checks (every rank, before any work) --------------------------------------------
#: Options of the QC Iteration only, and their defaults.
_ITERATION_DEFAULTS = {"max_iter": 200, "tol": 5e-3, "window": 5, "anderson": 0}
_DEFAULT_EPS = 1e-3  # qcfem.lsqc.problem.DEFAULT_EPS, repeated here so --help needs no dolfinx


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_options(args: argparse.Namespace) -> None:
    """Check the options of ``qcfem map`` against each other, before any work.

    Fills in the defaults of the options left out (``method``, the QC
    Iteration's ``max_iter``, ``tol``, ``window``, ``eps``, ``structure``).

    Raises:
        InputError: An option value out of range, or an option that does not
            apply to the chosen method, constraint or structure.
    """
    method = args.method or ("lsqc" if args.mu else "teichmuller")
    if method == "teichmuller" and args.mu:
        raise InputError("--mu goes with --method lsqc (the QC Iteration starts from mu = 0)")
    if method == "lsqc":
        given = [_flag(k) for k in _ITERATION_DEFAULTS if getattr(args, k) is not None]
        given += [_flag(k) for k in ("clip", "area_weighted") if getattr(args, k)]
        given += ["--history-file"] if args.history_file else []
        if given:
            raise InputError(
                f"{', '.join(given)} {'goes' if len(given) == 1 else 'go'} with --method "
                "teichmuller (the QC Iteration), not with --method lsqc (one solve)"
            )
    if args.max_iter is not None and args.max_iter < 1:
        raise InputError(f"--max-iter must be at least 1, got {args.max_iter}")
    _check_krylov_rtol(args.krylov_rtol)
    if args.solver == "direct" and args.krylov_rtol is not None:
        raise InputError(
            "--krylov-rtol goes with --solver reuse (--solver direct refactorises every "
            "solve and has no Krylov method)"
        )
    if args.history_file:
        from qcfem.iteration.history import check_history_path

        check_history_path(args.history_file)
    if args.window is not None and args.window < 1:
        raise InputError(f"--window must be at least 1, got {args.window}")
    if args.anderson is not None and args.anderson < 0:
        raise InputError(f"--anderson must be >= 0, got {args.anderson}")
    if args.tol is not None and not (np.isfinite(args.tol) and args.tol >= 0):
        raise InputError(
            f"--tol must be a finite number >= 0 (0: run all --max-iter), got {args.tol}"
        )
    if args.eps is not None:
        if args.constraint != "normal":
            raise InputError("--eps goes with --constraint normal (it regularises that constraint)")
        if not (np.isfinite(args.eps) and args.eps > 0):
            raise InputError(
                f"--eps must be a positive number (relative to the mean cell area), got {args.eps}"
            )
    if args.angles and args.structure:
        raise InputError(
            f"--angles and --structure {args.structure} both give the reference structure; "
            "choose one"
        )
    args.method = method
    for key, value in _ITERATION_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.eps = _DEFAULT_EPS if args.eps is None else args.eps
    args.krylov_rtol = _MAP_RTOL if args.krylov_rtol is None else args.krylov_rtol
    args.structure = args.structure or "native"


# -- input checks (rank 0) ------------------------------------------------------------------
def _read_inputs(args: argparse.Namespace) -> dict:
    from qcfem.mesh.io import read_surface

    data = read_surface(args.source)
    n, m = data.points.shape[0], data.cells.shape[0]
    out = {"data": data, "target": None, "mu": None, "fixed": None, "angles": None}
    if args.target:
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
        out["target"] = target.points
    if args.mu:
        mu = _load_npy(args.mu, "--mu")
        if mu.shape != (m,) or not np.issubdtype(mu.dtype, np.number):
            raise InputError(
                f"--mu {args.mu} must hold one number per cell ({m}), got {mu.dtype} {mu.shape}"
            )
        out["mu"] = mu.astype(np.complex128)
    if args.fixed:
        fixed = _load_npy(args.fixed, "--fixed")
        if fixed.dtype != bool or fixed.shape not in ((n, 3), (n,)):
            raise InputError(
                f"--fixed {args.fixed} must be a boolean array of shape ({n}, 3), "
                f"got {fixed.dtype} {fixed.shape}"
            )
        out["fixed"] = fixed
    if args.angles:
        angles = _load_npy(args.angles, "--angles")
        k = data.cells.shape[1]
        if angles.shape != (m, k):
            raise InputError(
                f"--angles {args.angles} must have shape ({m}, {k}) (one angle per corner of "
                f"each {data.cell_type}), got {angles.shape}"
            )
        out["angles"] = angles.astype(np.float64)
    return out


def _load_npy(path: str, option: str) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{option} {path}: cannot read a .npy array ({exc})") from exc


def _petsc_options(pairs: list[str], out_of_core: bool = False) -> dict | None:
    if not pairs and not out_of_core:
        return None
    from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS, OUT_OF_CORE_OPTIONS

    options = dict(DEFAULT_PETSC_OPTIONS)
    if out_of_core:
        options.update(OUT_OF_CORE_OPTIONS)
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not key:
            raise InputError(f"--petsc-option {pair!r}: expected KEY=VALUE")
        options[key.lstrip("-")] = value if sep else ""
    return options


def sidecar_path(output: str | os.PathLike) -> Path:
    """The ``.npz`` written next to an output mesh whose format holds no cell data.

    ``x.off`` -> ``x.npz``: arrays ``mu`` (complex), the cell data ``mu_re``,
    ``mu_im``, ``mu_abs``, ``K``, ``stretch`` and the point data ``source``,
    ``displacement`` of :func:`qcfem.post.output.map_fields`.
    """
    return Path(output).with_suffix(".npz")


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an ``.npz`` of ``arrays`` atomically."""
    from qcfem.mesh.io import atomic_write

    def dump(tmp: Path) -> None:
        with open(tmp, "wb") as stream:
            np.savez(stream, **arrays)

    try:
        atomic_write(path, dump)
    except OSError as exc:
        raise InputError(f"could not write {path}: {exc}") from None


def _check_outputs(args: argparse.Namespace) -> None:
    """Fail before computing when an output cannot be written (rank 0)."""
    from qcfem.mesh.io import holds_data

    if not holds_data(args.output):
        log.warning(
            "-o %s: %s files hold no cell data; mu, |mu|, K and the other arrays go to %s "
            "(use .vtu, .vtk, .xdmf or .msh to have them in the mesh file)",
            args.output,
            Path(args.output).suffix[1:].upper(),
            sidecar_path(args.output),
        )
    outputs = [("-o", args.output), ("--report", args.report)]
    outputs += [("--picture", args.picture), ("--histogram", args.histogram)]
    outputs += [("--history-file", getattr(args, "history_file", None))]
    for option, path in outputs:
        if path is None:
            continue
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise InputError(f"{option} {path}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{option} {path}: the folder {folder} is not writable")


def _write_json(path: str, data: dict) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    from qcfem.mesh.io import atomic_write

    def dump(tmp: Path) -> None:
        tmp.write_text(json.dumps(data, indent=2) + "\n")

    try:
        atomic_write(Path(path), dump)
    except OSError as exc:
        raise InputError(f"could not write the report {path}: {exc}") from None


# -- commands ---------------------------------------------------------------------------------
class _Progress:
    """Progress of the QC Iteration on rank 0: iteration, QC, |mu| max/mean, folds.

    A tqdm bar on a terminal, started by the first iteration (so input errors
    are not preceded by an empty bar); one log line every ``every`` iterations
    when stderr is not a terminal (no carriage-return updates in log files).
    """

    def __init__(self, total: int, enabled: bool, every: int = 10) -> None:
        self.total, self.enabled, self.every = total, enabled, every
        self.bar = None

    def __call__(self, record) -> None:
        if not self.enabled:
            return
        figures = {
            "QC": f"{record.qc:.3e}",
            "mu_max": f"{record.mu_abs_max:.4f}",
            "mu_mean": f"{record.mu_abs_mean:.4f}",
            "folds": record.folds,
        }
        if not sys.stderr.isatty():
            if record.iteration % self.every == 0:
                text = " ".join(f"{k} {v}" for k, v in figures.items())
                log.info("QC iteration %d: %s", record.iteration, text)
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc="QC iteration", unit="it", file=sys.stderr)
        self.bar.set_postfix(**figures)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _surface(args: argparse.Namespace, data, comm: MPI.Comm):
    """The distributed surface of the mesh read on rank 0 (``data``, ``None`` elsewhere)."""
    from qcfem.mesh.surface import create_surface_mesh

    return create_surface_mesh(
        data.points if data else None,
        data.cells if data else None,
        comm,
        name=os.path.basename(args.source),
    )


def _cmd_map(args: argparse.Namespace, comm: MPI.Comm) -> None:
    from qcfem import api
    from qcfem.lsqc.linear import ReusePolicy
    from qcfem.lsqc.structure import (
        AngleStructure,
        EquiangularStructure,
        NativeStructure,
        ValenceStructure,
    )
    from qcfem.parallel import run_on_root

    t0 = time.perf_counter()
    method = args.method
    run_on_root(comm, _check_outputs, args)  # unusable outputs: fail before computing
    inputs = run_on_root(comm, _read_inputs, args) or {}
    data = inputs.get("data")
    surface = _surface(args, data, comm)
    for note in surface.summary.get("notes", []):
        log.info(note)
    if args.angles:
        structure = AngleStructure(inputs.get("angles"), name="angles")
    else:
        structure = {
            "native": NativeStructure,
            "equiangular": EquiangularStructure,
            "valence": ValenceStructure,
            "valence-paper": lambda: ValenceStructure(paper_boundary=True),
        }[args.structure]()
    common = dict(
        target=inputs.get("target"),
        fixed=inputs.get("fixed"),
        constraint=args.constraint,
        structure=structure,
        eps=args.eps,
        petsc_options=_petsc_options(args.petsc_option, args.out_of_core),
        solver=args.solver,
        reuse=ReusePolicy(rtol=args.krylov_rtol),
    )
    if method == "lsqc":
        result = api.lsqc_map(surface, mu=inputs.get("mu") if comm.rank == 0 else None, **common)
    else:
        progress = _Progress(args.max_iter, enabled=comm.rank == 0 and not args.quiet)
        try:
            result = api.teichmuller_map(
                surface,
                max_iter=args.max_iter,
                tol=args.tol,
                window=args.window,
                clip=args.clip,
                area_weighted=args.area_weighted,
                anderson=args.anderson,
                callback=progress,
                history_file=args.history_file,
                **common,
            )
        finally:
            progress.close()
    source_mu = None
    if args.picture or args.histogram:  # |mu| of the source itself, for comparison
        source_mu = api.beltrami_coefficient(
            surface, image=data.points if data else None, structure=structure
        )
    report = dict(result.report)
    report["seconds"] = time.perf_counter() - t0
    report["source"] = args.source
    report["output"] = args.output

    run_on_root(comm, _write_outputs, args, data, result, report, source_mu)
    log.info(
        "%s map of %s: %d cells, QC %.3e, |mu| mean %.4f max %.4f, %d folds, %.1f s -> %s",
        method,
        args.source,
        report["cells"],
        report["qc_distortion"],
        report["mu_abs_mean"],
        report["mu_abs_max"],
        report["folds"],
        report["seconds"],
        args.output,
    )


def _write_outputs(
    args: argparse.Namespace, data, result, report: dict, source_mu: np.ndarray | None
) -> None:
    """The mapped mesh (with its sidecar), the report and the pictures (rank 0).

    ``result`` has ``points`` and ``mu`` (a map's or a remesh's result).
    """
    from qcfem.mesh.io import holds_data, write_surface
    from qcfem.post.output import map_fields

    point_data, cell_data = map_fields(data.points, result.points, data.cells, result.mu)
    write_surface(
        args.output, result.points, data.cells, cell_data=cell_data, point_data=point_data
    )
    if not holds_data(args.output):
        _write_npz(sidecar_path(args.output), {"mu": result.mu, **cell_data, **point_data})
    if args.report:
        _write_json(args.report, report)
    if args.picture or args.histogram:
        _pictures(args, data, result, source_mu)


def _pictures(args: argparse.Namespace, data, result, source_mu: np.ndarray | None) -> None:
    """The --picture and --histogram PNGs (rank 0)."""
    from qcfem.post import plot

    name = os.path.basename(args.output)
    if args.picture:
        plot.render_surfaces(
            args.picture,
            [
                (data.points, data.cells, np.abs(source_mu), os.path.basename(args.source)),
                (result.points, data.cells, np.abs(result.mu), name),
            ],
        )
    if args.histogram:
        series = [(result.mu, name)]
        if source_mu is not None:
            series.insert(0, (source_mu, os.path.basename(args.source)))
        if args.command == "remesh":  # and the angles, input against output
            from qcfem.geometry.metrics import interior_angles

            angles = [
                (np.degrees(interior_angles(data.points, data.cells)), series[0][1]),
                (np.degrees(interior_angles(result.points, data.cells)), name),
            ]
            plot.remesh_histograms(args.histogram, series, angles)
        else:
            plot.mu_histogram(args.histogram, series)


def _cmd_remesh(args: argparse.Namespace, comm: MPI.Comm) -> None:
    from qcfem.lsqc.structure import AngleStructure
    from qcfem.mesh.io import read_surface
    from qcfem.parallel import run_on_root
    from qcfem.remeshing.driver import REMESH_REUSE, remesh

    if args.max_iter < 1:
        raise InputError(f"--max-iter must be at least 1, got {args.max_iter}")
    if not (args.tol >= 0 and np.isfinite(args.tol)):
        raise InputError(f"--tol must be a finite number >= 0, got {args.tol}")
    _check_krylov_rtol(args.krylov_rtol)
    if args.krylov_rtol is None:
        args.krylov_rtol = _REMESH_RTOL
    run_on_root(comm, _check_outputs, args)

    def read() -> dict:
        data = read_surface(args.source)
        angles = _load_npy(args.angles, "--angles") if args.angles else None
        return {"data": data, "angles": angles}

    inputs = run_on_root(comm, read) or {}
    data = inputs.get("data")
    surface = _surface(args, data, comm)
    structure = args.structure
    if args.angles:
        structure = AngleStructure(inputs.get("angles"), name="angles")
    progress = _Progress(args.max_iter, enabled=comm.rank == 0 and not args.quiet)
    try:
        result = remesh(
            surface,
            structure=structure,
            constraint=args.constraint,
            max_iter=args.max_iter,
            tol=args.tol,
            project=not args.no_project,
            finish=not args.no_finish,
            slide_boundary=args.slide_boundary,
            petsc_options=_petsc_options(args.petsc_option, args.out_of_core),
            reuse=dataclasses.replace(REMESH_REUSE, rtol=args.krylov_rtol),
            callback=progress,
        )
    finally:
        progress.close()
    report = dict(result.report, source=args.source, output=args.output)

    run_on_root(comm, _write_outputs, args, data, result, report, result.input_mu)
    log.info(
        "remesh of %s (%s): min angle %.2f -> %.2f deg, below 30 deg %.1f%% -> %.1f%%, "
        "%d folds, deviation %.2e, %.1f s -> %s",
        args.source,
        report["structure"],
        report["input_min_angle_deg"],
        report["output_min_angle_deg"],
        100 * report["input_share_below_30_deg"],
        100 * report["output_share_below_30_deg"],
        report["folds"],
        max(report["deviation_output_to_input"], report["deviation_input_to_output"]),
        report["seconds"],
        args.output,
    )


def _cmd_info(args: argparse.Namespace, comm: MPI.Comm) -> None:
    from qcfem.mesh.io import read_surface
    from qcfem.mesh.validate import validate_surface
    from qcfem.parallel import run_on_root

    def info() -> None:
        data = read_surface(args.source)
        s = validate_surface(data.points, data.cells, name=os.path.basename(args.source))
        print(
            json.dumps(
                {
                    "vertices": int(data.points.shape[0]),
                    "cells": int(data.cells.shape[0]),
                    "cell_type": s.cell_type,
                    "components": s.num_components,
                    "euler_characteristic": s.euler_characteristic,
                    "boundary_loops": s.num_boundary_loops,
                    "genus": s.genus,
                    "notes": list(s.notes),
                },
                indent=2,
            )
        )

    run_on_root(comm, info)


def check_example_options(args: argparse.Namespace) -> None:
    """Check ``qcfem example`` options before any work; fill in the gmsh mesh size.

    Raises:
        InputError: ``--size`` not positive, or given for an example gmsh does not make.
    """
    from qcfem.examples import DEFAULT_SIZE, EXAMPLES, GMSH_EXAMPLES

    if args.size is not None:
        if args.name not in GMSH_EXAMPLES:
            raise InputError(
                f"--size goes with the gmsh examples ({', '.join(GMSH_EXAMPLES)}), not with "
                f"{args.name}"
            )
        if not (np.isfinite(args.size) and args.size > 0):
            raise InputError(f"--size must be a positive number, got {args.size}")
    elif args.name in GMSH_EXAMPLES and args.name not in EXAMPLES:
        args.size = DEFAULT_SIZE


def _cmd_example(args: argparse.Namespace, comm: MPI.Comm) -> None:
    from qcfem.examples import EXAMPLES, data_mesh, gmsh_example
    from qcfem.mesh.io import read_surface, write_surface
    from qcfem.parallel import run_on_root

    def write() -> None:
        folder = Path(args.output_dir)
        folder.mkdir(parents=True, exist_ok=True)
        source = folder / f"{args.name}.vtu"
        if args.size is not None:
            points, cells, target = gmsh_example(args.name, args.size)
        elif args.name in EXAMPLES:
            points, cells, target = EXAMPLES[args.name]()
        else:  # a real mesh: no target
            data = read_surface(data_mesh(args.name))
            write_surface(source, data.points, data.cells)
            log.info("wrote %s (%s, see data/meshes/SOURCES.md)", source, data_mesh(args.name).name)
            return
        write_surface(source, points, cells)
        if target is None:
            log.info("wrote %s (%d cells, no target)", source, len(cells))
            return
        write_surface(folder / f"{args.name}-target.vtu", target, cells)
        log.info(
            "wrote %s and %s (%d cells)", source, folder / f"{args.name}-target.vtu", len(cells)
        )

    run_on_root(comm, write)


def _cmd_convergence(args: argparse.Namespace, comm: MPI.Comm) -> None:
    from qcfem.errors import InputError
    from qcfem.examples import refinement as convergence

    if any(not (np.isfinite(h) and h > 0) for h in args.sizes):
        raise InputError(f"--sizes must be positive numbers, got {args.sizes}")
    if args.output and Path(args.output).suffix not in (".json", ".csv"):
        raise InputError(f"--output must end in .json or .csv, got {args.output}")
    study = convergence.study(
        args.problem, args.sizes, output=args.output, comm=comm, verbose=not args.quiet
    )
    if comm.rank == 0:
        print(study.table())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``qcfem`` command."""
    args = _parser().parse_args(argv)  # --help and --version end here: no MPI, no dolfinx
    from mpi4py import MPI

    from qcfem import log as qlog

    comm = MPI.COMM_WORLD
    qlog.configure(logging.WARNING if getattr(args, "quiet", False) else logging.INFO, comm)
    try:
        if args.command == "map":
            check_options(args)
        if args.command == "example":
            check_example_options(args)
        commands = {
            "map": _cmd_map,
            "remesh": _cmd_remesh,
            "info": _cmd_info,
            "example": _cmd_example,
            "convergence": _cmd_convergence,
        }
        commands[args.command](args, comm)
    except QcfemError as exc:
        if comm.rank == 0:
            print(f"qcfem: error: {exc}", file=sys.stderr)
        return 2
    except Exception:  # an unexpected failure on one rank must not leave the others waiting
        if comm.size > 1:
            import traceback

            traceback.print_exc()
            sys.stderr.flush()
            comm.Abort(1)
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
