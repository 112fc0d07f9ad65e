"""ParaView-ready output: point data source/displacement, cell data |mu|, K and stretch."""

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

import qcfem
import qcfem.post.output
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


# -- cell shapes: min_angle, max_angle, quality (issue 25) -----------------------------------
def _cells_of(*corners: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Points and cells of separate cells given by their corners (all of one kind)."""
    points = np.array([c for cell in corners for c in cell], dtype=np.float64)
    k = len(corners[0])
    return points, np.arange(len(corners) * k).reshape(-1, k)


def test_shape_fields_of_known_triangles() -> None:
    """Equilateral: 60/60 deg, radius ratio 1; right isosceles: 45/90, 2(sqrt 2 - 1);
    a 30-60-90 one: 2 r / R = sqrt 3 - 1; a triangle with a repeated corner: 0; the
    same after a rotation and a scaling by 7."""
    h = np.sqrt(3) / 2
    points, cells = _cells_of(
        [[0, 0, 0], [1, 0, 0], [0.5, h, 0]],
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
        [[0, 0, 0], [np.sqrt(3), 0, 0], [0, 1, 0]],
        [[0, 0, 0], [1, 0, 0], [1, 0, 0]],
    )
    for p in (points, 7.0 * points @ ROTATION.T):
        shapes_ = qcfem.post.output.shape_fields(p, cells)
        assert np.allclose(shapes_["min_angle"][:3], [60, 45, 30], atol=1e-12)
        assert np.allclose(shapes_["max_angle"][:3], [60, 90, 90], atol=1e-12)
        expected = [1.0, 2 * (np.sqrt(2) - 1), np.sqrt(3) - 1, 0.0]
        assert np.allclose(shapes_["quality"], expected, atol=1e-12)


def test_shape_fields_of_known_quadrilaterals() -> None:
    """Square: 90/90 deg, quality 1; 1 x 2 rectangle: 2 h / (1 + h^2) = 0.8; a rhombus
    of 60 degrees: 60/120, sin 60; a dart (a reflex corner of 233 degrees): negative."""
    points, cells = _cells_of(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
        [[0, 0, 0], [1, 0, 0], [1, 2, 0], [0, 2, 0]],
        [[0, 0, 0], [1, 0, 0], [1.5, np.sqrt(3) / 2, 0], [0.5, np.sqrt(3) / 2, 0]],
        [[0, 0, 0], [2, 0, 0], [0.5, 0.5, 0], [0, 2, 0]],
    )
    fields = qcfem.post.output.shape_fields(points @ ROTATION.T, cells)
    assert np.allclose(fields["min_angle"][:3], [90, 90, 60], atol=1e-12)
    assert np.allclose(fields["max_angle"][:3], [90, 90, 120], atol=1e-12)
    assert np.allclose(fields["quality"][:3], [1.0, 0.8, np.sqrt(3) / 2], atol=1e-12)
    assert fields["quality"][3] < 0


def _independent_shapes(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corner angles by the law of cosines; 2 r / R by Heron's area, r = A / s, R = abc/4A."""
    p = points[cells]
    a = np.linalg.norm(p[:, 1] - p[:, 2], axis=1)  # opposite corner 0
    b = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
    c = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    angles = np.degrees(
        np.stack(
            [
                np.arccos((b**2 + c**2 - a**2) / (2 * b * c)),
                np.arccos((c**2 + a**2 - b**2) / (2 * c * a)),
                np.arccos((a**2 + b**2 - c**2) / (2 * a * b)),
            ],
            axis=1,
        )
    )
    s = (a + b + c) / 2
    area = np.sqrt(s * (s - a) * (s - b) * (s - c))
    return angles.min(axis=1), angles.max(axis=1), 2 * (area / s) / (a * b * c / (4 * area))


def test_remesh_output_holds_the_cell_shapes(tmp_path: Path) -> None:
    """``qcfem remesh -o x.vtu``: min_angle, max_angle and quality read back with meshio
    equal the law of cosines and Heron on the output's points, and the report's counts of
    cells below 10 and 30 degrees are those of min_angle; ``-o x.off`` puts them in the
    sidecar."""
    points, cells = shapes.rectangle(6, 6, perturb=0.45, seed=4)
    qcfem.write_surface(tmp_path / "in.vtu", points, cells)
    args = ["remesh", str(tmp_path / "in.vtu"), "--quiet", "--max-iter", "3"]
    report = tmp_path / "r.json"
    assert main([*args, "-o", str(tmp_path / "o.vtu"), "--report", str(report)]) == 0
    m = meshio.read(tmp_path / "o.vtu")
    data = {k: np.concatenate(v) for k, v in m.cell_data.items()}
    smallest, largest, ratio = _independent_shapes(m.points, cells)
    assert not np.allclose(m.points, points)  # the remesh moved the vertices
    assert np.allclose(data["min_angle"], smallest, atol=1e-9)
    assert np.allclose(data["max_angle"], largest, atol=1e-9)
    assert np.allclose(data["quality"], ratio, atol=1e-9)
    assert 0 < data["quality"].min() and data["quality"].max() <= 1 + 1e-12
    figures = json.loads(report.read_text())
    assert figures["output_min_angle_deg"] == pytest.approx(data["min_angle"].min(), abs=1e-9)
    assert figures["output_cells_below_30_deg"] == np.count_nonzero(data["min_angle"] < 30)
    assert figures["output_cells_below_10_deg"] == np.count_nonzero(data["min_angle"] < 10)
    input_smallest = _independent_shapes(points, cells)[0]
    assert figures["input_cells_below_30_deg"] == np.count_nonzero(input_smallest < 30)
    assert figures["input_cells_below_10_deg"] == np.count_nonzero(input_smallest < 10) > 0
    assert main([*args, "-o", str(tmp_path / "o.off")]) == 0
    with np.load(tmp_path / "o.npz") as sidecar:
        assert np.allclose(sidecar["min_angle"], data["min_angle"], atol=1e-12)
        assert np.allclose(sidecar["quality"], data["quality"], atol=1e-12)
