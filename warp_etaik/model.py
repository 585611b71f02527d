"""Robots and dual-arm systems: URDF parsing, robot models with their collision spheres (fitting and the link pairs
a sphere model leaves out), obstacles, the dual-arm system, system files (TOML) and MoveIt SRDF exclusions.

Lengths in metres, angles in radians; poses are ``[x, y, z, qx, qy, qz, qw]``.
"""

from ._src.model.collision_pairs import FIXED_PAIR_TOLERANCE, FixedPair
from ._src.model.link_pairs import adjacent_link_pairs, link_poses, overlap_fraction, spheres_overlap
from ._src.model.meshes import geometry_to_mesh
from ._src.model.obstacles import Obstacle, ObstacleBox, ObstacleCapsule, ObstacleSphere, obstacle_from_dict
from ._src.model.robot import RobotModel, assets_dir, bundled_robot_names
from ._src.model.spheres import fit_geometry_spheres, fit_quality, fit_robot_spheres, fit_spheres
from ._src.model.srdf import srdf_ignore_pairs, with_srdf
from ._src.model.system import MAX_MAGNITUDE, Attachment, DualArmSystem, as_numpy
from ._src.model.system_files import bundled_system_names, load_system, system_options
from ._src.model.urdf import UrdfError, UrdfGeometry, UrdfJoint, UrdfRobot, parse_urdf, resolve_package_path

__all__ = [
    "FIXED_PAIR_TOLERANCE",
    "MAX_MAGNITUDE",
    "Attachment",
    "DualArmSystem",
    "FixedPair",
    "Obstacle",
    "ObstacleBox",
    "ObstacleCapsule",
    "ObstacleSphere",
    "RobotModel",
    "UrdfError",
    "UrdfGeometry",
    "UrdfJoint",
    "UrdfRobot",
    "adjacent_link_pairs",
    "as_numpy",
    "assets_dir",
    "bundled_robot_names",
    "bundled_system_names",
    "fit_geometry_spheres",
    "fit_quality",
    "fit_robot_spheres",
    "fit_spheres",
    "geometry_to_mesh",
    "link_poses",
    "load_system",
    "obstacle_from_dict",
    "overlap_fraction",
    "parse_urdf",
    "resolve_package_path",
    "spheres_overlap",
    "srdf_ignore_pairs",
    "system_options",
    "with_srdf",
]
