"""MuJoCo control envs of the robots (Gymnasium), registered as ``PolicyDecomp-{Biped,Manipulator,Quadcopter,Cartpole}-v0``.

The env classes are imported lazily, so ``import decomp_gym.envs`` does not load MuJoCo::

    import gymnasium as gym
    import decomp_gym  # registers the ids

    env = gym.make("PolicyDecomp-Quadcopter-v0")
"""

from __future__ import annotations

import importlib

from .gl import choose_gl_backend

choose_gl_backend()  # before any env module imports mujoco

from .registration import ENVS, SYSTEM_ENV_IDS, register_envs  # noqa: E402

_LAZY = {
    "ControlEnv": "base",
    "BipedEnv": "biped",
    "ManipulatorEnv": "manipulator",
    "QuadcopterEnv": "quadcopter",
    "CartpoleEnv": "cartpole",
    "DecompositionEnv": "decomposition",
    "RealTimeVideo": "video",
    "ToleranceBonus": "wrappers",
}


__all__ = ["ENVS", "SYSTEM_ENV_IDS", "register_envs", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
