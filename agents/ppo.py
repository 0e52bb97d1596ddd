"""A MaskablePPO baseline (sb3-contrib) on the splitting MDP :class:`~decomp_gym.envs.decomposition.DecompositionEnv`.

:func:`train_ppo` trains a ``MultiInputPolicy`` on the env (masks from ``env.action_masks()``) with the
env's ``action`` ("flat" or "factored") and ``observation`` ("keys" or "table") options
(:class:`PpoSettings`); with the node table the policy reads it through
:class:`~decomp_gym.agents.table_policy.NodeTableExtractor`. By default it steps ``n_envs=8`` envs
side by side and updates with the risk-seeking policy gradient (:mod:`decomp_gym.agents.risk_seeking`,
``elite=0.25``), which learns from the best quarter of each rollout's episodes (``novelty`` adds a bonus
for trees never scored before to that ranking). It keeps
track of every tree the env reached, and then runs the trained policy once, deterministically with
masks, from the undecomposed system (the policy is deterministic and so is the env, so one episode
is the policy's answer). Every completed split scores one tree through the shared Evaluator, so the
number of env steps bounds the number of fitness evaluations; the Evaluator counts the unique ones.
With ``out``, the model, ``ppo_result.json`` (best trees, curves, episode returns, settings) and
``learning_curve.png`` (:func:`decomp_gym.plots.plot_learning_curve`) are written there.

With ``guide="mcts"`` the same learner is trained by expert iteration instead
(:mod:`decomp_gym.agents.expert_iteration`): MCTS phases whose prior is the policy alternate with MaskablePPO
updates on the search's best paths, and the result counts the search's evaluations.

torch, stable-baselines3 and sb3-contrib are imported only when a function here runs (the ``rl``
extra). The model is saved in SB3's zip format, which holds pickled objects; :func:`load_ppo` therefore
never lets SB3 unpickle it: it checks the SHA-256 manifest that :func:`train_ppo` writes beside the zip
(``ppo_model.manifest.json``, see :func:`write_manifest`), builds a fresh model from the manifest's
settings and reads only the policy's weights with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import collections
import hashlib
import io
import math
import os
import time
import zipfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from decomp_gym import combinatorics
from decomp_gym._echo import echo, echo_path
from decomp_gym._validate import check_int, check_number, is_int
from decomp_gym.datafiles import read_json_file
from decomp_gym.envs.decomposition import ACTIONS, OBSERVATIONS, DecompositionEnv
from decomp_gym.estimate import Estimate, Evaluator
from decomp_gym.io import UnsavedResult, atomic_path, write_json_atomic
from decomp_gym.systems.problem import ControlProblem
from decomp_gym.tree import InputTree

from .common import Progress, ProgressInfo, as_evaluator, in_memory_logger, make_settings
from .result import Budget, CurvePoint, ScoredTree, SearchResult

__all__ = [
    "GUIDES",
    "HEADS",
    "PpoResult",
    "PpoSettings",
    "env_options",
    "load_ppo",
    "manifest_path",
    "policy_tree",
    "train_ppo",
    "write_manifest",
    "MODEL_FILE",
    "RESULT_FILE",
    "CURVE_FILE",
    "MANIFEST_FORMAT",
    "MANIFEST_VERSION",
    "DEFAULT_TIMESTEPS",
    "STALL_ROLLOUTS",
    "STOPS",
]

MODEL_FILE = "ppo_model.zip"
RESULT_FILE = "ppo_result.json"
CURVE_FILE = "learning_curve.png"
MANIFEST_FORMAT = "decomp_gym.ppo_model"
MANIFEST_VERSION = 1
_MAX_MANIFEST_BYTES = 1 << 20
_MAX_WEIGHTS_BYTES = 1 << 30
HEADS = ("plain", "bits", "split")
GUIDES = (None, "mcts")

#: Env steps of a run with neither ``timesteps`` nor a budget.
DEFAULT_TIMESTEPS = 20_000

#: A run bounded by an evaluation budget alone stops once this many rollouts in a row scored no new tree:
#: a policy that has settled may never reach the budget, and nothing else would end the run.
STALL_ROLLOUTS = 100

#: What can stop training (:attr:`PpoResult.stopped_by`): the step limit, the evaluation or time budget,
#: every decomposition of the system scored, :data:`STALL_ROLLOUTS` rollouts without a new tree, Ctrl-C.
STOPS = ("timesteps", "evals", "seconds", "exhausted", "stalled", "interrupted")


@dataclass(frozen=True)
class PpoSettings:
    """Settings of :func:`train_ppo` (SB3's names), one default configuration for every system.

    The defaults (8 envs of 128 steps, so rollouts of 1,024 steps, minibatches of 256, Monte Carlo returns with
    ``gae_lambda=1``, the risk-seeking update on the top quarter of episodes) came from a few runs on the biped
    and the manipulator (``benchmarks/mcts_ppo.py``); ``elite=None, gae_lambda=0.95, n_envs=1, n_steps=256,
    batch_size=64`` is the plain PPO of before, which settles early on a mediocre tree. On the manipulator's
    seed 1 the defaults settle on the two-pair tree ``[pi_{tau_1, tau_2}, pi_{tau_3, tau_4}]``: the trees one
    split further are barely better (0.005 in return) and the optimum is two splits further, so the elite ties
    on that tree and gets no push. ``novelty=0.01`` gets that seed to the optimum but loses two others (biped
    and manipulator seed 2), ``novelty=0.005`` every manipulator seed (README), so it is an option, not the
    default.

    Attributes
    ----------
    timesteps : int or None
        Env steps to train for. ``None`` (the default): :data:`DEFAULT_TIMESTEPS` when :func:`train_ppo` has
        no budget, and no step limit when it has one, so that the budget is what stops training. With both
        a step count and a budget, whichever is reached first stops it (:attr:`PpoResult.stopped_by` says which).
    n_steps, batch_size, n_epochs : int
        Rollout length, minibatch size and epochs per update.
    learning_rate, ent_coef, gae_lambda : float
    gamma : float
        Discount; 1 keeps the return equal to the final tree's score (the reward is potential-based).
    net_arch : tuple of int
        Hidden layers of the policy and value networks.
    threads : int
        torch threads (``torch.set_num_threads``).
    n_envs : int
        Envs stepped side by side (SB3's ``DummyVecEnv``, one process, one shared Evaluator and fitness
        cache); a rollout holds ``n_steps * n_envs`` steps and the policy's forward pass is batched over
        the envs, which amortises its fixed per-call cost.
    elite : float or None
        ``None``: plain PPO (advantages from GAE, normalised). A fraction in (0, 1]: the risk-seeking
        policy gradient of :mod:`decomp_gym.agents.risk_seeking`, which learns only from the episodes
        whose return is in the top ``elite`` fraction of each rollout (it maximises the best trees, not
        the mean one).
    novelty : float
        An exploration bonus for trees never scored before, in units of the return (``score``: 1/25 per
        decade of ``F``, so 0.01 is a quarter of a decade): for the risk-seeking update's ranking only, an
        episode's return counts this much more for every tree it scored that the Evaluator had not scored
        before (:func:`~decomp_gym.agents.risk_seeking.elite_advantages`' ``bonus``). The env's return is
        unchanged, and plain PPO (``elite=None``) ignores it; 0 turns it off.
    head : {"plain", "bits", "split"}
        The policy's action head: ``"plain"`` one logit per choice (SB3's), ``"bits"``
        :class:`~decomp_gym.agents.table_policy.BitmaskLogits` (a bitmask choice scored bit by bit; factored
        action only), or ``"split"`` :class:`~decomp_gym.agents.table_policy.SplitLogits` (a flat split scored
        from its group, states and arrangement; flat action only, and far cheaper on a large action space).
    action : {"flat", "factored"}
        The env's action option: one index per split, or a split in masked sub-steps.
    observation : {"keys", "table"}
        The env's observation option: the key matrices, or the node table (read by ``NodeTableExtractor``).
    guide : {None, "mcts"}
        ``None``: PPO on its own episodes. ``"mcts"``: expert iteration (:mod:`decomp_gym.agents.expert_iteration`):
        MCTS phases whose prior is the policy alternate with PPO updates on the search's best paths; needs
        ``action="flat"`` and the risk-seeking update (``elite``).
    guide_evals : int
        With ``guide="mcts"``: new trees each search phase scores before the next PPO update.
    """

    timesteps: int | None = None
    n_steps: int = 128
    batch_size: int = 256
    n_epochs: int = 4
    learning_rate: float = 3e-4
    ent_coef: float = 0.01
    gae_lambda: float = 1.0
    gamma: float = 1.0
    net_arch: tuple[int, ...] = (128, 128)
    threads: int = 1
    n_envs: int = 8
    elite: float | None = 0.25
    novelty: float = 0.0
    head: str = "plain"
    action: str = "flat"
    observation: str = "keys"
    guide: str | None = None
    guide_evals: int = 256

    def __post_init__(self) -> None:
        for name in ("timesteps", "n_steps", "batch_size", "n_epochs", "threads", "n_envs", "guide_evals"):
            value = getattr(self, name)
            if value is not None or name != "timesteps":
                check_int(f"PpoSettings.{name}", value, minimum=1)
        for name in ("learning_rate", "ent_coef", "gae_lambda", "gamma", "novelty"):
            value = getattr(self, name)
            check_number(f"PpoSettings.{name}", value, minimum=0)
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError(
                f"PpoSettings.gamma must be in (0, 1] and gae_lambda in [0, 1], got {self.gamma}, {self.gae_lambda}"
            )
        if self.elite is not None:
            rule = "None or a fraction in (0, 1]"
            check_number("PpoSettings.elite", self.elite, minimum=0, maximum=1, open_minimum=True, rule=rule)
        if (
            self.head not in HEADS
            or (self.head == "bits" and self.action != "factored")
            or (self.head == "split" and self.action != "flat")
        ):
            raise ValueError(
                f"PpoSettings.head must be one of {list(HEADS)} ('bits' only with action='factored', 'split' only with"
                f" action='flat'), got {self.head!r} with action={self.action!r}"
            )
        arch = tuple(self.net_arch) if isinstance(self.net_arch, (list, tuple)) else ()
        if not arch or any(not is_int(w) or w < 1 for w in arch):
            raise ValueError(f"PpoSettings.net_arch must be positive layer widths, got {self.net_arch!r}")
        object.__setattr__(self, "net_arch", tuple(int(w) for w in arch))
        if self.action not in ACTIONS:
            raise ValueError(f"PpoSettings.action must be one of {list(ACTIONS)}, got {self.action!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"PpoSettings.observation must be one of {list(OBSERVATIONS)}, got {self.observation!r}")
        if self.guide not in GUIDES:
            raise ValueError(f"PpoSettings.guide must be one of {list(GUIDES)}, got {self.guide!r}")
        if self.guide is not None and (self.action != "flat" or self.elite is None):
            raise ValueError(
                f"PpoSettings.guide={self.guide!r} needs action='flat' (the policy ranks every split of a tree) and "
                f"the risk-seeking update (elite a fraction), got action={self.action!r}, elite={self.elite!r}"
            )


@dataclass(frozen=True)
class PpoResult:
    """What :func:`train_ppo` returns.

    Attributes
    ----------
    search : SearchResult
        ``method="ppo"``: the best trees the env reached during training, the best-so-far curve
        (``evals`` = unique evaluations), ``unique``, and the settings (``env_steps``, ``evaluations``
        and ``policy`` among them).
    policy : ScoredTree or None
        The tree the trained policy builds, deterministically with masks; ``None`` if it stopped at
        the undecomposed system (it cannot: stop is illegal there).
    env_steps : int
        Env steps taken in training.
    evaluations : int
        Fitness look-ups in training (one per split step).
    unique : int
        Distinct trees the Evaluator scored for this run: training, then the policy's episode (which
        may add up to ``m - 1`` trees beyond an evaluation budget).
    model_path : str or None
        Where the SB3 zip was saved.
    episode_returns : tuple of float
        The return of every training episode that ended, in order.
    episode_ends : tuple of int
        The training env step at which each of those episodes ended.
    curve_path : str or None
        Where the learning-curve PNG was written.
    stopped_by : str or None
        What ended training, one of :data:`STOPS` (also in ``search.settings``).
    """

    search: SearchResult
    policy: ScoredTree | None
    env_steps: int
    evaluations: int
    unique: int
    model_path: str | None = None
    episode_returns: tuple[float, ...] = ()
    episode_ends: tuple[int, ...] = ()
    curve_path: str | None = None
    stopped_by: str | None = None

    def summary(self) -> dict:
        """JSON-ready figures (what the CLI prints with ``--json``)."""
        out = self.search.summary()
        out.update(
            env_steps=self.env_steps,
            evaluations=self.evaluations,
            model_path=self.model_path,
            policy=None if self.policy is None else self.policy.as_dict(),
            stopped_by=self.stopped_by,
        )
        settings = self.search.settings
        out.update(action=settings.get("action"), observation=settings.get("observation"), curve_path=self.curve_path)
        return out


@dataclass
class _Tracker:
    """Everything the env reached during training (keys of this run only)."""

    evaluator: Evaluator
    budget: Budget | None
    start_unique: int
    trees: int = 0
    """Stop once the Evaluator holds this many trees (every decomposition: an evaluation budget's end); 0: never."""
    stall_steps: int | None = None
    """Stop after this many env steps without a new tree (a run that nothing else bounds)."""
    start_time: float = field(default_factory=time.perf_counter)
    seen: set = field(default_factory=set)
    best: float = math.inf
    curve: list = field(default_factory=list)
    env_steps: int = 0
    evaluations: int = 0
    returns: list = field(default_factory=list)
    ends: list = field(default_factory=list)
    last_new: int = 0
    """The env step at which this run last scored a tree never scored before."""
    unique_seen: int = 0

    @property
    def unique(self) -> int:
        return self.evaluator.unique - self.start_unique

    def observe(self, tree: InputTree | None, fitness: float | None) -> None:
        """One env step; ``tree`` and its ``fitness`` when it was a legal split (a fitness look-up)."""
        self.env_steps += 1
        if tree is None or fitness is None:
            return
        self.evaluations += 1
        self.seen.add(tree.key())
        if self.unique > self.unique_seen:
            self.unique_seen, self.last_new = self.unique, self.env_steps
        if fitness < self.best or not self.curve:
            self.best = min(self.best, fitness)
            self.curve.append(CurvePoint(time.perf_counter() - self.start_time, self.unique, self.best))

    def stop(self) -> str | None:
        """Which of :data:`STOPS` ends training now (the step limit is SB3's), or None to go on."""
        budget = self.budget
        if budget is not None and budget.evals is not None and self.unique >= budget.evals:
            return "evals"
        if budget is not None and budget.seconds is not None:
            if time.perf_counter() - self.start_time >= budget.seconds:
                return "seconds"
        if self.trees and self.evaluator.unique >= self.trees:
            return "exhausted"
        if self.stall_steps is not None and self.env_steps - self.last_new >= self.stall_steps:
            return "stalled"
        return None

    def fraction(self, steps: int | None) -> float:
        """How much of the run is done: the largest share of the step limit and of each budget."""
        done = [0.0 if steps is None else self.env_steps / steps]
        if self.budget is not None and self.budget.evals is not None:
            done.append(self.unique / self.budget.evals)
        if self.budget is not None and self.budget.seconds is not None:
            done.append((time.perf_counter() - self.start_time) / self.budget.seconds)
        return min(1.0, max(done))


class _TrackedEnv(DecompositionEnv):
    """The env, reporting every step to a tracker: completed splits are look-ups; stop, sub-steps, bad actions not."""

    tracker: _Tracker | None = None
    _return: float = 0.0
    novel: collections.deque | None = None  # per step: did it score a tree the Evaluator had not scored before

    def reset(self, *, seed=None, options=None):
        self._return = 0.0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        before = self.evaluator.unique
        out = super().step(action)
        if self.novel is not None:
            self.novel.append(self.evaluator.unique > before)
        if self.tracker is not None:
            scored = out[4]["scored"]
            self.tracker.observe(self.tree if scored else None, out[4]["fitness"] if scored else None)
            self._return += out[1]
            if out[2] or out[3]:
                self.tracker.returns.append(self._return)
                self.tracker.ends.append(self.tracker.env_steps)
        return out


def _import_rl():
    try:
        import torch
        from sb3_contrib import MaskablePPO
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(f"PPO needs the rl extra (torch, stable-baselines3, sb3-contrib): {exc}") from None
    return torch, MaskablePPO, BaseCallback


def policy_tree(model, env: DecompositionEnv) -> tuple[InputTree, Estimate | None, int]:
    """Run ``model`` once, deterministically with masks, from the undecomposed system.

    Returns
    -------
    tree : InputTree
        The final tree.
    estimate : Estimate or None
        Its scores (``None`` for the undecomposed system).
    steps : int
        Steps of the episode.
    """
    obs, _ = env.reset()
    steps, done = 0, False
    while not done:
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        obs, _, terminated, truncated, _ = env.step(int(action))
        steps += 1
        done = terminated or truncated
    return env.tree, env.estimate, steps


def train_ppo(
    target: ControlProblem | Evaluator,
    seed: int = 0,
    *,
    budget: Budget | None = None,
    out: str | os.PathLike | None = None,
    top: int = 10,
    progress: Progress | None = None,
    settings: PpoSettings | None = None,
    **options: Any,
) -> PpoResult:
    """Train MaskablePPO on the splitting MDP of ``target``, then build the policy's tree.

    Parameters
    ----------
    target : ControlProblem or Evaluator
        The system, or an Evaluator whose fitness cache to share.
    seed : int
        Seeds SB3 (torch, numpy) and the env.
    budget : Budget, optional
        Stop training once this many unique evaluations (or seconds) are used; checked after every
        step of the ``n_envs`` envs, so training may score up to ``n_envs - 1`` trees beyond it.
        The policy's episode after training may score up to ``m - 1`` more trees. Without ``timesteps``
        the budget alone stops training; with both, whichever is reached first. An evaluation budget
        also ends once every decomposition is scored (it cannot be reached then), and one that is
        the only limit after :data:`STALL_ROLLOUTS` rollouts that scored no new tree.
        :attr:`PpoResult.stopped_by` says what stopped it.
    out : path, optional
        Folder for ``ppo_model.zip`` (SB3) and ``ppo_result.json`` (written atomically).
    top : int
        How many best trees the result lists.
    progress : callable, optional
        Progress hook (see :mod:`decomp_gym.agents.common`).
    settings : PpoSettings, optional
        Base settings; ``options`` override its fields (an unknown one raises ``TypeError``).

    Returns
    -------
    PpoResult
        On Ctrl-C, the model so far (saved) with ``search.interrupted=True``.

    Raises
    ------
    decomp_gym.io.UnsavedResult
        If training finished but the files could not be written into ``out``: its ``save(folder)``
        writes them elsewhere and its ``result`` is the :class:`PpoResult` (without paths).
    """
    cfg = make_settings(PpoSettings, settings, options)
    check_int("seed", seed, minimum=0)
    if budget is not None and not isinstance(budget, Budget):
        raise TypeError(f"budget must be a Budget, got {type(budget).__name__}")
    torch, MaskablePPO, BaseCallback = _import_rl()
    torch.set_num_threads(cfg.threads)
    evaluator = as_evaluator(target)
    system = evaluator.system
    if cfg.guide is not None:
        return _train_guided(evaluator, seed, budget, out, top, progress, cfg, torch, MaskablePPO)
    total = cfg.timesteps if cfg.timesteps is not None or budget is not None else DEFAULT_TIMESTEPS
    unbounded = total is None and budget.seconds is None  # an evaluation budget alone
    stall = STALL_ROLLOUTS * cfg.n_steps * cfg.n_envs if unbounded else None
    evals = budget is not None and budget.evals is not None  # it cannot be reached once every tree is scored
    trees = combinatorics.count(system.n, system.m) if evals else 0
    tracker = _Tracker(evaluator, budget, evaluator.unique, trees, stall)
    envs = [
        _TrackedEnv(system, evaluator=evaluator, action=cfg.action, observation=cfg.observation)
        for _ in range(cfg.n_envs)
    ]
    for one in envs:
        one.tracker = tracker
        one.novel = collections.deque(maxlen=cfg.n_steps)
    env = envs[0]
    stopped: list[str | None] = [None]

    class _Callback(BaseCallback):
        last = -math.inf

        def _on_step(self) -> bool:
            if progress is not None and (time.perf_counter() - self.last >= 0.1):
                self.last = time.perf_counter()
                elapsed = time.perf_counter() - tracker.start_time
                progress(ProgressInfo(elapsed, tracker.unique, tracker.best, tracker.fraction(total)))
            stopped[0] = tracker.stop()
            return stopped[0] is None

    model = _new_model(MaskablePPO, cfg, _vectorised(envs), system.m, seed=int(seed))
    model.novel_steps = lambda: np.array([list(one.novel) for one in envs], dtype=bool).T
    interrupted = False
    try:
        model.learn(total_timesteps=_NO_STEP_LIMIT if total is None else total, callback=_Callback())
    except KeyboardInterrupt:
        interrupted = True
    stopped_by = "interrupted" if interrupted else (stopped[0] or "timesteps")
    for one in envs:
        one.tracker, one.novel = None, None
    model.novel_steps = None  # it holds the envs, which SB3's save cannot pickle
    seconds = time.perf_counter() - tracker.start_time
    trained = _Trained(tracker.seen, tracker.curve, tracker.best, tracker.env_steps, tracker.evaluations)
    trained.returns, trained.ends, trained.seconds, trained.interrupted = (
        tracker.returns,
        tracker.ends,
        seconds,
        interrupted,
    )
    trained.stopped_by = stopped_by
    return _finish(model, env, evaluator, cfg, int(seed), budget, top, out, trained, lambda: tracker.unique)


@dataclass
class _Trained:
    """What a training run leaves for :func:`_finish`: the trees it reached and its counts."""

    seen: set
    curve: list
    best: float
    env_steps: int
    evaluations: int
    returns: list = field(default_factory=list)
    ends: list = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False
    settings: dict = field(default_factory=dict)
    stopped_by: str | None = None


def _finish(model, env, evaluator, cfg, seed, budget, top, out, trained: _Trained, unique) -> PpoResult:
    """Build the trained policy's tree, the result, and save them into ``out`` (``unique()``: the run's count)."""
    system = evaluator.system
    tree, estimate, _ = policy_tree(model, env)
    policy = None if estimate is None else ScoredTree.of(tree, estimate, system)
    if estimate is not None:
        trained.seen.add(tree.key())
        trained.best = min(trained.best, estimate.fitness)
    count = unique()
    best = sorted(((evaluator.cache[k].fitness, k) for k in trained.seen), key=lambda fk: fk)[:top]
    run_settings = asdict(cfg)
    run_settings["net_arch"] = list(cfg.net_arch)
    run_settings.update(
        budget=None if budget is None else {"seconds": budget.seconds, "evals": budget.evals},
        top=top,
        env_steps=trained.env_steps,
        evaluations=trained.evaluations,
        policy=None if policy is None else policy.as_dict(),
        stopped_by=trained.stopped_by,
        **trained.settings,
    )
    curve = list(trained.curve)
    if curve and curve[-1].evals != count:
        curve.append(CurvePoint(trained.seconds, count, trained.best))
    search = SearchResult(
        method="ppo",
        system=system.name,
        seed=seed,
        seconds=trained.seconds,
        unique=count,
        best=tuple(ScoredTree.of(InputTree.from_key(k), evaluator.cache[k], system) for _, k in best),
        curve=tuple(curve),
        settings=run_settings,
        interrupted=trained.interrupted,
    )

    def save(folder) -> tuple[str, str]:
        """Write the model (with its manifest), the learning curve and the result into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        model_path, curve_path = str(folder / MODEL_FILE), str(folder / CURVE_FILE)
        with atomic_path(model_path, suffix=".zip") as tmp:
            model.save(tmp)
        write_manifest(model_path, system.name, cfg)
        from decomp_gym.plots import plot_learning_curve

        title = f"ppo on {system.name} ({cfg.action} action, {cfg.observation} observation), seed {seed}"
        plot_learning_curve(trained.returns, trained.ends, search.curve, curve_path, title=title)
        extra = {"env_steps": trained.env_steps, "evaluations": trained.evaluations, "model_path": model_path}
        extra.update(curve_path=curve_path, policy=None if policy is None else policy.as_dict())
        extra.update(episode_returns=list(trained.returns), episode_ends=list(trained.ends))
        write_json_atomic(folder / RESULT_FILE, {**search.as_dict(), **extra})
        return model_path, curve_path

    returns, ends = tuple(trained.returns), tuple(trained.ends)

    def result_in(model_path: str | None = None, curve_path: str | None = None) -> PpoResult:
        steps, evaluations = trained.env_steps, trained.evaluations
        stopped_by = trained.stopped_by
        return PpoResult(
            search, policy, steps, evaluations, unique(), model_path, returns, ends, curve_path, stopped_by
        )

    if out is None:
        return result_in()
    try:
        return result_in(*save(out))
    except OSError as exc:  # training is done: let the caller save the model elsewhere
        raise UnsavedResult(exc, save, result_in()) from exc


def _train_guided(evaluator, seed, budget, out, top, progress, cfg, torch, MaskablePPO) -> PpoResult:
    """``train_ppo`` with ``guide="mcts"``: expert iteration (:mod:`decomp_gym.agents.expert_iteration`)."""
    from .expert_iteration import guided_training

    if cfg.timesteps is None and budget is None:
        cfg = replace(cfg, timesteps=DEFAULT_TIMESTEPS)
    system = evaluator.system
    start_unique = evaluator.unique
    envs = [DecompositionEnv(system, evaluator=evaluator, action="flat", observation=cfg.observation)]
    envs += [
        DecompositionEnv(system, evaluator=evaluator, action="flat", observation=cfg.observation)
        for _ in range(cfg.n_envs - 1)
    ]
    model = _new_model(MaskablePPO, cfg, _vectorised(envs), system.m, seed=int(seed))
    guided = guided_training(
        model, evaluator, budget, cfg, seed=int(seed), top=top, progress=progress, settings={}, torch=torch
    )
    result = guided.run.result()
    seen = {b.tree.key() for b in result.best}
    seen |= {node.tree.key() for node in guided.planner.table.values() if node is not guided.planner.root}
    trained = _Trained(seen, list(result.curve), guided.run.best_fitness, guided.env_steps, guided.evaluations)
    trained.returns, trained.ends, trained.seconds = guided.returns, guided.ends, result.seconds
    trained.interrupted, trained.stopped_by = guided.interrupted, guided.stopped_by
    trained.settings = {"updates": guided.updates, "search_nodes": guided.planner.decompositions}
    return _finish(
        model, envs[0], evaluator, cfg, int(seed), budget, top, out, trained, lambda: evaluator.unique - start_unique
    )


_NO_STEP_LIMIT = 2**62
"""The ``total_timesteps`` SB3 gets when a budget alone stops training."""


def _vectorised(envs: list[DecompositionEnv]):
    """SB3's ``DummyVecEnv`` over ``envs`` (each in a ``Monitor``, as SB3 wraps a single env)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([lambda e=e: Monitor(e) for e in envs])


def _new_model(MaskablePPO, cfg: PpoSettings, env, m: int, seed: int | None = None):
    """A fresh MaskablePPO for ``env`` with ``cfg``'s hyper-parameters and network (training and loading alike)."""
    policy = "MultiInputPolicy"
    if cfg.head == "bits":
        from .table_policy import BitmaskPolicy

        policy = BitmaskPolicy
    elif cfg.head == "split":
        from .table_policy import SplitPolicy

        policy = SplitPolicy
    if cfg.elite is not None:
        from .risk_seeking import risk_seeking_class

        model = risk_seeking_class(MaskablePPO)(
            policy, env, normalize_advantage=False, **_model_kwargs(cfg, m, seed, int(env.action_space.n))
        )
        model.elite, model.novelty = cfg.elite, cfg.novelty
    else:
        model = MaskablePPO(policy, env, **_model_kwargs(cfg, m, seed, int(env.action_space.n)))
    model.set_logger(in_memory_logger())
    return model


def _model_kwargs(cfg: PpoSettings, m: int, seed: int | None, actions: int) -> dict:
    return dict(
        learning_rate=cfg.learning_rate,
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        ent_coef=cfg.ent_coef,
        policy_kwargs=_policy_kwargs(cfg, m, actions),
        seed=seed,
        device="cpu",
        verbose=0,
    )


def _policy_kwargs(cfg: PpoSettings, m: int, actions: int) -> dict:
    kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
    if cfg.head == "split":  # the flat action has (2**m - 2) * 2**n * 3 + 1 choices
        kwargs["split_sizes"] = (int(round(math.log2((actions - 1) / (3 * (2**m - 2))))), m)
    if cfg.observation == "table":
        from .table_policy import NodeTableExtractor

        kwargs.update(features_extractor_class=NodeTableExtractor, features_extractor_kwargs={"rows": m})
    return kwargs


def env_options(path: str | os.PathLike) -> dict[str, str]:
    """The env options (``action``, ``observation``) a model was trained with, from ``ppo_result.json`` beside it.

    ``{}`` when there is no result file (a model saved before the options existed: the defaults).
    """
    folder = Path(path)
    folder = folder if folder.is_dir() else folder.parent
    try:
        data = read_json_file(folder / RESULT_FILE, "PPO result file")
    except FileNotFoundError:
        return {}
    settings = data.get("settings") if isinstance(data, dict) else None
    if not isinstance(settings, dict):
        raise ValueError(f"the PPO result file {echo_path(folder / RESULT_FILE)} holds no settings object")
    options = {key: settings[key] for key in ("action", "observation") if key in settings}
    if not all(isinstance(value, str) for value in options.values()):
        raise ValueError(
            f"the PPO result file {echo_path(folder / RESULT_FILE)}: action and observation must be "
            f"strings, got {echo(options)}"
        )
    return options


def manifest_path(model: str | os.PathLike) -> Path:
    """The manifest beside a model zip: ``ppo_model.zip`` -> ``ppo_model.manifest.json``."""
    model = Path(model)
    return model.with_name(model.stem + ".manifest.json")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(model: str | os.PathLike, system: str, settings: PpoSettings) -> Path:
    """Write the manifest of a model zip saved by :func:`train_ppo`: its SHA-256, the system and the settings.

    :func:`load_ppo` loads a zip only when it matches its manifest, and then reads only the policy's
    weights from it; the manifest is what makes a zip "one this project wrote".

    Returns
    -------
    pathlib.Path
        The manifest's path (:func:`manifest_path`).
    """
    settings_dict = asdict(settings)
    settings_dict["net_arch"] = list(settings.net_arch)
    manifest = {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "model": Path(model).name,
        "sha256": _sha256(Path(model)),
        "system": system,
        "settings": settings_dict,
    }
    return write_json_atomic(manifest_path(model), manifest)


def _read_manifest(path: Path) -> dict:
    where = manifest_path(path)
    rule = "load_ppo only loads zips that train_ppo wrote, with the SHA-256 manifest it writes beside them"
    if not where.is_file():
        raise ValueError(
            f"refusing to load {path}: no manifest {where.name} beside it ({rule}; an SB3 zip can run code when "
            "unpickled)"
        )
    if where.stat().st_size > _MAX_MANIFEST_BYTES:
        raise ValueError(f"refusing to load {path}: its manifest {where} is larger than {_MAX_MANIFEST_BYTES} bytes")
    try:
        manifest = read_json_file(where, "manifest")
    except ValueError as exc:
        raise ValueError(f"refusing to load {echo_path(path)}: {exc}") from None
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != MANIFEST_FORMAT
        or manifest.get("version") != MANIFEST_VERSION
    ):
        raise ValueError(
            f"refusing to load {path}: {where} is not a {MANIFEST_FORMAT} manifest of version {MANIFEST_VERSION}"
        )
    if not isinstance(manifest.get("settings"), dict) or not isinstance(manifest.get("sha256"), str):
        raise ValueError(f"refusing to load {path}: its manifest {where} lacks the settings or the SHA-256")
    if _sha256(path) != manifest["sha256"]:
        raise ValueError(
            f"refusing to load {path}: its SHA-256 does not match the manifest {where.name} ({rule}); the file "
            "changed after training"
        )
    return manifest


def _read_weights(path: Path, torch) -> dict:
    """The policy's state dict from the zip's ``policy.pth``, with ``torch.load(weights_only=True)``."""
    try:
        with zipfile.ZipFile(path) as archive:
            info = archive.getinfo("policy.pth")
            if info.file_size > _MAX_WEIGHTS_BYTES:
                raise ValueError(
                    f"refusing to load {path}: policy.pth unpacks to {info.file_size} bytes (limit "
                    f"{_MAX_WEIGHTS_BYTES})"
                )
            raw = archive.read(info)
    except (zipfile.BadZipFile, KeyError, EOFError) as exc:
        raise ValueError(f"{path} is not an SB3 model zip with a policy.pth entry ({exc})") from None
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises UnpicklingError, RuntimeError, ... for a file it refuses
        raise ValueError(
            f"refusing to load {path}: policy.pth is not plain tensor weights (torch.load with weights_only=True: "
            f"{type(exc).__name__})"
        ) from None
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ValueError(f"refusing to load {path}: policy.pth is not a state dict of tensors")
    return state


def load_ppo(
    path: str | os.PathLike,
    target: ControlProblem | Evaluator | str,
    *,
    action: str | None = None,
    observation: str | None = None,
):
    """Load a model saved by :func:`train_ppo` with an env of ``target``.

    The env gets the ``action`` and ``observation`` options given, else those the model was trained with
    (from its manifest), else the defaults.

    Trust boundary: SB3's own loader unpickles parts of the zip, which can run any code the file's
    author chose. This function never calls it. It loads only a zip whose SHA-256 matches the manifest
    :func:`train_ppo` wrote beside it (:func:`write_manifest`), builds a fresh ``MaskablePPO`` from the
    manifest's settings (JSON), and reads only the policy's weights, with ``torch.load(weights_only=True)``,
    which refuses pickled code. Optimizer state and SB3's other pickled attributes are not restored,
    so the model is for prediction (:func:`policy_tree`) or for training afresh from these weights.

    Returns
    -------
    model : sb3_contrib.MaskablePPO
    env : DecompositionEnv

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path``.
    ValueError
        If the manifest is missing or does not match the zip, or the weights are not plain tensors
        that fit the manifest's network.
    """
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no PPO model at {path}")
    manifest = _read_manifest(path)
    torch, MaskablePPO, _ = _import_rl()
    state = _read_weights(path, torch)
    try:
        cfg = PpoSettings(**{k: v for k, v in manifest["settings"].items() if k in PpoSettings.__dataclass_fields__})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"refusing to load {path}: the manifest's settings are invalid ({exc})") from None
    kwargs = {"action": action or cfg.action, "observation": observation or cfg.observation}
    env = (
        DecompositionEnv(target, **kwargs)
        if not isinstance(target, Evaluator)
        else DecompositionEnv(evaluator=target, **kwargs)
    )
    if manifest.get("system") != env.system.name:
        raise ValueError(f"{path} was trained on system {manifest.get('system')!r}, not {env.system.name!r}")
    model = _new_model(MaskablePPO, cfg, env, env.system.m)
    try:
        model.policy.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(
            f"{path}: the weights do not fit the manifest's network ({str(exc).splitlines()[0]})"
        ) from None
    return model, env
