"""``qcfem example NAME``: write a built-in example (source and target meshes,
:mod:`qcfem.examples`) or a shipped real mesh of ``data/meshes``."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qcfem.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

__all__ = ["add_parser", "check", "check_example_options", "run"]

log = logging.getLogger("qcfem")


def add_parser(sub: Any) -> None:
    """Add ``qcfem example`` to the subcommands ``sub``."""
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


def check(args: argparse.Namespace, comm: MPI.Comm) -> None:
    """:func:`check_example_options`, and ``--output-dir`` is not a file.

    Raises:
        InputError: Options out of range, or an output folder that is a file.
    """
    check_example_options(args)
    if Path(args.output_dir).exists() and not Path(args.output_dir).is_dir():
        raise InputError(f"--output-dir {args.output_dir} is a file, not a folder")


def run(args: argparse.Namespace, comm: MPI.Comm, checked: None = None) -> None:
    """Write the example's files into ``--output-dir`` (rank 0)."""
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
