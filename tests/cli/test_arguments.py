"""The command line's options: flags read from qcfem.options, built into options objects,
checked once by the dataclasses, their errors naming the flag."""

import argparse

import pytest

from qcfem.cli import build_parser
from qcfem.cli import map as map_command
from qcfem.cli import remesh as remesh_command
from qcfem.cli.arguments import add_option, build_options, format_default, petsc_options
from qcfem.errors import InputError
from qcfem.options import (
    REMESH_ITERATION,
    REMESH_SOLVER,
    IterationOptions,
    RemeshOptions,
    SolverOptions,
)

MAP = ["map", "in.off", "-o", "out.vtu"]
REMESH = ["remesh", "in.off", "-o", "out.off"]


def parse(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


def test_defaults_are_the_python_defaults():
    """Without flags, `qcfem map` runs with IterationOptions() and SolverOptions(), and
    `qcfem remesh` with RemeshOptions() (its 20 iterations and Krylov tolerance 1e-6)."""
    settings = map_command.check_options(parse(*MAP))
    assert settings.method == "teichmuller" and settings.structure == "native"
    assert settings.iteration == IterationOptions()
    assert settings.solver == SolverOptions()
    options = remesh_command.check_options(parse(*REMESH))
    assert options == RemeshOptions()
    assert options.iteration == REMESH_ITERATION and options.solver == REMESH_SOLVER


def test_flags_reach_the_options():
    settings = map_command.check_options(
        parse(*MAP, "--max-iter", "7", "--tol", "0", "--window", "3", "--clip", "--anderson", "2")
    )
    assert settings.iteration == IterationOptions(
        max_iter=7, tol=0.0, window=3, clip=True, anderson=2
    )
    settings = map_command.check_options(
        parse(*MAP, "--constraint", "normal", "--eps", "1e-4", "--krylov-rtol", "1e-8")
    )
    assert settings.solver.eps == 1e-4 and settings.solver.reuse.rtol == 1e-8
    assert settings.solver.reuse.refactor_after == SolverOptions().reuse.refactor_after
    assert map_command.check_options(parse(*MAP, "--solver", "direct")).solver.method == "direct"
    options = remesh_command.check_options(
        parse(*REMESH, "--no-project", "--no-finish", "--constraint", "area", "--max-iter", "3")
    )
    assert (options.project, options.finish, options.constraint) == (False, False, "area")
    assert options.iteration == REMESH_ITERATION.replace(max_iter=3)
    options = remesh_command.check_options(parse(*REMESH, "--slide-boundary", "--tol", "0.1"))
    assert options.slide_boundary == "all" and options.iteration.tol == 0.1
    assert remesh_command.check_options(parse(*REMESH)).slide_boundary == "straight"
    for mode in ("straight", "all", "none"):
        parsed = parse(*REMESH, "--slide-boundary", mode)
        assert remesh_command.check_options(parsed).slide_boundary == mode
    rtol = remesh_command.check_options(parse(*REMESH, "--krylov-rtol", "1e-7")).solver.reuse
    assert rtol == REMESH_SOLVER.reuse.__class__(rtol=1e-7, refactor_after=12)


def test_slide_boundary_before_the_input_says_how_to_write_it(capsys):
    """``--slide-boundary`` takes an optional value, so before INPUT it takes INPUT's
    name: the error says to write ``--slide-boundary all`` or put the flag after."""
    with pytest.raises(SystemExit):
        parse("remesh", "--slide-boundary", "in.off", "-o", "out.off")
    err = capsys.readouterr().err
    assert "'in.off' is not one of straight, all, none" in err
    assert "write --slide-boundary all before INPUT" in err


def test_option_errors_name_the_flag():
    """The dataclasses check the values; the message names the flag."""
    for argv, message in (
        ([*MAP, "--max-iter", "0"], "--max-iter must be at least 1, got 0"),
        ([*MAP, "--krylov-rtol", "2"], "--krylov-rtol must be in (0, 1), got 2.0"),
        ([*REMESH, "--max-iter", "-1"], "--max-iter must be at least 1, got -1"),
        ([*REMESH, "--krylov-rtol", "0"], "--krylov-rtol must be in (0, 1), got 0.0"),
    ):
        command = map_command if argv[0] == "map" else remesh_command
        with pytest.raises(InputError) as info:
            command.check_options(parse(*argv))
        assert str(info.value).startswith(message), info.value
    with pytest.raises(InputError, match="^--eps must be a positive number"):
        map_command.check_options(parse(*MAP, "--constraint", "normal", "--eps", "0"))
    with pytest.raises(InputError, match="sliding boundary vertices need the normal"):
        remesh_command.check_options(parse(*REMESH, "--slide-boundary", "--constraint", "area"))
    for flags in (["--constraint", "area"], ["--no-project"]):
        with pytest.raises(InputError, match="projection 'smooth' .* needs the normal constraint"):
            remesh_command.check_options(parse(*REMESH, "--projection", "smooth", *flags))


def test_cli_out_of_core_option():
    """``qcfem map/remesh --out-of-core`` adds ICNTL(22) = 1 to the default options."""
    for command, module in ((MAP, map_command), (REMESH, remesh_command)):
        args = parse(*command, "--out-of-core")
        options = petsc_options(args.petsc_option, args.out_of_core)
        assert options["mat_mumps_icntl_22"] == 1
        assert options["pc_factor_mat_solver_type"] == "mumps"
        solver = module.check_options(args)
        solver = solver.solver
        assert solver.petsc_dict() == options
    assert petsc_options([], False) is None
    assert map_command.check_options(parse(*MAP)).solver.petsc_options is None
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        petsc_options(["=1"])


def test_add_option_reads_the_dataclass():
    """A new option is one field and one line: type, default and help from the field."""
    parser = argparse.ArgumentParser()
    add_option(parser, IterationOptions, "max_backtracks")
    add_option(parser, IterationOptions, "mu_bound", help="at most {default}")
    add_option(parser, RemeshOptions, "project", flag="--no-project", help="do not project")
    text = parser.format_help()
    assert "--max-backtracks MAX_BACKTRACKS" in text
    assert "halvings of a step that folds a fold-free map" in text
    assert "at most 0.999" in text
    args = parser.parse_args(["--max-backtracks", "5", "--no-project"])
    assert build_options(args, IterationOptions()).max_backtracks == 5
    assert build_options(args, RemeshOptions()).project is False
    assert build_options(parser.parse_args([]), RemeshOptions()).project is True
    with pytest.raises(SystemExit):
        parser.parse_args(["--max-backtracks", "x"])


@pytest.mark.parametrize(
    ("value", "text"), [(200, "200"), (5e-3, "5e-3"), (1e-10, "1e-10"), (0.999, "0.999")]
)
def test_format_default(value, text):
    assert format_default(value) == text
