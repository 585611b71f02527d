"""A small, strict URDF reader.

Parses the parts of a URDF that kinematics and collision modelling need: links
with their collision geometry, joints with origin, axis, type and limits. It
resolves ``package://`` mesh paths against the URDF's ancestor folders or a
caller-supplied package map. Every problem is reported as :class:`UrdfError`
with the file and the element that caused it.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "UrdfError",
    "UrdfGeometry",
    "UrdfJoint",
    "UrdfRobot",
    "parse_urdf",
    "resolve_package_path",
    "rpy_to_matrix",
    "transform_from_xyz_rpy",
]

MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
JOINT_TYPES = (*MOVABLE_TYPES, "fixed", "floating", "planar")


class UrdfError(ValueError):
    """A URDF file that cannot be read or does not describe a valid robot."""


@dataclass(frozen=True)
class UrdfGeometry:
    """One collision geometry of a link.

    Attributes:
        kind: ``"box"``, ``"sphere"``, ``"cylinder"``, ``"capsule"`` or ``"mesh"``.
        size: Box: full extents (x, y, z) [m]. Sphere: (radius,). Cylinder and
            capsule: (radius, length) [m], axis along local z; a capsule's length is
            that of its cylindrical part (Newton's ``height`` convention).
            Mesh: per-axis scale.
        origin: (4, 4) transform of the geometry in the link frame.
        mesh_path: Absolute path of the mesh file, or ``None``.
    """

    kind: str
    size: tuple[float, ...]
    origin: np.ndarray
    mesh_path: str | None = None


@dataclass(frozen=True)
class UrdfJoint:
    """One joint: ``origin`` is the child frame in the parent frame at q = 0."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    mimic: tuple[str, float, float] | None = None


@dataclass
class UrdfRobot:
    """A parsed URDF: links (name -> collision geometries) and joints in file order."""

    name: str
    path: str | None
    links: dict[str, list[UrdfGeometry]] = field(default_factory=dict)
    joints: list[UrdfJoint] = field(default_factory=list)

    @property
    def root(self) -> str:
        children = {j.child for j in self.joints}
        roots = [n for n in self.links if n not in children]
        return roots[0]

    def joint_to(self, link: str) -> UrdfJoint | None:
        for j in self.joints:
            if j.child == link:
                return j
        return None

    def chain(self, tip: str) -> list[UrdfJoint]:
        """Joints from the root to ``tip`` (root first)."""
        if tip not in self.links:
            raise UrdfError(f"{self.path or self.name}: unknown link {tip!r}; links are {sorted(self.links)}")
        out = []
        link = tip
        while (j := self.joint_to(link)) is not None:
            out.append(j)
            link = j.parent
        return out[::-1]


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def transform_from_xyz_rpy(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_to_matrix(rpy)
    t[:3, 3] = np.asarray(xyz, dtype=float)
    return t


def resolve_package_path(uri: str, urdf_path: str | None, package_map: dict[str, str] | None = None) -> str:
    """Resolve a mesh ``filename`` attribute to an absolute path.

    ``package://pkg/rest`` is looked up in ``package_map[pkg]`` first, then in every
    ancestor folder of the URDF (a folder named ``pkg``, or a folder that holds
    ``pkg/rest``), then as ``rest`` relative to those ancestors. ``file://`` and
    relative paths resolve against the URDF's folder.

    Raises:
        UrdfError: if no candidate file exists.
    """
    base = os.path.dirname(os.path.abspath(urdf_path)) if urdf_path else os.getcwd()
    if uri.startswith("file://"):
        path = uri[len("file://") :]
        path = path if os.path.isabs(path) else os.path.join(base, path)
        if os.path.isfile(path):
            return path
        raise UrdfError(f"{urdf_path}: mesh file {uri!r} not found")
    if not uri.startswith("package://"):
        path = uri if os.path.isabs(uri) else os.path.join(base, uri)
        if os.path.isfile(path):
            return path
        raise UrdfError(f"{urdf_path}: mesh file {uri!r} not found (looked at {path})")
    pkg, _, rest = uri[len("package://") :].partition("/")
    candidates = []
    if package_map and pkg in package_map:
        candidates.append(os.path.join(package_map[pkg], rest))
    folder = base
    while True:
        if os.path.basename(folder) == pkg:
            candidates.append(os.path.join(folder, rest))
        candidates.append(os.path.join(folder, pkg, rest))
        candidates.append(os.path.join(folder, rest))
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    for c in candidates:
        if os.path.isfile(c):
            return c
    raise UrdfError(
        f"{urdf_path}: cannot resolve {uri!r}: package {pkg!r} is not in the package map and no ancestor "
        f"folder of the URDF holds it; pass package_map={{'{pkg}': '/path/to/{pkg}'}}"
    )


def _floats(text: str | None, n: int, what: str, default=None) -> tuple[float, ...]:
    if text is None:
        if default is None:
            raise UrdfError(f"missing {what}")
        return default
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError as e:
        raise UrdfError(f"{what}: not numbers: {text!r}") from e
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UrdfError(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals


def _origin(elem, what: str) -> np.ndarray:
    o = elem.find("origin") if elem is not None else None
    if o is None:
        return np.eye(4)
    xyz = _floats(o.get("xyz"), 3, f"{what} origin xyz", (0.0, 0.0, 0.0))
    rpy = _floats(o.get("rpy"), 3, f"{what} origin rpy", (0.0, 0.0, 0.0))
    return transform_from_xyz_rpy(xyz, rpy)


def _geometry(col, link: str, urdf_path, package_map, resolve_meshes: bool) -> UrdfGeometry | None:
    geo = col.find("geometry")
    where = f"link {link!r} collision"
    if geo is None or len(geo) == 0:
        raise UrdfError(f"{where}: <geometry> is missing or empty")
    g = geo[0]
    origin = _origin(col, where)
    if g.tag == "box":
        size = _floats(g.get("size"), 3, f"{where} box size")
    elif g.tag == "sphere":
        size = _floats(g.get("radius"), 1, f"{where} sphere radius")
    elif g.tag in ("cylinder", "capsule"):
        r = _floats(g.get("radius"), 1, f"{where} {g.tag} radius")[0]
        length = _floats(g.get("length") or g.get("height"), 1, f"{where} {g.tag} length")[0]
        size = (r, length)
    elif g.tag == "mesh":
        fn = g.get("filename")
        if not fn:
            raise UrdfError(f"{where}: mesh without filename")
        scale = _floats(g.get("scale"), 3, f"{where} mesh scale", (1.0, 1.0, 1.0))
        path = resolve_package_path(fn, urdf_path, package_map) if resolve_meshes else fn
        return UrdfGeometry("mesh", scale, origin, path)
    else:
        raise UrdfError(f"{where}: unsupported geometry <{g.tag}>")
    if any(s <= 0 for s in size):
        raise UrdfError(f"{where}: {g.tag} dimensions must be positive, got {size}")
    return UrdfGeometry(g.tag, size, origin)


def parse_urdf(
    source: str, *, package_map: dict[str, str] | None = None, resolve_meshes: bool = True
) -> UrdfRobot:
    """Parse a URDF file (or an XML string starting with ``<``).

    Args:
        source: Path of the URDF file, or its XML text.
        package_map: Optional ``{package_name: folder}`` for ``package://`` URIs.
        resolve_meshes: Resolve mesh paths to files (raises if one is missing).

    Raises:
        UrdfError: malformed XML, missing or duplicate names, a joint that names an
            unknown link, a link with two parents, a cycle, bad numbers.
    """
    path = None
    try:
        if source.lstrip().startswith("<"):
            root = ET.fromstring(source)
        else:
            path = os.path.abspath(source)
            if not os.path.isfile(path):
                raise UrdfError(f"URDF file not found: {source}")
            root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise UrdfError(f"{path or 'URDF string'}: malformed XML: {e}") from e
    tag = path or "URDF string"
    if root.tag != "robot":
        raise UrdfError(f"{tag}: root element is <{root.tag}>, expected <robot>")
    robot = UrdfRobot(name=root.get("name", "robot"), path=path)
    try:
        for link in root.findall("link"):
            name = link.get("name")
            if not name:
                raise UrdfError("a <link> without a name")
            if name in robot.links:
                raise UrdfError(f"duplicate link {name!r}")
            robot.links[name] = [
                _geometry(c, name, path, package_map, resolve_meshes) for c in link.findall("collision")
            ]
        seen = set()
        for j in root.findall("joint"):
            name, jtype = j.get("name"), j.get("type")
            if not name:
                raise UrdfError("a <joint> without a name")
            if name in seen:
                raise UrdfError(f"duplicate joint {name!r}")
            seen.add(name)
            if jtype not in JOINT_TYPES:
                raise UrdfError(f"joint {name!r}: unknown type {jtype!r}")
            if jtype in ("floating", "planar"):
                raise UrdfError(f"joint {name!r}: {jtype} joints are not supported in a fixed-base arm")
            p, c = j.find("parent"), j.find("child")
            if p is None or c is None:
                raise UrdfError(f"joint {name!r}: needs <parent> and <child>")
            parent, child = p.get("link"), c.get("link")
            for ln in (parent, child):
                if ln not in robot.links:
                    raise UrdfError(f"joint {name!r}: refers to unknown link {ln!r}")
            axis = np.array(_floats(j.find("axis").get("xyz") if j.find("axis") is not None else None,
                                    3, f"joint {name!r} axis", (1.0, 0.0, 0.0)))
            if jtype != "fixed":
                n = np.linalg.norm(axis)
                if n < 1e-9:
                    raise UrdfError(f"joint {name!r}: zero axis")
                axis = axis / n
            lo, hi, vel = -math.inf, math.inf, math.inf
            lim = j.find("limit")
            if jtype in ("revolute", "prismatic"):
                if lim is None:
                    raise UrdfError(f"joint {name!r}: {jtype} joint needs <limit lower upper>")
                lo = _floats(lim.get("lower"), 1, f"joint {name!r} lower limit", (0.0,))[0]
                hi = _floats(lim.get("upper"), 1, f"joint {name!r} upper limit", (0.0,))[0]
                if hi < lo:
                    raise UrdfError(f"joint {name!r}: upper limit {hi} below lower limit {lo}")
            if lim is not None and lim.get("velocity") is not None:
                vel = _floats(lim.get("velocity"), 1, f"joint {name!r} velocity limit")[0]
            mimic = None
            m = j.find("mimic")
            if m is not None:
                if not m.get("joint"):
                    raise UrdfError(f"joint {name!r}: <mimic> without a joint")
                mimic = (m.get("joint"), _floats(m.get("multiplier"), 1, f"joint {name!r} mimic multiplier", (1.0,))[0],
                         _floats(m.get("offset"), 1, f"joint {name!r} mimic offset", (0.0,))[0])
            robot.joints.append(
                UrdfJoint(name, jtype, parent, child, _origin(j, f"joint {name!r}"), axis, lo, hi, vel, mimic)
            )
    except UrdfError as e:
        raise UrdfError(f"{tag}: {e}") from None
    if not robot.links:
        raise UrdfError(f"{tag}: no <link> elements")
    names = {j.name for j in robot.joints}
    for j in robot.joints:
        if j.mimic is not None and j.mimic[0] not in names:
            raise UrdfError(f"{tag}: joint {j.name!r} mimics {j.mimic[0]!r}, which is not a joint")
    childs = [j.child for j in robot.joints]
    dup = {c for c in childs if childs.count(c) > 1}
    if dup:
        raise UrdfError(f"{tag}: links with more than one parent joint: {sorted(dup)}")
    roots = [n for n in robot.links if n not in set(childs)]
    if len(roots) != 1:
        raise UrdfError(f"{tag}: expected one root link, found {roots or 'none (a cycle)'}")
    below = {}
    for j in robot.joints:
        below.setdefault(j.parent, []).append(j.child)
    reached, stack = {roots[0]}, [roots[0]]
    while stack:
        for c in below.get(stack.pop(), ()):
            if c not in reached:
                reached.add(c)
                stack.append(c)
    if len(reached) != len(robot.links):
        raise UrdfError(f"{tag}: links not connected to the root {roots[0]!r} (a cycle of joints): "
                        f"{sorted(set(robot.links) - reached)}")
    return robot
