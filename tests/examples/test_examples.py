"""Built-in examples made with gmsh at a mesh size: arrays, files and dolfinx meshes."""

import numpy as np
import pytest
from mpi4py import MPI

import qcfem
from qcfem import examples
from qcfem.cli import main
from qcfem.mesh.validate import validate_surface

#: name -> (genus, boundary loops)
TOPOLOGY = {
    "sphere": (0, 0),
    "torus": (1, 0),
    "cylinder": (0, 2),
    "disk-with-holes": (0, 4),
    "square": (0, 1),
    "sector": (0, 1),
}


@pytest.mark.parametrize("name", sorted(examples.GMSH_EXAMPLES))
def test_gmsh_example_topology_and_refinement(name):
    """Each gmsh example is a valid, consistently oriented surface of the expected
    topology; halving the size about quadruples the cells."""
    points, cells, target = examples.gmsh_example(name, 0.3)
    s = validate_surface(points, cells, name=name)
    assert (s.genus, s.num_boundary_loops) == TOPOLOGY[name]
    assert s.num_components == 1 and not s.flipped.any() and s.used.all()
    assert (target is None) == (name not in examples.EXAMPLES)
    if target is not None:
        assert target.shape == points.shape and np.isfinite(target).all()
    coarse, fine = (len(examples.gmsh_example(name, h)[1]) for h in (0.15, 0.075))
    assert 2.5 < fine / coarse < 6.0


def test_gmsh_targets_match_the_builtin_examples():
    """The gmsh cylinder has the built-in cylinder's geometry: its top circle is lifted."""
    points, _, target = examples.gmsh_example("cylinder", 0.3)
    assert np.allclose(np.hypot(points[:, 0], points[:, 1]), 1.0, atol=1e-6)
    top = np.isclose(points[:, 2], 2.0)
    assert top.any() and np.all(target[top, 2] >= 2.0) and np.allclose(target[~top], points[~top])


def test_gmsh_example_as_dolfinx_mesh():
    """The dolfinx mesh comes from the same gmsh model: same cells, gdim 3, ghosted."""
    points, cells, _ = examples.gmsh_example("torus", 0.3)
    mesh = examples.gmsh_example_mesh("torus", 0.3, MPI.COMM_WORLD)
    assert mesh.geometry.dim == 3 and mesh.topology.index_map(2).size_global == len(cells)
    from qcfem import fenicsx

    assert fenicsx.surface_from_mesh(mesh).is_closed
    boundary = examples.gmsh_example_boundary("cylinder")
    x = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 0.0]])
    assert np.allclose(boundary(x), examples.lifted_cylinder(x.T).T)
    assert examples.gmsh_example_boundary("sphere") is None


def test_cli_example_size(tmp_path, capsys):
    """`qcfem example NAME --size H` writes the gmsh mesh (and the target when it has one)."""
    assert main(["example", "cylinder", "--size", "0.3", "-o", str(tmp_path)]) == 0
    source = qcfem.read_surface(tmp_path / "cylinder.vtu")
    target = qcfem.read_surface(tmp_path / "cylinder-target.vtu")
    assert np.array_equal(source.cells, target.cells)
    assert len(source.cells) == len(examples.gmsh_example("cylinder", 0.3)[1])
    assert main(["example", "disk-with-holes", "-o", str(tmp_path)]) == 0  # default size
    assert not (tmp_path / "disk-with-holes-target.vtu").exists()
    capsys.readouterr()
    for argv, fragment in (
        (["example", "gpp-torus", "--size", "0.1"], "--size goes with the gmsh examples"),
        (["example", "torus", "--size", "0"], "--size must be a positive number"),
        (["example", "torus", "--size", "-1"], "--size must be a positive number"),
    ):
        assert main([*argv, "-o", str(tmp_path / "x")]) == 2
        assert fragment in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(qcfem.InputError, match="no gmsh example 'cube'"):
        examples.gmsh_example("cube")
