"""Sim: the Newton scene of a system, PD tracking of a timed trajectory with contacts, and the recordings.

``simulate`` is the module (``simulate.simulate`` the function): the package does not re-export a name that
would hide one of its modules."""

from .scene import NewtonScene, build_newton_model
from .simulate import SimulationResult

__all__ = ["NewtonScene", "SimulationResult", "build_newton_model"]
