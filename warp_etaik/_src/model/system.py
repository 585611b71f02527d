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
import warnings
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ...kernels import cost as kcost
from ...kernels import evaluate as keval
from ...kernels import fk as kfk
from ...kernels import pose as kpose
from ...kernels.collision import Spheres
from ...kernels.fk import Chain
from .collision_pairs import CollisionPairs
from .cost_params import make_cost_params
from .obstacles import Obstacle
from .robot import RobotModel
from .srdf import _apply_srdfs
from .transforms import validate_poses

__all__ = [
    "Attachment",
    "DualArmSystem",
    "MAX_MAGNITUDE",
    "as_numpy",
]

MAX_MAGNITUDE = 1e6
"""Largest accepted absolute joint value [rad or m] and target position [m]: far beyond any arm's reach or joint range,
and well inside float32 (the kernels' precision, which still resolves it to 0.06), so that a value such as 1e39 is
refused by name instead of overflowing to inf in the cast with only a numpy warning."""

#: Pairs per group in the split group tables (``Spheres.groups_split``) that the collision kernel uses when many
#: threads share a row: small enough that 32-64 threads get even shares of a row's ~1,300 pairs.
PAIR_GROUP_MAX = 8


_PAIR_SAMPLES = 256  # random configurations of the always-colliding and fixed-pair tests (fixed seed)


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


def _split_runs(groups: np.ndarray, max_pairs: int) -> np.ndarray:
    """Runs ``(G, 4)`` = (key_a, key_b, first, count) cut into pieces of at most ``max_pairs`` pairs (same pair
    order; each piece repeats its run's bounding-sphere test), so that many collision threads a row get even
    shares."""
    pieces = [[a, b, first + s, min(max_pairs, count - s)] for a, b, first, count in groups.tolist()
              for s in range(0, count, max_pairs)]
    return np.array(pieces, dtype=np.int32).reshape(-1, 4)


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
class DualArmSystem(CollisionPairs):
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


