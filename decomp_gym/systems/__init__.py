"""The robots: one :class:`ControlProblem` factory per system, and a registry by name."""

from .biped_model import biped
from .cartpole_model import cartpole
from .manipulator_model import manipulator
from .problem import ControlProblem
from .quadcopter_model import quadcopter
from .registry import (
    SYSTEMS,
    UnregisteredSystemError,
    available_systems,
    get_system,
    register_system,
    registered_system,
)

__all__ = [
    "ControlProblem",
    "SYSTEMS",
    "UnregisteredSystemError",
    "available_systems",
    "biped",
    "cartpole",
    "get_system",
    "manipulator",
    "quadcopter",
    "register_system",
    "registered_system",
]
