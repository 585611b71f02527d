"""Sequence-level optimisation of a scan: choose one IK candidate per view (dynamic programming)
and optionally reorder the views (2-opt over the same edge costs).

Edge costs are execution times [s] of the straight move between two candidates (the
exact closed form, which agrees with TOPPRA to 0.01%); a move whose straight line
collides costs ``collision_penalty`` extra, so collision-free chains win whenever one
exists among the candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Edge cost [s] added for a move whose straight line collides (:func:`pair_costs`).
COLLISION_PENALTY = 1000.0

__all__ = ["COLLISION_PENALTY", "ChainPlan", "EdgeCostTable", "SequenceResult", "best_chain", "chain_cost",
           "edge_costs", "pair_costs", "plan_sequence", "reorder_views", "solve_sequence", "straight_line_clear"]


@dataclass
class ChainPlan:
    """A choice of one candidate per view: ``order`` (views in visiting order), ``choice`` (candidate
    index per visited view), ``total`` [s] of the edge costs from the start through all views."""

    order: np.ndarray
    choice: np.ndarray
    total: float


def straight_line_clear(system, q0: np.ndarray, q1: np.ndarray, *, step: float = 0.02,
                        clearance: float = 0.0) -> np.ndarray:
    """(E,) True where the straight joint line q0[e] -> q1[e] keeps ``min_distance >= clearance``,
    checked every ``step`` rad of the largest joint motion."""
    q0, q1 = np.atleast_2d(q0), np.atleast_2d(q1)
    n = np.maximum(2, np.ceil(np.abs(q1 - q0).max(axis=1) / step).astype(int) + 1)
    s = [np.linspace(0.0, 1.0, k) for k in n]
    pts = np.concatenate([q0[e] + s[e][:, None] * (q1[e] - q0[e]) for e in range(len(q0))])
    d = system.min_distance(pts)
    owner = np.repeat(np.arange(len(q0)), n)
    ok = np.ones(len(q0), dtype=bool)
    np.logical_and.at(ok, owner, d >= clearance)
    return ok


def pair_costs(system, q0: np.ndarray, q1: np.ndarray, *, collision_penalty: float = COLLISION_PENALTY,
               check_collisions: bool = True, step: float = 0.02) -> np.ndarray:
    """(E,) closed-form times [s] of the straight moves ``q0[e] -> q1[e]``, plus ``collision_penalty`` for each
    whose straight line collides (checked every ``step`` rad): the edge cost of a chain."""
    from ..time.timing import execution_time

    q0, q1 = np.atleast_2d(q0), np.atleast_2d(q1)
    t = execution_time(system, q0, q1, method="closed_form")
    if check_collisions:
        t = t + collision_penalty * ~straight_line_clear(system, q0, q1, step=step)
    return t


def edge_costs(system, a: np.ndarray, b: np.ndarray, **kw) -> np.ndarray:
    """(len(a), len(b)) :func:`pair_costs` from each row of ``a`` to each row of ``b``."""
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return pair_costs(system, a[ia.ravel()], b[ib.ravel()], **kw).reshape(len(a), len(b))


def best_chain(start_cost: np.ndarray, costs: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Viterbi: ``start_cost (K0,)`` start->layer 0, ``costs[v] (K_v, K_{v+1})`` -> (choice per layer, total)."""
    acc = np.asarray(start_cost, dtype=np.float64)
    back = []
    for c in costs:
        tot = acc[:, None] + c
        back.append(np.argmin(tot, axis=0))
        acc = tot.min(axis=0)
    last = int(np.argmin(acc))
    choice = [last]
    for b in reversed(back):
        choice.append(int(b[choice[-1]]))
    return np.array(choice[::-1]), float(acc[last])


def chain_cost(start_cost: np.ndarray, costs: list[np.ndarray], choice) -> float:
    """Total edge cost of a given choice per layer."""
    total = float(start_cost[choice[0]])
    for v, c in enumerate(costs):
        total += float(c[choice[v], choice[v + 1]])
    return total


class EdgeCostTable:
    """Edge costs of a scan, computed once per (layer, layer) and cached: ``start(v)`` (K_v,) from
    ``q_start`` to view ``v``'s candidates, ``between(i, j)`` (K_i, K_j) from view ``i`` to view ``j``."""

    def __init__(self, system, q_start: np.ndarray, candidates: list[np.ndarray], **kw):
        self.system, self.q_start, self.candidates, self.kw = system, q_start, [np.asarray(c) for c in candidates], kw
        self._start: dict[int, np.ndarray] = {}
        self._between: dict[tuple[int, int], np.ndarray] = {}

    def start(self, v: int) -> np.ndarray:
        if v not in self._start:
            self._start[v] = edge_costs(self.system, self.q_start[None], self.candidates[v], **self.kw)[0]
        return self._start[v]

    def between(self, i: int, j: int) -> np.ndarray:
        if (i, j) not in self._between:
            self._between[i, j] = edge_costs(self.system, self.candidates[i], self.candidates[j], **self.kw)
        return self._between[i, j]

    def with_candidates(self, extra: dict[int, np.ndarray]) -> EdgeCostTable:
        """A table whose view ``v`` also has the candidates ``extra[v]`` (M_v, dof), appended after its own (so
        every plan of this table indexes the same candidates there); the costs this table computed are kept and
        only those of the new candidates are computed."""
        extra = {v: np.asarray(c).reshape(-1, self.q_start.shape[0]) for v, c in extra.items() if len(c)}
        new = EdgeCostTable(self.system, self.q_start,
                            [np.concatenate([c, extra[v]]) if v in extra else c for v, c in enumerate(self.candidates)],
                            **self.kw)
        for v, cost in self._start.items():
            new._start[v] = np.concatenate([cost, edge_costs(self.system, self.q_start[None], extra[v], **self.kw)[0]]
                                           ) if v in extra else cost
        for (i, j), cost in self._between.items():
            if i in extra:  # rows from view i's new candidates to all of view j's
                cost = np.concatenate([cost, edge_costs(self.system, extra[i], self.candidates[j], **self.kw)])
            if j in extra:  # columns from all of view i's (old and new) to view j's new ones
                cost = np.concatenate([cost, edge_costs(self.system, new.candidates[i], extra[j], **self.kw)], axis=1)
            new._between[i, j] = cost
        return new

    def layers(self, order) -> tuple[np.ndarray, list[np.ndarray]]:
        """Start costs and consecutive-layer costs along ``order``."""
        order = list(order)
        return self.start(order[0]), [self.between(a, b) for a, b in zip(order[:-1], order[1:], strict=True)]


def plan_sequence(table: EdgeCostTable, order=None) -> ChainPlan:
    """Best candidate chain through the table's views visited in ``order`` (default: as given)."""
    order = np.arange(len(table.candidates)) if order is None else np.asarray(order)
    choice, total = best_chain(*table.layers(order))
    return ChainPlan(order=order, choice=choice, total=total)


def reorder_views(table: EdgeCostTable, *, iterations: int = 50) -> ChainPlan:
    """Shortest open tour from the start over the views: nearest neighbour on the cheapest candidate-pair
    costs, improved by 2-opt, the tour scored exactly by :func:`plan_sequence`. Never worse than the
    given order."""
    n = len(table.candidates)
    best = plan_sequence(table)
    if n < 3:
        return best
    lb = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                lb[i, j] = table.between(i, j).min()
    s0 = np.array([table.start(i).min() for i in range(n)])
    tour = [int(np.argmin(s0))]
    while len(tour) < n:
        rest = [j for j in range(n) if j not in tour]
        tour.append(min(rest, key=lambda j: lb[tour[-1], j]))

    def approx(t):
        return s0[t[0]] + sum(lb[t[k], t[k + 1]] for k in range(n - 1))

    improved, it = True, 0
    while improved and it < iterations:
        improved, it = False, it + 1
        for i in range(n - 1):
            for j in range(i + 1, n):
                cand = tour[:i] + tour[i:j + 1][::-1] + tour[j + 1:]
                if approx(cand) < approx(tour) - 1e-9:
                    tour, improved = cand, True
    plan = plan_sequence(table, order=tour)
    return plan if plan.total < best.total else best


@dataclass
class SequenceResult:
    """Result of :func:`solve_sequence` for N views.

    Attributes:
        q: (N, dof) one configuration per view, in the order given [rad].
        success: (N,) each view's configuration reaches its target (the solver's tolerances, float64 FK), within
            the limits and collision-free.
        move_times: (N,) closed-form time [s] of the straight move into each view (from ``q_start``, then from the
            previous view); ``total`` [s] their sum with ``collision_penalty`` for each move whose straight line
            collides (the cost :func:`plan_sequence` minimises).
        initial_total: the same total of the initial chain; ``sweeps``: sweeps run; ``changed``: views whose
            configuration the sweeps replaced.
    """

    q: np.ndarray
    success: np.ndarray
    move_times: np.ndarray
    total: float
    initial_total: float
    sweeps: int
    changed: int


def _chain_total(system, q_start, q, **kw) -> tuple[np.ndarray, float]:
    t = pair_costs(system, np.concatenate([q_start[None], q[:-1]]), q, **kw)
    return t, float(t.sum())


def solve_sequence(solver, targets, q_start, *, q_init=None, sweeps: int = 8, top_k: int = 4,
                   collision_penalty: float = COLLISION_PENALTY, step: float = 0.02) -> SequenceResult:
    """Sequence-level ETA-IK: the configurations of all N views of a chain optimised for its total execution time.

    Each view's configuration is re-solved with its own relative pose, the collision and limit costs, and the time
    of *both* its moves, in from the previous view and out to the next (:class:`~warp_etaik.TimeTermTwoSided`
    around the solver's time term). The views are updated in red-black order (every other view in one batched
    solve, its neighbours held, then the others), so each half-sweep is one :meth:`Solver.solve` of about N
    problems (each view once from its current configuration, once from the previous view's) and exact block
    coordinate descent on the chain: a view's new configuration (the solve's best or one
    of its ``top_k`` distinct solutions) is kept only when it succeeds and lowers the chain's closed-form total
    (the edge cost of :func:`plan_sequence`, collision penalty included), so the total never rises.

    Args:
        solver: A :class:`~warp_etaik.Solver` with a time term (its config is reused, its term wrapped).
        targets: (N, 7) relative poses of the views, in visiting order.
        q_start: (dof,) the configuration before the first view [rad].
        q_init: (N, dof) the initial chain (default: each view solved greedily from the previous one).
        sweeps: Most red-black sweeps (fewer when a sweep lowers nothing; on the default scan 8 reached 0.949 of
            the greedy chain where 3 stopped at 0.955).
        top_k: Distinct solutions a re-solve offers per view.
        collision_penalty, step: Of the straight-move edge cost (:func:`edge_costs`).

    Raises:
        ValueError: a solver without a time term, bad shapes.
    """
    from ..time.time_terms import TimeTermTwoSided
    from .solver import Solver

    if solver.time_term is None:
        raise ValueError("solve_sequence needs a solver with a time term (objective 'distance', 'closed_form', "
                         "'mlp' or a TimeTerm)")
    system = solver.system
    tg = np.asarray(targets, dtype=np.float64).reshape(-1, 7)
    n = len(tg)
    q0 = system.check_q(q_start, name="q_start").reshape(-1)
    if q0.shape[0] != system.dof:
        raise ValueError(f"q_start must be one configuration ({system.dof},), got {np.shape(q_start)}")
    kw = dict(collision_penalty=collision_penalty, step=step)
    if q_init is None:
        q = np.empty((n, system.dof))
        prev = q0
        for v in range(n):
            q[v] = solver.solve(tg[v:v + 1], prev[None]).q[0]
            prev = q[v]
    else:
        q = system.check_q(q_init, name="q_init").copy()
        if q.shape[0] != n:
            raise ValueError(f"q_init has {q.shape[0]} rows for {n} targets")
    term = TimeTermTwoSided(solver.time_term)
    # no refinement: the tie-breaker's anchor here is the view's current configuration, which it must hold
    two = Solver(system, solver.config.replace(objective=term, fused=False, use_graph=False, refine_iters=0),
                 device=solver.device)
    ok = _views_ok(system, solver, q, tg)
    times, total = _chain_total(system, q0, q, **kw)
    initial, changed, ran = total, set(), 0
    for _ in range(int(sweeps)):
        ran += 1
        before = total
        for parity in (0, 1):
            views = np.arange(parity, n, 2)
            if len(views) == 0:
                continue
            prev = np.array([q0 if v == 0 else q[v - 1] for v in views])
            nxt = np.array([q[v + 1] if v + 1 < n else q[v] for v in views])
            m = len(views)
            w = np.array([1.0 if v + 1 < n else 0.0 for v in views])
            term.set_anchors(np.tile(prev, (2, 1)), np.tile(nxt, (2, 1)), np.tile(w, 2))
            # each view twice in one batch: started at its current configuration (seed 0 descends from there, the
            # distance tie-breaker holds it near) and at the previous view's (as the greedy chain explored)
            res = two.solve(np.tile(tg[views], (2, 1)), np.concatenate([q[views], prev]), top_k=top_k,
                            allow_start_in_collision=True)
            for i, v in enumerate(views):
                cands = np.concatenate([res.solutions[k][res.solutions_success[k]] for k in (i, i + m)])
                if len(cands) == 0:
                    continue
                opts = np.concatenate([q[v][None], cands])  # the current configuration first
                c = pair_costs(system, np.repeat(prev[i:i + 1], len(opts), axis=0), opts, **kw)
                if v + 1 < n:
                    c = c + pair_costs(system, opts, np.repeat(nxt[i:i + 1], len(opts), axis=0), **kw)
                best = 1 + int(np.argmin(c[1:]))
                if c[best] < c[0] - 1e-9 or not ok[v]:
                    q[v] = opts[best]
                    ok[v] = True
                    changed.add(int(v))
        times, total = _chain_total(system, q0, q, **kw)
        if total >= before - 1e-9:
            break
    return SequenceResult(q=q, success=ok, move_times=times, total=total, initial_total=initial, sweeps=ran,
                          changed=len(changed))


def _views_ok(system, solver, q, targets) -> np.ndarray:
    """(N,) each configuration reaches its view's target within the solver's tolerances (float64 FK), lies
    within the limits and is collision-free."""
    from .result import _pose_errors64

    pe, re = _pose_errors64(system, q, targets, False)
    return ((pe <= solver.position_tolerance) & (re <= solver.rotation_tolerance) & system.within_limits(q)
            & (system.min_distance(q) >= 0.0))
