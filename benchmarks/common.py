"""Shared helpers of the qcfem benchmarks.

* :func:`cylinder_case`: the test problem, a round cylinder (radius 1, length
  1) of about ``N`` triangles whose top circle is lifted from ``z = 1`` to
  ``z = a`` while the bottom circle stays put; both circles are prescribed.
  The QC Iteration has real work to do: from ``mu = 0`` it moves towards the
  stretch ``z -> a z``, whose Beltrami coefficient has ``|mu| = (a-1)/(a+1)``
  (0.2 for ``a = 1.5``) on every cell.
* :func:`write_json`: atomic JSON writer, rank 0 only.
* :func:`machine_info`: cores, load, Python, dolfinx, PETSc, MPI size, ...
* :func:`parser`: ``argparse`` with ``--sizes`` and ``--out``.
* :func:`table`, :func:`rprint`: rank-0 printing.

Benchmarks are scripts, run from anywhere: ``python benchmarks/bench_lsqc.py``
or ``mpiexec -n 2 python benchmarks/bench_lsqc.py``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

RESULTS = Path(__file__).resolve().parent / "results"

#: The lift of the top circle of the benchmark cylinder.
LIFT = 1.5


# -- the test problem ------------------------------------------------------------------------
def cylinder_resolution(num_cells: int) -> tuple[int, int]:
    """``(n_around, n_along)`` for about ``num_cells`` nearly isotropic triangles.

    The unit cylinder has circumference ``2 pi`` and length 1, so square grid
    quads need ``n_along = n_around / (2 pi)``; the grid has
    ``2 n_around n_along`` triangles.
    """
    n_around = max(8, round(math.sqrt(math.pi * num_cells)))
    n_along = max(1, round(num_cells / (2 * n_around)))
    return n_around, n_along


@dataclass
class Case:
    """A benchmark problem.

    Attributes:
        points, cells: The source surface (rank 0; ``None`` elsewhere).
        target: ``(n, 3)`` target positions (rank 0): the source with the top
            circle lifted to ``z = lift``.
        fixed: ``(n,)`` bool, the vertices of both circles (rank 0).
        n_around, n_along: Grid resolution.
        num_cells, num_vertices: Sizes.
        lift: The lift ``a``.
    """

    points: np.ndarray | None
    cells: np.ndarray | None
    target: np.ndarray | None
    fixed: np.ndarray | None
    n_around: int
    n_along: int
    num_cells: int
    num_vertices: int
    lift: float

    def describe(self) -> dict:
        """JSON-ready description of the problem."""
        return {
            "surface": "cylinder r=1 L=1, top circle lifted",
            "lift": self.lift,
            "n_around": self.n_around,
            "n_along": self.n_along,
            "num_cells": self.num_cells,
            "num_vertices": self.num_vertices,
            "expected_mu_abs": (self.lift - 1) / (self.lift + 1),
        }


def cylinder_case(
    num_cells: int,
    lift: float = LIFT,
    comm: MPI.Comm = MPI.COMM_WORLD,
    *,
    perturb: float = 0.0,
    seed: int = 0,
) -> Case:
    """The benchmark cylinder of about ``num_cells`` cells (arrays on rank 0 only).

    Args:
        num_cells: Approximate number of triangles.
        lift: Height ``a`` the top circle is lifted to.
        comm: Communicator (arrays are made on its rank 0).
        perturb: Move the interior vertices along the cylinder by up to this
            fraction of the grid spacing (uniform random in angle and height),
            for irregular cells.
        seed: Random seed of ``perturb``.
    """
    from qcfem.examples import shapes

    n_around, n_along = cylinder_resolution(num_cells)
    nc = 2 * n_around * n_along
    nv = n_around * (n_along + 1)
    points = cells = target = fixed = None
    if comm.rank == 0:
        points, cells = shapes.cylinder(n_around, n_along, radius=1.0, length=1.0)
        z = points[:, 2]
        top = np.isclose(z, 1.0)
        fixed = top | np.isclose(z, 0.0)
        if perturb:
            rng = np.random.default_rng(seed)
            k = int((~fixed).sum())
            t = np.arctan2(points[~fixed, 1], points[~fixed, 0])
            t += perturb * (2 * np.pi / n_around) * rng.uniform(-1, 1, k)
            points[~fixed] = np.stack(
                [np.cos(t), np.sin(t), z[~fixed] + perturb / n_along * rng.uniform(-1, 1, k)], 1
            )
        target = points.copy()
        target[top, 2] = lift
    return Case(points, cells, target, fixed, n_around, n_along, nc, nv, lift)


def surface_of(case: Case, comm: MPI.Comm = MPI.COMM_WORLD):
    """The validated, distributed :class:`qcfem.SurfaceMesh` of a case."""
    from qcfem.mesh.surface import create_surface_mesh

    return create_surface_mesh(case.points, case.cells, comm, name=f"cylinder{case.num_cells}")


def make_problem(
    case: Case,
    surface=None,
    constraint: str = "none",
    comm=MPI.COMM_WORLD,
    petsc_options: dict | None = None,
):
    """An :class:`qcfem.lsqc.problem.LSQCProblem` of a case (set-up timed in its ``timings``).

    Args:
        petsc_options: Solver options (default qcfem's MUMPS LU); see ``--petsc``.
    """
    from qcfem.lsqc.boundary import PrescribedBoundary
    from qcfem.lsqc.problem import LSQCProblem
    from qcfem.options import SolverOptions

    surface = surface if surface is not None else surface_of(case, comm)
    return LSQCProblem(
        surface,
        constraint=constraint,
        boundary=PrescribedBoundary(fixed=case.fixed, target=case.target),
        solver=SolverOptions(petsc_options=petsc_options),
    )


def warm_up(constraint: str = "none", iterations: int = 2, comm=MPI.COMM_WORLD) -> float:
    """Build and iterate a tiny problem so that every form is JIT-compiled and cached.

    Returns:
        Seconds taken.
    """
    from qcfem.iteration.qc import QCIteration
    from qcfem.options import IterationOptions

    t0 = time.perf_counter()
    with make_problem(cylinder_case(500, comm=comm), constraint=constraint, comm=comm) as problem:
        QCIteration(problem, IterationOptions(max_iter=iterations, tol=0.0)).run()
    return time.perf_counter() - t0


# -- timing helpers --------------------------------------------------------------------------
def max_over_ranks(value: float, comm: MPI.Comm = MPI.COMM_WORLD) -> float:
    """The slowest rank's time (what a synchronised run waits for)."""
    return float(comm.allreduce(float(value), op=MPI.MAX))


def max_dict(d: dict[str, float], comm: MPI.Comm = MPI.COMM_WORLD) -> dict[str, float]:
    """Per-key maximum over ranks of a dict of floats (same keys on all ranks)."""
    keys = sorted(d)
    values = np.array([float(d[k]) for k in keys])
    out = np.empty_like(values)
    comm.Allreduce(values, out, op=MPI.MAX)
    return dict(zip(keys, out.tolist(), strict=True))


def peak_rss_mb(comm: MPI.Comm = MPI.COMM_WORLD) -> dict[str, float]:
    """Peak resident memory: of the largest rank and summed over ranks, in MB."""
    mine = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {
        "max_rank": float(comm.allreduce(mine, op=MPI.MAX)),
        "sum_ranks": float(comm.allreduce(mine, op=MPI.SUM)),
    }


class PetscEvents:
    """PETSc log events (count and seconds) between :meth:`start` and :meth:`stop`.

    ``MatLUFactorSym`` is MUMPS's analysis (ordering, symbolic factorisation),
    ``MatLUFactorNum`` its numerical factorisation, ``MatSolve`` the
    triangular solves (``MatCholFctrSym``/``MatCholFctrNum`` with
    ``--petsc pc_type=cholesky``).
    """

    NAMES = (
        "MatLUFactorSym",
        "MatLUFactorNum",
        "MatCholFctrSym",
        "MatCholFctrNum",
        "MatSolve",
        "MatAssemblyEnd",
        "MatMult",
    )

    def __init__(self) -> None:
        from petsc4py import PETSc

        PETSc.Log.begin()
        self._events = {n: PETSc.Log.Event(n) for n in self.NAMES}
        self._start: dict[str, tuple[int, float]] = {}

    def _now(self) -> dict[str, tuple[int, float]]:
        out = {}
        for name, event in self._events.items():
            info = event.getPerfInfo()
            out[name] = (int(info["count"]), float(info["time"]))
        return out

    def start(self) -> None:
        """Remember the current counters."""
        self._start = self._now()

    def stop(self) -> dict[str, dict[str, float]]:
        """Counts and seconds since :meth:`start` (slowest rank)."""
        now = self._now()
        out = {}
        for name, (count, seconds) in now.items():
            c0, s0 = self._start.get(name, (0, 0.0))
            out[name] = {"count": count - c0, "seconds": max_over_ranks(seconds - s0)}
        return out


# -- output ----------------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    import qcfem  # noqa: F401  (sets up the PETSc/MPI libraries of the wheel)

    versions = {"python": platform.python_version()}
    try:
        import dolfinx

        versions["dolfinx"] = dolfinx.__version__
        versions["dolfinx_git"] = getattr(dolfinx, "git_commit_hash", "")
    except ImportError:  # pragma: no cover
        pass
    try:
        from petsc4py import PETSc

        versions["petsc"] = ".".join(str(v) for v in PETSc.Sys.getVersion())
        import petsc4py

        versions["petsc4py"] = petsc4py.__version__
        versions["petsc_scalar"] = str(np.dtype(PETSc.ScalarType))
    except ImportError:  # pragma: no cover
        pass
    import scipy

    versions["numpy"] = np.__version__
    versions["scipy"] = scipy.__version__
    import mpi4py

    versions["mpi4py"] = mpi4py.__version__
    versions["mpi_library"] = MPI.Get_library_version().strip().splitlines()[0]
    versions["qcfem"] = qcfem.__version__
    return versions


def _git_head() -> str:
    head = Path(__file__).resolve().parent.parent / ".git" / "HEAD"
    try:
        ref = head.read_text().strip()
        if ref.startswith("ref: "):
            return (head.parent / ref[5:]).read_text().strip()
        return ref
    except OSError:
        return ""


def _source_state() -> dict:
    """What qcfem code ran: SHA-1 of its sources (the tree changes under the benchmarks)."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    for path in sorted([*root.glob("qcfem/*.py"), *root.glob("forms/*.py")]):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    out = {"qcfem_sources_sha1": h.hexdigest()}
    try:
        from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS

        out["default_petsc_options"] = {k: str(v) for k, v in DEFAULT_PETSC_OPTIONS.items()}
    except ImportError:  # pragma: no cover
        pass
    return out


def machine_info(comm: MPI.Comm = MPI.COMM_WORLD) -> dict:
    """Where and with what a benchmark ran (call on all ranks)."""
    threads = {
        k: os.environ[k]
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
        if k in os.environ
    }
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg": list(os.getloadavg()),
        "memory_gb": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
        "mpi_size": comm.size,
        "threads_env": threads,
        "versions": _versions(),
        "git_head": _git_head(),
        **_source_state(),
        "argv": sys.argv,
    }


def launcher(args: argparse.Namespace) -> str:
    """The MPI launcher of a ``--driver`` run: ``--mpiexec`` or the venv's own ``mpiexec``.

    Raises:
        SystemExit: When the driver itself runs under MPI, or there is no launcher.
    """
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("--driver launches mpiexec itself: run it as a plain python process")
    mpiexec = args.mpiexec or str(Path(sys.executable).parent / "mpiexec")
    if not Path(mpiexec).exists():
        raise SystemExit(f"no mpiexec at {mpiexec}; pass --mpiexec")
    return mpiexec


def write_json(path: str | os.PathLike, data: dict, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
    """Write ``data`` as JSON on rank 0, atomically (temporary file + rename)."""
    if comm.rank == 0:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(data, fh, indent=2, default=_json_default)
                fh.write("\n")
            os.chmod(tmp, 0o644)  # mkstemp makes 0600
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        print(f"wrote {path}", flush=True)
    comm.Barrier()


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def rprint(*args, comm: MPI.Comm = MPI.COMM_WORLD, **kwargs) -> None:
    """``print`` on rank 0, flushed."""
    if comm.rank == 0:
        print(*args, **kwargs, flush=True)


def table(rows: list[dict], columns: list[tuple[str, str, str]], comm=MPI.COMM_WORLD) -> None:
    """Print ``rows`` on rank 0 as a table.

    Args:
        rows: One dict per row.
        columns: ``(key, header, format)`` per column, e.g. ``("solve", "solve s", ".3f")``.
    """
    if comm.rank != 0:
        return
    cells = [
        [format(r.get(k, float("nan")), f) if r.get(k) is not None else "-" for k, _, f in columns]
        for r in rows
    ]
    heads = [h for _, h, _ in columns]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(heads)]
    print("  ".join(h.rjust(w) for h, w in zip(heads, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for c in cells:
        print("  ".join(x.rjust(w) for x, w in zip(c, widths, strict=True)))
    sys.stdout.flush()


def parser(name: str, description: str, sizes: list[int]) -> argparse.ArgumentParser:
    """An ``argparse`` parser with ``--sizes`` and ``--out``.

    Args:
        name: Benchmark name; the default output is ``benchmarks/results/NAME.json``.
        description: Help text.
        sizes: Default mesh sizes (approximate numbers of cells).
    """
    p = argparse.ArgumentParser(
        description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=sizes,
        metavar="N",
        help="approximate numbers of cells of the test cylinders",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"JSON output file (written by rank 0); default results/{name}[_VARIANT][_npP].json",
    )
    return p


def output_path(args: argparse.Namespace, name: str, variant: str = "", comm=MPI.COMM_WORLD):
    """``--out`` if given, else ``results/NAME[_VARIANT][_npP].json`` (``P`` = MPI size > 1)."""
    if args.out is not None:
        return Path(args.out)
    stem = name + (f"_{variant}" if variant else "") + (f"_np{comm.size}" if comm.size > 1 else "")
    return RESULTS / f"{stem}.json"


def add_constraint(p: argparse.ArgumentParser) -> None:
    """Add ``--constraint none|normal|area`` and ``--petsc KEY=VALUE``."""
    p.add_argument("--constraint", choices=("none", "normal", "area"), default="none")
    p.add_argument(
        "--petsc",
        metavar="KEY=VALUE",
        nargs="+",
        default=None,
        help="solver options added to qcfem's default (MUMPS LU), e.g. pc_type=cholesky",
    )


def variant(args: argparse.Namespace) -> str:
    """Output-name variant of ``--constraint`` and ``--petsc``, e.g. ``normal_pc_type-cholesky``."""
    parts = [] if args.constraint == "none" else [args.constraint]
    for item in getattr(args, "petsc", None) or []:
        parts.append(item.lstrip("-").replace("=", "-").replace("/", "-"))
    return "_".join(parts)


def petsc_options(args: argparse.Namespace) -> dict | None:
    """The solver options of ``--petsc`` on top of qcfem's default, or ``None``."""
    if not getattr(args, "petsc", None):
        return None
    from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS

    options = dict(DEFAULT_PETSC_OPTIONS)
    for item in args.petsc:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--petsc expects KEY=VALUE, got {item!r}")
        options[key.lstrip("-")] = value
    return options
