"""Argument helpers shared by the ``qcfem`` subcommands.

A flag of an option of :mod:`qcfem.options` is added by :func:`add_option`,
which takes its type, default and (unless the command words it its own way)
help from the dataclass field; :func:`build_options` makes the options object
of the parsed flags, so that values are validated once, by the dataclass's
``__post_init__``.  Its :class:`~qcfem.errors.InputError` then names the flag
(``--max-iter must be at least 1, got 0``).  Adding an option to the command
line is one field in :mod:`qcfem.options` and one :func:`add_option` line.

Nothing here imports dolfinx or PETSc before a command runs, so ``qcfem
--help`` stays light.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import typing
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from qcfem.errors import InputError
from qcfem.options import ReusePolicy, SolverOptions, option_help

__all__ = [
    "add_krylov_rtol",
    "add_option",
    "add_out_of_core",
    "add_petsc_option",
    "build_options",
    "dest",
    "format_default",
    "given_flags",
    "petsc_options",
    "solver_options",
]

#: The namespace attribute holding ``{dest: flag}`` of the options a subcommand added.
_FLAGS = "_option_flags"

_UNSET: Any = object()


def dest(cls: type, name: str) -> str:
    """The ``argparse`` destination of option ``name`` of the options class ``cls``.

    Qualified by the class (``"IterationOptions.max_iter"``), so that options
    of different classes cannot collide with each other or with the
    command's own arguments (``SolverOptions.method`` is ``--solver``, and
    ``qcfem map`` has a ``--method`` of its own).
    """
    return f"{cls.__name__}.{name}"


def format_default(value: object) -> str:
    """A default as the help shows it: ``200``, ``5e-3``, ``1e-10``, ``0.5``."""
    if isinstance(value, float):
        if value != 0.0 and abs(value) < 1e-2:
            mantissa, exponent = f"{value:e}".split("e")
            return f"{float(mantissa):g}e{int(exponent)}"
        return f"{value:g}"
    return str(value)


def _field_default(cls: type, name: str) -> Any:
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            break
    raise KeyError(f"{cls.__name__} has no option {name!r} with a default")


def add_option(
    parser: argparse.ArgumentParser,
    options: type | object,
    name: str,
    *,
    flag: str | None = None,
    help: str | None = None,
    default: Any = _UNSET,
    **kwargs: Any,
) -> argparse.Action:
    """Add the flag of option ``name`` of an options dataclass to ``parser``.

    Args:
        parser: The subcommand's parser.
        options: The options class (its defaults are the fields' defaults),
            or an instance that gives the defaults (``REMESH_ITERATION``).
        name: The field.
        flag: The flag (default ``--`` and the field name with dashes).
        help: The help text, if the command words it differently from the
            field's ``metadata["help"]`` (:func:`qcfem.options.option_help`);
            ``{default}`` in it is replaced by the option's default.
        default: The parsed value when the flag is not given (default the
            option's default; ``None`` lets a command see whether it was given:
            :func:`build_options` then keeps the option's default).
        **kwargs: More arguments of ``add_argument`` (``choices``, ``metavar``);
            ``choices`` are listed default first.

    Returns:
        The ``argparse`` action.  A boolean field is a switch: ``store_true``
        when it defaults to ``False``, ``store_false`` (``--no-...``) otherwise.
    """
    cls = options if isinstance(options, type) else type(options)
    value = _field_default(cls, name) if isinstance(options, type) else getattr(options, name)
    flag = flag or "--" + name.replace("_", "-")
    text = option_help(cls, name) if help is None else help
    kind = typing.get_type_hints(cls)[name]
    if kind is bool:
        kwargs.setdefault("action", "store_false" if value else "store_true")
    else:
        kwargs.setdefault("type", kind)
        if "choices" in kwargs:
            kwargs["choices"] = sorted(kwargs["choices"], key=lambda choice: choice != value)
        else:
            kwargs.setdefault("metavar", flag.lstrip("-").replace("-", "_").upper())
    action = parser.add_argument(
        flag,
        dest=dest(cls, name),
        default=value if default is _UNSET else default,
        help=text.replace("{default}", format_default(value)),
        **kwargs,
    )
    flags = dict(parser.get_default(_FLAGS) or {})
    flags[action.dest] = flag
    parser.set_defaults(**{_FLAGS: flags})
    return action


def given_flags(args: argparse.Namespace, cls: type) -> list[str]:
    """The flags of options of ``cls`` given on the command line, in the order added.

    An option counts as given when its parsed value is neither ``None`` nor
    ``False`` (options added with ``default=None``, and ``store_true`` switches).
    """
    flags: dict[str, str] = getattr(args, _FLAGS, {})
    prefix = cls.__name__ + "."
    given = []
    for name, flag in flags.items():
        value = getattr(args, name)
        if name.startswith(prefix) and value is not None and value is not False:  # 0 is given
            given.append(flag)
    return given


def _flagged(message: str, args: argparse.Namespace, cls: type) -> str:
    """``message`` of an options check with the option's flag for its field name.

    The checks of :mod:`qcfem.options` start with the field's name
    (``max_iter must be ...``, ``the reuse policy's rtol must be ...``).
    """
    flags: dict[str, str] = getattr(args, _FLAGS, {})
    prefix = cls.__name__ + "."
    for name, flag in flags.items():
        if name.startswith(prefix):
            field = re.escape(name[len(prefix) :])
            match = re.match(rf"(?:the [\w ]+'s )?{field}(?![\w])", message)
            if match:
                return flag + message[match.end() :]
    return message


@contextmanager
def _flag_errors(args: argparse.Namespace, cls: type) -> Iterator[None]:
    try:
        yield
    except InputError as exc:
        raise InputError(_flagged(str(exc), args, cls)) from None


def build_options[Options](args: argparse.Namespace, options: Options, **values: Any) -> Options:
    """The options object of the parsed flags, validated once (``__post_init__``).

    Args:
        args: The parsed command line.
        options: The options object that gives the defaults (``IterationOptions()``,
            ``REMESH_ITERATION``); an option whose parsed value is ``None``
            keeps its default.
        **values: Fields that are not flags of their own (a nested options
            object, the PETSc options).

    Raises:
        InputError: A value out of range, naming its flag.
    """
    cls = type(options)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        value = getattr(args, dest(cls, f.name), None)
        if value is not None and f.name not in values:
            values[f.name] = value
    with _flag_errors(args, cls):
        return dataclasses.replace(options, **values)  # type: ignore[type-var]


# -- the linear solver's flags ---------------------------------------------------------------
def add_krylov_rtol(parser: argparse.ArgumentParser, defaults: ReusePolicy, what: str) -> None:
    """``--krylov-rtol RTOL``: :attr:`qcfem.options.ReusePolicy.rtol` (default ``defaults``')."""
    add_option(
        parser,
        defaults,
        "rtol",
        flag="--krylov-rtol",
        default=None,
        metavar="RTOL",
        help="tolerance of the reuse solver's Krylov method, relative to the identity map's "
        f"residual (default {defaults.rtol:g} for {what}); the residual check of every solve "
        "stays in force",
    )


def add_petsc_option(parser: argparse.ArgumentParser, help: str) -> None:
    """``--petsc-option KEY=VALUE`` (repeatable), for
    :attr:`qcfem.options.SolverOptions.petsc_options` (:func:`petsc_options`)."""
    parser.add_argument(
        "--petsc-option", action="append", default=[], metavar="KEY=VALUE", help=help
    )


def add_out_of_core(parser: argparse.ArgumentParser) -> None:
    """``--out-of-core``: MUMPS keeps its factor on disk
    (:data:`qcfem.lsqc.linear.OUT_OF_CORE_OPTIONS`)."""
    parser.add_argument(
        "--out-of-core",
        action="store_true",
        help="keep the MUMPS factor on disk (in $MUMPS_OOC_TMPDIR, else /tmp) instead of in "
        "memory: a third less peak memory for large meshes, the map about 15%% slower",
    )


def petsc_options(pairs: Sequence[str], out_of_core: bool = False) -> dict[str, object] | None:
    """The PETSc options of ``--petsc-option KEY=VALUE`` pairs and ``--out-of-core``.

    Returns:
        The default MUMPS options updated with the pairs (a leading ``-`` of a
        key dropped, a pair without ``=`` an empty value), or ``None`` when
        neither is given (the solver's defaults).

    Raises:
        InputError: A pair without a key.
    """
    if not pairs and not out_of_core:
        return None
    from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS, OUT_OF_CORE_OPTIONS

    options: dict[str, object] = dict(DEFAULT_PETSC_OPTIONS)
    if out_of_core:
        options.update(OUT_OF_CORE_OPTIONS)
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not key:
            raise InputError(f"--petsc-option {pair!r}: expected KEY=VALUE")
        options[key.lstrip("-")] = value if sep else ""
    return options


def solver_options(args: argparse.Namespace, defaults: SolverOptions) -> SolverOptions:
    """The :class:`~qcfem.options.SolverOptions` of the parsed flags.

    ``--solver``, ``--eps``, ``--krylov-rtol``, ``--petsc-option`` and
    ``--out-of-core``, as far as the command has them; the rest from ``defaults``.

    Raises:
        InputError: A value out of range, naming its flag.
    """
    values: dict[str, Any] = {"reuse": build_options(args, defaults.reuse)}
    pairs = petsc_options(getattr(args, "petsc_option", []), getattr(args, "out_of_core", False))
    if pairs is not None:
        values["petsc_options"] = pairs
    return build_options(args, defaults, **values)
