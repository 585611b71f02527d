"""DualArmSystem: two arms, their bases, attachments and world obstacles.

Joint vectors are ordered reference-robot joints first, then tool-robot joints.
The *relative pose* is the tool TCP in the reference TCP frame,
``inv(T_ref) * T_tool``, as ``[x, y, z, qx, qy, qz, qw]``.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
import tomllib
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from ...kernels import cost as kcost
from ...kernels import evaluate as keval
from ...kernels import fk as kfk
from ...kernels import pose as kpose
from ...kernels.collision import Spheres
from ...kernels.fk import Chain
from .cost_params import make_cost_params
from .obstacles import Obstacle, _box_size, _positive, obstacle_from_dict
from .robot import RobotModel, assets_dir
from .transforms import validate_poses
from .urdf import rpy_to_matrix

__all__ = ["Attachment", "DualArmSystem", "FixedPair", "FIXED_PAIR_TOLERANCE", "MAX_MAGNITUDE", "load_system",
           "bundled_system_names", "as_numpy", "srdf_ignore_pairs", "with_srdf"]

MAX_MAGNITUDE = 1e6
"""Largest accepted absolute joint value [rad or m] and target position [m]: far beyond any arm's reach or joint range,
and well inside float32 (the kernels' precision, which still resolves it to 0.06), so that a value such as 1e39 is
refused by name instead of overflowing to inf in the cast with only a numpy warning."""

#: Pairs per group in the split group tables (``Spheres.groups_split``) that the collision kernel uses when many
#: threads share a row: small enough that 32-64 threads get even shares of a row's ~1,300 pairs.
PAIR_GROUP_MAX = 8

FIXED_PAIR_TOLERANCE = 1e-9
"""Largest change [m] of a sphere pair's signed distance over the sampled configurations and joint sweeps for which
the pair counts as fixed (:attr:`DualArmSystem.fixed_pairs`); float64 FK repeats a constant distance to about
1e-15 m."""

_PAIR_SAMPLES = 256  # random configurations of the always-colliding and fixed-pair tests (fixed seed)
_SWEEP_BASES = 2  # configurations each joint is swept from when a pair looks fixed on the random samples
_SWEEP_STEPS = 361  # values per joint sweep: 1 degree steps over a 2 pi range


@dataclass(frozen=True)
class Attachment:
    """Collision spheres rigidly attached to a body of one arm (a sensor, a held object...).

    Attributes:
        name: Attachment name.
        arm: ``"reference"`` or ``"tool"``.
        link: Body it is fixed to (a link name, or ``"tcp"``).
        spheres: (n, 4) [x, y, z, r] in that body's frame [m].
        ignore: Link names of the same arm it is never checked against (its own body
            and that body's parent are always ignored).
        ignore_arm: Skip the whole own arm (for a volume that encloses the gripper).
        kind, size, offset: the primitive it was made from (for simulation and display).
    """

    name: str
    arm: str
    link: str
    spheres: np.ndarray
    ignore: tuple[str, ...] = ()
    ignore_arm: bool = False
    kind: str = "spheres"
    size: tuple = ()
    offset: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class FixedPair:
    """Two colliders whose distance no joint changes: their sphere pairs are not checked.

    Such pairs only add a constant to the collision cost and put a ceiling on the clearance: a base link on its
    table, two links joined by fixed joints, or a link that turns about a vertical axis above its table (the
    UR5's shoulder link on ``ur5_iiwa``: 1.06 cm from the table top whatever the shoulder pan angle).

    Attributes:
        a, b: The colliders: ``"reference/<link>"``, ``"tool/<link>"``, ``"attachment/<name>"`` or (``b`` only)
            ``"world/<obstacle>"``.
        distance: Smallest signed distance [m] of the left-out sphere pairs, the same in every configuration
            (negative: they overlap).
        sphere_pairs: Number of sphere pairs of ``a`` and ``b`` left out.
        kept: Number of their sphere pairs still checked (0: the whole pair is out, as Newton's contact check
            in :mod:`warp_etaik.sim` then leaves it out too).
        joints: The actuated joints between ``a`` and ``b`` (the world for obstacles); none of them changes the
            distance. Empty when the two are rigidly fixed to each other.
    """

    a: str
    b: str
    distance: float
    sphere_pairs: int
    kept: int
    joints: tuple[str, ...]


def _split_runs(groups: np.ndarray, max_pairs: int) -> np.ndarray:
    """Runs ``(G, 4)`` = (key_a, key_b, first, count) cut into pieces of at most ``max_pairs`` pairs (same pair
    order; each piece repeats its run's bounding-sphere test), so that many collision threads a row get even
    shares."""
    pieces = [[a, b, first + s, min(max_pairs, count - s)] for a, b, first, count in groups.tolist()
              for s in range(0, count, max_pairs)]
    return np.array(pieces, dtype=np.int32).reshape(-1, 4)


def bundled_system_names() -> list[str]:
    root = os.path.join(assets_dir(), "systems")
    return sorted(f[:-5] for f in os.listdir(root) if f.endswith(".toml"))


def as_numpy(x, *, name: str = "array") -> np.ndarray:
    """numpy / Warp / torch array -> float64 numpy (copies device memory to the host)."""
    if isinstance(x, wp.array):
        return x.numpy().astype(np.float64)
    mod = type(x).__module__
    if mod.startswith("torch"):
        return x.detach().cpu().double().numpy()
    try:
        if np.iscomplexobj(x):  # numpy would drop the imaginary part with only a warning
            raise TypeError("complex values")
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: cannot convert {type(x).__name__} to a float array: {e}") from None


@dataclass(eq=False)
class DualArmSystem:
    """A reference robot (holds the object) and a tool robot (holds the sensor).

    Attributes:
        name: System name.
        reference, tool: The two arms.
        obstacles: World obstacles.
        attachments: Spheres fixed to bodies of either arm.
        collision_margin: Clearance [m] the optimiser's collision cost keeps.
        source: The system file it was loaded from.
        home: (dof,) optional start configuration of a scan [rad].
    """

    name: str
    reference: RobotModel
    tool: RobotModel
    obstacles: list[Obstacle] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    collision_margin: float = 0.01
    source: str | None = None
    home: np.ndarray | None = None

    def __post_init__(self):
        m = self.collision_margin
        if isinstance(m, bool) or not isinstance(m, numbers.Real) or not (0.0 <= m < np.inf):
            raise ValueError(f"system {self.name!r}: collision_margin must be a finite number >= 0 [m], got {m!r}")
        self.collision_margin = float(m)
        if self.home is not None:
            self.home = self.check_q(self.home, name=f"system {self.name!r} home")[0]
        self._device_tables = {}
        self._build_tables()
        if self.home is not None and not self.within_limits(self.home)[0]:
            out = [n for n, v, lo, hi in zip(self.joint_names, self.home, self.lower, self.upper, strict=True)
                   if not lo - 1e-6 <= v <= hi + 1e-6]
            raise ValueError(f"system {self.name!r}: home is outside the joint limits at {out}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        reference_urdf: str,
        tool_urdf: str,
        *,
        reference_tcp: str,
        tool_tcp: str,
        reference_base=None,
        tool_base=None,
        reference_tcp_offset=None,
        tool_tcp_offset=None,
        reference_limits: dict | None = None,
        tool_limits: dict | None = None,
        obstacles=(),
        attachments=(),
        package_map: dict[str, str] | None = None,
        reference_srdf: str | os.PathLike | None = None,
        tool_srdf: str | os.PathLike | None = None,
        name: str = "custom",
    ) -> DualArmSystem:
        """Any two URDFs with base poses and TCP links.

        Args:
            reference_urdf, tool_urdf: URDF files.
            reference_tcp, tool_tcp: TCP link names.
            reference_base, tool_base: (7,) world base poses.
            reference_tcp_offset, tool_tcp_offset: (7,) TCP in the TCP link frame.
            reference_limits, tool_limits: ``{"velocity": [...], "acceleration": [...],
                "jerk": [...]}``; acceleration is required, velocity defaults to the URDF's.
            obstacles: World obstacles.
            attachments: Attachments.
            package_map: ``{package: folder}`` for ``package://`` URIs.
            reference_srdf, tool_srdf: MoveIt SRDF files of the two arms; their ``disable_collisions`` pairs join
                that arm's self-collision ignore list (:func:`with_srdf`, ``docs/srdf.md``).

        Raises:
            ValueError: an SRDF that is not one, or that names a link its arm does not have (see
                :func:`srdf_ignore_pairs`).
        """
        ref = RobotModel.from_urdf(reference_urdf, tcp_link=reference_tcp, base_pose=reference_base,
                                   tcp_offset=reference_tcp_offset, package_map=package_map,
                                   **(reference_limits or {}))
        tool = RobotModel.from_urdf(tool_urdf, tcp_link=tool_tcp, base_pose=tool_base,
                                    tcp_offset=tool_tcp_offset, package_map=package_map, **(tool_limits or {}))
        ref, tool = _apply_srdfs(ref, tool, reference_srdf, tool_srdf)
        return cls(name=name, reference=ref, tool=tool, obstacles=list(obstacles), attachments=list(attachments))

    # ------------------------------------------------------------------ properties
    @property
    def dof(self) -> int:
        return self.reference.dof + self.tool.dof

    @property
    def joint_names(self) -> list[str]:
        return [f"reference/{n}" for n in self.reference.joint_names] + [f"tool/{n}" for n in self.tool.joint_names]

    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([self.reference.lower, self.tool.lower])

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([self.reference.upper, self.tool.upper])

    @property
    def velocity_limits(self) -> np.ndarray:
        return np.concatenate([self.reference.velocity, self.tool.velocity])

    @property
    def acceleration_limits(self) -> np.ndarray:
        return np.concatenate([self.reference.acceleration, self.tool.acceleration])

    @property
    def jerk_limits(self) -> np.ndarray:
        return np.concatenate([self.reference.jerk, self.tool.jerk])

    @property
    def body_names(self) -> list[str]:
        return [f"reference/{n}" for n in self.reference.body_names] + [f"tool/{n}" for n in self.tool.body_names]

    @property
    def num_spheres(self) -> int:
        return len(self._sphere_radius)

    def fingerprint(self) -> dict:
        """Identifies kinematics, limits, bases and collision model (for datasets and checkpoints)."""
        h = hashlib.sha256()
        h.update(json.dumps([self.reference.fingerprint(), self.tool.fingerprint()], sort_keys=True).encode())
        for o in self.obstacles:
            h.update(repr((type(o).__name__, o.pose, o.kernel_size())).encode())
        h.update(np.round(self._sphere_center, 6).tobytes())
        h.update(np.round(self._sphere_radius, 6).tobytes())
        return {
            "name": self.name,
            "dof": self.dof,
            "reference": self.reference.fingerprint(),
            "tool": self.tool.fingerprint(),
            "hash": h.hexdigest()[:16],
        }

    # ------------------------------------------------------------------ tables
    def _build_tables(self):
        ra, rb = self.reference, self.tool
        la = len(ra.body_names)
        self._body_parent = np.concatenate([ra.body_parent, np.where(rb.body_parent >= 0, rb.body_parent + la, -1)])
        self._body_origin = np.concatenate([ra.body_origin, rb.body_origin])
        self._body_type = np.concatenate([ra.body_type, rb.body_type])
        self._body_axis = np.concatenate([ra.body_axis, rb.body_axis])
        self._body_dof = np.concatenate([ra.body_dof, np.where(rb.body_dof >= 0, rb.body_dof + ra.dof, -1)])
        self._body_q0 = np.concatenate([ra.body_q0, rb.body_q0])
        self._dof_body = np.zeros(self.dof, dtype=np.int32)
        for b, d in enumerate(self._body_dof):
            if d >= 0:
                self._dof_body[d] = b
        movable = np.zeros(len(self._body_parent), dtype=bool)
        for b, p in enumerate(self._body_parent):
            movable[b] = self._body_dof[b] >= 0 or (p >= 0 and movable[p])
        self._body_arm = np.array([0] * la + [1] * len(rb.body_names))

        centers = [ra.spheres[:, :3], rb.spheres[:, :3]]
        radii = [ra.spheres[:, 3], rb.spheres[:, 3]]
        bodies = [ra.sphere_body, rb.sphere_body + la]
        owner = [np.full(len(ra.spheres), -1), np.full(len(rb.spheres), -1)]
        for k, att in enumerate(self.attachments):
            robot, off = (ra, 0) if att.arm == "reference" else (rb, la)
            if att.arm not in ("reference", "tool"):
                raise ValueError(f"attachment {att.name!r}: arm must be 'reference' or 'tool', got {att.arm!r}")
            s = np.asarray(att.spheres, dtype=np.float64).reshape(-1, 4)
            centers.append(s[:, :3])
            radii.append(s[:, 3])
            bodies.append(np.full(len(s), robot.body_index(att.link) + off))
            owner.append(np.full(len(s), k))
        self._sphere_center = np.concatenate(centers)
        self._sphere_radius = np.concatenate(radii)
        self._sphere_body = np.concatenate(bodies).astype(np.int32)
        self._sphere_owner = np.concatenate(owner).astype(np.int32)
        self._body_movable = movable
        centre, reach = self._reach()
        pairs = self._self_pairs()
        world = np.array([(s, o) for s in range(len(self._sphere_body)) for o, obs in enumerate(self.obstacles)
                          if obs.signed_distance(centre[s][None])[0] <= reach[s] + self.collision_margin],
                         dtype=np.int32).reshape(-1, 2)
        q = np.random.default_rng(12345).uniform(self.lower, self.upper, size=(_PAIR_SAMPLES, self.dof))
        fixed_s, fixed_w, dist_s, dist_w = self._fixed_masks(pairs, world, q)
        always, penetrating = self._always_colliding(pairs[~fixed_s], dist_s[:, ~fixed_s])
        if np.any(penetrating):
            names = self.body_names
            body = self._sphere_body
            found = sorted({(names[body[i]], names[body[j]]) for i, j in pairs[~fixed_s][penetrating]})
            warnings.warn(f"system {self.name!r}: sphere pairs of {found} collide in every sampled configuration "
                          "and are not checked; add these link pairs to the robot's ignore_pairs to silence this",
                          stacklevel=3)
        self._pairs = pairs[~fixed_s][~always]
        self._world_pairs = world[~fixed_w]
        self._fixed_self, self._fixed_world = pairs[fixed_s], world[fixed_w]
        self._fixed = self._fixed_listing(dist_s[0, fixed_s], dist_w[0, fixed_w])

    def _ignored_bodies(self) -> set:
        """Global body-index pairs (i < j) that are never checked: each arm's ``ignore_pairs`` (its data file's or
        URDF fit's, joined by the ``disable_collisions`` pairs of an SRDF, see :func:`with_srdf`)."""
        la = len(self.reference.body_names)
        out = set(self.reference.ignore_pairs) | {(a + la, b + la) for a, b in self.tool.ignore_pairs}
        return out

    def _neighbours(self, body: int) -> set:
        """Bodies rigidly fixed to ``body`` plus those one actuated joint away (never checked against it)."""
        parent, jtype = self._body_parent, self._body_type
        rigid = {body}
        changed = True
        while changed:
            changed = False
            for b in range(len(parent)):
                p = parent[b]
                if p >= 0 and jtype[b] == 0 and ((b in rigid) != (p in rigid)):
                    rigid |= {b, p}
                    changed = True
        out = set(rigid)
        for b in range(len(parent)):
            p = parent[b]
            if p >= 0 and jtype[b] != 0 and (b in rigid or p in rigid):
                out |= {b, p}
        return out

    def _always_colliding(self, pairs: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Masks of the self ``pairs`` (N, 2) closer than the collision margin, and of those penetrating, in every
        sampled configuration (``d`` (B, N) their signed distances [m]): structural contacts, as a URDF's collision
        geometry often has between neighbouring links; they are dropped, like MoveIt's "always in collision" pairs,
        with a warning where they actually penetrate."""
        if len(pairs) == 0:
            return np.zeros(0, dtype=bool), np.zeros(0, dtype=bool)
        return np.all(d < self.collision_margin, axis=0), np.all(d < 0.0, axis=0)

    def _sphere_centres(self, q: np.ndarray, spheres: np.ndarray) -> np.ndarray:
        """World centres (B, len(spheres), 3) [m] of the given spheres at configurations ``q`` (B, dof), float64 FK."""
        na = self.reference.dof
        x = np.concatenate([self.reference.body_transforms(q[:, :na]), self.tool.body_transforms(q[:, na:])], axis=1)
        xb = x[:, self._sphere_body[spheres]]
        return np.einsum("bsij,sj->bsi", xb[..., :3, :3], self._sphere_center[spheres]) + xb[..., :3, 3]

    def _pair_distances(self, q: np.ndarray, pairs: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances [m] of self sphere ``pairs`` (N, 2) and sphere/obstacle ``world`` pairs (M, 2) at
        configurations ``q`` (B, dof): (B, N) and (B, M)."""
        used = np.unique(np.concatenate([pairs.reshape(-1), world[:, 0]]))
        slot = np.zeros(len(self._sphere_body), dtype=np.int64)
        slot[used] = np.arange(len(used))
        c = self._sphere_centres(q, used)
        r = self._sphere_radius
        i, j = pairs[:, 0], pairs[:, 1]
        d_self = np.linalg.norm(c[:, slot[i]] - c[:, slot[j]], axis=2) - r[i] - r[j]
        d_world = np.zeros((len(q), len(world)))
        for o, obs in enumerate(self.obstacles):
            k = np.nonzero(world[:, 1] == o)[0]
            if len(k):
                s = world[k, 0]
                d_world[:, k] = obs.signed_distance(c[:, slot[s]].reshape(-1, 3)).reshape(len(q), -1) - r[s]
        return d_self, d_world

    def _joint_sweeps(self) -> np.ndarray:
        """(K, dof) configurations that move one joint at a time over its whole range in ``_SWEEP_STEPS`` steps,
        the others at one of ``_SWEEP_BASES`` random configurations."""
        rng = np.random.default_rng(54321)
        rows = []
        for base in rng.uniform(self.lower, self.upper, size=(_SWEEP_BASES, self.dof)):
            for k in range(self.dof):
                q = np.tile(base, (_SWEEP_STEPS, 1))
                q[:, k] = np.linspace(self.lower[k], self.upper[k], _SWEEP_STEPS)
                rows.append(q)
        return np.concatenate(rows)

    def _fixed_masks(self, pairs: np.ndarray, world: np.ndarray, q: np.ndarray):
        """Which self and world pairs keep one distance in every configuration.

        A pair is fixed when its signed distance varies by at most ``FIXED_PAIR_TOLERANCE`` over the random
        configurations ``q`` (B, dof) and then over sweeps of every joint alone through its whole range
        (:meth:`_joint_sweeps`). That holds for pairs with no movable joint between them (a base link and its
        table, two links joined by fixed joints) and for pairs that the joints between them move only along a
        surface of constant distance (a sphere of a link that turns about a vertical axis above its table).

        Returns:
            ``(fixed_self (N,), fixed_world (M,), d_self (B, N), d_world (B, M))``, the distances [m] at ``q``.
        """
        d_self, d_world = self._pair_distances(q, pairs, world)
        fs = np.ptp(d_self, axis=0) <= FIXED_PAIR_TOLERANCE if len(q) else np.zeros(len(pairs), dtype=bool)
        fw = np.ptp(d_world, axis=0) <= FIXED_PAIR_TOLERANCE if len(q) else np.zeros(len(world), dtype=bool)
        if fs.any() or fw.any():
            sweep = self._joint_sweeps()
            s2, w2 = self._pair_distances(sweep, pairs[fs], world[fw])
            fs[np.nonzero(fs)[0]] = np.all(np.abs(s2 - d_self[0, fs]) <= FIXED_PAIR_TOLERANCE, axis=0)
            fw[np.nonzero(fw)[0]] = np.all(np.abs(w2 - d_world[0, fw]) <= FIXED_PAIR_TOLERANCE, axis=0)
        return fs, fw, d_self, d_world

    def _collider_names(self) -> list[str]:
        """Per sphere: the name of what it belongs to, ``"reference/<link>"``, ``"tool/<link>"`` or
        ``"attachment/<name>"``."""
        names = self.body_names
        return [f"attachment/{self.attachments[k].name}" if k >= 0 else names[b]
                for b, k in zip(self._sphere_body, self._sphere_owner, strict=True)]

    def _path_joints(self, a: int, b: int | None) -> tuple[str, ...]:
        """Names of the actuated joints between bodies ``a`` and ``b`` (``None``: the world)."""
        def chain(x):
            out = set()
            while x is not None and x >= 0:
                if self._body_dof[x] >= 0:
                    out.add(int(self._body_dof[x]))
                x = int(self._body_parent[x])
            return out

        names = self.joint_names
        return tuple(names[d] for d in sorted(chain(a) ^ chain(b)))

    def _fixed_listing(self, d_self: np.ndarray, d_world: np.ndarray) -> tuple[FixedPair, ...]:
        """The excluded sphere pairs grouped into :class:`FixedPair` records (``d_*`` their distances [m])."""
        who = self._collider_names()
        body = self._sphere_body
        groups: dict = {}
        for (i, j), d in zip(self._fixed_self, d_self, strict=True):
            key = (who[i], who[j]) if i < j else (who[j], who[i])
            g = groups.setdefault(key, [np.inf, 0, self._path_joints(int(body[i]), int(body[j]))])
            g[0], g[1] = min(g[0], float(d)), g[1] + 1
        for (s, o), d in zip(self._fixed_world, d_world, strict=True):
            key = (who[s], f"world/{self.obstacles[o].name}")
            g = groups.setdefault(key, [np.inf, 0, self._path_joints(int(body[s]), None)])
            g[0], g[1] = min(g[0], float(d)), g[1] + 1
        kept: dict = {}
        for i, j in self._pairs:
            key = (who[i], who[j]) if i < j else (who[j], who[i])
            kept[key] = kept.get(key, 0) + 1
        for s, o in self._world_pairs:
            key = (who[s], f"world/{self.obstacles[o].name}")
            kept[key] = kept.get(key, 0) + 1
        return tuple(FixedPair(a=a, b=b, distance=d, sphere_pairs=n, kept=kept.get((a, b), 0), joints=joints)
                     for (a, b), (d, n, joints) in sorted(groups.items()))

    @property
    def fixed_pairs(self) -> tuple[FixedPair, ...]:
        """Collider pairs whose distance no joint changes, left out of :meth:`min_distance`, the collision cost
        and the device tables the solver reads (see :class:`FixedPair` and ``docs/spheres.md``).

        Each record names the two colliders (``"reference/<link>"``, ``"tool/<link>"``, ``"attachment/<name>"``,
        ``"world/<obstacle>"``), the constant distance [m], how many of their sphere pairs are left out and how
        many stay checked, and the joints between them (none of which changes the distance).
        """
        return self._fixed

    def _reach(self) -> tuple[np.ndarray, np.ndarray]:
        """Per sphere: the world position of its arm's base and an upper bound [m] on its distance from
        it over all configurations (sum of the joint offsets above its body, plus its centre and radius)."""
        chain_len = np.zeros(len(self._body_parent))
        base_pos = np.zeros((len(self._body_parent), 3))
        for b, p in enumerate(self._body_parent):
            if p < 0:
                base_pos[b] = self._body_origin[b][:3, 3]
            else:
                base_pos[b] = base_pos[p]
                off = np.linalg.norm(self._body_origin[b][:3, 3])
                chain_len[b] = chain_len[p] + off + (0.0 if self._body_type[b] != 2 else 1e3)
        sb = self._sphere_body
        reach = chain_len[sb] + np.linalg.norm(self._sphere_center, axis=1) + self._sphere_radius
        return base_pos[sb], reach

    def _self_pairs(self) -> np.ndarray:
        ign = self._ignored_bodies()
        body, owner, arm = self._sphere_body, self._sphere_owner, self._body_arm
        att_ignore = []
        for att in self.attachments:
            robot, off = (self.reference, 0) if att.arm == "reference" else (self.tool, len(self.reference.body_names))
            own = robot.body_index(att.link) + off
            names = self._neighbours(own) | {robot.body_index(n) + off for n in att.ignore}
            att_ignore.append((names, arm[own] if att.ignore_arm else -1))
        pairs = []
        n = len(body)
        centre, reach = self._reach()
        for i in range(n):
            for j in range(i + 1, n):
                bi, bj = body[i], body[j]
                if bi == bj:
                    continue
                if np.linalg.norm(centre[i] - centre[j]) > reach[i] + reach[j] + self.collision_margin:
                    continue  # their reachable balls never meet
                if (min(bi, bj), max(bi, bj)) in ign:
                    continue
                skip = False
                for s, t in ((i, j), (j, i)):
                    if owner[s] >= 0:
                        names, skip_arm = att_ignore[owner[s]]
                        if body[t] in names or arm[body[t]] == skip_arm:
                            skip = True
                if owner[i] >= 0 and owner[i] == owner[j]:
                    skip = True
                if not skip:
                    pairs.append((i, j))
        return np.array(pairs, dtype=np.int32).reshape(-1, 2)

    def device_tables(self, device=None):
        """(Chain, Spheres, lower, upper) on ``device``, uploaded once and cached."""
        dev = wp.get_device(device)
        key = str(dev)
        if key in self._device_tables:
            return self._device_tables[key]
        from .transforms import matrix_to_pose

        chain = Chain()
        chain.parent = wp.array(self._body_parent.astype(np.int32), dtype=wp.int32, device=dev)
        poses = matrix_to_pose(self._body_origin).astype(np.float32)
        chain.origin = wp.array(poses, dtype=wp.transform, device=dev)
        chain.jtype = wp.array(self._body_type.astype(np.int32), dtype=wp.int32, device=dev)
        chain.axis = wp.array(self._body_axis.astype(np.float32), dtype=wp.vec3, device=dev)
        chain.dof = wp.array(self._body_dof.astype(np.int32), dtype=wp.int32, device=dev)
        chain.q0 = wp.array(self._body_q0.astype(np.float32), dtype=wp.float32, device=dev)
        chain.dof_body = wp.array(self._dof_body, dtype=wp.int32, device=dev)
        chain.num_bodies = len(self._body_parent)
        chain.ref_tcp = self.reference.tcp_body
        chain.tool_tcp = len(self.reference.body_names) + self.tool.tcp_body
        chain.num_ref_dof = self.reference.dof
        chain.tool_first = len(self.reference.body_names)

        sph = Spheres()
        sph.body = wp.array(self._sphere_body, dtype=wp.int32, device=dev)
        sph.center = wp.array(self._sphere_center.astype(np.float32), dtype=wp.vec3, device=dev)
        sph.radius = wp.array(self._sphere_radius.astype(np.float32), dtype=wp.float32, device=dev)
        pairs, groups, world, world_groups, bcenter, bradius = self._pair_groups()
        sph.pairs = wp.array(pairs, dtype=wp.vec2i, device=dev)
        sph.world = wp.array(world, dtype=wp.vec2i, device=dev)
        sph.groups = wp.array(groups, dtype=wp.vec4i, device=dev)
        sph.world_groups = wp.array(world_groups, dtype=wp.vec4i, device=dev)
        sph.groups_split = wp.array(_split_runs(groups, PAIR_GROUP_MAX), dtype=wp.vec4i, device=dev)
        sph.world_groups_split = wp.array(_split_runs(world_groups, PAIR_GROUP_MAX), dtype=wp.vec4i, device=dev)
        sph.body_center = wp.array(bcenter.astype(np.float32), dtype=wp.vec3, device=dev)
        sph.body_radius = wp.array(bradius.astype(np.float32), dtype=wp.float32, device=dev)
        obs = self.obstacles
        sph.obs_type = wp.array(np.array([o.kind_id for o in obs], dtype=np.int32), dtype=wp.int32, device=dev)
        sph.obs_xform = wp.array(np.array([o.pose for o in obs], dtype=np.float32).reshape(-1, 7),
                                 dtype=wp.transform, device=dev)
        sph.obs_size = wp.array(np.array([o.kernel_size() for o in obs], dtype=np.float32).reshape(-1, 3),
                                dtype=wp.vec3, device=dev)
        lower = wp.array(self.lower.astype(np.float32), dtype=wp.float32, device=dev)
        upper = wp.array(self.upper.astype(np.float32), dtype=wp.float32, device=dev)
        self._device_tables[key] = (chain, sph, lower, upper)
        return self._device_tables[key]

    def _pair_groups(self):
        """Checked pairs sorted into runs by body pair, with one bounding sphere per body (broad phase).

        Returns ``pairs (N, 2)``, ``groups (Gs, 4)`` = (body_a, body_b, first, count),
        ``world (M, 2)``, ``world_groups (Gw, 4)`` = (body, obstacle, first, count), and the
        bodies' bounding-sphere centres ``(L, 3)`` (body frame) and radii ``(L,)`` [m].
        """
        L = len(self._body_parent)
        body, centre, radius = self._sphere_body, self._sphere_center, self._sphere_radius
        bcenter = np.zeros((L, 3))
        bradius = np.zeros(L)
        for b in range(L):
            m = body == b
            if np.any(m):
                lo = (centre[m] - radius[m, None]).min(0)
                hi = (centre[m] + radius[m, None]).max(0)
                bcenter[b] = 0.5 * (lo + hi)
                bradius[b] = np.max(np.linalg.norm(centre[m] - bcenter[b], axis=1) + radius[m])

        def runs(pairs, keys):
            order = np.lexsort((pairs[:, 1], pairs[:, 0], keys[:, 1], keys[:, 0])) if len(pairs) else np.zeros(0, int)
            pairs, keys = pairs[order], keys[order]
            groups = []
            for k in range(len(pairs)):
                if k == 0 or np.any(keys[k] != keys[k - 1]):
                    groups.append([keys[k, 0], keys[k, 1], k, 0])
                groups[-1][3] += 1
            return pairs.astype(np.int32).reshape(-1, 2), np.array(groups, dtype=np.int32).reshape(-1, 4)

        sp = self._pairs
        a, b = body[sp[:, 0]], body[sp[:, 1]]
        flip = a > b
        sp = np.where(flip[:, None], sp[:, ::-1], sp)
        pairs, groups = runs(sp, np.stack([np.minimum(a, b), np.maximum(a, b)], 1))
        wpairs = self._world_pairs
        world, world_groups = runs(wpairs, np.stack([body[wpairs[:, 0]], wpairs[:, 1]], 1))
        return pairs, groups, world, world_groups, bcenter, bradius

    # ------------------------------------------------------------------ input checks
    def check_q(self, q, *, name: str = "q") -> np.ndarray:
        """Validate a (B, dof) or (dof,) joint array; returns (B, dof) float64.

        Raises:
            ValueError: wrong shape, NaN or inf, a value beyond :data:`MAX_MAGNITUDE` (row and joint named).
        """
        a = as_numpy(q, name=name)
        if a.ndim == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[1] != self.dof:
            raise ValueError(
                f"{name}: expected shape (B, {self.dof}) for system {self.name!r} "
                f"({self.reference.dof} reference + {self.tool.dof} tool joints), got {tuple(np.shape(q))}"
            )
        if not np.all(np.isfinite(a)):
            rows = np.unique(np.nonzero(~np.isfinite(a))[0])
            raise ValueError(f"{name}: NaN or inf in rows {rows[:10].tolist()}")
        _check_magnitude(a, name, lambda k: f"joint {self.joint_names[k]!r}")
        return a

    def within_limits(self, q, *, tol: float = 1e-6) -> np.ndarray:
        """(B,) True where every joint is within its position limits."""
        a = self.check_q(q)
        return np.all((a >= self.lower - tol) & (a <= self.upper + tol), axis=1)

    # ------------------------------------------------------------------ kinematics
    def _run_fk(self, q, device):
        a = self.check_q(q)
        chain, _, _, _ = self.device_tables(device)
        dev = wp.get_device(device)
        qd = wp.array(a.astype(np.float32), dtype=wp.float32, device=dev)
        X = wp.empty((a.shape[0], len(self._body_parent)), dtype=wp.transform, device=dev)
        wp.launch(kfk.fk_kernel, dim=(a.shape[0], 2), inputs=[chain, qd], outputs=[X], device=dev)
        return X

    def link_poses(self, q, *, device=None) -> np.ndarray:
        """World poses of every body (see ``body_names``): (B, dof) -> (B, L, 7)."""
        return self._run_fk(q, device).numpy().astype(np.float64)

    def fk(self, q, *, device=None) -> tuple[np.ndarray, np.ndarray]:
        """World TCP poses of the reference and the tool robot, each (B, 7) [x, y, z, qx, qy, qz, qw]."""
        x = self.link_poses(q, device=device)
        ref = x[:, self.reference.tcp_body]
        tool = x[:, len(self.reference.body_names) + self.tool.tcp_body]
        return _canon(ref), _canon(tool)

    def relative_pose(self, q, *, device=None) -> np.ndarray:
        """Tool TCP in the reference TCP frame, (B, dof) -> (B, 7)."""
        from .transforms import matrix_to_pose, pose_to_matrix

        ref, tool = self.fk(q, device=device)
        return matrix_to_pose(np.linalg.inv(pose_to_matrix(ref)) @ pose_to_matrix(tool))

    def residual(self, q, target, *, absolute: bool = False, device=None) -> tuple[np.ndarray, np.ndarray]:
        """Pose residual and its analytic Jacobian.

        Args:
            q: (B, dof) joints.
            target: relative mode: (B, 7) tool-in-reference poses; absolute mode:
                (B, 2, 7) world TCP poses of (reference, tool).
            absolute: use the absolute (per-arm world pose) residual.

        Returns:
            ``(r, J)``: (B, 6) or (B, 12) residual [m, rad] and (B, 6|12, dof) Jacobian.
            Rows: position error (x - target) then rotation vector log(target^-1 x).
        """
        a = self.check_q(q)
        tgt = self.check_target(target, a.shape[0], absolute=absolute)
        dev = wp.get_device(device)
        chain, _, _, _ = self.device_tables(dev)
        X = self._run_fk(a, dev)
        m = 12 if absolute else 6
        r = wp.zeros((a.shape[0], m), dtype=wp.float32, device=dev)
        jac = wp.zeros((a.shape[0], m, self.dof), dtype=wp.float32, device=dev)
        wp.launch(kpose.residual_jacobian_kernel, dim=a.shape[0],
                  inputs=[chain, X, wp.array(tgt, dtype=wp.transform, device=dev), 1, int(absolute)],
                  outputs=[r, jac], device=dev)
        return r.numpy().astype(np.float64), jac.numpy().astype(np.float64)

    def check_target(self, target, batch: int | None = None, *, absolute: bool = False) -> np.ndarray:
        """Validate relative (B, 7) or absolute (B, 2, 7) targets; returns (B, 2, 7) float32.

        Raises:
            ValueError: wrong shape or batch size, NaN or inf, a quaternion whose norm is not 1, a position
                beyond :data:`MAX_MAGNITUDE` [m] (row and coordinate named).
        """
        t = as_numpy(target, name="target")
        if absolute:
            if t.ndim == 2 and t.shape == (2, 7):
                t = t[None]
            if t.ndim != 3 or t.shape[1:] != (2, 7):
                raise ValueError(f"target: absolute targets must be (B, 2, 7) (reference, tool), got {t.shape}")
            a = validate_poses(t[:, 0], name="target[:, 0] (reference)")
            b = validate_poses(t[:, 1], name="target[:, 1] (tool)")
            out = np.stack([a, b], axis=1)
        else:
            p = validate_poses(t, name="target")
            out = np.stack([p, p], axis=1)
        _check_magnitude(out[:, :, :3].reshape(-1, 6) if absolute else out[:, 0, :3], "target",
                         lambda k: f"position {'xyz'[k % 3]}" + (f" of the {('reference', 'tool')[k // 3]} pose"
                                                                  if absolute else ""))
        if batch is not None and out.shape[0] not in (1, batch):
            raise ValueError(f"target: {out.shape[0]} targets for {batch} configurations")
        if batch is not None and out.shape[0] == 1 and batch > 1:
            out = np.repeat(out, batch, axis=0)
        return out.astype(np.float32)

    def min_distance(self, q, *, device=None) -> np.ndarray:
        """(B,) smallest signed clearance [m] over all checked sphere pairs, self and world (not over
        :attr:`fixed_pairs`, whose distance no joint changes)."""
        return self.collision_cost(q, device=device)[1]

    def collision_cost(self, q, *, margin: float | None = None, beta: float = 0.01, device=None):
        """Collision cost (unweighted), min distance and joint gradient of the cost: (B,), (B,), (B, dof)."""
        a = self.check_q(q)
        out = self.evaluate(a, np.tile([0, 0, 0, 0, 0, 0, 1.0], (a.shape[0], 1)),
                            params=dict(w_position=0.0, w_orientation=0.0, w_limits=0.0, w_collision=1.0,
                                        margin=self.collision_margin if margin is None else margin, beta=beta),
                            device=device)
        return out["terms"][:, 3], out["min_distance"], out["grad"]

    def evaluate(self, q, target, *, params: dict | None = None, absolute: bool = False, device=None) -> dict:
        """One call of the fused IK cost kernel (pose, limits, collision) on host arrays.

        Returns a dict of numpy arrays: ``cost (B,)``, ``grad (B, dof)``, ``terms (B, 4)``
        (position, orientation, limits, collision), ``position_error``, ``rotation_error``,
        ``min_distance`` (B,).
        """

        a = self.check_q(q)
        tgt = self.check_target(target, a.shape[0], absolute=absolute)
        dev = wp.get_device(device)
        chain, sph, lower, upper = self.device_tables(dev)
        b = a.shape[0]
        p = make_cost_params(**(params or {}), mode=int(absolute))
        out = kcost.EvalBuffers(b, self, dev, True)
        keval.launch_evaluate(chain, sph, p, wp.array(a.astype(np.float32), dtype=wp.float32, device=dev),
                              wp.array(tgt, dtype=wp.transform, device=dev), lower, upper, 1, True, out,
                              cull=1.0e9, device=dev)
        f = lambda x: x.numpy().astype(np.float64)  # noqa: E731
        return dict(cost=f(out.cost), grad=f(out.grad), terms=f(out.terms), position_error=f(out.pos_err),
                    rotation_error=f(out.rot_err), min_distance=f(out.min_dist))

    def sample_configurations(self, n: int, *, seed: int = 0, collision_free: bool = True,
                              clearance: float = 0.0, max_tries: int = 200) -> np.ndarray:
        """(n, dof) uniform random configurations within limits, collision-free by rejection.

        Args:
            n: Number of configurations.
            seed: Seed of the random stream (the same seed gives the same configurations).
            collision_free: Keep only configurations whose :meth:`min_distance` is at least ``clearance``.
            clearance: Smallest clearance [m] a kept configuration has (pairs in :attr:`fixed_pairs` do not count).
            max_tries: Batches of candidates drawn before giving up.

        Raises:
            ValueError: bad arguments, or fewer than ``n`` configurations with ``clearance`` in ``max_tries``
                batches (the message gives the largest clearance seen and the pair that limited it).
        """
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if isinstance(clearance, bool) or not isinstance(clearance, numbers.Real) or not np.isfinite(clearance):
            raise ValueError(f"clearance must be a finite number [m], got {clearance!r}")
        if isinstance(max_tries, bool) or not isinstance(max_tries, numbers.Integral) or max_tries < 1:
            raise ValueError(f"max_tries must be an integer >= 1, got {max_tries!r}")
        if n == 0:
            return np.zeros((0, self.dof))
        rng = np.random.default_rng(seed)
        out = []
        got = tried = 0
        best, best_q = -np.inf, None
        for _ in range(max_tries):
            cand = rng.uniform(self.lower, self.upper, size=(max(2 * (n - got), 64), self.dof))
            tried += len(cand)
            if collision_free:
                d = self.min_distance(cand)
                if d.max() > best:
                    best, best_q = float(d.max()), cand[int(np.argmax(d))]
                cand = cand[d >= clearance]
            out.append(cand)
            got += len(cand)
            if got >= n:
                return np.concatenate(out)[:n]
        raise ValueError(f"system {self.name!r}: found only {got} of {n} configurations with clearance >= "
                         f"{clearance:g} m in {tried} random samples; the largest clearance seen was {best:.4f} m"
                         f"{self._closest_pair_note(best_q)}")

    def _closest_pair_note(self, q) -> str:
        """``" (between A and B)"``: the closest checked pair at configuration ``q`` (dof,), or ``""``."""
        if q is None or len(self._pairs) + len(self._world_pairs) == 0:
            return ""
        d_self, d_world = self._pair_distances(np.asarray(q, dtype=np.float64)[None], self._pairs, self._world_pairs)
        d = np.concatenate([d_self[0], d_world[0]])
        k = int(np.argmin(d))
        who = self._collider_names()
        if k < len(self._pairs):
            a, b = (who[x] for x in self._pairs[k])
        else:
            s, o = self._world_pairs[k - len(self._pairs)]
            a, b = who[s], f"world/{self.obstacles[o].name}"
        return f" (between {a} and {b})"


def _check_magnitude(a: np.ndarray, name: str, column) -> None:
    """Raise ``ValueError`` for the first entry of (B, n) ``a`` beyond :data:`MAX_MAGNITUDE`; ``column(k)`` names
    column ``k``."""
    big = np.abs(a) > MAX_MAGNITUDE
    if np.any(big):
        i, k = (int(x[0]) for x in np.nonzero(big))
        raise ValueError(f"{name}: row {i}, {column(k)} is {a[i, k]:.6g}, beyond {MAX_MAGNITUDE:g} in magnitude "
                         "(no arm reaches it; the kernels compute in float32)")


def _canon(pose: np.ndarray) -> np.ndarray:
    p = pose.copy()
    p[:, 3:] /= np.linalg.norm(p[:, 3:], axis=1, keepdims=True)
    p[p[:, 6] < 0, 3:] *= -1.0
    return p


# ---------------------------------------------------------------------- SRDF (MoveIt's self-collision exclusions)
_ARMS = ("reference", "tool")


def _urdf_link_names(urdf_path: str) -> set[str]:
    """Names of every ``<link>`` of a URDF file (already read once by :meth:`RobotModel.from_urdf`)."""
    return {e.get("name") for e in ET.parse(urdf_path).getroot().findall("link")}


def srdf_ignore_pairs(srdf, robot: RobotModel, *, arm: str = "reference",
                      other: RobotModel | None = None) -> tuple[tuple[str, str], ...]:
    """Link pairs of ``robot`` that a MoveIt SRDF file excludes from self-collision checking.

    The SRDF is read against ``robot``'s URDF alone, as MoveIt reads an SRDF against the one URDF it comes with, and
    the pairs are those of MoveIt's allowed-collision matrix built from it: every pair with a link of a
    ``<disable_default_collisions link="..."/>``, less the ``<enable_collisions link1 link2/>`` pairs, plus every
    ``<disable_collisions link1="..." link2="..." reason="..."/>`` pair (those win, as in MoveIt). Other elements
    (groups, group states, virtual joints, end effectors...) do not concern collision checking here and are skipped;
    ``reason`` is free text. Pairs with a link of the URDF that is not below the arm's ``base_link`` concern no
    collider of the arm and are dropped, as the data file's ``ignore_pairs`` are.

    Args:
        srdf: Path of the ``.srdf`` file.
        robot: The arm it describes.
        arm: ``"reference"`` or ``"tool"``: which arm of the system ``robot`` is (for messages).
        other: The system's other arm, if any: a link of it named in the SRDF gets a message saying that an SRDF
            given for one arm cannot exclude pairs across the two arms.

    Returns:
        Sorted ``(link_a, link_b)`` name pairs (``link_a < link_b``), each a pair of bodies of ``robot``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: malformed XML; a root element other than ``<robot>`` or top-level ``<link>`` elements (not an
            SRDF: the latter is a URDF); a collision element without its link attributes; a link that ``robot``'s
            URDF does not have. Each message names the file and, for a link, the link.
    """
    if not isinstance(srdf, (str, os.PathLike)):
        raise TypeError(f"srdf must be the path of an SRDF file, got {type(srdf).__name__}")
    path = os.fspath(srdf)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"SRDF file {path!r} not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path}: not an SRDF file: malformed XML ({e})") from None
    if root.tag != "robot":
        raise ValueError(f"{path}: not an SRDF file: its root element is <{root.tag}>, an SRDF's is <robot>")
    if root.find("link") is not None:  # an SRDF names links only inside its groups
        raise ValueError(f"{path}: not an SRDF file: it has top-level <link> elements, as a URDF has; pass the "
                         "robot's SRDF (MoveIt's semantic description), not its URDF")
    links = _urdf_link_names(robot.urdf_path)
    bodies = set(robot.body_names[:-1])  # the last body is the TCP frame, not a URDF link

    def link(e, attr: str) -> str:
        name = e.get(attr)
        if not name:
            raise ValueError(f"{path}: a <{e.tag}> element has no {attr}= attribute: {ET.tostring(e).decode().strip()}")
        if name in links:
            return name
        if other is not None and name in _urdf_link_names(other.urdf_path):
            other_arm = _ARMS[1 - _ARMS.index(arm)] if arm in _ARMS else "other"
            raise ValueError(
                f"{path}: <{e.tag}> names link {name!r}, which the {arm} arm ({robot.name!r}) does not have; it is a "
                f"link of the {other_arm} arm ({other.name!r}). An SRDF given for one arm is read against that "
                "arm's URDF alone, as MoveIt reads an SRDF against the URDF it comes with, so it cannot exclude "
                "pairs across the two arms: those stay checked (pairs whose distance no joint changes are left out "
                "by themselves, see DualArmSystem.fixed_pairs)")
        raise ValueError(f"{path}: <{e.tag}> names link {name!r}, which the {arm} arm ({robot.name!r}, URDF "
                         f"{robot.urdf_path}) does not have; its links are {sorted(links)}")

    default_off = [link(e, "link") for e in root.findall("disable_default_collisions")]
    enabled = {frozenset((link(e, "link1"), link(e, "link2"))) for e in root.findall("enable_collisions")}
    disabled = {frozenset((link(e, "link1"), link(e, "link2"))) for e in root.findall("disable_collisions")}
    off = {frozenset((a, b)) for a in default_off for b in bodies if b != a} - enabled
    off |= disabled
    return tuple(sorted(tuple(sorted(p)) for p in off if len(p) == 2 and p <= bodies))


def with_srdf(robot: RobotModel, srdf, *, arm: str = "reference", other: RobotModel | None = None) -> RobotModel:
    """``robot`` with the self-collision exclusions of a MoveIt SRDF joined to its ``ignore_pairs``.

    The SRDF's pairs (:func:`srdf_ignore_pairs`) add to the pairs the robot already ignores (its data file's
    ``ignore_pairs`` or, for a fitted URDF, its adjacent links); none is taken away. The system's sphere-pair tables,
    the collision cost, :meth:`DualArmSystem.min_distance` and the Newton contact check then all leave them out.

    Args:
        robot: The arm.
        srdf: Path of its ``.srdf`` file.
        arm, other: As for :func:`srdf_ignore_pairs` (messages only).

    Raises:
        FileNotFoundError, ValueError: as :func:`srdf_ignore_pairs`.
    """
    index = {n: i for i, n in enumerate(robot.body_names)}
    extra = {tuple(sorted((index[a], index[b]))) for a, b in srdf_ignore_pairs(srdf, robot, arm=arm, other=other)}
    return replace(robot, ignore_pairs=frozenset(robot.ignore_pairs) | frozenset(extra))


def _apply_srdfs(ref: RobotModel, tool: RobotModel, ref_srdf, tool_srdf) -> tuple[RobotModel, RobotModel]:
    """Both arms with their SRDFs applied (``None``: none for that arm)."""
    new_ref = ref if ref_srdf is None else with_srdf(ref, ref_srdf, arm="reference", other=tool)
    new_tool = tool if tool_srdf is None else with_srdf(tool, tool_srdf, arm="tool", other=ref)
    return new_ref, new_tool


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
    from .spheres import fit_spheres, geometry_to_mesh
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

