"""When the QC Iteration stops, and which iterate it returns.

Two small objects used by :class:`qcfem.iteration.qc.QCIteration`, plain Python
(no MPI, no dolfinx), each fed the already reduced figures of one iterate:

* :class:`StopRule` decides that the iteration has converged: QC, the map and
  the ``|mu|`` statistics have stopped changing.  The QC Iteration converges
  linearly, often slowly (a contraction factor of 0.97-0.995 per iteration on
  the test problems), so a small change over one window alone can mean a slow
  drift: the rule divides each change by ``1 - rho``, ``rho`` the measured
  ratio of the last two windows' changes, i.e. it estimates the change still
  to come.
* :class:`BestIterate` keeps the key of the best iterate seen so far: fewest
  folded cells first, then the lowest ``|mu|`` max (up to a band), then the
  lowest ``QC_{mu_k}(f_k)``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

#: Stop reasons, as reported.
REASONS = {
    "converged": "QC, the map and the |mu| statistics stopped changing (StopRule)",
    "exact": "the map solves the Beltrami equation of mu to round-off and smoothing keeps mu",
    "stalled": "the line search made no step: the next solve would repeat this one",
    "max_iter": "the iteration limit was reached",
    "no_progress": "the returned (best) iterate was not bettered for `patience` iterations, "
    "or it is fold-free and every iterate since, a quarter of `patience` of them, folded",
}


@dataclass
class StopRule:
    """Convergence of the QC Iteration over a window of iterations.

    For the four figures ``sqrt(QC_{mu_k}(f_k))`` (the L2 norm of the Beltrami
    residual, in the units of ``mu``), the map ``f_k``, ``mean |mu|`` and ``max
    |mu|`` (of the Beltrami coefficient of ``f_k``), the change over the last
    ``window`` iterations is measured relative to the figure: ``|q_k - q_{k-W}|
    / |q_k|``, and for the map the sum of the largest vertex displacement of
    each iteration over the source's size (twice the largest distance of a vertex
    from the centroid: rotation-invariant, unlike the bounding-box diagonal).
    With ``rho`` the ratio of that change to the change over the window
    before (capped at ``rate_max``), the iteration has converged when every
    ``change / (1 - rho)`` is at most ``tol``.

    The defaults were chosen by measurement (``benchmarks/bench_stopping.py``):
    on the README's cylinder, the C-shaped annular sector (an exact Teichmüller
    map) and the torus with a rotated boundary loop, the stopped ``|mu|`` mean
    and max are within 0.5% of a 1000-iteration run.

    A rule that looks at a few windows cannot see a slow drift that starts
    after a fast phase: on the half annulus at 32768 cells the rule stops at
    iteration 32 (|mu| max 0.4921), where the changes still decay quickly,
    while the map goes on moving by 5e-5 of its size per iteration and a
    1000-iteration run ends with |mu| max 1% lower.  Lower ``tol`` (or use
    ``tol = 0`` and ``max_iter``) where that matters.

    Attributes:
        tol: Tolerance on the estimated remaining relative change; ``0`` never
            stops (the iteration runs ``max_iter`` solves).
        window: Iterations per window (the rule needs ``2 window`` iterations).
        rate_max: Cap on the estimated contraction per window.
    """

    tol: float = 5e-3
    window: int = 5
    rate_max: float = 0.95
    _rows: deque = field(default_factory=deque, init=False, repr=False)
    _path: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.tol >= 0 and np.isfinite(self.tol)):
            raise ValueError(f"tol must be finite and >= 0, got {self.tol}")
        if int(self.window) < 1:
            raise ValueError(f"window must be at least 1, got {self.window}")
        if not 0 <= self.rate_max < 1:
            raise ValueError(f"rate_max must be in [0, 1), got {self.rate_max}")
        self.window = int(self.window)
        self._rows = deque(maxlen=2 * self.window + 1)  # the two windows the rule compares

    def reset(self) -> None:
        """Forget every iterate (for a new run)."""
        self._rows.clear()
        self._path = 0.0

    def update(self, qc: float, mu_mean: float, mu_max: float, displacement: float) -> bool:
        """Record one iterate; ``True`` when the iteration has converged.

        Args:
            qc: ``QC_{mu_k}(f_k)``.
            mu_mean, mu_max: ``|mu|`` statistics of the Beltrami coefficient of ``f_k``.
            displacement: Largest vertex displacement from ``f_{k-1}`` to ``f_k``
                over the source's size (0 for the first).
        """
        self._path += displacement
        self._rows.append((np.sqrt(max(qc, 0.0)), mu_mean, mu_max, self._path))
        w = self.window
        assert self._rows.maxlen is not None  # bounded in __post_init__
        if self.tol == 0 or len(self._rows) < self._rows.maxlen:
            return False
        rows = np.asarray(self._rows)
        now = self._changes(rows[2 * w], rows[w])
        before = self._changes(rows[w], rows[0])
        rho = np.minimum(
            np.divide(now, before, out=np.full(4, self.rate_max), where=before > 0),
            self.rate_max,
        )
        return bool(np.all(now / (1.0 - rho) <= self.tol))

    @staticmethod
    def _changes(new: np.ndarray, old: np.ndarray) -> np.ndarray:
        """Relative changes of (QC, mean, max) and the map's path length between rows."""
        scale = np.abs(new[:3])
        rel = np.divide(np.abs(new[:3] - old[:3]), scale, out=np.zeros(3), where=scale > 0)
        return np.append(rel, new[3] - old[3])

    def as_dict(self) -> dict:
        """The tolerances, JSON-ready."""
        return {"tol": self.tol, "window": self.window, "rate_max": self.rate_max}


@dataclass
class BestIterate:
    """The best iterate so far: fewest folds, then lowest ``|mu|`` max, then lowest QC.

    Iterates with the fewest folded cells come first.  Among them, those whose
    ``|mu|`` max is within ``band`` (relative) of the lowest ``|mu|`` max seen
    count as equally good, and the one with the lowest ``QC_{mu_k}(f_k)`` wins.
    A fold-free best iterate can only be bettered by a fold-free one.  When every
    iterate after it folds, :meth:`stale` stops waiting after a quarter of the
    patience: the iteration has left the fold-free maps and does not come back
    (``igl-camelhead``'s remesh at a quarter blend: fold-free up to iteration 2,
    then 1-2 folded cells at every one of the 17 iterates to ``max_iter``; of the
    18 shipped meshes' runs none folds for 4 iterates after a fold-free best and
    is fold-free again).

    The line search makes QC non-increasing along the iteration
    (``QC_{mu_{k+1}}(f_{k+1}) <= QC_{mu_{k+1}}(f_k) <= QC_{mu_k}(f_k)``), so that
    is the latest of them: in a run whose ``|mu|`` max settles, the converged
    iterate.

    Why a band: ``|mu|`` max is not monotone.  It is the extremal criterion
    (a Teichmüller map minimises it) and catches runs that drift towards a
    fold (fertility-femus.off, equi-angular structure, normal constraint:
    0.694 at iteration 7, 0.9999 at iteration 24), but on converging runs it
    is often a few percent lower at early iterates whose ``|mu|`` is far from
    uniform (the README cylinder: 0.288 at iteration 10 with mean 0.259,
    0.296 converged with mean 0.271; the torus with a rotated boundary: 0.208
    with mean 0.137, 0.218 with mean 0.167).  The default band (5%) keeps the
    converged iterate there.

    Attributes:
        band: Relative tolerance on ``|mu|`` max.
        iteration: Index of the best iterate (``None`` before the first).
        folds, mu_max, qc: Its figures.
        lowest_max: The lowest ``|mu|`` max among the iterates with ``folds`` folds.
        folded_since: The folded iterates in a row since a fold-free best one.
    """

    band: float = 0.05
    iteration: int | None = None
    folds: int = 0
    mu_max: float = np.inf
    qc: float = np.inf
    lowest_max: float = np.inf
    folded_since: int = 0

    def offer(self, iteration: int, folds: int, mu_max: float, qc: float) -> bool:
        """``True`` (and remember it) when the iterate is the new best."""
        self.folded_since = self.folded_since + 1 if folds > 0 and self.folds == 0 else 0
        if self.iteration is not None and folds > self.folds:
            return False
        if self.iteration is None or folds < self.folds:
            self.lowest_max = mu_max
        elif mu_max < self.lowest_max:
            self.lowest_max = mu_max
        elif not (mu_max <= (1.0 + self.band) * self.lowest_max and qc <= self.qc):
            return False
        self.iteration, self.folds = iteration, int(folds)
        self.mu_max, self.qc = float(mu_max), float(qc)
        return True

    def stale(self, iteration: int, patience: int) -> bool:
        """The best iterate was not bettered in the ``patience`` iterations up to
        ``iteration``, or it is fold-free and the last ``patience // 4`` (at least 1)
        iterates all folded (never when ``patience`` is 0): the ``"no_progress"`` stop."""
        best = self.iteration
        if patience <= 0 or best is None:
            return False
        folded = self.folds == 0 and self.folded_since >= max(1, patience // 4)
        return folded or iteration - best >= patience

    def as_dict(self) -> dict:
        """The order's figures, JSON-ready."""
        return {"best_band": self.band}
