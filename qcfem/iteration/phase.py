"""Post-processing of the Beltrami coefficient (paper, Algorithm 4).

The norm is projected onto its mean and the phase ``mu/|mu|`` gets one Jacobi
step through the edges: every edge takes the mean of the phases of its cells,
each moved into the edge's direction, and every cell takes back the mean over
its edges.  A coefficient measured along a direction at angle ``theta`` from the
first edge is ``exp(-2 i theta) mu`` (Lemma 3.4 with the convention of
``docs/conventions.md``, moving mu between frames).

Works on dolfinx topology: local cell-to-edge connectivity of owned and ghost
cells.  The mesh is ghosted across shared edges, so every edge of an owned
cell sees both of its cells on this rank and the smoothed phase of an owned
cell is exactly the serial one (a sum of two terms does not depend on their
order).

Issue 24 adds two smoothers at a length scale, a fixed fraction of the
surface's diameter, each one sparse solve on the dual graph of the cells
(:class:`DualGraph`) whose matrix is factorised once (:class:`CellSystem`):
:class:`DiffusionPhaseSmoother` (stage 1: connection diffusion, unfolds a
folded start) and :class:`HarmonicPhaseSmoother` (stage 2: the nearest phase
whose argument is harmonic, the Teichmüller form).  Information then crosses
the surface in a number of iterations that does not depend on the mesh, where
one Jacobi step of Algorithm 4 moves it by one cell per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from mpi4py import MPI

from qcfem.lsqc.linear import _unique_prefix
from qcfem.mesh.surface import SurfaceMesh


class PhaseSmoother:
    """Edge-based phase smoothing and norm projection of a per-cell coefficient.

    Args:
        surface: The surface (ghosted across shared edges).
        edge_theta: ``(num_local_cells, num_edges)`` direction of every local
            edge of every local cell in the cell's reference shape
            (:attr:`qcfem.lsqc.structure.CellFrames.edge_theta`).
        weights: Optional ``(num_local_cells,)`` cell weights for the mean of
            ``|mu|`` (e.g. areas); default the plain mean over all cells.
    """

    def __init__(
        self,
        surface: SurfaceMesh,
        edge_theta: np.ndarray,
        weights: np.ndarray | None = None,
    ) -> None:
        topology = surface.mesh.topology
        c2e = topology.connectivity(2, 1)
        num_edges_local = topology.index_map(1).size_local + topology.index_map(1).num_ghosts
        k = edge_theta.shape[1]
        self.comm = surface.comm
        self.num_owned = surface.num_owned_cells
        self.cell_edges = np.asarray(c2e.array, dtype=np.int64).reshape(-1, k)
        self.to_edge = np.exp(-2j * edge_theta)
        self.num_edges = num_edges_local
        self.edge_count = np.bincount(self.cell_edges.ravel(), minlength=num_edges_local)
        self.weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        if self.weights is None:
            self.total_weight = float(surface.num_input_cells)
        else:
            self.total_weight = self.comm.allreduce(
                float(self.weights[: self.num_owned].sum()), op=MPI.SUM
            )

    def mean_norm(self, mu: np.ndarray) -> float:
        """Mean of ``|mu|`` over all cells of all ranks (weighted if set)."""
        a = np.abs(mu[: self.num_owned])
        local = float(
            a.sum() if self.weights is None else (a * self.weights[: self.num_owned]).sum()
        )
        return self.comm.allreduce(local, op=MPI.SUM) / self.total_weight

    def smooth_phase(self, mu: np.ndarray) -> np.ndarray:
        """One Jacobi step on the phase ``mu/|mu|`` through the edges.

        Args:
            mu: ``(num_local_cells,)`` complex, with valid ghost values.

        Returns:
            ``(num_local_cells,)`` unit complex phases; only owned rows are
            meaningful (ghost cells lack some neighbours).
        """
        norm = np.abs(mu)
        phase = np.divide(mu, norm, out=np.zeros_like(mu), where=norm > 0)
        local_edge = self.to_edge * phase[:, None]
        idx = self.cell_edges.ravel()
        edge = np.bincount(idx, weights=local_edge.real.ravel(), minlength=self.num_edges) + 1j * (
            np.bincount(idx, weights=local_edge.imag.ravel(), minlength=self.num_edges)
        )
        edge /= np.maximum(self.edge_count, 1)
        back = (np.conj(self.to_edge) * edge[self.cell_edges]).mean(axis=1)
        return np.exp(1j * np.angle(back))

    def __call__(self, mu: np.ndarray) -> np.ndarray:
        """``|mu|_avg S(exp(i arg mu))``: the smoothed coefficient (Algorithm 4)."""
        return self.mean_norm(mu) * self.smooth_phase(mu)

    def destroy(self) -> None:
        """Nothing to free: Algorithm 4 holds numpy arrays only (the length-scale
        smoothers below hold PETSc objects)."""


# -- smoothing at a length scale (issue 24) ------------------------------------------------
@dataclass(frozen=True)
class DualGraph:
    """The dual graph of the local cells (owned and ghost): one link per shared edge.

    Attributes:
        a, b: The two local cells of every edge shared by two local cells.
        ta, tb: Their transports ``t_{T,e} = exp(-2 i theta_{T,e})`` into the
            edge's direction (Algorithm 4's factor).
        w: Link weights ``w_ab = |e| / |c_a - c_b|`` (the two-point flux through
            the centroids; scale-free).
        area: Area of every local cell (``M = diag(area)``).
        interior: Every edge of the cell is shared (exact on owned cells: the
            mesh is ghosted across shared edges).
        diameter: The surface's size over all ranks: twice the largest distance of
            a vertex from the centroid (:func:`_extent`).
        h: Mean cell size ``sqrt(2 total area / cells)`` over all ranks.
    """

    a: np.ndarray
    b: np.ndarray
    ta: np.ndarray
    tb: np.ndarray
    w: np.ndarray
    area: np.ndarray
    interior: np.ndarray
    diameter: float
    h: float

    def owned_rows(self, num_owned: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The links as rows of owned cells: (row cell, other cell, link index)."""
        oa, ob = self.a < num_owned, self.b < num_owned
        row = np.concatenate([self.a[oa], self.b[ob]])
        other = np.concatenate([self.b[oa], self.a[ob]])
        link = np.concatenate([np.flatnonzero(oa), np.flatnonzero(ob)])
        return row, other, link


def _cell_areas(x: np.ndarray) -> np.ndarray:
    """Areas of cells given by their points ``(cells, k, 3)`` (quads in tensor order)."""
    if x.shape[1] == 4:  # tensor order (a, b, d, c): diagonals a -> d and b -> c
        d1, d2 = x[:, 3] - x[:, 0], x[:, 2] - x[:, 1]
    else:
        d1, d2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    return 0.5 * np.linalg.norm(np.cross(d1, d2), axis=1)


def _extent(surface: SurfaceMesh) -> float:
    """Twice the largest distance of a vertex from the centroid, over all ranks.

    The size the smoothing lengths are fractions of.  It equals the bounding-box
    diagonal of a square and, unlike that, does not change when the input is
    rotated (as :meth:`qcfem.iteration.qc.QCIteration._extent`), so neither does the
    iteration.
    """
    geometry = surface.mesh.geometry
    x = geometry.x[: geometry.index_map().size_local]
    comm = surface.comm
    total = np.zeros(4)
    comm.Allreduce(np.append(x.sum(axis=0), x.shape[0]), total, op=MPI.SUM)
    local = float(np.sqrt(((x - total[:3] / total[3]) ** 2).sum(axis=1).max(initial=0.0)))
    return 2.0 * comm.allreduce(local, op=MPI.MAX)


def dual_graph(surface: SurfaceMesh, smoother: PhaseSmoother) -> DualGraph:
    """The :class:`DualGraph` of ``surface``, in the frames of ``smoother`` (Algorithm 4).

    Args:
        surface: The surface (ghosted across shared edges).
        smoother: Gives the cells' local edges and their transports.
    """
    import dolfinx.mesh

    mesh = surface.mesh
    x = surface.local_cell_points()
    n, k = x.shape[0], smoother.cell_edges.shape[1]
    area = _cell_areas(x)
    flat = smoother.cell_edges.ravel()
    order = np.argsort(flat, kind="stable")
    e_sorted = flat[order]
    first = np.ones(e_sorted.size, bool)
    first[1:] = e_sorted[1:] != e_sorted[:-1]
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, e_sorted.size))
    pair = starts[counts == 2]
    ia, ib = order[pair], order[pair + 1]
    a, b = ia // k, ib // k
    ends = mesh.geometry.x[
        dolfinx.mesh.entities_to_geometry(mesh, 1, e_sorted[pair].astype(np.int32))
    ]
    centroid = x.mean(axis=1)
    dist = np.linalg.norm(centroid[a] - centroid[b], axis=1)
    w = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) / np.maximum(dist, 1e-300)
    interior = np.bincount(a, minlength=n) + np.bincount(b, minlength=n) == k
    comm = surface.comm
    total = comm.allreduce(float(area[: smoother.num_owned].sum()), op=MPI.SUM)
    to_edge = smoother.to_edge.ravel()
    return DualGraph(
        a=a,
        b=b,
        ta=to_edge[ia],
        tb=to_edge[ib],
        w=w,
        area=area,
        interior=interior,
        diameter=_extent(surface),
        h=float(np.sqrt(2.0 * total / surface.num_input_cells)),
    )


def _petsc() -> Any:
    """``petsc4py.PETSc``, imported on use and typed ``Any``: its stubs want
    ``PETSc.Comm`` and sequences where mpi4py communicators and numpy arrays are
    taken (the one place this module meets them)."""
    from petsc4py import PETSc

    return PETSc


#: MUMPS's ICNTL(14) of :class:`CellSystem`: its workspace as a percentage above the
#: analysis's estimate (MUMPS's default 20 was too little on 3 processes).
WORKSPACE_PERCENT = 100


class CellSystem:
    """Distributed sparse matrices on the cells (``bs`` unknowns each) and their solver.

    Rows of the owned cells, columns through the cells' global indices
    (dolfinx's cell index map), assembled from COO triplets (repeated entries
    are summed).  MUMPS LDL^T, factorised once per operator: both smoothers' operators
    are symmetric positive definite, and LU's factor took 4 GB at 1.28M cells
    (``docs/scaling.md``; LDL^T: a 320k remesh's peak 3253 -> 3011 MiB).  With ``bs > 1``
    MUMPS orders the graph of the cells, not of their unknowns (ICNTL(15) = -bs, the
    matrix's block size): at 320k cells the diffusion smoother's factorisation took
    5.8 s, now 3.7 s.  The PETSc objects are private, under an options prefix of their
    own (:func:`qcfem.lsqc.linear._unique_prefix`, as
    :class:`~qcfem.lsqc.linear.LinearSystem`), so that a user's global PETSc options do
    not reach them; :meth:`destroy` frees them (collective; idempotent).

    Args:
        surface: The surface whose cells are the unknowns.
        bs: Unknowns per cell.
    """

    def __init__(self, surface: SurfaceMesh, bs: int = 1) -> None:
        PETSc = _petsc()
        imap = surface.mesh.topology.index_map(2)
        self.comm = surface.comm
        self.bs = bs
        self.num_owned = int(imap.size_local)
        n_local = imap.size_local + imap.num_ghosts
        self._global = np.asarray(
            imap.local_to_global(np.arange(n_local, dtype=np.int32)), np.int64
        )
        self._sizes = ((bs * imap.size_local, bs * imap.size_global),) * 2
        self._prefix = _unique_prefix("qcfem_phase_")
        self._workspace_option = f"{self._prefix}mat_mumps_icntl_14"
        self._matrices: list[Any] = []
        self._ksp: Any = PETSc.KSP().create(self.comm)
        self._ksp.setOptionsPrefix(self._prefix)
        self._ksp.setType(PETSc.KSP.Type.PREONLY)
        pc = self._ksp.getPC()
        pc.setType(PETSc.PC.Type.CHOLESKY)  # LDL^T: the operators are SPD; half LU's factor
        pc.setFactorSolverType("mumps")
        # LDL^T's pivoting outgrew MUMPS's estimated workspace on 3 processes (INFOG(1)
        # = -9): room for twice the estimate, which pages in only what it uses
        PETSc.Options()[self._workspace_option] = WORKSPACE_PERCENT
        self._ksp.setFromOptions()  # only options under the private prefix
        self._destroyed = False

    def matrix(self, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> Any:
        """A matrix from local ``(row, col)`` cell-dof pairs (``cell * bs + component``)."""
        PETSc = _petsc()
        bs = self.bs

        def glob(i: np.ndarray) -> np.ndarray:
            return (bs * self._global[i // bs] + i % bs).astype(PETSc.IntType)

        A = PETSc.Mat().create(comm=self.comm)
        A.setOptionsPrefix(f"{self._prefix}A{len(self._matrices)}_")
        A.setSizes(self._sizes, bsize=bs)  # PETSc then gives MUMPS ICNTL(15) = -bs
        A.setType(PETSc.Mat.Type.AIJ)
        A.setPreallocationCOO(glob(rows), glob(cols))
        A.setValuesCOO(values.astype(PETSc.ScalarType), addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()
        return self.keep(A)

    def keep(self, A: Any) -> Any:
        """Own ``A`` (a matrix made from this system's): :meth:`destroy` frees it."""
        self._matrices.append(A)
        return A

    def vector(self, owned: np.ndarray) -> Any:
        """A vector of the owned rows (the caller destroys it)."""
        PETSc = _petsc()
        v = PETSc.Vec().createMPI(self._sizes[0], comm=self.comm)
        v.array[:] = owned
        return v

    def factor(self, A: Any) -> None:
        """Make ``A`` the operator of :meth:`solve` and factorise it (MUMPS LDL^T)."""
        self._ksp.setOperators(A)
        self._ksp.setUp()

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """The solution for the owned rows ``rhs`` with the factorised operator."""
        b, x = self.vector(rhs), self.vector(np.zeros_like(rhs))
        try:
            self._ksp.solve(b, x)
            reason = self._ksp.getConvergedReason()
            if reason < 0:
                raise RuntimeError(f"the phase smoothing solve failed (KSP reason {reason})")
            return x.array.copy()
        finally:
            b.destroy()
            x.destroy()

    def destroy(self) -> None:
        """Free the KSP and every matrix (collective; idempotent)."""
        if self._destroyed:
            return
        self._ksp.destroy()
        _petsc().Options().delValue(self._workspace_option)
        for A in self._matrices:
            A.destroy()
        self._matrices = []
        self._destroyed = True

    @property
    def destroyed(self) -> bool:
        """Whether :meth:`destroy` has been called."""
        return self._destroyed


def _unit(mu: np.ndarray) -> np.ndarray:
    """The phase ``mu/|mu|`` (1 where ``mu = 0``)."""
    norm = np.abs(mu)
    return np.divide(mu, norm, out=np.ones_like(mu), where=norm > 0)


class DiffusionPhaseSmoother(PhaseSmoother):
    """Stage 1: implicit connection diffusion of the phase at a length scale (issue 24).

    Solves ``(M + tau L_c) phi = M phi0`` and returns ``phi/|phi|`` (report §2.1):
    ``M`` the cell areas, ``L_c = D^H W D`` the connection Laplacian of the
    :class:`DualGraph` (``(D phi)_e = t_a phi_a - t_b phi_b``, the jump of the
    phase in the edge's frame with Algorithm 4's transport ``t = exp(-2 i
    theta)``), ``tau = (length * diameter)^2``.  A mode of wavelength
    ``lambda`` is damped by ``1 / (1 + tau (2 pi / lambda)^2)`` whatever the
    mesh, so one iteration carries information across the surface.  Complex
    linear, so it passes through ``phi = 0``: it removes the phase vortices
    that the folds of a least-squares start leave.  Exact (a fixed point) for a
    parallel phase (``L_c phi0 = 0``); biased for any other, which
    :class:`HarmonicPhaseSmoother` is not.  Hermitian positive definite, solved
    in its real 2x2-block form (two unknowns per cell), factorised once.

    Args:
        surface, edge_theta, weights: As :class:`PhaseSmoother`.
        length: The diffusion length over the surface's diameter.
    """

    def __init__(
        self,
        surface: SurfaceMesh,
        edge_theta: np.ndarray,
        weights: np.ndarray | None = None,
        length: float = 0.1,
    ) -> None:
        super().__init__(surface, edge_theta, weights)
        g = dual_graph(surface, self)
        n0 = self.num_owned
        self.tau = (length * g.diameter) ** 2
        self.area = g.area[:n0]
        row, other, link = g.owned_rows(n0)
        mine = row == g.a[link]
        t_row = np.where(mine, g.ta[link], g.tb[link])
        t_other = np.where(mine, g.tb[link], g.ta[link])
        c = -self.tau * g.w[link] * np.conj(t_row) * t_other  # (L_c)_{row, other}
        diag = self.area + self.tau * np.bincount(row, g.w[link], minlength=n0)[:n0]
        cells = np.arange(n0)
        R = [2 * row, 2 * row, 2 * row + 1, 2 * row + 1, 2 * cells, 2 * cells + 1]
        C = [2 * other, 2 * other + 1, 2 * other, 2 * other + 1, 2 * cells, 2 * cells + 1]
        V = [c.real, -c.imag, c.imag, c.real, diag, diag]
        self.system = CellSystem(surface, bs=2)
        A = self.system.matrix(np.concatenate(R), np.concatenate(C), np.concatenate(V))
        self.system.factor(A)

    def smooth_phase(self, mu: np.ndarray) -> np.ndarray:
        """``phi/|phi|`` with ``(M + tau L_c) phi = M mu/|mu|`` (owned rows; ghosts kept)."""
        phase = _unit(mu)
        n0 = self.num_owned
        rhs = np.empty(2 * n0)
        rhs[0::2] = self.area * phase[:n0].real
        rhs[1::2] = self.area * phase[:n0].imag
        z = self.system.solve(rhs)
        out = phase.copy()
        out[:n0] = np.exp(1j * np.angle(z[0::2] + 1j * z[1::2]))
        return out

    def destroy(self) -> None:
        """Free the PETSc objects (collective; idempotent)."""
        self.system.destroy()


class HarmonicPhaseSmoother(PhaseSmoother):
    """Stage 2: the nearest phase whose argument is harmonic (Teichmüller form, issue 24).

    A Teichmüller coefficient is ``k conj(q)/|q|`` with ``q`` holomorphic, so
    its argument ``alpha = -arg q`` is harmonic away from the zeros of ``q``
    (Weber, Myles and Zorin).  In the frames of Algorithm 4 the transported
    differences ``d_ab = arg(t_a phi_a conj(t_b phi_b))`` across the edges form
    a co-closed 1-form for a Teichmüller phase, also on a curved surface, with
    no global angle (any genus; the zeros of ``q`` stay where the map puts
    them).  The new phase is ``phi0 exp(i delta)`` with (report §2.2)

        delta = argmin ||delta||_M^2 + tau ||L(alpha0 + delta)||^2_{D_I}
                + tau2 <L(alpha0 + delta), alpha0 + delta>,

    i.e. ``(M + tau L D_I L + tau2 L) delta = -(tau L D_I + tau2) (L alpha0)``,
    ``L`` the dual-graph Laplacian, ``(L alpha0)_a = sum_b w_ab d_ab``
    (:meth:`defect`), ``D_I`` the inverse areas of the interior cells (0 on the
    boundary cells: a holomorphic ``q`` has no boundary condition),
    ``tau = (length * diameter)^4`` (wavenumber ``kappa`` damped by
    ``1/(1 + tau kappa^4)``) and ``tau2 = (local * h)^2``, a mesh-scale
    diffusion like Algorithm 4's that holds the boundary cells.  Harmonic
    arguments are fixed points of the first two terms for every ``tau``.  The
    matrix is real SPD and fixed: factorised once, one solve per call.

    Args:
        surface, edge_theta, weights: As :class:`PhaseSmoother`.
        length: The bi-Laplacian's length over the surface's diameter.
        local: The mesh-scale diffusion length in mean cell sizes ``h``.
    """

    def __init__(
        self,
        surface: SurfaceMesh,
        edge_theta: np.ndarray,
        weights: np.ndarray | None = None,
        length: float = 0.1,
        local: float = 1.0,
    ) -> None:
        PETSc = _petsc()
        super().__init__(surface, edge_theta, weights)
        self.graph = g = dual_graph(surface, self)
        n0 = self.num_owned
        self.tau = (length * g.diameter) ** 4
        self.tau2 = (local * g.h) ** 2
        row, other, link = g.owned_rows(n0)
        deg = np.bincount(row, g.w[link], minlength=n0)[:n0]
        cells = np.arange(n0)
        self.system = s = CellSystem(surface, bs=1)
        self._L = s.matrix(
            np.concatenate([row, cells]),
            np.concatenate([other, cells]),
            np.concatenate([-g.w[link], deg]),
        )
        d = s.vector(np.where(g.interior[:n0], 1.0 / g.area[:n0], 0.0))
        self._LD = s.keep(self._L.copy())
        self._LD.diagonalScale(R=d)  # L D_I
        d.destroy()
        A = s.keep(self._LD.matMult(self._L))  # L D_I L
        A.scale(self.tau)
        A.axpy(self.tau2, self._L, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        m = s.vector(g.area[:n0])
        A.setDiagonal(m, addv=PETSc.InsertMode.ADD_VALUES)
        m.destroy()
        s.factor(A)

    def defect(self, phase: np.ndarray) -> np.ndarray:
        """``(L alpha)_a = sum_b w_ab d_ab`` for every local cell (exact on owned cells)."""
        g = self.graph
        wd = g.w * np.angle(g.ta * phase[g.a] * np.conj(g.tb * phase[g.b]))
        n = phase.size
        return np.bincount(g.a, wd, minlength=n) - np.bincount(g.b, wd, minlength=n)

    def smooth_phase(self, mu: np.ndarray) -> np.ndarray:
        """``phi0 exp(i delta)``, ``phi0 = mu/|mu|`` (owned rows; ghosts kept)."""
        phase = _unit(mu)
        n0 = self.num_owned
        defect = self.defect(phase)[:n0]
        hv, rhs = self.system.vector(defect), self.system.vector(np.zeros(n0))
        try:
            self._LD.mult(hv, rhs)
            r = -(self.tau * rhs.array + self.tau2 * defect)
        finally:
            hv.destroy()
            rhs.destroy()
        delta = self.system.solve(r)
        out = phase.copy()
        out[:n0] = phase[:n0] * np.exp(1j * delta)
        return out

    def destroy(self) -> None:
        """Free the PETSc objects (collective; idempotent)."""
        self.system.destroy()
