"""``design`` end to end (issue 27): a toy registered here, whose decompositions differ clearly in closed loop,
and the cart-pole in MuJoCo. The choice is checked against an independent re-roll of every candidate from other
seeded starts; resume, interruption, ``module:attribute`` and the CLI's refusals are checked on the same toy."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import check_drawn_png

from decomp_gym import cli
from decomp_gym.closedloop import sample_states, simulate
from decomp_gym.synthesis import DecomposedPolicy
from decomp_gym.systems import SYSTEMS, register_system
from decomp_gym.tree import parse_tree
from decomp_gym.workflow import DesignConfig, DesignInterrupted, design

ROOT = Path(__file__).resolve().parents[1]

#: The toy's source, also written out as a module for the ``module:attribute`` test.
TOY_SOURCE = '''
import numpy as np
from decomp_gym.systems import ControlProblem

COUPLING = 10.0


class CoupledIntegrators:
    """p'' = a, q'' = b + COUPLING p: the second input must see p, or its sub-problem fights the coupling."""

    def __call__(self, x, u):
        return np.stack([x[..., 1], u[..., 0], x[..., 3], u[..., 1] + COUPLING * x[..., 0]], axis=-1)


def toy():
    return ControlProblem(
        name="toy_design",
        state_names=("p", "v", "q", "w"),
        input_names=("a", "b"),
        dynamics=CoupledIntegrators(),
        goal=np.zeros(4),
        u0=np.zeros(2),
        Q=np.diag([1.0, 0.1, 1.0, 0.1]),
        R=np.diag([0.01, 0.01]),
        gamma=0.999,
        dt=1e-2,
        limits=[[-1, 1], [-2, 2], [-1, 1], [-2, 2]],
        state_bounds=[[-0.5, 0.5]] * 4,
        lims=[[-8, 8]] * 2,
        num_points=[5, 5, 5, 5],
        num_action_samples=[4, 4],
        max_iter=10,
        max_policy_iter=5,
        heuristic="[pi_{a}(p, v), pi_{b}(q, w)]",
    )
'''
_scope: dict = {}
exec(compile(TOY_SOURCE, "toy_design", "exec"), _scope)
CoupledIntegrators, toy = _scope["CoupledIntegrators"], _scope["toy"]
CoupledIntegrators.__module__ = __name__  # pickled by reference to this module
toy.__module__ = __name__

#: A quick run: six candidates from the exhaustive search's best and Pareto set, eight solves at most.
QUICK = dict(top=6, max_solves=8, starts=60, budget=240.0, workers=1)


@pytest.fixture
def registered():
    before = dict(SYSTEMS)
    register_system("toy_design", toy, replace=True)
    yield toy()
    SYSTEMS.clear()
    SYSTEMS.update(before)


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("design") / "toy"
    lines: list[str] = []
    result = design(toy(), out, progress=lines.append, **QUICK)
    return result, lines


def _flown(result):
    return [row for row in result.document["candidates"] if row["closed_loop"] is not None]


def test_config_rejects_bad_values():
    for bad in (dict(budget=-1), dict(margin=2), dict(starts=0), dict(simulator="gazebo"), dict(backend="slurm")):
        with pytest.raises(ValueError):
            DesignConfig(**bad)
    with pytest.raises(TypeError, match="unknown design options"):
        DesignConfig.from_options(budgets=3)
    with pytest.raises(ValueError, match="address"):
        design(toy(), "unused", budget=10, address="h:1")  # an address needs the Ray backend


@pytest.mark.slow
def test_toy_design_runs_end_to_end_and_reads_back(toy_run):
    result, lines = toy_run
    assert result.complete and result.verified
    doc = json.loads((result.folder / "design.json").read_text())
    assert doc["format"] == "decomp_gym.design" and doc["version"] == 1
    assert doc["simulator"] == "analytic" and doc["env_id"] is None  # the toy names no env
    assert set(doc["stages"]) == {"candidates", "budget", "screen", "solve", "verify", "choose"}
    assert doc["stages"]["candidates"]["method"] == "exhaustive" and doc["stages"]["candidates"]["certified"]
    flown = _flown(result)
    assert len(flown) == len(doc["stages"]["solve"]["jobs"]) - 1  # the heuristic is a reference, not a candidate
    chosen = doc["chosen"]
    assert sum(row["chosen"] for row in doc["candidates"]) == 1 and chosen["closed_loop"]["starts"] == 60
    for row in flown:
        assert row["measured_dp_seconds"] > 0 and row["projected_dp_seconds"] > 0 and row["err_cl"] is not None
    # the chosen policy file is the chosen candidate's, loadable without the registry and by the CLI
    system = toy()
    policy = DecomposedPolicy.load(result.policy_path, system)
    same = DecomposedPolicy.load(result.folder / chosen["policy"], system)
    assert policy.tree == parse_tree(chosen["tree_json"], system)
    assert [s.policy.tobytes() for s in policy.solutions] == [s.policy.tobytes() for s in same.solutions]
    refs = doc["references"]
    assert set(refs) == {"joint LQR", "heuristic"}  # the toy's heuristic is cheap, so it is flown
    assert refs["heuristic"]["mean_cost"] > chosen["closed_loop"]["mean_cost"]  # it ignores the coupling
    report = (result.folder / "report.md").read_text()
    assert "**Verified**" in report and chosen["tree"].replace("|", "\\|") in report
    assert "on the analytic model (RK4 on f): toy_design names no MuJoCo env" in report
    for name in ("tree", "front", "trajectories", "basin", "estimates"):
        assert f"figures/{name}.png" in report
        check_drawn_png(result.folder / "figures" / f"{name}.png")
    assert any(line.startswith("verify") for line in lines) and any(line.startswith("choose:") for line in lines)


@pytest.mark.slow
def test_the_choice_is_the_best_when_every_candidate_is_rerolled_from_other_starts(toy_run):
    result, _ = toy_run
    system = toy()
    X = sample_states(system, 300, np.random.default_rng(2027), "state_bounds")
    rerolled = {}
    for row in _flown(result):
        policy = DecomposedPolicy.load(result.folder / row["policy"], system)
        runs = simulate(policy, X, system, record=False)
        rerolled[row["index"]] = (float(np.mean(runs.success)), float(np.mean(runs.costs)))
    assert len(rerolled) >= 4
    costs = sorted(c for _, c in rerolled.values())
    assert costs[-1] > 1.1 * costs[0]  # the candidates differ, so the test can fail
    best_success = max(s for s, _ in rerolled.values())
    best_cost = min(c for s, c in rerolled.values() if s == best_success)
    success, cost = rerolled[result.chosen["index"]]
    assert success == best_success and cost <= best_cost * 1.002, (result.chosen["index"], rerolled)


@pytest.mark.slow
def test_rank_correlations_are_spearmans_of_the_recorded_figures(toy_run):
    result, _ = toy_run
    doc, flown = result.document, _flown(result)

    def ranks(values):  # mean ranks of ties, from scratch
        values = np.asarray(values, dtype=float)
        order = np.argsort(values, kind="stable")
        r = np.empty(len(values))
        r[order] = np.arange(len(values))
        for v in np.unique(values):
            r[values == v] = r[values == v].mean()
        return r

    cost = [row["closed_loop"]["mean_cost"] for row in flown]
    for name in ("err_lqr", "err_cl", "fitness"):
        x, y = ranks([float(row[name]) for row in flown]), ranks(cost)
        expected = float(np.corrcoef(x, y)[0, 1])
        assert doc["rank_correlation"][name] == pytest.approx(expected, abs=1e-12)
    assert doc["rank_correlation"]["flown"] == len(flown)


@pytest.mark.slow
def test_resume_skips_finished_solves_and_gives_the_uninterrupted_result(tmp_path, toy_run):
    full, _ = toy_run
    out = tmp_path / "resumed"

    def interrupt_after_two(line: str) -> None:
        if line.startswith("solve 2/"):
            raise KeyboardInterrupt

    with pytest.raises(DesignInterrupted) as interrupted:
        design(toy(), out, progress=interrupt_after_two, **QUICK)
    doc = json.loads((out / "design.json").read_text())
    assert doc["interrupted"] and not doc["complete"] and interrupted.value.result.document == doc
    solved = [s["label"] for s in doc["stages"]["solve"]["solved"]]
    assert len(solved) == 2 and "verify" not in doc["stages"]
    files = {j["label"]: out / j["file"] for j in doc["stages"]["solve"]["jobs"] if j["label"] in solved}
    kept = {label: (path.read_bytes(), path.stat().st_mtime_ns) for label, path in files.items()}
    lines: list[str] = []
    result = design(toy(), out, resume=True, progress=lines.append, **QUICK)
    assert result.complete and not result.document["interrupted"]
    for label in solved:
        assert f"solve: {label} was solved before (resumed), skipped" in lines
        assert (files[label].read_bytes(), files[label].stat().st_mtime_ns) == kept[label]
    assert (
        sum(line.startswith("solve ") and "/" in line.split(":")[0] for line in lines)
        == len(doc["stages"]["solve"]["jobs"]) - 2
    )
    # the same seeds everywhere: the resumed design is the uninterrupted one (all but the times)

    def figures(row):
        loop = row["closed_loop"] and {k: v for k, v in row["closed_loop"].items() if k != "seconds"}
        return row["tree"], loop, row["chosen"]

    assert [figures(a) for a in result.document["candidates"]] == [figures(b) for b in full.document["candidates"]]


@pytest.mark.slow
def test_a_resume_with_other_settings_or_another_system_is_refused(tmp_path, toy_run):
    folder = toy_run[0].folder
    with pytest.raises(ValueError, match=r"other settings \(starts\)"):
        design(toy(), folder, resume=True, **{**QUICK, "starts": 61})
    cart = SYSTEMS["cartpole"]()
    with pytest.raises(ValueError, match="holds a design of system 'toy_design'"):
        design(cart, folder, resume=True, **QUICK)
    with pytest.raises(ValueError, match="holds a design already"):
        design(toy(), folder, **QUICK)
    (tmp_path / "design.json").write_text('{"format": "decomp_gym.experiment"}')
    with pytest.raises(ValueError, match="is not a design file"):
        design(toy(), tmp_path, resume=True, **QUICK)


def _cli(args, capsys) -> tuple[int, str, str]:
    code = cli.main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _one_line(code: int, err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("decomp-gym: error:"), err
    for word in words:
        assert word in lines[0], lines[0]


def test_cli_refuses_bad_input_in_one_line_before_any_work(tmp_path, capsys, registered):
    out = tmp_path / "d"
    _one_line(*_cli(["design", "toy_design", "--out", str(out), "--budget", "3600"], capsys)[::2], "projected 60 min")
    _one_line(*_cli(["design", "toy_design", "--out", str(out), "--margin", "3"], capsys)[::2], "margin")
    _one_line(*_cli(["design", "toy_design", "--out", str(out), "--budget", "-5"], capsys)[::2], "--budget")
    _one_line(*_cli(["design", "nosuch", "--out", str(out)], capsys)[::2], "unknown system")
    _one_line(*_cli(["design", "toy_design", "--resume", str(out)], capsys)[::2], "no design to resume")
    _one_line(*_cli(["design", "toy_design", "--out", str(out), "--num-points", "3", "4"], capsys)[::2], "--num-points")
    assert not out.exists()  # nothing was made
    (tmp_path / "file").write_text("x")
    _one_line(
        *_cli(["design", "toy_design", "--out", str(tmp_path / "file")], capsys)[::2], "is a regular file, not a folder"
    )
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if not os.access(locked, os.W_OK):  # root can write anywhere
            _one_line(*_cli(["design", "toy_design", "--out", str(locked / "d")], capsys)[::2], "not writable")
            assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


def _module(tmp_path: Path) -> Path:
    (tmp_path / "toymod.py").write_text(textwrap.dedent(TOY_SOURCE))
    return tmp_path


@pytest.mark.slow
def test_cli_module_attribute_sigterm_keeps_the_finished_solves_and_resume_finishes(tmp_path):
    place = _module(tmp_path)
    args = [sys.executable, "-m", "decomp_gym.cli", "design", "toymod:toy", "--budget", "240", "--top", "6"]
    args += ["--starts", "40", "--workers", "1"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(
        [*args, "--out", "d"], cwd=place, env=env, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("solve 1/"):
            proc.send_signal(signal.SIGTERM)
            break
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 143, "".join(seen) + rest
    assert "--resume d" in rest.strip().splitlines()[-1]
    doc = json.loads((place / "d" / "design.json").read_text())
    assert doc["interrupted"] and doc["stages"]["solve"]["solved"]
    for solved in doc["stages"]["solve"]["solved"]:
        job = next(j for j in doc["stages"]["solve"]["jobs"] if j["label"] == solved["label"])
        assert DecomposedPolicy.load(place / "d" / job["file"], toy()).complete
    done = subprocess.run([*args, "--resume", "d"], cwd=place, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "was solved before (resumed), skipped" in done.stderr and "chosen: candidate" in done.stdout
    rollout = subprocess.run(
        [sys.executable, "-m", "decomp_gym.cli", "rollout", "toymod:toy", "--policy", "d/policy.npz", "--json"],
        cwd=place,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rollout.returncode == 0 and json.loads(rollout.stdout)["simulator"] == "analytic", rollout.stderr


@pytest.mark.slow
def test_cartpole_design_flies_in_mujoco(tmp_path, capsys):
    out = tmp_path / "cp"
    args = ["design", "cartpole", "--out", str(out), "--num-points", "9", "--max-iter", "40", "--starts", "12"]
    args += ["--top", "3", "--max-solves", "2", "--screen-starts", "16", "--seconds", "1", "--workers", "1", "--quiet"]
    t0 = time.perf_counter()
    code, stdout, err = _cli(args, capsys)
    assert code == 0, err
    doc = json.loads((out / "design.json").read_text())
    assert doc["simulator"] == "mujoco" and doc["env_id"] == "PolicyDecomp-Cartpole-v0"
    assert doc["references"]["joint LQR"]["simulator"] == "mujoco"
    assert "in the MuJoCo env `PolicyDecomp-Cartpole-v0`" in (out / "report.md").read_text()
    assert "chosen: candidate" in stdout and doc["elapsed"] <= time.perf_counter() - t0 + 1
    code, shown, err = _cli(["show", "cartpole", str(out / "policy.npz")], capsys)
    assert code == 0 and doc["chosen"]["tree"] in shown, err


def test_the_plan_fills_the_workers_and_leaves_time_to_fly_every_policy():
    from decomp_gym.workflow.solve import plan_solves

    projected = {0: 40.0, 1: 30.0, 2: 100.0, 3: 10.0, 4: 10.0}
    plan = plan_solves(
        [2, 0, 1, 3, 4],
        projected,
        5.0,
        allowance=130.0,
        slowdown=1.0,
        lanes=2,
        verify_seconds=10.0,
        max_solves=3,
        heuristic_share=0.2,
    )
    # heuristic (5 s) on lane A; 2 (100 s) on B; 0 (40 s): A = 45, with 3 policies to fly in 2 lanes: 100 + 20 <= 130;
    # 1 (30 s): A = 75, 4 policies: 100 + 20 = 120 <= 130; then max_solves
    assert [j.label for j in plan.jobs] == ["heuristic", "candidate 2", "candidate 0", "candidate 1"]
    assert plan.left_out == ((3, "max_solves (3) reached"), (4, "max_solves (3) reached"))
    tight = plan_solves(
        [2, 0, 3],
        projected,
        None,
        allowance=125.0,
        slowdown=1.0,
        lanes=2,
        verify_seconds=10.0,
        max_solves=5,
        heuristic_share=0.2,
    )
    # 2 alone: 100 + 10 <= 125; 0 too: max(100, 40) + 10 = 110; 3 on lane 0 (50): 100 + 20 = 120 <= 125
    assert [j.index for j in tight.jobs] == [2, 0, 3] and tight.heuristic is None
    slow = plan_solves(
        [2, 0],
        projected,
        50.0,
        allowance=125.0,
        slowdown=2.0,
        lanes=1,
        verify_seconds=10.0,
        max_solves=5,
        heuristic_share=0.2,
    )
    # twice as slow: 2 needs 200 s, 0 needs 80 + 10; the heuristic's 100 s is 80% of the allowance, over 20%
    assert [j.index for j in slow.jobs] == [0] and "not solved" in slow.heuristic
    assert slow.left_out == ((2, "does not fit the time left beside the solves before it"),)


def test_the_choice_is_success_then_cost_then_size():
    from decomp_gym.workflow.choose import choose
    from decomp_gym.workflow.verify import Verification

    def flown(label, success, cost):
        return Verification(label, "analytic", 100, success, cost, 1 - success, 1.0)

    lqr = flown("joint LQR", 0.97, 1.0)
    runs = {"candidate 1": flown("candidate 1", 0.95, 2.0), "candidate 2": flown("candidate 2", 0.93, 1.1)}
    params = {"candidate 1": 500, "candidate 2": 100, "candidate 3": 400}
    choice = choose(runs, params, lqr, margin=0.05)
    assert choice.label == "candidate 1" and choice.verified and "higher success" in choice.reason
    runs["candidate 3"] = flown("candidate 3", 0.95, 2.0)
    choice = choose(runs, params, lqr, margin=0.05)
    assert (
        choice.ranking == ("candidate 3", "candidate 1", "candidate 2") and "fewer policy parameters" in choice.reason
    )
    strict = choose(runs, params, lqr, margin=0.0)
    assert not strict.verified and "no verified decomposition was found" in strict.reason
    with pytest.raises(ValueError, match="no candidate was solved"):
        choose({}, params, lqr, margin=0.05)


def test_records_read_back_and_refuse_bad_fields():
    from decomp_gym.workflow.screen import Screened, ScreenStage
    from decomp_gym.workflow.solve import Solved, SolveJob, SolveStage

    stage = SolveStage((SolveJob("candidate 1", 1, 2.5, "policies/candidate_001.npz"),), ((4, "why"),), None)
    stage = stage.with_solved(Solved("candidate 1", 2.0, 2, 2, 100))
    assert SolveStage.from_dict(json.loads(json.dumps(stage.to_dict()))) == stage and stage.done
    screened = ScreenStage(8, 1.0, (Screened(1, float("inf"), "no gain", 0.0, 1.0),), (1,))
    data = json.loads(
        json.dumps({**screened.to_dict(), "screened": [{**screened.screened[0].to_dict(), "err_cl": "inf"}]})
    )
    assert ScreenStage.from_dict(data) == screened
    with pytest.raises(ValueError, match="lacks 'order'"):
        ScreenStage.from_dict({k: v for k, v in data.items() if k != "order"})
    with pytest.raises(ValueError, match="starts must be int"):
        ScreenStage.from_dict({**data, "starts": "8"})
    with pytest.raises(ValueError, match="status must be one of"):
        Screened.from_dict({**data["screened"][0], "status": "great"})


def _fake_task(root: Path, pid: int, tid: int, state: str, nice: int, group: str | None = None) -> None:
    """A thread's stat line as Linux writes it (stat(5): pid, (command), state, ..., nice in field 19), and its
    autogroup line (``/autogroup-N nice K``) when given."""
    fields = [state, *["0"] * 14, "20", str(nice), "1"]
    folder = root / str(pid) / "task" / str(tid)
    folder.mkdir(parents=True)
    (folder / "stat").write_text(f"{tid} (py (x) thon) {' '.join(fields)}\n")
    if group is not None:
        (root / str(pid) / "autogroup").write_text(group + "\n")


def test_competing_processes_count_runnable_threads_at_this_priority_or_above(tmp_path):
    from decomp_gym.workflow.budget import competing_processes

    own = os.nice(0)
    _fake_task(tmp_path, 100, 100, "R", own)  # counted
    _fake_task(tmp_path, 100, 101, "R", own - 5)  # a thread at a higher priority: counted
    _fake_task(tmp_path, 100, 102, "S", own)  # sleeping
    _fake_task(tmp_path, 200, 200, "R", own + 1)  # lower priority: yields its core
    _fake_task(tmp_path, 300, 300, "D", own)  # waiting on disk
    _fake_task(tmp_path, os.getpid(), 400, "R", own)  # this process itself
    (tmp_path / "500" / "task" / "500").mkdir(parents=True)  # a thread that ended before it was read
    assert competing_processes(samples=2, interval=0.0, proc=str(tmp_path)) == 2
    assert competing_processes(proc=str(tmp_path / "absent")) is None


def test_with_autogroups_other_groups_compete_by_their_groups_nice_value(tmp_path):
    from decomp_gym.workflow.budget import competing_processes

    (tmp_path / "sys" / "kernel").mkdir(parents=True)
    (tmp_path / "sys" / "kernel" / "sched_autogroup_enabled").write_text("1\n")
    own = os.nice(0)
    _fake_task(tmp_path, os.getpid(), os.getpid(), "S", own, "/autogroup-7 nice 0")
    _fake_task(tmp_path, 100, 100, "R", own, "/autogroup-7 nice 0")  # this autogroup, same nice: counted
    _fake_task(tmp_path, 100, 101, "R", own + 3, "/autogroup-7 nice 0")  # this autogroup, niced: yields
    _fake_task(tmp_path, 200, 200, "R", own, "/autogroup-8 nice 19")  # a niced autogroup: yields
    _fake_task(tmp_path, 300, 300, "R", own + 19, "/autogroup-9 nice 0")  # niced in its own autogroup: competes
    _fake_task(tmp_path, 400, 400, "R", own + 19, "/autogroup-10 nice -5")  # an autogroup ahead of this one
    assert competing_processes(samples=1, proc=str(tmp_path)) == 3
    (tmp_path / "sys" / "kernel" / "sched_autogroup_enabled").write_text("0\n")  # off: the threads' nice only
    assert competing_processes(samples=1, proc=str(tmp_path)) == 2


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
def test_competing_processes_see_busy_work_at_this_priority_and_not_niced_work():
    from decomp_gym.workflow.budget import competing_processes, machine_slowdown

    if os.nice(0) >= 18:
        pytest.skip("the test process is already at the lowest priority")
    busy = [sys.executable, "-c", "while True: pass"]
    before = competing_processes(samples=5, interval=0.05)
    niced = [subprocess.Popen(["nice", "-n", "19", *busy]) for _ in range(2)]
    try:
        time.sleep(0.3)
        with_niced = competing_processes(samples=5, interval=0.05)
        same = [subprocess.Popen(busy) for _ in range(2)]
        try:
            time.sleep(0.3)
            with_same = competing_processes(samples=5, interval=0.05)
            slowdown = machine_slowdown(lanes=2)
        finally:
            for p in same:
                p.kill()
                p.wait()
    finally:
        for p in niced:
            p.kill()
            p.wait()
    # two busy loops at this priority are runnable at every look; the niced ones never count
    assert with_same - with_niced >= 1.5
    assert with_niced < before + 1.5
    assert slowdown >= (with_same + 2) / (os.cpu_count() or 1) - 1.0


def test_the_guard_refuses_a_solve_that_the_run_s_pace_would_carry_past_the_budget():
    from decomp_gym.workflow.solve import SolveGuard, SolveJob

    now, left = [0.0], [1000.0]
    guard = SolveGuard(
        lambda: left[0],
        slowdown=1.0,
        lanes=2,
        verify_seconds=10.0,
        reserve=5.0,
        prior_seconds=60.0,
        clock=lambda: now[0],
    )
    first, second = SolveJob("candidate 1", 1, 440.0, "a"), SolveJob("candidate 2", 2, 440.0, "b")
    assert guard.refusal(first) is None and guard.refusal(second) is None  # 440 + 5 + 10 <= 1000
    now[0], left[0] = 680.0, 320.0
    guard.finish(first, 680.0)
    # the pace: (680 + 60 s of the plan's pace 1) / (440 + 60) = 1.48, and the same for the one still running
    assert guard.pace() == pytest.approx(1.48)
    # 250 s would fit at the plan's pace (250 + 5 + 2 flights of 10 = 275 <= 320); at 1.48x it needs 395 s
    reason = guard.refusal(SolveJob("candidate 3", 3, 250.0, "c"))
    assert reason is not None and "1.48x" in reason and "395 s of the 320 s left" in reason
    assert guard.refusal(SolveJob("candidate 4", 4, 100.0, "d")) is None  # 148 + 5 + 20 = 173
    # the running one, 440 s projected, has run 680 s: its elapsed over projected holds the pace up
    guard.finish(SolveJob("candidate 4", 4, 100.0, "d"), 100.0)
    assert guard.pace() == pytest.approx((680 + 60) / (440 + 60))
    # a solve of a second that compiled the kernels for 18 s cannot move the pace of solves of minutes: drawn to
    # the plan's by two minutes' weight (the default)
    quick = SolveGuard(lambda: 100.0, slowdown=1.0, lanes=1, verify_seconds=0.0, reserve=0.0, clock=lambda: 0.0)
    quick.finish(SolveJob("heuristic", None, 0.3, "h"), 18.6)
    assert quick.pace() == pytest.approx(138.6 / 120.3)


def test_a_solve_refused_when_its_turn_comes_is_left_out_and_the_others_are_solved(registered):
    from decomp_gym.workflow.solve import SolveGuard, SolveJob, SolveStage, candidate_file, run_solves

    # the first solve's measured seconds over its projection (1e-4 s) make a pace of hundreds or more: the next,
    # projected at 100 s, no longer fits 30 s; the last, projected at 1e-9 s, still does
    projected = {0: 1e-4, 1: 100.0, 2: 1e-9}
    jobs = tuple(SolveJob(f"candidate {i}", i, s, candidate_file(i)) for i, s in projected.items())
    stage = SolveStage(jobs, (), None)
    tree = parse_tree(registered.heuristic, registered)
    saved, recorded, lines = [], [], []
    guard = SolveGuard(lambda: 30.0, slowdown=1.0, lanes=1, verify_seconds=0.0, reserve=0.0, prior_seconds=0.0)
    result = run_solves(
        registered,
        stage,
        {job.label: tree for job in jobs},
        options={},
        seed=0,
        backend="local",
        address=None,
        workers=1,
        save=lambda job, policy: saved.append(job.label),
        record=recorded.append,
        say=lines.append,
        guard=guard,
    )
    assert saved == ["candidate 0", "candidate 2"] and result.done
    assert [j.label for j in result.jobs] == saved and [s.label for s in result.solved] == saved
    ((index, reason),) = result.left_out
    assert index == 1 and reason.startswith("re-projected at ") and "of the 30 s left" in reason
    assert any(line.startswith("solve: candidate 1 not started: re-projected") for line in lines)
    assert recorded[-1] == result and any(len(r.jobs) == 2 and not r.solved[1:] for r in recorded)
