"""RobotModel: one fixed-base arm as a tree of bodies, its limits and collision spheres.

A robot is read from a URDF. Its *bodies* are every link in the subtree of the
base link, in topological order (parents before children), plus one virtual
``tcp`` body fixed to the TCP link at ``tcp_offset``. The actuated joints are
the movable joints on the chain from the base link to the TCP link; any other
movable joint (gripper fingers, say) is frozen at ``clip(0, lower, upper)``.
Continuous joints on that chain are refused (the solver keeps every joint in
``[lower, upper]`` and the timing takes ``q1 - q0``, so a continuous joint's shortest
way round would be timed the long way); give them revolute limits instead.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources

import numpy as np

from .transforms import pose_to_matrix, validate_poses
from .urdf import UrdfError, UrdfRobot, parse_urdf

__all__ = ["RobotModel", "bundled_robot_names", "assets_dir"]

JOINT_FIXED, JOINT_REVOLUTE, JOINT_PRISMATIC = 0, 1, 2
DEFAULT_JERK = 500.0  # rad/s^3, the paper's dataset value


def assets_dir() -> str:
    """Folder of the bundled assets (works for installed and editable packages)."""
    return str(resources.files("warp_etaik.assets"))


def bundled_robot_names() -> list[str]:
    root = os.path.join(assets_dir(), "robots")
    return sorted(d for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, f"{d}.json")))


@dataclass(frozen=True, eq=False)
class RobotModel:
    """One arm: body tree, actuated joints, limits and spheres.

    Attributes:
        name: Robot name.
        urdf_path: Absolute path of the URDF.
        base_link: Root link of the arm (its frame sits at ``base_pose``).
        tcp_link: Link the TCP is fixed to.
        base_pose: (7,) world pose of the base link [x, y, z, qx, qy, qz, qw].
        tcp_offset: (7,) TCP pose in the ``tcp_link`` frame.
        joint_names: Actuated joints, base to TCP.
        lower, upper: (dof,) joint position limits [rad or m].
        velocity, acceleration, jerk: (dof,) limits [rad/s, rad/s^2, rad/s^3].
        body_names: (L,) names; the last one is ``"tcp"``.
        body_parent: (L,) parent body index, -1 for the base link.
        body_origin: (L, 4, 4) body frame in the parent frame at q = 0 (base: ``base_pose``).
        body_type: (L,) 0 fixed, 1 revolute, 2 prismatic (joint into the body).
        body_axis: (L, 3) joint axis in the body frame.
        body_dof: (L,) actuated joint index or -1.
        body_q0: (L,) value of a frozen movable joint (used where ``body_dof == -1``).
        spheres: (S, 4) collision spheres [x, y, z, r] in their body's frame [m].
        sphere_body: (S,) body index of each sphere.
        ignore_pairs: frozenset of (body_i, body_j), i < j, never checked.
    """

    name: str
    urdf_path: str
    base_link: str
    tcp_link: str
    base_pose: np.ndarray
    tcp_offset: np.ndarray
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    body_names: tuple[str, ...]
    body_parent: np.ndarray
    body_origin: np.ndarray
    body_type: np.ndarray
    body_axis: np.ndarray
    body_dof: np.ndarray
    body_q0: np.ndarray
    spheres: np.ndarray
    sphere_body: np.ndarray
    ignore_pairs: frozenset = field(default_factory=frozenset)

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def tcp_body(self) -> int:
        return len(self.body_names) - 1

    def body_index(self, link: str) -> int:
        try:
            return self.body_names.index(link)
        except ValueError:
            raise ValueError(f"robot {self.name!r}: unknown link {link!r}; links are {list(self.body_names)}") from None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_bundled(cls, name: str, *, base_pose=None, tcp_offset=None) -> RobotModel:
        """Load a bundled robot (``panda``, ``ur5``, ``iiwa14``) from ``assets/robots``."""
        names = bundled_robot_names()
        if name not in names:
            raise ValueError(f"unknown bundled robot {name!r}; bundled robots are {names}")
        folder = os.path.join(assets_dir(), "robots", name)
        return cls.from_data_file(os.path.join(folder, f"{name}.json"), base_pose=base_pose, tcp_offset=tcp_offset)

    @classmethod
    def from_data_file(cls, path: str, *, base_pose=None, tcp_offset=None) -> RobotModel:
        """Load a robot from its data file (JSON: urdf, tcp_link, limits, spheres, ignore_pairs)."""
        with open(path) as f:
            data = json.load(f)
        urdf = data["urdf"]
        urdf = urdf if os.path.isabs(urdf) else os.path.join(os.path.dirname(os.path.abspath(path)), urdf)
        return cls.from_urdf(
            urdf,
            tcp_link=data["tcp_link"],
            base_link=data.get("base_link"),
            name=data.get("name"),
            base_pose=base_pose,
            tcp_offset=tcp_offset,
            velocity=data.get("velocity"),
            acceleration=data.get("acceleration"),
            jerk=data.get("jerk"),
            spheres=data.get("spheres"),
            ignore_pairs=data.get("ignore_pairs"),
        )

    @classmethod
    def from_urdf(
        cls,
        urdf_path: str,
        *,
        tcp_link: str,
        base_link: str | None = None,
        name: str | None = None,
        base_pose=None,
        tcp_offset=None,
        velocity=None,
        acceleration=None,
        jerk=None,
        spheres: dict | None = None,
        ignore_pairs=None,
        package_map: dict[str, str] | None = None,
        sphere_cache: str | None = None,
    ) -> RobotModel:
        """Build a robot from any URDF.

        Args:
            urdf_path: URDF file.
            tcp_link: Link the TCP is fixed to.
            base_link: Root of the arm; defaults to the URDF's root link.
            name: Robot name (defaults to the URDF's).
            base_pose: (7,) world pose of ``base_link``; identity by default.
            tcp_offset: (7,) TCP in the ``tcp_link`` frame; identity by default.
            velocity: (dof,) [rad/s]; defaults to the URDF's ``<limit velocity>``.
            acceleration: (dof,) [rad/s^2]; required (URDF has no acceleration limits).
            jerk: (dof,) [rad/s^3]; defaults to 500 per joint.
            spheres: ``{link: [[x, y, z, r], ...]}`` in link frames; when ``None`` they
                are fitted to the URDF's collision geometry (cached on disk).
            ignore_pairs: link-name pairs never checked; when ``None`` with fitted
                spheres, adjacent links are ignored.
            package_map: ``{package: folder}`` for ``package://`` mesh URIs.
            sphere_cache: Cache folder for fitted spheres (default ``~/.cache/warp_etaik``).

        Raises:
            UrdfError: malformed URDF, unknown link, unresolvable mesh, a continuous joint between
                ``base_link`` and ``tcp_link`` (named in the message).
            ValueError: limits of the wrong length or non-positive.
        """
        if not isinstance(urdf_path, (str, os.PathLike)) or str(urdf_path).lstrip().startswith("<"):
            raise TypeError("RobotModel.from_urdf needs the path of a URDF file (meshes, sphere caches and error "
                            "messages refer to it), not its XML text; write the XML to a file first")
        urdf_path = os.fspath(urdf_path)
        urdf = parse_urdf(urdf_path, package_map=package_map)
        base_link = base_link or urdf.root
        for ln, what in ((base_link, "base_link"), (tcp_link, "tcp_link")):
            if ln not in urdf.links:
                raise UrdfError(f"{urdf_path}: {what} {ln!r} is not a link; links are {sorted(urdf.links)}")
        chain = urdf.chain(tcp_link)
        if base_link != urdf.root:
            if base_link not in [j.parent for j in chain]:
                raise UrdfError(f"{urdf_path}: tcp_link {tcp_link!r} is not below base_link {base_link!r}")
            chain = chain[[j.parent for j in chain].index(base_link) :]
        actuated = [j for j in chain if j.type in ("revolute", "continuous", "prismatic")]
        mimics = [f"{j.name!r} (mimics {j.mimic[0]!r})" for j in actuated if j.mimic is not None]
        if mimics:  # a mimic joint would become an independent DoF here, and FK would ignore its coupling
            raise UrdfError(f"{urdf_path}: mimic joints between {base_link!r} and {tcp_link!r} are not supported: "
                            f"{', '.join(mimics)} (mimic joints off that chain, e.g. gripper fingers, are)")
        continuous = [repr(j.name) for j in actuated if j.type == "continuous"]
        if continuous:  # the solver clamps to [lower, upper] and the timing takes q1 - q0: neither wraps round
            raise UrdfError(f"{urdf_path}: continuous joints between {base_link!r} and {tcp_link!r} are not "
                            f"supported: {', '.join(continuous)}; give them type=\"revolute\" and "
                            "<limit lower upper> (e.g. -3.1416 3.1416) in the URDF")
        if not actuated:
            raise UrdfError(f"{urdf_path}: no movable joint between {base_link!r} and {tcp_link!r}")
        dof = len(actuated)
        lower = np.array([j.lower for j in actuated])
        upper = np.array([j.upper for j in actuated])
        bodies = _subtree(urdf, base_link)
        dof_of = {j.name: i for i, j in enumerate(actuated)}
        n = len(bodies) + 1
        parent = np.full(n, -1, dtype=np.int32)
        origin = np.tile(np.eye(4), (n, 1, 1))
        btype = np.zeros(n, dtype=np.int32)
        axis = np.zeros((n, 3))
        axis[:, 2] = 1.0
        bdof = np.full(n, -1, dtype=np.int32)
        bq0 = np.zeros(n)
        index = {b: i for i, b in enumerate(bodies)}
        origin[0] = pose_to_matrix(_pose(base_pose, "base_pose"))
        for i, b in enumerate(bodies[1:], start=1):
            j = urdf.joint_to(b)
            parent[i] = index[j.parent]
            origin[i] = j.origin
            axis[i] = j.axis
            if j.type != "fixed":
                btype[i] = JOINT_PRISMATIC if j.type == "prismatic" else JOINT_REVOLUTE
                if j.name in dof_of:
                    bdof[i] = dof_of[j.name]
                else:
                    bq0[i] = float(np.clip(0.0, j.lower, j.upper))
        parent[-1] = index[tcp_link]
        origin[-1] = pose_to_matrix(_pose(tcp_offset, "tcp_offset"))
        names = tuple(bodies) + ("tcp",)

        vel = _limits(velocity if velocity is not None else [j.velocity for j in actuated], dof, "velocity", urdf_path)
        if acceleration is None:
            raise ValueError(
                f"{urdf_path}: acceleration limits are required (URDF has none); pass acceleration=[...] ({dof} values)"
            )
        acc = _limits(acceleration, dof, "acceleration", urdf_path)
        jrk = _limits(jerk if jerk is not None else [DEFAULT_JERK] * dof, dof, "jerk", urdf_path)

        if spheres is None:
            spheres, fitted_ignore = _fitted_spheres(urdf, urdf_path, sphere_cache)
            if ignore_pairs is None:
                ignore_pairs = fitted_ignore
        if not isinstance(spheres, dict):
            raise ValueError(f"{urdf_path}: spheres must map link names to lists of [x, y, z, r] rows, "
                             f"got {type(spheres).__name__}")
        sph, sph_body = [], []
        for link, rows in spheres.items():
            if link not in index:
                raise UrdfError(f"{urdf_path}: sphere data names link {link!r}, which is not below {base_link!r}")
            try:
                arr = np.asarray(rows, dtype=np.float64)
            except (TypeError, ValueError):
                arr = None
            if arr is None or arr.ndim != 2 or arr.shape[1] != 4:
                raise ValueError(f"{urdf_path}: the spheres of link {link!r} must be a list of [x, y, z, r] rows, "
                                 f"got {rows!r}")
            for k, r in enumerate(arr):
                if not (np.all(np.isfinite(r)) and r[3] > 0):
                    raise ValueError(f"{urdf_path}: sphere {k} of link {link!r} must be [x, y, z, r] with finite "
                                     f"numbers and r > 0, got {r.tolist()}")
                sph.append(r)
                sph_body.append(index[link])
        ign = set()
        for pair in ignore_pairs or []:
            if isinstance(pair, str) or len(pair) != 2:
                raise ValueError(f"{urdf_path}: ignore_pairs must be (link, link) pairs, got {pair!r}")
            a, b = pair
            if a not in index or b not in index:
                continue  # pairs naming links outside this arm's subtree
            ia, ib = sorted((index[a], index[b]))
            ign.add((ia, ib))
        return cls(
            name=name or urdf.name,
            urdf_path=os.path.abspath(urdf_path),
            base_link=base_link,
            tcp_link=tcp_link,
            base_pose=_pose(base_pose, "base_pose"),
            tcp_offset=_pose(tcp_offset, "tcp_offset"),
            joint_names=tuple(j.name for j in actuated),
            lower=lower,
            upper=upper,
            velocity=vel,
            acceleration=acc,
            jerk=jrk,
            body_names=names,
            body_parent=parent,
            body_origin=origin,
            body_type=btype,
            body_axis=axis,
            body_dof=bdof,
            body_q0=bq0,
            spheres=np.asarray(sph, dtype=np.float64).reshape(-1, 4),
            sphere_body=np.asarray(sph_body, dtype=np.int32),
            ignore_pairs=frozenset(ign),
        )

    # ------------------------------------------------------------------ reference kinematics
    def body_transforms(self, q: np.ndarray) -> np.ndarray:
        """Reference FK in float64 numpy: (B, dof) -> (B, L, 4, 4) world transforms of every body."""
        q = np.asarray(q, dtype=np.float64)
        q = q[None] if q.ndim == 1 else q
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"robot {self.name!r}: q must be (B, {self.dof}), got {q.shape}")
        b = q.shape[0]
        out = np.empty((b, len(self.body_names), 4, 4))
        for i in range(len(self.body_names)):
            local = np.broadcast_to(self.body_origin[i], (b, 4, 4)).copy()
            if self.body_type[i] != JOINT_FIXED:
                val = q[:, self.body_dof[i]] if self.body_dof[i] >= 0 else np.full(b, self.body_q0[i])
                local = local @ _joint_motion(self.body_type[i], self.body_axis[i], val)
            p = self.body_parent[i]
            out[:, i] = local if p < 0 else out[:, p] @ local
        return out

    @cached_property
    def _tcp_chain(self) -> tuple:
        """The base-to-TCP chain for :meth:`tcp_transform`: per actuated joint j along it, the fixed transform
        before it ``F`` (J, 4, 4) (fixed and frozen joints folded in), its joint index, the cross-product matrix
        ``K`` (J, 3, 3) of a revolute axis and its square, a prismatic axis ``A`` (J, 3) (zero for revolute
        joints), and the fixed tail after the last joint (4, 4)."""
        chain, b = [], self.tcp_body
        while b >= 0:
            chain.append(b)
            b = int(self.body_parent[b])
        fixed, idx, ks, axes, acc = [], [], [], [], np.eye(4)
        for i in reversed(chain):
            acc = acc @ self.body_origin[i]
            if self.body_type[i] == JOINT_FIXED:
                continue
            axis = np.asarray(self.body_axis[i], dtype=np.float64)
            if self.body_dof[i] < 0:
                acc = acc @ _joint_motion(self.body_type[i], axis, np.full(1, self.body_q0[i]))[0]
                continue
            revolute = self.body_type[i] != JOINT_PRISMATIC
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) * revolute
            fixed.append(acc)
            idx.append(int(self.body_dof[i]))
            ks.append(k)
            axes.append(axis * (not revolute))
            acc = np.eye(4)
        K = np.array(ks).reshape(-1, 3, 3)
        return np.array(fixed).reshape(-1, 4, 4), np.array(idx, dtype=np.int64), K, K @ K, \
            np.array(axes).reshape(-1, 3), acc

    def tcp_transform(self, q: np.ndarray) -> np.ndarray:
        """Reference FK of the TCP alone in float64 numpy: (B, dof) -> (B, 4, 4) world transforms, equal to
        ``body_transforms(q)[:, tcp_body]`` (only the joints between the base and the TCP, all joint motions in
        one vectorised step, then their J products)."""
        q = np.asarray(q, dtype=np.float64)
        q = q[None] if q.ndim == 1 else q
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"robot {self.name!r}: q must be (B, {self.dof}), got {q.shape}")
        F, idx, K, K2, A, tail = self._tcp_chain
        if not len(idx):
            return np.broadcast_to(tail, (q.shape[0], 4, 4)).copy()
        val = q[:, idx][:, :, None, None]  # (B, J, 1, 1)
        m = np.zeros((q.shape[0], len(idx), 4, 4))  # each joint's motion (a revolute K is zero for prismatic)
        m[:, :, :3, :3] = np.eye(3) + np.sin(val) * K + (1.0 - np.cos(val)) * K2
        m[:, :, :3, 3] = val[:, :, :, 0] * A
        m[:, :, 3, 3] = 1.0
        g = F @ m  # (B, J, 4, 4): the fixed transform before each joint times its motion
        x = g[:, 0]
        for j in range(1, len(idx)):
            x = x @ g[:, j]
        return x @ tail

    def fingerprint(self) -> dict:
        """What identifies this robot's kinematics and limits (for checkpoints and datasets)."""
        chain, b = [], self.tcp_body
        while b >= 0:  # only the bodies between the base and the TCP shape the kinematics
            chain.append(b)
            b = int(self.body_parent[b])
        h = hashlib.sha256()
        for a in (self.body_origin[chain], self.body_axis[chain], self.body_type[chain], self.lower, self.upper,
                  self.velocity, self.acceleration, self.base_pose, self.tcp_offset):
            h.update(np.ascontiguousarray(np.round(np.asarray(a, dtype=np.float64), 9)).tobytes())
        return {"name": self.name, "dof": self.dof, "joints": list(self.joint_names), "hash": h.hexdigest()[:16]}


def _subtree(urdf: UrdfRobot, base: str) -> list[str]:
    children: dict[str, list[str]] = {}
    for j in urdf.joints:
        children.setdefault(j.parent, []).append(j.child)
    out, stack = [], [base]
    while stack:
        b = stack.pop(0)
        out.append(b)
        stack.extend(children.get(b, []))
    return out


def _pose(p, what: str) -> np.ndarray:
    if p is None:
        return np.array([0, 0, 0, 0, 0, 0, 1.0])
    return validate_poses(p, name=what)[0]


def _limits(v, dof: int, what: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {what} limits must be numbers, got {v!r}") from None
    if a.size == 1:
        a = np.full(dof, float(a[0]))
    if a.shape != (dof,):
        raise ValueError(f"{where}: {what} limits must have {dof} values (one per actuated joint), got {a.size}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{where}: {what} limits must be finite and positive, got {a.tolist()}")
    return a


def _joint_motion(jtype: int, axis: np.ndarray, val: np.ndarray) -> np.ndarray:
    b = val.shape[0]
    m = np.tile(np.eye(4), (b, 1, 1))
    if jtype == JOINT_PRISMATIC:
        m[:, :3, 3] = val[:, None] * axis[None]
        return m
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(val)[:, None, None], np.cos(val)[:, None, None]
    m[:, :3, :3] = np.eye(3) + s * k + (1 - c) * (k @ k)
    return m


def _fitted_spheres(urdf: UrdfRobot, urdf_path: str, cache: str | None):
    """Fit spheres to every link's collision geometry; cached by URDF content hash."""
    from . import link_pairs
    from . import spheres as spheres_mod

    with open(urdf_path, "rb") as f:
        h = hashlib.sha256(f.read())
    h.update(spheres_mod.FIT_VERSION.encode())
    key = h.hexdigest()[:20]
    cache = cache or os.path.join(os.path.expanduser("~"), ".cache", "warp_etaik", "spheres")
    path = os.path.join(cache, f"{key}.json")
    if os.path.isfile(path):
        with open(path) as f:
            data = json.load(f)
        return data["spheres"], [tuple(p) for p in data["ignore_pairs"]]
    fitted, _quality = spheres_mod.fit_robot_spheres(urdf)
    spheres = {k: np.asarray(v).tolist() for k, v in fitted.items()}
    ignore = [list(p) for p in link_pairs.adjacent_link_pairs(urdf, fitted)]
    os.makedirs(cache, exist_ok=True)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump({"urdf": os.path.abspath(urdf_path), "spheres": spheres, "ignore_pairs": ignore}, f)
    os.replace(tmp, path)
    return spheres, [tuple(p) for p in ignore]
