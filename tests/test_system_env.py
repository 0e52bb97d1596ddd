"""The closed loop's env factory: the system's registered env at ``system.env_kwargs``, or None for the model.

Truth: the env ids and control periods the systems declare (``env_id``, ``env_kwargs``), Gymnasium's own
``make`` counted through a stand-in, and the one-line error a missing MuJoCo must give.
"""

from __future__ import annotations

import dataclasses

import gymnasium
import pytest

from decomp_gym.closedloop import env_factory
from decomp_gym.envs import SYSTEM_ENV_IDS
from decomp_gym.systems import get_system


@pytest.mark.parametrize("name", list(SYSTEM_ENV_IDS))
def test_each_robot_gets_its_registered_env_at_its_closed_loop_period(name):
    system = get_system(name)
    make = env_factory(system)
    first, second = make(), make()
    try:
        assert first is not second  # a factory: a fresh env each call
        assert first.spec.id == SYSTEM_ENV_IDS[name] == system.env_id
        assert first.unwrapped.dt == pytest.approx(system.env_kwargs["control_period"], rel=1e-12)
    finally:
        first.close()
        second.close()


def test_the_analytic_model_runs_when_asked_or_when_the_system_names_no_env():
    cartpole = get_system("cartpole")
    assert env_factory(cartpole, analytic=True) is None
    assert env_factory(dataclasses.replace(cartpole, env_id=None, env_kwargs={})) is None


def test_overrides_go_over_the_systems_env_kwargs():
    cartpole = get_system("cartpole")
    env = env_factory(cartpole, overrides={"control_period": 0.02})()
    assert env.unwrapped.dt == pytest.approx(0.02, rel=1e-12)
    env.close()
    env = env_factory(cartpole, overrides={"width": 40})()
    assert env.unwrapped.width == 40 and env.unwrapped.dt == pytest.approx(
        cartpole.env_kwargs["control_period"], rel=1e-12
    )
    env.close()


class _Counted:
    """A stand-in for ``gymnasium.make`` that records its calls and hands out closable envs."""

    def __init__(self, fail: Exception | None = None) -> None:
        self.calls: list[tuple[str, dict]] = []
        self.closed = 0
        self.fail = fail

    def __call__(self, env_id, **kwargs):
        self.calls.append((env_id, kwargs))
        if self.fail is not None:
            raise self.fail
        owner = self

        class Env:
            def close(self) -> None:
                owner.closed += 1

        return Env()


def test_one_env_is_made_and_closed_before_the_factory_is_returned(monkeypatch):
    counted = _Counted()
    monkeypatch.setattr(gymnasium, "make", counted)
    cartpole = get_system("cartpole")
    make = env_factory(cartpole, overrides={"width": 32})
    expected = (cartpole.env_id, {**cartpole.env_kwargs, "width": 32})
    assert counted.calls == [expected] and counted.closed == 1
    make()
    make()
    assert counted.calls == [expected] * 3 and counted.closed == 1


def test_a_broken_mujoco_is_one_line_naming_the_package_and_the_way_around(monkeypatch):
    monkeypatch.setattr(gymnasium, "make", _Counted(ImportError("libmujoco.so.3: cannot open\nshared object file")))
    cartpole = get_system("cartpole")
    with pytest.raises(ValueError) as caught:
        env_factory(cartpole, instead="pass --analytic")
    text = str(caught.value)
    assert "\n" not in text and "cannot make cartpole's env PolicyDecomp-Cartpole-v0" in text
    assert "ImportError: libmujoco.so.3: cannot open shared object file" in text
    assert text.endswith('pip install "mujoco>=3.1", a core dependency of decomp_gym) or pass --analytic')
    with pytest.raises(ValueError) as caught:
        env_factory(cartpole, instead=None)
    assert str(caught.value).endswith("a core dependency of decomp_gym)")
    assert env_factory(cartpole, analytic=True) is None  # the model needs no MuJoCo


@pytest.mark.parametrize(
    "system, overrides, match",
    [
        ("cartpole", None, "system must be a ControlProblem, got str"),
        (None, [("width", 32)], "overrides must be a mapping"),
        (None, {1: 32}, "overrides must be a mapping"),
    ],
)
def test_bad_arguments_are_type_errors_naming_them(system, overrides, match):
    with pytest.raises(TypeError, match=match):
        env_factory(get_system("cartpole") if system is None else system, overrides=overrides)
