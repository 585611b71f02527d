"""Kernel microbenchmarks and the floor (issue #8): one script, one table.

Measures, per system and batch size (rows; seeds of one problem for the solves):

1. FK of all links (``kernels.fk.fk_kernel``), 2. relative-pose residual + Jacobian
(``kernels.pose.residual_jacobian_kernel``, what ``DualArmSystem.residual`` launches),
3. sphere collision cost + gradient and 4. the fused cost value + gradient (both through
``Solver._evaluate``), 5. the MLP time term value + gradient (``TimeTermMLP`` on Warp arrays),
6. one L-BFGS iteration ((solve at ``--lbfgs-iters`` minus solve at ``--iters-lo``) / difference)
and 7. a full ``Solver.solve``; beside them the peers on the same robot and batch:
``newton.eval_fk`` (B worlds), Newton's batched FK (the one ``newton.ik`` uses), ``newton.ik``
(LM, analytic Jacobian, via ``NewtonRelativeIK``) and ``pytorch-kinematics`` FK and Jacobian
(one arm: the tool robot's URDF; a dual-arm system has two URDFs). The card's ceilings
(device copy bandwidth, fp32 matmul rate) are measured in the same run and the achieved fraction
of both is printed for every row whose bytes and FLOPs are counted (see "Counting" below).

Usage:
    python tools/bench_kernels.py [--device cpu|cuda:0] [--systems ur5_iiwa dual_franka]
        [--sizes 1 20 2000 20000 200000] [--solve-sizes ...] [--items fk jacobian collision cost mlp solve]
        [--objectives distance mlp pose-only] [--repeats 30] [--solve-repeats 5] [--time-budget 480]
        [--no-peers] [--no-graph] [--cpu-graph] [--pk-graph] [--torch-threads N] [--out DIR]
        [--solve-configs "3 trials:line_search_scales=(0.1, 0.4, 1.0)" ...]

Sizes run in the order given, every item at one size before the next size. On a GPU machine:
    python tools/bench_kernels.py --device cuda:0 --time-budget 480 --out DIR

Timing: every operation is a zero-argument callable on preallocated device arrays, built by one
factory in the "Measured operations" section (re-point them there when the solver changes).
After ``--warmup`` calls, ``latency`` is the median of ``--repeats`` single calls, each bracketed by
``wp.synchronize_device``; ``median`` is the per-call median with calls issued back to back
(enough calls per sample to last ``--min-sample-ms``; equal to the latency on the CPU device or
for calls longer than that). On CUDA the Warp launches are also captured in a CUDA graph
(``wp.ScopedCapture``), and operations that run torch are captured with ``torch.cuda.graph``
with Warp on the capturing stream; both modes are reported. Prints device, driver, versions and
sizes beside each number and writes ``bench_kernels.json`` under ``--out`` (default: the ``OUT`` variable)
after every row; a Markdown table is printed last.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import io
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

ALL_SIZES = [1, 20, 32, 2000, 20000, 200000]
ITEMS = ("fk", "jacobian", "collision", "cost", "mlp", "solve", "batch")


# ----------------------------------------------------------------------------- environment
def versions() -> dict:
    from importlib import metadata

    import newton
    import torch
    import warp as wp

    import warp_etaik

    out = dict(warp=wp.__version__, newton=newton.__version__, torch=torch.__version__, numpy=np.__version__,
               warp_etaik=warp_etaik.__version__, python=platform.python_version(),
               torch_cuda=torch.version.cuda)
    try:
        out["pytorch_kinematics"] = metadata.version("pytorch_kinematics")
    except metadata.PackageNotFoundError:
        out["pytorch_kinematics"] = None
    return out


def device_info(dev) -> dict:
    d = dict(name=f"cpu ({platform.processor() or platform.machine()})", cpu_count=os.cpu_count())
    if dev.is_cuda:
        d["name"] = f"{dev.name} ({dev.alias})"
        if shutil.which("nvidia-smi"):
            try:
                out = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total,clocks.max.sm",
                                      "--format=csv,noheader"], capture_output=True, text=True, timeout=30).stdout
                d["nvidia_smi"] = out.strip()
                d["driver"] = out.split(",")[1].strip() if "," in out else None
            except (OSError, subprocess.SubprocessError) as e:
                d["nvidia_smi"] = f"failed: {e}"
    return d


def sync(dev) -> None:
    import warp as wp

    wp.synchronize_device(dev)


def measure(fn: Callable[[], None], dev, repeats: int, warmup: int, min_sample_s: float) -> dict:
    """Median times of ``fn`` (see the module docstring)."""
    for _ in range(warmup):
        fn()
    sync(dev)
    lat = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync(dev)
        lat.append(time.perf_counter() - t)
    lat_med = statistics.median(lat)
    per_call, calls = lat_med, 1
    if min_sample_s > 0 and lat_med < min_sample_s:
        calls = int(min(2000, math.ceil(min_sample_s / max(lat_med, 1e-7))))
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(calls):
                fn()
            sync(dev)
            ts.append((time.perf_counter() - t) / calls)
        per_call = statistics.median(ts)
    return dict(median_ms=1e3 * per_call, latency_ms=1e3 * lat_med, latency_min_ms=1e3 * min(lat),
                latency_max_ms=1e3 * max(lat), samples=repeats, calls_per_sample=calls)


# ----------------------------------------------------------------------------- ceilings
def measure_ceilings(dev, tdev: str) -> dict:
    """Device copy bandwidth (read + write bytes / s) and matmul FLOP rate, same run (best of several runs)."""
    if not dev.is_cuda:
        n = 1 << 25  # 128 MiB float32
        a, b = np.ones(n, dtype=np.float32), np.empty(n, dtype=np.float32)
        np.copyto(b, a)
        ts = []
        for _ in range(10):
            t = time.perf_counter()
            np.copyto(b, a)
            ts.append(time.perf_counter() - t)
        bw = 2 * 4 * n / min(ts)
        m = 2048
        x = np.random.default_rng(0).standard_normal((m, m)).astype(np.float32)
        x @ x
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            x @ x
            ts.append(time.perf_counter() - t)
        fl = 2 * m ** 3 / min(ts)
        return dict(copy_bytes_per_s=bw, fp32_flops=fl, tf32_flops=None,
                    how=f"numpy copy of {4 * n >> 20} MiB (read + write), numpy {m}^3 float32 matmul (BLAS, all "
                        "cores); Warp's CPU kernels use one core")
    import torch

    n = 1 << 28  # 1 GiB float32
    a = torch.ones(n, device=tdev)
    b = torch.empty_like(a)

    def timed(f, reps, *fargs):
        f(*fargs)
        torch.cuda.synchronize(tdev)
        ev = [(torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)) for _ in range(reps)]
        for e0, e1 in ev:
            e0.record()
            f(*fargs)
            e1.record()
        torch.cuda.synchronize(tdev)
        return min(e0.elapsed_time(e1) * 1e-3 for e0, e1 in ev)  # the ceiling: best of the runs

    bw = 2 * 4 * n / timed(b.copy_, 20, a)
    del a, b
    m = 8192
    x = torch.randn(m, m, device=tdev)
    y = torch.randn(m, m, device=tdev)
    old = torch.backends.cuda.matmul.allow_tf32
    try:
        torch.backends.cuda.matmul.allow_tf32 = False
        fp32 = 2 * m ** 3 / timed(torch.matmul, 10, x, y)
        torch.backends.cuda.matmul.allow_tf32 = True
        tf32 = 2 * m ** 3 / timed(torch.matmul, 10, x, y)
    finally:
        torch.backends.cuda.matmul.allow_tf32 = old
    del x, y
    torch.cuda.empty_cache()
    return dict(copy_bytes_per_s=bw, fp32_flops=fp32, tf32_flops=tf32,
                how=f"torch device-to-device copy of 1 GiB (read + write), torch {m}^3 matmul fp32 (tf32 off) and "
                    "tf32; fractions below are of the copy bandwidth and of the fp32 rate")


# ----------------------------------------------------------------------------- counting
# FLOPs are counted at the level of Warp's builtins (warp/native/quat.h), one per fp32 add, sub or
# mul; sin, cos, sqrt, atan2 and a division count as one each:
#   quaternion product 16 mul + 12 add = 28; quat_rotate(q, v) = 33 (c: 3, d: 6, 8 per component);
#   transform composition T1 * T2 = quat_rotate + 3 + quaternion product = 64;
#   transform_point = transform_vector + 3 = 36; transform_inverse = 36; axis-angle quaternion = 6.
# Bytes that must move are the inputs a row reads and the outputs it must write to global memory;
# per-row scratch that a fused kernel could keep in registers (X, sphere centres...) is not counted
# (the current evaluate kernel's spilled scratch is reported as ``scratch_bytes_per_row``).
# The collision count is the dense work (every checked pair evaluated); a broad phase that skips
# far pairs does less, so its FLOP fraction is of the dense work it replaces.
F_QMUL, F_QROT = 28, 33
F_XFORM = F_QROT + 3 + F_QMUL
F_XPOINT = F_XINV = F_QROT + 3
F_AXANG = 6
F_RESIDUAL = F_XINV + F_XFORM + 3 + F_QMUL + 12  # inv(T_ref) T_tool, pose error, quaternion log
F_JRINV = 90  # inverse right Jacobian of SO(3): skew, k^2 (45), coefficients, sums
F_JCOL = 45 + 36 + 36 + 15  # per joint: axis to world + cross, two quat_rotate_inv, Jr^-1 * w
F_JMOTION = 45 + 36 + 36  # joint_pose_derivative (no Jr^-1)
F_PAIR = 16  # self pair: difference, length, radii, min, hinge (gradient only when active: not counted)
F_WORLD = 130  # sphere-obstacle pair: inverse pose, point, sdf, gradient to world, hinge
F_BACKPROP_SPHERE, F_BACKPROP_JOINT = 15, 57


def fk_flops(parent, jtype) -> int:
    """Per row: revolute body = axis-angle + origin * joint + parent * local; prismatic 3 + 64 + 64; fixed 64."""
    f = 0
    for p, t in zip(parent, jtype, strict=True):
        if t == 1:
            f += F_AXANG + F_XFORM
        elif t == 2:
            f += 3 + F_XFORM
        if p >= 0:
            f += F_XFORM
    return f


def fk_bytes(dof: int, bodies: int) -> int:
    return 4 * dof + 28 * bodies  # read q, write one transform (7 floats) per body


def jacobian_flops(dof: int) -> int:
    return F_RESIDUAL + F_JRINV + dof * F_JCOL


def evaluate_flops(system) -> int:
    """The cost evaluation of one row with gradient (kernels/cost.py launch_evaluate)."""
    n, L, S = system.dof, len(system._body_parent), system.num_spheres
    f = fk_flops(system._body_parent, system._body_type)
    f += F_RESIDUAL + 4 * 15 + 12  # residual, four pseudo-Huber terms, error norms
    f += n * (10 + F_JMOTION + 16)  # limits, pose derivative and gradient per joint
    f += S * (F_XPOINT + F_BACKPROP_SPHERE) + 6 * L + n * F_BACKPROP_JOINT
    f += F_PAIR * len(system._pairs) + F_WORLD * len(system._world_pairs)
    return f


def evaluate_bytes(dof: int) -> int:
    return 4 * (dof + 1 + dof + 4 + 3)  # read q; write cost, grad, 4 terms, 3 errors


def evaluate_scratch_bytes(system) -> int:
    L, S = len(system._body_parent), system.num_spheres
    return 2 * (28 * L + 24 * S + 24 * L)  # X, C, G, F, M written and read back at least once


def mlp_counts(model) -> tuple[int, int]:
    """(FLOPs per row, weight bytes per call) of value + input gradient: 2 * in * out per Linear
    forward, the same again for the input gradient (no weight gradients); elementwise work ignored."""
    from torch import nn

    macs = sum(m.in_features * m.out_features for m in model.modules() if isinstance(m, nn.Linear))
    wbytes = sum(p.numel() * p.element_size() for p in model.parameters())
    return 2 * 2 * macs, wbytes


def time_term_flops(objective: str, dof: int, mlp_flops: int) -> int:
    return {"distance": 7 * dof, "mlp": mlp_flops}.get(objective, 0)


def iteration_counts(system, solver, objective: str, mlp_flops: int, mlp_wbytes: int,
                     mode: str) -> tuple[int, int, int]:
    """(FLOPs per row, bytes per row, fixed bytes) of one L-BFGS iteration (kernels/lbfgs.py + one
    evaluation of all K trials) with line-search ``mode`` (the ``time_line_search`` the solve ran). Must
    move per row: read q, grad, the s/y history (m pairs), rho, count, head; write q, grad, cost, one new
    s/y pair, rho, count, head. Trial points, their costs and gradients can stay on chip; the MLP weights
    are read once per iteration.

    ``"exact"``: the cost and time term with gradient at every trial. ``"values"``: the time term's value
    alone at the trials (half of ``mlp_flops``, its forward pass), then the accepted point again with
    gradient. ``"linear"``: a first-order model of the time term at the trials (4 n per trial), the
    accepted point with gradient (plus the time value and gradient at the current point: n + 1 floats
    read and written)."""
    n, m, K = system.dof, solver.history, len(solver.line_search_scales)
    has_time = solver.time_term is not None
    mode = mode if has_time else "exact"
    f_add = 2 * n + 2 if has_time else 0
    f_time = time_term_flops(objective, n, mlp_flops) + f_add
    f_eval = evaluate_flops(system)
    f_dir = 8 * m * n + 4 * n + 2 * m
    f_accept = K * (2 * n + 3) + 5 * n
    by = 4 * (2 * m * n + 6 * n + m + 6)
    if mode == "linear":
        flops = f_dir + K * (3 * n + f_eval + 4 * n) + f_accept + f_eval + f_time
        by += 4 * 2 * (n + 1)
    elif mode == "values":
        f_value = time_term_flops(objective, n, mlp_flops // 2) + 1  # the MLP's forward pass; add_value
        flops = f_dir + K * (3 * n + f_eval + f_value) + f_accept + f_eval + f_time
    else:
        flops = f_dir + K * (3 * n + f_eval + f_time) + f_accept
    return flops, by, (mlp_wbytes if objective == "mlp" else 0)


# ----------------------------------------------------------------------------- graph capture
def capture_warp(fn, dev):
    """Capture the Warp launches of ``fn`` in a CUDA graph; returns the replay callable."""
    import warp as wp

    with wp.ScopedCapture(device=dev, force_module_load=False) as cap:
        fn()
    graph = cap.graph
    return lambda: wp.capture_launch(graph)


def capture_torch(fn, dev):
    """Capture ``fn`` (torch and Warp work) with ``torch.cuda.graph``, Warp on the capturing stream."""
    import torch
    import warp as wp

    tdev = torch.device(wp.device_to_torch(dev))
    s = torch.cuda.Stream(device=tdev)
    ws = wp.stream_from_torch(s)
    s.wait_stream(torch.cuda.current_stream(tdev))
    with wp.ScopedStream(ws), torch.cuda.stream(s):
        for _ in range(3):
            fn()
    torch.cuda.current_stream(tdev).wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with wp.ScopedStream(ws), torch.cuda.graph(g, stream=s, capture_error_mode="thread_local"):
        fn()
    keep = (s, ws, g)
    return lambda: keep[2].replay()


# ----------------------------------------------------------------------------- per-system context
class Ctx:
    """One system on one device, with lazily built shared pieces (time model, Newton scene, pk chains)."""

    def __init__(self, name: str, args):
        import warp as wp

        from warp_etaik import load_system

        self.name, self.args = name, args
        self.system = load_system(name)
        self.device = wp.get_device(args.device)
        self.tdev = wp.device_to_torch(self.device)
        self.chain, self.sph, self.lower, self.upper = self.system.device_tables(self.device)
        self.q_start = self.system.sample_configurations(1, seed=202)
        self.target = self.system.relative_pose(self.system.sample_configurations(1, seed=101))
        self._cache: dict = {}

    def q(self, rows: int, seed: int = 0) -> np.ndarray:
        """(rows, dof) float32 configurations uniform within the limits (collisions included)."""
        rng = np.random.default_rng(seed)
        return rng.uniform(self.system.lower, self.system.upper, size=(rows, self.system.dof)).astype(np.float32)

    def warp(self, a, dtype=None):
        import warp as wp

        return wp.array(a, dtype=dtype or wp.float32, device=self.device)

    def target_array(self):
        import warp as wp

        return wp.array(self.system.check_target(self.target, 1), dtype=wp.transform, device=self.device)

    def cached(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def time_model(self):
        def make():
            from warp_etaik._src.time.time_model import TimeModel
            from warp_etaik.apps.scan import default_model_path

            path = default_model_path(self.name, labels=("toppra",))  # the system has no obstacles
            if path is None:
                raise Skip(f"no bundled time model for {self.name}")
            return TimeModel.load(path, system=self.system, device=self.tdev)

        return self.cached("model", make)

    def newton_scene(self):
        def make():
            from warp_etaik._src.sim.scene import build_newton_model

            return build_newton_model(self.system, device=self.device, gravity=False)

        return self.cached("scene", make)

    def newton_q(self, q: np.ndarray) -> np.ndarray:
        """System joints (B, dof) -> Newton joint_q rows (B, coords), frozen joints at q_hold."""
        scene = self.newton_scene()
        full = np.tile(np.asarray(scene.q_hold, dtype=np.float32), (len(q), 1))
        full[:, np.asarray(scene.coord_index)] = q
        return full

    def arm_chain(self):
        """The tool robot alone as a ``Chain`` (same kernel, one arm), for the one-URDF peers."""
        def make():
            import warp as wp

            from warp_etaik._src.model.transforms import matrix_to_pose
            from warp_etaik.kernels.fk import Chain

            r = self.system.tool
            c = Chain()
            c.parent = wp.array(r.body_parent.astype(np.int32), dtype=wp.int32, device=self.device)
            c.origin = wp.array(matrix_to_pose(r.body_origin).astype(np.float32), dtype=wp.transform,
                                device=self.device)
            c.jtype = wp.array(r.body_type.astype(np.int32), dtype=wp.int32, device=self.device)
            c.axis = wp.array(r.body_axis.astype(np.float32), dtype=wp.vec3, device=self.device)
            c.dof = wp.array(r.body_dof.astype(np.int32), dtype=wp.int32, device=self.device)
            c.q0 = wp.array(r.body_q0.astype(np.float32), dtype=wp.float32, device=self.device)
            dof_body = np.zeros(r.dof, dtype=np.int32)
            for b, d in enumerate(r.body_dof):
                if d >= 0:
                    dof_body[d] = b
            c.dof_body = wp.array(dof_body, dtype=wp.int32, device=self.device)
            c.num_bodies = len(r.body_names)
            c.ref_tcp = c.tool_tcp = r.tcp_body  # Jacobian of the TCP in its own frame
            c.num_ref_dof = 0
            c.tool_first = c.num_bodies  # one chain: launch fk_kernel with dim (rows, 1)
            return c

        return self.cached("arm_chain", make)

    def pk(self):
        def make():
            try:
                import pytorch_kinematics as pk
            except Exception as e:  # noqa: BLE001 - any import failure means: skip the peer
                raise Skip(f"pytorch_kinematics not importable ({type(e).__name__}: {e})") from None
            import torch

            r = self.system.tool
            with open(r.urdf_path, "rb") as f:
                data = f.read()
            with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
                chain = pk.build_chain_from_urdf(data).to(dtype=torch.float32, device=self.tdev)
                serial = pk.build_serial_chain_from_urdf(data, r.tcp_link).to(dtype=torch.float32, device=self.tdev)
            return pk, chain, serial

        return self.cached("pk", make)


class Skip(Exception):
    """An operation that cannot run here (missing package, model or size limit): recorded, not fatal."""


def _tool_tcp_rel(X: np.ndarray, robot, offset: int = 0) -> np.ndarray:
    """(B, 3) position of the tool's tcp_link in the arm's root frame from (B, L, 7) world transforms."""
    from warp_etaik._src.model.transforms import pose_to_matrix

    root = pose_to_matrix(X[:, offset].astype(np.float64))
    link = pose_to_matrix(X[:, offset + robot.body_index(robot.tcp_link)].astype(np.float64))
    return (np.linalg.inv(root) @ link)[:, :3, 3]


# ----------------------------------------------------------------------------- measured operations
# Every factory takes (ctx, rows, **options), allocates its device arrays once and returns an Op whose
# ``fn`` is a zero-argument callable doing only the measured work. Re-point these when the solver's
# kernels change; the runner below does not know what they launch.
@dataclass
class Op:
    fn: Callable[[], None]
    graph: str | None = "warp"  # "warp": wp.ScopedCapture; "torch": torch.cuda.graph; None: eager only
    bytes_per_row: float | None = None
    flops_per_row: float | None = None
    fixed_bytes: float = 0.0  # per call (MLP weights)
    heavy: bool = False  # full solves: --solve-repeats, one warm-up
    after: Callable[[], dict] | None = None  # extra fields computed once after timing (success, checks)
    note: str = ""
    extra: dict = field(default_factory=dict)


def make_fk(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    s = ctx.system
    q = ctx.warp(ctx.q(rows))
    X = wp.empty((rows, len(s._body_parent)), dtype=wp.transform, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)

    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)),
              flops_per_row=fk_flops(s._body_parent, s._body_type),
              note=f"both arms: {s.dof} DoF, {len(s._body_parent)} bodies")


def make_fk_arm(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    r = ctx.system.tool
    chain = ctx.arm_chain()
    q = ctx.warp(ctx.q(rows)[:, ctx.system.reference.dof:].copy())
    X = wp.empty((rows, len(r.body_names)), dtype=wp.transform, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 1), inputs=[chain, q], outputs=[X], device=ctx.device)

    return Op(fn, bytes_per_row=fk_bytes(r.dof, len(r.body_names)), flops_per_row=fk_flops(r.body_parent, r.body_type),
              note=f"tool arm {r.name}: {r.dof} DoF, {len(r.body_names)} bodies")


def _newton_worlds_model(ctx: Ctx, worlds: int):
    """The system's two arms imported as in ``build_newton_model`` (same URDFs, bases, joint order), without
    collision shapes (FK does not read them), replicated into ``worlds`` worlds."""
    import xml.etree.ElementTree as ET

    import newton

    from warp_etaik._src.sim import scene as sim

    def no_shapes(text):
        root = ET.fromstring(text)
        for link in root.findall("link"):
            for c in link.findall("collision"):
                link.remove(c)
        return ET.tostring(root, encoding="unicode")

    one = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    for i, robot in enumerate((ctx.system.reference, ctx.system.tool)):
        arm = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        arm.add_urdf(no_shapes(sim._collision_urdf(robot.urdf_path, None)), floating=False,
                     collapse_fixed_joints=False)
        one.add_builder(arm, xform=sim._wp_transform(sim._root_pose(robot, None)), label_prefix=sim._ARM_NAMES[i])
    big = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    big.replicate(one, worlds)
    return big.finalize(device=ctx.device), one.body_count


def _newton_tcp_check(ctx: Ctx, body_q: np.ndarray, q: np.ndarray) -> float:
    """Largest tool-TCP position difference [m] between Newton's body poses (B, bodies, 7) and ours."""
    from warp_etaik._src.model.transforms import pose_to_matrix

    scene, s = ctx.newton_scene(), ctx.system
    b = scene.body_labels.index(f"tool/{s.tool.tcp_link}")
    tcp = pose_to_matrix(body_q[:, b].astype(np.float64)) @ pose_to_matrix(s.tool.tcp_offset)
    ours = s.fk(q.astype(np.float64), device=ctx.device)[1][:, :3]
    return float(np.abs(tcp[:, :3, 3] - ours).max())


def make_newton_fk_worlds(ctx: Ctx, rows: int) -> Op:
    import newton
    import warp as wp

    if rows > ctx.args.newton_worlds_max:
        raise Skip(f"B worlds > --newton-worlds-max {ctx.args.newton_worlds_max} (host model build grows with B)")
    t = time.perf_counter()
    model, nb = _newton_worlds_model(ctx, rows)
    build_s = time.perf_counter() - t
    qn = ctx.newton_q(ctx.q(rows))
    jq = wp.array(qn.reshape(-1), dtype=wp.float32, device=ctx.device)
    state = model.state()
    qd = model.joint_qd

    def fn():
        newton.eval_fk(model, jq, qd, state)

    def after():
        fn()
        k = min(rows, 64)
        body_q = state.body_q.numpy().reshape(rows, nb, 7)[:k]
        return dict(tcp_check_m=_newton_tcp_check(ctx, body_q, ctx.q(rows)[:k]), model_build_s=build_s)

    s = ctx.system
    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)), flops_per_row=fk_flops(s._body_parent,
                                                                                           s._body_type),
              after=after, note=f"{rows} worlds, {nb} bodies each, body_q and body_qd written; floor: our counts")


def make_newton_fk_batched(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    try:
        from newton._src.sim.ik.ik_common import eval_fk_batched
    except ImportError as e:
        raise Skip(f"newton's batched FK not found ({e})") from None
    model = ctx.newton_scene().model
    q = ctx.q(rows)
    jq = wp.array(ctx.newton_q(q), dtype=wp.float32, device=ctx.device)
    jqd = wp.zeros((rows, model.joint_dof_count), dtype=wp.float32, device=ctx.device)
    body_q = wp.zeros((rows, model.body_count), dtype=wp.transform, device=ctx.device)
    body_qd = wp.zeros((rows, model.body_count), dtype=wp.spatial_vector, device=ctx.device)

    def fn():
        eval_fk_batched(model, jq, jqd, body_q, body_qd)

    def after():
        k = min(rows, 64)
        return dict(tcp_check_m=_newton_tcp_check(ctx, body_q.numpy()[:k], q[:k]))

    s = ctx.system
    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)),
              flops_per_row=fk_flops(s._body_parent, s._body_type), after=after,
              note=f"newton._src.sim.ik.ik_common.eval_fk_batched on build_newton_model ({model.body_count} bodies)")


def _pk_inputs(ctx: Ctx, rows: int):
    import torch

    pk, chain, serial = ctx.pk()
    r = ctx.system.tool
    q = ctx.q(rows)[:, ctx.system.reference.dof:]
    names = list(r.joint_names)
    cols = [names.index(n) for n in chain.get_joint_parameter_names()]
    scols = [names.index(n) for n in serial.get_joint_parameter_names()]
    th = torch.as_tensor(q[:, cols].copy(), device=ctx.tdev)
    sth = torch.as_tensor(q[:, scols].copy(), device=ctx.tdev)
    return pk, chain, serial, q, th, sth


def _arm_fk_rel(ctx: Ctx, q_arm: np.ndarray) -> np.ndarray:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    r = ctx.system.tool
    qd = ctx.warp(q_arm.astype(np.float32))
    X = wp.empty((len(q_arm), len(r.body_names)), dtype=wp.transform, device=ctx.device)
    wp.launch(kfk.fk_kernel, dim=(len(q_arm), 1), inputs=[ctx.arm_chain(), qd], outputs=[X], device=ctx.device)
    return _tool_tcp_rel(X.numpy(), r)


def make_pk_fk(ctx: Ctx, rows: int) -> Op:
    pk, chain, _, q, th, _ = _pk_inputs(ctx, rows)
    r = ctx.system.tool
    out = {}

    def fn():
        out["fk"] = chain.forward_kinematics(th)

    def after():
        fn()
        k = min(rows, 64)
        m = {n: t.get_matrix()[:k].double().cpu().numpy() for n, t in out["fk"].items()}
        root = m[chain.get_link_names()[0]] if hasattr(chain, "get_link_names") else np.eye(4)
        rel = (np.linalg.inv(root) @ m[r.tcp_link])[:, :3, 3]
        return dict(tcp_check_m=float(np.abs(rel - _arm_fk_rel(ctx, q[:k])).max()))

    return Op(fn, graph="torch" if ctx.args.pk_graph else None, bytes_per_row=fk_bytes(r.dof, len(r.body_names)),
              flops_per_row=fk_flops(r.body_parent, r.body_type), after=after,
              note=f"tool arm {r.name} URDF ({len(chain.get_link_names())} links); floor: our counts")


def make_resjac(ctx: Ctx, rows: int, with_fk: bool = False) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk
    from warp_etaik.kernels import pose as kpose

    s = ctx.system
    q = ctx.warp(ctx.q(rows))
    X = wp.empty((rows, len(s._body_parent)), dtype=wp.transform, device=ctx.device)
    wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)
    tgt = ctx.target_array()
    r = wp.zeros((rows, 6), dtype=wp.float32, device=ctx.device)
    J = wp.zeros((rows, 6, s.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        if with_fk:
            wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)
        wp.launch(kpose.residual_jacobian_kernel, dim=rows, inputs=[ctx.chain, X, tgt, rows, 0], outputs=[r, J],
                  device=ctx.device)

    n = s.dof
    if with_fk:
        by, fl = 4 * n + 4 * (6 + 6 * n), fk_flops(s._body_parent, s._body_type) + jacobian_flops(n)
    else:  # reads the two TCP transforms and each joint's body transform
        by, fl = 28 * (2 + n) + 4 * (6 + 6 * n), jacobian_flops(n)
    return Op(fn, bytes_per_row=by, flops_per_row=fl,
              note="relative mode, 6 x dof Jacobian" + (", 2 launches" if with_fk else ", X precomputed"))


def make_arm_jac(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk
    from warp_etaik.kernels import pose as kpose

    r = ctx.system.tool
    chain = ctx.arm_chain()
    q = ctx.warp(ctx.q(rows)[:, ctx.system.reference.dof:].copy())
    X = wp.empty((rows, len(r.body_names)), dtype=wp.transform, device=ctx.device)
    tgt = ctx.warp(np.tile(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32), (1, 2, 1)), wp.transform)
    res = wp.zeros((rows, 6), dtype=wp.float32, device=ctx.device)
    J = wp.zeros((rows, 6, r.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 1), inputs=[chain, q], outputs=[X], device=ctx.device)
        wp.launch(kpose.residual_jacobian_kernel, dim=rows, inputs=[chain, X, tgt, rows, 0], outputs=[res, J],
                  device=ctx.device)

    n = r.dof
    return Op(fn, bytes_per_row=4 * n + 4 * (6 + 6 * n) + 28 * len(r.body_names),
              flops_per_row=fk_flops(r.body_parent, r.body_type) + jacobian_flops(n),
              note=f"tool arm {r.name}: all-link FK + TCP-frame Jacobian, 2 launches")


def make_pk_jac(ctx: Ctx, rows: int) -> Op:
    _, _, serial, _, _, sth = _pk_inputs(ctx, rows)
    r = ctx.system.tool

    def fn():
        serial.jacobian(sth)

    n = r.dof
    return Op(fn, graph="torch" if ctx.args.pk_graph else None,
              bytes_per_row=4 * n + 4 * (6 + 6 * n) + 28 * len(r.body_names),
              flops_per_row=fk_flops(r.body_parent, r.body_type) + jacobian_flops(n),
              note=f"tool arm {r.name}, SerialChain.jacobian to {r.tcp_link}; floor: our counts")


POLICIES = {"collision": ("policy", "collision_threads"), "step": ("policy", "step_threads"),
            "term": ("policy", "cost_term_threads"), "block": ("policy", "cost_block_threads")}
"""Threads-per-row policies of ``warp_etaik.kernels``: name -> (module, function)."""


def _policy(name: str):
    """(module, function name) of policy ``name``; :class:`Skip` when this tree does not have it."""
    import importlib

    module, attr = POLICIES[name]
    mod = importlib.import_module(f"warp_etaik.kernels.{module}")
    if not hasattr(mod, attr):
        raise Skip(f"this tree has no {attr} policy")
    return mod, attr


@contextlib.contextmanager
def fixed_threads(**threads: int | None):
    """Within the block, the named policies (``POLICIES``) return the given threads per row (None: the
    library's choice)."""
    saved = []
    try:
        for name, n in threads.items():
            if n is not None:
                mod, attr = _policy(name)
                saved.append((mod, attr, getattr(mod, attr)))
                setattr(mod, attr, lambda *args, n=int(n): n)
        yield
    finally:
        for mod, attr, default in reversed(saved):
            setattr(mod, attr, default)


def _with_threads(fn, **threads: int | None):
    """``fn`` run under :func:`fixed_threads`; a policy this tree lacks raises :class:`Skip` now."""
    for name, n in threads.items():
        if n is not None:
            _policy(name)

    def wrapped():
        with fixed_threads(**threads):
            fn()

    return wrapped


def _solver(ctx: Ctx, objective: str, seeds: int, mlp_backend: str | None = None, mlp_precision: str | None = None,
            **kw):
    from warp_etaik import Solver, TimeTermMLP
    from warp_etaik._src.ik.costs import CostSphereCollision, Weights

    if objective == "pose-only":  # the bare problem newton.ik also solves: no time term, no collision cost
        return Solver(ctx.system, objective="none", num_seeds=seeds, device=ctx.device,
                      weights=Weights(collision=CostSphereCollision(weight=0.0)), **kw)
    model = ctx.time_model() if objective == "mlp" else None
    if model is not None and (mlp_backend is not None or mlp_precision is not None):
        objective = TimeTermMLP(model, backend=mlp_backend or "torch", precision=mlp_precision or "auto")
    return Solver(ctx.system, objective=objective, time_model=model, num_seeds=seeds, device=ctx.device, **kw)


def make_evaluate(ctx: Ctx, rows: int, objective: str, collision_only: bool = False,
                  collision_threads: int | None = None, cost_block: int | None = None) -> Op:
    from warp_etaik._src.ik.buffers import _Buffers
    from warp_etaik._src.ik.costs import CostJointLimits, CostPose, Weights, params_from_weights

    s = ctx.system
    solver = _solver(ctx, objective, rows, mppi_iters=0)
    bufs = _Buffers(solver, 1)
    bufs.q.assign(ctx.q(rows))
    bufs.target.assign(s.check_target(ctx.target, 1))
    bufs.q_start.assign(ctx.q_start.astype(np.float32))
    w = solver.weights
    if collision_only:
        w = Weights(pose=CostPose(weight_position=0.0, weight_orientation=0.0), limits=CostJointLimits(weight=0.0),
                    collision=w.collision)
    params = params_from_weights(w, margin=s.collision_margin)
    ev = bufs.main

    def evaluate():
        solver._evaluate(bufs.q, ev, bufs, rows, True, params)

    fn = _with_threads(evaluate, collision=collision_threads, block=cost_block)

    n = s.dof
    mlp_fl, mlp_wb = mlp_counts(ctx.time_model()) if objective == "mlp" else (0, 0)
    fl = evaluate_flops(s) + time_term_flops(objective, n, mlp_fl) + (2 * n + 2 if solver.time_term else 0)
    note = ("pose and limit weights 0: _evaluate still runs FK and the pose Jacobian" if collision_only
            else f"_evaluate: kinematic terms + time term {objective}" + (" (torch)" if objective == "mlp" else ""))
    from warp_etaik.kernels.policy import collision_threads as default_threads

    note += (f"; one launch, a block of {cost_block} threads a row" if cost_block
             else f"; {collision_threads or default_threads(rows, ctx.device)} collision threads a row")
    return Op(fn, graph="torch" if objective == "mlp" else "warp", bytes_per_row=evaluate_bytes(n),
              flops_per_row=fl, fixed_bytes=mlp_wb,
              note=f"{note}; {s.num_spheres} spheres, {len(s._pairs)} self + {len(s._world_pairs)} world pairs",
              extra=dict(scratch_bytes_per_row=evaluate_scratch_bytes(s)))


def make_mlp(ctx: Ctx, rows: int, backend: str = "torch", precision: str = "auto") -> Op:
    import warp as wp

    from warp_etaik._src.time.mlp_term import TimeTermMLP

    s = ctx.system
    model = ctx.time_model()
    term = TimeTermMLP(model, backend=backend, precision=precision)
    term.prepare(s, ctx.device)
    prec = term.precision_for(rows)
    q = ctx.warp(ctx.q(rows))
    q0 = ctx.warp(ctx.q_start.astype(np.float32))
    value = wp.zeros(rows, dtype=wp.float32, device=ctx.device)
    grad = wp.zeros((rows, s.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        term(q, q0, rows, True, value, grad)

    def after():  # another backend or precision against the default torch term (same rows)
        if backend == "torch" and precision == "auto":
            return {}
        ref = TimeTermMLP(model)
        ref.prepare(s, ctx.device)
        rv = wp.zeros(rows, dtype=wp.float32, device=ctx.device)
        rg = wp.zeros((rows, s.dof), dtype=wp.float32, device=ctx.device)
        ref(q, q0, rows, True, rv, rg)
        fn()
        v, g, v0, g0 = value.numpy(), grad.numpy(), rv.numpy(), rg.numpy()
        return dict(max_abs_diff_value_s=float(np.abs(v - v0).max()),
                    max_rel_diff_grad=float(np.abs(g - g0).max() / max(np.abs(g0).max(), 1e-12)))

    fl, wb = mlp_counts(model)
    return Op(fn, graph="torch" if backend == "torch" else "warp", bytes_per_row=4 * (2 * s.dof + 1), flops_per_row=fl,
              fixed_bytes=wb, after=after,
              note=f"{6 * s.dof} inputs, {model.depth} x {model.width} {model.activation}, {prec}, "
                   f"value + d/dq, dense layers in {backend}")


def make_solve(ctx: Ctx, rows: int, objective: str, iters: int | None, use_graph: bool | None = None,
               line_search: str | None = None, mlp_backend: str | None = None, history: int | None = None,
               collision_threads: int | None = None, mlp_precision: str | None = None,
               overlap: bool | None = None, step_threads: int | None = None,
               term_threads: int | None = None, cost_block: int | None = None, lm_only: bool = False,
               core_only: bool = False, solver_kw: dict | None = None) -> Op:
    """A solve of one problem; ``lm_only``: no MPPI and no L-BFGS, only ``--newton-ik-iters`` iterations of the
    Levenberg-Marquardt pose polish (the bare problem, as ``newton.ik`` solves it); ``core_only``: time the
    launches of the solve alone (the CUDA graph's replay on CUDA), without the host checks, the upload and the
    readback, as the ``newton.ik`` row times its step alone; ``solver_kw``: more :class:`Solver` options
    (``--solve-configs``)."""
    import inspect

    from warp_etaik import Solver
    from warp_etaik._src.ik import solver as solver_module
    from warp_etaik.kernels import polish as kpolish

    options = set(inspect.signature(Solver).parameters)  # the Solver's options: its keywords or its config's
    import warp_etaik

    config = getattr(warp_etaik, "SolverConfig", None)  # (trees before SolverConfig: the keywords only)
    if config is not None:
        options |= {f.name for f in dataclasses.fields(config)}
    kw = {} if iters is None else dict(lbfgs_iters=iters)
    if lm_only:
        if not hasattr(kpolish, "POLISH_DAMPING_START"):
            raise Skip("this tree's pose polish is not Levenberg-Marquardt")
        kw.update(mppi_iters=0, lbfgs_iters=0, polish_iters=ctx.args.newton_ik_iters)
    if line_search is not None:
        kw["time_line_search"] = line_search
    if history is not None:
        kw["history"] = history
    if overlap is not None:
        kw["overlap_time_term"] = overlap
    for key in solver_kw or {}:
        if key not in options:
            raise Skip(f"this Solver has no {key} option")
    kw.update(solver_kw or {})
    if use_graph is not None:
        if "use_graph" not in options:
            raise Skip("this Solver has no use_graph option")
        kw["use_graph"] = use_graph
    solver = _solver(ctx, objective, rows, mlp_backend=mlp_backend, mlp_precision=mlp_precision, **kw)
    target, q_start = ctx.target, ctx.q_start
    out = {}

    def solve():
        out["res"] = solver.solve(target, q_start)

    if core_only:
        solve()  # buffers, modules and (on CUDA) the graph's capture
        select = solver_module._SELECT["time" if solver.time_term is not None else "pose"]
        fused = getattr(solver, "_fused", None)
        bufs = fused.buffers(1) if fused is not None else solver._buffers[1]

        def core():
            if fused is not None:
                fused.run(bufs, 0, select)
            else:
                solver._run(bufs, 0, select)

        fn = _with_threads(core, collision=collision_threads, step=step_threads, term=term_threads, block=cost_block)
    else:
        fn = _with_threads(solve, collision=collision_threads, step=step_threads, term=term_threads,
                           block=cost_block)

    def after():
        if core_only:
            solve()
        r = out["res"]
        pose_ok = bool(r.position_error[0] <= solver.position_tolerance and
                       r.rotation_error[0] <= solver.rotation_tolerance)
        mlp_fl, mlp_wb = mlp_counts(ctx.time_model()) if objective == "mlp" else (0, 0)
        mode = (r.info or {}).get("time_line_search", "exact")
        fl, by, fixed = iteration_counts(ctx.system, solver, objective if objective != "pose-only" else "none",
                                         mlp_fl, mlp_wb, mode)
        graph = (r.info or {}).get("graph", "eager")
        fused = ", fused" if (r.info or {}).get("fused") else ""
        return dict(mode=("eager" if graph == "eager" else f"graph (Solver, {graph})") + fused,
                    success=float(r.success[0]), pose_success=float(pose_ok),
                    position_error=float(r.position_error[0]), rotation_error=float(r.rotation_error[0]),
                    lbfgs_iters=solver.lbfgs_iters, mppi_iters=solver.mppi_iters,
                    solver_graph=graph,
                    time_line_search=mode,
                    line_search_trials=len(solver.line_search_scales),
                    iteration_counts=dict(flops_per_row=fl, bytes_per_row=by, fixed_bytes=fixed))

    what = ("solve launches only (graph replay on CUDA), no host work" if core_only
            else "end to end (host checks, upload, solve, readback)")
    if lm_only:
        what += f"; no MPPI, no L-BFGS: {solver.polish_iters} Levenberg-Marquardt polish iterations"
    return Op(fn, graph=None, heavy=True, after=after, note=f"1 problem x {rows} seeds, {what}")


def make_solve_batch(ctx: Ctx, rows: int, objective: str, solver_kw: dict | None = None) -> Op:
    """``--batch-problems`` random reachable problems of ``rows`` seeds each in one ``Solver.solve`` (end to end);
    the throughput is problems / median seconds."""
    solver = _solver(ctx, objective, rows, **(solver_kw or {}))
    s, P = ctx.system, ctx.args.batch_problems
    q_target = s.sample_configurations(P, seed=303)
    q_start = s.sample_configurations(P, seed=404)
    target = s.relative_pose(q_target)
    out = {}

    def fn():
        out["res"] = solver.solve(target, q_start)

    def after():
        r = out["res"]
        return dict(success=float(r.success.mean()), pose_success=float(r.success.mean()), problems=P, seeds=rows,
                    position_error=float(r.position_error.max()), rotation_error=float(r.rotation_error.max()),
                    solver_graph=(r.info or {}).get("graph", "eager"), fused=bool((r.info or {}).get("fused")),
                    time_line_search=(r.info or {}).get("time_line_search"))

    return Op(fn, graph=None, heavy=True, after=after,
              note=f"{P} problems x {rows} seeds in one call, end to end (problems/s = {P} / time)")


def make_newton_ik(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.apps.baselines import NewtonRelativeIK

    s = ctx.system
    ik = NewtonRelativeIK(s, num_seeds=rows, iterations=ctx.args.newton_ik_iters, problems=1, device=ctx.device)
    first = ik.solve(ctx.target, ctx.q_start)  # uploads the inputs step_only() reuses

    def fn():
        ik.step_only()

    def after():
        res = ik.solve(ctx.target, ctx.q_start)
        ok = (res["position_error"] <= 1e-3) & (res["rotation_error"] <= 1e-2) & s.within_limits(res["q"])
        return dict(success=float(ok.mean()), pose_success=float(ok.mean()),
                    position_error=float(res["position_error"][0]), rotation_error=float(res["rotation_error"][0]),
                    first_solve_s=float(first["compute_time"]))

    wp.synchronize_device(ctx.device)
    return Op(fn, graph="warp", heavy=False, after=after,
              note=f"1 problem x {rows} seeds, {ctx.args.newton_ik_iters} LM iterations, analytic Jacobian, "
                   "relative pose + joint limits (no time term, no collision); step only; tolerance 1 mm / 0.01 rad")


def _solve_config(text: str) -> tuple[str, dict]:
    """``--solve-configs`` entry ``NAME:key=value,...`` -> (NAME, Solver options)."""
    from compare_solvers import parse_config  # tools/ beside this script

    return parse_config(text)


def registry(args) -> list[tuple[str, str, Callable, dict, bool]]:
    """(item, implementation, factory, options, is_peer): the one list of what is measured."""
    arm = "tool arm only"
    R = [
        ("fk", "warp_etaik fk_kernel", make_fk, {}, False),
        ("fk", f"warp_etaik fk_kernel, {arm}", make_fk_arm, {}, False),
        ("fk", "newton.eval_fk (B worlds)", make_newton_fk_worlds, {}, True),
        ("fk", "newton batched FK (newton.ik's)", make_newton_fk_batched, {}, True),
        ("fk", f"pytorch_kinematics FK, {arm}", make_pk_fk, {}, True),
        ("jacobian", "warp_etaik residual_jacobian_kernel", make_resjac, {}, False),
        ("jacobian", "warp_etaik fk + residual_jacobian", make_resjac, dict(with_fk=True), False),
        ("jacobian", f"warp_etaik fk + Jacobian, {arm}", make_arm_jac, {}, False),
        ("jacobian", f"pytorch_kinematics jacobian, {arm}", make_pk_jac, {}, True),
        ("collision", "Solver._evaluate, collision weight only", make_evaluate,
         dict(objective="none", collision_only=True), False),
        *[("collision", f"Solver._evaluate, collision weight only, collision_threads={t}", make_evaluate,
           dict(objective="none", collision_only=True, collision_threads=t), False) for t in args.collision_threads],
        *[("collision", f"Solver._evaluate, collision weight only, cost_block_threads={t}", make_evaluate,
           dict(objective="none", collision_only=True, cost_block=t), False) for t in args.cost_block_threads],
        ("cost", "Solver._evaluate, objective=distance", make_evaluate, dict(objective="distance"), False),
        ("cost", "Solver._evaluate, objective=mlp", make_evaluate, dict(objective="mlp"), False),
        ("mlp", "TimeTermMLP value + grad", make_mlp, {}, False),
    ]
    import warp as wp

    cuda = wp.get_device(args.device).is_cuda
    R += [("mlp", f"TimeTermMLP value + grad, backend={b}", make_mlp, dict(backend=b), False)
          for b in args.mlp_backends]
    if cuda:  # the other backend and precisions beside the defaults (torch, tf32)
        R += [("mlp", "TimeTermMLP value + grad, backend=warp", make_mlp, dict(backend="warp"), False)
              for _ in [0] if "warp" not in args.mlp_backends]
        R += [("mlp", f"TimeTermMLP value + grad, backend=torch, precision={p}", make_mlp,
               dict(backend="torch", precision=p), False) for p in ("fp32", "bf16")]
    for obj in args.objectives:
        R.append(("solve", f"Solver.solve, objective={obj}", make_solve, dict(objective=obj, iters=args.lbfgs_iters),
                  False))
        if args.iters_lo > 0:
            R.append(("solve", f"Solver.solve, objective={obj}, lbfgs_iters={args.iters_lo}", make_solve,
                      dict(objective=obj, iters=args.iters_lo), False))
        if obj != "pose-only":
            R.append(("batch", f"Solver.solve, objective={obj}, {args.batch_problems} problems", make_solve_batch,
                      dict(objective=obj), False))
            R += [("batch", f"Solver.solve, objective={obj}, {args.batch_problems} problems, {name}",
                   make_solve_batch, dict(objective=obj, solver_kw=kw), False) for name, kw in args.solve_configs]
        if obj == "pose-only":  # the bare problem as newton.ik solves it: LM alone, same iterations
            lm = f"Solver.solve, objective={obj}, LM polish only ({args.newton_ik_iters} iterations)"
            R += [("solve", lm, make_solve, dict(objective=obj, iters=0, lm_only=True), False),
                  ("solve", f"{lm}, launches only", make_solve, dict(objective=obj, iters=0, lm_only=True,
                                                                      core_only=True), False)]
        if obj == "mlp":
            R += [("solve", f"Solver.solve, objective={obj}, mlp_backend={b}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, mlp_backend=b), False) for b in args.mlp_backends]
        R += [("solve", f"Solver.solve, objective={obj}, step_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, step_threads=t), False) for t in args.step_threads]
        R += [("solve", f"Solver.solve, objective={obj}, term_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, term_threads=t), False)
              for t in args.term_threads if obj in ("mlp", "closed_form")]
        R += [("solve", f"Solver.solve, objective={obj}, step_threads={t}, term_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, step_threads=t, term_threads=t), False)
              for t in sorted(set(args.step_threads) & set(args.term_threads)) if obj in ("mlp", "closed_form")]
        R += [("solve", f"Solver.solve, objective={obj}, cost_block_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, cost_block=t), False) for t in args.cost_block_threads]
        R += [("solve", f"Solver.solve, objective={obj}, cost_block_threads={t}, step_threads={u}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, cost_block=t, step_threads=u), False)
              for t in args.cost_block_threads for u in args.step_threads if u > 1]
        R += [("solve", f"Solver.solve, objective={obj}, {name}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, solver_kw=kw), False) for name, kw in args.solve_configs]
        if args.no_variants:
            continue
        if cuda and not args.no_graph:  # the solver captures its solve on CUDA: also time it without
            R.append(("solve", f"Solver.solve, objective={obj}, use_graph=False", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, use_graph=False), False))
        R += [("solve", f"Solver.solve, objective={obj}, collision_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, collision_threads=t), False)
              for t in args.collision_threads if obj == "distance"]
        if cuda and obj == "mlp":  # "auto" runs "exact" for small solves on CUDA: the other mode beside it
            R += [("solve", f"Solver.solve, objective={obj}, time_line_search={m}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, line_search=m), False) for m in ("values", "exact")]
            if "warp" not in args.mlp_backends:
                R.append(("solve", f"Solver.solve, objective={obj}, mlp_backend=warp", make_solve,
                          dict(objective=obj, iters=args.lbfgs_iters, mlp_backend="warp"), False))
            R += [("solve", f"Solver.solve, objective={obj}, overlap_time_term={o}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, overlap=o), False) for o in (False, True)]
            R.append(("solve", f"Solver.solve, objective={obj}, mlp_precision=bf16", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, mlp_precision="bf16"), False))
            R.append(("solve", f"Solver.solve, objective={obj}, history=20", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, history=20), False))
    R.append(("solve", f"newton.ik LM, {args.newton_ik_iters} iterations", make_newton_ik, {}, True))
    return [r for r in R if r[0] in args.items and (args.peers or not r[4])]


def is_variant(entry) -> bool:
    """A registry entry that times a solve with some option changed (not a default solve, the staged solve it is
    compared with, the LM-only bare solver or a peer)."""
    _, _, factory, kw, _ = entry
    if set(kw.get("solver_kw") or {}) == {"fused"}:
        return False
    return factory is make_solve and bool(set(kw) - {"objective", "iters", "lm_only", "core_only"})


# ----------------------------------------------------------------------------- runner
class Runner:
    def __init__(self, args, info: dict, ceilings: dict):
        self.args, self.info, self.ceilings = args, info, ceilings
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()
        self.stopped = None
        dev = info["device"]
        short = dev.get("nvidia_smi", dev["name"]).split(",")[0]
        v = info["versions"]
        self.tag = f"{short} | warp {v['warp']} newton {v['newton']} torch {v['torch']}"

    def over_budget(self) -> bool:
        if self.args.time_budget and time.perf_counter() - self.t0 > self.args.time_budget:
            if not self.stopped:
                self.stopped = f"time budget {self.args.time_budget:.0f} s exceeded"
                print(f"# {self.stopped}: no more rows", flush=True)
            return True
        return False

    def save(self):
        if not self.args.out:
            return
        os.makedirs(self.args.out, exist_ok=True)
        path = os.path.join(self.args.out, "bench_kernels.json")
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(dict(info=self.info, ceilings=self.ceilings, stopped=self.stopped, rows=self.rows), f, indent=1,
                      default=str)
        os.replace(tmp, path)

    def add(self, row: dict):
        c = self.ceilings
        if row.get("median_ms") is not None and row.get("bytes_per_row") is not None:
            t = row["median_ms"] * 1e-3
            by = row["bytes_per_row"] * row["rows"] + row.get("fixed_bytes", 0.0)
            row["gbytes_per_s"] = by / t * 1e-9
            row["frac_bandwidth"] = by / t / c["copy_bytes_per_s"]
        if row.get("median_ms") is not None and row.get("flops_per_row") is not None:
            t = row["median_ms"] * 1e-3
            fl = row["flops_per_row"] * row["rows"]
            row["gflops"] = fl / t * 1e-9
            row["frac_fp32"] = fl / t / c["fp32_flops"]
        if row.get("median_ms") is not None:
            row["mrows_per_s"] = row["rows"] / (row["median_ms"] * 1e-3) * 1e-6
        self.rows.append(row)
        msg = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items() if k not in ("note",)}
        print(f"[{self.tag}] " + json.dumps(msg, default=str), flush=True)
        self.save()

    def run_op(self, ctx: Ctx, item: str, impl: str, factory, kw: dict, rows: int):
        """Build one operation, time it eagerly and (CUDA, or --cpu-graph) as a captured graph; add its rows."""
        a, dev = self.args, ctx.device
        base = dict(item=item, impl=impl, system=ctx.name, rows=rows, device=self.info["device"]["name"])
        t = time.perf_counter()
        try:
            op = factory(ctx, rows, **kw)
        except Skip as e:
            self.add(dict(base, mode="-", skipped=str(e)))
            return None
        except Exception as e:  # noqa: BLE001 - one failing operation must not end the run
            self.add(dict(base, mode="-", error=f"{type(e).__name__}: {e}"))
            return None
        setup_s = time.perf_counter() - t
        common = dict(base, bytes_per_row=op.bytes_per_row, flops_per_row=op.flops_per_row,
                      fixed_bytes=op.fixed_bytes, note=op.note, setup_s=setup_s, **op.extra)
        reps = a.solve_repeats if op.heavy else a.repeats
        warm = 1 if op.heavy else a.warmup
        min_s = 0.0 if (op.heavy or not dev.is_cuda) else a.min_sample_ms * 1e-3
        out = {}
        try:
            m = measure(op.fn, dev, reps, warm, min_s)
            extra = op.after() if op.after else {}
            mode = extra.pop("mode", "eager")
            out["eager"] = dict(common, mode=mode, **m, **extra)
            self.add(out["eager"])
        except Exception as e:  # noqa: BLE001
            self.add(dict(common, mode="eager", error=f"{type(e).__name__}: {e}"))
            return None
        graph_ok = op.graph == "warp" or (op.graph == "torch" and dev.is_cuda)
        if (dev.is_cuda or a.cpu_graph) and graph_ok and not a.no_graph and not self.over_budget():
            try:
                g = capture_warp(op.fn, dev) if op.graph == "warp" else capture_torch(op.fn, dev)
                m = measure(g, dev, reps, a.warmup, min_s)
                out["graph"] = dict(common, mode=f"graph ({'wp.ScopedCapture' if op.graph == 'warp' else 'torch'})",
                                    **m)
                self.add(out["graph"])
            except Exception as e:  # noqa: BLE001
                self.add(dict(common, mode="graph", error=f"{type(e).__name__}: {e}"))
        del op
        return out

    def iteration_row(self, ctx: Ctx, obj: str, rows: int, hi: dict, lo: dict):
        """One L-BFGS iteration = (solve at L_hi - solve at L_lo) / (L_hi - L_lo)."""
        L_hi, L_lo = hi["lbfgs_iters"], lo["lbfgs_iters"]
        if L_hi == L_lo:
            return
        ms = (hi["median_ms"] - lo["median_ms"]) / (L_hi - L_lo)
        c = hi["iteration_counts"]
        self.add(dict(item="iteration", impl=f"L-BFGS iteration, objective={obj}", system=ctx.name, rows=rows,
                      device=self.info["device"]["name"], mode=f"{hi['mode']}, difference of solves", median_ms=ms,
                      latency_ms=None, bytes_per_row=c["bytes_per_row"], flops_per_row=c["flops_per_row"],
                      fixed_bytes=c["fixed_bytes"],
                      note=f"(solve at {L_hi} - solve at {L_lo} iterations) / {L_hi - L_lo}; "
                           f"{hi['line_search_trials']} line-search trials per row; floor: state that must move"))

    def run(self):
        a = self.args
        for name in a.systems:
            if self.over_budget():
                break
            ctx = Ctx(name, a)
            reg = registry(a)
            # every size's headline rows (kernels, default solves, peers) before any solve variant, so that a
            # run cut short by its time budget still has the whole table of defaults
            for variants in (False, True):
                for rows in a.sizes:
                    self.run_size(ctx, [r for r in reg if is_variant(r) == variants], rows)
        self.save()

    def run_size(self, ctx, reg, rows: int) -> None:
        import warp as wp

        a = self.args
        solves: dict = {}
        for item, impl, factory, kw, _ in reg:
            if self.over_budget():
                break
            if rows not in {"solve": a.solve_sizes, "batch": a.batch_seeds}.get(item, a.kernel_sizes):
                continue
            out = self.run_op(ctx, item, impl, factory, kw, rows)
            if (factory is make_solve and set(kw) == {"objective", "iters"} and out and "eager" in out
                    and "median_ms" in out["eager"]):  # the plain solves, not their variants
                solves[(kw["objective"], kw["iters"])] = out["eager"]
            gc.collect()
            if ctx.device.is_cuda:
                import torch

                torch.cuda.empty_cache()
        for obj in a.objectives:
            hi, lo = solves.get((obj, a.lbfgs_iters)), solves.get((obj, a.iters_lo))
            if hi and lo:
                self.iteration_row(ctx, obj, rows, hi, lo)
        gc.collect()
        wp.synchronize_device(ctx.device)


# ----------------------------------------------------------------------------- table
def _fmt(v, f):
    return "-" if v is None else format(v, f)


def table(rows: list[dict], info: dict, ceilings: dict) -> str:
    v = info["versions"]
    dev = info["device"]
    head = (f"Device: {dev.get('nvidia_smi', dev['name'])}; driver {dev.get('driver', '-')}; warp {v['warp']}, "
            f"newton {v['newton']}, torch {v['torch']} (CUDA {v['torch_cuda']}), pytorch_kinematics "
            f"{v['pytorch_kinematics']}; {info['date']}.\n"
            f"Ceilings: copy {ceilings['copy_bytes_per_s'] * 1e-9:.0f} GB/s, fp32 "
            f"{ceilings['fp32_flops'] * 1e-12:.2f} TFLOP/s"
            + (f", tf32 {ceilings['tf32_flops'] * 1e-12:.0f} TFLOP/s" if ceilings.get("tf32_flops") else "")
            + f" ({ceilings['how']}).\n")
    hdr = ("item", "implementation", "system", "rows", "mode", "median ms", "latency ms", "M rows/s",
           "GB/s (% BW)", "GFLOP/s (% fp32)", "notes")
    out = [head, "| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in rows:
        if "median_ms" not in r:
            why = r.get("skipped") or r.get("error", "")
            out.append(f"| {r['item']} | {r['impl']} | {r['system']} | {r['rows']} | {r.get('mode', '-')} | - | - | - "
                       f"| - | - | {'skipped' if r.get('skipped') else 'error'}: {why[:160]} |")
            continue
        bw = "-" if r.get("gbytes_per_s") is None else f"{r['gbytes_per_s']:.1f} ({100 * r['frac_bandwidth']:.2g}%)"
        fl = "-" if r.get("gflops") is None else f"{r['gflops']:.1f} ({100 * r['frac_fp32']:.2g}%)"
        notes = []
        if r["item"] == "batch" and r.get("problems"):
            notes.append(f"{1e3 * r['problems'] / r['median_ms']:.0f} problems/s")
        if "success" in r:
            notes.append(f"success {100 * r['success']:.0f}% (pose {100 * r['pose_success']:.0f}%)")
        if r.get("solver_graph"):
            notes.append(f"solver graph: {r['solver_graph']}, time line search {r.get('time_line_search')}")
        if r.get("tcp_check_m") is not None:
            notes.append(f"TCP vs ours {r['tcp_check_m']:.1e} m")
        notes.append(r.get("note", ""))
        out.append(f"| {r['item']} | {r['impl']} | {r['system']} | {r['rows']} | {r['mode']} | {r['median_ms']:.4g} | "
                   f"{_fmt(r.get('latency_ms'), '.4g')} | {_fmt(r.get('mrows_per_s'), '.3g')} | {bw} | {fl} | "
                   f"{'; '.join(n for n in notes if n)} |")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="Warp device: cpu or cuda:0 (default: Warp's default)")
    p.add_argument("--systems", nargs="*", default=["ur5_iiwa"])
    p.add_argument("--sizes", nargs="*", type=int, default=ALL_SIZES, help="rows (seeds of one problem for solves)")
    p.add_argument("--solve-sizes", nargs="*", type=int, default=None, help="sizes for the solves (default: --sizes)")
    p.add_argument("--items", nargs="*", default=list(ITEMS), choices=ITEMS)
    p.add_argument("--no-peers", dest="peers", action="store_false", help="skip newton and pytorch_kinematics")
    p.add_argument("--objectives", nargs="*", default=["distance", "mlp", "pose-only"],
                   help="solve objectives: distance, closed_form, mlp, pose-only (no time term, no collision cost)")
    p.add_argument("--lbfgs-iters", type=int, default=None,
                   help="L-BFGS iterations of the full solve (default: the Solver's, 35 for time objectives, else 100)")
    p.add_argument("--iters-lo", type=int, default=20,
                   help="second solve's iterations, for the per-iteration time (0: no second solve)")
    p.add_argument("--batch-problems", type=int, default=1000, help="problems of the batch item's solves")
    p.add_argument("--batch-seeds", nargs="*", type=int, default=[32], help="seeds a problem in the batch item")
    p.add_argument("--newton-ik-iters", type=int, default=16)
    p.add_argument("--no-variants", action="store_true",
                   help="solves: only the default solver at --lbfgs-iters and --iters-lo (no option variants)")
    p.add_argument("--collision-threads", nargs="*", type=int, default=[],
                   help="also time the collision cost and the distance solve with these threads per row")
    p.add_argument("--step-threads", nargs="*", type=int, default=[],
                   help="also time every solve with the L-BFGS step at these threads per row (1: one thread, 32: "
                        "a block a row; also with --no-variants)")
    p.add_argument("--term-threads", nargs="*", type=int, default=[],
                   help="also time the MLP and closed-form solves with the smooth time at these threads per row "
                        "(with --step-threads, also both at once; also with --no-variants)")
    p.add_argument("--cost-block-threads", nargs="*", type=int, default=[],
                   help="also time the collision cost and every solve with the cost evaluation as one launch, a "
                        "block of this many threads a row (with --step-threads > 1, also both; also with "
                        "--no-variants)")
    p.add_argument("--mlp-backends", nargs="*", default=[], choices=["warp", "tile"],
                   help="also time the MLP call and the MLP solve with these TimeTermMLP backends (also with "
                        "--no-variants)")
    p.add_argument("--solve-configs", nargs="*", default=[], type=_solve_config, metavar="NAME:key=value,...",
                   help="also time every solve with these Solver options (Python literals, as in "
                        "tools/compare_solvers.py; also with --no-variants)")
    p.add_argument("--newton-worlds-max", type=int, default=20000,
                   help="largest B for newton.eval_fk on a B-world model (its host build takes ~0.2 ms a world)")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--solve-repeats", type=int, default=5)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--min-sample-ms", type=float, default=2.0, help="CUDA: back-to-back calls per sample")
    p.add_argument("--no-graph", action="store_true")
    p.add_argument("--cpu-graph", action="store_true", help="CPU device: also replay the Warp launches as a graph")
    p.add_argument("--pk-graph", action="store_true", help="CUDA: also try torch.cuda.graph on pytorch_kinematics")
    p.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads (CPU MLP and peers)")
    p.add_argument("--time-budget", type=float, default=None, help="seconds; stop adding rows after this")
    p.add_argument("--out", default=os.environ.get("OUT"))
    args = p.parse_args(argv)
    args.kernel_sizes = args.sizes
    args.solve_sizes = args.sizes if args.solve_sizes is None else args.solve_sizes
    # in the order given (a --time-budget cuts the last ones), each once
    args.sizes = list(dict.fromkeys([*args.sizes, *(args.solve_sizes if "solve" in args.items else ()),
                                     *(args.batch_seeds if "batch" in args.items else ())]))

    import torch
    import warp as wp

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(args.device)
    info = dict(device=device_info(dev), versions=versions(), date=time.strftime("%Y-%m-%d %H:%M"),
                command="python tools/bench_kernels.py " + " ".join(sys.argv[1:] if argv is None else argv),
                sizes=args.kernel_sizes, solve_sizes=args.solve_sizes, systems=args.systems, repeats=args.repeats,
                solve_repeats=args.solve_repeats, warmup=args.warmup, torch_threads=torch.get_num_threads(),
                lbfgs_iters=args.lbfgs_iters, iters_lo=args.iters_lo, newton_ik_iters=args.newton_ik_iters)
    print(json.dumps(info), flush=True)
    ceilings = measure_ceilings(dev, wp.device_to_torch(dev))
    print(json.dumps(dict(ceilings=ceilings)), flush=True)
    runner = Runner(args, info, ceilings)
    runner.save()
    runner.run()
    print("\n" + table(runner.rows, info, ceilings), flush=True)
    return runner.rows


if __name__ == "__main__":
    main()
