"""Shared cases of the dolfinx-in, Functions-out tests (serial and under mpiexec)."""

import numpy as np
from mpi4py import MPI

import qcfem
from qcfem import fenicsx
from qcfem.examples import gmsh_shapes


def lifted(x: np.ndarray) -> np.ndarray:
    """``x -> (3, N)``: the cylinder's top circle lifted by up to 80% of its height."""
    out = np.array(x, dtype=np.float64, copy=True)
    top = x[2] > 1.0
    theta = np.arctan2(x[1], x[0])
    out[2] = np.where(top, 2.0 * (1.0 + 0.8 * 0.5 * (1.0 + np.cos(theta))), x[2])
    return out


def gathered(mesh) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The mesh as rank-0 arrays in dolfinx's global node and cell numbering (tests only).

    Quadrilaterals are listed cyclically, as files list them (dolfinx's tensor
    order ``a, b, d, c`` becomes ``a, b, c, d``).
    """
    comm = mesh.comm
    gmap, cmap = mesh.geometry.index_map(), mesh.topology.index_map(2)
    n, m = gmap.size_local, cmap.size_local
    nodes = gmap.local_to_global(np.arange(n, dtype=np.int32))
    dofmap = mesh.geometry.dofmaps[0][:m]
    k = dofmap.shape[1]
    cells = gmap.local_to_global(dofmap.ravel().astype(np.int32)).reshape(-1, k)
    if k == 4:
        cells = cells[:, [0, 1, 3, 2]]
    cell_ids = cmap.local_to_global(np.arange(m, dtype=np.int32))
    parts = comm.gather((nodes, mesh.geometry.x[:n], cell_ids, cells), root=0)
    if comm.rank != 0:
        return None, None
    points = np.zeros((gmap.size_global, 3))
    topo = np.zeros((cmap.size_global, k), dtype=np.int64)
    for nid, x, cid, c in parts:
        points[nid] = x
        topo[cid] = c
    return points, topo


def gathered_cells(result: fenicsx.MapFunctions, name: str) -> np.ndarray | None:
    """A DG0 result Function per global cell on rank 0."""
    u = getattr(result, name)
    mesh = u.function_space.mesh
    cmap = mesh.topology.index_map(2)
    m = cmap.size_local
    bs = u.function_space.dofmap.index_map_bs
    values = u.x.array.reshape(-1, bs)[u.function_space.dofmap.list[:m, 0]]
    parts = mesh.comm.gather((cmap.local_to_global(np.arange(m, dtype=np.int32)), values), root=0)
    if mesh.comm.rank != 0:
        return None
    out = np.zeros((cmap.size_global, bs))
    for index, v in parts:
        out[index] = v
    return out


def gathered_map(result: fenicsx.MapFunctions) -> np.ndarray | None:
    """The mapped positions per global geometry node of the map's mesh on rank 0."""
    V = result.map.function_space
    mesh = V.mesh
    gmap = mesh.geometry.index_map()
    node = np.empty(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, np.int32)
    node[V.dofmap.list] = mesh.geometry.dofmaps[0]
    ids = gmap.local_to_global(node)
    parts = mesh.comm.gather((ids, result.map.x.array.reshape(-1, 3)), root=0)
    if mesh.comm.rank != 0:
        return None
    out = np.zeros((gmap.size_global, 3))
    for index, values in parts:
        out[index] = values
    return out


def compare_with_numpy_path(
    size: float = 0.25, max_iter: int = 6, ghosted: bool = True, quads: bool = False
) -> dict | None:
    """The gmsh cylinder: the dolfinx path and the numpy path give the same map (rank 0)."""
    comm = MPI.COMM_WORLD
    mesh = gmsh_shapes.dolfinx_mesh("cylinder", size, comm, ghosted=ghosted, quads=quads)
    result = fenicsx.teichmuller_map_functions(mesh, boundary=lifted, max_iter=max_iter, tol=0)
    points, cells = gathered(mesh)
    target = lifted(points.T).T if comm.rank == 0 else None
    reference = qcfem.teichmuller_map(points, cells, target=target, max_iter=max_iter, tol=0)
    image = gathered_map(result)
    mu_abs = gathered_cells(result, "mu_abs")
    mu = gathered_cells(result, "mu")
    K = gathered_cells(result, "K")
    if comm.rank != 0:
        return None
    return {
        "map": np.abs(image - reference.points).max(),
        "mu_abs": np.abs(mu_abs[:, 0] - np.abs(reference.mu)).max(),
        "mu": np.abs(mu[:, 0] + 1j * mu[:, 1] - reference.mu).max(),
        "K": np.abs(K[:, 0] - (1 + np.abs(reference.mu)) / (1 - np.abs(reference.mu))).max(),
        "iterations": (len(result.history), len(reference.history)),
        "stop": (result.stop_reason, reference.report["stop_reason"]),
    }


#: The figures of a map's report that depend on the map, compared across the paths.
REPORT_FIGURES = (
    "vertices",
    "cells",
    "cell_type",
    "method",
    "prescribed_coordinates",
    "qc_distortion",
    "mu_abs_mean",
    "mu_abs_max",
    "mu_abs_min",
    "mu_abs_std",
    "folds",
    "fold_cells",
    "min_angle_deg",
    "max_angle_deg",
    "area_ratio",
    "max_deviation",
    "normal_residual",
    "iterations",
    "stop_reason",
    "best_iteration",
    "teichmuller_gap",
)


def mirrored(x: np.ndarray) -> np.ndarray:
    """``x -> (3, N)``: the unit square mirrored onto ``[0.5, 1.5] x [0, 0.5]``.

    Its LSQC map is this affine map: every cell folds (``|mu| = 3``), and half
    of the image lies off the square, above cells that may be on other ranks.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    out[0] = 1.5 - x[0]
    out[1] = 0.5 * x[1]
    return out


def square_mesh(comm: MPI.Comm, ghosted: bool = True):
    """The unit square of 16 x 16 intervals (512 triangles) as a distributed dolfinx mesh."""
    import dolfinx.mesh

    from qcfem.examples import shapes
    from qcfem.mesh.surface import coordinate_element

    points, cells = shapes.rectangle(16, 16)
    rank0 = comm.rank == 0
    mode = dolfinx.mesh.GhostMode.shared_facet if ghosted else dolfinx.mesh.GhostMode.none
    return dolfinx.mesh.create_mesh(
        comm,
        cells if rank0 else np.zeros((0, 3), np.int64),
        coordinate_element("triangle"),
        points if rank0 else np.zeros((0, 3)),
        dolfinx.mesh.create_cell_partitioner(mode, 2),
    )


def compare_reports(case: str, ghosted: bool = True, quads: bool = False) -> dict | None:
    """The dolfinx path's report on ``COMM_WORLD`` against the numpy API's, serially.

    ``case``: ``"cylinder"`` (the Teichmüller map of the lifted gmsh cylinder)
    or ``"mirror"`` (the LSQC map of the unit square onto its mirror image).
    The numpy API runs on ``COMM_SELF`` on rank 0, on the gathered mesh (its
    cells in dolfinx's global numbering, so ``fold_cells`` compare).

    Returns:
        On rank 0: ``{"ours": ..., "serial": ...}`` the two reports' dictionaries
        and ``"keys"`` the keys of each (``None`` elsewhere).
    """
    comm = MPI.COMM_WORLD
    if case == "cylinder":
        mesh = gmsh_shapes.dolfinx_mesh("cylinder", 0.25, comm, ghosted=ghosted, quads=quads)
        result = fenicsx.teichmuller_map_functions(mesh, boundary=lifted, max_iter=6, tol=0)
        boundary, run = lifted, qcfem.teichmuller_map
        extra: dict = {"max_iter": 6, "tol": 0}
    else:
        mesh = square_mesh(comm, ghosted)
        result = fenicsx.lsqc_map_functions(mesh, boundary=mirrored)
        boundary, run, extra = mirrored, qcfem.lsqc_map, {}
    points, cells = gathered(mesh)
    if comm.rank != 0:
        return None
    target = boundary(points.T).T
    serial = run(points, cells, target=target, comm=MPI.COMM_SELF, **extra)
    ours = result.report
    return {
        "ours": ours.as_dict(),
        "serial": serial.report.as_dict(),
        "keys": (ours.keys(), serial.report.keys()),
        "type": type(ours).__name__,
    }


def assert_same_figures(found: dict, rtol: float = 1e-9) -> None:
    """The two reports of :func:`compare_reports` agree on every figure of the map."""
    ours, serial = found["ours"], found["serial"]
    assert found["type"] == "MapReport" and found["keys"][0] == found["keys"][1]
    for key in REPORT_FIGURES:
        if key not in serial:
            continue
        a, b = ours[key], serial[key]
        if isinstance(b, float):
            assert a == pytest_approx(b, rtol), (key, a, b)
        else:
            assert a == b, (key, a, b)


def pytest_approx(value: float, rtol: float):
    """``pytest.approx`` with an absolute floor for figures that are (near) zero."""
    import pytest

    return pytest.approx(value, rel=rtol, abs=1e-12)
