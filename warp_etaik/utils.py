"""Helpers that the applications and tools share: argument checks, atomic files, devices, torch's CPU threads,
the commands' console output, versions, and pose transforms.

Poses are ``[x, y, z, qx, qy, qz, qw]`` (metres, unit quaternions); matrices are ``(..., 4, 4)`` homogeneous.
"""

from ._src.core.checks import check_bool, check_int, check_real
from ._src.core.console import (
    HelpFormatter,
    add_output_arguments,
    progress_bar,
    quiet_warp,
    set_threads,
    show_bars,
    show_lines,
)
from ._src.core.devices import torch_device, warp_device
from ._src.core.files import atomic_write, json_safe, write_json
from ._src.core.threads import SMALL_BATCH_ROWS, check_threads, torch_threads, torch_threads_for
from ._src.core.versions import distribution_versions, module_versions, package_version
from ._src.model.transforms import (
    look_at_pose,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_to_matrix,
    rotation_log,
    validate_poses,
)

__all__ = [
    "SMALL_BATCH_ROWS",
    "HelpFormatter",
    "add_output_arguments",
    "atomic_write",
    "check_bool",
    "check_int",
    "check_real",
    "check_threads",
    "distribution_versions",
    "json_safe",
    "look_at_pose",
    "matrix_to_pose",
    "matrix_to_quat",
    "module_versions",
    "package_version",
    "pose_to_matrix",
    "progress_bar",
    "quat_to_matrix",
    "quiet_warp",
    "rotation_log",
    "set_threads",
    "show_bars",
    "show_lines",
    "torch_device",
    "torch_threads",
    "torch_threads_for",
    "validate_poses",
    "warp_device",
    "write_json",
]
