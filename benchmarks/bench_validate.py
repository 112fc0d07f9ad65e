"""Validation (qcfem.mesh.validate.validate_surface) and mesh creation time against mesh size.

Serial by nature (validation runs on rank 0); under mpiexec only rank 0 works
on validation and all ranks create the dolfinx mesh.
"""

import sys
import time

import common
import numpy as np
from mpi4py import MPI

import qcfem
from qcfem.examples import shapes
from qcfem.mesh.validate import validate_surface


def main() -> int:
    p = common.parser("validate", __doc__.splitlines()[0], [100_000, 1_000_000])
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for n in args.sizes:
        side = int(round(np.sqrt(n / 2)))
        points, cells = shapes.rectangle(side, side)
        which = np.random.default_rng(0).random(len(cells)) < 0.1
        given = cells.copy()
        given[which] = given[which][:, [1, 0, 2]]
        row = {"cells": int(len(cells)), "flipped": int(which.sum())}
        if comm.rank == 0:
            t = time.perf_counter()
            surface = validate_surface(points, given)
            row["validate"] = time.perf_counter() - t
            assert np.array_equal(surface.flipped, which)
        t = time.perf_counter()
        qcfem.create_surface_mesh(points, given, comm)
        row["create_surface_mesh"] = common.max_over_ranks(time.perf_counter() - t, comm)
        rows.append(row)
        common.rprint(
            f"{row['cells']:>8d} cells: validate {row.get('validate', float('nan')):.2f} s, "
            f"create_surface_mesh (validation + dolfinx) {row['create_surface_mesh']:.2f} s",
            comm=comm,
        )
    out = common.output_path(args, "validate", comm=comm)
    common.write_json(
        out, {"benchmark": "validate", "machine": common.machine_info(comm), "rows": rows}, comm
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
