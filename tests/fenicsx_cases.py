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
