"""The robots: one :class:`ControlProblem` factory per system, and a registry by name."""

from .biped import biped
from .cartpole import cartpole
from .manipulator import manipulator
from .problem import ControlProblem
from .quadcopter import quadcopter
from .registry import SYSTEMS, available_systems, get_system, register_system

__all__ = [
    "ControlProblem",
    "SYSTEMS",
    "available_systems",
    "biped",
    "cartpole",
    "get_system",
    "manipulator",
    "quadcopter",
    "register_system",
]
