#!/usr/bin/env bash
# Set up .venv (if needed) and run the test suite: the serial tests, then the
# parallel-marked tests under the venv's own mpiexec with 2 processes.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash tools/setup-venv.sh
py=.venv/bin/python
echo "== ruff"
.venv/bin/ruff check .
echo "== mypy"
.venv/bin/mypy
echo "== serial tests"
$py -m pytest -q -m "not parallel" "$@"
for n in 2 3; do
  echo "== parallel tests (mpiexec -n $n)"
  status=0
  .venv/bin/mpiexec -n "$n" $py -m mpi4py -m pytest -q -m parallel -p no:cacheprovider "$@" \
    || status=$?
  # pytest exits 5 when nothing is collected: not a failure of the suite.
  if [ "$status" -ne 0 ] && [ "$status" -ne 5 ]; then exit "$status"; fi
done
