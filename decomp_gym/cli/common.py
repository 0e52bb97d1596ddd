"""What the sub-commands share: the user-error type, the parser class, the system and tree readers and the
argparse value types (each rejects bad text with a message naming it)."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from pathlib import Path

__all__ = ["CliError", "load_system", "option", "options", "positive_float", "positive_int", "read_tree", "seed"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


#: Sphinx roles and literals in the module docstrings that the --help texts are cut from.
_ROLE = re.compile(r":(?:mod|func|class|meth|attr|data):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str) -> str:
    """``text`` without reStructuredText markup: ``x`` and :func:`~a.x` become x."""
    return _LITERAL.sub(r"\1", _ROLE.sub(lambda m: m.group(1), text))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise CliError(message)

    def format_help(self) -> str:  # the descriptions come from docstrings: show them as plain text
        return plain_text(super().format_help())


def load_system(name: str, **options):
    """The system that a command names: a registered name, or ``module:attribute``.

    ``module:attribute`` is a ``ControlProblem`` or a factory returning one, importable from ``PYTHONPATH``
    or the working folder (as ``uvicorn app:app``). Errors list the known names.
    """
    from ..systems import get_system

    if ":" in name and os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())  # the console script's sys.path lacks the working folder
    return get_system(name, **options)


def read_tree(system, text: str, *, allow_joint: bool = False):
    """A tree from JSON text, a JSON file, or the paper's notation.

    With ``allow_joint``, ``"joint"`` or ``"undecomposed"`` stands for the single-group tree (the joint
    problem), which is not a decomposition but can be solved and rolled out.
    """
    from ..tree import InputTree, parse_tree

    if allow_joint and text.strip().lower() in ("joint", "undecomposed"):
        return InputTree.undecomposed(system.n, system.m)
    candidate = Path(text)
    if len(text) < 4096 and not text.lstrip().startswith(("[", "{", "pi_", "π")):
        if candidate.is_file():
            return parse_tree(candidate.read_text(), system)
        raise FileNotFoundError(f"tree {text!r} is neither a tree (JSON or paper notation) nor an existing file")
    return parse_tree(text, system)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


_UNITS = {"": 1, "b": 1, "k": 2**10, "kb": 10**3, "kib": 2**10, "m": 2**20, "mb": 10**6, "mib": 2**20,
          "g": 2**30, "gb": 10**9, "gib": 2**30, "t": 2**40, "tb": 10**12, "tib": 2**40}


def byte_size(text: str) -> int:
    """A memory size: bytes, or a number with a unit (``8G``, ``512MiB``, ``2.5GB``; K/M/G/T alone are binary)."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([a-zA-Z]*)\s*", text)
    unit = match.group(2).lower() if match else None
    if match is None or unit not in _UNITS or float(match.group(1)) * _UNITS[unit] < 1:
        raise argparse.ArgumentTypeError(f"expected a memory size such as 8G, 512M or 2000000000, got {text!r}")
    return int(float(match.group(1)) * _UNITS[unit])


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer seed, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer seed, got {text!r}")
    return value


def option(text: str) -> tuple[str, object]:
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


def options(pairs) -> dict:
    return dict(pairs or [])


def shard(text: str) -> tuple[int, int]:
    """``i/k`` -> ``(i, k)`` with ``1 <= i <= k``."""
    i, sep, k = text.partition("/")
    if not sep or not i.strip().isdigit() or not k.strip().isdigit() or not 1 <= int(i) <= int(k):
        raise argparse.ArgumentTypeError(f"expected i/k with 1 <= i <= k (e.g. 3/8), got {text!r}")
    return int(i), int(k)


def add_backend_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """``--backend local|ray`` and ``--address``: where ``what`` (one job each) run."""
    p.add_argument("--backend", dest="engine", choices=["local", "ray"], default="local", help=f"run the {what} in local processes (default) or as Ray tasks")
    p.add_argument("--address", default=None, help="Ray cluster address host:port (default: $RAY_ADDRESS, else a local Ray started for the run)")
