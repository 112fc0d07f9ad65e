"""ParaView-ready output: point data source/displacement, cell data |mu|, K and stretch."""

from pathlib import Path

import meshio
import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.post.output import dilatation, map_fields, stretch_vectors

#: A rotation of R^3 that tilts the plane z = 0 (so no coordinate is special).
_c, _s = np.cos(0.7), np.sin(0.7)
ROTATION = np.array([[1, 0, 0], [0, _c, -_s], [0, _s, _c]]) @ np.array(
    [[_c, -_s, 0], [_s, _c, 0], [0, 0, 1]]
)


def _stretch_by_two(points: np.ndarray) -> np.ndarray:
    return points * np.array([2.0, 1.0, 1.0])


@pytest.mark.parametrize("tilted", [False, True], ids=["plane", "tilted"])
def test_vtu_arrays_of_an_affine_stretch(tmp_path: Path, tilted: bool) -> None:
    """x -> 2x on a perturbed square (|mu| = 1/3, K = 2, stretch 2 along x), read back."""
    points, cells = shapes.rectangle(8, 8, perturb=0.3, seed=5)
    target = _stretch_by_two(points)
    rotation = ROTATION if tilted else np.eye(3)
    points, target = points @ rotation.T, target @ rotation.T
    mu = qcfem.beltrami_coefficient(points, cells, image=target)
    np.save(tmp_path / "mu.npy", mu)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    qcfem.write_surface(tmp_path / "t.vtu", target, cells)
    args = ["map", str(tmp_path / "s.vtu"), "--target", str(tmp_path / "t.vtu"), "--quiet"]
    assert main([*args, "--mu", str(tmp_path / "mu.npy"), "-o", str(tmp_path / "o.vtu")]) == 0

    m = meshio.read(tmp_path / "o.vtu")
    cell_data = {k: np.concatenate(v) for k, v in m.cell_data.items()}
    assert {"source", "displacement"} <= set(m.point_data)
    assert {"mu_re", "mu_im", "mu_abs", "K", "stretch"} <= set(cell_data)
    assert np.allclose(m.points, target, atol=1e-12)
    assert np.array_equal(m.point_data["source"], points)
    assert np.allclose(m.point_data["displacement"], target - points, atol=1e-12)
    assert np.allclose(m.points - m.point_data["displacement"], points, atol=1e-12)
    assert np.allclose(cell_data["mu_abs"], 1 / 3, atol=1e-12)
    assert np.allclose(cell_data["K"], 2.0, atol=1e-10)
    stretch = cell_data["stretch"] @ rotation  # back to the plane z = 0
    assert stretch.shape == (cells.shape[0], 3)
    assert np.allclose(np.abs(stretch[:, 0]), 2.0, atol=1e-10)
    assert np.allclose(stretch[:, 1:], 0.0, atol=1e-10)


def test_stretch_is_frame_free_and_matches_k() -> None:
    """Listing each cell from another vertex changes mu_re/mu_im, not |stretch| or K;
    for the native structure the ratio of the singular values is K."""
    points, cells = shapes.rectangle(6, 6, perturb=0.3, seed=2)
    z = points[:, 0] + 1j * points[:, 1]
    w = z + (0.3 + 0.2j) * z.conj() + 0.05 * z**2  # not affine: mu varies from cell to cell
    image = np.c_[w.real, w.imag, np.zeros(len(w))]
    rolled = np.roll(cells, 1, axis=1)
    a, b = stretch_vectors(points, image, cells), stretch_vectors(points, image, rolled)
    assert np.allclose(np.abs(a), np.abs(b), atol=1e-12)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", a, b)), np.einsum("ij,ij->i", a, a))
    mu = qcfem.beltrami_coefficient(points, cells, image=image)
    mu_rolled = qcfem.beltrami_coefficient(points, rolled, image=image)
    assert not np.allclose(mu, mu_rolled) and np.allclose(np.abs(mu), np.abs(mu_rolled))
    _, data = map_fields(points, image, cells, mu)
    assert np.allclose(data["K"], (1 + np.abs(mu)) / (1 - np.abs(mu)))

    # s1 s2 = area ratio of the cell (a planar map), so s1 / s2 = s1^2 area / image area
    def areas(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(
            np.cross(p[cells[:, 1]] - p[cells[:, 0]], p[cells[:, 2]] - p[cells[:, 0]]), axis=1
        )

    s1 = np.linalg.norm(a, axis=1)
    assert np.allclose(s1**2 * areas(points) / areas(image), data["K"], rtol=1e-10)


def test_stretch_of_quadrilaterals() -> None:
    """On a quad grid an affine map's stretch is exact at every cell."""
    n = 4
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    points = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + j).ravel()
    cells = np.c_[v, v + n + 1, v + n + 2, v + 1]  # cyclic
    image = points @ np.diag([1.0, 3.0, 1.0]).T  # stretch 3 along y
    stretch = stretch_vectors(points, image, cells)
    assert np.allclose(np.abs(stretch), [0.0, 3.0, 0.0])


def test_dilatation() -> None:
    """K = 1 for conformal cells, 2 for |mu| = 1/3, inf at |mu| = 1, folded cells >= 1."""
    assert np.allclose(dilatation(np.array([0, 1 / 3, 1j / 3, 3.0])), [1, 2, 2, 2])
    assert np.isinf(dilatation(np.array([1.0]))).all()
