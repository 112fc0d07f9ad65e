"""``qcfem convergence PROBLEM --sizes H [H ...] [-o TABLE]``: a mesh refinement
study of a problem with a known exact map (:mod:`qcfem.examples.refinement`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qcfem.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

__all__ = ["add_parser", "check", "run"]


def add_parser(sub: Any) -> None:
    """Add ``qcfem convergence`` to the subcommands ``sub``."""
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


def check(args: argparse.Namespace, comm: MPI.Comm) -> None:
    """The sizes and the table file, before any work.

    Raises:
        InputError: A size not positive, or a table file that is not .json or .csv,
            is a folder or is in a folder that does not exist.
    """
    if any(not (np.isfinite(h) and h > 0) for h in args.sizes):
        raise InputError(f"--sizes must be positive numbers, got {args.sizes}")
    if args.output and Path(args.output).suffix not in (".json", ".csv"):
        raise InputError(f"--output must end in .json or .csv, got {args.output}")
    if args.output and Path(args.output).is_dir():
        raise InputError(f"--output {args.output} is a folder; give a file name")
    if args.output and not Path(args.output).absolute().parent.is_dir():
        raise InputError(f"--output {args.output}: its folder does not exist")


def run(args: argparse.Namespace, comm: MPI.Comm, checked: None = None) -> None:
    """Run the study (:func:`check` ed) and print its table on rank 0."""
    from qcfem.examples import refinement

    study = refinement.study(
        args.problem, args.sizes, output=args.output, comm=comm, verbose=not args.quiet
    )
    if comm.rank == 0:
        print(study.table())
