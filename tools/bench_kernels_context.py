"""What every measured operation of ``tools/bench_kernels.py`` is built from.

``Ctx``: one system on one device with its lazily built shared pieces (time model, Newton scene, one-arm
chain, pytorch-kinematics chains); ``Skip``: an operation that cannot run here; ``Op``: a measured operation
(the zero-argument callable, its graph mode and its counts); the threads-per-row policy overrides
(``POLICIES``, ``fixed_threads``); ``_solver``: the ``Solver`` of a named objective.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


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


# ----------------------------------------------------------------------------- measured operations
# Every factory takes (ctx, rows, **options), allocates its device arrays once and returns an Op whose
# ``fn`` is a zero-argument callable doing only the measured work. Re-point these when the solver's
# kernels change; the runner (tools/bench_kernels.py) does not know what they launch.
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


# ----------------------------------------------------------------------------- threads per row, solvers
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
