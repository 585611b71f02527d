"""Newton's LM IK given our relative-pose objective (the independent baseline of the evaluation)."""

import numpy as np


def test_newton_relative_ik_reaches_targets(dual_franka):
    from warp_etaik.apps.baselines import NewtonRelativeIK

    q_target = dual_franka.sample_configurations(6, seed=31)
    q_start = dual_franka.sample_configurations(6, seed=32)
    target = dual_franka.relative_pose(q_target)
    ik = NewtonRelativeIK(dual_franka, num_seeds=8, iterations=32, problems=6, device="cpu")
    res = ik.solve(target, q_start)
    ok = (res["position_error"] < 1e-3) & (res["rotation_error"] < 1e-2) & dual_franka.within_limits(res["q"])
    assert ok.mean() >= 5 / 6
    # the solution is really a different configuration reaching the same relative pose
    np.testing.assert_allclose(dual_franka.relative_pose(res["q"])[ok, :3], target[ok, :3], atol=1e-3)


def test_relative_pose_jacobian_matches_finite_differences(dual_franka):
    """The analytic Jacobian handed to newton.ik (``IKObjectiveRelativePose``), as Newton's LM assembles it
    from its motion subspaces, against central differences of the objective's residual (Newton's FK)."""
    import warp as wp

    from warp_etaik.apps.baselines import NewtonRelativeIK

    s = dual_franka
    ik = NewtonRelativeIK(s, num_seeds=1, iterations=1, problems=4, device="cpu")
    lm = ik.solver._impl  # Newton's LM optimizer: its residual and Jacobian passes (private API of newton 1.8)
    assert lm.residual_offsets[0] == 0  # the relative pose comes first, residual rows 0..5
    q = s.sample_configurations(4, seed=3)
    ik.targets.assign(s.check_target(s.relative_pose(s.sample_configurations(4, seed=4)), None)[:, 0])
    cols = np.asarray(ik.scene.dof_index)

    def residual(x):
        ctx = lm._ctx_solver(wp.array(ik._to_newton(x), dtype=wp.float32, device="cpu"))
        lm._residuals_analytic(ctx)
        return ctx, ctx.residuals.numpy()[:, :6].astype(np.float64)

    ctx, r = residual(q)
    jac = lm._jacobian_at(ctx).numpy()[:, :6][:, :, cols]
    assert np.abs(r).max() > 0.1  # far from the target: every residual part matters
    h = 1e-3
    fd = np.stack([(residual(q + h * e)[1] - residual(q - h * e)[1]) / (2 * h) for e in np.eye(s.dof)], axis=2)
    assert np.abs(fd[:, :, :7]).max() > 0.1 and np.abs(fd[:, :, 7:]).max() > 0.1  # both arms move it
    np.testing.assert_allclose(jac, fd, atol=2e-3, rtol=1e-2)
