"""Values and sizes that must be refused with a ValueError/TypeError naming them (the CLI: one line, exit 2),
instead of being truncated, ignored, or ending in a MemoryError or a traceback (issue 17, items 6-8)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from decomp_gym import cli
from decomp_gym._memory import InsufficientMemory, check_memory
from decomp_gym.systems import get_system
from decomp_gym.tree import Node, parse_tree

CARTPOLE = get_system("cartpole")


def _cli(args, capsys) -> tuple[int, str, str]:
    code = cli.main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _one_line(err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("decomp-gym: error:"), err
    for word in words:
        assert word in lines[0], err


# ---- values ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [0.7, 1.0, True, "0"])
def test_node_indices_must_be_integers(bad):
    with pytest.raises(TypeError, match="integers"):
        Node((bad,))
    assert Node((np.int64(1),), (0,)).inputs == (1,)


@pytest.mark.parametrize("dt", [math.inf, math.nan, 0.0])
def test_control_problem_dt_must_be_finite_and_positive(dt):
    with pytest.raises(ValueError, match="dt"):
        dataclasses.replace(CARTPOLE, dt=dt)


def test_exhaustive_workers_zero_is_refused(capsys):
    from decomp_gym.exhaustive_search import exhaustive

    with pytest.raises(ValueError, match="workers"):
        exhaustive(CARTPOLE, workers=0)
    code, _, err = _cli(["exhaustive", "cartpole", "--workers", "0", "--quiet"], capsys)
    assert code == 2 and "positive integer" in err


@pytest.mark.parametrize(
    ("args", "word"), [(["--gtol", "inf"], "gtol"), (["--device", "cuda"], "--array-backend torch")]
)
def test_solve_refuses_meaningless_settings(capsys, tmp_path, args, word):
    code, _, err = _cli(
        ["solve", "cartpole", "joint", "--num-points", "5", "--quiet", "--out", str(tmp_path / "p.npz"), *args], capsys
    )
    assert code == 2
    _one_line(err, word)
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.parametrize("value", ["numpy", "torch", "ray"])
def test_solve_names_array_backend_for_its_old_backend_flag(capsys, tmp_path, value):
    out = tmp_path / "p.npz"
    code, _, err = _cli(["solve", "cartpole", "joint", "--backend", value, "--quiet", "--out", str(out)], capsys)
    assert code == 2 and not out.exists()
    _one_line(err, "--array-backend numpy|torch")


def test_solve_array_backend_sets_the_settings_array_backend():
    from decomp_gym import cli
    from decomp_gym.cli.synthesis import solve_options

    args = cli.build_parser().parse_args(["solve", "cartpole", "joint", "--array-backend", "torch", "--device", "cpu"])
    assert solve_options(args, CARTPOLE)["array_backend"] == "torch" and args.array_backend == "torch"


def test_nan_initial_state_is_refused(capsys):
    from decomp_gym.closedloop import lqr_policy, simulate

    with pytest.raises(ValueError, match="finite"):
        simulate(lqr_policy(CARTPOLE), np.array([[0.0, math.nan, 0.0, 0.0]]), CARTPOLE)
    code, out, err = _cli(
        ["rollout", "cartpole", "--policy", "lqr", "--analytic", "--state", "0", "nan", "0", "0", "--json"], capsys
    )
    assert code == 2 and "NaN" not in out
    _one_line(err, "finite")


def test_complex_env_action_is_refused():
    from decomp_gym.envs import CartpoleEnv

    env = CartpoleEnv()
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="real"):
            env.step(np.array([1.0 + 2.0j, 0.0]))
    finally:
        env.close()


# ---- search results: strict types ------------------------------------------------------------------


@pytest.fixture
def result_file(tmp_path):
    from decomp_gym.agents.result import CurvePoint, SearchResult
    from decomp_gym.estimate import Estimate, ScoredTree

    cartpole = get_system("cartpole")
    tree = parse_tree("[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", cartpole)
    best = ScoredTree.of(tree, Estimate(0.1, 0.5, 0.1, 0.05), cartpole)
    result = SearchResult("ga", "cartpole", 3, 1.5, 12, (best,), (CurvePoint(0.1, 1, 0.05),), {"population": 8}, False)
    path = tmp_path / "r.json"
    result.save(path)
    return path


def test_a_saved_result_loads(result_file):
    from decomp_gym.agents.result import SearchResult

    loaded = SearchResult.load(result_file)
    assert loaded.seed == 3 and loaded.interrupted is False and loaded.best[0].tree_json[0]["inputs"] == ["F"]


def _set_best(field, value):
    def change(data):
        data["best"][0][field] = value

    return change


MUTATIONS = {
    "interrupted a string": lambda data: data.update(interrupted="false"),
    "seed a float": lambda data: data.update(seed=1.7),
    "seed a bool": lambda data: data.update(seed=True),
    "unique a string": lambda data: data.update(unique="12"),
    "tree_json a string": _set_best("tree_json", "[]"),
    "fitness NaN": _set_best("fitness", math.nan),
    "fitness a string": _set_best("fitness", "0.05"),
    "f_err a string": _set_best("f_err", "0.1"),
    "tree_json of another system": _set_best("tree_json", [{"inputs": ["T"], "states": ["z"], "children": []}]),
    "state names not a list": lambda data: data.update(state_names="x"),
    "best an object": lambda data: data.update(best={"a": 1}),
    "settings a list": lambda data: data.update(settings=[1]),
    "curve point a list": lambda data: data.update(curve=[[0.1, 1, 0.05]]),
    "missing method": lambda data: data.pop("method"),
}


@pytest.mark.parametrize("case", sorted(MUTATIONS))
def test_result_load_checks_types_strictly(result_file, case):
    from decomp_gym.agents.result import SearchResult

    data = json.loads(result_file.read_text())
    MUTATIONS[case](data)
    result_file.write_text(
        json.dumps(data)
    )  # json writes NaN as the (invalid JSON) literal NaN, as a careless writer would
    with pytest.raises(ValueError, match="not a valid search result"):
        SearchResult.load(result_file)


def test_result_load_refuses_deep_nesting(tmp_path):
    from decomp_gym.agents.result import SearchResult

    path = tmp_path / "deep.json"
    path.write_text("[" * 50_000 + "]" * 50_000)
    with pytest.raises(ValueError, match="not a valid search result"):
        SearchResult.load(path)


# ---- memory and size guards ------------------------------------------------------------------------


def test_check_memory_names_the_need_the_supply_and_the_setting():
    check_memory(10, "a small thing", "make it smaller", available=100)
    with pytest.raises(
        InsufficientMemory,
        match=r"a huge thing needs about 1\.0 GiB of memory, but 1\.0 MiB is available; lower --size",
    ):
        check_memory(2**30, "a huge thing", "lower --size", available=2**20)
    assert issubclass(InsufficientMemory, ValueError)


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["rollout", "cartpole", "--policy", "lqr", "--analytic", "--seconds", "1e9"], "--seconds"),
        (["rollout", "cartpole", "--policy", "lqr", "--analytic", "--seconds", "inf"], "finite"),
        (["basin", "cartpole", "--policy", "lqr", "--slice", "x", "theta", "--points", "100000"], "--points"),
        (["basin", "cartpole", "--policy", "lqr", "--samples", "100000000000"], "--samples"),
    ],
)
def test_oversized_work_is_refused_before_allocating(capsys, args, word):
    code, _, err = _cli(args, capsys)
    assert code == 2
    _one_line(err, word)


def test_one_insufficient_memory_and_unknown_memory_lets_a_solve_run(monkeypatch):
    from decomp_gym import synthesis
    from decomp_gym.synthesis import Settings, semi_lagrangian
    from decomp_gym.tree import InputTree

    assert synthesis.InsufficientMemory is InsufficientMemory  # the DP's refusal is the one every check raises
    nodes = InputTree.undecomposed(CARTPOLE.n, CARTPOLE.m).solve_order
    settings = Settings.for_system(CARTPOLE, num_points=5)
    with pytest.raises(InsufficientMemory, match=r"needs .* \(\d+ bytes\), but the available memory is 1000 B"):
        semi_lagrangian.check_memory(CARTPOLE, nodes, settings, available=1000)
    monkeypatch.setattr(semi_lagrangian, "available_bytes", lambda: None)  # a platform that does not say
    semi_lagrangian.check_memory(CARTPOLE, nodes, settings)


def test_exhaustive_of_a_system_too_large_for_memory_is_refused(linear_problem):
    from decomp_gym.exhaustive_search import exhaustive, task_bytes

    n, m = 14, 6
    big = linear_problem(n, m, name="big")
    assert task_bytes(n, m) > 2**40  # 6**14 labelings of 14 states: terabytes
    with pytest.raises(InsufficientMemory, match="exhaustive search of big.*fewer workers"):
        exhaustive(big, workers=1)


# ---- one line where a traceback was ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["estimate", "cartpole", "y" * 300], "neither a tree"),  # errno 36 from Path.is_file before
        (["show", "cartpole", "[" * 30_000 + "]" * 30_000], "nests too deeply"),
        (["render", "cartpole", "--width", "100000", "--height", "100000", "--out", "{tmp}/f.png"], "width"),
        (["render", "cartpole", "--state", "[" * 30_000, "--out", "{tmp}/f.png"], "--state"),
        (
            (
                "experiment --systems cartpole --methods random --runs 1 --evals 2 "
                "--optima {tmp} --out {tmp}/e --no-progress"
            ).split(),
            "folder",
        ),
        # issue 25: an OverflowError traceback, a message without "seed", and a traceback from env.reset(seed=-1)
        (["solve", "cartpole", "joint", "--max-memory", "1e400"], "at most 8 EiB"),
        (["solve", "cartpole", "joint", "--seed", "-1"], "argument --seed: expected a non-negative integer seed"),
        (["rollout", "cartpole", "--policy", "lqr", "--seed", "-1"], "argument --seed: expected a non-negative"),
        (["basin", "cartpole", "--policy", "lqr", "--seed", "-1"], "argument --seed: expected a non-negative"),
        (["render", "cartpole", "--seed", "-1", "--out", "{tmp}/f.png"], "argument --seed: expected a non-negative"),
        (["solve-batch", "cartpole", "{tmp}", "--out", "{tmp}/p", "--seed", "-1"], "argument --seed"),
        (["solve", "cartpole", "joint", "--workers", "0"], "argument --workers: expected a positive integer"),
    ],
)
def test_bad_arguments_are_one_line(capsys, tmp_path, args, word):
    code, _, err = _cli([a.replace("{tmp}", str(tmp_path)) for a in args], capsys)
    assert code == 2
    _one_line(err, word)


def test_a_tree_file_with_a_utf8_bom_is_accepted(capsys, tmp_path):
    path = tmp_path / "tree.json"
    path.write_text(
        '[{"inputs": ["F"], "states": ["x", "dx"]}, {"inputs": ["tau"], "states": ["theta", "dtheta"]}]',
        encoding="utf-8-sig",
    )
    assert path.read_bytes().startswith(b"\xef\xbb\xbf")
    code, out, err = _cli(["estimate", "cartpole", str(path), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["tree"] == "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"


def test_count_refuses_a_number_too_long_to_print(capsys):
    code, _, err = _cli(["count", "100000000", "2"], capsys)
    assert code == 2
    _one_line(err, "digits")
    assert _cli(["count", "10", "4"], capsys)[1].strip() == "121645676"


# ---- a missing or broken MuJoCo --------------------------------------------------------------------


@pytest.fixture
def broken_mujoco(monkeypatch):
    """Making any env fails as a MuJoCo whose shared library cannot be loaded does."""
    import gymnasium

    def make(*args, **kwargs):
        raise ImportError("libmujoco.so.3: cannot open shared object file")

    monkeypatch.setattr(gymnasium, "make", make)


@pytest.mark.parametrize(
    "args, instead",
    [
        (["rollout", "cartpole", "--policy", "lqr", "--seconds", "0.1"], "--analytic"),
        (["basin", "cartpole", "--policy", "lqr", "--env", "--samples", "2", "--seconds", "0.1"], "drop --env"),
    ],
)
def test_a_broken_mujoco_is_a_one_line_error_not_a_fallback(broken_mujoco, capsys, args, instead):
    code, out, err = _cli(args, capsys)
    assert code == 2 and out == ""
    _one_line(err, "cannot make cartpole's env", "libmujoco.so.3", 'pip install "mujoco>=3.1"', instead)


def test_render_and_a_mujoco_true_error_without_mujoco_are_one_line_errors(broken_mujoco, capsys, tmp_path):
    frame = tmp_path / "frame.png"
    code, out, err = _cli(["render", "cartpole", "--out", str(frame)], capsys)
    assert code == 2 and out == "" and not frame.exists()
    _one_line(err, "cannot make cartpole's env", "libmujoco.so.3", 'pip install "mujoco>=3.1"')
    assert err.strip().endswith("a core dependency of decomp_gym)")  # rendering has no analytic way around
    joint = tmp_path / "joint.npz"
    assert (
        cli.main(["solve", "cartpole", "joint", "--num-points", "5", "--max-iter", "2", "--quiet", "--out", str(joint)])
        == 0
    )
    capsys.readouterr()
    code, out, err = _cli(
        ["true-error", "cartpole", "--optimal", str(joint), "--policy", "lqr", "--closed-loop"], capsys
    )
    assert code == 2 and out == ""
    _one_line(err, "cannot make cartpole's env", 'pip install "mujoco>=3.1"', "--analytic")


def test_analytic_runs_without_mujoco(broken_mujoco, capsys):
    code, out, err = _cli(
        ["rollout", "cartpole", "--policy", "lqr", "--analytic", "--seconds", "0.1", "--json"], capsys
    )
    assert code == 0 and json.loads(out)["simulator"] == "analytic", err


# ---- integers through _validate --------------------------------------------------------------------


def test_true_is_no_count_anywhere():
    from decomp_gym.agents import Budget
    from decomp_gym.closedloop import lqr_policy
    from decomp_gym.closedloop.basins import basin
    from decomp_gym.estimate.closed_loop import draw_starts
    from decomp_gym.exhaustive_search import exhaustive
    from decomp_gym.synthesis import Settings

    with pytest.raises(ValueError, match="top must be a positive integer, got True"):
        exhaustive(CARTPOLE, top=True)
    with pytest.raises(ValueError, match="budget evals must be a positive integer, got True"):
        Budget(evals=True)
    with pytest.raises(ValueError, match="samples must be a positive integer, got True"):
        basin(lqr_policy(CARTPOLE), CARTPOLE, samples=True)
    with pytest.raises(ValueError, match="the number of starts must be a positive integer, got True"):
        draw_starts(CARTPOLE, True)
    with pytest.raises(ValueError, match="max_memory must be an integer >= 1, or None, got True"):
        Settings.for_system(CARTPOLE, max_memory=True)
    assert (
        Budget(evals=3.0).evals == 3.0
        and Settings.for_system(CARTPOLE, max_node_points=4.0).solver.max_node_points == 4
    )  # as before
