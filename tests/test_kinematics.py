"""Kinematic core: FK against Newton, pinocchio and a hand-computed chain; Jacobians and gradients
against central finite differences of an independent float64 reference; collisions; bad input."""

import math

import numpy as np
import pytest
import reference as ref

from warp_etaik import DualArmSystem, RobotModel, UrdfError, load_system
from warp_etaik._src.model.robot import bundled_robot_names
from warp_etaik._src.model.transforms import matrix_to_pose, pose_to_matrix, quat_to_matrix


def _quat_close(a, b, tol):
    d = np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return np.all(d < tol), d.max()


def _assert_fk_matches_newton(system, q):
    """Every body pose of the system's reference arm at (B, dof) ``q`` (the tool arm at zero) against
    ``newton.eval_fk`` of the same URDF at the same base pose."""
    import newton
    import warp as wp

    robot = system.reference
    base = np.asarray(robot.base_pose, dtype=np.float64)
    builder = newton.ModelBuilder()
    builder.add_urdf(robot.urdf_path, floating=False, xform=wp.transform(base[:3], base[3:]), hide_visuals=True)
    model = builder.finalize("cpu")
    labels = list(model.joint_label)
    qstart = model.joint_q_start.numpy()
    index = [qstart[next(k for k, lab in enumerate(labels) if lab.endswith("/" + jn))] for jn in robot.joint_names]
    bodies = [lab.split("/", 1)[1] for lab in model.body_label]

    ours = system.link_poses(np.concatenate([q, np.zeros((len(q), system.tool.dof))], axis=1))
    for row in range(len(q)):
        jq = np.zeros(model.joint_coord_count, dtype=np.float32)
        jq[index] = q[row]
        state = model.state()
        newton.eval_fk(model, wp.array(jq, dtype=wp.float32), model.joint_qd, state)
        theirs = state.body_q.numpy()
        for k, link in enumerate(bodies):
            mine = ours[row, robot.body_index(link)]
            assert np.abs(mine[:3] - theirs[k, :3]).max() < 1e-5, (robot.name, link)
            ok, err = _quat_close(mine[3:], theirs[k, 3:], 1e-5)
            assert ok, (robot.name, link, err)


@pytest.mark.parametrize("name", ["panda", "ur5", "iiwa14"])
def test_fk_every_link_matches_newton(name, rng):
    base = np.array([0.3, -0.2, 0.5, 0.0, 0.0, math.sin(0.35), math.cos(0.35)])
    robot = RobotModel.from_bundled(name, base_pose=base)
    system = DualArmSystem("single", robot, RobotModel.from_bundled(name, base_pose=[5, 5, 0, 0, 0, 0, 1]))
    _assert_fk_matches_newton(system, rng.uniform(robot.lower, robot.upper, size=(6, robot.dof)))
    # the certification's TCP-only chain (frozen finger joints and fixed links folded) against every-body FK
    q = rng.uniform(robot.lower, robot.upper, size=(6, robot.dof))
    np.testing.assert_allclose(robot.tcp_transform(q), robot.body_transforms(q)[:, robot.tcp_body], atol=1e-13)
    np.testing.assert_allclose(robot.tcp_transform(q[0]), robot.body_transforms(q[:1])[:, robot.tcp_body],
                               atol=1e-13)


def _hand_panda_tcp(q):
    """Panda TCP from FACTS.md's joint table, multiplied out by hand (no URDF involved)."""

    def tr(x, y, z, r=0.0, p=0.0, yw=0.0):
        t = np.eye(4)
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(yw), np.sin(yw)
        t[:3, :3] = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                              [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                              [-sp, cp * sr, cp * cr]])
        t[:3, 3] = (x, y, z)
        return t

    def rz(a):
        return tr(0, 0, 0, 0, 0, a)

    h = math.pi / 2
    joints = [tr(0, 0, 0.333), tr(0, 0, 0, -h), tr(0, -0.316, 0, h), tr(0.0825, 0, 0, h),
              tr(-0.0825, 0.384, 0, -h), tr(0, 0, 0, h), tr(0.088, 0, 0, h)]
    t = np.eye(4)
    for j, qj in zip(joints, q, strict=True):
        t = t @ j @ rz(qj)
    return t @ tr(0, 0, 0.107) @ tr(0, 0, 0, 0, 0, -math.pi / 4) @ tr(0, 0, 0.1034)


def test_fk_matches_hand_computed_panda(dual_franka, rng):
    q = rng.uniform(dual_franka.lower, dual_franka.upper, size=(5, dual_franka.dof))
    ref_tcp, _ = dual_franka.fk(q)
    for row in range(len(q)):
        t = _hand_panda_tcp(q[row, :7])
        assert np.abs(ref_tcp[row, :3] - t[:3, 3]).max() < 1e-5
        assert np.abs(quat_to_matrix(ref_tcp[row, 3:]) - t[:3, :3]).max() < 1e-5


def test_iiwa_zero_pose_is_straight_up(ur5_iiwa):
    """iiwa at q = 0 stands straight: link 7 at 1.261 m above its base, the TCP 0.275 m further."""
    q = np.zeros((1, ur5_iiwa.dof))
    ref_tcp, _ = ur5_iiwa.fk(q)
    base = np.array(ur5_iiwa.reference.base_pose)
    np.testing.assert_allclose(ref_tcp[0, :3], base[:3] + [0, 0, 1.261 + 0.275], atol=1e-5)


def test_third_party_fk_matches_pinocchio(third_party, rng):
    """Two non-bundled URDFs (package:// meshes, fixed joints, extra links) against pinocchio."""
    pin = pytest.importorskip("pinocchio")
    sysm = third_party
    q = rng.uniform(sysm.lower, sysm.upper, size=(4, sysm.dof))
    poses = sysm.link_poses(q)
    off = 0
    for arm, robot in ((0, sysm.reference), (1, sysm.tool)):
        model = pin.buildModelFromUrdf(robot.urdf_path)
        data = model.createData()
        base = pose_to_matrix(robot.base_pose)
        qarm = q[:, :sysm.reference.dof] if arm == 0 else q[:, sysm.reference.dof:]
        for row in range(len(q)):
            qp = pin.neutral(model)
            for k, jn in enumerate(robot.joint_names):
                qp[model.joints[model.getJointId(jn)].idx_q] = qarm[row, k]
            pin.framesForwardKinematics(model, data, qp)
            for link in robot.body_names[:-1]:
                m = data.oMf[model.getFrameId(link)]
                t = base @ np.block([[m.rotation, m.translation[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
                mine = poses[row, off + robot.body_index(link)]
                assert np.abs(mine[:3] - t[:3, 3]).max() < 1e-5, link
                assert np.abs(quat_to_matrix(mine[3:]) - t[:3, :3]).max() < 1e-5, link
        off += len(robot.body_names)
    assert sysm.num_spheres > 10  # fitted from the meshes on load
    assert np.all(np.isfinite(sysm.min_distance(q)))


def _target_at(system, q, absolute):
    """What ``q`` (B, dof) reaches: the relative pose (B, 7), or with ``absolute`` both arms' world TCP
    poses (B, 2, 7)."""
    if not absolute:
        return matrix_to_pose(ref.relative_transform(system, q))
    return np.stack([matrix_to_pose(t) for t in ref.tcp_transforms(system, q)], axis=1)


def _residual_np(system, x, target, absolute):
    """Float64 reference residual of (B, dof) ``x``: relative (B, 6), or with ``absolute`` the two arms'
    world residuals side by side (B, 12)."""
    tm = pose_to_matrix(target)
    if not absolute:
        return ref.residual(system, x, tm)
    arms = ref.tcp_transforms(system, x)
    return np.concatenate([ref.world_residual(t, tm[:, arm]) for arm, t in enumerate(arms)], axis=1)


@pytest.mark.parametrize("absolute", [False, True])
def test_residual_jacobian_matches_finite_differences(system, absolute, rng):
    q = system.sample_configurations(6, seed=3)
    target = _target_at(system, q + 0.05 if absolute else q + rng.normal(0, 0.1, q.shape), absolute)
    r, jac = system.residual(q, target, absolute=absolute)

    def res_np(x):
        return _residual_np(system, x, target, absolute)

    np.testing.assert_allclose(r, res_np(q), atol=2e-5)
    h = 1e-6
    for j in range(system.dof):
        e = np.zeros_like(q)
        e[:, j] = h
        fd = (res_np(q + e) - res_np(q - e)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=2e-4, rtol=1e-3)


_FULL_COST = dict(w_position=3.0, w_orientation=2.0, delta_position=0.05, delta_orientation=0.1, w_limits=50.0,
                  limit_activation=0.01, w_collision=5.0, margin=0.05, beta=0.02)


def _full_cost_reference(system, target, absolute=False):
    """The float64 reference of the fused cost with the weights of ``_FULL_COST``, as a function of q;
    ``absolute``: ``target`` (B, 2, 7) holds one world pose per arm and the pose cost sums both arms'."""

    def cost_np(x):
        r = _residual_np(system, x, target, absolute)
        c = sum(ref.pseudo_huber((r[:, k:k + 3] ** 2).sum(1), 3.0, 0.05)
                + ref.pseudo_huber((r[:, k + 3:k + 6] ** 2).sum(1), 2.0, 0.1) for k in range(0, r.shape[1], 6))
        return c + ref.limits_cost(system, x, 50.0, 0.01) + 5.0 * ref.collision_cost(system, x, 0.05, 0.02)

    return cost_np


@pytest.mark.parametrize("absolute", [False, True])
def test_cost_gradient_matches_finite_differences(system, absolute, rng):
    """Fused pose + limit + collision cost: value and gradient against the float64 reference, for a relative
    target and for one world target per arm (absolute mode: each arm's joints see their own arm's error)."""
    q = system.sample_configurations(4, seed=5)
    q[0, 0] = system.upper[0] - 1e-4  # exercise the limit penalty
    q[1] = system.sample_configurations(40, seed=9, collision_free=False)[
        np.argmin(system.min_distance(system.sample_configurations(40, seed=9, collision_free=False)))]
    target = _target_at(system, q + rng.normal(0, 0.2, q.shape), absolute)
    out = system.evaluate(q, target, params=_FULL_COST, absolute=absolute)
    cost_np = _full_cost_reference(system, target, absolute=absolute)

    np.testing.assert_allclose(out["cost"], cost_np(q), rtol=1e-4, atol=1e-4)
    assert out["terms"][1, 3] > 0  # the colliding row has a collision cost
    fd = ref.central_difference(cost_np, q, h=1e-6)
    np.testing.assert_allclose(out["grad"], fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())


@pytest.mark.parametrize("absolute", [False, True])
def test_cost_gauss_newton_factor_matches_finite_differences(system, absolute, rng):
    """``EvalBuffers(jacobian=True).jac``: the pose terms' Jacobian weighted by the square roots of their
    Gauss-Newton weights, ``sqrt(2 s) d e / dq`` for the position error and the rotation vector, with ``s`` the
    pseudo-Huber slope at ``|e|^2``; in absolute mode each joint's column holds its own arm's residual. Against
    central differences of the float64 residual."""
    import warp as wp

    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels.cost import EvalBuffers
    from warp_etaik.kernels.evaluate import launch_evaluate

    q = system.sample_configurations(5, seed=41)
    target = _target_at(system, q + rng.normal(0, 0.1, q.shape), absolute)
    chain, sph, lower, upper = system.device_tables("cpu")
    w = dict(w_position=3.0, w_orientation=2.0, delta_position=0.05, delta_orientation=0.1)
    p = make_cost_params(**w, w_collision=5.0, margin=0.05, mode=int(absolute))
    tgt = system.check_target(target, len(q), absolute=absolute)
    out = EvalBuffers(len(q), system, "cpu", True, jacobian=True)
    launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), wp.array(tgt, dtype=wp.transform), lower, upper,
                    1, True, out, cull=0.05, device="cpu")
    got = out.jac.numpy()
    assert got.shape == (len(q), 6, system.dof)

    def res_np(x):
        return _residual_np(system, x, target, absolute)

    r = res_np(q)
    fd = np.stack([(res_np(q + h) - res_np(q - h)) / 2e-6 for h in 1e-6 * np.eye(system.dof)[:, None, :]], axis=-1)
    slope = lambda u, wk, dk: wk / (2 * dk * np.sqrt(1 + u / dk**2))  # noqa: E731 - d penalty / d |e|^2
    want = np.zeros_like(got, dtype=np.float64)
    for k in range(system.dof):
        o = 6 if absolute and k >= system.reference.dof else 0  # the residual block joint k moves
        e, phi = r[:, o:o + 3], r[:, o + 3:o + 6]
        sp = slope((e**2).sum(1), w["w_position"], w["delta_position"])
        so = slope((phi**2).sum(1), w["w_orientation"], w["delta_orientation"])
        want[:, :3, k] = np.sqrt(2 * sp)[:, None] * fd[:, o:o + 3, k]
        want[:, 3:, k] = np.sqrt(2 * so)[:, None] * fd[:, o + 3:o + 6, k]
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-3 * np.abs(want).max())
    # without jacobian=True nothing is written (no rows), and the rest of the evaluation is the same
    plain = EvalBuffers(len(q), system, "cpu", True)
    launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), wp.array(tgt, dtype=wp.transform), lower, upper,
                    1, True, plain, cull=0.05, device="cpu")
    assert plain.jac.shape[0] == 0
    np.testing.assert_array_equal(plain.grad.numpy(), out.grad.numpy())


@pytest.mark.parametrize("threads", [1, 3, 32])  # 32: the split pair groups (kernels.cost.SPLIT_GROUPS_THREADS)
def test_broad_phase_and_split_pairs_match_exact_cost(system, threads):
    """Culling body pairs beyond the margin and splitting pairs over threads changes nothing below the margin."""

    import warp as wp

    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels.cost import EvalBuffers
    from warp_etaik.kernels.evaluate import launch_evaluate

    q = np.concatenate([system.sample_configurations(30, seed=21, collision_free=False),
                        system.sample_configurations(30, seed=22, clearance=0.01)])
    chain, sph, lower, upper = system.device_tables("cpu")
    p = make_cost_params(w_position=0.0, w_orientation=0.0, w_limits=0.0, w_collision=2.0, margin=0.005, beta=0.002)
    tgt = wp.array(np.tile([0, 0, 0, 0, 0, 0, 1.0], (len(q), 2, 1)).astype(np.float32), dtype=wp.transform)
    B = len(q)

    def run(cull, t):
        out = EvalBuffers(B, system, "cpu", True)
        launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), tgt, lower, upper, 1, True, out, cull=cull,
                        device="cpu", threads=t)
        return out.cost.numpy().copy(), out.grad.numpy().copy(), out.min_dist.numpy().copy()

    c0, g0, d0 = run(1.0e9, 1)
    c1, g1, d1 = run(0.005, threads)
    gs = sph.groups_split.numpy()
    assert gs[:, 3].max() <= 8 and gs[:, 3].sum() == len(sph.pairs) and len(gs) > len(sph.groups)
    ref_d = ref.pair_distances(system, q).min(axis=1)
    np.testing.assert_allclose(d0, ref_d, atol=1e-5)
    np.testing.assert_allclose(c1, c0, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g1, g0, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(g0).max()))
    close = ref_d < 0.005
    assert close.any() and (~close).any()
    np.testing.assert_allclose(d1[close], ref_d[close], atol=1e-5)  # exact below the cull distance
    assert np.all(d1[~close] >= 0.005 - 1e-6) and np.all(d1 <= ref_d + 1e-5)  # a lower bound above it


@pytest.mark.parametrize("absolute", [False, True])
def test_spread_threads_change_no_bit(system, absolute):
    """The pose/sphere kernel gives the same cost, gradient, terms and centres whether one thread walks a row's
    items (the CPU default) or each item has its own thread (the CUDA default), or any count in between."""
    import warp as wp

    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels.cost import EvalBuffers
    from warp_etaik.kernels.evaluate import launch_evaluate

    q = system.sample_configurations(12, seed=31, collision_free=False)
    tgt = system.check_target(_target_at(system, system.sample_configurations(12, seed=32), absolute), len(q),
                              absolute=absolute)
    chain, sph, lower, upper = system.device_tables("cpu")
    p = make_cost_params(w_collision=2.0, margin=0.05, beta=0.002, mode=int(absolute))
    width = max(system.dof, system.num_spheres, len(system.body_names))
    runs = []
    for spread in (1, 3, width):
        out = EvalBuffers(len(q), system, "cpu", True)
        launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), wp.array(tgt, dtype=wp.transform), lower,
                        upper, 1, True, out, cull=0.05, device="cpu", spread_threads=spread)
        runs.append([a.numpy().copy() for a in (out.cost, out.grad, out.terms, out.C, out.pos_err, out.min_dist)])
    assert np.abs(runs[0][1]).max() > 0 and runs[0][2][:, 3].max() > 0  # pose and collision gradients present
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("lanes", [1, 3, 32])  # 32: the split pair groups, as on a GPU
def test_one_block_evaluation_matches_the_four_kernels(system, lanes, monkeypatch):
    """``evaluate_block_kernel`` (FK, spread, collision and subtree stages in one launch, block barriers between
    them) against the four kernels: bit-identical with one lane a block; with real CPU blocks of several lanes
    (``wp.config.enable_cpu_blocks``: fibers that run until each barrier, so a missing barrier reads stale
    outputs) equal up to the order of the collision sums. Colliding rows beyond the limits, with and without
    gradient."""
    import warp as wp

    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels.cost import EvalBuffers
    from warp_etaik.kernels.evaluate import launch_evaluate

    if lanes > 1:
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    rng = np.random.default_rng(7)
    n = 24
    q = rng.uniform(system.lower - 0.1, system.upper + 0.1, (n, system.dof))
    tgt = wp.array(system.check_target(system.relative_pose(system.sample_configurations(n, seed=8)), n),
                   dtype=wp.transform)
    chain, sph, lower, upper = system.device_tables("cpu")
    p = make_cost_params(w_collision=5.0, margin=0.05, w_limits=2.0, limit_activation=0.1)
    for with_grad in (True, False):
        runs = []
        for block in (0, lanes):
            out = EvalBuffers(n, system, "cpu", with_grad, jacobian=True)
            out.min_dist.fill_(-7.0)  # poison what the block kernel must write itself
            out.terms.fill_(-7.0)
            launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), tgt, lower, upper, 1, with_grad, out,
                            cull=0.05, device="cpu", block_threads=block)
            runs.append([a.numpy().astype(np.float64) for a in (out.cost, out.grad, out.terms, out.pos_err,
                                                                 out.rot_err, out.min_dist, out.X, out.jac)])
        assert np.mean(runs[0][2][:, 3] > 0) > 0.5 and (np.abs(runs[0][1]).max() > 0) == with_grad
        assert (runs[0][7].shape[0] > 0) == with_grad
        for name, a, b in zip(("cost", "grad", "terms", "pos_err", "rot_err", "min_dist", "X", "jac"), *runs,
                              strict=True):
            if lanes == 1:
                np.testing.assert_array_equal(b, a, err_msg=name)
            else:
                scale = max(float(np.abs(a).max(initial=0.0)), 1.0)
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * scale, err_msg=name)


def test_one_block_evaluation_falls_back_for_large_trees(ur5_iiwa, monkeypatch, tiled_launches):
    """A body tree larger than the block kernel's shared tile takes the four kernels (same results)."""
    import warp as wp

    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels import cost_block
    from warp_etaik.kernels.cost import EvalBuffers
    from warp_etaik.kernels.evaluate import launch_evaluate

    q = ur5_iiwa.sample_configurations(6, seed=3, collision_free=False)
    tgt = wp.array(ur5_iiwa.check_target(ur5_iiwa.relative_pose(q[::-1]), 6), dtype=wp.transform)
    chain, sph, lower, upper = ur5_iiwa.device_tables("cpu")
    p = make_cost_params(w_collision=5.0, margin=0.05)
    costs = []
    for limit in (cost_block.BLOCK_MAX_BODIES, len(ur5_iiwa.body_names) - 1):
        monkeypatch.setattr(cost_block, "BLOCK_MAX_BODIES", limit)
        out = EvalBuffers(6, ur5_iiwa, "cpu", True)
        launch_evaluate(chain, sph, p, wp.array(q.astype(np.float32)), tgt, lower, upper, 1, True, out, cull=0.05,
                        device="cpu", block_threads=32)
        costs.append(out.cost.numpy().copy())
    assert tiled_launches.count(cost_block.evaluate_block_kernel) == 1
    np.testing.assert_array_equal(costs[1], costs[0])


def test_min_distance_matches_reference(system):
    q = system.sample_configurations(30, seed=11, collision_free=False)
    np.testing.assert_allclose(system.min_distance(q), ref.pair_distances(system, q).min(axis=1), atol=1e-5)


def test_relative_pose_invariant_to_common_base_motion(rng):
    base = load_system("dual_franka")
    t = pose_to_matrix([0.4, -1.0, 0.7, 0.1, 0.2, 0.3, math.sqrt(1 - 0.14)])
    moved = DualArmSystem(
        "moved",
        RobotModel.from_bundled("panda", base_pose=matrix_to_pose(t @ pose_to_matrix(base.reference.base_pose))),
        RobotModel.from_bundled("panda", base_pose=matrix_to_pose(t @ pose_to_matrix(base.tool.base_pose))),
    )
    q = rng.uniform(base.lower, base.upper, size=(10, base.dof))
    a, b = base.relative_pose(q), moved.relative_pose(q)
    assert np.abs(a[:, :3] - b[:, :3]).max() < 2e-5
    assert _quat_close(a[:, 3:], b[:, 3:], 2e-5)[0]
    assert np.abs(base.fk(q)[0][:, :3] - moved.fk(q)[0][:, :3]).max() > 0.1  # the world poses did move


def test_known_free_and_colliding_configurations(dual_franka, ur5_iiwa):
    # Dual Franka: both arms at their ready pose are far apart; leaning both forward fully makes the
    # hands meet between the bases (1.2 m apart).
    ready = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    lean = np.array([0.0, 1.6, 0.0, -0.1, 0.0, 1.6, 0.785])
    q = np.stack([np.concatenate([ready, ready]), np.concatenate([lean, lean])])
    d = dual_franka.min_distance(q)
    assert d[0] > 0.0 and d[1] < 0.0
    # UR5 + iiwa: iiwa upright and UR5 horizontal are free; UR5 shoulder pointing down into its table collides.
    free = np.zeros(ur5_iiwa.dof)
    free[7 + 1] = -1.2
    down = free.copy()
    down[7 + 1] = 1.3
    d = ur5_iiwa.min_distance(np.stack([free, down]))
    assert d[0] > 0.0 and d[1] < 0.0
    np.testing.assert_allclose(d, ref.pair_distances(ur5_iiwa, np.stack([free, down])).min(1), atol=1e-5)


def test_bad_input_errors(dual_franka, tmp_path):
    with pytest.raises(UrdfError, match="malformed XML"):
        RobotModel.from_urdf(str(_write(tmp_path / "bad.urdf", "<robot><link name='a'>")), tcp_link="a",
                             acceleration=[1])
    urdf = RobotModel.from_bundled("panda").urdf_path
    with pytest.raises(UrdfError, match="tcp_link 'nope'"):
        RobotModel.from_urdf(urdf, tcp_link="nope", acceleration=[1] * 7)
    with pytest.raises(ValueError, match=r"expected shape \(B, 14\)"):
        dual_franka.fk(np.zeros((3, 13)))
    with pytest.raises(ValueError, match="NaN"):
        dual_franka.relative_pose(np.full((1, 14), np.nan))
    with pytest.raises(ValueError, match="complex values"):
        dual_franka.fk(np.zeros((1, 14), dtype=complex))
    with pytest.raises(ValueError, match="norm"):
        dual_franka.residual(np.zeros((1, 14)), [0, 0, 0, 0, 0, 0, 2.0])
    with pytest.raises(ValueError, match="unknown system"):
        load_system("tri_franka")
    with pytest.raises(ValueError, match="acceleration limits are required"):
        RobotModel.from_urdf(urdf, tcp_link="panda_tcp")
    with pytest.raises(ValueError, match="velocity limits must have 7"):
        RobotModel.from_urdf(urdf, tcp_link="panda_tcp", velocity=[1, 2], acceleration=[1] * 7)
    with pytest.raises(UrdfError, match="unknown link"):
        _bad = "<robot name='r'><link name='a'/><joint name='j' type='fixed'><parent link='a'/>"
        RobotModel.from_urdf(str(_write(tmp_path / "j.urdf", _bad + "<child link='zz'/></joint></robot>")),
                             tcp_link="a", acceleration=[1])


def test_absurd_magnitudes_are_refused_by_name(dual_franka):
    """A target or joint value of 1e39 (beyond float32) raises ValueError naming it, with no numpy warning."""
    import warnings

    from warp_etaik import Solver

    q = np.zeros((2, dual_franka.dof))
    far = np.array([[0.3, 0, 0.5, 0, 0, 0, 1.0], [0, 1e39, 0, 0, 0, 0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"target: row 1, position y is 1e\+39, beyond 1e\+06"):
            dual_franka.check_target(far)
        pair = np.tile([0.3, 0, 0.5, 0, 0, 0, 1.0], (2, 2, 1))  # (B, (reference, tool), 7)
        pair[1, 1, 2] = 1e39
        with pytest.raises(ValueError, match="target: row 1, position z of the tool pose"):
            dual_franka.evaluate(q, pair, absolute=True)
        with pytest.raises(ValueError, match="target: row 1"):
            dual_franka.residual(q, far)
        with pytest.raises(ValueError, match=r"q: row 0, joint 'reference/panda_joint3' is -1e\+39"):
            dual_franka.fk(np.r_[0, 0, -1e39, np.zeros(11)])
        with pytest.raises(ValueError, match="target: row 1"):
            Solver(dual_franka, num_seeds=4).solve(far, q)
    ok = np.array([[1e5, 0, 0, 0, 0, 0, 1.0]])  # far, but representable: simply unreachable
    assert np.isfinite(dual_franka.residual(q[:1], ok)[0]).all()


_TWO_LINKS = """<robot name="r"><link name="l0"/><link name="l1"/>
  <joint name="j" type="revolute"><parent link="l0"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1"/>{mimic}</joint>{extra}</robot>"""


def test_malformed_robots_and_systems_are_rejected(ur5_iiwa, tmp_path):
    """Input the loaders used to accept silently (or loop on): each now raises an error that names it."""
    loose_cycle = _TWO_LINKS.format(mimic="", extra='<link name="a"/><link name="b"/>'
                                    '<joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>'
                                    '<joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint>')
    with pytest.raises(UrdfError, match=r"not connected to the root 'l0'.*\['a', 'b'\]"):
        RobotModel.from_urdf(str(_write(tmp_path / "cycle.urdf", loose_cycle)), tcp_link="l1", acceleration=[1])
    bad_mimic = _TWO_LINKS.format(mimic='<mimic joint="j" multiplier="abc"/>', extra="")
    with pytest.raises(UrdfError, match="mimic multiplier"):
        RobotModel.from_urdf(str(_write(tmp_path / "mimic.urdf", bad_mimic)), tcp_link="l1", acceleration=[1])
    lost_mimic = _TWO_LINKS.format(mimic='<mimic joint="zzz"/>', extra="")
    with pytest.raises(UrdfError, match="joint 'j' mimics 'zzz', which is not a joint"):
        RobotModel.from_urdf(str(_write(tmp_path / "lost.urdf", lost_mimic)), tcp_link="l1", acceleration=[1])
    # a mimic joint in the TCP chain would be an independent DoF whose coupling FK ignores
    chained = _TWO_LINKS.format(mimic="", extra='<link name="l2"/><joint name="j2" type="revolute"><parent link="l1"/>'
                                '<child link="l2"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/>'
                                '<mimic joint="j" multiplier="2"/></joint>')
    with pytest.raises(UrdfError, match=r"mimic joints between 'l0' and 'l2' are not supported: 'j2' \(mimics 'j'\)"):
        RobotModel.from_urdf(str(_write(tmp_path / "chain.urdf", chained)), tcp_link="l2", acceleration=[1, 1])
    assert RobotModel.from_urdf(str(tmp_path / "chain.urdf"), tcp_link="l1", acceleration=[1]).dof == 1
    # a continuous joint in the TCP chain: the solver would clamp it and the timing take the long way round
    wrist = _TWO_LINKS.format(mimic="", extra='<link name="l2"/><joint name="wrist" type="continuous">'
                              '<parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/><limit velocity="1"/>'
                              '</joint><link name="w"/><joint name="wheel" type="continuous"><parent link="l0"/>'
                              '<child link="w"/></joint>')
    with pytest.raises(UrdfError, match=r"continuous joints between 'l0' and 'l2' are not supported: 'wrist'"):
        RobotModel.from_urdf(str(_write(tmp_path / "wrist.urdf", wrist)), tcp_link="l2", acceleration=[1, 1])
    # off the chain (the wheel), continuous joints are frozen like any other
    assert RobotModel.from_urdf(str(tmp_path / "wrist.urdf"), tcp_link="l1", acceleration=[1]).dof == 1
    good = str(_write(tmp_path / "good.urdf", _TWO_LINKS.format(mimic="", extra="")))
    for spheres, match in (({"l1": [[0, 0, 0.25, np.nan]]}, "sphere 0 of link 'l1'"),
                           ({"l1": [[np.inf, 0, 0, 0.1]]}, "finite"),
                           ({"l1": [0, 0, 0, 0.1]}, r"list of \[x, y, z, r\] rows")):
        with pytest.raises(ValueError, match=match):
            RobotModel.from_urdf(good, tcp_link="l1", acceleration=[1], spheres=spheres)
    for kw, match in ((dict(spheres=[[0, 0, 0, 0.1]]), "spheres must map link names"),
                      (dict(ignore_pairs=[("l1",)]), r"ignore_pairs must be \(link, link\) pairs"),
                      (dict(acceleration="fast"), "acceleration limits must be numbers")):
        with pytest.raises(ValueError, match=match):
            RobotModel.from_urdf(good, tcp_link="l1", **{"acceleration": [1], **kw})
    with pytest.raises(TypeError, match="path of a URDF file"):
        RobotModel.from_urdf(open(good).read(), tcp_link="l1", acceleration=[1])
    # system files: a misspelt key, a negative margin, a value that is not a table
    text = open(ur5_iiwa.source).read()
    for old, new, match in (("base_xyz = [0.47", "base_xzy = [0.47", r"\[tool\]: unknown key\(s\) \['base_xzy'\]"),
                            ("collision_margin = 0.01", "collision_margin = -0.5", "collision_margin must be"),
                            ('arm = "tool"', 'arm = "tool"\nradius_typo = 1', r"attachments\[0\]: unknown key"),
                            ('xyz = [0.0, -0.5, 0.4775]', 'xyz = [0.0, -0.5, 0.4775]\ncolour = "red"',
                             r"obstacles\[0\]: unknown key"),
                            # values the loaders used to take silently: a NaN box drops out of the collision model
                            ("size = [1.28, 0.82, 0.945]", "size = [nan, 0.82, 0.945]", r"box size must be a finite"),
                            ("size = [1.28, 0.82, 0.945]", "size = [1.28, 0.82]", r"box size must be 3 finite"),
                            ("size = [0.11, 0.11, 0.17]", "size = [-0.11, 0.11, 0.17]", r"box size must be a finite"),
                            ("radius = 0.08", "radius = nan", r"sphere radius must be a finite"),
                            ("radius = 0.08", "radius = -0.08", r"sphere radius must be a finite"),
                            ('arm = "tool"', 'arms = "tool"', r"unknown key\(s\) \['arms'\]"),
                            ("home = [0.03,", "home = [9.0,", r"home is outside the joint limits at \['reference/"),
                            ("home = [0.03,", 'home = ["a",', r"home: expected a list of numbers")):
        assert old in text
        path = _write(tmp_path / "cell.toml", text.replace(old, new, 1))
        with pytest.raises(ValueError, match=match):
            load_system(str(path))
    with pytest.raises(TypeError, match="bundled system name or a .toml path"):
        load_system(None)
    with pytest.raises(ValueError, match="n must be an integer >= 0"):
        ur5_iiwa.sample_configurations(-1)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        ur5_iiwa.sample_configurations(2, seed=-1)
    with pytest.raises(TypeError, match="enable must be a sequence of names"):
        load_system("ur5_iiwa", enable="viewpoint_sphere")
    assert ur5_iiwa.sample_configurations(0).shape == (0, ur5_iiwa.dof)


def test_bundled_assets_are_consistent():
    assert set(bundled_robot_names()) == {"panda", "ur5", "iiwa14"}
    for name in bundled_robot_names():
        r = RobotModel.from_bundled(name)
        assert len(r.spheres) >= 10 and np.all(r.spheres[:, 3] > 0)
        assert r.dof == {"panda": 7, "ur5": 6, "iiwa14": 7}[name]


def test_obstacle_signed_distances():
    from warp_etaik import ObstacleBox, ObstacleCapsule, ObstacleSphere

    box = ObstacleBox(name="b", size=(2.0, 1.0, 0.5), pose=(1, 0, 0, 0, 0, 0, 1))
    np.testing.assert_allclose(box.signed_distance([[1, 0, 0], [1, 0, 1.25], [4, 0, 0], [4, 4, 0.25]]),
                               [-0.25, 1.0, 2.0, math.hypot(2.0, 3.5)])
    s = ObstacleSphere(name="s", radius=0.5)
    np.testing.assert_allclose(s.signed_distance([[0, 0, 0], [0, 2, 0]]), [-0.5, 1.5])
    c = ObstacleCapsule(name="c", radius=0.1, length=1.0)
    np.testing.assert_allclose(c.signed_distance([[0, 0, 0.9], [0.5, 0, 0.2]]), [0.3, 0.4])


def _write(path, text):
    path.write_text(text)
    return path


_BRANCHED = """<robot name="branched">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="side"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.25"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="jt" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0 0 0.1"/></joint>
  <joint name="js" type="revolute"><parent link="l1"/><child link="side"/><origin xyz="0.15 0 0.1"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
</robot>"""


def test_cost_gradient_on_a_branched_tree(tmp_path):
    """A body whose parent is not the body before it (l1 -> side next to l1 -> l2 -> l3 -> tip): the
    subtree sums of the collision gradient and FK must follow the real parents. Against the float64
    reference and central differences, with both arms' spheres touching each other."""
    urdf = str(_write(tmp_path / "branched.urdf", _BRANCHED))
    spheres = {name: [[0.0, 0.0, 0.0, 0.08]] for name in ("l1", "l2", "l3", "side", "tip")}
    kw = dict(tcp_link="tip", acceleration=[5.0] * 3, spheres=spheres,  # js is off the chain
              ignore_pairs=[("l3", "tip")])
    a = RobotModel.from_urdf(urdf, base_pose=[0, 0, 0, 0, 0, 0, 1], **kw)
    b = RobotModel.from_urdf(urdf, base_pose=[0.35, 0, 0, 0, 0, 0, 1], **kw)
    system = DualArmSystem("branched_pair", a, b)
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.2, 1.2, size=(64, system.dof))
    q = q[np.argsort(ref.collision_cost(system, q, 0.05, 0.02))[-4:]]  # the most colliding rows
    assert np.all(ref.collision_cost(system, q, 0.05, 0.02) > 0)
    target = matrix_to_pose(ref.relative_transform(system, q + rng.normal(0, 0.2, q.shape)))
    p = dict(w_position=0.0, w_orientation=0.0, w_limits=0.0, w_collision=5.0, margin=0.05, beta=0.02)
    out = system.evaluate(q, target, params=p)

    def cost_np(x):
        return 5.0 * ref.collision_cost(system, x, 0.05, 0.02)

    np.testing.assert_allclose(out["cost"], cost_np(q), rtol=1e-4, atol=1e-5)
    fd = ref.central_difference(cost_np, q, h=1e-6)
    assert np.abs(fd).max() > 0.1
    np.testing.assert_allclose(out["grad"], fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())


_PRISMATIC = """<robot name="slider">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="jp" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0.05 0 0.2" rpy="0.3 0 0"/>
    <axis xyz="0.6 0 0.8"/><limit lower="-0.2" upper="0.3" velocity="0.5" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.15"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="jt" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0 0 0.1"/></joint>
</robot>"""


def test_prismatic_joint_and_round_obstacles(tmp_path, rng):
    """An actuated prismatic joint on a tilted axis, and world spheres and capsules: FK of every body against
    ``newton.eval_fk``, and the value and gradient of the full cost (pose, limits, self and world collisions)
    against the float64 reference (the obstacles' numpy signed distances) and central differences."""
    from warp_etaik._src.model.obstacles import ObstacleCapsule, ObstacleSphere

    urdf = str(_write(tmp_path / "slider.urdf", _PRISMATIC))
    spheres = {name: [[0.0, 0.0, 0.0, 0.07]] for name in ("l1", "l2", "l3", "tip")}
    kw = dict(tcp_link="tip", acceleration=[5.0, 2.0, 5.0], spheres=spheres, ignore_pairs=[("l3", "tip")])
    a = RobotModel.from_urdf(urdf, base_pose=[0, 0, 0, 0, 0, math.sin(0.2), math.cos(0.2)], **kw)
    b = RobotModel.from_urdf(urdf, base_pose=[0.4, 0, 0, 0, 0, 1, 0], **kw)
    assert a.dof == 3 and a.body_type[a.body_index("l2")] == 2  # the slider is an actuated prismatic joint
    obstacles = [ObstacleSphere(name="ball", pose=(0.2, 0.15, 0.35, 0, 0, 0, 1), radius=0.08),
                 ObstacleCapsule(name="bar", pose=(0.2, -0.1, 0.3, math.sin(0.6), 0, 0, math.cos(0.6)), radius=0.04,
                                 length=0.3)]
    system = DualArmSystem("slider_pair", a, b, obstacles=obstacles)
    _assert_fk_matches_newton(system, rng.uniform(a.lower, a.upper, size=(6, a.dof)))
    qa = rng.uniform(a.lower, a.upper, size=(6, a.dof))
    np.testing.assert_allclose(a.tcp_transform(qa), a.body_transforms(qa)[:, a.tcp_body], atol=1e-13)

    q = rng.uniform(system.lower, system.upper, size=(200, system.dof))
    world = ref.pair_distances(system, q)[:, len(system._pairs):]
    near = lambda kind: world[:, [k for k, (_, o) in enumerate(system._world_pairs) if o == kind]].min(1)  # noqa: E731
    rows = [np.argmin(near(0)), np.argmin(near(1)), *np.argsort(ref.collision_cost(system, q, 0.05, 0.02))[-2:]]
    q = q[rows]
    assert near(0)[rows[0]] < 0.05 and near(1)[rows[1]] < 0.05  # each obstacle is within the margin of a sphere
    q[2, 1] = system.upper[1] - 1e-3  # the slider near its limit
    target = matrix_to_pose(ref.relative_transform(system, q + rng.normal(0, 0.2, q.shape)))
    out = system.evaluate(q, target, params=_FULL_COST)
    cost_np = _full_cost_reference(system, target)
    np.testing.assert_allclose(out["cost"], cost_np(q), rtol=1e-4, atol=1e-4)
    fd = ref.central_difference(cost_np, q, h=1e-6)
    np.testing.assert_allclose(out["grad"], fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())
    # the world terms alone, so the larger pose gradient cannot hide them
    p = dict(w_position=0.0, w_orientation=0.0, w_limits=0.0, w_collision=5.0, margin=0.05, beta=0.02)
    only = system.evaluate(q[:2], target[:2], params=p)
    fd = ref.central_difference(lambda x: 5.0 * ref.collision_cost(system, x, 0.05, 0.02), q[:2], h=1e-6)
    assert np.abs(fd).max() > 0.1
    np.testing.assert_allclose(only["grad"], fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())


def _long_chain_urdf(links: int) -> str:
    """A chain of ``links`` short revolute links (axes z, y, x in turn) ending in a fixed tip."""
    names = ["base"] + [f"l{i}" for i in range(links)] + ["tip"]
    out = ['<robot name="long">'] + [f'  <link name="{n}"/>' for n in names]
    for i in range(links):
        axis = ("0 0 1", "0 1 0", "1 0 0")[i % 3]
        out.append(f'  <joint name="j{i}" type="revolute"><parent link="{names[i]}"/><child link="{names[i + 1]}"/>'
                   f'<origin xyz="0 0 0.06"/><axis xyz="{axis}"/>'
                   f'<limit lower="-2" upper="2" velocity="2" effort="1"/></joint>')
    out.append(f'  <joint name="jt" type="fixed"><parent link="{names[links]}"/><child link="tip"/>'
               f'<origin xyz="0 0 0.05"/></joint>')
    return "\n".join(out + ["</robot>"])


def test_cost_gradient_with_long_arms(tmp_path):
    """Arms of 21 bodies and 18 joints each (36 DoF, past the 16-lane register rows): FK of every body, and
    the value and gradient of the full cost against the float64 reference and central differences, with rows
    colliding and past their limits."""
    n = 18
    urdf = str(_write(tmp_path / "long.urdf", _long_chain_urdf(n)))
    spheres = {f"l{i}": [[0.0, 0.0, 0.03, 0.035]] for i in range(2, n, 2)}
    kw = dict(tcp_link="tip", acceleration=[5.0] * n, spheres=spheres)
    a = RobotModel.from_urdf(urdf, base_pose=[0, 0, 0, 0, 0, 0, 1], **kw)
    b = RobotModel.from_urdf(urdf, base_pose=[0.3, 0, 0, 0, 0, 0, 1], **kw)
    system = DualArmSystem("long_pair", a, b)
    assert len(a.body_names) == 21 and system.dof == 36  # base, 18 links, the tip and the TCP
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.5, 1.5, size=(64, system.dof))
    q = q[np.argsort(ref.collision_cost(system, q, 0.05, 0.02))[-4:]]  # the most colliding rows
    assert np.all(ref.collision_cost(system, q, 0.05, 0.02) > 0)
    q[0, 3] = system.upper[3] - 1e-4
    q[1, n + 17] = system.lower[n + 17] + 1e-4  # the tool arm's last joint
    np.testing.assert_allclose(pose_to_matrix(system.link_poses(q)), ref.body_transforms(system, q), atol=2e-5)
    target = matrix_to_pose(ref.relative_transform(system, q + rng.normal(0, 0.2, q.shape)))
    out = system.evaluate(q, target, params=_FULL_COST)
    cost_np = _full_cost_reference(system, target)

    np.testing.assert_allclose(out["cost"], cost_np(q), rtol=1e-4, atol=1e-4)
    assert np.all(out["terms"][:2, 2] > 0)  # both limit rows are penalised
    fd = ref.central_difference(cost_np, q, h=1e-6)
    np.testing.assert_allclose(out["grad"], fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())


def test_rotation_helpers_match_scipy(rng):
    """The host rotation helpers (also the tests' reference residual) against scipy: quaternion order
    [qx, qy, qz, qw], the matrix, and the rotation vector, near the identity and near pi included."""
    from scipy.spatial.transform import Rotation

    from warp_etaik._src.model.transforms import matrix_to_quat, rotation_log

    axes = rng.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 58), [0.0, 1e-9, 1e-4, np.pi - 1e-4, np.pi - 1e-7, np.pi]])
    rot = Rotation.from_rotvec(axes * angles[:, None])
    R = rot.as_matrix()
    np.testing.assert_allclose(quat_to_matrix(rot.as_quat()), R, atol=1e-12)
    q = matrix_to_quat(R)
    q_ref = rot.as_quat() * np.where(rot.as_quat()[:, 3:] < 0, -1.0, 1.0)  # qw >= 0, as documented
    np.testing.assert_allclose(np.abs(q[:, 3]), np.abs(q_ref[:, 3]), atol=1e-9)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-9)
    phi = rotation_log(R)
    assert np.all(np.linalg.norm(phi, axis=1) <= np.pi + 1e-12)
    np.testing.assert_allclose(Rotation.from_rotvec(phi).as_matrix(), R, atol=1e-7)
    away = angles < np.pi - 1e-3  # at pi the sign of the axis is free
    np.testing.assert_allclose(phi[away], Rotation.from_matrix(R[away]).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(phi, axis=1), angles, atol=1e-6)
    from warp_etaik._src.model.transforms import rotation_angle

    np.testing.assert_allclose(rotation_angle(R), angles, rtol=1e-12, atol=1e-15)  # what success is certified on
