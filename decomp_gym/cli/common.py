"""What the sub-commands share: the user-error type, the parser class, the system and tree readers and the
argparse value types (each rejects bad text with a message naming it)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise CliError(message)


def load_system(name: str):
    """The registered system called ``name`` (errors list the known names)."""
    from ..systems import get_system

    return get_system(name)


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
