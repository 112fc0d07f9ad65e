"""CAD parts meshed by gmsh: surfaces with sharp creases, for ``bench_remesh.py --cad``.

Six OpenCASCADE solids, their boundary meshed with gmsh's MeshAdapt (``Mesh.Algorithm
1``) at a given size: a bracket (two plates with a hole through), a wedge, a capped
cylinder, a cone, two fused spheres and a box with a cylindrical hole.  Their edges
are the creases a remesh keeps (:mod:`qcfem.geometry.creases`); the worst cells of
such meshes are those along them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gmsh
import meshio
import numpy as np


def _bracket(occ: Any) -> None:
    a = occ.addBox(0, 0, 0, 3, 1, 0.3)
    b = occ.addBox(0, 0, 0, 0.3, 1, 2)
    hole = occ.addCylinder(1.8, 0.5, -0.1, 0, 0, 0.5, 0.25)
    union, _ = occ.fuse([(3, a)], [(3, b)])
    occ.cut(union, [(3, hole)])


def _fused_spheres(occ: Any) -> None:
    occ.fuse([(3, occ.addSphere(0, 0, 0, 1))], [(3, occ.addSphere(1.2, 0, 0, 0.8))])


def _box_with_hole(occ: Any) -> None:
    box = occ.addBox(0, 0, 0, 1, 1, 1)
    occ.cut([(3, box)], [(3, occ.addCylinder(0.5, 0.5, -0.5, 0, 0, 2, 0.25))])


#: name: (builder, mesh size)
SHAPES: dict[str, tuple[Callable[[Any], Any], float]] = {
    "bracket": (_bracket, 0.1),
    "wedge": (lambda occ: occ.addWedge(0, 0, 0, 1, 1, 1), 0.07),
    "capped-cylinder": (lambda occ: occ.addCylinder(0, 0, 0, 0, 0, 2, 0.5), 0.12),
    "cone": (lambda occ: occ.addCone(0, 0, 0, 0, 0, 1, 0.6, 0.0), 0.08),
    "fused-spheres": (_fused_spheres, 0.15),
    "box-with-hole": (_box_with_hole, 0.05),
}


def mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of shape ``name``'s boundary: ``(points, cells)``, every point used."""
    build, size = SHAPES[name]
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(name)
        build(gmsh.model.occ)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size / 3)
        gmsh.option.setNumber("Mesh.Algorithm", 1)
        gmsh.model.mesh.generate(2)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        _, _, nodes = gmsh.model.mesh.getElements(2)
    finally:
        gmsh.finalize()
    index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(tags.size)
    cells = index[np.asarray(nodes[0], dtype=np.int64).reshape(-1, 3)]
    used, cells = np.unique(cells, return_inverse=True)
    return xyz.reshape(-1, 3)[used], cells.reshape(-1, 3)


def write_all(folder: Path) -> list[Path]:
    """Every shape meshed, as ``folder/NAME.vtu``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in SHAPES:
        points, cells = mesh(name)
        path = folder / f"{name}.vtu"
        meshio.write(path, meshio.Mesh(points, [("triangle", cells)]))
        paths.append(path)
    return paths
