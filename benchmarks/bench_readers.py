"""qcfem's own OFF/OBJ readers against meshio's, on the repository's meshes and broken files.

Why qcfem keeps its own readers for OFF and OBJ (issue 11 asks for meshio
wherever it reads correctly): for every mesh of ``data/meshes`` and for five
small broken or unusual files, both readers are run and compared.  A row says
whether meshio gives the same points and cells, fails, or gives a wrong
answer without an error, and the seconds each reader took.  Results in
``results/readers.json``.
"""

import contextlib
import io
import sys
import tempfile
import time
import warnings
from pathlib import Path

import common
import meshio
import numpy as np

from qcfem.examples import data_dir
from qcfem.mesh.io import read_surface

#: Small files that a reader must get right or refuse clearly.
ODD_FILES = {
    "truncated.off": "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2\n",
    "out-of-range.off": "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 7\n",
    "quads.off": "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
    "negative-indices.obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf -4 -3 -2\nf 1 3 4\n",
    "texture.obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\n",
}


def _meshio(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    fmt = "off" if path.suffix == ".off" else "obj"
    with (
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(io.StringIO()),
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        mesh = getattr(meshio, fmt).read(str(path))
        seconds = time.perf_counter() - t
    cells = np.concatenate([block.data for block in mesh.cells])
    return mesh.points[:, :3], cells, seconds


def compare(path: Path) -> dict:
    row: dict = {"file": path.name}
    try:
        t = time.perf_counter()
        ours = read_surface(path)
        row["ours_s"] = time.perf_counter() - t
        row["ours"] = f"{ours.cells.shape[0]} cells"
    except Exception as err:  # noqa: BLE001 - the message is the result
        ours, row["ours"] = None, f"error: {err}"
    try:
        points, cells, row["meshio_s"] = _meshio(path)
    except Exception as err:  # noqa: BLE001
        row["meshio"] = f"error: {type(err).__name__}: {str(err)[:70]}"
        return row
    if ours is None:
        row["meshio"] = f"no error: {cells.shape[0]} cells, indices {cells.min()}..{cells.max()}"
    elif cells.shape == ours.cells.shape and np.array_equal(cells, ours.cells):
        same = np.array_equal(points, ours.points)
        row["meshio"] = "same" if same else "same cells, other points"
    else:
        row["meshio"] = f"different cells: {cells.tolist() if cells.size < 12 else cells.shape}"
    return row


def main() -> int:
    p = common.parser("readers", __doc__.splitlines()[0], [])
    args = p.parse_args()
    rows = [compare(f) for f in sorted(data_dir().glob("*.o[bf]*"))]
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in ODD_FILES.items():
            (Path(tmp) / name).write_text(text)
            rows.append(compare(Path(tmp) / name))
    common.table(
        rows,
        [("file", "file", "s"), ("ours", "qcfem", "s"), ("meshio", "meshio", "s")],
    )
    common.write_json(
        common.output_path(args, "readers"), {"machine": common.machine_info(), "rows": rows}
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
