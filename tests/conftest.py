"""Shared fixtures of the qcfem test suite."""

import os
from pathlib import Path

import pytest

import qcfem  # noqa: F401  (first: the dolfinx wheel's MPI/PETSc set-up runs before dolfinx)
from qcfem.examples import data_dir

#: The project's other meshes next to the repository (``../shared/meshes``): the
#: ``igl-*`` files, whose licences do not allow copying them into the repository.
DEFAULT_SHARED_MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"


@pytest.fixture(scope="session")
def data_meshes() -> Path:
    """The repository's redistributable real meshes (``data/meshes``, always present)."""
    return data_dir()


@pytest.fixture(scope="session")
def shared_meshes(tmp_path_factory: pytest.TempPathFactory, data_meshes: Path) -> Path:
    """A folder with every real mesh available: the repository's, and the ``igl-*`` ones.

    The repository's ``data/meshes`` files are always there; the ``igl-*`` files
    are linked from ``../shared/meshes`` (``$QCFEM_SHARED_MESHES`` overrides)
    when that folder exists.  Tests that need an ``igl-*`` file skip without it.
    """
    override = os.environ.get("QCFEM_SHARED_MESHES")
    shared = Path(override) if override else DEFAULT_SHARED_MESHES
    folder = tmp_path_factory.mktemp("meshes")
    mine = sorted(p for p in data_meshes.iterdir() if p.suffix in (".off", ".obj"))
    theirs = sorted(shared.glob("igl-*")) if shared.is_dir() else []
    for path in mine + theirs:
        (folder / path.name).symlink_to(path)
    return folder
