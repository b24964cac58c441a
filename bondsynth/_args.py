"""The arguments every model command shares, and how ``MODEL`` is read (private to the CLI).

``MODEL`` is a model file, the name of an embedded model, or — for ``check``
only — a directory of model files. :func:`load_model` refuses a directory
with one line (``DIR: is a directory; ...``) before :func:`bondgraph.load_model`
would read it as an embedded model's name; :func:`error_lines` formats an
error as the ``error: ...`` lines every command prints on stderr.

Examples
--------
>>> is_directory("."), is_directory("mass_spring_damper"), is_directory(None)
(True, False, False)
>>> from bondgraph import ModelError
>>> error_lines(ModelError("m.toml: table [model]:\\n  name 'x y' is not an identifier"))
["error: m.toml: table [model]: name 'x y' is not an identifier"]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import bondgraph
from bondgraph import BondGraph, BondGraphError, ModelError, ValidationError

__all__ = ["model_command", "is_directory", "load_model", "error_lines", "positive_int"]


def positive_int(text: str) -> int:
    """argparse type of a count: an integer >= 1 (a usage error otherwise, exit status 2).

    >>> positive_int("3")
    3
    >>> positive_int("0")
    Traceback (most recent call last):
    argparse.ArgumentTypeError: expected an integer >= 1, got '0'
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def model_command(subparsers, name: str, help_text: str, *,
                  directory: bool = False) -> argparse.ArgumentParser:
    """A subcommand taking ``[MODEL]``, ``--json`` and the hidden ``--traceback``.

    ``directory``: the command also takes a directory of model files as ``MODEL``.
    """
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    what = "model file, directory of model files" if directory else "model file"
    p.add_argument("model", nargs="?", default=None, metavar="MODEL",
                   help=f"{what} or embedded model name (default: {bondgraph.DEFAULT_MODEL})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--traceback", action="store_true", default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS)
    return p


def is_directory(model: str | Path | None) -> bool:
    """Whether ``MODEL`` names a directory rather than a file or an embedded model.

    A directory whose name is also an embedded model's (and has no path
    separator) is read as the embedded model, as :func:`bondgraph.load_model` does.
    """
    if model is None or not Path(model).is_dir():
        return False
    text = str(model)
    return "/" in text or "\\" in text or text not in bondgraph.embedded_models()


def load_model(model: str | Path | None) -> BondGraph:
    """:func:`bondgraph.load_model`, with a one-line refusal of a directory.

    Raises
    ------
    ModelError
        ``model`` is a directory (see :func:`is_directory`), or as
        :func:`bondgraph.load_model`.
    """
    if is_directory(model):
        raise ModelError(f"{model}: is a directory; expected a model file (.toml) or an "
                         f"embedded model name", source=str(model), where="file")
    return bondgraph.load_model(model)


def error_lines(exc: BondGraphError) -> list[str]:
    """The ``error: ...`` lines of an error: one per problem, each on one line."""
    if isinstance(exc, ValidationError):
        return [f"error: {line}" for line in exc.lines()]
    return [f"error: {' '.join(str(exc).split())}"]
