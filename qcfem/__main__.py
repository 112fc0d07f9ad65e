"""``python -m qcfem``: the command line (:mod:`qcfem.cli.commands`)."""

from qcfem.cli.commands import main

if __name__ == "__main__":
    raise SystemExit(main())
