"""Newton validation of timed joint trajectories: PD tracking, contacts, recordings.

A :class:`~warp_etaik.DualArmSystem` is rebuilt as a Newton model (both arms
from their URDF collision geometry, fixed bases, world obstacles as static shapes,
attachments as shapes on their links). :func:`simulate` drives the joints along a
timed trajectory with joint PD drives plus gravity compensation (optionally the full
computed-torque feed-forward; Featherstone, gravity on), then checks the *executed*
motion: joint tracking error, relative TCP pose, Newton's collision pipeline and, as a
cross-check, the library's own sphere model. :func:`warp_etaik.sim.write_recording` writes what
happened as a self-contained HTML player, a time-sampled USD stage and a replayable recording (through
Newton's ``ViewerUSD`` and ``ViewerFile``) or a GLB snapshot. See ``docs/simulation.md``.

Body mapping: URDFs are imported with ``collapse_fixed_joints=False``, so every URDF
link is exactly one Newton body and joints and bodies are found by name. Collapsing
would fold fixed children (flange, hand, TCP link) into their parents, so links that
attachments name would no longer exist; the price is a few massless zero-DoF bodies,
which Featherstone handles without cost to accuracy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from .scene import (
    DEFAULT_ARMATURE,
    DEFAULT_GAP,
    DEFAULT_KD,
    DEFAULT_KE,
    NewtonScene,
    SceneShape,
    build_newton_model,
    set_gains,
)

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = [
    "SimulationResult",
    "CollisionEvent",
    "contact_distances",
    "simulate",
    "DEFAULT_DT",
    "DEFAULT_TOLERANCE",
]

DEFAULT_DT = 1e-3  # control period [s]
DEFAULT_TOLERANCE = 1e-3  # penetration deeper than this is a collision [m]


@dataclass(frozen=True)
class CollisionEvent:
    """A body pair that came closer than ``-tolerance`` (penetrated).

    Attributes:
        body_a, body_b: Body labels (``"reference/<link>"``, ``"world/<obstacle>"``), sorted.
        first_time: First sample time with penetration [s].
        min_distance: Deepest signed distance seen [m] (negative).
        time_of_min: Sample time of the deepest penetration [s].
    """

    body_a: str
    body_b: str
    first_time: float
    min_distance: float
    time_of_min: float


@dataclass(eq=False)
class SimulationResult:
    """What the simulated robots did.

    Attributes:
        t: (N,) trajectory sample times [s].
        q: (N, dof) executed joints at the sample times [rad].
        qd: (N, dof) executed joint velocities [rad/s].
        q_target: (N, dof) commanded joints (the trajectory) [rad].
        tracking_error: (N,) max abs joint error per sample [rad].
        max_tracking_error: Largest entry of ``tracking_error`` [rad].
        relative_pose: (N, 7) executed tool TCP in the reference TCP frame (library FK).
        min_distance_newton: (N,) smallest signed distance between non-inherent body
            pairs from Newton's collision pipeline [m]; ``inf`` where no pair is closer
            than the detection gap, NaN at samples skipped by ``contact_stride``;
            ``None`` when contacts were not checked.
        closest_pair: (N, 2) Newton body indices of that pair (-1: world), -2 where none.
        closest_shapes: (N, 2) Newton shape indices of that pair (``SceneShape.index``), -1 where none.
        min_distance_spheres: (N,) the library's sphere-model clearance [m].
        collided: Penetration deeper than ``tolerance`` anywhere (Newton when contacts
            were checked, else the sphere model).
        first_collision_time: Time of the first such sample [s], or ``None``.
        collisions: One :class:`CollisionEvent` per penetrating body pair.
        record_t: (N_rec,) times of the recorded frames [s].
        body_poses: (N_rec, body_count, 7) Newton body poses at ``record_t``.
        body_labels: (body_count,) labels of the Newton bodies.
        shapes: The scene's collision shapes (for :func:`warp_etaik.sim.write_recording`).
        tolerance: Penetration tolerance used [m].
        stats: Simulation settings and timings (``steps``, ``wall_time_s``,
            ``steps_per_second``, ``dt``, ``substeps``, ``ke``, ``kd``...).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_target: np.ndarray
    tracking_error: np.ndarray
    max_tracking_error: float
    relative_pose: np.ndarray
    min_distance_newton: np.ndarray | None
    closest_pair: np.ndarray | None
    closest_shapes: np.ndarray | None
    min_distance_spheres: np.ndarray
    collided: bool
    first_collision_time: float | None
    collisions: list[CollisionEvent]
    record_t: np.ndarray
    body_poses: np.ndarray
    body_labels: list[str]
    shapes: list[SceneShape]
    tolerance: float
    stats: dict

    def summary(self) -> str:
        """One line: duration, tracking error, clearance, collision."""
        d = self.min_distance_newton
        dn = "n/a" if d is None else f"{np.nanmin(d):.4f} m"
        hit = f"COLLISION at t={self.first_collision_time:.3f} s" if self.collided else "no collision"
        return (f"{self.t[-1] - self.t[0]:.3f} s, max tracking error {self.max_tracking_error:.4f} rad, "
                f"min distance newton {dn} / spheres {np.min(self.min_distance_spheres):.4f} m, {hit}")


# ---------------------------------------------------------------------- trajectory handling
def _trajectory_arrays(system, trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated ``t (N,)``, ``q (N, dof)``, ``qd (N, dof)`` float64 (qd by finite differences if absent)."""
    t = np.asarray(getattr(trajectory, "t", None), dtype=np.float64).reshape(-1)
    q = np.asarray(getattr(trajectory, "q", None), dtype=np.float64)
    if t.size == 0 or q.ndim != 2 or q.shape != (t.size, system.dof):
        raise ValueError(f"trajectory: need t (N,) and q (N, {system.dof}); got t {t.shape}, q {q.shape}")
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)) or not np.all(np.isfinite(q)):
        raise ValueError("trajectory: t must be finite and strictly increasing and q finite")
    qd = getattr(trajectory, "qd", None)
    if qd is None:
        qd = np.gradient(q, t, axis=0) if t.size > 1 else np.zeros_like(q)
    qd = np.asarray(qd, dtype=np.float64)
    if qd.shape != q.shape or not np.all(np.isfinite(qd)):
        raise ValueError(f"trajectory: qd must be finite with shape {q.shape}, got {qd.shape}")
    return t, q, qd


def _hermite(t: np.ndarray, q: np.ndarray, qd: np.ndarray, tq: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cubic Hermite interpolation of (q, qd) samples at times ``tq`` (clamped to the ends): position,
    velocity and acceleration."""
    if t.size == 1:
        return np.repeat(q, tq.size, axis=0), np.zeros((tq.size, q.shape[1])), np.zeros((tq.size, q.shape[1]))
    tq = np.clip(tq, t[0], t[-1])
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = ((tq - t[i])[:, None]) / h
    p0, p1, m0, m1 = q[i], q[i + 1], qd[i] * h, qd[i + 1] * h
    s2, s3 = s * s, s * s * s
    pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
    vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / h
    acc = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (6 - 12 * s) * p1 + (6 * s - 2) * m1) / (h * h)
    return pos, vel, acc


def _interp_rows(tx: np.ndarray, x: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of ``x`` (at times ``tx``) at times ``tq``."""
    if tx.size == 1:
        return np.repeat(x, tq.size, axis=0)
    i = np.clip(np.searchsorted(tx, tq, side="right") - 1, 0, tx.size - 2)
    w = np.clip((tq - tx[i]) / (tx[i + 1] - tx[i]), 0.0, 1.0)[:, None]
    return (1 - w) * x[i] + w * x[i + 1]


# ---------------------------------------------------------------------- simulation
def simulate(system, trajectory, *, device="cpu", dt: float = DEFAULT_DT, substeps: int = 1, ke=DEFAULT_KE,
             kd=DEFAULT_KD, armature=DEFAULT_ARMATURE, gravity_compensation: bool = True,
             inertial_feedforward: bool = False, check_contacts: bool = True, contact_stride: int = 1,
             gap: float = DEFAULT_GAP,
             tolerance: float = DEFAULT_TOLERANCE, record_every: float = 1.0 / 30.0,
             scene: NewtonScene | None = None) -> SimulationResult:
    """Track a timed joint trajectory in Newton and check the executed motion.

    The joints start at ``q[0]`` with velocity ``qd[0]``. Every control period ``dt``
    the PD targets (position and velocity, a cubic Hermite interpolation of the
    samples, held over the period, taken at its middle) and the gravity compensation
    torque ``g(q)`` are updated; Featherstone then takes ``substeps`` steps of
    ``dt / substeps``. Contacts do not push the arms (no contact forces): the check is
    kinematic on the executed motion. After the run, at every trajectory sample time
    the executed joints are interpolated from the per-step history and evaluated: the
    tracking error, the relative TCP pose and sphere clearance (library FK and sphere
    model) and Newton's collision pipeline distances.

    Args:
        system: A :class:`~warp_etaik.DualArmSystem`.
        trajectory: Object with ``t (N,)`` [s], ``q (N, dof)`` [rad] and ``qd (N, dof)``
            [rad/s] (``qd`` optional: finite differences); e.g. a
            :class:`~warp_etaik.time.TimedTrajectory`.
        device: Warp device.
        dt: Control period [s] (targets and gravity compensation updated).
        substeps: Physics steps per control period.
        ke: PD stiffness, scalar or (dof,) [N m/rad].
        kd: PD damping, scalar or (dof,) [N m s/rad].
        armature: Joint armature, scalar or (dof,) [kg m^2].
        gravity_compensation: Add ``g(q)`` (Newton inverse dynamics) as feed-forward torque.
        inertial_feedforward: Also add ``M(q) qdd_ref + C(q, qd) qd`` (computed torque: Newton inverse
            dynamics at the executed state, ``qdd_ref`` the acceleration of the interpolated targets).
            It removes most of the lag of PD with gravity compensation alone (docs/simulation.md).
        check_contacts: Run Newton's collision pipeline at the sample times.
        contact_stride: Check every ``contact_stride``-th sample (and the last one);
            unchecked samples get NaN in ``min_distance_newton``. Mesh-heavy URDFs cost
            tens of ms per check on CPU, primitives about one.
        gap: Contact detection gap [m] (used when ``scene`` is built here).
        tolerance: Penetration depth below which a contact is a collision [m].
        record_every: Period of the recorded frames [s].
        scene: A prebuilt :class:`NewtonScene` (gains and armature are overwritten).

    Returns:
        The :class:`SimulationResult`.

    Raises:
        ValueError: malformed trajectory or parameters.
    """
    t, q_ref, qd_ref = _trajectory_arrays(system, trajectory)
    if not dt > 0 or int(substeps) < 1 or int(contact_stride) < 1 or not record_every > 0 or not tolerance >= 0:
        raise ValueError("simulate: need dt > 0, substeps >= 1, contact_stride >= 1, record_every > 0 and "
                         "tolerance >= 0")
    if scene is None:
        scene = build_newton_model(system, device=device, ke=ke, kd=kd, armature=armature, gap=gap)
    else:
        set_gains(scene, ke=ke, kd=kd, armature=armature)
    hist = _run_pd(scene, t, q_ref, qd_ref, float(dt), int(substeps), gravity_compensation,
                   inertial=bool(inertial_feedforward))
    stats = hist[3]
    stats.update(dt=float(dt), substeps=int(substeps), ke=np.asarray(ke).tolist(), kd=np.asarray(kd).tolist(),
                 armature=np.asarray(armature).tolist(), gravity_compensation=bool(gravity_compensation),
                 inertial_feedforward=bool(inertial_feedforward), gap=scene.gap, filtered_pairs=scene.filtered_pairs,
                 solver="SolverFeatherstone")
    return _evaluate(system, scene, t, q_ref, hist, device=device, check_contacts=check_contacts,
                     contact_stride=int(contact_stride), tolerance=float(tolerance), record_every=float(record_every))


def _evaluate(system, scene: NewtonScene, t, q_ref, hist, *, device, check_contacts: bool, contact_stride: int,
              tolerance: float, record_every: float) -> SimulationResult:
    """Executed joints at the sample times -> tracking, clearance, contacts and recorded frames."""
    hist_t, hist_q, hist_qd, stats = hist
    q_full = _interp_rows(hist_t, hist_q, t)
    q_exec = q_full[:, scene.coord_index]
    track = np.max(np.abs(q_exec - q_ref), axis=1)
    d_sph = system.min_distance(q_exec, device=device)
    tic = time.perf_counter()
    contacts = _newton_distances(scene, q_full, t, tolerance, contact_stride) if check_contacts else None
    stats["contact_time_s"] = time.perf_counter() - tic
    record_t = np.clip(np.arange(t[0], t[-1] + 0.5 * record_every, record_every), t[0], t[-1])
    d_new, pair, events, shapes = contacts if contacts is not None else (None, None, [], None)
    hit = (d_new if d_new is not None else d_sph) < -tolerance
    return SimulationResult(
        t=t, q=q_exec, qd=_interp_rows(hist_t, hist_qd, t)[:, scene.dof_index], q_target=q_ref,
        tracking_error=track, max_tracking_error=float(track.max()),
        relative_pose=system.relative_pose(q_exec, device=device), min_distance_newton=d_new, closest_pair=pair,
        closest_shapes=shapes, min_distance_spheres=d_sph, collided=bool(hit.any()),
        first_collision_time=float(t[np.argmax(hit)]) if hit.any() else None, collisions=events,
        record_t=record_t, body_poses=_body_poses(scene, _interp_rows(hist_t, hist_q, record_t)),
        body_labels=list(scene.body_labels), shapes=list(scene.shapes), tolerance=tolerance, stats=stats)


def _targets(scene: NewtonScene, t, q_ref, qd_ref, dt: float, n_ctrl: int) -> tuple[np.ndarray, ...]:
    """(n_ctrl, coords) position, (n_ctrl, dofs) velocity and (n_ctrl, dofs) acceleration targets, frozen
    joints held."""
    tc = t[0] + (np.arange(n_ctrl) + 0.5) * dt
    pos, vel, acc = _hermite(t, q_ref, qd_ref, tc)
    if tc.size and tc[-1] > t[-1]:  # past the end: hold the final sample
        pos[tc > t[-1]], vel[tc > t[-1]], acc[tc > t[-1]] = q_ref[-1], 0.0, 0.0
    tq = np.tile(scene.q_hold, (n_ctrl, 1))
    tqd = np.zeros((n_ctrl, scene.model.joint_dof_count))
    tqdd = np.zeros_like(tqd)
    tq[:, scene.coord_index] = pos
    tqd[:, scene.dof_index] = vel
    tqdd[:, scene.dof_index] = acc
    return tq.astype(np.float32), tqd.astype(np.float32), tqdd.astype(np.float32)


@wp.kernel
def _load_targets(period: wp.array[wp.int32], tq: wp.array2d[wp.float32], tqd: wp.array2d[wp.float32],
                  tqdd: wp.array2d[wp.float32], out_q: wp.array[wp.float32], out_qd: wp.array[wp.float32],
                  out_qdd: wp.array[wp.float32]):
    i = wp.tid()
    j = period[0]
    if i < out_q.shape[0]:
        out_q[i] = tq[j, i]
    if i < out_qd.shape[0]:
        out_qd[i] = tqd[j, i]
        out_qdd[i] = tqdd[j, i]


@wp.kernel
def _record(period: wp.array[wp.int32], substeps: int, sub: int, q: wp.array[wp.float32],
            qd: wp.array[wp.float32], hq: wp.array2d[wp.float32], hqd: wp.array2d[wp.float32]):
    i = wp.tid()
    k = period[0] * substeps + sub + 1
    if i < q.shape[0]:
        hq[k, i] = q[i]
    if i < qd.shape[0]:
        hqd[k, i] = qd[i]


@wp.kernel
def _advance(period: wp.array[wp.int32]):
    period[0] = period[0] + 1


@dataclass
class _PdLoop:
    """Device buffers and the per-control-period step of the PD tracking loop."""

    model: object
    solver: object
    states: tuple
    ctrl: object
    tq: object
    tqd: object
    tqdd: object
    qdd: object  # (dofs,) this period's acceleration target
    inertia: object  # None, or the (articulations, n, n) mass matrix and (dofs,) bias buffers of the feed-forward
    hq: object
    hqd: object
    period: object
    substeps: int
    h: float
    gravity_comp: bool

    def body(self, parity: int) -> None:
        """One control period: load targets, feed-forward torque, ``substeps`` physics steps, record."""
        import newton

        model, ctrl, n = self.model, self.ctrl, max(self.model.joint_coord_count, self.model.joint_dof_count)
        a, b = self.states if parity == 0 else self.states[::-1]
        wp.launch(_load_targets, dim=n, inputs=[self.period, self.tq, self.tqd, self.tqdd],
                  outputs=[ctrl.joint_target_q, ctrl.joint_target_qd, self.qdd], device=model.device)
        if self.inertia is not None:  # computed torque: M(q) qdd_target + C(q, qd) qd (+ g(q))
            mass, coriolis, gravity = self.inertia  # gravity stays zero without gravity compensation
            newton.eval_inverse_dynamics_passive(model, a, mass_matrix=mass, coriolis_force=coriolis,
                                                 gravity_force=gravity if self.gravity_comp else None)
            newton.eval_inverse_dynamics_force(model, a, mass_matrix=mass, joint_qdd=self.qdd, coriolis_force=coriolis,
                                               gravity_force=gravity, joint_f=ctrl.joint_f)
        elif self.gravity_comp:
            newton.eval_inverse_dynamics_passive(model, a, gravity_force=ctrl.joint_f)
        for sub in range(self.substeps):
            a.clear_forces()
            self.solver.step(a, b, ctrl, None, self.h)
            a, b = b, a
            wp.launch(_record, dim=n, inputs=[self.period, self.substeps, sub, a.joint_q, a.joint_qd],
                      outputs=[self.hq, self.hqd], device=model.device)
        wp.launch(_advance, dim=1, inputs=[self.period], device=model.device)


def _reset(loop: _PdLoop, q0: np.ndarray, qd0: np.ndarray) -> None:
    """Initial state, first history row, period counter 0 (also undoes a capture's trial run)."""
    import newton

    s0 = loop.states[0]
    s0.joint_q.assign(q0.astype(np.float32))
    s0.joint_qd.assign(qd0.astype(np.float32))
    newton.eval_fk(loop.model, s0.joint_q, s0.joint_qd, s0)
    loop.hq.zero_()
    loop.hqd.zero_()
    wp.copy(loop.hq, wp.array(q0[None].astype(np.float32), dtype=wp.float32, device=loop.model.device))
    wp.copy(loop.hqd, wp.array(qd0[None].astype(np.float32), dtype=wp.float32, device=loop.model.device))
    loop.period.zero_()


def _make_loop(scene: NewtonScene, targets, n_steps: int, substeps: int, h: float, gravity_comp: bool,
               inertial: bool) -> _PdLoop:
    import newton

    model, dev = scene.model, scene.model.device
    tq_np, tqd_np, tqdd_np = targets
    inertia = None
    if inertial:
        n = model.max_dofs_per_articulation
        inertia = (wp.zeros((model.articulation_count, n, n), dtype=wp.float32, device=dev),
                   wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev),
                   wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev))
    hq = wp.zeros((n_steps + 1, model.joint_coord_count), dtype=wp.float32, device=dev)
    hqd = wp.zeros((n_steps + 1, model.joint_dof_count), dtype=wp.float32, device=dev)
    return _PdLoop(model=model, solver=newton.solvers.SolverFeatherstone(model), states=(model.state(), model.state()),
                   ctrl=model.control(),
                   tq=wp.array(tq_np, dtype=wp.float32, device=dev), tqd=wp.array(tqd_np, dtype=wp.float32, device=dev),
                   tqdd=wp.array(tqdd_np, dtype=wp.float32, device=dev),
                   qdd=wp.zeros(model.joint_dof_count, dtype=wp.float32, device=dev), inertia=inertia, hq=hq, hqd=hqd,
                   period=wp.zeros(1, dtype=wp.int32, device=dev), substeps=substeps, h=h,
                   gravity_comp=gravity_comp)


def _capture(loop: _PdLoop, parities: int):
    """Graphs of one control period per state parity, or ``None`` where capture is unavailable."""
    try:
        graphs = []
        for parity in range(parities):
            with wp.ScopedCapture(device=loop.model.device) as cap:
                loop.body(parity)
            graphs.append(cap.graph)
        return graphs
    except Exception:  # capture unsupported here: run eagerly (identical arithmetic)
        return None


def _run_pd(scene: NewtonScene, t, q_ref, qd_ref, dt: float, substeps: int, gravity_comp: bool,
            use_graph: bool = True, inertial: bool = False):
    """Step Featherstone along the targets; returns per-step times, joint_q, joint_qd and timing stats.

    One control period (target load, gravity compensation, ``substeps`` steps, history
    record) is captured as a Warp graph and replayed (on CPU too): the loop then costs
    no Python per kernel launch.
    """
    model = scene.model
    n_ctrl = int(math.ceil((t[-1] - t[0]) / dt - 1e-9))
    targets = _targets(scene, t, q_ref, qd_ref, dt, max(n_ctrl, 1))
    q0 = scene.q_hold.copy()
    q0[scene.coord_index] = q_ref[0]
    qd0 = np.zeros(model.joint_dof_count)
    qd0[scene.dof_index] = qd_ref[0]
    loop = _make_loop(scene, targets, n_ctrl * substeps, substeps, dt / substeps, gravity_comp, inertial)
    parities = 1 if substeps % 2 == 0 else 2
    _reset(loop, q0, qd0)
    graphs = _capture(loop, parities) if use_graph and n_ctrl > 0 else None
    _reset(loop, q0, qd0)
    start = time.perf_counter()
    for j in range(n_ctrl):
        if graphs is None:
            loop.body(j % parities)
        else:
            wp.capture_launch(graphs[j % parities])
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - start
    hq, hqd = loop.hq.numpy().astype(np.float64), loop.hqd.numpy().astype(np.float64)
    if not np.all(np.isfinite(hq)):
        raise FloatingPointError("simulate: the simulation diverged (NaN); lower dt or the gains, raise armature")
    steps = n_ctrl * substeps
    stats = dict(steps=steps, wall_time_s=wall, steps_per_second=steps / wall if wall > 0 else float("inf"),
                 graph=graphs is not None)
    return t[0] + np.arange(steps + 1) * (dt / substeps), hq, hqd, stats


def _body_poses(scene: NewtonScene, q_full: np.ndarray) -> np.ndarray:
    """(F, coords) Newton joint coordinates -> (F, bodies, 7) body poses (Newton FK)."""
    import newton

    model = scene.model
    state = model.state()
    out = np.empty((len(q_full), model.body_count, 7))
    for f, q in enumerate(q_full):
        state.joint_q.assign(q.astype(np.float32))
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        out[f] = state.body_q.numpy()
    return out


# ---------------------------------------------------------------------- contacts
def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (n, 3) vectors by (n, 4) quaternions [qx, qy, qz, qw]."""
    u, w = quat[:, :3], quat[:, 3:4]
    tt = 2.0 * np.cross(u, v)
    return v + w * tt + np.cross(u, tt)


def contact_distances(scene: NewtonScene, body_q: np.ndarray):
    """Signed distances of the contacts currently in the scene's contact buffer.

    Distance = ``n . (p1_world - p0_world) - (margin0 + margin1)`` (Newton's
    ``contact_surface_separation``): positive a gap, negative a penetration.

    Args:
        scene: The scene whose collision pipeline has just run.
        body_q: (bodies, 7) body poses used for that run.

    Returns:
        ``(distance, body0, body1, shape0, shape1)``, each (C,); bodies are -1 for world shapes.
    """
    _, c = scene.collision_pipeline()
    n = int(c.rigid_contact_count.numpy()[0])
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return np.zeros(0), empty, empty, empty, empty
    shape_body = scene.model.shape_body.numpy()
    s0, s1 = c.rigid_contact_shape0.numpy()[:n], c.rigid_contact_shape1.numpy()[:n]
    b0, b1 = shape_body[s0].astype(np.int64), shape_body[s1].astype(np.int64)
    ident = np.array([0, 0, 0, 0, 0, 0, 1.0])
    x0 = np.where(b0[:, None] >= 0, body_q[b0], ident)
    x1 = np.where(b1[:, None] >= 0, body_q[b1], ident)
    p0 = _rotate(x0[:, 3:], c.rigid_contact_point0.numpy()[:n].astype(np.float64)) + x0[:, :3]
    p1 = _rotate(x1[:, 3:], c.rigid_contact_point1.numpy()[:n].astype(np.float64)) + x1[:, :3]
    normal = c.rigid_contact_normal.numpy()[:n].astype(np.float64)
    margin = c.rigid_contact_margin0.numpy()[:n] + c.rigid_contact_margin1.numpy()[:n]
    return np.einsum("ij,ij->i", normal, p1 - p0) - margin, b0, b1, s0.astype(np.int64), s1.astype(np.int64)


def _contact_names(scene: NewtonScene) -> list[str]:
    """Per Newton shape: its body label, or ``world/<obstacle>`` for static shapes."""
    bodies = scene.model.shape_body.numpy()
    labels = scene.model.shape_label
    return [scene.body_labels[b] if b >= 0 else str(labels[s]) for s, b in enumerate(bodies)]


def _newton_distances(scene: NewtonScene, q_full: np.ndarray, t: np.ndarray, tol: float, stride: int = 1):
    """Per-sample min distance, closest body pair and penetration events from Newton contacts."""
    import newton

    model = scene.model
    pipe, contacts = scene.collision_pipeline()
    names = _contact_names(scene)
    state = model.state()
    dmin = np.full(len(t), np.inf)
    pair = np.full((len(t), 2), -2, dtype=np.int64)
    shapes = np.full((len(t), 2), -1, dtype=np.int64)
    events: dict[tuple[str, str], list[float]] = {}
    checked = np.zeros(len(t), dtype=bool)
    checked[::stride] = True
    checked[-1] = True
    dmin[~checked] = np.nan
    for i in np.nonzero(checked)[0]:
        state.joint_q.assign(q_full[i].astype(np.float32))
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        pipe.collide(state, contacts)
        d, b0, b1, s0, s1 = contact_distances(scene, state.body_q.numpy().astype(np.float64))
        if d.size == 0:
            continue
        k = int(np.argmin(d))
        dmin[i], pair[i], shapes[i] = d[k], (b0[k], b1[k]), (s0[k], s1[k])
        for j in np.nonzero(d < -tol)[0]:
            key = tuple(sorted((names[s0[j]], names[s1[j]])))
            ev = events.setdefault(key, [t[i], d[j], t[i]])
            if d[j] < ev[1]:
                ev[1], ev[2] = d[j], t[i]
    order = sorted(events.items(), key=lambda kv: (kv[1][0], kv[1][1]))
    return dmin, pair, [CollisionEvent(a, b, float(e[0]), float(e[1]), float(e[2])) for (a, b), e in order], shapes


# what a recording stores about the run (recording.py, player.py)
def _metadata(system, result: SimulationResult) -> dict:
    d = result.min_distance_newton
    return dict(system=system.name, joints=list(system.joint_names), duration=float(result.t[-1] - result.t[0]),
                max_tracking_error=result.max_tracking_error, collided=result.collided,
                first_collision_time=result.first_collision_time, tolerance=result.tolerance,
                min_distance_newton=None if d is None else float(np.nanmin(d)),
                min_distance_spheres=float(np.min(result.min_distance_spheres)),
                collisions=[e.__dict__ for e in result.collisions],
                stats={k: v for k, v in result.stats.items() if isinstance(v, (int, float, str, bool, list))})
