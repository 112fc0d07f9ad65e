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
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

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
