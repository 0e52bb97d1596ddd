"""warm_up: after it, the work that the report and the benchmarks time compiles and loads no numba kernel.

The truth is numba's own: every compiled function's table of specialisations (``Dispatcher.overloads``),
read in a fresh process before and after the work. A kernel that the work still had to compile, or to load
from the disk cache, adds an entry there.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from decomp_gym.warmup import WarmUp, warm_up, warm_up_problem

WORK_AFTER_WARM_UP = r"""
import gc, json, sys
import numpy as np
from numba.core.dispatcher import Dispatcher
from decomp_gym.warmup import warm_up

warm = warm_up(["biped"])

def tables():
    return {d: len(d.overloads) for d in gc.get_objects() if isinstance(d, Dispatcher)}

before = tables()
from decomp_gym import closedloop as cl
from decomp_gym.combinatorics import sample_uniform
from decomp_gym.estimate import Evaluator
from decomp_gym.exhaustive_search import exhaustive
from decomp_gym.report.paper import PAPER_TREES
from decomp_gym.synthesis import solve
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

biped, cartpole = get_system("biped"), get_system("cartpole")
exhaustive(cartpole, top=1, workers=1)  # the report's first timed row, in this process
Evaluator(biped).evaluate(sample_uniform(6, 4, 300, np.random.default_rng(1)))
tree = parse_tree(PAPER_TREES["biped"]["GA"][0], biped)
coarse = {"num_points": (5, 5, 5, 5, 5, 5)}
policy = solve(biped, tree, seed=0, max_iter=3, **coarse)
solve(biped, tree, seed=0, method="paper", max_iter=3, max_policy_iter=3, **coarse)
x0 = cl.sample_states(biped, 5, 0, "state_bounds")
cl.simulate(policy, x0, biped, seconds=0.05, record=False)
cl.simulate(cl.lqr_policy(biped), x0, biped, seconds=0.05, record=False)
after = tables()
grown = sorted(f"{d.py_func.__module__}.{d.py_func.__name__}" for d, k in after.items() if k > before.get(d, 0))
print(json.dumps({"grown": grown, "parts": list(warm.parts), "seconds": warm.seconds}))
"""


@pytest.mark.slow
def test_no_kernel_compiles_or_loads_after_the_warm_up():
    done = subprocess.run([sys.executable, "-c", WORK_AFTER_WARM_UP], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["grown"] == [], out["grown"]
    assert out["parts"] == ["estimator", "semi-Lagrangian DP", "paper DP", "closed loop", "biped"]
    assert out["seconds"] > 0


def test_the_toy_is_the_double_integrator_with_and_without_a_compiled_twin():
    x = np.array([[0.3, -0.2], [1.0, 0.5]])
    u = np.array([[0.4, 1.0], [-1.0, 0.0]])
    expected = np.column_stack([x[:, 1] + 0.5 * u[:, 0], u[:, 1]])
    compiled, plain = warm_up_problem(), warm_up_problem(compiled=False)
    assert compiled.dynamics.compiled()[0] == "linear" and not hasattr(plain.dynamics, "compiled")
    for problem in (compiled, plain):
        assert np.allclose(problem.dynamics(x, u), expected)
        assert (problem.n, problem.m) == (2, 2)


def test_warm_up_refuses_what_is_not_a_system():
    with pytest.raises(TypeError, match="ControlProblems or registered names, got int"):
        warm_up([42])
    with pytest.raises(ValueError, match="nosuch"):
        warm_up(["nosuch"])


def test_warm_up_reads_as_its_parts():
    assert str(WarmUp(3.04, {"estimator": 1.0, "biped": 2.04})) == "3.0 s (estimator 1.0 s, biped 2.0 s)"
