"""Anderson acceleration of the QC Iteration's fixed-point map on ``mu``.

With the full smoothing step (``t = 1``, the iteration of Lui et al.) the QC
Iteration is a fixed-point iteration ``mu_{k+1} = G(mu_k)`` (solve, Beltrami
coefficient, Algorithm 4) that converges linearly, with a rate that tends to 1
under refinement (iterations grow like ``h^-1.8`` on the half annulus).
Anderson acceleration (Anderson 1965; Walker and Ni, SIAM J. Numer. Anal. 49,
2011, "type II" with mixing 1) keeps the last ``depth`` differences of the
iterates ``x_i`` and their images ``g_i = G(x_i)`` and proposes

    x_{k+1} = g_k - dG gamma,  gamma = argmin || F_k - dF gamma ||_2,

with ``F_i = g_i - x_i``: the combination of the recent steps whose
linearised residual is smallest.  It has the fixed points of ``G``.  The
inner products are sums over the owned cells of all ranks, so the proposal
does not depend on the partition.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from mpi4py import MPI


class AndersonMixing:
    """Anderson's proposal from the last ``depth + 1`` pairs ``(x_i, g_i)``.

    Args:
        depth: Number of differences kept (``m``).
        comm: Communicator of the distributed vectors.
        num_owned: Leading rows of each vector owned by this rank.
        regularisation: Tikhonov weight relative to the trace of the Gram matrix.
    """

    def __init__(
        self, depth: int, comm: MPI.Comm, num_owned: int, regularisation: float = 1e-10
    ) -> None:
        self.depth = int(depth)
        self.comm = comm
        self.num_owned = int(num_owned)
        self.regularisation = regularisation
        self._pairs: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.depth + 1)

    def reset(self) -> None:
        """Forget the history (after a rejected proposal)."""
        self._pairs.clear()

    def propose(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Record ``(x_k, g_k = G(x_k))``; the accelerated iterate (``g`` at first)."""
        self._pairs.append((x.copy(), g.copy()))
        if self.depth == 0 or len(self._pairs) < 2:
            return g
        n = self.num_owned
        xs = np.stack([p[0] for p in self._pairs])
        gs = np.stack([p[1] for p in self._pairs])
        dF = np.diff(gs - xs, axis=0)
        dG = np.diff(gs, axis=0)
        owned = dF[:, :n].reshape(dF.shape[0], -1)
        gram = np.zeros((dF.shape[0], dF.shape[0]))
        self.comm.Allreduce(owned @ owned.T, gram, op=MPI.SUM)
        rhs = np.zeros(dF.shape[0])
        self.comm.Allreduce(owned @ (gs[-1] - xs[-1])[:n].ravel(), rhs, op=MPI.SUM)
        trace = np.trace(gram)
        if not trace > 0:
            return g
        gamma = np.linalg.solve(gram + self.regularisation * trace * np.eye(len(rhs)), rhs)
        return g - np.tensordot(gamma, dG, axes=1)
