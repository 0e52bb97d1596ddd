"""The robots: one :class:`ControlProblem` factory per system, and a registry by name."""

from .biped_model import biped
from .cartpole_model import cartpole
from .manipulator_model import manipulator
from .problem import ControlProblem
from .quadcopter_model import quadcopter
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
