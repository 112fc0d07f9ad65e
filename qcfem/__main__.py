"""``python -m qcfem``: the command line (:mod:`qcfem.cli`)."""

from qcfem.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
