#!/usr/bin/env bash
# Create .venv/ in the repository root with qcfem and the dolfinx wheel installed.
#
#   bash tools/setup-venv.sh            # qcfem[dolfinx,plot,test,docs]
#   QCFEM_EXTRAS=dolfinx bash tools/setup-venv.sh
#
# dolfinx-solver-real needs Python >= 3.12.  The first of these that runs is used:
# $QCFEM_PYTHON, python3.13, python3.12 (with pyenv shims tried through
# PYENV_VERSION), $(pyenv root)/versions/3.1[2-9].*/bin/python3, python3.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"
extras=${QCFEM_EXTRAS:-dolfinx,plot,test,docs}

ok() {  # ok PYTHON: true when PYTHON runs and is >= 3.12
  "$@" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1
}

find_python() {
  local c v
  if [ -n "${QCFEM_PYTHON:-}" ]; then
    ok "$QCFEM_PYTHON" && { echo "$QCFEM_PYTHON"; return; }
    echo "setup-venv: QCFEM_PYTHON=$QCFEM_PYTHON is not a Python >= 3.12" >&2; exit 1
  fi
  for c in python3.13 python3.12; do
    command -v "$c" >/dev/null 2>&1 || continue
    ok "$c" && { command -v "$c"; return; }
  done
  if command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | sort -rV); do
      case "$v" in 3.1[2-9]*|3.[2-9][0-9]*)
        c="$(pyenv root)/versions/$v/bin/python3"
        ok "$c" && { echo "$c"; return; } ;;
      esac
    done
  fi
  ok python3 && { command -v python3; return; }
  echo "setup-venv: no Python >= 3.12 found (dolfinx-solver-real needs it)." >&2
  echo "  Install one (e.g. 'pyenv install 3.12') or set QCFEM_PYTHON=/path/to/python3.12." >&2
  echo "  conda users: see README.md, 'Installing with conda-forge'." >&2
  exit 1
}

if [ ! -x "$venv/bin/python" ] || ! ok "$venv/bin/python"; then
  py=$(find_python)
  echo "setup-venv: creating $venv with $py ($("$py" --version 2>&1))"
  rm -rf "$venv"
  "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
fi
echo "setup-venv: installing qcfem[$extras] into $venv"
# An editable install maps qcfem.forms and qcfem.data (forms/, data/) through a meta path
# finder, and setuptools then always warns that a folder named like the package in the
# working directory may take precedence: here that folder is the package itself.
PYTHONWARNINGS="ignore:::setuptools.command.editable_wheel" \
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$root[$extras]"
"$venv/bin/python" -c 'import qcfem, dolfinx; print("setup-venv: qcfem", qcfem.__version__, "with dolfinx", dolfinx.__version__)'
