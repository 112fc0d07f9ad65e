"""XDMF/HDF5 in and out on every rank: the same map and remesh, every field, as serial.

The input is written once, uncompressed, by meshio on rank 0; every rank then reads
its part (:func:`qcfem.mesh.parallel_io.read_distributed`) and nothing is gathered.
The output, written from every rank, is read back with meshio (h5py) and matched to
the serial run's ``.vtu`` by vertex positions (dolfinx writes its own order).
Tolerance: 1e-8 relative to the largest value of each field (the solves' round-off;
the remesh's passes are those of one process, so its positions agree to the map's).
"""

from pathlib import Path

import meshio
import numpy as np
import pytest
from mpi4py import MPI
from scipy.spatial import cKDTree

import qcfem
from qcfem.mesh.parallel_io import is_parallel_file

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD
FIELDS = ("mu_re", "mu_im", "mu_abs", "K", "stretch", "min_angle", "max_angle", "quality")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return Path(WORLD.bcast(str(tmp_path_factory.mktemp("xdmf")) if WORLD.rank == 0 else None))


@pytest.fixture(scope="module")
def face(folder, data_meshes):
    """gpp-face (2000 triangles, one boundary loop) as XDMF with uncompressed HDF5."""
    data = qcfem.read_surface(data_meshes / "gpp-face.obj")
    path = folder / "face.xdmf"
    if WORLD.rank == 0:
        mesh = meshio.Mesh(data.points, [("triangle", data.cells)])
        meshio.write(path, mesh, compression=None)
    WORLD.barrier()
    return path, data


def _matched(written: meshio.Mesh, reference: meshio.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The vertices and cells of ``written`` in the order of ``reference`` (by the
    ``source`` positions: every vertex of the input is distinct)."""
    distance, vertex = cKDTree(written.point_data["source"]).query(reference.point_data["source"])
    assert distance.max() < 1e-12 * np.abs(reference.points).max()
    inverse = np.empty_like(vertex)
    inverse[vertex] = np.arange(vertex.size)
    cells = np.sort(inverse[written.cells[0].data], axis=1)
    keys = {tuple(c): i for i, c in enumerate(cells)}
    order = np.array([keys[tuple(c)] for c in np.sort(reference.cells[0].data, axis=1)])
    return vertex, order


def _same_fields(written: meshio.Mesh, reference: meshio.Mesh) -> None:
    vertex, cell = _matched(written, reference)
    scale = np.abs(reference.points).max()
    assert np.abs(written.points[vertex] - reference.points).max() < 1e-8 * scale
    for name in ("source", "displacement"):
        assert name in written.point_data
    # the direction of largest stretch is that of any tangent where the map is the
    # identity (cells with every vertex on the fixed boundary): not compared there
    moved = np.linalg.norm(reference.point_data["displacement"], axis=1) > 1e-9 * scale
    defined = np.any(moved[reference.cells[0].data], axis=1)
    for name in FIELDS:
        got = np.asarray(written.cell_data[name][0]).reshape(len(cell), -1)[cell]
        want = np.asarray(reference.cell_data[name][0]).reshape(len(cell), -1)
        if name == "stretch":
            got, want = got[defined], want[defined]
        assert np.abs(got - want).max() <= 1e-8 * max(np.abs(want).max(), 1.0), name


def test_parallel_xdmf_map_round_trip(face, folder):
    """``lsqc_map`` of a file read on every rank, saved as XDMF from every rank, keeps
    every field of the serial ``.vtu``; nothing is gathered."""
    path, data = face
    assert is_parallel_file(path)
    mu = np.full(data.cells.shape[0], 0.3 + 0.1j)
    par = qcfem.lsqc_map(path, mu=mu if WORLD.rank == 0 else None)
    assert par.points is None and par.mu is None  # on every rank
    out = folder / f"map-np{WORLD.size}.xdmf"
    par.save(out)
    ser = qcfem.lsqc_map(data.points, data.cells, mu=mu, comm=MPI.COMM_SELF)
    assert par.report["mu_abs_max"] == pytest.approx(ser.report["mu_abs_max"], rel=1e-8)
    assert par.report["min_angle_deg"] == pytest.approx(ser.report["min_angle_deg"], rel=1e-8)
    assert par.report["folds"] == ser.report["folds"] == 0
    if WORLD.rank == 0:
        ser.save(folder / "map-serial.vtu")
        _same_fields(meshio.read(out), meshio.read(folder / "map-serial.vtu"))
    WORLD.barrier()


def test_parallel_xdmf_remesh(face, folder):
    """``qcfem remesh`` on an XDMF/HDF5 input gives the serial mesh, written as XDMF and
    VTX from every rank; leaves no temporary files."""
    path, data = face
    par = qcfem.remesh(path)
    assert par.points is None  # not gathered
    xdmf, bp = folder / f"remesh-np{WORLD.size}.xdmf", folder / f"remesh-np{WORLD.size}.bp"
    par.save(xdmf)
    par.save(bp)
    ser = qcfem.remesh(data.points, data.cells, comm=MPI.COMM_SELF)
    for key in ("weight", "iterations", "folds", "output_min_angle_deg"):
        assert par.report[key] == pytest.approx(ser.report[key], rel=1e-8), key
    if WORLD.rank == 0:
        ser.save(folder / "remesh-serial.vtu")
        _same_fields(meshio.read(xdmf), meshio.read(folder / "remesh-serial.vtu"))
        assert (folder / f"remesh-np{WORLD.size}-cells.bp" / "md.idx").exists()
        assert (bp / "md.idx").exists()
        assert not [p for p in folder.iterdir() if p.name.startswith(".")]
    WORLD.barrier()


def test_parallel_xdmf_planar_input(folder):
    """A planar XDMF (geometry XY, as dolfinx writes a unit square) is read in R^3 at
    z = 0, numbered as the file."""
    import dolfinx.io
    import dolfinx.mesh

    path = folder / "square.xdmf"
    square = dolfinx.mesh.create_unit_square(WORLD, 6, 5)
    with dolfinx.io.XDMFFile(WORLD, str(path), "w") as xdmf:
        xdmf.write_mesh(square)
    surface = qcfem.load(path)
    assert surface.mesh.geometry.dim == 3 and not surface.has_input
    assert surface.num_input_cells == 60
    gathered = surface.gather_input()
    # dolfinx's square has cells of both orientations: they are reversed on reading,
    # and mu comes back relative to the file's cells, as from a mesh read on rank 0
    mu = np.full(60, 0.2 - 0.3j)
    par = qcfem.lsqc_map(surface, mu=mu if WORLD.rank == 0 else None, gather=True)
    if WORLD.rank == 0:
        reference = meshio.read(path)
        points, cells = gathered
        assert np.array_equal(points[:, :2], reference.points[:, :2])
        assert np.all(points[:, 2] == 0.0)
        assert np.array_equal(cells, reference.cells[0].data)
        ser = qcfem.lsqc_map(points, cells, mu=mu, comm=MPI.COMM_SELF)
        assert np.abs(par.points - ser.points).max() < 1e-10
        assert np.abs(par.mu - ser.mu).max() < 1e-8
        assert np.abs(par.mu - mu).max() > 0.01  # a map of boundary positions kept


def test_cli_xdmf_in_and_out(face, folder):
    """``qcfem remesh IN.xdmf -o OUT.xdmf`` (and ``.bp``, and a picture, which asks for
    the gathered arrays) under mpiexec: the serial mesh and report; ``--target`` with an
    XDMF/HDF5 input is an error before any work, naming the option."""
    from qcfem.cli import main

    path, data = face
    out = folder / f"cli-np{WORLD.size}.xdmf"
    report = folder / f"cli-np{WORLD.size}.json"
    args = ["remesh", str(path), "-o", str(out), "--report", str(report), "--quiet"]
    assert main(args) == 0
    assert main(["remesh", str(path), "-o", str(out.with_suffix(".bp")), "--quiet"]) == 0
    code = main(["map", str(path), "--target", str(path), "-o", str(folder / "t.vtu"), "--quiet"])
    assert code == 2
    merged = folder / f"merged-np{WORLD.size}.vtu"
    assert main(["remesh", str(path), "-o", str(merged), "--merge-vertices", "--quiet"]) == 2
    assert not merged.exists()
    if WORLD.rank == 0:
        import json

        ser = qcfem.remesh(data.points, data.cells, comm=MPI.COMM_SELF)
        ser.save(folder / "cli-serial.vtu")
        _same_fields(meshio.read(out), meshio.read(folder / "cli-serial.vtu"))
        written = json.loads(report.read_text())
        assert written["processes"] == WORLD.size
        assert written["output_min_angle_deg"] == pytest.approx(
            ser.report["output_min_angle_deg"], rel=1e-8
        )
        assert not (folder / "t.vtu").exists()
    WORLD.barrier()


def test_parallel_xdmf_bad_input_names_cells(face, folder):
    """A file read in parallel with one cell listed the other way round: a MeshError on
    every rank naming it (file numbering) among the cells at the edges in dispute."""
    import re

    _, data = face
    cells = data.cells.copy()
    cells[7] = cells[7, ::-1]
    path = folder / "bad.xdmf"
    if WORLD.rank == 0:
        meshio.write(path, meshio.Mesh(data.points, [("triangle", cells)]), compression=None)
    WORLD.barrier()
    with pytest.raises(qcfem.MeshError, match="not consistently oriented") as caught:
        qcfem.load(path)
    named = re.search(r"\(cells ([\d, ]+)", str(caught.value))
    assert named is not None and 7 in [int(i) for i in named.group(1).split(",")]
