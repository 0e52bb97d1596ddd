"""Look up a :class:`ControlProblem` by name, or by ``module:attribute``; register a user's own system."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from functools import partial

from .._echo import echo
from .._validate import OptionError
from .biped_model import biped
from .cartpole_model import cartpole
from .manipulator_model import manipulator
from .problem import ControlProblem
from .quadcopter_model import quadcopter

__all__ = [
    "SYSTEMS",
    "UnregisteredSystemError",
    "available_systems",
    "get_system",
    "register_system",
    "registered_system",
]

#: Registered factories, by name. ``"manipulator"`` is the 4-link arm and accepts ``n_links``.
SYSTEMS: dict[str, Callable[..., ControlProblem]] = {
    "biped": biped,
    "manipulator": manipulator,
    "manipulator2": partial(manipulator, n_links=2),
    "manipulator3": partial(manipulator, n_links=3),
    "manipulator4": partial(manipulator, n_links=4),
    "quadcopter": quadcopter,
    "cartpole": cartpole,
}


class UnregisteredSystemError(ValueError):
    """A file names a system that is not registered; the caller must pass the system itself (a file never imports)."""


def available_systems() -> list[str]:
    """Names accepted by :func:`get_system`, in registry order."""
    return list(SYSTEMS)


def _parameters(factory: Callable[..., ControlProblem]) -> tuple[list[str], list[str], bool] | None:
    """``(options, required, any_keyword)`` of ``factory``: the keywords it takes (less a ``partial``'s fixed ones),
    those without a default, and whether it takes ``**kwargs``; ``None`` when Python cannot inspect it."""
    fixed = factory.keywords if isinstance(factory, partial) else {}
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # a builtin without a signature
        return None
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    options = [k for k, p in params.items() if p.kind in named and k not in fixed]
    required = [
        k for k, p in params.items() if p.default is p.empty and p.kind in (*named, inspect.Parameter.POSITIONAL_ONLY)
    ]
    return options, required, any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def register_system(name: str, factory: Callable[..., ControlProblem], *, replace: bool = False) -> None:
    """Make a system known by ``name`` to :func:`get_system` (and so to every CLI command).

    Parameters
    ----------
    name : str
        The name, without ``":"`` (that marks a ``module:attribute`` reference).
    factory : callable or ControlProblem
        Called with the options of :func:`get_system` (none by default) to build the problem; a
        ``ControlProblem`` itself stands for the factory that returns it.
    replace : bool
        Allow replacing a system registered before under the same name.

    Raises
    ------
    ValueError
        On an empty name, a name with ``":"``, a factory that is not callable, or a name already taken
        (without ``replace``).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a system name must be a non-empty string without ':', got {echo(name)}")
    if isinstance(factory, ControlProblem):
        problem = factory
        factory = lambda: problem  # noqa: E731
    if not callable(factory):
        raise ValueError(
            f"factory of system {echo(name)} must be callable or a ControlProblem, got {type(factory).__name__}"
        )
    if name in SYSTEMS and not replace:
        raise ValueError(f"system {echo(name)} is registered already; pass replace=True to replace it")
    SYSTEMS[name] = factory


def _is_dotted_name(text: str) -> bool:
    return bool(text) and all(part.isidentifier() for part in text.split("."))


def _import_reference(reference: str) -> Callable[..., ControlProblem]:
    """The factory that ``"module:attribute"`` names (a ControlProblem or a callable returning one).

    Both parts must be dotted Python names; a relative module (``.mod``, ``..``) names no module outside a
    package and is refused, as is anything else that is not importable by its absolute name.
    """
    module_name, _, attribute = reference.partition(":")
    rule = "a system reference is module:attribute, both dotted Python names (e.g. mymod:toy or pkg.systems:make)"
    if module_name.startswith("."):
        raise ValueError(f"{rule}; {echo(reference)} names a relative module, which needs a package: use its full name")
    if not _is_dotted_name(module_name) or not _is_dotted_name(attribute):
        raise ValueError(f"{rule}, got {echo(reference)}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is None or not module_name.startswith(exc.name):
            raise  # the module exists but an import inside it failed: show that traceback
        raise ValueError(
            f"cannot import module {echo(module_name)} of system {echo(reference)} (is it on PYTHONPATH?)"
        ) from None
    value = module
    for part in attribute.split("."):
        try:
            value = getattr(value, part)
        except AttributeError:
            raise ValueError(
                f"module {echo(module_name)} has no attribute {echo(attribute)} (system {echo(reference)})"
            ) from None
    if isinstance(value, ControlProblem):
        return lambda: value
    if not callable(value):
        raise ValueError(
            f"{echo(reference)} must be a ControlProblem or a factory returning one, got {type(value).__name__}"
        )
    return value


def _factory(name) -> Callable[..., ControlProblem]:
    """The factory ``name`` stands for: registered, or imported as ``module:attribute``."""
    if isinstance(name, str) and ":" in name and name not in SYSTEMS:
        return _import_reference(name)
    try:
        return SYSTEMS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown system {echo(name)}; known: {available_systems()} (or module:attribute)") from None


def _build(name, factory: Callable[..., ControlProblem], kwargs: dict) -> ControlProblem:
    """``factory(**kwargs)``, after checking that it takes these options and needs no others."""
    parameters = _parameters(factory)
    if parameters is None:
        raise ValueError(
            f"system {echo(name)} is a {type(factory).__name__} whose arguments cannot be inspected; a system must be "
            "a ControlProblem or a factory (a Python function or class) that builds one from keyword options"
        )
    allowed, required, any_keyword = parameters
    unknown = [] if any_keyword else sorted(set(kwargs) - set(allowed))
    if unknown:
        raise OptionError(f"system {echo(name)} does not accept options {unknown}; it accepts {allowed}")
    missing = [k for k in required if k not in kwargs]
    if missing:
        raise ValueError(
            f"system {echo(name)} is a callable that needs the argument(s) {missing}; a system must be a "
            "ControlProblem or a factory that builds one without arguments (or from the options given)"
        )
    problem = factory(**kwargs)
    if not isinstance(problem, ControlProblem):
        raise ValueError(f"system {echo(name)} must build a ControlProblem, got {type(problem).__name__}")
    return problem


def get_system(name: str, **kwargs) -> ControlProblem:
    """Build the control problem registered as ``name``, or the one that ``"module:attribute"`` names.

    This is the resolution for a name a person typed (an argument in Python, a command-line argument):
    ``module:attribute`` imports that module, as ``uvicorn app:app`` does. A name read from a file goes
    through :func:`registered_system` instead, which never imports.

    Parameters
    ----------
    name : str
        One of :func:`available_systems`, or ``"module:attribute"`` (as ``uvicorn app:app``): a
        ``ControlProblem``, or a factory returning one, importable from ``sys.path``.
    **kwargs
        Options of the factory, e.g. ``n_links`` for ``"manipulator"``.

    Returns
    -------
    ControlProblem

    Raises
    ------
    ValueError
        If ``name`` is unknown (the message lists the known names), is not ``module:attribute`` with
        absolute dotted names, cannot be imported, or names something that is not a system: not a
        ``ControlProblem``, a callable that needs arguments, or one that builds something else.
    TypeError
        If an option is not accepted by that system.
    """
    return _build(name, _factory(name), kwargs)


def registered_system(name, where: str = "the file", remedy: str = "pass the system explicitly", **kwargs):
    """The registered system that a file names; never imports anything (files are data, not code).

    Every reader of a result, shard, checkpoint or policy file that takes the system from the file uses
    this, so that a file naming ``"module:attribute"`` (or any name not registered) cannot run code.

    Parameters
    ----------
    name : object
        The name the file holds.
    where : str
        The file, as the message names it (``"policy file p.npz"``).
    remedy : str
        How to give the system instead, as the message says it (``"pass --system SYSTEM"``).
    **kwargs
        Options of the factory, as for :func:`get_system`.

    Returns
    -------
    ControlProblem

    Raises
    ------
    UnregisteredSystemError
        A ``ValueError``: ``name`` is not a registered name. The message names ``where``, the name (cut
        to a bounded length) and the ``remedy``.
    """
    if not isinstance(name, str) or name not in SYSTEMS:
        raise UnregisteredSystemError(
            f"{where} names the system {echo(name)}, which is not registered ({', '.join(available_systems())}); a "
            f"file may name only a registered system, never a module to import: {remedy}"
        )
    return _build(name, SYSTEMS[name], kwargs)
