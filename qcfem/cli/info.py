"""``qcfem info MESH``: validate a mesh and print its topology as JSON."""

from __future__ import annotations

import argparse
import json
import os
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

__all__ = ["add_parser", "check", "run"]


def add_parser(sub: Any) -> None:
    """Add ``qcfem info`` to the subcommands ``sub``."""
    i = sub.add_parser(
        "info",
        help="validate a mesh and print its topology",
        description="Read MESH, validate it as qcfem does before a map (orientation, "
        "manifold edges and vertices, degenerate cells) and print as JSON its vertices, "
        "cells, cell type, components, Euler characteristic, boundary loops, genus, its "
        "angle figures (what a remesh improves), the number of pairs of cells where it "
        "crosses itself and the notes of the validation.  Exit status 2, with one line, "
        "for a mesh qcfem cannot use.",
    )
    i.add_argument(
        "source", metavar="MESH", help="surface mesh (.off .obj .ply .stl .vtu .vtk .msh .xdmf)"
    )


def check(args: argparse.Namespace, comm: MPI.Comm) -> None:
    """Nothing to check before reading: ``qcfem info`` has no options and writes nothing."""


def run(args: argparse.Namespace, comm: MPI.Comm, checked: None = None) -> None:
    """Print vertices, cells, cell type, components, Euler characteristic, boundary
    loops, genus, angle figures, self-intersections and the validation notes of the
    mesh (rank 0).

    Raises:
        InputError: The mesh cannot be read.
        MeshError: The mesh is not a valid surface.
    """
    from qcfem.geometry.creases import CREASE_ANGLE, crease_vertex_ids
    from qcfem.geometry.intersections import crossing_note, self_intersections
    from qcfem.geometry.metrics import angle_statistics
    from qcfem.mesh.io import read_surface
    from qcfem.mesh.validate import validate_surface
    from qcfem.parallel import run_on_root
    from qcfem.remeshing.halo import component_sizes

    def info() -> None:
        data = read_surface(args.source)
        s = validate_surface(data.points, data.cells, name=os.path.basename(args.source))
        crossings = self_intersections(s.points, s.cells)
        sizes, _ = component_sizes(None, s.points, s.cells, s.used)
        creases = int(crease_vertex_ids(s.points, s.cells, sizes).size)
        crease_note = (
            [
                f"{creases} vertices on sharp creases (cells meeting at more than "
                f"{CREASE_ANGLE:g} degrees): qcfem remesh keeps them on their creases, "
                "sliding along them (--crease-angle)"
            ]
            if creases
            else []
        )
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
                    "angles": angle_statistics(s.points, s.cells),
                    "self_intersections": int(crossings.shape[0]),
                    "crease_vertices": creases,
                    "notes": list(s.notes) + crossing_note(crossings) + crease_note,
                },
                indent=2,
            )
        )

    run_on_root(comm, info)
