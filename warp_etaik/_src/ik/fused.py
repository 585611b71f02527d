"""The fused solve: every per-seed stage of :class:`warp_etaik.Solver` in one kernel launch (``kernels/solve.py``).

:class:`FusedSolve` owns what the kernel reads (the kinematic and sphere tables, the time network's weights in the
kernel's layouts and precision) and, per problem count, the device buffers of a solve. A solve is five launches:
the starts' exact minimum distances (checked after the solve), the fused kernel (seeding, MPPI, L-BFGS, polish,
the refinement, final evaluation), and the selection (``kernels/select.py``: seed metrics, best seed, one gathered
row a problem). When the refinement runs on each problem's best rows only (``Solver(refine_seeds=...)``), the
fused kernel stops before it; the rows are picked and gathered (``kernels/subset.py``), the same kernel refines
them as a smaller solve, and their results are scattered back: four launches more. With the pruning
(``Solver(prune_seeds=...)``) the first launch stops after the first ``prune_iters`` L-BFGS iterations; each
problem's lowest-cost rows are picked and gathered (``kernels/subset.py``, two launches) and a second launch of the
same kernel runs the rest of the solve on them, which then refines and selects as above.
On CUDA they are captured once per problem count and replayed as a Warp graph.

How the seeds are split over the card (:func:`schedule`) changes only the order in which the same per-seed
arithmetic runs, so the answers do not depend on it, nor on the other problems of a batch (the MPPI noise is
keyed by each seed's index within its problem).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from ...kernels import block_rows
from ...kernels import select as ksel
from ...kernels import solve as ksolve
from ...kernels import step_lanes as kstep
from ...kernels import subset as ksub
from ...kernels.mlp_block import padded_inputs, row_length, rows_copyable, shared_bytes, weight_table
from ...kernels.polish import POLISH_DAMPING, POLISH_DAMPING_FACTOR, POLISH_DAMPING_START, POLISH_MAX_STEP
from ...kernels.time import DEFAULT_EPS, DEFAULT_TEMPERATURE
from ..core.errors import InputError
from .buffers import StartCheck
from .config import REFINE_DISTINCT
from .costs import params_from_weights

__all__ = ["FusedSolve", "Schedule", "fused_time_kind", "local_rows", "mlp_precision", "network_key", "schedule",
           "shared_limit", "step_lanes"]

#: Threads a block on CUDA: with the time network (its tile products and their shared memory, one block an SM) ...
BLOCK_MLP = 256
#: ... and without it, whatever the seeds: 256, the most that launch with the kernel's 255 registers a thread (512
#: do not launch). Against 128 (closed form, `ur5_iiwa`, one problem, H200; BENCHMARKS.md, "Fused solve") the
#: per-row items (the sphere pairs, the pose items, MPPI's particles) spread over twice the threads: 1 seed 3.99
#: against 4.37 ms, 32 seeds 4.53 against 5.28, 2,000 12.65 against 18.47, 20,000 112.6 against 174.7.
BLOCK_PLAIN = 256
#: Rows (M) of the network's tile products (16: with 32 the tiles of a 256-wide network in half precision need
#: 254,496 bytes of shared memory a block, more than an H100's 232,448), and the weight rows (TK) a chunk of the
#: weight stream holds (the block's buffer holds two: one multiplied while the next is copied) at most for half
#: precision (half a 256-wide layer: 66 KiB with its row padding) and for single precision (33 KiB), fewer where
#: the block's tiles would not fit the device (:func:`network_key`); on the CPU (a 256 KiB tile arena) 64 rows.
MLP_ROWS = 16
MLP_CHUNK_HALF = 128
MLP_CHUNK_SINGLE = 32
MLP_CHUNK_CPU = 64
#: Rows a block stages at once without the network (MPPI particles are evaluated in chunks of at most this many).
PLAIN_STAGE_ROWS = 64
#: With ``FusedSolve(shared_rows=True)``: rows of a block's cost transforms, centres and sums kept in shared memory
#: (``kernels.block_rows``; evaluations of more rows use the global scratch): without the network 32 (65 KB a block
#: for `ur5_iiwa`, two blocks an SM), with it :data:`MLP_ROWS` where they fit beside the network's tiles; then the
#: work item's L-BFGS histories where they fit (:func:`local_rows`).
PLAIN_LOCAL_ROWS = 32
#: The oldest Warp whose CUDA build of the fused network kernel has been seen to give the staged solve's answers
#: (an H200; BENCHMARKS.md, "Fused solve"). With Warp 1.19.0 the kernel faulted on an H100 (an illegal memory
#: access), so the network's fused path refuses older versions on CUDA.
CUDA_NETWORK_MIN_WARP = (1, 20, 1)
#: Blocks an SM takes without the network, each taking work items in turn. An item holds ``ceil(rows / SMs)``
#: seeds (at most what ``PLAIN_STAGE_ROWS`` staged rows hold): at most one item an SM until the items are full. A
#: block's seeds share its per-block chains (a seed's step, its time term, the FK chain products run a thread a row,
#: in parallel over the item's rows). Measured (closed form, `ur5_iiwa`, one problem, H100; BENCHMARKS.md, "Fused
#: solve"): 2,000 seeds in 25.1 ms with items of 16 seeds on 125 blocks against 41.2 ms with 4 seeds on 500 (the
#: earlier rule: items small enough for 4 blocks an SM) and 78-144 ms with 2 or 1; 20,000 seeds (items of 32) in 164
#: ms on 2 blocks an SM against 175 on 4 and 183 on 1 (blocks of 128 threads; one block of 256 fits an SM, so with
#: them 2 blocks an SM run as two waves). Sizes between 132 and 2,000 rows were not timed.
PLAIN_BLOCKS_PER_SM = 2


def step_lanes(dof: int, *, cuda: bool) -> int:
    """Threads a seed's L-BFGS step takes in the fused kernel (``kernels.step_lanes``): a half warp on CUDA for at
    most 16 joints, else (and on the CPU, whose blocks are one thread) one."""
    return kstep.CUDA_LANES if cuda and dof <= kstep.CUDA_LANES else 1


def fused_time_kind(time_term) -> int | None:
    """``kernels.solve.TIME_*`` of a time term the fused kernel computes itself, or None (a custom term)."""
    from ..time.mlp_term import TimeTermMLP
    from ..time.time_terms import TimeTermClosedForm, TimeTermDistance

    if time_term is None:
        return ksolve.TIME_NONE
    if type(time_term) is TimeTermDistance and not time_term.options:
        return ksolve.TIME_DISTANCE
    if type(time_term) is TimeTermClosedForm:
        return ksolve.TIME_CLOSED_FORM
    if type(time_term) is TimeTermMLP:
        return ksolve.TIME_MLP
    return None


@dataclass(frozen=True)
class Schedule:
    """How a solve's rows are split: ``group`` seeds a work item, ``blocks`` launched, ``scratch_rows`` a block,
    ``block_dim`` threads a block (on the CPU every block runs as one thread)."""

    group: int
    items: int
    blocks: int
    scratch_rows: int
    block_dim: int


def schedule(rows: int, *, trials: int, particles: int, linear: bool, mlp: bool, device) -> Schedule:
    """Work items and blocks for ``rows`` seed rows.

    With the network, a work item's trials (or, with the linear line search, its accepted points) fill one tile
    product of :data:`MLP_ROWS` rows at most, and on CUDA the items are made smaller until every SM has one
    (few seeds: one seed an SM); one block an SM runs (its shared memory), taking items in turn. Without the
    network an item holds ``ceil(rows / SMs)`` seeds, at most what :data:`PLAIN_STAGE_ROWS` staged rows hold (at
    most one item an SM until the items are full), and :data:`PLAIN_BLOCKS_PER_SM` blocks share an SM. The CPU
    runs one block over all items.
    """
    dev = wp.get_device(device)
    cuda = dev.is_cuda
    sms = int(getattr(dev, "sm_count", 0) or 1) if cuda else 1
    if mlp:
        g_max = MLP_ROWS if linear else max(1, MLP_ROWS // trials)
        slots = sms
    else:
        g_max = max(1, PLAIN_STAGE_ROWS // trials)
        slots = sms * PLAIN_BLOCKS_PER_SM
    group = min(g_max, max(1, math.ceil(rows / sms))) if cuda else g_max
    group = max(1, min(group, rows))
    items = math.ceil(rows / group)
    blocks = min(items, slots) if cuda else 1
    stage = group * trials
    if mlp:
        scratch = max(MLP_ROWS, -(-stage // MLP_ROWS) * MLP_ROWS)
    else:
        scratch = max(stage, min(group * particles, PLAIN_STAGE_ROWS))
    block_dim = (BLOCK_MLP if mlp else BLOCK_PLAIN) if cuda else 1
    if cuda and block_dim % 32:  # a seed's step lanes are an aligned half warp (kernels.step_lanes)
        raise ValueError(f"the fused kernel's threads a block must be a multiple of 32 on CUDA, got {block_dim}")
    return Schedule(group, items, blocks, scratch, block_dim)


#: Shared memory a block may use on CUDA [bytes] (the opt-in maximum of the CUDA programming guide), by compute
#: capability; other capabilities get :data:`SHARED_DEFAULT`.
SHARED_LIMITS = {70: 98_304, 75: 65_536, 80: 166_912, 86: 101_376, 87: 166_912, 89: 101_376, 90: 232_448,
                 100: 232_448, 103: 232_448, 120: 101_376}
SHARED_DEFAULT = 101_376


def shared_limit(device) -> int:
    """The shared memory a block may use on ``device`` [bytes] (:data:`SHARED_LIMITS`)."""
    return SHARED_LIMITS.get(int(getattr(wp.get_device(device), "arch", 0) or 0), SHARED_DEFAULT)


def network_key(model, *, cuda: bool, precision: str, shared: int | None = None) -> tuple:
    """The ``mlp`` argument of :func:`kernels.solve.solve_kernel` for a :class:`~warp_etaik.TimeModel` on a CUDA
    device or the CPU at ``precision`` (:func:`mlp_precision`): its joints, width, activation, the tile rows, the
    weight chunk, the weight dtype and TF32. On CUDA the weight chunk is halved until the block's tiles
    (``kernels.mlp_block.shared_bytes``) fit ``shared`` bytes (default: an sm_90 block's 232,448).

    Raises:
        InputError: even a 16-row chunk does not fit (use ``Solver(fused=False)`` on that device).
    """
    dtype = wp.float16 if precision == "fp16" else wp.float32
    W = int(model.width)
    n_in = 6 * int(model.dof)
    if not rows_copyable(n_in, W, dtype):
        raise InputError(f"the fused solve's network needs rows of whole 16-byte pieces: width {W} with {n_in} inputs "
                         f"gives rows of {row_length(n_in, W)} elements in {precision}: use Solver(fused=False)")
    if cuda:
        chunk = MLP_CHUNK_HALF if dtype is wp.float16 else MLP_CHUNK_SINGLE
    else:
        chunk = MLP_CHUNK_CPU
    chunk = min(chunk, W)
    while W % chunk:
        chunk //= 2
    if cuda:
        limit = SHARED_LIMITS[90] if shared is None else int(shared)
        while chunk > 16 and W % (chunk // 2) == 0 and shared_bytes(MLP_ROWS, W, chunk, dtype, n_in=n_in) > limit:
            chunk //= 2
        need = shared_bytes(MLP_ROWS, W, chunk, dtype, n_in=n_in)
        if need > limit:
            raise InputError(f"the fused solve's network tiles (width {W}, {precision}) need {need} bytes of shared "
                             f"memory a block, more than this device's {limit}: use Solver(fused=False)")
    return (int(model.dof), W, model.activation, MLP_ROWS, chunk, dtype, precision == "tf32")


def local_rows(system, net_key: tuple | None, *, cuda: bool, shared: int | None = None, history: int = 6,
               trials: int = 4) -> tuple | None:
    """The ``local`` argument of :func:`kernels.solve.solve_kernel` for ``system``: ``(rows, bodies, spheres, seeds,
    history)``. ``rows``: the cost's rows in shared memory, :data:`PLAIN_LOCAL_ROWS` (with the network of ``net_key``,
    :data:`MLP_ROWS`), halved until they fit the ``shared`` bytes a CUDA block may use (default an sm_90 block's)
    beside the network's tiles and the kernel's static shared memory (:func:`static_shared`); ``seeds``: the L-BFGS
    histories of ``history`` pairs in shared memory, as many as a work item holds with ``trials`` line-search trials
    (:func:`schedule`'s largest item), halved until they fit beside the rows (0: none). None where neither fits."""
    bodies, spheres, dof = len(system.body_names), int(system.num_spheres), int(system.dof)
    if net_key is None:
        rows, staged, block_dim, network = PLAIN_LOCAL_ROWS, PLAIN_STAGE_ROWS, BLOCK_PLAIN, 0
    else:
        _, W, _, M, chunk, dtype, _ = net_key
        rows, staged, block_dim = MLP_ROWS, MLP_ROWS, BLOCK_MLP
        network = shared_bytes(M, W, chunk, dtype, n_in=6 * int(net_key[0]))
    seeds = max(1, staged // max(int(trials), 1))
    if cuda:
        spare = (SHARED_LIMITS[90] if shared is None else int(shared)) - static_shared(block_dim) - network
    else:
        spare = CPU_SHARED - network
    while rows > 0 and block_rows.row_bytes(rows, bodies, spheres) > spare:
        rows //= 2
    spare -= block_rows.row_bytes(rows, bodies, spheres)
    while seeds > 0 and block_rows.history_bytes(seeds, history, dof) > spare:
        seeds //= 2
    if rows == 0 and seeds == 0:
        return None
    return (rows, bodies, spheres, seeds, int(history))


def static_shared(block_dim: int) -> int:
    """Bytes of a CUDA block's shared memory the fused kernel declares statically (beside its tiles' dynamic shared
    memory), with room to spare: Warp's per-thread tile offsets (4 bytes a thread) and its reductions' scratch. The
    sm_90 cubins of the kernel hold 1,536 bytes at 128 threads and 2,144 at 256 (the network's), whatever the
    tiles; this allows ``4 * block_dim + 2,048``."""
    return 4 * int(block_dim) + 2_048


#: The shared tiles' arena of Warp's CPU device [bytes].
CPU_SHARED = 256 * 1024


def warp_version() -> tuple[int, ...]:
    """The installed Warp's version as integers (``(1, 20, 1)``)."""
    return tuple(int(p) for p in re.findall(r"\d+", wp.config.version)[:3])


class _Net:
    """The time network's tables in the kernel's layouts (``kernels.mlp_block``), on the device."""

    def __init__(self, term, system, device, precision: str):
        import torch

        if device.is_cuda and warp_version() < CUDA_NETWORK_MIN_WARP:
            need = ".".join(map(str, CUDA_NETWORK_MIN_WARP))
            raise InputError(f"the fused solve's time network on CUDA needs Warp {need} or newer (this is "
                             f"{wp.config.version}; with 1.19.0 its kernel faulted with an illegal memory access): "
                             "use Solver(fused=False), the default on CUDA, or upgrade warp-lang")
        model = term.model
        model.check_system(system)
        self.model = model
        self.dtype = wp.float16 if precision == "fp16" else wp.float32
        self.tf32 = precision == "tf32"
        W, depth, dof = int(model.width), int(model.depth), int(model.dof)
        kin = padded_inputs(6 * dof)
        self.key = network_key(model, cuda=device.is_cuda, precision=precision, shared=shared_limit(device))
        self.depth = depth
        f = lambda t: t.detach().to("cpu", torch.float64).numpy()  # noqa: E731
        with torch.no_grad():
            lin0 = model.inp[0]
            hidden = [layer.linear for layer in model.hidden]
            wf0 = np.zeros((kin, W))
            wf0[: 6 * dof] = f(lin0.weight).T
            n = max(len(hidden), 1)
            wfh = np.zeros((n * W, W))
            wbh = np.zeros((n * W, W))
            for i, lin in enumerate(hidden):
                wfh[i * W:(i + 1) * W] = f(lin.weight).T
            for i, lin in enumerate(reversed(hidden)):
                wbh[i * W:(i + 1) * W] = f(lin.weight)
            w0 = np.zeros((W, kin))
            w0[:, : 6 * dof] = f(lin0.weight)
            bias = np.stack([f(lin0.bias)] + [f(lin.bias) for lin in hidden])
            lo, span = model._in_scale()
            self.b_out = float(model.out.bias.reshape(()))
            self.t_lo = float(model.t_lo)
            self.t_span = float(torch.clamp(model.t_hi - model.t_lo, min=1e-9))
            w_out = f(model.out.weight).reshape(1, W)
            inv_span = 1.0 / f(span)
            lo = f(lo)
            vmax, amax = f(model.vmax), f(model.amax)
        np_dtype = np.float16 if self.dtype is wp.float16 else np.float32
        wt = lambda a: wp.array(np.ascontiguousarray(a, dtype=np_dtype), dtype=self.dtype, device=device)  # noqa: E731
        f32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.float32, device=device)  # noqa: E731
        self.wf0, self.wfh, self.wbh, self.w0 = (wt(weight_table(a, 6 * dof, W)) for a in (wf0, wfh, wbh, w0))
        self.bias, self.w_out = f32(bias), f32(w_out)
        self.lo, self.inv_span, self.vmax, self.amax = f32(lo), f32(inv_span), f32(vmax), f32(amax)
        self.n_res = depth - 1
        self.base = int(model.base == "closed_form")
        self.width = W


class FusedSolve:
    """The fused solve path of a :class:`warp_etaik.Solver` (built by the solver; see the module docstring).

    ``profile=True`` builds the kernel's profiling variant (each block's cycles a stage in the scratch's ``prof``,
    ``kernels.solve.PROFILE_STAGES``; ``tools/profile_fused.py``), which gives the same answers.
    ``shared_rows=True`` keeps a block's cost rows and its work items' L-BFGS histories in shared tiles
    (``kernels.block_rows``, sized by :func:`local_rows`): the same answers (bit for bit on the CPU), but no faster
    (closed form, `ur5_iiwa`, H100: 1.5% slower at 20 seeds, 6% at 2,000; the CPU level; BENCHMARKS.md, "Fused
    solve"), so off; ``tools/bench_block_rows.py`` times both.
    """

    def __init__(self, solver, time_kind: int, *, profile: bool = False, shared_rows: bool = False):
        self.solver = solver
        s, sysm, dev = solver, solver.system, solver.device
        self.device = dev
        self.time_kind = int(time_kind)
        self.net = None
        if self.time_kind == ksolve.TIME_MLP:
            self.net = _Net(s.time_term, sysm, dev, mlp_precision(s.time_term, cuda=dev.is_cuda))
        self.profile = bool(profile)
        self.shared_rows = bool(shared_rows)
        self.local = self._local_rows(self.net.key if self.net else None, cuda=dev.is_cuda,
                                      shared=shared_limit(dev) if dev.is_cuda else None)
        self.kernel, self.Mlp = ksolve.solve_kernel(dof=sysm.dof, mlp=self.net.key if self.net else None,
                                                    profile=self.profile, local=self.local,
                                                    lanes=step_lanes(sysm.dof, cuda=dev.is_cuda))
        self._buffers: dict[tuple, _FusedBuffers] = {}
        self.graphs: dict = {}

    def _local_rows(self, net_key: tuple | None, *, cuda: bool, shared: int | None = None) -> tuple | None:
        """:func:`local_rows` for this solver's system, history and line-search trials (None without
        ``shared_rows``)."""
        if not self.shared_rows:
            return None
        s = self.solver
        return local_rows(s.system, net_key, cuda=cuda, shared=shared, history=s.history,
                          trials=len(s.line_search_scales))

    def cuda_kernels(self) -> list[tuple]:
        """``[(kernel, block_dim)]``: the fused kernel as this solve launches it on a CUDA device (the network's
        variant at :func:`mlp_precision`'s CUDA precision, sized for an sm_90 block's shared memory), whatever
        the solver's own device: what ``tools/precompile_cuda.py`` compiles ahead of a GPU run from the CPU."""
        s = self.solver
        if self.net is None:
            kernel, _ = ksolve.solve_kernel(dof=s.system.dof, profile=self.profile,
                                            local=self._local_rows(None, cuda=True),
                                            lanes=step_lanes(s.system.dof, cuda=True))
            return [(kernel, BLOCK_PLAIN)]
        key = network_key(self.net.model, cuda=True, precision=mlp_precision(s.time_term, cuda=True))
        kernel, _ = ksolve.solve_kernel(dof=s.system.dof, mlp=key, profile=self.profile,
                                        local=self._local_rows(key, cuda=True),
                                        lanes=step_lanes(s.system.dof, cuda=True))
        return [(kernel, BLOCK_MLP)]

    def line_search(self, seeds: int) -> int:
        mode = self.solver.line_search_for(seeds)
        return {"exact": ksolve.SEARCH_EXACT, "values": ksolve.SEARCH_VALUES, "linear": ksolve.SEARCH_LINEAR}[mode]

    def buffers(self, problems: int) -> _FusedBuffers:
        bufs = self._buffers.get(problems)
        if bufs is None:
            bufs = self._buffers[problems] = _FusedBuffers(self, problems)
        return bufs

    def launch(self, bufs: _FusedBuffers, mode: int, select: int) -> None:
        """Every launch of a solve after its inputs are uploaded (no host synchronisation)."""
        s, dev = self.solver, self.device
        chain, sph, lower, upper = s.system.device_tables(dev)
        split = dev.is_cuda
        groups = sph.groups_split if split else sph.groups
        world = sph.world_groups_split if split else sph.world_groups
        bufs.start_check.launch(bufs.q_start)
        params = params_from_weights(s.weights, mode=mode, margin=s.system.collision_margin)
        params_mppi = params_from_weights(s.weights, mode=mode, limit_activation=0.05,
                                          margin=s.system.collision_margin)
        arm_split = chain.num_ref_dof if mode != 0 else 0
        tables = (chain, sph, groups, world, params, params_mppi, int(mode))
        self._kernel(bufs, tables, arm_split)
        kept = bufs.pruned
        if kept is not None:  # each problem's best prune_seeds rows finish the solve
            ksub.keep_lowest_and_gather(bufs.state.cost, bufs.state.q, s.prune_mask, bufs.seeds, kept.seeds,
                                        bufs.kept_rows, kept.state.q, dev)
            self._kernel(kept, tables, arm_split)
            bufs = kept
        self._finish(bufs, tables, arm_split, select)

    def _kernel(self, bufs: _FusedBuffers, tables: tuple, arm_split: int) -> None:
        """One launch of the fused kernel on ``bufs`` (its stages: ``bufs.params.stages``)."""
        bufs.params.arm_split = arm_split
        bufs.state.iterations.zero_()
        wp.launch_tiled(self.kernel, dim=[bufs.schedule.blocks], block_dim=bufs.schedule.block_dim,
                        inputs=[*tables, bufs.params, bufs.problems_struct, bufs.net_struct],
                        outputs=[bufs.state, bufs.scratch], device=self.device)

    def _finish(self, bufs: _FusedBuffers, tables: tuple, arm_split: int, select: int) -> None:
        """The refinement of each problem's best rows (``refine_seeds``) and the selection."""
        s, dev = self.solver, self.device
        st = bufs.state
        S = bufs.seeds
        sub = bufs.refine
        if sub is not None:  # the refinement of each problem's best distinct rows
            ksub.pick_and_gather(st.cost, st.q, S, sub.seeds, REFINE_DISTINCT, bufs.flag, bufs.picked, sub.state.q,
                                 dev)
            self._kernel(sub, tables, arm_split)
            ksub.scatter_rows(bufs.picked, sub.state.q, sub.state, st.q, st, dev)
        wp.launch(ksel.select_kernel, dim=bufs.chunk_best.shape,
                  inputs=[st.pos_err, st.rot_err, st.min_dist, st.cost, st.time_value, S, bufs.chunk,
                          s.position_tolerance, s.rotation_tolerance, select],
                  outputs=[bufs.success, bufs.metric, bufs.chunk_best], device=dev)
        wp.launch(ksel.select_finish_kernel, dim=bufs.problems, inputs=[bufs.metric, bufs.chunk_best],
                  outputs=[bufs.best], device=dev)
        wp.launch(ksel.gather_best_kernel, dim=bufs.gathered.shape,
                  inputs=[bufs.best, st.q, bufs.success, st.pos_err, st.rot_err, st.min_dist, st.cost, st.terms,
                          st.time_value, bufs.metric, bufs.start_check.min_dist, st.iterations, 0],
                  outputs=[bufs.gathered], device=dev)

    def run(self, bufs: _FusedBuffers, mode: int, select: int) -> None:
        """:meth:`launch`, captured once per (problems, mode, select) on CUDA and replayed."""
        if not self.solver.use_graph:
            self.launch(bufs, mode, select)
            return
        key = (bufs.problems, mode, select)
        graph = self.graphs.get(key)
        if graph is None:
            self.launch(bufs, mode, select)  # loads the modules outside the capture
            with wp.ScopedCapture(device=self.device) as cap:
                self.launch(bufs, mode, select)
            graph = self.graphs[key] = cap.graph
            return
        wp.capture_launch(graph)


def mlp_precision(term, *, cuda: bool) -> str:
    """The fused network's precision: ``"fp32"`` on the CPU (``cuda`` False); on CUDA ``"fp16"`` (half inputs,
    float32 accumulation) for the term's ``"auto"``, else its ``"fp32"``, ``"tf32"`` (``"bf16"`` is computed in half
    precision)."""
    if not cuda:
        return "fp32"
    p = getattr(term, "precision", "auto")
    return {"auto": "fp16", "bf16": "fp16", "fp16": "fp16"}.get(p, p)


class _FusedBuffers:
    """Device buffers of a fused solve of ``problems`` problems (see ``kernels.solve``'s structs).

    ``parent``: the buffers of the refinement's rows (``Solver(refine_seeds=...)``), ``refine_seeds`` rows a
    problem, the parent's problem tables (targets, starts, seeds, limits), the refinement alone, without the start
    check and the selection, which the parent runs; ``refine`` holds them (``None`` when the
    refinement runs on every row in the one kernel), ``picked`` their rows in the parent, ``flag`` the picking's
    scratch. ``pruned_from``: the buffers of the rows the pruning (``Solver(prune_seeds=...)``) keeps of that solve,
    ``prune_seeds`` rows a problem, which run the rest of the solve and select (the start check stays with that
    solve); ``pruned`` holds them, ``kept_rows`` their rows there.
    """

    def __init__(self, fused: FusedSolve, problems: int, *, parent: _FusedBuffers | None = None,
                 pruned_from: _FusedBuffers | None = None):
        s, dev, sysm = fused.solver, fused.device, fused.solver.system
        sub = parent is not None
        share = parent if sub else pruned_from
        prune = s.prune and share is None  # these rows are pruned after the first prune_iters iterations
        S = s.refine_seeds if sub else (s.prune_seeds if pruned_from is not None else s.num_seeds)
        dof, K, N, m = sysm.dof, len(s.line_search_scales), s.mppi_particles, s.history
        mppi_iters = 0 if share is not None else s.mppi_iters
        R = problems * S
        self.problems, self.rows, self.seeds = problems, R, S
        self.rows_per_problem = S
        search = fused.line_search(S)
        linear = search == ksolve.SEARCH_LINEAR
        sch = self.schedule = schedule(R, trials=K, particles=N, linear=linear, mlp=fused.net is not None, device=dev)
        self.schedule_info = asdict(sch)  # (SolveResult.info['schedule'])
        z = lambda *shape, dtype=wp.float32: wp.zeros(shape, dtype=dtype, device=dev)  # noqa: E731
        L, ns = len(sysm.body_names), sysm.num_spheres
        if fused.local is not None and (fused.local[1:3] != (L, ns) or fused.local[4] != m):
            # the kernel's shared tiles are views of these arrays' rows: their columns must agree
            raise RuntimeError(f"the fused kernel's shared tiles {fused.local} do not match the scratch's {L} bodies, "
                               f"{ns} spheres and history {m}")
        self.target = share.target if share is not None else z(problems, 2, dtype=wp.transform)
        self.q_start = share.q_start if share is not None else z(problems, dof)

        sp = self.params = ksolve.SolveParams()
        sp.seeds, sp.rows, sp.group, sp.items, sp.blocks = S, R, sch.group, sch.items, sch.blocks
        sp.scratch_rows, sp.trials, sp.particles = sch.scratch_rows, K, N
        sp.mppi_iters, sp.mppi_key = mppi_iters, s.seed * 7919
        sp.mppi_temperature, sp.mppi_sigma_min, sp.mppi_sigma_max = 0.2, 1e-3, 1.0
        sp.lbfgs_iters = s.prune_iters if prune else s.lbfgs_iters - s.prune_iters  # (prune_iters 0: no pruning)
        sp.line_search, sp.c1, sp.max_step = search, 1e-4, s.max_step
        sp.use_jac = int(s.pose_gauss_newton)
        sp.early_exit = -1.0 if s.early_exit is None or prune else float(s.early_exit)
        sp.early_exit_every = s.early_exit_every
        sp.polish_iters, sp.polish_damping_start = s.polish_iters, POLISH_DAMPING_START
        sp.polish_damping = POLISH_DAMPING
        sp.polish_damping_factor, sp.polish_max_step = POLISH_DAMPING_FACTOR, POLISH_MAX_STEP
        sp.include_start, sp.local_end = int(s.include_start), int(s.local_end)
        sp.time_kind = fused.time_kind
        sp.w_time = float(s.weights.time)
        sp.w_dist = float(s.weights.time) * s.distance_regularization
        sp.w_dist_refine = float(s.weights.time) * s.distance_regularization * s.refine_regularization
        if sub:  # the refinement of the picked rows, after the warm-up
            sp.stages = ksolve.STAGE_FINAL
        elif prune:  # seeding, MPPI and the first iterations; the kept rows' launch does the rest
            sp.stages = ksolve.STAGE_SEED | ksolve.STAGE_LBFGS
        elif pruned_from is not None:
            sp.stages = ksolve.STAGE_LBFGS | ksolve.STAGE_POLISH | ksolve.STAGE_FINAL
        else:
            sp.stages = ksolve.STAGES_ALL
        if prune:
            sp.refine_iters = 0
        elif sub:
            sp.refine_iters = s.refine_iters - s.refine_warmup
        elif s.refine_subset:  # every row: the first stage and the refinement's warm-up (0: none), then the pick
            sp.refine_iters = s.refine_warmup
        else:
            sp.refine_iters = s.refine_iters
        sp.w_dist_final = sp.w_dist_refine if s.refine_iters > 0 else sp.w_dist
        opts = getattr(s.time_term, "options", {}) or {}
        sp.temperature = float(opts.get("temperature", DEFAULT_TEMPERATURE))
        sp.eps = float(opts.get("eps", DEFAULT_EPS))
        sp.mlp_base = int(fused.net.base) if fused.net else 0

        st = self.state = ksolve.SeedState()
        st.q, st.cost, st.grad = z(R, dof), z(R), z(R, dof)
        st.jac = z(R if s.pose_gauss_newton else 1, 6, dof)
        st.s_hist, st.y_hist, st.rho, st.alpha = z(R, m, dof), z(R, m, dof), z(R, m), z(R, m)
        st.count, st.head = z(R, dtype=wp.int32), z(R, dtype=wp.int32)
        st.d, st.tv, st.tg = z(R, dof), z(R), z(R, dof)
        nonexact = search != ksolve.SEARCH_EXACT
        Rp = R if nonexact else 1
        st.prev_q, st.prev_grad, st.prev_cost, st.prev_tv, st.prev_tg = z(Rp, dof), z(Rp, dof), z(Rp), z(Rp), z(Rp, dof)
        Rm = R if mppi_iters > 0 else 1
        st.mean, st.sigma, st.best_q, st.best_cost = z(Rm, dof), z(Rm, dof), z(Rm, dof), z(Rm, dof)
        st.particles, st.cost_p = z(Rm * N, dof), z(Rm * N)
        st.snapshot, st.active = z(R), z(R, dtype=wp.int32)
        st.pos_err, st.rot_err, st.min_dist, st.time_value, st.terms = z(R), z(R), z(R), z(R), z(R, 4)
        st.iterations = z(1, dtype=wp.int32)

        E = sch.blocks * sch.scratch_rows
        net = fused.net
        kin = padded_inputs(6 * dof)
        sc = self.scratch = ksolve.Scratch()
        sc.q, sc.prob = z(E, dof), z(E, dtype=wp.int32)
        sc.X, sc.C = z(E, L, dtype=wp.transform), z(E, ns + L, dtype=wp.vec3)
        sc.F, sc.M = z(E, L, dtype=wp.vec3), z(E, L, dtype=wp.vec3)
        sc.cost, sc.grad = z(E), z(E, dof)
        sc.jac = z(E if s.pose_gauss_newton else 1, 6, dof)
        sc.terms, sc.pos_err, sc.rot_err, sc.min_dist = z(E, 4), z(E), z(E), z(E)
        sc.tv, sc.tg = z(E), z(E, dof)
        sc.tw, sc.tr = z(E, 2, dof), z(E, 5)
        sc.x, sc.y, sc.dx = (z(E, kin), z(E), z(E, kin)) if net else (z(1, 16), z(1), z(1, 16))
        sc.flag = z(sch.blocks, dtype=wp.int32)
        sc.prof = z(ksolve.PROFILE_SLOTS * (sch.blocks if fused.profile else 1), dtype=wp.float64)  # a block's slots

        self.problems_struct = share.problems_struct if share is not None else self._problems(fused)

        ns_ = self.net_struct = fused.Mlp()
        if net is not None:
            ns_.wf0, ns_.wfh, ns_.wbh, ns_.w0 = net.wf0, net.wfh, net.wbh, net.w0
            ns_.bias, ns_.w_out, ns_.b_out, ns_.n_res = net.bias, net.w_out, net.b_out, net.n_res
            ns_.lo, ns_.inv_span, ns_.t_lo, ns_.t_span = net.lo, net.inv_span, net.t_lo, net.t_span
            ns_.vmax, ns_.amax = net.vmax, net.amax
            ns_.save = wp.zeros((sch.blocks * net.depth * net.key[3], net.width), dtype=net.dtype, device=dev)
        else:
            e1 = wp.zeros((1, 1), dtype=wp.float32, device=dev)
            ns_.wf0 = ns_.wfh = ns_.wbh = ns_.w0 = e1
            ns_.bias = wp.zeros((0, 1), dtype=wp.float32, device=dev)
            ns_.w_out = e1
            ns_.b_out, ns_.n_res, ns_.t_lo, ns_.t_span = 0.0, 0, 0.0, 1.0
            e = wp.zeros(1, dtype=wp.float32, device=dev)
            ns_.lo = ns_.inv_span = ns_.vmax = ns_.amax = e
            ns_.save = e1
        self.q = st.q
        self.refine = self.pruned = None
        if sub:  # the parent checks the starts and selects
            return
        if pruned_from is None:  # the starts' exact minimum distances (checked after the solve)
            self.start_check = StartCheck(problems, sysm, s.weights, dev)
        else:  # read by the kept rows' selection
            self.start_check = pruned_from.start_check
        if prune:  # the kept rows finish the solve and select
            self.pruned = _FusedBuffers(fused, problems, pruned_from=self)
            self.kept_rows = z(problems * s.prune_seeds, dtype=wp.int32)
            return
        # selection
        self.success, self.metric, self.best = z(R, dtype=wp.int32), z(R), z(problems, dtype=wp.int32)
        self.chunk = max(1, int(np.ceil(np.sqrt(S))))
        self.chunk_best = z(problems, (S + self.chunk - 1) // self.chunk, dtype=wp.int32)
        self.gathered = z(problems, dof + ksel.Gathered.COLUMNS)
        if s.refine_subset:
            self.refine = _FusedBuffers(fused, problems, parent=self)
            self.picked = z(problems * s.refine_seeds, dtype=wp.int32)
            self.flag = z(R, dtype=wp.int32)

    def _problems(self, fused: FusedSolve):
        """The kernel's ``Problems``: these buffers' targets and starts, the seed table and the system's tables."""
        s, dev, sysm = fused.solver, fused.device, fused.solver.system
        pr = ksolve.Problems()
        pr.target, pr.q_start = self.target, self.q_start
        pr.seeds = wp.array(s.seed_table(), dtype=wp.float32, device=dev)
        _, _, lower, upper = sysm.device_tables(dev)
        pr.lower, pr.upper = lower, upper
        f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=wp.float32, device=dev)  # noqa: E731
        pr.vlim, pr.alim = f32(sysm.velocity_limits), f32(sysm.acceleration_limits)
        pr.sigma0 = f32(s.mppi_sigma * (sysm.upper - sysm.lower).astype(np.float32))  # (float32 product)
        pr.scales = f32(s.line_search_scales)
        pr.metric = f32(sysm.velocity_limits ** 2)
        return pr
