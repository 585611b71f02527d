"""The fused solve (``kernels/solve.py``, ``warp_etaik/_src/ik/fused.py``) on the CPU device, against the staged
solve, torch autograd of the time network, and itself under other batches and schedules."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from warp_etaik import Solver
from warp_etaik._src.ik import fused as fused_module
from warp_etaik._src.time.time_terms import TimeTermClosedForm
from warp_etaik._src.time.timing import execution_time
from warp_etaik.kernels import solve as ksolve


def _problems(system, n, seed):
    q_target = system.sample_configurations(n, seed=seed)
    q_start = system.sample_configurations(n, seed=seed + 1000)
    return system.relative_pose(q_target), q_start


def _mlp(system):
    return dict(objective="mlp", time_model=f"{system.name}-toppra")


@pytest.mark.parametrize("objective", ["none", "distance", "closed_form"])
def test_fused_equals_staged_without_network(system, objective):
    """Same per-seed arithmetic in one launch: the staged path's answers to float32 rounding (on the CPU they are
    bit-identical today), the same winning seeds, and the same reported terms."""
    target, q_start = _problems(system, 2, seed=3)
    kw = dict(objective=objective, num_seeds=8, device="cpu")
    a = Solver(system, fused=False, **kw).solve(target, q_start, top_k=2)
    b = Solver(system, fused=True, **kw).solve(target, q_start, top_k=2)
    assert b.info["fused"] and not a.info.get("fused", False)
    np.testing.assert_allclose(b.q, a.q, atol=1e-5)
    np.testing.assert_array_equal(b.seed_index, a.seed_index)
    np.testing.assert_array_equal(b.success, a.success)
    np.testing.assert_allclose(b.solutions, a.solutions, atol=1e-5)
    for name in a.terms:
        np.testing.assert_allclose(b.terms[name], a.terms[name], rtol=1e-4, atol=1e-6)


def test_fused_absolute_mode_equals_staged(dual_franka):
    q_target = dual_franka.sample_configurations(2, seed=8)
    q_start = dual_franka.sample_configurations(2, seed=9)
    ref, tool = dual_franka.fk(q_target)
    targets = np.stack([ref, tool], axis=1)  # (P, 2, 7) absolute TCP goals
    kw = dict(objective="closed_form", num_seeds=16, device="cpu")
    a = Solver(dual_franka, fused=False, **kw).solve(targets, q_start, absolute=True)
    b = Solver(dual_franka, fused=True, **kw).solve(targets, q_start, absolute=True)
    np.testing.assert_allclose(b.q, a.q, atol=1e-5)
    np.testing.assert_array_equal(b.success, a.success)
    np.testing.assert_allclose(b.position_error, a.position_error, atol=1e-6)


def test_fused_network_value_and_gradient_equal_torch_autograd(ur5_iiwa):
    """With no iterations the solve's state holds the time network's value and gradient at the seeds: against the
    checkpoint's own torch module in float64 (autograd), features, layers, output scale and closed-form base."""
    solver = Solver(ur5_iiwa, num_seeds=8, device="cpu", fused=True, mppi_iters=0, lbfgs_iters=0, polish_iters=0,
                    include_start=False, **_mlp(ur5_iiwa))
    target, q_start = _problems(ur5_iiwa, 2, seed=5)
    solver.solve(target, q_start)
    state = solver._fused.buffers(2).state
    q, tv, tg = state.q.numpy(), state.tv.numpy(), state.tg.numpy()
    np.testing.assert_allclose(q, solver.initial_points(q_start), atol=1e-6)
    model = solver.time_term.model.double()
    a = torch.tensor(np.repeat(q_start, 8, axis=0), dtype=torch.float64)
    b = torch.tensor(q.astype(np.float64), requires_grad=True)
    t = model(a, b)
    t.sum().backward()
    np.testing.assert_allclose(tv, t.detach().numpy(), atol=2e-5 * max(1.0, float(t.detach().abs().max())))
    np.testing.assert_allclose(tg, b.grad.numpy(), atol=1e-4 * max(1.0, float(b.grad.abs().max())))


def test_fused_network_solve_matches_staged_times(ur5_iiwa):
    """The network in the kernel against the torch network of the staged path: every problem solved, the TOPPRA
    times of the answers (computed independently from the returned configurations) within 2% on average."""
    target, q_start = _problems(ur5_iiwa, 4, seed=11)
    kw = dict(num_seeds=8, device="cpu", **_mlp(ur5_iiwa))
    a = Solver(ur5_iiwa, fused=False, **kw).solve(target, q_start)
    b = Solver(ur5_iiwa, fused=True, **kw).solve(target, q_start)
    assert a.success.all() and b.success.all()
    ta = np.mean([execution_time(ur5_iiwa, q_start[i], a.q[i]) for i in range(4)])
    tb = np.mean([execution_time(ur5_iiwa, q_start[i], b.q[i]) for i in range(4)])
    assert abs(tb / ta - 1.0) < 0.02
    rel = ur5_iiwa.relative_pose(b.q)
    assert np.abs(rel[:, :3] - target[:, :3]).max() <= 1e-3 + 1e-5


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("objective", ["closed_form", "mlp"])
def test_answer_does_not_depend_on_the_batch(ur5_iiwa, fused, objective):
    """One problem alone and the same problem among others, same seed: the same configuration."""
    target, q_start = _problems(ur5_iiwa, 3, seed=17)
    kw = _mlp(ur5_iiwa) if objective == "mlp" else dict(objective=objective)
    solver = Solver(ur5_iiwa, num_seeds=8, device="cpu", fused=fused, **kw)
    batch = solver.solve(target, q_start)
    for i in (0, 2):
        alone = solver.solve(target[i:i + 1], q_start[i:i + 1])
        atol = 0.0 if fused or objective != "mlp" else 1e-4  # (torch's CPU products may block by batch size)
        np.testing.assert_allclose(alone.q[0], batch.q[i], atol=atol)
        assert alone.seed_index[0] == batch.seed_index[i]


def test_schedule_does_not_change_answers(ur5_iiwa, monkeypatch):
    """How the seeds are grouped into work items only reorders the same per-seed arithmetic."""
    target, q_start = _problems(ur5_iiwa, 2, seed=23)
    kw = dict(objective="closed_form", num_seeds=8, device="cpu", fused=True)
    a = Solver(ur5_iiwa, **kw).solve(target, q_start)
    monkeypatch.setattr(fused_module, "PLAIN_STAGE_ROWS", 8)  # smaller work items: 2 seeds an item
    b = Solver(ur5_iiwa, **kw).solve(target, q_start)
    assert b.info["schedule"]["group"] != a.info["schedule"]["group"]
    np.testing.assert_array_equal(b.q, a.q)


def test_schedule_on_a_cuda_device(monkeypatch):
    """The split of rows over a card of 132 SMs: without the network, items of ceil(rows / 132) seeds up to 16 (64
    staged rows of 4 trials), at most one item an SM until they are full, on at most 2 blocks of 256 threads an
    SM; with it, one block of 256 an SM."""
    class Card:
        is_cuda, sm_count = True, 132

    monkeypatch.setattr(fused_module.wp, "get_device", lambda device=None: Card())
    plain = dict(trials=4, particles=16, linear=False, mlp=False, device="cuda:0")
    for rows, group, items, blocks in ((1, 1, 1, 1), (20, 1, 20, 20), (132, 1, 132, 132), (133, 2, 67, 67),
                                       (528, 4, 132, 132), (2000, 16, 125, 125), (200000, 16, 12500, 264)):
        sch = fused_module.schedule(rows, **plain)
        assert (sch.group, sch.items, sch.blocks, sch.block_dim) == (group, items, blocks, 256), rows
        assert sch.scratch_rows >= sch.group * 4
    for rows in (20, 2000, 200000):
        sch = fused_module.schedule(rows, **{**plain, "mlp": True})
        assert sch.block_dim == fused_module.BLOCK_MLP and sch.blocks <= 132
    monkeypatch.undo()
    assert fused_module.schedule(20, **{**plain, "device": "cpu"}).block_dim == 1


def test_fused_early_exit_stops_and_still_solves(ur5_iiwa):
    target, q_start = _problems(ur5_iiwa, 2, seed=29)
    kw = dict(objective="closed_form", num_seeds=8, device="cpu", fused=True, lbfgs_iters=60)
    full = Solver(ur5_iiwa, **kw).solve(target, q_start)
    early = Solver(ur5_iiwa, early_exit=0.1, early_exit_every=5, **kw).solve(target, q_start)
    assert full.info["lbfgs_iterations"] == 60
    assert early.info["lbfgs_iterations"] < 60
    assert early.success.all()


def test_one_solve_is_a_handful_of_launches(ur5_iiwa, monkeypatch):
    """A fused solve with the network: Warp launches and torch module calls counted on the CPU device."""
    solver = Solver(ur5_iiwa, num_seeds=8, device="cpu", **_mlp(ur5_iiwa))
    assert solver._fused is not None
    target, q_start = _problems(ur5_iiwa, 1, seed=31)
    solver.solve(target, q_start)  # buffers and modules
    counts = {"warp": 0, "torch": 0}
    for name in ("launch", "launch_tiled"):
        orig = getattr(wp, name)

        def counted(*args, _orig=orig, **kwargs):
            counts["warp"] += 1
            return _orig(*args, **kwargs)

        monkeypatch.setattr(wp, name, counted)

    def hook(*_):
        counts["torch"] += 1

    handle = torch.nn.modules.module.register_module_forward_hook(hook)
    try:
        res = solver.solve(target, q_start)
    finally:
        handle.remove()
    assert res.success.all()
    assert counts["torch"] == 0
    assert 1 <= counts["warp"] <= 10  # the starts' check (3), the fused kernel, the selection (3)


class _Custom(TimeTermClosedForm):
    """A user's own time term (a subclass): the solver cannot know what it computes, so it is called as given."""

    name = "custom"


def test_custom_time_term_runs_the_staged_path(ur5_iiwa):
    target, q_start = _problems(ur5_iiwa, 1, seed=37)
    solver = Solver(ur5_iiwa, objective=_Custom(), num_seeds=8, device="cpu")
    assert solver._fused is None
    assert solver.solve(target, q_start).success.all()
    with pytest.raises(ValueError, match="fused=True"):
        Solver(ur5_iiwa, objective=_Custom(), num_seeds=8, device="cpu", fused=True)


def test_profiling_build_gives_the_same_answer(ur5_iiwa):
    """The stage clock (``solve_kernel(profile=True)``, ``tools/profile_fused.py``) only reads clocks: the same
    answer as the production build, and it counts the evaluations and L-BFGS iterations it ran."""

    target, q_start = _problems(ur5_iiwa, 1, seed=21)
    kw = dict(objective="closed_form", num_seeds=4, device="cpu", fused=True, lbfgs_iters=6, mppi_iters=1,
              refine_iters=3)
    a = Solver(ur5_iiwa, **kw)
    b = Solver(ur5_iiwa, **kw)
    b._fused = fused_module.FusedSolve(b, fused_module.fused_time_kind(b.time_term), profile=True)
    ra, rb = a.solve(target, q_start), b.solve(target, q_start)
    np.testing.assert_array_equal(rb.q, ra.q)
    prof = b._fused.buffers(1).scratch.prof.numpy()
    names = ksolve.PROFILE_STAGES
    assert prof[names.index("iterations")] == 6 + 3  # L-BFGS and the refinement
    assert prof[names.index("evaluations")] == 1 + 1 + 6 + 1 + 3 + 1  # MPPI, L-BFGS start, 6 iterations, the
    # refinement's start and 3 iterations, final


def test_network_tiles_fit_the_device_shared_memory():
    """The block's shared tiles (``kernels.mlp_block.shared_bytes``): 254,496 bytes for 32 rows of a 256-wide half
    network with two chunks of half a layer (more than an sm_90 block may use, so the solve takes 16 rows); on a
    device with less shared memory the weight chunk shrinks until the tiles fit, and a device too small for any chunk
    gets an error naming the fix, as does a width whose padded rows are not whole 16-byte pieces."""
    from types import SimpleNamespace

    from warp_etaik._src.core.errors import InputError
    from warp_etaik.kernels.mlp_block import shared_bytes

    assert shared_bytes(32, 256, 128, wp.float16, n_in=78) == 254_496
    model = SimpleNamespace(dof=13, width=256, activation="silu")
    key = fused_module.network_key(model, cuda=True, precision="fp16")
    rows, chunk = key[3], key[4]
    assert (rows, chunk) == (16, 128)
    assert shared_bytes(rows, 256, chunk, wp.float16, n_in=78) <= fused_module.SHARED_LIMITS[90]
    small = fused_module.SHARED_LIMITS[89]
    chunk89 = fused_module.network_key(model, cuda=True, precision="fp16", shared=small)[4]
    assert chunk89 < 128 and 256 % chunk89 == 0
    assert (shared_bytes(rows, 256, chunk89, wp.float16, n_in=78) <= small
            < shared_bytes(rows, 256, 2 * chunk89, wp.float16, n_in=78))
    with pytest.raises(InputError, match="fused=False"):
        fused_module.network_key(model, cuda=True, precision="fp16", shared=40_000)
    assert fused_module.network_key(model, cuda=False, precision="fp32")[4] == fused_module.MLP_CHUNK_CPU
    with pytest.raises(InputError, match="16-byte pieces"):
        fused_module.network_key(SimpleNamespace(dof=13, width=250, activation="silu"), cuda=True, precision="fp16")


@wp.kernel
def _spread_items_kernel(n: int, width: int, interleave: int, rows: wp.array(dtype=wp.int32),
                         items: wp.array(dtype=wp.int32)):
    u = wp.tid()
    i, k = ksolve.spread_item(u, n, width, interleave)
    rows[u] = i
    items[u] = k


@pytest.mark.parametrize("n,interleave", [(4, 1), (4, 0), (7, 1), (64, 0), (1, 1)])
def test_spread_items_cover_every_row_and_item_once(n, interleave):
    """Both mappings of the cost's per-row items onto threads visit each (row, item) exactly once; interleaved, with
    the block's 128 threads and 13 joints, every pose item (item < 13) is in the first round of 128 (a thread does
    at most one), which the row-major order of 4 rows of 68 items is not."""
    width, dof, nt = 68, 13, 128
    rows = wp.zeros(n * width, dtype=wp.int32)
    items = wp.zeros(n * width, dtype=wp.int32)
    wp.launch(_spread_items_kernel, dim=n * width, inputs=[n, width, interleave, rows, items], device="cpu")
    r, k = rows.numpy(), items.numpy()
    pairs = set(zip(r.tolist(), k.tolist(), strict=True))
    assert len(pairs) == n * width and pairs == {(i, j) for i in range(n) for j in range(width)}
    first_round = np.arange(n * width) < nt
    if interleave and n * dof <= nt:
        assert np.all(first_round[k < dof])
    if not interleave and n == 4:
        assert not np.all(first_round[k < dof])  # rows 2 and 3's pose items wrap into the second round


@pytest.mark.parametrize("threads", [16, 64])
def test_fused_kernel_with_several_threads_a_block(ur5_iiwa, threads, monkeypatch):
    """The fused kernel as CUDA runs it, many threads a block sharing each stage between barriers, on the CPU
    (``wp.config.enable_cpu_blocks`` runs a block's threads as fibers): one seed an item, so the cost's items go
    item-major at 64 threads (4 trial rows of 13 joints) and row-major at 16, and the closed-form time spreads its
    joints over the threads. Against one thread a block: the same seeds win and the points agree to float32
    rounding (the sphere pairs' force sums are added in another order with more threads a row)."""
    target, q_start = _problems(ur5_iiwa, 2, seed=31)
    kw = dict(objective="closed_form", num_seeds=4, device="cpu", fused=True, lbfgs_iters=8, refine_iters=4,
              mppi_iters=2)
    one = Solver(ur5_iiwa, **kw).solve(target, q_start)
    schedule = fused_module.schedule

    def threaded(rows, **k):
        return dataclasses.replace(schedule(rows, **k), block_dim=threads)

    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    monkeypatch.setattr(fused_module, "schedule", threaded)
    monkeypatch.setattr(fused_module, "PLAIN_STAGE_ROWS", 4)  # one seed an item (4 line-search trials)
    many = Solver(ur5_iiwa, **kw).solve(target, q_start)
    assert many.info["schedule"]["block_dim"] == threads and many.info["schedule"]["group"] == 1
    np.testing.assert_array_equal(many.seed_index, one.seed_index)
    np.testing.assert_array_equal(many.success, one.success)
    np.testing.assert_allclose(many.q, one.q, atol=1e-4)
    np.testing.assert_allclose(many.cost, one.cost, rtol=1e-4)


@pytest.mark.parametrize("objective", ["closed_form", "mlp"])
def test_fused_kernel_split_as_on_a_card(ur5_iiwa, objective, monkeypatch):
    """The schedule a 132-SM card gets (20 seeds of 2 problems: an item of one seed a block, 40 blocks, each with its
    own scratch and, with the network, its own rows of saved activations) and its threads a block (128, 256 with the
    network; ``wp.config.enable_cpu_blocks`` runs them as fibers): the same seeds win as one block of one thread
    over every item, and the points agree to float32 rounding."""
    class Card:
        is_cuda, sm_count = True, 132

    target, q_start = _problems(ur5_iiwa, 2, seed=37)
    kw = dict(num_seeds=20, device="cpu", fused=True, lbfgs_iters=3, refine_iters=2, mppi_iters=1)
    kw.update(_mlp(ur5_iiwa) if objective == "mlp" else dict(objective=objective))
    one = Solver(ur5_iiwa, **kw).solve(target, q_start, allow_start_in_collision=True, top_k=2)
    schedule = fused_module.schedule

    def on_a_card(rows, **k):
        with monkeypatch.context() as m:
            m.setattr(fused_module.wp, "get_device", lambda device=None: Card())
            return schedule(rows, **k)

    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    monkeypatch.setattr(fused_module, "schedule", on_a_card)
    card = Solver(ur5_iiwa, **kw).solve(target, q_start, allow_start_in_collision=True, top_k=2)
    sch = card.info["schedule"]
    threads = fused_module.BLOCK_MLP if objective == "mlp" else fused_module.BLOCK_PLAIN
    assert (sch["group"], sch["blocks"], sch["block_dim"]) == (1, 40, threads)
    assert one.info["schedule"]["blocks"] == 1
    np.testing.assert_array_equal(card.seed_index, one.seed_index)
    np.testing.assert_array_equal(card.success, one.success)
    np.testing.assert_allclose(card.q, one.q, atol=1e-4)
    np.testing.assert_allclose(card.solutions, one.solutions, atol=1e-4)
    np.testing.assert_allclose(card.cost, one.cost, rtol=1e-4)


def test_network_width_the_fused_kernel_cannot_copy_takes_the_staged_path(ur5_iiwa):
    """A network whose padded rows are not whole 16-byte pieces (width 98 in float32 on the CPU): the default takes
    the staged path, ``fused=True`` says why it cannot run."""
    from warp_etaik import Solver, TimeTermMLP
    from warp_etaik._src.core.errors import InputError
    from warp_etaik._src.time.time_model import TimeModel

    model = TimeModel(13, width=98, depth=2, activation="silu")
    s = Solver(ur5_iiwa, objective=TimeTermMLP(model), num_seeds=4, device="cpu")
    assert s._fused is None
    with pytest.raises(InputError, match="16-byte pieces"):
        Solver(ur5_iiwa, objective=TimeTermMLP(model), num_seeds=4, device="cpu", fused=True)


def test_fused_network_on_cuda_refuses_a_warp_older_than_it_was_seen_to_work_with(ur5_iiwa, monkeypatch):
    """With Warp 1.19.0 the fused network kernel faulted on CUDA: on a CUDA device an older Warp gets an error naming
    the version and the staged path, before any table is uploaded; the CPU is unaffected (its build runs there)."""
    from types import SimpleNamespace

    from warp_etaik._src.core.errors import InputError

    term = Solver(ur5_iiwa, num_seeds=4, device="cpu", **_mlp(ur5_iiwa)).time_term
    monkeypatch.setattr(fused_module, "warp_version", lambda: (1, 19, 0))
    with pytest.raises(InputError, match=r"needs Warp 1\.20\.1 or newer.*fused=False"):
        fused_module._Net(term, ur5_iiwa, SimpleNamespace(is_cuda=True), "fp16")
    net = fused_module._Net(term, ur5_iiwa, wp.get_device("cpu"), "fp32")
    assert net.width == term.model.width
    monkeypatch.undo()
    assert fused_module.warp_version() >= (1, 19) and len(fused_module.warp_version()) == 3
