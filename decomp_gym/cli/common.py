"""What the sub-commands share: the user-error type, the parser class, the system and tree readers and the
argparse value types (each rejects bad text with a message naming it), the output-path check run before
any work (:func:`output_path`), the fallback save for a late write failure (:func:`save_or_fallback`) and
SIGTERM handled as Ctrl-C (:func:`sigterm_as_interrupt`)."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from .._echo import ECHO_LIMIT, echo, echo_path, excerpt
from ..datafiles import FileContentError, read_text_file

__all__ = [
    "LONG_WORK_SECONDS",
    "MAX_BYTES",
    "MESSAGE_LIMIT",
    "Parser",
    "add_workers_arguments",
    "add_yes_argument",
    "confirm_dp",
    "confirm_long",
    "duration",
    "fallback_save",
    "unsaved_to_fallback",
    "CliError",
    "add_run_arguments",
    "load_system",
    "option",
    "print_exhaustive",
    "options",
    "positive_float",
    "positive_int",
    "read_text_file",
    "read_tree",
    "read_tree_lines",
    "seed",
    "add_backend_arguments",
    "byte_size",
    "json_text",
    "number_text",
    "one_line",
    "output_path",
    "save_or_fallback",
    "shard",
    "sigterm_as_interrupt",
    "tree_table",
    "workers_used",
]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


#: Sphinx roles and literals, which a --help text may share with the docstrings it follows.
_ROLE = re.compile(r":(?:mod|func|class|meth|attr|data):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def _plain_text(text: str) -> str:
    """``text`` without reStructuredText markup: ``x`` and :func:`~a.x` become x."""
    return _LITERAL.sub(r"\1", _ROLE.sub(lambda m: m.group(1), text))


class Parser(argparse.ArgumentParser):
    """The CLI's parser: a usage error is a :class:`CliError` (one line, exit 2), and help is plain text."""

    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise CliError(message)

    def format_help(self) -> str:  # help may quote reStructuredText markup: show it as plain text
        return _plain_text(super().format_help())


#: A quoted value in a message (argparse's ``invalid choice: '...'``) long enough to be cut: longer than any run of
#: text between two quoted values of a message (so that such a run is never taken for a value).
_LONG_QUOTED = re.compile(r"'([^'\n]{" + str(5 * ECHO_LIMIT) + r",})'")

MESSAGE_LIMIT = 2000
"""Characters of an error line at most: whatever a message echoes, the CLI prints one bounded line."""


def one_line(message: str) -> str:
    """An error message as the CLI prints it: one line, long quoted values cut (:func:`~decomp_gym._echo.echo`),
    and at most :data:`MESSAGE_LIMIT` characters in all.

    Messages of the package cut the values they echo already; this also bounds those it does not build
    (argparse's, the operating system's).
    """
    message = _LONG_QUOTED.sub(lambda m: echo(m.group(1)), message)
    return excerpt(message, MESSAGE_LIMIT)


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
    problem), which is not a decomposition but can be solved and rolled out. A file is read as UTF-8;
    a leading byte-order mark is accepted and ignored, and a file in another encoding is refused naming it.
    """
    from ..tree import InputTree, parse_tree

    if allow_joint and text.strip().lower() in ("joint", "undecomposed"):
        return InputTree.undecomposed(system.n, system.m)
    candidate = Path(text)
    if len(text) < 4096 and not text.lstrip("\ufeff").lstrip().startswith(("[", "{", "pi_", "π")):
        try:
            exists = candidate.exists()
        except (OSError, ValueError):  # a name too long for the file system, a NUL byte, ...: not a file
            exists = False
        if exists:
            try:
                return parse_tree(read_text_file(candidate, "tree file"), system)
            except ValueError as exc:
                if isinstance(exc, FileContentError):
                    raise
                raise ValueError(f"tree file {echo_path(candidate)}: {excerpt(str(exc))}") from None
        raise FileNotFoundError(
            f"tree {echo(text, 80)} is neither a tree (JSON or paper notation) nor an existing file"
        )
    return parse_tree(text, system)


def read_tree_lines(system, path: str | os.PathLike, what: str = "file of trees") -> list:
    """The trees of a JSON-lines file, one per non-blank line (JSON, paper notation or a tree file's name).

    A leading UTF-8 byte-order mark is dropped and blank lines are skipped; an empty file gives ``[]``.

    Raises
    ------
    FileNotFoundError
        ``no {what} at PATH`` when it is not a file.
    ValueError
        One line, ``PATH:LINE: why``, for the first line that is not a tree of ``system``.
    """
    text = read_text_file(path, what)
    trees = []
    for number, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                trees.append(read_tree(system, line.strip()))
            except (ValueError, FileNotFoundError) as exc:
                raise ValueError(f"{echo_path(path)}:{number}: {excerpt(str(exc))}") from None
    return trees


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


_UNITS = {
    "": 1,
    "b": 1,
    "k": 2**10,
    "kb": 10**3,
    "kib": 2**10,
    "m": 2**20,
    "mb": 10**6,
    "mib": 2**20,
    "g": 2**30,
    "gb": 10**9,
    "gib": 2**30,
    "t": 2**40,
    "tb": 10**12,
    "tib": 2**40,
}


#: The largest memory size accepted (2**63 - 1 bytes, 8 EiB): past any machine, and past a 64-bit count.
MAX_BYTES = 2**63 - 1


def byte_size(text: str) -> int:
    """A memory size: bytes, or a number with a unit (``8G``, ``512MiB``, ``2.5GB``; K/M/G/T alone are binary),
    from 1 byte to :data:`MAX_BYTES`."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([a-zA-Z]*)\s*", text)
    unit = match.group(2).lower() if match else None
    if match is None or unit not in _UNITS or float(match.group(1)) * _UNITS[unit] < 1:
        raise argparse.ArgumentTypeError(f"expected a memory size such as 8G, 512M or 2000000000, got {text!r}")
    size = float(match.group(1)) * _UNITS[unit]
    if not size <= MAX_BYTES:  # also an infinity (1e400)
        raise argparse.ArgumentTypeError(f"expected a memory size of at most 8 EiB (2**63 - 1 bytes), got {text!r}")
    return int(size)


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


#: The arguments that several commands share: name -> (flags, ``add_argument`` keywords).
_RUN_ARGUMENTS: dict[str, tuple[tuple[str, ...], dict]] = {
    "system": (("system",), {"help": "registered system name (biped, manipulator, quadcopter, cartpole, ...)"}),
    "seed": (("--seed",), {"type": seed, "default": 0, "help": "random seed (default 0)"}),
    "out": (("--out",), {"default": None, "metavar": "FILE", "help": "write the result as JSON"}),
    "json": (("--json",), {"action": "store_true", "help": "print the result as JSON instead of a table"}),
    "top": (("--top",), {"type": positive_int, "default": None, "help": "how many trees to print"}),
    "option": (
        ("--option", "-o"),
        {"type": option, "action": "append", "metavar": "KEY=VALUE", "help": "a method setting (repeatable)"},
    ),
    "no-progress": (("--no-progress",), {"action": "store_true", "help": "no progress bar on stderr"}),
}


def add_run_arguments(p: argparse.ArgumentParser, *names: str, **changes: dict) -> None:
    """Add the shared arguments ``names`` (of ``system``, ``seed``, ``out``, ``json``, ``top``, ``option``,
    ``no-progress``) to ``p``, in the order given.

    Each has one definition (flags, type, action); ``changes`` replaces keywords per argument, keyed by
    its name with ``_`` for ``-`` (``no_progress={"help": ...}``), e.g. ``top={"default": 5, "help": ...}``.
    """
    unknown = sorted(set(names) - set(_RUN_ARGUMENTS)) + sorted(k for k in changes if k.replace("_", "-") not in names)
    if unknown:
        raise ValueError(f"unknown or unused run arguments {unknown}; known: {list(_RUN_ARGUMENTS)}")
    for name in names:
        flags, keywords = _RUN_ARGUMENTS[name]
        p.add_argument(*flags, **{**keywords, **changes.get(name.replace("-", "_"), {})})


def add_backend_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """``--backend local|ray`` and ``--address``: where ``what`` (one job each) run."""
    p.add_argument(
        "--backend",
        dest="engine",
        choices=["local", "ray"],
        default="local",
        help=f"run the {what} in local processes (default) or as Ray tasks",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address host:port (default: $RAY_ADDRESS, else a local Ray started for the run)",
    )


def add_workers_arguments(p: argparse.ArgumentParser, what: str, default: int | None = None) -> None:
    """``--workers N`` and ``--oversubscribe``: how many processes run ``what`` (:func:`workers_used` caps them)."""
    shown = "all available cores" if default is None else str(default)
    p.add_argument(
        "--workers",
        type=positive_int,
        default=default,
        help=f"worker processes for {what} (default: {shown}); never more than the {what} to run, nor than the "
        "available cores unless --oversubscribe",
    )
    p.add_argument(
        "--oversubscribe",
        action="store_true",
        help="let --workers exceed the available cores (the processes then share them)",
    )


def workers_used(args: argparse.Namespace, work: int, what: str) -> int:
    """The processes a command starts for ``work`` jobs (``what``: "blocks", "trees", ...): ``args.workers`` capped by
    :func:`decomp_gym._workers.pool_size`; a line on stderr says so when the cap lowered what was asked for."""
    from .._workers import available_cores, pool_size

    used = pool_size(args.workers, work, oversubscribe=args.oversubscribe)
    if args.workers is not None and used < args.workers:
        if used == work:
            why = f"there are only {work} {what} to run"
        else:
            why = f"capped at the {available_cores()} available cores; --oversubscribe lifts that cap"
        print(
            f"decomp-gym: {used} worker process(es) for {work:,} {what} (asked for {args.workers}; {why})",
            file=sys.stderr,
        )
    return used


LONG_WORK_SECONDS = 600.0
"""Work a command projects beyond this many seconds (10 minutes) needs ``--yes``; without it the command
refuses with one line naming the projection."""


def add_yes_argument(p: argparse.ArgumentParser, what: str) -> None:
    """``--yes``: run ``what`` even when it is projected to take longer than :data:`LONG_WORK_SECONDS`."""
    p.add_argument(
        "--yes",
        action="store_true",
        help=f"run {what} even when it is projected to take more than {LONG_WORK_SECONDS / 60:.0f} minutes",
    )


def duration(seconds: float) -> str:
    """``seconds`` in words: ``40 s``, ``12 min``, ``3.2 h``, ``5.1 days``, ``2.3e+04 years``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    if seconds < 365 * 86400:
        return f"{seconds / 86400:.1f} days"
    return f"{seconds / (365.25 * 86400):.2g} years"


def confirm_long(seconds: float, what: str, yes: bool, hint: str = "") -> None:
    """Refuse ``what`` (one line, exit 2) when projected beyond :data:`LONG_WORK_SECONDS`, unless ``yes``."""
    if seconds > LONG_WORK_SECONDS and not yes:
        raise CliError(f"{what}: projected {duration(seconds)}; pass --yes to run it{hint}")


def output_path(text: str, kind: str = "file", *, flag: str = "--out") -> Path:
    """Check an output path before any work starts; returns it as a :class:`~pathlib.Path`.

    Parameters
    ----------
    text : str
        The path as given.
    kind : {"file", "dir", "figure"}
        ``"file"``: a file to write (not a folder); ``"dir"``: a folder to write into (made if missing);
        ``"figure"``: a file whose suffix picks matplotlib's format, ``.png`` added when it has none.
    flag : str
        The option's name, for the messages.

    Raises
    ------
    CliError
        If the path is empty or ``-``, the target is a folder (a file for ``"dir"``), an existing part of
        its folder is not a folder, or the nearest existing folder is not writable. For a file, also if
        the path exists and is not a regular file (``/dev/null``, a FIFO, a socket) or is a link to an open
        file descriptor (``/dev/stdout``): results are written to a temporary file renamed over the
        target, which would replace it (:func:`decomp_gym.io.output_target`). A symbolic link to a
        regular file is accepted; the file it points to is written. Missing folders are made when the
        result is written.
    """
    from ..io import NotARegularFileError, file_kind, output_target

    if kind not in ("file", "dir", "figure"):
        raise ValueError(f"kind must be 'file', 'dir' or 'figure', got {kind!r}")
    if not text or not text.strip():
        raise CliError(f"{flag} must name a {'folder' if kind == 'dir' else 'file'}, got an empty path")
    if text.strip() == "-":
        raise CliError(
            f"{flag} '-': standard output is not a file that a result can be written to atomically; name a file "
            "(--json prints a result to standard output)"
        )
    path = Path(text)
    shown = echo(str(path))
    try:
        if kind == "dir":
            if path.exists() and not path.is_dir():
                raise CliError(f"{flag} {shown} is {file_kind(path.stat().st_mode)}, not a folder")
            folder = path
        else:
            if path.is_dir():
                raise CliError(f"{flag} {shown} is a folder; name a file inside it")
            output_target(path)
            if kind == "figure" and not path.suffix:
                path = path.with_name(path.name + ".png")
                shown = echo(str(path))
                if path.is_dir():
                    raise CliError(f"{flag} {shown} is a folder; name a file inside it")
            folder = output_target(path).parent
        while not folder.exists():
            if folder.is_symlink():  # a dangling link: makedirs would fail late
                raise CliError(f"{flag} {shown}: {echo(str(folder))} is a broken symbolic link")
            folder = folder.parent
        if not folder.is_dir():
            raise CliError(f"{flag} {shown}: {echo(str(folder))} is a file, not a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise CliError(f"{flag} {shown}: folder {echo(str(folder))} is not writable")
    except NotARegularFileError as exc:
        raise CliError(f"{flag} {exc}") from None
    except OSError as exc:  # a name too long for the file system, a loop of links, ...
        raise CliError(f"{flag} {shown} cannot be used: {exc.strerror or exc}") from None
    return path


def save_or_fallback(
    path: str | os.PathLike,
    write: Callable[[Path], object],
    what: str,
    *,
    replaced: bool | str | os.PathLike | None = None,
) -> Path:
    """``write(path)``; if that fails with ``OSError``, write to a fallback and raise a one-line :class:`CliError`.

    After a successful write over an existing result, ``decomp-gym: replaced FILE`` goes to stderr.
    ``replaced`` says whether it did (by default: whether ``path`` is a file before the write), or names
    the file that was replaced (a folder's main file, e.g. ``DIR/experiment.json``).

    The fallback is ``decomp-gym-<what>-<pid><suffix>`` (a file or a folder, as ``write`` makes) in the
    current folder, or in the system's temporary folder when the current one is not writable; the message
    names it, so that a long computation is not lost to a full disk or a folder removed during the run.
    """
    path = Path(path)
    if replaced is None:
        replaced = path.is_file()
    try:
        write(path)
    except OSError as exc:
        fallback_save(path, write, what, exc)
    if replaced:
        shown = path if isinstance(replaced, bool) else replaced
        print(f"decomp-gym: replaced {shown}", file=sys.stderr)
    return path


def fallback_save(path: str | os.PathLike, write: Callable[[Path], object], what: str, error: OSError):
    """After ``error`` stopped the write of ``path``: ``write`` to a fallback path, then raise :class:`CliError`.

    Always raises; the message names the fallback (see :func:`save_or_fallback`), or says that none could
    be written either. An :class:`~decomp_gym.io.UnsavedResult` is unwrapped to the failure it carries.
    """
    path = Path(path)
    error = getattr(error, "error", error)
    reason = f"{error.strerror or error}"
    slug = re.sub(r"[^A-Za-z0-9_.]+", "-", what).strip("-")
    name = f"decomp-gym-{slug}-{os.getpid()}{''.join(path.suffixes[-1:])}"
    for folder in (Path.cwd(), Path(tempfile.gettempdir())):
        fallback = folder / name
        try:
            write(fallback)
        except OSError:
            continue
        raise CliError(f"could not write {str(path)!r} ({reason}); the {what} is saved in {str(fallback)!r} instead")
    raise CliError(
        f"could not write {str(path)!r} ({reason}), nor a fallback copy in {str(Path.cwd())!r} or "
        f"{tempfile.gettempdir()!r}"
    )


def unsaved_to_fallback(path: str | os.PathLike, what: str, run: Callable, *args, **kwargs):
    """``run(*args, **kwargs)``, whose result files go to ``path``; if it raises :class:`~decomp_gym.io.UnsavedResult`
    (the work is done but its files could not be written), the result goes to a fallback (:func:`fallback_save`)."""
    from ..io import UnsavedResult

    try:
        return run(*args, **kwargs)
    except UnsavedResult as exc:
        fallback_save(path, exc.save, what, exc)


class _Signalled:
    """Which signal stopped the command (``signum`` is None while none did)."""

    signum: int | None = None


def _in_numba(frame) -> bool:
    """Whether ``frame`` is numba's own Python code, run inside a compiled call (e.g. its unpickling of globals)."""
    return frame is not None and f"{os.sep}numba{os.sep}" in frame.f_code.co_filename


@contextmanager
def sigterm_as_interrupt() -> Iterator[_Signalled]:
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` as Ctrl-C does, so long commands save and stop.

    A batch scheduler's time limit sends SIGTERM; every command that keeps its results on Ctrl-C keeps
    them on SIGTERM too. The yielded object's ``signum`` tells which signal came (the CLI then exits
    with 143 = 128 + SIGTERM instead of 130). Off the main thread (where Python cannot set handlers),
    nothing changes.

    A signal that lands in numba's own Python code, which a compiled function calls back into, is
    delivered again 20 ms later: raised there, the ``KeyboardInterrupt`` would come out of the compiled
    call as a ``SystemError`` ("returned a result with an exception set") and skip every save.
    """
    seen = _Signalled()
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def handler(signum, frame):
        if _in_numba(frame):
            threading.Timer(0.02, os.kill, (os.getpid(), signum)).start()
            return
        if signum == signal.SIGTERM:
            seen.signum = signum
        raise KeyboardInterrupt

    wanted = [signal.SIGTERM] + [signal.SIGINT] * (signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    previous = {sig: signal.signal(sig, handler) for sig in wanted}  # an ignored SIGINT (nohup, &) stays ignored
    try:
        yield seen
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def number_text(value) -> str:
    """A figure for a table: 4 significant digits, ``inf`` for an infinity (or the string ``"inf"`` of a JSON file)."""
    return "inf" if value == "inf" or (isinstance(value, float) and math.isinf(value)) else f"{value:.4g}"


def tree_table(trees) -> list[str]:
    """The lines of a ranked table of :class:`~decomp_gym.estimate.ScoredTree`: ``#, F, err_lqr, F_comp``, notation.

    An ``err_lqr`` within its numerical floor reads ``0 (exact)``, explained in a last line.
    """
    from ..estimate.display import EXACT, FLOOR_NOTE

    lines = [f"{'#':>3}  {'F':>10}  {'err_lqr':>10}  {'F_comp':>10}  decomposition"]
    exact = False
    for rank, t in enumerate(trees, 1):
        exact |= t.estimate.exact
        err = EXACT if t.estimate.exact else number_text(t.err_lqr)
        figures = f"{number_text(t.fitness):>10}  {err:>10}  {number_text(t.f_comp):>10}"
        lines.append(f"{rank:>3}  {figures}  {t.notation}")
    return lines + ([FLOOR_NOTE] if exact else [])


def json_text(value, **kwargs) -> str:
    """``json.dumps`` for ``--json`` output: always valid JSON.

    NaN and infinities (which ``json.dumps`` would print as the invalid ``NaN``/``Infinity``) are written
    as the strings ``"nan"``, ``"inf"`` and ``"-inf"`` (:func:`~decomp_gym.fileformat.json_value`).
    """
    from ..fileformat import json_value

    return json.dumps(json_value(value), allow_nan=False, **kwargs)


def confirm_dp(args, system, trees, options: dict, workers: int = 1) -> None:
    """Refuse a DP projected beyond the CLI's threshold without ``--yes`` (the CPU backend only)."""
    from ..synthesis import Settings
    from ..synthesis.time_model import projected_dp_seconds

    settings = Settings.for_system(system, **options)
    for tree in trees:  # what cannot fit is refused first, whatever --yes says
        settings.solver.check_memory(system, tree.solve_order, settings)
    if settings.array_backend == "torch":
        return  # an accelerator's speed is not modelled
    seconds = sum(projected_dp_seconds(system, tree, settings) for tree in trees) / max(1, workers)
    what = f"the DP of {len(trees)} trees" if len(trees) > 1 else "the DP"
    confirm_long(seconds, f"{what} on {system.name}", args.yes, " (or coarsen it: --num-points, --max-node-points)")


def print_exhaustive(system, result, as_json: bool) -> None:
    """Print an exhaustive result (``exhaustive``, ``merge``): its state and top trees, or its JSON."""
    from ..estimate.display import EXACT, FLOOR_NOTE

    if as_json:
        print(json_text(result.as_dict()))
        return
    if not result.complete:
        state = f"INTERRUPTED after {result.count:,} of {result.total:,} trees; best so far"
    elif result.shard is not None:
        state = f"shard {result.shard[0]}/{result.shard[1]} done; its best (merge all {result.shard[1]} parts for the certified optimum)"
    else:
        state = "certified optimum"
    print(f"{system.name}: {result.count:,} trees in {result.seconds:.1f} s ({result.unstable:,} unstable); {state}:")
    for rank, item in enumerate(result.top, 1):
        e = item.estimate
        err = EXACT if e.exact else ("inf" if math.isinf(e.err_lqr) else f"{e.err_lqr:.4g}")
        print(f"{rank:3d}. F = {e.fitness:.4e}  err = {err}  F_comp = {e.f_comp:.3e}  {item.tree.notation(system)}")
    if any(item.estimate.exact for item in result.top):
        print(FLOOR_NOTE)
    print(f"Pareto set over (F_err, F_comp): {len(result.pareto)} trees")
