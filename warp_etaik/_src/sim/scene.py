"""The system rebuilt as a Newton model (:func:`build_newton_model`): both arms from their URDFs with collision
geometry, the attachments and the obstacles, the contact filter that leaves out the pairs the sphere model leaves
out, and the joint maps between the system's joint vector and Newton's.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..model.transforms import pose_to_matrix
from ..model.urdf import UrdfError, resolve_package_path

__all__ = [
    "NewtonScene",
    "SceneShape",
    "build_newton_model",
    "set_gains",
    "DEFAULT_KE",
    "DEFAULT_KD",
    "DEFAULT_ARMATURE",
    "DEFAULT_GAP",
]


DEFAULT_KE = 2000.0  # joint PD stiffness [N m / rad]


DEFAULT_KD = 100.0  # joint PD damping [N m s / rad]


DEFAULT_ARMATURE = 0.1  # reflected rotor inertia added to every joint [kg m^2]


DEFAULT_GAP = 0.05  # contact detection gap [m]


_WORLD, _REF, _TOOL = -1, 0, 1


_ARM_NAMES = ("reference", "tool")


_COLORS = {"reference": (0.35, 0.55, 0.85), "tool": (0.95, 0.6, 0.25), "attachment": (0.35, 0.75, 0.4),
           "world": (0.62, 0.62, 0.62)}


# the HTML player also tells the held object and keep-out volumes (drawn see-through) from other attachments
_PLAYER_COLORS = {**_COLORS, "object": (0.85, 0.3, 0.75), "keepout": (0.75, 0.75, 0.95), "hit": (1.0, 0.25, 0.25)}


# ---------------------------------------------------------------------- data classes
@dataclass(frozen=True)
class SceneShape:
    """One collision shape of the Newton scene (what the recordings draw).

    Attributes:
        body: Newton body index, -1 for world (static) shapes.
        kind: ``"box"``, ``"sphere"``, ``"capsule"``, ``"cylinder"``, ``"mesh"`` or ``"plane"``.
        size: box half extents (3,); sphere (r,); capsule/cylinder (r, half length) [m];
            mesh: scale (3,).
        pose: (7,) shape pose in its body frame [x, y, z, qx, qy, qz, qw].
        group: ``"reference"``, ``"tool"``, ``"attachment"`` or ``"world"``.
        label: Human-readable name.
        vertices: (V, 3) mesh vertices in the shape frame (scaled) for ``"mesh"``, else ``None``.
        faces: (F, 3) mesh triangles for ``"mesh"``, else ``None``.
        index: Newton shape index.
    """

    body: int
    kind: str
    size: tuple
    pose: tuple
    group: str
    label: str
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    index: int = -1


@dataclass(eq=False)
class NewtonScene:
    """A system rebuilt as a Newton model, with the maps between the two.

    Attributes:
        model: The finalized ``newton.Model``.
        coord_index: (dof,) index into Newton's ``joint_q`` of each system joint
            (reference joints first, then tool joints, as in ``system.joint_names``).
        dof_index: (dof,) index into Newton's ``joint_qd`` of each system joint.
        q_hold: (joint_coord_count,) default coordinates: frozen joints (gripper
            fingers...) are held at ``clip(0, lower, upper)`` [rad or m].
        body_labels: (body_count,) ``"reference/<link>"`` / ``"tool/<link>"`` per Newton body.
        shapes: Collision shapes in Newton shape order.
        filtered_pairs: Number of shape pairs excluded as inherent contacts or fixed pairs.
        gap: Contact detection gap [m].
    """

    model: object
    coord_index: np.ndarray
    dof_index: np.ndarray
    q_hold: np.ndarray
    body_labels: list[str]
    shapes: list[SceneShape]
    filtered_pairs: int
    gap: float
    _pipeline: object = field(default=None, repr=False)
    _contacts: object = field(default=None, repr=False)

    def collision_pipeline(self):
        """(pipeline, contacts), created once (Newton's CollisionPipeline)."""
        import newton

        if self._pipeline is None:
            self._pipeline = newton.CollisionPipeline(self.model)
            self._contacts = self._pipeline.contacts()
        return self._pipeline, self._contacts


# ---------------------------------------------------------------------- model building
def build_newton_model(system, *, device="cpu", ke=DEFAULT_KE, kd=DEFAULT_KD, armature=DEFAULT_ARMATURE,
                       gap: float = DEFAULT_GAP, gravity: bool = True, attachment_density: float = 0.0,
                       package_map: dict[str, str] | None = None, ignore_pairs=()) -> NewtonScene:
    """Rebuild a dual-arm system as a Newton model.

    Each arm is imported into its own ``ModelBuilder`` (collision geometry only, no
    visuals, fixed base) and merged with ``add_builder(arm, xform=base, label_prefix=
    "reference"|"tool")``; obstacles become static shapes, attachments shapes on their
    link (``"tcp"`` attachments on the TCP link, offset by ``tcp_offset``). Inherent
    contacts (see :func:`_inherent_pair`) and the shapes of the system's whole fixed pairs
    (``system.fixed_pairs`` with ``kept == 0``: their distance no joint changes) are filtered.

    Args:
        system: A :class:`~warp_etaik.DualArmSystem`.
        device: Warp device of the model.
        ke: Joint PD stiffness, scalar or (dof,) per system joint [N m/rad or N/m];
            frozen joints get the first value.
        kd: Joint PD damping, scalar or (dof,) [N m s/rad or N s/m].
        armature: Inertia added to every joint [kg m^2 or kg]; keeps the explicit PD
            drive stable on light wrist links at millisecond steps.
        gap: Contact detection gap [m]: pairs closer than this are reported.
        gravity: Gravity along -z (9.81 m/s^2) if True, none otherwise.
        attachment_density: Density of attachment shapes [kg/m^3]; 0 keeps them massless
            (collision geometry only, the arm dynamics unchanged).
        package_map: ``{package: folder}`` for ``package://`` mesh URIs (ancestor folders
            of the URDF are searched otherwise).
        ignore_pairs: Extra ``(link_a, link_b)`` name pairs never reported (within one
            arm; obstacle names with ``"world/<name>"``).

    Returns:
        The :class:`NewtonScene`.

    Raises:
        ValueError: a joint of the system is missing in the Newton import, or the
            model has ball/free joints.
    """
    import newton

    g = (0.0, 0.0, -9.81 if gravity else 0.0)
    main = newton.ModelBuilder(gravity=g)
    main.rigid_gap = float(gap)
    maps = _ImportMaps()
    for arm_id, robot in enumerate((system.reference, system.tool)):
        _add_arm(main, maps, arm_id, robot, g, float(gap), package_map)
    _add_obstacles(main, system.obstacles, maps.owners)
    _add_attachments(main, system, maps.link_body, maps.owners, attachment_density)
    nfilt = _filter_inherent(main, system, maps.owners, ignore_pairs)
    model = main.finalize(device=device)
    if model.joint_coord_count != model.joint_dof_count:
        raise ValueError("build_newton_model: ball/free joints are not supported (joint_q and joint_qd differ)")
    coord, dof = _joint_maps(model, system, maps.joint_of)
    scene = NewtonScene(model=model, coord_index=coord, dof_index=dof, q_hold=_hold_values(model),
                        body_labels=maps.body_labels, filtered_pairs=nfilt, gap=float(gap),
                        shapes=_scene_shapes(model, maps.owners, maps.body_labels, system))
    set_gains(scene, ke=ke, kd=kd, armature=armature)
    return scene


@dataclass
class _ImportMaps:
    """Bookkeeping while building: who owns each shape, labels, joint and body indices by name."""

    owners: list = field(default_factory=list)  # per shape: (arm, robot body or obstacle index, attachment index)
    body_labels: list = field(default_factory=list)  # per Newton body: "reference/<link>"
    joint_of: dict = field(default_factory=dict)  # (arm, joint name) -> Newton joint index
    link_body: dict = field(default_factory=dict)  # (arm, link name) -> Newton body index


def _add_arm(main, maps: _ImportMaps, arm_id: int, robot, gravity, gap: float, package_map,
             visuals: bool = False) -> None:
    """Import one URDF into its own builder and merge it at the robot's base pose (with its ``<visual>`` shapes,
    massless and not colliding, when ``visuals``: the recordings' display model)."""
    import newton

    arm = newton.ModelBuilder(gravity=gravity)
    arm.rigid_gap = gap
    arm.add_urdf(_collision_urdf(robot.urdf_path, package_map, keep_visuals=visuals), floating=False,
                 collapse_fixed_joints=False, enable_self_collisions=True)
    j0, b0 = main.joint_count, main.body_count
    main.add_builder(arm, xform=_wp_transform(_root_pose(robot, package_map)), label_prefix=_ARM_NAMES[arm_id])
    for i, lab in enumerate(arm.joint_label):
        maps.joint_of[(arm_id, lab.rsplit("/", 1)[-1])] = j0 + i
    for i, lab in enumerate(arm.body_label):
        link = lab.rsplit("/", 1)[-1]
        maps.link_body[(arm_id, link)] = b0 + i
        maps.body_labels.append(f"{_ARM_NAMES[arm_id]}/{link}")
    body_index = {n: k for k, n in enumerate(robot.body_names)}
    for sh in range(len(maps.owners), main.shape_count):
        link = maps.body_labels[main.shape_body[sh]].split("/", 1)[1]
        # links above robot.base_link (a URDF "world" link...) are fixed: count them as the base
        maps.owners.append((arm_id, body_index.get(link, 0), -1))


_GAIN_NAMES = {"joint_target_ke": "ke", "joint_target_kd": "kd", "joint_armature": "armature"}


def set_gains(scene: NewtonScene, *, ke=DEFAULT_KE, kd=DEFAULT_KD, armature=DEFAULT_ARMATURE) -> None:
    """Write PD gains and armature into the model (scalars or (dof,) per system joint).

    Joints not driven by the trajectory (frozen fingers...) get the first value.
    """
    model = scene.model
    n = model.joint_dof_count
    for name, value in (("joint_target_ke", ke), ("joint_target_kd", kd), ("joint_armature", armature)):
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        if v.size not in (1, len(scene.dof_index)) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{_GAIN_NAMES[name]}: expected a scalar or {len(scene.dof_index)} finite values "
                             f">= 0, got {np.asarray(value).tolist()}")
        full = np.full(n, v[0])
        full[scene.dof_index] = v if v.size > 1 else v[0]
        getattr(model, name).assign(full.astype(np.float32))


def _wp_transform(pose):

    p = np.asarray(pose, dtype=np.float64)
    return wp.transform(wp.vec3(*p[:3]), wp.quat(*p[3:]))


def _collision_urdf(path: str, package_map, keep_visuals: bool = False) -> str:
    """URDF text with mesh paths made absolute (Newton needs no URI resolver) and visuals removed; with
    ``keep_visuals``, the collision geometry of links that have visuals is removed instead."""
    from ..model.urdf import resolve_package_path

    root = ET.parse(path).getroot()
    folder = os.path.dirname(os.path.abspath(path))
    for link in root.findall("link"):
        for vis in link.findall("visual") if keep_visuals else []:  # a visual mesh not on disk is not drawn
            if not _mesh_on_disk(vis, path, package_map):
                link.remove(vis)
        # the display model draws a link's visuals, else its collision shapes: never both (half the prims)
        drop = "visual" if not keep_visuals else "collision" if link.find("visual") is not None else None
        for el in link.findall(drop) if drop else []:
            link.remove(el)
        for mesh in link.iter("mesh"):
            fn = mesh.get("filename", "")
            if fn.startswith("package://"):
                mesh.set("filename", resolve_package_path(fn, path, package_map))
            elif fn.startswith("file://"):
                mesh.set("filename", fn[len("file://"):])
            elif not os.path.isabs(fn):
                mesh.set("filename", os.path.join(folder, fn))
    return ET.tostring(root, encoding="unicode")


def _mesh_on_disk(visual, urdf_path: str, package_map) -> bool:
    """A ``<visual>`` without a mesh, or one whose mesh file resolves to a file."""
    mesh = visual.find("geometry/mesh")
    if mesh is None:
        return True
    try:
        return os.path.isfile(resolve_package_path(mesh.get("filename", ""), urdf_path, package_map))
    except UrdfError:
        return False


def _root_pose(robot, package_map) -> np.ndarray:
    """(7,) world pose of the URDF root such that ``robot.base_link`` lands on ``robot.base_pose``."""
    from ..model.transforms import matrix_to_pose
    from ..model.urdf import parse_urdf

    urdf = parse_urdf(robot.urdf_path, package_map=package_map, resolve_meshes=False)
    t = np.eye(4)
    link = robot.base_link
    while link != urdf.root:
        j = urdf.joint_to(link)
        t = j.origin @ t
        link = j.parent
    return matrix_to_pose(pose_to_matrix(robot.base_pose) @ np.linalg.inv(t))


def _add_obstacles(main, obstacles, owners) -> None:
    from ..model.obstacles import ObstacleBox, ObstacleCapsule, ObstacleSphere

    for k, o in enumerate(obstacles):
        xf = _wp_transform(o.pose)
        if isinstance(o, ObstacleBox):
            h = [0.5 * float(s) for s in o.size]
            main.add_shape_box(-1, xform=xf, hx=h[0], hy=h[1], hz=h[2], label=f"world/{o.name}")
        elif isinstance(o, ObstacleSphere):
            main.add_shape_sphere(-1, xform=xf, radius=float(o.radius), label=f"world/{o.name}")
        elif isinstance(o, ObstacleCapsule):
            main.add_shape_capsule(-1, xform=xf, radius=float(o.radius), half_height=0.5 * float(o.length),
                                   label=f"world/{o.name}")
        else:
            raise ValueError(f"obstacle {o.name!r}: unsupported type {type(o).__name__}")
        owners.append((_WORLD, k, -1))


def _add_attachments(main, system, link_body, owners, density: float) -> None:
    import newton

    for k, att in enumerate(system.attachments):
        arm_id = _ARM_NAMES.index(att.arm)
        robot = (system.reference, system.tool)[arm_id]
        link = robot.tcp_link if att.link == "tcp" else att.link
        frame = pose_to_matrix(robot.tcp_offset) if att.link == "tcp" else np.eye(4)
        body = link_body[(arm_id, link)]
        own = robot.body_index(att.link)
        cfg = newton.ModelBuilder.ShapeConfig(density=float(density), gap=main.rigid_gap)
        for xf, kind, size in _attachment_primitives(att, frame):
            label = f"{att.arm}/{att.name}"
            if kind == "box":
                main.add_shape_box(body, xform=xf, hx=size[0], hy=size[1], hz=size[2], cfg=cfg, label=label)
            elif kind == "sphere":
                main.add_shape_sphere(body, xform=xf, radius=size[0], cfg=cfg, label=label)
            elif kind == "capsule":
                main.add_shape_capsule(body, xform=xf, radius=size[0], half_height=size[1], cfg=cfg, label=label)
            else:
                main.add_shape_cylinder(body, xform=xf, radius=size[0], half_height=size[1], cfg=cfg, label=label)
            owners.append((arm_id, own, k))


def _attachment_primitives(att, frame: np.ndarray):
    """(transform, kind, size) of an attachment in its Newton body's frame."""
    from ..model.transforms import matrix_to_pose

    if att.kind in ("box", "sphere", "cylinder", "capsule"):
        xf = _wp_transform(matrix_to_pose(frame @ pose_to_matrix(np.asarray(att.offset, dtype=np.float64))))
        s = [float(v) for v in att.size]
        size = [0.5 * v for v in s] if att.kind == "box" else s[:1] if att.kind == "sphere" else [s[0], 0.5 * s[1]]
        return [(xf, att.kind, size)]
    out = []  # raw spheres
    for x, y, z, r in np.asarray(att.spheres, dtype=np.float64).reshape(-1, 4):
        c = frame @ np.array([x, y, z, 1.0])
        out.append((_wp_transform([*c[:3], 0, 0, 0, 1]), "sphere", [float(r)]))
    return out


# ---------------------------------------------------------------------- contact filter
def _robot_tables(robot):
    """Movable flag, rigid group and children of every body of one robot."""
    parent, dof = robot.body_parent, robot.body_dof
    n = len(parent)
    movable = np.zeros(n, dtype=bool)
    group = np.arange(n)
    for b in range(n):
        p = parent[b]
        movable[b] = dof[b] >= 0 or (p >= 0 and movable[p])
        if p >= 0 and dof[b] < 0:  # fixed or frozen joint: same rigid group as the parent
            group[b] = group[p]
    children = [set(np.nonzero(parent == b)[0].tolist()) for b in range(n)]
    return movable, group, children


def _same_arm_inherent(robot, tables, a: int, b: int) -> bool:
    """Same arm: same body, same rigid group, neighbouring groups, or the robot's ignore pairs."""
    _, group, _ = tables
    ga, gb = group[a], group[b]
    if ga == gb or (min(a, b), max(a, b)) in robot.ignore_pairs:
        return True
    pa = robot.body_parent[ga]
    pb = robot.body_parent[gb]
    return (pa >= 0 and group[pa] == gb) or (pb >= 0 and group[pb] == ga)


def _attachment_ignores(att, robot, tables, own: int, other_arm: int, other_body: int, arm_id: int) -> bool:
    """The system's attachment rule: own body, its parent and children, ``ignore`` links, ``ignore_arm``."""
    if other_arm != arm_id:
        return False
    if att.ignore_arm:
        return True
    names = {own, int(robot.body_parent[own])} | tables[2][own] | {robot.body_index(n) for n in att.ignore}
    return other_body in names


def _inherent_pair(system, tables, extra: set, oa: tuple, ob: tuple) -> bool:
    """True when a shape pair is never reported as a contact.

    Ignored: world vs world; world vs a body rigidly fixed to the world (a base on its
    table); two world-fixed bodies (the two bases); within one arm the same body, one
    rigid group, neighbouring rigid groups (one movable joint apart) and the robot's
    ``ignore_pairs``; an attachment vs its own body, that body's parent and children,
    its ``ignore`` links (its whole arm with ``ignore_arm``), and itself; ``extra``.
    """
    (arm_a, body_a, att_a), (arm_b, body_b, att_b) = oa, ob
    robots = (system.reference, system.tool)
    fixed_a = arm_a == _WORLD or not tables[arm_a][0][body_a]
    fixed_b = arm_b == _WORLD or not tables[arm_b][0][body_b]
    if fixed_a and fixed_b:
        return True
    if _pair_names(system, oa, ob) in extra:
        return True
    if att_a >= 0 and att_a == att_b:
        return True
    for att, own, arm, o_arm, o_body in ((att_a, body_a, arm_a, arm_b, body_b), (att_b, body_b, arm_b, arm_a, body_a)):
        if att >= 0 and _attachment_ignores(system.attachments[att], robots[arm], tables[arm], own, o_arm, o_body, arm):
            return True
    if arm_a == arm_b and att_a < 0 and att_b < 0:
        return _same_arm_inherent(robots[arm_a], tables[arm_a], body_a, body_b)
    return False


def _pair_names(system, oa, ob) -> frozenset:
    def name(o):
        arm, idx, _ = o
        if arm == _WORLD:
            return f"world/{system.obstacles[idx].name}"
        return (system.reference, system.tool)[arm].body_names[idx]

    return frozenset((name(oa), name(ob)))


def _collider_name(system, owner) -> str:
    """The name ``system.fixed_pairs`` gives a shape's owner: ``world/<obstacle>``, ``attachment/<name>`` or
    ``reference/<link>`` / ``tool/<link>``."""
    arm, idx, att = owner
    if arm == _WORLD:
        return f"world/{system.obstacles[idx].name}"
    if att >= 0:
        return f"attachment/{system.attachments[att].name}"
    return f"{_ARM_NAMES[arm]}/{(system.reference, system.tool)[arm].body_names[idx]}"


def _filter_inherent(main, system, owners, ignore_pairs) -> int:
    """Add Newton collision filter pairs for every inherent shape pair, and for the shapes of every pair in
    ``system.fixed_pairs`` whose sphere pairs are all fixed (its distance no joint changes: the UR5 shoulder
    link turning above its table); returns their number."""
    from newton import ShapeFlags

    tables = [_robot_tables(system.reference), _robot_tables(system.tool)]
    extra = {frozenset(p) for p in ignore_pairs}
    fixed = {frozenset((p.a, p.b)) for p in getattr(system, "fixed_pairs", ()) if p.kept == 0}
    names = [_collider_name(system, o) for o in owners]
    shapes = [s for s in range(main.shape_count) if main.shape_flags[s] & ShapeFlags.COLLIDE_SHAPES]
    n = 0
    for i, a in enumerate(shapes):
        for b in shapes[i + 1:]:
            if main.shape_body[a] == main.shape_body[b] and main.shape_body[a] >= 0:
                continue  # Newton never tests shapes of one body
            if (frozenset((names[a], names[b])) in fixed
                    or _inherent_pair(system, tables, extra, owners[a], owners[b])):
                main.add_shape_collision_filter_pair(a, b)
                n += 1
    return n


# ---------------------------------------------------------------------- joint maps and shapes
def _joint_maps(model, system, joint_of) -> tuple[np.ndarray, np.ndarray]:
    qs, qds = model.joint_q_start.numpy(), model.joint_qd_start.numpy()
    coord, dof = [], []
    for arm_id, robot in enumerate((system.reference, system.tool)):
        for name in robot.joint_names:
            j = joint_of.get((arm_id, name))
            if j is None or qds[j + 1] - qds[j] != 1:
                raise ValueError(f"{_ARM_NAMES[arm_id]} joint {name!r} is not a 1-DoF joint of the Newton import")
            coord.append(int(qs[j]))
            dof.append(int(qds[j]))
    return np.asarray(coord, dtype=np.int64), np.asarray(dof, dtype=np.int64)


def _hold_values(model) -> np.ndarray:
    lo = model.joint_limit_lower.numpy().astype(np.float64)
    hi = model.joint_limit_upper.numpy().astype(np.float64)
    return np.clip(0.0, lo, hi)


def _scene_shapes(model, owners, body_labels, system) -> list[SceneShape]:
    from newton import GeoType, ShapeFlags

    kinds = {GeoType.BOX: "box", GeoType.SPHERE: "sphere", GeoType.CAPSULE: "capsule", GeoType.CYLINDER: "cylinder",
             GeoType.MESH: "mesh", GeoType.CONVEX_MESH: "mesh", GeoType.PLANE: "plane"}
    types, scale = model.shape_type.numpy(), model.shape_scale.numpy().astype(np.float64)
    xf, bodies = model.shape_transform.numpy().astype(np.float64), model.shape_body.numpy()
    flags = model.shape_flags.numpy()
    out = []
    for s in range(model.shape_count):
        kind = kinds.get(GeoType(int(types[s])))
        if kind is None or not flags[s] & ShapeFlags.COLLIDE_SHAPES:
            continue
        arm, idx, att = owners[s]
        group = "world" if arm == _WORLD else ("attachment" if att >= 0 else _ARM_NAMES[arm])
        label = (f"world/{system.obstacles[idx].name}" if arm == _WORLD else
                 f"{_ARM_NAMES[arm]}/{system.attachments[att].name}" if att >= 0 else body_labels[int(bodies[s])])
        size = {"box": scale[s], "sphere": scale[s, :1], "capsule": scale[s, :2], "cylinder": scale[s, :2]}
        verts = faces = None
        if kind == "mesh":
            src = model.shape_source[s]
            verts = np.asarray(src.vertices, dtype=np.float64) * scale[s]
            faces = np.asarray(src.indices, dtype=np.int64).reshape(-1, 3)
        out.append(SceneShape(body=int(bodies[s]), kind=kind, size=tuple(size.get(kind, scale[s]).tolist()),
                              pose=tuple(xf[s].tolist()), group=group, label=label, vertices=verts, faces=faces,
                              index=s))
    return out
