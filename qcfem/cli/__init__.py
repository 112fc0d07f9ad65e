"""The ``qcfem`` command line: ``map``, ``remesh``, ``info``, ``example`` and
``convergence``, one module each (:mod:`qcfem.cli.map`, ...), with the flags of
the options of :mod:`qcfem.options` added by :mod:`qcfem.cli.arguments`.

Errors a user can cause print one line on stderr and exit with status 2; no
output file is left behind.  Every subcommand's ``check(args, comm)`` checks
its options and output paths before anything is read or computed (and before
dolfinx and PETSc are loaded); ``run(args, comm, checked)`` then does the work.
Ctrl-C prints ``interrupted: nothing written`` and exits with status 130 (under
``mpiexec`` too: the run is aborted on every rank); SIGTERM the same with
``terminated`` and 143 (PETSc's own signal handler, which would abort at once and
leave a half-written temporary file, is turned off: ``-no_signal_handler``).
``qcfem --help`` and ``qcfem --version`` load neither dolfinx nor PETSc.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from typing import Any

from qcfem import __version__
from qcfem.cli import convergence, example, info, remesh
from qcfem.cli import map as map_command
from qcfem.errors import QcfemError

__all__ = ["build_parser", "main"]

#: The subcommands: modules with ``add_parser(subparsers)``, ``check(args, comm)`` (the
#: options and outputs, before any work) and ``run(args, comm, checked)``.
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
        0; 2 after a one-line error a user can correct (:class:`~qcfem.errors.QcfemError`);
        130 after Ctrl-C (nothing written).
    """
    args = build_parser().parse_args(argv)  # --help and --version end here: no MPI, no dolfinx
    options = os.environ.get("PETSC_OPTIONS", "")
    if "-no_signal_handler" not in options.split():  # read when PETSc starts
        os.environ["PETSC_OPTIONS"] = f"{options} -no_signal_handler".strip()
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        try:
            from mpi4py import MPI
        except KeyboardInterrupt as stop:
            return _interrupted(None, stop)
        comm = MPI.COMM_WORLD
        try:
            return _run(args, comm)
        except KeyboardInterrupt as stop:
            return _interrupted(comm, stop)
    finally:
        signal.signal(signal.SIGTERM, previous)


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the outputs written so far are removed."""


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated()


def _run(args: argparse.Namespace, comm: Any) -> int:
    """Check, then run the subcommand of ``args``; the status of :func:`main`."""
    from qcfem import log as qlog

    qlog.configure(logging.WARNING if getattr(args, "quiet", False) else logging.INFO, comm)
    command = COMMANDS[args.command]
    try:
        checked = command.check(args, comm)  # before anything is read
        command.run(args, comm, checked)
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


def _interrupted(comm: Any, stop: KeyboardInterrupt) -> int:
    """Ctrl-C: one line, status 130 (SIGTERM: 143).  The outputs are written atomically
    and removed again when the interrupt comes between them, so nothing is left behind.
    Under ``mpiexec`` the ranks may be inside different MPI calls: the run is aborted."""
    what, status = ("terminated", 143) if isinstance(stop, Terminated) else ("interrupted", 130)
    if comm is None or comm.rank == 0:
        print(f"qcfem: {what}: nothing written", file=sys.stderr, flush=True)
    if comm is not None and comm.size > 1:
        if comm.rank != 0:
            time.sleep(0.5)  # let rank 0 print its line first
        comm.Abort(status)
    return status
