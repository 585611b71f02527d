"""Independent baselines: Newton's ``newton.ik`` (Levenberg-Marquardt) on the same relative-pose problem.

``newton.ik`` solves world-frame link targets; a dual-arm relative target needs a custom
objective. :class:`IKObjectiveRelativePose` is that objective: the residual
``[p_rel - p_target, log(q_target^-1 q_rel)]`` of the tool TCP in the reference TCP frame,
with its exact analytic Jacobian built from Newton's motion-subspace columns. The
model is the system rebuilt in Newton (:func:`warp_etaik.sim.build_newton_model`).
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from ..kernels.pose import pose_error, right_jacobian_inv

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = ["IKObjectiveRelativePose", "NewtonRelativeIK"]


@wp.func
def _tcp_poses(body_q: wp.array2d(dtype=wp.transform), row: int, ref_body: int, ref_offset: wp.transform,
               tool_body: int, tool_offset: wp.transform):
    """World poses of the reference and the tool TCP of one row."""
    return body_q[row, ref_body] * ref_offset, body_q[row, tool_body] * tool_offset


@wp.kernel
def _rel_residual_kernel(
    body_q: wp.array2d(dtype=wp.transform),  # (n_batch, bodies)
    target: wp.array(dtype=wp.transform),  # (P,)
    ref_body: int,
    ref_offset: wp.transform,
    tool_body: int,
    tool_offset: wp.transform,
    start_idx: int,
    weight: float,
    problem_idx: wp.array(dtype=wp.int32),  # (n_batch,)
    # outputs
    residuals: wp.array2d(dtype=wp.float32),  # (n_batch, n_residuals)
    phi_out: wp.array(dtype=wp.vec3),  # (n_batch,) rotation error, reused by the Jacobian
):
    row = wp.tid()
    x_ref, x_tool = _tcp_poses(body_q, row, ref_body, ref_offset, tool_body, tool_offset)
    e, phi = pose_error(wp.transform_inverse(x_ref) * x_tool, target[problem_idx[row]])
    phi_out[row] = phi
    for k in range(3):
        residuals[row, start_idx + k] = weight * e[k]
        residuals[row, start_idx + 3 + k] = weight * phi[k]


@wp.kernel
def _rel_jacobian_kernel(
    body_q: wp.array2d(dtype=wp.transform),  # (n_batch, bodies)
    joint_S_s: wp.array2d(dtype=wp.spatial_vector),  # (n_batch, n_dofs): (v at world origin, omega)
    arm_of_dof: wp.array(dtype=wp.int32),  # (n_dofs,) 0: neither, 1: reference, 2: tool
    phi: wp.array(dtype=wp.vec3),  # (n_batch,)
    ref_body: int,
    ref_offset: wp.transform,
    tool_body: int,
    tool_offset: wp.transform,
    start_idx: int,
    weight: float,
    # outputs
    jacobian: wp.array3d(dtype=wp.float32),  # (n_batch, n_residuals, n_dofs)
):
    row, d = wp.tid()
    arm = arm_of_dof[d]
    if arm == 0:
        return
    sign = 1.0
    if arm == 1:
        sign = -1.0
    x_ref, x_tool = _tcp_poses(body_q, row, ref_body, ref_offset, tool_body, tool_offset)
    s = joint_S_s[row, d]
    v0 = wp.vec3(s[0], s[1], s[2])
    w = wp.vec3(s[3], s[4], s[5])
    v_tool = v0 + wp.cross(w, wp.transform_get_translation(x_tool))
    dp = sign * wp.quat_rotate_inv(wp.transform_get_rotation(x_ref), v_tool)
    dphi = right_jacobian_inv(phi[row]) * (sign * wp.quat_rotate_inv(wp.transform_get_rotation(x_tool), w))
    for k in range(3):
        jacobian[row, start_idx + k, d] = weight * dp[k]
        jacobian[row, start_idx + 3 + k, d] = weight * dphi[k]


def _import_ik():
    from newton.ik import IKObjective

    return IKObjective


class IKObjectiveRelativePose(_import_ik()):
    """Relative pose of the tool TCP in the reference TCP frame, as a ``newton.ik`` objective.

    Args:
        ref_body, tool_body: Newton body indices of the two TCP links.
        ref_offset, tool_offset: (7,) TCP poses in those bodies' frames.
        targets: Warp array of (P,) target relative poses (``wp.transform``).
        arm_of_dof: (n_dofs,) int array: 1 for reference-arm dofs, 2 for tool-arm dofs, 0 otherwise.
        weight: Residual weight.
    """

    def __init__(self, ref_body, ref_offset, tool_body, tool_offset, targets, arm_of_dof, weight: float = 1.0):
        super().__init__()
        self.ref_body, self.tool_body = int(ref_body), int(tool_body)
        self.ref_offset = wp.transform(*np.asarray(ref_offset, dtype=np.float32))
        self.tool_offset = wp.transform(*np.asarray(tool_offset, dtype=np.float32))
        self.targets = targets
        self.arm_of_dof_np = np.asarray(arm_of_dof, dtype=np.int32)
        self.weight = float(weight)
        self.phi = None

    def residual_dim(self) -> int:
        return 6

    def supports_analytic(self) -> bool:
        return True

    def init_buffers(self, model, jacobian_mode) -> None:
        self._require_batch_layout()
        self.phi = wp.zeros(self.n_batch, dtype=wp.vec3, device=self.device)
        self.arm_of_dof = wp.array(self.arm_of_dof_np, dtype=wp.int32, device=self.device)

    def compute_residuals(self, body_q, joint_q, model, residuals, start_idx, problem_idx) -> None:
        if self.phi is None or self.phi.shape[0] != body_q.shape[0]:
            self.phi = wp.zeros(body_q.shape[0], dtype=wp.vec3, device=self.device)
        wp.launch(_rel_residual_kernel, dim=body_q.shape[0],
                  inputs=[body_q, self.targets, self.ref_body, self.ref_offset, self.tool_body, self.tool_offset,
                          start_idx, self.weight, problem_idx], outputs=[residuals, self.phi], device=self.device)

    def compute_jacobian_analytic(self, body_q, joint_q, model, jacobian, joint_S_s, start_idx) -> None:
        wp.launch(_rel_jacobian_kernel, dim=(body_q.shape[0], model.joint_dof_count),
                  inputs=[body_q, joint_S_s, self.arm_of_dof, self.phi, self.ref_body, self.ref_offset,
                          self.tool_body, self.tool_offset, start_idx, self.weight],
                  outputs=[jacobian], device=self.device)

    def compute_jacobian_autodiff(self, tape, model, jacobian, start_idx, dq_dof) -> None:
        raise NotImplementedError("IKObjectiveRelativePose provides an analytic Jacobian only")


class NewtonRelativeIK:
    """Newton's LM IK on the dual-arm relative-pose problem (no time term, no collision cost).

    Args:
        system: The dual-arm system.
        num_seeds: Seeds per problem (Newton's Roberts low-discrepancy sampler; 1 = the start).
        iterations: LM iterations.
        problems: Problems per solve call (Newton preallocates for a fixed count).
        device: Warp device.
        joint_limit_weight: Weight of Newton's joint-limit objective.
    """

    def __init__(self, system, *, num_seeds: int = 1, iterations: int = 16, problems: int = 1, device=None,
                 joint_limit_weight: float = 10.0):
        import newton.ik as ik

        from ..sim import build_newton_model

        self.system, self.device = system, wp.get_device(device)
        self.num_seeds, self.iterations, self.problems = int(num_seeds), int(iterations), int(problems)
        scene = build_newton_model(system, device=self.device, gravity=False)
        self.scene, model = scene, scene.model
        labels = list(scene.body_labels)
        ref_body = labels.index(f"reference/{system.reference.tcp_link}")
        tool_body = labels.index(f"tool/{system.tool.tcp_link}")
        arm = np.zeros(model.joint_dof_count, dtype=np.int32)
        na = system.reference.dof
        arm[np.asarray(scene.dof_index)[:na]] = 1
        arm[np.asarray(scene.dof_index)[na:]] = 2
        self.targets = wp.zeros(self.problems, dtype=wp.transform, device=self.device)
        rel = IKObjectiveRelativePose(ref_body, system.reference.tcp_offset, tool_body, system.tool.tcp_offset,
                                      self.targets, arm)
        lim = ik.IKObjectiveJointLimit(model.joint_limit_lower, model.joint_limit_upper, weight=joint_limit_weight)
        sampler = ik.IKSampler.NONE if self.num_seeds == 1 else ik.IKSampler.ROBERTS
        self.solver = ik.IKSolver(model, self.problems, [rel, lim], optimizer=ik.IKOptimizer.LM,
                                  jacobian_mode=ik.IKJacobianType.ANALYTIC, sampler=sampler, n_seeds=self.num_seeds)
        self.q_in = wp.zeros((self.problems, model.joint_coord_count), dtype=wp.float32, device=self.device)
        self.q_out = wp.zeros_like(self.q_in)

    def _to_newton(self, q: np.ndarray) -> np.ndarray:
        full = np.tile(np.asarray(self.scene.q_hold, dtype=np.float32), (len(q), 1))
        full[:, np.asarray(self.scene.coord_index)] = q
        return full

    def solve(self, target, q_start) -> dict:
        """(P, 7) relative targets, (P, dof) starts -> dict(q, position_error, rotation_error, compute_time)."""
        sysm = self.system
        tgt = sysm.check_target(target, None)[:, 0]
        qs = sysm.check_q(q_start, name="q_start")
        if len(qs) != self.problems or len(tgt) != self.problems:
            raise ValueError(f"NewtonRelativeIK was built for {self.problems} problems, got {len(qs)}")
        self.targets.assign(tgt)
        self.q_in.assign(self._to_newton(qs))
        t0 = time.perf_counter()
        self.solver.step(self.q_in, self.q_out, iterations=self.iterations)
        wp.synchronize_device(self.device)
        dt = time.perf_counter() - t0
        q = self.q_out.numpy()[:, np.asarray(self.scene.coord_index)].astype(np.float64)
        return dict(q=q, compute_time=dt, **pose_errors(sysm, q, tgt))

    def step_only(self) -> None:
        """One solve on the already-uploaded inputs (for timing)."""
        self.solver.step(self.q_in, self.q_out, iterations=self.iterations)


def pose_errors(system, q, target) -> dict:
    """Position [m] and rotation [rad] error of the relative pose of ``q`` against ``target`` (P, 7)."""
    from ..utils import pose_to_matrix, rotation_log

    rel = pose_to_matrix(system.relative_pose(q))
    t = pose_to_matrix(np.asarray(target, dtype=np.float64))
    pe = np.linalg.norm(rel[:, :3, 3] - t[:, :3, 3], axis=1)
    re = np.linalg.norm(rotation_log(np.swapaxes(t[:, :3, :3], 1, 2) @ rel[:, :3, :3]), axis=1)
    return dict(position_error=pe, rotation_error=re)
