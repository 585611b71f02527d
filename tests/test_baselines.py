"""Newton's LM IK given our relative-pose objective (the independent baseline of the evaluation)."""

import numpy as np


def test_newton_relative_ik_reaches_targets(dual_franka):
    from warp_etaik.baselines import NewtonRelativeIK

    q_target = dual_franka.sample_configurations(6, seed=31)
    q_start = dual_franka.sample_configurations(6, seed=32)
    target = dual_franka.relative_pose(q_target)
    ik = NewtonRelativeIK(dual_franka, num_seeds=8, iterations=32, problems=6, device="cpu")
    res = ik.solve(target, q_start)
    ok = (res["position_error"] < 1e-3) & (res["rotation_error"] < 1e-2) & dual_franka.within_limits(res["q"])
    assert ok.mean() >= 5 / 6
    # the solution is really a different configuration reaching the same relative pose
    np.testing.assert_allclose(dual_franka.relative_pose(res["q"])[ok, :3], target[ok, :3], atol=1e-3)
