"""Built-in example problems: a source surface and a target for its boundary.

``qcfem example NAME -o DIR`` writes ``DIR/NAME.vtu`` and
``DIR/NAME-target.vtu``, ready for ``qcfem map``.
"""

from __future__ import annotations

import numpy as np

from qcfem import shapes


def cylinder() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open cylinder whose top circle is lifted by up to 80% of its height.

    The deformation of the paper's Figures 5 and 9: the bottom circle stays,
    the top circle is raised non-uniformly around its circumference.
    """
    points, cells = shapes.cylinder(48, 16, radius=1.0, length=2.0)
    target = points.copy()
    top = np.isclose(points[:, 2], 2.0)
    theta = np.arctan2(points[top, 1], points[top, 0])
    target[top, 2] = 2.0 * (1.0 + 0.8 * 0.5 * (1.0 + np.cos(theta)))
    return points, cells, target


def square() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Perturbed unit square mapped onto the 2 x 1 rectangle (|mu| = 1/3)."""
    points, cells = shapes.rectangle(24, 24, perturb=0.3, seed=1)
    return points, cells, points * np.array([2.0, 1.0, 1.0])


EXAMPLES = {"cylinder": cylinder, "square": square}
