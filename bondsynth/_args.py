"""The arguments every model command shares (private to the command line)."""

from __future__ import annotations

import argparse

import bondgraph


def model_command(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    """A subcommand taking ``[MODEL]``, ``--json`` and the hidden ``--traceback``."""
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    p.add_argument("model", nargs="?", default=None, metavar="MODEL",
                   help=f"model file or embedded model name (default: {bondgraph.DEFAULT_MODEL})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--traceback", action="store_true", default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS)
    return p
