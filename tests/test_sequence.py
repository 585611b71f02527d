"""Sequence-level ETA-IK: the two-sided time term and solve_sequence, on the CPU device."""

import numpy as np
import pytest
import warp as wp

from warp_etaik import Solver
from warp_etaik._src.ik.sequence import solve_sequence
from warp_etaik._src.time.time_terms import TimeTermClosedForm, TimeTermTwoSided
from warp_etaik._src.time.timing import execution_time


def test_two_sided_term_is_the_sum_of_both_moves(ur5_iiwa):
    """value = base(q_start -> q) + w base(q_next -> q) per problem, gradients likewise; against the base term
    called twice."""
    P, S, dof = 3, 4, ur5_iiwa.dof
    q = ur5_iiwa.sample_configurations(P * S, seed=1).astype(np.float32)
    q_start = ur5_iiwa.sample_configurations(P, seed=2).astype(np.float32)
    q_next = ur5_iiwa.sample_configurations(P, seed=3).astype(np.float32)
    w = np.array([1.0, 0.0, 0.5])
    base = TimeTermClosedForm()
    two = TimeTermTwoSided(TimeTermClosedForm())
    for t in (base, two):
        t.prepare(ur5_iiwa, "cpu")
    two.set_anchors(q_start, q_next, w)
    arr = lambda a: wp.array(a, dtype=wp.float32, device="cpu")  # noqa: E731
    v, g = wp.zeros(P * S), wp.zeros((P * S, dof))
    two(arr(q), arr(q_next[::-1].copy()), S, True, v, g)  # (the problems' own starts are not anchors)
    v1, g1, v2, g2 = wp.zeros(P * S), wp.zeros((P * S, dof)), wp.zeros(P * S), wp.zeros((P * S, dof))
    base(arr(q), arr(q_start), S, True, v1, g1)
    base(arr(q), arr(q_next), S, True, v2, g2)
    wr = np.repeat(w, S)
    np.testing.assert_allclose(v.numpy(), v1.numpy() + wr * v2.numpy(), rtol=1e-6)
    np.testing.assert_allclose(g.numpy(), g1.numpy() + wr[:, None] * g2.numpy(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="agree in P"):
        two.set_anchors(q_start, q_next, w[:2])


def test_solve_sequence_lowers_the_chain_time_and_keeps_every_view(ur5_iiwa):
    q_views = ur5_iiwa.sample_configurations(5, seed=11)
    q0 = ur5_iiwa.sample_configurations(1, seed=12)[0]
    targets = ur5_iiwa.relative_pose(q_views)
    solver = Solver(ur5_iiwa, objective="closed_form", num_seeds=16, device="cpu")
    res = solve_sequence(solver, targets, q0, sweeps=2)
    assert res.total <= res.initial_total + 1e-9
    assert res.success.all()
    # independent checks: every view reached (float64 FK of the numpy reference), the total the closed-form times
    rel = ur5_iiwa.relative_pose(res.q)
    assert np.abs(rel[:, :3] - targets[:, :3]).max() <= 1e-3 + 1e-5
    prev = np.concatenate([q0[None], res.q[:-1]])
    t = execution_time(ur5_iiwa, prev, res.q, method="closed_form")
    np.testing.assert_allclose(res.move_times[res.move_times < 100], t[res.move_times < 100], rtol=1e-6)
    assert np.all(ur5_iiwa.min_distance(res.q) >= 0.0) and np.all(ur5_iiwa.within_limits(res.q))
    with pytest.raises(ValueError, match="time term"):
        solve_sequence(Solver(ur5_iiwa, objective="none", num_seeds=4, device="cpu"), targets, q0)


def test_table_with_candidates_keeps_and_extends_the_costs(dual_franka):
    """Appending candidates to a cost table gives the costs a table built from scratch has, without recomputing
    the ones it held."""
    from warp_etaik._src.ik.sequence import EdgeCostTable, edge_costs

    q0 = dual_franka.sample_configurations(1, seed=1)[0]
    layers = [dual_franka.sample_configurations(k, seed=10 + k) for k in (2, 3, 2)]
    table = EdgeCostTable(dual_franka, q0, layers)
    table.layers([0, 1, 2])
    table.between(2, 0)
    extra = {0: dual_franka.sample_configurations(1, seed=40), 2: dual_franka.sample_configurations(2, seed=41)}
    grown = table.with_candidates(extra)
    assert [len(c) for c in grown.candidates] == [3, 3, 4]
    assert set(grown._between) == set(table._between) and set(grown._start) == set(table._start)
    fresh = EdgeCostTable(dual_franka, q0, grown.candidates)
    for (i, j), cost in grown._between.items():
        np.testing.assert_array_equal(cost, fresh.between(i, j))
    np.testing.assert_array_equal(grown.start(0), fresh.start(0))
    np.testing.assert_array_equal(grown.between(0, 1)[:2], table.between(0, 1))  # the old rows kept as they were
    np.testing.assert_allclose(grown.between(1, 2)[:, 2:], edge_costs(dual_franka, layers[1], extra[2]))
