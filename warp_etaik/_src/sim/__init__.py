"""Sim: the Newton scene of a system, PD tracking of a timed trajectory with contacts, and the recordings."""

from .scene import NewtonScene, build_newton_model
from .simulate import SimulationResult, simulate

__all__ = ["NewtonScene", "SimulationResult", "build_newton_model", "simulate"]
