"""Model: the robots and the system. URDF parsing, robot models with their collision spheres (fitting, meshes,
link pairs), obstacles, transforms, the dual-arm system (its collision pairs, device tables, FK and cost
evaluation), system files (TOML) and MoveIt SRDF exclusions."""

from .obstacles import ObstacleBox, ObstacleCapsule, ObstacleSphere
from .robot import RobotModel
from .system import Attachment, DualArmSystem
from .system_files import bundled_system_names, load_system, system_options
from .urdf import UrdfError

__all__ = [
    "Attachment",
    "DualArmSystem",
    "ObstacleBox",
    "ObstacleCapsule",
    "ObstacleSphere",
    "RobotModel",
    "UrdfError",
    "bundled_system_names",
    "load_system",
    "system_options",
]
