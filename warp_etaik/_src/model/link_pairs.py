"""Link poses of a URDF and the link pairs that sphere models may leave out: neighbours, rigidly joined links,
structural contacts and the fraction of a pair's joint range in which its spheres overlap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import trimesh

from .spheres import _transform_spheres, fit_robot_spheres
from .urdf import MOVABLE_TYPES, UrdfJoint, UrdfRobot

__all__ = ["adjacent_link_pairs", "link_poses", "overlap_fraction", "spheres_overlap"]


def _joint_motion(joint: UrdfJoint, q: float) -> np.ndarray:
    t = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        t[:3, :3] = trimesh.transformations.rotation_matrix(q, joint.axis)[:3, :3]
    elif joint.type == "prismatic":
        t[:3, 3] = q * joint.axis
    return t


def _joint_value(joint: UrdfJoint, q: dict[str, float]) -> float:
    if joint.mimic is not None:
        master, mult, offset = joint.mimic
        return mult * q.get(master, 0.0) + offset
    return q.get(joint.name, 0.0)


def link_poses(urdf_robot: UrdfRobot, q: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Forward kinematics of every link.

    Args:
        urdf_robot: The robot.
        q: Joint values by joint name [rad or m]; missing joints are 0.

    Returns:
        ``{link: (4, 4) pose in the root frame}``.
    """
    q = q or {}
    poses = {urdf_robot.root: np.eye(4)}
    children: dict[str, list[UrdfJoint]] = {}
    for j in urdf_robot.joints:
        children.setdefault(j.parent, []).append(j)
    stack = [urdf_robot.root]
    while stack:
        parent = stack.pop()
        for j in children.get(parent, []):
            poses[j.child] = poses[parent] @ j.origin @ _joint_motion(j, _joint_value(j, q))
            stack.append(j.child)
    return poses


def spheres_overlap(a: np.ndarray, pose_a: np.ndarray, b: np.ndarray, pose_b: np.ndarray, margin: float = 0.0) -> bool:
    """Whether any sphere of set ``a`` (in frame ``pose_a``) comes within ``margin`` [m] of one of ``b``."""
    ca = _transform_spheres(np.asarray(a, float), pose_a)
    cb = _transform_spheres(np.asarray(b, float), pose_b)
    d = np.linalg.norm(ca[:, None, :3] - cb[None, :, :3], axis=-1) - ca[:, None, 3] - cb[None, :, 3]
    return bool((d < margin).any())


def _rigid_groups(robot: UrdfRobot) -> dict[str, str]:
    """Link -> the topmost link of its rigid group (links joined through fixed joints only)."""
    group = {}
    for link in robot.links:
        top = link
        while (j := robot.joint_to(top)) is not None and j.type == "fixed":
            top = j.parent
        group[link] = top
    return group


def _lowest_common_ancestor(robot: UrdfRobot, a: str, b: str) -> str:
    up_b = {b} | {j.parent for j in robot.chain(b)}
    return next(x for x in [a] + [j.parent for j in robot.chain(a)[::-1]] if x in up_b)


def _joints_below(robot: UrdfRobot, top: str, link: str) -> list[UrdfJoint]:
    """Joints from ``top`` down to ``link`` (``top`` must be an ancestor of ``link``)."""
    out = []
    while link != top:
        j = robot.joint_to(link)
        out.append(j)
        link = j.parent
    return out[::-1]


def _path_joints(robot: UrdfRobot, a: str, b: str) -> tuple[str, list[UrdfJoint], list[UrdfJoint]]:
    """(lowest common ancestor, joints from it down to ``a``, joints from it down to ``b``)."""
    top = _lowest_common_ancestor(robot, a, b)
    return top, _joints_below(robot, top, a), _joints_below(robot, top, b)


def _pose_along(joints: Sequence[UrdfJoint], q: dict[str, float]) -> np.ndarray:
    t = np.eye(4)
    for j in joints:
        t = t @ j.origin @ _joint_motion(j, _joint_value(j, q))
    return t


def _joint_range(joint: UrdfJoint) -> tuple[float, float]:
    if math.isfinite(joint.lower) and math.isfinite(joint.upper):
        return joint.lower, joint.upper
    return -math.pi, math.pi


def overlap_fraction(
    urdf_robot: UrdfRobot,
    a: str,
    b: str,
    spheres_a: np.ndarray,
    spheres_b: np.ndarray,
    *,
    samples_per_joint: int = 16,
    margin: float = 0.0,
) -> float:
    """Fraction of configurations in which the spheres of links ``a`` and ``b`` overlap.

    Only the movable joints on the tree path between the links change their relative
    pose; those are sampled on a regular grid over their limits (``samples_per_joint``
    values each, continuous joints over [-pi, pi]).

    Args:
        urdf_robot: The robot.
        a, b: Link names.
        spheres_a, spheres_b: (n, 4) spheres in the links' frames [m].
        samples_per_joint: Grid values per path joint.
        margin: Spheres closer than this count as overlapping [m].

    Returns:
        The fraction in [0, 1].
    """
    _, down_a, down_b = _path_joints(urdf_robot, a, b)
    path = [j for j in down_a + down_b if j.type in MOVABLE_TYPES and j.mimic is None]
    grids = [np.linspace(*_joint_range(j), samples_per_joint) for j in path]
    values = np.stack(np.meshgrid(*grids, indexing="ij"), -1).reshape(-1, len(path)) if path else np.zeros((1, 0))
    hits = 0
    for row in values:
        q = {j.name: float(v) for j, v in zip(path, row, strict=True)}
        rel = np.linalg.inv(_pose_along(down_a, q)) @ _pose_along(down_b, q)
        hits += spheres_overlap(spheres_a, np.eye(4), spheres_b, rel, margin)
    return hits / len(values)


def _movable_joints_between(robot: UrdfRobot, a: str, b: str) -> int:
    """Number of movable joints on the tree path between links ``a`` and ``b``."""
    _, down_a, down_b = _path_joints(robot, a, b)
    return sum(j.type in MOVABLE_TYPES for j in down_a + down_b)


def _structural_pairs(robot: UrdfRobot) -> set[tuple[str, str]]:
    """Pairs adjacent by construction: rigid groups, neighbouring groups, knuckle links."""
    group = _rigid_groups(robot)
    members: dict[str, list[str]] = {}
    for link, top in group.items():
        members.setdefault(top, []).append(link)
    pairs = set()
    for links in members.values():
        pairs |= {(a, b) for a in links for b in links if a != b}
    for j in robot.joints:
        if j.type in MOVABLE_TYPES:
            pairs |= {(a, b) for a in members[group[j.parent]] for b in members[group[j.child]]}
        if j.type in MOVABLE_TYPES and np.linalg.norm(j.origin[:3, 3]) < 1e-9:
            into = robot.joint_to(j.parent)
            if into is not None and into.type in MOVABLE_TYPES:
                pairs.add((into.parent, j.child))
    return pairs


def adjacent_link_pairs(
    urdf_robot: UrdfRobot,
    spheres: dict[str, np.ndarray] | None = None,
    *,
    max_joints: int = 2,
    min_overlap: float = 0.15,
    samples_per_joint: int = 16,
    margin: float = 0.0,
) -> list[tuple[str, str]]:
    """Link pairs that self-collision checking should skip.

    A pair is skipped when

    1. the links are joined through fixed joints only (one rigid group, e.g. link 7,
       flange, hand and fingers), or their rigid groups are joined by one movable
       joint (parent and child);
    2. one link is a *knuckle*: joints A->B and B->C with the B->C joint origin at
       zero offset from B (two joint axes meeting in one point) make (A, C) neighbours;
    3. the links are at most ``max_joints`` movable joints apart and their spheres
       overlap in at least ``min_overlap`` of the configurations of the joints between
       them (:func:`overlap_fraction`): such pairs touch around a shared joint, and
       checking them would forbid most of those joints' range.

    Rule 3 looks at the whole range of the joints in between rather than at one
    reference configuration such as q = 0: a Panda at q = 0 has its hand folded onto
    the forearm, a real collision that must stay checked, while a UR5's wrist 1 and
    wrist 3 spheres touch over most of the wrist 2 range and are never separable.

    Args:
        urdf_robot: The robot.
        spheres: ``{link: (n, 4)}`` in link frames [m]; fitted with the defaults when
            ``None``.
        max_joints: Largest number of movable joints between the links for rule 3.
        min_overlap: Overlapping fraction from which rule 3 skips a pair.
        samples_per_joint: Grid values per joint for rule 3.
        margin: Spheres closer than this count as overlapping in rule 3 [m].

    Returns:
        Sorted ``(a, b)`` pairs of links that both have collision geometry, ``a``
        before ``b`` in URDF order.
    """
    if spheres is None:
        spheres = fit_robot_spheres(urdf_robot)[0]
    spheres = {k: np.asarray(v, float).reshape(-1, 4) for k, v in spheres.items() if len(v)}
    order = {n: i for i, n in enumerate(urdf_robot.links)}
    pairs = {tuple(sorted(p, key=order.get)) for p in _structural_pairs(urdf_robot)}
    names = sorted(spheres, key=order.get)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if (a, b) in pairs or _movable_joints_between(urdf_robot, a, b) > max_joints:
                continue
            f = overlap_fraction(
                urdf_robot, a, b, spheres[a], spheres[b], samples_per_joint=samples_per_joint, margin=margin
            )
            if f >= min_overlap:
                pairs.add((a, b))
    keep = [p for p in pairs if p[0] in spheres and p[1] in spheres]
    return sorted(keep, key=lambda p: (order[p[0]], order[p[1]]))
