"""Typed options of a map, a remesh and their linear solves.

Every option is declared once, here, as a field of a frozen dataclass and
validated once, in its ``__post_init__``.  The numpy API
(:func:`qcfem.teichmuller_map`, :func:`qcfem.remesh`), the dolfinx entry points
(:mod:`qcfem.fenicsx`), :class:`qcfem.iteration.qc.QCIteration` and the command
line all take these objects.  This module imports neither dolfinx nor PETSc,
so that ``qcfem --help`` reads its defaults from here.

Each field's ``metadata["help"]`` is the one-line help of its command-line
flag.  Adding an option means adding a field to one dataclass and naming it
in one line of :mod:`qcfem.cli`.

Example::

    from qcfem.options import IterationOptions, SolverOptions
    result = qcfem.teichmuller_map(
        "sector.vtu", target=target,
        iteration=IterationOptions(max_iter=500, anderson=5),
        solver=SolverOptions(method="direct"),
    )
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

from qcfem.errors import InputError

__all__ = [
    "CONSTRAINTS",
    "CORNER_ANGLE",
    "DEFAULT_EPS",
    "MU_BOUND",
    "REMESH_CONSTRAINTS",
    "REMESH_STRUCTURES",
    "REMESH_PROJECTIONS",
    "REMESH_SLIDES",
    "SMOOTHINGS",
    "SOLVER_METHODS",
    "STEPS",
    "STRAIGHT_ANGLE",
    "IterationOptions",
    "RemeshOptions",
    "ReusePolicy",
    "SolverOptions",
    "option_help",
    "with_overrides",
]

#: The constraints of an LSQC map (``"normal"``: Section 4.1, ``"area"``: 4.2).
CONSTRAINTS = ("none", "normal", "area")

#: The constraints a remesh can run under (it must keep the surface or its area).
REMESH_CONSTRAINTS = ("normal", "area")

#: The named ideal structures of a remesh (``"auto"`` blends valence angles
#: towards the input's own, :mod:`qcfem.remeshing.driver`).
REMESH_STRUCTURES = ("auto", "valence", "equiangular", "native")

#: Where a remesh puts the vertices it moved (:attr:`RemeshOptions.projection`); the
#: first is the default.
REMESH_PROJECTIONS = ("auto", "flat", "smooth")

#: Which boundary vertices of a remesh slide along the boundary
#: (:attr:`RemeshOptions.slide_boundary`, :mod:`qcfem.remeshing.sliding`); the first
#: is the default.
REMESH_SLIDES = ("straight", "all", "none")

#: A boundary vertex where the boundary turns by more than this (degrees) is a
#: corner, fixed under ``slide_boundary="all"``.
CORNER_ANGLE = 30.0

#: A boundary vertex where the boundary turns by at most this (degrees) is on a
#: straight run, which slides under ``slide_boundary="straight"``.  Above round-off
#: and the digits of a text mesh file (6 decimals on edges of 1e-3 of the size turn
#: a straight side by up to 0.06 degrees); a circle meshed this straight has 3600
#: boundary edges.
STRAIGHT_ANGLE = 0.1

#: The phase smoothings of the QC Iteration (:mod:`qcfem.iteration.phase`): the
#: first is the default.
SMOOTHINGS = ("auto", "edge", "diffusion", "harmonic")

#: The steps of the QC Iteration: the line search (Section 5.4) or the full step.
STEPS = ("line", "full")

#: The strategies of the linear solves (:mod:`qcfem.lsqc.linear`).
SOLVER_METHODS = ("direct", "reuse")

#: Default normal-constraint regularisation, relative to the mean cell area.
DEFAULT_EPS = 1e-3

#: Largest ``|mu|`` the line search may reach (a Beltrami coefficient has ``|mu| < 1``).
MU_BOUND = 1.0 - 1e-3


def _help(text: str) -> dict[str, str]:
    return {"help": text}


def option_help(cls: type, name: str) -> str:
    """The one-line help of field ``name`` of the options class ``cls``."""
    for f in fields(cls):
        if f.name == name:
            return str(f.metadata.get("help", ""))
    raise KeyError(f"{cls.__name__} has no option {name!r}")


def _number(value: Any, what: str, rule: str = "a finite number") -> float:
    """``value`` as a finite float, else InputError ``"{what} must be {rule}, got ..."``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be {rule}, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{what} must be {rule}, got {value!r}")
    return number


def _integer(value: Any, what: str, least: int) -> int:
    """``value`` as an int ``>= least``, else InputError (today's wording: ``at least 1``
    for a lower bound of 1, ``>= 0`` for 0)."""
    try:
        whole = not isinstance(value, bool) and int(value) == value
    except (TypeError, ValueError):
        whole = False
    if not whole:
        raise InputError(f"{what} must be an integer, got {value!r}")
    if int(value) < least:
        rule = f"at least {least}" if least > 0 else f">= {least}"
        raise InputError(f"{what} must be {rule}, got {value!r}")
    return int(value)


def _one_of(value: Any, choices: tuple[str, ...], what: str) -> str:
    if value not in choices:
        raise InputError(f"{what} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


@dataclass(frozen=True)
class ReusePolicy:
    """When the ``"reuse"`` strategy refactorises (:mod:`qcfem.lsqc.linear`).

    Attributes:
        rtol: The Krylov method stops at ``|A x - b| <= rtol |A x_ref - b|``
            (``reference`` of :class:`qcfem.lsqc.linear.LinearSystem`; at
            least ``100 eps |b|``), so independent of units and position.
            Measured on the 100k-cell benchmark cylinder over 20 QC
            iterations: the map within 1.3e-12 and 1.6e-9 of the direct
            solve's with 1e-12 and 1e-9, with 4 and 2 CG iterations per
            steady solve (3 with the default).
        refactor_after: A solve that needed more iterations than this makes
            the next solve refactorise.  One MUMPS factorisation costs about
            10-20 preconditioned iterations here (100k-1M cells).
        max_iterations: A solve with a reused factor that has not converged
            after this many iterations is abandoned and done again with a new
            factorisation.
    """

    rtol: float = field(default=1e-10, metadata=_help("Krylov tolerance of the reused factor"))
    refactor_after: int = field(
        default=6, metadata=_help("refactorise after a solve needing more Krylov iterations")
    )
    max_iterations: int = field(
        default=20, metadata=_help("abandon a reused factor's solve after this many iterations")
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rtol) and 0.0 < self.rtol < 1.0):
            raise InputError(f"the reuse policy's rtol must be in (0, 1), got {self.rtol!r}")
        if int(self.refactor_after) < 0 or int(self.max_iterations) < 1:
            raise InputError(
                "the reuse policy needs refactor_after >= 0 and max_iterations >= 1, got "
                f"{self.refactor_after!r} and {self.max_iterations!r}"
            )


@dataclass(frozen=True)
class SolverOptions:
    """How the linear systems of a map are solved.

    Attributes:
        method: ``"reuse"`` keeps the last MUMPS factor as the preconditioner
            of a Krylov method and refactorises when it needs many iterations;
            ``"direct"`` refactorises on every solve (:mod:`qcfem.lsqc.linear`).
            A single solve costs the same with both.
        reuse: When ``"reuse"`` refactorises and how accurately its Krylov
            method solves.
        petsc_options: KSP/PC options replacing the default MUMPS LDL^T ones
            (:data:`qcfem.lsqc.linear.DEFAULT_PETSC_OPTIONS`); ``None`` keeps them.
        eps: Normal-constraint regularisation, relative to the mean cell area
            of the source (``eps_abs = eps * area / #cells``, so the map does
            not depend on the units of the input); positive.
    """

    method: str = field(default="reuse", metadata=_help("linear solver strategy"))
    reuse: ReusePolicy = field(default_factory=ReusePolicy)
    petsc_options: Mapping[str, object] | None = field(
        default=None, metadata=_help("PETSc option KEY=VALUE (repeatable)")
    )
    eps: float = field(
        default=DEFAULT_EPS,
        metadata=_help("normal-constraint regularisation, relative to the mean cell area"),
    )

    def __post_init__(self) -> None:
        _one_of(self.method, SOLVER_METHODS, "solver")
        if not isinstance(self.reuse, ReusePolicy):
            raise InputError(f"reuse must be a ReusePolicy, got {type(self.reuse).__name__}")
        if self.petsc_options is not None:
            if not isinstance(self.petsc_options, Mapping):
                raise InputError(
                    "petsc_options must be a mapping of option names to values, got "
                    f"{type(self.petsc_options).__name__}"
                )
            object.__setattr__(self, "petsc_options", MappingProxyType(dict(self.petsc_options)))
        try:
            eps = float(self.eps)
        except (TypeError, ValueError):
            eps = math.nan
        if not (math.isfinite(eps) and eps > 0.0):
            raise InputError(
                f"eps must be a positive number (the normal constraint's regularisation, "
                f"relative to the mean cell area; default {DEFAULT_EPS:g}), got {self.eps!r}"
            )
        object.__setattr__(self, "eps", eps)

    def petsc_dict(self) -> dict[str, object] | None:
        """A copy of :attr:`petsc_options` as a plain dict (``None`` when not set)."""
        return None if self.petsc_options is None else dict(self.petsc_options)


@dataclass(frozen=True)
class IterationOptions:
    """The QC Iteration toward a Teichmüller map (Algorithm 2, line search 5.4).

    Attributes:
        max_iter: Maximum number of iterations (LSQC solves, not counting the
            backtracks that keep a fold-free map fold-free).
        tol: Stop when the estimated remaining relative change of QC, of the
            map and of ``|mu|`` mean and max over ``window`` iterations is
            below this (:class:`qcfem.iteration.stopping.StopRule`); ``0`` runs
            all ``max_iter`` iterations.
        window: Iterations per window of the stop rule.
        clip: Clip the line-search step to ``[0, 1]`` (default: any step
            ``>= 0``, capped so that ``|mu| < mu_bound``).
        area_weighted: Area-weighted mean of ``|mu|`` in the phase smoothing.
        anderson: Anderson acceleration depth; 0 is the paper's iteration.
        mu_bound: Largest ``|mu|`` a step may reach, in ``(0, 1)``.
        max_backtracks: Halvings of a step that folds a fold-free map.
        smoothing: The phase smoothing (:mod:`qcfem.iteration.phase`):
            ``"auto"`` (issue 24: the connection diffusion at a length scale
            while the least-squares start folds, then the harmonic-phase
            projection; the iteration count does not grow with refinement; on
            a surface that is not a topological disk, when these stop on no
            progress, Algorithm 4 with the line search from where the
            projection started, the better of the two results kept),
            ``"edge"`` (the paper's Algorithm 4, one Jacobi step through the
            edges), ``"diffusion"`` or ``"harmonic"`` (one stage only).
        smoothing_length: The length scale of ``"diffusion"`` and
            ``"harmonic"``, a fraction of the surface's diameter, positive.
        local_smoothing: The harmonic stage's mesh-scale diffusion, in mean cell
            sizes, ``>= 0``.
        fine_length: With ``"auto"``, a last stage: the harmonic projection at
            this fraction of the diameter, weaker than ``smoothing_length``'s, so
            that the discrete extremal map keeps the phase freedom of a few cells
            (measured on the quick-start cylinder under the normal constraint:
            ``|mu|`` max 0.3183 with two stages, 0.2942 with this one); ``>= 0``,
            0 drops the stage.
        patience: Stop (``"no_progress"``), or go on to the next stage from the
            best iterate, when the best iterate was not bettered in this many
            iterations, or is fold-free and a quarter of this many iterates since
            all folded; ``None``: ``4 window``, or 0 (never) with ``"edge"``.
        step: ``"line"`` (the line search of Section 5.4) or ``"full"`` (the
            full smoothing step ``t = 1`` of Lui et al., capped for ``|mu| <
            mu_bound``); ``None``: ``"full"``, or ``"line"`` with ``"edge"``
            (the line search stalls with the length-scale smoothers).
    """

    max_iter: int = field(default=200, metadata=_help("maximum number of QC iterations"))
    tol: float = field(
        default=5e-3, metadata=_help("stop when the estimated remaining change is below this")
    )
    window: int = field(default=5, metadata=_help("iterations per window of the stop rule"))
    clip: bool = field(default=False, metadata=_help("clip the line-search step to [0, 1]"))
    area_weighted: bool = field(
        default=False, metadata=_help("area-weighted mean of |mu| in the phase smoothing")
    )
    anderson: int = field(
        default=0, metadata=_help("Anderson acceleration depth (0: the paper's iteration)")
    )
    mu_bound: float = field(default=MU_BOUND, metadata=_help("largest |mu| a step may reach"))
    max_backtracks: int = field(
        default=3, metadata=_help("halvings of a step that folds a fold-free map")
    )
    smoothing: str = field(
        default="auto",
        metadata=_help(
            "phase smoothing: auto (connection diffusion at a length scale while the start "
            "folds, then the harmonic-phase projection, then on a surface that is not a disk "
            "Algorithm 4 if that stops on no progress), edge (the paper's Algorithm 4 with "
            "the line search), diffusion or harmonic (one stage)"
        ),
    )
    smoothing_length: float = field(
        default=0.1,
        metadata=_help("length scale of the phase smoothing, a fraction of the diameter"),
    )
    local_smoothing: float = field(
        default=1.0, metadata=_help("mesh-scale diffusion of the harmonic stage, in cell sizes")
    )
    fine_length: float = field(
        default=0.03,
        metadata=_help(
            "length of auto's last stage, a weaker harmonic projection (0: no such stage)"
        ),
    )
    patience: int | None = field(
        default=None,
        metadata=_help(
            "stop when the best iterate was not bettered in this many iterations "
            "(default 4 window; never with edge smoothing)"
        ),
    )
    step: str | None = field(
        default=None,
        metadata=_help("line (line search) or full (t = 1) steps (default: line with edge)"),
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_iter", _integer(self.max_iter, "max_iter", 1))
        rule = "a finite number >= 0 (0: run all max_iter iterations)"
        tol = _number(self.tol, "tol", rule)
        if tol < 0.0:
            raise InputError(f"tol must be {rule}, got {self.tol!r}")
        object.__setattr__(self, "tol", tol)
        object.__setattr__(self, "window", _integer(self.window, "window", 1))
        object.__setattr__(self, "anderson", _integer(self.anderson, "anderson", 0))
        object.__setattr__(
            self, "max_backtracks", _integer(self.max_backtracks, "max_backtracks", 0)
        )
        bound = _number(self.mu_bound, "mu_bound", "in (0, 1)")
        if not 0.0 < bound < 1.0:
            raise InputError(f"mu_bound must be in (0, 1), got {self.mu_bound!r}")
        object.__setattr__(self, "mu_bound", bound)
        object.__setattr__(self, "clip", bool(self.clip))
        object.__setattr__(self, "area_weighted", bool(self.area_weighted))
        self._check_smoothing()

    def _check_smoothing(self) -> None:
        """Validate the phase smoothing's fields (issue 24)."""
        _one_of(self.smoothing, SMOOTHINGS, "smoothing")
        rule = "a positive number (a fraction of the surface's diameter)"
        length = _number(self.smoothing_length, "smoothing_length", rule)
        if length <= 0.0:
            raise InputError(f"smoothing_length must be {rule}, got {self.smoothing_length!r}")
        object.__setattr__(self, "smoothing_length", length)
        rule = "a finite number >= 0 (in cell sizes)"
        fine = _number(self.fine_length, "fine_length", "a finite number >= 0")
        if fine < 0.0:
            raise InputError(f"fine_length must be a finite number >= 0, got {self.fine_length!r}")
        object.__setattr__(self, "fine_length", fine)
        local = _number(self.local_smoothing, "local_smoothing", rule)
        if local < 0.0:
            raise InputError(f"local_smoothing must be {rule}, got {self.local_smoothing!r}")
        object.__setattr__(self, "local_smoothing", local)
        if self.patience is not None:
            object.__setattr__(self, "patience", _integer(self.patience, "patience", 0))
        if self.step is not None:
            _one_of(self.step, STEPS, "step")

    @property
    def resolved_patience(self) -> int:
        """:attr:`patience`, or its default: ``4 window``, 0 (never) with ``"edge"``."""
        if self.patience is not None:
            return self.patience
        return 0 if self.smoothing == "edge" else 4 * self.window

    @property
    def resolved_step(self) -> str:
        """:attr:`step`, or its default: ``"line"`` with ``"edge"``, else ``"full"``."""
        if self.step is not None:
            return self.step
        return "line" if self.smoothing == "edge" else "full"

    def replace(self, **changes: Any) -> IterationOptions:
        """A copy with ``changes``, validated again."""
        return replace(self, **changes)


#: The QC Iteration of a remesh: 20 iterations.  The map's ``|mu|`` keeps moving
#: towards the Teichmüller map for hundreds of iterations, but the finished
#: remeshed cells do not improve with it; on the kitten scan they get worse
#: (80k cells, smallest angle 20.40, 20.32, 20.17, 20.07 degrees after 10, 20,
#: 30, 50 iterations).  On the 18 shared triangle meshes
#: (``benchmarks/bench_remesh.py --max-iter 20``, against 50) both figures
#: (smallest angle, share below 30 degrees) were at least as good on 12, the
#: smallest angle better on 7 and worse on 5 (by at most 0.65 degrees), the
#: share better on 9 and worse on 2; 200 iterations had taken 7x as long as 50
#: for figures within a few percent either way (measured with Algorithm 4's
#: smoothing, the default then).  With the length-scale smoothing (issue 24) it
#: runs without the last, fine stage (``fine_length=0``): that stage refines the
#: map's ``|mu|`` max, not the cells.  On 8 shipped triangle meshes the smallest
#: angle was then better than with Algorithm 4 on 5 (fertility-femus 9.41 ->
#: 10.49 degrees), equal on 2 and worse on torus-with-boundary (28.53 -> 28.02),
#: and on double-torus-quads (60 iterations) 48.53 -> 48.85, where the fine stage
#: gave 47.93 (``benchmarks/README.md``).
REMESH_ITERATION = IterationOptions(max_iter=20, fine_length=0.0)

#: The linear solves of a remesh (:class:`ReusePolicy`): Krylov tolerance
#: ``1e-6`` relative to the identity map's residual instead of the ``1e-10`` of
#: a map.  The result is a mesh, projected onto the input and measured in
#: degrees, not a map compared to round-off.  With the reused factor it needs a
#: third of the factorisations for about as many Krylov iterations (kitten
#: scan, 20 iterations: 80k cells 9 -> 3 factorisations, map 30.7 -> 18.9 s;
#: 320k cells 10 -> 4, 152.4 -> 85.7 s; ``benchmarks/README.md``), and the
#: finished meshes were the same to the digits of the figures.  At this
#: tolerance a warm-started solve takes 4-6 iterations with a new factor and
#: 6-8 with the first one, all through the 20 iterations; so a solve
#: refactorises after more than 12 (a jump of ``mu``), not 6, which would buy
#: 1-3 iterations a solve with a factorisation worth 20-40 of them (115k-cell
#: ``igl-3holes``: 4 -> 1 factorisations, 94 -> 133 iterations, map 37.5 ->
#: 31.0 s).
REMESH_SOLVER = SolverOptions(reuse=ReusePolicy(rtol=1e-6, refactor_after=12))


@dataclass(frozen=True)
class RemeshOptions:
    """What a remesh does (paper Section 6.2, :func:`qcfem.remesh`).

    Attributes:
        structure: ``"auto"`` (valence angles, blended towards the input's own
            until the smallest angle does not get worse), ``"valence"``,
            ``"equiangular"`` or ``"native"``; a
            :class:`qcfem.lsqc.structure.ReferenceStructure` is passed to
            :func:`qcfem.remesh` itself (``structure=``), and overrides this.
        constraint: ``"normal"`` (stay on the surface, Section 4.1) or
            ``"area"`` (keep the area, 4.2).
        project: Project interior vertices onto the input surface.
        max_deviation: Keep the input within this distance of the output,
            relative to the input's size (of several components: each within
            this much of its own size).
        finish: Under the normal constraint, finish the map's result by
            tangential smoothing and local angle polishing.
        slide_boundary: Which boundary vertices slide along the boundary, free in
            the map and then put back onto the input's boundary polyline
            (:mod:`qcfem.remeshing.sliding`; normal constraint only).
            ``"straight"`` (the default): those where the boundary is straight
            (it turns by at most :data:`STRAIGHT_ANGLE` degrees
            there), so the outline is unchanged: the sides of a planar
            domain; under the area constraint none.  ``"all"``: every one but the
            corners (:data:`CORNER_ANGLE`); a blend weight
            at which no sliding run is acceptable then runs with the boundary
            fixed before a lower one is tried.  ``"none"``: every boundary vertex
            stays where it is.  ``True`` and ``False`` mean ``"all"`` and
            ``"none"``.
        projection: Where the vertices that moved end: ``"flat"``, on the
            input's triangles, or ``"smooth"``, on the smooth surface through the
            input's vertices (:class:`qcfem.geometry.smooth.PhongSurface`; flat at
            creases), for a mesh of a curved surface whose geometry a PDE solved
            on it sees (``bench_downstream.py``: the eigenvalues of the three
            spheres 14-28% more accurate than flat); ``"smooth"`` needs the
            normal constraint with ``project``.  ``"auto"`` (the default) is
            ``"smooth"`` where it can be and ``"flat"`` otherwise (the area
            constraint, or ``project`` off).  A vertex stays on the triangles
            where the lift would make a cell worse or take it farther than
            ``max_deviation`` from them (:func:`qcfem.remeshing.passes.lift`).
        crease_angle: The vertices of the input's sharp creases stay on them:
            fixed in the map, then slid along them by the finishing passes
            (:mod:`qcfem.remeshing.crease_sliding`); a crease is a set of connected
            edges whose two cells' normals are more than this many degrees apart
            (both cells' smallest angle at least 20 degrees), at least 6 of them and
            0.3 of the surface's size long, running along curves
            (:mod:`qcfem.geometry.creases`); 180 keeps none.
        iteration: The QC Iteration (default :data:`REMESH_ITERATION`, 20
            iterations).
        solver: The linear solves (default :data:`REMESH_SOLVER`, Krylov
            tolerance ``1e-6``).
    """

    structure: str = field(default="auto", metadata=_help("ideal structure of the new mesh"))
    constraint: str = field(default="normal", metadata=_help("keep the surface or its area"))
    project: bool = field(
        default=True, metadata=_help("project interior vertices onto the input surface")
    )
    max_deviation: float = field(
        default=5e-3,
        metadata=_help("largest distance to the input allowed, relative to its size"),
    )
    finish: bool = field(
        default=True, metadata=_help("tangential smoothing and angle polishing after the map")
    )
    slide_boundary: str = field(
        default="straight", metadata=_help("which boundary vertices slide along the boundary")
    )
    projection: str = field(
        default="auto", metadata=_help("the surface the moved vertices are projected onto")
    )
    crease_angle: float = field(
        default=60.0,
        metadata=_help("dihedral angle (degrees) above which an edge is on a kept crease"),
    )
    iteration: IterationOptions = field(default_factory=lambda: REMESH_ITERATION)
    solver: SolverOptions = field(default_factory=lambda: REMESH_SOLVER)

    def __post_init__(self) -> None:
        _one_of(self.structure, REMESH_STRUCTURES, "structure")
        _one_of(self.projection, REMESH_PROJECTIONS, "projection")
        slide = self.slide_boundary
        if not isinstance(slide, str) and slide in (True, False):  # the switch it was before
            object.__setattr__(self, "slide_boundary", "all" if slide else "none")
        _one_of(self.slide_boundary, REMESH_SLIDES, "slide_boundary")
        if self.constraint not in REMESH_CONSTRAINTS:
            raise InputError(
                f"remeshing needs the normal or area constraint, got {self.constraint!r}"
            )
        if self.slide_boundary == "all" and self.constraint != "normal":
            raise InputError("sliding boundary vertices need the normal constraint")
        if self.projection == "smooth" and (self.constraint != "normal" or not self.project):
            raise InputError(
                "projection 'smooth' puts the moved vertices on a smooth surface through the "
                "input's: it needs the normal constraint with projection on"
            )
        deviation = _number(self.max_deviation, "max_deviation")
        if deviation <= 0.0:
            raise InputError(f"max_deviation must be positive, got {self.max_deviation!r}")
        object.__setattr__(self, "max_deviation", deviation)
        crease = _number(self.crease_angle, "crease_angle")
        if not 0.0 < crease <= 180.0:
            raise InputError(
                f"crease_angle must be in (0, 180] degrees (180: no crease), got "
                f"{self.crease_angle!r}"
            )
        object.__setattr__(self, "crease_angle", crease)
        for name in ("project", "finish"):
            object.__setattr__(self, name, bool(getattr(self, name)))
        if not isinstance(self.iteration, IterationOptions):
            raise InputError("iteration must be an IterationOptions")
        if not isinstance(self.solver, SolverOptions):
            raise InputError("solver must be a SolverOptions")


def with_overrides[OptionsT: (IterationOptions, SolverOptions, RemeshOptions)](
    options: OptionsT, overrides: Mapping[str, Any]
) -> OptionsT:
    """``options`` with some fields replaced (validated again), for ``**overrides``.

    Args:
        options: A frozen options object.
        overrides: Field names and new values, e.g. ``{"max_iter": 1000}``.

    Raises:
        InputError: Naming a keyword that is not a field of ``options``'s class,
            and listing its fields.
    """
    names = [f.name for f in fields(options)]
    unknown = [key for key in overrides if key not in names]
    if unknown:
        raise InputError(
            f"unknown option {unknown[0]!r}: {type(options).__name__} has {', '.join(names)}"
        )
    return replace(options, **overrides) if overrides else options
