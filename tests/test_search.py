"""Search agents (GA, random, NSGA-II), their shared contract, the experiment runner and the CLI.

Truth comes from brute force: every tree of the cart-pole (44) and of the 3-link manipulator (10,512)
is scored, and searches share that Evaluator. A search's result does not depend on what the shared
cache held (its budget counts the trees it looked at), so this only makes the tests fast.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading

import numpy as np
import pytest
from conftest import check_drawn_png

from decomp_gym import cli
from decomp_gym.agents import (
    METHODS,
    Budget,
    GASettings,
    NSGA2Settings,
    ParetoArchive,
    ProgressInfo,
    SearchResult,
    best_fitness,
    ga_search,
    nsga2_search,
    random_search,
)
from decomp_gym.agents.experiment import load_optima, run_experiment, time_to_best
from decomp_gym.cli.search import add_experiment_parser, add_search_parser
from decomp_gym.combinatorics import enumerate_all
from decomp_gym.estimate import Evaluator
from decomp_gym.systems import get_system

HIT = 1 + 1e-9


class Truth:
    """Every tree of a system, scored."""

    def __init__(self, name: str) -> None:
        self.system = get_system(name)
        self.evaluator = Evaluator(self.system)
        self.trees = list(enumerate_all(self.system.n, self.system.m))
        self.estimates = self.evaluator.evaluate(self.trees)
        self.f_opt = min(e.fitness for e in self.estimates)
        archive = ParetoArchive()
        archive.add(self.trees, self.estimates)
        self.front = [e for _, e in archive.front()]


@pytest.fixture(scope="module")
def cartpole() -> Truth:
    return Truth("cartpole")


@pytest.fixture(scope="module")
def arm3() -> Truth:
    return Truth("manipulator3")


def _comparable(result: SearchResult):
    """Everything but wall-clock times."""
    return (
        result.method,
        result.system,
        result.seed,
        result.unique,
        result.best,
        [(p.evals, p.best_fitness) for p in result.curve],
        {k: v for k, v in result.settings.items()},
        result.interrupted,
    )


# ---- finding the optimum ---------------------------------------------------------------------------


def test_cartpole_ga_and_random_find_the_optimum(cartpole):
    assert len(cartpole.trees) == 44
    ga = ga_search(cartpole.evaluator, Budget(evals=30), seed=0, population=10)
    rnd = random_search(cartpole.evaluator, Budget(evals=30), seed=0, batch=10)
    for result in (ga, rnd):
        assert result.unique == 30
        assert result.best[0].fitness <= cartpole.f_opt * HIT


def test_manipulator3_ga_and_random_find_the_optimum(arm3):
    assert len(arm3.trees) == 10512
    ga = ga_search(arm3.evaluator, Budget(evals=1500), seed=0)
    assert ga.unique == 1500
    assert ga.best[0].fitness <= arm3.f_opt * HIT
    assert ga.best[0].fitness == best_fitness(ga)
    # The optimum is one tree among 10,512: uniform sampling needs about half the space.
    rnd = random_search(arm3.evaluator, Budget(evals=6000), seed=0)
    assert rnd.best[0].fitness <= arm3.f_opt * HIT


def test_ga_beats_random_on_the_biped():
    evaluator = Evaluator(get_system("biped"))
    ga = [ga_search(evaluator, Budget(evals=1000), seed=s).best[0].fitness for s in range(3)]
    rnd = [random_search(evaluator, Budget(evals=1000), seed=s).best[0].fitness for s in range(3)]
    assert np.median(ga) < np.median(rnd)


# ---- NSGA-II -------------------------------------------------------------------------------------


def _dominates(a, b) -> bool:
    return a[0] <= b[0] and a[1] <= b[1] and (a[0] < b[0] or a[1] < b[1])


def test_nsga2_front_is_non_dominated_and_holds_the_extreme_points(arm3):
    result = nsga2_search(arm3.evaluator, Budget(evals=2000), seed=0, population=100)
    points = [(b.fitness / b.f_comp, b.f_comp) for b in result.best]
    assert len(points) >= 2
    assert not any(_dominates(p, q) for p in points for q in points)
    assert [p[0] for p in points] == sorted(p[0] for p in points)  # sorted by F_err
    lo = min(arm3.front, key=lambda e: (e.f_err, e.f_comp))
    hi = min(arm3.front, key=lambda e: (e.f_comp, e.f_err))
    for extreme in (lo, hi):
        assert any(
            math.isclose(p[0], extreme.f_err, rel_tol=1e-9) and math.isclose(p[1], extreme.f_comp, rel_tol=1e-9)
            for p in points
        ), extreme
    # The best-by-F tree scored lies on the front.
    assert best_fitness(result) == result.curve[-1].best_fitness


def test_pareto_archive_matches_brute_force():
    class E:
        def __init__(self, f_err, f_comp):
            self.f_err, self.f_comp = f_err, f_comp

    class T:
        def __init__(self, k):
            self.k = k

        def key(self):
            return self.k.to_bytes(4, "big")

    rng = np.random.default_rng(0)
    pts = rng.integers(0, 6, size=(300, 2)).astype(float)  # many ties
    archive = ParetoArchive()
    for start in range(0, 300, 37):
        chunk = range(start, min(start + 37, 300))
        archive.add([T(i) for i in chunk], [E(*pts[i]) for i in chunk])
    got = sorted(t.k for t, _ in archive.front())
    want = sorted(i for i in range(300) if not any(_dominates(pts[j], pts[i]) for j in range(300)))
    assert got == want


# ---- the contract --------------------------------------------------------------------------------


@pytest.mark.parametrize("method", sorted(METHODS))
def test_same_seed_same_result_whatever_the_cache_held(method, arm3):
    search = METHODS[method]
    fresh = search(arm3.system, Budget(evals=250), seed=7)
    again = search(arm3.system, Budget(evals=250), seed=7)
    shared = search(arm3.evaluator, Budget(evals=250), seed=7)
    assert _comparable(fresh) == _comparable(again) == _comparable(shared)
    assert fresh.unique == 250
    other = search(arm3.evaluator, Budget(evals=250), seed=8)
    assert _comparable(other) != _comparable(fresh)


def test_result_fields_curve_and_progress(arm3):
    calls: list[ProgressInfo] = []
    result = ga_search(arm3.evaluator, Budget(evals=700), seed=1, top=4, progress=calls.append)
    assert result.method == "ga" and result.system == "manipulator3" and result.seed == 1
    assert len(result.best) == 4
    assert [b.fitness for b in result.best] == sorted(b.fitness for b in result.best)
    assert len({b.tree for b in result.best}) == 4
    assert result.settings["budget"] == {"seconds": None, "evals": 700}
    assert result.settings["population"] == 200 and result.settings["tournament"] == GASettings().tournament
    fits = [p.best_fitness for p in result.curve]
    assert fits == sorted(fits, reverse=True)
    assert result.curve[-1].evals == 700 and result.curve[-1].best_fitness == result.best[0].fitness
    assert 0 <= time_to_best(result) <= result.seconds
    assert calls and calls[-1].done and calls[-1].fraction == 1.0
    assert all(0 <= c.fraction <= 1 for c in calls)


def test_search_stops_when_the_space_is_exhausted(cartpole):
    for search in (ga_search, random_search, nsga2_search):
        result = search(
            cartpole.evaluator,
            Budget(evals=10_000),
            seed=0,
            **({"population": 20} if search is not random_search else {}),
        )
        assert result.unique == 44
        assert result.best[0].fitness <= cartpole.f_opt * HIT or search is nsga2_search
        assert best_fitness(result) <= cartpole.f_opt * HIT


def test_time_budget_is_respected(arm3):
    # No upper bound on the time (a loaded machine may take longer per batch): the search must not stop
    # before its budget, and it stops on the budget, not by interruption.
    result = random_search(arm3.evaluator, Budget(seconds=0.5), seed=0)
    assert result.seconds >= 0.5 and result.unique > 0 and not result.interrupted


def test_settings_are_validated():
    system = get_system("cartpole")
    with pytest.raises(TypeError, match="no option"):
        ga_search(system, Budget(evals=5), populaton=10)
    with pytest.raises(TypeError, match="no option"):
        nsga2_search(system, Budget(evals=5), crossover=True)
    with pytest.raises(TypeError):
        random_search(system, Budget(evals=5), settings=GASettings())
    with pytest.raises(ValueError):
        GASettings(elite_fraction=1.0)
    with pytest.raises(ValueError):
        NSGA2Settings(population=1)
    with pytest.raises(ValueError):
        Budget()
    with pytest.raises(ValueError):
        ga_search(system, Budget(evals=5), seed=-1)
    with pytest.raises(TypeError):
        ga_search("cartpole", Budget(evals=5))


def test_results_file_round_trip_and_corruption(tmp_path, cartpole):
    result = nsga2_search(cartpole.evaluator, Budget(evals=30), seed=2, population=10)
    path = result.save(tmp_path / "r.json")
    assert SearchResult.load(path) == result
    text = path.read_text()
    (tmp_path / "cut.json").write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match="not a valid search result"):
        SearchResult.load(tmp_path / "cut.json")
    (tmp_path / "junk.json").write_bytes(b"\x00\xffnot json")
    with pytest.raises(ValueError):
        SearchResult.load(tmp_path / "junk.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError):
        SearchResult.load(tmp_path / "list.json")
    data = json.loads(text)
    del data["best"][0]["fitness"]
    (tmp_path / "field.json").write_text(json.dumps(data))
    with pytest.raises(ValueError):
        SearchResult.load(tmp_path / "field.json")
    with pytest.raises(FileNotFoundError):
        SearchResult.load(tmp_path / "missing.json")


@contextlib.contextmanager
def _ctrl_c_after(seconds: float):
    """Send this process SIGINT after ``seconds``, with Python's handler installed meanwhile: a runner
    started in the background inherits SIGINT as ignored, and Ctrl-C must reach Python here."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    done = threading.Event()

    def interrupt() -> None:
        # again every 2 s: a KeyboardInterrupt raised inside a finalizer (an old tqdm bar's __del__) is
        # swallowed as "unraisable", and the run under test never sees it
        if not done.wait(seconds):
            os.kill(os.getpid(), signal.SIGINT)
            while not done.wait(2.0):
                os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=interrupt, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_keeps_the_result(tmp_path):
    with _ctrl_c_after(1.0):
        result = ga_search(get_system("manipulator"), Budget(seconds=60), seed=0)
    assert result.interrupted and result.unique > 0 and result.seconds < 30
    loaded = SearchResult.load(result.save(tmp_path / "r.json"))
    assert loaded.interrupted and loaded.best == result.best


# ---- CLI -----------------------------------------------------------------------------------------


def _main(monkeypatch, argv: list[str]) -> int:
    """``cli.main`` with the search commands wired in if the CLI does not have them yet."""
    build = cli.build_parser

    def wired():
        parser = build()
        action = parser._subparsers._group_actions[0]
        if "search" not in action.choices:
            add_search_parser(action)
            add_experiment_parser(action)
        return parser

    monkeypatch.setattr(cli, "build_parser", wired)
    return cli.main(argv)


def test_cli_search_json_and_out(tmp_path, monkeypatch, capsys):
    out = tmp_path / "res.json"
    assert (
        _main(
            monkeypatch,
            [
                "search",
                "cartpole",
                "--method",
                "ga",
                "--evals",
                "20",
                "--seed",
                "3",
                "--json",
                "--top",
                "2",
                "--out",
                str(out),
                "--no-progress",
                "-o",
                "population=8",
            ],
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["method"] == "ga" and data["seed"] == 3 and data["unique"] == 20 and data["seconds"] > 0
    assert len(data["best"]) == 2 and {"tree", "err_lqr", "f_comp", "fitness"} <= set(data["best"][0])
    assert data["best"][0]["tree"].startswith("[pi_{")
    saved = json.loads(out.read_text())
    assert saved["curve"] and saved["best"][0] == data["best"][0]
    assert SearchResult.load(out).unique == 20


def test_cli_search_table(monkeypatch, capsys):
    assert (
        _main(
            monkeypatch,
            ["search", "cartpole", "--method", "nsga2", "--evals", "20", "--no-progress", "-o", "population=8"],
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "Pareto front" in text and "pi_{" in text


@pytest.mark.parametrize(
    "argv",
    [
        ["search", "nosuchrobot", "--evals", "5"],
        ["search", "cartpole", "--evals", "0"],
        ["search", "cartpole", "--seconds", "-1"],
        ["search", "cartpole", "--seconds", "nan"],
        ["search", "cartpole", "--seed", "x"],
        ["search", "cartpole", "--method", "annealing", "--evals", "5"],
        ["search", "cartpole", "--evals", "5", "-o", "nosuch=1"],
        ["search", "cartpole", "--evals", "5", "-o", "population=-4"],
        ["experiment", "--systems", "cartpole", "--runs", "0"],
        ["experiment", "--systems", "cartpole", "--methods", "nope", "--evals", "5"],
    ],
)
def test_cli_bad_input_exits_2(argv, monkeypatch, capsys):
    assert _main(monkeypatch, argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("decomp-gym: error:")


def test_cli_ctrl_c_saves_the_result(tmp_path, monkeypatch, capsys):
    out = tmp_path / "res.json"
    # The 4-link arm: a random search could exhaust manipulator3's 10,512 trees before the interrupt.
    with _ctrl_c_after(1.5):
        code = _main(
            monkeypatch,
            ["search", "manipulator", "--method", "random", "--seconds", "60", "--out", str(out), "--no-progress"],
        )
    assert code == 130
    result = SearchResult.load(out)
    assert result.interrupted and result.unique > 0
    assert "interrupted" in capsys.readouterr().err


def test_cli_knows_mcts_when_registered(monkeypatch, capsys):
    if "mcts" not in METHODS:
        pytest.skip("no MCTS registered")
    assert (
        _main(monkeypatch, ["search", "cartpole", "--method", "mcts", "--evals", "10", "--json", "--no-progress"]) == 0
    )
    assert json.loads(capsys.readouterr().out)["method"] == "mcts"


# ---- experiment ----------------------------------------------------------------------------------


def test_experiment_runs_in_parallel_and_writes_the_table(tmp_path, cartpole):
    optima = tmp_path / "optima.json"
    optima.write_text(json.dumps({"cartpole": cartpole.f_opt, "cartpole_tree": "ignored"}))
    seen = []
    experiment = run_experiment(
        ["cartpole"],
        ["ga", "random"],
        runs=2,
        evals=40,
        optima=optima,
        out=tmp_path / "exp",
        workers=2,
        options={"ga": {"population": 10}},
        on_run=lambda spec, result: seen.append(spec.name),
    )
    assert sorted(seen) == ["cartpole-ga-seed0", "cartpole-ga-seed1", "cartpole-random-seed0", "cartpole-random-seed1"]
    assert [(r.system, r.method, r.runs) for r in experiment.rows] == [("cartpole", "ga", 2), ("cartpole", "random", 2)]
    for row in experiment.rows:
        assert row.unique == (40.0, 0.0)
        assert row.regret is not None and row.regret[0] >= 1 - 1e-9
        assert 0 <= row.hit_share <= 1
        assert row.fitness[0] >= cartpole.f_opt * (1 - 1e-9)
    ga_row = experiment.rows[0]
    assert ga_row.hit_share == 1.0  # the GA with 40 of 44 trees
    folder = tmp_path / "exp"
    data = json.loads((folder / "experiment.json").read_text())
    assert len(data["runs"]) == 4 and data["optima"] == {"cartpole": cartpole.f_opt}
    assert "| cartpole | ga | 2 |" in (folder / "table.md").read_text()
    check_drawn_png(folder / "curves.png")
    for name in seen:
        assert SearchResult.load(folder / "runs" / f"{name}.json").unique == 40
    # Runs in worker processes give what they give in this one.
    inline = run_experiment(
        ["cartpole"], ["ga", "random"], runs=2, evals=40, workers=1, options={"ga": {"population": 10}}
    )
    assert [_comparable(r) for _, r in inline.runs] == [_comparable(r) for _, r in experiment.runs]


def test_load_optima_errors(tmp_path):
    assert load_optima({"biped": 1e-8}) == {"biped": 1e-8}
    assert load_optima({"biped": {"fitness": 2e-8}}) == {"biped": 2e-8}
    with pytest.raises(FileNotFoundError):
        load_optima(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError):
        load_optima(tmp_path / "bad.json")
    with pytest.raises(ValueError):
        load_optima({"biped": -1})
    with pytest.raises(ValueError):
        load_optima([1, 2])


def test_experiment_ctrl_c_keeps_finished_and_running_runs(tmp_path):
    with _ctrl_c_after(2.5):
        experiment = run_experiment(["manipulator"], ["random"], runs=3, seconds=60, workers=2, out=tmp_path)
    assert experiment.interrupted
    assert len(experiment.runs) == 2 and all(r.interrupted and r.unique > 0 for _, r in experiment.runs)
    assert experiment.rows[0].runs == 2 and experiment.rows[0].interrupted == 2
    assert json.loads((tmp_path / "experiment.json").read_text())["interrupted"] is True
