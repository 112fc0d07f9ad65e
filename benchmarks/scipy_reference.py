"""A straightforward NumPy/SciPy implementation of the QC Iteration (Algorithm 2).

Unconstrained case, native structure, Dirichlet data, serial.  It is written
from ``shared/design/discrete-formulation.md`` only, without qcfem's forms, so
that agreement with qcfem validates both:

* per cell ``T = (p0, p1, p2)`` (consistently oriented input), the reference
  triangle ``w0 = 0, w1 = 1, w2 = (sin a1 / sin a2) exp(i a0)`` from the cell's
  own angles, ``K = [[1, Re w2], [0, Im w2]]``;
* ``[F_x | F_y] = [f1 - f0 | f2 - f0] K^-1`` (P1, so ``grad(f) J`` is the edge
  matrix), ``N`` the unit normal of ``(p1 - p0) x (p2 - p0)``;
* ``2 D = (s, w)`` with ``s = mu2 N.F_x - (1 + mu1) N.F_y`` and
  ``w = (1 - mu1) F_x - mu2 N x F_x + (1 + mu1) N x F_y - mu2 F_y``, linear in
  the 9 nodal values: ``2 D = B_T f_T`` with ``B_T`` of shape 4 x 9;
* ``QC_mu(f) = sum_T 2 |D|^2 area_T = sum_T |B_T f_T|^2 Im(w2) / 4``, so the
  element matrix is ``(Im(w2) / 2) B_T^T B_T`` (the Hessian of ``QC / 2``);
* Dirichlet elimination, ``scipy.sparse.linalg.spsolve``;
* Beltrami coefficient ``q = v- conj(v+) / |v+|^2`` (Algorithm 3),
  edge phase smoothing (Algorithm 4), line search (Section 5.4), clipped to
  ``[0, 1]``.

Everything is vectorised over cells with NumPy; there is no Python loop over
cells or edges.

Run ``python benchmarks/scipy_reference.py --check`` to compare with qcfem on a
5k-cell cylinder for 10 iterations (positions must agree to 1e-8), or without
``--check`` to time the reference alone at ``--sizes``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

PHASES = ("assemble", "solve", "qc", "beltrami", "smooth", "line_search")


def _cross_matrix(n: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` matrices ``[n]_x`` with ``[n]_x v = n x v``."""
    z = np.zeros(n.shape[0])
    return np.stack(
        [
            np.stack([z, -n[:, 2], n[:, 1]], axis=1),
            np.stack([n[:, 2], z, -n[:, 0]], axis=1),
            np.stack([-n[:, 1], n[:, 0], z], axis=1),
        ],
        axis=1,
    )


def _qmul(a, u, b, w):
    """Quaternion product ``(a, u)(b, w)``; scalars ``(m,)``, vectors ``(m, 3)``."""
    return (
        a * b - np.einsum("ij,ij->i", u, w),
        a[:, None] * w + b[:, None] * u + np.cross(u, w),
    )


@dataclass
class Record:
    """One iteration of :meth:`ScipyQC.run` (as :class:`qcfem.iteration.qc.IterationRecord`)."""

    iteration: int
    qc: float
    qc_line_search: float
    step: float | None
    mu_abs_mean: float
    seconds: dict[str, float] = field(default_factory=dict)


class ScipyQC:
    """The QC Iteration on a triangle surface with prescribed vertices, in SciPy.

    Args:
        points: ``(n, 3)`` source positions.
        cells: ``(m, 3)`` consistently oriented triangles.
        fixed: ``(n,)`` bool, vertices whose three coordinates are prescribed.
        target: ``(n, 3)`` target positions (used where ``fixed``).
    """

    def __init__(
        self, points: np.ndarray, cells: np.ndarray, fixed: np.ndarray, target: np.ndarray
    ) -> None:
        t0 = time.perf_counter()
        self.points = np.asarray(points, dtype=np.float64)
        self.cells = np.asarray(cells, dtype=np.int64)
        n, m = self.points.shape[0], self.cells.shape[0]
        p = self.points[self.cells]  # (m, 3, 3)
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        normal = np.cross(e1, e2)
        self.N = normal / np.linalg.norm(normal, axis=1, keepdims=True)

        # Native structure: the reference triangle of the cell's own angles.
        angles = np.empty((m, 3))
        for i in range(3):
            a = p[:, (i + 1) % 3] - p[:, i]
            b = p[:, (i + 2) % 3] - p[:, i]
            angles[:, i] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1))
        a0, a1, a2 = angles.T
        self.w2 = np.sin(a1) / np.sin(a2) * np.exp(1j * a0)
        re, im = self.w2.real, self.w2.imag
        self.area = 0.5 * im  # area of the reference triangle
        # F_x = sum_a cx[a] f_a, F_y = sum_a cy[a] f_a.
        self.cx = np.broadcast_to(np.array([-1.0, 1.0, 0.0]), (m, 3))
        self.cy = np.stack([(re - 1.0) / im, -re / im, 1.0 / im], axis=1)
        self.Nx = _cross_matrix(self.N)

        # Sparse pattern: dof 3 * vertex + coordinate, 9 per cell.
        dofs = (3 * self.cells[:, :, None] + np.arange(3)).reshape(m, 9)
        self.rows = np.repeat(dofs, 9, axis=1).ravel()
        self.cols = np.tile(dofs, (1, 9)).ravel()
        self.num_dofs = 3 * n
        fixed_dofs = np.repeat(np.asarray(fixed, dtype=bool), 3)
        self.fixed = np.flatnonzero(fixed_dofs)
        self.free = np.flatnonzero(~fixed_dofs)
        self.f_fixed = np.asarray(target, dtype=np.float64).ravel()[self.fixed]

        # Edges, local edge i opposite vertex i; direction in the reference triangle.
        local = np.stack(
            [self.cells[:, [1, 2]], self.cells[:, [0, 2]], self.cells[:, [0, 1]]], axis=1
        )
        keys = np.sort(local.reshape(-1, 2), axis=1)
        _, inverse = np.unique(keys[:, 0] * n + keys[:, 1], return_inverse=True)
        self.cell_edges = inverse.reshape(m, 3)
        self.num_edges = int(inverse.max()) + 1
        self.edge_count = np.bincount(inverse, minlength=self.num_edges)
        theta = np.stack([np.angle(self.w2 - 1.0), np.angle(self.w2), np.zeros(m)], axis=1)
        self.to_edge = np.exp(-2j * theta)
        self.setup_seconds = time.perf_counter() - t0

    # -- the linear solve (Algorithm 1) --------------------------------------------------------
    def operator(self, mu: np.ndarray) -> np.ndarray:
        """``(m, 4, 9)``: ``2 D = B f_T`` for the coefficient ``mu`` (complex, per cell)."""
        m1, m2 = mu.real[:, None], mu.imag[:, None]
        alpha = m2 * self.cx - (1.0 + m1) * self.cy  # s = sum_a alpha_a N.f_a
        beta = (1.0 - m1) * self.cx - m2 * self.cy  # w = sum_a beta_a f_a + gamma_a N x f_a
        gamma = (1.0 + m1) * self.cy - m2 * self.cx
        B = np.empty((mu.size, 4, 3, 3))
        B[:, 0] = alpha[:, :, None] * self.N[:, None, :]
        eye = np.eye(3)
        # B[:, 1:, a, j] = beta_a delta_ij + gamma_a [N]_x[i, j]
        B[:, 1:] = (
            beta[:, None, :, None] * eye[None, :, None, :]
            + gamma[:, None, :, None] * self.Nx[:, :, None, :]
        )
        return B.reshape(mu.size, 4, 9)

    def assemble(self, mu: np.ndarray) -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
        """The free-free block and the right-hand side after Dirichlet elimination."""
        B = self.operator(mu)
        Ke = self.area[:, None, None] * np.einsum("mki,mkj->mij", B, B)
        K = scipy.sparse.coo_matrix(
            (Ke.ravel(), (self.rows, self.cols)), shape=(self.num_dofs, self.num_dofs)
        ).tocsr()
        Kf = K[self.free]
        A = Kf[:, self.free].tocsc()
        b = -(Kf[:, self.fixed] @ self.f_fixed)
        return A, b

    def solve(self, mu: np.ndarray, seconds: dict | None = None) -> np.ndarray:
        """The least-squares QC map ``(n, 3)`` for ``mu``."""
        t0 = time.perf_counter()
        A, b = self.assemble(mu)
        t1 = time.perf_counter()
        x = scipy.sparse.linalg.spsolve(A, b)
        t2 = time.perf_counter()
        f = np.empty(self.num_dofs)
        f[self.free] = x
        f[self.fixed] = self.f_fixed
        if seconds is not None:
            seconds["assemble"] = t1 - t0
            seconds["solve"] = t2 - t1
        return f.reshape(-1, 3)

    # -- per-cell quantities -----------------------------------------------------------------
    def derivatives(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(F_x, F_y)``, each ``(m, 3)``."""
        ft = f[self.cells]  # (m, 3 vertices, 3)
        return np.einsum("ma,maj->mj", self.cx, ft), np.einsum("ma,maj->mj", self.cy, ft)

    def conformal_parts(self, f: np.ndarray):
        """``v+ = (F_x - N F_y)/2`` and ``v- = (F_x + N F_y)/2`` as (scalar, vector) pairs."""
        Fx, Fy = self.derivatives(f)
        nfy_s = -np.einsum("ij,ij->i", self.N, Fy)  # N F_y = (-N.F_y, N x F_y)
        nfy_v = np.cross(self.N, Fy)
        return (-0.5 * nfy_s, 0.5 * (Fx - nfy_v)), (0.5 * nfy_s, 0.5 * (Fx + nfy_v))

    def _times_mu(self, mu: np.ndarray, q):
        """``(mu1 + mu2 N) q`` per cell."""
        return _qmul(mu.real, mu.imag[:, None] * self.N, *q)

    def qc(self, f: np.ndarray, mu: np.ndarray) -> float:
        """``QC_mu(f) = sum_T 2 |D|^2 area_T``."""
        vp, vm = self.conformal_parts(f)
        ms, mv = self._times_mu(mu, vp)
        ds, dv = vm[0] - ms, vm[1] - mv
        return float(np.sum(2.0 * (ds**2 + (dv**2).sum(1)) * self.area))

    def beltrami(self, f: np.ndarray) -> np.ndarray:
        """Algorithm 3: ``q = v- conj(v+) / |v+|^2``, ``mu = (scalar, N . vector)``."""
        (ps, pv), (ms, mv) = self.conformal_parts(f)
        qs, qv = _qmul(ms, mv, ps, -pv)
        r = ps**2 + (pv**2).sum(1)
        return (qs + 1j * np.einsum("ij,ij->i", qv, self.N)) / r

    def smooth(self, mu: np.ndarray) -> np.ndarray:
        """Algorithm 4: ``|mu|`` to its plain mean, one edge Jacobi step on the phase."""
        norm = np.abs(mu)
        phase = np.divide(mu, norm, out=np.zeros_like(mu), where=norm > 0)
        at_edge = self.to_edge * phase[:, None]
        idx = self.cell_edges.ravel()
        edge = np.bincount(idx, at_edge.real.ravel(), self.num_edges) + 1j * np.bincount(
            idx, at_edge.imag.ravel(), self.num_edges
        )
        edge /= np.maximum(self.edge_count, 1)
        back = (np.conj(self.to_edge) * edge[self.cell_edges]).mean(axis=1)
        return norm.mean() * np.exp(1j * np.angle(back))

    def line_search(self, f: np.ndarray, mu_k: np.ndarray, mu_new: np.ndarray) -> float:
        """Section 5.4: ``t0 = <P, R> / |P|^2``.

        ``P = (mu_new - mu_k) v+`` and ``R = v- - mu_k v+``, integrated with the
        reference areas as weights.
        """
        vp, vm = self.conformal_parts(f)
        ks, kv = self._times_mu(mu_k, vp)
        rs, rv = vm[0] - ks, vm[1] - kv
        ps, pv = self._times_mu(mu_new - mu_k, vp)
        num = np.sum((ps * rs + (pv * rv).sum(1)) * self.area)
        den = np.sum((ps**2 + (pv**2).sum(1)) * self.area)
        return float(num / den) if den > 0 else 0.0

    # -- Algorithm 2 -------------------------------------------------------------------------
    def run(
        self,
        max_iter: int,
        tol: float = 0.0,
        stagnation: float = 1e-9,
        clip: bool = True,
        mu0: np.ndarray | None = None,
        callback: Callable[[Record], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, list[Record]]:
        """The QC Iteration with the stopping rules of :class:`qcfem.iteration.qc.QCIteration`.

        Returns:
            The final map ``(n, 3)``, the Beltrami coefficient of that map
            ``(m,)`` and the per-iteration records.
        """
        mu = np.zeros(self.cells.shape[0], complex) if mu0 is None else np.array(mu0, complex)
        threshold = tol * float(self.area.sum())
        history: list[Record] = []
        qc_prev = None
        f = mu_b = None
        for k in range(max_iter):
            seconds: dict[str, float] = {}
            f = self.solve(mu, seconds)
            t = time.perf_counter()
            qc = self.qc(f, mu)
            seconds["qc"] = time.perf_counter() - t
            t = time.perf_counter()
            mu_b = self.beltrami(f)
            seconds["beltrami"] = time.perf_counter() - t
            record = Record(k, qc, qc, None, float(np.abs(mu_b).mean()), seconds)
            done = (tol > 0 and qc <= threshold) or k == max_iter - 1
            if not done:
                t = time.perf_counter()
                mu_s = self.smooth(mu_b)
                seconds["smooth"] = time.perf_counter() - t
                t = time.perf_counter()
                step = self.line_search(f, mu, mu_s)
                if clip:
                    step = min(max(step, 0.0), 1.0)
                mu = mu + step * (mu_s - mu)
                record.step = step
                record.qc_line_search = self.qc(f, mu)
                seconds["line_search"] = time.perf_counter() - t
                if tol > 0 and qc_prev is not None and (qc_prev - qc) <= stagnation * qc_prev:
                    done = True
            history.append(record)
            if callback is not None:
                callback(record)
            qc_prev = qc
            if done or (record.step == 0.0 and tol > 0):
                break
        return f, mu_b, history


# -- command line ----------------------------------------------------------------------------
def check(
    num_cells: int = 5000,
    iterations: int = 10,
    rtol: float = 1e-8,
    perturb: float = 0.0,
    clip: bool = False,
) -> tuple[int, dict]:
    """Run qcfem and the reference on the benchmark cylinder; compare (all ranks).

    Both take the same line-search step: clipped to ``[0, 1]`` or not (qcfem's
    default; on this fold-free problem qcfem's ``|mu|`` cap never binds).
    """
    import common
    from mpi4py import MPI

    import qcfem

    comm = MPI.COMM_WORLD
    case = common.cylinder_case(num_cells, comm=comm, perturb=perturb)
    t0 = time.perf_counter()
    result = qcfem.teichmuller_map(
        case.points,
        case.cells,
        target=case.target,
        fixed=case.fixed,
        max_iter=iterations,
        tol=0.0,
        clip=clip,
        comm=comm,
    )
    t_qcfem = time.perf_counter() - t0
    ok = True
    out = {}
    if comm.rank == 0:
        t0 = time.perf_counter()
        ref = ScipyQC(case.points, case.cells, case.fixed, case.target)
        f, mu_b, history = ref.run(iterations, clip=clip)
        t_ref = time.perf_counter() - t0
        scale = np.abs(result.points).max()
        pos_err = float(np.abs(result.points - f).max())
        mu_err = float(np.abs(result.mu - mu_b).max())
        qc_q = np.array([r.qc for r in result.history])
        qc_r = np.array([r.qc for r in history])
        qc_err = float(np.max(np.abs(qc_q - qc_r) / np.maximum(np.abs(qc_r), 1e-300)))
        steps_q = np.array([r.step if r.step is not None else np.nan for r in result.history])
        steps_r = np.array([r.step if r.step is not None else np.nan for r in history])
        step_err = float(np.nanmax(np.abs(steps_q - steps_r)))
        ok = pos_err <= rtol * scale and len(history) == len(result.history)
        out = {
            "num_cells": case.num_cells,
            "perturb": perturb,
            "clip": clip,
            "iterations": iterations,
            "max_position_difference": pos_err,
            "position_scale": float(scale),
            "max_mu_difference": mu_err,
            "max_relative_qc_difference": qc_err,
            "max_step_difference": step_err,
            "final_qc": [float(qc_q[-1]), float(qc_r[-1])],
            "final_mean_abs_mu": float(np.abs(mu_b).mean()),
            "seconds": {"qcfem": t_qcfem, "scipy": t_ref},
            "passed": bool(ok),
        }
        print(f"check on {case.num_cells} cells, {iterations} iterations, {comm.size} rank(s):")
        for k, v in out.items():
            print(f"  {k}: {v}")
        print("PASSED" if ok else f"FAILED: positions differ by {pos_err:.3e} > {rtol:.0e}")
    ok = comm.bcast(ok, root=0)
    return 0 if ok else 1, out


def main() -> int:
    import common
    from mpi4py import MPI

    p = common.parser("scipy_reference", __doc__.splitlines()[0], [10000, 50000, 100000])
    p.add_argument("--check", action="store_true", help="compare with qcfem and exit")
    p.add_argument("--check-cells", type=int, default=5000)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--rtol", type=float, default=1e-8, help="position tolerance of --check")
    p.add_argument(
        "--perturb",
        type=float,
        default=0.0,
        help="--check on a cylinder with interior vertices jittered by this fraction of a cell",
    )
    args = p.parse_args()
    comm = MPI.COMM_WORLD
    if args.check:
        status, out = check(args.check_cells, args.iterations, args.rtol, args.perturb)
        out_path = common.output_path(args, "scipy_check", comm=comm)
        common.write_json(out_path, {"machine": common.machine_info(comm), "check": out}, comm)
        return status

    rows = []
    for n in args.sizes:
        case = common.cylinder_case(n, comm=comm)
        row = {"cells": case.num_cells}
        if comm.rank == 0:
            ref = ScipyQC(case.points, case.cells, case.fixed, case.target)
            _, _, history = ref.run(args.iterations)
            row["setup"] = ref.setup_seconds
            for ph in PHASES:
                row[ph] = float(np.mean([r.seconds.get(ph, np.nan) for r in history[:-1]]))
            row["iteration"] = float(sum(row[ph] for ph in PHASES))
        rows.append(row)
    common.rprint("SciPy reference, mean seconds per iteration (last iteration excluded):")
    cols = [("cells", "cells", "d"), ("setup", "setup", ".3f")]
    cols += [(ph, ph, ".4f") for ph in PHASES] + [("iteration", "iteration", ".3f")]
    common.table(rows, cols)
    out_path = common.output_path(args, "scipy_reference", comm=comm)
    common.write_json(out_path, {"machine": common.machine_info(comm), "rows": rows}, comm)
    return 0


if __name__ == "__main__":
    sys.exit(main())
