"""Gymnasium registration of the control envs, with string entry points.

Importing this module (or :mod:`decomp_gym`, which calls :func:`register_envs`) loads neither
MuJoCo nor torch: the env modules are imported by Gymnasium only when an env is made.

The ids have no Gymnasium namespace (``gym.pprint_registry()`` groups them by their modules):
``PolicyDecomp-{Biped,Manipulator,Quadcopter,Cartpole}-v0`` are the MuJoCo robots (:data:`ENVS`),
``PolicyDecomp-Decompose-{Biped,Manipulator,Quadcopter,Cartpole}-v0`` and ``PolicyDecomp-Decompose-v0``
(pass ``system=``) the splitting MDP (:data:`DECOMPOSE_ENVS`). In a process that has not imported
:mod:`decomp_gym` (e.g. an SB3 ``SubprocVecEnv`` worker) write ``"decomp_gym:PolicyDecomp-Biped-v0"``:
Gymnasium imports the module before it looks the id up.
"""

from __future__ import annotations

import gymnasium

__all__ = ["DECOMPOSE_ENTRY_POINT", "DECOMPOSE_ENVS", "ENVS", "SYSTEM_ENV_IDS", "register_envs"]

#: Env id -> entry point. No ``max_episode_steps`` is registered: each env ends its own episodes after
#: ``horizon`` control steps, 4 s at whatever ``control_period`` it is made with (Gymnasium's time limit is
#: fixed at registration, in steps, and could not follow the period).
ENVS: dict[str, str] = {
    "PolicyDecomp-Biped-v0": "decomp_gym.envs.biped:BipedEnv",
    "PolicyDecomp-Manipulator-v0": "decomp_gym.envs.manipulator:ManipulatorEnv",
    "PolicyDecomp-Quadcopter-v0": "decomp_gym.envs.quadcopter:QuadcopterEnv",
    "PolicyDecomp-Cartpole-v0": "decomp_gym.envs.cartpole:CartpoleEnv",
}

#: System name (as in :func:`decomp_gym.systems.get_system`) -> env id.
SYSTEM_ENV_IDS: dict[str, str] = {
    "biped": "PolicyDecomp-Biped-v0",
    "manipulator": "PolicyDecomp-Manipulator-v0",
    "quadcopter": "PolicyDecomp-Quadcopter-v0",
    "cartpole": "PolicyDecomp-Cartpole-v0",
}


#: Splitting-MDP env id -> system name (``None``: pass ``system=`` to ``gym.make``).
DECOMPOSE_ENVS: dict[str, str | None] = {
    "PolicyDecomp-Decompose-Biped-v0": "biped",
    "PolicyDecomp-Decompose-Manipulator-v0": "manipulator",
    "PolicyDecomp-Decompose-Quadcopter-v0": "quadcopter",
    "PolicyDecomp-Decompose-Cartpole-v0": "cartpole",
    "PolicyDecomp-Decompose-v0": None,
}

DECOMPOSE_ENTRY_POINT = "decomp_gym.envs.decomposition:DecompositionEnv"


def register_envs() -> list[str]:
    """Register the env ids with :func:`gymnasium.register`; calling it again changes nothing.

    Returns
    -------
    list of str
        All ids of this package, registered now or before.
    """
    for env_id, entry_point in ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)
    for env_id, system in DECOMPOSE_ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point=DECOMPOSE_ENTRY_POINT, kwargs={} if system is None else {"system": system}
            )
    return list(ENVS) + list(DECOMPOSE_ENVS)
