"""Shared fixtures of the qcfem test suite."""

import os
from pathlib import Path

import pytest

import qcfem  # noqa: F401  (first: the dolfinx wheel's MPI/PETSc set-up runs before dolfinx)

#: The real meshes next to the repository (``../shared/meshes``).
DEFAULT_SHARED_MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"


@pytest.fixture(scope="session")
def shared_meshes() -> Path:
    """The real meshes (``$QCFEM_SHARED_MESHES`` overrides); tests using them skip if absent."""
    override = os.environ.get("QCFEM_SHARED_MESHES")
    folder = Path(override) if override else DEFAULT_SHARED_MESHES
    if not folder.is_dir():
        pytest.skip(
            f"real meshes not available: {folder} is missing "
            "(set QCFEM_SHARED_MESHES to their folder)"
        )
    return folder
