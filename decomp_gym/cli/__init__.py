"""The ``decomp-gym`` command: one entry point with sub-commands, one module per command group."""

from __future__ import annotations

import argparse
import os
import sys

from .common import CliError, Parser, load_system, one_line, read_tree, sigterm_as_interrupt

__all__ = ["CliError", "build_parser", "load_system", "main", "read_tree"]

_Parser = Parser  # the name tests build their sub-parsers with


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    from .. import __version__

    parser = Parser(
        prog="decomp-gym", description="Policy decomposition: count, estimate, search, solve and check decompositions."
    )
    parser.add_argument("--version", action="version", version=f"decomp-gym {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    from .cluster import add_merge_parser, add_solve_batch_parser
    from .design import add_design_parser
    from .estimate import add_estimate_parsers
    from .filter import add_filter_parsers
    from .render import add_render_parser
    from .reproduce import add_reproduce_parser
    from .rl import add_train_ppo_parser
    from .search import add_experiment_parser, add_search_parser
    from .show import add_show_parser
    from .synthesis import add_basin_parser, add_rollout_parser, add_solve_parser, add_true_error_parser

    for add in (
        add_estimate_parsers,
        add_search_parser,
        add_experiment_parser,
        add_train_ppo_parser,
        add_solve_parser,
        add_solve_batch_parser,
        add_merge_parser,
        add_rollout_parser,
        add_basin_parser,
        add_true_error_parser,
        add_render_parser,
        add_show_parser,
        add_reproduce_parser,
        add_filter_parsers,
        add_design_parser,
    ):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; user errors and failed writes print one line on stderr and return 2.

    User errors are ``CliError`` (argparse's too), ``ValueError`` (bad values; an unknown option is an
    ``OptionError``, also a ``ValueError``) and ``OSError`` (missing or unwritable files). Any other exception
    is a bug and keeps its traceback. Ctrl-C and SIGTERM stop a long command, which keeps what it found; the
    exit status is then 130 (SIGINT) or 143 (SIGTERM).
    """
    with sigterm_as_interrupt() as stopped:
        code = _main(argv)
    return 143 if code == 130 and stopped.signum is not None else code


def _main(argv: list[str] | None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")  # figures go to files; never open a window
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.handler(args) or 0)
    except BrokenPipeError:  # output piped into head or similar (an OSError: before the clause below)
        sys.stderr.close()
        return 0
    except (CliError, ValueError, OSError) as exc:  # bad input or an unusable file; anything else is a bug: traceback
        print(f"decomp-gym: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("decomp-gym: interrupted", file=sys.stderr)
        return 130
    except MemoryError as exc:  # what no estimate caught: still one line
        print(
            f"decomp-gym: error: out of memory ({exc or 'MemoryError'}); use smaller sizes (grid points, samples, "
            "seconds)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
