"""How a design run is tuned: one frozen record of every stage's knobs, each with a default that needs no flag."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from .._validate import OptionError, check_int, check_number
from ..parallel import BACKENDS

__all__ = ["DesignConfig", "SIMULATORS"]

#: Where the verification runs: the system's MuJoCo env when it names one (``"auto"``), or always the analytic model.
SIMULATORS = ("auto", "analytic")


@dataclass(frozen=True)
class DesignConfig:
    """The settings of :func:`~decomp_gym.workflow.design`, stage by stage (docs/design.md explains the defaults).

    Parameters
    ----------
    budget : float
        Wall seconds the whole run may take on this machine (600: ten minutes, the CLI's limit without ``--yes``).
        The stages are planned to fit it by projection; it is a plan, not a deadline. A resumed run may change it.
    max_params : int or None
        Candidates whose policy would have more table entries (``sum_v |U_v| prod num_points[X^_v]``) are dropped.
    top : int
        Candidates from the exhaustive search's certified best (and each GA run's best), besides the Pareto set.
    exhaustive_share : float
        The exhaustive search is used when it is projected to take at most this share of ``budget``; otherwise
        GA runs and an NSGA-II front look for candidates.
    search_share : float
        Share of ``budget`` the GA and NSGA-II runs may take together (at least 5 s).
    ga_seeds : int
        GA runs, seeds ``seed, seed + 1, ...``; one NSGA-II run beside them.
    screen_starts : int
        Seeded starts of the ``err_cl`` screen (docs/spec.md section 7).
    max_solves : int
        Candidates solved at most; fewer when the budget allows fewer.
    starts : int
        Seeded starts of the closed-loop verification of every solved policy and reference.
    seconds : float
        Horizon of each closed-loop run (docs/spec.md section 6: 4 s).
    margin : float
        A decomposition counts as verified when its success rate is at least the joint LQR's minus this
        (0.05: five points, about twice the sampling error of a success rate from 100 starts).
    simulator : {"auto", "analytic"}
        ``"auto"``: the system's MuJoCo env when it names one, else the analytic model; ``"analytic"``: always
        the analytic model (RK4 on ``f``).
    heuristic_share : float
        The system's heuristic tree is solved as a reference when its projected DP takes at most this share of
        what is left for solving; otherwise it is reported as not solved.
    basin_points : int
        Grid points per state of the report's basin slice.
    seed : int
        Seed of every draw: the searches, the screen's and the verification's starts, the DP.
    workers : int or None
        Local processes for the searches, solves and verification (default: all cores).
    backend : {"local", "ray"}
        Where the solves run: local processes, or one Ray task each (``address``).
    address : str or None
        The Ray cluster's address (default: ``$RAY_ADDRESS``, else a local Ray started for the run).
    solver : dict
        :class:`~decomp_gym.synthesis.Settings` overrides for every solve (over the system's
        ``solver_defaults``), e.g. ``{"num_points": 9}`` for a quick run.
    """

    budget: float = 600.0
    max_params: int | None = None
    top: int = 10
    exhaustive_share: float = 0.25
    search_share: float = 0.05
    ga_seeds: int = 3
    screen_starts: int = 64
    max_solves: int = 6
    starts: int = 100
    seconds: float = 4.0
    margin: float = 0.05
    simulator: str = "auto"
    heuristic_share: float = 0.2
    basin_points: int = 15
    seed: int = 0
    workers: int | None = None
    backend: str = "local"
    address: str | None = None
    solver: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("budget", check_number("budget", self.budget, minimum=0, open_minimum=True))
        for name in ("exhaustive_share", "search_share", "heuristic_share"):
            set_(name, check_number(name, getattr(self, name), minimum=0, maximum=1))
        set_("margin", check_number("margin", self.margin, minimum=0, maximum=1))
        set_("seconds", check_number("seconds", self.seconds, minimum=0, open_minimum=True))
        for name, minimum in (
            ("top", 1),
            ("ga_seeds", 0),
            ("screen_starts", 1),
            ("max_solves", 1),
            ("starts", 1),
            ("basin_points", 2),
            ("seed", 0),
        ):
            set_(name, check_int(name, getattr(self, name), minimum=minimum))
        for name in ("max_params", "workers"):
            if getattr(self, name) is not None:
                set_(name, check_int(name, getattr(self, name), minimum=1))
        if self.simulator not in SIMULATORS:
            raise ValueError(f"simulator must be one of {list(SIMULATORS)}, got {self.simulator!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {list(BACKENDS)}, got {self.backend!r}")
        if self.address is not None and (not isinstance(self.address, str) or not self.address):
            raise ValueError(f"address must be a host:port string or None, got {self.address!r}")
        if not isinstance(self.solver, dict):
            raise TypeError(f"solver must be a dict of DP settings, got {type(self.solver).__name__}")
        set_("solver", dict(self.solver))

    @classmethod
    def from_options(cls, **options) -> DesignConfig:
        """The defaults with ``options`` changed; an unknown option raises ``OptionError`` naming the known ones."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise OptionError(f"unknown design options {unknown}; known: {known}")
        return cls(**options)

    def search_seconds(self) -> float:
        """Wall seconds of the GA and NSGA-II runs together."""
        return max(5.0, self.search_share * self.budget)

    def to_dict(self) -> dict:
        """A JSON-ready dict (what ``design.json`` records and a resumed run must match)."""
        return asdict(self)

    def differences(self, other: DesignConfig) -> list[str]:
        """The settings in which ``other`` differs from this one, except where the work runs (workers, backend,
        address), which does not change the result, and the budget, which a resumed run may raise (the stages done
        keep what they decided)."""
        free = {"workers", "backend", "address", "budget"}
        mine, theirs = self.to_dict(), other.to_dict()
        return [k for k in mine if k not in free and not _same(mine[k], theirs[k])]


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b
