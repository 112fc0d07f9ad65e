"""Built-in example problems and the real meshes the repository carries.

``qcfem example NAME -o DIR`` writes ``DIR/NAME.vtu`` and
``DIR/NAME-target.vtu``, ready for ``qcfem map``.  For a real mesh of
``data/meshes`` (:data:`DATA_MESHES`, e.g. ``gpp-torus``) it writes
``DIR/NAME.vtu`` only: its boundary stays where it is unless you give a target.
``qcfem example NAME --size H`` meshes the example with gmsh (:data:`GMSH_EXAMPLES`,
:func:`gmsh_example`; as a dolfinx mesh :func:`gmsh_example_mesh`).
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qcfem.errors import InputError
from qcfem.examples import shapes

if TYPE_CHECKING:  # pragma: no cover
    import dolfinx.mesh
    from mpi4py import MPI


def cylinder(n_around: int = 48, n_along: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open cylinder whose top circle is lifted by up to 80% of its height.

    The deformation of the paper's Figures 5 and 9: the bottom circle stays,
    the top circle is raised non-uniformly around its circumference.

    Args:
        n_around, n_along: Grid resolution (``2 n_around n_along`` triangles).
    """
    points, cells = shapes.cylinder(n_around, n_along, radius=1.0, length=2.0)
    return points, cells, lifted_cylinder(points)


def lifted_cylinder(points: np.ndarray) -> np.ndarray:
    """The target of :func:`cylinder`: the top circle (z = 2) lifted by up to 80%.

    Args:
        points: ``(n, 3)`` points of the cylinder of radius 1 and height 2.
    """
    target = np.array(points, dtype=np.float64, copy=True)
    top = np.isclose(points[:, 2], 2.0)
    theta = np.arctan2(points[top, 1], points[top, 0])
    target[top, 2] = 2.0 * (1.0 + 0.8 * 0.5 * (1.0 + np.cos(theta)))
    return target


def stretched_square(points: np.ndarray) -> np.ndarray:
    """The target of :func:`square`: ``(x, y) -> (2 x, y)`` (``|mu| = 1/3``)."""
    return np.asarray(points, dtype=np.float64) * np.array([2.0, 1.0, 1.0])


def square() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Perturbed unit square mapped onto the 2 x 1 rectangle (|mu| = 1/3)."""
    points, cells = shapes.rectangle(24, 24, perturb=0.3, seed=1)
    return points, cells, stretched_square(points)


def annular_sector_map(
    points: np.ndarray, T: float = 1.5 * np.pi, L: float = np.log(3.0)
) -> tuple[np.ndarray, float]:
    """``(x, y) -> exp(L y + i (T/2 - T x))``: the unit square onto a C-shaped annular sector.

    It is ``exp`` (conformal) after the affine ``(x, y) -> (L y, -T x)``, so
    ``|mu| = |T - L| / (T + L)`` everywhere: the Teichmüller map for its
    boundary values (paper, Figs. 2 and 17).  The least-squares conformal map
    with these boundary values folds.

    Returns:
        The image ``(n, 3)`` of ``points`` and the exact ``|mu|``.
    """
    x, y = points[:, 0], points[:, 1]
    w = np.exp(L * y + 1j * (T / 2 - T * x))
    return np.column_stack([w.real, w.imag, np.zeros(len(w))]), abs(T - L) / (T + L)


def sector(n: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit square (``2 n^2`` triangles) and its image on the C-shaped annular sector.

    The boundary values of :func:`annular_sector_map`; the exact Teichmüller map
    has ``|mu| = 0.6219`` on every cell, the least-squares conformal map folds.
    """
    points, cells = shapes.rectangle(n, n)
    return points, cells, annular_sector_map(points)[0]


#: The built-in examples: name -> a function giving ``(points, cells, target)``.
EXAMPLES: dict[str, Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
    "cylinder": cylinder,
    "sector": sector,
    "square": square,
}

#: gmsh-made examples: name -> (shape of :data:`qcfem.examples.gmsh_shapes.SHAPES`, target map
#: of ``(n, 3)`` points or ``None`` when the example has no target).
GMSH_EXAMPLES: dict[str, tuple[str, Callable[[np.ndarray], np.ndarray] | None]] = {
    "sphere": ("sphere", None),
    "torus": ("torus", None),
    "cylinder": ("cylinder", lifted_cylinder),
    "disk-with-holes": ("disk-with-holes", None),
    "square": ("square", stretched_square),
    "sector": ("square", lambda points: annular_sector_map(points)[0]),
}

#: Mesh size of the gmsh examples when none is given.
DEFAULT_SIZE = 0.1


def _gmsh_example(name: str) -> tuple[str, Callable[[np.ndarray], np.ndarray] | None]:
    if name not in GMSH_EXAMPLES:
        raise InputError(f"no gmsh example {name!r}; available: {', '.join(GMSH_EXAMPLES)}")
    return GMSH_EXAMPLES[name]


def gmsh_example(
    name: str, size: float = DEFAULT_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A gmsh-made example with mesh size ``size``: points, cells and target (or ``None``).

    ``sphere``, ``torus`` (closed: map them with a constraint),
    ``disk-with-holes`` (no target), ``cylinder``, ``square`` and ``sector``
    (the targets of :func:`cylinder`, :func:`square`, :func:`sector`).  Halving
    ``size`` about quadruples the number of cells, for refinement studies.

    Raises:
        InputError: Unknown name or a size that is not positive.
    """
    from qcfem.examples import gmsh_shapes

    shape, target = _gmsh_example(name)
    points, cells = gmsh_shapes.surface(shape, size)
    return points, cells, None if target is None else target(points)


def gmsh_example_mesh(
    name: str, size: float = DEFAULT_SIZE, comm: MPI.Comm | None = None
) -> dolfinx.mesh.Mesh:
    """The gmsh-made example ``name`` as a distributed dolfinx mesh (collective).

    Ghosted across shared edges, ready for :mod:`qcfem.fenicsx`; pair it with
    :func:`gmsh_example_boundary`.
    """
    from qcfem.examples import gmsh_shapes

    return gmsh_shapes.dolfinx_mesh(_gmsh_example(name)[0], size, comm)


def gmsh_example_boundary(name: str) -> Callable[[np.ndarray], np.ndarray] | None:
    """The target of a gmsh example as a dolfinx-style callable ``x (3, N) -> (3, N)``."""
    target = _gmsh_example(name)[1]
    return None if target is None else (lambda x: target(np.asarray(x).T).T)


def data_dir() -> Path:
    """The folder of the real meshes shipped with qcfem (the repository's ``data/meshes``).

    Their origins and licences are in its ``SOURCES.md``.
    """
    return Path(str(importlib.resources.files("qcfem.data"))) / "meshes"


def _data_meshes() -> dict[str, str]:
    files = sorted(p.name for p in data_dir().iterdir() if p.suffix in (".off", ".obj"))
    return {name.rsplit(".", 1)[0]: name for name in files}


#: Real meshes shipped with qcfem: example name (file name without suffix) -> file name.
DATA_MESHES: dict[str, str] = _data_meshes()


def data_mesh(name: str) -> Path:
    """The path of a real mesh shipped with qcfem, e.g. ``data_mesh("gpp-torus.off")``.

    Args:
        name: A file name of :func:`data_dir`, with or without its suffix.

    Raises:
        InputError: When there is no such mesh (the message lists them).
    """
    file = DATA_MESHES.get(name, name)
    if file not in DATA_MESHES.values():
        raise InputError(f"no shipped mesh {name!r}; available: {', '.join(sorted(DATA_MESHES))}")
    return data_dir() / file
