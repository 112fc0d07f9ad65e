"""The ``qcfem`` command line: ``map``, ``remesh``, ``info``, ``example`` and
``convergence``, one module each (:mod:`qcfem.cli.map`, ...), with the flags of
the options of :mod:`qcfem.options` added by :mod:`qcfem.cli.arguments`.

Errors a user can cause print one line on stderr and exit with status 2; no
output file is left behind.  Options are checked before anything is read or
computed, and ``qcfem --help`` and ``qcfem --version`` load neither dolfinx nor
PETSc.
"""

from __future__ import annotations

import argparse
import logging
import sys

from qcfem import __version__
from qcfem.cli import convergence, example, info, remesh
from qcfem.cli import map as map_command
from qcfem.errors import QcfemError

__all__ = ["build_parser", "main"]

#: The subcommands: modules with ``add_parser(subparsers)`` and ``run(args, comm)``.
COMMANDS = {
    "map": map_command,
    "remesh": remesh,
    "info": info,
    "example": example,
    "convergence": convergence,
}


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``qcfem`` and its subcommands (no dolfinx, no PETSc)."""
    parser = argparse.ArgumentParser(
        prog="qcfem",
        description="Quasiconformal and Teichmüller maps of surface meshes (FEniCSx).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``qcfem`` command.

    Returns:
        0, or 2 after a one-line error a user can correct (:class:`~qcfem.errors.QcfemError`).
    """
    args = build_parser().parse_args(argv)  # --help and --version end here: no MPI, no dolfinx
    from mpi4py import MPI

    from qcfem import log as qlog

    comm = MPI.COMM_WORLD
    qlog.configure(logging.WARNING if getattr(args, "quiet", False) else logging.INFO, comm)
    try:
        COMMANDS[args.command].run(args, comm)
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
