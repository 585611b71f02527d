"""System files: a bundled system's name or a TOML file (robots, bases, limits, obstacles, attachments, SRDF) loaded
as a :class:`DualArmSystem`, every key checked.
"""

from __future__ import annotations

import json
import os
import tomllib

import numpy as np

from .obstacles import _box_size, _positive, obstacle_from_dict
from .robot import RobotModel, assets_dir
from .srdf import _ARMS, _apply_srdfs
from .system import Attachment, DualArmSystem
from .transforms import validate_poses
from .urdf import rpy_to_matrix

__all__ = ["bundled_system_names", "load_system", "system_options"]


def bundled_system_names() -> list[str]:
    root = os.path.join(assets_dir(), "systems")
    return sorted(f[:-5] for f in os.listdir(root) if f.endswith(".toml"))


# ---------------------------------------------------------------------- system files
def _pose_keys(prefix: str) -> set[str]:
    return {f"{prefix}_pose", f"{prefix}_xyz", f"{prefix}_rpy"}


_SYSTEM_KEYS = {"name", "collision_margin", "home", "reference", "tool", "obstacles", "attachments"}


_ROBOT_KEYS = {"robot", "urdf", "tcp_link", "velocity", "acceleration", "jerk", "package_map", "srdf",
               *_pose_keys("base"), *_pose_keys("tcp_offset")}


_OBSTACLE_KEYS = {"name", "type", "size", "radius", "length", "optional", "pose", "xyz", "rpy"}


_ATTACHMENT_KEYS = {"name", "type", "arm", "link", "size", "radius", "length", "max_spheres", "ignore", "ignore_arm",
                    "optional", *_pose_keys("offset")}


def _check_keys(t, allowed: set[str], where: str) -> None:
    """Reject a table that is not a table or that has keys the loader would ignore (typos such as ``base_xzy``)."""
    if not isinstance(t, dict):
        raise ValueError(f"{where}: expected a table, got {type(t).__name__}")
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _numbers(v, where: str) -> np.ndarray:
    """A system-file list of numbers as a float64 array, or a ValueError naming ``where``."""
    try:
        return np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a list of numbers, got {v!r}") from None


def _pose_from_table(t: dict, prefix: str, where: str) -> np.ndarray:
    """``<prefix>_pose`` (7 numbers) or ``<prefix>_xyz`` + ``<prefix>_rpy`` [rad] -> (7,)."""
    from .transforms import matrix_to_quat

    if f"{prefix}_pose" in t:
        return validate_poses(t[f"{prefix}_pose"], name=f"{where}: {prefix}_pose")[0]
    xyz = _numbers(t.get(f"{prefix}_xyz", [0.0, 0.0, 0.0]), f"{where}: {prefix}_xyz")
    rpy = _numbers(t.get(f"{prefix}_rpy", [0.0, 0.0, 0.0]), f"{where}: {prefix}_rpy")
    if xyz.shape != (3,) or rpy.shape != (3,):
        raise ValueError(f"{where}: {prefix}_xyz and {prefix}_rpy need 3 numbers each")
    return np.concatenate([xyz, matrix_to_quat(rpy_to_matrix(rpy))])


def _robot_from_table(t: dict, where: str, folder: str) -> RobotModel:
    _check_keys(t, _ROBOT_KEYS, where)
    base = _pose_from_table(t, "base", where)
    tcp = _pose_from_table(t, "tcp_offset", where)
    if "robot" in t:
        robot = RobotModel.from_bundled(t["robot"], base_pose=base, tcp_offset=tcp)
        if "tcp_link" in t and t["tcp_link"] != robot.tcp_link:
            folder_ = os.path.join(assets_dir(), "robots", t["robot"])
            with open(os.path.join(folder_, f"{t['robot']}.json")) as f:
                data = json.load(f)
            robot = RobotModel.from_urdf(os.path.join(folder_, data["urdf"]), tcp_link=t["tcp_link"],
                                         base_link=data.get("base_link"), name=data.get("name"), base_pose=base,
                                         tcp_offset=tcp, velocity=data["velocity"],
                                         acceleration=data["acceleration"], jerk=data.get("jerk"),
                                         spheres=data["spheres"], ignore_pairs=data["ignore_pairs"])
        return robot
    if "urdf" in t:
        if "tcp_link" not in t:
            raise ValueError(f"{where}: a robot given by 'urdf' needs 'tcp_link' (the link its TCP is fixed to)")
        urdf = t["urdf"] if os.path.isabs(t["urdf"]) else os.path.join(folder, t["urdf"])
        return RobotModel.from_urdf(urdf, tcp_link=t["tcp_link"], base_pose=base, tcp_offset=tcp,
                                    velocity=t.get("velocity"), acceleration=t.get("acceleration"),
                                    jerk=t.get("jerk"), package_map=t.get("package_map"))
    raise ValueError(f"{where}: needs 'robot' (a bundled robot) or 'urdf'")


def _srdf_path(t: dict, where: str, folder: str) -> str | None:
    """A robot table's ``srdf`` (a path, relative to the system file's folder) or ``None``."""
    if "srdf" not in t:
        return None
    p = t["srdf"]
    if not isinstance(p, str) or not p:
        raise ValueError(f"{where}: srdf must be the path of an SRDF file (a string), got {p!r}")
    p = p if os.path.isabs(p) else os.path.join(folder, p)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"{where}: srdf file {p!r} not found")
    return p


def _attachment_from_table(t: dict, where: str) -> Attachment:
    from .meshes import geometry_to_mesh
    from .spheres import fit_spheres
    from .transforms import pose_to_matrix
    from .urdf import UrdfGeometry

    kind = t.get("type")
    off = _pose_from_table(t, "offset", where)
    need = {"sphere": ("radius",), "box": ("size",), "capsule": ("radius", "length"), "cylinder": ("radius", "length")}
    if kind not in need:
        raise ValueError(f"{where}: attachment type must be sphere, box, capsule or cylinder, got {kind!r}")
    missing = [k for k in ("arm", *need[kind]) if k not in t]
    if missing:
        raise ValueError(f"{where}: missing field(s) {missing}")
    if kind == "box":
        size = _box_size(t["size"], where)
    else:
        size = tuple(_positive(t[k], f"{where}: {kind} {k}") for k in need[kind])
    if kind == "sphere":
        spheres = np.array([[*off[:3], size[0]]])
    else:
        geom = UrdfGeometry(kind, size, pose_to_matrix(off))
        spheres = fit_spheres(geometry_to_mesh(geom), max_spheres=int(t.get("max_spheres", 8)))
    return Attachment(name=t.get("name", kind), arm=t["arm"], link=t.get("link", "tcp"), spheres=spheres,
                      ignore=tuple(t.get("ignore", ())), ignore_arm=bool(t.get("ignore_arm", False)),
                      kind=kind, size=size, offset=tuple(off))


def _read_system_file(name_or_path) -> tuple[str, dict]:
    """The TOML file of a bundled system name or a path, parsed, its top-level keys checked."""
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"load_system needs a bundled system name or a .toml path, got {type(name_or_path).__name__}")
    name_or_path = os.fspath(name_or_path)
    if os.path.isfile(name_or_path):
        path = name_or_path
    else:
        names = bundled_system_names()
        if name_or_path not in names:
            raise ValueError(f"unknown system {name_or_path!r}: not a file and not a bundled system {names}")
        path = os.path.join(assets_dir(), "systems", f"{name_or_path}.toml")
    with open(path, "rb") as f:
        try:
            data = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: malformed TOML: {e}") from None
    _check_keys(data, _SYSTEM_KEYS, path)
    return path, data


def system_options(name_or_path: str) -> tuple[str, ...]:
    """Names of the optional obstacles and attachments of a system (those ``load_system(enable=...)`` switches on).

    Args:
        name_or_path: A bundled name or a path to a ``.toml`` system file.
    """
    _, data = _read_system_file(name_or_path)  # malformed tables are load_system's to report
    tables = [t for key in ("obstacles", "attachments") for t in data.get(key, []) if isinstance(t, dict)]
    return tuple(t["name"] for t in tables if t.get("optional", False) and "name" in t)


def load_system(name_or_path: str, *, enable: tuple[str, ...] = (), disable: tuple[str, ...] = ()) -> DualArmSystem:
    """Load a bundled system (``dual_franka``, ``ur5_iiwa``) or a system TOML file.

    Args:
        name_or_path: A bundled name or a path to a ``.toml`` system file.
        enable: Names of optional obstacles/attachments to switch on (e.g. ``"viewpoint_sphere"``).
        disable: Names of default obstacles/attachments to switch off.

    A robot table's ``srdf = "path"`` (relative to the system file's folder) joins the ``disable_collisions`` pairs
    of that MoveIt SRDF to the arm's self-collision ignore list (:func:`with_srdf`, ``docs/srdf.md``).

    Raises:
        ValueError: unknown name, malformed file, unknown option names, an SRDF that is not one or that names a
            link its arm does not have.
        FileNotFoundError: an ``srdf`` file that does not exist.
    """
    for what, names in (("enable", enable), ("disable", disable)):
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise TypeError(f"load_system's {what} must be a sequence of names, got {names!r}")
    path, data = _read_system_file(name_or_path)
    folder = os.path.dirname(os.path.abspath(path))
    for key in ("reference", "tool"):
        if key not in data:
            raise ValueError(f"{path}: missing [{key}] table")
    for key in ("obstacles", "attachments"):
        if not isinstance(data.get(key, []), list):
            raise ValueError(f"{path}: {key} must be an array of tables ([[{key}]])")
    for key, allowed in (("obstacles", _OBSTACLE_KEYS), ("attachments", _ATTACHMENT_KEYS)):
        for k, t in enumerate(data.get(key, [])):
            _check_keys(t, allowed, f"{path} {key}[{k}]")
    ref = _robot_from_table(data["reference"], f"{path} [reference]", folder)
    tool = _robot_from_table(data["tool"], f"{path} [tool]", folder)
    ref, tool = _apply_srdfs(ref, tool, *(_srdf_path(data[k], f"{path} [{k}]", folder) for k in _ARMS))
    known = {t.get("name") for t in data.get("obstacles", []) + data.get("attachments", [])}
    unknown = (set(enable) | set(disable)) - known
    if unknown:
        raise ValueError(f"system {data.get('name', path)!r}: unknown option(s) {sorted(unknown)}; "
                         f"obstacles/attachments are {sorted(n for n in known if n)}")

    def active(t):
        n = t.get("name")
        return n not in disable and (not t.get("optional", False) or n in enable)

    obstacles = [obstacle_from_dict(t, _obstacle_pose(t, path)) for t in data.get("obstacles", []) if active(t)]
    attachments = [_attachment_from_table(t, f"{path} attachment {t.get('name')!r}")
                   for t in data.get("attachments", []) if active(t)]
    return DualArmSystem(name=data.get("name", os.path.splitext(os.path.basename(path))[0]), reference=ref,
                         tool=tool, obstacles=obstacles, attachments=attachments,
                         collision_margin=data.get("collision_margin", 0.01), source=path,
                         home=None if "home" not in data else _numbers(data["home"], f"{path}: home"))


def _obstacle_pose(t: dict, path: str) -> np.ndarray:
    from .transforms import matrix_to_quat

    if "pose" in t:
        return validate_poses(t["pose"], name=f"{path}: obstacle {t.get('name')!r} pose")[0]
    xyz = np.asarray(t.get("xyz", [0.0, 0.0, 0.0]), dtype=np.float64)
    rpy = np.asarray(t.get("rpy", [0.0, 0.0, 0.0]), dtype=np.float64)
    return np.concatenate([xyz, matrix_to_quat(rpy_to_matrix(rpy))])
