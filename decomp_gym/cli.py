"""The ``decomp-gym`` command: one entry point with sub-commands."""

from __future__ import annotations

import argparse
import sys

from . import combinatorics


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise CliError(message)


def _cmd_count(args: argparse.Namespace) -> int:
    print(combinatorics.count(args.n, args.m))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = _Parser(prog="decomp-gym", description="Policy decomposition: count, estimate, search, solve and check decompositions.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("count", help="print N(n, m), the number of decompositions", description="Print N(n, m) exactly.\n\nexample: decomp-gym count 10 4", formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("n", type=int, help="number of states")
    p.add_argument("m", type=int, help="number of inputs")
    p.set_defaults(handler=_cmd_count)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; user errors print one line on stderr and return 2."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.handler(args) or 0)
    except (CliError, ValueError, TypeError, FileNotFoundError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"decomp-gym: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("decomp-gym: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
