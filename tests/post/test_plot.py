"""Pictures: the PNGs have the expected size and show something (not blank).

A blank or background-only picture has one colour: pixel standard deviation 0
and no pixel away from the background.  The thresholds (standard deviation
0.05 on [0, 1] channels, 5% of the pixels off the background) are a fraction
of what a drawn mesh gives (measured: 0.38 and 0.14 standard deviation).
"""

import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes

pytest.importorskip("pyvista")
pytest.importorskip("matplotlib")
import matplotlib.image  # noqa: E402

from qcfem.post import plot  # noqa: E402


def read_png(path) -> np.ndarray:
    """RGB pixels in [0, 1], ``(height, width, 3)``."""
    return matplotlib.image.imread(path)[:, :, :3]


def assert_not_blank(pixels: np.ndarray) -> None:
    """Pixel variance above a threshold, and 5% of the pixels unlike the background."""
    assert pixels.std() > 0.05
    background = pixels[0, 0]
    off = np.abs(pixels - background).max(axis=2) > 0.1
    assert off.mean() > 0.05


@pytest.fixture(scope="module")
def cylinder():
    """A cylinder and a |mu|-like field varying over its cells."""
    points, cells = shapes.cylinder(12, 4)
    return points, cells, np.linspace(0.0, 0.5, len(cells))


def test_render_surfaces(tmp_path, cylinder):
    """Two panels of 400 x 420 pixels and the colour-bar column, all drawn; the colour
    follows the values."""
    points, cells, values = cylinder
    panels = [(points, cells, values, "source"), (1.2 * points, cells, values[::-1], "map")]
    plot.render_surfaces(tmp_path / "p.png", panels)
    pixels = read_png(tmp_path / "p.png")
    assert pixels.shape == (420, 800 + plot.BAR_WIDTH, 3)
    for half in (pixels[:, :400], pixels[:, 400:800]):
        assert_not_blank(half)
    bar = pixels[:, 800:]  # the colour bar, in a column of its own
    assert (np.abs(bar - bar[0, 0]).max(axis=2) > 0.1).mean() > 0.02
    # other values, other colours (same geometry and camera)
    flat = [(points, cells, np.zeros(len(cells)), "source"), panels[1]]
    plot.render_surfaces(tmp_path / "q.png", flat, clim=(0.0, 0.5))
    other = read_png(tmp_path / "q.png")
    assert np.abs(other[:, :400] - pixels[:, :400]).max(axis=2).mean() > 0.01


def test_render_surfaces_window_size(tmp_path, cylinder):
    """An explicit window size is the PNG's size."""
    points, cells, values = cylinder
    plot.render_surfaces(tmp_path / "p.png", [(points, cells, values, "")], window_size=(300, 200))
    pixels = read_png(tmp_path / "p.png")
    assert pixels.shape == (200, 300, 3)
    assert_not_blank(pixels)


def test_mu_histogram(tmp_path, cylinder):
    """6 x 3.5 inches at 120 dpi: 720 x 420 pixels, with bars drawn."""
    _, _, values = cylinder
    plot.mu_histogram(tmp_path / "h.png", [(values, "source"), (values**2, "map")])
    pixels = read_png(tmp_path / "h.png")
    assert pixels.shape == (420, 720, 3)
    assert_not_blank(pixels)


def test_cli_pictures(tmp_path):
    """qcfem map --picture --histogram: PNGs of the expected sizes, not blank."""
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=3)
    qcfem.write_surface(tmp_path / "s.off", points, cells)
    args = ["map", str(tmp_path / "s.off"), "-o", str(tmp_path / "o.off"), "--quiet"]
    args += ["--structure", "equiangular", "--max-iter", "3"]
    args += ["--picture", str(tmp_path / "p.png"), "--histogram", str(tmp_path / "h.png")]
    assert main(args) == 0
    picture, histogram = read_png(tmp_path / "p.png"), read_png(tmp_path / "h.png")
    assert picture.shape == (420, 800 + plot.BAR_WIDTH, 3)
    assert histogram.shape == (420, 720, 3)
    assert_not_blank(picture[:, :400])
    assert_not_blank(picture[:, 400:800])
    assert_not_blank(histogram)
