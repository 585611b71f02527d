"""Validation in Newton: the system rebuilt as a Newton model, a timed trajectory tracked by joint PD control
with gravity compensation, and the recordings of a simulation (HTML player, Newton's ``ViewerFile`` recording,
USD) with their viewer.

Needs ``newton`` (a dependency); importing this module imports it.
"""

from ._src.sim.recording import (
    DisplayModel,
    build_display_model,
    write_newton_recording,
    write_recording,
    write_usd,
)
from ._src.sim.replay import RECORDING_SUFFIX, Recording, find_recordings, load_recording, view
from ._src.sim.scene import (
    DEFAULT_ARMATURE,
    DEFAULT_GAP,
    DEFAULT_KD,
    DEFAULT_KE,
    NewtonScene,
    SceneShape,
    build_newton_model,
    set_gains,
)
from ._src.sim.simulate import (
    DEFAULT_DT,
    DEFAULT_TOLERANCE,
    CollisionEvent,
    SimulationResult,
    contact_distances,
    simulate,
)

__all__ = [
    "DEFAULT_ARMATURE",
    "DEFAULT_DT",
    "DEFAULT_GAP",
    "DEFAULT_KD",
    "DEFAULT_KE",
    "DEFAULT_TOLERANCE",
    "RECORDING_SUFFIX",
    "CollisionEvent",
    "DisplayModel",
    "NewtonScene",
    "Recording",
    "SceneShape",
    "SimulationResult",
    "build_display_model",
    "build_newton_model",
    "contact_distances",
    "find_recordings",
    "load_recording",
    "set_gains",
    "simulate",
    "view",
    "write_newton_recording",
    "write_recording",
    "write_usd",
]
