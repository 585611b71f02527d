"""The sphere pairs that the collision cost checks: pairs that can never touch, pairs of one rigid body, neighbours
and structural contacts are left out; pairs that no joint moves relative to each other are listed as fixed pairs;
the checked pairs are grouped for the collision kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CollisionPairs", "FixedPair", "FIXED_PAIR_TOLERANCE"]

FIXED_PAIR_TOLERANCE = 1e-9
"""Largest change [m] of a sphere pair's signed distance over the sampled configurations and joint sweeps for which
the pair counts as fixed (:attr:`DualArmSystem.fixed_pairs`); float64 FK repeats a constant distance to about
1e-15 m."""

_SWEEP_BASES = 2  # configurations each joint is swept from when a pair looks fixed on the random samples
_SWEEP_STEPS = 361  # values per joint sweep: 1 degree steps over a 2 pi range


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


class CollisionPairs:
    """Pair selection of :class:`~warp_etaik.DualArmSystem` (its base class): methods that read the system's robots,
    spheres and obstacles."""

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
