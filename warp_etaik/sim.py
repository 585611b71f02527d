"""Newton validation of timed joint trajectories: PD tracking, contacts, recordings.

A :class:`~warp_etaik.system.DualArmSystem` is rebuilt as a Newton model (both arms
from their URDF collision geometry, fixed bases, world obstacles as static shapes,
attachments as shapes on their links). :func:`simulate` drives the joints along a
timed trajectory with joint PD drives plus gravity compensation (optionally the full
computed-torque feed-forward; Featherstone, gravity on), then checks the *executed*
motion: joint tracking error, relative TCP pose, Newton's collision pipeline and, as a
cross-check, the library's own sphere model. :func:`warp_etaik.recording.write_recording` writes what
happened as a self-contained HTML player, a time-sampled USD stage and a replayable recording (through
Newton's ``ViewerUSD`` and ``ViewerFile``) or a GLB snapshot. See ``docs/simulation.md``.

Body mapping: URDFs are imported with ``collapse_fixed_joints=False``, so every URDF
link is exactly one Newton body and joints and bodies are found by name. Collapsing
would fold fixed children (flange, hand, TCP link) into their parents, so links that
attachments name would no longer exist; the price is a few massless zero-DoF bodies,
which Featherstone handles without cost to accuracy.
"""

from __future__ import annotations

import math
import os
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .transforms import pose_to_matrix

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = [
    "NewtonScene",
    "SceneShape",
    "SimulationResult",
    "CollisionEvent",
    "build_newton_model",
    "contact_distances",
    "set_gains",
    "simulate",
    "DEFAULT_DT",
    "DEFAULT_KE",
    "DEFAULT_KD",
    "DEFAULT_ARMATURE",
    "DEFAULT_GAP",
    "DEFAULT_TOLERANCE",
]

DEFAULT_DT = 1e-3  # control period [s]
DEFAULT_KE = 2000.0  # joint PD stiffness [N m / rad]
DEFAULT_KD = 100.0  # joint PD damping [N m s / rad]
DEFAULT_ARMATURE = 0.1  # reflected rotor inertia added to every joint [kg m^2]
DEFAULT_GAP = 0.05  # contact detection gap [m]
DEFAULT_TOLERANCE = 1e-3  # penetration deeper than this is a collision [m]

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


@dataclass(frozen=True)
class CollisionEvent:
    """A body pair that came closer than ``-tolerance`` (penetrated).

    Attributes:
        body_a, body_b: Body labels (``"reference/<link>"``, ``"world/<obstacle>"``), sorted.
        first_time: First sample time with penetration [s].
        min_distance: Deepest signed distance seen [m] (negative).
        time_of_min: Sample time of the deepest penetration [s].
    """

    body_a: str
    body_b: str
    first_time: float
    min_distance: float
    time_of_min: float


@dataclass(eq=False)
class SimulationResult:
    """What the simulated robots did.

    Attributes:
        t: (N,) trajectory sample times [s].
        q: (N, dof) executed joints at the sample times [rad].
        qd: (N, dof) executed joint velocities [rad/s].
        q_target: (N, dof) commanded joints (the trajectory) [rad].
        tracking_error: (N,) max abs joint error per sample [rad].
        max_tracking_error: Largest entry of ``tracking_error`` [rad].
        relative_pose: (N, 7) executed tool TCP in the reference TCP frame (library FK).
        min_distance_newton: (N,) smallest signed distance between non-inherent body
            pairs from Newton's collision pipeline [m]; ``inf`` where no pair is closer
            than the detection gap, NaN at samples skipped by ``contact_stride``;
            ``None`` when contacts were not checked.
        closest_pair: (N, 2) Newton body indices of that pair (-1: world), -2 where none.
        closest_shapes: (N, 2) Newton shape indices of that pair (``SceneShape.index``), -1 where none.
        min_distance_spheres: (N,) the library's sphere-model clearance [m].
        collided: Penetration deeper than ``tolerance`` anywhere (Newton when contacts
            were checked, else the sphere model).
        first_collision_time: Time of the first such sample [s], or ``None``.
        collisions: One :class:`CollisionEvent` per penetrating body pair.
        record_t: (N_rec,) times of the recorded frames [s].
        body_poses: (N_rec, body_count, 7) Newton body poses at ``record_t``.
        body_labels: (body_count,) labels of the Newton bodies.
        shapes: The scene's collision shapes (for :func:`warp_etaik.recording.write_recording`).
        tolerance: Penetration tolerance used [m].
        stats: Simulation settings and timings (``steps``, ``wall_time_s``,
            ``steps_per_second``, ``dt``, ``substeps``, ``ke``, ``kd``...).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_target: np.ndarray
    tracking_error: np.ndarray
    max_tracking_error: float
    relative_pose: np.ndarray
    min_distance_newton: np.ndarray | None
    closest_pair: np.ndarray | None
    closest_shapes: np.ndarray | None
    min_distance_spheres: np.ndarray
    collided: bool
    first_collision_time: float | None
    collisions: list[CollisionEvent]
    record_t: np.ndarray
    body_poses: np.ndarray
    body_labels: list[str]
    shapes: list[SceneShape]
    tolerance: float
    stats: dict

    def summary(self) -> str:
        """One line: duration, tracking error, clearance, collision."""
        d = self.min_distance_newton
        dn = "n/a" if d is None else f"{np.nanmin(d):.4f} m"
        hit = f"COLLISION at t={self.first_collision_time:.3f} s" if self.collided else "no collision"
        return (f"{self.t[-1] - self.t[0]:.3f} s, max tracking error {self.max_tracking_error:.4f} rad, "
                f"min distance newton {dn} / spheres {np.min(self.min_distance_spheres):.4f} m, {hit}")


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
        system: A :class:`~warp_etaik.system.DualArmSystem`.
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
    import warp as wp

    p = np.asarray(pose, dtype=np.float64)
    return wp.transform(wp.vec3(*p[:3]), wp.quat(*p[3:]))


def _collision_urdf(path: str, package_map, keep_visuals: bool = False) -> str:
    """URDF text with mesh paths made absolute (Newton needs no URI resolver) and visuals removed; with
    ``keep_visuals``, the collision geometry of links that have visuals is removed instead."""
    from .urdf import resolve_package_path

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
    from .urdf import UrdfError, resolve_package_path

    mesh = visual.find("geometry/mesh")
    if mesh is None:
        return True
    try:
        return os.path.isfile(resolve_package_path(mesh.get("filename", ""), urdf_path, package_map))
    except UrdfError:
        return False


def _root_pose(robot, package_map) -> np.ndarray:
    """(7,) world pose of the URDF root such that ``robot.base_link`` lands on ``robot.base_pose``."""
    from .transforms import matrix_to_pose
    from .urdf import parse_urdf

    urdf = parse_urdf(robot.urdf_path, package_map=package_map, resolve_meshes=False)
    t = np.eye(4)
    link = robot.base_link
    while link != urdf.root:
        j = urdf.joint_to(link)
        t = j.origin @ t
        link = j.parent
    return matrix_to_pose(pose_to_matrix(robot.base_pose) @ np.linalg.inv(t))


def _add_obstacles(main, obstacles, owners) -> None:
    from .obstacles import ObstacleBox, ObstacleCapsule, ObstacleSphere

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
    from .transforms import matrix_to_pose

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


# ---------------------------------------------------------------------- trajectory handling
def _trajectory_arrays(system, trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated ``t (N,)``, ``q (N, dof)``, ``qd (N, dof)`` float64 (qd by finite differences if absent)."""
    t = np.asarray(getattr(trajectory, "t", None), dtype=np.float64).reshape(-1)
    q = np.asarray(getattr(trajectory, "q", None), dtype=np.float64)
    if t.size == 0 or q.ndim != 2 or q.shape != (t.size, system.dof):
        raise ValueError(f"trajectory: need t (N,) and q (N, {system.dof}); got t {t.shape}, q {q.shape}")
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)) or not np.all(np.isfinite(q)):
        raise ValueError("trajectory: t must be finite and strictly increasing and q finite")
    qd = getattr(trajectory, "qd", None)
    if qd is None:
        qd = np.gradient(q, t, axis=0) if t.size > 1 else np.zeros_like(q)
    qd = np.asarray(qd, dtype=np.float64)
    if qd.shape != q.shape or not np.all(np.isfinite(qd)):
        raise ValueError(f"trajectory: qd must be finite with shape {q.shape}, got {qd.shape}")
    return t, q, qd


def _hermite(t: np.ndarray, q: np.ndarray, qd: np.ndarray, tq: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cubic Hermite interpolation of (q, qd) samples at times ``tq`` (clamped to the ends): position,
    velocity and acceleration."""
    if t.size == 1:
        return np.repeat(q, tq.size, axis=0), np.zeros((tq.size, q.shape[1])), np.zeros((tq.size, q.shape[1]))
    tq = np.clip(tq, t[0], t[-1])
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = ((tq - t[i])[:, None]) / h
    p0, p1, m0, m1 = q[i], q[i + 1], qd[i] * h, qd[i + 1] * h
    s2, s3 = s * s, s * s * s
    pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
    vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / h
    acc = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (6 - 12 * s) * p1 + (6 * s - 2) * m1) / (h * h)
    return pos, vel, acc


def _interp_rows(tx: np.ndarray, x: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of ``x`` (at times ``tx``) at times ``tq``."""
    if tx.size == 1:
        return np.repeat(x, tq.size, axis=0)
    i = np.clip(np.searchsorted(tx, tq, side="right") - 1, 0, tx.size - 2)
    w = np.clip((tq - tx[i]) / (tx[i + 1] - tx[i]), 0.0, 1.0)[:, None]
    return (1 - w) * x[i] + w * x[i + 1]


# ---------------------------------------------------------------------- simulation
def simulate(system, trajectory, *, device="cpu", dt: float = DEFAULT_DT, substeps: int = 1, ke=DEFAULT_KE,
             kd=DEFAULT_KD, armature=DEFAULT_ARMATURE, gravity_compensation: bool = True,
             inertial_feedforward: bool = False, check_contacts: bool = True, contact_stride: int = 1,
             gap: float = DEFAULT_GAP,
             tolerance: float = DEFAULT_TOLERANCE, record_every: float = 1.0 / 30.0,
             scene: NewtonScene | None = None) -> SimulationResult:
    """Track a timed joint trajectory in Newton and check the executed motion.

    The joints start at ``q[0]`` with velocity ``qd[0]``. Every control period ``dt``
    the PD targets (position and velocity, a cubic Hermite interpolation of the
    samples, held over the period, taken at its middle) and the gravity compensation
    torque ``g(q)`` are updated; Featherstone then takes ``substeps`` steps of
    ``dt / substeps``. Contacts do not push the arms (no contact forces): the check is
    kinematic on the executed motion. After the run, at every trajectory sample time
    the executed joints are interpolated from the per-step history and evaluated: the
    tracking error, the relative TCP pose and sphere clearance (library FK and sphere
    model) and Newton's collision pipeline distances.

    Args:
        system: A :class:`~warp_etaik.system.DualArmSystem`.
        trajectory: Object with ``t (N,)`` [s], ``q (N, dof)`` [rad] and ``qd (N, dof)``
            [rad/s] (``qd`` optional: finite differences); e.g. a
            :class:`~warp_etaik.timing.TimedTrajectory`.
        device: Warp device.
        dt: Control period [s] (targets and gravity compensation updated).
        substeps: Physics steps per control period.
        ke: PD stiffness, scalar or (dof,) [N m/rad].
        kd: PD damping, scalar or (dof,) [N m s/rad].
        armature: Joint armature, scalar or (dof,) [kg m^2].
        gravity_compensation: Add ``g(q)`` (Newton inverse dynamics) as feed-forward torque.
        inertial_feedforward: Also add ``M(q) qdd_ref + C(q, qd) qd`` (computed torque: Newton inverse
            dynamics at the executed state, ``qdd_ref`` the acceleration of the interpolated targets).
            It removes most of the lag of PD with gravity compensation alone (docs/simulation.md).
        check_contacts: Run Newton's collision pipeline at the sample times.
        contact_stride: Check every ``contact_stride``-th sample (and the last one);
            unchecked samples get NaN in ``min_distance_newton``. Mesh-heavy URDFs cost
            tens of ms per check on CPU, primitives about one.
        gap: Contact detection gap [m] (used when ``scene`` is built here).
        tolerance: Penetration depth below which a contact is a collision [m].
        record_every: Period of the recorded frames [s].
        scene: A prebuilt :class:`NewtonScene` (gains and armature are overwritten).

    Returns:
        The :class:`SimulationResult`.

    Raises:
        ValueError: malformed trajectory or parameters.
    """
    t, q_ref, qd_ref = _trajectory_arrays(system, trajectory)
    if not dt > 0 or int(substeps) < 1 or int(contact_stride) < 1 or not record_every > 0 or not tolerance >= 0:
        raise ValueError("simulate: need dt > 0, substeps >= 1, contact_stride >= 1, record_every > 0 and "
                         "tolerance >= 0")
    if scene is None:
        scene = build_newton_model(system, device=device, ke=ke, kd=kd, armature=armature, gap=gap)
    else:
        set_gains(scene, ke=ke, kd=kd, armature=armature)
    hist = _run_pd(scene, t, q_ref, qd_ref, float(dt), int(substeps), gravity_compensation,
                   inertial=bool(inertial_feedforward))
    stats = hist[3]
    stats.update(dt=float(dt), substeps=int(substeps), ke=np.asarray(ke).tolist(), kd=np.asarray(kd).tolist(),
                 armature=np.asarray(armature).tolist(), gravity_compensation=bool(gravity_compensation),
                 inertial_feedforward=bool(inertial_feedforward), gap=scene.gap, filtered_pairs=scene.filtered_pairs,
                 solver="SolverFeatherstone")
    return _evaluate(system, scene, t, q_ref, hist, device=device, check_contacts=check_contacts,
                     contact_stride=int(contact_stride), tolerance=float(tolerance), record_every=float(record_every))


def _evaluate(system, scene: NewtonScene, t, q_ref, hist, *, device, check_contacts: bool, contact_stride: int,
              tolerance: float, record_every: float) -> SimulationResult:
    """Executed joints at the sample times -> tracking, clearance, contacts and recorded frames."""
    hist_t, hist_q, hist_qd, stats = hist
    q_full = _interp_rows(hist_t, hist_q, t)
    q_exec = q_full[:, scene.coord_index]
    track = np.max(np.abs(q_exec - q_ref), axis=1)
    d_sph = system.min_distance(q_exec, device=device)
    tic = time.perf_counter()
    contacts = _newton_distances(scene, q_full, t, tolerance, contact_stride) if check_contacts else None
    stats["contact_time_s"] = time.perf_counter() - tic
    record_t = np.clip(np.arange(t[0], t[-1] + 0.5 * record_every, record_every), t[0], t[-1])
    d_new, pair, events, shapes = contacts if contacts is not None else (None, None, [], None)
    hit = (d_new if d_new is not None else d_sph) < -tolerance
    return SimulationResult(
        t=t, q=q_exec, qd=_interp_rows(hist_t, hist_qd, t)[:, scene.dof_index], q_target=q_ref,
        tracking_error=track, max_tracking_error=float(track.max()),
        relative_pose=system.relative_pose(q_exec, device=device), min_distance_newton=d_new, closest_pair=pair,
        closest_shapes=shapes, min_distance_spheres=d_sph, collided=bool(hit.any()),
        first_collision_time=float(t[np.argmax(hit)]) if hit.any() else None, collisions=events,
        record_t=record_t, body_poses=_body_poses(scene, _interp_rows(hist_t, hist_q, record_t)),
        body_labels=list(scene.body_labels), shapes=list(scene.shapes), tolerance=tolerance, stats=stats)


def _targets(scene: NewtonScene, t, q_ref, qd_ref, dt: float, n_ctrl: int) -> tuple[np.ndarray, ...]:
    """(n_ctrl, coords) position, (n_ctrl, dofs) velocity and (n_ctrl, dofs) acceleration targets, frozen
    joints held."""
    tc = t[0] + (np.arange(n_ctrl) + 0.5) * dt
    pos, vel, acc = _hermite(t, q_ref, qd_ref, tc)
    if tc.size and tc[-1] > t[-1]:  # past the end: hold the final sample
        pos[tc > t[-1]], vel[tc > t[-1]], acc[tc > t[-1]] = q_ref[-1], 0.0, 0.0
    tq = np.tile(scene.q_hold, (n_ctrl, 1))
    tqd = np.zeros((n_ctrl, scene.model.joint_dof_count))
    tqdd = np.zeros_like(tqd)
    tq[:, scene.coord_index] = pos
    tqd[:, scene.dof_index] = vel
    tqdd[:, scene.dof_index] = acc
    return tq.astype(np.float32), tqd.astype(np.float32), tqdd.astype(np.float32)


@wp.kernel
def _load_targets(period: wp.array[wp.int32], tq: wp.array2d[wp.float32], tqd: wp.array2d[wp.float32],
                  tqdd: wp.array2d[wp.float32], out_q: wp.array[wp.float32], out_qd: wp.array[wp.float32],
                  out_qdd: wp.array[wp.float32]):
    i = wp.tid()
    j = period[0]
    if i < out_q.shape[0]:
        out_q[i] = tq[j, i]
    if i < out_qd.shape[0]:
        out_qd[i] = tqd[j, i]
        out_qdd[i] = tqdd[j, i]


@wp.kernel
def _record(period: wp.array[wp.int32], substeps: int, sub: int, q: wp.array[wp.float32],
            qd: wp.array[wp.float32], hq: wp.array2d[wp.float32], hqd: wp.array2d[wp.float32]):
    i = wp.tid()
    k = period[0] * substeps + sub + 1
    if i < q.shape[0]:
        hq[k, i] = q[i]
    if i < qd.shape[0]:
        hqd[k, i] = qd[i]


@wp.kernel
def _advance(period: wp.array[wp.int32]):
    period[0] = period[0] + 1


@dataclass
class _PdLoop:
    """Device buffers and the per-control-period step of the PD tracking loop."""

    model: object
    solver: object
    states: tuple
    ctrl: object
    tq: object
    tqd: object
    tqdd: object
    qdd: object  # (dofs,) this period's acceleration target
    inertia: object  # None, or the (articulations, n, n) mass matrix and (dofs,) bias buffers of the feed-forward
    hq: object
    hqd: object
    period: object
    substeps: int
    h: float
    gravity_comp: bool

    def body(self, parity: int) -> None:
        """One control period: load targets, feed-forward torque, ``substeps`` physics steps, record."""
        import newton

        model, ctrl, n = self.model, self.ctrl, max(self.model.joint_coord_count, self.model.joint_dof_count)
        a, b = self.states if parity == 0 else self.states[::-1]
        wp.launch(_load_targets, dim=n, inputs=[self.period, self.tq, self.tqd, self.tqdd],
                  outputs=[ctrl.joint_target_q, ctrl.joint_target_qd, self.qdd], device=model.device)
        if self.inertia is not None:  # computed torque: M(q) qdd_target + C(q, qd) qd (+ g(q))
            mass, coriolis, gravity = self.inertia  # gravity stays zero without gravity compensation
            newton.eval_inverse_dynamics_passive(model, a, mass_matrix=mass, coriolis_force=coriolis,
                                                 gravity_force=gravity if self.gravity_comp else None)
            newton.eval_inverse_dynamics_force(model, a, mass_matrix=mass, joint_qdd=self.qdd, coriolis_force=coriolis,
                                               gravity_force=gravity, joint_f=ctrl.joint_f)
        elif self.gravity_comp:
            newton.eval_inverse_dynamics_passive(model, a, gravity_force=ctrl.joint_f)
        for sub in range(self.substeps):
            a.clear_forces()
            self.solver.step(a, b, ctrl, None, self.h)
            a, b = b, a
            wp.launch(_record, dim=n, inputs=[self.period, self.substeps, sub, a.joint_q, a.joint_qd],
                      outputs=[self.hq, self.hqd], device=model.device)
        wp.launch(_advance, dim=1, inputs=[self.period], device=model.device)


def _reset(loop: _PdLoop, q0: np.ndarray, qd0: np.ndarray) -> None:
    """Initial state, first history row, period counter 0 (also undoes a capture's trial run)."""
    import newton

    s0 = loop.states[0]
    s0.joint_q.assign(q0.astype(np.float32))
    s0.joint_qd.assign(qd0.astype(np.float32))
    newton.eval_fk(loop.model, s0.joint_q, s0.joint_qd, s0)
    loop.hq.zero_()
    loop.hqd.zero_()
    wp.copy(loop.hq, wp.array(q0[None].astype(np.float32), dtype=wp.float32, device=loop.model.device))
    wp.copy(loop.hqd, wp.array(qd0[None].astype(np.float32), dtype=wp.float32, device=loop.model.device))
    loop.period.zero_()


def _make_loop(scene: NewtonScene, targets, n_steps: int, substeps: int, h: float, gravity_comp: bool,
               inertial: bool) -> _PdLoop:
    import newton

    model, dev = scene.model, scene.model.device
    tq_np, tqd_np, tqdd_np = targets
    inertia = None
    if inertial:
        n = model.max_dofs_per_articulation
        inertia = (wp.zeros((model.articulation_count, n, n), dtype=wp.float32, device=dev),
                   wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev),
                   wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev))
    hq = wp.zeros((n_steps + 1, model.joint_coord_count), dtype=wp.float32, device=dev)
    hqd = wp.zeros((n_steps + 1, model.joint_dof_count), dtype=wp.float32, device=dev)
    return _PdLoop(model=model, solver=newton.solvers.SolverFeatherstone(model), states=(model.state(), model.state()),
                   ctrl=model.control(),
                   tq=wp.array(tq_np, dtype=wp.float32, device=dev), tqd=wp.array(tqd_np, dtype=wp.float32, device=dev),
                   tqdd=wp.array(tqdd_np, dtype=wp.float32, device=dev),
                   qdd=wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev), inertia=inertia, hq=hq, hqd=hqd,
                   period=wp.zeros(1, dtype=wp.int32, device=dev), substeps=substeps, h=h,
                   gravity_comp=gravity_comp)


def _capture(loop: _PdLoop, parities: int):
    """Graphs of one control period per state parity, or ``None`` where capture is unavailable."""
    try:
        graphs = []
        for parity in range(parities):
            with wp.ScopedCapture(device=loop.model.device) as cap:
                loop.body(parity)
            graphs.append(cap.graph)
        return graphs
    except Exception:  # capture unsupported here: run eagerly (identical arithmetic)
        return None


def _run_pd(scene: NewtonScene, t, q_ref, qd_ref, dt: float, substeps: int, gravity_comp: bool,
            use_graph: bool = True, inertial: bool = False):
    """Step Featherstone along the targets; returns per-step times, joint_q, joint_qd and timing stats.

    One control period (target load, gravity compensation, ``substeps`` steps, history
    record) is captured as a Warp graph and replayed (on CPU too): the loop then costs
    no Python per kernel launch.
    """
    model = scene.model
    n_ctrl = int(math.ceil((t[-1] - t[0]) / dt - 1e-9))
    targets = _targets(scene, t, q_ref, qd_ref, dt, max(n_ctrl, 1))
    q0 = scene.q_hold.copy()
    q0[scene.coord_index] = q_ref[0]
    qd0 = np.zeros(model.joint_dof_count)
    qd0[scene.dof_index] = qd_ref[0]
    loop = _make_loop(scene, targets, n_ctrl * substeps, substeps, dt / substeps, gravity_comp, inertial)
    parities = 1 if substeps % 2 == 0 else 2
    _reset(loop, q0, qd0)
    graphs = _capture(loop, parities) if use_graph and n_ctrl > 0 else None
    _reset(loop, q0, qd0)
    start = time.perf_counter()
    for j in range(n_ctrl):
        if graphs is None:
            loop.body(j % parities)
        else:
            wp.capture_launch(graphs[j % parities])
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - start
    hq, hqd = loop.hq.numpy().astype(np.float64), loop.hqd.numpy().astype(np.float64)
    if not np.all(np.isfinite(hq)):
        raise FloatingPointError("simulate: the simulation diverged (NaN); lower dt or the gains, raise armature")
    steps = n_ctrl * substeps
    stats = dict(steps=steps, wall_time_s=wall, steps_per_second=steps / wall if wall > 0 else float("inf"),
                 graph=graphs is not None)
    return t[0] + np.arange(steps + 1) * (dt / substeps), hq, hqd, stats


def _body_poses(scene: NewtonScene, q_full: np.ndarray) -> np.ndarray:
    """(F, coords) Newton joint coordinates -> (F, bodies, 7) body poses (Newton FK)."""
    import newton

    model = scene.model
    state = model.state()
    out = np.empty((len(q_full), model.body_count, 7))
    for f, q in enumerate(q_full):
        state.joint_q.assign(q.astype(np.float32))
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        out[f] = state.body_q.numpy()
    return out


# ---------------------------------------------------------------------- contacts
def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (n, 3) vectors by (n, 4) quaternions [qx, qy, qz, qw]."""
    u, w = quat[:, :3], quat[:, 3:4]
    tt = 2.0 * np.cross(u, v)
    return v + w * tt + np.cross(u, tt)


def contact_distances(scene: NewtonScene, body_q: np.ndarray):
    """Signed distances of the contacts currently in the scene's contact buffer.

    Distance = ``n . (p1_world - p0_world) - (margin0 + margin1)`` (Newton's
    ``contact_surface_separation``): positive a gap, negative a penetration.

    Args:
        scene: The scene whose collision pipeline has just run.
        body_q: (bodies, 7) body poses used for that run.

    Returns:
        ``(distance, body0, body1, shape0, shape1)``, each (C,); bodies are -1 for world shapes.
    """
    _, c = scene.collision_pipeline()
    n = int(c.rigid_contact_count.numpy()[0])
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return np.zeros(0), empty, empty, empty, empty
    shape_body = scene.model.shape_body.numpy()
    s0, s1 = c.rigid_contact_shape0.numpy()[:n], c.rigid_contact_shape1.numpy()[:n]
    b0, b1 = shape_body[s0].astype(np.int64), shape_body[s1].astype(np.int64)
    ident = np.array([0, 0, 0, 0, 0, 0, 1.0])
    x0 = np.where(b0[:, None] >= 0, body_q[b0], ident)
    x1 = np.where(b1[:, None] >= 0, body_q[b1], ident)
    p0 = _rotate(x0[:, 3:], c.rigid_contact_point0.numpy()[:n].astype(np.float64)) + x0[:, :3]
    p1 = _rotate(x1[:, 3:], c.rigid_contact_point1.numpy()[:n].astype(np.float64)) + x1[:, :3]
    normal = c.rigid_contact_normal.numpy()[:n].astype(np.float64)
    margin = c.rigid_contact_margin0.numpy()[:n] + c.rigid_contact_margin1.numpy()[:n]
    return np.einsum("ij,ij->i", normal, p1 - p0) - margin, b0, b1, s0.astype(np.int64), s1.astype(np.int64)


def _contact_names(scene: NewtonScene) -> list[str]:
    """Per Newton shape: its body label, or ``world/<obstacle>`` for static shapes."""
    bodies = scene.model.shape_body.numpy()
    labels = scene.model.shape_label
    return [scene.body_labels[b] if b >= 0 else str(labels[s]) for s, b in enumerate(bodies)]


def _newton_distances(scene: NewtonScene, q_full: np.ndarray, t: np.ndarray, tol: float, stride: int = 1):
    """Per-sample min distance, closest body pair and penetration events from Newton contacts."""
    import newton

    model = scene.model
    pipe, contacts = scene.collision_pipeline()
    names = _contact_names(scene)
    state = model.state()
    dmin = np.full(len(t), np.inf)
    pair = np.full((len(t), 2), -2, dtype=np.int64)
    shapes = np.full((len(t), 2), -1, dtype=np.int64)
    events: dict[tuple[str, str], list[float]] = {}
    checked = np.zeros(len(t), dtype=bool)
    checked[::stride] = True
    checked[-1] = True
    dmin[~checked] = np.nan
    for i in np.nonzero(checked)[0]:
        state.joint_q.assign(q_full[i].astype(np.float32))
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        pipe.collide(state, contacts)
        d, b0, b1, s0, s1 = contact_distances(scene, state.body_q.numpy().astype(np.float64))
        if d.size == 0:
            continue
        k = int(np.argmin(d))
        dmin[i], pair[i], shapes[i] = d[k], (b0[k], b1[k]), (s0[k], s1[k])
        for j in np.nonzero(d < -tol)[0]:
            key = tuple(sorted((names[s0[j]], names[s1[j]])))
            ev = events.setdefault(key, [t[i], d[j], t[i]])
            if d[j] < ev[1]:
                ev[1], ev[2] = d[j], t[i]
    order = sorted(events.items(), key=lambda kv: (kv[1][0], kv[1][1]))
    return dmin, pair, [CollisionEvent(a, b, float(e[0]), float(e[1]), float(e[2])) for (a, b), e in order], shapes
