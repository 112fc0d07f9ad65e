"""Folded cells from positions (:func:`qcfem.geometry.metrics.folds`): flipped, or
collapsed relative to the cell's own source area, in any units."""

import numpy as np
import pytest

from qcfem.examples import shapes
from qcfem.geometry.metrics import COLLAPSED_AREA, folds


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_flipped_and_collapsed_cells_fold_in_any_units(scale):
    points, cells = shapes.rectangle(6, 6)
    points = scale * points
    assert folds(points, points, cells).size == 0
    image = points.copy()
    # cell 0 collapsed onto a line, to 1e-4 of the collapse threshold's area...
    a, b, c = cells[0]
    image[c] = image[a] + (image[b] - image[a]) * 0.5 + 1e-14 * (points[c] - points[a])
    # ... and cell 7's vertex pushed across its opposite edge
    flipped = cells[7]
    image2 = points.copy()
    image2[flipped[2]] = 2 * (points[flipped[0]] + points[flipped[1]]) / 2 - points[flipped[2]]
    assert 0 in folds(points, image, cells)
    assert 7 in folds(points, image2, cells)
    # a cell kept at a thousandth of its area (a sliver, not a collapse) does not fold
    sliver = points.copy()
    sliver[c] = points[a] + 1e-3 * (points[c] - points[a])
    assert 0 not in folds(points, sliver, cells)


def test_the_threshold_is_relative_to_the_cell_itself():
    """A source cell of any size keeps its image unfolded at 10x the threshold share of
    its area and folds at a tenth of it."""
    source = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    cells = np.array([[0, 1, 2]])
    for size in (1e-8, 1.0, 1e8):
        for share, folded in ((10 * COLLAPSED_AREA, False), (0.1 * COLLAPSED_AREA, True)):
            image = size * source.copy()
            image[2, 1] *= share  # area ratio = share
            assert (folds(size * source, image, cells).size == 1) is folded
