"""Closest points on a triangle surface (qcfem.geometry.projection): near the surface, the
search among the triangles of the nearest centroids equals a brute-force search over
every triangle, also when the points are processed in several chunks."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import qcfem
from qcfem.examples import shapes
from qcfem.geometry import projection
from qcfem.geometry.metrics import triangulate
from qcfem.geometry.projection import centroid_tree, closest_point_on_triangles, closest_points


def brute_force(points: np.ndarray, surf: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The distance from each point to the nearest of all triangles."""
    best = np.full(points.shape[0], np.inf)
    for t in triangles:
        a, b, c = (np.broadcast_to(surf[i], points.shape) for i in t)
        q = closest_point_on_triangles(points, a, b, c)
        best = np.minimum(best, np.linalg.norm(q - points, axis=1))
    return best


@pytest.mark.parametrize("offset", [1e-3, 3e-2])
def test_closest_points_equal_brute_force(offset, monkeypatch):
    """Points near a torus with anisotropic cells, in chunks of 64 points."""
    monkeypatch.setattr(projection, "CHUNK", 64)
    rng = np.random.default_rng(1)
    points, cells = shapes.torus(24, 12)
    points = points * np.array([1.4, 0.6, 1.0])  # anisotropic cells
    size = np.ptp(points, axis=0).max()
    query = points[rng.choice(len(points), 150)] + offset * size * rng.normal(size=(150, 3))
    q, d = closest_points(query, points, cells)
    assert np.abs(d - brute_force(query, points, cells)).max() <= 1e-12 * size
    assert np.allclose(np.linalg.norm(q - query, axis=1), d, rtol=1e-12, atol=0)
    tree = centroid_tree(points, cells)  # reused, one chunk: the same answer
    monkeypatch.setattr(projection, "CHUNK", 10**6)
    assert np.array_equal(closest_points(query, points, cells, tree=tree)[0], q)


@pytest.mark.parametrize("offset", [1e-4, 1e-2])
def test_pruned_candidates_give_the_same_points(offset, data_meshes):
    """Measuring only the candidates that can be nearer than the nearest centroid's
    triangle gives exactly the closest points of measuring all 24 (a plain k-d tree)."""
    surface = qcfem.read_surface(data_meshes / "gpp-kitten.nf20k.off")
    points, triangles = surface.points, triangulate(surface.cells)
    rng = np.random.default_rng(4)
    query = points + offset * np.ptp(points) * rng.normal(size=points.shape)
    pruned = closest_points(query, points, triangles, tree=centroid_tree(points, triangles))
    plain = closest_points(query, points, triangles, tree=cKDTree(points[triangles].mean(axis=1)))
    assert np.array_equal(pruned[0], plain[0]) and np.array_equal(pruned[1], plain[1])


def test_real_mesh_points_near_the_surface(data_meshes):
    """The vertices of a real mesh, perturbed and projected: the brute-force distances."""
    surface = qcfem.read_surface(data_meshes / "intersection.off")
    triangles = triangulate(surface.cells)
    rng = np.random.default_rng(3)
    size = np.ptp(surface.points, axis=0).max()
    idx = rng.choice(len(surface.points), 100)
    query = surface.points[idx] + 1e-3 * size * rng.normal(size=(100, 3))
    d = closest_points(query, surface.points, triangles)[1]
    assert np.abs(d - brute_force(query, surface.points, triangles)).max() <= 1e-12 * size


def test_edge_adjacency_pairs_the_triangles_of_each_edge():
    """Across each edge, the triangle that shares it; at the boundary, the triangle."""
    points, cells = shapes.rectangle(5, 4)
    triangles = triangulate(cells)
    adjacency = projection.edge_adjacency(triangles)
    for t, row in enumerate(adjacency):
        for i, other in enumerate(row):
            edge = {triangles[t, i], triangles[t, (i + 1) % 3]}
            if other == t:  # a boundary edge: no other triangle has it
                assert sum(edge <= set(u) for u in triangles) == 1
            else:
                assert edge <= set(triangles[other]) and t in adjacency[other]
    assert (adjacency == np.arange(len(triangles))[:, None]).sum() == 2 * (5 + 4)


@pytest.fixture(scope="module")
def kitten(data_meshes):
    surface = qcfem.read_surface(data_meshes / "gpp-kitten.nf20k.off")
    return surface.points, triangulate(surface.cells)


@pytest.mark.parametrize("offset", [1e-4, 3e-3])
def test_walk_from_the_previous_triangles_gives_the_tree_search(offset, kitten):
    """Points moved from their closest points: starting from the previous triangles
    gives exactly the closest points and triangles of the k-d tree search."""
    points, triangles = kitten
    tree = centroid_tree(points, triangles)
    rng = np.random.default_rng(5)
    size = np.ptp(points, axis=0).max()
    before = points + 1e-4 * size * rng.normal(size=points.shape)
    _, _, feet = closest_points(before, points, triangles, tree=tree, return_triangles=True)
    query = before + offset * size * rng.normal(size=points.shape)
    walked = closest_points(query, points, triangles, tree=tree, start=feet, return_triangles=True)
    searched = closest_points(query, points, triangles, tree=tree, return_triangles=True)
    for a, b in zip(walked, searched, strict=True):
        assert np.array_equal(a, b)
    # the triangles are those of the closest points
    on = closest_point_on_triangles(query, *(points[triangles[walked[2], i]] for i in range(3)))
    assert np.array_equal(on, walked[0])


def test_walk_from_wrong_triangles_falls_back_to_the_tree(kitten):
    """Start triangles far from the points: the walk does not settle there, the
    tree search decides, and the answer is the same."""
    points, triangles = kitten
    tree = centroid_tree(points, triangles)
    rng = np.random.default_rng(6)
    query = points + 1e-3 * np.ptp(points) * rng.normal(size=points.shape)
    start = rng.integers(0, len(triangles), len(query))
    start[::7] = -1  # no start: the tree
    walked = closest_points(query, points, triangles, tree=tree, start=start)
    searched = closest_points(query, points, triangles, tree=tree)
    assert np.array_equal(walked[0], searched[0]) and np.array_equal(walked[1], searched[1])


def test_distances_from_near_vertices_equal_the_tree_search(kitten):
    """A surface's vertices, moved, measured against it starting from a triangle of
    each vertex (``near``): the distances of the k-d tree search."""
    from qcfem.geometry.metrics import distance_to_surface

    points, triangles = kitten
    start = projection.vertex_triangles(triangles, len(points))
    assert all(v in triangles[t] for v, t in enumerate(start))
    rng = np.random.default_rng(7)
    moved = points + 3e-3 * np.ptp(points) * rng.normal(size=points.shape)
    d = distance_to_surface(moved, points, triangles, near=np.arange(len(points)))
    assert np.array_equal(d, distance_to_surface(moved, points, triangles))


def test_distances_within_a_bound_are_exact_beyond_it(kitten):
    """``within``: a distance at most the bound may be an upper bound of the exact one
    (a surface point that near); every distance beyond it is exact, so the points
    farther than the bound are exactly those of the exact search."""
    from qcfem.geometry.metrics import distance_to_surface

    points, triangles = kitten
    rng = np.random.default_rng(8)
    moved = points + 3e-3 * np.ptp(points) * rng.normal(size=points.shape)
    near = np.arange(len(points))
    exact = distance_to_surface(moved, points, triangles, near=near)
    bound = float(np.median(exact))
    got = distance_to_surface(moved, points, triangles, near=near, within=bound)
    far = exact > bound
    assert 0.3 < far.mean() < 0.7
    assert np.array_equal(got > bound, far)
    assert np.array_equal(got[far], exact[far])
    # the exact search takes the lowest-numbered of triangles as near within round-off
    slack = projection.tie_tolerance(moved[~far], exact[~far])
    assert np.all(got[~far] >= exact[~far] - slack) and np.all(got[~far] <= bound)
    assert np.any(got[~far] > exact[~far])  # some are bounds, not distances: less work


@pytest.mark.parametrize("scale", [1e-4, 3e-3])
def test_largest_distance_is_the_largest_of_the_distances(kitten, scale):
    """``largest_distance_to_surface``: the exact largest distance, from near vertices
    (which skips the points whose walked bound cannot hold it) and without them."""
    from qcfem.geometry.metrics import distance_to_surface, largest_distance_to_surface

    points, triangles = kitten
    rng = np.random.default_rng(9)
    moved = points + scale * np.ptp(points) * rng.normal(size=points.shape)
    moved[123] += 0.02 * np.ptp(points)  # one point well off the surface
    near = np.arange(len(points))
    expected = distance_to_surface(moved, points, triangles).max()
    assert largest_distance_to_surface(moved, points, triangles, near=near) == expected
    assert largest_distance_to_surface(moved, points, triangles) == expected
    assert largest_distance_to_surface(moved[:0], points, triangles, near=near[:0]) == 0.0


def test_a_long_triangle_beyond_the_nearest_centroids_is_found():
    """A point on a long sliver whose centroid is farther than those of 40 small
    triangles: the k nearest centroids miss it, the search beyond them (the largest
    triangle's radius) does not, and the answer is the brute-force one."""
    rng = np.random.default_rng(10)
    small = rng.uniform(0.0, 0.2, size=(40, 1, 3)) + 0.01 * rng.normal(size=(40, 3, 3))
    sliver = np.array([[[0.0, 1.0, 0.0], [10.0, 1.0, 0.0], [10.0, 1.1, 0.0]]])
    corners = np.concatenate([small, sliver]).reshape(-1, 3)
    triangles = np.arange(corners.shape[0]).reshape(-1, 3)
    query = np.array([[0.5, 1.0 + 1e-3, 0.0], [0.1, 0.1, 0.1]])
    tree = centroid_tree(corners, triangles)
    assert tree.query(query[0], k=24)[0][-1] < np.linalg.norm(query[0] - tree.data[-1])
    q, d, t = closest_points(query, corners, triangles, tree=tree, return_triangles=True)
    assert t[0] == len(triangles) - 1 and d[0] < 1e-3
    assert np.allclose(d, brute_force(query, corners, triangles), rtol=0, atol=1e-15)


@pytest.mark.parametrize("k, ball_k", [(24, projection.BALL_K), (2, projection.BALL_K), (2, 1)])
def test_graded_mesh_searched_by_radius_class(k, ball_k, monkeypatch):
    """A grid graded towards a corner (triangle radii over four orders of magnitude,
    bent out of its plane): the search beyond the ``k`` nearest centroids, class by
    class of radius, gives the brute-force distances (``k`` 2: it finds most of
    them), also when every point has more centroids within its reach than the arrays
    hold (``BALL_K`` 1: the ball search's share)."""
    monkeypatch.setattr(projection, "BALL_K", ball_k)
    points, cells = shapes.rectangle(24, 24)
    points[:, :2] **= 3
    points[:, 2] = 0.3 * np.sin(3.0 * points[:, 0]) * points[:, 1]
    tree = centroid_tree(points, cells)
    radii = [radius for _, _, radius in tree.classes]
    assert len(radii) >= 4 and radii == sorted(radii, reverse=True)
    assert sorted(np.concatenate([ids for ids, _, _ in tree.classes])) == list(range(len(cells)))
    rng = np.random.default_rng(7)
    near_corner = rng.uniform(0.0, 0.05, size=(150, 3)) * np.array([1.0, 1.0, 0.1])
    anywhere = rng.uniform(0.0, 1.0, size=(150, 3)) * np.array([1.0, 1.0, 0.2])
    query = np.concatenate([near_corner, anywhere])
    d = closest_points(query, points, cells, k=k, tree=tree)[1]
    assert np.abs(d - brute_force(query, points, cells)).max() <= 1e-12


def test_needles_are_measured_only_where_their_boxes_reach(monkeypatch):
    """An open cylinder of needles (aspect 100): a triangle whose box is farther than the
    best distance so far is not measured (its bounding sphere reaches hundreds of
    points around the circle); the closest points are exactly those found without
    the boxes, and the brute-force ones, with far fewer triangles measured (7 thousand
    instead of 338 thousand; an equiangular remesh of 9600 such cells: 74 -> 34 s)."""
    n = 400
    points, cells = shapes.cylinder(n, 3, length=3 * 100 * 2 * np.pi / n)
    triangles = triangulate(cells)
    rng = np.random.default_rng(5)
    query = points + 1e-3 * rng.normal(size=points.shape)
    measured = []
    real = projection._measure
    monkeypatch.setattr(
        projection, "_measure", lambda p, *a: measured.append(len(p)) or real(p, *a)
    )
    tree = centroid_tree(points, triangles)
    boxed = closest_points(query, points, triangles, tree=tree)
    with_boxes = sum(measured)
    measured.clear()
    monkeypatch.setattr(projection, "_box_distance", lambda p, box: np.zeros(len(p)))
    spheres = closest_points(query, points, triangles, tree=tree)
    assert np.array_equal(boxed[0], spheres[0]) and np.array_equal(boxed[1], spheres[1])
    assert np.abs(boxed[1] - brute_force(query, points, triangles)).max() == 0.0
    assert with_boxes < 0.25 * sum(measured)


def _valley(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A right-angled valley ``z = |x|`` of 32 triangles, turned and moved at random, and
    points above its floor: each as near to the two slopes (a tie that round-off alone
    would decide)."""
    x, y = np.meshgrid([-1.0, 0.0, 1.0], np.linspace(0.0, 4.0, 9), indexing="ij")
    grid = np.stack([x.ravel(), y.ravel(), np.abs(x.ravel())], axis=1)
    idx = np.arange(27).reshape(3, 9)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    cells = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    ys, hs = rng.uniform(0.5, 3.5, 40), rng.uniform(0.05, 0.3, 40)
    queries = np.stack([np.zeros(40), ys, hs], axis=1)
    turn, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = rng.normal(size=3) * 10.0
    return grid @ turn.T + shift, cells, queries @ turn.T + shift


@pytest.mark.parametrize("walk", [False, True])
def test_a_point_as_near_to_two_triangles_gets_the_lower_numbered_one(walk):
    """On the floor's bisector both slopes are as near to round-off; the search takes the
    lower-numbered triangle in either numbering of the triangles (before, the round-off of
    the two distances chose: another partition chose the other, and a smoothed crease
    vertex of ``intersection.off`` ended 1.8e-4 of its size away under ``mpiexec -n 2``)."""
    rng = np.random.default_rng(3)
    surf, cells, queries = _valley(rng)
    for triangles in (cells, cells[::-1].copy()):
        corners = surf[triangles]
        d = np.stack(
            [
                np.linalg.norm(
                    closest_point_on_triangles(
                        queries, *(np.broadcast_to(c, queries.shape) for c in corner)
                    )
                    - queries,
                    axis=1,
                )
                for corner in corners
            ],
            axis=1,
        )
        tied = d <= d.min(axis=1, keepdims=True) * (1 + 1e-10)
        assert np.all(tied.sum(axis=1) == 2)  # the two slopes, nothing else
        lowest = tied.argmax(axis=1)
        tree = centroid_tree(surf, triangles)
        start = np.full(len(queries), len(triangles) - 1) if walk else None
        _, dist, feet = closest_points(
            queries, surf, triangles, tree=tree, start=start, return_triangles=True
        )
        assert np.array_equal(feet, lowest)
        assert np.allclose(dist, d.min(axis=1), rtol=1e-12)
